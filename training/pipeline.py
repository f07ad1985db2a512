"""Train every model an environment needs, calibrate, and write the bundle.

``train`` runs the stages in order, one function each (every training stage resumable from
its checkpoint in ``OUT/.work``): context autoencoder (parameterised envs), encoder (CPC,
or a beta-VAE ablation), latents of the whole dataset (and, with ``context_glimpse``, the
glimpse's locator), dynamics ensemble, NCE density, policy, calibration. ``config.json`` is
written last: a bundle without it is incomplete and refuses to load.
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from dataclasses import dataclass, field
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
from training.fit import FitResult, atomic_torch_save, fit, prepare_work_dir, torch_threads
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

    Seeds torch's and numpy's global generators with ``cfg.seed`` (every stage draws its
    batches from torch's; the checkpoints store its state). ``threads``: torch's thread
    count while training (restored afterwards; None: as it is).

    ``reuse_representation``: a bundle trained on the same dataset with the same
    representation config (``REPRESENTATION_FIELDS``) whose context AE and encoder are
    taken as trained, so only the latents, dynamics, density and policy are (re)made: what
    changing a head's config needs, without the encoder's training time.
    """
    out = Path(out_dir)
    if (out / "config.json").exists() and not overwrite:
        raise FileExistsError(f"{out} already holds a trained bundle; pass --overwrite to "
                              "replace it")
    _check_rollout_steps(cfg.ensemble.rollout_steps, data.horizon)  # before any work
    with torch_threads(threads):
        run = _start_run(data, out / ".work", cfg, progress, overwrite, reuse_representation)
        ctx = _train_context_ae(run)
        _train_encoder(run, ctx)
        z_all = _dataset_latents(run)
        tr = _transitions(run, z_all, ctx)
        _train_ensemble(run, tr)
        _train_density(run, tr)
        _train_policy(run, tr)
        calib = _calibrate_run(run, z_all, tr, ctx)
        return _write_run(run, out, calib)


@dataclass
class _Run:
    """What every stage of one training run reads (data, config, work directory, the
    bundle's modules) and what the stages record (seconds and final metrics per stage)."""
    data: TrainingData
    cfg: TrainCfg
    work: Path
    m: dict[str, torch.nn.Module]
    progress: bool
    reused: dict | None
    started: float
    stage_seconds: dict[str, float] = field(default_factory=dict)
    final_metrics: dict[str, dict] = field(default_factory=dict)
    #: training seconds of earlier, interrupted runs, so the recorded total counts them
    earlier_seconds: float = 0.0

    @property
    def norm(self):
        return self.m["normaliser"]

    @property
    def ctx_norm(self):
        return self.m.get("context_normaliser")

    def fit_stage(self, stage: str, module: torch.nn.Module, step, iterations: int,
                  lr: float) -> FitResult:
        """``fit`` one stage in the work directory (resuming its checkpoint) and record it."""
        r = fit(stage, module, step, iterations, lr, self.work, progress=self.progress)
        self.stage_seconds[stage], self.final_metrics[stage] = r.seconds, r.final_metrics
        self.earlier_seconds += r.earlier_seconds
        return r


@dataclass(frozen=True)
class _ContextVectors:
    """The context autoencoder's vectors: (C, K) one per context image, (N, K) one per
    episode (its context's)."""
    of_context: torch.Tensor
    of_episode: torch.Tensor


@dataclass(frozen=True)
class _Transitions:
    """The dataset's transitions z -> z_next under a, flattened over episodes, with each
    one's conditioning input c (context vector, then glimpse features; None without a
    context)."""
    z: torch.Tensor
    z_next: torch.Tensor
    a: torch.Tensor
    c: torch.Tensor | None

    def c_at(self, idx) -> torch.Tensor | None:
        return None if self.c is None else self.c[idx]


