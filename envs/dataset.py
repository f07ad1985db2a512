"""Random-policy datasets of the block environments: collection (resumable), loading (with
verification) and state-space coverage.

On-disk format (``format_version`` 1)
-------------------------------------
A dataset is a directory::

    meta.json           written atomically after every shard, listing only complete shards
    contexts.npz        parameterised envs only: context_images (C, 64, 64, 3) uint8,
                        context_params (C, P) float32
    shard_00000.npz     up to ``shard_size`` (100) episodes each:
    shard_00001.npz       obs      (n, T+1, 64, 64, 3) uint8   image s_0 .. s_T
    ...                   actions  (n, T, A) float32           a_t in [-1, 1]^A (A: 2, Metaworld 4)
                          states   (n, T+1, S) float32         true state (x, y[, context];
                                                               context always last)
                          context_index (n,) int64             parameterised envs only

``meta.json`` holds ``format``, ``format_version``, ``env_id``, ``seed``, ``episodes``,
``horizon`` (T), ``shard_size``, ``per_context``, ``n_contexts``, ``n_shards``, ``action_low``,
``action_high``, ``state_layout``, ``context_dims`` (P, the context's share of the state's
end; None if unparameterised; datasets without it have P = S - 2), ``obs_shape``,
``policy``, ``env_cfg``, ``contexts`` (file and sha256), ``shards`` (file, episodes, sha256
of each complete shard), ``complete``, ``created`` and ``updated`` (UTC, ISO 8601).

Episode ``e`` uses context ``e // per_context``. Shard ``k`` draws everything (starts,
actions, hold lengths) from ``np.random.default_rng([seed, 0, k])`` and the contexts come from
``default_rng([seed, 1])``; the npz files are written with fixed zip timestamps. So a shard's
bytes depend only on (env, settings, seed, k): a resumed collection is bitwise identical to
an uninterrupted one. Shards are written to ``*.tmp`` and renamed.

Random policy: uniform actions in the bounds, each held for a uniform number of steps in
``[hold_min, hold_max]`` (1-6), from starts uniform over the free space (its main connected
component). ``CollectCfg.policy = "env"`` hands each episode to the environment's
``collect_episode(rng, T)`` instead (the Metaworld tasks, ``envs.metaworld_tasks``), or
``collect_episode(rng, T, context)`` for parameterised envs (CableParam, ``envs.cable``).

Command line (``envs/__main__.py``)::

    python -m envs collect BlockS data/blocks [--episodes N] [--seed S] [--overwrite]
    python -m envs coverage data/blocks [--cells 16]
    python -m envs motion data/button [--threshold 0.01]   # Metaworld: how often objects move
    python -m envs info data/blocks
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import hashlib
import io
import json
import logging
import math
import os
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from envs.base import setting_value, settings_differ

logger = logging.getLogger(__name__)

FORMAT = "elast-envs-dataset"
FORMAT_VERSION = 1
META = "meta.json"
CONTEXTS = "contexts.npz"
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


class DatasetError(ValueError):
    """A dataset directory that cannot be used as asked; the message says what to do."""


@dataclass(frozen=True)
class CollectCfg:
    """Size and policy of a random dataset (defaults per env in ``DEFAULT_COLLECT``)."""

    episodes: int
    """Trajectories in all (parameterised envs: contexts x per_context)."""
    horizon: int = 25
    """Actions per trajectory, T (T + 1 images)."""
    per_context: int | None = None
    """Trajectories per context; None for unparameterised envs."""
    shard_size: int = 100
    """Episodes per shard file: smaller resumes finer and loads in more pieces."""
    hold_min: int = 1
    """Fewest steps an action is held. Holding makes trajectories travel: i.i.d. actions
    every step give a random walk that stays near its start."""
    hold_max: int = 6
    """Most steps an action is held; longer holds run into walls and pile up there."""
    policy: str = "held-uniform"
    """"held-uniform" (above), or "env": the environment's own ``collect_episode(rng, T)``,
    for envs whose objects a random policy never reaches (the Metaworld tasks: held random
    actions mixed with noisy segments of the scripted policy, ``envs.metaworld_tasks``)."""


DEFAULT_COLLECT: dict[str, CollectCfg] = {  # appendix Tables 4 and 5 (and D.7)
    "elast/BlockS-v0": CollectCfg(episodes=1000),
    "elast/BlockAsym-v0": CollectCfg(episodes=1000),
    "elast/BlockParam-v0": CollectCfg(episodes=300 * 20, per_context=20),
    "elast/BlockParam8-v0": CollectCfg(episodes=1000 * 20, per_context=20),
    "elast/PlanarArm-v0": CollectCfg(episodes=300 * 20, per_context=20),
    "elast/Reach-v0": CollectCfg(episodes=1000, horizon=50),
    "elast/Button-v0": CollectCfg(episodes=1000, horizon=50, policy="env"),
    "elast/Drawer-v0": CollectCfg(episodes=1000, horizon=50, policy="env"),
    "elast/Hammer-v0": CollectCfg(episodes=1000, horizon=50, policy="env"),
    "elast/Cable-v0": CollectCfg(episodes=2000, horizon=25, policy="env"),
    "elast/CableParam-v0": CollectCfg(episodes=450 * 40, horizon=20, per_context=40,
                                      policy="env"),
}


@dataclass(frozen=True)
class CollectResult:
    """What ``collect`` did."""

    path: Path
    env_id: str
    episodes: int
    n_shards: int
    shards_written: int
    shards_skipped: int
    n_contexts: int | None
    seconds: float
    bytes_on_disk: int


@dataclass(frozen=True, eq=False)
class Dataset:
    """A loaded dataset (N episodes of T steps; S state dims; C contexts of P params)."""

    env_id: str
    obs: np.ndarray | None  # (N, T+1, 64, 64, 3) uint8; None if loaded with images=False
    actions: np.ndarray  # (N, T, A) float32
    states: np.ndarray  # (N, T+1, S) float32
    context_index: np.ndarray | None  # (N,) int64
    context_images: np.ndarray | None  # (C, 64, 64, 3) uint8
    context_params: np.ndarray | None  # (C, P) float32
    meta: dict[str, Any]

    @property
    def n_episodes(self) -> int:
        return int(self.states.shape[0])

    @property
    def horizon(self) -> int:
        """T: actions per episode."""
        return int(self.actions.shape[1])

    @property
    def n_contexts(self) -> int | None:
        return None if self.context_params is None else int(self.context_params.shape[0])


@dataclass(frozen=True)
class CoverageResult:
    """Share of the free space that the data's states visit."""

    fraction: float
    """Visited free cells / free cells (mean over contexts for parameterised envs)."""
    per_context: np.ndarray | None
    """(C,) fraction per context, None for unparameterised envs."""
    cells: int
    """Cells per workspace side (16: cells of 1/16 of the side, 0.25 units)."""
    n_states: int


