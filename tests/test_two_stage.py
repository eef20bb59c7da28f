"""Tests of the two-stage controller: allocation (eq. 16-19), dead zone, closed loop."""

from __future__ import annotations

import tomllib
from importlib import resources

import numpy as np
import pytest

from cdpr_damping import load_robot
from cdpr_damping.controllers import two_stage
from cdpr_damping.controllers.base import Controller
from cdpr_damping.controllers.modulation import PWM
from cdpr_damping.controllers.two_stage import (
    TwoStageController,
    allocate,
    positive_null_vector,
    two_stage_pwm,
    two_stage_schmitt,
)
from cdpr_damping.kinematics import W_ax
from cdpr_damping.linear import linearize
from cdpr_damping.robotfile import robot_from_dict
from cdpr_damping.simulate import simulate

TS = 0.01
DX0 = np.array([0.03, -0.02, 0.05])


@pytest.fixture(scope="module")
def robot():
    return load_robot("planar-3c4t")


@pytest.fixture(scope="module")
def W_t(robot):
    return W_ax(robot, robot.x_e) / robot.T_max


def random_positive_null_layout(rng, n=3, n_a=4):
    """A random (n, n_a) matrix of rank n whose null space is spanned by a positive vector."""
    N = rng.uniform(0.5, 2.0, n_a)
    W0 = rng.normal(size=(n, n_a))
    return W0 - np.outer(W0 @ N, N) / (N @ N), N


def assert_parallel(a, b):
    """a = c b with c > 0."""
    c = (a @ b) / (b @ b)
    assert c > 0
    np.testing.assert_allclose(a, c * b, atol=1e-9 * np.linalg.norm(b))


# -- allocation -------------------------------------------------------------------------------
def test_planar_null_space_is_ones(W_t):
    np.testing.assert_allclose(positive_null_vector(W_t), np.ones(4), atol=1e-12)
    np.testing.assert_allclose(W_t @ np.ones(4), 0.0, atol=1e-12)


def test_reachable_wrench_is_met(robot, W_t):
    rng = np.random.default_rng(0)
    for _ in range(200):
        t_true = rng.uniform(0, 1, 4) * robot.T_max
        f = W_t @ t_true
        t, beta = allocate(W_t, f, robot.T_max)
        assert beta == 1.0
        np.testing.assert_allclose(W_t @ t, f, atol=1e-12)
        assert np.all(t >= 0) and np.all(t <= robot.T_max + 1e-12)
        assert t.min() == 0.0  # eq. 17-18: the smallest thrust is shifted to zero


def test_unreachable_wrench_is_scaled(robot, W_t):
    rng = np.random.default_rng(1)
    n_scaled = 0
    for _ in range(200):
        f = rng.normal(size=3) * np.array([5.0, 5.0, 2.0])
        t0 = np.linalg.pinv(W_t) @ f
        t, beta = allocate(W_t, f, robot.T_max)
        if np.ptp(t0) <= 2.0:  # reachable after the shift
            continue
        n_scaled += 1
        assert 0 < beta < 1
        assert t.max() == pytest.approx(2.0, abs=1e-12)
        assert t.min() == 0.0 and np.all(t >= 0)
        np.testing.assert_allclose(W_t @ t, beta * f, atol=1e-12)
        assert_parallel(W_t @ t, f)
    assert n_scaled > 100


def test_unequal_T_max_uses_min_ratio():
    rng = np.random.default_rng(2)
    T_max = np.array([1.0, 2.0, 3.0, 0.5])
    for _ in range(100):
        W, N = random_positive_null_layout(rng)
        np.testing.assert_allclose(positive_null_vector(W), N / N.max(), atol=1e-9)
        f = rng.normal(size=3) * 3
        t, beta = allocate(W, f, T_max)
        assert np.all(t >= 0) and np.all(t <= T_max + 1e-12)
        assert t.min() == 0.0
        np.testing.assert_allclose(W @ t, beta * f, atol=1e-9)
        if beta < 1:
            assert np.max(t / T_max) == pytest.approx(1.0, abs=1e-12)


def test_zero_wrench_gives_zero_thrust(robot, W_t):
    t, beta = allocate(W_t, np.zeros(3), robot.T_max)
    np.testing.assert_array_equal(t, 0.0)
    assert beta == 1.0


@pytest.fixture
def lsq_spy(monkeypatch):
    calls = []
    real = two_stage.lsq_linear

    def spy(*args, **kwargs):
        calls.append(kwargs.get("bounds"))
        return real(*args, **kwargs)

    monkeypatch.setattr(two_stage, "lsq_linear", spy)
    return calls


