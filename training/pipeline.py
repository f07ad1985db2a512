"""Train every model an environment needs, calibrate, and write the bundle.

Stages (each resumable from ``OUT/.work``): context autoencoder (parameterised envs),
encoder (CPC, or a beta-VAE ablation), latents of the whole dataset, dynamics ensemble,
NCE density, policy, calibration. ``config.json`` is written last: a bundle without it is
incomplete and refuses to load.
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from training.bundle import (
    BundleError,
    build_modules,
    check_sealed,
    read_json_object,
    runtime_from_modules,
    sha256_file,
    write_bundle,
)
from training.config import TrainCfg
from training.data import TrainingData
from training.fit import atomic_torch_save, fit, prepare_work_dir
from training.models import encoder_input
from training.runtime import ModelCalibration, TrainedLatentModel

__all__ = ["TrainResult", "train", "encode_dataset", "calibrate"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainResult:
    out_dir: Path
    seconds: float
    stage_seconds: dict[str, float]
    final_metrics: dict[str, dict]
    calibration: ModelCalibration


def _seed_all(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)


def _u8(imgs: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(imgs))


def _images(norm, imgs: np.ndarray) -> torch.Tensor:
    return norm(_u8(imgs))


def bundle_fingerprint(data: TrainingData) -> dict:
    """What a bundle's fingerprint.json records of its dataset: its identity and the
    environment settings it was collected with (``env_cfg``; elast_cli refuses to plan
    with a model of other settings)."""
    fp = dict(data.fingerprint or {})
    if data.env_cfg is not None:
        fp["env_cfg"] = data.env_cfg
    return fp


def normalise_stamp(stamp: dict) -> dict:
    """A stored ``.work/train_cfg.json`` stamp in the current form: its config through
    ``TrainCfg.from_dict``, so a field added since it was written reads as its default."""
    return stamp | {"cfg": TrainCfg.from_dict(stamp["cfg"]).to_dict()}


def encode_dataset(encoder, norm, data: TrainingData, ctx_norm=None,
                   batch_size: int = 512, encoder_context: str = "concat") -> np.ndarray:
    """Latents of every frame: (N, T+1, D) float32 (``encoder_context``: TrainCfg's)."""
    n, t1 = data.obs.shape[:2]
    flat = data.obs.reshape(n * t1, *data.obs.shape[2:])
    ctx_of_frame = None
    if data.has_context:
        ctx_of_frame = np.repeat(data.context_index, t1)
    out = []
    with torch.no_grad():
        for i in range(0, len(flat), batch_size):
            ctx = None if ctx_of_frame is None else _u8(
                data.context_images[ctx_of_frame[i:i + batch_size]])
            x = encoder_input(norm, _u8(flat[i:i + batch_size]), ctx_norm, ctx, encoder_context)
            out.append(encoder(x).numpy())
    return np.concatenate(out).reshape(n, t1, -1).astype(np.float32)


def calibrate(model: TrainedLatentModel, z: np.ndarray, a: np.ndarray, z_next: np.ndarray,
              cfg: TrainCfg, z_all: np.ndarray, batch: int = 4096) -> ModelCalibration:
    """docs/METHOD.md section 3 on the data transitions (z -> z_next under a)."""
    logd, var = [], []
    for i in range(0, len(z), batch):
        logd.append(model.log_density(z[i:i + batch], z_next[i:i + batch]))
        var.append(model.predictive_variance(z[i:i + batch], a[i:i + batch]))
    return _calibration(z, z_next, np.concatenate(logd), np.concatenate(var), cfg, z_all)


def _calibration(z, z_next, logd, var, cfg: TrainCfg, z_all: np.ndarray) -> ModelCalibration:
    """The calibration record from the scores of the data transitions z -> z_next."""
    lo, hi = z_all.min(0), z_all.max(0)
    margin = cfg.bounds_margin * (hi - lo)
    return ModelCalibration(
        d_avg=float(np.linalg.norm(z_next - z, axis=1).mean()),
        z_low=(lo - margin).astype(np.float32), z_high=(hi + margin).astype(np.float32),
        log_density_thresholds={int(t): float(np.percentile(logd, t)) for t in cfg.tau_t_values},
        variance_thresholds={int(t): float(np.percentile(var, t)) for t in cfg.tau_e_values},
    )


#: the TrainCfg fields that decide the representation (context AE and encoder)
REPRESENTATION_FIELDS = ("seed", "encoder_kind", "use_context_ae", "encoder_context",
                         "encoder", "vae", "context_ae")


def train(data: TrainingData, out_dir: str | Path, cfg: TrainCfg, *, progress: bool = True,
          overwrite: bool = False, threads: int | None = None,
          reuse_representation: str | Path | None = None) -> TrainResult:
    """Train, calibrate and save a bundle to ``out_dir``; resumes an interrupted run.

    ``reuse_representation``: a bundle trained on the same dataset with the same
    representation config (``REPRESENTATION_FIELDS``) whose context AE and encoder are
    taken as trained, so only the latents, dynamics, density and policy are (re)made: what
    changing a head's config needs, without the encoder's training time.
    """
    out = Path(out_dir)
    if (out / "config.json").exists() and not overwrite:
        raise FileExistsError(f"{out} already holds a trained bundle; pass --overwrite to "
                              "replace it")
    if threads:
        torch.set_num_threads(threads)
    work = out / ".work"
    stamp = {"cfg": cfg.to_dict(), "env_id": data.env_id, "fingerprint": data.fingerprint}
    reused = None
    if reuse_representation is not None:
        reused = _reusable(Path(reuse_representation), cfg, data, work)
        stamp["reuse_representation"] = reused["weights_sha256"]
    prepare_work_dir(work, stamp, overwrite, normalise=normalise_stamp, resume_same=True)
    if reused is not None and not (work / REUSED_FILE).exists():
        # the run's own copy: an in-place retrain (--out = the reused bundle) interrupted
        # while the bundle is rewritten still finds the representation here
        atomic_torch_save({k: v for k, v in reused.items() if k != "src"}, work / REUSED_FILE)
    _seed_all(cfg.seed)
    t_start = time.perf_counter()
    times: dict[str, float] = {}
    finals: dict[str, dict] = {}
    mean_img = data.mean_image()
    m = build_modules(cfg, action_dim=data.action_dim, mean_image=mean_img,
                      context_mean_image=data.mean_context_image(),
                      step_mean=np.zeros(cfg.encoder.latent_dim),
                      step_std=np.ones(cfg.encoder.latent_dim),
                      pixel_std=data.pixel_std(mean_img),
                      context_pixel_std=data.context_pixel_std())
    norm, ctx_norm = m["normaliser"], m.get("context_normaliser")
    if reused is not None:
        _seed_reused_stages(reused, m, cfg, work)

    earlier = [0.0]  # seconds of interrupted runs, so the recorded total counts them

    def run(stage, module, step, iters, lr):
        r = fit(stage, module, step, iters, lr, work, progress=progress)
        times[stage], finals[stage] = r.seconds, r.final_metrics
        earlier[0] += r.earlier_seconds
        return r

    # --- context autoencoder -------------------------------------------------------
    ctx_vec_of_ep = None
    if data.has_context:
        ae, acfg = m["context_ae"], cfg.context_ae

        def ae_step(it):
            idx = torch.randint(0, len(data.context_images), (acfg.batch_size,)).numpy()
            return ae.loss(_images(ctx_norm, data.context_images[idx]))
        run("context_ae", ae, ae_step, acfg.iterations, acfg.lr)
        with torch.no_grad():
            ctx_vecs = torch.cat([ae(_images(ctx_norm, data.context_images[i:i + 256]))
                                  for i in range(0, len(data.context_images), 256)])
        ctx_vec_of_ep = ctx_vecs[torch.as_tensor(data.context_index)]

    # --- encoder ---------------------------------------------------------------------
    enc = m["encoder"].to(memory_format=torch.channels_last)
    ecfg = cfg.encoder if cfg.encoder_kind == "cpc" else cfg.vae
    k = cfg.encoder.k if cfg.encoder_kind == "cpc" else 1
    cpb = cfg.encoder.contexts_per_batch if data.has_context else 1
    bs = ecfg.batch_size if cpb == 1 else max(1, ecfg.batch_size // cpb)

    def enc_step(it):
        ep, t, groups = data.sample_windows(bs, k, cpb)
        imgs, acts = data.windows(ep, t, k)
        c = ctx = None
        if data.has_context:
            ctx = _u8(np.repeat(data.context_of(ep), k + 1, axis=0))
            c = ctx_vec_of_ep[torch.as_tensor(ep)]
        x = encoder_input(norm, _u8(imgs.reshape(-1, *imgs.shape[2:])), ctx_norm, ctx,
                          cfg.encoder_context)
        ramp = cfg.encoder.k_h_ramp
        k_h = cfg.encoder.k_h * min(1.0, it / ramp) if ramp > 0 else cfg.encoder.k_h
        g = None if groups is None else torch.as_tensor(groups)
        return enc.loss(x, torch.from_numpy(acts), k_h, g, c)
    run("encoder", enc, enc_step, ecfg.iterations, ecfg.lr)
    enc.eval()
    if reused is not None:  # the reused stages' own record, not this run's empty one
        finals.update(reused.get("final_metrics", {}))

    # --- latents ---------------------------------------------------------------------
    lat_path = work / "latents.npy"
    if lat_path.exists():
        z_all = np.load(lat_path)
    else:
        t0 = time.perf_counter()
        z_all = encode_dataset(enc, norm, data, ctx_norm, encoder_context=cfg.encoder_context)
        np.save(work / "latents.tmp.npy", z_all)
        os.replace(work / "latents.tmp.npy", lat_path)
        times["encode_dataset"] = time.perf_counter() - t0
    if float(z_all.std(axis=(0, 1)).mean()) < 1e-3:
        raise FloatingPointError(
            "the encoder collapsed: all latents are (nearly) equal. Check the data varies, "
            "or raise encoder k_h_ramp / lower the learning rate, then retrain with --overwrite")
    n, t1, d = z_all.shape
    z = torch.from_numpy(z_all[:, :-1].reshape(-1, d))
    zn = torch.from_numpy(z_all[:, 1:].reshape(-1, d))
    a = torch.from_numpy(data.actions.reshape(-1, data.action_dim))
    c_tr = None
    if ctx_vec_of_ep is not None:
        c_tr = ctx_vec_of_ep.repeat_interleave(t1 - 1, 0)
    steps = (zn - z).numpy()
    if "glimpse" in m:
        g_tr, finals["glimpse"] = _glimpse_features(m["glimpse"], data, z_all,
                                                    cfg.encoder_context)
        c_tr = torch.cat([c_tr, torch.from_numpy(g_tr)], 1)

    # --- dynamics ensemble ----------------------------------------------------------
    ens, ncfg = m["ensemble"], cfg.ensemble
    inp_all = torch.cat([z, a] if c_tr is None else [z, a, c_tr], 1)

    def ens_step(it):
        idx = torch.randint(0, len(z), (ncfg.n_members, ncfg.batch_size))
        return ens.loss(inp_all[idx], zn[idx])
    run("ensemble", ens, ens_step, ncfg.iterations, ncfg.lr)

    # --- density ----------------------------------------------------------------------
    den, dcfg = m["density"], cfg.density
    den.step_mean.copy_(torch.from_numpy(steps.mean(0)))
    den.noise_std.copy_(torch.from_numpy(steps.std(0) * dcfg.noise_scale + 1e-6))

    def den_step(it):
        idx = torch.randint(0, len(z), (dcfg.batch_size,))
        return den.loss(z[idx], zn[idx], None if c_tr is None else c_tr[idx])
    run("density", den, den_step, dcfg.iterations, dcfg.lr)

    # --- policy -----------------------------------------------------------------------
    pol, pcfg = m["policy"], cfg.policy

    def pol_step(it):
        idx = torch.randint(0, len(z), (pcfg.batch_size,))
        return pol.loss(z[idx], zn[idx], a[idx], None if c_tr is None else c_tr[idx])
    run("policy", pol, pol_step, pcfg.iterations, pcfg.lr)

    # --- calibration and bundle --------------------------------------------------------
    action_low = np.full(data.action_dim, -1.0, np.float32)
    action_high = np.full(data.action_dim, 1.0, np.float32)
    if data.fingerprint and "action_low" in data.fingerprint:
        action_low = np.asarray(data.fingerprint["action_low"], np.float32)
        action_high = np.asarray(data.fingerprint["action_high"], np.float32)
    model = runtime_from_modules(m, cfg, data.env_id, action_low, action_high, None)
    if data.has_context:
        # calibrate each transition under its own context vector
        cal_parts = []
        for ci in np.unique(data.context_index):
            eps = np.flatnonzero(data.context_index == ci)
            mc = model._replace(context_vector=ctx_vecs[ci].numpy(),
                                context_image=data.context_images[ci])
            zz = z_all[eps]
            cal_parts.append((mc, zz[:, :-1].reshape(-1, d),
                              data.actions[eps].reshape(-1, data.action_dim),
                              zz[:, 1:].reshape(-1, d)))
        calib = _calibrate_contexts(cal_parts, cfg, z_all.reshape(-1, d))
    else:
        calib = calibrate(model, z.numpy(), a.numpy(), zn.numpy(), cfg, z_all.reshape(-1, d))
    model.calibration = calib
    times["total"] = time.perf_counter() - t_start + earlier[0]
    write_bundle(out, m, cfg, calib, env_id=data.env_id, action_low=action_low,
                 action_high=action_high, fingerprint=bundle_fingerprint(data),
                 stage_seconds=times, final_metrics=finals,
                 same_representation_as=None if reused is None else reused["lineage"])
    for f in work.glob("*.csv"):
        (out / "metrics").mkdir(exist_ok=True)
        shutil.copy(f, out / "metrics" / f.name)
    shutil.rmtree(work)
    log.info("bundle written to %s (%.0f s)", out, times["total"])
    return TrainResult(out, times["total"], times, finals, calib)


#: an interrupted run's copy of the representation it reuses (in ``OUT/.work``)
REUSED_FILE = "reused_representation.pt"


def _reusable(src: Path, cfg: TrainCfg, data: TrainingData, work: Path) -> dict:
    """What ``--reuse-representation src`` takes for ``cfg`` on ``data``: src's weights'
    sha256 and lineage, its state dicts, its final metrics. A clear error when src cannot
    be reused. An interrupted run's own copy stands in for src when src is incomplete (an
    in-place retrain stopped while rewriting it)."""
    conf_path = src / "config.json"
    if not conf_path.exists():
        copy = work / REUSED_FILE
        if not copy.exists():
            raise BundleError(f"--reuse-representation {src}: no complete bundle there")
        saved = torch.load(copy, weights_only=True)
        _same_representation(src, saved["representation"], cfg)
        return {**saved, "src": src}
    conf = read_json_object(conf_path, "model bundle", ("train_cfg", "env_id", "weights_sha256"))
    check_sealed(src, conf, "model bundle")
    theirs = TrainCfg.from_dict(conf["train_cfg"]).to_dict()
    representation = {k: theirs.get(k) for k in REPRESENTATION_FIELDS}
    _same_representation(src, representation, cfg)
    fp_path = src / "fingerprint.json"
    fp = read_json_object(fp_path, "model bundle") if fp_path.exists() else {}
    theirs = dict(fp or {})
    their_env = theirs.pop("env_cfg", None)  # absent in bundles from before it was recorded
    if ((theirs or None) != (data.fingerprint or None) or conf["env_id"] != data.env_id
            or (their_env is not None and data.env_cfg is not None
                and their_env != data.env_cfg)):
        raise BundleError(f"--reuse-representation {src}: it was trained on another dataset "
                          f"({conf['env_id']}); pass a bundle of this dataset")
    if sha256_file(src / "weights.pt") != conf["weights_sha256"]:
        raise BundleError(f"--reuse-representation {src}: weights.pt does not match its "
                          "config.json (checksum)")
    state = torch.load(src / "weights.pt", weights_only=True)
    keep = ("normaliser", "context_normaliser", "context_ae", "encoder")
    lineage = [*conf.get("same_representation_as", []), conf["weights_sha256"]]
    finals = conf.get("final_metrics", {})
    return {"weights_sha256": conf["weights_sha256"], "representation": representation,
            "state": {k: v for k, v in state.items() if k in keep}, "src": src,
            "lineage": list(dict.fromkeys(lineage)),
            "final_metrics": {k: finals[k] for k in ("context_ae", "encoder") if k in finals}}


def _same_representation(src: Path, representation: dict, cfg: TrainCfg) -> None:
    """Refuse a reused representation trained with other ``REPRESENTATION_FIELDS``."""
    ours = cfg.to_dict()
    diff = [k for k in REPRESENTATION_FIELDS if representation.get(k) != ours.get(k)]
    if diff:
        raise BundleError(f"--reuse-representation {src}: its {', '.join(diff)} differ from "
                          "this run's config, so its encoder is not the one this run would "
                          "train; train without it")


def _seed_reused_stages(reused: dict, m: dict, cfg: TrainCfg, work: Path) -> None:
    """Write the reused context AE and encoder as finished checkpoints of this run (its
    metrics logs with them), so ``fit`` skips those stages."""
    iters = {"context_ae": cfg.context_ae.iterations,
             "encoder": cfg.encoder.iterations if cfg.encoder_kind == "cpc" else cfg.vae.iterations}
    for stage, n_it in iters.items():
        if stage not in m or (work / f"{stage}.ckpt").exists():
            continue
        m[stage].load_state_dict(reused["state"][stage])
        opt = torch.optim.Adam(m[stage].parameters())
        atomic_torch_save({"module": m[stage].state_dict(), "opt": opt.state_dict(),
                           "torch_rng": torch.get_rng_state(), "it": n_it},
                          work / f"{stage}.ckpt")
        log_src = reused["src"] / "metrics" / f"{stage}.csv"
        if log_src.exists():
            shutil.copy(log_src, work / f"{stage}.csv")
    for stage in ("normaliser", "context_normaliser"):
        if stage in m:  # the image statistics the reused encoder was trained with
            m[stage].load_state_dict(reused["state"][stage])


#: a glimpse locator worse than this (pixels rms) gets a warning: on BlockParam8's
#: layout-free latent it is 0.84 px, on BlockParam's stacked-input latent 2.4 px
#: (examples/context_dynamics_probe.py)
GLIMPSE_LOCATOR_WARN_PX = 2.0


def _glimpse_features(glimpse, data: TrainingData, z_all: np.ndarray,
                      encoder_context: str = "concat",
                      chunk: int = 256) -> tuple[np.ndarray, dict]:
    """Fit the glimpse's locator to the agent's pixels in every training image, then read
    the context window at each transition's start latent: ((N * T, F) float32, metrics)."""
    n, t1, d = z_all.shape
    pix = np.zeros((n, t1, 2), np.float32)
    seen = np.zeros((n, t1), bool)
    for i in range(0, n, chunk):
        obs = data.obs[i:i + chunk]  # (b, T + 1, H, W, 3)
        ctx = np.repeat(data.context_of(np.arange(i, i + len(obs))), t1, axis=0)
        p, ok = glimpse.agent_pixels(obs.reshape(-1, *obs.shape[2:]), ctx)
        pix[i:i + len(obs)] = p.reshape(len(obs), t1, 2)
        seen[i:i + len(obs)] = ok.reshape(len(obs), t1)
    if seen.mean() < 0.5:
        raise ValueError(
            f"context_glimpse: the images differ from their context image in only "
            f"{seen.mean():.0%} of frames, so the agent cannot be located from them; set "
            "context_glimpse to 0 for this dataset")
    rms = glimpse.fit(z_all[seen], pix[seen])
    if rms > GLIMPSE_LOCATOR_WARN_PX:
        hint = ("with encoder_context='concat' it differs per layout: use "
                "encoder_context='difference' with the glimpse" if encoder_context == "concat"
                else "train the encoder longer, or set context_glimpse to 0")
        log.warning("context_glimpse: the locator z -> agent pixel is off by %.1f px rms, so "
                    "the window is read in the wrong place; the latent is not a linear image "
                    "of the agent's position (%s)", rms, hint)
    grey = glimpse.padded_grey(data.context_images)
    which = np.repeat(data.context_index, t1 - 1)
    g = glimpse.features(z_all[:, :-1].reshape(-1, d), grey, which)
    log.info("glimpse: locator rms %.2f px over %d frames; %d features", rms, seen.sum(),
             g.shape[1])
    return g, {"locator_rms_px": round(rms, 4), "frames_located": float(seen.mean())}


def _calibrate_contexts(parts, cfg: TrainCfg, z_all: np.ndarray) -> ModelCalibration:
    """Calibration pooled over contexts: each transition scored under its own context."""
    z = np.concatenate([p[1] for p in parts])
    z_next = np.concatenate([p[3] for p in parts])
    logd = np.concatenate([mc.log_density(zz, zn) for mc, zz, _, zn in parts])
    var = np.concatenate([mc.predictive_variance(zz, aa) for mc, zz, aa, _ in parts])
    return _calibration(z, z_next, logd, var, cfg, z_all)