# -- writing ------------------------------------------------------------------------------
def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """np.savez_compressed, but with fixed zip timestamps so equal arrays give equal bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, arr in arrays.items():
            npy = io.BytesIO()
            np.lib.format.write_array(npy, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, npy.getvalue(), compresslevel=6)
    return buf.getvalue()


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _meta_sha(meta: dict[str, Any]) -> str:
    body = {k: v for k, v in meta.items() if k != "meta_sha256"}
    return _sha256(json.dumps(body, sort_keys=True).encode())


def _write_meta(out: Path, meta: dict[str, Any]) -> None:
    """meta.json, with the checksum of its own content (``meta_sha256``): an edited file is
    refused on loading."""
    meta["updated"] = _now()
    meta["meta_sha256"] = _meta_sha(meta)
    _atomic_write(out / META, (json.dumps(meta, indent=1) + "\n").encode())


#: the keys load_dataset reads from meta.json
META_KEYS = ("format", "format_version", "env_id", "complete", "shards", "n_shards", "horizon",
             "state_layout", "action_low", "obs_shape", "episodes")


def _read_meta(path: Path, keys: tuple[str, ...] = META_KEYS,
               check_sha: bool = True) -> dict[str, Any]:
    """A dataset's meta.json; a DatasetError naming the file when it is not JSON, not an
    object, lacks a key or was edited after it was written."""
    f = Path(path) / META
    try:
        meta = json.loads(f.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise DatasetError(f"{f} is not valid JSON ({e}); the dataset's index is damaged: "
                           "recollect it (elast collect ... --overwrite)") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{f} holds a JSON {type(meta).__name__}, not an object; recollect "
                           "the dataset (elast collect ... --overwrite)")
    missing = [k for k in keys if k not in meta]
    if missing:
        raise DatasetError(f"{f} lacks {', '.join(map(repr, missing))}; it is damaged or from "
                           "another version: recollect the dataset")
    if check_sha and "meta_sha256" in meta and meta["meta_sha256"] != _meta_sha(meta):
        raise DatasetError(f"{f} was edited after collection (its checksum no longer "
                           "matches); restore it or recollect the dataset")
    return meta


def _after_shard(out: Path, index: int) -> None:
    """Called after each shard is on disk and listed in meta.json (a hook for tests)."""


_IDENTITY = ("format", "format_version", "env_id", "seed", "episodes", "horizon", "shard_size",
             "per_context", "n_contexts", "policy", "env_cfg")


def _is_ours(name: str) -> bool:
    return (name in (META, CONTEXTS) or name.endswith(".tmp")
            or (name.startswith("shard_") and name.endswith(".npz")))


def _held_actions(rng: np.random.Generator, horizon: int, hold_min: int,
                  hold_max: int) -> np.ndarray:
    """(T, 2) float32 uniform actions, each repeated for a random number of steps."""
    out = np.empty((horizon, 2), np.float32)
    t = 0
    while t < horizon:
        k = int(rng.integers(hold_min, hold_max + 1))
        out[t:t + k] = rng.uniform(-1.0, 1.0, 2)
        t += k
    return out


def collect_shard(env: Any, rng: np.random.Generator, episodes: range, cfg: CollectCfg,
                   contexts: np.ndarray | None, bar: tqdm) -> dict[str, np.ndarray]:
    n, T = len(episodes), cfg.horizon
    S = env.cfg.image_size
    obs = np.empty((n, T + 1, S, S, 3), np.uint8)
    actions = np.empty((n, T, env.action_space.shape[0]), np.float32)
    states = np.empty((n, T + 1, len(env.state_names)), np.float32)
    ctx_index = np.empty(n, np.int64)
    for i, e in enumerate(episodes):
        ci = e // cfg.per_context if contexts is not None else 0
        ctx = contexts[ci] if contexts is not None else None
        if cfg.policy == "env":
            obs[i], actions[i], states[i] = (env.collect_episode(rng, T) if ctx is None
                                             else env.collect_episode(rng, T, ctx))
            ctx_index[i] = ci
            bar.update(1)
            continue
        start = env.sample_free_positions(rng, 1, ctx)[0]
        acts = _held_actions(rng, T, cfg.hold_min, cfg.hold_max)
        # the goal is irrelevant to the data; put it at the start
        o, info = env.reset(options={"start": start, "goal": start, "context": ctx})
        obs[i, 0], states[i, 0] = o, info["state"]
        for t in range(T):
            o, _, _, _, info = env.step(acts[t])  # data ignores termination: keep moving
            obs[i, t + 1], states[i, t + 1] = o, info["state"]
        actions[i] = acts
        ctx_index[i] = ci
        bar.update(1)
    arrays = {"obs": obs, "actions": actions, "states": states}
    if contexts is not None:
        arrays["context_index"] = ctx_index
    return arrays


def _plan_meta(env: Any, env_id: str, cfg: CollectCfg, seed: int) -> dict[str, Any]:
    n_contexts = (math.ceil(cfg.episodes / cfg.per_context)
                  if cfg.per_context is not None else None)
    return {
        "format": FORMAT, "format_version": FORMAT_VERSION, "env_id": env_id, "seed": int(seed),
        "episodes": cfg.episodes, "horizon": cfg.horizon, "shard_size": cfg.shard_size,
        "per_context": cfg.per_context, "n_contexts": n_contexts,
        "n_shards": math.ceil(cfg.episodes / cfg.shard_size),
        "action_low": env.action_space.low.tolist(), "action_high": env.action_space.high.tolist(),
        "state_layout": list(env.state_names), "obs_shape": list(env.observation_space.shape),
        "context_dims": len(getattr(env, "context_names", ())) or None,
        "policy": ({"name": "held-uniform", "hold_min": cfg.hold_min, "hold_max": cfg.hold_max}
                   if cfg.policy == "held-uniform" else {"name": cfg.policy}),
        # through JSON, so tuples compare equal to the lists a resumed meta.json holds
        "env_cfg": json.loads(json.dumps(dataclasses.asdict(env.cfg))),
        "rng": "shard k: default_rng([seed, 0, k]); contexts: default_rng([seed, 1])",
        "contexts": None, "shards": [], "complete": False, "created": _now(),
    }


def collect(env_name: str, out_dir: str | os.PathLike, episodes: int | None = None,
            seed: int = 0, progress: bool = True, *, horizon: int | None = None,
            per_context: int | None = None, shard_size: int | None = None,
            overwrite: bool = False, env_settings: dict | None = None,
            workers: int = 1) -> CollectResult:
    """Collect (or resume collecting) a random-policy dataset into ``out_dir``.

    Defaults follow appendix Tables 4/5 (``DEFAULT_COLLECT``): 1000 x 25 steps for BlockS
    and BlockAsym; 300 contexts x 20 x 25 for BlockParam; 1000 x 20 x 25 for BlockParam8;
    300 x 20 x 25 for PlanarArm; 1000 x 50 for Reach and the Metaworld tasks; 2000 x 25 for
    Cable; 450 contexts x 40 x 20 for CableParam.
    An existing directory with the same settings is resumed (verified shards are kept);
    different settings are refused unless ``overwrite``, which deletes the dataset's files.
    ``env_settings`` are environment keyword arguments other than the defaults (a variant's
    settings, recorded in the dataset's ``env_cfg`` like every other).
    ``workers`` > 1 collects that many shards at once, each in a process of its own (its
    own environment); a shard's bytes depend only on its index, so the dataset is the same
    bytes as one worker's, and an interrupted run keeps every shard finished.
    """
    from envs import resolve_env_id  # late: envs/__init__ imports this module

    env_id = resolve_env_id(env_name)
    cfg = DEFAULT_COLLECT[env_id]
    changes = {k: v for k, v in (("episodes", episodes), ("horizon", horizon),
                                 ("per_context", per_context), ("shard_size", shard_size))
               if v is not None}
    cfg = dataclasses.replace(cfg, **changes)
    if cfg.episodes < 1 or cfg.horizon < 1 or cfg.shard_size < 1:
        raise ValueError(f"episodes, horizon and shard_size must be positive: {cfg}")
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    out = Path(out_dir)
    t0 = time.perf_counter()
    env = gym.make(env_id, disable_env_checker=True, **(env_settings or {})).unwrapped
    try:
        if env.is_parameterised and not cfg.per_context:
            raise ValueError(f"{env_id} is parameterised: per_context must be set")
        if not env.is_parameterised:
            cfg = dataclasses.replace(cfg, per_context=None)
        plan = _plan_meta(env, env_id, cfg, seed)
        meta, done = _prepare_dir(out, plan, overwrite)
        contexts = _prepare_contexts(env, out, meta, seed) if env.is_parameterised else None
        n_shards = plan["n_shards"]
        written = 0
        skipped_eps = sum(meta_s["episodes"] for meta_s in meta["shards"] if meta_s["file"]
                          in done)
        todo = [k for k in range(n_shards) if f"shard_{k:05d}.npz" not in done]

        def shard_episodes(k: int) -> range:
            return range(k * cfg.shard_size, min((k + 1) * cfg.shard_size, cfg.episodes))

        def store(k: int, data: bytes) -> None:
            nonlocal written
            name = f"shard_{k:05d}.npz"
            _atomic_write(out / name, data)
            meta["shards"] = sorted(
                [s for s in meta["shards"] if s["file"] != name]
                + [{"file": name, "episodes": len(shard_episodes(k)), "sha256": _sha256(data)}],
                key=lambda s: s["file"])
            _write_meta(out, meta)
            written += 1
            logger.debug("wrote %s (%d episodes)", out / name, len(shard_episodes(k)))
            _after_shard(out, k)

        with tqdm(total=cfg.episodes, initial=skipped_eps, disable=not progress,
                  desc=f"collect {env_id}", unit="ep") as bar:
            if workers > 1 and len(todo) > 1:
                _collect_in_workers(env_id, env_settings or {}, cfg, seed, contexts, todo,
                                    shard_episodes, min(workers, len(todo)), store, bar)
            else:
                for k in todo:
                    rng = np.random.default_rng([seed, 0, k])
                    store(k, _npz_bytes(collect_shard(env, rng, shard_episodes(k), cfg,
                                                      contexts, bar)))
        meta["complete"] = True
        _write_meta(out, meta)
    finally:
        env.close()
    size = sum(f.stat().st_size for f in out.iterdir() if f.is_file())
    result = CollectResult(path=out, env_id=env_id, episodes=cfg.episodes, n_shards=n_shards,
                           shards_written=written, shards_skipped=n_shards - written,
                           n_contexts=plan["n_contexts"], seconds=time.perf_counter() - t0,
                           bytes_on_disk=size)
    logger.info("collected %s: %d episodes in %d shards (%d written, %d kept) in %.1f s",
                out, cfg.episodes, n_shards, written, n_shards - written, result.seconds)
    return result


# --- collection in worker processes ------------------------------------------------------
_WORKER: dict[str, Any] = {}


def _worker_start(env_id: str, env_settings: dict, cfg: CollectCfg, seed: int,
                  contexts: np.ndarray | None) -> None:
    import envs  # noqa: F401  (registers the environments in a fresh process)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _WORKER.update(env=gym.make(env_id, disable_env_checker=True, **env_settings).unwrapped,
                   cfg=cfg, seed=seed, contexts=contexts)


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass


def _worker_shard(k: int, episodes: range) -> tuple[int, bytes]:
    w = _WORKER
    rng = np.random.default_rng([w["seed"], 0, k])
    return k, _npz_bytes(collect_shard(w["env"], rng, episodes, w["cfg"], w["contexts"],
                                       _NoBar()))


def _collect_in_workers(env_id, env_settings, cfg, seed, contexts, todo, shard_episodes,
                        workers, store, bar) -> None:
    """Collect the shards ``todo`` in ``workers`` spawned processes, storing each as it comes
    back (in whatever order); on an error or an interrupt the pending shards are cancelled
    and those already stored stay."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = mp.get_context("spawn")  # no simulator or GL state inherited from this process
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_start,
                               initargs=(env_id, env_settings, cfg, seed, contexts))
    try:
        queue = list(todo)
        running = set()
        while queue or running:
            while queue and len(running) < 2 * workers:  # a few ahead, not the whole run
                k = queue.pop(0)
                running.add(pool.submit(_worker_shard, k, shard_episodes(k)))
            finished, running = wait(running, return_when=FIRST_COMPLETED)
            for f in finished:
                k, data = f.result()  # a worker's error is raised here
                store(k, data)
                bar.update(len(shard_episodes(k)))
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _prepare_dir(out: Path, plan: dict[str, Any],
                 overwrite: bool) -> tuple[dict[str, Any], set[str]]:
    """Create, resume or (with ``overwrite``) clear ``out``; returns the meta to extend and
    the names of the shards already complete and verified."""
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out} exists and is not a directory")
    if out.exists():
        names = [f.name for f in out.iterdir()]
        foreign = [n for n in names if not _is_ours(n)]
        if overwrite:
            if foreign:
                raise DatasetError(f"{out} holds files that are not part of a dataset "
                                   f"({foreign[:3]}); refusing to overwrite it")
            for n in names:
                (out / n).unlink()
        elif (out / META).exists():
            old = _read_meta(out, ("shards",))
            diff = [k for k in _IDENTITY if k != "env_cfg" and old.get(k) != plan.get(k)]
            cfg_diff = settings_differ(old.get("env_cfg") or {}, plan.get("env_cfg") or {})
            if diff or cfg_diff:
                was, now = old.get("env_cfg") or {}, plan.get("env_cfg") or {}
                shown = ", ".join(
                    [f"{k}: {old.get(k)!r} there, {plan.get(k)!r} asked" for k in diff]
                    + [f"env_cfg.{k}: {setting_value(was, k)!r} there, "
                       f"{setting_value(now, k)!r} asked" for k in cfg_diff])
                raise DatasetError(
                    f"{out} already holds a different dataset ({shown}). Pass overwrite=True "
                    f"(--overwrite) to replace it, or choose another directory.")
            done = set()
            for s in old["shards"]:
                f = out / s["file"]
                if f.exists() and _file_sha256(f) == s["sha256"]:
                    done.add(s["file"])
                else:
                    logger.warning("%s is missing or does not match its checksum: recollecting",
                                   f)
            old["shards"] = [s for s in old["shards"] if s["file"] in done]
            old["complete"] = old.get("complete", False) and len(done) == plan["n_shards"]
            if len(done) < plan["n_shards"]:
                logger.info("resuming %s: %d of %d shards complete", out, len(done),
                            plan["n_shards"])
            return old, done
        elif foreign:
            raise DatasetError(f"{out} exists and is not a dataset directory (it holds "
                               f"{foreign[:3]}); choose another directory")
    out.mkdir(parents=True, exist_ok=True)
    _write_meta(out, plan)
    return plan, set()


