"""Performance metrics of one run, as in the paper's Table 3 (``docs/reference.md``, *Metrics*).

- ``N_s``: number of valve state changes (0->1 and 1->0), summed over all thrusters, on [0, T].
- ``T_d`` per axis: earliest time after which ``|dx_j|`` stays within ``tol_j`` until the end.
- gas: ``sum_i int u_i dt`` in thruster-seconds, and the impulse ``T_max`` times that in N s.
  With a tank, open-valve time counts as gas until the tank counts as empty
  (:func:`gas_supply_end`): an open valve of an empty tank gives no usable gas.
- improvement per axis: ``100 (1 - RMS(dx_j closed loop) / RMS(dx_j open loop))`` in %,
  *undefined* (NaN, JSON ``null``) when the open loop's RMS is below :data:`RMS_FLOOR` times
  the axis's settling band (0.1 mm, 0.5 mrad by default): there was nothing to damp, and the
  ratio of two noise levels is meaningless (``compare --dx0 0 0 0`` once printed -7.7e15 %).
- damping versus holding (:class:`Effort`, :func:`effort`): the run is cut at the instant the
  platform settles (every axis inside its band until the end). Before it: the *damping cost*
  (gas, impulse and switches); after it: the *holding cost* (the same per second, and the
  valve cycles per hour of the busiest valve against a datasheet life), with the tank
  endurance it implies (minutes of holding, disturbances per tank). The worst-axis damping
  time is measured from the disturbance (the last kick's start, else t = 0).

Solver status codes (diagnostics key ``"status"``) follow
:data:`~cdpr_damping.solvers.STATUS_CODES`; only code 0 (optimal) counts as *certified*.

JSON conventions of :meth:`Metrics.to_dict` (strict JSON, no ``Infinity`` or ``NaN``):

- ``T_d`` is a list of floats in s, with ``null`` for an axis that never settles; the parallel
  list ``T_d_settled`` of booleans says which, and ``T`` (s) gives the "> T" bound.
- ``improvement`` is ``null`` for the open-loop reference itself (else a list of % per axis).
- solver statistics are ``null`` when the log has no solver diagnostics.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cdpr_damping.runlog import RunLog, SolverReport

__all__ = [
    "SETTLING_BAND", "DEFAULT_TOL_PLANAR", "DEFAULT_TOL_SPATIAL", "default_tol", "Metrics",
    "evaluate",
    "switch_counts", "switch_count", "gas", "gas_supply_end", "impulse", "damping_time",
    "damping_times",
    "rms", "rms_improvement", "solver_statistics", "estimation_statistics", "tank_statistics",
    "fault_statistics", "Effort", "effort", "window_usage", "VALVE_LIFE_CYCLES", "HOLD_MIN",
    "RMS_FLOOR",
    "true_state_at",
]  # fmt: skip


#: The paper's settling band (T_d): 1 mm on a position, 5 mrad on an angle.
SETTLING_BAND: dict[str, float] = {"position": 1e-3, "angle": 5e-3}


#: The RMS improvement is undefined (NaN) on an axis whose open-loop RMS is below this
#: fraction of its settling band (the paper's band: 0.1 mm and 0.5 mrad, the order of the
#: sensor noise of a motion-capture system).
RMS_FLOOR = 0.1
#: A solenoid valve's rated life when none is given, cycles (open + close): 10 million, the
#: order of magnitude of cold-gas thruster valve datasheets; pass your valve's.
VALVE_LIFE_CYCLES = 1.0e7
#: Shortest settled stretch of a run on which a holding cost is measured, s (shorter: NaN).
HOLD_MIN = 0.5


def default_tol(axes: int | Sequence[bool]) -> tuple[float, ...]:
    """The paper's settling bands per pose axis, m and rad.

    Parameters
    ----------
    axes : int or sequence of bool
        Which axes are angles (e.g. ``robot.angle_axes``), or the pose dimension n = 3
        (planar) or 6 (spatial).

    Returns
    -------
    tuple of float
    """
    if isinstance(axes, int | np.integer):
        from .robot import DIMENSIONS

        dims = {nn: dd for nn, dd in DIMENSIONS.values()}
        if axes not in dims:
            raise ValueError(f"no default settling bands for n = {axes}; pass tol")
        axes = [j >= dims[axes] for j in range(axes)]
    return tuple(SETTLING_BAND["angle" if a else "position"] for a in axes)


#: Settling bands of the planar pose (y, z, theta) and of the spatial one.
DEFAULT_TOL_PLANAR: tuple[float, ...] = default_tol(3)
DEFAULT_TOL_SPATIAL: tuple[float, ...] = default_tol(6)


def _check_valves(valve_times: np.ndarray, valve_states: np.ndarray) -> tuple[np.ndarray, ...]:
    times = np.asarray(valve_times, dtype=float)
    states = np.asarray(valve_states)
    if states.ndim == 2 and len(states) == 0 and times.size <= 1:  # a run with no commands
        times = np.zeros(1)
    if states.ndim != 2 or times.ndim != 1 or len(times) != len(states) + 1:
        raise ValueError(
            f"need valve_times (M+1,), valve_states (M, n_a): {times.shape}, {states.shape}"
        )
    if np.any(np.diff(times) < 0):
        raise ValueError("valve_times must be non-decreasing")
    if not np.isin(states, (0, 1)).all():
        raise ValueError("valve_states must hold only 0 (closed) and 1 (open)")
    return times, states.astype(np.int8)


def switch_counts(
    valve_times: np.ndarray, valve_states: np.ndarray, initial: Sequence[int] | None = None
) -> np.ndarray:
    """Valve state changes (0->1 and 1->0) of each thruster, counted on the breakpoints.

    Equal consecutive rows are no change; segments of zero duration are ignored (they do not
    exist in time).

    Parameters
    ----------
    valve_times : ndarray, shape (M + 1,)
        Breakpoints, s, non-decreasing.
    valve_states : ndarray, shape (M, n_a)
        Valve state (0 closed, 1 open) on ``[valve_times[j], valve_times[j+1])``.
    initial : sequence of int, shape (n_a,), optional
        State before the first breakpoint; default all closed, so a valve open on the first
        segment counts one change at t = 0.

    Returns
    -------
    ndarray of int, shape (n_a,)
        Changes of each valve.
    """
    times, states = _check_valves(valve_times, valve_states)
    states = states[np.diff(times) > 0]
    n_a = valve_states.shape[1]
    start = np.zeros(n_a, np.int8) if initial is None else np.asarray(initial, np.int8)
    if start.shape != (n_a,):
        raise ValueError(f"initial must have shape ({n_a},), got {start.shape}")
    seq = np.vstack([start[None, :], states])
    return np.count_nonzero(np.diff(seq, axis=0), axis=0)


def switch_count(
    valve_times: np.ndarray, valve_states: np.ndarray, initial: Sequence[int] | None = None
) -> int:
    """``N_s``: valve state changes summed over all thrusters (Table 3).

    Parameters
    ----------
    valve_times : ndarray, shape (M + 1,)
        Breakpoints, s, non-decreasing.
    valve_states : ndarray, shape (M, n_a)
        Valve state (0 closed, 1 open) on each segment.
    initial : sequence of int, shape (n_a,), optional
        State before the first breakpoint (default all closed); see :func:`switch_counts`.

    Returns
    -------
    int
        Total number of changes.
    """
    return int(switch_counts(valve_times, valve_states, initial).sum())


def gas(valve_times: np.ndarray, valve_states: np.ndarray, until: float = math.inf
        ) -> tuple[float, np.ndarray]:
    """Open-valve time ``sum_i int u_i dt`` (Table 3's gas), exact from the breakpoints.

    Parameters
    ----------
    valve_times : ndarray, shape (M + 1,)
        Breakpoints, s, non-decreasing.
    valve_states : ndarray, shape (M, n_a)
        Valve state (0 closed, 1 open) on each segment.
    until : float
        Count the open time before this instant only, s (default: all of it); a run's gas
        is counted until :func:`gas_supply_end`.

    Returns
    -------
    thruster_seconds : float
        Open time summed over all thrusters, s (thruster-seconds).
    per_thruster : ndarray, shape (n_a,)
        Open time of each thruster, s.
    """
    times, states = _check_valves(valve_times, valve_states)
    per_thruster = np.diff(np.minimum(times, until)) @ states.astype(float)
    return float(per_thruster.sum()), per_thruster


def gas_supply_end(log: RunLog) -> float:
    """Until when a run's open-valve time counts as gas, s: the instant its tank counted as
    empty (its pressure fell below the empty pressure; the usable gas,
    ``TankSettings.usable_mass``, is spent), ``inf`` without a tank or when it did not
    empty. After it a valve may still open, but gives no usable gas: the open time after it
    is :func:`tank_statistics`' ``dry_open_s``, not gas.

    Parameters
    ----------
    log : RunLog

    Returns
    -------
    float
    """
    tank = log.tank
    return math.inf if tank is None or tank.empty_at is None else float(tank.empty_at)


def impulse(valve_times: np.ndarray, valve_states: np.ndarray,
            T_max: float | Sequence[float] | np.ndarray) -> float:
    """Total thrust impulse: each valve's thrust times its open time (:func:`gas`), summed.

    Parameters
    ----------
    valve_times : ndarray, shape (M + 1,)
        Breakpoints, s, non-decreasing.
    valve_states : ndarray, shape (M, n_a)
        Valve state (0 closed, 1 open) on each segment.
    T_max : float or array_like, shape (n_a,)
        Thrust of an open valve, N: one for all or one per thruster (the robot's
        ``Robot.T_max``; there is no default, a robot's thrust is its own).

    Returns
    -------
    float
        Impulse, N s.
    """
    per = gas(valve_times, valve_states)[1]
    return float(np.broadcast_to(np.asarray(T_max, float), per.shape) @ per)


def damping_time(t: np.ndarray, dx: np.ndarray, tol: float) -> float:
    """``T_d``: earliest time after which ``|dx| <= tol`` holds until the end of the run.

    The signal is taken linear between samples: if sample ``k`` is the last one outside the
    band, ``T_d`` is where the segment from ``dx[k]`` to ``dx[k+1]`` crosses the band edge
    ``sign(dx[k]) tol`` (the signed signal is interpolated, so a segment through zero is
    handled correctly). On the edge counts as inside; NaN as outside.

    Parameters
    ----------
    t : ndarray, shape (K,)
        Sample times, s.
    dx : ndarray, shape (K,)
        Deviation of one axis, m or rad.
    tol : float
        Half-width of the band, in the unit of ``dx`` (the paper: 1 mm, 5 mrad).

    Returns
    -------
    float
        Time in s: ``0.0`` if every sample is inside the band, ``math.inf`` ("> T") if the
        last sample is outside.
    """
    t = np.asarray(t, dtype=float)
    dx = np.asarray(dx, dtype=float)
    if t.ndim != 1 or dx.shape != t.shape:
        raise ValueError(f"t and dx must have the same shape (K,); got {t.shape}, {dx.shape}")
    outside = np.flatnonzero(~(np.abs(dx) <= tol))
    if outside.size == 0:
        return 0.0
    k = int(outside[-1])
    if k == len(t) - 1:
        return math.inf
    edge = math.copysign(tol, dx[k])
    s = (edge - dx[k]) / (dx[k + 1] - dx[k])
    return float(t[k] + s * (t[k + 1] - t[k]))


def damping_times(t: np.ndarray, dx: np.ndarray, tol: Sequence[float] | np.ndarray) -> np.ndarray:
    """:func:`damping_time` of each axis.

    Parameters
    ----------
    t : ndarray, shape (K,)
        Sample times, s.
    dx : ndarray, shape (K, n)
        Deviations, one column per axis (m, rad).
    tol : sequence of float, shape (n,)
        Band of each axis (m, rad).

    Returns
    -------
    ndarray, shape (n,)
        Damping times, s (``inf`` where an axis never settles).
    """
    dx = np.asarray(dx, dtype=float)
    tol = np.broadcast_to(np.asarray(tol, dtype=float), dx.shape[1:])
    return np.array([damping_time(t, dx[:, j], tol[j]) for j in range(dx.shape[1])])


def rms(t: np.ndarray, signal: np.ndarray) -> np.ndarray | float:
    """Root mean square ``sqrt(1/T int s^2 dt)`` over ``[t[0], t[-1]]``, trapezoid on the grid.

    Parameters
    ----------
    t : ndarray, shape (K,)
        Sample times, s (K >= 2).
    signal : ndarray, shape (K,) or (K, n)
        The signal, one column per axis.

    Returns
    -------
    float or ndarray, shape (n,)
        RMS in the unit of ``signal`` (a float for a 1-D signal).
    """
    t = np.asarray(t, dtype=float)
    s = np.asarray(signal, dtype=float)
    if len(t) < 2 or s.shape[0] != len(t):
        raise ValueError("rms needs at least two samples and len(signal) == len(t)")
    value = np.sqrt(np.trapezoid(s**2, t, axis=0) / (t[-1] - t[0]))
    return float(value) if np.ndim(value) == 0 else value


def rms_improvement(
    t: np.ndarray, dx_closed: np.ndarray, dx_open: np.ndarray,
    floor: Sequence[float] | float | None = None,
) -> np.ndarray | float:
    """RMS improvement ``100 (1 - RMS(dx_closed) / RMS(dx_open))`` of Table 3.

    Below ``floor`` (:data:`RMS_FLOOR` times the settling band, in :func:`evaluate`) the
    open loop's RMS leaves
    nothing to improve and the improvement is NaN (undefined), not a huge negative number.

    Parameters
    ----------
    t : ndarray, shape (K,)
        Sample times shared by both runs, s.
    dx_closed : ndarray, shape (K,) or (K, n)
        Deviations of the controlled run (m, rad).
    dx_open : ndarray, shape (K,) or (K, n)
        Deviations of the open loop (m, rad).
    floor : float or sequence of float, optional
        Per axis (m, rad): the improvement is NaN where ``RMS(dx_open) < floor`` (default:
        no floor).

    Returns
    -------
    float or ndarray, shape (n,)
        Improvement per axis, % (negative: worse than the open loop; NaN: undefined).
    """
    ref = np.asarray(rms(t, dx_open), dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        value = 100.0 * (1.0 - np.asarray(rms(t, dx_closed)) / ref)
    if floor is not None:
        value = np.where(ref < np.broadcast_to(np.asarray(floor, float), ref.shape), np.nan,
                         value)
    return float(value) if np.ndim(value) == 0 else value


def window_usage(valve_times: np.ndarray, valve_states: np.ndarray, start: float,
                 stop: float) -> tuple[np.ndarray, np.ndarray]:
    """Open time and state changes of each valve within ``[start, stop)``.

    A change is counted at the start of the segment whose state differs from the one before
    (the valves start closed, so a valve open on the first segment changes at its start);
    zero-length segments are ignored as in :func:`switch_counts`. The windows ``[0, s)`` and
    ``[s, T)`` add up to the whole run's :func:`gas` and :func:`switch_counts`.

    Parameters
    ----------
    valve_times : ndarray, shape (M + 1,)
        Breakpoints, s.
    valve_states : ndarray, shape (M, n_a)
        Valve states on each segment.
    start, stop : float
        The window, s.

    Returns
    -------
    open_time : ndarray, shape (n_a,)
        Seconds each valve is open within the window.
    changes : ndarray of int, shape (n_a,)
        State changes of each valve within the window.
    """
    times, states = _check_valves(valve_times, valve_states)
    n_a = states.shape[1]
    lo, hi = np.clip(times[:-1], start, stop), np.clip(times[1:], start, stop)
    open_time = np.clip(hi - lo, 0.0, None) @ states.astype(float)
    keep = np.diff(times) > 0
    seq = np.vstack([np.zeros((1, n_a), np.int8), states[keep]])
    at = times[:-1][keep]
    inside = (at >= start) & (at < stop)
    changes = (np.diff(seq, axis=0) != 0)[inside].sum(axis=0)
    return open_time, changes.astype(int)


@dataclass(frozen=True)
class Effort:
    """What damping a disturbance cost, and what holding the platform still costs after.

    Attributes
    ----------
    t_disturbance : float
        The disturbance's instant, s (the last kick's start; 0 without kicks).
    t_settled : float
        When every axis entered its settling band for good, s (``inf``: never).
    T_d_worst : float
        ``max(t_settled - t_disturbance, 0)``: the worst axis's damping time from the
        disturbance, s (``inf``: never settled).
    damping_gas_s : float
        Gas before ``t_settled`` (whole run if never): open-valve time while the tank
        supplied gas (:func:`gas_supply_end`), thruster-seconds.
    damping_impulse_Ns : float
        ``T_max`` times that, N s.
    damping_switches : int
        Valve state changes before ``t_settled``.
    hold_s : float
        Length of the settled part ``[t_settled, T)``, s (0 if never settled).
    hold_gas_rate : float
        Gas per second once settled, thruster-s per s, over the part of the holding while
        the tank supplied gas (NaN when that is shorter than :data:`HOLD_MIN`).
    hold_thrust_N : float
        Mean thrust spent holding, ``T_max hold_gas_rate``, N.
    hold_switch_rate : float
        Valve state changes per second once settled, 1/s (NaN as above).
    hold_cycles_per_hour : float
        Open-close cycles per hour of the busiest valve once settled (NaN as above).
    valve_life_h : float
        Hours of holding until the busiest valve reaches ``life_cycles`` (inf: no cycles).
    hold_minutes : float or None
        Minutes of holding a full tank lasts (None without a tank; inf without holding gas).
    disturbances_per_tank : float or None
        Disturbances like this one a full tank damps (damping gas only: the damping's
        open-valve time at the tank's regulated flow, so below 1 when the tank emptied
        while damping; None without tank).
    """

    t_disturbance: float
    t_settled: float
    T_d_worst: float
    damping_gas_s: float
    damping_impulse_Ns: float
    damping_switches: int
    hold_s: float
    hold_gas_rate: float
    hold_thrust_N: float
    hold_switch_rate: float
    hold_cycles_per_hour: float
    valve_life_h: float
    hold_minutes: float | None = None
    disturbances_per_tank: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """Strict-JSON dict (``null`` for inf and NaN).

        Returns
        -------
        dict
        """
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in self.__dict__.items()}


def effort(log: RunLog, tol: Sequence[float] | np.ndarray, t_disturbance: float,
           T_max: float | Sequence[float] | np.ndarray, life_cycles: float = VALVE_LIFE_CYCLES,
           hold_min: float = HOLD_MIN) -> Effort:
    """Split a run into damping (until settled) and holding (after), see :class:`Effort`.

    Parameters
    ----------
    log : RunLog
        The run.
    tol : sequence of float, shape (n,)
        Settling band per axis, m and rad.
    t_disturbance : float
        The disturbance's instant, s (the last kick's start).
    T_max : float or array_like, shape (n_a,)
        Thrust of an open valve, N, one for all or one per thruster: the robot's
        ``Robot.T_max`` (required, as in :func:`impulse`).
    life_cycles : float
        The valves' rated life, cycles (default :data:`VALVE_LIFE_CYCLES`).
    hold_min : float
        Shortest settled stretch measured, s (default :data:`HOLD_MIN`).

    Returns
    -------
    Effort
    """
    T = float(log.t_end)
    t_settled = float(np.max(damping_times(log.t, log.dx, tol)))
    cut = min(t_settled, T)
    vt, vs = log.valve_times, log.valve_states
    supply = gas_supply_end(log)  # gas until then (the tank emptied), switches to the end
    open_damp, n_damp = window_usage(vt, vs, 0.0, cut)  # asked of the valves, fed or not
    g_hold, n_hold = window_usage(vt, vs, cut, T + 1.0)
    g_damp = open_damp
    if math.isfinite(supply):  # the tank emptied: gas only until then
        g_damp = window_usage(vt, vs, 0.0, min(cut, supply))[0]
        g_hold = window_usage(vt, vs, cut, max(cut, min(T + 1.0, supply)))[0]
    hold_s = T - cut
    fed_s = max(min(T, supply) - cut, 0.0)  # the holding while the tank gave gas
    thrust = np.broadcast_to(np.asarray(T_max, float), g_damp.shape)
    nan = math.nan
    gas_rate = hold_thrust = nan
    if fed_s >= hold_min and fed_s > 0:
        gas_rate = float(g_hold.sum()) / fed_s
        hold_thrust = float(thrust @ g_hold) / fed_s
    if hold_s >= hold_min and hold_s > 0:
        sw_rate = float(n_hold.sum()) / hold_s
        cph = float(n_hold.max(initial=0)) / 2.0 / hold_s * 3600.0
        life = life_cycles / cph if cph > 0 else math.inf
    else:
        sw_rate = cph = life = nan
    tank_min = per_tank = None
    tank = log.tank
    g_total = float(g_damp.sum() + g_hold.sum())
    if tank is not None and g_total > 0:
        usable = float(tank.usable_kg)
        # regulated: a constant flow per valve, over the gas counted (an empty tank has
        # given its usable gas by then; what it gives after is not counted)
        kg_per_s = min(float(tank.used_kg), usable) / g_total
        tank_min = (usable / (gas_rate * kg_per_s) / 60.0 if gas_rate > 0 else
                    nan if math.isnan(gas_rate) else math.inf)
        # the damping's demand at that flow: its open time, also after an empty tank (a
        # tank that emptied while damping covers less than one disturbance)
        demand = float(open_damp.sum())
        per_tank = usable / (demand * kg_per_s) if demand > 0 else math.inf
    return Effort(
        t_disturbance=float(t_disturbance), t_settled=t_settled,
        T_d_worst=max(t_settled - t_disturbance, 0.0) if math.isfinite(t_settled) else math.inf,
        damping_gas_s=float(g_damp.sum()), damping_impulse_Ns=float(thrust @ g_damp),
        damping_switches=int(n_damp.sum()), hold_s=hold_s, hold_gas_rate=gas_rate,
        hold_thrust_N=hold_thrust, hold_switch_rate=sw_rate, hold_cycles_per_hour=cph,
        valve_life_h=life, hold_minutes=tank_min, disturbances_per_tank=per_tank)


def solver_statistics(diagnostics: dict[str, np.ndarray]) -> dict[str, float] | None:
    """Median and max solve time and the share of steps certified optimal (status 0).

    NaN entries (steps without a solve) are ignored.

    Parameters
    ----------
    diagnostics : dict of str to ndarray
        Per-step diagnostics of a run log; reads ``"solve_time"`` (s, wall clock),
        ``"solve_cpu"`` (s, CPU time of the solving thread) and ``"status"`` (the solvers'
        ``STATUS_CODES``).

    Returns
    -------
    dict or None
        ``solve_time_median`` and ``solve_time_max`` (s), ``cpu_time_median`` and
        ``cpu_time_p99`` (s: what a step's budget cost on the machine that ran it),
        ``n_solves``, ``share_optimal`` (0..1) and ``n_errors``, as far as the keys allow;
        ``None`` when neither key is present.
    """
    report = SolverReport.from_diagnostics(diagnostics)
    return None if report is None else report.to_dict()


def closed_loop_cost(log: RunLog, Q: Sequence[float] | np.ndarray, r: float) -> float:
    """The MPC criterion of eq. 32 accumulated along the run.

    ``J_cl = sum_k (dx_k' Q dx_k + r sum_i d_ik)`` over the controller samples ``t_k = k Ts``
    in [0, T), with ``dx_k`` the pose deviation at ``t_k`` and ``d_ik`` the fraction of period k
    that valve i was open (``u_ik`` for binary commands, the duty cycle for PWM). It scores
    every controller, MPC or not, by the criterion the MPC minimises.

    Parameters
    ----------
    log : RunLog
        The run (its ``Ts`` must be the controller period).
    Q : sequence of float or ndarray, shape (n, n)
        Weight on the pose deviation (diagonal or matrix), per m^2 and per rad^2.
    r : float
        Weight on each open valve per period.

    Returns
    -------
    float
        ``J_cl`` (dimensionless cost units).
    """
    Qm = np.diag(np.asarray(Q, float)) if np.ndim(Q) == 1 else np.asarray(Q, float)
    Ts = log.Ts
    if not Ts > 0:
        raise ValueError("closed_loop_cost needs the controller period Ts of the log")
    n_steps = int(round(log.t_end / Ts))
    t_k = np.arange(n_steps) * Ts
    idx = np.clip(np.searchsorted(log.t, t_k - 1e-12), 0, len(log.t) - 1)
    dx = log.dx[idx]
    state_cost = float(np.einsum("ki,ij,kj->", dx, Qm, dx))
    # open valve time is piecewise linear in t between the exact breakpoints: interpolate it
    vt = np.asarray(log.valve_times, float)
    n_open = np.asarray(log.valve_states, float).sum(axis=1)
    cum = np.concatenate([[0.0], np.cumsum(n_open * np.diff(vt))])
    edges = np.arange(n_steps + 1) * Ts
    open_per_period = np.diff(np.interp(edges, vt, cum)) if len(vt) > 1 else np.zeros(1)
    return state_cost + r * float(np.sum(open_per_period)) / Ts


def true_state_at(log: RunLog, times: np.ndarray) -> np.ndarray:
    """The true state ``[dx, xdot]`` (from the plant's rest pose) at arbitrary times.

    Cubic Hermite interpolation of the logged grid: the pose with its rates, the rates with
    the logged accelerations (error O(dt^4), far below any sensor noise).

    Parameters
    ----------
    log : RunLog
        The run.
    times : ndarray
        Times within the run, s.

    Returns
    -------
    ndarray, shape (len(times), 2 n)
    """
    t = log.t
    dt = t[1] - t[0]
    times = np.asarray(times, float)
    k = np.clip(np.floor(times / dt + 1e-9).astype(int), 0, len(t) - 2)
    s = ((times - t[k]) / dt)[:, None]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2

    def herm(y, yd):
        return h00 * y[k] + h10 * dt * yd[k] + h01 * y[k + 1] + h11 * dt * yd[k + 1]

    acc = log.acc if log.acc.shape == log.x.shape else np.gradient(log.xdot, dt, axis=0)
    return np.hstack([herm(log.dx, log.xdot), herm(log.xdot, acc)])


def estimation_statistics(log: RunLog, skip: float = 0.1) -> dict[str, Any] | None:
    """How well the controller knew the state: RMS error of what it acted on.

    The error is the state the controller was given (from its estimate of the rest pose)
    minus the true state from the plant's real rest pose at the same instant, over the run
    after ``skip`` seconds (the filter's start-up).

    Parameters
    ----------
    log : RunLog
        The run (with the estimates the controller acted on).
    skip : float
        Start-up excluded, s.

    Returns
    -------
    dict or None
        ``rms`` (2 n values: pose in m / rad, rates in m/s / rad/s), ``frames`` (sensor
        frames), ``rejected`` (lost or outlier frames); ``None`` without estimates.
    """
    if log.est.size == 0:
        return None
    keep = log.est_t >= skip
    if not keep.any():  # a run shorter than the start-up: all of it
        keep[:] = True
    err = log.est[keep] - true_state_at(log, log.est_t[keep])
    report = log.estimator
    return {"rms": np.sqrt(np.mean(err**2, axis=0)).tolist(),
            "frames": 0 if report is None else report.frames,
            "rejected": 0 if report is None else report.rejected}


def tank_statistics(log: RunLog) -> dict[str, float] | None:
    """Gas taken from the tank and the disturbance rejections a full tank allows.

    Parameters
    ----------
    log : RunLog
        The run (its :class:`~cdpr_damping.runlog.TankReport` is read).

    Returns
    -------
    dict or None
        ``used_kg``, ``remaining_kg``, ``rejections_per_tank`` (usable gas of a full tank
        over the gas of this run), ``dry_open_s`` (open-valve time after the tank emptied,
        thruster-seconds: not counted as gas, 0 if it did not empty); ``None`` without a
        tank.
    """
    tank = log.tank
    if tank is None:
        return None
    used = tank.used_kg
    supply = gas_supply_end(log)
    dry = (0.0 if not math.isfinite(supply) else
           float(window_usage(log.valve_times, log.valve_states, supply, math.inf)[0].sum()))
    return {"used_kg": used, "remaining_kg": tank.remaining_kg,
            "rejections_per_tank": tank.usable_kg / used if used > 0 else math.inf,
            "dry_open_s": dry}


def fault_statistics(log: RunLog) -> dict[str, Any] | None:
    """How the fault detector did: delay from each injected fault to its first declaration
    on the same valve, and the declarations that match no fault (false or misisolated).

    Parameters
    ----------
    log : RunLog

    Returns
    -------
    dict or None
        ``faults`` (list of ``{valve, kind, t, detected_after, declared_kind}``; ``None``
        where not found), ``false`` (declarations on valves without a fault), ``detections``
        (all of them); ``None`` when the run had no detector.
    """
    fdi = log.fdi
    if fdi is None or not fdi.detect:
        return None
    dets = fdi.detections
    rows = []
    for f in fdi.faults:
        hits = [d for d in dets if d.valve == f.valve and d.t >= f.t - 1e-9]
        rows.append({"valve": f.valve, "kind": f.kind, "t": f.t,
                     "detected_after": hits[0].t - f.t if hits else None,
                     "declared_kind": hits[0].kind if hits else None})
    faulty = {f.valve for f in fdi.faults}
    false = [d.to_dict() for d in dets if d.valve not in faulty]
    return {"faults": rows, "false": false, "detections": [d.to_dict() for d in dets]}


def _frozen(a: Any, dtype: type = float) -> np.ndarray:
    a = np.array(a, dtype=dtype)
    a.flags.writeable = False
    return a


def _json_list(a: np.ndarray) -> list[float | None]:
    return [float(v) if np.isfinite(v) else None for v in a]


@dataclass(frozen=True, eq=False)
class Metrics:
    """Metrics of one run (one row of the paper's Table 3).

    Attributes
    ----------
    controller, robot : str
        Names from the run log.
    T : float
        End time of the run in s (``T_d`` is "> T" when infinite).
    N_s : int
        Valve state changes summed over thrusters.
    N_s_per_thruster : ndarray of int, shape (n_a,)
        Valve state changes of each thruster.
    T_d : ndarray, shape (n,)
        Damping time per axis in s, ``inf`` if never settled.
    tol : ndarray, shape (n,)
        Settling bands of ``T_d`` (m, rad).
    gas_s : float
        Gas: open-valve time summed over the thrusters while the tank, if any, supplied gas
        (until :func:`gas_supply_end`), thruster-seconds.
    gas_per_thruster : ndarray, shape (n_a,)
        The same per thruster, s.
    gas_Ns : float
        Impulse: each valve's thrust times its open time, summed, N s (``T_max gas_s`` for
        equal thrusters).
    T_max : float
        Largest thrust of an open valve among those used for ``gas_Ns``, N.
    improvement : ndarray, shape (n,), or None
        RMS improvement over the open loop per axis in %; ``None`` for the open loop itself,
        NaN (undefined) on an axis whose open-loop RMS is below :data:`RMS_FLOOR` times its
        settling band.
    solver : dict or None
        ``solve_time_median``, ``solve_time_max`` (s), ``n_solves``, ``share_optimal`` (0..1).
    cost : float or None
        :func:`closed_loop_cost` under the MPC weights, when :func:`evaluate` is given them.
    labels : tuple of str
        Names of the pose axes (from the log).
    estimation : dict or None
        :func:`estimation_statistics` (RMS error of the controller's state, frames, rejected).
    tank : dict or None
        :func:`tank_statistics` (gas used, rejections per tank).
    faults : dict or None
        :func:`fault_statistics` (detection delays, false declarations).
    warnings : tuple of str
        Where the run left its models' validity (:mod:`cdpr_damping.validity`).
    effort : Effort or None
        Damping cost versus holding cost (:func:`effort`).
    """

    controller: str
    robot: str
    T: float
    N_s: int
    N_s_per_thruster: np.ndarray
    T_d: np.ndarray
    tol: np.ndarray
    gas_s: float
    gas_per_thruster: np.ndarray
    gas_Ns: float
    T_max: float
    improvement: np.ndarray | None
    solver: dict[str, float] | None = None
    cost: float | None = None
    labels: tuple[str, ...] = ()
    estimation: dict[str, Any] | None = None
    tank: dict[str, float] | None = None
    faults: dict[str, Any] | None = None
    warnings: tuple[str, ...] = ()
    effort: Effort | None = None

    def to_dict(self) -> dict[str, Any]:
        """The metrics as a strict-JSON-friendly dict.

        Returns
        -------
        dict
            Conventions in the module docstring: ``T_d`` ``null`` where never settled (with
            ``T_d_settled``), ``improvement`` ``null`` for the open loop, lists for arrays.
        """
        return {
            "controller": self.controller,
            "robot": self.robot,
            "T": self.T,
            "N_s": self.N_s,
            "N_s_per_thruster": [int(v) for v in self.N_s_per_thruster],
            "T_d": _json_list(self.T_d),
            "T_d_settled": [bool(np.isfinite(v)) for v in self.T_d],
            "tol": [float(v) for v in self.tol],
            "gas_s": self.gas_s,
            "gas_per_thruster": [float(v) for v in self.gas_per_thruster],
            "gas_Ns": self.gas_Ns,
            "T_max": self.T_max,
            "improvement": None if self.improvement is None else _json_list(self.improvement),
            "solver": None if self.solver is None else dict(self.solver),
            "cost": self.cost,
            "labels": list(self.labels),
            "estimation": self.estimation,
            "tank": None if self.tank is None else {
                k: (v if math.isfinite(v) else None) for k, v in self.tank.items()},
            "faults": self.faults,
            "warnings": list(self.warnings),
            "effort": None if self.effort is None else self.effort.to_dict(),
        }


def evaluate(
    log: RunLog,
    open_loop: RunLog,
    tol: Sequence[float] | float | None = None,
    *,
    T_max: float | Sequence[float] | np.ndarray,
    weights: tuple[Sequence[float] | np.ndarray, float] | None = None,
    t_disturbance: float = 0.0,
) -> Metrics:
    """The Table 3 :class:`Metrics` of ``log`` against ``open_loop``.

    Parameters
    ----------
    log : RunLog
        The run to score.
    open_loop : RunLog
        The uncontrolled run of the same scenario (same duration T). When ``log`` is this
        reference (same object or same controller name), ``improvement`` is ``None``.
    tol : sequence of float or float, optional
        Settling bands per axis (m, rad), shape (n,) or one number; default
        :func:`default_tol` (1 mm on positions, 5 mrad on angles).
    T_max : float or array_like, shape (n_a,)
        Thrust of an open valve, N, one for all or one per thruster (for ``gas_Ns``): the
        robot's ``Robot.T_max``, required (no robot's thrust is a default).
    weights : tuple, optional
        ``(Q, r)``: adds the :func:`closed_loop_cost` ``J_cl`` under these MPC weights.
    t_disturbance : float
        Instant of the disturbance, s (the worst-axis damping time of :func:`effort` is
        measured from it).

    Returns
    -------
    Metrics
        One row of Table 3.

    Raises
    ------
    ValueError
        The pose dimensions or the durations T differ, or no default bands exist for this
        pose and ``tol`` is not given.
    """
    dx = log.dx
    n = dx.shape[1]
    if tol is None and len(log.angles) != n:
        raise ValueError(f"no default settling bands for a pose of {n} coordinates; pass tol")
    tol_arr = np.broadcast_to(np.asarray(default_tol(log.angles) if tol is None else tol,
                                         float), (n,))
    if open_loop.dx.shape[1] != n:
        raise ValueError("log and open_loop have different pose dimensions")
    if not math.isclose(log.t_end, open_loop.t_end, rel_tol=1e-9, abs_tol=1e-9):
        raise ValueError(f"runs of different length: T = {log.t_end} and {open_loop.t_end}")
    is_reference = log is open_loop or log.controller == open_loop.controller
    improvement = None
    if not is_reference:
        ref = np.asarray(rms(open_loop.t, open_loop.dx), dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            value = 100.0 * (1.0 - np.asarray(rms(log.t, dx)) / ref)
        improvement = _frozen(np.where(ref < RMS_FLOOR * tol_arr, np.nan, value))
    gas_s, gas_per = gas(log.valve_times, log.valve_states, gas_supply_end(log))
    return Metrics(
        controller=log.controller,
        robot=log.robot,
        T=log.t_end,
        N_s=switch_count(log.valve_times, log.valve_states),
        N_s_per_thruster=_frozen(switch_counts(log.valve_times, log.valve_states), int),
        T_d=_frozen(damping_times(log.t, dx, tol_arr)),
        tol=_frozen(tol_arr),
        gas_s=gas_s,
        gas_per_thruster=_frozen(gas_per),
        gas_Ns=(log.tank.impulse_Ns if log.tank is not None and log.tank.impulse_Ns is not None
                else impulse(log.valve_times, log.valve_states, T_max) if log.n_thrusters
                else 0.0),
        T_max=float(np.max(T_max)) if np.size(T_max) else 0.0,
        improvement=improvement,
        solver=(log.solver.to_dict() if log.solver is not None
                else solver_statistics(log.diagnostics)),
        cost=None if weights is None else closed_loop_cost(log, *weights),
        labels=tuple(log.labels),
        estimation=estimation_statistics(log),
        tank=tank_statistics(log),
        faults=fault_statistics(log),
        warnings=tuple(log.meta.get("warnings", ())),
        effort=effort(log, tol_arr, t_disturbance, T_max),
    )
