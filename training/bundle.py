"""The model bundle on disk, and loading it as a TrainedLatentModel.

A bundle is a directory::

    config.json        format, env id, the TrainCfg, shapes, sha256 of weights.pt
    weights.pt         state dicts of every module (torch.save)
    calibration.json   docs/METHOD.md section 3: d_avg, bounds, thresholds (the radii are
                       the planner's scales times d_avg)
    fingerprint.json   the training dataset's identity (env, seed, size, shard checksums)
    metrics/*.csv      per-step training metrics of every stage
    baselines/<kind>/  optional GCBC baselines trained beside it (``training.gcbc``)
    proposal/          optional learned action proposal (``training.proposal``), loaded
                       with the bundle as ``model.action_proposal``

``config.json`` is written last and atomically, so an interrupted write never leaves a
bundle that loads. Loading checks the checksum and the module shapes against the config.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from pathlib import Path

import numpy as np
import torch

from training.config import TrainCfg
from training.fit import atomic_torch_save
from training.models import (
    ContextAE,
    ContextGlimpse,
    CPCEncoder,
    DynamicsEnsemble,
    ImageNormaliser,
    Policy,
    TransitionDensity,
    VAEEncoder,
    encoder_channels,
)
from training.paths import MODELS_DIR as SHIPPED_MODELS_DIR
from training.runtime import ModelCalibration, NumpyEnsemble, NumpyMLP, TrainedLatentModel

__all__ = ["BUNDLE_FORMAT", "BundleError", "build_modules", "write_bundle", "load_bundle",
           "runtime_from_modules", "read_json_object", "seal_config", "check_sealed",
           "load_shipped", "SHIPPED_MODELS_DIR", "sha256_file", "write_json_atomic", "short_env",
           "same_env"]

log = logging.getLogger(__name__)

BUNDLE_FORMAT = "elast-bundle/1"
#: the files whose checksums config.json carries
BUNDLE_FILES = ("weights.pt", "calibration.json", "fingerprint.json")
#: the keys load_bundle reads from config.json
CONFIG_KEYS = ("format", "env_id", "train_cfg", "action_low", "action_high", "latent_dim",
               "has_context", "weights_sha256")


class BundleError(RuntimeError):
    """A bundle that is missing, incomplete, corrupt or for another environment."""


def build_modules(cfg: TrainCfg, *, action_dim: int, mean_image: np.ndarray,
                  context_mean_image: np.ndarray | None, step_mean: np.ndarray,
                  step_std: np.ndarray, pixel_std: float = 1.0,
                  context_pixel_std: float = 1.0) -> dict[str, torch.nn.Module]:
    """Every module of a bundle, freshly initialised from the config (seeded)."""
    torch.manual_seed(cfg.seed)
    has_ctx = context_mean_image is not None
    ctx_dim = cfg.context_ae.context_dim if has_ctx else 0
    in_ch = encoder_channels(has_ctx, cfg.encoder_context)
    d = cfg.encoder.latent_dim if cfg.encoder_kind == "cpc" else cfg.vae.latent_dim
    m: dict[str, torch.nn.Module] = {"normaliser": ImageNormaliser(mean_image, pixel_std)}
    if has_ctx:
        m["context_normaliser"] = ImageNormaliser(context_mean_image, context_pixel_std)
        m["context_ae"] = ContextAE(ctx_dim)
    if cfg.encoder_kind == "cpc":
        m["encoder"] = CPCEncoder(cfg.encoder, in_ch, action_dim, ctx_dim)
    elif cfg.encoder_kind in ("vae", "vae_dyn"):
        m["encoder"] = VAEEncoder(cfg.vae, in_ch, action_dim, ctx_dim)
    else:
        raise ValueError(f"unknown encoder_kind {cfg.encoder_kind!r}: use cpc, vae or vae_dyn")
    # the heads' context: the context vector, plus the context image's window at z
    head_ctx = ctx_dim
    if cfg.context_glimpse > 0:
        if not has_ctx:
            raise ValueError("context_glimpse needs a parameterised environment (a context "
                             "image); set it to 0 for this dataset")
        m["glimpse"] = ContextGlimpse(d, cfg.context_glimpse, cfg.glimpse_stride)
        head_ctx += m["glimpse"].n_features
    m["ensemble"] = DynamicsEnsemble(cfg.ensemble, d, action_dim, head_ctx, cfg.seed)
    m["density"] = TransitionDensity(cfg.density, d, head_ctx, step_mean, step_std)
    m["policy"] = Policy(cfg.policy, d, action_dim, head_ctx)
    return m


def runtime_from_modules(m: dict, cfg: TrainCfg, env_id: str, action_low, action_high,
                         calibration: ModelCalibration | None) -> TrainedLatentModel:
    for mod in m.values():
        mod.eval()
    return TrainedLatentModel(
        env_id=env_id, encoder=m["encoder"], normaliser=m["normaliser"],
        ensemble=NumpyEnsemble(m["ensemble"].net.numpy_layers()),
        density=NumpyMLP(m["density"].net.numpy_layers()),
        policy=NumpyMLP(m["policy"].net.numpy_layers()),
        step_mean=m["density"].step_mean.numpy(), noise_std=m["density"].noise_std.numpy(),
        action_low=action_low, action_high=action_high, calibration=calibration,
        context_ae=m.get("context_ae"), context_normaliser=m.get("context_normaliser"),
        encoder_kind=cfg.encoder_kind, encoder_context=cfg.encoder_context,
        glimpse=m.get("glimpse"))


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


def read_json_object(path: Path, what: str, keys: tuple[str, ...] = ()) -> dict:
    """``path`` as a JSON object holding ``keys``; a BundleError naming the file otherwise
    (missing, not JSON, not an object, a key missing)."""
    path = Path(path)
    if not path.exists():
        raise BundleError(f"{path} is missing: the {what} is incomplete; retrain it or copy "
                          "the whole directory again")
    try:
        obj = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise BundleError(f"{path} is not valid JSON ({e}); the {what} is damaged: retrain "
                          "it or restore the file") from None
    if not isinstance(obj, dict):
        raise BundleError(f"{path} holds a JSON {type(obj).__name__}, not an object; the "
                          f"{what} is damaged: retrain it or restore the file")
    missing = [k for k in keys if k not in obj]
    if missing:
        raise BundleError(f"{path} lacks {', '.join(map(repr, missing))}; the {what} is "
                          "damaged or was written by another version: retrain it")
    return obj


def _canonical_sha(obj: dict) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()


def seal_config(directory: Path, conf: dict, files: tuple[str, ...]) -> dict:
    """``conf`` with the sha256 of each of ``files`` (in ``directory``) in ``files_sha256``
    and of its own content in ``config_sha256``, so that an edited or swapped file, the
    config itself included, is refused on loading."""
    conf = {k: v for k, v in conf.items() if k != "config_sha256"}
    conf["files_sha256"] = {f: sha256_file(Path(directory) / f) for f in files}
    conf["config_sha256"] = _canonical_sha(conf)
    return conf


def check_sealed(directory: Path, conf: dict, what: str) -> None:
    """Refuse a config (and the files it lists) that changed since ``seal_config``. Configs
    written before sealing existed carry no ``config_sha256``: only their weights'
    checksum is checked (by the caller)."""
    directory = Path(directory)
    if "config_sha256" not in conf:
        log.warning("%s/config.json carries no checksums (written before they existed, or "
                    "the key was removed): its files are not checked; retrain to seal it",
                    directory)
        return
    body = {k: v for k, v in conf.items() if k != "config_sha256"}
    if _canonical_sha(body) != conf["config_sha256"]:
        raise BundleError(f"{directory}/config.json was edited after training (its checksum "
                          f"no longer matches); the {what} cannot be trusted: restore the "
                          "file or retrain")
    for name, sha in conf.get("files_sha256", {}).items():
        f = directory / name
        if not f.exists():
            raise BundleError(f"{f} is missing: the {what} is incomplete; retrain it or copy "
                              "the whole directory again")
        if sha256_file(f) != sha:
            raise BundleError(f"{f} does not match config.json (checksum): it was edited or "
                              f"comes from another run; restore it or retrain the {what}")


def write_bundle(out: Path, m: dict, cfg: TrainCfg, calib: ModelCalibration, *, env_id: str,
                 action_low, action_high, fingerprint: dict | None,
                 stage_seconds: dict | None = None, final_metrics: dict | None = None,
                 same_representation_as: list[str] | None = None) -> None:
    """Write a bundle; ``same_representation_as``: the weights sha256 of the bundles whose
    context AE and encoder this one reused (``--reuse-representation``): a baseline
    trained beside one of them reads the same latents from this one."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "config.json"
    if cfg_path.exists():
        cfg_path.unlink()  # the bundle reads as incomplete until rewritten below
    weights = out / "weights.pt"
    atomic_torch_save({k: v.state_dict() for k, v in m.items()}, weights)
    write_json_atomic(out / "calibration.json", calib.to_dict())
    write_json_atomic(out / "fingerprint.json", fingerprint or {})
    write_json_atomic(cfg_path, seal_config(out, {
        "format": BUNDLE_FORMAT, "env_id": env_id, "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "train_cfg": cfg.to_dict(), "action_low": np.asarray(action_low).tolist(),
        "action_high": np.asarray(action_high).tolist(),
        "latent_dim": int(calib.z_low.shape[0]),
        "has_context": "context_ae" in m, "modules": sorted(m),
        "weights_sha256": sha256_file(weights),
        "stage_seconds": stage_seconds or {}, "final_metrics": final_metrics or {},
        "same_representation_as": list(same_representation_as or []),
    }, BUNDLE_FILES))