def _prepare_contexts(env: Any, out: Path, meta: dict[str, Any], seed: int) -> np.ndarray:
    """Load the verified contexts.npz, or draw the contexts and write it. (C, P) float32."""
    path = out / CONTEXTS
    if meta.get("contexts") and path.exists() and _file_sha256(path) == meta["contexts"]["sha256"]:
        with np.load(path) as z:
            return z["context_params"].astype(np.float32)
    rng = np.random.default_rng([seed, 1])
    params = np.stack([env.sample_context(rng) for _ in range(meta["n_contexts"])])
    images = np.stack([env.context_image(c) for c in params])
    data = _npz_bytes({"context_images": images, "context_params": params.astype(np.float32)})
    _atomic_write(path, data)
    meta["contexts"] = {"file": CONTEXTS, "sha256": _sha256(data)}
    _write_meta(out, meta)
    return params.astype(np.float32)


# -- reading ------------------------------------------------------------------------------
def _resume_hint(meta: dict[str, Any] | None, path: Path) -> str:
    if meta is None:
        return "rerun the same collect command to resume it"
    per = f" --per-context {meta['per_context']}" if meta.get("per_context") else ""
    return (f"rerun the same collect command to resume it, e.g. `python -m envs collect "
            f"{meta.get('env_id')} {path} --episodes {meta.get('episodes')} --seed "
            f"{meta.get('seed')} --horizon {meta.get('horizon')}{per}`")