def test_generic_layout_uses_bounded_least_squares(lsq_spy):
    rng = np.random.default_rng(3)
    T_max = rng.uniform(1.0, 3.0, 6)
    for _ in range(50):
        W = rng.normal(size=(3, 6))  # redundancy 3
        assert positive_null_vector(W) is None
        t_true = rng.uniform(0, 1, 6) * T_max
        t, beta = allocate(W, W @ t_true, T_max)  # reachable
        assert np.all(t >= 0) and np.all(t <= T_max)
        np.testing.assert_allclose(W @ t, W @ t_true, atol=1e-5)
        assert beta == pytest.approx(1.0, abs=1e-6)
        t, beta = allocate(W, 10 * W @ T_max, T_max)  # out of reach
        assert np.all(t >= 0) and np.all(t <= T_max)
        assert 0 <= beta <= 1
    assert len(lsq_spy) == 100
    with pytest.raises(ValueError, match="null-space"):
        allocate(W, np.ones(3), T_max, method="null-space")


def test_mixed_sign_null_space_uses_least_squares(lsq_spy, W_t):
    W = W_t.copy()
    W[:, 3] *= -1  # thruster 4 reversed: null space [1, 1, 1, -1]
    assert positive_null_vector(W) is None
    t, _ = allocate(W, W @ np.array([0.5, 0.0, 1.0, 0.0]), 2.0)
    assert len(lsq_spy) == 1
    assert np.all(t >= 0) and np.all(t <= 2.0)
    np.testing.assert_allclose(W @ t, W @ np.array([0.5, 0.0, 1.0, 0.0]), atol=1e-5)


def test_forced_lsq_on_planar_robot(lsq_spy, robot, W_t):
    f = W_t @ np.array([0.3, 1.2, 0.0, 0.7])
    t, _ = allocate(W_t, f, robot.T_max, method="lsq")
    assert len(lsq_spy) == 1
    np.testing.assert_allclose(W_t @ t, f, atol=1e-5)


# -- controller -------------------------------------------------------------------------------
def test_protocol_names_and_defaults(robot):
    pwm, st = two_stage_pwm(), two_stage_schmitt()
    assert isinstance(pwm, Controller) and isinstance(st, Controller)
    assert (pwm.name, st.name) == ("PWM", "ST")
    for c in (pwm, st):
        c.reset(robot, linearize(robot), TS)
    np.testing.assert_array_equal(pwm.K_f, np.diag([1000.0, 1000.0, 1000.0]))
    np.testing.assert_array_equal(st.dead_zone, [0.05, 0.05, 0.05])
    assert (st.modulator.on, st.modulator.off) == (0.3, 0.1)


def test_velocity_feedback_and_allocation(robot, W_t):
    ctrl = TwoStageController(K_f=[2.0, 3.0, 0.5], dead_zone=0.0, modulator=PWM())
    ctrl.reset(robot, linearize(robot), TS)
    state = np.array([0.01, 0.0, 0.02, 0.1, -0.2, 0.4])
    cmd = ctrl.step(0.0, state)
    np.testing.assert_allclose(ctrl.last_f, -np.array([0.2, -0.6, 0.2]))
    np.testing.assert_allclose(W_t @ ctrl.last_t, cmd.info["beta"] * ctrl.last_f, atol=1e-12)
    np.testing.assert_array_equal(cmd.close_at, ctrl.last_t / robot.T_max * TS)
    # a full matrix gives the same as its diagonal
    ctrl_m = TwoStageController(K_f=np.diag([2.0, 3.0, 0.5]), dead_zone=0.0)
    ctrl_m.reset(robot, linearize(robot), TS)
    ctrl_m.step(0.0, state)
    np.testing.assert_array_equal(ctrl_m.last_t, ctrl.last_t)
    with pytest.raises(ValueError, match="K_f"):
        TwoStageController(K_f=np.ones((2, 3)))
    with pytest.raises(ValueError, match="3x3 matrix for this robot"):
        TwoStageController(K_f=np.eye(2)).reset(robot, linearize(robot), TS)
    with pytest.raises(ValueError, match="positive definite"):
        TwoStageController(K_f=[1000.0, -1000.0, 1000.0])  # positive feedback on z


