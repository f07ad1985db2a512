"""The goal of a latent query: z_goal with a radius, as an OMPL goal and back.

All planners see the same goal: ``ob.GoalState`` holding z_goal with threshold = the goal
radius (its distance test runs in C++, so the stock planners pay no Python call for it, and
RRT's goal bias samples z_goal itself). ELAST reads z_goal and the radius back from the
problem definition, so a user-built ``SimpleSetup.setStartAndGoalStates(start, goal, r)``
works as well. ELAST additionally requires the last edge (node -> z_goal) to pass the
density and variance tests; a stock planner cannot test an edge that it did not propagate,
so for it reaching the radius is enough.
"""

from __future__ import annotations

import numpy as np
from ompl import base as ob

from elast_ompl.spaces import read_state, write_state

__all__ = ["goal_latent", "make_goal"]


def make_goal(si: ob.SpaceInformation, z_goal: np.ndarray, radius: float) -> ob.GoalState:
    """An ``ob.GoalState`` at z_goal with threshold ``radius``."""
    if not radius > 0:
        raise ValueError(f"the goal radius must be positive, got {radius}")
    goal = ob.GoalState(si)
    state = si.allocState()
    write_state(state, z_goal)
    goal.setState(state)  # GoalState copies the state
    goal.setThreshold(float(radius))
    return goal


def goal_latent(goal: ob.Goal, dim: int) -> tuple[np.ndarray, float]:
    """(z_goal (D,) float32, radius) of a GoalState; TypeError for other goal types."""
    if not isinstance(goal, ob.GoalState):
        raise TypeError(f"ELAST needs an ompl.base.GoalState (a latent with a threshold), got "
                        f"{type(goal).__name__}")
    return read_state(goal.getState(), dim), float(goal.getThreshold())
