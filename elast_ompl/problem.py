"""The latent planning problem in OMPL: the one place the adapters are wired together.

``build_problem(model, z_start, z_goal, cfg)`` returns a ``LatentProblem`` that owns an
``oc.SimpleSetup`` with

* the latent ``RealVectorStateSpace`` (calibration bounds) and the action
  ``RealVectorControlSpace`` (``spaces``), one control = one model step (with a learned
  ``cfg.action_sampler``: the proposal's noise box instead, ``planner/actions.py``, so the
  stock planners draw their controls from the same proposal as ELAST);
* the ensemble-mean ``LatentPropagator`` with rejection-by-out-of-bounds (``propagator``)
  and the ``satisfiesBounds`` validity checker (``validity``);
* an ``ob.GoalState`` at z_goal with threshold = the goal radius (``goals``).

Every planner, ELAST or stock, solves that same problem. ``make_planner(name, ...)`` makes
"elast", "rrt", "est" or "kpiece1" for it, and ``plan_with(name, model, z_start, z_goal,
cfg)`` runs one query with any of them and returns a ``PlanResult``, under the same time
limit or the same iteration budget (model propagations) for all.

OMPL's process-wide settings are left alone unless asked for: its console log level
(``quiet_ompl``, or ``plan_with(..., quiet=True)``) and its global seed generator, from
which the stock planners draw (``seed_ompl``, or ``reseed_ompl=True`` of ``plan_with``,
``build_problem`` and ``LatentProblem.set_planner``: then the same ``cfg.seed`` gives the
same stock plan under an iteration budget). ELAST draws from its own generator
(``cfg.seed``) and needs neither.

OMPL objects alive at interpreter exit make nanobind print pages of "leaked instance"
warnings. ``LatentProblem`` is a context manager; ``close()`` drops every OMPL reference
it holds, and problems still open at exit are closed by an ``atexit`` hook. Results
(``PlanResult``) are plain numpy, so nothing OMPL needs to outlive the ``with`` block.
"""

from __future__ import annotations

import atexit
import dataclasses
import gc
import logging
import time
import weakref
from typing import Self

import numpy as np
from ompl import base as ob
from ompl import control as oc
from ompl import util as ou

from elast_ompl.goals import make_goal
from elast_ompl.planner.actions import ProposalControls
from elast_ompl.planner.cfg import ElastCfg, resolve_goal_radius
from elast_ompl.planner.elast import ELAST
from elast_ompl.planner.result import PlanResult, PlanStatus
from elast_ompl.planner.search import SAME_STATE_ATOL, as_latent
from elast_ompl.propagator import LatentPropagator
from elast_ompl.protocols import Calibration, LatentModel
from elast_ompl.spaces import (
    make_control_space,
    make_state_space,
    new_state,
    path_to_arrays,
    set_model_steps,
)
from elast_ompl.validity import bounds_checker

__all__ = [
    "PLANNER_NAMES",
    "LatentProblem",
    "build_problem",
    "make_planner",
    "stock_budget",
    "plan_with",
    "quiet_ompl",
    "seed_ompl",
]

log = logging.getLogger(__name__)

PLANNER_NAMES = ("elast", "rrt", "est", "kpiece1")
_STOCK = {"rrt": oc.RRT, "est": oc.EST, "kpiece1": oc.KPIECE1}
# Safety net for stock planners under an iteration budget: they could otherwise run forever
# if every propagation were rejected before the budget is spent.
DEFAULT_MAX_TIME_S = 60.0

_open_problems: weakref.WeakSet[LatentProblem] = weakref.WeakSet()


def quiet_ompl(level: str = "warn") -> None:
    """Set OMPL's console log level ("debug", "info", "warn", "error", "none"): a
    process-wide OMPL setting, for a program's entry point (OMPL starts at "debug")."""
    levels = {"debug": ou.LOG_DEBUG, "info": ou.LOG_INFO, "warn": ou.LOG_WARN,
              "error": ou.LOG_ERROR, "none": ou.LOG_NONE}
    ou.setLogLevel(levels[level])


