"""Fault detection, isolation and reconfiguration of the valves."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_damping import linearize, load_scenario, run_controller
from cdpr_damping.controllability import wrench_cone
from cdpr_damping.fdi import FaultDetectionSettings
from cdpr_damping.kinematics import W_ax
from cdpr_damping.valves import FaultSettings

T_FAULT = 1.0
LOSS = {"stuck_closed", "degraded"}


@pytest.fixture(scope="module")
def ideal():
    return load_scenario("paper-table3").replace(t_end=2.0)


@pytest.fixture(scope="module")
def real():
    return load_scenario("real-robot").replace(t_end=2.0)


def _first(log):
    d = log.fdi.detections
    return d[0].to_dict() if d else None


@pytest.mark.parametrize(("kind", "within"), [("stuck_closed", 0.1), ("stuck_open", 0.1),
                                              ("degraded", 0.15), ("intermittent", 0.3)])
def test_detection_with_the_exact_state(ideal, kind, within):
    fault = FaultSettings(valve=1, kind=kind, t=T_FAULT, factor=0.4, seed=1)
    log = run_controller(ideal.replace(faults=(fault,)), "PWM")
    d = _first(log)
    assert d is not None and d["valve"] == 1
    assert 0 < d["t"] - T_FAULT <= within
    assert (d["kind"] == "stuck_open") == (kind == "stuck_open")


@pytest.mark.parametrize("kind", ["stuck_closed", "stuck_open"])
def test_detection_with_real_sensing(real, kind):
    fault = FaultSettings(valve=2, kind=kind, t=T_FAULT)
    log = run_controller(real.replace(faults=(fault,)), "PWM")
    d = _first(log)
    assert d is not None and d["valve"] == 2
    assert 0 < d["t"] - T_FAULT <= 0.3
    assert (d["kind"] == "stuck_open") == (kind == "stuck_open")


def test_detection_of_a_degraded_valve_with_real_sensing(real):
    # 40 % of the thrust left is a weaker signature: found within 0.3 s on 3 of the 4 valves
    # (README: with PWM, T2 is not found; a resync of the filter at the fault restarts the
    # test windows)
    found = 0
    for valve in range(1, 5):
        fault = FaultSettings(valve=valve, kind="degraded", t=T_FAULT, factor=0.4)
        d = _first(run_controller(real.replace(faults=(fault,)), "PWM"))
        if d is not None:
            assert d["valve"] == valve and d["kind"] in ("degraded", "stuck_closed")
            found += 0 < d["t"] - T_FAULT <= 0.3
    assert found >= 3


@pytest.mark.parametrize(("kind", "t"), [("stuck_closed", 0.1), ("stuck_open", 0.05)])
def test_a_fault_before_the_filter_has_learnt_the_offset_is_failed_kind_unknown(real, kind, t):
    # the filter is tested from about 0.3 s on: a fault at 0.1 s has had its mean learnt as
    # part of the rest-pose offset, and its kind cannot be told (module docstring). A valve
    # stuck open that early reads like a kick when the commands change (an impulse of an
    # onset shortly before the residual spike explains it better than any valve): found
    # 0.74 s from 0.05 s, not within 3 s from 0.15 s (docs/fault-detector.md)
    fault = FaultSettings(valve=2, kind=kind, t=t)
    log = run_controller(real.replace(faults=(fault,)), "PWM")
    d = _first(log)
    assert d is not None and d["valve"] == 2 and d["kind"] == "failed"
    assert [x.valve for x in log.fdi.detections].count(2) == 1
    k = int(np.searchsorted(log.t, d["t"]))
    assert np.all(log.health[k + 1:, 1] == 0.0)
    assert np.all(log.cmd_close[k + 1:, 1] - log.cmd_open[k + 1:, 1] <= 0.0)  # not used again
    # the same fault once the offset is learnt keeps its kind (test above); learn_time = 0
    # trusts the kind from the first test on
    log = run_controller(real.replace(faults=(fault,), fdi=FaultDetectionSettings(
        learn_time=0.0)), "PWM")
    assert _first(log)["kind"] != "failed"


def test_detection_with_the_time_varying_filter(real):
    # the time-varying filter never switches to the steady gain: the tests start once its
    # covariance has converged all the same
    fault = FaultSettings(valve=2, kind="stuck_open", t=T_FAULT)
    sc = real.replace(faults=(fault,), estimator=real.estimator.replace(gain="time-varying"),
                      dx0=0.2 * np.asarray(real.dx0))  # small: the filter never resyncs
    log = run_controller(sc, "PWM")
    d = _first(log)
    assert d is not None and d["valve"] == 2 and d["kind"] == "stuck_open"
    assert log.estimator.resyncs <= 1  # the fault's own, if any
    assert 0 < d["t"] - T_FAULT <= 0.3


@pytest.mark.slow
def test_no_false_alarm_in_fault_free_runs(ideal, real):
    rng = np.random.default_rng(0)  # (the campaigns measure the rate; here a few runs)
    for k in range(4):
        dx0 = rng.uniform(-1, 1, 3) * [0.03, 0.03, 0.05]
        for sc, ctrl in ((ideal, "PWM"), (ideal, "ST"), (real, "PWM")):
            case = sc.replace(dx0=dx0)
            if sc is real:
                case = case.replace(sensor=sc.sensor.replace(seed=50 + k),
                                    plant=sc.plant.replace(seed=60 + k))
            log = run_controller(case, ctrl)
            assert log.fdi.detections == (), (k, ctrl)
            assert np.all(log.health == 1.0)


def test_reconfiguration_never_commands_a_failed_valve(ideal):
    fault = FaultSettings(valve=3, kind="stuck_closed", t=0.5)
    marked = 0
    for ctrl in ("PWM", "ST", "MPC"):
        log = run_controller(ideal.replace(faults=(fault,)), ctrl)
        failed = np.flatnonzero(log.health[:, 2] == 0.0)
        if failed.size:  # (a controller may see a stuck valve as degraded first)
            marked += 1
            after = log.cmd_close[failed[0] + 1:, 2] - log.cmd_open[failed[0] + 1:, 2]
            assert np.all(after <= 0.0), ctrl
    assert marked >= 2


def test_detection_off_and_reconfiguration_off(ideal):
    fault = FaultSettings(valve=1, kind="stuck_closed", t=T_FAULT)
    off = run_controller(ideal.replace(faults=(fault,), fdi=FaultDetectionSettings(
        detect=False)), "PWM")
    assert off.fdi.detections == () and off.health.size == 0
    seen = run_controller(ideal.replace(faults=(fault,), fdi=FaultDetectionSettings(
        reconfigure=False)), "PWM")
    assert seen.fdi.detections  # found, but the controller keeps using T1
    assert np.any(seen.cmd_close[150:, 0] > 0)


def test_wrench_cone(planar, spatial):
    W = W_ax(planar, planar.x_e)
    assert wrench_cone(W).spans
    cone = wrench_cone(W[:, [1, 2, 3]])
    assert not cone.spans and cone.rank == 3
    assert np.all(W[:, [1, 2, 3]].T @ cone.missing <= 1e-9)  # a true blind direction
    assert "cannot push" in cone.describe(planar.pose_labels)
    # the blind direction is the one the lost valve pushed in (up to the others' cone)
    assert cone.missing @ W[:, 0] > 0
    Ws = W_ax(spatial, spatial.x_e)
    assert wrench_cone(Ws).spans
    # a finding, not a wish: the 8 valves of spatial-8c8t do not survive any single loss
    assert not any(wrench_cone(np.delete(Ws, i, axis=1)).spans for i in range(8))


def test_wrench_cone_is_kept_per_matrix_and_read_only(planar):
    """The cone is kept per matrix (a campaign file's check asks it once per corner and
    controller): the same matrix, however built, gives the same read-only answer; another
    matrix is computed afresh."""
    W = W_ax(planar, planar.x_e)[:, [1, 2, 3]]
    a = wrench_cone(W)
    assert wrench_cone(np.array(W, order="F")) is a
    with pytest.raises(ValueError):
        a.missing[0] = 1.0
    other = wrench_cone(W_ax(planar, planar.x_e)[:, [0, 2, 3]])
    assert other is not a and not np.allclose(other.missing, a.missing)
    assert np.all(W_ax(planar, planar.x_e)[:, [0, 2, 3]].T @ other.missing <= 1e-9)


def test_learn_time_is_checked():
    from cdpr_damping.errors import SettingsError

    with pytest.raises(SettingsError, match="learn_time.*-1"):
        FaultDetectionSettings(learn_time=-1)
    assert FaultDetectionSettings(learn_time=None).learn_time is None


def _detector(planar, **settings):
    from cdpr_damping.actuators import ActuatorBelief
    from cdpr_damping.fdi import ResidualMonitor
    from cdpr_damping.valves import ValveSettings

    model = linearize(planar)
    monitor = ResidualMonitor(FaultDetectionSettings(**settings), planar, model,
                              ValveSettings(), ActuatorBelief(planar.T_max), np.full(3, 0.01),
                              0.01)
    det = monitor.detector
    if det.settings.start_error:  # the start-error nuisance, as a filter's monitor asks
        from cdpr_damping.fdi import FaultDetector

        n = planar.n
        G = np.vstack([np.zeros((n, n)), np.linalg.inv(model.M)])
        det = FaultDetector(det.settings, planar, det.driver, det.propagator, det.nz, 0.01,
                            det.belief, G, motion_error=True)
    return det


def _set(det, stats):
    """Every window holds the same statistics: hypothesis -> (size, g)."""
    for w in det._windows:
        w.count = det.min_count + 1
        w.A[:] = 0.0
        w.B[:] = 0.0
        for k, (size, g) in stats.items():
            w.B[k] = g / size**2  # g = A^2 / B and size = A / B
            w.A[k] = size * w.B[k]


def test_isolation_margin_counts_every_rival_of_positive_size(planar):
    n_a = planar.n_a
    loss_T1, extra_T1, extra_T3 = 0, n_a, n_a + 2
    persistence = FaultDetectionSettings().persistence

    def declared(stats):
        det = _detector(planar)
        _set(det, stats)
        out = [det._decide(0.1 * j) for j in range(persistence)]
        return out[-1][0] if out[-1] else None

    d = declared({loss_T1: (1.0, 100.0)})
    assert d is not None and (d.valve, d.kind, d.hypothesis) == (1, "stuck_closed", "loss")
    # a rival that fits better with an implausibly large size (a fault that began before the
    # windows): not isolated yet, on another valve or on the same one
    assert declared({loss_T1: (1.0, 100.0), extra_T3: (2.0, 200.0)}) is None
    assert declared({loss_T1: (1.0, 100.0), extra_T1: (2.0, 95.0)}) is None
    # a negative size is impossible: no rival
    assert declared({loss_T1: (1.0, 100.0), extra_T3: (-1.0, 200.0)}) is not None
    # a rival of positive size beaten by the margin: declared
    assert declared({loss_T1: (1.0, 100.0), extra_T3: (0.8, 80.0)}) is not None


def _declared(sc, name):
    from cdpr_damping.experiment import run_controller

    log = run_controller(sc, sc.controller(name))
    return [(d.valve, d.kind, d.hypothesis, d.t) for d in log.fdi.detections]


def test_all_four_valves_stuck_closed_are_not_read_as_stuck_open():
    """Issue 22: with every valve stuck closed the detector declared valves stuck *open* (all
    four, 1.23-2.25 s). The common loss of every valve (the supply) is now a rival hypothesis
    that fits better than any single valve, so no single-valve declaration is isolated."""
    from cdpr_damping.scenario import load_scenario
    from cdpr_damping.valves import FaultSettings

    sc = load_scenario("paper-table3").replace(
        t_end=2.5, faults=tuple(FaultSettings(valve=v, kind="stuck_closed", t=1.0)
                                for v in (1, 2, 3, 4)))
    found = _declared(sc, "PWM")
    assert not [f for f in found if f[1] == "stuck_open"], found


@pytest.mark.parametrize("name", ["PWM", "ST"])
def test_all_four_valves_stuck_closed_before_the_tests_are_not_read_as_stuck_open(name):
    """Issue 22, with the Kalman filter: every valve stuck closed from 0.2 s, before the tests
    begin. T2 is found "failed" (kind unknown: the filter's offset learnt its mean); the
    offset had learnt the others' too, and PWM's T3 later read as stuck *open* (2.4 s). After
    a "failed" declaration every later one is "failed" as well."""
    from cdpr_damping.scenario import load_scenario
    from cdpr_damping.valves import FaultSettings

    sc = load_scenario("real-robot").replace(
        t_end=3.0, faults=tuple(FaultSettings(valve=v, kind="stuck_closed", t=0.2)
                                for v in (1, 2, 3, 4)))
    assert sc.estimator.type == "kalman"
    found = _declared(sc, name)
    assert not [f for f in found if f[1] == "stuck_open"], found
    kinds = [k for _, k, *_ in found]
    if "failed" in kinds:
        assert set(kinds[kinds.index("failed"):]) == {"failed"}, found


def test_a_kick_is_not_read_as_a_valve_fault_with_the_exact_state():
    """The manual's faults-and-kicks example: T1 stuck closed, then a kick. The fault is
    found; the kick (an unknown impulse explains it better than any valve) is not."""
    from cdpr_damping.disturbances import Kick
    from cdpr_damping.scenario import load_scenario
    from cdpr_damping.valves import FaultSettings

    sc = load_scenario("paper-table3").replace(
        t_end=3.0, faults=(FaultSettings(valve=1, kind="stuck_closed", t=1.0),),
        kicks=(Kick(t=2.0, duration=0.02, wrench=[5.0, 0.0, 0.5]),))
    found = _declared(sc, "PWM")
    assert [(v, k) for v, k, *_ in found] == [(1, "stuck_closed")], found
    assert found[0][3] < 1.1


def _filter_setup(det, gain, h=0.01, rng=None):
    """The synthetic filter of :func:`_filter_stream`: ``H``, the gain (``None``: the exact
    state) and the residual's inverse covariance."""
    n = det.robot.n
    Hm = np.hstack([np.eye(3), np.zeros((3, 3))]) if gain else np.eye(2 * n)
    K = 0.3 * rng.standard_normal((det.nz, 3)) if gain and rng is not None else None
    if gain == "stable":
        K = np.vstack([0.5 * np.eye(n), 0.1 / h * np.eye(n)])
    S_inv = np.diag([1e8, 1e8, 1e7]) if gain else np.diag(np.r_[np.full(n, 1e12),
                                                                 np.full(n, 1e8)])
    return Hm, K, S_inv


def _fault_pulses(det, t_a, t_b):
    """Per hypothesis, the pulses of its fault input over ``[t_a, t_b)`` (unit size), written
    out from the told valve intervals: a loss of valve i is ``-level_i`` while it is open,
    an extra thrust the tank's level while it is closed, the supply every giving valve's
    loss (the definition the detector's superposed responses must equal)."""
    from cdpr_damping.fdi import _complement

    out = []
    levels = det.belief.open_level(det.health)
    extra = det.belief.stuck_level()
    for i in range(det.n_a):
        on = [] if det.health.stuck_open[i] else det.driver.effective_intervals(i, t_a, t_b)
        out.append([(i, s - t_a, e - t_a, -levels[i]) for s, e in on])
    for i in range(det.n_a):
        on = det.driver.effective_intervals(i, t_a, t_b)
        off = [] if det.health.stuck_open[i] else _complement(on, t_a, t_b)
        out.append([(i, s - t_a, e - t_a, extra) for s, e in off if e - s > 1e-12])
    out.append([p for i in range(det.n_a) if det.health.factor[i] > 0 for p in out[i]])
    return out


def test_the_fault_responses_are_the_responses_to_the_fault_pulses(planar):
    """The detector superposes each valve's open-time response (an extra thrust: the whole
    interval minus it; the supply: the sum of the losses). Against the pulses written out
    (:func:`_fault_pulses`) propagated one by one, over random commands and health
    (a valve stuck open, a degraded one, a failed one): equal to rounding, and exactly zero
    where a hypothesis has no input (a valve open throughout, or never)."""
    from cdpr_damping.controllers.base import ValveCommand

    rng = np.random.default_rng(11)
    for trial in range(12):
        det = _detector(planar)
        n_a, h = det.n_a, 0.01
        if trial % 3 == 1:
            det.health.stuck_open[1] = True
            det.health.factor[3] = 0.0
        elif trial % 3 == 2:
            det.health.factor[0] = 0.4
        opens = rng.uniform(0.0, 1.0, n_a) * (rng.uniform(size=n_a) < 0.7)
        closes = np.where(rng.uniform(size=n_a) < 0.3, 1.0, rng.uniform(opens, 1.0))
        opens[0], closes[0] = 0.0, 1.0  # T1 open throughout: its extra thrust has no input
        if trial % 2:
            opens[2] = closes[2] = 0.0  # T3 never open: its loss has no input
        det.driver.command(0.0, 0.0, h, ValveCommand(opens * h, closes * h))
        U = det._fault_responses(0.0, h)
        zero = np.zeros(det.nz)
        ref = np.array([det.propagator.propagate(zero, h, p) if p else zero
                        for p in _fault_pulses(det, 0.0, h)])
        np.testing.assert_allclose(U, ref, rtol=0, atol=1e-14 * np.abs(ref).max())
        assert np.array_equal(np.abs(U).max(axis=1) == 0, np.abs(ref).max(axis=1) == 0)
        assert not U[n_a].any()  # (T1's extra thrust)
        assert not (trial % 2 and U[2].any())  # (T3's loss)
    # a close delayed past the next opening (a valve that closes 4 ms late and opens on
    # time): the told open intervals overlap, and the closed time is counted once
    from cdpr_damping.actuators import ActuatorBelief
    from cdpr_damping.fdi import ResidualMonitor
    from cdpr_damping.valves import ValveSettings

    valves = ValveSettings(rise="lag", rise_time=0.0, fall_time=0.004)
    det = ResidualMonitor(FaultDetectionSettings(), planar, linearize(planar), valves,
                          ActuatorBelief(planar.T_max), np.full(3, 0.01), 0.01).detector
    h, n_a = 0.01, det.n_a
    det.driver.command(0.0, 0.0, h, ValveCommand(np.full(n_a, 0.1 * h), np.full(n_a, 0.9 * h)))
    det.driver.command(0.0, h, h, ValveCommand(np.full(n_a, 0.2 * h), np.full(n_a, 0.5 * h)))
    on = det.driver.effective_intervals(0, h, 2 * h)
    assert len(on) == 2 and on[1][0] < on[0][1]  # they overlap
    U = det._fault_responses(h, 2 * h)
    zero = np.zeros(det.nz)
    ref = np.array([det.propagator.propagate(zero, h, p) if p else zero
                    for p in _fault_pulses(det, h, 2 * h)])
    np.testing.assert_allclose(U, ref, rtol=0, atol=1e-14 * np.abs(ref).max())


def _filter_stream(det, size, hyp, x0, steps=8, h=0.01, damping=0.0, gain=True,
                   fault_from=0):
    """Innovations of a filter whose error starts at ``x0`` and is driven by hypothesis
    ``hyp``'s fault input times ``size`` (from step ``fault_from`` on) and by a cable
    damping error ``damping`` times the model's (the force ``-damping D_x v`` on rates
    ``v`` that vary, handed to the detector; no noise), fed to ``det``; returns ``det``.
    ``gain=False``: the exact-state residual (the one-step response; the state is the
    truth again after each step); ``"stable"``: an alpha-beta gain (a stable filter, for
    long streams), else a random one."""
    from cdpr_damping.controllers.base import ValveCommand
    from cdpr_damping.estimation import ModalPropagator
    from cdpr_damping.statics import damping_matrix

    n_a, n = det.n_a, det.robot.n
    det.driver.command(0.0, 0.0, 1.0, ValveCommand(np.zeros(n_a), np.ones(n_a)))  # all open
    # any gain: the same algebra (a random one unless "stable")
    Hm, K, S_inv = _filter_setup(det, gain, h, np.random.default_rng(3))
    # a force enters the rates through M^-1, independently of the detector's own map
    Minv = np.linalg.inv(linearize(det.robot).M)
    force = ModalPropagator(det.propagator.A, np.vstack([np.zeros((n, n)), Minv]))
    D = damping_matrix(det.robot)
    x = np.array(x0, float)
    for k in range(steps):
        t_a, t_b = k * h, (k + 1) * h
        pulses = _fault_pulses(det, t_a, t_b)[hyp]
        x = det.propagator.transition(h) @ x
        if size and pulses and k >= fault_from:
            x = x + size * det.propagator.propagate(np.zeros(det.nz), h, pulses)
        v = np.array([0.2 * np.cos(7.0 * t_a), -0.1 * np.cos(3.0 * t_a), 0.5 * np.sin(11.0 * t_a)])
        f = -damping * D @ v
        x = x + force.propagate(np.zeros(det.nz), h, [(j, 0.0, h, f[j]) for j in range(n)])
        nu = Hm @ x
        det.step(t_a, t_b, nu, S_inv, Hm, K, True, v)
        x = x - K @ nu if gain else 0.0 * x
    return det


def test_the_start_error_nuisance_closed_form(planar):
    """``start_error``: innovations generated by the filter recursion itself (no noise).
    A pure transient (an error of the motion estimate at the window's start) lies in the
    nuisance's span: every projected fault fit is zero to rounding while the plain fits are
    not. A transient plus a fault of known size: the joint estimate recovers that size
    exactly, where the plain estimate is biased by the transient."""
    x0 = np.random.default_rng(4).standard_normal(2 * planar.n) * 1e-3
    w = _filter_stream(_detector(planar, start_error=True), 0.0, 0, x0)._windows[0]
    assert w.count == 8 and w.B0.shape == (2 * planar.n, 2 * planar.n)
    A, B = w.tests()
    assert np.max(np.abs(w.A)) > 1.0             # the plain fault fits see something
    assert np.max(np.abs(A)) <= 1e-6 * np.max(np.abs(w.A))
    loss_T1 = 0
    never = {"persistence": 10**6}  # no declaration (it would restart the windows)
    for det in (_detector(planar, start_error=True, **never), _detector(planar, **never)):
        w = _filter_stream(det, 0.8, loss_T1, 0.3 * x0)._windows[0]
        A, B = w.tests()
        if det.settings.start_error:
            assert B[loss_T1] > 0 and A[loss_T1] / B[loss_T1] == pytest.approx(0.8, rel=1e-6)
        else:  # off (the default): no nuisance, the plain (biased) fit
            assert w.B0.shape == (0, 0) and A is w.A
            assert abs(A[loss_T1] / B[loss_T1] - 0.8) > 0.01


def _with_a_shadow(monkeypatch, sc, spec, shadow, twin=True):
    """One closed loop of ``sc`` under ``spec`` with three fault monitors: the scenario's,
    told not to reconfigure; a twin with the same settings and a shadow with the detection
    settings ``shadow``, both fed the same innovations and commands. None acts on the loop,
    so it is the loop that a detector which declares nothing runs (one run instead of two).
    Returns the scenario's declarations and the shadow's; the twin must declare what the
    scenario's does (the shadows see everything). ``twin=False``: no twin (a monitor is
    about a third of the run's time; one test checking the helper is enough)."""
    from cdpr_damping import controller_side, fdi

    extra = []

    class Tee:
        def __init__(self, main):
            self.main = main

        def __getattr__(self, name):
            return getattr(self.main, name)

        def observe(self, t, state, innovations):
            for m in extra:
                m.observe(t, state, innovations)
            return self.main.observe(t, state, innovations)

        def command(self, *args):
            for m in extra:
                m.command(*args)
            self.main.command(*args)

    def make(settings, *args, **kwargs):
        extra.extend(fdi.make_monitor(s, *args, **kwargs)
                     for s in ((settings, shadow) if twin else (shadow,)))
        return Tee(fdi.make_monitor(settings, *args, **kwargs))

    monkeypatch.setattr(controller_side, "make_monitor", make)
    log = run_controller(sc.replace(fdi=sc.fdi.replace(reconfigure=False)), spec)
    if twin:
        assert tuple(extra[0].detections) == log.fdi.detections
    return log.fdi.detections, tuple(extra[-1].detections)


@pytest.mark.slow
def test_the_damping_error_removes_the_false_alarm_after_a_kick(monkeypatch):
    """The false-alarm campaign's case 6 (MPC; the robot as built damps 1.5 times as much as
    its model): a 49 ms kick at 4.57 s; 0.45 s later, while the MPC fires hard, the default
    detector declares T4 stuck closed. The same with the kick at 2.57 s (0.40 s later; a
    shorter run, checked here). With the damping error learnt (``damping_error = 1``),
    nothing is declared, for either kick time (a shadow detector on the same run: the
    loop one that declares nothing runs)."""
    import dataclasses

    from cdpr_damping.campaign.sampling import apply_inputs, case_inputs
    from cdpr_damping.campaign.spec import apply_budget, load_campaign

    c = load_campaign("real-robot-fdi-false-alarms")
    sc = apply_inputs(c.scenario, case_inputs(c, 6))
    (kick,) = sc.kicks
    assert kick.t == pytest.approx(4.569, abs=1e-3)
    sc = sc.replace(kicks=(dataclasses.replace(kick, t=2.57),), t_end=3.2)
    assert sc.plant.f_c == pytest.approx(1.5) and sc.fdi.damping_error == 0
    spec = apply_budget(sc.controller("MPC"), c.budget)
    found, shadow = _with_a_shadow(monkeypatch, sc, spec, sc.fdi.replace(damping_error=1.0))
    assert [(d.valve, d.kind) for d in found] == [(4, "stuck_closed")]
    assert shadow == ()


def _push_stream(det, c, gain, onset=3, h=0.01, steps=14):
    """Residuals of a constant wrench ``c`` (thruster columns) pushing for ``IMPULSE_MAX``
    from step ``onset``, through the synthetic filter of :func:`_filter_setup` (no noise),
    fed to ``det``; returns their energy ``sum r' S^-1 r`` from the onset on."""
    from cdpr_damping import fdi

    Hm, K, S_inv = _filter_setup(det, gain, h)
    push = int(round(fdi.IMPULSE_MAX / h))
    x, energy = np.zeros(det.nz), 0.0
    for k in range(steps):
        t_a, t_b = k * h, (k + 1) * h
        x = det.propagator.transition(h) @ x
        if onset <= k < onset + push:
            x = x + det.propagator.propagate(np.zeros(det.nz), h,
                                             [(i, 0.0, h, c[i]) for i in range(det.n_a)])
        nu = Hm @ x
        if k >= onset:
            energy += float(nu @ S_inv @ nu)
        det.step(t_a, t_b, nu, S_inv, Hm, K, True)
        x = x - K @ nu if gain else 0.0 * x
    return energy


def test_the_log_tail_where_scipy_underflows():
    """``_log_tail`` against closed forms that do not underflow: ``log 2 + log Phi(-sqrt g)``
    for one degree of freedom, ``-g/2 + log sum_{j<m} (g/2)^j / j!`` for ``2 m``; equal to
    scipy where scipy is finite, decreasing in ``g`` across the switch."""
    from scipy.special import gammaln, log_ndtr
    from scipy.stats import chi2

    from cdpr_damping.fdi import _log_tail

    g = np.array([2e3, 1e4, 1e5])
    assert not np.any(np.isfinite(chi2.logsf(g, 1)))   # where scipy gives -inf
    np.testing.assert_allclose(_log_tail(g, 1), np.log(2) + log_ndtr(-np.sqrt(g)), rtol=0,
                               atol=1e-2)
    for m in (1, 2, 3):
        exact = -g / 2 + np.log(sum(np.exp(j * np.log(g / 2) - gammaln(j + 1))
                                    for j in range(m)))
        np.testing.assert_allclose(_log_tail(g, 2 * m), exact, rtol=0, atol=1e-2)
    for k in (1, 3, 4):
        near = np.array([100.0, 1000.0])
        np.testing.assert_allclose(_log_tail(near, k), chi2.logsf(near, k), rtol=1e-12)
        sweep = _log_tail(np.linspace(1000.0, 3000.0, 2001), k)
        assert np.all(np.isfinite(sweep)) and np.all(np.diff(sweep) < 0)


def test_beyond_valves_is_the_smallest_largest_share(planar):
    """``beyond_valves`` against a brute force: the planar robot's four columns span its
    three axes with a one-dimensional null space ``N``, so every way of writing a push ``c``
    is ``c + z N``; the smallest largest share ``min_z max_i |c_i + z N_i|`` is reached where
    two of the lines ``+-(c_i + z N_i)`` cross (enumerated)."""
    from cdpr_damping import fdi

    det = _detector(planar)
    null = np.linalg.svd(det.propagator.B)[2][-1]
    assert np.abs(det.propagator.B @ null).max() < 1e-9 * np.abs(det.propagator.B).max()
    rng = np.random.default_rng(22)
    seen = set()
    for _ in range(200):
        c = rng.uniform(-2.5, 2.5, det.n_a)
        lines = [(sg * c[i], sg * null[i]) for i in range(det.n_a) for sg in (1, -1)]
        zs = [(b1 - b2) / (a2 - a1) for (b1, a1) in lines for (b2, a2) in lines
              if abs(a2 - a1) > 1e-12]
        best = min(np.max(np.abs(c + z * null)) for z in zs)
        if abs(best - fdi.MAX_SIZE) < 1e-6:
            continue
        assert det.beyond_valves(c) == (best > fdi.MAX_SIZE)
        seen.add(best > fdi.MAX_SIZE)
    assert seen == {True, False}


@pytest.mark.slow
def test_a_short_kick_along_a_valve_is_a_kick_by_fit(monkeypatch):
    """The calibrated false-alarm campaign's case 405 (MPC-ws): a 12 ms kick at 2.303 s of
    (-1.7 N, -4.6 N, 0.8 N m). The default detector declares T3 stuck open 37 ms later: the
    valve explains the window with one parameter, the impulse with three, so by
    significance the valve wins although the impulse fits at least as well. With
    ``kick_rival = "fit"`` (a shadow detector on the same run) nothing is declared."""
    from pathlib import Path

    from cdpr_damping.campaign.sampling import apply_inputs, case_inputs
    from cdpr_damping.campaign.spec import apply_budget, load_campaign

    data = Path(__file__).resolve().parents[1] / "benchmarks" / "data"
    c = load_campaign(data / "fdi-false-alarms-calibrated.toml")
    sc = apply_inputs(c.scenario, case_inputs(c, 405)).replace(t_end=2.6)
    (kick,) = sc.kicks
    assert kick.t == pytest.approx(2.303, abs=1e-3) and kick.duration < 0.015
    assert sc.fdi.kick_rival == "significance"
    spec = apply_budget(sc.controller("MPC-ws"), c.budget)
    found, shadow = _with_a_shadow(monkeypatch, sc, spec, sc.fdi.replace(kick_rival="fit"),
                                   twin=False)
    assert [(d.valve, d.kind) for d in found] == [(3, "stuck_open")]
    assert found[0].t - kick.t < 0.05
    assert shadow == ()


def test_kick_rival_is_checked():
    from cdpr_damping.errors import SettingsError

    with pytest.raises(SettingsError, match="kick_rival"):
        FaultDetectionSettings(kick_rival="likelihood")


@pytest.mark.parametrize("gain", ["stable", False], ids=["kalman", "exact-state"])
def test_a_push_no_valve_could_give_is_recorded_as_a_kick(planar, gain):
    """A push of eight times the rated thrust of each valve, no noise: the impulse explains
    it and no valve fault could give it (:meth:`beyond_valves`), so it is recorded as a kick,
    once, at its onset; the tests go on as they would without the record: a detector that
    never records (default persistence) makes the same decisions, step by step (every
    declaration, every count of passes, every valve test that the impulse explained). A
    valve-sized push (the test below) is no kick."""
    from cdpr_damping import fdi

    c = 8.0 * np.array([1.0, -1.0, 1.0, 1.0])
    runs = []
    for record in (True, False):
        det = _detector(planar)                    # the default persistence: it may declare
        assert det.beyond_valves(c)
        seen = []
        step = det.step

        def spy(*args, det=det, step=step, seen=seen, **kwargs):
            out = step(*args, **kwargs)
            seen.append((list(out), det._passes.copy(), det._scale))
            return out

        det.step = spy
        explains = fdi.FaultDetector._impulse_explains

        def rival(self, w, g_valve, seen=seen, explains=explains):
            out = explains(self, w, g_valve)
            seen.append(("rival", g_valve, out))
            return out

        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(fdi.FaultDetector, "_impulse_explains", rival)
            if not record:
                mp.setattr(fdi.FaultDetector, "_kick", lambda self, t: None)
            _push_stream(det, c, gain, onset=3, steps=60)
        runs.append((det, seen))
    (det, seen), (blind, seen_blind) = runs
    assert det.kicks == [pytest.approx(0.03)] and blind.kicks == []
    assert len(seen) == len(seen_blind)
    for a, b in zip(seen, seen_blind, strict=True):
        if a[0] == "rival":  # a valve passed its threshold: the impulse decided against it
            assert a == b
        else:
            assert [d.to_dict() for d in a[0]] == [d.to_dict() for d in b[0]]
            np.testing.assert_array_equal(a[1], b[1])
            assert a[2] == b[2]
    assert any(a[0] == "rival" for a in seen)   # the valve tests passed and were decided


@pytest.mark.parametrize("gain", ["stable", False], ids=["kalman", "exact-state"])
def test_the_impulse_of_the_right_onset_explains_a_push(planar, gain):
    """A constant wrench pushing for ``IMPULSE_MAX`` from step 3, propagated through the
    filter recursion (or the one-step response), no noise. The onset candidate of step 3
    recovers the wrench exactly and its statistic is the whole residual energy ``sum r'
    S^-1 r`` (the data lie in its span); an onset one step later or earlier explains less."""
    from cdpr_damping import fdi

    det = _detector(planar, persistence=10**6)
    n, h, onset = planar.n, 0.01, 3
    c = np.array([0.3, -0.2, 0.1, 0.4])  # the push, in thruster columns (of rated thrust)
    energy = _push_stream(det, c, gain, onset, h)
    assert det.kicks == [] and not det.beyond_valves(c)   # a push the valves could give
    w = det._windows[0]
    assert w.t_start == 0.0
    Ai, Bi = w.impulse_tests(det._model_B + det._model_prior)
    k3 = int(np.flatnonzero(np.isclose(det._onset, onset * h))[0])
    k4 = int(np.flatnonzero(np.isclose(det._onset, (onset + 1) * h))[0])
    V, lam = fdi._range_basis(Bi[k3])
    assert len(lam) == n                       # the wrench's rank (4 columns, 3 axes)
    c_hat = V @ ((V.T @ Ai[k3]) / lam)
    g = np.zeros(len(Ai))
    for j in range(len(Ai)):
        if np.any(Bi[j]):
            Vj, lamj = fdi._range_basis(Bi[j])
            g[j] = float(np.sum((Vj.T @ Ai[j]) ** 2 / lamj))
    assert int(np.argmax(g)) == k3 and g[k4] < 0.99 * g[k3]
    W = W_ax(planar, planar.x_e)
    np.testing.assert_allclose(W @ c_hat, W @ c, rtol=1e-6, atol=1e-9 * np.abs(W @ c).max())
    assert g[k3] == pytest.approx(energy, rel=1e-6)


@pytest.mark.slow
def test_a_kick_revealed_late_is_not_a_valve_fault(monkeypatch):
    """The false-alarm campaign's case 76 (MPC): a 17 ms kick at 1.526 s, too small for a
    residual spike; the spike comes 70 ms later, while the MPC fires after the kick. An
    impulse from that spike on explains little; one of an onset within ``IMPULSE_LEAD``
    before it (the kick's, within two frames) explains the window better than any valve.
    Before the onset was searched, T1 was declared degraded at 1.625 s."""
    from cdpr_damping import fdi
    from cdpr_damping.campaign.sampling import apply_inputs, case_inputs
    from cdpr_damping.campaign.spec import apply_budget, load_campaign

    c = load_campaign("real-robot-fdi-false-alarms")
    sc = apply_inputs(c.scenario, case_inputs(c, 76)).replace(t_end=2.0)
    (kick,) = sc.kicks
    assert kick.t == pytest.approx(1.526, abs=1e-3) and kick.duration < 0.02
    spec = apply_budget(sc.controller("MPC"), c.budget)
    spikes, onsets = [], []
    explains = fdi.FaultDetector._impulse_explains

    def spy(self, w, g_valve):
        out = explains(self, w, g_valve)
        if out:
            spikes.append(w.spike_at)
            nearest.append(self._onset[np.nanargmin(np.abs(self._onset - kick.t))])
            onsets.append(self._impulse_rival(w)[1])
        return out

    nearest = []
    monkeypatch.setattr(fdi.FaultDetector, "_impulse_explains", spy)
    assert run_controller(sc, spec).fdi.detections == ()
    assert spikes and min(spikes) - kick.t > 0.05  # the impulse was the rival, revealed late
    assert all(abs(o - kick.t) <= 0.005 for o in nearest)  # the kick's onset a candidate
    # and the winning onset is the kick's, within two frames (the push's shape is a constant
    # wrench for IMPULSE_MAX: the best fit of a 17 ms kick starts a frame early)
    assert all(-0.01 <= o - kick.t <= 0.005 for o in onsets)


@pytest.mark.slow
def test_a_large_kick_on_a_calibrated_robot_is_no_fault():
    """The false-alarm campaign's case 168 (PWM): a kick of 19 N and 13 N for 49 ms at
    1.94 s. On ``real-robot`` with ``damping_error = 1`` the detector declares T3 stuck open
    at 2.18 s, after the kick (the filter, its learnt offset too, carries the kick's error
    for a while, on a robot that damps 1.5 times as much as its model). On the same robot
    with its model's damping calibrated (``benchmarks/data/real-robot-calibrated.toml``,
    the factor ``estimator-calibrate --damping`` found), the default detector declares
    nothing; both record the kick, its onset within the push."""
    from pathlib import Path

    from cdpr_damping.campaign.sampling import apply_inputs, case_inputs
    from cdpr_damping.campaign.spec import apply_budget, load_campaign

    data = Path(__file__).resolve().parents[1] / "benchmarks" / "data"
    shipped = load_campaign("real-robot-fdi-false-alarms")
    calibrated = load_campaign(data / "fdi-false-alarms-calibrated.toml")
    runs = []
    for c, damping in ((shipped, 1.0), (calibrated, 0.0)):
        sc = apply_inputs(c.scenario, case_inputs(c, 168)).replace(t_end=2.5)
        sc = sc.replace(fdi=sc.fdi.replace(damping_error=damping))
        (kick,) = sc.kicks
        assert kick.t == pytest.approx(1.938, abs=1e-3) and kick.duration > 0.045
        runs.append(run_controller(sc, apply_budget(sc.controller("PWM"), c.budget)).fdi)
    assert [(d.valve, d.kind) for d in runs[0].detections] == [(3, "stuck_open")]
    assert runs[1].detections == ()
    for report in runs:
        assert len(report.kicks) == 1 and kick.t - 0.01 <= report.kicks[0] <= (
            kick.t + kick.duration)


@pytest.mark.parametrize("gain", ["stable", False], ids=["kalman", "exact-state"])
def test_the_learnt_damping_error(planar, gain):
    """``damping_error``, with either residual: residuals generated by the filter recursion
    (or the one-step response) under a robot with 1.5 times the model's cable damping, on
    varying rates, no noise. The learnt error is the ridge estimate of a noiseless fit:
    ``0.5 B / (B + 1 / sigma^2)`` with ``B`` its information, near 0.5 with a weak prior.
    Then a loss of known size on T2: the windows estimate it within 2 % once the error is
    learnt, where the detector without it is biased by more than 10 %."""
    never = {"persistence": 10**6}  # no declaration (it would restart the windows)
    x0 = np.zeros(2 * planar.n)
    for sigma in (0.3, 10.0):
        det = _filter_stream(_detector(planar, damping_error=sigma, **never), 0.0, 0, x0,
                             steps=300, damping=0.5, gain=gain)
        B = det._model_B
        assert B > 0 and det.damping_estimate == pytest.approx(
            0.5 * B / (B + sigma**-2), rel=1e-6)
    assert det.damping_estimate == pytest.approx(0.5, abs=2e-3)   # (the weak prior)
    loss_T2, start, steps = 1, 300, 315
    for sigma in (10.0, 0.0):
        det = _filter_stream(_detector(planar, damping_error=sigma, **never), 0.8, loss_T2,
                             x0, steps=steps, damping=0.5, gain=gain, fault_from=start)
        fresh = [w for w in det._windows if det.min_count <= w.count <= steps - start]
        assert fresh  # a window that began with the fault
        A, B = fresh[0].tests(det._model_B + det._model_prior)  # as the detector tests
        size = A[loss_T2] / B[loss_T2]
        if sigma:
            assert size == pytest.approx(0.8, rel=0.02)
        else:
            assert fresh[0].B0.shape == (0, 0) and abs(size - 0.8) > 0.08



@pytest.mark.slow
def test_start_error_removes_the_false_alarm_after_a_kick(monkeypatch):
    """The false-alarm campaign's case 7 (MPC): a 35 ms kick at 6.92 s; 0.18 s later, while
    the MPC fires hard, the detector declares T4 stuck open, with the default windows and
    with 0.3 s ones alike (the latter checked here); with the start-error nuisance (and the
    0.3 s windows it was measured with) nothing is declared (a shadow detector on the same
    run, as in the damping-error test above)."""
    from cdpr_damping.campaign.sampling import apply_inputs, case_inputs
    from cdpr_damping.campaign.spec import apply_budget, load_campaign

    c = load_campaign("real-robot-fdi-false-alarms")
    sc = apply_inputs(c.scenario, case_inputs(c, 7)).replace(t_end=7.3)
    spec = apply_budget(sc.controller("MPC"), c.budget)
    # (the default windows declare the same; not re-run here, to keep the suite short)
    sc = sc.replace(fdi=sc.fdi.replace(window=0.3))
    found, shadow = _with_a_shadow(monkeypatch, sc, spec, sc.fdi.replace(start_error=True),
                                   twin=False)
    assert [(d.valve, d.kind) for d in found] == [(4, "stuck_open")]
    assert shadow == ()
