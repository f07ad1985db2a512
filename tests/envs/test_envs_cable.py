"""Cable and CableParam (MuJoCo cable model): gymnasium surface, physics that keeps the cable
out of the posts and attached at both ends, determinism, images that show the state, test
cases that a reference controller solves and a straight line does not, and small datasets."""

from __future__ import annotations

import json

import numpy as np
import pytest
from env_checks import (
    assert_image_spaces,
    assert_missing_module_says_install,
    assert_registered,
    assert_reproducible,
    check_env_passes,
    made_fixture,
    require,
)

require("mujoco")

import envs  # noqa: E402
from envs.cable import CableTask, homotopy_word, lay_curve  # noqa: E402
from envs.dataset import DEFAULT_COLLECT  # noqa: E402

pytestmark = pytest.mark.mujoco

NAMES = list(envs.CABLE_IDS)
STATE_DIMS = {"Cable": 40, "CableParam": 44}
CABLE_RGB = np.array([242, 153, 25])  # rgba .95 .6 .1 under a flat headlight


made = made_fixture(NAMES)


@pytest.fixture(scope="module")
def tasks(made):
    """10 test cases per env (sampling runs the reference controller on each)."""
    return {n: [made[n].unwrapped.sample_task(np.random.default_rng([30, k])) for k in range(10)]
            for n in NAMES}