def _start_run(data: TrainingData, work: Path, cfg: TrainCfg, progress: bool,
               overwrite: bool, reuse_from: str | Path | None) -> _Run:
    """Create (or resume) the work directory under this run's stamp, seed, and build the
    bundle's modules; a reused representation is written as finished stages."""
    stamp = {"cfg": cfg.to_dict(), "env_id": data.env_id, "fingerprint": data.fingerprint}
    reused = None
    if reuse_from is not None:
        reused = _reusable(Path(reuse_from), cfg, data, work)
        stamp["reuse_representation"] = reused["weights_sha256"]
    prepare_work_dir(work, stamp, overwrite, normalise=normalise_stamp, resume_same=True)
    if reused is not None and not (work / REUSED_FILE).exists():
        # the run's own copy: an in-place retrain (--out = the reused bundle) interrupted
        # while the bundle is rewritten still finds the representation here
        atomic_torch_save({k: v for k, v in reused.items() if k != "src"}, work / REUSED_FILE)
    _seed_all(cfg.seed)
    started = time.perf_counter()
    mean_img = data.mean_image()
    m = build_modules(cfg, action_dim=data.action_dim, mean_image=mean_img,
                      context_mean_image=data.mean_context_image(),
                      step_mean=np.zeros(cfg.encoder.latent_dim),
                      step_std=np.ones(cfg.encoder.latent_dim),
                      pixel_std=data.pixel_std(mean_img),
                      context_pixel_std=data.context_pixel_std())
    if reused is not None:
        _seed_reused_stages(reused, m, cfg, work)
    return _Run(data, cfg, work, m, progress, reused, started)


def _train_context_ae(run: _Run) -> _ContextVectors | None:
    """The context autoencoder on the context images (parameterised envs; else None)."""
    data = run.data
    if not data.has_context:
        return None
    ae, acfg, ctx_norm = run.m["context_ae"], run.cfg.context_ae, run.ctx_norm

    def step(it):
        idx = torch.randint(0, len(data.context_images), (acfg.batch_size,)).numpy()
        return ae.loss(_images(ctx_norm, data.context_images[idx]))
    run.fit_stage("context_ae", ae, step, acfg.iterations, acfg.lr)
    with torch.no_grad():
        vecs = torch.cat([ae(_images(ctx_norm, data.context_images[i:i + 256]))
                          for i in range(0, len(data.context_images), 256)])
    return _ContextVectors(vecs, vecs[torch.as_tensor(data.context_index)])


