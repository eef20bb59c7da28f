"""The result table's columns: one definition of their names, types, units and directions.

One row per (case, controller). The per-axis columns are named after the robot's pose labels
(``T_d_y``, ``improvement_theta``); the case's sampled inputs follow (``dx0_y``, ``kick_t``,
``plant_mass``, ...; see :meth:`~cdpr_damping.campaign.sampling.CaseInputs.columns`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from ..metrics import Metrics
from ..runlog import RunLog

__all__ = ["Column", "KEY", "RUN_COLUMNS", "STATUSES", "fdi_values", "input_kind",
           "metric_columns", "metrics_values", "result_columns"]

#: The key of a row.
KEY: tuple[str, str] = ("case", "controller")
#: Row statuses.
STATUSES: tuple[str, ...] = ("ok", "failed")

Kind = Literal["int", "float", "str"]


@dataclass(frozen=True)
class Column:
    """One column of the result table.

    Attributes
    ----------
    name : str
    kind : {"int", "float", "str"}
        Storage type (missing values are null / NaN / empty).
    unit : str
        Unit of the values (``""``: none).
    better : {"lower", "higher", None}
        Direction of a metric (``None``: not a metric, e.g. an input or a label).
    doc : str
        One line.
    extract : callable or None
        ``extract(metrics, log) -> value`` for a metric column (``None``: filled by the
        runner, e.g. the case inputs and the worker).
    """

    name: str
    kind: Kind
    unit: str = ""
    better: Literal["lower", "higher"] | None = None
    doc: str = ""
    extract: Callable[[Metrics, RunLog], Any] | None = field(default=None, compare=False,
                                                              repr=False)


def _solver(key: str, kind: str = "float") -> Callable[[Metrics, RunLog], Any]:
    def get(m: Metrics, log: RunLog) -> Any:
        v = (m.solver or {}).get(key)
        return _finite_or_nan(v) if kind == "float" else v
    return get


def _cpu_ms(key: str) -> Callable[[Metrics, RunLog], float]:
    def get(m: Metrics, log: RunLog) -> float:
        return 1e3 * _finite_or_nan((m.solver or {}).get(key))
    return get


def _deadline_misses(m: Metrics, log: RunLog) -> int | None:
    step_time = log.diagnostics.get("step_time")
    return None if step_time is None else int(np.sum(np.asarray(step_time) > log.Ts))


def _fdi_declarations(m: Metrics, log: RunLog) -> int | None:
    return len(log.fdi.detections) if log.fdi is not None and log.fdi.detect else None


def _fdi_kicks(m: Metrics, log: RunLog) -> int | None:
    return len(log.fdi.kicks) if log.fdi is not None and log.fdi.detect else None


def _fdi(name: str) -> Callable[[Metrics, RunLog], Any]:
    """The extraction of one of the detector's columns (see :func:`fdi_values`)."""
    def get(m: Metrics, log: RunLog) -> Any:
        report = log.fdi
        if report is None:
            return None
        first = min(report.faults, key=lambda f: f.t) if len(report.faults) else None
        exercised = (log.exercised(first.valve, first.kind, first.t)
                     if first is not None else None)
        return fdi_values(report.detections if report.detect else None, report.faults,
                          float(log.t_end), exercised)[name]
    return get


def _improvement(i: int) -> Callable[[Metrics, RunLog], float]:
    def get(m: Metrics, log: RunLog) -> float:
        return math.nan if m.improvement is None else float(m.improvement[i])
    return get


def _effort(key: str, kind: str = "float") -> Callable[[Metrics, RunLog], Any]:
    def get(m: Metrics, log: RunLog) -> Any:
        if m.effort is None:
            return None if kind == "int" else math.nan
        v = getattr(m.effort, key)
        return int(v) if kind == "int" else _finite_or_nan(v)
    return get


