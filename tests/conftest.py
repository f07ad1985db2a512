"""Fixtures shared by every tier: the analytic fake model and the standard query around its
wall, and a fixed numpy seed per test."""

from __future__ import annotations

import numpy as np
import pytest

from elast_ompl.testing import FakeLatentModel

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