def _pixel(xy: np.ndarray, half: float, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the pixels containing points (N, 2) of the table (row 0 on top)."""
    col = np.floor((xy[:, 0] + half) / (2 * half) * size).astype(int)
    row = np.floor((half - xy[:, 1]) / (2 * half) * size).astype(int)
    return row, col


# -- the gymnasium surface -------------------------------------------------------------------
def test_registered_lazily_with_appendix_sizes():
    assert_registered(envs.CABLE_IDS, envs.STEP_LIMITS, ("mujoco",))
    cable, param = DEFAULT_COLLECT["elast/Cable-v0"], DEFAULT_COLLECT["elast/CableParam-v0"]
    assert (cable.episodes, cable.per_context, cable.horizon) == (2000, None, 25)  # Table 4
    assert (param.episodes, param.per_context, param.horizon) == (450 * 40, 40, 20)  # Table 5


def test_missing_mujoco_says_what_to_install():
    assert_missing_module_says_install("mujoco", "Cable", "pip install 'mujoco")


@pytest.mark.parametrize("name", NAMES)
def test_check_env(made, name):
    check_env_passes(made[name])


@pytest.mark.parametrize("name", NAMES)
def test_spaces_state_and_images(made, tasks, name):
    env = made[name]
    u = env.unwrapped
    assert_image_spaces(env, 2, envs.STEP_LIMITS[name], STATE_DIMS[name])
    task = tasks[name][0]
    assert isinstance(task, CableTask) and task.start.shape == (STATE_DIMS[name],)
    obs, info = env.reset(options={"task": task})
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8
    np.testing.assert_array_equal(info["state"], task.start)
    np.testing.assert_allclose(info["state"][:40].reshape(20, 2), u.segment_centres(), atol=1e-6)
    assert info["success"] is False and info["distance"] > u.cfg.goal_tol
    nodes = u.nodes()
    np.testing.assert_allclose(nodes[0], u.cfg.anchor, atol=2e-3)  # anchor first
    np.testing.assert_allclose(nodes[-1], u.end_position, atol=1e-9)  # driven end last
    # the cable is drawn where it is: every segment centre's pixel is cable-coloured (or the
    # red end's, or where the cable lies over the anchor's grey socket)
    row, col = _pixel(u.segment_centres(), u.cfg.half_size, 64)
    cable_like = np.abs(obs[row, col].astype(int) - CABLE_RGB).max(axis=1) < 40
    assert cable_like.mean() >= 0.9
    # the goal image is the goal state's rendering
    np.testing.assert_array_equal(u.render_sim_state(task.goal_sim_state), task.goal_image)
    if name == "CableParam":
        np.testing.assert_array_equal(info["state"][40:], task.context)
        assert task.context.shape == (4,) and task.context_image.shape == (64, 64, 3)
        # the context image shows the posts and no cable
        ctx = task.context_image.astype(int)
        assert (np.abs(ctx - CABLE_RGB).max(axis=2) < 40).sum() == 0
        row, col = _pixel(task.context.reshape(2, 2).astype(np.float64), u.cfg.half_size, 64)
        assert (ctx[row, col].sum(axis=1) < 300).all()  # dark blue post centres
    else:
        assert task.context is None and task.context_image is None
    with pytest.raises(ValueError, match="finite"):
        u.step(np.array([np.nan, 0], np.float32))
    with pytest.raises(ValueError, match="difficulty"):
        u.sample_task(np.random.default_rng(0), "easy")


def test_free_motion_follows_the_command(made):
    """Away from the posts the end moves as commanded once it is going (the first step from
    rest lags: the force-limited end drags the cable)."""
    u = made["Cable"].unwrapped
    u.reset(options={"config": "between_up"})
    steps = []
    for _ in range(3):
        e = u.end_position
        u.step(np.array([1.0, 0.0], np.float32))
        steps.append(u.end_position - e)
    d = np.array(steps)
    assert 0.6 * u.cfg.max_step < d[0, 0] < u.cfg.max_step
    np.testing.assert_allclose(d[1:, 0], u.cfg.max_step, rtol=0.05)
    assert np.abs(d[:, 1]).max() < 0.002


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_task_same_images(name):
    assert_reproducible(name, ("start", "goal", "goal_image", "start_sim_state",
                               "goal_sim_state", "context", "context_image", "start_config",
                               "goal_config"), 12, seeded_reset=False)


# -- physics ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name,steps", [("Cable", 2000), ("CableParam", 1000)])
def test_cable_stays_out_of_posts_and_attached(name, steps):
    """Held random actions (the data policy) from the predefined configurations, measured at
    every substep: the drawn cable never reaches 2 mm into a post (it would have to reach
    27 mm to pass one), both ends stay where they belong, the cable stays in the plane and
    in the image."""
    env = envs.make(name)
    try:
        r = env.unwrapped.physics_check(steps=steps, seed=3)
    finally:
        env.close()
    assert r.penetration < 0.002 and r.end_penetration < 0.002
    assert r.attachment_error < 1e-9  # the cable hangs on the driven body's own joint
    assert r.anchor_error < 0.002
    assert r.out_of_plane < 1e-4
    assert r.outside < 0.0


# -- test cases ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_cases_are_solved_by_replaying_the_reference(made, tasks, name):
    """The retrace controller's actions, replayed through the gymnasium API, terminate with
    success at the step sample_task recorded, within Table 6's limit."""
    env = made[name]
    u = env.unwrapped
    for task in tasks[name][:4]:
        ref = u.rollout(task, "retrace")
        assert ref.success and ref.steps == task.reference_steps <= 50
        env.reset(options={"task": task})
        for t, a in enumerate(ref.actions):
            _, reward, term, trunc, info = env.step(a)
            assert term == (t == ref.steps - 1) and not trunc
        assert info["success"] and -reward <= u.cfg.goal_tol
    assert all(t.reference_steps <= 50 for t in tasks[name])


@pytest.mark.parametrize("name", NAMES)
def test_straight_line_fails_on_most_cases(made, tasks, name):
    u = made[name].unwrapped
    straight = [u.rollout(t, "straight").success for t in tasks[name]]
    assert np.mean(straight) <= 0.2


@pytest.mark.parametrize("name", NAMES)
def test_case_geometry(made, tasks, name):
    u = made[name].unwrapped
    for t in tasks[name]:
        assert t.start_config != t.goal_config
        assert u.distance(t.start, t.goal) >= u.MIN_CASE_DISTANCE
        ends = np.linalg.norm(t.start_nodes[-1] - t.goal_nodes[-1])
        if name == "CableParam":
            assert ends >= 0.075  # appendix B
            posts = t.context.reshape(2, 2).astype(np.float64)
            assert posts[0, 1] > 0 > posts[1, 1]
            assert homotopy_word(np.vstack([t.start_nodes, t.goal_nodes[-1:]]), posts) != \
                homotopy_word(t.goal_nodes, posts)
    # the batched form `elast diagnose` ranks latent distances against
    S = np.stack([t.start for t in tasks[name]])
    G = np.stack([t.goal for t in tasks[name]])
    np.testing.assert_allclose(u.state_distances(S, G),
                               [u.distance(a, b) for a, b in zip(S, G)])


def test_homotopy_word_and_lay_curve():
    posts = np.array([[0.0, 0.0]])
    above, below = np.array([[-1, 1], [1, 1]]), np.array([[-1, -1], [1, -1]])
    assert homotopy_word(above, posts) == (1,) and homotopy_word(below, posts) == ()
    loop = np.array([[-1, 1], [1, 1], [1, -1], [-1, -1], [-1, 1], [1, 1]])
    assert homotopy_word(loop, posts) == (1, 1)  # once round, then over again
    back = np.array([[-1, 1], [1, 1], [-1, 1]])
    assert homotopy_word(back, posts) == ()  # there and back cancels
    nodes = lay_curve(np.array([[0.0, 0.0], [0.1, 0.1], [0.2, 0.0]]), 0.4, 20)
    np.testing.assert_allclose(np.linalg.norm(np.diff(nodes, axis=0), axis=1), 0.02, atol=1e-9)
    np.testing.assert_array_equal(nodes[0], [0.0, 0.0])


# -- data ------------------------------------------------------------------------------------
def test_small_datasets(tmp_path):
    r = envs.collect("CableParam", tmp_path / "p", episodes=4, per_context=2, progress=False)
    assert r.n_contexts == 2
    d = envs.load_dataset(tmp_path / "p", "CableParam")
    assert d.obs.shape == (4, 21, 64, 64, 3) and d.actions.shape == (4, 20, 2)
    assert d.states.shape == (4, 21, 44) and d.context_params.shape == (2, 4)
    assert d.meta["context_dims"] == 4 and d.meta["policy"] == {"name": "env"}
    np.testing.assert_array_equal(d.states[:, :, 40:],
                                  np.repeat(d.context_params[d.context_index][:, None], 21, 1))
    assert np.abs(d.actions).max() <= 1.0
    env = envs.make("CableParam")
    try:
        u = env.unwrapped
        np.testing.assert_array_equal(d.context_images[1], u.context_image(d.context_params[1]))
    finally:
        env.close()
    moved = np.linalg.norm(d.states[:, -1, :40] - d.states[:, 0, :40], axis=-1)
    assert (moved > 0.01).all()  # the random actions move the cable
    envs.collect("Cable", tmp_path / "c", episodes=2, progress=False)
    c = envs.load_dataset(tmp_path / "c", "Cable")
    assert c.states.shape == (2, 26, 40) and c.context_params is None
    envs.collect("Cable", tmp_path / "c2", episodes=2, progress=False)
    np.testing.assert_array_equal(c.obs, envs.load_dataset(tmp_path / "c2").obs)


def test_data_lead_in_starts_episodes_between_configurations():
    """``CableDataPolicyCfg``: a lead-in starts recorded episodes on the retrace
    controller's way from the drawn configuration towards another one; without it
    (``lead_in_max`` 0) they start at a configuration and the share is not drawn (the
    random stream of the datasets from before the setting)."""
    import dataclasses

    from envs.cable import CableCfg, CableDataPolicyCfg

    def firsts(max_, share, n=4):
        cfg = dataclasses.replace(CableCfg(), data_policy=CableDataPolicyCfg(max_, share))
        env = envs.make("Cable", cfg=cfg)
        try:
            u = env.unwrapped
            rng = np.random.default_rng(5)
            eps = [u.collect_episode(rng, 2) for _ in range(n)]
            settled = []
            for name in u.configurations():
                u.predefined(name)
                settled.append(u.state())
            return eps, np.stack(settled), u
        finally:
            env.close()

    plain, settled, u = firsts(0, 1.0)
    same, _, _ = firsts(0, 0.0)
    for (o1, a1, s1), (o2, a2, s2) in zip(plain, same):  # the share is not read at 0
        np.testing.assert_array_equal(s1, s2)
        np.testing.assert_array_equal(a1, a2)
        np.testing.assert_array_equal(o1, o2)
    led, _, _ = firsts(30, 1.0)

    def off_config(eps):  # the first state's distance to the nearest configuration
        return np.array([u.state_distances(settled, s[0][None]).min() for _, _, s in eps])

    assert (off_config(plain) < 1e-6).all()
    assert (off_config(led) > 0.01).sum() >= 3  # 1 cm; a lead-in of 0 steps may be drawn
    for obs, _, states in led:
        assert obs.shape == (3, 64, 64, 3) and states.shape == (3, 40)


def test_lead_in_makes_another_dataset():
    """A dataset recorded before the lead-in existed (its env_cfg has no data_policy) is
    another dataset than one with it, and the same as one with the lead-in off; a model's
    dynamics check ignores the data policy (envs.base.settings_differ)."""
    import dataclasses

    from envs.base import settings_differ
    from envs.cable import CableCfg, CableDataPolicyCfg

    now = json.loads(json.dumps(dataclasses.asdict(CableCfg())))
    old = {k: v for k, v in now.items() if k != "data_policy"}
    assert settings_differ(old, now) == ["data_policy.lead_in_max"]
    off = json.loads(json.dumps(dataclasses.asdict(dataclasses.replace(
        CableCfg(), data_policy=CableDataPolicyCfg(lead_in_max=0)))))
    assert settings_differ(old, off) == []
    assert settings_differ(old, now, ignore=("data_policy",)) == []


def test_drawn_cable_changes_the_image_not_the_physics():
    """``draw_radius`` and ``draw_gradient`` draw the cable wider and in a colour ramp from
    the anchor to the driven end; the same actions move it exactly as before, and a record
    from before the settings existed counts as drawn the old way (thin, one colour)."""
    import dataclasses

    from envs.base import settings_differ
    from envs.cable import CableCfg

    thin = dataclasses.replace(CableCfg(), draw_radius=None, draw_gradient=False)
    wide = dataclasses.replace(CableCfg(), draw_radius=0.012, draw_gradient=True)
    out = {}
    for name, cfg in (("thin", thin), ("wide", wide)):
        env = envs.make("Cable", cfg=cfg)
        try:
            u = env.unwrapped
            env.reset(options={"config": u.configurations()[0]})
            rng = np.random.default_rng(3)
            for _ in range(5):
                obs, *_ = env.step(rng.uniform(-1, 1, 2))
            out[name] = (obs, u.state(), u)
        finally:
            env.close()
    # the drawn capsules add no mass; MuJoCo may pick another (equivalent) principal frame
    # for a segment's symmetric inertia, which moves the state by rounding only
    np.testing.assert_allclose(out["thin"][1], out["wide"][1], rtol=0, atol=1e-9)
    (thin_obs, state, u), wide_obs = out["thin"], out["wide"][0]
    cable = lambda im: (np.abs(im.astype(int) - CABLE_RGB).sum(-1) < 60) | (  # noqa: E731
        im[..., 1].astype(int) - im[..., 2] > 80)  # orange to green, not table or posts
    assert cable(wide_obs).sum() > 1.2 * cable(thin_obs).sum()
    centres = state[:40].reshape(20, 2)
    row, col = _pixel(centres, u.cfg.half_size, u.cfg.image_size)
    near_anchor, near_end = wide_obs[row[1], col[1]].astype(int), wide_obs[row[-2], col[-2]]
    assert near_anchor[0] - near_anchor[1] > 60  # orange: more red than green
    assert int(near_end[1]) - int(near_end[0]) > 60  # green
    old = {k: v for k, v in json.loads(json.dumps(dataclasses.asdict(thin))).items()
           if not k.startswith("draw_")}
    assert settings_differ(old, json.loads(json.dumps(dataclasses.asdict(thin)))) == []
    assert settings_differ(old, json.loads(json.dumps(dataclasses.asdict(wide)))) == [
        "draw_gradient", "draw_radius"]


def test_quasi_static_steps_depend_on_the_shape_and_action_alone():
    """Without ``quasi_static`` the velocities left by the last steps move the cable by
    millimetres that no frame shows; with it every step ends at rest, so the next step's
    outcome is that of the shape and the action, and a record from before the setting
    existed counts as moving freely."""
    import dataclasses

    from envs.base import settings_differ
    from envs.cable import CableCfg

    gaps = {}
    for qs in (False, True):
        env = envs.make("Cable", cfg=dataclasses.replace(CableCfg(), quasi_static=qs))
        try:
            u = env.unwrapped
            env.reset(options={"config": u.configurations()[0]})
            rng = np.random.default_rng(5)
            worst = 0.0
            for _ in range(6):
                a = rng.uniform(-1, 1, 2).astype(np.float32)
                before = (u.data.time, u.data.qpos.copy(), u.data.qvel.copy())
                as_is, zeroed = u.step_outcomes(a)
                assert u.data.time == before[0]  # the probe leaves the cable as it was
                np.testing.assert_allclose(u.data.qpos, before[1], rtol=0, atol=1e-9)
                np.testing.assert_allclose(u.data.qvel, before[2], rtol=0, atol=1e-9)
                worst = max(worst, float(np.linalg.norm(as_is - zeroed, axis=1).mean()))
                env.step(a)
            if qs:
                assert np.abs(u.data.qvel).max() == 0.0
            gaps[qs] = worst
        finally:
            env.close()
    assert gaps[False] > 1e-3  # a millimetre and more of motion the image does not show
    assert gaps[True] < 1e-9
    cfg = json.loads(json.dumps(dataclasses.asdict(CableCfg())))
    old = {k: v for k, v in cfg.items() if k != "quasi_static"}
    on = dict(cfg, quasi_static=True)
    assert settings_differ(old, dict(cfg, quasi_static=False)) == []
    assert settings_differ(old, on) == ["quasi_static"]
