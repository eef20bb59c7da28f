"""MIQP-based MPC allocation (paper Sec. 3.2 and 4.2, eq. 25-27 and 32-33).

The discrete linear model ``x[k+1] = Ad x[k] + Bd u[k]`` (zero-order hold at Ts) predicts the
state over the horizon N for a plan ``U = [u_0; ...; u_{N-1}]`` of binary valve commands
(time-step-major: ``U[k n_a + i]`` is valve i at step k). The cost (eq. 32)::

    J(U) = sum_{k=0}^{N-1} ( y_k' Q y_k + u_k' R u_k ) + x_N' P x_N,   y_k = C x_k,
    R = r I,  P = diag(Q, 0)  (eq. 33)

is condensed into the binary quadratic program (:func:`condense`)::

    J(U) = 1/2 U' H U + (F x_0)' U + x_0' G x_0,       U in {0, 1}^(N n_a)

with ``H`` constant (built once in :meth:`MPCController.reset`) and only the linear term moving
with the measured state. Every sample the controller solves it with a backend of
:mod:`cdpr_damping.solvers`, applies the first move, and keeps the plan shifted by one step as
the warm start of the next sample. A time limit is always honoured: the solver returns its best
plan, which is applied, and the step's status says so.

Option (off by default, the paper has none): a switching penalty
``w_s sum_k ||u_k - u_{k-1}||^2`` (``u_{-1}`` the move applied last), which keeps the problem a
binary QP.

On-time input (``input = "on-time"``; ``"binary"`` is the default): each entry of ``U`` is
the on-time fraction ``v = tau / Ts`` of a pulse, ``v in {0} U [tau_min/Ts, 1]`` (a
semi-continuous QP, solved by the backends with ``SEMICONTINUOUS``: ``bnb``, ``gurobi``).
Partial pulses are placed alternately at the end (even sample count) and at the start (odd)
of their period, so a pulse that ends a period merges with one that starts the next; a full
period (``v = 1``) merges with both neighbours, so sustained firing is one opening, as the
binary MPC's. No edge at a merged boundary (:func:`ontime_command`). Partial pulses last at
most ``v_part`` (``min_off`` before a full period, :func:`ontime_bounds`); a planned ``v``
between ``v_part`` and 1 is fired as the nearer of the two (:func:`ontime_round`), so the
valves' minimum pulse and gap always hold and the driver never changes a command. The
prediction uses the chord of the exact response in ``v`` (:func:`ontime_input_matrices`):
exact for no pulse and for a full-period pulse (the binary model), linear in between;
:func:`ontime_model_error` measures it against the exact discretisation of each pulse at its
place (Van Loan, ``scipy.linalg.expm``).
The input cost is ``r (v^2 + v) / 2`` per valve and step (``r`` for a full pulse, as in the
binary QP, and between the gas ``r v`` and ``r v^2``); the switching penalty is a charge of
``2 w_s`` per planned pulse (the binary penalty of a lone pulse, its two edges), whatever its
length: the QP counts two merged pulses as two (an over-count, never an under-count), the
switch count of the run counts them as one opening.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg

from .. import _blas
from .. import settings as chk
from ..errors import SettingsError
from ..linear import LinearModel, linearize, zoh_pair
from ..settings import Settings
from ..solvers import STATUS_CODES, Solution, known_solvers, make_solver
from .base import ValveCommand, check_state

if TYPE_CHECKING:  # pragma: no cover
    from ..robot import Robot

__all__ = ["INPUTS", "CondensedMPC", "MPCController", "MPCSettings", "condense",
           "ontime_bounds", "ontime_command", "ontime_model_error", "ontime_response",
           "ontime_round",
           "moves_in_flight", "prediction_matrices"]

#: Reference weights (the paper's Table 2 converted to SI, docs/reference.md).
Q_REF = (1e7, 4e7, 1e7)  # per m^2, m^2, rad^2
R_REF = 0.1
TERMINALS: tuple[str, ...] = ("paper", "free-response")
#: Input models: whole-period valve states, or an on-time per valve and step.
INPUTS: tuple[str, ...] = ("binary", "on-time")
#: Largest condensed problem the MPC builds (bytes of its dense matrices, about 2 GiB).
MAX_PROBLEM_BYTES = 2 * 1024**3
#: Most binaries for which the 5 ms deadline has been measured to give good plans (the
#: spatial robot's 8 valves x 40 steps); beyond it a warning says the deadline cannot hold.
MAX_REALTIME_BINARIES = 320
#: Largest weight accepted in Q and r (beyond it the cost loses every digit of precision).
MAX_WEIGHT = 1e15


@dataclass(frozen=True, eq=False)
class MPCSettings(Settings):
    """Settings of the MIQP-based MPC allocation (paper Sec. 3.2 and 4.2), SI units.

    Parameters
    ----------
    Q : sequence of float or (n, n) array
        Weight on the pose deviation (per m^2, per rad^2): the diagonal or a symmetric
        positive semidefinite matrix, not zero. Default ``diag(1e7, 4e7, 1e7)``.
    r : float
        Weight on each open valve per step (``R = r I``), > 0. Default 0.1.
    N : int
        Horizon in steps, >= 1. Default 40.
    solver : str
        Backend of :mod:`cdpr_damping.solvers` (default ``"bnb"``).
    time_limit : float or None
        Per-step solver deadline in s (wall clock); ``None`` or 0: none. Default 5 ms.
    work_limit : float or None
        Per-step deterministic work budget of the solver, in nominal seconds (the work it
        does in that time on the calibration machine, see
        :mod:`cdpr_damping.solvers`): the same plan on a loaded or an idle machine. ``None``
        or 0: none (default). With both limits, whichever comes first stops the solve.
    switch_penalty : float
        ``w_s`` of the optional switching penalty, >= 0 (default 0, as in the paper).
    cable_damping : bool
        Predict with the cable damping in the linear model (default off, as in the paper).
    terminal : {"paper", "free-response"}
        Terminal weight: ``diag(Q, 0)`` (eq. 33), or the cost-to-go of coasting with the
        cable-damped model (see :class:`MPCController`).
    solver_options : dict
        Options of the backend (checked against it when the settings are made).
    input : {"binary", "on-time"}
        Plan whole-period valve states (default, the paper) or an on-time per valve and step
        (a semi-continuous QP; backends ``bnb`` and ``gurobi``), see the module docstring.
    min_pulse : float
        Shortest on-time the on-time MPC plans, s (> 0, default 1 ms); the valves' minimum
        pulse, when longer, raises it (see :func:`ontime_bounds`).
    hold_band : float or sequence of float
        A dead band on the pose deviation (m, m, rad; one number: the same on every axis).
        When the robot left alone (its linear model with cable damping, every valve closed
        from now on, the moves already sent still acting through the valves' delay) keeps
        every axis within its band at every step of the horizon, the MPC fires nothing and
        does not solve: the two-stage controllers' dead zone, for a controller that predicts
        (:func:`in_hold_band`). 0 (the default) on any axis: never (the paper's MPC).
    """

    Q: Any = Q_REF
    r: float = R_REF
    N: int = 40
    solver: str = "bnb"
    time_limit: float | None = 5e-3
    work_limit: float | None = None
    switch_penalty: float = 0.0
    cable_damping: bool = False
    terminal: str = "paper"
    solver_options: dict[str, Any] = field(default_factory=dict)
    input: str = "binary"
    min_pulse: float = 1e-3
    hold_band: Any = 0.0

    def __post_init__(self) -> None:
        Q = chk.matrix(self.Q, "Q", definite="psd", symmetric=True)
        if not np.any(Q):
            raise SettingsError("Q", "must not be zero (the MPC would never act)", Q.tolist())
        if np.abs(Q).max() > MAX_WEIGHT:
            raise SettingsError("Q", f"entries must not exceed {MAX_WEIGHT:g} (the cost would "
                                "lose every digit of precision)", np.abs(Q).max())
        tl = self.time_limit
        if tl is not None:
            tl = chk.number(tl, "time_limit", low=0.0) or None  # 0: no limit
        wl = self.work_limit
        if wl is not None:
            wl = chk.number(wl, "work_limit", low=0.0) or None
        if not isinstance(self.solver, str) or self.solver not in known_solvers:
            raise SettingsError("solver", "unknown MIQP solver; known solvers: "
                                + ", ".join(known_solvers), self.solver)
        opts = chk.table(self.solver_options, "solver_options")
        for name, value in (("Q", Q), ("r", chk.number(self.r, "r", low=0.0, low_open=True,
                                                       high=MAX_WEIGHT)),
                            ("N", chk.integer(self.N, "N", low=1)), ("time_limit", tl),
                            ("work_limit", wl),
                            ("switch_penalty", chk.number(self.switch_penalty,
                                                          "switch_penalty", low=0.0)),
                            ("cable_damping", chk.boolean(self.cable_damping,
                                                          "cable_damping")),
                            ("terminal", chk.choice(self.terminal, "terminal", TERMINALS)),
                            ("input", chk.choice(self.input, "input", INPUTS)),
                            ("min_pulse", chk.number(self.min_pulse, "min_pulse", low=0.0,
                                                     low_open=True)),
                            ("hold_band", chk.vector(self.hold_band, "hold_band", scalar=True,
                                                     low=0.0)),
                            ("solver_options", opts)):
            object.__setattr__(self, name, value)
        self._check_solver_options()

    def _check_solver_options(self) -> None:
        """Refuse options the backend does not accept, now rather than at the first sample."""
        from ..solvers import SolverNotInstalledError

        probe = {"block_size": 1, **self.solver_options}
        if self.solver == "bnb":  # check the options only: no loading of the numba kernels
            probe.setdefault("warmup", False)
        try:
            make_solver(self.solver, np.eye(2), **probe)
        except SolverNotInstalledError:
            raise
        except (TypeError, ValueError) as exc:
            raise SettingsError("solver_options", str(exc), self.solver_options) from exc
        if self.input == "on-time":
            try:
                make_solver(self.solver, np.eye(2), lower=0.5, upper=1.0, **probe)
            except ValueError as exc:
                raise SettingsError("input", f"needs a solver that handles semi-continuous "
                                    f"variables (bnb, gurobi): {exc}", self.input) from exc

    def check_robot(self, robot: Robot) -> None:
        """Refuse settings that do not fit ``robot``: size of Q, problem too large to build.

        Parameters
        ----------
        robot : Robot

        Raises
        ------
        SettingsError
        """
        from .base import check_plan_robot

        # the MPC plans with whatever the valves can do; say what they cannot
        check_plan_robot(self.Q, robot, warn="MPC")
        n = robot.n
        chk.sized(self.hold_band, n, "hold_band")
        nb = self.N * robot.n_a
        nx = 2 * n
        size = 8 * (nb * nb + 2 * (self.N + 1) * nx * nb + 2 * nb * nx)
        if size > MAX_PROBLEM_BYTES:
            raise SettingsError("N", f"a horizon of {self.N} steps makes {nb} binaries and "
                                f"{size / 1024**3:.1f} GiB of dense matrices (limit "
                                f"{MAX_PROBLEM_BYTES / 1024**3:.0f} GiB)", self.N)
        if nb > MAX_REALTIME_BINARIES and self.time_limit is not None:
            warnings.warn(f"MPC horizon N = {self.N} makes {nb} binaries: the solver will not "
                          f"come near the optimum within its {1e3 * self.time_limit:g} ms "
                          f"deadline (measured up to {MAX_REALTIME_BINARIES} binaries, see "
                          "benchmarks/miqp.py); expect a weak plan or a missed deadline",
                          UserWarning, stacklevel=2)

    @property
    def weight_matrix(self) -> np.ndarray:
        """Q as an (n, n) matrix.

        Returns
        -------
        ndarray
        """
        return np.array(self.Q)


def delayed_input_matrices(A: np.ndarray, B: np.ndarray, Ts: float, delay: float = 0.0
                           ) -> tuple[np.ndarray, list[np.ndarray]]:
    """Zero-order-hold model of a plant whose input acts ``delay`` seconds late.

    With ``delay = m Ts + d`` (``0 <= d < Ts``) the move ``u_k`` commanded for the period
    ``[k Ts, (k+1) Ts)`` acts on ``[k Ts + delay, (k+1) Ts + delay)``, so

    ``x[k+1] = Ad x[k] + B_m u[k-m] + B_{m+1} u[k-m-1]``,
    ``B_m = int_0^{Ts-d} e^{A s} ds B``, ``B_{m+1} = e^{A (Ts-d)} int_0^d e^{A s} ds B``.

    Parameters
    ----------
    A, B : ndarray
        Continuous model, shapes (nx, nx) and (nx, n_a).
    Ts : float
        Period, s.
    delay : float
        Input delay, s (>= 0).

    Returns
    -------
    Ad : ndarray, shape (nx, nx)
    Bs : list of ndarray
        ``Bs[j]`` multiplies ``u[k-j]`` (length 1 for no delay: ``[Bd]``).
    """
    nx, nu = B.shape

    def pair(h: float) -> tuple[np.ndarray, np.ndarray]:
        return zoh_pair(A, B, h)

    m = int(np.floor(delay / Ts + 1e-9))
    d = max(0.0, delay - m * Ts)
    if d < 1e-12:
        d = 0.0
    Ad, Bd = pair(Ts)
    Bs = [np.zeros((nx, nu)) for _ in range(m)]
    if d == 0.0:
        return Ad, Bs + [Bd]
    E_late, B_late = pair(Ts - d)
    _, B_early = pair(d)
    return Ad, Bs + [B_late, E_late @ B_early]


def _van_loan(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e^{A h}, int_0^h e^{A s} ds B)`` (:func:`cdpr_damping.linear.zoh_pair`)."""
    return zoh_pair(A, B, h)


def ontime_response(A: np.ndarray, B: np.ndarray, Ts: float, a: float, b: float
                    ) -> list[np.ndarray]:
    """Exact effect of a unit input held on ``[a, b)`` (s after the start of period 0).

    Parameters
    ----------
    A, B : ndarray
        Continuous model, shapes (nx, nx) and (nx, n_a).
    Ts : float
        Period, s.
    a, b : float
        The interval, ``0 <= a <= b`` (``b`` may lie in a later period).

    Returns
    -------
    list of ndarray, shape (nx, n_a)
        ``Bs[j]``: what the input adds to ``x[j+1]`` through ``x[j+1] = Ad x[j] + Bs[j]``
        (the part of the interval inside period ``j``, carried to its end):
        ``int_{[a,b) & [j Ts, (j+1) Ts)} e^{A((j+1) Ts - s)} ds B``.
    """
    nx, nu = B.shape
    out = []
    j = 0
    while j * Ts < b - 1e-15 or j == 0:
        p, q = max(a, j * Ts), min(b, (j + 1) * Ts)
        if q > p:
            E, G = _van_loan(A, B, q - p)
            E_rest, _ = _van_loan(A, B, (j + 1) * Ts - q)
            out.append(E_rest @ G)
        else:
            out.append(np.zeros((nx, nu)))
        j += 1
    return out


def ontime_bounds(Ts: float, min_pulse: float, min_on: float = 0.0, min_off: float = 0.0,
                  delay_open: float = 0.0, delay_close: float = 0.0) -> tuple[float, float]:
    """The on-time fractions ``v = tau / Ts`` a valve can fire in a period: a *partial*
    pulse in ``[v_min, v_part]`` or the *full* period ``v = 1`` (the plan's box is
    ``[v_min, 1]``; :func:`ontime_round` applies a planned ``v`` in ``(v_part, 1)`` as the
    nearer of the two).

    ``v`` is the *physical* on-time: a pulse that opens the valve is commanded ``Delta =
    delay_close - delay_open`` shorter (:func:`ontime_command`), so ``tau_min = max(min_on,
    min_pulse, min_pulse + Delta)`` (the physical pulse lasts at least ``min_on`` and
    ``min_pulse``, the commanded one at least ``min_pulse``). ``v_part = 1 - (min_off +
    max(0, -Delta)) / Ts``: the gap between a partial pulse and a pulse in the neighbouring
    period that does not merge with it (a start-aligned pulse and the next period's
    end-aligned or full one, a full one and the next end-aligned one) is then at least
    ``min_off``, and the command fits in its period. Full pulses in consecutive periods, and
    an end-aligned pulse with the next period's start-aligned or full one, merge: no gap.

    Parameters
    ----------
    Ts : float
        Period, s.
    min_pulse : float
        Shortest on-time planned, s.
    min_on, min_off : float
        The valves' shortest physical pulse and gap, s.
    delay_open, delay_close : float
        Effective delays of the edges, s.

    Returns
    -------
    (v_min, v_part) : tuple of float
        Dimensionless.

    Raises
    ------
    SettingsError
        When no partial pulse fits (``tau_min > v_part Ts``).
    """
    delta = delay_close - delay_open
    tau_min = max(min_on, min_pulse, min_pulse + delta)
    v_lo, v_part = tau_min / Ts, 1.0 - (min_off + max(0.0, -delta)) / Ts
    if not 0.0 < v_lo <= v_part:
        raise SettingsError("min_pulse", f"the on-time MPC needs tau_min = {tau_min:g} s <= "
                            f"Ts - min_off - max(0, delay_open - delay_close) = "
                            f"{Ts * v_part:g} s", min_pulse)
    return v_lo, v_part


def ontime_round(v: np.ndarray, v_part: float) -> np.ndarray:
    """The on-times applied for planned ones ``v``: a ``v`` in ``(v_part, 1)`` (between the
    longest partial pulse and the full period, see :func:`ontime_bounds`) becomes the nearer
    of ``v_part`` and 1; anything else is kept.

    Parameters
    ----------
    v : ndarray
        Planned on-time fractions.
    v_part : float
        Longest partial pulse, fraction of the period.

    Returns
    -------
    ndarray
        The same shape as ``v``.
    """
    v = np.asarray(v, dtype=float)
    if v_part >= 1.0:
        return v
    between = (v > v_part) & (v < 1.0)
    return np.where(between, np.where(v >= 0.5 * (1.0 + v_part), 1.0, v_part), v)


def ontime_command(v: np.ndarray, Ts: float, parity: int, info: dict[str, float] | None = None,
                   delta: float = 0.0, open_at_start: np.ndarray | None = None) -> ValveCommand:
    """The valve command of on-time fractions ``v``: a partial pulse end-aligned on even
    ``parity`` (``[Ts - tau, Ts)``), start-aligned on odd (``[0, tau)``), a full one
    (``v >= 1``) the whole period.

    A pulse that opens the valve is commanded ``delta = delay_close - delay_open`` shorter
    than its physical on-time ``v Ts`` (the delays lengthen it by ``delta``): ``tau = v Ts -
    delta``, and a full one ``[delta, Ts)`` (``[0, Ts)`` when ``delta < 0``: it cannot start
    before its period, and is ``|delta|`` short). A pulse that continues an opening (the
    valve was left open at the end of the last period, ``open_at_start``: a start-aligned or
    a full pulse after an end-aligned or a full one) is not trimmed again, so a merged
    opening lasts the sum of its parts. The valves' edges keep ``min_on`` and ``min_off``
    (:func:`ontime_bounds`) when their delays are the effective ones, i.e. with equal rise
    and fall times (a ramp that rises slower than it falls shifts the effective opening by
    half the difference, and the driver may then stretch a gap by that much). No edge at a
    merged boundary (:func:`cdpr_damping.valves.command_edges`).

    Parameters
    ----------
    v : ndarray, shape (n_a,)
        On-time fractions (0: closed).
    Ts : float
        Period, s.
    parity : int
        Sample count modulo 2.
    info : dict, optional
        Diagnostics.
    delta : float
        ``delay_close - delay_open``, s (default 0).
    open_at_start : ndarray of bool, shape (n_a,), optional
        Valves the last command left open at the end of its period (default none).

    Returns
    -------
    ValveCommand
    """
    v = np.asarray(v, dtype=float)
    # per valve, in Python floats (a few valves: a dozen small NumPy calls cost more)
    end_aligned = parity % 2 == 0
    cont = ([False] * v.size if open_at_start is None
            else np.asarray(open_at_start, dtype=bool).reshape(-1).tolist())
    open_at, close_at = [], []
    for vi, ci in zip(v.reshape(-1).tolist(), cont, strict=True):
        if vi >= 1.0:  # the full period: the valve stays open across both boundaries
            open_at.append(0.0 if ci else min(max(delta, 0.0), Ts))
            close_at.append(Ts)
            continue
        tau = (vi * Ts if ci and not end_aligned else vi * Ts - delta) if vi > 0.0 else 0.0
        tau = min(max(tau, 0.0), Ts)
        if tau > 0.0:
            open_at.append(Ts - tau if end_aligned else 0.0)
            close_at.append(Ts if end_aligned else tau)
        else:
            open_at.append(0.0)
            close_at.append(0.0)
    return ValveCommand(np.array(open_at).reshape(v.shape), np.array(close_at).reshape(v.shape),
                        info or {})


def ontime_model_error(A: np.ndarray, B: np.ndarray, Ts: float, N: int,
                       Q: np.ndarray | None = None, delay_open: float = 0.0,
                       delay_close: float = 0.0, fractions: np.ndarray | None = None
                       ) -> dict[str, float]:
    """Error of the on-time MPC's prediction (the chord in ``v``) against the exact response.

    For each valve, alignment (end, start) and fraction ``v``, the pose trajectory over
    ``N + 2`` periods after one pulse, exact (:func:`ontime_response` of the physical pulse,
    the delays applied to its edges) and predicted (``v`` times the model's full-period
    response, the mean delay, :func:`delayed_input_matrices`), in the cost's norm
    ``sqrt(sum_k y_k'Q y_k)``.

    Parameters
    ----------
    A, B : ndarray
        Continuous model (B per valve, N per valve).
    Ts : float
        Period, s.
    N : int
        Horizon, steps.
    Q : ndarray, optional
        Pose weight (default identity).
    delay_open, delay_close : float
        Edge delays, s.
    fractions : ndarray, optional
        Fractions tried (default 0.05, 0.10, ..., 1).

    Returns
    -------
    dict
        ``"vs_full"``: largest error relative to the full pulse's response;
        ``"vs_own"``: largest error relative to the exact response of the pulse itself;
        ``"at_fraction"``: the fraction where ``vs_own`` is largest (dimensionless).
    """
    nx, nu = B.shape
    n = nx // 2
    Qm = np.eye(n) if Q is None else np.asarray(Q, dtype=float)
    Lq = np.linalg.cholesky(Qm + 1e-300 * np.eye(n))
    fr = np.linspace(0.05, 1.0, 20) if fractions is None else np.asarray(fractions)
    Ad, Bs_model = delayed_input_matrices(A, B, Ts, 0.5 * (delay_open + delay_close))
    K = N + 2

    def traj(Bs: list[np.ndarray]) -> np.ndarray:
        x = np.zeros((nx, nu))
        out = []
        for k in range(K):
            x = Ad @ x + (Bs[k] if k < len(Bs) else 0.0)
            out.append(Lq.T @ x[:n])
        return np.array(out)  # (K, n, nu)

    full = traj(Bs_model)
    nrm = lambda Y: np.sqrt(np.sum(Y ** 2, axis=(0, 1)))  # noqa: E731  (per valve)
    full_n = nrm(full)
    worst_full = worst_own = 0.0
    at = 1.0
    for v in fr:
        tau = v * Ts
        tau_cmd = tau - (delay_close - delay_open)
        for a, b in ((Ts - tau_cmd, Ts), (0.0, tau_cmd)):
            pa, pb = a + delay_open, b + delay_close  # physical edges
            exact = traj(ontime_response(A, B, Ts, pa, max(pa, pb)))
            err = nrm(exact - v * full)
            worst_full = max(worst_full, float(np.max(err / full_n)))
            own = float(np.max(err / np.maximum(nrm(exact), 1e-300)))
            if own > worst_own:
                worst_own, at = own, float(v)
    return {"vs_full": worst_full, "vs_own": worst_own, "at_fraction": at}


def prediction_matrices(Ad: np.ndarray, Bd: np.ndarray | list[np.ndarray], N: int
                        ) -> tuple[np.ndarray, ...]:
    """Stacked predictions ``X = Phi x_0 + Gamma U (+ Gamma_past U_past)``.

    Parameters
    ----------
    Ad : ndarray, shape (nx, nx)
    Bd : ndarray or list of ndarray
        ``Bd`` (``x[k+1] = Ad x[k] + Bd u[k]``), or the list ``Bs`` of
        :func:`delayed_input_matrices` (``x[k+1] = Ad x[k] + sum_j Bs[j] u[k-j]``).
    N : int
        Horizon.

    Returns
    -------
    Phi : ndarray, shape ((N+1) nx, nx)
    Gamma : ndarray, shape ((N+1) nx, N nu)
    Gamma_past : ndarray, shape ((N+1) nx, p nu)
        Only when ``Bd`` is a list: the effect of the moves already applied,
        ``U_past = [u_{-p}; ...; u_{-1}]`` with ``p = len(Bs) - 1``.
    """
    listed = isinstance(Bd, list | tuple)
    Bs = list(Bd) if listed else [Bd]
    nx, nu = Bs[0].shape
    p = len(Bs) - 1
    Phi = np.empty(((N + 1) * nx, nx))
    Phi[:nx] = np.eye(nx)
    powers = [np.eye(nx)]
    for k in range(1, N + 1):
        Phi[k * nx:(k + 1) * nx] = Ad @ Phi[(k - 1) * nx:k * nx]
        powers.append(Ad @ powers[-1])
    # x_k = Ad^k x0 + sum_{l<k} Ad^(k-1-l) sum_j Bs[j] w_{l-j}, w = [u_{-p} .. u_{N-1}]
    blocks = {}  # (lag = k-1-l, j) products, shared along the Toeplitz structure
    full = np.zeros(((N + 1) * nx, (N + p) * nu))
    for k in range(1, N + 1):
        for l in range(k):
            for j, Bj in enumerate(Bs):
                if not np.any(Bj):
                    continue
                q = l - j + p
                key = (k - 1 - l, j)
                if key not in blocks:
                    blocks[key] = powers[k - 1 - l] @ Bj
                full[k * nx:(k + 1) * nx, q * nu:(q + 1) * nu] += blocks[key]
    Gamma = full[:, p * nu:]
    if not listed:
        return Phi, Gamma
    return Phi, Gamma, full[:, :p * nu]


class CondensedMPC:
    """The condensed binary QP of one MPC problem (eq. 32 -> ``1/2 U'HU + f'U + c``).

    ``f = F x0 + F_past U_past + S_prev u_prev + f_const``. Made by :func:`condense`; every
    argument is kept as the attribute of the same name.

    Parameters
    ----------
    H : ndarray, shape (N n_a, N n_a)
        Constant Hessian (cost units).
    F : ndarray, shape (N n_a, nx)
        Linear term per unit of measured state.
    G : ndarray, shape (nx, nx)
        Constant part ``x0' G x0`` of the cost (not seen by the solver).
    S_prev : ndarray, shape (N n_a, n_a)
        Linear term per unit of the previously applied move (switching penalty, else zero).
    Qx : ndarray, shape (nx, nx)
        State weight of the stages ``k < N``, ``C' Q C`` (per m^2, per rad^2).
    P : ndarray, shape (nx, nx)
        Terminal state weight on ``x_N``.
    R : ndarray, shape (n_a, n_a)
        Input weight per step (``r I``).
    N : int
        Horizon, steps.
    n_a : int
        Number of valves (binaries per step).
    w_s : float
        Switching penalty weight (0: none).
    F_past : ndarray, shape (N n_a, p n_a), optional
        Linear term per unit of the moves still acting through the input delay (default:
        none, ``p = 0``).
    f_const : ndarray, shape (N n_a,), optional
        Linear term of a known constant input, e.g. a valve stuck open (default zeros).
    """

    def __init__(self, H, F, G, S_prev, Qx, P, R, N, n_a, w_s, F_past=None, f_const=None):
        self.H, self.F, self.G, self.S_prev = H, F, G, S_prev
        self.Qx, self.P, self.R, self.N, self.n_a, self.w_s = Qx, P, R, N, n_a, w_s
        self.F_past = np.zeros((N * n_a, 0)) if F_past is None else F_past
        self.f_const = np.zeros(N * n_a) if f_const is None else f_const

    @property
    def n_past(self) -> int:
        """Number of past moves ``p`` the prediction needs (the input delay in periods)."""
        return self.F_past.shape[1] // max(self.n_a, 1)

    def linear_term(self, x0: np.ndarray, u_prev: np.ndarray | None = None,
                    u_past: np.ndarray | None = None) -> np.ndarray:
        """``f`` for the measured state ``x0`` (SI), the last move and the past moves.

        Parameters
        ----------
        x0 : ndarray, shape (nx,)
        u_prev : ndarray, shape (n_a,), optional
            Move applied last (switching penalty).
        u_past : ndarray, shape (p n_a,), optional
            ``[u_{-p}; ...; u_{-1}]`` (input delay), default zeros.

        Returns
        -------
        ndarray
        """
        f = self.F @ x0
        f += self.f_const  # in place: the same sums, fewer temporaries
        if self.w_s and u_prev is not None:
            f += self.S_prev @ u_prev
        if u_past is not None and self.F_past.size:
            f += self.F_past @ u_past
        return f

    def cost(self, U: np.ndarray, x0: np.ndarray, u_prev: np.ndarray | None = None) -> float:
        """Full cost ``J(U)`` of eq. 32 (plus the switching penalty), constants included
        (no input delay, no constant input).

        Parameters
        ----------
        U : ndarray, shape (N n_a,)
        x0 : ndarray, shape (nx,)
        u_prev : ndarray, optional

        Returns
        -------
        float
        """
        c = float(x0 @ self.G @ x0)
        if self.w_s and u_prev is not None:
            c += self.w_s * float(u_prev @ u_prev)
        return float(0.5 * U @ self.H @ U + self.linear_term(x0, u_prev) @ U) + c


def condense(Ad: np.ndarray, Bd: np.ndarray | list[np.ndarray], Q: np.ndarray,
             R: np.ndarray | float, N: int, P: np.ndarray | None = None,
             C: np.ndarray | None = None, w_s: float = 0.0,
             B_const: np.ndarray | None = None) -> CondensedMPC:
    """Condense the MPC cost of eq. 32 into a binary QP.

    Parameters
    ----------
    Ad : ndarray
        Discrete state matrix (eq. 25), shape (nx, nx).
    Bd : ndarray or list of ndarray
        Input matrix, shape (nx, n_a), or the delayed-input list of
        :func:`delayed_input_matrices`.
    Q : ndarray, shape (ny, ny) or (ny,)
        Output weight on ``y = C x`` (SI: per m^2, per rad^2).
    R : float or ndarray
        Input weight (``r`` for ``R = r I``).
    N : int
        Horizon (steps).
    P : ndarray, shape (nx, nx), optional
        Terminal weight; default ``diag(Q, 0)`` = ``C' Q C`` (eq. 33).
    C : ndarray, shape (ny, nx), optional
        Output matrix; default ``[I, 0]`` (the pose deviation).
    w_s : float
        Switching penalty weight (0: none).
    B_const : ndarray, shape (nx,), optional
        Per-step effect of a known constant input (e.g. the thrust of a valve stuck open).

    Returns
    -------
    CondensedMPC
    """
    Bs = list(Bd) if isinstance(Bd, list | tuple) else [Bd]
    nx, n_a = Bs[0].shape
    if N < 1:
        raise ValueError(f"horizon N must be >= 1, got {N}")
    Qm = np.diag(Q) if np.ndim(Q) == 1 else np.asarray(Q, dtype=float)
    ny = Qm.shape[0]
    C = np.hstack([np.eye(ny), np.zeros((ny, nx - ny))]) if C is None else np.asarray(C)
    Qx = C.T @ Qm @ C
    P = Qx if P is None else np.asarray(P, dtype=float)
    Rm = R * np.eye(n_a) if np.ndim(R) == 0 else np.asarray(R, dtype=float)
    Phi, Gamma, Gamma_past = prediction_matrices(Ad, Bs, N)
    # weights on X = [x_0 .. x_N]: Qx for k < N, P for x_N
    wX = [Qx] * N + [P]
    QG = np.vstack([wX[k] @ Gamma[k * nx:(k + 1) * nx] for k in range(N + 1)])
    QP = np.vstack([wX[k] @ Phi[k * nx:(k + 1) * nx] for k in range(N + 1)])
    H = 2.0 * (Gamma.T @ QG + np.kron(np.eye(N), Rm))
    F = 2.0 * Gamma.T @ QP
    G = Phi.T @ QP
    F_past = 2.0 * QG.T @ Gamma_past
    f_const = None
    if B_const is not None:
        f_const = 2.0 * QG.T @ constant_input_response(Ad, B_const, N)
    S_prev = np.zeros((N * n_a, n_a))
    if w_s:
        # sum_k ||u_k - u_{k-1}||^2 = U'D'DU - 2 u_prev'u_0 + |u_prev|^2
        D = np.eye(N * n_a) - np.eye(N * n_a, k=-n_a)
        H = H + 2.0 * w_s * D.T @ D
        S_prev[:n_a] = -2.0 * w_s * np.eye(n_a)
    H = 0.5 * (H + H.T)
    return CondensedMPC(H, F, G, S_prev, Qx, P, Rm, N, n_a, w_s, F_past, f_const)


def planned_inputs(Bs: list[np.ndarray], info: Any
                   ) -> tuple[list[np.ndarray], np.ndarray | None]:
    """The delayed-input matrices split by what the told valves can do: the columns of the
    valves planned (healthy, not stuck open), and the per-step effect of those stuck open (a
    constant input; ``None`` when there is none).

    Parameters
    ----------
    Bs : list of ndarray
        :func:`delayed_input_matrices`' list, every valve's column.
    info : ActuatorInfo
        The told valves.

    Returns
    -------
    Bs_free : list of ndarray
    B_const : ndarray, shape (nx,), or None
    """
    free = info.healthy & ~info.stuck_open
    stuck = info.stuck_open
    B_const = sum(Bj[:, stuck].sum(axis=1) for Bj in Bs) if stuck.any() else None
    return [Bj[:, free] for Bj in Bs], B_const


def constant_input_response(Ad: np.ndarray, B_const: np.ndarray, N: int) -> np.ndarray:
    """The stacked states ``x_0 .. x_N`` from rest under a constant input of per-step effect
    ``B_const`` (``x_k = sum_{l<k} Ad^(k-1-l) B_const``), shape ``((N+1) nx,)``."""
    nx = Ad.shape[0]
    X = np.zeros((N + 1) * nx)
    acc = np.zeros(nx)
    for k in range(1, N + 1):
        acc = Ad @ acc + B_const
        X[k * nx:(k + 1) * nx] = acc
    return X


def moves_in_flight(past: np.ndarray, move: np.ndarray) -> np.ndarray:
    """The moves still acting through the input delay once ``move`` is sent: ``past``
    (``[u_{-p}; ...; u_{-1}]``) shifted by one move, ``move`` last; empty without a delay.

    Parameters
    ----------
    past : ndarray, shape (p n,)
    move : ndarray, shape (n,)

    Returns
    -------
    ndarray, shape (p n,)
    """
    return np.concatenate([past[len(move):], move]) if past.size else past


class Coasting:
    """The free response of a discrete linear model over ``N`` steps: no new move, the moves
    already sent acting through the input delay, a known constant input (a valve stuck open).

    Parameters
    ----------
    Ad : ndarray, shape (nx, nx)
    Bs : list of ndarray
        The delayed-input matrices of :func:`delayed_input_matrices`.
    N : int
        Horizon, steps.
    B_const : ndarray, shape (nx,), optional
        Per-step effect of the constant input.
    """

    def __init__(self, Ad: np.ndarray, Bs: list[np.ndarray], N: int,
                 B_const: np.ndarray | None = None):
        self.Phi, _, self.Gamma_past = prediction_matrices(Ad, list(Bs), N)
        self.N = N
        self.X_const = None if B_const is None else constant_input_response(Ad, B_const, N)

    def states(self, x0: np.ndarray, u_past: np.ndarray | None = None) -> np.ndarray:
        """The states ``x_0 .. x_N`` from ``x0`` with the moves ``u_past`` still acting.

        Parameters
        ----------
        x0 : ndarray, shape (nx,)
        u_past : ndarray, shape (p n_a,), optional
            ``[u_{-p}; ...; u_{-1}]``, default zeros.

        Returns
        -------
        ndarray, shape (N + 1, nx)
        """
        X = self.Phi @ np.asarray(x0, dtype=float)
        if u_past is not None and self.Gamma_past.size:
            X += self.Gamma_past @ u_past
        if self.X_const is not None:
            X += self.X_const
        return X.reshape(self.N + 1, -1)


def hold_coasting(robot: Robot, B: np.ndarray, Ts: float, info: Any, N: int) -> Coasting:
    """What an MPC's hold band tests: the coasting of the nominal robot's linear model *with*
    its cable damping (the platform left alone decays; the MPCs' own prediction leaves that
    out by default, as the paper), the valves' mean delay and those known stuck open.

    Parameters
    ----------
    robot : Robot
    B : ndarray, shape (nx, n_a)
        The continuous input matrix under the told thrusts.
    Ts : float
        Period, s.
    info : ActuatorInfo
        The told valves (delay, usable, stuck open).
    N : int
        Horizon, steps.

    Returns
    -------
    Coasting
    """
    Ad, Bs = delayed_input_matrices(linearize(robot, cable_damping=True).A, B, Ts, info.delay)
    Bs_free, B_const = planned_inputs(Bs, info)
    return Coasting(Ad, Bs_free, N, B_const)


def in_hold_band(coasting: Coasting | None, state: np.ndarray, u_past: np.ndarray,
                 band: np.ndarray) -> bool:
    """Whether an MPC holds (fires nothing, solves nothing) at ``state``: its coasting
    (:func:`hold_coasting`) keeps every axis of the pose within ``band`` at every step of the
    horizon (the ``hold_band`` setting of the MPCs).

    Parameters
    ----------
    coasting : Coasting or None
        ``None``: no band, or no valve to plan.
    state : ndarray, shape (2 n,)
        ``[dx, xdot]``, SI.
    u_past : ndarray
        The moves still acting through the input delay (``[u_{-p}; ...; u_{-1}]``).
    band : ndarray, shape (n,)
        m, m, rad (per pose axis).

    Returns
    -------
    bool
        Always false with a zero band on some axis.
    """
    if coasting is None or not np.all(band > 0):
        return False
    X = coasting.states(state, u_past)
    return bool(np.all(np.abs(X[:, : len(band)]) <= band))


class MPCController:
    """MIQP-based MPC allocation of binary thrusters (the paper's proposed controller).

    Parameters
    ----------
    settings : MPCSettings, optional
        Weights, horizon, solver; built from ``**fields`` when not given.
    name : str
        Name logged with the run (default ``"MPC"``).
    record_problems : bool
        Keep every sample's QP data in :attr:`problems` (list of dicts with ``state``,
        ``f``, ``warm_start``), e.g. to benchmark solvers on a closed-loop run's instances.
    **fields
        Fields of :class:`MPCSettings` (``Q``, ``r``, ``N``, ``solver``, ``time_limit``,
        ...), when ``settings`` is not given.

    Notes
    -----
    ``terminal="free-response"`` sets ``P = sum_k (A_c^k)' C'QC A_c^k`` with ``A_c`` the
    zero-order-hold model *with* cable damping (a discrete Lyapunov equation; it converges
    because the cables damp every mode): the cost-to-go of letting the platform coast after
    the horizon, instead of the paper's ``diag(Q, 0)``, which is blind to the velocity left.
    """

    def __init__(self, settings: MPCSettings | None = None, *, name: str = "MPC",
                 record_problems: bool = False, **fields: Any):
        if settings is None:
            settings = MPCSettings(**fields)
        elif fields:
            settings = settings.replace(**fields)
        self.settings = settings
        self.name = name
        self.problem: CondensedMPC | None = None
        self.last_solution: Solution | None = None
        self.record_problems = record_problems
        self.problems: list[dict[str, Any]] = []

    # the settings as attributes, read-only (one definition: the settings object)
    Q = property(lambda self: self.settings.weight_matrix, doc="Q, (n, n).")
    r = property(lambda self: self.settings.r, doc="Weight on an open valve per step.")
    N = property(lambda self: self.settings.N, doc="Horizon, steps.")
    solver_name = property(lambda self: self.settings.solver, doc="Backend name.")
    time_limit = property(lambda self: self.settings.time_limit, doc="Deadline per step, s.")
    switch_penalty = property(lambda self: self.settings.switch_penalty, doc="w_s.")
    cable_damping = property(lambda self: self.settings.cable_damping, doc="Damped model.")
    terminal = property(lambda self: self.settings.terminal, doc="Terminal weight kind.")
    solver_options = property(lambda self: self.settings.solver_options, doc="Backend options.")
    work_limit = property(lambda self: self.settings.work_limit, doc="Work budget per step.")

    # -- set-up -----------------------------------------------------------------------------
    def reset(self, robot: Robot, model: LinearModel | None, Ts: float) -> None:
        """Condense the QP for ``robot`` at period Ts and build the solver (once per run).

        Parameters
        ----------
        robot : Robot
            The robot the controller is told about (nominal).
        model : LinearModel or None
            Its continuous linear model (default: :func:`~cdpr_damping.linear.linearize` of
            ``robot``).
        Ts : float
            Sampling period, s.
        """
        from .base import ActuatorInfo

        self.settings.check_robot(robot)
        if model is None or not model.isctime() or (self.cable_damping
                                                    and not np.any(model.D_x)):
            model = linearize(robot, cable_damping=self.cable_damping)
        self.robot, self.model, self.Ts = robot, model, Ts
        self.n_a = robot.n_a
        self.actuators = ActuatorInfo(T_max=np.asarray(robot.T_max, float))
        self._k = 0  # samples so far (the on-time pulses' alignment alternates with it)
        self._open_end = np.zeros(self.n_a, dtype=bool)  # valves the last command left open
        self._build()
        self.problems = []
        self.n_errors = 0

    def set_actuators(self, info: Any) -> None:
        """Plan with what the controller is told of its valves: the mean delay of the thrust
        after a command, the current thrust of each valve, the valves it may use and those
        stuck open (a constant thrust in the prediction). Re-condenses when that changes.

        Parameters
        ----------
        info : ActuatorInfo
        """
        old = self.actuators
        self.actuators = info
        timing = (info.min_on, info.min_off, info.delay_open, info.delay_close)
        if (abs(info.delay - old.delay) > 1e-12
                or (self.settings.input == "on-time"
                    and timing != (old.min_on, old.min_off, old.delay_open, old.delay_close))
                or np.max(np.abs(info.T_max - old.T_max)) > 1e-9
                or np.any(info.healthy != old.healthy)
                or np.any(info.stuck_open != old.stuck_open)):
            self._build()

    def _build(self) -> None:
        """Condense the QP for the current actuator information and build the solver."""
        robot, Ts, info = self.robot, self.Ts, self.actuators
        n = robot.n
        Q = self.Q
        scale = info.T_max / np.asarray(robot.T_max, float)
        B = self.model.B * scale
        free = info.healthy & ~info.stuck_open
        self._free = np.flatnonzero(free)
        self.n_plan = len(self._free)
        Ad, Bs = delayed_input_matrices(self.model.A, B, Ts, info.delay)
        Bs_free, B_const = planned_inputs(Bs, info)
        P = None
        if self.terminal == "free-response":
            Ac = linearize(robot, cable_damping=True).c2d(Ts).A
            C = np.hstack([np.eye(n), np.zeros((n, n))])
            P = scipy.linalg.solve_discrete_lyapunov(Ac.T, C.T @ Q @ C)
        if self.n_plan == 0:
            self.problem = None
            self.solver = None
        else:
            ontime = self.settings.input == "on-time"
            # on-time: input cost r (v^2 + v) / 2 (r for a full pulse, as in the binary QP)
            r_quad = 0.5 * self.r if ontime else self.r
            # on-time: the switching penalty is a charge per pulse (below), not ||dv||^2
            w_s = 0.0 if ontime else self.switch_penalty
            with _blas.single_threaded():  # the same H (to the last bit) on every machine
                self.problem = condense(Ad, Bs_free, Q, r_quad, self.N, P=P,
                                        w_s=w_s, B_const=B_const)
            opts = {"block_size": self.n_plan, **self.solver_options}
            if ontime:
                self.problem.f_const = self.problem.f_const + 0.5 * self.r
                v_lo, self._v_part = ontime_bounds(
                    Ts, self.settings.min_pulse, info.min_on, info.min_off, info.delay_open,
                    info.delay_close)
                self.on_box = (v_lo, 1.0)  # partial pulses up to v_part, or the full period
                opts.update(lower=v_lo, upper=1.0)
                if self.switch_penalty:
                    opts["on_cost"] = 2.0 * self.switch_penalty
            self.solver = make_solver(self.solver_name, self.problem.H, **opts)
        self._plan = np.zeros(self.N * self.n_plan)
        self._u_prev = np.zeros(self.n_plan)
        self._past = np.zeros((len(Bs) - 1) * self.n_plan)
        self._hold = chk.sized(self.settings.hold_band, n, "hold_band")
        self._coast = (hold_coasting(robot, B, Ts, info, self.N)
                       if self.n_plan and np.all(self._hold > 0) else None)

    # -- one sample -------------------------------------------------------------------------
    def solve(self, state: np.ndarray) -> Solution:
        """Solve the MPC problem for the measured state, warm-started from the shifted plan.

        Parameters
        ----------
        state : ndarray, shape (2 n,)
            ``[dx, xdot]``, SI.

        Returns
        -------
        Solution
        """
        if self.problem is None:
            raise RuntimeError("call reset(robot, model, Ts) before solving (and keep at "
                               "least one usable valve)")
        f = self.problem.linear_term(np.asarray(state, dtype=float), self._u_prev,
                                     self._past)
        b = self.n_plan
        warm = np.zeros(self._plan.shape[0])  # the plan shifted by one step, zeros last
        warm[:-b] = self._plan[b:]
        if self.record_problems:
            self.problems.append({"state": np.array(state, dtype=float), "f": f,
                                  "warm_start": warm})
        c0 = time.thread_time()  # CPU time of this thread: what the budget costs here
        try:
            sol = self.solver.solve(f, time_limit=self.time_limit, warm_start=warm,
                                    work_limit=self.settings.work_limit)
            self.last_cpu_time = time.thread_time() - c0
        except Exception as exc:  # never crash the control loop: fall back to the warm start
            self.n_errors += 1
            if self.n_errors == 1:
                warnings.warn(f"MPC {self.name!r}: solver {self.solver_name!r} failed "
                              f"({type(exc).__name__}: {exc}); applying the shifted plan "
                              "instead (status 'error'); later failures are only counted",
                              RuntimeWarning, stacklevel=2)
            H = self.problem.H
            obj = float(0.5 * warm @ H @ warm + f @ warm)
            sol = Solution(x=warm, objective=obj, bound=-np.inf, status="error",
                           solve_time=float("nan"), nodes=0, solver=self.solver_name,
                           info={"error": f"{type(exc).__name__}: {exc}"})
        return sol

    def holds(self, state: np.ndarray) -> bool:
        """Whether the MPC fires nothing in the coming period without solving: the robot's
        coasting (:func:`hold_coasting`: its linear model with cable damping, the moves
        already sent included) keeps every axis of the pose within ``hold_band`` over the
        horizon.

        Parameters
        ----------
        state : ndarray, shape (2 n,)
            ``[dx, xdot]``, SI.

        Returns
        -------
        bool
            Always false with a zero band on some axis (the default) or no valve to plan.
        """
        return in_hold_band(self._coast, state, self._past, self._hold)

    def step(self, t: float, state: np.ndarray) -> ValveCommand:
        """Solve, apply the first move of the plan for the coming period (or hold:
        :meth:`holds`).

        Parameters
        ----------
        t : float
            Sample time, s.
        state : ndarray, shape (2 n,)
            ``[dx, xdot]``, SI.

        Returns
        -------
        ValveCommand
        """
        state = check_state(state, self.robot.n, t)
        t0 = time.perf_counter()
        u0 = np.zeros(self.n_a)  # failed and stuck valves are commanded closed
        parity = self._k
        self._k += 1
        if self.problem is None:  # no valve left to plan with
            self._open_end[:] = False  # every valve commanded closed
            return ValveCommand.from_states(u0, self.Ts, {"status": float(
                STATUS_CODES["error"])})
        self.last_cpu_time = float("nan")
        info: dict[str, float]
        if self.holds(state):  # no solve: the steps' solver keys are NaN (none)
            self._plan = np.zeros_like(self._plan)
            move = self._plan[: self.n_plan]
            info = {"hold": 1.0}
        else:
            sol = self.solve(state)
            self._plan = np.asarray(sol.x, dtype=float)
            move = self._plan[: self.n_plan]
            if self.settings.input == "on-time":  # what is fired (and predicted from now on)
                move = ontime_round(move, self._v_part)
            self.last_solution = sol
            info = {
                "objective": sol.objective,
                "bound": sol.bound,
                "gap": sol.gap,
                "status": float(STATUS_CODES.get(sol.status, STATUS_CODES["error"])),
                "solve_time": sol.solve_time,
                "solve_cpu": self.last_cpu_time,
                "work": float(sol.info.get("work", np.nan)),
                "nodes": float(sol.nodes),
            }
            if self._coast is not None:
                info["hold"] = 0.0
        u0[self._free] = move
        self._u_prev = move
        self._past = moves_in_flight(self._past, move)
        info["step_time"] = time.perf_counter() - t0
        if self.settings.input == "on-time":
            a = self.actuators
            cmd = ontime_command(u0, self.Ts, parity, info, a.delay_close - a.delay_open,
                                 self._open_end)
            self._open_end = (cmd.close_at >= self.Ts) & (cmd.close_at > cmd.open_at)
            return cmd
        return ValveCommand.from_states(u0, self.Ts, info)