def load_dataset(path: str | os.PathLike, env_name: str | None = None,
                 verify: bool = True, images: bool = True) -> Dataset:
    """Load a complete dataset directory; ``env_name`` (any form ``resolve_env_id`` takes)
    checks which environment it is from; ``verify`` checks every file's sha256;
    ``images=False`` skips ``obs`` (None), for statistics on the states of a dataset whose
    images would not fit in memory (BlockParam8's default: 6.4 GB of uint8).

    Raises DatasetError with what to do: missing or interrupted collection, wrong env,
    corrupted shard, unexpected shapes or dtypes.
    """
    from envs import resolve_env_id

    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f"no dataset directory at {path}: collect one with "
                           f"`python -m envs collect <env> {path}`")
    if not (path / META).exists():
        raise DatasetError(f"{path} has no {META}: the collection was interrupted before its "
                           f"first shard, or this is not a dataset; "
                           f"{_resume_hint(None, path)}")
    meta = _read_meta(path, ("format", "format_version"), check_sha=False)
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{path} is format {meta.get('format')!r} version "
                           f"{meta.get('format_version')!r}; this code reads {FORMAT!r} "
                           f"version {FORMAT_VERSION}")
    meta = _read_meta(path)  # every key, and the checksum, before anything is trusted
    if env_name is not None and resolve_env_id(env_name) != meta["env_id"]:
        raise DatasetError(f"{path} is a dataset of {meta['env_id']}, not of "
                           f"{resolve_env_id(env_name)}")
    if not meta.get("complete") or len(meta["shards"]) != meta["n_shards"]:
        raise DatasetError(f"{path} is incomplete ({len(meta['shards'])} of {meta['n_shards']} "
                           f"shards): the collection was interrupted; "
                           f"{_resume_hint(meta, path)}")
    T, S, A = meta["horizon"], len(meta["state_layout"]), len(meta["action_low"])
    H, W, Ch = meta["obs_shape"]
    param = meta.get("per_context") is not None
    ctx_images = ctx_params = None
    if param:
        cpath = path / CONTEXTS
        _verify(cpath, meta["contexts"]["sha256"] if meta.get("contexts") else None, verify,
                meta, path)
        with np.load(cpath) as z:
            ctx_images, ctx_params = z["context_images"], z["context_params"]
        C = meta["n_contexts"]
        _check(ctx_images, (C, H, W, Ch), np.uint8, "context_images", cpath)
        P = meta.get("context_dims") or S - 2  # older datasets: (x, y) then the context
        _check(ctx_params, (C, P), np.float32, "context_params", cpath)
    parts: dict[str, list[np.ndarray]] = {"obs": [], "actions": [], "states": [],
                                          "context_index": []}
    for s in meta["shards"]:
        f = path / s["file"]
        _verify(f, s["sha256"], verify, meta, path)
        with np.load(f) as z:
            n = s["episodes"]
            arrays = {k: z[k] for k in z.files if images or k != "obs"}
        if images:
            _check(arrays.get("obs"), (n, T + 1, H, W, Ch), np.uint8, "obs", f)
        _check(arrays.get("actions"), (n, T, A), np.float32, "actions", f)
        _check(arrays.get("states"), (n, T + 1, S), np.float32, "states", f)
        if param:
            _check(arrays.get("context_index"), (n,), np.int64, "context_index", f)
        for k, part in parts.items():
            if k in arrays:
                part.append(arrays[k])
    cat = {k: np.concatenate(v) for k, v in parts.items() if v}
    if cat["states"].shape[0] != meta["episodes"]:
        raise DatasetError(f"{path}: shards hold {cat['states'].shape[0]} episodes, meta.json "
                           f"says {meta['episodes']}")
    if param and (cat["context_index"].min() < 0
                  or cat["context_index"].max() >= meta["n_contexts"]):
        raise DatasetError(f"{path}: context_index out of range [0, {meta['n_contexts']})")
    return Dataset(env_id=meta["env_id"], obs=cat.get("obs"), actions=cat["actions"],
                   states=cat["states"], context_index=cat.get("context_index"),
                   context_images=ctx_images, context_params=ctx_params, meta=meta)


