"""The record of one closed-loop run: :class:`RunLog`.

A run log holds everything the metrics, reports and plots need, and nothing about how the
controller decided. It is saved to and loaded from a single ``.npz`` file without loss.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .fdi import Detection
from .valves import FaultSettings

__all__ = ["LOG_FORMATS", "REPORTS", "EstimatorReport", "FaultReport", "RunLog", "SolverReport",
           "TankReport"]

#: The array fields of a run log (saved and loaded under these names).
ARRAY_FIELDS: tuple[str, ...] = ("t", "x", "xdot", "tension", "x_e", "valve_times",
                                 "valve_states", "step_t", "acc", "cmd_start", "cmd_open",
                                 "cmd_close", "est_t", "est", "est_offset", "meas_t", "meas",
                                 "health")

#: File formats a run log can be written to (by file suffix); only ``.npz`` loads back.
LOG_FORMATS: tuple[str, ...] = ("npz", "csv", "mat")


@dataclass(frozen=True)
class EstimatorReport:
    """What the estimator did in a run.

    Attributes
    ----------
    type : str
        Its type (a key of :data:`~cdpr_damping.estimation.ESTIMATOR_TYPES`).
    frames : int
        Sensor frames processed.
    rejected : int
        Frames lost or rejected by the gate.
    resyncs : int
        Times the filter lost track and took a frame with a fresh uncertainty.
    """

    type: str = "exact"
    frames: int = 0
    rejected: int = 0
    resyncs: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly record.

        Returns
        -------
        dict
        """
        return {"type": self.type, "frames": self.frames, "rejected": self.rejected,
                "resyncs": self.resyncs}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EstimatorReport:
        """From :meth:`to_dict`.

        Parameters
        ----------
        data : dict

        Returns
        -------
        EstimatorReport
        """
        return cls(str(data["type"]), int(data["frames"]), int(data["rejected"]),
                   int(data["resyncs"]))


