"""HTM (appendix C.6) on a point-mass memory: Dijkstra on the connectivity graph, plans
from the observation to the goal image, and an MPC episode that reaches a goal a random
policy does not."""

from __future__ import annotations

import numpy as np
import pytest

from elast_ompl import MPCCfg, run_episode
from elast_ompl.baselines.htm import HTMController, HTMPlanCfg, shortest_path
from elast_ompl.testing import FakeHTMMemory, FakeLatentModel, PointMassEnv

START, GOAL = (-0.6, 0.6), (-0.6, -0.3)  # left of the wall, far apart


def test_shortest_path_on_a_small_graph():
    inf = np.inf
    cost = np.array([[inf, 1, 5, inf], [inf, inf, 1, 4], [inf, inf, inf, 1],
                     [inf, inf, inf, inf]])
    path, dist = shortest_path(cost, 0, 3)
    assert path == [0, 1, 2, 3] and dist[3] == 3
    assert shortest_path(cost, 3, 0)[0] == []


def test_htm_episode_reaches_the_goal_and_a_random_policy_does_not():
    fake, mem = FakeLatentModel(), FakeHTMMemory()
    env = PointMassEnv(start=START, goal=GOAL)
    ctl = HTMController(mem, HTMPlanCfg(n_samples=200))
    ep = run_episode(env, fake, env.goal_image(), MPCCfg(n_max=40, keep_observations=False),
                     planner=ctl)
    assert ep.success, ep.messages
    assert ep.plans[0].exact and ep.plans[0].latents.shape[1] == fake.latent_dim
    assert len(ctl.plan_images) == len(ep.plans) and len(ctl.plan_images[0]) >= 2

    rng = np.random.default_rng(0)
    env.reset()
    for _ in range(40):
        *_, info = env.step(rng.uniform(-1, 1, 2))
        assert not info["success"]


def test_htm_replans_every_ten_steps_at_most():
    """Across the wall, which the fake's connectivity does not see (the appendix's invalid
    shortcut): the system pushes into the wall and HTM replans at least every 10 steps."""
    fake, mem = FakeLatentModel(), FakeHTMMemory()
    env = PointMassEnv(start=(-0.6, -0.6), goal=(0.6, -0.6))
    ep = run_episode(env, fake, env.goal_image(), MPCCfg(n_max=35, keep_observations=False),
                     planner=HTMController(mem, HTMPlanCfg(n_samples=200)))
    assert not ep.success and ep.steps == 35
    assert ep.plan_steps[0] == 0 and np.all(np.diff(ep.plan_steps) <= 10)
    assert len(ep.plans) >= 4


def test_a_disconnected_goal_gives_an_approximate_plan():
    fake, mem = FakeLatentModel(), FakeHTMMemory()
    env = PointMassEnv(start=START, goal=GOAL)
    ctl = HTMController(mem, HTMPlanCfg(n_samples=1))  # no hallucination bridges the gap
    ep = run_episode(env, fake, env.goal_image(), MPCCfg(n_max=3, keep_observations=False),
                     planner=ctl)
    assert not ep.plans[0].exact and "not connected" in ep.plans[0].message
    assert ep.n_approximate >= 1


def test_cfg_is_checked():
    with pytest.raises(ValueError, match="n_samples"):
        HTMPlanCfg(n_samples=0)
