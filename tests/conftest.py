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