def _verify(f: Path, sha: str | None, verify: bool, meta: dict[str, Any], root: Path) -> None:
    if not f.exists():
        raise DatasetError(f"{f} is missing; {_resume_hint(meta, root)} (it recollects "
                           f"missing files)")
    if verify and (sha is None or _file_sha256(f) != sha):
        raise DatasetError(f"{f} does not match its sha256 in {META} (corrupted or modified); "
                           f"{_resume_hint(meta, root)}: it recollects files whose checksum "
                           f"fails")


def _check(a: np.ndarray | None, shape: tuple[int, ...], dtype: type, name: str,
           f: Path) -> None:
    if a is None:
        raise DatasetError(f"{f} has no array {name!r}")
    if a.shape != tuple(shape) or a.dtype != np.dtype(dtype):
        raise DatasetError(f"{f}: {name} is {a.dtype} {a.shape}, expected "
                           f"{np.dtype(dtype)} {tuple(shape)}")


# -- coverage -----------------------------------------------------------------------------
def coverage(dataset: Dataset, env: gym.Env | str | None = None, cells: int = 16
             ) -> CoverageResult:
    """Fraction of the free space's cells (``cells`` per side: 16 -> cells of 0.25 units)
    that the dataset's states visit. A cell counts as free when the block fits anywhere in
    it. Parameterised envs: per context, then the mean over contexts."""
    own = env is None or isinstance(env, str)
    e = gym.make(env or dataset.env_id, disable_env_checker=True) if own else env
    base = e.unwrapped
    try:
        if not hasattr(base, "free_space_mask"):
            raise DatasetError(f"coverage is defined for the planar envs only; for "
                               f"{dataset.env_id} see MetaworldEnv.object_motion")
        H = base.cfg.half_size
        pos = dataset.states[..., :2]  # (N, T+1, 2)

        def visited(xy: np.ndarray) -> np.ndarray:
            ij = np.clip(np.floor((xy.reshape(-1, 2) + H) / (2 * H) * cells).astype(int), 0,
                         cells - 1)
            v = np.zeros((cells, cells), bool)
            v[ij[:, 0], ij[:, 1]] = True
            return v

        if dataset.context_params is None:
            free = base.free_space_mask(None, cells)
            frac = float((visited(pos) & free).sum() / free.sum())
            return CoverageResult(frac, None, cells, int(pos.shape[0] * pos.shape[1]))
        per = np.zeros(dataset.n_contexts)
        for c in range(dataset.n_contexts):
            free = base.free_space_mask(dataset.context_params[c], cells)
            sel = dataset.context_index == c
            per[c] = (visited(pos[sel]) & free).sum() / free.sum() if sel.any() else np.nan
        return CoverageResult(float(np.nanmean(per)), per, cells,
                              int(pos.shape[0] * pos.shape[1]))
    finally:
        if own:
            e.close()


