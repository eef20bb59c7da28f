"""Linear model (eq. 22-25): structure, zero-order hold, agreement with the nonlinear plant."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.signal

from cdpr_damping.linear import StateSpace, c2d, linearize, modal_analysis
from cdpr_damping.simulate import simulate

from .conftest import DX0_PLANAR


def test_state_space_structure(planar):
    lm = linearize(planar)
    n = planar.n
    np.testing.assert_array_equal(lm.A[:n, :n], 0)
    np.testing.assert_array_equal(lm.A[:n, n:], np.eye(n))
    np.testing.assert_allclose(lm.A[n:, :n], -np.linalg.solve(lm.M, lm.K_x))
    np.testing.assert_allclose(lm.B[n:], np.linalg.solve(lm.M, lm.W_ax))
    np.testing.assert_allclose(lm.M, np.diag([3.195, 3.195, 0.066]))
    # W_ax columns are T_max times unit-thrust wrenches (eq. 31)
    a = np.deg2rad([45, 135, 225, 315])
    np.testing.assert_allclose(lm.W_ax[:2], 2 * np.vstack([np.cos(a), np.sin(a)]), atol=1e-12)


def test_zoh_matches_scipy(planar):
    lm = linearize(planar, cable_damping=True)
    d = lm.c2d(0.01)
    Ad, Bd, *_ = scipy.signal.cont2discrete((lm.A, lm.B, lm.C, lm.D), 0.01, method="zoh")
    np.testing.assert_allclose(d.Ad, Ad, atol=1e-12)
    np.testing.assert_allclose(d.Bd, Bd, atol=1e-12)


def test_zoh_is_exact_for_held_input(planar):
    lm = linearize(planar, cable_damping=True)
    d = lm.c2d(0.01)
    x0 = np.r_[DX0_PLANAR, 0.1, -0.2, 0.3]
    u = np.array([1.0, 0.0, 1.0, 0.0])
    sol = scipy.integrate.solve_ivp(lambda t, x: lm.A @ x + lm.B @ u, (0, 0.01), x0,
                                    rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(d.Ad @ x0 + d.Bd @ u, sol.y[:, -1], atol=1e-10)


def test_c2d_rejects_bad_input(planar):
    lm = linearize(planar)
    with pytest.raises(ValueError, match="positive"):
        lm.c2d(0.0)
    with pytest.raises(ValueError, match="zoh"):
        c2d(lm, 0.01, method="tustin")
    with pytest.raises(ValueError, match="continuous"):
        c2d(lm.c2d(0.01), 0.01)
    with pytest.raises(ValueError, match="c2d"):
        _ = lm.Ad


def test_modal_analysis(planar):
    lm = linearize(planar)
    f, modes = modal_analysis(lm.M, lm.K_x)
    np.testing.assert_allclose(f, np.sort(np.sqrt(np.linalg.eigvals(
        np.linalg.solve(lm.M, lm.K_x)).real) / (2 * np.pi)))
    np.testing.assert_allclose(modes.T @ lm.M @ modes, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_small_motion_matches_nonlinear(name, request):
    robot = request.getfixturevalue(name)
    lm = linearize(robot, cable_damping=True)
    n = robot.n
    dx0 = 1e-4 * np.linspace(1, -1, n)  # 0.1 mm / 0.1 mrad
    log = simulate(robot, None, dx0, t_end=3.0)
    d = lm.c2d(1e-3)
    x = np.r_[dx0, np.zeros(n)]
    lin = np.empty((len(log.t), n))
    for k in range(len(log.t)):
        lin[k] = x[:n]
        x = d.A @ x
    err = np.abs(lin - log.dx).max()
    assert err < 0.01 * np.abs(dx0).max()  # second-order effects only


def test_export_to_python_control(planar):
    control = pytest.importorskip("control")
    sys = linearize(planar).to_control()
    assert isinstance(sys, control.StateSpace) and sys.nstates == 6


def test_statespace_dimensions():
    s = StateSpace(np.eye(2), np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1)))
    assert (s.nstates, s.ninputs, s.noutputs) == (2, 1, 1) and s.isctime()
