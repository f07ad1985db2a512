"""The simulation keeps the block where it can physically be, and the numpy raster shows what
PyBullet's own camera shows."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

import envs
from envs.geometry import bounds_violation, penetration

pytestmark = pytest.mark.pybullet

NAMES = list(envs.ENV_IDS)
# contacts are detected once shapes overlap: the block may sink about one substep's motion
# (max_speed * dt / substeps = 0.0104, 0.016 in the stream) before it is pushed back
PENETRATION_TOL = 0.02


@pytest.mark.parametrize("name", NAMES)
def test_block_never_enters_walls_or_leaves_workspace(name):
    env = envs.make(name)
    u = env.unwrapped
    rng = np.random.default_rng(7)
    worst_pen, worst_out, n = -np.inf, -np.inf, 0
    try:
        for episode in range(12):
            _, info = env.reset(seed=episode)
            states = [info["state"][:2]]
            a = np.zeros(2, np.float32)
            for t in range(250):  # held full-speed actions: long pushes into walls and corners
                if t % 8 == 0:
                    a = np.sign(rng.uniform(-1, 1, 2)).astype(np.float32) * rng.uniform(0.5, 1)
                _, _, _, _, info = u.step(a)
                states.append(info["state"][:2])
            pts = np.stack(states).astype(np.float64)
            n += len(pts)
            worst_pen = max(worst_pen, penetration(pts, u._scene.obstacles, u.cfg.block_half).max())
            worst_out = max(worst_out, bounds_violation(pts, u.cfg.half_size,
                                                        u.cfg.block_half).max())
        link = p.getLinkState(u._body_id, 1, physicsClientId=u._client)
    finally:
        env.close()
    assert n >= 3000
    assert worst_pen < PENETRATION_TOL, f"block sank {worst_pen:.4f} into an obstacle"
    assert worst_out < PENETRATION_TOL, f"block left the workspace by {worst_out:.4f}"
    assert worst_pen > -0.05  # it did touch the walls, so the check meant something
    assert link[0][2] == pytest.approx(0.0, abs=1e-9)  # height fixed
    np.testing.assert_allclose(link[1], [0, 0, 0, 1], atol=1e-9)  # orientation fixed


def test_free_motion_is_the_commanded_velocity():
    env = envs.make("BlockS")
    u = env.unwrapped
    try:
        env.reset(options={"start": np.array([0.0, 0.0]), "goal": np.array([1.9, 1.9])})
        for a in ([1, 0], [0, -1], [0.5, 0.5], [-1, 1]):
            before = u.block_position
            u.step(np.array(a, np.float32))
            np.testing.assert_allclose(u.block_position - before,
                                       np.array(a) * u.cfg.max_step, atol=2e-3)
    finally:
        env.close()


def test_stream_blocks_upward_motion_and_drifts_down():
    env = envs.make("BlockAsym")
    u = env.unwrapped
    try:
        env.reset(options={"start": np.array([-1.45, 0.3]), "goal": np.array([-1.45, 1.5])})
        y0 = u.block_position[1]
        u.step(np.array([0.0, 1.0], np.float32))  # full speed against the stream
        assert u.block_position[1] < y0 - 0.05  # still carried down by the drift
        y1, x1 = u.block_position[1], u.block_position[0]
        u.step(np.array([1.0, 0.0], np.float32))  # across the stream is allowed
        assert u.block_position[0] > x1 + 0.1 and u.block_position[1] < y1
        env.reset(options={"start": np.array([-1.45, 1.2]), "goal": np.array([-1.45, 1.9])})
        y0 = u.block_position[1]
        u.step(np.array([0.0, 1.0], np.float32))  # above the stream: normal motion
        assert u.block_position[1] == pytest.approx(y0 + u.cfg.max_step, abs=2e-3)
    finally:
        env.close()


@pytest.mark.parametrize("name", NAMES)
def test_raster_matches_pybullet_camera(name):
    env = envs.make(name)
    u = env.unwrapped
    rng = np.random.default_rng(3)
    try:
        env.reset(seed=2)
        for _ in range(6):
            for _ in range(5):
                u.step(rng.uniform(-1, 1, 2).astype(np.float32))
            _, labels = u.pybullet_image()
            raster = u.render_labels(u.block_position)
            assert (labels != raster).mean() < 0.005  # edge ties at most
            cb = np.argwhere(labels == 2).mean(axis=0)
            cr = np.argwhere(raster == 2).mean(axis=0)
            assert np.abs(cb - cr).max() < 1.0, (cb, cr)
            obs = u.render_state(u.block_position).astype(float)
            bg = u.context_image().astype(float)
            # anti-aliased observation: coverage weights recover the centroid sub-pixel
            w = np.abs(obs - bg).sum(-1) / np.abs(np.array([220, 40, 40]) - bg).sum(-1)
            assert np.all(w[raster == 2] > 0.2)  # every pixel centre inside is drawn
            rr, cc = np.mgrid[0:64, 0:64]
            co = np.array([(w * rr).sum(), (w * cc).sum()]) / w.sum()
            assert np.abs(co - cb).max() < 0.75, (co, cb)
    finally:
        env.close()