# -- command line -------------------------------------------------------------------------
def motion_summary(dataset: Dataset, threshold: float = 0.01) -> str:
    """``MetaworldEnv.object_motion`` of a Metaworld dataset's states, as one line per object:
    the fraction of episodes in which it moves more than ``threshold`` from its first
    recorded position and of transitions that move it more than 1 mm."""
    from envs import short_name
    from envs.metaworld_tasks import ENVS  # no simulator needed: the states are on disk

    cls = ENVS.get(short_name(dataset.env_id))
    if cls is None:
        raise DatasetError(f"motion is defined for the Metaworld datasets "
                           f"({', '.join(ENVS)}); {dataset.env_id} is not one")
    r = cls.object_motion(dataset.states, threshold)
    lines = [f"{dataset.env_id}: {r.episodes} episodes"]
    lines += [f"  {obj}: moved in {r.moved[obj]:.3f} of episodes (> {threshold * 100:g} cm), "
              f"{r.transitions[obj]:.3f} of transitions (> 1 mm)" for obj in r.moved]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m envs", description=__doc__.split(
        "\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="collect or resume a dataset")
    c.add_argument("env")
    c.add_argument("out")
    c.add_argument("--episodes", type=int)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--horizon", type=int)
    c.add_argument("--per-context", type=int)
    c.add_argument("--overwrite", action="store_true")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    v = sub.add_parser("coverage", help="free-space coverage of a dataset")
    v.add_argument("path")
    v.add_argument("--cells", type=int, default=16)
    m = sub.add_parser("motion", help="how often a Metaworld dataset moves its objects")
    m.add_argument("path")
    m.add_argument("--threshold", type=float, default=0.01, help="metres (default 1 cm)")
    i = sub.add_parser("info", help="print a dataset's meta.json summary")
    i.add_argument("path")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        return _run(args)
    except DatasetError as e:
        parser.exit(2, f"error: {e}\n")


