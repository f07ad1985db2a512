"""The Metaworld tasks (Button, Drawer, Hammer): gymnasium surface, determinism, exact goal
images, test cases that the scripted policy solves and a straight line does not, and a data
policy whose episodes move the objects."""

from __future__ import annotations

import env_checks as checks
import numpy as np
import pytest

checks.require("metaworld")

import envs  # noqa: E402
from envs.dataset import motion_summary  # noqa: E402
from envs.metaworld_tasks import ENVS, MetaworldTask  # noqa: E402

pytestmark = pytest.mark.mujoco

NAMES = list(envs.METAWORLD_IDS)
STATE_DIMS = {"Button": 7, "Drawer": 7, "Hammer": 12}


made = checks.made_fixture(NAMES)


@pytest.fixture(scope="module")
def tasks(made):
    """10 test cases per task, drawn once (sampling runs the scripted policy)."""
    return {n: [made[n].unwrapped.sample_task(np.random.default_rng([20, k])) for k in range(10)]
            for n in NAMES}


def test_registered_lazily_and_resolved():
    checks.assert_registered(envs.METAWORLD_IDS, envs.STEP_LIMITS, ("mujoco", "metaworld"))


def test_missing_simulator_says_what_to_install():
    checks.assert_missing_module_says_install("metaworld", "Button", "pip install 'metaworld>=3'")


@pytest.mark.parametrize("name", NAMES)
def test_check_env(made, name):
    checks.check_env_passes(made[name])


@pytest.mark.parametrize("name", NAMES)
def test_spaces_info_and_task(made, tasks, name):
    env = made[name]
    u = env.unwrapped
    checks.assert_image_spaces(env, 4, 75, STATE_DIMS[name])
    task = tasks[name][0]
    assert isinstance(task, MetaworldTask) and task.context is None
    assert task.start.shape == task.goal.shape == (STATE_DIMS[name],)
    assert task.goal_image.shape == (64, 64, 3) and task.goal_image.dtype == np.uint8
    obs, info = env.reset(seed=0, options={"task": task})
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8
    np.testing.assert_allclose(info["state"], task.start, atol=1e-6)
    assert info["success"] is False
    np.testing.assert_array_equal(info["goal"], task.goal)
    # `elast diagnose`'s state distance: hand and moving objects, not the gripper opening
    d = u.state_distances(task.start[None], task.goal[None])
    assert d.shape == (1,) and d[0] > 0.01
    moved = task.start.copy()
    moved[3] += 1.0
    assert u.state_distances(task.start, moved) == 0.0
    # start and objects inside the declared ranges
    lo, hi = (np.asarray(b) for b in u.hand_box)
    olo, ohi = u.objects_range
    assert np.all((lo <= task.hand_init) & (task.hand_init <= hi))
    assert np.all((olo <= task.objects_init) & (task.objects_init <= ohi))
    assert np.linalg.norm(task.start[:3] - task.hand_init) < 0.03  # the hand went there
    assert not np.array_equal(obs, task.goal_image)
    # a far-out action is clipped to the box, not rejected
    obs, reward, term, trunc, info = env.step(np.array([5, 0, 0, 0], np.float32))
    assert reward == 0.0 and not term and not trunc
    assert abs(info["state"][0] - task.start[0]) < 0.015
    with pytest.raises(ValueError, match="finite"):
        u.step(np.array([np.nan, 0, 0, 0], np.float32))
    with pytest.raises(ValueError, match="difficulty"):
        u.sample_task(np.random.default_rng(0), "impossible")


@pytest.mark.parametrize("name", NAMES)
def test_goal_image_is_exact_and_success_terminates(made, tasks, name):
    """Replaying the scripted policy through the public API reaches success at the recorded
    step, and the goal image bitwise ``goal_extra_steps`` later."""
    env = made[name]
    u = env.unwrapped
    task = tasks[name][1]
    obs, _ = env.reset(options={"task": task})
    # the saved state renders exactly (objects are placed per episode: reset first)
    np.testing.assert_array_equal(u.render_sim_state(task.goal_sim_state), task.goal_image)
    np.testing.assert_array_equal(u.render_image(), obs)  # and the episode is left as it was
    for t in range(task.scripted_steps):
        obs, reward, term, trunc, info = env.step(u.scripted_action())
        assert term == (t == task.scripted_steps - 1)
        assert not trunc or t == u.max_steps - 1  # gymnasium's TimeLimit truncates at 75
    assert info["success"] and reward == 1.0
    for _ in range(u.cfg.goal_extra_steps):
        obs, *_ = u.step(u.scripted_action())
    np.testing.assert_array_equal(obs, task.goal_image)
    np.testing.assert_array_equal(u.state(), task.goal)


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_task_same_images(name):
    fields = ("start", "goal", "goal_image", "hand_init", "objects_init")
    checks.assert_reproducible(name, fields, 15, seeded_reset=False)


