"""PlaNet's CEM and LatCo's collocation (appendix C.4, C.5) on a point-mass RSSM: each
plans an action sequence that reaches a goal a random sequence does not, and each runs
under the MPC loop to success."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from elast_ompl import MPCCfg, run_episode
from elast_ompl.baselines.planet import (
    LatCoCfg,
    LatCoController,
    PlaNetController,
    PlaNetPlanCfg,
    latco_plan,
    planet_cem,
    rollout,
)
from elast_ompl.testing import FakeLatentModel, FakeRSSMWorld, PointMassEnv

START, GOAL = (-0.6, 0.6), (-0.1, 0.2)  # both left of the wall, in open space
SMALL_CEM = PlaNetPlanCfg(horizon=10, candidates=200, iterations=5, elite=20)
SMALL_LATCO = LatCoCfg(horizon=10, iterations=300, lr=0.05, dyn_weight=1.0,
                       dyn_weight_final=300.0)


@pytest.fixture(scope="module")
def world():
    return FakeRSSMWorld()


def _query(world):
    state = (torch.tensor([START], dtype=torch.float32), torch.zeros(1, 1))
    return state, torch.tensor([GOAL], dtype=torch.float32)


def _end(feats) -> np.ndarray:
    return feats[-1, :2].numpy()


@pytest.mark.parametrize("planner", ["cem", "latco"])
def test_plan_reaches_a_goal_that_random_actions_do_not(world, planner):
    state, goal = _query(world)
    if planner == "cem":
        actions, feats, ret = planet_cem(world, state, goal, SMALL_CEM, seed=0)
    else:
        actions, feats, ret = latco_plan(world, state, goal, SMALL_LATCO, seed=0)
    assert actions.shape == (10, 2) and np.all(np.abs(actions) <= 1)
    assert np.linalg.norm(_end(feats) - GOAL) < 0.05, (planner, _end(feats))
    rng = np.random.default_rng(0)
    rand = torch.from_numpy(rng.uniform(-1, 1, (20, 10, 2)).astype(np.float32))
    rfeats, rret = rollout(world.net, state, rand, goal)
    assert np.min(np.linalg.norm(rfeats[:, -1, :2].numpy() - GOAL, axis=1)) > 0.05
    assert ret > float(rret.max())


def test_latco_without_the_dynamics_term_is_not_what_it_plans():
    """The reported rollout is the model's for the optimised actions: with a dynamics
    weight too small to bind, the optimiser's states jump to the goal, the actions do not
    follow, and the plan says so (the rollout stays short)."""
    world = FakeRSSMWorld()
    state, goal = _query(world)
    loose = SMALL_LATCO.replace(dyn_weight=1e-6, dyn_weight_final=1e-6, iterations=100)
    _, feats, _ = latco_plan(world, state, goal, loose, seed=0)
    _, tight, _ = latco_plan(world, state, goal, SMALL_LATCO, seed=0)
    assert np.linalg.norm(_end(feats) - GOAL) > np.linalg.norm(_end(tight) - GOAL)


@pytest.mark.parametrize("make", [
    lambda w: PlaNetController(world=w, cfg=SMALL_CEM.replace(n_replan=5)),
    lambda w: LatCoController(world=w, cfg=SMALL_LATCO.replace(n_replan=5)),
])
def test_episode_under_the_mpc_loop(make):
    world = FakeRSSMWorld()
    fake = FakeLatentModel()
    env = PointMassEnv(start=START, goal=GOAL)
    ctl = make(world)
    ep = run_episode(env, fake, env.goal_image(), MPCCfg(n_max=30, keep_observations=False),
                     planner=ctl)
    assert ep.success, ep.messages
    assert ep.planner == ctl.name and ep.plan_steps == list(range(0, 5 * len(ep.plans), 5))
    assert ep.plans[0].latents.shape == (11, fake.latent_dim)  # CPC latents of the decoded
    assert len(ctl.plan_images) == len(ep.plans)
    # the belief is filtered with the action executed before each observation
    seen = world.observed_actions
    assert seen[0] is None and len(seen) == ep.steps
    assert np.allclose(np.stack(seen[1:]), ep.actions[:-1])
    assert ctl.plan_images[0].shape == (11, 64, 64, 3)
