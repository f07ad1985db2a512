"""TrainedLatentModel: a trained bundle behind the planner's LatentModel protocol.

The planner's hot calls (``predict``, ``log_density``, ``propose_action``) run in numpy on
weights exported from torch: for batches of tens to hundreds a numpy MLP beats torch's
per-op overhead on the CPU (docs/SPEED.md "Prototype measurements"). Only ``encode`` runs
the torch CNN.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from training.models import encoder_input

__all__ = ["ModelCalibration", "TrainedLatentModel", "NumpyMLP", "NumpyEnsemble", "check_batch",
           "check_images", "check_out"]


@dataclass(frozen=True)
class ModelCalibration:
    """Same attributes as ``elast_ompl.Calibration`` (docs/METHOD.md section 3)."""

    d_avg: float
    z_low: np.ndarray
    z_high: np.ndarray
    log_density_thresholds: dict[int, float] = field(default_factory=dict)
    variance_thresholds: dict[int, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"d_avg": self.d_avg, "z_low": self.z_low.tolist(),
                "z_high": self.z_high.tolist(),
                "log_density_thresholds": {str(k): v for k, v in
                                           self.log_density_thresholds.items()},
                "variance_thresholds": {str(k): v for k, v in self.variance_thresholds.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> "ModelCalibration":
        return cls(float(d["d_avg"]), np.asarray(d["z_low"], np.float32),
                   np.asarray(d["z_high"], np.float32),
                   {int(k): float(v) for k, v in d["log_density_thresholds"].items()},
                   {int(k): float(v) for k, v in d["variance_thresholds"].items()})


def _leaky(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.2 * x, out=x)


class NumpyMLP:
    """Forward pass of an exported ``nets.MLP``: x (B, in) float32 -> (B, out)."""

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]]):
        self.layers = [(np.ascontiguousarray(w, np.float32), np.asarray(b, np.float32))
                       for w, b in layers]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        last = len(self.layers) - 1
        for i, (w, b) in enumerate(self.layers):
            x = x @ w
            x += b
            if i < last:
                _leaky(x)
        return x


class NumpyEnsemble:
    """Forward pass of an exported ``nets.EnsembleMLP``: x (B, in) -> (M, B, out)."""

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]]):
        self.layers = [(np.ascontiguousarray(w, np.float32), np.asarray(b, np.float32))
                       for w, b in layers]
        self.n_members = self.layers[0][0].shape[0]
        # the transposed weights of the backward pass (views: a contiguous copy is no faster
        # and changes the products' last bits, so collocation's plans would change)
        self._wt = [np.swapaxes(w, 1, 2) for w, _ in self.layers]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        last = len(self.layers) - 1
        for i, (w, b) in enumerate(self.layers):
            x = np.matmul(x, w)  # (B, in) @ (M, in, out) broadcasts to (M, B, out)
            x += b
            if i < last:
                _leaky(x)
        return x

    def forward_for_vjp(self, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """x (B, in) -> ((M, B, out), the leaky-ReLU slopes ``vjp_from`` needs): the forward
        pass of ``__call__`` (the same numbers) keeping what the backward pass reads."""
        slopes, h = [], x
        last = len(self.layers) - 1
        one, leak = np.float32(1.0), np.float32(0.2)
        for i, (w, b) in enumerate(self.layers):
            h = np.matmul(h, w)
            h += b
            if i < last:
                slopes.append(np.where(h > 0, one, leak))  # the leaky ReLU's derivative
                h *= slopes[-1]
        return h, slopes

    def vjp_from(self, slopes: list[np.ndarray], g: np.ndarray,
                 members: tuple[int, ...] | None = None) -> np.ndarray:
        """g (B, out) -> (B, in): the gradient of g . mean over ``members`` of f_m(x), x the
        input of the ``forward_for_vjp`` call that gave ``slopes``."""
        sel = np.zeros(self.n_members, np.float32)
        idx = list(members) if members else list(range(self.n_members))
        sel[idx] = 1.0 / len(idx)
        gh = sel[:, None, None] * np.asarray(g, np.float32)[None]
        for i in range(len(self.layers) - 1, -1, -1):
            if i < len(slopes):
                gh *= slopes[i]
            gh = np.matmul(gh, self._wt[i])
        return gh.sum(0)

    def mean_vjp(self, x: np.ndarray, g: np.ndarray,
                 members: tuple[int, ...] | None = None) -> np.ndarray:
        """g (B, out) -> (B, in): the gradient of g . mean over ``members`` of f_m(x)."""
        return self.vjp_from(self.forward_for_vjp(x)[1], g, members)


def check_batch(name: str, x: np.ndarray, dim: int) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim != 2 or x.shape[1] != dim:
        raise ValueError(f"{name} must have shape (B, {dim}), got {x.shape}")
    if x.dtype != np.float32:
        x = x.astype(np.float32)
    if not np.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or inf")
    return x


def check_out(name: str, y: np.ndarray) -> np.ndarray:
    if not np.isfinite(y).all():
        raise FloatingPointError(
            f"the model's {name} produced NaN or inf from finite inputs; the bundle's "
            "weights are probably corrupt: retrain or reload it")
    return y


class TrainedLatentModel:
    """A trained ELAST model (encoder, dynamics ensemble, NCE density, policy).

    Satisfies ``elast_ompl.LatentModel``. Build it with ``training.load_bundle(path)``.
    For a parameterised environment call ``bind_context(context_image)`` before planning.
    """

    def __init__(self, *, env_id: str, encoder: torch.nn.Module, normaliser: torch.nn.Module,
                 ensemble: NumpyEnsemble, density: NumpyMLP, policy: NumpyMLP,
                 step_mean: np.ndarray, noise_std: np.ndarray,
                 action_low: np.ndarray, action_high: np.ndarray,
                 calibration: ModelCalibration | None, context_ae: torch.nn.Module | None = None,
                 context_normaliser: torch.nn.Module | None = None,
                 context_vector: np.ndarray | None = None, context_image: np.ndarray | None = None,
                 encoder_kind: str = "cpc", member_subset: tuple[int, ...] | None = None,
                 encoder_context: str = "concat", glimpse: torch.nn.Module | None = None,
                 proposal=None, proposal_error: str | None = None):
        self.env_id = env_id
        self.encoder_kind = encoder_kind
        self.encoder_context = encoder_context
        self._encoder, self._norm = encoder.eval(), normaliser.eval()
        self._ensemble, self._density, self._policy = ensemble, density, policy
        self._step_mean = np.asarray(step_mean, np.float32)
        self._noise_std = np.asarray(noise_std, np.float32)
        self._log_norm = float(-np.log(self._noise_std).sum()
                               - 0.5 * len(self._noise_std) * np.log(2 * np.pi))
        self._ctx_ae, self._ctx_norm = context_ae, context_normaliser
        self._c, self._ctx_image = context_vector, context_image
        self._glimpse = glimpse
        self._gmap = (glimpse.padded_grey(context_image[None])
                      if glimpse is not None and context_image is not None else None)
        self.has_context = context_ae is not None
        self.latent_dim = int(self._step_mean.shape[0])
        self.action_low = np.asarray(action_low, np.float32)
        self.action_high = np.asarray(action_high, np.float32)
        self.action_dim = int(self.action_low.shape[0])
        self._members = member_subset
        self.n_members = len(member_subset) if member_subset else ensemble.n_members
        self.calibration = calibration
        # the learned action proposal (``training.proposal``; None: the bundle has none),
        # reading this model's bound context vector
        self._proposal = proposal
        #: why a proposal stored with the bundle did not load (None: none was stored, or
        #: it loaded)
        self.action_proposal_error = proposal_error
        self.action_proposal = (None if proposal is None or (self.has_context and self._c is None)
                                else proposal.with_context(self._c))

    @property
    def stored_action_proposal(self):
        """The bundle's action proposal, whether or not a context is bound (None: the bundle
        has none); ``action_proposal`` is it bound to the context, what the planner draws
        from."""
        return self._proposal

    # --- context --------------------------------------------------------------------
    @property
    def context_vector(self) -> np.ndarray | None:
        """(C,) float32 context-AE vector of the bound context image (a copy), or None when
        no context is bound or the model takes none."""
        return None if self._c is None else self._c.copy()

    def bind_context(self, context_image: np.ndarray | None) -> "TrainedLatentModel":
        if not self.has_context:
            if context_image is not None:
                raise ValueError(f"the model for {self.env_id} takes no context image; "
                                 "pass None")
            return self
        if context_image is None:
            raise ValueError(f"the model for {self.env_id} needs a context image (the scene "
                             "without the agent): call bind_context(env.unwrapped.context_image())")
        img = check_images(np.asarray(context_image)[None])
        with torch.no_grad():
            c = self._ctx_ae(self._ctx_norm(torch.from_numpy(img))).numpy()[0]
        return self._replace(context_vector=c.astype(np.float32), context_image=img[0])

    def with_context_vector(self, context_vector: np.ndarray,
                            context_image: np.ndarray) -> "TrainedLatentModel":
        """The model bound to ``context_image`` whose context-AE vector is already known
        (training's, from the torch context AE), so it is not computed again."""
        return self._replace(context_vector=context_vector, context_image=context_image)

    def single_member(self, member: int = 0) -> "TrainedLatentModel":
        """The same model with one dynamics member (appendix D.3 ablation)."""
        return self._replace(member_subset=(member,))

    def with_proposal(self, proposal, error: str | None = None) -> "TrainedLatentModel":
        """The same model offering ``proposal`` (a ``MixtureProposal``) as its
        ``action_proposal``; or, with ``error``, none, and why (``action_proposal_error``)."""
        return self._replace(proposal=proposal, proposal_error=error)

    def _replace(self, **kw) -> "TrainedLatentModel":
        args = dict(env_id=self.env_id, encoder=self._encoder, normaliser=self._norm,
                    ensemble=self._ensemble, density=self._density, policy=self._policy,
                    step_mean=self._step_mean, noise_std=self._noise_std,
                    action_low=self.action_low, action_high=self.action_high,
                    calibration=self.calibration, context_ae=self._ctx_ae,
                    context_normaliser=self._ctx_norm, context_vector=self._c,
                    context_image=self._ctx_image, encoder_kind=self.encoder_kind,
                    encoder_context=self.encoder_context,
                    member_subset=self._members, glimpse=self._glimpse,
                    proposal=self._proposal, proposal_error=self.action_proposal_error)
        args.update(kw)
        return TrainedLatentModel(**args)

    def _need_context(self):
        if self.has_context and self._c is None:
            raise RuntimeError(f"the model for {self.env_id} is parameterised: call "
                               "bind_context(context_image) first")

    def _with_c(self, z: np.ndarray, *parts: np.ndarray) -> np.ndarray:
        """The nets' input: z, the other parts, then the context vector and, with a
        glimpse, the context image's window at z."""
        if self._c is None:
            return np.concatenate((z, *parts), axis=1)
        c = np.broadcast_to(self._c, (z.shape[0], self._c.shape[0]))
        if self._gmap is None:
            if self._glimpse is not None:
                raise RuntimeError(f"the model for {self.env_id} reads the context image "
                                   "round the agent: bind it with bind_context(context_image)")
            return np.concatenate((z, *parts, c), axis=1)
        g = self._glimpse.features(z, self._gmap)
        return np.concatenate((z, *parts, c, g), axis=1)

    # --- the protocol ---------------------------------------------------------------
    def encode(self, images: np.ndarray, batch_size: int = 256) -> np.ndarray:
        """images: (B, 64, 64, 3) uint8 -> (B, D) float32."""
        self._need_context()
        images = check_images(images)
        out = []
        with torch.no_grad():
            for i in range(0, len(images), batch_size):
                batch = torch.from_numpy(images[i:i + batch_size])
                ctx = None
                if self._ctx_image is not None:
                    ctx = torch.from_numpy(np.repeat(self._ctx_image[None], len(batch), 0))
                x = encoder_input(self._norm, batch, self._ctx_norm, ctx, self.encoder_context)
                out.append(self._encoder(x).numpy())
        z = np.concatenate(out).astype(np.float32) if out else np.zeros((0, self.latent_dim),
                                                                          np.float32)
        return check_out("encoder", z)

    def _dynamics_inputs(self, z: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._need_context()
        z = check_batch("z", z, self.latent_dim)
        a = check_batch("a", a, self.action_dim)
        if len(z) != len(a):
            raise ValueError(f"z and a batch sizes differ: {len(z)} vs {len(a)}")
        return z, a

    def _next_latents(self, out: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The ensemble's (M, B, D) offsets -> the members' next latents."""
        if self._members is not None:
            out = out[list(self._members)]
        out += z
        return check_out("dynamics ensemble", out)

    def _split_vjp(self, g: np.ndarray, gx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The nets' input gradient -> (gz, ga) of z + mean f_m(z, a)."""
        d = self.latent_dim
        return (g + gx[:, :d]).astype(np.float32), gx[:, d:d + self.action_dim].astype(np.float32)

    def predict(self, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        """z: (B, D), a: (B, A) -> (M, B, D) next latents of every member."""
        z, a = self._dynamics_inputs(z, a)
        return self._next_latents(self._ensemble(self._with_c(z, a)), z)

    def rollout(self, z0: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Ensemble-mean rollouts: z0 (B, D), actions (B, H, A) -> (B, H + 1, D), in one
        call (CEM's hot loop: no per-step checks or Python round trips)."""
        self._need_context()
        z0 = check_batch("z0", z0, self.latent_dim)
        actions = np.asarray(actions, np.float32)
        if actions.ndim != 3 or actions.shape[0] != len(z0) or actions.shape[2] != self.action_dim:
            raise ValueError(f"actions must have shape ({len(z0)}, H, {self.action_dim}), "
                             f"got {actions.shape}")
        if not np.isfinite(actions).all():
            raise ValueError("actions contain NaN or inf")
        b, h, _ = actions.shape
        out = np.empty((b, h + 1, self.latent_dim), np.float32)
        out[:, 0] = z0
        for t in range(h):
            y = self._ensemble(self._with_c(out[:, t], actions[:, t]))
            if self._members is not None:
                y = y[list(self._members)]
            out[:, t + 1] = out[:, t] + y.mean(0)
        return check_out("dynamics ensemble", out)

    def predict_mean_vjp(self, z: np.ndarray, a: np.ndarray,
                         g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """g (B, D) . d mean_m(z + f_m(z, a)) / d(z, a) -> (gz (B, D), ga (B, A))."""
        self._need_context()
        z = check_batch("z", z, self.latent_dim)
        a = check_batch("a", a, self.action_dim)
        g = check_batch("g", g, self.latent_dim)
        if not len(z) == len(a) == len(g):
            raise ValueError(f"z, a and g batch sizes differ: {len(z)}, {len(a)}, {len(g)}")
        return self._split_vjp(g, self._ensemble.mean_vjp(self._with_c(z, a), g, self._members))

    def predict_with_vjp(self, z: np.ndarray, a: np.ndarray):
        """``predict(z, a)`` and, from the same forward pass, the VJP of its ensemble mean:
        ``(out (M, B, D), vjp)`` with ``vjp(g (B, D)) -> (gz (B, D), ga (B, A))`` equal to
        ``predict_mean_vjp(z, a, g)``. Collocation's loop needs both at every iteration;
        one pass instead of two (and one glimpse read); what that saves a query:
        docs/BASELINES.md (``benchmarks/collocation_speed.py``)."""
        z, a = self._dynamics_inputs(z, a)
        offsets, slopes = self._ensemble.forward_for_vjp(self._with_c(z, a))
        out = self._next_latents(offsets, z)

        def vjp(g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            g = check_batch("g", g, self.latent_dim)
            if len(g) != len(z):
                raise ValueError(f"g must have one row per transition: {len(z)}, got {len(g)}")
            return self._split_vjp(g, self._ensemble.vjp_from(slopes, g, self._members))

        return out, vjp

    def log_density(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        """(B,) log p(z'|z) up to a constant: NCE logit + log p_n(z'|z)."""
        self._need_context()
        z = check_batch("z", z, self.latent_dim)
        z_next = check_batch("z_next", z_next, self.latent_dim)
        d = z_next - z
        logit = self._density(self._with_c(z, d))[:, 0]
        u = (d - self._step_mean) / self._noise_std
        log_q = self._log_norm - 0.5 * np.einsum("ij,ij->i", u, u)
        return check_out("density model", (logit + log_q).astype(np.float32))

    def propose_action(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        """(B, A) policy action for z -> z_next, clipped to the action bounds."""
        self._need_context()
        z = check_batch("z", z, self.latent_dim)
        z_next = check_batch("z_next", z_next, self.latent_dim)
        a = self._policy(self._with_c(z, z_next - z))
        return check_out("policy", np.clip(a, self.action_low, self.action_high))

    def predictive_variance(self, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        """(B,) ensemble variance of the transition, mean over latent dimensions."""
        return self.predict(z, a).var(0).mean(-1)


def check_images(images: np.ndarray, name: str = "images") -> np.ndarray:
    images = np.asarray(images)
    if images.ndim == 3:
        raise ValueError(f"{name} must be a batch (B, 64, 64, 3); got one image "
                         f"{images.shape}: pass {name}[None]")
    if images.ndim != 4 or images.shape[1:] != (64, 64, 3):
        raise ValueError(f"{name} must have shape (B, 64, 64, 3), got {images.shape}")
    if images.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8 RGB (0-255), got dtype {images.dtype}; "
                         "convert with (img * 255).astype(np.uint8) if they are floats in [0, 1]")
    return np.ascontiguousarray(images)
