"""Goal-conditioned behavioural cloning: the CPC-GCBC and visual GCBC baselines.

CPC-GCBC (appendix C.3) regresses the data action a_t on [z_t, z_goal(, c)], the latents
of a trained bundle's encoder; visual GCBC (appendix C.7) regresses it on the current and
goal image through the Table 2 CNN. Goals are future frames of the same trajectory,
t_goal = t + k with k ~ U{1..T-t}. Each is stored beside its bundle::

    <bundle>/baselines/<kind>/   kind: gcbc or visual_gcbc
        config.json     format, kind, env id, config, seed, sha256 of weights.pt and the
                        parent bundle's weights_sha256 (a baseline of another encoder is
                        refused at load)
        weights.pt      the net's state dict
        metrics/*.csv   per-step training metrics

Training resumes from ``<kind>/.work`` after an interruption; ``config.json`` is written
last. Quick start::

    from training import load_bundle, load_goal_policy
    model = load_bundle("models/BlockS")
    pi = load_goal_policy("models/BlockS", "gcbc")
    a = pi.act(model.encode(images), model.encode(goal_images))    # (B, A) float32
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from training.bundle import (
    BundleError,
    _same_env,
    _sha256,
    _short_env,
    _write_json,
    check_sealed,
    load_bundle,
    read_json_object,
    seal_config,
)
from training.config import BASELINE_KINDS, GCBCCfg, VisualGCBCCfg
from training.data import TrainingData
from training.fit import FitResult, atomic_torch_save, fit, prepare_work_dir
from training.models import GCBCPolicy, VisualGCBCPolicy
from training.runtime import (
    NumpyMLP,
    TrainedLatentModel,
    _check_batch,
    _check_images,
    _check_out,
)

__all__ = ["BASELINE_FORMAT", "BaselineResult", "LatentGoalPolicy", "VisualGoalPolicy",
           "baseline_dir", "train_gcbc", "train_visual_gcbc", "load_goal_policy"]

log = logging.getLogger(__name__)

BASELINE_FORMAT = "elast-baseline/1"


@dataclass(frozen=True)
class BaselineResult:
    kind: str
    out_dir: Path
    seconds: float
    iterations: int
    #: the iteration an interrupted run resumed from (0 for a fresh run).
    resumed_from: int
    final_metrics: dict


def baseline_dir(bundle_dir: str | Path, kind: str) -> Path:
    """``<bundle>/baselines/<kind>``."""
    if kind not in BASELINE_KINDS:
        raise ValueError(f"unknown baseline kind {kind!r}; use one of {BASELINE_KINDS}")
    return Path(bundle_dir) / "baselines" / kind


# --- runtime ----------------------------------------------------------------------------
class _GoalPolicy:
    """What both baselines share: bounds, the context contract, the output checks."""

    kind: str

    def __init__(self, *, env_id: str, action_low: np.ndarray, action_high: np.ndarray,
                 has_context: bool):
        self.env_id = env_id
        self.action_low = np.asarray(action_low, np.float32)
        self.action_high = np.asarray(action_high, np.float32)
        self.action_dim = int(self.action_low.shape[0])
        self.has_context = has_context

    def _check_context(self, context, how: str) -> None:
        if self.has_context and context is None:
            raise BundleError(f"the {self.kind} baseline for {self.env_id} is conditioned on "
                              f"the context: pass {how}")
        if not self.has_context and context is not None:
            raise BundleError(f"the {self.kind} baseline for {self.env_id} takes no context; "
                              "pass None")

    def _clip(self, a: np.ndarray) -> np.ndarray:
        return _check_out(f"{self.kind} baseline", np.clip(
            a, self.action_low, self.action_high).astype(np.float32))


class LatentGoalPolicy(_GoalPolicy):
    """CPC-GCBC behind one verb, a numpy forward pass. Build it with ``load_goal_policy``."""

    kind = "gcbc"

    def __init__(self, net: NumpyMLP, *, latent_dim: int, context_dim: int, **kw):
        super().__init__(has_context=context_dim > 0, **kw)
        self._net = net
        self.latent_dim, self.context_dim = latent_dim, context_dim

    def act(self, z: np.ndarray, z_goal: np.ndarray,
            context: np.ndarray | None = None) -> np.ndarray:
        """z, z_goal: (B, D) float32 bundle latents; context: (B, C) context vectors
        (``model.bind_context(img).context_vector``) for a parameterised environment, else
        None -> (B, A) float32 actions clipped to the action bounds."""
        z = _check_batch("z", z, self.latent_dim)
        z_goal = _check_batch("z_goal", z_goal, self.latent_dim)
        self._check_context(context, f"context (B, {self.context_dim}): the bound model's "
                                     "context_vector for each row")
        parts = [z, z_goal]
        if context is not None:
            parts.append(_check_batch("context", context, self.context_dim))
        if len({len(p) for p in parts}) != 1:
            raise ValueError(f"batch sizes differ: {[len(p) for p in parts]}")
        return self._clip(self._net(np.concatenate(parts, axis=1)))


class VisualGoalPolicy(_GoalPolicy):
    """Visual GCBC behind one verb (the torch CNN). Build it with ``load_goal_policy``."""

    kind = "visual_gcbc"

    def __init__(self, net: VisualGCBCPolicy, **kw):
        super().__init__(has_context=net.has_context, **kw)
        self._net = net.eval()

    def act(self, images: np.ndarray, goal_images: np.ndarray,
            context_images: np.ndarray | None = None, batch_size: int = 256) -> np.ndarray:
        """images, goal_images, context_images: (B, 64, 64, 3) uint8 (context images for a
        parameterised environment only) -> (B, A) float32 actions clipped to the bounds."""
        imgs = [_check_images(images, "images"), _check_images(goal_images, "goal_images")]
        self._check_context(context_images, "context_images (B, 64, 64, 3) uint8: the scene "
                                            "without the agent")
        if context_images is not None:
            imgs.append(_check_images(context_images, "context_images"))
        if len({len(x) for x in imgs}) != 1:
            raise ValueError(f"batch sizes differ: {[len(x) for x in imgs]}")
        out = [np.zeros((0, self.action_dim), np.float32)]
        with torch.no_grad():
            for i in range(0, len(imgs[0]), batch_size):
                out.append(self._net(*(torch.from_numpy(x[i:i + batch_size])
                                       for x in imgs)).numpy())
        return self._clip(np.concatenate(out))


# --- training ---------------------------------------------------------------------------
def train_gcbc(data: TrainingData, bundle_dir: str | Path, cfg: GCBCCfg, *, seed: int = 0,
               progress: bool = True, overwrite: bool = False,
               threads: int | None = None) -> BaselineResult:
    """Train CPC-GCBC on the latents of the bundle at ``bundle_dir`` (appendix C.3) and
    save it to ``<bundle>/baselines/gcbc``; resumes an interrupted run."""
    t0 = time.perf_counter()
    model, parent_sha = _parent(bundle_dir, data)
    out, work = _start(bundle_dir, "gcbc", cfg, seed, data, parent_sha, overwrite, threads)
    z_all, c_ep = _latents(model, data, work)
    torch.manual_seed(seed)
    net = GCBCPolicy(cfg, model.latent_dim, data.action_dim,
                     0 if c_ep is None else c_ep.shape[1])
    z, a = torch.from_numpy(z_all), torch.from_numpy(data.actions)
    c = None if c_ep is None else torch.from_numpy(c_ep)

    def step(it):
        ep, t, tg = data.sample_goals(cfg.batch_size)
        return net.loss(z[ep, t], z[ep, tg], a[ep, t], None if c is None else c[ep])
    r = fit("gcbc", net, step, cfg.iterations, cfg.lr, work, progress=progress)
    return _finish(out, work, net, cfg, seed, model, parent_sha, data, r, t0,
                   latent_dim=model.latent_dim, context_dim=0 if c is None else c.shape[1])


def train_visual_gcbc(data: TrainingData, bundle_dir: str | Path, cfg: VisualGCBCCfg, *,
                      seed: int = 0, progress: bool = True, overwrite: bool = False,
                      threads: int | None = None) -> BaselineResult:
    """Train visual GCBC on the images (appendix C.7) and save it to
    ``<bundle>/baselines/visual_gcbc``; resumes an interrupted run. The bundle supplies
    the action bounds and the identity the baseline is stored under."""
    t0 = time.perf_counter()
    model, parent_sha = _parent(bundle_dir, data)
    out, work = _start(bundle_dir, "visual_gcbc", cfg, seed, data, parent_sha, overwrite,
                       threads)
    torch.manual_seed(seed)
    mean = data.mean_image()
    net = VisualGCBCPolicy(data.action_dim, mean, data.pixel_std(mean),
                           data.mean_context_image(), data.context_pixel_std())
    net = net.to(memory_format=torch.channels_last)
    a = torch.from_numpy(data.actions)

    def step(it):
        ep, t, tg = data.sample_goals(cfg.batch_size)
        ctx = data.context_of(ep)
        return net.loss(torch.from_numpy(data.obs[ep, t]), torch.from_numpy(data.obs[ep, tg]),
                        a[ep, t], None if ctx is None else torch.from_numpy(ctx))
    r = fit("visual_gcbc", net, step, cfg.iterations, cfg.lr, work, progress=progress)
    return _finish(out, work, net, cfg, seed, model, parent_sha, data, r, t0)


def _parent(bundle_dir: str | Path, data: TrainingData) -> tuple[TrainedLatentModel, str]:
    """The bundle (checked against the data) and its weights' sha256."""
    model = load_bundle(bundle_dir, env_id=data.env_id or None)
    if model.action_dim != data.action_dim:
        raise BundleError(f"{bundle_dir} has {model.action_dim}-d actions but the dataset "
                          f"{data.action_dim}-d; pass the bundle trained on this dataset")
    if model.has_context != data.has_context:
        have = "a context" if model.has_context else "no context"
        raise BundleError(f"{bundle_dir} is a model with {have} but the dataset "
                          f"{'has' if data.has_context else 'has no'} context images; pass the "
                          "bundle trained on this dataset")
    conf = json.loads((Path(bundle_dir) / "config.json").read_text())
    return model, conf["weights_sha256"]


