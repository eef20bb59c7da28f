"""Estimator calibration: known noise recovered from synthetic data (statistical tolerances).

Two independent checks:

- the sensor noise: frames of the package's own simulator at rest, with a known
  ``pose_noise``, dropouts and outliers; the estimate is within 4 standard errors of the truth
  (the relative standard error of a standard deviation from N differences is about
  ``sqrt(3 / (4 N))``: consecutive differences share a frame);
- the process noise: frames drawn from the filter's own linear Gauss-Markov model with a known
  force density (the exact discretisation, Van Loan), then calibrated from a start a factor
  3-4 away: the likelihood's maximum lands within 35 % of the truth (the statistical spread
  of the maximum-likelihood estimate on 1500 frames is about 10 %).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cdpr_damping.calibration import (
    CalibrationError,
    FrameData,
    calibrate_estimator,
    frames_from_csv,
    innovation_loglik,
    rest_noise,
)
from cdpr_damping.cli import main
from cdpr_damping.estimation import EstimatorSettings, KalmanFilter
from cdpr_damping.linear import linearize
from cdpr_damping.linear import van_loan as _van_loan
from cdpr_damping.scenario import load_scenario
from cdpr_damping.sensing import SensorSettings

NOISE = np.array([2e-4, 1e-4, 8e-4])  # m, m, rad


def rest_scenario():
    sc = load_scenario("paper-table3")
    sensor = SensorSettings(pose_noise=NOISE.tolist(), rate=200.0, latency=0.0, dropout=0.02,
                            outlier_rate=0.01, outlier_size=0.01, seed=5)
    return sc.replace(dx0=np.zeros(3), t_end=4.0, sensor=sensor,
                      estimator=EstimatorSettings(type="kalman"))


def test_rest_noise_recovers_the_sensor_noise_of_a_simulated_rest():
    sc = rest_scenario()
    log = sc.simulate(None)  # the open loop at rest; the filter runs on the frames
    data = FrameData(log.meas_t, log.meas[:, :3], tuple(log.labels), "sim")
    std, frames, seg = rest_noise(data, (0.0, 4.0))
    assert frames > 700
    se = math.sqrt(3 / (4 * frames))
    np.testing.assert_array_less(np.abs(std / NOISE - 1), 4 * se)


def test_rest_noise_needs_enough_frames():
    t = np.arange(10) * 0.005
    data = FrameData(t, np.zeros((10, 3)), ("y", "z", "theta"), "tiny")
    with pytest.raises(CalibrationError, match="need 20"):
        rest_noise(data)


def synthetic(q_true, frames=1500, seed=3):
    """Frames of the filter's own model (no offset state), drawn with density q_true."""
    sc = load_scenario("paper-table3")
    sensor = SensorSettings(pose_noise=NOISE.tolist(), rate=200.0)
    est = EstimatorSettings(type="kalman", offset=False, process_noise=list(q_true))
    sc = sc.replace(sensor=sensor, estimator=est)
    kf = KalmanFilter(est, sensor, sc.robot, linearize(sc.robot), sc.valves.told(), sc.Ts)
    Phi, Qd = _van_loan(kf.Az, kf.GQG, 1 / 200.0)
    rng = np.random.default_rng(seed)
    Lq = np.linalg.cholesky(Qd + 1e-30 * np.eye(len(Qd)))
    z = np.zeros(kf.nz)
    ys = []
    for _ in range(frames):
        z = Phi @ z + Lq @ rng.standard_normal(kf.nz)
        ys.append(kf.H @ z + NOISE * rng.standard_normal(3) + sc.robot.x_e)
    t = np.arange(frames) / 200.0
    return sc, FrameData(t, np.array(ys), ("y", "z", "theta"), "synthetic")