def test_dead_zone(robot):
    ctrl = two_stage_pwm()
    ctrl.reset(robot, linearize(robot), TS)
    inside = np.array([0.02, 0.01, 0.03, 4e-5, -5e-5, -4.9e-5])  # |f| <= 0.05 everywhere
    cmd = ctrl.step(0.0, inside)
    np.testing.assert_array_equal(cmd.close_at - cmd.open_at, 0.0)
    np.testing.assert_array_equal(ctrl.last_t, 0.0)
    assert cmd.info["dead_zone"] == 1.0
    outside = inside.copy()
    outside[5] = -6e-5  # |f_theta| = 0.06 N m > 0.05
    cmd = ctrl.step(TS, outside)
    assert cmd.info["dead_zone"] == 0.0
    assert ctrl.last_t.max() > 0


def test_at_current_pose(robot):
    state = np.array([0.0, 0.0, 0.3, 0.1, 0.0, 0.0])
    fixed = TwoStageController(K_f=[1.0, 1.0, 1.0], dead_zone=0.0)
    moving = TwoStageController(K_f=[1.0, 1.0, 1.0], dead_zone=0.0, at_current_pose=True)
    for c in (fixed, moving):
        c.reset(robot, linearize(robot), TS)
        c.step(0.0, state)
    W_now = W_ax(robot, robot.x_e + state[:3]) / robot.T_max
    assert_parallel(W_now @ moving.last_t, moving.last_f)
    assert not np.allclose(moving.last_t, fixed.last_t)


def test_generic_robot_goes_through_lsq(lsq_spy):
    text = resources.files("cdpr_damping").joinpath("data/robots/planar-3c4t.toml").read_text()
    data = tomllib.loads(text)
    data["name"] = "planar-3c6t"
    data["thrusters"] += [{"position": [0.0, 0.05], "angle_deg": 0},
                          {"position": [0.0, -0.05], "angle_deg": 180}]
    robot6 = robot_from_dict(data)
    ctrl = two_stage_pwm()
    log = simulate(robot6, ctrl, DX0, t_end=0.2, Ts=TS)
    assert len(lsq_spy) > 0
    assert log.valve_states.shape[1] == 6
    assert np.all(ctrl.last_t >= 0) and np.all(ctrl.last_t <= robot6.T_max)


class Recorder:
    """Wraps a controller and keeps its commands."""

    def __init__(self, inner):
        self.inner, self.name, self.commands, self.thrusts = inner, inner.name, [], []

    def reset(self, robot, model, Ts):
        self.inner.reset(robot, model, Ts)

    def step(self, t, state):
        cmd = self.inner.step(t, state)
        self.commands.append(cmd)
        self.thrusts.append(self.inner.last_t.copy())
        return cmd


def test_pwm_open_time_in_closed_loop(robot):
    rec = Recorder(two_stage_pwm())
    n_periods = 30
    log = simulate(robot, rec, DX0, t_end=n_periods * TS, Ts=TS)
    vt, vs = log.valve_times, log.valve_states.astype(float)
    for k in range(n_periods):
        lo = np.clip(vt[:-1], k * TS, (k + 1) * TS)
        hi = np.clip(vt[1:], k * TS, (k + 1) * TS)
        open_time = (hi - lo) @ vs
        cmd = rec.commands[k]
        np.testing.assert_allclose(open_time, cmd.close_at - cmd.open_at, rtol=0, atol=1e-12)
        np.testing.assert_allclose(open_time, rec.thrusts[k] / robot.T_max * TS, atol=1e-12)
    assert any(np.any((0 < c.close_at) & (c.close_at < TS)) for c in rec.commands)


@pytest.fixture(scope="module")
def open_loop_rms(robot):
    return np.sqrt(np.mean(simulate(robot, None, DX0, t_end=3.0, Ts=TS).dx ** 2, axis=0))


@pytest.mark.parametrize("make", [two_stage_pwm, two_stage_schmitt])
def test_closed_loop_reduces_rms(robot, open_loop_rms, make):
    log = simulate(robot, make(), DX0, t_end=3.0, Ts=TS)
    rms = np.sqrt(np.mean(log.dx ** 2, axis=0))
    # total deviation (all coordinates) and both translations improve
    assert np.sqrt(np.sum(rms ** 2)) < 0.95 * np.sqrt(np.sum(open_loop_rms ** 2))
    assert np.all(rms[:2] < 0.9 * open_loop_rms[:2])
    # settled at the end: well inside the 1 mm / 5 mrad thresholds
    assert np.all(np.abs(log.dx[-500:]) < [1e-3, 1e-3, 5e-3])
