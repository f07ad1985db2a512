"""Execution feedback (elast_ompl.feedback): what a blocked step records and what it blocks."""

from __future__ import annotations

import numpy as np
import pytest

from elast_ompl.feedback import BLOCKED_LOG_DENSITY, BlockedMemory, FeedbackCfg, FeedbackModel
from elast_ompl.mpc import MPCCfg
from elast_ompl.testing import FakeLatentModel, PointMassWorld

D = 4
E0 = np.eye(D, dtype=np.float32)[0]
E1 = np.eye(D, dtype=np.float32)[1]


def memory(**kw) -> BlockedMemory:
    return BlockedMemory(FeedbackCfg(**kw), d_avg=1.0, latent_dim=D)


def test_a_step_that_falls_short_is_recorded():
    m = memory()
    z = np.zeros(D, np.float32)
    assert not m.observe(z, z + 0.4 * E0, z)  # predicted too short to carry a direction
    assert not m.observe(z, z + E0, z + 0.9 * E0)  # moved as predicted
    assert not m.observe(z, z + E0, z + 0.5 * E0 + E1)  # slower, but progressed half-way
    assert m.observe(z, z + E0, z + 0.1 * E0 + 0.5 * E1)  # slid sideways: blocked along E0
    assert len(m) == 1
    np.testing.assert_allclose(m.directions[0], E0)


def test_a_record_blocks_aligned_transitions_near_it_only():
    m = memory(radius=1.0, cos_min=0.5)
    z = np.zeros(D, np.float32)
    m.observe(z, z + 2 * E0, z)
    starts = np.stack([z, z, z, z, z + 3 * E1, z - 0.8 * E0, z, z + 0.5 * E0, z + 1.2 * E0])
    ends = starts + np.stack([E0, -E0, E1, (E0 + E1) / 2, E0, 2 * E0, 0 * E0, E0, E0])
    got = m.blocked(starts, ends)
    # same way; back; sideways; 45 degrees; far away; crossing the record from behind; no
    # move; from just beyond the record (a pressed block's latents scatter); from further
    # than the radius beyond it
    assert got.tolist() == [True, False, False, True, False, True, False, True, False]


def test_old_records_are_dropped():
    m = memory(max_records=2)
    assert FeedbackCfg().max_records == 128
    z = np.zeros(D, np.float32)
    for k in range(3):
        m.observe(z + k * E1 * 10, z + k * E1 * 10 + E0, z + k * E1 * 10)
    assert len(m) == 2 and m.starts[0, 1] == 10


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="max_progress"):
        FeedbackCfg(max_progress=1.5)
    with pytest.raises(ValueError, match="d_avg"):
        BlockedMemory(FeedbackCfg(), d_avg=0.0, latent_dim=D)


def test_the_wrapped_model_says_no_to_blocked_transitions():
    model = FakeLatentModel(n_calibration=2000, world=PointMassWorld(wall_top=-5.0))
    fb = FeedbackModel(model, FeedbackCfg(), stay_put=True)
    assert fb.latent_dim == model.latent_dim and fb.calibration is model.calibration
    z = model.embed(np.array([[0.0, 0.0]]))
    a = np.array([[1.0, 0.0]], np.float32)
    before = model.predict(z, a)
    assert not fb.observe(z[0], a[0], before.mean(0)[0])  # went where predicted
    assert fb.observe(z[0], a[0], z[0])  # did not move at all
    # the same push is now blocked: no density, and the prediction stays put
    assert fb.log_density(z, before.mean(0))[0] == BLOCKED_LOG_DENSITY
    np.testing.assert_allclose(fb.predict(z, a), np.repeat(z[None], model.n_members, 0))
    np.testing.assert_allclose(fb.rollout(z, np.repeat(a[None], 3, 1))[0], np.repeat(z, 4, 0))
    # other directions are untouched
    up = np.array([[0.0, 1.0]], np.float32)
    np.testing.assert_allclose(fb.predict(z, up), model.predict(z, up))
    z_up = model.predict(z, up).mean(0)
    assert fb.log_density(z, z_up)[0] == pytest.approx(model.log_density(z, z_up)[0])
    # a rebound model shares the episode's memory
    assert fb.bind_context(None).memory is fb.memory and fb.bind_context(None).stay_put
    # for the tree planners the push keeps its prediction and only the density says no:
    # a prediction that stays put would pass their density test as a zero-length motion
    tree = FeedbackModel(model, FeedbackCfg(), fb.memory)
    np.testing.assert_allclose(tree.predict(z, a), before)
    assert tree.log_density(z, before.mean(0))[0] == BLOCKED_LOG_DENSITY


def test_env_defaults_turn_feedback_on_for_the_varying_obstacle_tasks_only():
    assert MPCCfg.for_env("BlockParam8").feedback == FeedbackCfg()
    assert MPCCfg.for_env("BlockParam").feedback == FeedbackCfg()
    for fixed_scene in ("BlockS", "BlockAsym"):
        assert MPCCfg.for_env(fixed_scene).feedback is None
    assert MPCCfg.for_env("BlockS", feedback=FeedbackCfg(radius=2.0)).feedback.radius == 2.0
    assert MPCCfg.for_env("BlockParam8", feedback=None).feedback is None
