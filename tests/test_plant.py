"""The plant as built: changes visible where physics says, runs from the plant's rest pose."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_damping import robot_from_dict, simulate
from cdpr_damping.errors import ModelError
from cdpr_damping.plant import PlantSettings, build_plant
from cdpr_damping.statics import stiffness_matrix

from .conftest import DX0_PLANAR


@pytest.fixture(scope="module")
def vertical():
    """Four nearly vertical cables, symmetric about z: the vertical mode is decoupled and its
    stiffness is almost only the elastic one, sum k_s / l2 (a tiny geometric term)."""
    cables = [{"anchor": [a, 2.0], "attachment": [y, 0.0]}
              for a, y in ((-0.4, -0.3), (-0.1, -0.1), (0.1, 0.1), (0.4, 0.3))]
    return robot_from_dict({
        "name": "vertical", "kind": "planar", "platform": {"mass": 3.0, "inertia": 0.06},
        "cable_defaults": {"k_s": 500.0, "f_c": 0.0}, "cables": cables,
        "thrusters": [{"position": [0.2, 0.0], "angle_deg": 90, "T_max": 2.0}],
        "equilibrium": {"pose": [0.0, 0.0, 0.0], "tension_min": 1.0}})


def _frequency(log, axis):
    """Mean frequency of an oscillation from its upward zero crossings, Hz."""
    x = log.dx[:, axis]
    up = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    t = log.t[up] - x[up] / (x[up + 1] - x[up]) * (log.t[1] - log.t[0])
    return (len(t) - 1) / (t[-1] - t[0])


def test_heavier_platform_lowers_the_decoupled_mode_by_the_square_root(vertical):
    dz = np.array([0.0, 0.002, 0.0])
    f0 = _frequency(simulate(vertical, None, dz, t_end=10.0), 1)
    plant = PlantSettings(mass=1.21)
    f1 = _frequency(simulate(vertical, None, dz, t_end=10.0, plant=plant), 1)
    built = build_plant(vertical, plant)
    K0, K1 = stiffness_matrix(vertical)[1, 1], stiffness_matrix(built)[1, 1]
    assert abs(K0 * 1.21 - K0) > 0 and K1 / K0 == pytest.approx(1.0, rel=2e-3)
    assert f1 / f0 == pytest.approx(np.sqrt(K1 / (1.21 * K0)), rel=2e-3)
    assert f1 / f0 == pytest.approx(1 / 1.1, rel=3e-3)
    # the heavier platform rests lower by about the extra weight over the vertical stiffness
    assert built.x_e[1] - vertical.x_e[1] == pytest.approx(-0.21 * 3.0 * 9.81 / K0, rel=5e-3)
    np.testing.assert_array_equal(built.l2, vertical.l2)  # the same cables as built


def test_stiffer_cables_raise_it_by_the_square_root(vertical):
    dz = np.array([0.0, 0.002, 0.0])
    f0 = _frequency(simulate(vertical, None, dz, t_end=10.0), 1)
    f1 = _frequency(simulate(vertical, None, dz, t_end=10.0, plant=PlantSettings(k_s=1.44)),
                    1)
    assert f1 / f0 == pytest.approx(1.2, rel=3e-3)


def test_run_starts_from_the_plants_rest_pose(planar):
    plant = PlantSettings(mass=1.04, anchor_error=0.003, attachment_error=0.001, seed=7)
    log = simulate(planar, None, DX0_PLANAR, t_end=0.1, plant=plant)
    built = build_plant(planar, plant)
    np.testing.assert_allclose(log.x_e, built.x_e)
    np.testing.assert_allclose(log.dx[0], DX0_PLANAR)
    assert np.abs(built.x_e - planar.x_e).max() > 1e-3
    # reproducible from the seed, different with another seed
    again = build_plant(planar, plant)
    np.testing.assert_array_equal(again.anchors, built.anchors)
    other = build_plant(planar, plant.replace(seed=8))
    assert not np.allclose(other.anchors, built.anchors)


def test_thrust_factor_and_nominal_plant(planar):
    assert build_plant(planar, PlantSettings()) is planar
    built = build_plant(planar, PlantSettings(T_max=[1.0, 0.9, 1.0, 1.1]))
    np.testing.assert_allclose(built.T_max, [2.0, 1.8, 2.0, 2.2])
    np.testing.assert_allclose(built.x_e, planar.x_e, atol=1e-12)  # thrust: no static change


def test_impossible_plant_is_refused(planar):
    # anchors moved so far that a cable would have to push: no taut rest pose
    with pytest.raises(ModelError, match="rest pose"):
        build_plant(planar, PlantSettings(anchor_error=0.8, seed=0))