def _start(bundle_dir, kind: str, cfg, seed: int, data: TrainingData, parent_sha: str,
           overwrite: bool, threads: int | None) -> tuple[Path, Path]:
    out = baseline_dir(bundle_dir, kind)
    if (out / "config.json").exists():
        if not overwrite:
            raise FileExistsError(f"{out} already holds a trained {kind} baseline; pass "
                                  "--overwrite to replace it")
        (out / "config.json").unlink()  # reads as incomplete until rewritten
    if threads:
        torch.set_num_threads(threads)
    work = out / ".work"
    prepare_work_dir(work, {"kind": kind, "cfg": dataclasses.asdict(cfg), "seed": seed,
                            "env_id": data.env_id, "fingerprint": data.fingerprint,
                            "parent_weights_sha256": parent_sha}, overwrite)
    return out, work


def _latents(model: TrainedLatentModel, data: TrainingData,
             work: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, T+1, D) latents of every frame and (N, C) context vectors of every episode (or
    None), through the bundle's own encode; cached in ``work`` for a resumed run."""
    path = work / "latents.npz"
    if path.exists():
        f = np.load(path)
        return f["z"], (f["c"] if "c" in f else None)
    n, t1 = data.obs.shape[:2]
    frames = data.obs.reshape(n * t1, *data.obs.shape[2:])
    if not data.has_context:
        z, c = model.encode(frames).reshape(n, t1, -1), None
    else:
        z, c = np.empty((n, t1, model.latent_dim), np.float32), None
        for ci in np.unique(data.context_index):
            eps = np.flatnonzero(data.context_index == ci)
            bound = model.bind_context(data.context_images[ci])
            z[eps] = bound.encode(data.obs[eps].reshape(-1, *data.obs.shape[2:])).reshape(
                len(eps), t1, -1)
            v = bound.context_vector
            if c is None:
                c = np.empty((n, len(v)), np.float32)
            c[eps] = v
    tmp = work / "latents.tmp.npz"
    with open(tmp, "wb") as f:
        np.savez(f, z=z, **({} if c is None else {"c": c}))
    tmp.replace(path)
    return z, c