def seed_ompl(seed: int) -> None:
    """Seed OMPL's global seed generator, from which every OMPL random generator created
    afterwards (a stock planner's, its samplers') takes its seed: a process-wide OMPL
    setting.

    OMPL rejects 0, so ``seed`` maps to ``seed mod (2**32 - 1) + 1``. OMPL prints an error
    when seeded after its first generator exists (it still reseeds, and the generators
    created afterwards follow the new seed); that message is silenced here.
    """
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed) % (2**32 - 1) + 1)
    finally:
        ou.setLogLevel(level)


def make_planner(name: str, si: oc.SpaceInformation, model: LatentModel | None = None,
                 cfg: ElastCfg | None = None, builtin_checker=None) -> ob.Planner:
    """A planner for the latent problem: "elast" (needs ``model``), "rrt", "est", "kpiece1".
    ``builtin_checker``: ELAST's (see ``ELAST``): the problem's own validity checker.

    The stock planners run with OMPL's defaults (RRT goal bias 0.05; KPIECE1 on the state
    space's default projection). ``oc.SST`` and ``oc.PDST`` have no Python constructor in
    ompl 2.0.1 and are not offered.
    """
    key = name.lower()
    if key == "elast":
        if model is None:
            raise ValueError("make_planner('elast', ...) needs the model")
        return ELAST(si, model, cfg, builtin_checker=builtin_checker)
    if key in _STOCK:
        return _STOCK[key](si)
    raise ValueError(f"unknown planner {name!r}; choose one of {PLANNER_NAMES}")