def metric_columns(labels: tuple[str, ...]) -> list[Column]:
    """The Table 3 metrics, J_cl and the solver statistics, per-axis ones named by ``labels``;
    each with how it is extracted from a run (:func:`metrics_values`).

    Parameters
    ----------
    labels : tuple of str
        Pose axis labels (``("y", "z", "theta")``).

    Returns
    -------
    list of Column
    """
    cols = [Column("N_s", "int", "", "lower", "valve switches, all valves",
                   lambda m, log: int(m.N_s))]
    cols += [Column(f"T_d_{lab}", "float", "s", "lower",
                    f"damping time of {lab} (inf: never settles within the run)",
                    lambda m, log, i=i: float(m.T_d[i]))  # inf: never settled
             for i, lab in enumerate(labels)]
    cols += [Column("gas_s", "float", "s", "lower", "open-valve time, thruster-seconds",
                    lambda m, log: float(m.gas_s)),
             Column("gas_Ns", "float", "N s", "lower", "impulse T_max x gas_s",
                    lambda m, log: float(m.gas_Ns))]
    cols += [Column(f"improvement_{lab}", "float", "%", "higher",
                    f"RMS improvement of {lab} over the open loop (NaN: undefined, the open "
                    "loop's RMS below a tenth of the settling band)", _improvement(i))
             for i, lab in enumerate(labels)]
    cols += [Column("T_d_worst", "float", "s", "lower",
                    "worst-axis damping time from the disturbance (the kick; inf: never)",
                    _effort("T_d_worst")),
             Column("damp_gas_s", "float", "s", "lower",
                    "damping cost: open-valve time until settled, thruster-seconds",
                    _effort("damping_gas_s")),
             Column("damp_switches", "int", "", "lower",
                    "damping cost: valve switches until settled",
                    _effort("damping_switches", "int")),
             Column("hold_gas_rate", "float", "s/s", "lower",
                    "holding cost: open-valve time per second once settled (NaN: no "
                    "settled stretch of 0.5 s)", _effort("hold_gas_rate")),
             Column("hold_switch_rate", "float", "1/s", "lower",
                    "holding cost: valve switches per second once settled",
                    _effort("hold_switch_rate")),
             Column("hold_cycles_per_hour", "float", "1/h", "lower",
                    "holding cost: open-close cycles per hour of the busiest valve",
                    _effort("hold_cycles_per_hour")),
             Column("hold_minutes", "float", "min", "higher",
                    "tank endurance: minutes of holding on a full tank (NaN without a tank)",
                    _effort("hold_minutes")),
             Column("disturbances_per_tank", "float", "", "higher",
                    "tank endurance: disturbances like this one a full tank damps",
                    _effort("disturbances_per_tank"))]
    cols += [Column("J_cl", "float", "", "lower",
                    "closed-loop cost under the scenario's MPC weights (eq. 32 summed)",
                    lambda m, log: _finite_or_nan(m.cost)),
             Column("solve_time_median", "float", "s", None, "median MPC solve time",
                    _solver("solve_time_median")),
             Column("solve_time_max", "float", "s", None, "largest MPC solve time",
                    _solver("solve_time_max")),
             Column("cpu_ms_median", "float", "ms", None,
                    "median CPU time of an MPC solve on the worker: what the step's budget "
                    "(work_limit, nominal s) cost on that machine", _cpu_ms("cpu_time_median")),
             Column("cpu_ms_p99", "float", "ms", None,
                    "99th percentile of the CPU time of an MPC solve on the worker",
                    _cpu_ms("cpu_time_p99")),
             Column("n_solves", "int", "", None, "MPC solves", _solver("n_solves", "int")),
             Column("share_optimal", "float", "", None, "share of steps certified optimal",
                    _solver("share_optimal")),
             Column("solver_errors", "int", "", None, "steps whose solve raised",
                    _solver("n_errors", "int")),
             Column("deadline_misses", "int", "", None,
                    "controller steps whose compute time exceeded the period Ts "
                    "(wall clock of the worker)", _deadline_misses),
             Column("fdi_declarations", "int", "", None,
                    "valve faults the detector declared (in a fault-free campaign: false "
                    "alarms; empty when the detector is off)", _fdi_declarations),
             Column("fdi_kicks", "int", "", None,
                    "kicks the detector found (impulses no valve faults could give; a "
                    "record, no decision depends on it); empty when the detector is off",
                    _fdi_kicks),
             Column("fdi_false_alarms", "int", "", None,
                    "declarations before the first injected fault starts (all of them in a "
                    "run without faults); empty when the detector is off",
                    _fdi("fdi_false_alarms")),
             Column("fdi_armed_s", "float", "s", None,
                    "time the detector watched a fault-free robot: the run, or up to the "
                    "first fault (the exposure of fdi_false_alarms)",
                    _fdi("fdi_armed_s")),
             Column("fdi_exercised_delay", "float", "s", None,
                    "from the first fault's start until the controller first commands its "
                    "valve against it (open for stuck closed or degraded, closed for stuck "
                    "open): no detector can see the fault before (empty: never, or no fault)",
                    _fdi("fdi_exercised_delay")),
             Column("fdi_detect_delay", "float", "s", None,
                    "first declaration after the first fault starts, minus its start "
                    "(empty: not detected, or no fault)",
                    _fdi("fdi_detect_delay")),
             Column("fdi_identify_delay", "float", "s", None,
                    "first declaration naming the faulty valve and its kind, minus the "
                    "fault's start (empty: never identified, or no fault)",
                    _fdi("fdi_identify_delay")),
             Column("fdi_first_valve", "int", "", None,
                    "valve of the first declaration after the fault starts",
                    _fdi("fdi_first_valve")),
             Column("fdi_first_kind", "str", "", None,
                    "kind of the first declaration after the fault starts",
                    _fdi("fdi_first_kind"))]
    return cols


