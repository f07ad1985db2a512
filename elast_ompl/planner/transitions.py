"""The planner's view of a LatentModel: batched propagation and the rejection tests.

One place defines what a valid transition is (docs/METHOD.md sections 3 and 4), for ELAST's
expansions and edges and for the stock planners' one-state propagator alike:

* an expansion z -> z' = mean_m predict_m(z, a) is valid iff
  log_density(z, z') >= thr(tau_t), variance(z, a) <= thr(tau_e) and z' lies in the
  latent bounds;
* an edge between two existing latents z_i -> z_j is valid iff
  log_density(z_i, z_j) >= thr(tau_t) and variance(z_i, propose_action(z_i, z_j)) <= thr(tau_e),
  and (unless ``edge_replay_tol`` is None) the ensemble mean from z_i under that action lands
  within edge_replay_tol * d_avg of z_j: the edge is executable by the policy.

The variance of a transition is the variance across ensemble members, averaged over the
latent dimensions. With a ``StateValidity`` (the user's OMPL state validity checker and
motion validator, ``elast_ompl.validity.OmplValidity``), an expansion or edge must also
pass it: the learned rejection stays, the user's checks come on top.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.protocols import Calibration, LatentModel

__all__ = ["Expansion", "ModelOutputError", "StateValidity", "TransitionChecker"]

# Reasons a candidate expansion is rejected, as stored in Expansion.reason. The tests run in
# the order bounds, variance (both free with the prediction), the user's validity checks,
# density (a model call).
OK, REJECT_BOUNDS, REJECT_DENSITY, REJECT_VARIANCE, REJECT_INVALID = 0, 1, 2, 3, 4


class StateValidity(Protocol):
    """Validity checks a user adds to the learned ones (``elast_ompl.validity``)."""

    def motions_ok(self, z_from: np.ndarray, z_to: np.ndarray) -> np.ndarray:
        """(K, D), (K, D) -> (K,) bool: the end state and the motion to it are valid."""


class ModelOutputError(FloatingPointError):
    """The model returned NaN/inf or an array of the wrong shape."""


@dataclass
class Expansion:
    """The outcome of propagating B (z, a) pairs.

    Attributes:
        z_next: (B, D) float32, the ensemble mean (member 0 with single_model).
        reason: (B,) int8: OK, REJECT_BOUNDS, REJECT_VARIANCE or REJECT_DENSITY
            (the first test that failed, in that order).
    """

    z_next: np.ndarray
    reason: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.reason == OK


def _check(name: str, arr: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.shape != shape:
        raise ModelOutputError(
            f"model.{name} returned shape {arr.shape}, expected {shape} (see "
            "elast_ompl.protocols.LatentModel; elast_ompl.testing.check_latent_model "
            "checks a model against the protocol)")
    if not np.isfinite(arr).all():
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise ModelOutputError(
            f"model.{name} returned {bad} NaN/inf values for finite inputs; the model is "
            "broken (corrupt weights or an input far outside its training data)")
    return arr


class TransitionChecker:
    """Wraps a LatentModel with the thresholds of one configuration.

    Args:
        model: any LatentModel (bound to its context already).
        cfg: supplies tau_t, tau_e, use_rejection and single_model.
        validity: the user's checks on states and motions (None: the learned ones only);
            they apply with and without the learned rejection.
    """

    def __init__(self, model: LatentModel, cfg: ElastCfg, validity: StateValidity | None = None):
        self.model = model
        self.validity = validity
        self.cal = Calibration.from_any(model.calibration)
        self.dim = int(model.latent_dim)
        self.action_dim = int(model.action_dim)
        self.n_members = int(model.n_members)
        self.use_rejection = bool(cfg.use_rejection)
        self.single_model = bool(cfg.single_model)
        self.use_variance = self.use_rejection and not self.single_model and self.n_members > 1
        self.density_thr = float(self.cal.log_density_threshold(cfg.tau_t))
        self.variance_thr = float(self.cal.variance_threshold(cfg.tau_e))
        self.replay_tol = (None if cfg.edge_replay_tol is None
                           else float(cfg.edge_replay_tol) * float(self.cal.d_avg))
        self.z_low = np.asarray(self.cal.z_low, np.float32).reshape(self.dim)
        self.z_high = np.asarray(self.cal.z_high, np.float32).reshape(self.dim)
        self.action_low = np.asarray(model.action_low, np.float32).reshape(self.action_dim)
        self.action_high = np.asarray(model.action_high, np.float32).reshape(self.action_dim)
        self.n_model_samples = 0  # samples passed through predict (a cost counter)

    # --- one verb per model call, with the output checked -----------------------------
    def predict(self, z: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, D), (B, A) -> mean (B, D) float32 and variance (B,) float32."""
        b = z.shape[0]
        self.n_model_samples += b
        out = _check("predict", self.model.predict(z, a), (self.n_members, b, self.dim))
        if self.single_model:
            return np.asarray(out[0], np.float32), np.zeros(b, np.float32)
        mean = out.sum(axis=0) * np.float32(1.0 / self.n_members)
        dev = out - mean
        var = np.einsum("mbd,mbd->b", dev, dev) * np.float32(1.0 / (self.n_members * self.dim))
        return mean, var

    def replay_error(self, latents: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """How far each step of a path misses when replayed: latents (L, D), actions
        (L-1, A) -> (L-1,) float32 distances between the ensemble-mean prediction of
        (latents[i], actions[i]) and latents[i+1] (``PlanResult.replay_error``; 0 up to
        float round-off for propagated edges, ``REPLAY_ATOL``)."""
        if actions.shape[0] == 0:
            return np.zeros(0, np.float32)
        mean, _ = self.predict(latents[:-1], actions)
        return np.linalg.norm(mean - latents[1:], axis=1).astype(np.float32)

    def log_density(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        return _check("log_density", self.model.log_density(z, z_next), (z.shape[0],))

    def propose_action(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        return _check("propose_action", self.model.propose_action(z, z_next),
                      (z.shape[0], self.action_dim)).astype(np.float32, copy=False)

    # --- the tests --------------------------------------------------------------------
    def in_bounds(self, z: np.ndarray) -> np.ndarray:
        return np.all((z >= self.z_low) & (z <= self.z_high), axis=1)

    def propagate(self, z: np.ndarray, a: np.ndarray) -> Expansion:
        """Propagate (B, D) latents with (B, A) actions; apply the tests that come free with
        the prediction (bounds, then variance). The density test is ``density_ok``: the
        planner runs it only on candidates that survive the r_discard test."""
        z_next, var = self.predict(z, a)
        ok = self.in_bounds(z_next)
        reason = np.where(ok, OK, REJECT_BOUNDS).astype(np.int8)
        if self.use_variance:
            reason[ok & (var > self.variance_thr)] = REJECT_VARIANCE
        return Expansion(z_next=z_next, reason=reason)

    def density_ok(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        """(K,) bool: the transitions pass the density test (all True without rejection)."""
        if not self.use_rejection or z.shape[0] == 0:
            return np.ones(z.shape[0], bool)
        return self.log_density(z, z_next) >= self.density_thr

    def user_ok(self, z: np.ndarray, z_next: np.ndarray) -> np.ndarray:
        """(K,) bool: the user's validity checks pass (all True without them). The planner
        runs them last, on the candidates every other test kept: each is a call into the
        user's Python checker."""
        if self.validity is None or z.shape[0] == 0:
            return np.ones(z.shape[0], bool)
        return np.asarray(self.validity.motions_ok(z, z_next), bool)

    def expand(self, z: np.ndarray, a: np.ndarray) -> Expansion:
        """``propagate``, then ``density_ok`` and ``user_ok`` on the survivors: every test
        at once."""
        exp = self.propagate(z, a)
        live = np.flatnonzero(exp.reason == OK)
        exp.reason[live[~self.density_ok(z[live], exp.z_next[live])]] = REJECT_DENSITY
        live = np.flatnonzero(exp.reason == OK)
        exp.reason[live[~self.user_ok(z[live], exp.z_next[live])]] = REJECT_INVALID
        return exp

    def check_edges(self, z_from: np.ndarray, z_to: np.ndarray,
                    replay: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Validity of K edges between existing latents, and the policy's action for each.

        Args:
            replay: (K,) bool, which edges get the executability test (None: all).

        Returns:
            valid: (K,) bool; actions: (K, A) float32 = propose_action(z_from, z_to).
        """
        k = z_from.shape[0]
        if k == 0:
            return np.zeros(0, bool), np.zeros((0, self.action_dim), np.float32)
        actions = self.propose_action(z_from, z_to)
        if not self.use_rejection:
            valid = np.ones(k, bool)
            if self.validity is not None:
                valid &= np.asarray(self.validity.motions_ok(z_from, z_to), bool)
            return valid, actions
        valid = self.log_density(z_from, z_to) >= self.density_thr
        replay_tol = self.replay_tol
        if replay is not None and not np.any(replay):
            replay_tol = None
        if (self.use_variance or replay_tol is not None) and valid.any():
            live = np.flatnonzero(valid)
            mean, var = self.predict(z_from[live], actions[live])
            bad = np.zeros(len(live), bool)
            if self.use_variance:
                bad |= var > self.variance_thr
            if replay_tol is not None:
                far = np.linalg.norm(mean - z_to[live], axis=1) > replay_tol
                bad |= far if replay is None else far & np.asarray(replay, bool)[live]
            valid[live[bad]] = False
        if self.validity is not None and valid.any():
            live = np.flatnonzero(valid)
            valid[live] = np.asarray(self.validity.motions_ok(z_from[live], z_to[live]), bool)
        return valid, actions
