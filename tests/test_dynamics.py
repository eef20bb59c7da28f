"""Dynamics: compiled kernels against the paper's M, C, G form; energy conservation."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_damping import _kernels
from cdpr_damping.dynamics import cable_tensions, energy, state_derivative
from cdpr_damping.robotfile import robot_from_dict
from cdpr_damping.simulate import Simulator, simulate


@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_kernel_matches_reference(name, request):
    robot = request.getfixturevalue(name)
    sim = Simulator(robot)
    rng = np.random.default_rng(3)
    n = robot.n
    for _ in range(20):
        s = np.concatenate([robot.x_e + rng.normal(0, 0.05, n), rng.normal(0, 0.5, n)])
        thrust = rng.uniform(0, 2, robot.n_a)
        wrench = rng.normal(0, 3, n)  # a kick: world force and moment about G
        out, tau = np.empty(2 * n), np.empty(robot.n_c)
        _kernels.rhs(sim.P, s, thrust, np.zeros(n), out, tau)
        np.testing.assert_allclose(out, state_derivative(robot, s, thrust), atol=1e-9)
        _kernels.rhs(sim.P, s, thrust, wrench, out, tau)
        np.testing.assert_allclose(out, state_derivative(robot, s, thrust, wrench=wrench),
                                   atol=1e-9)
        np.testing.assert_allclose(tau, cable_tensions(robot, s[:n], s[n:]), atol=1e-9)


def test_static_at_equilibrium(planar, spatial):
    for robot in (planar, spatial):
        s = np.concatenate([robot.x_e, np.zeros(robot.n)])
        assert np.abs(state_derivative(robot, s)).max() < 1e-9


def test_cables_never_push(planar):
    # compress the cables: move the platform up towards the anchors
    x = planar.x_e + np.array([0.0, 0.5, 0.0])
    assert np.all(cable_tensions(planar, x, np.array([0.0, 1.0, 0.0])) == 0.0)


def _undamped(robot):
    import tomllib
    from pathlib import Path

    name = "planar-3c4t" if robot.kind == "planar" else "spatial-8c8t"
    path = Path(__file__).parents[1] / "src/cdpr_damping/data/robots" / f"{name}.toml"
    data = tomllib.loads(path.read_text())
    data["cable_defaults"]["f_c"] = 0.0
    return robot_from_dict(data)


@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_energy_conserved_without_damping(name, request):
    robot = _undamped(request.getfixturevalue(name))
    # half the reference disturbance: without damping it never decays, and every cable
    # must stay taut for the whole run
    dx0 = (np.array([0.015, -0.01, 0.025]) if robot.kind == "planar"
           else np.array([0.01, -0.01, 0.01, 0.015, -0.015, 0.025]))
    log = simulate(robot, None, dx0, t_end=10.0)
    assert log.tension.min() > 0  # taut throughout: the energy has no kink
    E = np.array([energy(robot, np.concatenate([x, v])) for x, v in
                  zip(log.x[::50], log.xdot[::50], strict=True)])
    E0 = E[0] - energy(robot, np.concatenate([robot.x_e, np.zeros(robot.n)]))
    assert np.abs(E - E[0]).max() <= 1e-6 * abs(E0)
