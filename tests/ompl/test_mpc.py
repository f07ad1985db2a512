"""MPC on the fake environment (no simulator)."""

import logging

import numpy as np
import pytest

from elast_ompl.mpc import MPCCfg, run_episode
from elast_ompl.planner.cfg import ElastCfg
from elast_ompl.planner.transitions import ModelOutputError
from elast_ompl.testing import FakeLatentModel, PointMassEnv, PointMassWorld


def wall_crossed(env_positions, world) -> bool:
    p = np.asarray(env_positions)
    return bool(world.crosses_wall(p[:-1], p[1:]).any())


@pytest.mark.parametrize("planner", ["elast", "rrt"])
def test_reaches_the_goal_around_the_wall(fake, planner):
    env = PointMassEnv(start=(-0.6, -0.6), goal=(0.6, -0.6), max_steps=300)
    cfg = MPCCfg(n_replan=25, n_max=120, planner=ElastCfg(n_iter=8000))
    res = run_episode(env, fake, env.goal_image(), cfg, planner=planner)
    assert res.success and res.end_reason == "success", res.messages
    pos = np.array([env.start] + [i["pos"] for i in res.infos])
    assert pos[:, 1].max() > fake.world.wall_top  # went over the wall's end
    assert not wall_crossed(pos, fake.world)
    assert res.steps == len(res.actions) == len(res.infos)
    assert len(res.observations) == res.steps + 1
    assert res.latents.shape == (res.steps + 1, 16)
    assert len(res.plans) == len(res.planning_times) >= 1 and res.plan_steps[0] == 0
    if planner == "elast":
        assert res.steps < 40  # the plan is near-shortest (about 22 steps)


def test_replans_every_n_replan_steps(fake):
    env = PointMassEnv(start=(-0.6, -0.6), goal=(0.6, -0.6))
    res = run_episode(env, fake, env.goal_image(),
                      MPCCfg(n_replan=5, n_max=60, planner=ElastCfg(n_iter=8000)))
    assert res.success
    assert all(b - a <= 5 for a, b in zip(res.plan_steps, res.plan_steps[1:]))
    assert len(res.plans) >= res.steps // 5


def test_start_at_the_goal(fake):
    env = PointMassEnv(start=(0.3, 0.3), goal=(0.3, 0.3))
    res = run_episode(env, fake, env.goal_image(), MPCCfg(n_max=10))
    assert res.success and res.steps == 0 and res.end_reason == "success"


def test_unreachable_goal_is_reported(fake, caplog):
    # inside the wall: at least 0.05 from any free position
    env = PointMassEnv(start=(-0.6, -0.6), goal=(0.0, -0.5), success_radius=0.03, max_steps=500)
    with caplog.at_level(logging.WARNING, logger="elast_ompl.mpc"):
        res = run_episode(env, fake, env.goal_image(),
                          MPCCfg(n_replan=10, n_max=25, planner=ElastCfg(n_iter=1500)))
    assert not res.success and res.end_reason == "n_max" and res.steps == 25
    assert res.n_approximate == len(res.plans) >= 1
    assert any("approximate" in m for m in res.messages)
    assert any("approximate" in r.getMessage() for r in caplog.records)


def test_bad_images_are_refused(fake):
    env = PointMassEnv()
    good = env.goal_image()
    with pytest.raises(ValueError, match=r"\(64, 64, 3\) uint8"):
        run_episode(env, fake, good.astype(np.float32))
    with pytest.raises(ValueError, match=r"got shape \(32, 32, 3\)"):
        run_episode(env, fake, good[:32, :32])
    with pytest.raises(ValueError, match="context"):
        run_episode(env, fake, good, context_image=good)  # the fake takes no context
    with pytest.raises(ValueError, match="unknown planner"):
        run_episode(env, fake, good, planner="prm")

    class BadEnv(PointMassEnv):
        def reset(self, **kw):
            obs, info = super().reset(**kw)
            return obs[..., :1], info

    with pytest.raises(ValueError, match="observation"):
        run_episode(BadEnv(), fake, good)


def test_nan_model_raises_clearly():
    model = FakeLatentModel(nan_after=100, n_calibration=2000)
    env = PointMassEnv()
    with pytest.raises(ModelOutputError, match="NaN"):
        run_episode(env, model, env.goal_image(), MPCCfg(planner=ElastCfg(n_iter=2000)))


