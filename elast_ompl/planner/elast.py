"""ELAST as an ``ompl.base.Planner``: works under ``oc.SimpleSetup`` and ``ompl.tools.Benchmark``.

The search is ``ElastSearch`` (pure numpy); this class moves states across the OMPL boundary
exactly twice per query: the start and goal latents in, the solution path out.

Contract (OMPL's ``Planner.h``): ``solve(ptc)`` checks ``ptc`` before every batch, returns
an honest ``PlannerStatus`` and adds an ``oc.PathControl`` with ``addSolutionPath``
(approximate flag and goal difference set). Each ``solve`` is a fresh query with a budget
of ``cfg.n_iter`` iterations (it stops earlier when ``ptc`` fires, or once the path costs
the straight-line lower bound); ``clear`` drops the last tree. The k-th solve of an
instance is seeded ``cfg.seed + k`` (``vary_seed``), so Benchmark runs are independent.

With a learned ``cfg.action_sampler`` the problem's control space is the proposal's noise
box (``planner/actions.py``, ``ProposalControls``) and the path is written in it.

Deliberately not overridden: ``getPlannerData`` (a Python override crashes the process
under ``ompl.tools.Benchmark`` in ompl 2.0.1). The tree is available as numpy arrays from
``tree_arrays()``, and the whole query from ``last_result``.

About OMPL's "correct solution" (``PathControl.check()``, reported by Benchmark): it
re-propagates every control of the path. ELAST's REWIRED and GOAL edges carry the policy's
proposal pi(a | z_i, z_j) and were never propagated, so re-propagating them need not land
on the next state: a path with such edges usually reports "correct solution" false. This
is expected, not an error; ``PlanResult.edge_kinds`` says which edges these are and
``PlanResult.replay_error`` by how much they miss. ``check()`` compares at float epsilon
(1.2e-7) in double precision, so with a float32 model even a propagated edge can fail it:
a single-sample prediction may round differently from the batched one (measured ~1e-7).
"""

from __future__ import annotations

import logging

from ompl import base as ob

from elast_ompl.goals import goal_latent
from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.planner.result import PlanResult, PlanStatus
from elast_ompl.planner.search import ElastSearch
from elast_ompl.planner.tree import TreeSnapshot
from elast_ompl.protocols import LatentModel
from elast_ompl.spaces import arrays_to_path, read_state
from elast_ompl.validity import OmplValidity

__all__ = ["ELAST"]

log = logging.getLogger(__name__)

_STATUS = {
    PlanStatus.EXACT: ob.PlannerStatus.EXACT_SOLUTION,
    PlanStatus.APPROXIMATE: ob.PlannerStatus.APPROXIMATE_SOLUTION,
    PlanStatus.TIMEOUT: ob.PlannerStatus.TIMEOUT,
}


