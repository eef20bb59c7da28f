"""State estimation: the Kalman filter against the DARE, exact propagation, robustness."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg

from cdpr_damping import linearize, load_scenario
from cdpr_damping.errors import SettingsError
from cdpr_damping.estimation import (
    EstimatorSettings,
    KalmanFilter,
    ModalPropagator,
)
from cdpr_damping.linear import van_loan as _van_loan
from cdpr_damping.plant import PlantSettings
from cdpr_damping.sensing import Measurement, SensorSettings
from cdpr_damping.simulate import simulate
from cdpr_damping.valves import ValveSettings

from .conftest import DX0_PLANAR

TS = 0.01


def test_modal_propagation_equals_matrix_exponentials(planar):
    lm = linearize(planar, cable_damping=True)
    prop = ModalPropagator(lm.A, lm.B)
    assert prop.modal
    rng = np.random.default_rng(0)
    z = rng.normal(size=6)
    pulses = [(0, 0.001, 0.004, 1.0), (2, 0.0, 0.007, 0.9), (3, 0.006, 0.01, 1.0)]
    got = prop.propagate(z, 0.01, pulses)
    # reference: fine-grained exact steps with piecewise-constant inputs
    ref = z.copy()
    edges = sorted({0.0, 0.01, *[p[1] for p in pulses], *[p[2] for p in pulses]})
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        u = np.zeros(4)
        for i, s, e, level in pulses:
            if s <= a and b <= e:
                u[i] = level
        aug = np.zeros((10, 10))
        aug[:6, :6], aug[:6, 6:] = lm.A, lm.B
        E = scipy.linalg.expm(aug * (b - a))
        ref = E[:6, :6] @ ref + E[:6, 6:] @ u
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-13)


def _filter(planar, sensor, **kw):
    settings = EstimatorSettings(type="kalman", **kw)
    return KalmanFilter(settings, sensor, planar, linearize(planar), ValveSettings(), TS)


@pytest.mark.slow
@pytest.mark.nokernels  # starts a worker while another compiles (conftest.py)
def test_steady_state_covariance_matches_the_dare(planar):
    """Monte Carlo on the filter's own linear model with its noises: the sample covariance
    of the posterior error matches (I - K H) P of the DARE, component by component."""
    sensor = SensorSettings(pose_noise=[2e-4, 2e-4, 1e-3], rate=100.0)
    kf = _filter(planar, sensor, process_noise=0.05, offset_noise=2e-4)
    Phi, Qd = _van_loan(kf.Az, kf.GQG, kf.period)
    P_post = (np.eye(kf.nz) - kf.K_steady @ kf.H) @ kf.P_steady
    rng = np.random.default_rng(1)
    Lq = np.linalg.cholesky(Qd + 1e-30 * np.eye(kf.nz))
    Lr = np.linalg.cholesky(kf.R)
    z = np.linalg.cholesky(P_post) @ rng.standard_normal(kf.nz)
    kf.reset()
    kf._started = True  # start from zero, as the truth's distribution says
    kf.z[:] = 0.0
    errors, nis = [], []
    steps = 30000
    for k in range(steps):
        z = Phi @ z + Lq @ rng.standard_normal(kf.nz)
        y = kf.H @ z + Lr @ rng.standard_normal(kf.H.shape[0])
        prior = kf._predict((k + 1) * kf.period)
        nu = y - kf.H @ prior
        nis.append(nu @ np.linalg.solve(kf.S_steady, nu))
        kf.estimate(0.0, (k + 1) * kf.period, None,
                    [Measurement((k + 1) * kf.period, y + planar.x_e)])
        errors.append(z - kf.z)
    E = np.array(errors[1000:])
    emp = np.cov(E.T)
    # the error of the pose and rates is autocorrelated over a few samples: 10 % on a
    # variance over 29 000 samples is several standard deviations (a filter with twice the
    # gain fails it); the offset is a slow random walk (few independent samples): 30 %
    np.testing.assert_allclose(np.diag(emp)[:6], np.diag(P_post)[:6], rtol=0.10)
    np.testing.assert_allclose(np.diag(emp)[6:], np.diag(P_post)[6:], rtol=0.30)
    m = kf.H.shape[0]
    assert np.mean(nis[1000:]) == pytest.approx(m, rel=0.03)  # innovations: chi-square(m)
    assert kf.rejected <= 0.001 * steps  # a 5-sigma gate rejects almost nothing


def test_nan_frames_never_reach_a_controller(planar):
    seen = []

    class Spy:
        name = "spy"

        def reset(self, robot, model, Ts):
            self.n_a, self.Ts = robot.n_a, Ts

        def step(self, t, state):
            seen.append(np.all(np.isfinite(state)))
            return type(self)._zero(self)

        def _zero(self):
            from cdpr_damping.controllers.base import ValveCommand

            return ValveCommand.from_states(np.zeros(self.n_a), self.Ts)

    sensor = SensorSettings(pose_noise=1e-4, rate=200.0, dropout=0.3, seed=2)
    log = simulate(planar, Spy(), DX0_PLANAR, t_end=2.0, sensor=sensor,
                   estimator=EstimatorSettings(type="kalman"))
    assert all(seen) and len(seen) == 200
    lost = np.isnan(log.meas[:, 0]).sum()
    assert lost > 80 and log.estimator.rejected >= lost  # about 30 % of 400 frames


def test_outliers_are_rejected_and_do_not_spoil_the_estimate(planar):
    base = dict(pose_noise=[1e-4, 1e-4, 5e-4], rate=200.0, seed=3)
    est = EstimatorSettings(type="kalman", process_noise=0.02)
    clean = simulate(planar, None, DX0_PLANAR, t_end=3.0, sensor=SensorSettings(**base),
                     estimator=est)
    dirty = simulate(planar, None, DX0_PLANAR, t_end=3.0, estimator=est,
                     sensor=SensorSettings(**base, outlier_rate=0.05, outlier_size=0.02))
    assert dirty.estimator.rejected >= 20  # ~30 outliers of 600 frames, most caught

    def err(log):
        idx = np.round(log.est_t / 1e-3).astype(int)
        return np.abs(log.est[:, :3] - log.dx[idx])[50:].max(axis=0)

    assert np.all(err(dirty) < 3 * err(clean) + 2e-4)


def test_prediction_over_the_latency(planar):
    """With 10 ms of latency the prediction to the sample time beats the stale estimate."""
    sensor = SensorSettings(pose_noise=5e-5, rate=200.0, latency=0.01, seed=4)
    errs = {}
    for predict in (True, False):
        log = simulate(planar, None, DX0_PLANAR, t_end=3.0, sensor=sensor,
                       estimator=EstimatorSettings(type="kalman", predict=predict))
        idx = np.round(log.est_t / 1e-3).astype(int)
        errs[predict] = np.sqrt(np.mean((log.est[50:, :3] - log.dx[idx][50:]) ** 2))
    assert errs[True] < 0.5 * errs[False]


def test_offset_of_the_real_rest_pose_is_estimated(planar):
    plant = PlantSettings(mass=1.05, k_s=0.95, anchor_error=0.002, seed=5)
    log = simulate(planar, None, DX0_PLANAR, t_end=10.0, plant=plant,
                   sensor=SensorSettings(pose_noise=1e-4, rate=200.0, seed=6),
                   estimator=EstimatorSettings(type="kalman"))
    true_offset = log.x_e - planar.x_e
    assert np.abs(true_offset).max() > 3e-3  # the plant rests mm away from the model
    np.testing.assert_allclose(log.est_offset[-1], true_offset, atol=3e-4)


def test_time_varying_gain_converges_to_the_steady_one(planar):
    sensor = SensorSettings(pose_noise=[2e-4, 2e-4, 1e-3], rate=100.0)
    kf = _filter(planar, sensor, gain="time-varying")
    kf._started = True
    for k in range(3000):
        kf.estimate(0.0, 0.0, None, [Measurement((k + 1) * 0.01, planar.x_e.copy())])
    P_post = (np.eye(kf.nz) - kf.K_steady @ kf.H) @ kf.P_steady
    np.testing.assert_allclose(kf.P, P_post, rtol=1e-5, atol=1e-14)


@pytest.mark.slow
def test_real_robot_scenario_kalman_runs_on_every_controller():
    sc = load_scenario("paper-table3").replace(
        t_end=1.0, sensor=SensorSettings(pose_noise=1e-4, rate=200.0, latency=0.004, seed=1),
        estimator=EstimatorSettings(type="kalman"))
    for spec in sc.controllers:
        log = sc.simulate(spec.build())
        assert log.est.shape == (100, 6) and np.all(np.isfinite(log.est))


@pytest.mark.parametrize("imu", [False, True])
def test_learning_time_of_a_force_step(planar, imu):
    """Second method: the filter itself (its update code) on noise-free frames of its own
    linear model after a force step it does not know: 95 % of the step is learnt after
    learning_time, not one period before."""
    sensor = SensorSettings(pose_noise=[1e-4, 1e-4, 5e-4], rate=200.0, imu=imu)
    kf = _filter(planar, sensor, process_noise=0.005, offset_noise=3e-4, gate=0.0)
    t_learn = kf.learning_time()
    assert 0.05 < t_learn < 5.0
    Phi, _ = _van_loan(kf.Az, kf.GQG, kf.period)
    o = kf.slices["offset"]
    worst = np.zeros(int(round(t_learn / kf.period)) + 5)
    for axis in range(o.stop - o.start):
        kf.reset()
        kf._started, kf._tv = True, False  # steady gain from the start
        z = np.zeros(kf.nz)
        z[o.start + axis] = 1.0  # the truth has a force step (1 N or 1 N m) on one axis
        for k in range(len(worst)):
            z = Phi @ z
            t = (k + 1) * kf.period
            y = kf.H @ z + kf.const
            kf.estimate(0.0, t, None, [Measurement(t, y[:3] + planar.x_e, *_imu(y, imu))])
            worst[k] = max(worst[k], np.max(np.abs((z - kf.z)[o])))
        assert kf.rejected == 0
    k = int(round(t_learn / kf.period)) - 1  # index of the frame at t_learn
    assert worst[k] < 0.05 <= worst[k - 1]


def _imu(y, imu):
    return (y[3:4], y[4:6]) if imu else ()


def test_noises_without_a_steady_gain_are_refused_naming_the_estimator():
    """A measurement noise far above a zero process noise leaves the Riccati equation of the
    steady gain without a finite solution: refused when the scenario is built (before any
    run), naming [estimator], not scipy's LinAlgError mid-run."""
    sc = load_scenario("real-robot")
    with pytest.raises(SettingsError, match="field 'estimator': no steady-state Kalman gain"):
        sc.replace(sensor=SensorSettings(pose_noise=1e6, rate=sc.sensor.rate),
                   estimator=dataclasses.replace(sc.estimator, process_noise=0.0))
    # the same noises with a process noise are fine
    sc.replace(sensor=SensorSettings(pose_noise=1e-3, rate=sc.sensor.rate),
               estimator=dataclasses.replace(sc.estimator, process_noise=0.01))


