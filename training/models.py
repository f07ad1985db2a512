"""The learned models, each with its loss beside it (one verb per method).

Images enter as float tensors (B, C, 64, 64) already scaled to [0, 1] and centred by the
dataset mean image (see ``ImageNormaliser``); centring is what keeps the CPC latent from
collapsing on raw images (docs/SPEED.md "Prototype measurements").
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from training.config import DensityCfg, EncoderCfg, EnsembleCfg, GCBCCfg, PolicyCfg, VAECfg
from training.nets import MLP, ConvDecoder, ConvEncoder, EnsembleMLP

__all__ = [
    "encoder_input", "encoder_channels", "ENCODER_CONTEXT_MODES",
    "ImageNormaliser", "CPCEncoder", "VAEEncoder", "ContextAE", "ContextGlimpse",
    "DynamicsEnsemble", "TransitionDensity", "Policy", "GCBCPolicy", "VisualGCBCPolicy",
]


class ImageNormaliser(nn.Module):
    """uint8 images (B, H, W, C) -> float (B, C, H, W) in channels-last memory: minus the
    dataset mean image, divided by the data's overall pixel std (so the small moving part
    of the scene is not a tiny signal). Both are buffers, saved with the weights."""

    def __init__(self, mean_image: np.ndarray, pixel_std: float = 1.0):
        super().__init__()
        m = torch.as_tensor(np.asarray(mean_image, dtype=np.float32) / 255.0)
        self.register_buffer("mean", m.permute(2, 0, 1).unsqueeze(0).contiguous())
        self.register_buffer("scale", torch.tensor(1.0 / max(float(pixel_std), 1e-3)))

    def forward(self, images_u8: torch.Tensor) -> torch.Tensor:
        x = images_u8.permute(0, 3, 1, 2).float().div_(255.0)  # a channels-last view
        return (x - self.mean) * self.scale


ENCODER_CONTEXT_MODES = ("concat", "difference")


def encoder_input(norm: "ImageNormaliser", images_u8: torch.Tensor,
                  ctx_norm: "ImageNormaliser | None" = None,
                  context_u8: torch.Tensor | None = None, mode: str = "concat") -> torch.Tensor:
    """The encoder's input for uint8 images (B, H, W, 3) and, in parameterised environments,
    their context images (B, H, W, 3): ``concat`` -> (B, 6, H, W), the normalised image and
    context image; ``difference`` -> (B, 3, H, W), (image - context) / 255 on the image
    normaliser's scale (zero wherever the agent is not)."""
    if context_u8 is None:
        return norm(images_u8)
    if mode == "concat":
        return torch.cat([norm(images_u8), ctx_norm(context_u8)], 1)
    if mode == "difference":
        diff = (images_u8.float() - context_u8.float()).permute(0, 3, 1, 2).div_(255.0)
        return diff * norm.scale
    raise ValueError(f"unknown encoder_context {mode!r}: use one of {ENCODER_CONTEXT_MODES}")


def encoder_channels(has_context: bool, mode: str = "concat") -> int:
    if mode not in ENCODER_CONTEXT_MODES:
        raise ValueError(f"unknown encoder_context {mode!r}: use one of {ENCODER_CONTEXT_MODES}")
    return 6 if has_context and mode == "concat" else 3


