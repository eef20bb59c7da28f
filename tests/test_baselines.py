"""The thruster engineers' baselines: PWPF, remainder PWM, sigma-delta, continuous MPC.

Independent checks: PWPF's duty cycle and pulse frequency against the closed form of its steady
cycle under a constant demand (Wie, Space Vehicle Dynamics and Control, Sec. 7.3; Krøvel 2005);
the remainder logic's conservation of the commanded impulse; the continuous MPC's QP against a
second QP method.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from cdpr_damping.controllers.modulation import (
    PWPF,
    RemainderPWM,
    SigmaDelta,
    pwpf_min_pulse,
)
from cdpr_damping.controllers.two_stage import TwoStageController, TwoStageSettings
from cdpr_damping.errors import SettingsError


def _closed_form_cycle(r, K_m, T_m, U_on, U_off):
    """Steady PWPF cycle under a constant unit-output demand r (Wie Sec. 7.3, Krøvel eq. 3-4):
    on-time and off-time, s."""
    h = U_on - U_off
    T_on = -T_m * math.log(1.0 - h / (U_on + K_m * (1.0 - r)))
    T_off = -T_m * math.log(1.0 - h / (K_m * r - U_off))
    return T_on, T_off


def _pulses(mod: PWPF, r: float, periods: int, Ts: float) -> list[tuple[float, float]]:
    """Run one valve at a constant demand; the merged open intervals (absolute times, s)."""
    mod.reset(1, 1.0, Ts)
    intervals: list[list[float]] = []
    for k in range(periods):
        cmd = mod(np.array([r]))
        a, b = float(cmd.open_at[0]), float(cmd.close_at[0])
        if b > a:
            t0, t1 = k * Ts + a, k * Ts + min(b, Ts)
            if intervals and abs(intervals[-1][1] - t0) < 1e-12:
                intervals[-1][1] = t1  # a pulse going on over the period boundary
            else:
                intervals.append([t0, t1])
    return [tuple(iv) for iv in intervals]


@pytest.mark.parametrize("r", [0.15, 0.3, 0.5, 0.8])
@pytest.mark.parametrize("params", [(4.5, 0.1, 0.45, 0.15), (2.0, 0.5, 0.5, 0.1),
                                    (7.0, 1.0, 0.3, 0.2)])
def test_pwpf_steady_cycle_matches_closed_form(r, params):
    K_m, T_m, U_on, U_off = params
    if K_m * r <= U_on:  # below the dead band: never fires
        return
    T_on, T_off = _closed_form_cycle(r, K_m, T_m, U_on, U_off)
    Ts = 0.01
    if T_off < Ts:  # an opening due after a closing in the same period waits: not the law
        return
    mod = PWPF(K_m, T_m, U_on, U_off)
    cycles = 12
    n = int(math.ceil(cycles * (T_on + T_off) / Ts)) + 200
    iv = _pulses(mod, r, n, Ts)[3:-1]  # the steady cycle (the first pulses start from y = 0)
    assert len(iv) >= 5
    on = np.array([b - a for a, b in iv])
    period = np.diff([a for a, _ in iv])
    np.testing.assert_allclose(on, T_on, rtol=1e-9)
    np.testing.assert_allclose(period, T_on + T_off, rtol=1e-9)
    # the duty cycle and the pulse frequency of the closed form
    assert np.mean(on) / np.mean(period) == pytest.approx(T_on / (T_on + T_off), rel=1e-9)


def test_pwpf_dead_band_and_min_pulse():
    K_m, T_m, U_on, U_off = 4.5, 0.1, 0.45, 0.15
    mod = PWPF(K_m, T_m, U_on, U_off)
    assert _pulses(mod, 0.99 * U_on / K_m, 2000, 0.01) == []  # below U_on / K_m: no pulse
    delta = pwpf_min_pulse(K_m, T_m, U_on, U_off)
    assert delta == pytest.approx(-T_m * math.log(1 - (U_on - U_off) / K_m))
    assert delta == pytest.approx((U_on - U_off) * T_m / K_m, rel=0.05)  # small h / K_m
    # just above the threshold the on-time tends to the minimum pulse
    T_on, _ = _closed_form_cycle(1.0001 * U_on / K_m, K_m, T_m, U_on, U_off)
    assert T_on == pytest.approx(delta, rel=1e-3)


def test_pwpf_checks_and_valve_warning():
    with pytest.raises(SettingsError, match="U_on"):
        PWPF(2.0, 0.1, 2.5, 0.1)  # never opens
    with pytest.raises(SettingsError, match="U_on"):
        PWPF(2.0, 0.1, 0.1, 0.2)
    with pytest.raises(SettingsError, match="T_m"):
        TwoStageSettings(modulation="pwpf", T_m=0.0)
    mod = PWPF(7.0, 0.1, 0.31, 0.3)  # minimum pulse 0.14 ms
    mod.reset(4, 2.0, 0.01)
    with pytest.warns(UserWarning, match="min_on"):
        mod.set_valves(0.002, 0.002, 0.0005)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PWPF().set_valves(0.002, 0.002, 0.0)  # 6.9 ms > 2 ms: quiet


@pytest.mark.parametrize("min_on,min_off", [(0.002, 0.0), (0.002, 0.002), (0.004, 0.003)])
def test_remainder_conserves_commanded_impulse(min_on, min_off):
    rng = np.random.default_rng(5)
    Ts, n_a, T_max = 0.01, 4, np.array([2.0, 2.0, 1.5, 1.0])
    mod = RemainderPWM()
    mod.reset(n_a, T_max, Ts)
    mod.set_valves(min_on, min_off, 0.0)
    commanded = np.zeros(n_a)
    fired = np.zeros(n_a)
    for _ in range(3000):
        # many small demands (below the minimum pulse), some large, some saturated
        t = T_max * np.clip(rng.choice([0.05, 0.15, 0.5, 0.9, 1.0], n_a)
                            * rng.uniform(0.0, 1.2, n_a), 0, 1)
        commanded += t / T_max * Ts
        w = mod.on_times(t)
        assert np.all((w == 0) | (w >= min_on - 1e-15))  # never a pulse below the minimum
        assert np.all((w == Ts) | (Ts - w >= min_off - 1e-15) | (w == 0))
        fired += w
        np.testing.assert_allclose(fired + mod.carry, commanded, atol=1e-12)
    assert np.all(np.abs(mod.carry) <= max(min_on, min_off) + 1e-12)
    # plain PWM rounds the same sub-minimum demand away: the remainder logic fires it
    mod.reset(1, 1.0, Ts)
    mod.carry[:] = 0
    total = sum(mod.on_times(np.array([0.05]))[0] for _ in range(400))
    assert total == pytest.approx(400 * 0.05 * Ts, abs=min_on)


def test_sigma_delta_tracks_impulse():
    mod = SigmaDelta()
    mod.reset(2, 1.0, 0.01)
    d = np.array([0.23, 0.71])
    total = np.zeros(2)
    for k in range(1, 500):
        cmd = mod(d)
        total += cmd.close_at / 0.01
        assert np.all(np.abs(total - k * d) <= 0.5 + 1e-12)


@pytest.mark.parametrize("cls, memory", [(PWPF, ("y", "state")), (RemainderPWM, ("carry",)),
                                          (SigmaDelta, ("acc",))])
def test_memory_kept_by_a_thrust_change_cleared_by_a_size_change(cls, memory):
    mod = cls()
    mod.reset(3, 1.0, 0.01)
    if cls is RemainderPWM:
        mod.set_valves(min_on=0.004)  # sub-minimum on-times: remainders to carry
    for t in np.linspace(0.05, 0.45, 7):
        mod(np.array([t, 0.5 * t, 0.01]))
    kept = {name: getattr(mod, name).copy() for name in memory}
    assert any(np.any(v != 0) for v in kept.values())  # something to keep
    mod.reset(T_max=np.array([1.0, 0.5, 1.0]))  # a valve's thrust told during the run
    mod.reset(3)
    for name in memory:
        np.testing.assert_array_equal(getattr(mod, name), kept[name])
    mod.reset(2)
    for name in memory:
        got = getattr(mod, name)
        assert got.shape == (2,) and not np.any(got) and got.dtype == kept[name].dtype


def test_two_stage_names_and_modulators():
    for mod, name, cls in (("pwpf", "PWPF", PWPF), ("remainder", "remainder", RemainderPWM)):
        c = TwoStageController(TwoStageSettings(modulation=mod))
        assert c.name == name and isinstance(c.modulator, cls)


# -- continuous MPC ------------------------------------------------------------------------------
def test_box_qp_daqp_matches_scipy():
    pytest.importorskip("daqp")
    from cdpr_damping.controllers.continuous_mpc import BoxQP

    rng = np.random.default_rng(3)
    for _ in range(20):
        m = int(rng.integers(4, 40))
        A = rng.normal(size=(m, m))
        H = A @ A.T + 0.1 * np.eye(m)
        f = rng.normal(scale=5.0, size=m)
        x1, flag = BoxQP(H, "daqp").solve(f)
        x2, _ = BoxQP(H, "scipy").solve(f)
        assert flag == 1
        np.testing.assert_allclose(x1, x2, atol=1e-6)
        # KKT of the box QP: the gradient is >= 0 at 0, <= 0 at 1, ~0 inside
        g = H @ x1 + f
        assert np.all(g[x1 < 1e-9] >= -1e-6) and np.all(g[x1 > 1 - 1e-9] <= 1e-6)
        inner = (x1 > 1e-6) & (x1 < 1 - 1e-6)
        assert np.all(np.abs(g[inner]) <= 1e-6 * max(1.0, np.abs(f).max()))


def test_continuous_mpc_plan(planar):
    from cdpr_damping.controllers.continuous_mpc import ContinuousMPCController
    from cdpr_damping.controllers.registry import ControllerSpec
    from cdpr_damping.linear import linearize

    spec = ControllerSpec.from_dict({"name": "cMPC", "type": "continuous-mpc",
                                     "qp_solver": "scipy", "N": 10, "modulation": "pwpf"})
    c = spec.build()
    assert isinstance(c, ContinuousMPCController)
    c.reset(planar, linearize(planar), 0.01)
    x = np.array([0.02, -0.01, 0.03, 0.0, 0.0, 0.0])
    U, flag = c.plan(x)
    assert flag == 1 and U.shape == (10 * planar.n_a,)
    assert np.all((U >= 0) & (U <= 1)) and U.max() > 0
    # the first move's cost is no worse than the binary rounding of it (the relaxation bound)
    P = c.problem
    Ub = np.round(U)
    assert P.cost(U, x) <= P.cost(Ub, x) + 1e-9
    with pytest.raises(SettingsError, match="modulation"):
        ControllerSpec.from_dict({"type": "continuous-mpc", "modulation": "schmitt"})
