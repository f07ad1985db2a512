"""Fixtures of the OMPL tier (every test here is marked ``ompl``)."""

from __future__ import annotations

import numpy as np
import pytest

from elast_ompl.problem import quiet_ompl
from elast_ompl.testing import FakeLatentModel

START, GOAL = (-0.6, -0.6), (0.6, -0.6)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "tests/ompl" in str(item.fspath).replace("\\", "/"):
            item.add_marker(pytest.mark.ompl)


@pytest.fixture(scope="session", autouse=True)
def _quiet():
    quiet_ompl("warn")


@pytest.fixture(scope="session")
def fake() -> FakeLatentModel:
    return FakeLatentModel()


@pytest.fixture(scope="session")
def query(fake):
    z = fake.embed(np.array([START, GOAL]))
    return z[0], z[1]