class LatentProblem:
    """One latent query as an ``oc.SimpleSetup``, with the adapters wired in.

    Use it as a context manager (or call ``close()``): afterwards it holds no OMPL object.

    Args:
        model: a LatentModel bound to its context.
        z_start, z_goal: (D,) latents.
        cfg: ElastCfg (None: the defaults): thresholds and ablation switches for the
            propagator too; its goal_radius (None: r_neigh) becomes the goal threshold.

    Attributes:
        ss, si, space, cspace, goal: the OMPL objects (None once closed).
        propagator: the LatentPropagator (``n_calls`` counts propagations).
        goal_radius: the goal threshold.
    """

    def __init__(self, model: LatentModel, z_start: np.ndarray, z_goal: np.ndarray,
                 cfg: ElastCfg | None = None):
        cfg = cfg if cfg is not None else ElastCfg()
        self.model, self.cfg = model, cfg
        cal = Calibration.from_any(model.calibration)
        self.dim, self.action_dim = int(model.latent_dim), int(model.action_dim)
        self.z_start = as_latent("z_start", z_start, self.dim)
        self.z_goal = as_latent("z_goal", z_goal, self.dim)
        self.goal_radius = resolve_goal_radius(cfg.goal_radius, cal.d_avg, cfg.r_neigh_scale)
        self._step_pen = float(cfg.step_cost) * float(cal.d_avg)
        self.space = make_state_space(cal, self.dim)
        # with a learned action sampler every planner's controls are the proposal's noise
        # (the stock planners sample them uniformly; the propagator maps them to actions)
        self.controls = ProposalControls.for_cfg(model, cfg, self.z_goal)
        if self.controls is None:
            self.cspace = make_control_space(self.space, model.action_low, model.action_high)
        else:
            n = self.controls.dim
            self.cspace = make_control_space(self.space, np.zeros(n), np.ones(n))
        self.ss = oc.SimpleSetup(self.cspace)
        self.si = self.ss.getSpaceInformation()
        # a control is held for min..max model steps, as ELAST's expansions are
        set_model_steps(self.si, cfg.min_duration, cfg.max_duration)
        self.propagator = LatentPropagator(model, cfg, self.controls)
        self.ss.setStatePropagator(self.propagator)
        self.ss.setStateValidityChecker(bounds_checker(self.space))
        # ELAST honours a checker the user sets later, not this one (the learned model
        # keeps the latents in bounds already)
        self.builtin_checker = self.si.getStateValidityChecker()
        self.ss.setStartState(new_state(self.si, self.z_start))
        self.goal = make_goal(self.si, self.z_goal, self.goal_radius)
        self.ss.setGoal(self.goal)
        self.planner_name: str | None = None
        self.planner: ob.Planner | None = None
        _open_problems.add(self)

    # --- lifetime -----------------------------------------------------------------------
    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self.ss is None

    def close(self) -> None:
        """Drop every OMPL object (idempotent)."""
        if self.ss is not None:
            self.ss.clear()
        self.planner = self.goal = self.ss = self.si = self.cspace = self.space = None
        self.builtin_checker = None
        _open_problems.discard(self)

    # --- planning -----------------------------------------------------------------------
    def set_planner(self, planner: str | ob.Planner, *, reseed_ompl: bool = False
                    ) -> ob.Planner:
        """Use a planner by name (``PLANNER_NAMES``) or a ready ``ob.Planner``.

        Args:
            reseed_ompl: before a stock planner is made by name, seed OMPL's process-wide
                seed generator from ``cfg.seed`` (``seed_ompl``). The planner draws its
                generators (its own, its samplers' at setup) from it, so the same seed then
                gives the same plan under an iteration budget. False leaves OMPL's
                generator as it is.
        """
        self._check_open()
        if isinstance(planner, str):
            self.planner_name = planner.lower()
            if reseed_ompl and self.planner_name != "elast":
                seed_ompl(self.cfg.seed)
            planner = make_planner(planner, self.si, self.model, self.cfg,
                                   builtin_checker=self.builtin_checker)
        else:
            self.planner_name = planner.getName().lower()
        self.planner = planner
        self.ss.setPlanner(planner)
        return planner

    def solve(self, time_limit: float | None = None, iteration_budget: int | None = None
              ) -> PlanResult:
        """Run the current planner once; returns a PlanResult (numpy only).

        Args:
            time_limit: seconds; None for no time limit (stock planners then stop at
                ``DEFAULT_MAX_TIME_S`` at the latest).
            iteration_budget: stop a stock planner after this many propagations (model
                steps; None: ELAST's budget, ``cfg.n_iter`` expansions of
                ``cfg.mean_duration`` steps on average, so ``round(n_iter * mean_duration)``:
                an equal-budget comparison). ELAST's own budget is ``cfg.n_iter``; pass
                ``cfg.replace(n_iter=...)`` to change it.
        """
        self._check_open()
        if self.planner is None:
            self.set_planner("elast")
        self.ss.clear()
        prop = self.propagator
        is_elast = isinstance(self.planner, ELAST)
        budget = int(stock_budget(self.cfg) if iteration_budget is None else iteration_budget)
        limit = time_limit if time_limit is not None else (None if is_elast else DEFAULT_MAX_TIME_S)
        n0 = prop.n_calls
        t0 = time.perf_counter()
        deadline = None if limit is None else t0 + float(limit)
        if is_elast:
            ptc = (ob.plannerNonTerminatingCondition() if deadline is None
                   else ob.timedPlannerTerminationCondition(float(limit)))
        else:
            stop_at = n0 + budget

            def done() -> bool:
                return prop.n_calls >= stop_at or (deadline is not None
                                                   and time.perf_counter() >= deadline)

            ptc = ob.PlannerTerminationCondition(done)
        status = self.ss.solve(ptc)
        elapsed = time.perf_counter() - t0
        if is_elast:
            res = self.planner.last_result
            if res is None:  # the planner refused the query (invalid start, goal type)
                return self._failed(status, elapsed)
            return res
        res = self._stock_result(status, elapsed, prop.n_calls - n0)
        if time_limit is None and res.n_iter_done < budget and elapsed >= (limit or 0.0):
            # the safety net bound: say so, a budgeted comparison must not hide it
            note = (f"stopped by the {limit:g} s safety net after {res.n_iter_done} of "
                    f"{budget} propagations")
            log.warning("%s: %s", self.planner_name, note)
            res = dataclasses.replace(res, message="; ".join(filter(None, [res.message, note])))
        return res

    def _stock_result(self, status: ob.PlannerStatus, elapsed: float, n_prop: int) -> PlanResult:
        pd = ob.PlannerData(self.si)
        self.planner.getPlannerData(pd)
        n_nodes = pd.numVertices()
        del pd
        if not self.ss.haveSolutionPath():
            return self._failed(status, elapsed, n_nodes=n_nodes, n_iter=n_prop)
        n_controls = self.action_dim if self.controls is None else self.controls.dim
        path = self.ss.getSolutionPath()
        if self.cfg.max_duration > 1:
            path.interpolate()  # one state per model step, as ELAST's paths are
        latents, actions, _ = path_to_arrays(path, self.dim, n_controls)
        if self.controls is not None and len(actions):
            actions = self.controls.actions(latents[:-1], actions)
        exact = bool(self.ss.haveExactSolutionPath())
        gdist = float(np.linalg.norm(latents[-1] - self.z_goal))
        seg = np.linalg.norm(np.diff(latents, axis=0), axis=1)
        replay = self.propagator.checker.replay_error(latents, actions)
        msg = "" if exact else f"goal not reached: the path ends {gdist:.4g} from z_goal"
        return PlanResult(
            status=PlanStatus.EXACT if exact else PlanStatus.APPROXIMATE, latents=latents,
            actions=actions, edge_kinds=np.ones(len(actions), np.int8),
            cost=float(seg.sum()) + self._step_pen * len(actions),  # ELAST's cost of the path
            goal_distance=gdist, n_nodes=n_nodes, n_iter_done=n_prop,
            n_rejected_density=0, time_s=elapsed, planner=self.planner_name or "stock",
            message=msg, replay_error=replay)

    def _failed(self, status: ob.PlannerStatus, elapsed: float, n_nodes: int = 0,
                n_iter: int = 0) -> PlanResult:
        return PlanResult(
            status=PlanStatus.TIMEOUT, latents=self.z_start[None].copy(),
            actions=np.zeros((0, self.action_dim), np.float32), edge_kinds=np.zeros(0, np.int8),
            cost=0.0, goal_distance=float(np.linalg.norm(self.z_goal - self.z_start)),
            n_nodes=n_nodes, n_iter_done=n_iter, time_s=elapsed,
            planner=self.planner_name or "unknown",
            message=f"no solution path (OMPL status: {status.asString()})")

    def _check_open(self) -> None:
        if self.ss is None:
            raise RuntimeError("this LatentProblem is closed")