@pytest.mark.parametrize("name", NAMES)
def test_scripted_policy_solves_and_straight_line_fails(made, tasks, name):
    u = made[name].unwrapped
    scripted = [u.rollout(t, "scripted") for t in tasks[name]]
    straight = [u.rollout(t, "straight") for t in tasks[name]]
    assert np.mean([r.success for r in scripted]) >= 0.9
    assert max(r.steps for r in scripted if r.success) <= 75
    assert np.mean([r.success for r in straight]) <= 0.2
    # the straight line does get its hand to (or against something near) the goal's hand
    assert np.median([r.final_distance for r in straight]) < 0.06


@pytest.mark.parametrize("name", NAMES)
def test_data_policy_moves_the_objects(made, name):
    """Pure held-random actions move no object; the data policy does in many episodes.
    Rendering is stubbed out: the statistic reads only the true states."""
    u = made[name].unwrapped
    render, u.render_image = u.render_image, lambda: np.zeros((64, 64, 3), np.uint8)
    try:
        rng = np.random.default_rng(3)
        states = np.stack([u.collect_episode(rng, 50)[2] for _ in range(12)])
    finally:
        u.render_image = render
    m = ENVS[name].object_motion(states)
    assert min(m.moved.values()) >= (0.1 if name == "Hammer" else 0.25), m


def test_start_share_records_episodes_from_the_start_box(made):
    """Button's data policy records 40 % of its episodes from the start itself (no warmup);
    with a share of 1 every episode starts in the start box, and the resolved policy is in
    the env's config (so datasets record it)."""
    import dataclasses

    from envs.metaworld_tasks import DataPolicyCfg
    u = made["Button"].unwrapped
    assert u.cfg.data_policy == DataPolicyCfg(start_share=0.4)
    assert made["Drawer"].unwrapped.cfg.data_policy.start_share == 0.0
    render, cfg = u.render_image, u.cfg
    u.render_image = lambda: np.zeros((64, 64, 3), np.uint8)
    lo, hi = (np.asarray(b) for b in u.hand_box)
    try:
        u.cfg = dataclasses.replace(cfg, data_policy=DataPolicyCfg(start_share=1.0))
        rng = np.random.default_rng(5)
        firsts = np.stack([u.collect_episode(rng, 2)[2][0, :3] for _ in range(6)])
        u.cfg = dataclasses.replace(cfg, data_policy=DataPolicyCfg(start_share=0.0))
        rng = np.random.default_rng(5)
        warm = np.stack([u.collect_episode(rng, 2)[2][0, :3] for _ in range(6)])
    finally:
        u.render_image, u.cfg = render, cfg
    assert np.all((firsts >= lo - 0.01) & (firsts <= hi + 0.01)), firsts
    assert not np.all((warm >= lo - 0.01) & (warm <= hi + 0.01)), warm


def test_collect_and_load_dataset(tmp_path):
    r = envs.collect("Drawer", tmp_path / "d", episodes=2, shard_size=1, progress=False)
    assert r.n_shards == 2
    d = envs.load_dataset(tmp_path / "d", "Drawer")
    assert d.obs.shape == (2, 51, 64, 64, 3) and d.actions.shape == (2, 50, 4)
    assert d.states.shape == (2, 51, 7) and np.abs(d.actions).max() <= 1.0
    assert d.meta["policy"] == {"name": "env"} and d.meta["horizon"] == 50
    again = envs.collect("Drawer", tmp_path / "d2", episodes=2, shard_size=1, progress=False)
    assert again.n_shards == 2
    for s1, s2 in zip(d.meta["shards"], envs.load_dataset(tmp_path / "d2").meta["shards"]):
        assert s1["sha256"] == s2["sha256"]  # bitwise reproducible
    resumed = envs.collect("Drawer", tmp_path / "d", episodes=2, shard_size=1, progress=False)
    assert resumed.shards_written == 0 and resumed.shards_skipped == 2
    m = ENVS["Drawer"].object_motion(d.states)
    assert f"drawer: moved in {m.moved['drawer']:.3f} of episodes" in motion_summary(d)


def test_hammer_grasps_with_the_tracking_hand(made, tasks):
    """Hammer plays with the tracking hand like the other tasks; Metaworld's own policy,
    which closes the gripper 10 cm above the handle, then never grasps, and the scripted
    grasp of ``HammerEnv.scripted_action`` lifts the hammer and drives the nail."""
    u = made["Hammer"].unwrapped
    assert u.cfg.track_substeps == 40
    task = tasks["Hammer"][0]
    bundled = super(type(u), u).scripted_action  # Metaworld's policy, on the same hand
    u.reset(options={"task": task})
    for _ in range(75):
        u._sim_step(bundled())
    assert not u.is_success() and u.state()[6] < 0.04  # the hammer never left the table
    r = u.rollout(task, "scripted")
    assert r.success and r.states[:, 6].max() > 0.08 and r.states[-1, 11] > 0.09
