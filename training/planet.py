"""PlaNet's recurrent state-space model (appendix C.4), trained offline on a task's dataset,
with a goal-conditioned reward head; LatCo (C.5) plans on the same model.

The architecture is the PlaNet paper's: a convolutional encoder (four 4x4 stride-2 layers of
32, 64, 128 and 256 channels, 1024 features at 64x64), a deterministic GRU path h_t (200)
and a diagonal-Gaussian stochastic state s_t (30) with 200-unit hidden layers, the prior
p(s_t | h_t), h_t = GRU(h_{t-1}, [s_{t-1}, a_{t-1}]) and the posterior q(s_t | h_t, e(o_t)),
and a transposed-convolution decoder from [h_t, s_t] back to the image. It is trained by the
ELBO on sequences of the dataset: the image's Gaussian log-likelihood (unit variance, summed
over pixels) and KL(q || p) with 3 free nats, as PlaNet, plus PlaNet's latent overshooting
(up to 15 steps), the KL weighted by 30 (``PlaNetCfg.kl_scale``: why); no environment
interaction.
Images are the data's mean image subtracted and divided by the data's pixel std (as the CPC
encoder's input), not PlaNet's [-0.5, 0.5]: with PlaNet's scaling the quick profile's model
on BlockS decoded every frame to the mean image (reconstruction error 0.00195 per pixel
against 0.00194 for the mean image; the posterior ignored the 5-pixel block, KL below the
free nats), since the block's pixels are 0.6 % of the loss; centred and scaled, the moving
part is what the loss is made of. That scaling weights the image term about 40 times more
than PlaNet's against the KL, and with the KL at weight 1 the model took a shortcut: the
posterior carried each frame's news from the image (KL 52 nats a step after 3000 steps)
and the prior learned to ignore the actions (zeroing them changed the imagined frames by
0.0001 per pixel, where the true frames move 0.0034). Weighting the KL by 30, with latent
overshooting, makes the prior predict the block from the actions (docs/BASELINES.md: the
figures).

The reward head (what C.4 calls labels from privileged access to the goal): r(h_t, s_t, g)
regresses ``-d(state_t, state_goal) / d_scale`` on the true states of the dataset, where d is
the task's own state distance (the block's position, the arm's joints, Metaworld's hand and
objects: the distance that decides success), ``d_scale`` its median over the data's pairs,
and g the encoder's features of the goal image. Goals are drawn half from later frames of the
same sequence and half from other episodes (of the same context, in parameterised tasks), so
the head sees near and far goals. It reads the model's features without back-propagating into
them: the world model is the PlaNet ELBO's alone. Once the model is trained, the head is
fitted again on the finished model's posterior features of every frame of the data
(``fit_reward``), with many more labelled pairs than the joint steps afford.

Stored beside its bundle like the GCBC baselines::

    <bundle>/baselines/planet/
        config.json     format, kind "planet", cfg, seed, d_scale, sha256s (sealed)
        weights.pt      the PlaNet module's state dict, in float16 (5.3 M parameters: 11 MB
                        instead of 21; loaded back as float32)
        metrics/*.csv   per-step training metrics

Training resumes from ``planet/.work`` after an interruption; ``config.json`` is written last.
In parameterised tasks the encoder also reads the context image (stacked as channels), so the
model sees the obstacles; the decoder reconstructs the observation alone.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from training.bundle import BundleError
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
from training.models import ImageNormaliser

__all__ = ["PLANET_FORMAT", "PlaNetCfg", "planet_profile", "PlaNet", "PlaNetWorld",
           "train_planet", "load_planet", "planet_dir"]

log = logging.getLogger(__name__)

PLANET_FORMAT = "elast-planet/1"
EMBED = 1024  # the encoder's features at 64x64 (256 channels x 2 x 2)

#: (B, S) states, (B, S) goal states -> (B,) the task's state distance
StateDistance = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class PlaNetCfg:
    """PlaNet's training (the PlaNet paper's sizes; budgets for this machine's CPUs).

    Attributes:
        deter, stoch, hidden: the GRU state, the stochastic state and the hidden layers
            (PlaNet: 200, 30, 200). Smaller: the model blurs the agent; bigger: slower.
        batch_size, seq_len: sequences per step and their length in frames (PlaNet: 50 x
            50; here 16 x 16, what two CPU cores afford: each step is batch x seq images
            through the encoder and the decoder). A sequence shorter than the data's
            episodes starts at a random frame.
        iterations: the budget (quick: 3000 steps; paper: 30000).
            Sequences start from the zero state and are ``seq_len`` frames long, where at
            planning time the model filters whole episodes and imagines CEM's 50 steps: the
            filtering stays anchored by every observation, the imagination goes past what
            training unrolled (docs/BASELINES.md says what the open-loop error shows).
        lr: Adam's rate (PlaNet: 6e-4, eps 1e-4); ``grad_clip`` the gradient norm (1000).
        free_nats: KL below this is not penalised (PlaNet: 3), so the posterior keeps
            information about the image.
        kl_scale: the KL's weight against the image term (PlaNet: 1; here 30). The images
            are scaled by the data's pixel std (module docstring), which weights the image
            term by 1 / std^2 against PlaNet's scaling; with the KL at 1 the posterior
            passes each frame's news through the stochastic state instead of the prior
            learning to predict it. 30 was chosen against 1 and 10 on the open-loop
            prediction of held-out episodes (docs/BASELINES.md), never on test or
            validation cases.
        kl_balance: None: the ELBO's KL(q || p), as PlaNet. A number alpha in (0, 1): KL
            balancing (DreamerV2): ``alpha KL(sg(q) || p) + (1 - alpha) KL(q || sg(p))``,
            each term with its free nats, so the prior learns towards the posterior faster
            than the posterior is pulled towards the prior.
        overshooting: PlaNet's latent overshooting up to this distance (0 or 1: off): from
            every posterior state of a sequence the prior is rolled open loop with the
            data's actions, and each d-step prediction (d >= 2) is pulled towards the
            posterior d steps on by ``KL(sg(q_{t+d}) || p_d)`` (posterior without
            gradient, as the PlaNet paper), their mean weighted by ``overshooting_scale``.
            Here 15: every distance a 16-frame sequence holds.
        reward_hidden: the reward head's two hidden layers.
        recon_share: the share of a batch's frames decoded for the image term, a random
            subset each step (the term is their mean, an unbiased estimate of the whole
            batch's): the decoder is two thirds of a step's cost on a CPU, and the encoder
            and the RSSM still see every frame. 1 decodes all, as PlaNet.
        reward_iterations, reward_batch, reward_lr: the reward head's second stage, on the
            finished model's posterior features of every frame of the data (computed once):
            many more labelled (frame, goal) pairs than the joint steps' 256, at the cost of
            a small MLP's step. In the joint steps of the quick profile the head's error
            stopped falling at 0.21 (in squared units of d_scale) on BlockS.
    """

    deter: int = 200
    stoch: int = 30
    hidden: int = 200
    batch_size: int = 16
    seq_len: int = 16
    iterations: int = 3000
    lr: float = 6e-4
    grad_clip: float = 1000.0
    free_nats: float = 3.0
    kl_scale: float = 30.0
    kl_balance: float | None = None
    overshooting: int = 15
    overshooting_scale: float = 1.0
    reward_hidden: int = 200
    recon_share: float = 0.25
    reward_iterations: int = 20000
    reward_batch: int = 512
    reward_lr: float = 1e-3

    def __post_init__(self) -> None:
        if min(self.deter, self.stoch, self.hidden, self.batch_size, self.iterations) < 1 \
                or self.seq_len < 2 or not 0 < self.recon_share <= 1:
            raise ValueError("invalid PlaNetCfg: sizes and budgets must be positive, "
                             "seq_len at least 2, recon_share in (0, 1]")
        if self.kl_balance is not None and not 0 < self.kl_balance < 1:
            raise ValueError(f"invalid PlaNetCfg: kl_balance {self.kl_balance} must be in "
                             "(0, 1), or None for the plain KL")
        if self.overshooting < 0 or self.overshooting_scale < 0 or self.kl_scale <= 0:
            raise ValueError("invalid PlaNetCfg: overshooting and overshooting_scale must "
                             "be >= 0, kl_scale > 0")


def planet_profile(name: str) -> PlaNetCfg:
    """The ``quick``, ``paper`` (or test-only ``tiny``) PlaNet config."""
    if name == "tiny":
        return PlaNetCfg(deter=32, stoch=8, hidden=32, batch_size=4, seq_len=4,
                         iterations=30, reward_hidden=32, reward_iterations=50,
                         reward_batch=64)
    if name not in ("quick", "paper"):
        raise ValueError(f"unknown profile {name!r}; use 'quick' or 'paper'")
    return PlaNetCfg(iterations=3000 if name == "quick" else 30000)


def planet_dir(bundle_dir: str | Path) -> Path:
    return Path(bundle_dir) / "baselines" / "planet"


# --- the model ---------------------------------------------------------------------------
class _Encoder(nn.Module):
    def __init__(self, in_channels: int):
        super().__init__()
        c, layers = in_channels, []
        for f in (32, 64, 128, 256):
            layers += [nn.Conv2d(c, f, 4, stride=2), nn.ReLU()]
            c = f
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).flatten(1)


class _Decoder(nn.Module):
    def __init__(self, feat: int):
        super().__init__()
        self.fc = nn.Linear(feat, EMBED)
        self.net = nn.Sequential(
            nn.ConvTranspose2d(EMBED, 128, 5, stride=2), nn.ReLU(),
            nn.ConvTranspose2d(128, 64, 5, stride=2), nn.ReLU(),
            nn.ConvTranspose2d(64, 32, 6, stride=2), nn.ReLU(),
            nn.ConvTranspose2d(32, 3, 6, stride=2))

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        return self.net(self.fc(feat)[:, :, None, None])


class PlaNet(nn.Module):
    """The RSSM, its encoder and decoder, and the goal-conditioned reward head.

    A state is the pair (h, s) of tensors (B, deter), (B, stoch); ``feat`` = [h, s]."""

    def __init__(self, cfg: PlaNetCfg, action_dim: int, has_context: bool,
                 mean_image: np.ndarray | None = None, pixel_std: float = 1.0,
                 context_mean: np.ndarray | None = None, context_std: float = 1.0):
        super().__init__()
        self.cfg, self.action_dim, self.has_context = cfg, action_dim, has_context
        grey = np.full((64, 64, 3), 127.5, np.float32)  # without data: PlaNet's [-0.5, 0.5]
        self.normaliser = ImageNormaliser(grey if mean_image is None else mean_image,
                                          pixel_std)
        self.ctx_normaliser = ImageNormaliser(grey if context_mean is None else context_mean,
                                              context_std)
        self.encoder = _Encoder(6 if has_context else 3)
        self.decoder = _Decoder(cfg.deter + cfg.stoch)
        self.img_in = nn.Linear(cfg.stoch + action_dim, cfg.hidden)
        self.gru = nn.GRUCell(cfg.hidden, cfg.deter)
        self.prior_net = nn.Sequential(nn.Linear(cfg.deter, cfg.hidden), nn.ELU(),
                                       nn.Linear(cfg.hidden, 2 * cfg.stoch))
        self.post_net = nn.Sequential(nn.Linear(cfg.deter + EMBED, cfg.hidden), nn.ELU(),
                                      nn.Linear(cfg.hidden, 2 * cfg.stoch))
        self.goal_in = nn.Linear(EMBED, cfg.reward_hidden)
        self.reward_net = nn.Sequential(
            nn.Linear(cfg.deter + cfg.stoch + cfg.reward_hidden, cfg.reward_hidden), nn.ELU(),
            nn.Linear(cfg.reward_hidden, cfg.reward_hidden), nn.ELU(),
            nn.Linear(cfg.reward_hidden, 1))

    def pixels(self, images_u8: torch.Tensor) -> torch.Tensor:
        """uint8 (B, 64, 64, 3) -> float (B, 3, 64, 64): minus the data's mean image, over
        its pixel std (module docstring: why not PlaNet's [-0.5, 0.5])."""
        return self.normaliser(images_u8)

    def to_images(self, x: torch.Tensor) -> torch.Tensor:
        """The decoder's (B, 3, 64, 64) back to uint8 (B, 64, 64, 3)."""
        img = (x / self.normaliser.scale + self.normaliser.mean).clamp(0, 1).mul(255).round()
        return img.permute(0, 2, 3, 1).to(torch.uint8)

    def embed(self, images_u8: torch.Tensor, context_u8: torch.Tensor | None = None):
        x = self.pixels(images_u8)
        if self.has_context:
            x = torch.cat([x, self.ctx_normaliser(context_u8)], 1)
        return self.encoder(x)

    def initial(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        return (torch.zeros(batch, self.cfg.deter), torch.zeros(batch, self.cfg.stoch))

    def _gauss(self, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, std = out.chunk(2, -1)
        return mean, F.softplus(std) + 0.1

    def prior(self, state, action: torch.Tensor, sample: bool = False):
        """One imagined step: (h, s), a -> the prior's (h', s'), mean and std."""
        h, s = state
        h = self.gru(F.elu(self.img_in(torch.cat([s, action], -1))), h)
        mean, std = self._gauss(self.prior_net(h))
        s = mean + std * torch.randn_like(std) if sample else mean
        return (h, s), mean, std

    def posterior(self, state, action: torch.Tensor, embed: torch.Tensor,
                  sample: bool = False):
        """One filtering step: the prior's step, then the posterior given the image's
        features. Returns (h, s_post), (post mean, std), (prior mean, std)."""
        (h, _), pm, ps = self.prior(state, action)
        mean, std = self._gauss(self.post_net(torch.cat([h, embed], -1)))
        s = mean + std * torch.randn_like(std) if sample else mean
        return (h, s), (mean, std), (pm, ps)

    def goal_features(self, goal_embed: torch.Tensor) -> torch.Tensor:
        """(B, 1024) goal image features -> (B, reward_hidden): the reward head's goal input,
        computed once per query by a planner."""
        return F.elu(self.goal_in(goal_embed))

    def _overshooting(self, h: torch.Tensor, s: torch.Tensor, actions: torch.Tensor,
                      qm: torch.Tensor, qs: torch.Tensor) -> torch.Tensor:
        """Latent overshooting (``PlaNetCfg.overshooting``): h (B, L, deter), s (B, L,
        stoch) the posterior states, actions (B, L-1, A), qm, qs (B, L, stoch) the
        posteriors (without gradient) -> the mean KL of the d-step predictions, d >= 2."""
        seq = h.shape[1]
        top = min(self.cfg.overshooting, seq - 1)
        # open-loop rollouts from every start t = 0..L-2 at once; after d steps the starts
        # t <= L-1-d are still inside the sequence
        cur = (h[:, :-1], s[:, :-1])
        total, count = h.new_zeros(()), 0
        for d in range(1, top + 1):
            n = seq - d
            hh, sst = cur[0][:, :n], cur[1][:, :n]
            b = hh.shape[0]
            (hh, sst), pm, ps = self.prior((hh.reshape(b * n, -1), sst.reshape(b * n, -1)),
                                           actions[:, d - 1: d - 1 + n].reshape(b * n, -1),
                                           sample=True)
            cur = (hh.reshape(b, n, -1), sst.reshape(b, n, -1))
            if d >= 2:
                k = _kl(qm[:, d:].reshape(b * n, -1), qs[:, d:].reshape(b * n, -1), pm, ps)
                total, count = total + k.sum(), count + k.numel()
        return total / max(count, 1)

    def reward(self, feat: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """(B, deter + stoch), (B, reward_hidden) ``goal_features`` -> (B,) the predicted
        -d(state, goal) / d_scale."""
        return self.reward_net(torch.cat([feat, goal], -1)).squeeze(-1)

    def loss(self, images: torch.Tensor, actions: torch.Tensor, context: torch.Tensor | None,
             goal_images: torch.Tensor, labels: torch.Tensor):
        """images (B, L, 64, 64, 3) uint8, actions (B, L-1, A), context (B, 64, 64, 3) or
        None, goal_images (B, 64, 64, 3), labels (B, L) float -> (loss, metrics)."""
        b, seq = images.shape[:2]
        flat = images.reshape(b * seq, *images.shape[2:])
        ctx = None if context is None else context.repeat_interleave(seq, 0)
        emb = self.embed(flat, ctx).reshape(b, seq, -1)
        state = self.initial(b)
        zero = torch.zeros(b, self.action_dim)
        feats, post, pri = [], [], []
        for t in range(seq):
            a = zero if t == 0 else actions[:, t - 1]
            state, q, p = self.posterior(state, a, emb[:, t], sample=True)
            feats.append(torch.cat(state, -1))
            post.append(q)
            pri.append(p)
        feats = torch.stack(feats, 1)  # (B, L, deter + stoch)
        feat = feats.reshape(b * seq, -1)
        n_dec = max(1, round(self.cfg.recon_share * b * seq))
        pick = torch.randperm(b * seq)[:n_dec] if n_dec < b * seq else torch.arange(b * seq)
        recon = self.decoder(feat[pick])
        rec = 0.5 * (recon - self.pixels(flat[pick])).pow(2).sum((1, 2, 3)).mean()
        qm, qs = (torch.stack(x, 1) for x in zip(*post))
        pm, ps = (torch.stack(x, 1) for x in zip(*pri))
        kl = _kl(qm, qs, pm, ps)
        fn, alpha = self.cfg.free_nats, self.cfg.kl_balance
        if alpha is None:
            kl_loss = torch.clamp(kl.mean(), min=fn)
        else:
            kl_loss = (alpha * torch.clamp(_kl(qm.detach(), qs.detach(), pm, ps).mean(), min=fn)
                       + (1 - alpha) * torch.clamp(_kl(qm, qs, pm.detach(),
                                                       ps.detach()).mean(), min=fn))
        metrics = {}
        if self.cfg.overshooting >= 2 and seq >= 3:
            over = self._overshooting(feats[..., :self.cfg.deter], feats[..., self.cfg.deter:],
                                      actions, qm.detach(), qs.detach())
            kl_loss = kl_loss + self.cfg.overshooting_scale * torch.clamp(over, min=fn)
            metrics["kl_over"] = over.item()
        gctx = None if context is None else context
        g = self.goal_features(self.embed(goal_images, gctx).detach())
        r = self.reward(feat.detach(), g.repeat_interleave(seq, 0))
        r_loss = 0.5 * (r - labels.reshape(-1)).pow(2).mean()
        metrics = {"recon": rec.item() / (3 * 64 * 64), "kl": kl.mean().item(),
                   "reward_mse": 2 * r_loss.item(), **metrics}
        return rec + self.cfg.kl_scale * kl_loss + r_loss, metrics


def _kl(qm: torch.Tensor, qs: torch.Tensor, pm: torch.Tensor, ps: torch.Tensor):
    """KL(N(qm, qs) || N(pm, ps)) of diagonal Gaussians, summed over the last axis."""
    return (torch.log(ps / qs) + (qs ** 2 + (qm - pm) ** 2) / (2 * ps ** 2) - 0.5).sum(-1)


# --- training ----------------------------------------------------------------------------
def _goal_batch(data: TrainingData, states: np.ndarray, ep: np.ndarray, t0: np.ndarray,
                seq: int) -> tuple[np.ndarray, np.ndarray]:
    """Goal (episode, frame) of each sequence: half a later frame of the same episode, half
    a frame of another episode of the same context (any episode without context)."""
    n, t1 = states.shape[:2]
    b = len(ep)
    g_ep, g_t = ep.copy(), np.empty(b, np.int64)
    far = torch.rand(b).numpy() < 0.5
    for i in range(b):
        if far[i]:
            pool = (np.flatnonzero(data.context_index == data.context_index[ep[i]])
                    if data.context_index is not None else None)
            g_ep[i] = (pool[int(torch.randint(0, len(pool), ()))] if pool is not None
                       else int(torch.randint(0, n, ())))
            g_t[i] = int(torch.randint(0, t1, ()))
        else:
            lo = min(t0[i] + seq - 1, t1 - 1)
            g_t[i] = int(torch.randint(lo, t1, ()))
    return g_ep, g_t


def d_scale_of(states: np.ndarray, distance: StateDistance, n_pairs: int = 4000,
               seed: int = 0) -> float:
    """The median state distance over random pairs of the data's frames."""
    rng = np.random.default_rng(seed)
    flat = states.reshape(-1, states.shape[-1])
    i, j = rng.integers(0, len(flat), (2, n_pairs))
    d = np.asarray(distance(flat[i], flat[j]), np.float64)
    return float(max(np.median(d), 1e-6))


def train_planet(data: TrainingData, states: np.ndarray, distance: StateDistance,
                 bundle_dir: str | Path, cfg: PlaNetCfg, *, seed: int = 0,
                 progress: bool = True, overwrite: bool = False,
                 threads: int | None = None) -> CompanionResult:
    """Train PlaNet (C.4) on ``data`` and save it to ``<bundle>/baselines/planet``;
    resumes an interrupted run. ``states`` (N, T+1, S) are the data's true states and
    ``distance`` the task's state distance (the reward head's labels: module docstring).
    Seeds torch's global generator with ``seed``; ``threads`` as for ``train_gcbc``."""
    states = np.asarray(states, np.float32)
    if states.ndim != 3 or states.shape[:2] != data.obs.shape[:2] or states.shape[2] == 0:
        raise ValueError(f"states {states.shape} do not match the dataset's frames "
                         f"{data.obs.shape[:2]} (N, T+1, S with S >= 1): PlaNet's reward is "
                         "labelled from the true states; use a dataset that records them "
                         "(`elast collect`)")
    with torch_threads(threads):
        t0 = time.perf_counter()
        model, parent_sha = parent_bundle(bundle_dir, data)
        out = planet_dir(bundle_dir)
        work = start_companion(out, "planet", "PlaNet baseline", cfg, seed, data,
                               parent_sha, overwrite)
        torch.manual_seed(seed)
        d_scale = d_scale_of(states, distance, seed=seed)
        if d_scale <= 1e-6:
            raise ValueError("the data's states hardly differ (median pair distance "
                             f"{d_scale:.3g}): no reward to learn; check the dataset's states")
        mean = data.mean_image()
        net = PlaNet(cfg, data.action_dim, data.has_context, mean, data.pixel_std(mean),
                     data.mean_context_image(), data.context_pixel_std())
        seq = min(cfg.seq_len, data.obs.shape[1])

        def step(it):
            ep = torch.randint(0, data.n_episodes, (cfg.batch_size,)).numpy()
            start = torch.randint(0, data.obs.shape[1] - seq + 1, (cfg.batch_size,)).numpy()
            frames = start[:, None] + np.arange(seq)[None]
            imgs = torch.from_numpy(data.obs[ep[:, None], frames])
            acts = torch.from_numpy(data.actions[ep[:, None], frames[:, :-1]])
            g_ep, g_t = _goal_batch(data, states, ep, start, seq)
            s_now = states[ep[:, None], frames].reshape(-1, states.shape[-1])
            s_goal = np.repeat(states[g_ep, g_t], seq, 0)
            labels = -np.asarray(distance(s_now, s_goal), np.float32) / d_scale
            ctx = data.context_of(ep)
            return net.loss(imgs, acts, None if ctx is None else torch.from_numpy(ctx),
                            torch.from_numpy(data.obs[g_ep, g_t]),
                            torch.from_numpy(labels.reshape(cfg.batch_size, seq)))
        r = fit("planet", net, step, cfg.iterations, cfg.lr, work, progress=progress,
                grad_clip=cfg.grad_clip, eps=1e-4)
        r2 = fit_reward(net, data, states, distance, d_scale, cfg, work, progress)
        merged = FitResult("planet", r.iterations + r2.iterations,
                           r.resumed_from + r2.resumed_from, r.seconds + r2.seconds,
                           {**r.final_metrics, **{f"head_{k}": v
                                                  for k, v in r2.final_metrics.items()}},
                           r.earlier_seconds + r2.earlier_seconds)
        return finish_companion(out, work, net, PLANET_FORMAT, cfg, seed, model, parent_sha,
                                data, merged, t0, half=True, d_scale=d_scale)


def posterior_features(net: PlaNet, data: TrainingData, work: Path,
                       chunk: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """The finished model's posterior-mean features (N, T+1, F) of every frame, filtered
    over each episode with its actions, and the encoder's features (N, T+1, 1024) of every
    frame (the goals'); cached in ``work`` for a resumed run."""
    path = work / "features.npz"
    if path.exists():
        f = np.load(path)
        return f["feat"], f["embed"]
    n, t1 = data.obs.shape[:2]
    feat = np.empty((n, t1, net.cfg.deter + net.cfg.stoch), np.float32)
    emb_all = np.empty((n, t1, EMBED), np.float32)
    net.eval()
    with torch.no_grad():
        for i in range(0, n, chunk):
            ep = np.arange(i, min(i + chunk, n))
            b = len(ep)
            ctx = data.context_of(ep)
            ctx = None if ctx is None else torch.from_numpy(ctx).repeat_interleave(t1, 0)
            emb = net.embed(torch.from_numpy(data.obs[ep].reshape(b * t1, *data.obs.shape[2:])),
                            ctx).reshape(b, t1, -1)
            state, a = net.initial(b), torch.zeros(b, net.action_dim)
            for t in range(t1):
                if t:
                    a = torch.from_numpy(data.actions[ep, t - 1])
                state, _, _ = net.posterior(state, a, emb[:, t])
                feat[ep, t] = torch.cat(state, -1).numpy()
            emb_all[ep] = emb.numpy()
    tmp = work / "features.tmp.npz"
    with open(tmp, "wb") as f:
        np.savez(f, feat=feat, embed=emb_all)
    tmp.replace(path)
    return feat, emb_all


def fit_reward(net: PlaNet, data: TrainingData, states: np.ndarray, distance: StateDistance,
               d_scale: float, cfg: PlaNetCfg, work: Path, progress: bool) -> FitResult:
    """The reward head's second stage (``PlaNetCfg.reward_iterations``): regress the labels
    on the finished model's posterior features, goals drawn as in the joint stage."""
    feat, emb = posterior_features(net, data, work)
    feat_t, emb_t = torch.from_numpy(feat), torch.from_numpy(emb)
    t1 = feat.shape[1]

    def step(it):
        b = cfg.reward_batch
        ep = torch.randint(0, data.n_episodes, (b,)).numpy()
        t = torch.randint(0, t1, (b,)).numpy()
        g_ep, g_t = _goal_batch(data, states, ep, t, 1)
        labels = -np.asarray(distance(states[ep, t], states[g_ep, g_t]), np.float32) / d_scale
        r = net.reward(feat_t[ep, t], net.goal_features(emb_t[g_ep, g_t]))
        loss = 0.5 * (r - torch.from_numpy(labels)).pow(2).mean()
        return loss, {"reward_mse": 2 * loss.item()}

    head = nn.ModuleList([net.goal_in, net.reward_net])
    return fit("planet_reward", head, step, cfg.reward_iterations, cfg.reward_lr, work,
               progress=progress)


# --- loading -----------------------------------------------------------------------------
class PlaNetWorld:
    """A trained PlaNet for planning (inference only, torch without gradients unless a
    planner asks for them): ``net`` is the PlaNet module, ``d_scale`` the reward's unit."""

    kind = "planet"

    def __init__(self, net: PlaNet, *, env_id: str, action_low: np.ndarray,
                 action_high: np.ndarray, d_scale: float):
        self.net = net.eval()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.env_id, self.d_scale = env_id, float(d_scale)
        self.action_low = np.asarray(action_low, np.float32)
        self.action_high = np.asarray(action_high, np.float32)
        self.action_dim = int(self.action_low.shape[0])
        self.has_context = net.has_context

    def goal(self, image: np.ndarray, context: np.ndarray | None = None) -> torch.Tensor:
        """The reward head's input for a goal image: (1, reward_hidden)."""
        with torch.no_grad():
            return self.net.goal_features(self.embed(image, context))

    def embed(self, image: np.ndarray, context: np.ndarray | None = None) -> torch.Tensor:
        """(64, 64, 3) uint8 -> (1, 1024) features."""
        if self.has_context and context is None:
            raise BundleError(f"the PlaNet baseline for {self.env_id} reads the context "
                              "image: pass it")
        ctx = None if context is None else torch.from_numpy(np.ascontiguousarray(context))[None]
        with torch.no_grad():
            return self.net.embed(torch.from_numpy(np.ascontiguousarray(image))[None], ctx)

    def initial(self):
        return self.net.initial(1)

    def observe(self, state, action: np.ndarray | None, image: np.ndarray,
                context: np.ndarray | None = None):
        """The filtered state after ``action`` (None: the episode's first frame) and the
        observation ``image``: the posterior mean."""
        a = (torch.zeros(1, self.action_dim) if action is None
             else torch.from_numpy(np.asarray(action, np.float32).reshape(1, -1)))
        with torch.no_grad():
            state, _, _ = self.net.posterior(state, a, self.embed(image, context))
        return state

    def decode(self, feat: torch.Tensor) -> np.ndarray:
        """(B, deter + stoch) -> (B, 64, 64, 3) uint8 predicted images."""
        with torch.no_grad():
            return self.net.to_images(self.net.decoder(feat)).numpy()


def load_planet(bundle_dir: str | Path, env_id: str | None = None) -> PlaNetWorld:
    """The PlaNet stored beside the bundle at ``bundle_dir``; refuses one trained beside
    another bundle, or for another ``env_id``."""
    out, conf, state = read_baseline(bundle_dir, "planet", PLANET_FORMAT, "PlaNet baseline",
                                     env_id)
    cfg = cfg_from_dict(PlaNetCfg, conf["cfg"])
    net = PlaNet(cfg, conf["action_dim"], conf["has_context"])
    load_state(net, state, out)
    return PlaNetWorld(net, env_id=conf["env_id"], action_low=conf["action_low"],
                       action_high=conf["action_high"], d_scale=conf["d_scale"])
