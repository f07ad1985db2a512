"""Test cases are what they claim: hard ones defeat a straight-line controller, a controller
that follows the true geodesic solves them within the step limit, easy ones are easy; and
the geodesic distances behave."""

from __future__ import annotations

import numpy as np
import pytest
from env_checks import made_fixture

import envs
from envs.controllers import rollout

pytestmark = pytest.mark.pybullet

NAMES = list(envs.ENV_IDS)


def _rate(env, tasks, controller):
    return float(np.mean([rollout(env, t, controller).success for t in tasks]))


made = made_fixture(NAMES)


@pytest.mark.parametrize("name,difficulty", [("BlockS", "hard"), ("BlockAsym", "hard"),
                                             ("BlockParam", "hard")])
def test_straight_line_fails_on_hard_cases(made, name, difficulty):
    env = made[name]
    rng = np.random.default_rng(10)
    tasks = [env.unwrapped.sample_task(rng, difficulty) for _ in range(12)]
    assert _rate(env, tasks, "straight") <= 0.2


@pytest.mark.parametrize("name", NAMES)
def test_straight_line_reaches_easy_goals(made, name):
    env = made[name]
    rng = np.random.default_rng(11)
    tasks = [env.unwrapped.sample_task(rng, "easy") for _ in range(10)]
    assert _rate(env, tasks, "straight") >= 0.9


@pytest.mark.parametrize("name", NAMES)
def test_geodesic_controller_solves_hard_cases(made, name):
    env = made[name]
    u = env.unwrapped
    rng = np.random.default_rng(12)
    tasks = [u.sample_task(rng) for _ in range(10)]
    results = [rollout(env, t, "geodesic") for t in tasks]
    assert np.mean([r.success for r in results]) >= 0.9
    assert max(r.steps for r in results if r.success) <= u.max_steps


def test_blocks_difficulties_put_walls_between_start_and_goal(made):
    u = made["BlockS"].unwrapped
    corridors = u.corridors()

    def corridor(xy):
        return next(k for k, (x0, x1, y0, y1) in enumerate(corridors) if y0 <= xy[1] <= y1)

    rng = np.random.default_rng(13)
    for difficulty, gap in (("hard", 2), ("medium", 1)):
        for _ in range(20):
            t = u.sample_task(rng, difficulty)
            assert abs(corridor(t.start) - corridor(t.goal)) == gap


def test_asym_cases_straddle_the_stream(made):
    u = made["BlockAsym"].unwrapped
    _, x1, y0, y1 = u.one_way.box
    rng = np.random.default_rng(14)
    for _ in range(20):
        t = u.sample_task(rng)
        assert t.start[0] < x1 and t.goal[0] < x1
        assert t.start[1] < y0 and t.goal[1] > y1  # downstream start, upstream goal
        # with the stream the way back is short, against it the way round is long
        assert u.geodesic_distance(t.start, t.goal) > 2.0 * u.geodesic_distance(t.goal, t.start)


def test_param_cases_are_on_opposite_sides_of_the_wall(made):
    u = made["BlockParam"].unwrapped
    rng = np.random.default_rng(15)
    for _ in range(20):
        t = u.sample_task(rng)
        wx = float(t.context[0])
        assert -1.0 <= wx <= 1.0
        assert (t.start[0] - wx) * (t.goal[0] - wx) < 0
        assert abs(t.start[1]) <= 1.2 and abs(t.goal[1]) <= 1.2


def test_param8_cases_are_far_apart_and_connected(made):
    u = made["BlockParam8"].unwrapped
    rng = np.random.default_rng(16)
    for _ in range(5):
        t = u.sample_task(rng)
        assert np.linalg.norm(t.start - t.goal) >= 3.0
        d = u.geodesic_distance(t.start, t.goal, t.context)
        assert np.isfinite(d) and d >= 3.0
        grid = u.config_grid(t.context)
        assert grid.main_fraction >= 0.9
        assert grid.main_component.ravel()[grid.cell_of(np.stack([t.start, t.goal]))].all()


def test_geodesic_distances(made):
    u = made["BlockS"].unwrapped
    a, b = np.array([-1.5, -1.4]), np.array([1.5, -1.4])  # same corridor: straight line
    assert u.geodesic_distance(a, b) == pytest.approx(3.0, rel=0.04)
    top = np.array([1.5, 1.4])  # two walls away: round both passages
    d = u.geodesic_distance(a, top)
    assert d > 2 * np.linalg.norm(a - top)
    assert u.geodesic_distance(top, a) == pytest.approx(d, rel=0.02)
    rng = np.random.default_rng(17)
    P = u.sample_free_positions(rng, 40)
    Q = u.sample_free_positions(rng, 40)
    D = u.geodesic_distances(P, Q)
    assert D.shape == (40,)
    np.testing.assert_allclose(D, [u.geodesic_distance(p, q) for p, q in zip(P, Q)])
    assert np.all(D >= np.linalg.norm(P - Q, axis=1) - 1e-6)
    mask = u.free_space_mask()
    assert mask.shape == (128, 128) and 0.5 < mask.mean() < 0.9
    coarse = u.free_space_mask(cells=16)
    assert coarse.shape == (16, 16) and coarse.mean() >= mask.mean()


def test_geodesic_per_context(made):
    u = made["BlockParam"].unwrapped
    left, right = np.array([-1.5, 0.0]), np.array([1.5, 0.0])
    near = u.geodesic_distance(left, right, np.array([0.0], np.float32))
    assert near > 3.4  # around the wall
    far_wall = np.array([-1.0], np.float32)  # the wall still between them
    assert u.geodesic_distance(left, right, far_wall) > 3.0
    assert not u.free_space_mask(np.array([0.0], np.float32))[64, 64]  # wall at x = 0
