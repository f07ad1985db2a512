"""What every model trained beside a bundle shares: the GCBC baselines (``training.gcbc``)
and the action proposal (``training.proposal``).

A companion lives in a directory of its bundle, is trained on the bundle's own latents of
the same dataset, resumes from ``<dir>/.work`` after an interruption and writes its
``config.json`` last (sealed: every file's checksum), naming the parent bundle's weights so
that a companion of another encoder is refused at load.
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
    check_sealed,
    load_bundle,
    read_json_object,
    seal_config,
    sha256_file,
    short_env,
    write_json_atomic,
)
from training.data import TrainingData
from training.fit import FitResult, atomic_torch_save, prepare_work_dir
from training.runtime import TrainedLatentModel

__all__ = ["CompanionResult", "parent_bundle", "start_companion", "dataset_latents",
           "finish_companion", "read_companion", "read_baseline", "load_state", "cfg_from_dict"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CompanionResult:
    kind: str
    out_dir: Path
    seconds: float
    iterations: int
    #: the iteration an interrupted run resumed from (0 for a fresh run).
    resumed_from: int
    final_metrics: dict


def parent_bundle(bundle_dir: str | Path, data: TrainingData) -> tuple[TrainedLatentModel, str]:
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


def start_companion(out: Path, kind: str, what: str, cfg, seed: int, data: TrainingData,
                    parent_sha: str, overwrite: bool) -> Path:
    """Prepare ``out/.work`` (resuming a run of the same settings); refuses to replace a
    finished companion without ``overwrite``. ``what`` names it in messages."""
    if (out / "config.json").exists():
        if not overwrite:
            raise FileExistsError(f"{out} already holds a trained {what}; pass --overwrite "
                                  "to replace it")
        (out / "config.json").unlink()  # reads as incomplete until rewritten
    work = out / ".work"
    defaults = dataclasses.asdict(type(cfg)())

    def normalise(stored: dict) -> dict:
        # a run interrupted before a config field was added ran with the field's default
        return {**stored, "cfg": {**defaults, **stored["cfg"]}}

    prepare_work_dir(work, {"kind": kind, "cfg": dataclasses.asdict(cfg), "seed": seed,
                            "env_id": data.env_id, "fingerprint": data.fingerprint,
                            "parent_weights_sha256": parent_sha}, overwrite,
                     normalise=normalise)
    return work


def dataset_latents(model: TrainedLatentModel, data: TrainingData,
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


def finish_companion(out: Path, work: Path, net: torch.nn.Module, fmt: str, cfg, seed: int,
                     model: TrainedLatentModel, parent_sha: str, data: TrainingData,
                     r: FitResult, t0: float, *, half: bool = False,
                     **extra) -> CompanionResult:
    """Write the weights, the metrics and (last) the sealed config.json; drop the work dir.
    ``half``: store float weights as float16 (a big image model; loading casts them back)."""
    kind = r.stage
    weights = out / "weights.pt"
    state = net.state_dict()
    if half:
        state = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
    atomic_torch_save(state, weights)
    (out / "metrics").mkdir(exist_ok=True)
    for f in work.glob("*.csv"):
        shutil.copy(f, out / "metrics" / f.name)
    seconds = time.perf_counter() - t0 + r.earlier_seconds  # interrupted runs count too
    write_json_atomic(out / "config.json", seal_config(out, {
        "format": fmt, "kind": kind, "env_id": model.env_id,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"), "cfg": dataclasses.asdict(cfg),
        "seed": seed, "weights_sha256": sha256_file(weights),
        "parent_weights_sha256": parent_sha, "action_low": model.action_low.tolist(),
        "action_high": model.action_high.tolist(), "action_dim": data.action_dim,
        "has_context": data.has_context, **extra, "fingerprint": data.fingerprint or {},
        "seconds": seconds, "resumed_from": r.resumed_from, "final_metrics": r.final_metrics,
    }, ("weights.pt",)))
    shutil.rmtree(work)
    log.info("%s written to %s (%.0f s)", kind, out, seconds)
    return CompanionResult(kind, out, seconds, r.iterations, r.resumed_from, r.final_metrics)


def read_companion(out: Path, parent: dict, bundle_dir: Path, kind: str, fmt: str, what: str,
                   command: str, env_id: str | None = None) -> tuple[dict, dict]:
    """The checked config.json and weights of the companion in ``out`` of the bundle whose
    config is ``parent``: sealed, of format ``fmt`` and ``kind``, for ``env_id``, trained
    beside this bundle's representation. ``command`` (re)trains it, for the messages."""
    from training.bundle import same_env
    conf_path = out / "config.json"
    if not conf_path.exists():
        why = ("its training was interrupted: rerun the same command to resume it"
               if (out / ".work").exists() else "none was trained")
        raise BundleError(f"no {what} in {out} ({why}); train it with `{command}`")
    conf = read_json_object(conf_path, what, (
        "format", "kind", "env_id", "weights_sha256", "parent_weights_sha256", "action_low",
        "action_high"))
    check_sealed(out, conf, what)
    if conf.get("format") != fmt or conf.get("kind") != kind:
        raise BundleError(f"{conf_path}: {conf.get('format')!r} {conf.get('kind')!r}, this "
                          f"version reads {fmt!r} {kind!r}; retrain it with "
                          f"`{command} --overwrite`")
    if env_id is not None and not same_env(conf["env_id"], env_id):
        raise BundleError(f"{out} is a {what} for {conf['env_id']}, not for {env_id}; pass "
                          "--model with a bundle trained on this environment")
    weights = out / "weights.pt"
    if not weights.exists() or sha256_file(weights) != conf["weights_sha256"]:
        raise BundleError(f"{weights} is missing or does not match config.json (checksum); "
                          f"the {what} is corrupt: retrain it with `{command} --overwrite`")
    # a bundle retrained with --reuse-representation keeps the latents the companion saw
    same = {parent["weights_sha256"], *parent.get("same_representation_as", [])}
    if conf["parent_weights_sha256"] not in same:
        raise BundleError(
            f"the {what} in {out} was trained beside another model (bundle weights "
            f"{conf['parent_weights_sha256'][:12]}), not the one now at {bundle_dir} "
            f"({parent['weights_sha256'][:12]}); retrain it with `{command} --overwrite`")
    return conf, torch.load(weights, weights_only=True)


