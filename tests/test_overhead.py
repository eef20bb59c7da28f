"""The MPC's hot path computes the same bits as the plain formulas it replaced.

The control step avoids temporaries and NumPy calls where a few floats do (see
``benchmarks/step_time.py``), and must not move a single number of a run: every shortcut is
compared here, byte for byte, with the plain formula on random and edge-case inputs
(``benchmarks/bit_identity.py`` compares whole closed loops between two versions of the
code).
"""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_damping.controllers.base import ValveCommand, check_state
from cdpr_damping.controllers.mpc import MPCController, ontime_command
from cdpr_damping.errors import SettingsError
from cdpr_damping.linear import linearize
from cdpr_damping.solvers import make_solver
from cdpr_damping.solvers._bnb.options import STATS_DTYPE, new_stats, stats_dict
from cdpr_damping.solvers._common import (
    objective,
    objective_semicontinuous,
    project_semicontinuous,
)

from .conftest import DX0_PLANAR


def same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _ontime_reference(v, Ts, parity, delta, cont):
    """The vectorised placement the per-valve loop replaced: a partial pulse ``v Ts - delta``
    long unless it is start-aligned and continues an opening (``cont``), a full one the
    period from ``delta`` (``0`` when it continues)."""
    v = np.asarray(v, dtype=float)
    odd = parity % 2 == 1
    tau = np.where(v > 0.0, np.clip(np.where(cont & odd, v * Ts, v * Ts - delta), 0.0, Ts),
                   0.0)
    on = tau > 0.0
    if not odd:
        op, cl = np.where(on, Ts - tau, 0.0), np.where(on, Ts, 0.0)
    else:
        op, cl = np.zeros_like(tau), tau
    full = v >= 1.0
    op = np.where(full, np.where(cont, 0.0, np.clip(delta, 0.0, Ts)), op)
    cl = np.where(full, Ts, cl)
    return op, cl


def test_ontime_command_is_the_vectorised_formula():
    rng = np.random.default_rng(0)
    Ts = 0.01
    for trial in range(400):
        n = int(rng.integers(1, 9))
        v = rng.uniform(-0.2, 1.3, n)
        v[rng.random(n) < 0.3] = 0.0
        v[rng.random(n) < 0.2] = 1.0
        cont = rng.random(n) < 0.5
        delta = float(rng.choice([0.0, 5e-4, -5e-4, 0.003]))
        if trial % 7 == 0:
            v[0] = delta / Ts  # a commanded pulse of exactly zero length
        for parity in (0, 1, 2, 3):
            cmd = ontime_command(v, Ts, parity, {"k": 1.0}, delta, cont)
            ref_open, ref_close = _ontime_reference(v, Ts, parity, delta, cont)
            assert isinstance(cmd, ValveCommand) and cmd.info == {"k": 1.0}
            assert same_bits(cmd.open_at, ref_open) and same_bits(cmd.close_at, ref_close)
        cmd = ontime_command(v, Ts, 0, None, delta)  # nothing open before: none continues
        assert same_bits(cmd.open_at, _ontime_reference(v, Ts, 0, delta, np.zeros(n, bool))[0])


