"""The OMPL tier: every test here is marked ``ompl`` and runs with OMPL's log at "warn".
The ``fake`` and ``query`` fixtures come from tests/conftest.py."""

from __future__ import annotations

import pytest

from elast_ompl.problem import quiet_ompl


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "tests/ompl" in str(item.fspath).replace("\\", "/"):
            item.add_marker(pytest.mark.ompl)


@pytest.fixture(scope="session", autouse=True)
def _quiet():
    quiet_ompl("warn")