def stock_budget(cfg: ElastCfg) -> int:
    """The propagations (model steps) a stock planner gets per query: what ELAST's
    ``n_iter`` expansions cost on average (``n_iter`` with one-step expansions)."""
    return int(round(cfg.n_iter * cfg.mean_duration))


def build_problem(model: LatentModel, z_start: np.ndarray, z_goal: np.ndarray,
                  cfg: ElastCfg | None = None, planner: str | None = None, *,
                  reseed_ompl: bool = False) -> LatentProblem:
    """Build the latent ``oc.SimpleSetup`` for one query (see ``LatentProblem``), with
    ``planner`` set (``LatentProblem.set_planner``, which ``reseed_ompl`` goes to)."""
    prob = LatentProblem(model, z_start, z_goal, cfg)
    if planner is not None:
        prob.set_planner(planner, reseed_ompl=reseed_ompl)
    return prob


def plan_with(planner: str, model: LatentModel, z_start: np.ndarray, z_goal: np.ndarray,
              cfg: ElastCfg | None = None, time_limit: float | None = None,
              iteration_budget: int | None = None, quiet: bool = False,
              reseed_ompl: bool = False) -> PlanResult:
    """Plan one query with any planner in ``PLANNER_NAMES`` on the same problem.

    Fair comparison: every planner sees the same start, goal radius, propagator and
    rejection. With ``time_limit`` all get that time (ELAST stops earlier once its
    ``cfg.n_iter`` iterations are done); without it, the stock planners get
    ``iteration_budget`` propagations (default ``stock_budget(cfg)``: ELAST's model steps,
    ``cfg.n_iter`` with one-step expansions), ELAST ``cfg.n_iter`` candidate expansions.

    Args:
        quiet: first lower OMPL's console output to warnings (``quiet_ompl("warn")``, a
            process-wide OMPL setting; False leaves it as it is).
        reseed_ompl: seed OMPL's process-wide seed generator from ``cfg.seed`` before a
            stock planner is made (``LatentProblem.set_planner``): the same seed then gives
            the same stock plan under an iteration budget. ELAST needs no such step.
    """
    cfg = cfg if cfg is not None else ElastCfg()
    if quiet:
        quiet_ompl("warn")
    z_start = as_latent("z_start", z_start, int(model.latent_dim))
    z_goal = as_latent("z_goal", z_goal, int(model.latent_dim))
    if planner.lower() != "elast" and np.linalg.norm(z_goal - z_start) <= SAME_STATE_ATOL:
        # OMPL's stock planners would still expand; the answer is known
        return PlanResult.trivial_plan(z_start, model.action_dim, planner.lower())
    z_inside, notes = _into_bounds(model, z_start, z_goal, cfg)
    with build_problem(model, z_inside, z_goal, cfg, planner=planner,
                       reseed_ompl=reseed_ompl) as prob:
        res = prob.solve(time_limit=time_limit, iteration_budget=iteration_budget)
    if notes:
        msg = "; ".join(notes + ([res.message] if res.message else []))
        log.warning("%s", msg)
        # a plan from a moved start is no exact plan from the real one; a goal outside the
        # bounds is reached exactly only if a node came within the goal radius of it
        moved = not np.array_equal(z_inside, z_start)
        status = (PlanStatus.APPROXIMATE if moved and res.status is PlanStatus.EXACT
                  else res.status)
        res = dataclasses.replace(res, status=status, message=msg)
    return res


