"""Fixtures shared by every tier: the analytic fake model and the standard query around its
wall, and a fixed numpy seed per test."""

from __future__ import annotations

import os

# offscreen MuJoCo for every tier, whichever test imports it first (make test sets it too)
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from elast_ompl.testing import FakeLatentModel  # noqa: E402

START, GOAL = (-0.6, -0.6), (0.6, -0.6)  # on either side of the fake's wall at x = 0


@pytest.fixture(scope="session")
def fake() -> FakeLatentModel:
    return FakeLatentModel()


@pytest.fixture(scope="session")
def query(fake):
    """(z_start, z_goal) of the standard query: around the wall's top end."""
    z = fake.embed(np.array([START, GOAL]))
    return z[0], z[1]


@pytest.fixture(autouse=True)
def _seed():
    np.random.seed(0)
