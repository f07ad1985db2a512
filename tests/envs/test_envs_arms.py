"""PlanarArm and Reach: the block environments' gymnasium surface, test cases that are what
they claim (a straight-line controller on the true state fails, a shortest-path controller
succeeds), physics that keeps the arms out of the obstacles, pictures that show what PyBullet
shows, and small datasets."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("pybullet")

from env_checks import (
    assert_image_spaces,
    assert_registered,
    assert_reproducible,
    check_env_passes,
    made_fixture,
)

import envs
from envs.arm import LINK1_RGB, LINK2_RGB, arm_clearance
from envs.controllers import rollout, straight_line_action
from envs.dataset import DEFAULT_COLLECT
from envs.geometry import rect_signed_distance

pytestmark = pytest.mark.pybullet

NAMES = ["PlanarArm", "Reach"]
STATE_DIMS = {"PlanarArm": 2 + 9, "Reach": 2}
PENETRATION_TOL = {"PlanarArm": 0.02, "Reach": 0.002}  # about two substeps of motion


made = made_fixture(NAMES)


def _straight_success(env: gym.Env, task: envs.Task, patience: int = 5) -> bool:
    """The straight-line controller of ``rollout``, stopped early (as a failure) once the
    state has stood still for ``patience`` steps: the controller is a function of the state,
    so a state that no longer changes never will."""
    u = env.unwrapped
    _, info = env.reset(seed=0, options={"task": task})
    history = [info["state"][:2]]
    while True:
        a = straight_line_action(info["state"][:2], task.goal, u.cfg.max_step)
        _, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            return bool(info["success"])
        history.append(info["state"][:2])
        if len(history) > patience and np.abs(history[-1] - history[-1 - patience]).max() < 1e-4:
            return False


# -- the gymnasium surface -------------------------------------------------------------------
def test_registered_with_appendix_sizes():
    assert envs.ARM_IDS == {"PlanarArm": "elast/PlanarArm-v0", "Reach": "elast/Reach-v0"}
    assert_registered(envs.ARM_IDS, envs.STEP_LIMITS)
    arm, reach = DEFAULT_COLLECT["elast/PlanarArm-v0"], DEFAULT_COLLECT["elast/Reach-v0"]
    assert (arm.episodes, arm.per_context, arm.horizon) == (300 * 20, 20, 25)  # Table 5
    assert (reach.episodes, reach.per_context, reach.horizon) == (1000, None, 50)  # Table 4


@pytest.mark.parametrize("name", NAMES)
def test_check_env(made, name):
    check_env_passes(made[name])


@pytest.mark.parametrize("name", NAMES)
def test_spaces_info_and_limits(made, name):
    env = made[name]
    u = env.unwrapped
    _, info = assert_image_spaces(env, 2, envs.STEP_LIMITS[name], STATE_DIMS[name])
    if name == "PlanarArm":
        assert u.state_names[:2] == ("q1", "q2")
        np.testing.assert_array_equal(info["state"][2:], u.context)


@pytest.mark.parametrize("name", NAMES)
def test_task_fields_and_images(made, name):
    env = made[name]
    u = env.unwrapped
    task = u.sample_task(np.random.default_rng(3))
    assert task.difficulty == "hard"
    assert task.start.shape == task.goal.shape == (2,)
    assert task.start.dtype == task.goal.dtype == np.float32
    assert task.goal_image.shape == (64, 64, 3) and task.goal_image.dtype == np.uint8
    np.testing.assert_array_equal(task.goal_image, u.render_state(task.goal, task.context))
    if name == "PlanarArm":
        assert task.context.shape == (9,) and task.context.dtype == np.float32
        np.testing.assert_array_equal(task.context_image, u.context_image(task.context))
        for rgb in (LINK1_RGB, LINK2_RGB):  # the scene without the arm
            assert not np.all(task.context_image == rgb, axis=-1).any()
    else:
        assert task.context is None and task.context_image is None
    obs, info = env.reset(seed=0, options={"task": task})
    np.testing.assert_array_equal(obs, u.render_state(task.start))
    np.testing.assert_array_equal(info["state"][:2], task.start)
    assert np.any(obs != u.context_image(), axis=-1).sum() > 60  # the arm is in the picture
    assert np.any(obs != task.goal_image, axis=-1).sum() > 30  # and elsewhere at the goal
    with pytest.raises(ValueError, match="difficulty"):
        u.sample_task(np.random.default_rng(0), "impossible")


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_task_same_images(name):
    assert_reproducible(name, ("start", "goal", "goal_image", "context", "context_image"), 30)


@pytest.mark.parametrize("name", NAMES)
def test_success_terminates_and_truncation(made, name):
    env = made[name]
    u = env.unwrapped
    task = u.sample_task(np.random.default_rng(4), "easy")
    _, info = env.reset(seed=0, options={"task": task})
    for _ in range(20):
        a = straight_line_action(info["state"][:2], task.goal, u.cfg.max_step)
        _, reward, term, trunc, info = env.step(a)
        assert reward == pytest.approx(-np.linalg.norm(info["state"][:2] - task.goal), abs=1e-5)
        if term:
            break
    assert term and info["success"] and not trunc
    gap = np.abs(info["state"][:2] - task.goal)
    assert (gap.max() if name == "PlanarArm" else np.linalg.norm(gap)) <= u.cfg.goal_tol
    env.reset(seed=0, options={"start": task.start, "goal": task.start + 1.0})
    for t in range(u.max_steps):
        _, _, term, trunc, info = u.step(np.zeros(2, np.float32))
        assert not term and trunc == (t == u.max_steps - 1)
    assert not info["success"]


@pytest.mark.parametrize("name", NAMES)
def test_block_position_is_the_older_name_of_position(made, name):
    """``block_position`` (every planar scene had it before the planar-scene base) is the
    true position: the arm's joint angles, Reach's end-effector position."""
    u = made[name].unwrapped
    task = u.sample_task(np.random.default_rng(3), "easy")
    made[name].reset(seed=0, options={"task": task})
    own = u.joint_positions if name == "PlanarArm" else u.ee_position
    np.testing.assert_array_equal(u.block_position, u.position)
    np.testing.assert_array_equal(u.block_position, own)
    np.testing.assert_allclose(u.block_position, task.start, atol=1e-6)


def test_success_needs_both_joints_within_tolerance(made):
    u = made["PlanarArm"].unwrapped
    q = u.sample_free_positions(np.random.default_rng(5), 1)[0].astype(np.float64)
    tol = u.cfg.goal_tol
    assert u._reached(q, q + [0.9 * tol, -0.9 * tol])
    assert not u._reached(q, q + [1.1 * tol, 0.0]) and not u._reached(q, q + [0.0, 1.1 * tol])


@pytest.mark.parametrize("name,bad", [("PlanarArm", [0.0, 3.0]), ("Reach", [0.09, 0.0])])
def test_reset_rejects_bad_input(made, name, bad):
    env = made[name]
    with pytest.raises(ValueError, match="is not a free"):
        env.reset(options={"start": np.array(bad)})  # past the elbow limit / inside the T
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.unwrapped.step(np.array([np.nan, 0.0], np.float32))


# -- test cases ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_straight_line_fails_on_hard_cases(made, name):
    env = made[name]
    rng = np.random.default_rng(20)
    tasks = [env.unwrapped.sample_task(rng) for _ in range(50)]
    rate = np.mean([_straight_success(env, t) for t in tasks])
    assert rate <= 0.2, rate  # measured: 0.00 for both (docs/ENVIRONMENTS.md)


@pytest.mark.parametrize("name", NAMES)
def test_geodesic_controller_solves_hard_cases(made, name):
    env = made[name]
    u = env.unwrapped
    rng = np.random.default_rng(12)
    results = [rollout(env, u.sample_task(rng), "geodesic") for _ in range(10)]
    assert np.mean([r.success for r in results]) >= 0.9
    assert max(r.steps for r in results if r.success) <= u.max_steps


@pytest.mark.parametrize("name", NAMES)
def test_straight_line_reaches_easy_goals(made, name):
    env = made[name]
    rng = np.random.default_rng(11)
    tasks = [env.unwrapped.sample_task(rng, "easy") for _ in range(10)]
    assert np.mean([rollout(env, t, "straight").success for t in tasks]) >= 0.9


def test_planar_arm_cases(made):
    u = made["PlanarArm"].unwrapped
    cfg = u.cfg
    budget = cfg.solvable_fraction * u.default_max_steps * cfg.max_step
    rng = np.random.default_rng(13)
    for _ in range(15):
        t = u.sample_task(rng)
        assert abs(t.start[0] - t.goal[0]) >= np.pi / 2  # appendix B
        assert max(abs(t.start[1]), abs(t.goal[1])) <= u.MAX_ELBOW_BEND
        discs = t.context.reshape(3, 3).astype(np.float64)
        assert not u._segment_free(t.start, t.goal, u._scene_for(t.context))
        d = u.geodesic_distance(t.start, t.goal, t.context)  # the planner on the true C-space
        assert np.isfinite(d) and np.linalg.norm(t.start - t.goal) <= d <= budget
        # every obstacle lies beyond the elbow's reach, and within the outstretched arm's
        rho = np.hypot(discs[:, 0], discs[:, 1])
        inner = cfg.link_lengths[0] + cfg.link_half_width + u.ELBOW_CLEARANCE
        assert np.all(rho - discs[:, 2] >= inner - 1e-5) and np.all(rho <= 1.7 + 1e-5)
        assert np.all(arm_clearance(np.stack([t.start, t.goal]), discs, cfg.link_lengths,
                                    cfg.link_half_width) >= 0)


def test_planar_arm_folded_arm_passes_every_obstacle(made):
    # |q2| >= 2: cos(q2) <= -0.4, so all of link 2 (0.8 long) stays within 1.0 of the base
    u = made["PlanarArm"].unwrapped
    rng = np.random.default_rng(14)
    for _ in range(5):
        ctx = u.sample_context(rng)
        lim = u.cfg.q1_limit
        q = np.column_stack([rng.uniform(-lim, lim, 2000),
                             rng.choice([-1, 1], 2000) * rng.uniform(2.0, 2.7, 2000)])
        assert u._free(q, u._scene_for(ctx)).all()
        assert u.config_grid(ctx).main_fraction >= u.MIN_MAIN_FRACTION


def test_reach_cases_straddle_the_stem(made):
    u = made["Reach"].unwrapped
    sx, _, sw, sh, _ = u.STEM
    rng = np.random.default_rng(15)
    for _ in range(20):
        t = u.sample_task(rng)
        assert t.start[1] * t.goal[1] < 0  # opposite sides of the stem
        assert min(abs(t.start[1]), abs(t.goal[1])) >= sh + u.cfg.ee_radius - 1e-6
        for xy in (t.start, t.goal):  # beside the stem, not past its end
            assert sx - sw - 1e-6 <= xy[0] <= u.CROSSBAR[0] - u.CROSSBAR[2]
        assert not u._segment_free(t.start, t.goal, u._scene)
        d = u.geodesic_distance(t.start, t.goal)
        assert 1.2 * np.linalg.norm(t.start - t.goal) < d < 0.7  # round the stem's end


# -- physics -----------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_never_enters_obstacles_or_leaves_bounds(name):
    env = envs.make(name)
    u = env.unwrapped
    rng = np.random.default_rng(7)
    worst, states, n = -np.inf, [], 0
    try:
        for episode in range(6):
            _, info = env.reset(seed=episode)
            obstacles = u._scene.obstacles
            a = np.zeros(2, np.float32)
            for t in range(200):  # held full-speed actions: long pushes into obstacles
                if t % 8 == 0:
                    a = np.sign(rng.uniform(-1, 1, 2)).astype(np.float32) * rng.uniform(0.5, 1)
                _, _, _, _, info = u.step(a)
                s = info["state"][:2].astype(np.float64)
                states.append(s)
                if name == "PlanarArm":
                    gap = arm_clearance(s, obstacles, u.cfg.link_lengths, u.cfg.link_half_width)
                else:
                    gap = rect_signed_distance(s, obstacles).min(axis=1) - u.cfg.ee_radius
                worst = max(worst, -float(gap[0]))
                n += 1
    finally:
        env.close()
    states = np.stack(states)
    assert n == 1200
    assert worst < PENETRATION_TOL[name], f"sank {worst:.4f} into an obstacle"
    assert worst > -0.05 * (1 if name == "PlanarArm" else 0.1)  # it did touch them
    if name == "PlanarArm":  # joint limits
        assert np.abs(states[:, 0]).max() <= np.pi + 1e-3
        assert np.abs(states[:, 1]).max() <= u.cfg.q2_limit + 1e-3
    else:  # workspace
        assert np.abs(states).max() <= u.cfg.half_size - u.cfg.ee_radius + PENETRATION_TOL[name]


@pytest.mark.parametrize("name,start", [("PlanarArm", [0.0, 2.0]), ("Reach", [-0.18, 0.15])])
def test_free_motion_is_the_commanded_velocity(name, start):
    env = envs.make(name)
    u = env.unwrapped
    try:
        env.reset(options={"start": np.array(start), "goal": np.array(start)})
        for a in ([1, 0], [0, -1], [0.5, 0.5], [-1, 1]):
            before = u.position
            _, _, _, _, info = u.step(np.array(a, np.float32))
            np.testing.assert_allclose(info["state"][:2] - before, np.array(a) * u.cfg.max_step,
                                       atol=0.01 * u.cfg.max_step + 1e-4)
    finally:
        env.close()


def test_planar_arm_raster_matches_pybullet_camera():
    env = envs.make("PlanarArm")
    u = env.unwrapped
    rng = np.random.default_rng(3)
    try:
        for _ in range(4):
            env.reset(options={"task": u.sample_task(rng)})
            for _ in range(3):
                u.step(rng.uniform(-1, 1, 2).astype(np.float32))
            _, labels = u.pybullet_image()
            raster = u.render_labels(u.joint_positions)
            # TinyRenderer's capsules are polygons inside the circle: links of about 50 px
            # come out 2-5 px smaller, at their edges
            assert (labels != raster).mean() < 0.006
            for label in (2, 3):  # each link where it should be
                cb = np.argwhere(labels == label).mean(axis=0)
                cr = np.argwhere(raster == label).mean(axis=0)
                assert np.abs(cb - cr).max() < 1.5, (label, cb, cr)
    finally:
        env.close()


# -- Reach: the Panda ------------------------------------------------------------------------
def test_reach_ik_is_accurate_within_limits_and_smooth(made):
    u = made["Reach"].unwrapped
    lim = u.cfg.half_size - u.cfg.ee_radius
    g = np.linspace(-lim, lim, 9)
    lo, hi = (np.array(v) for v in zip(*u._limits))
    Q = np.empty((9, 9, 7))
    for i, x in enumerate(g):
        for j, y in enumerate(g):
            Q[i, j] = q = u.arm_configuration(np.array([x, y]))
            assert np.all(q >= lo - 1e-6) and np.all(q <= hi + 1e-6)
            ee = u.link_frames(np.array([x, y]))[0][11]
            assert np.linalg.norm(ee - [x, y, u.cfg.ee_height]) < 0.006
    # a function of the position: 5.5 cm apart, no joint moves more than 0.35 rad
    assert max(np.abs(np.diff(Q, axis=0)).max(), np.abs(np.diff(Q, axis=1)).max()) < 0.35
    np.testing.assert_array_equal(u.arm_configuration(np.array([0.01, 0.1])),
                                  u.arm_configuration(np.array([0.01, 0.1])))


def test_reach_only_the_fingers_can_touch_the_t(made):
    u = made["Reach"].unwrapped
    r = u.cfg.ee_radius
    sx, _, sw, sh, _ = u.STEM
    bx, _, bw, bh, _ = u.CROSSBAR
    touching = [(sx, sh + r), (sx - sw - r, 0.0), (bx - bw - r, 0.1), (bx + bw + r, -0.1),
                (bx, bh + r), (0.0, -sh - r)]
    rng = np.random.default_rng(16)
    for pos in np.vstack([touching, u.sample_free_positions(rng, 10)]):
        assert u.arm_clearance(pos) > 0.005, pos  # the rest of the arm passes above the T
        assert u.finger_extent(pos) <= r, pos  # and the fingers fit in their cylinder


def test_reach_raster_matches_pybullet_camera(made):
    u = made["Reach"].unwrapped
    for pos in ([-0.1, 0.1], [0.0, -0.08], [0.18, 0.18], [0.15, -0.2]):
        u.reset(options={"start": np.array(pos), "goal": np.array(pos)})
        _, labels = u.pybullet_image()
        raster = u.render_labels(u.ee_position)
        assert ((labels == 1) != (raster == 1)).mean() < 0.02  # the T, where not hidden
        arm, ours = labels >= 2, raster >= 2
        assert (arm & ours).sum() / (arm | ours).sum() > 0.55  # the capsules model the arm
        # the meshes' hand shows where ours is (ours is drawn whole: the real wrist hides
        # the hand's middle from above, measured 0.76-0.94)
        hand = labels == 3
        assert (hand & (raster == 3)).sum() / hand.sum() > 0.7, pos


# -- datasets ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_small_dataset(tmp_path, name):
    kw = {"per_context": 2} if name == "PlanarArm" else {}
    envs.collect(name, tmp_path / name, episodes=4, horizon=5, progress=False, **kw)
    d = envs.load_dataset(tmp_path / name, name)
    assert d.obs.shape == (4, 6, 64, 64, 3) and d.actions.shape == (4, 5, 2)
    assert d.states.shape == (4, 6, STATE_DIMS[name])
    env = envs.make(name)
    try:
        u = env.unwrapped
        for i, t in ((0, 0), (3, 5)):
            ctx = None if d.context_params is None else d.context_params[d.context_index[i]]
            np.testing.assert_array_equal(d.obs[i, t], u.render_state(d.states[i, t, :2], ctx))
        if name == "PlanarArm":
            assert d.n_contexts == 2
            np.testing.assert_array_equal(d.context_images[1],
                                          u.context_image(d.context_params[1]))
        assert 0 < envs.coverage(d, env).fraction <= 1
    finally:
        env.close()
