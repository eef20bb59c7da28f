"""Shared fixtures: the shipped robots, loaded once per session."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_damping import load_robot

#: Reference initial deviation of the paper-table3 scenario (docs/reference.md): m, m, rad.
DX0_PLANAR = np.array([0.030, -0.020, 0.050])


@pytest.fixture(scope="session")
def planar():
    return load_robot("planar-3c4t")


@pytest.fixture(scope="session")
def spatial():
    return load_robot("spatial-8c8t")


def pytest_collection_modifyitems(config, items):
    """Run the tests marked ``slow`` first (a stable sort: the rest keep their order).

    With ``pytest-xdist``'s work stealing, the last tests decide when the suite ends: a long
    test started last keeps one worker busy while the other has nothing left to do. Slow
    tests first leave short ones at the end, and the workers finish together."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
