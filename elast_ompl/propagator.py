"""The ensemble-mean StatePropagator for OMPL's stock control planners (RRT, EST, KPIECE1).

OMPL calls a state propagator once per state, so this is the one place a model is called
one state at a time (ELAST itself never calls it: it propagates whole batches in numpy).
A rejected transition (density below thr(tau_t), variance above thr(tau_e), or a successor
outside the latent bounds) is written as a state outside the bounds; the validity checker
(``validity.bounds_checker``: ``satisfiesBounds``) then rejects it, so every stock planner
respects exactly the rejection ELAST applies (docs/SPEED.md "Prototype measurements":
tested on a 2-D wall).

A call is the model's two B = 1 calls (``predict``, then ``log_density`` only when the
successor is in bounds and passes the variance test) plus this class's own work (reading
the state and the control, the ensemble mean, the bounds and variance tests, writing the
result), so the stock planners' time is the model's single-state calls. What a call costs
and how many propagations a second each stock planner makes, against ELAST's batched
loop: docs/SPEED.md, "The stock planners' propagator" (``benchmarks/plan_speed.py``).
"""

from __future__ import annotations

import math

import numpy as np
from ompl import base as ob
from ompl import control as oc

from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.planner.neighbors import c_einsum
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
        controls: a ``ProposalControls`` when the control space is a learned proposal's
            noise box (``ElastCfg.action_sampler``): each control is mapped to its action
            given the state before the model step. None: controls are actions.

    Attributes:
        n_calls: propagations made (one per model step), the stock planners' iteration
            count for an equal-budget comparison with ELAST.
        n_rejected: propagations rejected (written out of bounds).
    """

    def __init__(self, model: LatentModel, cfg: ElastCfg | None = None, controls=None):
        self.checker = TransitionChecker(model, cfg if cfg is not None else ElastCfg())
        #: ``ProposalControls`` when the controls are a learned proposal's noise, else None
        self.controls = controls
        self._n_controls = controls.dim if controls is not None else None
        ck = self.checker
        self.model = model
        self.dim, self.action_dim = ck.dim, ck.action_dim
        self._z = np.zeros((1, self.dim), np.float32)
        self._a = np.zeros((1, self.action_dim), np.float32)
        self._arange_a = range(self.action_dim)
        self._low, self._high = ck.z_low, ck.z_high
        self._inv_m = np.float32(1.0 / ck.n_members)
        self._inv_md = np.float32(1.0 / (ck.n_members * ck.dim))
        # the checker's settings as plain attributes (read once per propagation)
        self._single, self._rejection = ck.single_model, ck.use_rejection
        self._variance = ck.use_variance
        self._var_thr, self._dens_thr = ck.variance_thr, ck.density_thr
        span = float(np.max(ck.z_high - ck.z_low))
        self.out_of_bounds = float(ck.z_high[0]) + 1.0 + span  # well outside, never clipped
        self.n_calls = 0
        self.n_rejected = 0

    def step(self, z: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, bool]:
        """One model step for (1, D), (1, A): (successor (1, D) float32, valid)."""
        out = self.model.predict(z, a)
        if self._single:
            mean = out[0]
        else:
            mean = np.add.reduce(out, axis=0)  # = out.sum(axis=0)
            mean *= self._inv_m
        # in bounds (NaN fails the test, as it should)
        if np.count_nonzero((mean >= self._low) & (mean <= self._high)) != self.dim:
            if not np.isfinite(mean).all():  # NaN fails the bounds test: tell it apart
                raise ModelOutputError("model.predict returned NaN/inf for finite inputs")
            return mean, False
        if self._rejection:
            if self._variance:
                dev = out - mean
                if float(c_einsum("mbd,mbd->", dev, dev)) * self._inv_md > self._var_thr:
                    return mean, False
            dens = float(self.model.log_density(z, mean)[0])
            if math.isnan(dens):
                raise ModelOutputError("model.log_density returned NaN for finite inputs")
            if dens < self._dens_thr:
                return mean, False
        return mean, True

    def __call__(self, start: ob.State, control: oc.Control, duration: float,
                 result: ob.State) -> None:
        d = self.dim
        z, a = self._z, self._a
        z[0] = start[0:d]
        if self.controls is None:
            a[0] = [control[j] for j in self._arange_a]
        else:  # the control is proposal noise: its action given this state
            a[0] = self.controls.actions(z, np.array([[control[j] for j in
                                                        range(self._n_controls)]]))[0]
        steps = round(duration)  # in model steps: the step size is 1 (PROPAGATION_STEP_SIZE)
        if steps > 1:
            self._multi_step(z, a, steps, result)
            return
        # one control = one model step (the problem's setting): ``step`` written out
        self.n_calls += 1
        out = self.model.predict(z, a)
        if self._single:
            mean = out[0]
        else:
            mean = np.add.reduce(out, axis=0)
            mean *= self._inv_m
        valid = np.count_nonzero((mean >= self._low) & (mean <= self._high)) == d
        if not valid:
            if not np.isfinite(mean).all():
                raise ModelOutputError("model.predict returned NaN/inf for finite inputs")
        elif self._rejection:
            if self._variance:
                dev = out - mean
                valid = float(c_einsum("mbd,mbd->", dev, dev)) * self._inv_md <= self._var_thr
            if valid:
                dens = float(self.model.log_density(z, mean)[0])
                if math.isnan(dens):
                    raise ModelOutputError("model.log_density returned NaN for finite inputs")
                valid = dens >= self._dens_thr
        if valid:
            result[0:d] = mean[0].tolist()
        else:
            self.n_rejected += 1
            result[0] = self.out_of_bounds

    def _multi_step(self, z: np.ndarray, a: np.ndarray, steps: int, result: ob.State) -> None:
        valid = True
        for _ in range(steps):  # duration is in model steps (step 1)
            self.n_calls += 1
            nxt, valid = self.step(z, a)
            if not valid:
                break
            z[0] = nxt[0]
        if valid:
            result[0:self.dim] = z[0].tolist()
        else:
            self.n_rejected += 1
            result[0] = self.out_of_bounds