def _riccati_by_iteration(Phi, H, Q, R, steps=200000):
    """The filter's covariance recursion run until it stops moving (a second method)."""
    P = Q.copy()
    for _ in range(steps):
        PH = P @ H.T
        nxt = Phi @ (P - PH @ np.linalg.solve(H @ PH + R, PH.T)) @ Phi.T + Q
        nxt = 0.5 * (nxt + nxt.T)
        if np.abs(nxt - P).max() <= 1e-13 * np.abs(P).max():
            return nxt
        P = nxt
    raise AssertionError("the recursion did not converge")


@pytest.mark.parametrize("balancing_fails", [False, True])
def test_the_steady_covariance_of_a_near_perfect_sensor(planar, monkeypatch, balancing_fails):
    """A noise-free 120 Hz sensor (the noise floor) against the offset's slow random walk: an
    ill-conditioned DARE whose balanced solve fails with single-threaded OpenBLAS and not
    with two threads. Whichever solve is used (the balanced one made to fail here), the
    steady covariance is the limit of the covariance recursion."""
    from cdpr_damping import linear

    kf = _filter(planar, SensorSettings(rate=120.0))
    Phi, Qd = _van_loan(kf.Az, kf.GQG, kf.period)
    if balancing_fails:
        real = scipy.linalg.solve_discrete_are

        def unbalanceable(*args, balanced=True):
            if balanced:
                raise ValueError("Reordering of (A, B) failed")
            return real(*args, balanced=False)

        monkeypatch.setattr(scipy.linalg, "solve_discrete_are", unbalanceable)
    P = linear.filter_riccati(Phi, kf.H, Qd, kf.R)
    ref = _riccati_by_iteration(Phi, kf.H, Qd, kf.R)
    np.testing.assert_allclose(P, ref, rtol=1e-5, atol=1e-6 * np.abs(ref).max())


def test_a_riccati_solution_that_leaves_the_error_undamped_is_refused(monkeypatch):
    """No process noise on the modes against a huge measurement noise (the scenario of the
    test above): scipy's unbalanced solve returns a solution with a residual near rounding,
    a covariance of 4e6 and error dynamics that do not decay (|eig| = 1 - 1e-11); it is
    refused, naming why."""
    from cdpr_damping import estimation, linear

    calls = []
    real = linear.filter_riccati

    def spy(*args):
        calls.append(args)
        return real(*args)

    monkeypatch.setattr(estimation, "filter_riccati", spy)
    sc = load_scenario("real-robot")
    with pytest.raises(SettingsError):
        sc.replace(sensor=SensorSettings(pose_noise=1e6, rate=sc.sensor.rate),
                   estimator=dataclasses.replace(sc.estimator, process_noise=0.0))
    Phi, H, Q, R = calls[-1]
    with pytest.raises(np.linalg.LinAlgError, match="leaves the error undamped"):
        real(Phi, H, Q, R)
    monkeypatch.setattr(linear, "RICCATI_RHO_MAX", 1.0)  # the check at the unit circle
    assert np.abs(real(Phi, H, Q, R)).max() > 1e5
