"""The ensemble-mean StatePropagator for OMPL's stock control planners (RRT, EST, KPIECE1).

OMPL calls a state propagator once per state, so this is the one place a model is called
one state at a time (ELAST itself never calls it: it propagates whole batches in numpy).
A rejected transition (density below thr(tau_t), variance above thr(tau_e), or a successor
outside the latent bounds) is written as a state outside the bounds; the validity checker
(``validity.bounds_checker``: ``satisfiesBounds``) then rejects it, so every stock planner
respects exactly the rejection ELAST applies (MEASURED.md: tested on a 2-D wall).

Cost of one call, measured through ``si.propagate`` on the 2-core dev machine (one BLAS
thread, busy machine): 9-12 us of Python, conversion and checking on top of the model's own
B = 1 calls (``predict``, then ``log_density`` when the successor is in bounds and passes
the variance test). With ELAST-size random-weight MLPs (``testing.RandomMLPModel``, whose
B = 1 predict + log_density take about 31 us) one call costs about 40 us, so RRT / EST /
KPIECE1 reach about 17k / 23k / 23k propagations a second, against about 95k candidate
expansions a second for ELAST's batched loop on the same model.
"""

from __future__ import annotations

import math

import numpy as np
from ompl import base as ob
from ompl import control as oc

from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.planner.transitions import ModelOutputError, TransitionChecker
from elast_ompl.protocols import LatentModel

__all__ = ["LatentPropagator"]


class LatentPropagator:
    """A callable ``(start, control, duration, result)`` for ``si.setStatePropagator``.

    Kept lean: the input state is read with one slice, the buffers are preallocated, the
    model is called once per step with B = 1 (predict, then log_density only when the
    successor is in bounds), and the result is written with one slice. It holds no OMPL
    object (holding the SpaceInformation would make a reference cycle through C++ that
    outlives the interpreter, see ``spaces``).

    Args:
        model: the LatentModel; cfg: supplies tau_t, tau_e, use_rejection, single_model
            (None: the defaults).

    Attributes:
        n_calls: propagations made (one per model step), the stock planners' iteration
            count for an equal-budget comparison with ELAST.
        n_rejected: propagations rejected (written out of bounds).
    """

    def __init__(self, model: LatentModel, cfg: ElastCfg | None = None):
        self.checker = TransitionChecker(model, cfg if cfg is not None else ElastCfg())
        ck = self.checker
        self.model = model
        self.dim, self.action_dim = ck.dim, ck.action_dim
        self._z = np.zeros((1, self.dim), np.float32)
        self._a = np.zeros((1, self.action_dim), np.float32)
        self._arange_a = range(self.action_dim)
        self._low, self._high = ck.z_low, ck.z_high
        self._inv_m = np.float32(1.0 / ck.n_members)
        self._inv_md = np.float32(1.0 / (ck.n_members * ck.dim))
        span = float(np.max(ck.z_high - ck.z_low))
        self.out_of_bounds = float(ck.z_high[0]) + 1.0 + span  # well outside, never clipped
        self.n_calls = 0
        self.n_rejected = 0

    def step(self, z: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, bool]:
        """One model step for (1, D), (1, A): (successor (1, D) float32, valid)."""
        ck = self.checker
        out = self.model.predict(z, a)
        if ck.single_model:
            mean = out[0]
        else:
            mean = out.sum(axis=0)
            mean *= self._inv_m
        if not ((mean >= self._low) & (mean <= self._high)).all():
            if not np.isfinite(mean).all():  # NaN fails the bounds test: tell it apart
                raise ModelOutputError("model.predict returned NaN/inf for finite inputs")
            return mean, False
        if ck.use_rejection:
            if ck.use_variance:
                dev = out - mean
                if float(np.einsum("mbd,mbd->", dev, dev)) * self._inv_md > ck.variance_thr:
                    return mean, False
            dens = float(self.model.log_density(z, mean)[0])
            if math.isnan(dens):
                raise ModelOutputError("model.log_density returned NaN for finite inputs")
            if dens < ck.density_thr:
                return mean, False
        return mean, True

    def __call__(self, start: ob.State, control: oc.Control, duration: float,
                 result: ob.State) -> None:
        d = self.dim
        z, a = self._z, self._a
        z[0] = start[0:d]
        a[0] = [control[j] for j in self._arange_a]
        valid = True
        for _ in range(max(1, round(duration))):  # duration is in model steps (step 1)
            self.n_calls += 1
            nxt, valid = self.step(z, a)
            if not valid:
                break
            z[0] = nxt[0]
        if valid:
            result[0:d] = z[0].tolist()
        else:
            self.n_rejected += 1
            result[0] = self.out_of_bounds