@dataclass(frozen=True)
class FaultReport:
    """The faults of a run: those injected and what the detector declared.

    Attributes
    ----------
    detect : bool
        Whether a fault detector ran.
    detections : tuple of Detection
        Its declarations, in order.
    faults : tuple of FaultSettings
        The faults injected into the valves.
    kicks : tuple of float
        Onsets of the kicks the detector found (impulses no valve faults could give; a
        record, no decision depends on it), s.
    """

    detect: bool = False
    detections: tuple[Detection, ...] = ()
    faults: tuple[FaultSettings, ...] = ()
    kicks: tuple[float, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly record.

        Returns
        -------
        dict
        """
        return {"detect": self.detect, "detections": [d.to_dict() for d in self.detections],
                "faults": [f.to_dict() for f in self.faults], "kicks": list(self.kicks)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FaultReport:
        """From :meth:`to_dict`.

        Parameters
        ----------
        data : dict

        Returns
        -------
        FaultReport
        """
        return cls(bool(data["detect"]), tuple(Detection(**d) for d in data["detections"]),
                   tuple(FaultSettings.from_dict(f) for f in data["faults"]),
                   tuple(float(t) for t in data.get("kicks", ())))


@dataclass(frozen=True)
class TankReport:
    """The gas tank at the end of a run.

    Attributes
    ----------
    used_kg : float
        Gas taken from the tank, kg.
    remaining_kg : float
        Gas left, kg.
    pressure_Pa : float
        Pressure left, Pa.
    usable_kg : float
        Usable gas of a full tank, kg.
    impulse_Ns : float or None
        Thrust impulse the gas taken gave, N s (the real thrust: scatter, transients, faults
        and the tank's pressure included; ``None`` in logs written before it was kept).
    empty_at : float or None
        Time the tank's pressure fell below its empty pressure, s (``None``: it did not).
    """

    used_kg: float
    remaining_kg: float
    pressure_Pa: float
    usable_kg: float
    impulse_Ns: float | None = None
    empty_at: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly record.

        Returns
        -------
        dict
        """
        return {"used_kg": self.used_kg, "remaining_kg": self.remaining_kg,
                "pressure_Pa": self.pressure_Pa, "usable_kg": self.usable_kg,
                "impulse_Ns": self.impulse_Ns, "empty_at": self.empty_at}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TankReport:
        """From :meth:`to_dict`.

        Parameters
        ----------
        data : dict

        Returns
        -------
        TankReport
        """
        def opt(key: str) -> float | None:
            v = data.get(key)
            return None if v is None else float(v)

        return cls(float(data["used_kg"]), float(data["remaining_kg"]),
                   float(data["pressure_Pa"]), float(data["usable_kg"]), opt("impulse_Ns"),
                   opt("empty_at"))


@dataclass(frozen=True)
class SolverReport:
    """What the controller's solver did in a run (an MPC; ``None`` for other controllers).

    Attributes
    ----------
    n_solves : int or None
        Steps with a solve.
    solve_time_median, solve_time_max : float or None
        Solve time over those steps, s.
    share_optimal : float or None
        Share of the reporting steps certified optimal (status 0), 0 to 1.
    n_errors : int or None
        Steps whose solve failed.
    cpu_time_median, cpu_time_p99 : float or None
        CPU time of the solving thread per solve, median and 99th percentile, s: what the
        step's budget cost on the machine that ran it.
    """

    n_solves: int | None = None
    solve_time_median: float | None = None
    solve_time_max: float | None = None
    share_optimal: float | None = None
    n_errors: int | None = None
    cpu_time_median: float | None = None
    cpu_time_p99: float | None = None

    @classmethod
    def from_diagnostics(cls, diagnostics: dict[str, np.ndarray]) -> SolverReport | None:
        """From a run's per-step diagnostics ``solve_time`` (s), ``solve_cpu`` (s) and
        ``status`` (the solvers' ``STATUS_CODES``); NaN entries (steps without a solve) are
        ignored.

        Parameters
        ----------
        diagnostics : dict of str to ndarray

        Returns
        -------
        SolverReport or None
            ``None`` when neither key is present.
        """
        from .solvers import STATUS_CODES

        times, status = diagnostics.get("solve_time"), diagnostics.get("status")
        if times is None and status is None:
            return None
        fields: dict[str, Any] = {}
        if times is not None and np.isfinite(times).any():
            fields.update(solve_time_median=float(np.nanmedian(times)),
                          solve_time_max=float(np.nanmax(times)),
                          n_solves=int(np.isfinite(times).sum()))
        cpu = diagnostics.get("solve_cpu")
        if cpu is not None and np.isfinite(cpu).any():
            fields.update(cpu_time_median=float(np.nanmedian(cpu)),
                          cpu_time_p99=float(np.nanpercentile(cpu, 99)))
        codes = np.asarray(status if status is not None else [], dtype=float)
        codes = codes[np.isfinite(codes)]  # NaN: a step that reported no status
        if codes.size:
            fields.update(share_optimal=float(np.mean(codes == STATUS_CODES["optimal"])),
                          n_errors=int(np.sum(codes == STATUS_CODES["error"])))
        return cls(**fields) if fields else None

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly record of the known fields.

        Returns
        -------
        dict
        """
        return {k: v for k, v in asdict(self).items() if v is not None}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SolverReport:
        """From :meth:`to_dict`.

        Parameters
        ----------
        data : dict

        Returns
        -------
        SolverReport
        """
        return cls(**data)


#: The typed reports of a run log: field name -> class (saved in the header under "reports").
REPORTS: dict[str, type] = {"estimator": EstimatorReport, "fdi": FaultReport,
                            "tank": TankReport, "solver": SolverReport}


@dataclass
class RunLog:
    """Time histories of one simulated run.

    Attributes
    ----------
    t : ndarray, shape (K,)
        Output times in s, a uniform grid from 0 to the end of the run (both included).
    x : ndarray, shape (K, n)
        Platform pose at ``t`` (m, rad), absolute, in the world frame.
    xdot : ndarray, shape (K, n)
        Pose rates at ``t`` (m/s, rad/s).
    tension : ndarray, shape (K, n_c)
        Cable tensions at ``t`` in N (zero when a cable is slack).
    x_e : ndarray, shape (n,)
        Equilibrium pose (m, rad); ``dx = x - x_e`` is the paper's deviation.
    valve_times : ndarray, shape (M + 1,)
        Breakpoints of the physical valve states in s, increasing, from 0 to the end.
    valve_states : ndarray, shape (M, n_a), int8
        Physical state of valve i (0 closed, 1 open: after the delays, minimum pulses and
        faults) on ``[valve_times[j], valve_times[j+1])``. Consecutive rows may be equal.
    Ts : float
        Controller sampling period in s.
    controller : str
        Name of the controller that made the run (``"open-loop"`` for none).
    robot : str
        Name of the robot.
    step_t : ndarray, shape (S,)
        Controller sampling instants in s.
    diagnostics : dict of str to ndarray, each shape (S,)
        Per-step controller diagnostics (for the MPC: objective, bound, gap, status code,
        solve time in s, node count), empty for controllers that report none.
    meta : dict
        JSON-serialisable extra information (scenario, solver, options, ...).
    labels : tuple of str
        Names of the pose coordinates (``("y", "z", "theta")`` for a planar robot).
    angles : tuple of bool
        Which pose coordinates are angles (rad); the others are positions (m).
    acc : ndarray, shape (K, n)
        Pose accelerations at ``t`` (m/s^2, rad/s^2).
    cmd_start : ndarray, shape (S,)
        Start of each commanded period (the sample plus the computation delay), s.
    cmd_open, cmd_close : ndarray, shape (S, n_a)
        What the controller commanded: valve i open on ``[cmd_open, cmd_close)`` from the
        period's start (s; ``cmd_close >= Ts``: to the end).
    est_t : ndarray, shape (S,)
        Time each controller input refers to, s.
    est : ndarray, shape (S, 2 n)
        The state the controller acted on: ``[dx, xdot]`` from its estimate of the rest pose.
    est_offset : ndarray, shape (S, n)
        Estimated rest pose minus the nominal one, m and rad.
    meas_t : ndarray, shape (F,)
        Acquisition times of the sensor frames, s.
    meas : ndarray, shape (F, m)
        The frames (absolute pose, then gyroscope and accelerometer), NaN where lost.
    health : ndarray, shape (S, n_a)
        What the fault detector believed of each valve at each sample: its remaining thrust
        factor (1 healthy, 0 failed), -1 for a valve found stuck open.
    estimator : EstimatorReport or None
        What the estimator did (``None``: a log not made by the closed loop).
    fdi : FaultReport or None
        The faults injected and declared.
    tank : TankReport or None
        The tank at the end of the run (``None``: no tank).
    solver : SolverReport or None
        What the controller's solver did (``None``: no solver).
    """

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    tension: np.ndarray
    x_e: np.ndarray
    valve_times: np.ndarray
    valve_states: np.ndarray
    Ts: float
    controller: str = "open-loop"
    robot: str = ""
    step_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    labels: tuple[str, ...] = ()
    angles: tuple[bool, ...] = ()
    acc: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    cmd_start: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cmd_open: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    cmd_close: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    est_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    est: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    est_offset: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    meas_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    meas: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    health: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    estimator: EstimatorReport | None = None
    fdi: FaultReport | None = None
    tank: TankReport | None = None
    solver: SolverReport | None = None

    def __post_init__(self) -> None:
        n = self.x.shape[1]
        if not self.labels:  # logs written before the labels were kept: the robot kinds
            from .robot import DIMENSIONS, POSE_LABELS

            kind = next((k for k, (nn, _) in DIMENSIONS.items() if nn == n), None)
            self.labels = POSE_LABELS[kind] if kind else tuple(f"q{j + 1}" for j in range(n))
        if not self.angles:  # unknown for a pose that is no robot kind's: left empty
            from .robot import DIMENSIONS

            d = next((dd for nn, dd in DIMENSIONS.values() if nn == n), None)
            self.angles = () if d is None else tuple(j >= d for j in range(n))
        self.labels = tuple(self.labels)
        self.angles = tuple(bool(a) for a in self.angles)

    @property
    def dx(self) -> np.ndarray:
        """Deviation from the equilibrium pose, shape (K, n), in m and rad."""
        return self.x - self.x_e

    @property
    def t_end(self) -> float:
        """End time of the run in s."""
        return float(self.t[-1])

    @property
    def n_thrusters(self) -> int:
        """Number of valves n_a."""
        return int(self.valve_states.shape[1])

    def valve_at(self, t: np.ndarray | float) -> np.ndarray:
        """Physical valve states at time(s) ``t`` (right-continuous).

        Parameters
        ----------
        t : float or ndarray
            Time(s) within the run, s.

        Returns
        -------
        ndarray of int8, shape (n_a,) or (..., n_a)
            0 closed, 1 open.
        """
        idx = np.searchsorted(self.valve_times, t, side="right") - 1
        idx = np.clip(idx, 0, len(self.valve_states) - 1)
        return self.valve_states[idx]

    def command_spans(self, k: int) -> list[tuple[float, float]]:
        """``(start, end)`` of the spans in which the controller commanded valve ``k`` open,
        merged where they touch (what was asked, before the valves' delays and faults).

        Parameters
        ----------
        k : int
            Valve index (0-based).

        Returns
        -------
        list of (float, float)
            s.
        """
        if self.cmd_start.size == 0 or self.cmd_open.size == 0:
            return []
        a = self.cmd_start + self.cmd_open[:, k]
        b = self.cmd_start + np.minimum(self.cmd_close[:, k], self.Ts)
        spans: list[list[float]] = []
        for lo, hi in zip(a, b, strict=True):
            if hi <= lo:
                continue
            if spans and lo <= spans[-1][1] + 1e-12:
                spans[-1][1] = max(spans[-1][1], float(hi))
            else:
                spans.append([float(lo), float(hi)])
        return [(lo, hi) for lo, hi in spans]

    def exercised(self, valve: int, kind: str, t: float) -> float | None:
        """First instant at or after ``t`` at which the command asks valve ``valve`` (1-based)
        for what a fault of ``kind`` denies: open for a valve stuck closed, degraded or
        intermittent, closed for one stuck open. Before it the fault leaves no trace in the
        motion, so no detector can see it.

        Parameters
        ----------
        valve : int
            1-based.
        kind : str
            A fault kind (:data:`~cdpr_damping.valves.FAULT_KINDS`).
        t : float
            The fault's start, s.

        Returns
        -------
        float or None
            s; ``None`` when the command never does within the run.
        """
        spans = self.command_spans(valve - 1)
        if kind != "stuck_open":
            return next((max(lo, t) for lo, hi in spans if hi > t), None)
        at = t  # the first instant >= t outside every commanded-open span
        for lo, hi in spans:
            if hi <= at:
                continue
            if lo > at:
                break
            at = hi
        return at if at < self.t_end - 1e-12 else None

    def save(self, path: str | Path) -> Path:
        """Save to ``path`` (``.npz``, lossless).

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        Path
            The path written.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {name: np.asarray(getattr(self, name)) for name in ARRAY_FIELDS}
        for key, value in self.diagnostics.items():
            arrays["diag__" + key] = np.asarray(value)
        header = {**self._header(), "format": "cdpr-damping-runlog-1"}
        arrays["header"] = np.array(json.dumps(header))
        with path.open("wb") as fh:
            np.savez_compressed(fh, **arrays)
        return path

    def _header(self) -> dict[str, Any]:
        reports = {name: getattr(self, name).to_dict() for name in REPORTS
                   if getattr(self, name) is not None}
        return {"Ts": self.Ts, "controller": self.controller, "robot": self.robot,
                "labels": list(self.labels), "angles": list(self.angles), "meta": self.meta,
                "reports": reports}

    def _columns(self) -> tuple[list[str], np.ndarray]:
        """Names and values of the per-sample columns of the CSV export."""
        n_a = self.n_thrusters
        names = (["t"] + [f"x_{a}" for a in self.labels] + [f"xdot_{a}" for a in self.labels]
                 + [f"dx_{a}" for a in self.labels]
                 + [f"tension_{i + 1}" for i in range(self.tension.shape[1])]
                 + [f"u_T{i + 1}" for i in range(n_a)])
        u = self.valve_at(self.t) if len(self.valve_states) else np.zeros((len(self.t), n_a))
        values = np.column_stack([self.t, self.x, self.xdot, self.dx, self.tension, u])
        return names, values

    def to_csv(self, path: str | Path) -> list[Path]:
        """Write the time histories as CSV: ``path`` (one row per output sample: time, pose,
        rates, deviation, tensions, valve states at the sample) and ``<stem>_valves.csv``
        (the exact valve breakpoints and the state on each segment).

        Parameters
        ----------
        path : str or Path
            The ``.csv`` file of the samples.

        Returns
        -------
        list of Path
            The two files written. Units: SI (s, m, rad, N); valve states 0/1.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        names, values = self._columns()
        head = f"# cdpr-damping run log: {json.dumps(self._header())}"
        np.savetxt(path, values, delimiter=",", header=head + "\n" + ",".join(names),
                   comments="", fmt="%.10g")
        valves = path.with_name(path.stem + "_valves.csv")
        n_a = self.n_thrusters
        seg = np.column_stack([self.valve_times[:-1], self.valve_times[1:],
                               self.valve_states.reshape(-1, n_a)])
        cols = ["t_start", "t_end"] + [f"T{i + 1}" for i in range(n_a)]
        np.savetxt(valves, seg, delimiter=",", header=",".join(cols), comments="",
                   fmt="%.12g")
        return [path, valves]

    def to_mat(self, path: str | Path) -> Path:
        """Write a MATLAB ``.mat`` file (:func:`scipy.io.savemat`): every array under its
        name (``t``, ``x``, ``xdot``, ``dx``, ``tension``, ``valve_times``, ``valve_states``,
        ``step_t``, ``diag_<key>``), the labels, and the header as a JSON string ``header``.

        Parameters
        ----------
        path : str or Path
            The ``.mat`` file.

        Returns
        -------
        Path
        """
        import scipy.io

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        data: dict[str, Any] = {name: np.asarray(getattr(self, name), float)
                                for name in ARRAY_FIELDS}
        data.update({
            "dx": self.dx,
            "Ts": self.Ts, "controller": self.controller, "robot": self.robot,
            "labels": np.array(self.labels, dtype=object),
            "header": json.dumps(self._header()),
        })
        for key, value in self.diagnostics.items():
            data["diag_" + key] = np.asarray(value, float)
        scipy.io.savemat(path, data, do_compression=True)
        return path

    def export(self, path: str | Path) -> list[Path]:
        """Write the log in the format its suffix names: ``.npz`` (lossless, loadable with
        :meth:`load`), ``.csv`` (:meth:`to_csv`) or ``.mat`` (:meth:`to_mat`).

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        list of Path
            The files written.

        Raises
        ------
        SettingsError
            An unknown suffix.
        """
        path = Path(path)
        suffix = path.suffix.lower().lstrip(".")
        if suffix == "npz":
            return [self.save(path)]
        if suffix == "csv":
            return self.to_csv(path)
        if suffix == "mat":
            return self.to_mat(path)
        from .errors import SettingsError

        raise SettingsError("path", "a run log is written as " + ", ".join(
            "." + f for f in LOG_FORMATS), str(path))

    @classmethod
    def load(cls, path: str | Path) -> RunLog:
        """Load a run log written by :meth:`save`.

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        RunLog
        """
        with np.load(Path(path), allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            diagnostics = {
                k[len("diag__"):]: data[k] for k in data.files if k.startswith("diag__")
            }
            arrays = {name: data[name] for name in ARRAY_FIELDS if name in data.files}
            return cls(
                **arrays,
                Ts=float(header["Ts"]),
                controller=header["controller"],
                robot=header["robot"],
                diagnostics=diagnostics,
                meta=header["meta"],
                labels=tuple(header.get("labels", ())),
                angles=tuple(header.get("angles", ())),
                **{name: REPORTS[name].from_dict(value)
                   for name, value in header.get("reports", {}).items()},
            )