class ELAST(ob.Planner):
    """Expansive Latent Space Trees (Gieselmann and Pokorny, NeurIPS 2022) for OMPL.

    Args:
        si: the problem's ``oc.SpaceInformation`` (a RealVectorStateSpace of the latent
            dimension, see ``elast_ompl.spaces``).
        model: the LatentModel (bound to its context). The planner uses the model directly
            in batches; the SpaceInformation's propagator is not called.
        cfg: ElastCfg (None: the defaults). The goal radius comes from the problem's
            ``ob.GoalState`` threshold.
        name: the planner name OMPL reports.
        vary_seed: the k-th ``solve`` of this instance (k = 0, 1, ...) uses seed
            ``cfg.seed + k``, so repeated runs (``ompl.tools.Benchmark``) are independent
            samples while a fresh instance reproduces its first plan exactly. False: every
            solve uses ``cfg.seed``.
        builtin_checker: the state validity checker the problem itself installed
            (``LatentProblem``: the latent bounds, which the learned model enforces
            already). Whenever the SpaceInformation holds another checker (the user set
            one, ``ss.setStateValidityChecker``), every tree edge must also pass
            ``si.checkMotion`` (that checker and the motion validator), as OMPL's planners
            honour them; the learned rejection stays on top. None: always check.
    """

    def __init__(self, si, model: LatentModel, cfg: ElastCfg | None = None, name: str = "ELAST",
                 vary_seed: bool = True, builtin_checker=None):
        super().__init__(si, name)
        self.model = model
        self.cfg = cfg if cfg is not None else ElastCfg()
        self.vary_seed = bool(vary_seed)
        self._builtin_checker = builtin_checker
        self.n_solves = 0
        self._dim = int(model.latent_dim)
        self._search: ElastSearch | None = None
        self._result: PlanResult | None = None
        if si.getStateDimension() != self._dim:
            raise ValueError(f"the state space has {si.getStateDimension()} dimensions, the "
                             f"model's latent {self._dim}")

    # --- OMPL's planner contract --------------------------------------------------------
    def solve(self, ptc) -> ob.PlannerStatus:
        self._search = self._result = None
        z_start, z_goal, radius, status = self._read_query()
        if status is not None:
            return ob.PlannerStatus(status)
        cfg = self.cfg.replace(seed=self.cfg.seed + self.n_solves) if self.vary_seed else self.cfg
        self.n_solves += 1
        validity = self._user_validity()  # (OMPL's nextStart refused an invalid start)
        try:
            self._search = ElastSearch(self.model, z_start, z_goal, cfg, goal_radius=radius,
                                       validity=validity)
            result = self._search.run(ptc)
        finally:
            if validity is not None:
                validity.close()
            if self._search is not None:
                self._search.checker.validity = None
        self._result = result
        if result.status is not PlanStatus.TIMEOUT:
            self._add_solution(result)
        log.debug("%s", result.summary())
        return ob.PlannerStatus(_STATUS[result.status])

    def clear(self) -> None:
        super().clear()
        self._search = None
        self._result = None

    # --- results as numpy -----------------------------------------------------------------
    @property
    def last_result(self) -> PlanResult | None:
        """The PlanResult of the last ``solve`` (None before the first or after ``clear``)."""
        return self._result

    def tree_arrays(self) -> TreeSnapshot | None:
        """The last search tree as numpy arrays (what ``getPlannerData`` would describe)."""
        return None if self._result is None else self._result.tree

    # --- helpers ----------------------------------------------------------------------
    def _user_validity(self) -> OmplValidity | None:
        """The user's checks when the SpaceInformation holds a checker the problem did not
        install itself, else None (the learned rejection covers the built-in bounds)."""
        si = self.getSpaceInformation()
        checker = si.getStateValidityChecker()
        if checker is None or (self._builtin_checker is not None
                               and checker is self._builtin_checker):
            return None
        return OmplValidity(si)

    def _read_query(self):
        """(z_start, z_goal, radius, None) or (None, None, None, failure status)."""
        pis = self.getPlannerInputStates()
        pis.restart()  # every solve is a fresh query from the (first) start state
        start = pis.nextStart()
        if start is None:
            log.error("%s: the problem has no start state", self.getName())
            return None, None, None, ob.PlannerStatus.INVALID_START
        if not self.getSpaceInformation().satisfiesBounds(start):
            log.error("%s: the start latent lies outside the latent bounds", self.getName())
            return None, None, None, ob.PlannerStatus.INVALID_START
        z_start = read_state(start, self._dim)
        if pis.nextStart() is not None:
            log.warning("%s: several start states; planning from the first", self.getName())
        try:
            z_goal, radius = goal_latent(self.getProblemDefinition().getGoal(), self._dim)
        except TypeError as e:
            log.error("%s: %s", self.getName(), e)
            return None, None, None, ob.PlannerStatus.UNRECOGNIZED_GOAL_TYPE
        return z_start, z_goal, radius, None

    def _add_solution(self, result: PlanResult) -> None:
        controls = result.actions
        if self._search is not None and self._search.controls is not None and (
                self.getSpaceInformation().getControlSpace().getDimension()
                == self._search.controls.dim):
            # the problem's controls are the proposal's noise (``ProposalControls``): write
            # the path in them, so re-propagating it gives the same actions
            controls = self._search.controls.noise(result.latents[:-1], result.actions)
        path = arrays_to_path(self.getSpaceInformation(), result.latents, controls)
        self.getProblemDefinition().addSolutionPath(
            path, not result.exact, float(result.goal_distance), self.getName())