def test_for_env_defaults():
    cfg = MPCCfg.for_env("Reach")
    assert (cfg.n_replan, cfg.n_max, cfg.planner.n_iter) == (25, None, 7500)
    cfg = MPCCfg.for_env("Hammer")  # held expansions, the plan executor, the goal proposal
    assert (cfg.n_replan, cfg.planner.n_iter, cfg.executor) == (25, 30000, "plan")
    assert cfg.planner.action_sampler == "learned_goal" and cfg.planner.max_duration == 3
    # PlanarArm: the progress executor and feedback (validation cases; docs/PLANNER.md)
    cfg = MPCCfg.for_env("PlanarArm")
    assert cfg.executor == "progress" and cfg.feedback is not None
    assert (cfg.progress_window, cfg.progress_tube) == (8, 1.0)
    assert MPCCfg.for_env("Reach").executor == "policy"


def test_the_step_limit_is_n_max_or_the_environments_own():
    """``for_env`` leaves n_max None: an episode then takes its environment's limit
    (gymnasium's spec, else ``unwrapped.max_steps``), Table 6's for the paper's."""
    class Spec:
        max_episode_steps = 7

    env = PointMassEnv(max_steps=30)
    assert MPCCfg(n_max=None).step_limit(env) == 30
    assert MPCCfg(n_max=12).step_limit(env) == 12
    env.spec = Spec()
    assert MPCCfg(n_max=None).step_limit(env) == 7
    with pytest.raises(ValueError, match="no step limit"):
        MPCCfg(n_max=None).step_limit(object())


def test_stalling_on_a_waypoint_triggers_a_replan():
    class Frozen(FakeLatentModel):  # its policy never moves the point
        def propose_action(self, z, z_next):
            return np.zeros((len(z), 2), np.float32)

    model = Frozen(n_calibration=4000)
    env = PointMassEnv(start=(-0.6, -0.6), goal=(-0.2, -0.6))
    res = run_episode(env, model, env.goal_image(),
                      MPCCfg(n_replan=50, n_max=12, stall_steps=3, planner=ElastCfg(n_iter=500)))
    assert not res.success and res.n_stalls >= 2
    assert any("stalled" in m for m in res.messages)
    assert len(res.plans) == res.n_stalls + 1


@pytest.mark.parametrize("planner", ["elast", "rrt"])
def test_feedback_plans_around_a_wall_the_model_does_not_know(planner):
    """The model believes the plane is free; the environment has the wall. The paper's loop
    replans the same push into the wall until n_max; with execution feedback each blocked
    step closes that direction there, and the next plans climb round the wall."""
    from elast_ompl.feedback import FeedbackCfg
    blind = FakeLatentModel(world=PointMassWorld(wall_top=-5.0), n_calibration=4000)
    out = {}
    for fb in (None, FeedbackCfg()):
        env = PointMassEnv(start=(-0.6, -0.6), goal=(0.6, -0.6), max_steps=300)
        cfg = MPCCfg(n_replan=25, n_max=120, planner=ElastCfg(n_iter=3000), feedback=fb,
                     keep_observations=False)
        res = run_episode(env, blind, env.goal_image(), cfg, planner=planner)
        pos = np.array([env.start] + [i["pos"] for i in res.infos])
        assert not wall_crossed(pos, env.world)
        out[fb is not None] = res
    assert not out[False].success and out[False].n_blocked == 0
    assert out[True].success, out[True].messages
    assert out[True].n_blocked >= 1
    assert any("blocked for the rest of the episode" in m for m in out[True].messages)


def test_feedback_replans_a_trajectory_optimiser_on_the_corrected_model():
    from elast_ompl.baselines.cem import CEMCfg
    from elast_ompl.baselines.controllers import CEMController
    from elast_ompl.feedback import FeedbackCfg
    blind = FakeLatentModel(world=PointMassWorld(wall_top=-5.0), n_calibration=4000)
    cem = CEMController(CEMCfg(horizon=15, candidates=100, elite=10, iterations=4))
    best_y = {}
    for fb in (None, FeedbackCfg()):
        env = PointMassEnv(start=(-0.6, -0.6), goal=(0.6, -0.6), max_steps=300)
        res = run_episode(env, blind, env.goal_image(),
                          MPCCfg(n_max=120, feedback=fb, keep_observations=False), planner=cem)
        best_y[fb is not None] = max(i["pos"][1] for i in res.infos)
        if fb is not None:
            assert res.n_blocked >= 1 and len(res.plans) >= res.n_blocked  # one replan each
    # blind CEM pushes straight into the wall; with feedback it climbs along it
    assert best_y[False] < -0.3 and best_y[True] > 0.0


def test_shortcut_one_steers_to_every_waypoint(fake):
    """``MPCCfg.shortcut``: the executor steers to the furthest of the next ``shortcut``
    waypoints that is one executable step away; with 1, to the next waypoint only."""
    from elast_ompl.mpc import _choose_target
    from elast_ompl.planner.transitions import TransitionChecker

    checker = TransitionChecker(fake, ElastCfg())
    # a free straight line below the wall, waypoints a fifth of one action apart
    step = fake.world.step / 5  # four waypoints: 0.8 of one full action
    pos = np.stack([np.linspace(-0.6, -0.6 + 8 * step, 9), np.full(9, -0.8)], 1)
    path = fake.embed(pos).astype(np.float32)
    far, _ = _choose_target(fake, checker, path[0], path, 0, 4)
    near, _ = _choose_target(fake, checker, path[0], path, 0, 1)
    assert (far, near) == (4, 1)
    assert _choose_target(fake, checker, path[6], path, 6, 4)[0] == 8  # capped at the end