def _run(args: argparse.Namespace) -> int:
    if args.cmd == "collect":
        r = collect(args.env, args.out, args.episodes, args.seed, not args.quiet,
                    horizon=args.horizon, per_context=args.per_context,
                    overwrite=args.overwrite)
        print(f"{r.env_id}: {r.episodes} episodes, {r.n_shards} shards ({r.shards_written} "
              f"written, {r.shards_skipped} kept), {r.bytes_on_disk / 1e6:.1f} MB, "
              f"{r.seconds:.1f} s -> {r.path}")
    elif args.cmd == "coverage":
        d = load_dataset(args.path, images=False)
        r = coverage(d, cells=args.cells)
        extra = ("" if r.per_context is None else
                 f" (mean of {len(r.per_context)} contexts, min {np.nanmin(r.per_context):.3f})")
        print(f"{d.env_id}: coverage {r.fraction:.3f} of free {args.cells}x{args.cells} cells"
              f"{extra}, {r.n_states} states")
    elif args.cmd == "motion":
        d = load_dataset(args.path, images=False)
        print(motion_summary(d, args.threshold))
    else:
        meta = json.loads((Path(args.path) / META).read_text())
        print(json.dumps({k: meta[k] for k in meta if k not in ("shards", "env_cfg")},
                         indent=1))
        print(f"shards complete: {len(meta['shards'])} of {meta['n_shards']}")
    return 0