def _finish(out: Path, work: Path, net: torch.nn.Module, cfg, seed: int,
            model: TrainedLatentModel, parent_sha: str, data: TrainingData, r: FitResult,
            t0: float, **shapes) -> BaselineResult:
    kind = r.stage
    weights = out / "weights.pt"
    atomic_torch_save(net.state_dict(), weights)
    (out / "metrics").mkdir(exist_ok=True)
    for f in work.glob("*.csv"):
        shutil.copy(f, out / "metrics" / f.name)
    seconds = time.perf_counter() - t0 + r.earlier_seconds  # interrupted runs count too
    _write_json(out / "config.json", seal_config(out, {
        "format": BASELINE_FORMAT, "kind": kind, "env_id": model.env_id,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"), "cfg": dataclasses.asdict(cfg),
        "seed": seed, "weights_sha256": _sha256(weights),
        "parent_weights_sha256": parent_sha, "action_low": model.action_low.tolist(),
        "action_high": model.action_high.tolist(), "action_dim": data.action_dim,
        "has_context": data.has_context, **shapes, "fingerprint": data.fingerprint or {},
        "seconds": seconds, "resumed_from": r.resumed_from, "final_metrics": r.final_metrics,
    }, ("weights.pt",)))
    shutil.rmtree(work)
    log.info("%s baseline written to %s (%.0f s)", kind, out, seconds)
    return BaselineResult(kind, out, seconds, r.iterations, r.resumed_from, r.final_metrics)


