"""Estimator calibration from data: the Kalman filter's noise settings (and the cables'
damping) from a recorded log.

The Kalman filter (:class:`~cdpr_damping.estimation.KalmanFilter`) needs two kinds of noise:

* the **sensor noise** (``measurement_noise``, m and rad, std of a pose frame), taken from a
  recorded **rest segment**: with the platform at rest, what varies between frames is the
  noise. :func:`rest_noise` estimates it per axis from the first differences of the frames
  (``std(y_{k+1} - y_k) / sqrt(2)`` for white noise), robustly (the RMS within 4 sigmas of a
  median-absolute-deviation guess, so that marker swaps and lost frames do not count), which
  also ignores a slow residual swing or drift;
* the **process noise** (``process_noise``, N/sqrt(Hz) and N m/sqrt(Hz): how much the filter
  trusts its model), chosen by **maximising the likelihood of the innovations**: the filter
  replays the log (its frames and the commanded valve intervals) with candidate settings,
  and ``sum_k log N(nu_k; 0, S_k)`` over its innovations ``nu_k`` and their predicted
  covariances ``S_k`` (the filter's own :class:`~cdpr_damping.estimation.Innovation` values)
  is maximised over the
  per-axis densities (:func:`scipy.optimize.minimize`, Nelder-Mead on their logarithms,
  within a factor :data:`SEARCH_RANGE` of the start). Gross errors (marker swaps: frames far
  from the median of their neighbours, :func:`outliers`) are left out of every replay and
  the filter's gate is off, so that every candidate is scored on the same frames.

Optionally (``damping``) the **cables' damping**: the factor on every cable's ``f_c`` that
maximises the same likelihood (the least known parameter of a robot as built, and the one
whose error the fault detector reads as a valve's); the record then needs motion.

The data: a run log (``.npz`` from ``compare --save-logs`` or ``simulate``; its frames, the
commands and the robot's scenario) or a CSV of frames (column ``t`` in s, then the pose
coordinates by name, absolute, m and rad; no valve commands: valves taken as closed).

``cdpr-damping estimator-calibrate LOG`` prints the result as a TOML ``[estimator]`` snippet.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from . import _blas
from .errors import CdprError, SettingsError

__all__ = ["Calibration", "CalibrationError", "FrameData", "calibrate_estimator",
           "damped_robot", "frames_from_csv", "frames_from_log", "innovation_loglik", "load_frames",
           "outliers", "rest_noise"]

#: Median absolute deviation to standard deviation for a normal variable.
MAD_TO_STD = 1.4826
#: RMS of a standard normal variable restricted to |x| <= 4 (sqrt(1 - 8 phi(4) / erf(4/sqrt2))).
TRUNCATED_RMS_4SIGMA = math.sqrt(1.0 - 2 * 4.0 * math.exp(-8.0) / math.sqrt(2 * math.pi)
                                 / math.erf(4.0 / math.sqrt(2.0)))


@dataclass(frozen=True, eq=False)
class FrameData:
    """Recorded sensor frames, and the valve commands of the same run when known.

    Attributes
    ----------
    t : ndarray, shape (F,)
        Acquisition time of each frame, s, increasing.
    pose : ndarray, shape (F, n)
        Absolute pose of each frame, m and rad (NaN: lost).
    labels : tuple of str
        Pose coordinate names.
    source : str
        Where the frames come from.
    step_t, cmd_start : ndarray, shape (S,), optional
        Controller sample instants and the start of each commanded period, s.
    cmd_open, cmd_close : ndarray, shape (S, n_a), optional
        Commanded open interval of each valve in each period, s from its start.
    Ts : float
        Controller period, s (0 without commands).
    scenario : str
        Scenario name recorded in the log ("" for a CSV).
    """

    t: np.ndarray
    pose: np.ndarray
    labels: tuple[str, ...]
    source: str
    step_t: np.ndarray | None = None
    cmd_start: np.ndarray | None = None
    cmd_open: np.ndarray | None = None
    cmd_close: np.ndarray | None = None
    Ts: float = 0.0
    scenario: str = ""

    @property
    def has_commands(self) -> bool:
        """Whether the valve commands are known."""
        return self.step_t is not None and len(self.step_t) > 0


class CalibrationError(CdprError):
    """A log that cannot be calibrated from (names the file and what is wrong)."""


def frames_from_log(path: str | Path) -> FrameData:
    """The frames and commands of a run log (``.npz``).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    FrameData

    Raises
    ------
    CalibrationError
        The log holds no sensor frames (a run with the exact estimator).
    """
    from .runlog import RunLog

    log = RunLog.load(path)
    n = len(log.labels) or log.x.shape[1]
    if log.meas_t.size == 0:
        raise CalibrationError(f"run log {path}: no sensor frames (the run used the exact "
                               "estimator; record a run with [estimator] type = \"kalman\")")
    has_cmd = log.step_t.size > 0 and log.cmd_open.size > 0
    return FrameData(t=np.asarray(log.meas_t, float), pose=np.asarray(log.meas, float)[:, :n],
                     labels=tuple(log.labels), source=str(path),
                     step_t=np.asarray(log.step_t, float) if has_cmd else None,
                     cmd_start=np.asarray(log.cmd_start, float) if has_cmd else None,
                     cmd_open=np.asarray(log.cmd_open, float) if has_cmd else None,
                     cmd_close=np.asarray(log.cmd_close, float) if has_cmd else None,
                     Ts=float(log.Ts) if has_cmd else 0.0,
                     scenario=str(log.meta.get("scenario", "")))


def frames_from_csv(path: str | Path, labels: tuple[str, ...]) -> FrameData:
    """Frames from a CSV file: a column ``t`` (s) and one per pose coordinate (by name).

    Parameters
    ----------
    path : str or Path
    labels : tuple of str
        The robot's pose coordinate names (``("y", "z", "theta")``); empty cells are lost
        frames.

    Returns
    -------
    FrameData

    Raises
    ------
    CalibrationError
        A missing column, a non-number, or times that do not increase.
    """
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise CalibrationError(f"frames file {path}: {exc.strerror or exc}") from None
    need = ("t",) + tuple(labels)
    if not rows:
        raise CalibrationError(f"frames file {path}: no rows")
    missing = [c for c in need if c not in rows[0]]
    if missing:
        raise CalibrationError(f"frames file {path}: missing column(s) {', '.join(missing)} "
                               f"(need {', '.join(need)}; got {', '.join(rows[0])})")
    data = np.full((len(rows), len(need)), np.nan)
    for i, row in enumerate(rows):
        for j, c in enumerate(need):
            cell = (row[c] or "").strip()
            if cell == "" and c != "t":
                continue
            try:
                data[i, j] = float(cell)
            except ValueError:
                raise CalibrationError(f"frames file {path}: row {i + 2}, column {c!r}: not a "
                                       f"number (got {cell!r})") from None
    t = data[:, 0]
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise CalibrationError(f"frames file {path}: column 't' must increase strictly")
    return FrameData(t=t, pose=data[:, 1:], labels=tuple(labels), source=str(path))


def load_frames(path: str | Path, labels: tuple[str, ...] | None = None) -> FrameData:
    """A run log (``.npz``) or a CSV of frames (``.csv``, needs ``labels``).

    Parameters
    ----------
    path : str or Path
    labels : tuple of str, optional
        Pose coordinate names, for a CSV.

    Returns
    -------
    FrameData
    """
    path = Path(path)
    if not path.exists():
        raise CalibrationError(f"log {path}: no such file")
    if path.suffix == ".csv":
        if labels is None:
            raise CalibrationError(f"frames file {path}: give the robot (its pose labels)")
        return frames_from_csv(path, labels)
    if path.suffix == ".npz":
        return frames_from_log(path)
    raise CalibrationError(f"log {path}: expected a run log (.npz) or a CSV of frames (.csv)")


def _segment(data: FrameData, rest: tuple[float, float] | None) -> tuple[float, float]:
    if rest is None:  # the last quarter of the record: a run that has settled
        t0, t1 = data.t[0], data.t[-1]
        return float(t0 + 0.75 * (t1 - t0)), float(t1)
    a, b = (float(v) for v in rest)
    if not b > a:
        raise SettingsError("rest", "must be START < END, s", [a, b])
    return a, b


def rest_noise(data: FrameData, rest: tuple[float, float] | None = None
               ) -> tuple[np.ndarray, int, tuple[float, float]]:
    """Std of the sensor noise per axis from a rest segment (robust first differences).

    Parameters
    ----------
    data : FrameData
    rest : (float, float), optional
        The segment, s (default: the last quarter of the record).

    Returns
    -------
    std : ndarray, shape (n,)
        m and rad.
    frames : int
        Frames in the segment that were used (not lost).
    segment : (float, float)
        The segment, s.

    Raises
    ------
    CalibrationError
        Fewer than 20 usable consecutive pairs of frames in the segment.
    """
    a, b = _segment(data, rest)
    sel = (data.t >= a) & (data.t <= b)
    y = data.pose[sel]
    d = np.diff(y, axis=0)
    ok = np.all(np.isfinite(d), axis=1)
    if ok.sum() < 20:
        raise CalibrationError(f"log {data.source}: only {int(ok.sum())} usable pairs of "
                               f"frames in the rest segment {a:g}..{b:g} s (need 20)")
    d = d[ok] - np.median(d[ok], axis=0)
    # a robust first guess (MAD), then the RMS of the differences within 4 of its sigmas:
    # outliers (marker swaps) out, nearly the efficiency of the plain standard deviation
    sigma = np.maximum(MAD_TO_STD * np.median(np.abs(d), axis=0), 1e-300)
    inside = np.abs(d) <= 4.0 * sigma
    rms = np.sqrt(np.sum(np.where(inside, d, 0.0) ** 2, axis=0)
                  / np.maximum(inside.sum(axis=0), 1))
    rms /= TRUNCATED_RMS_4SIGMA  # the RMS of a normal variable cut at 4 sigma, corrected
    return rms / math.sqrt(2.0), int(np.all(np.isfinite(y), axis=1).sum()), (a, b)


#: A frame farther than this many noise standard deviations (on some axis) from the median of
#: its four neighbours is an outlier (a marker swap), left out of the likelihood.
OUTLIER_SIGMAS = 8.0


def outliers(data: FrameData, noise: np.ndarray) -> np.ndarray:
    """Frames far from the median of their neighbours (gross errors such as marker swaps).

    The test needs no model: over two frames either side the motion of a damped platform is
    far below the threshold (:data:`OUTLIER_SIGMAS` noise deviations), a marker swap is not.

    Parameters
    ----------
    data : FrameData
    noise : ndarray, shape (n,)
        Sensor noise std per axis, m and rad.

    Returns
    -------
    ndarray of bool, shape (F,)
    """
    y = data.pose
    F = len(y)
    out = np.zeros(F, dtype=bool)
    pad = np.full((2, y.shape[1]), np.nan)
    yp = np.vstack([pad, y, pad])
    neigh = np.stack([yp[0:F], yp[1:F + 1], yp[3:F + 3], yp[4:F + 4]])
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all neighbours lost
            med = np.nanmedian(neigh, axis=0)
        dev = np.abs(y - med) / np.asarray(noise, float)
    out = np.any(dev > OUTLIER_SIGMAS, axis=1)
    return out & np.all(np.isfinite(y), axis=1)


def _measurements(data: FrameData, keep: np.ndarray) -> list[Any]:
    from .sensing import Measurement

    pose = data.pose.copy()
    pose[~keep] = np.nan
    return [Measurement(float(t), p) for t, p in zip(data.t, pose, strict=True)]


def _replay(data: FrameData, scenario: Any, est_settings: Any, keep: np.ndarray,
            burn_in: float, robot: Any = None) -> tuple[float, int, np.ndarray]:
    """Run the filter over the frames; log-likelihood of the innovations, frames, rejected.
    ``robot``: the filter's model (default the scenario's)."""
    from .controllers.base import ValveCommand
    from .estimation import KalmanFilter

    robot = scenario.robot if robot is None else robot
    sensor = scenario.sensor
    kf = KalmanFilter(est_settings, sensor, robot, _model(robot), scenario.valves.told(),
                      scenario.Ts)
    t_first = data.t[0] + burn_in
    ll = 0.0
    count = 0
    rejected_t: list[float] = []

    def score(innovations: list[Any]) -> None:
        nonlocal ll, count
        for inn in innovations:
            if not inn.accepted:
                rejected_t.append(inn.t)
                continue
            if inn.t < t_first:
                continue
            _, logdet = np.linalg.slogdet(inn.S_inv)
            ll += 0.5 * (logdet - float(inn.nu @ inn.S_inv @ inn.nu)
                         - len(inn.nu) * math.log(2 * math.pi))
            count += 1

    frames = _measurements(data, keep)
    latency = sensor.latency
    if data.has_commands:
        assert data.step_t is not None and data.cmd_start is not None
        assert data.cmd_open is not None and data.cmd_close is not None
        j = 0
        for k, t in enumerate(data.step_t):
            batch = []
            while j < len(frames) and frames[j].t + latency <= t + 1e-9:
                batch.append(frames[j])
                j += 1
            c = float(data.cmd_start[k] - t)
            score(kf.update(batch))
            kf.command(float(t), float(t) + c, data.Ts,
                       ValveCommand(data.cmd_open[k], data.cmd_close[k]))
        score(kf.update(frames[j:]))
    else:
        score(kf.update(frames))
    return ll, count, np.array(rejected_t)


_MODELS: dict[int, Any] = {}


def _model(robot: Any) -> Any:
    from .linear import linearize

    key = id(robot)
    if key not in _MODELS:
        _MODELS.clear()
        _MODELS[key] = linearize(robot)
    return _MODELS[key]


@_blas.single_threaded_call
def innovation_loglik(data: FrameData, scenario: Any, est_settings: Any,
                      burn_in: float = 0.0, keep: np.ndarray | None = None,
                      robot: Any = None) -> tuple[float, int]:
    """Log-likelihood of the filter's innovations over a record, and the frames scored.

    Parameters
    ----------
    data : FrameData
    scenario : Scenario
        The robot, sensor (latency, rate), valves and period the record was made with.
    est_settings : EstimatorSettings
        The filter's settings (``type = "kalman"``).
    burn_in : float
        Seconds at the start not scored, s.
    keep : ndarray of bool, shape (F,), optional
        Frames to use (default: every frame that is not lost).
    robot : Robot, optional
        The filter's model (default: the scenario's robot).

    Returns
    -------
    loglik : float
        ``sum_k log N(nu_k; 0, S_k)`` over the accepted frames after the burn-in.
    frames : int
        The frames scored.
    """
    keep = np.all(np.isfinite(data.pose), axis=1) if keep is None else keep
    ll, count, _ = _replay(data, scenario, est_settings, keep, burn_in, robot)
    return ll, count


def damped_robot(robot: Any, scale: float) -> Any:
    """``robot`` with every cable's damping ``f_c`` times ``scale`` (nothing else changed).

    Parameters
    ----------
    robot : Robot
    scale : float
        Factor on the cables' damping, > 0.

    Returns
    -------
    Robot
    """
    from .plant import PlantSettings, build_plant

    return build_plant(robot, PlantSettings(f_c=float(scale)))


@dataclass(frozen=True)
class Calibration:
    """What :func:`calibrate_estimator` found.

    Attributes
    ----------
    measurement_noise : ndarray, shape (n,)
        Sensor noise std per axis, m and rad (from the rest segment).
    process_noise : ndarray, shape (n,)
        Process noise density per axis, N/sqrt(Hz) and N m/sqrt(Hz) (maximum likelihood).
    start_process_noise : ndarray, shape (n,)
        The settings the search started from (the scenario's).
    loglik_start, loglik : float
        Innovations' log-likelihood with the scenario's settings (its process noise, the
        measured sensor noise) and with the calibrated ones, over the same frames.
    frames : int
        Frames scored.
    rest_frames : int
        Frames in the rest segment.
    rest : (float, float)
        The rest segment, s.
    outliers : int
        Frames left out as gross errors (:func:`outliers`).
    evaluations : int
        Likelihood evaluations of the search.
    labels : tuple of str
    source : str
    at_bound : tuple of str
        Axes whose density ended at the search range's bound (the likelihood is flat or
        keeps rising there: the data do not pin that axis down).
    damping_scale : float or None
        With ``damping``: the factor on the robot's cable damping that the record fits best
        (the process noise is calibrated on the robot so damped); ``None`` when not asked.
    damping_f_c : ndarray or None
        The cables' damping that factor gives, N s/m (the robot file's ``f_c`` times it).
    damping_at_bound : bool
        The factor ended at :data:`DAMPING_RANGE`'s bound.
    """

    measurement_noise: np.ndarray
    process_noise: np.ndarray
    start_process_noise: np.ndarray
    loglik_start: float
    loglik: float
    frames: int
    rest_frames: int
    rest: tuple[float, float]
    outliers: int
    evaluations: int
    labels: tuple[str, ...]
    source: str
    at_bound: tuple[str, ...] = ()
    damping_scale: float | None = None
    damping_f_c: np.ndarray | None = None
    damping_at_bound: bool = False

    def toml(self) -> str:
        """The ``[estimator]`` settings as TOML lines to paste into a scenario.

        Returns
        -------
        str
        """
        def vec(a: np.ndarray) -> str:
            return "[" + ", ".join(f"{v:.3g}" for v in a) + "]"

        units = ", ".join("N m/sqrt(Hz)" if lab in ("theta", "phi", "psi") else "N/sqrt(Hz)"
                          for lab in self.labels)
        noise_units = ", ".join("rad" if lab in ("theta", "phi", "psi") else "m"
                                for lab in self.labels)
        out = (f"[estimator]  # calibrated by cdpr-damping estimator-calibrate from "
               f"{Path(self.source).name}\n"
               f'type = "kalman"\n'
               f"measurement_noise = {vec(self.measurement_noise)}   # {noise_units} (std; "
               f"rest segment {self.rest[0]:g}..{self.rest[1]:g} s)\n"
               f"process_noise = {vec(self.process_noise)}   # {units} (innovations' "
               "maximum likelihood)\n")
        if self.damping_scale is not None and self.damping_f_c is not None:
            out += (f"# the cables' damping: the record fits {self.damping_scale:.3g} times the "
                    f"robot file's; in the robot file, each cable's\n"
                    f"# f_c = [{', '.join(f'{v:.4g}' for v in self.damping_f_c)}]   "
                    "# N s/m (this process noise was "
                    "calibrated with it)\n")
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly summary.

        Returns
        -------
        dict
        """
        return {"source": self.source, "labels": list(self.labels),
                "measurement_noise": self.measurement_noise.tolist(),
                "process_noise": self.process_noise.tolist(),
                "start_process_noise": self.start_process_noise.tolist(),
                "loglik_start": self.loglik_start, "loglik": self.loglik,
                "frames": self.frames, "rest_frames": self.rest_frames,
                "rest": list(self.rest), "outliers": self.outliers,
                "evaluations": self.evaluations, "at_bound": list(self.at_bound),
                "damping_scale": self.damping_scale,
                "damping_f_c": None if self.damping_f_c is None else self.damping_f_c.tolist(),
                "damping_at_bound": self.damping_at_bound}

    def text(self) -> str:
        """A human-readable summary, the TOML snippet last.

        Returns
        -------
        str
        """
        def row(name: str, values: np.ndarray, scale: float, unit: str) -> str:
            return f"  {name:<32s}" + "".join(f"{scale * v:12.4g}" for v in values) + f"  {unit}"

        head = "  " + " " * 32 + "".join(f"{lab:>12s}" for lab in self.labels)
        lines = [f"estimator calibration from {self.source}",
                 f"  sensor noise from the rest segment {self.rest[0]:g}..{self.rest[1]:g} s "
                 f"({self.rest_frames} frames); process noise by the innovations' likelihood "
                 f"over {self.frames} frames ({self.outliers} outliers left out, "
                 f"{self.evaluations} evaluations)",
                 head,
                 row("sensor noise std", self.measurement_noise, 1e3, "mm, mrad"),
                 row("process noise (start)", self.start_process_noise, 1.0,
                     "N/sqrt(Hz), N m/sqrt(Hz)"),
                 row("process noise (calibrated)", self.process_noise, 1.0,
                     "N/sqrt(Hz), N m/sqrt(Hz)"),
                 f"  log-likelihood of the innovations: {self.loglik_start:.1f} (start) -> "
                 f"{self.loglik:.1f} (calibrated), {(self.loglik - self.loglik_start):+.1f}"]
        if self.damping_scale is not None:
            lines.insert(-1, f"  cable damping: {self.damping_scale:.4g} times the robot "
                             "file's (the innovations' likelihood; the calibrated "
                             "log-likelihood below is on the robot so damped)")
        if self.damping_at_bound:
            lines.append(f"  warning: the cable damping's factor ended at the search bound "
                         f"({DAMPING_RANGE[0]:g} or {DAMPING_RANGE[1]:g}): the record does "
                         "not pin it down (it needs motion: a free decay or a damped run)")
        if self.at_bound:
            lines.append(f"  warning: the process noise of {', '.join(self.at_bound)} ended at "
                         f"the search bound ({SEARCH_RANGE:g} times or 1/{SEARCH_RANGE:g} of "
                         "the start): the record does not pin it down; a longer record with "
                         "more motion on that axis, or keep the start value")
        lines += ["", self.toml().rstrip()]
        return "\n".join(lines)


