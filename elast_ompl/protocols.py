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

__all__ = ["Calibration", "LatentModel"]


@dataclass(frozen=True)
class Calibration:
    """Data-derived constants the planner needs (METHOD.md section 3).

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
        """Neighbourhood radius for choose-parent and rewiring: 1.5 d_avg (appendix Table 3)."""
        return 1.5 * self.d_avg

    @property
    def r_discard(self) -> float:
        """New states closer than this to a tree node are discarded: 0.5 d_avg."""
        return 0.5 * self.d_avg

    def log_density_threshold(self, tau_t: float) -> float:
        """Threshold for tau_t percent; raises KeyError with the calibrated values listed."""
        return _lookup(self.log_density_thresholds, tau_t, "tau_t")

    def variance_threshold(self, tau_e: float) -> float:
        """Threshold for tau_e percent; raises KeyError with the calibrated values listed."""
        return _lookup(self.variance_thresholds, tau_e, "tau_e")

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