def test_objectives_are_the_index_formulas():
    rng = np.random.default_rng(1)
    for _ in range(200):
        n = int(rng.integers(1, 200))
        A = rng.normal(size=(n, max(1, n // 4))) * 10.0 ** rng.uniform(-3, 6)
        H = A @ A.T
        f = rng.normal(size=n) * 1e3
        x = (rng.random(n) < rng.uniform(0.0, 1.0)).astype(float)
        idx = np.flatnonzero(x >= 0.5)
        ref = 0.0 if idx.size == 0 else float(0.5 * H[np.ix_(idx, idx)].sum() + f[idx].sum())
        assert same_bits(objective(H, f, x), ref)
        xs = np.where(x > 0.0, rng.uniform(0.1, 1.0, n), 0.0)
        on_cost = rng.uniform(0.0, 2.0, n)
        idx = np.flatnonzero(xs)
        xi = xs[idx]
        ref = 0.0 if idx.size == 0 else (
            float(0.5 * xi @ (H[np.ix_(idx, idx)] @ xi) + f[idx] @ xi) + float(on_cost[idx].sum()))
        assert same_bits(objective_semicontinuous(H, f, xs, on_cost), ref)


def test_projection_is_the_clip_formula():
    rng = np.random.default_rng(2)
    for _ in range(300):
        n = int(rng.integers(1, 40))
        lo = rng.uniform(0.01, 1.0, n)
        hi = lo + rng.uniform(0.0, 1.0, n) * (rng.random(n) < 0.8)
        x = rng.normal(size=n) * rng.choice([0.1, 1.0, 10.0])
        x[rng.random(n) < 0.2] = 0.0
        x[rng.random(n) < 0.1] = -0.0
        x[rng.random(n) < 0.1] = np.inf
        ref = np.where(x < 0.5 * lo, 0.0, np.clip(x, lo, hi))
        assert same_bits(project_semicontinuous(x, lo, hi), ref)


def test_stats_dict_is_the_field_by_field_conversion():
    rng = np.random.default_rng(3)
    stats = new_stats()
    for name in STATS_DTYPE.names:
        kind = STATS_DTYPE[name].kind
        stats[0][name] = rng.integers(-9, 10**6) if kind == "i" else rng.normal() * 1e4
    got = stats_dict(stats)
    ref = {name: int(stats[0][name]) if STATS_DTYPE[name].kind == "i" else float(stats[0][name])
           for name in STATS_DTYPE.names if name not in ("last_iter_time", "last_iter_work")}
    assert list(got) == list(ref) and got == ref
    assert all(type(got[k]) is type(ref[k]) for k in ref)


def test_check_state_common_case_and_errors():
    x = np.r_[DX0_PLANAR, np.zeros(3)]
    assert check_state(x, 3, 0.0) is x  # no copy, as np.asarray
    np.testing.assert_array_equal(check_state(list(x), 3, 0), x)  # lists and int times too
    for bad, t, field in ((np.r_[x[:5], np.nan], 0.0, "state[5]"), (x[:5], 0.0, "state"),
                          (x, np.inf, "t"), (x, float("nan"), "t")):
        with pytest.raises(SettingsError, match=field.replace("[", r"\[")):
            check_state(bad, 3, t)


@pytest.mark.parametrize("fields", [{}, {"switch_penalty": 0.5},
                                    {"input": "on-time", "switch_penalty": 0.5}])
def test_mpc_steps_are_the_plain_formulas(planar, fields):
    """A few closed-loop steps: the controller's linear term, warm start and plan are those
    of the plain formulas driven through a second solver's public ``solve``."""
    N = 8
    ctrl = MPCController(N=N, time_limit=None, work_limit=1e-3, **fields)
    ctrl.reset(planar, linearize(planar), 0.01)
    p = ctrl.problem
    twin = make_solver("bnb", p.H, block_size=4, **(
        {"lower": ctrl.on_box[0], "upper": ctrl.on_box[1], "on_cost": 1.0}
        if "input" in fields else {}))
    rng = np.random.default_rng(4)
    plan, u_prev = np.zeros(4 * N), np.zeros(4)
    for k in range(6):
        state = np.r_[rng.uniform(-0.02, 0.02, 3), rng.uniform(-0.05, 0.05, 3)]
        f = p.F @ state + p.f_const
        if p.w_s:
            f = f + p.S_prev @ u_prev
        assert same_bits(p.linear_term(state, u_prev), f)
        warm = np.concatenate([plan[4:], np.zeros(4)])
        ref = twin.solve(f, warm_start=warm, work_limit=1e-3)
        ctrl.step(0.01 * k, state)
        sol = ctrl.last_solution
        assert same_bits(sol.x, ref.x) and same_bits(sol.objective, ref.objective)
        assert sol.status == ref.status and sol.nodes == ref.nodes
        plan, u_prev = ref.x, ref.x[:4]