@pytest.mark.slow
@pytest.mark.nokernels  # starts a worker while another compiles (conftest.py)
def test_process_noise_by_maximum_likelihood_recovers_the_truth():
    q_true = np.array([0.02, 0.03, 0.002])
    sc, data = synthetic(q_true)
    start = sc.replace(estimator=EstimatorSettings(type="kalman", offset=False,
                                                   process_noise=[0.005, 0.01, 0.0005]))
    cal = calibrate_estimator(data, start, measurement_noise=NOISE, max_evaluations=60)
    np.testing.assert_array_less(np.abs(cal.process_noise / q_true - 1), 0.35)
    assert cal.loglik > cal.loglik_start
    # the likelihood of the truth beats a density a factor 3 off on every axis
    est = start.estimator
    from dataclasses import replace

    ll_true, n = innovation_loglik(data, sc, replace(est, process_noise=q_true.tolist(),
                                                     measurement_noise=NOISE.tolist()))
    ll_off, _ = innovation_loglik(data, sc, replace(est, process_noise=(3 * q_true).tolist(),
                                                    measurement_noise=NOISE.tolist()))
    assert n > 1000 and ll_true > ll_off


def test_csv_frames_and_the_command(tmp_path, capsys):
    sc = rest_scenario()
    log = sc.simulate(None)
    path = tmp_path / "frames.csv"
    lines = ["t,y,z,theta"] + [f"{t:.6f}," + ",".join("" if not np.isfinite(v) else f"{v:.9g}"
                                                        for v in row[:3])
                               for t, row in zip(log.meas_t, log.meas, strict=True)]
    path.write_text("\n".join(lines) + "\n")
    data = frames_from_csv(path, ("y", "z", "theta"))
    assert data.pose.shape == (len(log.meas_t), 3) and not data.has_commands
    toml = tmp_path / "scen.toml"
    toml.write_text('name = "rest"\nrobot = "planar-3c4t"\ndx0 = [0.0, 0.0, 0.0]\n'
                    't_end = 4.0\nTs = 0.01\n[sensor]\npose_noise = [2e-4, 1e-4, 8e-4]\n'
                    'rate = 200.0\n[estimator]\ntype = "kalman"\n[[controllers]]\n'
                    'name = "PWM"\ntype = "two-stage"\nmodulation = "pwm"\n')
    snippet = tmp_path / "est.toml"
    argv = ["estimator-calibrate", str(path), "--scenario", str(toml), "--rest", "0", "4",
            "--evaluations", "6", "--out", str(snippet)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "[estimator]" in out and "measurement_noise" in out
    import tomllib

    est = tomllib.loads(snippet.read_text())["estimator"]
    assert est["type"] == "kalman" and len(est["process_noise"]) == 3
    np.testing.assert_allclose(est["measurement_noise"], NOISE, rtol=0.2)


@pytest.mark.slow
@pytest.mark.nokernels  # starts a worker while another compiles (conftest.py)
def test_the_cables_damping_recovered_from_a_damped_run(tmp_path, capsys):
    """A 2 s real-robot run under PWM (its frames and commands) on a robot that damps 1.5
    times as much as its model, nothing else changed: ``estimator-calibrate --damping``
    finds the factor within 5 % and gives the cables' ``f_c`` it means; the innovations'
    likelihood at the truth beats the model's damping and a factor 1.5 too much."""
    import json
    from dataclasses import replace

    from cdpr_damping import run_controller
    from cdpr_damping.calibration import damped_robot, frames_from_log
    from cdpr_damping.plant import PlantSettings

    sc = load_scenario("real-robot").replace(t_end=2.0, plant=PlantSettings(f_c=1.5))
    path = tmp_path / "run.npz"
    run_controller(sc, "PWM").save(path)
    argv = ["estimator-calibrate", str(path), "--rest", "1.5", "2", "--evaluations", "4",
            "--damping", "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["damping_scale"] == pytest.approx(1.5, rel=0.05)
    np.testing.assert_allclose(out["damping_f_c"],
                               out["damping_scale"] * np.asarray(sc.robot.f_c))
    assert not out["damping_at_bound"]
    data = frames_from_log(path)
    est = replace(sc.estimator, measurement_noise=out["measurement_noise"], gate=0.0)
    ll = {f: innovation_loglik(data, sc, est, robot=damped_robot(sc.robot, f))[0]
          for f in (1.0, 1.5, 2.25)}
    assert ll[1.5] > max(ll[1.0], ll[2.25])


def test_command_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "f.csv"
    bad.write_text("t,y\n0,1\n")
    assert main(["estimator-calibrate", str(bad), "--scenario", "paper-table3"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "missing column" in err and err.count("\n") == 1
    assert main(["estimator-calibrate", str(bad)]) == 2
    assert "--scenario" in capsys.readouterr().err
