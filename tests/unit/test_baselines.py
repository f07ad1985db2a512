"""The appendix C baselines on the analytic fake model: CEM, collocation, goal policies."""

from __future__ import annotations

import numpy as np
import pytest

from elast_ompl import MPCCfg, run_episode
from elast_ompl.baselines import (
    CEMCfg,
    CEMController,
    CollocationCfg,
    CollocationController,
    GoalPolicyController,
    cem_plan,
    collocation_plan,
    predict_mean_vjp,
    rollout_mean,
)
from elast_ompl.testing import FakeLatentModel, PointMassEnv

OPEN = ((-0.6, 0.6), (-0.2, 0.6))  # both left of the wall, in open space
SMALL_CEM = CEMCfg(horizon=15, candidates=200, iterations=5, elite=20)


class _NoExtras:
    """The fake model without its optional rollout / VJP methods (the generic paths)."""

    def __init__(self, m):
        self._m = m
        self.latent_dim, self.action_dim = m.latent_dim, m.action_dim
        self.action_low, self.action_high = m.action_low, m.action_high
        self.calibration = m.calibration

    def predict(self, z, a):
        return self._m.predict(z, a)

    def propose_action(self, z, z_next):
        return self._m.propose_action(z, z_next)


def test_fake_vjp_matches_finite_differences(fake):
    rng = np.random.default_rng(0)
    z = fake.embed(rng.uniform(-0.5, 0.5, (6, 2)))
    a = rng.uniform(-0.8, 0.8, (6, 2)).astype(np.float32)
    g = rng.normal(size=(6, fake.latent_dim)).astype(np.float32)
    gz, ga = fake.predict_mean_vjp(z, a, g)
    fz, fa = predict_mean_vjp(_NoExtras(fake), z, a, g, eps=1e-3)
    np.testing.assert_allclose(ga, fa, atol=2e-3)
    np.testing.assert_allclose(gz, fz, atol=2e-3)


def test_rollout_mean_generic_path_matches_predict(fake):
    rng = np.random.default_rng(1)
    z0 = fake.embed(np.zeros((1, 2)))[0]
    acts = rng.uniform(-1, 1, (3, 5, 2)).astype(np.float32)
    out = rollout_mean(_NoExtras(fake), z0, acts)
    assert out.shape == (3, 6, fake.latent_dim)
    step = fake.predict(out[:, 2], acts[:, 2]).mean(0)
    np.testing.assert_allclose(out[:, 3], step, atol=1e-5)


def test_cem_reaches_goal_in_open_space(fake):
    zs, zg = fake.embed(np.array(OPEN))
    p = cem_plan(fake, zs, zg, SMALL_CEM, seed=0)
    assert p.exact and p.planner == "cem"
    assert p.actions.shape == (15, 2) and p.latents.shape == (16, fake.latent_dim)
    assert np.all(np.abs(p.actions) <= 1.0)
    # the latents are the honest rollout of the actions
    np.testing.assert_allclose(rollout_mean(fake, zs, p.actions[None])[0], p.latents, atol=1e-5)


def test_cem_is_seeded(fake):
    zs, zg = fake.embed(np.array(OPEN))
    a = cem_plan(fake, zs, zg, SMALL_CEM, seed=3).actions
    b = cem_plan(fake, zs, zg, SMALL_CEM, seed=3).actions
    np.testing.assert_array_equal(a, b)


def test_cem_cfg_rejects_bad_values():
    with pytest.raises(ValueError, match="elite"):
        CEMCfg(candidates=10, elite=10)
    with pytest.raises(ValueError, match="positive integers"):
        CEMCfg(horizon=0)


def test_collocation_reaches_goal_in_open_space(fake):
    zs, zg = fake.embed(np.array(OPEN))
    p = collocation_plan(fake, zs, zg, CollocationCfg(resolution=15, iterations=400))
    assert p.planner == "collocation" and p.exact, p.message
    assert "dynamics residual" in p.message


def test_trajectory_optimisers_ignore_the_density(fake, query):
    """The fake's dynamics do not stop at its wall; only its density does. CEM and
    collocation (as in the paper) use no rejection, so their straight routes cross it."""
    zs, zg = query
    p = collocation_plan(fake, zs, zg, CollocationCfg(resolution=20, iterations=300))
    assert fake.wall_crossings(p.latents) > 0
    q = cem_plan(fake, zs, zg, SMALL_CEM, seed=0)
    assert fake.wall_crossings(q.latents) > 0


def test_cem_episode_on_point_mass(fake):
    env = PointMassEnv(start=OPEN[0], goal=OPEN[1])
    ep = run_episode(env, fake, env.goal_image(), MPCCfg(n_max=40, keep_observations=False),
                     planner=CEMController(SMALL_CEM))
    assert ep.success and ep.planner == "cem"
    assert len(ep.plans) >= 1 and len(ep.planning_times) == len(ep.plans)
    assert ep.actions.shape == (ep.steps, 2)


def test_collocation_controller_replans_every_n_replan(fake):
    env = PointMassEnv(start=OPEN[0], goal=(0.6, 0.6))  # across the wall's top: not reached
    ctl = CollocationController(CollocationCfg(resolution=8, iterations=50, n_replan=5))
    ep = run_episode(env, fake, env.goal_image(), MPCCfg(n_max=20, keep_observations=False),
                     planner=ctl)
    assert ep.plan_steps == list(range(0, ep.steps, 5))


class _TowardsGoal:
    """A goal policy on latents: the fake's own inverse model towards the goal."""

    kind = "gcbc"

    def __init__(self, m):
        self.m = m

    def act(self, z, z_goal, context=None):
        assert context is None
        return self.m.propose_action(z, z_goal)


def test_goal_policy_controller_episode(fake):
    env = PointMassEnv(start=OPEN[0], goal=OPEN[1])
    ep = run_episode(env, fake, env.goal_image(), MPCCfg(n_max=30, keep_observations=False),
                     planner=GoalPolicyController(_TowardsGoal(fake)))
    assert ep.success and ep.plans == [] and len(ep.planning_times) == ep.steps


def test_goal_policy_nan_action_is_an_error(fake):
    class Bad(_TowardsGoal):
        def act(self, z, z_goal, context=None):
            return np.full((1, 2), np.nan, np.float32)

    env = PointMassEnv(start=OPEN[0], goal=OPEN[1])
    with pytest.raises(FloatingPointError, match="NaN"):
        run_episode(env, fake, env.goal_image(), MPCCfg(n_max=5),
                    planner=GoalPolicyController(Bad(fake)))


def test_baseline_episode_checks_the_goal_image(fake):
    env = PointMassEnv()
    with pytest.raises(ValueError, match="uint8"):
        run_episode(env, fake, np.zeros((64, 64, 3), np.float32), planner=CEMController())


def test_unknown_goal_policy_kind():
    class P:
        kind = "other"
    with pytest.raises(ValueError, match="kind"):
        GoalPolicyController(P())


def test_fake_without_vjp_still_plans_collocation():
    m = FakeLatentModel(latent_dim=4)
    zs, zg = m.embed(np.array(OPEN))
    p = collocation_plan(_NoExtras(m), zs, zg, CollocationCfg(resolution=10, iterations=100))
    assert p.latents.shape == (11, 4)