def _into_bounds(model: LatentModel, z_start: np.ndarray, z_goal: np.ndarray,
                 cfg: ElastCfg) -> tuple[np.ndarray, list[str]]:
    """A start latent outside the model's latent bounds (the data's range plus a margin:
    an image unlike the training data) is moved onto them, and the plan is then approximate;
    a goal outside them stays where it is (the tree, inside, reaches it only if it lies
    within the goal radius of the bounds). The notes say so, in units of r_neigh."""
    cal = Calibration.from_any(model.calibration)
    lo, hi = np.asarray(cal.z_low, np.float32), np.asarray(cal.z_high, np.float32)
    r = cfg.r_neigh_scale * float(cal.d_avg)
    notes = []
    for name, z in (("start", z_start), ("goal", z_goal)):
        out = float(np.linalg.norm(z - np.clip(z, lo, hi)))
        if out > 0:
            notes.append(f"the {name} latent lies {out:.3g} ({out / r:.2g} r_neigh) outside "
                         "the model's latent bounds: its image is unlike the training data"
                         + ("; planning from the nearest latent inside them"
                            if name == "start" else "; only a node within the goal radius "
                            "of it counts as reaching it"))
    return np.clip(z_start, lo, hi).astype(np.float32), notes


@atexit.register
def _close_open_problems() -> None:
    # Before interpreter teardown: release OMPL objects so nanobind finds no leaks.
    for prob in list(_open_problems):
        prob.close()
    gc.collect()
