"""MPC execution (docs/METHOD.md section 5): encode -> plan -> act with the policy -> replan.

``run_episode(env, model, goal_image, cfg, planner=...)`` is the one loop every method runs
under: ELAST and OMPL's planners (``TreeController``), the trajectory optimisers
(``SequenceController``) and the goal-conditioned policies (``elast_ompl.baselines``) are
``Controller``s, which give the next action for the current observation (planning when they
must) and replan after a blocked step. Adding a method means adding one Controller class.
It works on any environment with the gymnasium API (``reset() -> (obs, info)``,
``step(a) -> (obs, reward, terminated, truncated, info)``) whose observation is the
(64, 64, 3) uint8 image and whose ``info`` has "success".

The rest of this docstring is ELAST's executor (``TreeController``, ``PathFollower``).

Waypoint rule (a design decision). The plan is a latent path z_0 .. z_L (one model step
per edge). Before every environment step the executor re-localises on the path: among the
waypoints from the current index up to ``lookahead`` ahead it takes the one closest to the
current latent, then targets the next one and applies pi(a | z_now, z_target). So it
normally advances one waypoint per step (the path's edges are single steps), skips ahead
when the system moved further than planned, and waits on a waypoint it has not reached.
It replans every ``n_replan`` steps, when the path is exhausted (the target is the last
waypoint and the system is within ``waypoint_tol`` of it, or it has targeted the last
waypoint for ``n_replan`` steps), when it stalls (the same intermediate waypoint targeted
for ``stall_steps`` steps), and never more than once a step.

The episode ends on ``info["success"]``, ``terminated``, ``truncated`` or ``n_max`` steps.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from elast_ompl.feedback import FeedbackCfg, FeedbackModel
from elast_ompl.planner.cfg import ElastCfg, env_defaults
from elast_ompl.planner.result import PlanResult
from elast_ompl.planner.transitions import TransitionChecker
from elast_ompl.problem import PLANNER_NAMES, plan_with
from elast_ompl.protocols import Calibration, LatentModel

__all__ = ["EXECUTORS", "Controller", "Episode", "EpisodeResult", "MPCCfg", "SequenceController",
           "TreeController", "check_image", "controller_named", "run_episode"]

#: how execution feedback corrects a controller's model (``Controller.feedback_mode``)
FEEDBACK_MODES = ("density", "stay_put", None)

#: how the MPC loop picks a step's action (``MPCCfg.executor``)
EXECUTORS = ("policy", "plan", "progress")

log = logging.getLogger(__name__)

IMAGE_SHAPE = (64, 64, 3)


@dataclass(frozen=True)
class MPCCfg:
    """Configuration of the MPC executor.

    Attributes:
        n_replan: environment steps between replans (appendix A.1.2: 50 for BlockS,
            Button, Drawer; 3 for Hammer; 25 otherwise). Too large: model errors
            accumulate along a stale plan. Too small: planning time dominates, and a
            plan's global route is thrown away before it pays off.
        n_max: environment steps before the episode fails; None: the environment's own step
            limit (``step_limit``: appendix Table 6 for the paper's environments, which
            ``envs.STEP_LIMITS`` holds), what ``for_env`` sets.
        planner: ElastCfg of every query (its n_iter, times its mean control duration, is
            also the stock planners' propagation budget when ``time_limit`` is None).
        time_limit: seconds per planning query, the same for every planner; None plans to
            the iteration budget instead.
        lookahead: waypoints ahead searched when re-localising on the path. Too large:
            the executor may skip a detour that the path makes around an obstacle (a later
            waypoint can be close in latent space yet far along the path). Too small: it
            cannot catch up when the system moved further than planned.
        shortcut: steer to the furthest of the next ``shortcut`` waypoints that is one
            executable step away (the planner's edge test from the current latent), else
            to the next one. 1 follows the path edge by edge. Too large: a far waypoint
            that the model wrongly thinks reachable pulls the system off the path. Too
            small: a path of short random-action edges is executed at their average
            length, not at the speed the system can move.
        stall_steps: replan when the executor has targeted the same intermediate waypoint
            for this many steps without reaching it (the path is not executable there, e.g.
            a policy edge that clips a wall corner). Too small: replans on every slow
            step; too large: steps are wasted pushing into an obstacle until n_replan.
        waypoint_tol: latent distance at which the last waypoint counts as reached (None:
            the planner's r_discard, ``planner.r_discard_scale`` d_avg). Too large: replans
            before the plan's end is reached.
        seed: passed to ``env.reset``; each replan uses ``planner.seed + replan index``.
        keep_observations: store every observation in the result (for a GIF).
        feedback: execution feedback (``elast_ompl.feedback``): a step that fell far short
            of the model's prediction is remembered, its transitions get no density for
            the rest of the episode, and the executor replans at once. None: the paper's
            loop, which replans on the same model and may repeat the same blocked push.
        executor: how each step's action is chosen between replans. "policy" (the
            paper's): the one-step policy pi(a | z_now, z_next) towards the waypoint the
            executor re-localises to (``lookahead``, ``shortcut``, ``stall_steps``).
            "plan": the plan's own action for that step, open loop until the next replan
            (every ``n_replan`` steps, or when the plan's actions run out): a propagated
            edge's sampled action, a rewired edge's policy proposal; what an
            ``oc.PathControl`` means. Where the policy cannot tell actions apart from
            observed steps the plan's actions still do what the model predicted
            (docs/PLANNER.md, "Held expansions, step cost, and executing the plan's
            actions").
            "progress" (ours): each step, sampled actions (uniform draws, the policy's
            actions towards the next waypoints, and those stretched to the action box's
            edge) are propagated by the ensemble; of the predictions that pass the
            planner's rejection tests and land within ``progress_tube`` d_avg of one of the
            next ``progress_window`` waypoints, the one that leaves the least of the path
            to go is executed (``_progress_action``). The path gives the route, the step is
            as long as the model says is safe: where the path is a zig-zag of short
            random-action edges, the policy executor walks every zig-zag (docs/PLANNER.md,
            "The progress executor"). Falls back to the policy's step when no prediction
            lands in the tube.
        progress_window: waypoints ahead the "progress" executor may land near. Too large:
            a waypoint far along the path but close in latent space (across an obstacle)
            comes within reach. Too small: it cannot cut a long zig-zag.
        progress_tube: how far (d_avg) from a waypoint a "progress" step may land. Too
            large: steps leave the path's route; too small: only steps that land on a
            waypoint count, and the zig-zags stay.
        progress_candidates: uniform actions drawn per step by the "progress" executor.
        reseed_ompl: before each query of a stock planner (RRT, EST, KPIECE1), seed OMPL's
            process-wide seed generator from that query's seed (``planner.seed`` + the
            replan index; ``plan_with(..., reseed_ompl=True)``), so an episode with a stock
            planner is the same on every run, whatever ran before it in the process (what
            `elast` does). False leaves OMPL's generator as it is. ELAST and the baselines
            do not draw from it.
    """

    n_replan: int = 25
    n_max: int | None = 100
    planner: ElastCfg = field(default_factory=ElastCfg)
    time_limit: float | None = None
    lookahead: int = 3
    shortcut: int = 4
    stall_steps: int = 4
    waypoint_tol: float | None = None
    seed: int | None = 0
    keep_observations: bool = True
    feedback: FeedbackCfg | None = None
    executor: str = "policy"
    reseed_ompl: bool = True
    progress_window: int = 8
    progress_tube: float = 1.0
    progress_candidates: int = 256

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor must be one of {EXECUTORS}, got {self.executor!r}")
        n_max = 1 if self.n_max is None else self.n_max
        if min(self.n_replan, n_max, self.lookahead, self.stall_steps, self.shortcut,
               self.progress_window, self.progress_candidates) < 1:
            raise ValueError("n_replan, n_max, lookahead, stall_steps, shortcut, "
                             "progress_window and progress_candidates must be >= 1")
        if not 0 < self.progress_tube < float("inf"):
            raise ValueError(f"progress_tube must be a positive number of d_avg, got "
                             f"{self.progress_tube!r}")
        if self.time_limit is not None and not self.time_limit > 0:
            raise ValueError("time_limit must be positive or None")

    def replace(self, **changes) -> MPCCfg:
        return dataclasses.replace(self, **changes)

    def step_limit(self, env) -> int:
        """The steps an episode in ``env`` may take: ``n_max``, or where it is None the
        environment's own limit (gymnasium's ``env.spec.max_episode_steps``, else
        ``env.unwrapped.max_steps``). The planner package does not import the environments,
        so their limits (appendix Table 6) are read from the environment itself."""
        if self.n_max is not None:
            return int(self.n_max)
        limit = getattr(getattr(env, "spec", None), "max_episode_steps", None)
        if limit is None:
            limit = getattr(getattr(env, "unwrapped", env), "max_steps", None)
        if limit is None:
            raise ValueError("MPCCfg.n_max is None and the environment states no step limit "
                             "(env.spec.max_episode_steps or env.unwrapped.max_steps); set "
                             "n_max")
        return int(limit)

    @classmethod
    def for_env(cls, env: str, **overrides) -> MPCCfg:
        """Defaults for a short environment name (``PLANNER_DEFAULTS``): the appendix's
        n_iter, n_replan, the planner settings of ``ElastCfg.for_env``, the executor, and
        execution feedback where ``env_defaults`` turns it on; n_max None, the environment's
        own step limit (``step_limit``)."""
        d = env_defaults(env)
        planner = overrides.pop("planner", ElastCfg.for_env(env))
        overrides.setdefault("feedback", FeedbackCfg() if d.feedback else None)
        overrides.setdefault("executor", d.executor)
        return cls(**{"n_replan": d.n_replan, "n_max": None, "planner": planner,
                      **overrides})


@dataclass
class EpisodeResult:
    """One MPC episode.

    Attributes:
        success: ``info["success"]`` was reached.
        steps: environment steps taken.
        end_reason: "success", "terminated", "truncated" or "n_max".
        planner: the planner name.
        plans: every PlanResult, in order; ``plan_steps`` the step at which each was made.
        planning_times: seconds per plan.
        n_approximate: plans that did not reach the goal (logged as warnings).
        n_stalls: replans forced because a waypoint was not reached (``stall_steps``).
        n_blocked: steps recorded as blocked by execution feedback (each forces a replan).
        actions: (steps, A) float32 applied actions.
        latents: (steps + 1, D) float32 encoded observations.
        observations: the observations (steps + 1 images) if kept, else empty.
        infos: the info dict of every step.
        messages: notable events (approximate plans, trivial plans).
    """

    success: bool
    steps: int
    end_reason: str
    planner: str
    plans: list[PlanResult] = field(default_factory=list)
    plan_steps: list[int] = field(default_factory=list)
    planning_times: list[float] = field(default_factory=list)
    n_approximate: int = 0
    n_stalls: int = 0
    n_blocked: int = 0
    actions: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))
    latents: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))
    observations: list[np.ndarray] = field(default_factory=list, repr=False)
    infos: list[dict] = field(default_factory=list, repr=False)
    messages: list[str] = field(default_factory=list)

    @property
    def total_planning_time(self) -> float:
        return float(sum(self.planning_times))

    def add_plan(self, plan: PlanResult) -> None:
        """Record a plan made at the current step (an approximate one is counted)."""
        self.plans.append(plan)
        self.plan_steps.append(self.steps)
        self.planning_times.append(plan.time_s)
        if not plan.exact and not plan.trivial:
            self.n_approximate += 1


def check_image(image: np.ndarray, name: str) -> np.ndarray:
    """A (64, 64, 3) uint8 image, or a ValueError saying what was expected."""
    if not isinstance(image, np.ndarray) or image.shape != IMAGE_SHAPE or image.dtype != np.uint8:
        got = (f"shape {image.shape}, dtype {image.dtype}" if isinstance(image, np.ndarray)
               else f"a {type(image).__name__}")
        raise ValueError(f"{name} must be a (64, 64, 3) uint8 RGB image (as the environment "
                         f"renders it), got {got}")
    return image


def encode_image(model: LatentModel, image: np.ndarray, name: str) -> np.ndarray:
    z = np.asarray(model.encode(check_image(image, name)[None]), np.float32)
    if z.shape != (1, int(model.latent_dim)):
        raise ValueError(f"model.encode returned shape {z.shape}, expected "
                         f"(1, {model.latent_dim})")
    if not np.isfinite(z).all():
        raise FloatingPointError(f"model.encode returned NaN/inf for the {name}")
    return z[0]


class Trajectory:
    """What an episode records, and the one environment step shared by every executor
    (ELAST's here, the baselines' in ``elast_ompl.baselines``)."""

    def __init__(self, model: LatentModel, obs: np.ndarray, keep_observations: bool):
        self.model, self.keep = model, keep_observations
        self.observations = [obs] if keep_observations else []
        self.latents = [encode_image(model, obs, "observation")]
        self.actions: list[np.ndarray] = []
        self.infos: list[dict] = []

    def step(self, env, a: np.ndarray, res: EpisodeResult) -> tuple[np.ndarray, str]:
        """Apply ``a``; returns the observation and the end reason ("" while running)."""
        obs, _, terminated, truncated, info = env.step(a)
        res.steps += 1
        self.actions.append(a)
        self.infos.append(info)
        self.latents.append(encode_image(self.model, obs, "observation"))
        if self.keep:
            self.observations.append(obs)
        if info.get("success", False):
            return obs, "success"
        return obs, "terminated" if terminated else "truncated" if truncated else ""

    def finish(self, res: EpisodeResult, end_reason: str, action_dim: int) -> EpisodeResult:
        res.success = end_reason == "success"
        res.end_reason = end_reason
        res.actions = np.asarray(self.actions, np.float32).reshape(len(self.actions), action_dim)
        res.latents = np.asarray(self.latents, np.float32)
        res.observations, res.infos = self.observations, self.infos
        log.info("episode with %s: %s after %d steps, %d plans (%.3f s planning)",
                 res.planner, end_reason, res.steps, len(res.plans), res.total_planning_time)
        return res


@dataclass(frozen=True)
class Episode:
    """What a controller is given at the start of an episode (``Controller.reset``).

    Attributes:
        model: the LatentModel, bound to the episode's context image and, where execution
            feedback is on for this controller, wrapped in its FeedbackModel.
        z_goal: (D,) float32 latent of the goal image.
        goal_image: (64, 64, 3) uint8.
        context_image: (64, 64, 3) uint8 for context environments, else None.
        cfg: the episode's MPCCfg.
    """

    model: LatentModel
    z_goal: np.ndarray
    goal_image: np.ndarray
    context_image: np.ndarray | None
    cfg: MPCCfg


class Controller(Protocol):
    """One method under the MPC loop (``run_episode``): ELAST and OMPL's planners
    (``TreeController``), the trajectory optimisers (``SequenceController``: CEM,
    collocation, PlaNet, LatCo), goal-conditioned policies and HTM (``elast_ompl.baselines``).

    Attributes:
        name: what the episode's ``EpisodeResult.planner`` says.
        feedback_mode: how execution feedback (``MPCCfg.feedback``) corrects the model this
            controller plans on: "density" (a blocked transition gets no density: planners
            that test it), "stay_put" (the model predicts no motion there: planners that
            do not), None (it does not plan on the LatentModel: feedback is not applied).
    """

    name: str
    feedback_mode: str | None

    def reset(self, episode: Episode) -> None:
        """Start an episode (forget the previous one's plans)."""

    def act(self, obs: np.ndarray, z: np.ndarray, res: EpisodeResult) -> np.ndarray:
        """The next action for the current observation ``obs`` (its latent ``z``); a plan
        made on the way is recorded with ``res.add_plan``, a policy call's time in
        ``res.planning_times``."""

    def replan(self) -> None:
        """The last step was blocked (execution feedback): plan anew at the next ``act``."""


def run_episode(env, model: LatentModel, goal_image: np.ndarray, cfg: MPCCfg = MPCCfg(),
                planner: str | Controller = "elast", context_image: np.ndarray | None = None,
                *, initial_observation: np.ndarray | None = None,
                reset_options: dict | None = None) -> EpisodeResult:
    """Run one MPC episode towards ``goal_image``: the one loop every method runs under.

    Args:
        env: a gymnasium-API environment (image observations, ``info["success"]``).
        model: the LatentModel; bound to ``context_image`` here. Every observation is
            encoded with it (``EpisodeResult.latents``), whatever the controller.
        goal_image: (64, 64, 3) uint8.
        cfg: MPCCfg.
        planner: a ``Controller``, or the name of one that needs nothing trained beyond the
            model: any of ``PLANNER_NAMES`` ("elast", "rrt", "est", "kpiece1", a
            ``TreeController``: every tree planner plans the same problem under the same
            time limit or iteration budget), "cem" or "collocation" (default configs).
        context_image: (64, 64, 3) uint8 for context environments, else None.
        initial_observation: when given, the environment is assumed reset already and is
            not reset again; otherwise ``env.reset(seed=cfg.seed, options=reset_options)``.

    Raises:
        ValueError: wrong image shape or dtype, unknown planner.
        FloatingPointError: the model returned NaN/inf (ModelOutputError from the planner),
            or the controller a NaN/inf action.
    """
    controller = controller_named(planner, cfg) if isinstance(planner, str) else planner
    check_image(goal_image, "goal_image")
    if context_image is not None:
        check_image(context_image, "context_image")
    model = model.bind_context(context_image)
    mode = getattr(controller, "feedback_mode", None)
    if mode not in FEEDBACK_MODES:
        raise ValueError(f"{controller.name}: feedback_mode must be one of {FEEDBACK_MODES}, "
                         f"got {mode!r}")
    feedback = cfg.feedback is not None and mode is not None
    if feedback:
        model = FeedbackModel(model, cfg.feedback, stay_put=mode == "stay_put")
    low, high = np.asarray(model.action_low, np.float32), np.asarray(model.action_high, np.float32)
    z_goal = encode_image(model, goal_image, "goal_image")
    controller.reset(Episode(model, z_goal, goal_image, context_image, cfg))

    if initial_observation is None:
        obs, info = env.reset(seed=cfg.seed, options=reset_options)
    else:
        obs, info = initial_observation, {}
    res = EpisodeResult(success=bool(info.get("success", False)), steps=0, end_reason="",
                        planner=controller.name)
    traj = Trajectory(model, obs, cfg.keep_observations)
    n_max = cfg.step_limit(env)
    end_reason = "success" if res.success else ""
    while not end_reason:
        if res.steps >= n_max:
            end_reason = "n_max"
            break
        z_now = traj.latents[-1]
        a = np.asarray(controller.act(obs, z_now, res), np.float32)
        if not np.isfinite(a).all():
            raise FloatingPointError(f"{controller.name} produced a NaN/inf action")
        a = np.clip(a, low, high)
        obs, end_reason = traj.step(env, a, res)
        if feedback and not end_reason and observe_step(model, z_now, a, traj.latents[-1], res):
            controller.replan()
    return traj.finish(res, end_reason, low.shape[0])


def controller_named(name: str, cfg: MPCCfg) -> Controller:
    """The controller of a planner name that needs nothing trained beyond the model."""
    key = name.lower()
    if key in PLANNER_NAMES:
        return TreeController(key)
    if key in ("cem", "collocation"):
        from elast_ompl.baselines import CEMController, CollocationController
        return CEMController() if key == "cem" else CollocationController()
    raise ValueError(f"unknown planner {name!r}; choose one of {PLANNER_NAMES} or 'cem', "
                     "'collocation', or pass a Controller (a goal policy, PlaNet, HTM: "
                     "elast_ompl.baselines)")


class TreeController:
    """ELAST and OMPL's stock control planners (``PLANNER_NAMES``) under MPC: plan a latent
    path with the tree planner, follow it with the executor of ``MPCCfg.executor``
    (``PathFollower``: the one-step policy towards re-localised waypoints, or the plan's own
    actions), replan as the module docstring says."""

    feedback_mode = "density"

    def __init__(self, planner: str = "elast"):
        if planner.lower() not in PLANNER_NAMES:
            raise ValueError(f"unknown planner {planner!r}; choose one of {PLANNER_NAMES}")
        self.name = planner.lower()
        self.episode: Episode | None = None
        self.follower: PathFollower | None = None
        self._blocked = False

    def reset(self, episode: Episode) -> None:
        cfg, model = episode.cfg, episode.model
        cal = Calibration.from_any(model.calibration)
        tol = (cfg.waypoint_tol if cfg.waypoint_tol is not None
               else cfg.planner.r_discard_scale * float(cal.d_avg))
        self.episode, self._blocked = episode, False
        self.follower = PathFollower(cfg, model, TransitionChecker(model, cfg.planner), tol)

    def replan(self) -> None:
        self._blocked = True

    def act(self, obs: np.ndarray, z: np.ndarray, res: EpisodeResult) -> np.ndarray:
        ep, follower = self.episode, self.follower
        if follower.must_replan(z, res) or self._blocked:
            plan = _plan(ep.model, z, ep.z_goal, ep.cfg, self.name, len(res.plans), res)
            res.add_plan(plan)
            follower.start(plan)
        self._blocked = False
        return follower.action(z)


class SequenceController:
    """A trajectory optimiser under MPC: plan an action sequence from the current state,
    execute its first ``n_replan`` actions open loop (or all, if fewer), replan; after a
    blocked step, replan at once. A subclass gives ``name``, ``n_replan`` and
    ``plan_sequence``; its plans are PlanResults like ELAST's, so episodes read the same."""

    name = "sequence"
    feedback_mode: str | None = "stay_put"  # none of them tests density

    def reset(self, episode: Episode) -> None:
        self.episode = episode
        self._plan: PlanResult | None = None
        self._pos = 0
        self.start_episode(episode)

    def start_episode(self, episode: Episode) -> None:
        """A subclass's own reset (a warm start, a belief)."""

    def replan(self) -> None:
        self._plan = None

    @property
    def n_replan(self) -> int:
        return int(self.cfg.n_replan)

    def act(self, obs: np.ndarray, z: np.ndarray, res: EpisodeResult) -> np.ndarray:
        if self._plan is None or self._pos >= min(self.n_replan, len(self._plan.actions)):
            self._plan = self.plan_sequence(obs, z, len(res.plans), self._pos)
            res.add_plan(self._plan)
            self._pos = 0
        a = self._plan.actions[self._pos]
        self._pos += 1
        return a

    def plan_sequence(self, obs: np.ndarray, z: np.ndarray, k: int,
                      executed: int) -> PlanResult:
        """Plan ``k`` of the episode from observation ``obs`` (latent ``z``); ``executed``:
        actions of the previous plan executed since it was made (for a warm start)."""
        raise NotImplementedError


class PathFollower:
    """The executor's state on the current plan: where the system is on the path (re-
    localised every step), how long it has aimed at one waypoint, and, for the open-loop
    executor (``MPCCfg.executor == "plan"``), which of the plan's actions is next."""

    def __init__(self, cfg: MPCCfg, model: LatentModel, checker: TransitionChecker,
                 tol: float):
        self.cfg, self.model, self.checker, self.tol = cfg, model, checker, tol
        self.plan: PlanResult | None = None
        self.path: np.ndarray | None = None
        self.idx = 0  # waypoint the system is at on the current path
        self.since_plan = 0
        self.on_last = 0  # steps spent targeting the last waypoint
        self.on_target, self.last_target = 0, -1  # steps spent on the same (not last) one
        self.rng = np.random.default_rng(cfg.planner.seed)  # the progress executor's draws

    def start(self, plan: PlanResult) -> None:
        """Follow a new plan from its first waypoint."""
        self.plan, path = plan, plan.latents
        if len(path) == 1:  # trivial plan: already at the goal latent; hold still
            path = np.vstack([path, path])
        self.path, self.idx, self.since_plan, self.on_last = path, 0, 0, 0
        self.on_target, self.last_target = 0, -1

    @property
    def open_loop(self) -> bool:
        """The plan's own actions are executed (a trivial plan has none: the policy)."""
        return (self.cfg.executor == "plan" and self.plan is not None
                and len(self.plan.actions) > 0)

    def must_replan(self, z_now: np.ndarray, res: EpisodeResult) -> bool:
        """Re-localise on the path; True when a plan is due: none yet, ``n_replan`` steps
        since the last, the path (or an open-loop plan's actions) used up, or a stall
        (recorded in ``res``)."""
        if self.path is None:
            return True
        cfg, path = self.cfg, self.path
        last = len(path) - 1
        # re-localise: the closest waypoint from idx up to lookahead ahead
        window = path[self.idx: min(self.idx + cfg.lookahead, last) + 1]
        self.idx += int(np.argmin(np.linalg.norm(window - z_now, axis=1)))
        if self.open_loop:
            at_end = self.since_plan >= len(self.plan.actions)
        else:
            at_end = self.idx >= last or (
                self.idx + 1 == last
                and (np.linalg.norm(path[-1] - z_now) <= self.tol
                     or self.on_last >= cfg.n_replan))
        stalled = self.on_target >= cfg.stall_steps and not self.open_loop
        if stalled:
            res.messages.append(f"step {res.steps}: stalled {self.on_target} steps before "
                                f"waypoint {self.last_target} of {last}; replanning")
            res.n_stalls += 1
        return self.since_plan >= cfg.n_replan or at_end or stalled

    def action(self, z_now: np.ndarray) -> np.ndarray:
        """This step's action: the open-loop plan's, else the policy's towards the target
        waypoint (``_choose_target``); advances the counters."""
        if self.open_loop and self.since_plan < len(self.plan.actions):
            target, a = self.since_plan + 1, self.plan.actions[self.since_plan]
        elif self.cfg.executor == "progress":
            target, a = _progress_action(self.checker, z_now, self.path, self.idx,
                                         self.cfg, self.rng)
        else:
            target, a = _choose_target(self.model, self.checker, z_now, self.path, self.idx,
                                       self.cfg.shortcut)
        last = len(self.path) - 1
        self.on_last = self.on_last + 1 if target == last else 0
        if target == last:
            self.on_target = 0
        else:
            self.on_target = self.on_target + 1 if target == self.last_target else 1
        self.last_target = target
        self.since_plan += 1
        return a


def observe_step(model: FeedbackModel, z: np.ndarray, a: np.ndarray, z_obs: np.ndarray,
             res: EpisodeResult) -> bool:
    """Execution feedback after one step; True (replan) when the step was blocked."""
    if not model.observe(z, a, z_obs):
        return False
    res.n_blocked += 1
    res.messages.append(f"step {res.steps}: moved far less than the model predicted; that "
                        "transition is blocked for the rest of the episode; replanning")
    return True


def _choose_target(model: LatentModel, checker: TransitionChecker, z_now: np.ndarray,
                   path: np.ndarray, idx: int, shortcut: int) -> tuple[int, np.ndarray]:
    """The waypoint to steer to and the policy's action for it.

    Among the next ``shortcut`` waypoints, the furthest one that is one executable step
    away: the transition z_now -> z_j passes the planner's edge test (density, variance
    and, with ``edge_replay_tol``, the ensemble lands near z_j under the policy's action).
    Falls back to the next waypoint. Without shortcuts a path of short random-action edges
    is executed one edge per step, far slower than the system can move.
    """
    last = len(path) - 1
    cands = np.arange(idx + 1, min(idx + 1 + max(shortcut, 1), last + 1))
    if len(cands) == 0:
        cands = np.array([last])
    z_from = np.broadcast_to(z_now, (len(cands), z_now.shape[0]))
    if len(cands) == 1:
        act = checker.propose_action(np.ascontiguousarray(z_from), path[cands])
        return int(cands[0]), act[0]
    valid, act = checker.check_edges(np.ascontiguousarray(z_from), path[cands])
    k = int(np.flatnonzero(valid).max()) if valid.any() else 0
    return int(cands[k]), act[k]


def _progress_action(checker: TransitionChecker, z_now: np.ndarray, path: np.ndarray,
                     idx: int, cfg: MPCCfg, rng: np.random.Generator) -> tuple[int, np.ndarray]:
    """The "progress" executor's step: the waypoint it heads for and the action.

    Candidates: ``cfg.progress_candidates`` uniform actions, the policy's actions towards
    each of the next ``cfg.progress_window`` waypoints, and each of those stretched along its
    direction to the edge of the action box (the policy, trained on one-step random
    actions, aims at a waypoint at a random action's speed). Each is propagated by the
    ensemble and tested as an expansion (bounds, variance, density, the user's checks:
    ``TransitionChecker.expand``). A valid prediction z' within ``cfg.progress_tube`` d_avg
    of waypoint j ahead costs |z' - path[j]| + rest[j], rest[j] the path's latent length
    from j to its end: the path left to go if the step lands there. The cheapest wins, and
    j is the target. The tube keeps each step on the path's route, cutting the zig-zags of
    its random-action edges but not a corner of an obstacle the path goes around; the
    window keeps a waypoint that is close in latent space but far along the path out of
    reach. No prediction in the tube: ``_choose_target``'s policy step.
    """
    last = len(path) - 1
    ahead = np.arange(idx + 1, min(idx + 1 + cfg.progress_window, last + 1))
    if len(ahead) == 0:
        ahead = np.array([last])
    low, high = checker.action_low, checker.action_high
    towards = checker.propose_action(
        np.ascontiguousarray(np.broadcast_to(z_now, (len(ahead), z_now.shape[0]))), path[ahead])
    mid, half = (low + high) / 2, np.maximum((high - low) / 2, 1e-12)
    u = (towards - mid) / half
    reach = np.abs(u).max(axis=1, keepdims=True)
    stretched = mid + half * np.where(reach > 1e-6, u / np.maximum(reach, 1e-6), u)
    draws = rng.uniform(low, high, (cfg.progress_candidates, low.shape[0]))
    acts = np.vstack([towards, stretched, draws]).astype(np.float32)
    z_from = np.ascontiguousarray(np.broadcast_to(z_now, (len(acts), z_now.shape[0])))
    exp = checker.expand(z_from, acts)
    live = np.flatnonzero(exp.valid)
    gap = np.linalg.norm(exp.z_next[live, None, :] - path[ahead][None], axis=2)  # (K, W)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    rest = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])[ahead]
    cost = np.where(gap <= cfg.progress_tube * float(checker.cal.d_avg), gap + rest[None],
                    np.inf)
    if not np.isfinite(cost).any():
        return _choose_target(checker.model, checker, z_now, path, idx, cfg.shortcut)
    k, w = np.unravel_index(int(np.argmin(cost)), cost.shape)
    return int(ahead[w]), acts[live[k]]


def _plan(model: LatentModel, z_now: np.ndarray, z_goal: np.ndarray, cfg: MPCCfg,
          planner: str, k: int, res: EpisodeResult) -> PlanResult:
    pcfg = cfg.planner.replace(seed=cfg.planner.seed + k)
    t0 = time.perf_counter()
    plan = plan_with(planner, model, z_now, z_goal, pcfg, time_limit=cfg.time_limit,
                     reseed_ompl=cfg.reseed_ompl)
    if plan.time_s == 0.0:
        plan = dataclasses.replace(plan, time_s=time.perf_counter() - t0)
    if plan.trivial:
        res.messages.append(f"step {res.steps}: {plan.message}")
    elif not plan.exact:
        why = plan.message or "goal not reached"
        msg = (f"step {res.steps}: plan {k} is {plan.status.value}: {why}"
               "; following it towards the closest reachable latent")
        res.messages.append(msg)
        log.warning("%s", msg)
    return plan