@pytest.mark.parametrize("field", ["n_replan", "n_max", "lookahead", "stall_steps", "shortcut",
                                   "progress_window", "progress_candidates"])
def test_mpc_cfg_refuses_counts_below_one(field):
    with pytest.raises(ValueError, match=field):
        MPCCfg(**{field: 0})


def test_the_plan_executor_acts_where_the_policy_knows_nothing():
    """A blind policy (always the box's centre) cannot follow any path; the plan's own
    actions do what the model predicted (``MPCCfg.executor="plan"``)."""
    from elast_ompl.testing import BlindPolicyModel
    blind = BlindPolicyModel()
    # success within the planner's goal radius (1.5 d_avg, about 0.16): the last edge into
    # z_goal is the policy's, and a blind policy cannot close a tighter gap
    env = PointMassEnv(start=(-0.6, -0.6), goal=(-0.6, 0.3), success_radius=0.2)
    base = MPCCfg(n_replan=10, n_max=40, planner=ElastCfg(n_iter=3000))
    pol = run_episode(env, blind, env.goal_image(), base)
    assert not pol.success and np.abs(pol.actions).max() == 0.0
    res = run_episode(env, blind, env.goal_image(), base.replace(executor="plan"))
    assert res.success, res.messages
    # open loop between replans: the first steps are the first plan's own actions
    k = min(10, len(res.plans[0].actions), res.steps)
    np.testing.assert_allclose(res.actions[:k], res.plans[0].actions[:k], atol=1e-6)
    assert all(b - a <= 10 for a, b in zip(res.plan_steps, res.plan_steps[1:]))


def test_a_progress_tube_must_be_positive():
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="progress_tube"):
            MPCCfg(progress_tube=bad)


def test_an_unknown_executor_is_refused():
    with pytest.raises(ValueError, match="executor must be one of"):
        MPCCfg(executor="teleport")


def test_the_progress_executor_takes_the_longest_safe_step_along_the_path(fake):
    """``MPCCfg.executor="progress"``: among sampled actions, the one whose prediction
    leaves the least of the path to go; on a straight free line of waypoints a fifth of an
    action apart it steps a full action along the line (five waypoints)."""
    from elast_ompl.mpc import _progress_action
    from elast_ompl.planner.transitions import TransitionChecker

    checker = TransitionChecker(fake, ElastCfg())
    step = fake.world.step / 5
    pos = np.stack([np.linspace(-0.6, -0.6 + 12 * step, 13), np.full(13, -0.8)], 1)
    path = fake.embed(pos).astype(np.float32)
    rng = np.random.default_rng(0)
    cfg = MPCCfg(executor="progress", progress_window=8)
    target, a = _progress_action(checker, path[0], path, 0, cfg, rng)
    assert 5 <= target <= 8 and a[0] > 0.95 and abs(a[1]) < 0.1
    # the window caps it: with 2 waypoints ahead it lands near the second
    target, a = _progress_action(checker, path[0], path, 0, cfg.replace(progress_window=2), rng)
    assert target == 2 and 0.3 < a[0] < 0.5
    # a tube too thin for any draw to land in: the policy's step to the next waypoint
    target, a = _progress_action(checker, path[0], path, 0, cfg.replace(progress_tube=1e-9),
                                 rng)
    assert target in (1, 2, 3, 4) and a[0] <= 0.85


def test_the_progress_executor_needs_no_policy_to_follow_the_path():
    """A blind policy (always the box's centre) cannot follow any path; the progress
    executor's sampled actions follow it around the wall."""
    from elast_ompl.testing import BlindPolicyModel
    blind = BlindPolicyModel()
    env = PointMassEnv(start=(-0.6, -0.6), goal=(0.6, -0.6), success_radius=0.2)
    base = MPCCfg(n_replan=25, n_max=80, planner=ElastCfg(n_iter=8000), keep_observations=False)
    pol = run_episode(env, blind, env.goal_image(), base)
    assert not pol.success and np.abs(pol.actions).max() == 0.0
    res = run_episode(env, blind, env.goal_image(), base.replace(executor="progress"))
    assert res.success, res.messages
    pos = np.array([env.start] + [i["pos"] for i in res.infos])
    assert pos[:, 1].max() > blind.world.wall_top and not wall_crossed(pos, blind.world)
    assert res.steps < 40