def load_bundle(path: str | Path, env_id: str | None = None) -> TrainedLatentModel:
    """Load a bundle as a TrainedLatentModel; ``env_id`` (short or full) must match."""
    path = Path(path)
    cfg_path = path / "config.json"
    if not path.is_dir():
        raise BundleError(f"no model bundle at {path}: train one with `elast train ENV "
                          f"--data DIR --out {path}`")
    if not cfg_path.exists():
        hint = " (training was interrupted: rerun the same `elast train` to resume)" \
            if (path / ".work").exists() else ""
        raise BundleError(f"{path} is not a complete model bundle: config.json is missing{hint}")
    conf = read_json_object(cfg_path, "model bundle", CONFIG_KEYS)
    if conf.get("format") != BUNDLE_FORMAT:
        raise BundleError(f"{path}: bundle format {conf.get('format')!r}, this version reads "
                          f"{BUNDLE_FORMAT!r}; retrain the model")
    if env_id is not None and not same_env(conf["env_id"], env_id):
        raise BundleError(f"{path} is a model for {conf['env_id']}, not for {env_id}; pass "
                          "--model with a bundle trained on this environment")
    weights = path / "weights.pt"
    if not weights.exists() or sha256_file(weights) != conf["weights_sha256"]:
        raise BundleError(f"{path}/weights.pt is missing or does not match config.json "
                          "(checksum); the bundle is corrupt or was assembled from two runs")
    check_sealed(path, conf, "model bundle")
    try:
        cfg = TrainCfg.from_dict(conf["train_cfg"])
    except (TypeError, ValueError, AttributeError) as e:
        raise BundleError(f"{cfg_path}: its train_cfg does not match this version's TrainCfg "
                          f"({e}); retrain the model") from None
    cal_path = path / "calibration.json"
    cal = read_json_object(cal_path, "model bundle", (
        "d_avg", "z_low", "z_high", "log_density_thresholds", "variance_thresholds"))
    try:
        calib = ModelCalibration.from_dict(cal)
    except (TypeError, ValueError, AttributeError) as e:
        raise BundleError(f"{cal_path}: not a calibration ({e}); retrain the model or "
                          "restore the file") from None
    if calib.z_low.shape != (conf["latent_dim"],) or calib.z_high.shape != calib.z_low.shape:
        raise BundleError(f"{cal_path}: latent bounds of shape {calib.z_low.shape}, the model "
                          f"has {conf['latent_dim']} latent dimensions; restore the file")
    state = torch.load(weights, weights_only=True)
    d = conf["latent_dim"]
    img_shape = tuple(state["normaliser"]["mean"].shape)
    mean_image = np.zeros((img_shape[2], img_shape[3], img_shape[1]), np.float32)
    m = build_modules(cfg, action_dim=len(conf["action_low"]), mean_image=mean_image,
                      context_mean_image=mean_image if conf["has_context"] else None,
                      step_mean=np.zeros(d), step_std=np.ones(d))
    if sorted(m) != sorted(state):
        raise BundleError(f"{path}: weights.pt holds modules {sorted(state)} but the config "
                          f"builds {sorted(m)}")
    for name, mod in m.items():
        try:
            mod.load_state_dict(state[name])
        except RuntimeError as e:
            raise BundleError(f"{path}: the weights of {name!r} do not match config.json "
                              f"({str(e).splitlines()[0]}); retrain or use the matching "
                              "config") from e
    model = runtime_from_modules(m, cfg, conf["env_id"],
                                 np.asarray(conf["action_low"], np.float32),
                                 np.asarray(conf["action_high"], np.float32), calib)
    from training.proposal import load_proposal  # it imports this module
    try:
        proposal = load_proposal(path, conf)
    except BundleError as e:  # the model is fine; only ``learned`` sampling is refused
        log.warning("%s: its action proposal is not loaded: %s", path, e)
        return model.with_proposal(None, error=str(e))
    return model if proposal is None else model.with_proposal(proposal)


def load_shipped(env: str) -> TrainedLatentModel:
    """The shipped (seed-0, quick-profile) model of an environment: ``"BlockS"`` or
    ``"elast/BlockS-v0"`` -> the TrainedLatentModel of ``models/BlockS``."""
    short = short_env(env)
    path = SHIPPED_MODELS_DIR / short
    if not (path / "config.json").exists():
        have = sorted(p.name for p in SHIPPED_MODELS_DIR.glob("*") if (p / "config.json").exists()
                      and "_" not in p.name)
        raise BundleError(f"no model is shipped for {env!r} (looked in {path}); shipped: "
                          f"{have}; train one with `elast train {short} ...`")
    return load_bundle(path, env_id=short)


def short_env(env_id: str) -> str:
    """The stem of a bundle's environment id: 'elast/BlockS-v0' -> 'BlockS' (namespace and
    version dropped). For the repository's environments it is ``envs.short_name``; training
    does not import envs (docs/API.md: three packages, each usable on its own), and a
    bundle may be of an environment envs does not register, so the id is parsed here."""
    return env_id.split("/")[-1].rsplit("-v", 1)[0]


def same_env(a: str, b: str) -> bool:
    return short_env(a).lower() == short_env(b).lower()
