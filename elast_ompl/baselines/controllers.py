"""The baselines as MPC controllers (``elast_ompl.mpc.Controller``), run by
``elast_ompl.run_episode`` like ELAST.

Two kinds (appendix C):

- trajectory optimisers (``CEMController``, ``CollocationController``; PlaNet's and
  LatCo's in ``elast_ompl.baselines.planet``): ``SequenceController``s, which plan an action
  sequence from the current state, execute its first ``n_replan`` actions open loop and
  replan; the plans are PlanResults like ELAST's, so episodes read the same;
- goal-conditioned policies (``GoalPolicyController``: CPC-GCBC on latents, visual GCBC on
  images): one action per step, no plan. Their "planning time" is the policy call.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from elast_ompl.baselines.cem import CEMCfg, cem_plan, shifted_plan
from elast_ompl.baselines.collocation import CollocationCfg, collocation_plan
from elast_ompl.mpc import Episode, EpisodeResult, SequenceController
from elast_ompl.planner.result import PlanResult

__all__ = ["CEMController", "CollocationController", "GoalPolicy", "GoalPolicyController"]


@dataclass(eq=False)
class CEMController(SequenceController):
    """CPC-CEM (C.1) under MPC: warm-started from the previous plan, shifted."""

    cfg: CEMCfg = field(default_factory=CEMCfg)
    name: str = "cem"

    def start_episode(self, episode: Episode) -> None:
        self._prev: np.ndarray | None = None

    def plan_sequence(self, obs: np.ndarray, z: np.ndarray, k: int,
                      executed: int) -> PlanResult:
        model, cfg = self.episode.model, self.cfg
        init = (shifted_plan(self._prev, executed, cfg.horizon, model.action_low,
                             model.action_high) if cfg.warm_start else None)
        plan = cem_plan(model, z, self.episode.z_goal, cfg, init_mean=init, seed=cfg.seed + k)
        self._prev = plan.actions
        return plan


@dataclass(eq=False)
class CollocationController(SequenceController):
    """CPC-Collocation (C.2) under MPC."""

    cfg: CollocationCfg = field(default_factory=CollocationCfg)
    name: str = "collocation"

    def plan_sequence(self, obs: np.ndarray, z: np.ndarray, k: int,
                      executed: int) -> PlanResult:
        return collocation_plan(self.episode.model, z, self.episode.z_goal, self.cfg)


class GoalPolicy(Protocol):
    """What ``training.load_goal_policy`` returns: ``kind`` is "gcbc" (``act(z, z_goal,
    context)`` on latents) or "visual_gcbc" (``act(images, goal_images, context_images)``)."""

    kind: str

    def act(self, *args) -> np.ndarray: ...


@dataclass(eq=False)
class GoalPolicyController:
    """A goal-conditioned policy, called once per step (C.3 on latents, C.7 on images).
    It has no model to correct: execution feedback does not apply."""

    policy: GoalPolicy
    name: str = ""
    feedback_mode = None

    def __post_init__(self) -> None:
        if self.policy.kind not in ("gcbc", "visual_gcbc"):
            raise ValueError(f"unknown goal policy kind {self.policy.kind!r}")
        self.name = self.name or self.policy.kind

    def reset(self, episode: Episode) -> None:
        self.episode = episode

    def replan(self) -> None:
        pass

    def act(self, obs: np.ndarray, z: np.ndarray, res: EpisodeResult) -> np.ndarray:
        ep = self.episode
        t0 = time.perf_counter()
        if self.policy.kind == "gcbc":
            c = getattr(ep.model, "context_vector", None)
            a = self.policy.act(z[None], ep.z_goal[None],
                                None if c is None else np.asarray(c, np.float32)[None])[0]
        else:
            ctx = None if ep.context_image is None else ep.context_image[None]
            a = self.policy.act(obs[None], ep.goal_image[None], ctx)[0]
        res.planning_times.append(time.perf_counter() - t0)
        return a
