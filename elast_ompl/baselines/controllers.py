"""The baselines as MPC controllers, and the episode loop that runs them.

Two kinds (appendix C):

- trajectory optimisers (``CEMController``, ``CollocationController``): plan an action
  sequence from the current latent, execute its first ``n_replan`` actions open loop,
  replan; the plans are PlanResults like ELAST's, so episodes read the same;
- goal-conditioned policies (``GoalPolicyController``: CPC-GCBC on latents, visual GCBC on
  images): one action per step, no plan. Their "planning time" is the policy call.

``run_baseline_episode`` shares ``EpisodeResult``, the image checks and the end rules with
``elast_ompl.mpc.run_episode``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from elast_ompl.baselines.cem import CEMCfg, cem_plan
from elast_ompl.baselines.collocation import CollocationCfg, collocation_plan
from elast_ompl.feedback import FeedbackModel
from elast_ompl.mpc import (
    EpisodeResult,
    MPCCfg,
    Trajectory,
    check_image,
    encode_image,
    observe_step,
)
from elast_ompl.planner.result import PlanResult
from elast_ompl.protocols import LatentModel

__all__ = ["CEMController", "CollocationController", "GoalPolicy", "GoalPolicyController",
           "run_baseline_episode"]


@dataclass
class CEMController:
    """CPC-CEM (C.1) under MPC: warm-started from the previous plan, shifted."""

    cfg: CEMCfg = field(default_factory=CEMCfg)
    name: str = "cem"
    _prev: np.ndarray | None = field(default=None, repr=False)

    @property
    def n_replan(self) -> int:
        return self.cfg.n_replan

    def reset(self) -> None:
        self._prev = None

    def plan(self, model: LatentModel, z_now: np.ndarray, z_goal: np.ndarray, k: int,
             executed: int) -> PlanResult:
        init = None
        if self.cfg.warm_start and self._prev is not None:
            rest = self._prev[executed:]
            pad = np.repeat(((model.action_low + model.action_high) / 2)[None],
                            self.cfg.horizon - len(rest), 0)
            init = np.vstack([rest, pad]) if len(rest) else pad
        plan = cem_plan(model, z_now, z_goal, self.cfg, init_mean=init, seed=self.cfg.seed + k)
        self._prev = plan.actions
        return plan


@dataclass
class CollocationController:
    """CPC-Collocation (C.2) under MPC."""

    cfg: CollocationCfg = field(default_factory=CollocationCfg)
    name: str = "collocation"

    @property
    def n_replan(self) -> int:
        return self.cfg.n_replan

    def reset(self) -> None:
        pass

    def plan(self, model: LatentModel, z_now: np.ndarray, z_goal: np.ndarray, k: int,
             executed: int) -> PlanResult:
        return collocation_plan(model, z_now, z_goal, self.cfg)


class GoalPolicy(Protocol):
    """What ``training.load_goal_policy`` returns: ``kind`` is "gcbc" (``act(z, z_goal,
    context)`` on latents) or "visual_gcbc" (``act(images, goal_images, context_images)``)."""

    kind: str

    def act(self, *args) -> np.ndarray: ...


@dataclass
class GoalPolicyController:
    """A goal-conditioned policy, called once per step (C.3 on latents, C.7 on images)."""

    policy: GoalPolicy
    name: str = ""

    def __post_init__(self) -> None:
        if self.policy.kind not in ("gcbc", "visual_gcbc"):
            raise ValueError(f"unknown goal policy kind {self.policy.kind!r}")
        self.name = self.name or self.policy.kind

    def reset(self) -> None:
        pass

    def act(self, model: LatentModel, z_now: np.ndarray, z_goal: np.ndarray, obs: np.ndarray,
            goal_image: np.ndarray, context_image: np.ndarray | None) -> np.ndarray:
        if self.policy.kind == "gcbc":
            c = getattr(model, "context_vector", None)
            return self.policy.act(z_now[None], z_goal[None],
                                   None if c is None else np.asarray(c, np.float32)[None])[0]
        ctx = None if context_image is None else context_image[None]
        return self.policy.act(obs[None], goal_image[None], ctx)[0]


def run_baseline_episode(env, model: LatentModel, goal_image: np.ndarray, controller,
                         cfg: MPCCfg | None = None, context_image: np.ndarray | None = None, *,
                         initial_observation: np.ndarray | None = None,
                         reset_options: dict | None = None) -> EpisodeResult:
    """One episode of a baseline controller (see the module docstring); ``cfg`` gives
    the step limit (``MPCCfg.step_limit``), the reset seed and keep_observations (its planner
    fields are not used)."""
    cfg = cfg if cfg is not None else MPCCfg()
    check_image(goal_image, "goal_image")
    if context_image is not None:
        check_image(context_image, "context_image")
    model = model.bind_context(context_image)
    planning = hasattr(controller, "plan")
    feedback = planning and cfg.feedback is not None  # a goal policy has no model to correct
    if feedback:
        model = FeedbackModel(model, cfg.feedback, stay_put=True)  # CEM does not test density
    low, high = np.asarray(model.action_low, np.float32), np.asarray(model.action_high, np.float32)
    z_goal = encode_image(model, goal_image, "goal_image")
    controller.reset()
    if initial_observation is None:
        obs, info = env.reset(seed=cfg.seed, options=reset_options)
    else:
        obs, info = initial_observation, {}
    res = EpisodeResult(success=bool(info.get("success", False)), steps=0, end_reason="",
                        planner=controller.name)
    traj = Trajectory(model, obs, cfg.keep_observations)
    plan, pos = None, 0
    n_max = cfg.step_limit(env)
    end_reason = "success" if res.success else ""
    while not end_reason:
        if res.steps >= n_max:
            end_reason = "n_max"
            break
        if planning:
            if plan is None or pos >= min(controller.n_replan, len(plan.actions)):
                plan = controller.plan(model, traj.latents[-1], z_goal, len(res.plans), pos)
                res.plans.append(plan)
                res.plan_steps.append(res.steps)
                res.planning_times.append(plan.time_s)
                if not plan.exact:
                    res.n_approximate += 1
                pos = 0
            a = plan.actions[pos]
            pos += 1
        else:
            t0 = time.perf_counter()
            a = controller.act(model, traj.latents[-1], z_goal, obs, goal_image, context_image)
            res.planning_times.append(time.perf_counter() - t0)
        a = np.asarray(a, np.float32)
        if not np.isfinite(a).all():
            raise FloatingPointError(f"{controller.name} produced a NaN/inf action")
        a = np.clip(a, low, high)
        z_now = traj.latents[-1]
        obs, end_reason = traj.step(env, a, res)
        if feedback and not end_reason and observe_step(model, z_now, a, traj.latents[-1], res):
            plan = None  # replan on the corrected model
    return traj.finish(res, end_reason, low.shape[0])
