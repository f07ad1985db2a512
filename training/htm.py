"""Hallucinative Topological Memory (appendix C.6), trained offline on a task's dataset.

Three nets, trained one after the other beside a bundle, like the GCBC baselines:

- a conditional VAE that hallucinates observations: q(u | o, c) and p(o | u, c) with an
  8-d Gaussian u, conditioned on the context image c in parameterised tasks (a blank image
  elsewhere: then it is a plain VAE of the task's one scene); trained by the ELBO
  (squared error on the normalised image, KL with weight ``beta``);
- a contrastive connectivity model: f(o, o') = e(o)^T W e(o') with e the appendix Table 2
  CNN to 16 dimensions (reading the context too where there is one), trained by InfoNCE
  with o' = o_{t+k}, k ~ U{1..max_gap}, against the batch's other pairs: it scores whether
  o' is a short step from o;
- an inverse model a = g(o, o'), the visual GCBC net (Table 2 CNN on both images) regressed
  on the data action of pairs one to ``max_gap`` steps apart: it drives the system to the
  next waypoint image.

After training, the connectivity score is calibrated on pairs of the data (``calibrate``):
``edge_logit`` is the ``edge_quantile`` quantile of the positive pairs' scores (a pair
scoring above it is connected), ``near_logit`` their median. The planner
(``elast_ompl.baselines.htm``) builds its graph with them.

Stored as ``<bundle>/baselines/htm/`` (config.json sealed, weights.pt in float16,
metrics/*.csv);
training resumes from ``htm/.work`` (each net is a stage of its own), config.json last.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from training.bundle import BundleError, short_env
from training.companions import (
    CompanionResult,
    cfg_from_dict,
    finish_companion,
    load_state,
    parent_bundle,
    read_baseline,
    start_companion,
)
from training.data import TrainingData
from training.fit import FitResult, fit, torch_threads
from training.models import ImageNormaliser, VisualGCBCPolicy
from training.nets import ConvDecoder, ConvEncoder

__all__ = ["HTM_FORMAT", "HTMCfg", "htm_profile", "HTMNets", "HTMMemory", "train_htm",
           "load_htm", "htm_dir"]

log = logging.getLogger(__name__)

HTM_FORMAT = "elast-htm/1"


@dataclass(frozen=True)
class HTMCfg:
    """HTM's nets and budgets.

    Attributes:
        latent_dim: the CVAE's u. Too small: hallucinations blur the agent's position;
            too big: samples from the prior fall off the data's images.
        beta: the CVAE's KL weight (1: the ELBO).
        connect_dim: the connectivity model's embedding (16, as the CPC latent).
        max_gap: positive pairs and inverse-model pairs are 1 to max_gap steps apart.
        batch_size, lr: for each of the three nets.
        cvae_iterations, connect_iterations, inverse_iterations: their budgets (quick:
            1500 each, the encoder's quick budget; paper: 10000).
        edge_quantile: a pair scoring above this quantile of the positive pairs' scores
            is an edge of the graph. Too low: shortcuts between far images (what the
            appendix saw); too high: start and goal disconnected. 0.5 (the median), set on
            10 validation cases of BlockS-medium: 0/10 at 0.1, 1/10 at 0.5, 1/10 at 0.9
            (``results/validation/BlockS_medium_htm_q*.json``).
        calibration_pairs: positive and negative pairs of the data the thresholds and the
            AUC are computed on.
        prior_components, prior_frames: hallucinations are drawn from a Gaussian mixture of
            this many components fitted to the CVAE's posterior means of this many frames
            of the data (``fit_prior``), not from the unit prior: on BlockS the trained
            posterior is almost deterministic (std 0.04 against means spread 3.3) and lies
            on the scene's 2-d manifold inside the 8-d latent, so unit-prior samples decode
            to images without the block (docs/BASELINES.md shows both).
    """

    latent_dim: int = 8
    beta: float = 1.0
    connect_dim: int = 16
    max_gap: int = 1
    batch_size: int = 64
    lr: float = 3e-4
    cvae_iterations: int = 1500
    connect_iterations: int = 1500
    inverse_iterations: int = 1500
    edge_quantile: float = 0.5
    calibration_pairs: int = 512
    prior_components: int = 32
    prior_frames: int = 5000

    def __post_init__(self) -> None:
        if min(self.latent_dim, self.connect_dim, self.max_gap, self.batch_size,
               self.cvae_iterations, self.connect_iterations, self.inverse_iterations) < 1:
            raise ValueError("invalid HTMCfg: sizes and budgets must be positive")
        if not 0 < self.edge_quantile < 1:
            raise ValueError("invalid HTMCfg: edge_quantile must be in (0, 1)")


def htm_profile(name: str) -> HTMCfg:
    """The ``quick``, ``paper`` (or test-only ``tiny``) HTM config."""
    if name == "tiny":
        return HTMCfg(batch_size=8, cvae_iterations=20, connect_iterations=20,
                      inverse_iterations=20, calibration_pairs=32, prior_components=2,
                      prior_frames=64)
    if name not in ("quick", "paper"):
        raise ValueError(f"unknown profile {name!r}; use 'quick' or 'paper'")
    n = 1500 if name == "quick" else 10000
    return HTMCfg(cvae_iterations=n, connect_iterations=n, inverse_iterations=n)


def htm_dir(bundle_dir: str | Path) -> Path:
    return Path(bundle_dir) / "baselines" / "htm"


class HTMNets(nn.Module):
    """The CVAE, the connectivity model and the inverse model, with their normalisers."""

    def __init__(self, cfg: HTMCfg, action_dim: int, mean_image: np.ndarray,
                 pixel_std: float, context_mean: np.ndarray | None):
        super().__init__()
        self.cfg, self.has_context = cfg, context_mean is not None
        self.norm = ImageNormaliser(mean_image, pixel_std)
        self.ctx_norm = ImageNormaliser(context_mean if self.has_context
                                        else np.zeros_like(mean_image))
        self.q = ConvEncoder(6, 2 * cfg.latent_dim)
        self.cond = ConvEncoder(3, 32)
        self.p = ConvDecoder(cfg.latent_dim + 32, 3)
        self.e = ConvEncoder(6 if self.has_context else 3, cfg.connect_dim)
        self.w = nn.Parameter(torch.eye(cfg.connect_dim))
        self.inverse = VisualGCBCPolicy(action_dim, mean_image, pixel_std, context_mean)
        k, d = cfg.prior_components, cfg.latent_dim
        self.register_buffer("prior_means", torch.zeros(k, d))
        self.register_buffer("prior_chol", torch.eye(d).repeat(k, 1, 1))
        self.register_buffer("prior_logw", torch.full((k,), -math.log(k)))

    def _cond_images(self, context: torch.Tensor | None, b: int) -> torch.Tensor:
        if context is None:
            return torch.zeros(b, 3, 64, 64)
        return self.ctx_norm(context)

    # -- the CVAE ---------------------------------------------------------------------
    def cvae_loss(self, images: torch.Tensor, context: torch.Tensor | None):
        x = self.norm(images)
        c = self._cond_images(context, len(x))
        mu, logvar = self.q(torch.cat([x, c], 1)).chunk(2, -1)
        logvar = logvar.clamp(-10, 10)
        u = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        recon = (self.p(torch.cat([u, self.cond(c)], -1)) - x).pow(2).sum((1, 2, 3)).mean()
        kl = 0.5 * (mu.pow(2) + logvar.exp() - 1 - logvar).sum(-1).mean()
        return recon + self.cfg.beta * kl, {"recon": recon.item(), "kl": kl.item()}

    def posterior_means(self, images: torch.Tensor, context: torch.Tensor | None):
        x = self.norm(images)
        return self.q(torch.cat([x, self._cond_images(context, len(x))], 1)).chunk(2, -1)[0]

    def sample_latents(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """n draws from the fitted mixture prior (``fit_prior``)."""
        k = torch.multinomial(self.prior_logw.exp(), n, replacement=True, generator=generator)
        eps = torch.randn((n, self.cfg.latent_dim, 1), generator=generator)
        return self.prior_means[k] + (self.prior_chol[k] @ eps)[..., 0]

    def hallucinate(self, n: int, context: torch.Tensor | None,
                    generator: torch.Generator) -> torch.Tensor:
        """n images (n, 64, 64, 3) uint8 from the fitted prior, given one context
        (1, 64, 64, 3)."""
        c = self._cond_images(context, 1).expand(n, -1, -1, -1)
        u = self.sample_latents(n, generator)
        x = self.p(torch.cat([u, self.cond(c[:1]).expand(n, -1)], -1))
        img = (x / self.norm.scale + self.norm.mean).clamp(0, 1).mul(255).round()
        return img.permute(0, 2, 3, 1).to(torch.uint8)

    # -- the connectivity model --------------------------------------------------------
    def embed(self, images: torch.Tensor, context: torch.Tensor | None) -> torch.Tensor:
        x = self.norm(images)
        if self.has_context:
            x = torch.cat([x, self.ctx_norm(context)], 1)
        return self.e(x)

    def logits(self, e1: torch.Tensor, e2: torch.Tensor) -> torch.Tensor:
        """(B1, d), (B2, d) embeddings -> (B1, B2) scores f(o_i, o'_j)."""
        return e1 @ self.w @ e2.T

    def connect_loss(self, a: torch.Tensor, b: torch.Tensor, context: torch.Tensor | None):
        lg = self.logits(self.embed(a, context), self.embed(b, context))
        target = torch.arange(len(lg))
        nce = F.cross_entropy(lg, target)
        return nce, {"infonce": nce.item(),
                     "top1": (lg.argmax(1) == target).float().mean().item()}


def _pairs(data: TrainingData, batch: int, max_gap: int):
    """(episode, t, t + k) of ``batch`` pairs k ~ U{1..max_gap} apart."""
    n, T = data.n_episodes, data.horizon
    ep = torch.randint(0, n, (batch,)).numpy()
    k = torch.randint(1, max_gap + 1, (batch,)).numpy()
    t = (torch.rand(batch).numpy() * (T + 1 - k)).astype(np.int64)
    return ep, t, t + k


def _ctx(data: TrainingData, ep: np.ndarray) -> torch.Tensor | None:
    c = data.context_of(ep)
    return None if c is None else torch.from_numpy(c)


def _single_context_groups(data: TrainingData, batch: int, max_gap: int):
    """Pairs whose episodes share one context (InfoNCE negatives of the same scene)."""
    if data.context_index is None:
        return _pairs(data, batch, max_gap)
    ids = np.unique(data.context_index)
    c = ids[int(torch.randint(0, len(ids), ()))]
    members = np.flatnonzero(data.context_index == c)
    ep = members[torch.randint(0, len(members), (batch,)).numpy()]
    k = torch.randint(1, max_gap + 1, (batch,)).numpy()
    t = (torch.rand(batch).numpy() * (data.horizon + 1 - k)).astype(np.int64)
    return ep, t, t + k


def fit_prior(nets: HTMNets, data: TrainingData, cfg: HTMCfg, seed: int = 0) -> float:
    """Fit the hallucination prior (``HTMCfg.prior_components``) to the CVAE's posterior
    means of ``prior_frames`` random frames; returns the mean posterior std (how far from
    deterministic the CVAE is)."""
    from sklearn.mixture import GaussianMixture
    rng = np.random.default_rng(seed)
    n = min(cfg.prior_frames, data.n_episodes * (data.horizon + 1))
    ep = rng.integers(0, data.n_episodes, n)
    t = rng.integers(0, data.horizon + 1, n)
    mus, stds = [], []
    with torch.no_grad():
        for i in range(0, n, 256):
            sl = slice(i, i + 256)
            x = nets.norm(torch.from_numpy(data.obs[ep[sl], t[sl]]))
            c = nets._cond_images(_ctx(data, ep[sl]), len(x))
            mu, logvar = nets.q(torch.cat([x, c], 1)).chunk(2, -1)
            mus.append(mu.numpy())
            stds.append((0.5 * logvar.clamp(-10, 10)).exp().numpy())
    mu = np.concatenate(mus).astype(np.float64)
    k = min(cfg.prior_components, len(mu))
    gm = GaussianMixture(k, covariance_type="full", reg_covar=1e-4, random_state=seed).fit(mu)
    kk = cfg.prior_components
    means, chol = np.zeros((kk, mu.shape[1])), np.tile(np.eye(mu.shape[1]), (kk, 1, 1))
    logw = np.full(kk, -np.inf)
    means[:k], chol[:k] = gm.means_, np.linalg.cholesky(gm.covariances_)
    logw[:k] = np.log(gm.weights_)
    nets.prior_means.copy_(torch.from_numpy(means).float())
    nets.prior_chol.copy_(torch.from_numpy(chol).float())
    nets.prior_logw.copy_(torch.from_numpy(logw).float())
    return float(np.concatenate(stds).mean())


def pair_auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """The probability that a positive pair scores above a negative one (ties count half)."""
    pos, neg = np.asarray(pos)[:, None], np.asarray(neg)[None, :]
    return float((pos > neg).mean() + 0.5 * (pos == neg).mean())


def calibrate(nets: HTMNets, data: TrainingData, cfg: HTMCfg, seed: int = 0) -> dict:
    """Connectivity thresholds and AUC on pairs of the data: positives ``max_gap`` or
    fewer steps apart, negatives frames of random other episodes (of the same context)."""
    g = torch.Generator().manual_seed(seed)
    n = cfg.calibration_pairs
    ep = torch.randint(0, data.n_episodes, (n,), generator=g).numpy()
    k = torch.randint(1, cfg.max_gap + 1, (n,), generator=g).numpy()
    t = (torch.rand(n, generator=g).numpy() * (data.horizon + 1 - k)).astype(np.int64)
    other = torch.randint(0, data.n_episodes, (n,), generator=g).numpy()
    if data.context_index is not None:
        for i in range(n):
            same = np.flatnonzero(data.context_index == data.context_index[ep[i]])
            other[i] = same[int(torch.randint(0, len(same), (), generator=g))]
    t_o = torch.randint(0, data.horizon + 1, (n,), generator=g).numpy()
    ctx = _ctx(data, ep)
    with torch.no_grad():
        e0 = nets.embed(torch.from_numpy(data.obs[ep, t]), ctx)
        pos = (e0 @ nets.w * nets.embed(torch.from_numpy(data.obs[ep, t + k]), ctx)).sum(-1)
        neg = (e0 @ nets.w * nets.embed(torch.from_numpy(data.obs[other, t_o]), ctx)).sum(-1)
    pos, neg = pos.numpy(), neg.numpy()
    auc = pair_auc(pos, neg)
    return {"edge_logit": float(np.quantile(pos, cfg.edge_quantile)),
            "near_logit": float(np.median(pos)), "connect_auc": auc}


def train_htm(data: TrainingData, bundle_dir: str | Path, cfg: HTMCfg, *, seed: int = 0,
              progress: bool = True, overwrite: bool = False,
              threads: int | None = None) -> CompanionResult:
    """Train HTM's three nets (C.6, module docstring) beside the bundle at ``bundle_dir``;
    resumes an interrupted run (each net is a stage). Seeds torch with ``seed``."""
    with torch_threads(threads):
        t0 = time.perf_counter()
        model, parent_sha = parent_bundle(bundle_dir, data)
        out = htm_dir(bundle_dir)
        work = start_companion(out, "htm", "HTM baseline", cfg, seed, data, parent_sha,
                               overwrite)
        torch.manual_seed(seed)
        mean = data.mean_image()
        nets = HTMNets(cfg, data.action_dim, mean, data.pixel_std(mean),
                       data.mean_context_image())
        a_all = torch.from_numpy(data.actions)
        bs = cfg.batch_size

        def cvae_step(it):
            ep, t, _ = _pairs(data, bs, 1)
            return nets.cvae_loss(torch.from_numpy(data.obs[ep, t]), _ctx(data, ep))

        def connect_step(it):
            ep, t, t2 = _single_context_groups(data, bs, cfg.max_gap)
            return nets.connect_loss(torch.from_numpy(data.obs[ep, t]),
                                     torch.from_numpy(data.obs[ep, t2]), _ctx(data, ep))

        def inverse_step(it):
            ep, t, t2 = _pairs(data, bs, cfg.max_gap)
            return nets.inverse.loss(torch.from_numpy(data.obs[ep, t]),
                                     torch.from_numpy(data.obs[ep, t2]), a_all[ep, t],
                                     _ctx(data, ep))

        results = []
        for stage, step, n, part in (
                ("htm_cvae", cvae_step, cfg.cvae_iterations, (nets.q, nets.cond, nets.p)),
                ("htm_connect", connect_step, cfg.connect_iterations, (nets.e,)),
                ("htm_inverse", inverse_step, cfg.inverse_iterations, (nets.inverse,))):
            module = nn.ModuleList(part)
            if stage == "htm_connect":
                module.append(_Holder(nets.w))
            results.append(fit(stage, module, step, n, cfg.lr, work, progress=progress))
        nets.eval()
        cal = {"posterior_std": fit_prior(nets, data, cfg, seed=seed),
               **calibrate(nets, data, cfg, seed=seed)}
        merged = FitResult("htm", sum(r.iterations for r in results),
                           sum(r.resumed_from for r in results),  # iterations done before
                           sum(r.seconds for r in results),
                           {f"{r.stage[4:]}_{k}": v for r in results
                            for k, v in r.final_metrics.items()} | cal,
                           sum(r.earlier_seconds for r in results))
        return finish_companion(out, work, nets, HTM_FORMAT, cfg, seed, model, parent_sha,
                                data, merged, t0, half=True, **cal)


class _Holder(nn.Module):
    """A bare parameter as a module, so the fit loop optimises it with its stage."""

    def __init__(self, p: nn.Parameter):
        super().__init__()
        self.p = p


class HTMMemory:
    """A trained HTM for planning (inference only): hallucinate, score, act."""

    kind = "htm"

    def __init__(self, nets: HTMNets, *, env_id: str, action_low, action_high,
                 edge_logit: float, near_logit: float, connect_auc: float):
        self.nets = nets.eval()
        self.env_id = env_id
        self.action_low = np.asarray(action_low, np.float32)
        self.action_high = np.asarray(action_high, np.float32)
        self.edge_logit, self.near_logit = float(edge_logit), float(near_logit)
        self.connect_auc = float(connect_auc)
        self.has_context = nets.has_context

    @staticmethod
    def _t(images: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(images))

    def _c(self, context: np.ndarray | None, n: int) -> torch.Tensor | None:
        if not self.has_context:
            return None
        if context is None:
            raise BundleError(f"the HTM baseline for {self.env_id} is conditioned on the "
                              "context image: pass it")
        return self._t(context)[None].expand(n, -1, -1, -1)

    def hallucinate(self, n: int, context: np.ndarray | None, seed: int) -> np.ndarray:
        """(n, 64, 64, 3) uint8 images sampled from the CVAE for the context."""
        g = torch.Generator().manual_seed(int(seed))
        with torch.no_grad():
            ctx = self._c(context, 1)
            return self.nets.hallucinate(n, ctx, g).numpy()

    def embed(self, images: np.ndarray, context: np.ndarray | None) -> np.ndarray:
        with torch.no_grad():
            return self.nets.embed(self._t(images), self._c(context, len(images))).numpy()

    def logits(self, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
        w = self.nets.w.detach().numpy()
        return e1 @ w @ e2.T

    def act(self, image: np.ndarray, target: np.ndarray,
            context: np.ndarray | None) -> np.ndarray:
        """The inverse model's action from ``image`` towards ``target`` (both uint8)."""
        with torch.no_grad():
            a = self.nets.inverse(self._t(image)[None], self._t(target)[None],
                                  self._c(context, 1))[0].numpy()
        return np.clip(a, self.action_low, self.action_high).astype(np.float32)


PRIOR_KEYS = ("prior_means", "prior_chol", "prior_logw")


def _read(bundle_dir: Path, env_id: str | None):
    out, conf, state = read_baseline(bundle_dir, "htm", HTM_FORMAT, "HTM baseline", env_id)
    cfg = cfg_from_dict(HTMCfg, conf["cfg"])
    blank = np.zeros((64, 64, 3), np.float32)
    nets = HTMNets(cfg, conf["action_dim"], blank, 1.0, blank if conf["has_context"] else None)
    return out, conf, state, nets


def load_htm(bundle_dir: str | Path, env_id: str | None = None) -> HTMMemory:
    """The HTM stored beside the bundle at ``bundle_dir``; refuses one trained beside
    another bundle, or for another ``env_id``."""
    bundle_dir = Path(bundle_dir)
    out, conf, state, nets = _read(bundle_dir, env_id)
    if not all(k in state for k in PRIOR_KEYS):
        raise BundleError(f"{out} was trained before HTM fitted its hallucination prior; "
                          f"fit it (no retraining) with `elast train-baseline "
                          f"{short_env(conf['env_id'])} --data data/{short_env(conf['env_id'])} "
                          f"--model {bundle_dir} --kind htm --refit`")
    load_state(nets, state, out)
    return HTMMemory(nets, env_id=conf["env_id"], action_low=conf["action_low"],
                     action_high=conf["action_high"], edge_logit=conf["edge_logit"],
                     near_logit=conf["near_logit"], connect_auc=conf["connect_auc"])


def refit_memory(data: TrainingData, bundle_dir: str | Path, seed: int | None = None,
                 **cfg_changes) -> dict:
    """Fit the hallucination prior and calibrate the connectivity score again from the
    trained nets of the HTM beside ``bundle_dir`` (after a change to those rules, or for a
    memory trained before the prior existed), without retraining; rewrites the weights and
    re-seals config.json. ``cfg_changes`` replace fields of the stored HTMCfg that only the
    calibration reads (``edge_quantile``, ``calibration_pairs``, ``prior_components``,
    ``prior_frames``). Returns the new calibration."""
    from training.bundle import seal_config, sha256_file, write_json_atomic
    from training.fit import atomic_torch_save
    bundle_dir = Path(bundle_dir)
    out, conf, state, nets = _read(bundle_dir, data.env_id or None)
    missing, unexpected = nets.load_state_dict(state, strict=False)
    if unexpected or set(missing) - set(PRIOR_KEYS):
        raise BundleError(f"{out}: weights.pt does not match this version's HTM; retrain it")
    nets.eval()
    cfg = cfg_from_dict(HTMCfg, conf["cfg"])
    other = set(cfg_changes) - {"edge_quantile", "calibration_pairs", "prior_components",
                                "prior_frames"}
    if other:
        raise ValueError(f"refit changes only the calibration's settings, not {sorted(other)}")
    cfg = dataclasses.replace(cfg, **cfg_changes)
    if cfg.prior_components != nets.prior_means.shape[0]:  # buffers of the new size
        k, d = cfg.prior_components, cfg.latent_dim
        nets.prior_means = torch.zeros(k, d)
        nets.prior_chol = torch.eye(d).repeat(k, 1, 1)
        nets.prior_logw = torch.full((k,), -math.log(k))
    seed = int(conf.get("seed", 0)) if seed is None else seed
    cal = {"posterior_std": fit_prior(nets, data, cfg, seed=seed),
           **calibrate(nets, data, cfg, seed=seed)}
    weights = out / "weights.pt"
    atomic_torch_save({k: v.half() if v.is_floating_point() else v
                       for k, v in nets.state_dict().items()}, weights)
    conf = {**conf, **cal, "cfg": dataclasses.asdict(cfg), "weights_sha256": sha256_file(weights),
            "final_metrics": {**conf.get("final_metrics", {}), **cal},
            "refitted": time.strftime("%Y-%m-%dT%H:%M:%S")}
    write_json_atomic(out / "config.json", seal_config(out, conf, ("weights.pt",)))
    return cal