#: Columns that tell where, when and how fast a run executed, not what it computed: they
#: differ between two runs of the same case (the wall clock, the worker, the package's
#: commit at the time); the rest of a row is the same wherever and whenever it runs.
RUN_COLUMNS: tuple[str, ...] = ("wall_s", "worker", "version", "git", "solve_time_median",
                                "solve_time_max", "cpu_ms_median", "cpu_ms_p99",
                                "deadline_misses")


def input_kind(name: str, value: Any = None) -> Kind:
    """The storage type of a sampled-input column: seeds and valve numbers are integers, a
    fault kind and a fixed value that is not a number (``value`` a string) are text,
    everything else a float.

    Parameters
    ----------
    name : str
    value : object, optional
        The column's value in a case (from ``CaseInputs.columns``).

    Returns
    -------
    {"int", "float", "str"}
    """
    if name.startswith("seed_") or name == "fault_valve":
        return "int"
    return "str" if name == "fault_kind" or isinstance(value, str) else "float"


def result_columns(labels: tuple[str, ...], input_names: list[str],
                   input_values: dict[str, Any] | None = None) -> list[Column]:
    """Every column of a campaign's result table, in order.

    Parameters
    ----------
    labels : tuple of str
        Pose axis labels.
    input_names : list of str
        Names of the sampled-input columns (from ``CaseInputs.columns``).
    input_values : dict, optional
        Their values in one case (their storage types follow them, see :func:`input_kind`).

    Returns
    -------
    list of Column
    """
    head = [Column("case", "int", "", None, "case index"),
            Column("controller", "str", "", None, "controller name"),
            Column("status", "str", "", None, "ok or failed"),
            Column("error", "str", "", None, "why a run failed (empty when ok)")]
    values = input_values or {}
    inputs = [Column(name, input_kind(name, values.get(name)), "", None,
                     "sampled input of the case") for name in input_names]
    tail = [Column("wall_s", "float", "s", None, "wall-clock time of the run on its worker"),
            Column("worker", "str", "", None, "host:pid of the worker"),
            Column("version", "str", "", None, "cdpr-damping version of the worker"),
            Column("git", "str", "", None, "git commit of the worker's package (or unknown)")]
    return head + metric_columns(labels) + inputs + tail


def _finite_or_nan(v: float | None) -> float:
    return float("nan") if v is None else float(v)


def fdi_values(detections: Any, faults: Any, t_end: float,
               exercised: float | None = None) -> dict[str, Any]:
    """The detector's columns of one run: false alarms, detection and identification delays.

    Parameters
    ----------
    detections : sequence or None
        The declarations (:class:`~cdpr_damping.fdi.Detection`, or dicts with ``t`` s,
        ``valve`` 1-based and ``kind``), ``None`` when the detector was off.
    faults : sequence of FaultSettings
        The faults injected in the run.
    t_end : float
        Duration of the run, s.
    exercised : float, optional
        When the command first asked the first fault's valve for what the fault denies
        (:meth:`~cdpr_damping.runlog.RunLog.exercised`), s; ``None``: never, or unknown.

    Returns
    -------
    dict
    """
    out: dict[str, Any] = {"fdi_false_alarms": None, "fdi_armed_s": None,
                           "fdi_exercised_delay": None,
                           "fdi_detect_delay": None, "fdi_identify_delay": None,
                           "fdi_first_valve": None, "fdi_first_kind": None}
    if detections is None:
        return out
    detections = [d if isinstance(d, dict) else d.to_dict() for d in detections]
    first = min(faults, key=lambda f: f.t) if len(faults) else None
    t0 = first.t if first is not None else t_end
    out["fdi_false_alarms"] = sum(1 for d in detections if d["t"] < t0)
    out["fdi_armed_s"] = float(t0)
    if first is None:
        return out
    if exercised is not None:
        out["fdi_exercised_delay"] = float(max(exercised - t0, 0.0))
    after = sorted((d for d in detections if d["t"] >= t0), key=lambda d: d["t"])
    if after:
        out.update(fdi_detect_delay=float(after[0]["t"] - t0),
                   fdi_first_valve=int(after[0]["valve"]),
                   fdi_first_kind=str(after[0]["kind"]))
    right = [d for d in after if int(d["valve"]) == first.valve and d["kind"] == first.kind]
    if right:
        out["fdi_identify_delay"] = float(right[0]["t"] - t0)
    return out


def metrics_values(m: Metrics, log: RunLog) -> dict[str, Any]:
    """The metric columns of one run (each column's own extraction).

    Parameters
    ----------
    m : Metrics
        Its Table 3 metrics (with J_cl).
    log : RunLog
        The run (for the per-step compute times and the fault report).

    Returns
    -------
    dict
    """
    return {c.name: c.extract(m, log) for c in metric_columns(tuple(m.labels))
            if c.extract is not None}