def read_baseline(bundle_dir: str | Path, kind: str, fmt: str, what: str,
                  env_id: str | None = None) -> tuple[Path, dict, dict]:
    """The directory, checked config.json and weights of the baseline ``kind`` stored
    beside the bundle at ``bundle_dir`` (``<bundle>/baselines/<kind>``; ``read_companion``'s
    checks), with the `elast train-baseline` command that (re)trains it in its messages."""
    bundle_dir = Path(bundle_dir)
    out = bundle_dir / "baselines" / kind
    parent_path = bundle_dir / "config.json"
    if not parent_path.exists():
        raise BundleError(f"no complete model bundle at {bundle_dir} (config.json is missing); "
                          f"the {what} is loaded from beside its bundle")
    parent = read_json_object(parent_path, "model bundle", ("env_id", "weights_sha256"))
    short = short_env(parent.get("env_id", "ENV"))
    command = (f"elast train-baseline {short} --data data/{short} --model {bundle_dir} "
               f"--kind {kind}")
    conf, state = read_companion(out, parent, bundle_dir, kind, fmt, what, command, env_id)
    return out, conf, state


def load_state(net: torch.nn.Module, state: dict, out: Path) -> None:
    try:
        net.load_state_dict(state)
    except RuntimeError as e:
        raise BundleError(f"{out}: weights.pt does not match config.json "
                          f"({str(e).splitlines()[0]}); retrain it") from e
    net.eval()


def cfg_from_dict(cls, d: dict):
    """A config dataclass from its ``asdict`` (JSON lists back to tuples)."""
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