#: The process-noise search stays within this factor of the starting densities either way.
SEARCH_RANGE = 100.0

#: The cable damping's factor is searched within these bounds (``damping``).
DAMPING_RANGE = (0.1, 10.0)


@_blas.single_threaded_call
def calibrate_estimator(data: FrameData, scenario: Any, rest: tuple[float, float] | None = None,
                        burn_in: float = 0.0, max_evaluations: int = 80,
                        measurement_noise: np.ndarray | None = None,
                        damping: bool = False) -> Calibration:
    """Sensor noise from a rest segment, process noise by the innovations' likelihood, and
    optionally the cables' damping.

    Parameters
    ----------
    data : FrameData
        The record (:func:`load_frames`).
    scenario : Scenario
        Robot, sensor timing, valves and the starting ``[estimator]`` settings (its
        ``type`` need not be ``"kalman"``; its other settings are kept).
    rest : (float, float), optional
        Rest segment, s (default: the last quarter of the record).
    burn_in : float
        Seconds at the start not scored, s (default none: the start is scored with the
        filter's own initial uncertainty, and the transient is where the data say most about
        the model).
    max_evaluations : int
        Budget of the likelihood search (replays of the record). The search stays within
        :data:`SEARCH_RANGE` of the starting densities; a result at that bound is reported
        (``Calibration.at_bound``).
    measurement_noise : ndarray, optional
        Use this sensor noise (m, rad) instead of measuring it.
    damping : bool
        Also find the factor on every cable's damping ``f_c`` that the record fits best
        (bounded scalar search on its logarithm within :data:`DAMPING_RANGE`, to 0.5 %):
        at the starting process noise, then the process noise on the robot so damped, then
        the factor again at that noise. Cable damping is the least known parameter of a
        robot as built, and the fault detector reads its error as a valve's (the manual's
        fault-detector page). The record needs motion (a free decay, a damped run); at
        rest it says nothing of the damping.

    Returns
    -------
    Calibration
    """
    from scipy.optimize import minimize

    from . import settings as chk

    n = scenario.robot.n
    if len(data.labels) != n or data.pose.shape[1] != n:
        raise CalibrationError(f"log {data.source}: {data.pose.shape[1]} pose coordinates, "
                               f"robot {scenario.robot.name} has {n}")
    if measurement_noise is None:
        noise, rest_frames, seg = rest_noise(data, rest)
    else:
        noise, rest_frames, seg = np.asarray(measurement_noise, float), 0, _segment(data, rest)
    from .estimation import NOISE_FLOOR

    noise = np.maximum(noise, NOISE_FLOOR)
    base = scenario.estimator
    base = replace(base, type="kalman", measurement_noise=noise.tolist())
    q0 = np.asarray(chk.sized(base.process_noise, n, "process_noise"), float)
    usable = np.all(np.isfinite(data.pose), axis=1)
    keep = usable & ~outliers(data, noise)  # the same frames for every candidate
    no_gate = replace(base, gate=0.0)
    evaluations = [0]

    def nll(log_q: np.ndarray, robot: Any = scenario.robot) -> float:
        evaluations[0] += 1
        q = np.exp(log_q)
        ll, count, _ = _replay(data, scenario, replace(no_gate, process_noise=q.tolist()),
                               keep, burn_in, robot)
        return -ll if count else math.inf

    def fit_damping(q: np.ndarray) -> float:
        from scipy.optimize import minimize_scalar

        settings = replace(no_gate, process_noise=q.tolist())

        def nll_c(log_c: float) -> float:
            evaluations[0] += 1
            ll, count, _ = _replay(data, scenario, settings, keep, burn_in,
                                   damped_robot(scenario.robot, math.exp(log_c)))
            return -ll if count else math.inf

        lo, hi = (math.log(v) for v in DAMPING_RANGE)
        res_c = minimize_scalar(nll_c, bounds=(lo, hi), method="bounded",
                                options={"xatol": 0.005})
        return math.exp(float(res_c.x))

    x0 = np.log(q0)
    ll_start = -nll(x0)
    scale = None
    model = scenario.robot  # the filter's model: damped by the fitted factor
    if damping:
        scale = fit_damping(q0)
        model = damped_robot(scenario.robot, scale)
    simplex = np.vstack([x0] + [x0 + np.log(3.0) * np.eye(n)[i] for i in range(n)])
    span = math.log(SEARCH_RANGE)
    res = minimize(nll, x0, args=(model,), method="Nelder-Mead",
                   bounds=[(v - span, v + span) for v in x0],
                   options={"initial_simplex": simplex, "maxfev": max_evaluations,
                            "xatol": 0.05, "fatol": 0.1})
    # (with the damping, x0 was not scored on the damped robot, but the simplex holds it)
    best = res.x if (damping or res.fun <= -ll_start) else x0
    at_bound = [data.labels[i] for i in range(n) if abs(best[i] - x0[i]) >= 0.98 * span]
    if damping:
        scale = fit_damping(np.exp(best))
        model = damped_robot(scenario.robot, scale)
    ll_best, frames = innovation_loglik(data, scenario, replace(
        no_gate, process_noise=np.exp(best).tolist()), burn_in, keep, model)
    return Calibration(measurement_noise=noise, process_noise=np.exp(best),
                       start_process_noise=q0, loglik_start=ll_start, loglik=ll_best,
                       frames=frames, rest_frames=rest_frames, rest=seg,
                       outliers=int(usable.sum() - keep.sum()), evaluations=evaluations[0],
                       labels=tuple(data.labels), source=data.source,
                       at_bound=tuple(at_bound), damping_scale=scale,
                       damping_f_c=None if scale is None else scale * np.asarray(
                           scenario.robot.f_c, float),
                       damping_at_bound=scale is not None and any(
                           abs(math.log(scale / v)) < 0.01 for v in DAMPING_RANGE))
