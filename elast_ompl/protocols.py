"""The contract between the planner and any learned (or analytic) latent model.

The planner plugin depends only on this protocol: it never imports torch, the training
code or a simulator. Every array crossing it is float32 numpy (images: uint8), batched on
the leading axis, so the planner's hot loop makes few, large calls.

Shapes: ``B`` batch, ``D`` latent dimension (16 for ELAST), ``A`` action dimension,
``M`` ensemble members, ``H, W`` image size (64, 64).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Calibration", "LatentModel", "calibrate"]


#: appendix Table 3: r_neigh = 1.5 d_avg (choose-parent, rewiring, the default goal radius)
#: and r_discard = 0.5 d_avg; ``ElastCfg.r_neigh_scale`` and ``r_discard_scale`` default to
#: these
R_NEIGH_SCALE = 1.5
R_DISCARD_SCALE = 0.5


@dataclass(frozen=True)
class Calibration:
    """Data-derived constants the planner needs (docs/METHOD.md section 3).

    All quantities are measured on the model's own training transitions.

    Attributes:
        d_avg: mean latent distance between consecutive data states.
        z_low, z_high: (D,) latent bounds: the data's range plus a margin. They bound the
            OMPL state space.
        log_density_thresholds: tau_t (percent) -> the tau_t-th percentile of
            ``log_density`` over the data transitions. A transition scoring below it is
            rejected.
        variance_thresholds: tau_e (percent) -> the tau_e-th percentile of the ensemble's
            predictive variance over the data transitions. A transition above it is rejected.
    """

    d_avg: float
    z_low: np.ndarray
    z_high: np.ndarray
    log_density_thresholds: dict[int, float] = field(default_factory=dict)
    variance_thresholds: dict[int, float] = field(default_factory=dict)

    @property
    def r_neigh(self) -> float:
        """Neighbourhood radius at Table 3's scale: ``R_NEIGH_SCALE`` d_avg (a planner with
        another ``ElastCfg.r_neigh_scale`` uses its own)."""
        return R_NEIGH_SCALE * self.d_avg

    @property
    def r_discard(self) -> float:
        """Discard radius at Table 3's scale: ``R_DISCARD_SCALE`` d_avg."""
        return R_DISCARD_SCALE * self.d_avg

    def log_density_threshold(self, tau_t: float) -> float:
        """Threshold for tau_t percent; raises KeyError with the calibrated values listed."""
        return _lookup(self.log_density_thresholds, tau_t, "tau_t")

    def variance_threshold(self, tau_e: float) -> float:
        """Threshold for tau_e percent; raises KeyError with the calibrated values listed."""
        return _lookup(self.variance_thresholds, tau_e, "tau_e")

    @classmethod
    def from_transitions(cls, z: np.ndarray, z_next: np.ndarray, log_density: np.ndarray,
                         variance: np.ndarray, margin: float = 0.1) -> Calibration:
        """docs/METHOD.md section 3 on data transitions.

        Args:
            z, z_next: (N, D) consecutive data latents.
            log_density: (N,) the density model's score of each data transition.
            variance: (N,) the ensemble's predictive variance of each (z, a) of the data.
            margin: the latent bounds are the data's range widened by this fraction of it.
        """
        zz = np.vstack([z, z_next])
        lo, hi = zz.min(axis=0), zz.max(axis=0)
        pad = margin * (hi - lo) + 1e-6
        return cls(
            d_avg=float(np.linalg.norm(z_next - z, axis=1).mean()),
            z_low=(lo - pad).astype(np.float32), z_high=(hi + pad).astype(np.float32),
            log_density_thresholds={t: float(np.percentile(log_density, t))
                                    for t in (1, 2, 3, 5)},
            variance_thresholds={t: float(np.percentile(variance, t)) for t in (95, 98, 99)})

    @classmethod
    def from_any(cls, obj: object) -> Calibration:
        """Build from any object with the same attributes (training's own calibration
        record satisfies this without importing elast_ompl)."""
        if isinstance(obj, cls):
            return obj
        try:
            return cls(
                d_avg=float(obj.d_avg),
                z_low=np.asarray(obj.z_low, dtype=np.float32),
                z_high=np.asarray(obj.z_high, dtype=np.float32),
                log_density_thresholds={int(k): float(v)
                                        for k, v in obj.log_density_thresholds.items()},
                variance_thresholds={int(k): float(v)
                                     for k, v in obj.variance_thresholds.items()},
            )
        except AttributeError as e:
            raise TypeError(f"{type(obj).__name__} is not a calibration record: {e}") from e


