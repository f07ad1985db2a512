"""Reference controllers that read the true state: they prove what the test cases claim
(a straight line fails on the hard ones, the geodesic succeeds) and give upper and lower
baselines for the learned planner. Never used by ELAST itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np

from envs.base import Task

if TYPE_CHECKING:  # the controllers never make a simulator of their own
    from envs.planar import PlanarSceneEnv


def straight_line_action(pos: np.ndarray, goal: np.ndarray, max_step: float) -> np.ndarray:
    """Proportional controller towards the goal: (2,) float32 in [-1, 1], saturating at one
    max step per axis."""
    a = (np.asarray(goal, np.float64) - np.asarray(pos, np.float64)) / max_step
    return np.clip(a, -1.0, 1.0).astype(np.float32)


def geodesic_action(env: PlanarSceneEnv, pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Step towards the point one max step along the shortest path (descending the
    configuration-space distance field of the current context): (2,) float32."""
    step = env.cfg.max_step
    target = env.config_grid().waypoint(np.asarray(pos, np.float64), goal, step)
    return straight_line_action(pos, target, step)


@dataclass(frozen=True)
class RolloutResult:
    """Outcome of one controller episode."""

    success: bool
    steps: int
    final_distance: float
    states: np.ndarray  # (steps + 1, S) float32


def rollout(env: gym.Env, task: Task, controller: str = "geodesic",
            seed: int = 0) -> RolloutResult:
    """Run ``controller`` ("geodesic" or "straight") on ``task`` until success or truncation."""
    base: PlanarSceneEnv = env.unwrapped  # type: ignore[assignment]
    _, info = env.reset(seed=seed, options={"task": task})
    states = [info["state"]]
    goal = np.asarray(task.goal, np.float64)
    steps, done = 0, False
    while not done:
        pos = info["state"][:2]
        if controller == "geodesic":
            a = geodesic_action(base, pos, goal)
        elif controller == "straight":
            a = straight_line_action(pos, goal, base.cfg.max_step)
        else:
            raise ValueError(f"controller must be 'geodesic' or 'straight', got {controller!r}")
        _, _, terminated, truncated, info = env.step(a)
        states.append(info["state"])
        steps += 1
        done = terminated or truncated
    return RolloutResult(success=bool(info["success"]), steps=steps,
                         final_distance=float(np.linalg.norm(info["state"][:2] - goal)),
                         states=np.stack(states))