# --- loading ----------------------------------------------------------------------------
def load_goal_policy(bundle_dir: str | Path, kind: str,
                     env_id: str | None = None) -> LatentGoalPolicy | VisualGoalPolicy:
    """The ``kind`` ("gcbc" or "visual_gcbc") baseline stored beside the bundle at
    ``bundle_dir``; refuses one trained on another bundle, or for another ``env_id``."""
    bundle_dir = Path(bundle_dir)
    out = baseline_dir(bundle_dir, kind)
    parent_path = bundle_dir / "config.json"
    if not parent_path.exists():
        raise BundleError(f"no complete model bundle at {bundle_dir} (config.json is missing); "
                          "a baseline is loaded from beside its bundle")
    parent = read_json_object(parent_path, "model bundle", ("env_id", "weights_sha256"))
    short = _short_env(parent.get("env_id", "ENV"))
    command = (f"elast train-baseline {short} --data data/{short} --model {bundle_dir} "
               f"--kind {kind}")
    conf_path = out / "config.json"
    if not conf_path.exists():
        why = ("its training was interrupted: rerun the same command to resume it"
               if (out / ".work").exists() else "none was trained")
        raise BundleError(f"no {kind} baseline in {out} ({why}); train it with `{command}`")
    conf = read_json_object(conf_path, f"{kind} baseline", (
        "format", "kind", "env_id", "weights_sha256", "parent_weights_sha256", "action_low",
        "action_high"))
    check_sealed(out, conf, f"{kind} baseline")
    if conf.get("format") != BASELINE_FORMAT or conf.get("kind") != kind:
        raise BundleError(f"{conf_path}: {conf.get('format')!r} {conf.get('kind')!r}, this "
                          f"version reads {BASELINE_FORMAT!r} {kind!r}; retrain it with "
                          f"`{command} --overwrite`")
    if env_id is not None and not _same_env(conf["env_id"], env_id):
        raise BundleError(f"{out} is a baseline for {conf['env_id']}, not for {env_id}; pass "
                          "--model with a bundle trained on this environment")
    weights = out / "weights.pt"
    if not weights.exists() or _sha256(weights) != conf["weights_sha256"]:
        raise BundleError(f"{weights} is missing or does not match config.json (checksum); "
                          f"the baseline is corrupt: retrain it with `{command} --overwrite`")
    # a bundle retrained with --reuse-representation keeps the latents the baseline saw
    same = {parent["weights_sha256"], *parent.get("same_representation_as", [])}
    if conf["parent_weights_sha256"] not in same:
        raise BundleError(
            f"the {kind} baseline in {out} was trained beside another model (bundle weights "
            f"{conf['parent_weights_sha256'][:12]}), not the one now at {bundle_dir} "
            f"({parent['weights_sha256'][:12]}); retrain it with `{command} --overwrite`")
    state = torch.load(weights, weights_only=True)
    kw = dict(env_id=conf["env_id"], action_low=np.asarray(conf["action_low"], np.float32),
              action_high=np.asarray(conf["action_high"], np.float32))
    if kind == "gcbc":
        cfg = _cfg_from_dict(GCBCCfg, conf["cfg"])
        net = GCBCPolicy(cfg, conf["latent_dim"], conf["action_dim"], conf["context_dim"])
        _load_state(net, state, out)
        return LatentGoalPolicy(NumpyMLP(net.net.numpy_layers()),
                                latent_dim=conf["latent_dim"],
                                context_dim=conf["context_dim"], **kw)
    h, w, ch = (state["normaliser.mean"].shape[i] for i in (2, 3, 1))
    blank = np.zeros((h, w, ch), np.float32)
    net = VisualGCBCPolicy(conf["action_dim"], blank,
                           context_mean_image=blank if conf["has_context"] else None)
    _load_state(net, state, out)
    return VisualGoalPolicy(net, **kw)


def _load_state(net: torch.nn.Module, state: dict, out: Path) -> None:
    try:
        net.load_state_dict(state)
    except RuntimeError as e:
        raise BundleError(f"{out}: weights.pt does not match config.json "
                          f"({str(e).splitlines()[0]}); retrain the baseline") from e
    net.eval()


def _cfg_from_dict(cls, d: dict):
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