def _lookup(table: dict[int, float], key: float, name: str) -> float:
    for k, v in table.items():
        if float(k) == float(key):
            return float(v)
    raise KeyError(
        f"{name}={key} was not calibrated for this model; calibrated values: "
        f"{sorted(table)}. Pick one of those or recalibrate the model."
    )


@runtime_checkable
class LatentModel(Protocol):
    """What ELAST (and the stock OMPL planners through the adapters) need from a model.

    A model for a parameterised environment is bound to one context before planning
    (``bind_context``); the planner only ever sees a bound (or context-free) model.
    """

    latent_dim: int
    action_dim: int
    n_members: int
    action_low: np.ndarray  # (A,) float32
    action_high: np.ndarray  # (A,) float32
    calibration: Calibration  # or any object with Calibration's attributes

    def encode(self, images: np.ndarray) -> np.ndarray:
        """images: (B, H, W, 3) uint8 -> z: (B, D) float32."""
        ...

    def predict(self, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        """z: (B, D), a: (B, A) float32 -> next latents of every member: (M, B, D) float32."""
        ...

    def log_density(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        """z, z_next: (B, D) float32 -> (B,) float32 score of the transition z -> z_next.

        Higher is more plausible. Only its comparison against the calibrated thresholds
        matters, so it may be off by a constant (an NCE logit is).
        """
        ...

    def propose_action(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        """z, z_next: (B, D) float32 -> (B, A) float32: the policy's action for that step."""
        ...

    def bind_context(self, context_image: np.ndarray | None) -> LatentModel:
        """Return the model conditioned on one context image ((H, W, 3) uint8), or itself
        when the environment has no context (then ``context_image`` must be None)."""
        ...


def calibrate(model: LatentModel, z: np.ndarray, a: np.ndarray, z_next: np.ndarray,
              margin: float = 0.1) -> Calibration:
    """The Calibration of ``model`` from your own transitions: latents z (N, D) of the
    data's states, the actions a (N, A) taken and the latents z_next (N, D) that followed
    (encode your images with the model first). Scores every transition with the model's
    ``log_density`` and ``predict`` (the variance across its members), then takes the
    percentiles of docs/METHOD.md section 3; set the result as ``model.calibration``."""
    z = np.ascontiguousarray(z, np.float32)
    a = np.ascontiguousarray(a, np.float32)
    z_next = np.ascontiguousarray(z_next, np.float32)
    if z.ndim != 2 or z.shape != z_next.shape or a.ndim != 2 or a.shape[0] != z.shape[0]:
        raise ValueError(f"need z (N, D), a (N, A), z_next (N, D); got {z.shape}, {a.shape}, "
                         f"{z_next.shape}")
    logd, var = [], []
    for i in range(0, len(z), 4096):  # in batches: the model's memory stays small
        sl = slice(i, i + 4096)
        logd.append(np.asarray(model.log_density(z[sl], z_next[sl]), np.float64))
        out = np.asarray(model.predict(z[sl], a[sl]), np.float64)  # (M, B, D)
        var.append(((out - out.mean(0)) ** 2).mean(axis=(0, 2)))
    return Calibration.from_transitions(z, z_next, np.concatenate(logd), np.concatenate(var),
                                        margin)