class CPCEncoder(nn.Module):
    """phi: image -> z, trained with the k-step InfoNCE of appendix Eq. 5 plus K_h times
    the one-step consistency of the forward model h_f that the loss rolls out."""

    def __init__(self, cfg: EncoderCfg, in_channels: int, action_dim: int, ctx_dim: int = 0):
        super().__init__()
        self.cfg = cfg
        self.net = ConvEncoder(in_channels, cfg.latent_dim)
        self.h_f = MLP(cfg.latent_dim + action_dim + ctx_dim, cfg.latent_dim, cfg.hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    def step(self, z: torch.Tensor, a: torch.Tensor, c: torch.Tensor | None = None):
        inp = [z, a] if c is None else [z, a, c]
        return z + self.h_f(torch.cat(inp, -1))

    def loss(self, x: torch.Tensor, actions: torch.Tensor, k_h: float,
             groups: torch.Tensor | None = None, c: torch.Tensor | None = None):
        """x: (B*(k+1), C, H, W) frames of B windows, window-major; actions: (B, k, A);
        groups: (B,) context ids, so negatives come from the same context (the expectation
        over contexts of Eq. 5); c: (B, C) context vectors for h_f."""
        b, k1 = actions.shape[0], actions.shape[1] + 1
        z = self.net(x).view(b, k1, -1)
        z_pred, consistency = z[:, 0], x.new_zeros(())
        for i in range(k1 - 1):
            z_pred = self.step(z_pred, actions[:, i], c)
            consistency = consistency + (z[:, i + 1] - z_pred).pow(2).sum(-1).mean()
        logits = -torch.cdist(z_pred, z[:, -1]).pow(2)  # log f(s_j, s_t), (B, B)
        if groups is not None:
            logits = logits.masked_fill(groups[:, None] != groups[None, :], -math.inf)
        target = torch.arange(b, device=x.device)
        nce = F.cross_entropy(logits, target)
        top1 = (logits.argmax(1) == target).float().mean()
        loss = nce + k_h * consistency
        return loss, {"infonce": nce.item(), "consistency": consistency.item(),
                      "top1": top1.item(), "z_std": z.detach().std(0).mean().item()}


class VAEEncoder(nn.Module):
    """beta-VAE ablation (appendix D.1): same encoder trunk, latent = posterior mean; with
    ``dynamics_weight > 0`` a forward model on the means is trained jointly."""

    def __init__(self, cfg: VAECfg, in_channels: int, action_dim: int, ctx_dim: int = 0):
        super().__init__()
        self.cfg = cfg
        self.net = ConvEncoder(in_channels, 2 * cfg.latent_dim)
        self.decoder = ConvDecoder(cfg.latent_dim, in_channels)
        self.h_f = MLP(cfg.latent_dim + action_dim + ctx_dim, cfg.latent_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)[:, : self.cfg.latent_dim]

    def loss(self, x: torch.Tensor, actions: torch.Tensor, k_h: float = 1.0,
             groups: torch.Tensor | None = None, c: torch.Tensor | None = None):
        b, k1 = actions.shape[0], actions.shape[1] + 1
        flat = x
        mu, logvar = self.net(flat).chunk(2, -1)
        logvar = logvar.clamp(-10, 10)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        recon = (self.decoder(z) - flat).pow(2).sum((1, 2, 3)).mean()
        kl = 0.5 * (mu.pow(2) + logvar.exp() - 1 - logvar).sum(-1).mean()
        loss = recon + self.cfg.beta * kl
        dyn = x.new_zeros(())
        if self.cfg.dynamics_weight > 0:
            m = mu.view(b, k1, -1)
            inp = [m[:, 0], actions[:, 0]] if c is None else [m[:, 0], actions[:, 0], c]
            dyn = (m[:, 1] - m[:, 0] - self.h_f(torch.cat(inp, -1))).pow(2).sum(-1).mean()
            loss = loss + self.cfg.dynamics_weight * k_h * dyn
        return loss, {"recon": recon.item(), "kl": kl.item(), "dyn": dyn.item(),
                      "z_std": mu.detach().std(0).mean().item()}


class ContextAE(nn.Module):
    """Context image -> 16-d vector c (appendix D.7), trained by reconstruction."""

    def __init__(self, context_dim: int = 16, in_channels: int = 3):
        super().__init__()
        self.enc = ConvEncoder(in_channels, context_dim)
        self.dec = ConvDecoder(context_dim, in_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.enc(x)

    def loss(self, x: torch.Tensor):
        recon = (self.dec(self.enc(x)) - x).pow(2).sum((1, 2, 3)).mean()
        return recon, {"recon": recon.item()}


class ContextGlimpse(nn.Module):
    """A window of the context image around the agent, read at a latent state.

    The 16-d context-AE vector cannot say where eight obstacles lie precisely enough for
    the dynamics to learn contact (docs/MODELS.md, "BlockParam8"); what decides whether a
    step is blocked is the scene next to the agent. This module gives the dynamics,
    density and policy that neighbourhood: the context image's grey levels in a square
    window of half width ``radius`` pixels (every ``stride``-th pixel) centred on the
    agent's pixel position, outside the image reading 0 (as dark as a wall).

    Where the agent is comes from the latent, by a linear map ``z -> (col, row)`` fitted
    once after the encoder (``fit``) to the centroid of the pixels where each training
    image differs from its context image: the agent is all that differs, so the targets
    come from the images alone, no simulator state. The window is a step function of z:
    gradients do not flow through it (collocation's dynamics gradients treat it as a
    constant input).
    """

    #: a pixel counts as the agent's when image and context image differ by more than
    #: this (sum of absolute RGB differences, 0-765)
    DIFF_THRESHOLD = 60

    def __init__(self, latent_dim: int, radius: int, stride: int = 2, image_size: int = 64):
        super().__init__()
        if radius < 1 or stride < 1:
            raise ValueError(f"ContextGlimpse needs radius >= 1 and stride >= 1, got "
                             f"{radius}, {stride}")
        self.radius, self.stride, self.image_size = int(radius), int(stride), int(image_size)
        self.register_buffer("weight", torch.zeros(latent_dim + 1, 2))
        off = np.arange(-self.radius, self.radius + 1, self.stride)
        self._off = off
        self.n_features = len(off) ** 2

    # --- the locator ----------------------------------------------------------------
    @classmethod
    def agent_pixels(cls, images: np.ndarray, context: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centroids (N, 2) as (col, row) of the pixels where ``images`` (N, H, W, 3) uint8
        differ from ``context`` ((H, W, 3) or (N, H, W, 3)), and (N,) bool: any such pixel."""
        diff = np.abs(images.astype(np.int16) - context.astype(np.int16)).sum(-1)
        w = (diff > cls.DIFF_THRESHOLD).astype(np.float32)  # (N, H, W)
        mass = w.sum((1, 2))
        h, wd = w.shape[1:]
        col = (w.sum(1) * np.arange(wd, dtype=np.float32)).sum(1)
        row = (w.sum(2) * np.arange(h, dtype=np.float32)).sum(1)
        ok = mass > 0
        out = np.zeros((len(w), 2), np.float32)
        out[ok] = np.stack([col[ok], row[ok]], 1) / mass[ok, None]
        return out, ok

    def fit(self, z: np.ndarray, pixels: np.ndarray) -> float:
        """Least-squares locator z -> pixel (col, row); returns its rms error in pixels."""
        a = np.concatenate([z, np.ones((len(z), 1), z.dtype)], 1).astype(np.float64)
        w, *_ = np.linalg.lstsq(a, pixels.astype(np.float64), rcond=None)
        self.weight.copy_(torch.from_numpy(w.astype(np.float32)))
        return float(np.sqrt(((a @ w - pixels) ** 2).sum(1).mean()))

    def locate(self, z: np.ndarray) -> np.ndarray:
        """(B, D) latents -> (B, 2) pixel (col, row) of the agent."""
        w = self.weight.numpy()
        return z @ w[:-1] + w[-1]

    # --- the window -------------------------------------------------------------------
    def padded_grey(self, context_images: np.ndarray) -> np.ndarray:
        """(C, H, W, 3) uint8 -> (C, H + 2P, W + 2P) float32 grey levels in [0, 1], padded
        with 0 by P = radius + 1 (the window near the border reads outside as dark)."""
        g = np.asarray(context_images, np.float32).mean(-1) / 255.0
        p = self.radius + 1
        return np.pad(g, ((0, 0), (p, p), (p, p)), constant_values=0.0)

    def features(self, z: np.ndarray, grey: np.ndarray,
                 which: np.ndarray | None = None) -> np.ndarray:
        """(B, F) windows at latents z (B, D) of ``grey`` ((C, H', W') from ``padded_grey``);
        ``which`` (B,) picks each row's context (None: context 0 for every row)."""
        p = self.radius + 1
        px = np.rint(self.locate(np.asarray(z, np.float32))).astype(np.int64)
        # a location off the image is clamped to one pixel beyond its edge: the window then
        # reads the padding and a strip of the image's border (training and runtime alike)
        c = np.clip(px[:, 0], -1, self.image_size) + p
        r = np.clip(px[:, 1], -1, self.image_size) + p
        rr = r[:, None, None] + self._off[None, :, None]
        cc = c[:, None, None] + self._off[None, None, :]
        k = np.zeros(len(z), np.int64) if which is None else np.asarray(which, np.int64)
        return grey[k[:, None, None], rr, cc].reshape(len(z), -1).astype(np.float32)


class DynamicsEnsemble(nn.Module):
    """H_f: M forward models h_f(z, a[, c]) -> z', predicting the step z' - z."""

    def __init__(self, cfg: EnsembleCfg, latent_dim: int, action_dim: int, ctx_dim: int,
                 seed: int):
        super().__init__()
        self.cfg = cfg
        seeds = tuple(seed * 101 + m for m in range(cfg.n_members))
        self.net = EnsembleMLP(cfg.n_members, latent_dim + action_dim + ctx_dim, latent_dim,
                               cfg.hidden, seeds)

    def forward(self, inp: torch.Tensor) -> torch.Tensor:
        """inp: (M, B, D+A[+C]) or (B, ...) -> z': (M, B, D)."""
        z = inp[..., : self.net.weights[-1].shape[-1]]
        return z + self.net(inp)

    def loss(self, inp: torch.Tensor, z_next: torch.Tensor):
        """inp: (M, B, in) and z_next: (M, B, D): each member its own minibatch."""
        err = (self(inp) - z_next).pow(2).sum(-1).mean()
        return err, {"mse": err.item()}


class TransitionDensity(nn.Module):
    """psi: NCE classifier of true transitions against Gaussian noise on [z, z' - z (, c)].

    The noise p_n(z'|z) = N(z + mu, diag((s * sigma)^2)) with mu, sigma the mean and std of
    the data's latent steps and s = ``noise_scale``. ``log_density`` = logit + log p_n.
    """

    def __init__(self, cfg: DensityCfg, latent_dim: int, ctx_dim: int,
                 step_mean: np.ndarray, step_std: np.ndarray):
        super().__init__()
        self.cfg = cfg
        self.net = MLP(2 * latent_dim + ctx_dim, 1, cfg.hidden)
        self.register_buffer("step_mean", torch.as_tensor(step_mean, dtype=torch.float32))
        self.register_buffer("noise_std", torch.as_tensor(
            np.asarray(step_std, dtype=np.float32) * cfg.noise_scale))

    def logit(self, z, z_next, c=None):
        inp = [z, z_next - z] if c is None else [z, z_next - z, c]
        return self.net(torch.cat(inp, -1)).squeeze(-1)

    def sample_noise(self, z: torch.Tensor) -> torch.Tensor:
        return z + self.step_mean + torch.randn_like(z) * self.noise_std

    def loss(self, z, z_next, c=None):
        r = self.cfg.noise_ratio
        zr = z.repeat(r, 1)
        cr = None if c is None else c.repeat(r, 1)
        pos = self.logit(z, z_next, c)
        neg = self.logit(zr, self.sample_noise(zr), cr)
        # NCE with r noise samples per datum: the logit estimates log p - log (r p_n).
        loss = F.softplus(-pos).mean() + r * F.softplus(neg).mean()
        acc = 0.5 * ((pos > 0).float().mean() + (neg < 0).float().mean())
        return loss, {"nce": loss.item(), "acc": acc.item()}


class Policy(nn.Module):
    """pi(a | z, z'[, c]): one-step inverse model regressed on the data's actions."""

    def __init__(self, cfg: PolicyCfg, latent_dim: int, action_dim: int, ctx_dim: int):
        super().__init__()
        self.cfg = cfg
        self.net = MLP(2 * latent_dim + ctx_dim, action_dim, cfg.hidden)

    def forward(self, z, z_next, c=None):
        inp = [z, z_next - z] if c is None else [z, z_next - z, c]
        return self.net(torch.cat(inp, -1))

    def loss(self, z, z_next, a, c=None):
        err = (self(z, z_next, c) - a).pow(2).sum(-1).mean()
        return err, {"mse": err.item()}


class GCBCPolicy(nn.Module):
    """CPC-GCBC pi(a | z, z_goal[, c]) (appendix C.3): behavioural cloning on the latents
    of a trained encoder, the goal a future latent of the same trajectory."""

    def __init__(self, cfg: GCBCCfg, latent_dim: int, action_dim: int, ctx_dim: int = 0):
        super().__init__()
        self.cfg = cfg
        self.net = MLP(2 * latent_dim + ctx_dim, action_dim, cfg.hidden)

    def forward(self, z, z_goal, c=None):
        inp = [z, z_goal] if c is None else [z, z_goal, c]
        return self.net(torch.cat(inp, -1))

    def loss(self, z, z_goal, a, c=None):
        err = (self(z, z_goal, c) - a).pow(2).sum(-1).mean()
        return err, {"mse": err.item()}


class VisualGCBCPolicy(nn.Module):
    """Visual GCBC (appendix C.7): the Table 2 CNN on the current and goal image (and the
    context image) stacked as channels -> action. Takes uint8 (B, H, W, 3) tensors and
    normalises them itself, like the encoder, so the mean images travel with the weights."""

    def __init__(self, action_dim: int, mean_image: np.ndarray, pixel_std: float = 1.0,
                 context_mean_image: np.ndarray | None = None, context_pixel_std: float = 1.0):
        super().__init__()
        self.has_context = context_mean_image is not None
        self.normaliser = ImageNormaliser(mean_image, pixel_std)
        if self.has_context:
            self.context_normaliser = ImageNormaliser(context_mean_image, context_pixel_std)
        self.net = ConvEncoder(9 if self.has_context else 6, action_dim)

    def forward(self, images, goal_images, context_images=None):
        x = [self.normaliser(images), self.normaliser(goal_images)]
        if context_images is not None:
            x.append(self.context_normaliser(context_images))
        return self.net(torch.cat(x, 1))

    def loss(self, images, goal_images, a, context_images=None):
        err = (self(images, goal_images, context_images) - a).pow(2).sum(-1).mean()
        return err, {"mse": err.item()}