def _train_encoder(run: _Run, ctx: _ContextVectors | None) -> FitResult:
    """The encoder (CPC on windows of k + 1 frames, or the beta-VAE on single frames)."""
    data, cfg, norm, ctx_norm = run.data, run.cfg, run.norm, run.ctx_norm
    enc = run.m["encoder"].to(memory_format=torch.channels_last)
    ecfg = cfg.encoder if cfg.encoder_kind == "cpc" else cfg.vae
    k = cfg.encoder.k if cfg.encoder_kind == "cpc" else 1
    cpb = cfg.encoder.contexts_per_batch if data.has_context else 1
    bs = ecfg.batch_size if cpb == 1 else max(1, ecfg.batch_size // cpb)

    def step(it):
        ep, t, groups = data.sample_windows(bs, k, cpb)
        imgs, acts = data.windows(ep, t, k)
        c = ctx_img = None
        if data.has_context:
            ctx_img = _u8(np.repeat(data.context_of(ep), k + 1, axis=0))
            c = ctx.of_episode[torch.as_tensor(ep)]
        x = encoder_input(norm, _u8(imgs.reshape(-1, *imgs.shape[2:])), ctx_norm, ctx_img,
                          cfg.encoder_context)
        ramp = cfg.encoder.k_h_ramp
        k_h = cfg.encoder.k_h * min(1.0, it / ramp) if ramp > 0 else cfg.encoder.k_h
        g = None if groups is None else torch.as_tensor(groups)
        return enc.loss(x, torch.from_numpy(acts), k_h, g, c)
    r = run.fit_stage("encoder", enc, step, ecfg.iterations, ecfg.lr)
    enc.eval()
    if run.reused is not None:  # the reused stages' own record, not this run's empty one
        run.final_metrics.update(run.reused.get("final_metrics", {}))
    return r


def _dataset_latents(run: _Run) -> np.ndarray:
    """(N, T+1, D) latents of every frame (cached in the work directory); refuses a
    collapsed encoder."""
    lat_path = run.work / "latents.npy"
    if lat_path.exists():
        z_all = np.load(lat_path)
    else:
        t0 = time.perf_counter()
        z_all = encode_dataset(run.m["encoder"], run.norm, run.data, run.ctx_norm,
                               encoder_context=run.cfg.encoder_context)
        np.save(run.work / "latents.tmp.npy", z_all)
        os.replace(run.work / "latents.tmp.npy", lat_path)
        run.stage_seconds["encode_dataset"] = time.perf_counter() - t0
    if float(z_all.std(axis=(0, 1)).mean()) < 1e-3:
        raise FloatingPointError(
            "the encoder collapsed: all latents are (nearly) equal. Check the data varies, "
            "or raise encoder k_h_ramp / lower the learning rate, then retrain with --overwrite")
    return z_all


def _transitions(run: _Run, z_all: np.ndarray, ctx: _ContextVectors | None) -> _Transitions:
    """The heads' training data: every transition and its conditioning input (the context
    vector, and with ``context_glimpse`` the window read round the agent, whose locator
    is fitted here)."""
    data = run.data
    t1, d = z_all.shape[1:]
    z = torch.from_numpy(z_all[:, :-1].reshape(-1, d))
    z_next = torch.from_numpy(z_all[:, 1:].reshape(-1, d))
    a = torch.from_numpy(data.actions.reshape(-1, data.action_dim))
    c = None if ctx is None else ctx.of_episode.repeat_interleave(t1 - 1, 0)
    if "glimpse" in run.m:
        g, run.final_metrics["glimpse"] = _glimpse_features(run.m["glimpse"], data, z_all,
                                                            run.cfg.encoder_context)
        c = torch.cat([c, torch.from_numpy(g)], 1)
    return _Transitions(z, z_next, a, c)


def _train_ensemble(run: _Run, tr: _Transitions) -> FitResult:
    """The dynamics ensemble, each member on its own bootstrap batches."""
    ens, ncfg = run.m["ensemble"], run.cfg.ensemble
    if ncfg.rollout_steps > 1:
        return _train_ensemble_rollouts(run, tr)
    inp_all = torch.cat([tr.z, tr.a] if tr.c is None else [tr.z, tr.a, tr.c], 1)

    def step(it):
        idx = torch.randint(0, len(tr.z), (ncfg.n_members, ncfg.batch_size))
        return ens.loss(inp_all[idx], tr.z_next[idx])
    return run.fit_stage("ensemble", ens, step, ncfg.iterations, ncfg.lr)


def _train_ensemble_rollouts(run: _Run, tr: _Transitions) -> FitResult:
    """The dynamics ensemble on open-loop rollouts of ``rollout_steps`` recorded actions
    from a recorded latent, each member from its own predictions and on its own bootstrap
    samples; the loss is the squared error against the recorded latents, averaged over the
    steps. A sample's steps lie in one episode (``tr`` holds T transitions per episode)."""
    ens, ncfg = run.m["ensemble"], run.cfg.ensemble
    H, n_eps, T = ncfg.rollout_steps, run.data.n_episodes, run.data.horizon

    def step(it):
        shape = (ncfg.n_members, ncfg.batch_size)
        idx = torch.randint(0, n_eps, shape) * T + torch.randint(0, T - H + 1, shape)
        c = tr.c_at(idx)
        z_hat, err = tr.z[idx], 0.0
        for h in range(H):
            inp = [z_hat, tr.a[idx + h]] if c is None else [z_hat, tr.a[idx + h], c]
            z_hat = ens(torch.cat(inp, -1))
            err = err + (z_hat - tr.z_next[idx + h]).pow(2).sum(-1).mean()
        err = err / H
        return err, {"mse": err.item()}
    return run.fit_stage("ensemble", ens, step, ncfg.iterations, ncfg.lr)


def _check_rollout_steps(H: int, horizon: int) -> None:
    """``ensemble.rollout_steps`` is at least 1 and fits in the dataset's episodes."""
    if H < 1:
        raise ValueError(f"ensemble.rollout_steps must be at least 1, got {H}")
    if H > horizon:
        raise ValueError(f"ensemble.rollout_steps {H} is longer than the dataset's episodes "
                         f"({horizon} steps)")


def _train_density(run: _Run, tr: _Transitions) -> FitResult:
    """The NCE density, its noise centred on the data's steps with their spread scaled."""
    den, dcfg = run.m["density"], run.cfg.density
    steps = (tr.z_next - tr.z).numpy()
    den.step_mean.copy_(torch.from_numpy(steps.mean(0)))
    den.noise_std.copy_(torch.from_numpy(steps.std(0) * dcfg.noise_scale + 1e-6))

    def step(it):
        idx = torch.randint(0, len(tr.z), (dcfg.batch_size,))
        return den.loss(tr.z[idx], tr.z_next[idx], tr.c_at(idx))
    return run.fit_stage("density", den, step, dcfg.iterations, dcfg.lr)


def _train_policy(run: _Run, tr: _Transitions) -> FitResult:
    """The one-step policy pi(a | z, z_next)."""
    pol, pcfg = run.m["policy"], run.cfg.policy

    def step(it):
        idx = torch.randint(0, len(tr.z), (pcfg.batch_size,))
        return pol.loss(tr.z[idx], tr.z_next[idx], tr.a[idx], tr.c_at(idx))
    return run.fit_stage("policy", pol, step, pcfg.iterations, pcfg.lr)


def _action_bounds(data: TrainingData) -> tuple[np.ndarray, np.ndarray]:
    """The dataset's action box (its fingerprint's), else [-1, 1]^A."""
    if data.fingerprint and "action_low" in data.fingerprint:
        return (np.asarray(data.fingerprint["action_low"], np.float32),
                np.asarray(data.fingerprint["action_high"], np.float32))
    return (np.full(data.action_dim, -1.0, np.float32),
            np.full(data.action_dim, 1.0, np.float32))


def _calibrate_run(run: _Run, z_all: np.ndarray, tr: _Transitions,
                   ctx: _ContextVectors | None) -> ModelCalibration:
    """docs/METHOD.md section 3 on the trained model, each data transition scored under its
    own context."""
    data, d = run.data, z_all.shape[2]
    model = runtime_from_modules(run.m, run.cfg, data.env_id, *_action_bounds(data), None)
    if ctx is None:
        return calibrate(model, tr.z.numpy(), tr.a.numpy(), tr.z_next.numpy(), run.cfg,
                         z_all.reshape(-1, d))
    parts = []
    for ci in np.unique(data.context_index):
        eps = np.flatnonzero(data.context_index == ci)
        mc = model.with_context_vector(ctx.of_context[ci].numpy(),
                                       data.context_images[ci])
        zz = z_all[eps]
        parts.append((mc, zz[:, :-1].reshape(-1, d),
                      data.actions[eps].reshape(-1, data.action_dim), zz[:, 1:].reshape(-1, d)))
    return _calibrate_contexts(parts, run.cfg, z_all.reshape(-1, d))


def _write_run(run: _Run, out: Path, calib: ModelCalibration) -> TrainResult:
    """Write the bundle (config.json last), keep the metrics logs, drop the work dir."""
    times = run.stage_seconds
    times["total"] = time.perf_counter() - run.started + run.earlier_seconds
    action_low, action_high = _action_bounds(run.data)
    reused = run.reused
    write_bundle(out, run.m, run.cfg, calib, env_id=run.data.env_id, action_low=action_low,
                 action_high=action_high, fingerprint=bundle_fingerprint(run.data),
                 stage_seconds=times, final_metrics=run.final_metrics,
                 same_representation_as=None if reused is None else reused["lineage"])
    for f in run.work.glob("*.csv"):
        (out / "metrics").mkdir(exist_ok=True)
        shutil.copy(f, out / "metrics" / f.name)
    shutil.rmtree(run.work)
    log.info("bundle written to %s (%.0f s)", out, times["total"])
    return TrainResult(out, times["total"], times, run.final_metrics, calib)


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


#: a glimpse locator worse than this (pixels rms) gets a warning: it lies between what a
#: latent that is a linear image of the agent's position gives and what one that differs
#: per layout gives (docs/MODELS.md, "BlockParam8")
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
