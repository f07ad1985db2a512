"""Execution feedback for the MPC loop: transitions seen to be blocked become invalid.

A learned model can be wrong about one scene: on BlockParam8 the 16-d context vector does
not tell the dynamics exactly where eight obstacles lie, so a plan may push the block into
an obstacle the model does not see, and every replan, on the same model, plans the same
push again (docs/MODELS.md, "BlockParam8"). The executor, though, observes what happened:
the model predicted a step of length L along a direction u, and the system moved much less
than L along u. That is evidence that transitions from there in that direction have no
density in this scene, the same kind of evidence the density model's rejection encodes.

``BlockedMemory`` keeps such observations for one episode, and ``FeedbackModel`` wraps a
LatentModel so that every transition z -> z' that passes within ``radius`` of a recorded
start latent, heading within the recorded direction's cone, gets ``BLOCKED_LOG_DENSITY``.
Every planner that tests transitions with the density (ELAST and OMPL's stock planners,
through ``TransitionChecker``) and the executor's shortcut test then avoid them on the next
replan, which is lazy edge invalidation as in lazy roadmap planners, applied to a learned
model; for CEM and collocation, which do not test the density, the wrapper also predicts
such a push to stay put. The trained models themselves are not changed. The MPC loops
(``elast_ompl.mpc``, ``elast_ompl.baselines``) use it when ``MPCCfg.feedback`` is set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from elast_ompl.protocols import Calibration, LatentModel

__all__ = ["BLOCKED_LOG_DENSITY", "BlockedMemory", "FeedbackCfg", "FeedbackModel"]

#: the log density given to a transition the memory blocks (finite: the planners check
#: model outputs for NaN/inf, and any calibrated threshold lies far above it).
BLOCKED_LOG_DENSITY = -1.0e9


@dataclass(frozen=True)
class FeedbackCfg:
    """When an executed step counts as blocked, and what a record blocks.

    Lengths are in units of the model's d_avg (mean latent step of the training data).

    ``MPCCfg.feedback = None`` turns feedback off.

    Attributes:
        min_predicted: the model's predicted step must be at least this long (shorter
            predictions carry no direction worth blocking). Too small: every hesitant step
            records a block.
        max_progress: blocked when the observed step's progress along the predicted
            direction is below this fraction of the predicted length. Too large: slow but
            free motion records blocks; too small: a block sliding along a face is missed.
        radius: a record blocks transitions whose segment z -> z' passes within this
            distance of the recorded start. Too small: the next plan starts one step
            beside the record and pushes again; too large: free space around an obstacle
            is closed, and a narrow passage with it.
        cos_min: ... and whose direction is within arccos(cos_min) of the recorded one.
            0.5 blocks a 60-degree cone: sideways motion along the obstacle stays allowed.
        max_records: the oldest records are dropped beyond this many. Every blocked step
            is recorded, a repeated push too: the latents of a block pressed against a face
            scatter, and each record widens the blocked patch along it.
    """

    min_predicted: float = 0.5
    max_progress: float = 0.3
    radius: float = 1.5
    cos_min: float = 0.5
    max_records: int = 128

    def __post_init__(self) -> None:
        if not (self.min_predicted > 0 and 0 < self.max_progress < 1 and self.radius > 0
                and -1 < self.cos_min < 1 and self.max_records >= 1):
            raise ValueError(
                "FeedbackCfg needs min_predicted > 0, 0 < max_progress < 1, radius > 0, "
                f"-1 < cos_min < 1 and max_records >= 1; got {self}")


class BlockedMemory:
    """Blocked-transition records of one episode: start latents and unit directions."""

    def __init__(self, cfg: FeedbackCfg, d_avg: float, latent_dim: int):
        if not d_avg > 0:
            raise ValueError(f"d_avg must be positive, got {d_avg}")
        self.cfg = cfg
        self.d_avg = float(d_avg)
        self.starts = np.zeros((0, latent_dim), np.float32)
        self.directions = np.zeros((0, latent_dim), np.float32)

    def __len__(self) -> int:
        return len(self.starts)

    def observe(self, z: np.ndarray, z_pred: np.ndarray, z_obs: np.ndarray) -> bool:
        """Record the step z -> z_obs if it fell short of the prediction z_pred; True if
        recorded."""
        z = np.asarray(z, np.float32)
        pred = np.asarray(z_pred, np.float32) - z
        length = float(np.linalg.norm(pred))
        if length < self.cfg.min_predicted * self.d_avg:
            return False
        u = pred / length
        progress = float(np.dot(np.asarray(z_obs, np.float32) - z, u))
        if progress >= self.cfg.max_progress * length:
            return False
        self.starts = np.vstack([self.starts, z[None]])
        self.directions = np.vstack([self.directions, u[None].astype(np.float32)])
        if len(self.starts) > self.cfg.max_records:
            self.starts = self.starts[-self.cfg.max_records:]
            self.directions = self.directions[-self.cfg.max_records:]
        return True

    def blocked(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        """(K,) bool: the transitions z -> z_next (K, D) that a record blocks."""
        k = z.shape[0]
        if len(self.starts) == 0 or k == 0:
            return np.zeros(k, bool)
        d = (z_next - z).astype(np.float32)  # (K, D)
        dn = np.linalg.norm(d, axis=1)  # (K,)
        moving = dn > 1e-6 * self.d_avg
        u = d / np.maximum(dn, 1e-12)[:, None]
        aligned = (u @ self.directions.T) >= self.cfg.cos_min  # (K, R)
        # squared distance from each record's start s to each segment z -> z + d, in
        # matrix products only (CEM asks this of 1000 rollouts at every horizon step):
        # rel = s - z, t = clip(rel.d / |d|^2, 0, 1), dist^2 = |rel|^2 - 2 t rel.d + t^2 |d|^2
        z = z.astype(np.float32, copy=False)
        s = self.starts
        rel_d = s @ d.T - np.einsum("kd,kd->k", z, d)[None, :]  # (R, K)
        rel2 = ((s * s).sum(1)[:, None] - 2.0 * (s @ z.T)
                + np.einsum("kd,kd->k", z, z)[None, :])  # (R, K)
        d2 = (dn * dn)[None, :]
        t = np.clip(rel_d / np.maximum(d2, 1e-12), 0.0, 1.0)
        dist2 = rel2 - 2.0 * t * rel_d + t * t * d2
        near = (dist2 <= (self.cfg.radius * self.d_avg) ** 2).T  # (K, R)
        # A start just beyond the record (along its direction) is blocked too: the latents
        # of a block pressed against a face scatter along it (a variant sparing such starts
        # did worse on validation cases, docs/PLANNER.md).
        return moving & np.any(aligned & near, axis=1)


class FeedbackModel:
    """A LatentModel corrected by what one episode's execution has shown.

    ``observe`` compares each executed step with the wrapped model's prediction and records
    it in ``memory`` when it fell short. For the transitions a record blocks,
    ``log_density`` is ``BLOCKED_LOG_DENSITY``: the planners that test the density (ELAST,
    the stock planners, the executor's shortcut test) reject them. With ``stay_put``,
    ``predict``/``rollout`` (and the prediction of the fused ``predict_with_vjp``) also keep
    the latent where it is, as the system did: for the
    trajectory optimisers, which do not test the density (for the tree planners a
    prediction that goes nowhere would pass the density test as a zero-length motion, so
    they get the plain prediction and the density says no). Everything else is the
    wrapped model's.
    """

    def __init__(self, model: LatentModel, cfg: FeedbackCfg,
                 memory: BlockedMemory | None = None, *, stay_put: bool = False):
        self._model = model
        self.cfg = cfg
        self.stay_put = bool(stay_put)
        self.memory = memory if memory is not None else memory_for(model, cfg)

    def __getattr__(self, name):  # latent_dim, action_dim, calibration, encode, ...
        # predict_mean_vjp too: collocation's gradients stay the wrapped model's (the
        # correction is a step function; its residuals still see it through predict)
        attr = getattr(self._model, name)
        if name == "predict_with_vjp":  # the fused pass: corrected prediction, plain VJP
            def fused(z, a):
                out, vjp = attr(z, a)
                return self._stay_put(z, np.asarray(out)), vjp
            return fused
        return attr

    def observe(self, z: np.ndarray, a: np.ndarray, z_obs: np.ndarray) -> bool:
        """Record the executed step z --a--> z_obs if it fell short of the wrapped model's
        ensemble-mean prediction; True if recorded."""
        z = np.asarray(z, np.float32).reshape(1, -1)
        a = np.asarray(a, np.float32).reshape(1, -1)
        pred = np.asarray(self._model.predict(z, a), np.float32).mean(axis=0)[0]
        if not np.isfinite(pred).all():
            return False  # the planners report a broken model themselves
        return self.memory.observe(z[0], pred, z_obs)

    def log_density(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        out = np.asarray(self._model.log_density(z, z_next))
        if len(self.memory) == 0 or out.shape != (np.asarray(z).shape[0],):
            return out  # a wrong shape is the checker's to report
        blocked = self.memory.blocked(np.asarray(z, np.float32), np.asarray(z_next, np.float32))
        if blocked.any():
            out = out.astype(np.float32, copy=True)
            out[blocked] = BLOCKED_LOG_DENSITY
        return out

    def predict(self, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        return self._stay_put(z, np.asarray(self._model.predict(z, a)))

    def _stay_put(self, z: np.ndarray, out: np.ndarray) -> np.ndarray:
        if (not self.stay_put or len(self.memory) == 0 or out.ndim != 3
                or out.shape[1:] != np.shape(z)):
            return out
        z32 = np.asarray(z, np.float32)
        blocked = self.memory.blocked(z32, out.mean(axis=0).astype(np.float32))
        if blocked.any():
            out = out.astype(np.float32, copy=True)
            out[:, blocked] = z32[blocked]
        return out

    def rollout(self, z0: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(B, D), (B, H, A) -> (B, H + 1, D) ensemble-mean rollouts of the corrected model."""
        fast = getattr(self._model, "rollout", None)
        if (not self.stay_put or len(self.memory) == 0) and fast is not None:
            return np.asarray(fast(z0, actions), np.float32)
        b, h, _ = actions.shape
        out = np.empty((b, h + 1, np.shape(z0)[1]), np.float32)
        out[:, 0] = z0
        for t in range(h):
            out[:, t + 1] = np.asarray(self.predict(out[:, t], actions[:, t]),
                                       np.float32).mean(axis=0)
        return out

    def bind_context(self, context_image: np.ndarray | None) -> "FeedbackModel":
        return FeedbackModel(self._model.bind_context(context_image), self.cfg, self.memory,
                             stay_put=self.stay_put)


def memory_for(model: LatentModel, cfg: FeedbackCfg) -> BlockedMemory:
    """An empty memory scaled to the model's calibration."""
    cal = Calibration.from_any(model.calibration)
    return BlockedMemory(cfg, float(cal.d_avg), int(model.latent_dim))
