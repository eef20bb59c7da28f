"""State estimation: from sensor frames to the state the controllers act on.

Two estimators (``[estimator] type``):

* ``"exact"``: the controller sees the true state (deviation from the *nominal* rest pose),
  as in the paper: the ideal world.
* ``"kalman"``: a Kalman filter on the nominal linear model (with the cables' damping),
  driven by what the valves were commanded: the exact open interval of each valve in each
  period, through the valve model the controllers are told (delays, minimum pulses, the
  effective delay of the thrust transient), so that PWM's partial periods are modelled, not
  averaged away. Its state is ``[dx, xdot]`` plus, by default, a constant generalised force
  ``d`` (N, N m; ``offset = true``): the model error that makes the real robot rest
  elsewhere than the model says, as offset-free MPC estimates it. The controllers get the
  state relative to the estimated rest pose ``dx_s = K_x^-1 d`` (and the rates), so they damp
  around the real rest pose instead of spending gas pushing towards the model's. With an IMU
  it also estimates the gyroscope and accelerometer biases.

The filter runs at the measurement times (acquisition time stamps): it propagates exactly
between them (matrix exponentials in modal form, inputs integrated over each valve's open
intervals), rejects a frame that is lost (NaN) or whose innovation is an outlier (a
chi-square gate) and keeps going on the prediction, and predicts from the last frame over the
latency and the controller's computation delay to the instant the command takes effect.
Its gain is the steady-state one from the DARE (:func:`~cdpr_damping.linear.filter_riccati`)
at the sensor's period (default: after a time-varying start from the initial uncertainty,
until the covariance has converged to the DARE's), or time-varying throughout
(``gain = "time-varying"``). A gate never locks the filter out: after ``max_rejections``
frames rejected in a row the next one is taken with a fresh uncertainty.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Protocol, runtime_checkable

import numpy as np
import scipy.linalg

from . import settings as chk
from .actuators import ActuatorBelief
from .controllers.base import ValveCommand
from .errors import SettingsError
from .kinematics import euler_rate_matrix, rotation_matrix
from .linear import LinearModel, continuous_matrices, filter_riccati, van_loan, zoh_pair
from .robot import Robot
from .sensing import Measurement, SensorSettings, imu_size
from .settings import Settings
from .valves import ValveDriver, ValveSettings

__all__ = ["ESTIMATORS", "ESTIMATOR_TYPES", "Estimator", "EstimatorSettings", "EstimatorType",
           "ExactEstimator", "Innovation", "KalmanFilter", "ModalPropagator",
           "make_estimator"]

GAINS: tuple[str, ...] = ("steady", "time-varying")
#: Smallest measurement noise standard deviation the filter assumes (a perfect sensor is
#: designed for 10 micrometres / microradians: the rest-pose offset, then the fastest state,
#: stays far slower than the oscillation it must not absorb).
NOISE_FLOOR = 1e-5


@dataclass(frozen=True, eq=False)
class EstimatorSettings(Settings):
    """How the controllers' state is obtained (default: the exact state).

    Parameters
    ----------
    type : {"exact", "kalman"}
        The true state, or a Kalman filter on the sensor frames.
    gain : {"steady", "time-varying"}
        Steady-state gain (DARE at the sensor period) or the time-varying filter.
    process_noise : float or sequence of float
        Spectral density of an unmodelled generalised force on each axis, N/sqrt(Hz)
        (N m/sqrt(Hz) on angles): how much the filter trusts its model.
    offset : bool
        Estimate a constant generalised force (the rest-pose offset of the real robot).
    offset_noise : float or sequence of float
        How fast the rest pose may drift: random-walk density of the rest-pose offset per
        axis, m/sqrt(s) and rad/sqrt(s) (the filter's force state moves by ``K_x`` times it).
        It sets how fast the offset is learnt: about ``(offset_noise / pose_noise)^(-1/2)``
        seconds.
    imu_bias : bool
        Estimate the IMU biases (when the sensor has an IMU).
    bias_noise : float
        Random-walk density of the IMU biases (rad/s or m/s^2 per sqrt(s)).
    gate : float
        Outlier gate in standard deviations (a frame whose innovation is less likely than a
        ``gate``-sigma event of a normal variable is rejected); 0 disables it.
    max_rejections : int
        After this many consecutive frames rejected by the gate, the next one is taken: the
        filter, not the sensor, is then wrong (e.g. before it has learnt the rest-pose offset),
        and a gate must not lock it out.
    predict : bool
        Predict over the latency and the computation delay (default). False: hand the
        controllers the estimate at the last frame's time, as if it were now.
    cable_damping : bool
        Model the cables' damping (known, nominal) in the filter.
    measurement_noise : float, sequence of float or None
        Pose noise std the filter assumes, m and rad (default: the sensor's).
    initial_pose_std, initial_rate_std, initial_offset_std : float
        Uncertainty of the initial estimate (the first frame's pose, zero rates, zero
        offset), m (rad), m/s (rad/s) and N (N m). The filter starts time-varying from it
        and, with ``gain = "steady"``, switches to the steady gain once its covariance has
        converged to the DARE's.
    """

    type: str = "exact"
    gain: str = "steady"
    process_noise: Any = 0.01
    offset: bool = True
    offset_noise: Any = 3e-4
    imu_bias: bool = True
    bias_noise: float = 1e-3
    gate: float = 5.0
    max_rejections: int = 3
    predict: bool = True
    cable_damping: bool = True
    measurement_noise: Any = None
    initial_pose_std: float = 0.05
    initial_rate_std: float = 0.3
    initial_offset_std: float = 5.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "type", chk.choice(self.type, "type", tuple(ESTIMATOR_TYPES)))
        set_(self, "gain", chk.choice(self.gain, "gain", GAINS))
        set_(self, "process_noise", chk.std(self.process_noise, "process_noise"))
        for name in ("offset", "imu_bias", "predict", "cable_damping"):
            set_(self, name, chk.boolean(getattr(self, name), name))
        set_(self, "offset_noise", chk.std(self.offset_noise, "offset_noise"))
        set_(self, "bias_noise", chk.std(self.bias_noise, "bias_noise", vector_ok=False))
        set_(self, "gate", chk.number(self.gate, "gate", low=0.0))
        if self.measurement_noise is not None:
            set_(self, "measurement_noise", chk.std(self.measurement_noise,
                                                    "measurement_noise"))
        set_(self, "max_rejections", chk.integer(self.max_rejections, "max_rejections", low=0))
        for name in ("initial_pose_std", "initial_rate_std", "initial_offset_std"):
            set_(self, name, chk.number(getattr(self, name), name, low=0.0, low_open=True,
                                        high=chk.STD_MAX))

    def check_robot(self, robot: Robot) -> None:
        """Refuse per-axis values of the wrong size.

        Parameters
        ----------
        robot : Robot

        Raises
        ------
        SettingsError
        """
        chk.sized(self.process_noise, robot.n, "process_noise")
        chk.sized(self.offset_noise, robot.n, "offset_noise")
        if self.measurement_noise is not None:
            chk.sized(self.measurement_noise, robot.n, "measurement_noise")


class ModalPropagator:
    """Exact propagation of ``z' = A z + B u(t)`` for piecewise-constant ``u``, in modal form.

    ``A = V diag(lam) V^-1`` (checked; a defective or badly conditioned ``A`` falls back to
    matrix exponentials): ``e^{A h} = V e^{lam h} V^-1`` and the response to an input held on
    ``[s, e]`` and observed at ``t`` is ``(Gamma(t - s) - Gamma(t - e)) B`` with
    ``Gamma(h) = int_0^h e^{A r} dr = V diag((e^{lam h} - 1) / lam) V^-1``.

    Parameters
    ----------
    A : ndarray, shape (m, m)
    B : ndarray, shape (m, p)
    """

    def __init__(self, A: np.ndarray, B: np.ndarray):
        self.A = np.asarray(A, float)
        self.B = np.asarray(B, float)
        lam, V = scipy.linalg.eig(self.A)
        self.modal = bool(np.isfinite(np.linalg.cond(V)) and np.linalg.cond(V) < 1e8)
        if self.modal:
            Vinv = np.linalg.inv(V)
            err = np.abs((V * lam) @ Vinv - self.A).max()
            self.modal = err <= 1e-8 * max(1.0, np.abs(self.A).max())
        if self.modal:
            self.lam, self.V, self.Vinv = lam, V, Vinv
            self.VinvB = Vinv @ self.B
            self._zero = np.abs(lam) < 1e-12
            self._any_zero = bool(self._zero.any())

    # A run asks for few distinct durations (about 100 pulse offsets and 20 frame intervals in
    # a 4 s real-robot run, against 20 000 calls): both diagonals are kept, read-only.
    @lru_cache(maxsize=1024)  # noqa: B019 - bounded; a few propagators per run
    def _gamma_diag(self, h: float) -> np.ndarray:
        lam = self.lam
        if not self._any_zero:  # the same numbers, without two np.where per call
            out = np.expm1(lam * h) / lam
        else:
            safe = np.where(self._zero, 1.0, lam)
            out = np.where(self._zero, h, np.expm1(lam * h) / safe)
        out.setflags(write=False)
        return out

    @lru_cache(maxsize=256)  # noqa: B019 - bounded; a few propagators per run
    def _exp_diag(self, h: float) -> np.ndarray:
        out = np.exp(self.lam * h)
        out.setflags(write=False)
        return out

    @lru_cache(maxsize=256)  # noqa: B019 - one propagator per run, a few distinct steps
    def _expm_pair(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        return zoh_pair(self.A, np.eye(self.A.shape[0]), h)

    def transition(self, h: float) -> np.ndarray:
        """``e^{A h}``.

        Parameters
        ----------
        h : float
            Time step, s.

        Returns
        -------
        ndarray
        """
        if self.modal:
            return np.real((self.V * self._exp_diag(h)) @ self.Vinv)
        return self._expm_pair(round(h, 12))[0]

    def column_responses(self, h: float, s: float, e: float) -> np.ndarray:
        """The state after ``h`` seconds from zero with input ``i`` held at 1 on ``[s, e]``,
        for every input ``i`` at once: row ``i`` is ``propagate(0, h, [(i, s, e, 1)])``.

        Parameters
        ----------
        h : float
            Duration, s.
        s, e : float
            The input's interval, ``0 <= s <= e <= h`` (times from the start), s.

        Returns
        -------
        ndarray, shape (p, m)
        """
        if self.modal:
            g = self._gamma_diag(h - s) - self._gamma_diag(h - e)
            return np.real(self.V @ (g[:, None] * self.VinvB)).T
        g = self._expm_pair(round(h - s, 12))[1] - self._expm_pair(round(h - e, 12))[1]
        return (g @ self.B).T

    def propagate(self, z: np.ndarray, h: float,
                  pulses: list[tuple[int, float, float, float]]) -> np.ndarray:
        """``z`` after ``h`` seconds with input ``i`` held at ``level`` on ``[s, e]``.

        Parameters
        ----------
        z : ndarray, shape (m,)
            State at the start.
        h : float
            Duration, s.
        pulses : list of (int, float, float, float)
            ``(input index, s, e, level)`` with ``0 <= s <= e <= h`` (times from the start).

        Returns
        -------
        ndarray, shape (m,)
        """
        if self.modal:
            q = self._exp_diag(h) * (self.Vinv @ z)
            for i, s, e, level in pulses:
                q = q + level * (self._gamma_diag(h - s) - self._gamma_diag(h - e)) \
                    * self.VinvB[:, i]
            return np.real(self.V @ q)
        out = self.transition(h) @ z
        for i, s, e, level in pulses:
            g = self._expm_pair(round(h - s, 12))[1] - self._expm_pair(round(h - e, 12))[1]
            out = out + level * (g @ self.B[:, i])
        return out




@dataclass(frozen=True, eq=False)
class Innovation:
    """One frame's innovation, as the Kalman filter returns it (what a fault monitor tests).

    Attributes
    ----------
    t_prev : float
        Time of the filter's state before the frame, s.
    t : float
        Time of the frame, s.
    nu : ndarray, shape (m,)
        Innovation (measurement minus prediction), SI units of the measurement.
    S_inv : ndarray, shape (m, m)
        Inverse of its covariance under no fault.
    H : ndarray, shape (m, nz)
        Measurement matrix.
    gain : ndarray, shape (nz, m)
        The gain the filter used (or would have used, for a rejected frame).
    accepted : bool
        Whether the filter took the frame (else the gate rejected it).
    rejected_in_a_row : int
        Frames rejected in a row including this one (0 when accepted).
    converged : bool
        Whether the filter's covariance had reached the steady one before this frame.
    resyncs : int
        Resynchronisations so far (including one on this frame).
    rates : ndarray, shape (n,) or None
        The filter's mean rates over ``[t_prev, t)`` (m/s, rad/s): the mean of its estimate
        at ``t_prev`` and its prediction at ``t``.
    """

    t_prev: float
    t: float
    nu: np.ndarray
    S_inv: np.ndarray
    H: np.ndarray
    gain: np.ndarray
    accepted: bool
    rejected_in_a_row: int
    converged: bool
    resyncs: int
    rates: np.ndarray | None = None


@runtime_checkable
class Estimator(Protocol):
    """What the controller side needs of an estimator (see :data:`ESTIMATOR_TYPES`).

    Attributes
    ----------
    name : str
        Its type (a key of :data:`ESTIMATOR_TYPES`).
    needs_frames : bool
        Whether it reads sensor frames (the robot side then runs the sensor).
    gives_innovations : bool
        Whether :meth:`update` returns innovations (a fault monitor then tests them; else
        it tests the exact state's residual).
    processed, rejected, resyncs : int
        Frames processed, rejected, resynchronisations.
    """

    name: str
    needs_frames: bool
    gives_innovations: bool
    processed: int
    rejected: int
    resyncs: int

    def update(self, frames: list[Measurement]) -> list[Innovation]:
        """Process the frames delivered since the last call, oldest first.

        Parameters
        ----------
        frames : list of Measurement

        Returns
        -------
        list of Innovation
            The innovations of the frames tested (empty for an estimator without any).
        """
        ...

    def predict(self, t_now: float, t_target: float, true_state: np.ndarray | None
                ) -> np.ndarray:
        """The state ``[dx, xdot]`` the controllers act on.

        Parameters
        ----------
        t_now : float
            Sample time, s.
        t_target : float
            Time the coming command takes effect, s.
        true_state : ndarray or None
            The true absolute state (only the ideal world's exact estimator reads it).

        Returns
        -------
        ndarray, shape (2 n,)
            m, rad, m/s, rad/s.
        """
        ...

    def estimate_time(self, t_now: float, t_target: float) -> float:
        """The time the estimate refers to, s.

        Parameters
        ----------
        t_now, t_target : float
            Sample time and the time the command takes effect, s.

        Returns
        -------
        float
        """
        ...

    def command(self, t_now: float, t_start: float, Ts: float, cmd: ValveCommand) -> None:
        """Record a period's command.

        Parameters
        ----------
        t_now, t_start, Ts : float
            Time of the command, start of its period, period (s).
        cmd : ValveCommand
        """
        ...

    @property
    def offset_pose(self) -> np.ndarray:
        """Estimated rest-pose offset from the nominal one, m and rad."""
        ...


class _Estimates:
    """:meth:`estimate`, the one sequence of an estimator's sample: its ``update`` on the
    new frames, then its ``predict``."""

    def estimate(self, t_now: float, t_target: float, true_state: np.ndarray | None,
                 frames: list[Measurement]) -> np.ndarray:
        """Process the new frames, then the state the controllers act on (:meth:`update`
        then :meth:`predict`).

        Parameters
        ----------
        t_now : float
            Sample time, s.
        t_target : float
            Time the coming command takes effect (``t_now`` + computation delay), s.
        true_state : ndarray or None
            Absolute ``[x, xdot]`` of the plant now (only the exact estimator reads it).
        frames : list of Measurement
            Frames delivered since the last call, oldest first.

        Returns
        -------
        ndarray, shape (2 n,)
            The deviation ``[dx, xdot]`` from the (estimated) rest pose, m, rad, m/s, rad/s.
        """
        self.update(frames)  # type: ignore[attr-defined]
        return self.predict(t_now, t_target, true_state)  # type: ignore[attr-defined]


class ExactEstimator(_Estimates):
    """The true state, relative to the nominal rest pose (the ideal world).

    Parameters
    ----------
    x_e : ndarray, shape (n,)
        Nominal rest pose the controllers' deviation is measured from.
    """

    name = "exact"
    needs_frames = False
    gives_innovations = False

    def __init__(self, x_e: np.ndarray):
        self.x_e = np.asarray(x_e, float)
        self.n = len(self.x_e)
        self.rejected = 0
        self.processed = 0
        self.resyncs = 0

    def command(self, t_now: float, t_start: float, Ts: float, cmd: ValveCommand) -> None:
        """Nothing to do (the exact estimator does not model the inputs).

        Parameters
        ----------
        t_now, t_start, Ts : float
        cmd : ValveCommand
        """

    def update(self, frames: list[Measurement]) -> list[Innovation]:
        """Nothing to process (no frames are read).

        Parameters
        ----------
        frames : list of Measurement
            Unused.

        Returns
        -------
        list of Innovation
            Empty.
        """
        return []

    def predict(self, t_now: float, t_target: float, true_state: np.ndarray | None
                ) -> np.ndarray:
        """The true state ``[x - x_e, xdot]`` at ``t_now``.

        Parameters
        ----------
        t_now, t_target : float
            Sample time and the time the command takes effect, s (unused).
        true_state : ndarray
            Absolute ``[x, xdot]`` of the plant now.

        Returns
        -------
        ndarray, shape (2 n,)
        """
        out = np.array(true_state, float)
        out[: self.n] -= self.x_e
        return out

    def estimate_time(self, t_now: float, t_target: float) -> float:
        """The time the estimate refers to: the sample time, s.

        Parameters
        ----------
        t_now, t_target : float
            Sample time and the time the command takes effect, s.

        Returns
        -------
        float
        """
        return t_now

    @property
    def offset_pose(self) -> np.ndarray:
        """Estimated rest-pose offset from the nominal one: none."""
        return np.zeros(self.n)


class KalmanFilter(_Estimates):
    """Kalman filter on the nominal linear model, with the commanded valve intervals.

    Parameters
    ----------
    settings : EstimatorSettings
    sensor : SensorSettings
        The sensor the frames come from (noise, rate, IMU).
    robot : Robot
        The nominal robot (the model the controllers know).
    model : LinearModel
        Its continuous linear model (the filter adds the cable damping if asked).
    valves : ValveSettings
        The valves as the controllers are told (see :meth:`ValveSettings.told`).
    Ts : float
        Controller period, s.
    belief : ActuatorBelief, optional
        What the controller side believes of the valves (tank factor, health): the filter
        reads the thrust of each valve from it (default: a fresh, all-healthy belief).
    """

    name = "kalman"
    needs_frames = True
    gives_innovations = True

    def __init__(self, settings: EstimatorSettings, sensor: SensorSettings, robot: Robot,
                 model: LinearModel, valves: ValveSettings, Ts: float,
                 belief: ActuatorBelief | None = None):
        settings.check_robot(robot)
        sensor.check_robot(robot)
        self.settings, self.sensor, self.robot = settings, sensor, robot
        n, n_a = robot.n, robot.n_a
        self.n, self.nx, self.n_a = n, 2 * n, n_a
        M = model.M
        Minv = np.linalg.inv(M)
        D = model.D_x if settings.cable_damping and np.any(model.D_x) else None
        if settings.cable_damping and D is None:
            from .statics import damping_matrix

            D = damping_matrix(robot)
        A, B = continuous_matrices(M, model.K_x, D, model.W_ax)
        blocks = [("x", 2 * n)]
        if settings.offset:
            blocks.append(("offset", n))
        n_g, n_acc = imu_size(robot)
        imu = sensor.imu
        if imu and settings.imu_bias:
            blocks += [("gyro_bias", n_g), ("accel_bias", n_acc)]
        self.slices: dict[str, slice] = {}
        start = 0
        for name, size in blocks:
            self.slices[name] = slice(start, start + size)
            start += size
        nz = self.nz = start
        Az = np.zeros((nz, nz))
        Az[: 2 * n, : 2 * n] = A
        Bz = np.zeros((nz, n_a))
        Bz[: 2 * n] = B
        Gz = np.zeros((nz, nz))
        qc = np.zeros(nz)
        xs = slice(n, 2 * n)
        Gz[xs, xs] = Minv
        qc[xs] = chk.sized(settings.process_noise, n, "process_noise") ** 2
        if settings.offset:
            o = self.slices["offset"]
            Az[xs, o] = Minv
            Gz[o, o] = model.K_x  # a drift of the rest pose is a drift K_x dx of the force
            qc[o] = chk.sized(settings.offset_noise, n, "offset_noise") ** 2
        for name in ("gyro_bias", "accel_bias"):
            if name in self.slices:
                b = self.slices[name]
                Gz[b, b] = np.eye(b.stop - b.start)
                qc[b] = settings.bias_noise ** 2
        self.Az, self.Bz = Az, Bz
        self.GQG = Gz @ np.diag(qc) @ Gz.T
        self.A, self.Ex = A, np.vstack([np.zeros((n, n)), Minv])
        # measurement model: pose, then gyroscope and accelerometer
        pose_std = (sensor.pose_noise if settings.measurement_noise is None
                    else settings.measurement_noise)
        rows = [np.hstack([np.eye(n), np.zeros((n, nz - n))])]
        Drows = [np.zeros((n, n_a))]
        std = [np.maximum(chk.sized(pose_std, n, "measurement_noise"), NOISE_FLOOR)]
        const = [np.zeros(n)]
        if imu:
            Hg, Ha, Da, ca = self._imu_rows(robot, Az, Bz)
            rows += [Hg, Ha]
            Drows += [np.zeros((n_g, n_a)), Da]
            std += [np.full(n_g, max(sensor.gyro_noise, NOISE_FLOOR)),
                    np.full(n_acc, max(sensor.accel_noise, NOISE_FLOOR))]
            const += [np.zeros(n_g), ca]
        self.H = np.vstack(rows)
        self.Dm = np.vstack(Drows)
        self.R = np.diag(np.concatenate(std) ** 2)
        self.const = np.concatenate(const)
        self.n_pose = n
        self.prop = ModalPropagator(Az, Bz)
        self.period = sensor.period(Ts)
        from scipy.special import erfc  # here: scipy.stats takes 0.3 s to import
        from scipy.stats import chi2

        self.threshold = (chi2.isf(float(erfc(settings.gate / math.sqrt(2.0))),
                                   self.H.shape[0]) if settings.gate > 0 else math.inf)
        self.driver = ValveDriver(n_a, valves)
        #: what the filter is told of the valves (shared with the controller side)
        self.belief = ActuatorBelief(robot.T_max, valves) if belief is None else belief
        # steady-state gain: the DARE at the sensor period
        Phi, Qd = van_loan(Az, self.GQG, self.period)
        try:
            self.P_steady = filter_riccati(Phi, self.H, Qd, self.R)
        except (np.linalg.LinAlgError, ValueError) as err:
            raise SettingsError(
                "estimator", "no steady-state Kalman gain for these noise settings (the "
                "Riccati equation has no finite solution: the measurement noise, "
                "sensor.pose_noise or estimator.measurement_noise, is too large against "
                f"estimator.process_noise and offset_noise; scipy: {err})") from err
        S = self.H @ self.P_steady @ self.H.T + self.R
        self.K_steady = np.linalg.solve(S, self.H @ self.P_steady).T
        self.S_steady = S
        self._S_inv_steady = np.linalg.inv(S)  # read each frame while the gain is steady
        self.P_post = (np.eye(nz) - self.K_steady @ self.H) @ self.P_steady
        # rest pose of a constant force d: A x + E d = 0
        self._rest = -np.linalg.solve(A, self.Ex)[:n]
        self.reset()

    def _imu_rows(self, robot: Robot, Az: np.ndarray, Bz: np.ndarray):
        """Linearised gyroscope and accelerometer rows at the nominal rest pose."""
        n, d, nz = robot.n, robot.d, self.nz
        x_e = robot.x_e
        R = rotation_matrix(robot, x_e)
        n_g, n_acc = imu_size(robot)
        Hg = np.zeros((n_g, nz))
        if robot.kind == "planar":
            Hg[0, n + 2] = 1.0
        else:
            Hg[:, n + d:2 * n] = R.T @ euler_rate_matrix(robot, x_e)
        g = robot.gravity_vector
        # specific force R^T (pddot - g): pddot rows of the model, and the tilt of gravity
        Ha = R.T @ Az[n:n + d]
        Da = R.T @ Bz[n:n + d]
        eps = 1e-6
        for j in range(d, n):
            xp, xm = x_e.copy(), x_e.copy()
            xp[j] += eps
            xm[j] -= eps
            Ha[:, j] += (rotation_matrix(robot, xp).T @ (-g) - rotation_matrix(robot, xm).T
                         @ (-g)) / (2 * eps)
        if "gyro_bias" in self.slices:
            Hg[:, self.slices["gyro_bias"]] = np.eye(n_g)
            Ha[:, self.slices["accel_bias"]] = np.eye(n_acc)
        return Hg, Ha, Da, R.T @ (-g)

    def reset(self) -> None:
        """Zero estimate at time 0 with the initial uncertainty; valves closed."""
        s = self.settings
        n = self.n
        self.z = np.zeros(self.nz)
        self.t = 0.0
        p0 = np.zeros(self.nz)
        p0[:n] = s.initial_pose_std ** 2
        p0[n:2 * n] = s.initial_rate_std ** 2
        if "offset" in self.slices:
            p0[self.slices["offset"]] = s.initial_offset_std ** 2
        for name in ("gyro_bias", "accel_bias"):
            if name in self.slices:
                p0[self.slices[name]] = np.diag(self.P_steady)[self.slices[name]]
        self.P0 = np.diag(p0)
        self.P = self.P0.copy()
        self._tv = True  # the covariance is propagated until it reaches the steady one
        #: whether the covariance has reached the steady one at least once
        self.converged = False
        self.resyncs = 0
        self.driver.reset()
        self.rejected = 0
        self.processed = 0
        self._in_a_row = 0
        self._started = False

    # -- inputs -------------------------------------------------------------------------------
    def command(self, t_now: float, t_start: float, Ts: float, cmd: ValveCommand) -> None:
        """Record a period's command (through the told valve model).

        Parameters
        ----------
        t_now, t_start, Ts : float
            Time of the command, start of its period, period (s).
        cmd : ValveCommand
        """
        self.driver.command(t_now, t_start, Ts, cmd)

    def _pulses(self, t_a: float, t_b: float) -> list[tuple[int, float, float, float]]:
        out = []
        belief = self.belief
        stuck = belief.health.stuck_open
        levels = belief.open_level()
        for i in range(self.n_a):
            if stuck[i]:
                out.append((i, 0.0, t_b - t_a, belief.stuck_level()))
                continue
            level = levels[i]
            if level == 0.0:
                continue
            for s, e in self.driver.effective_intervals(i, t_a, t_b):
                out.append((i, s - t_a, e - t_a, level))
        return out

    def _predict(self, t_b: float) -> np.ndarray:
        return self.prop.propagate(self.z, t_b - self.t, self._pulses(self.t, t_b))

    # -- frames -----------------------------------------------------------------------------
    def _update(self, frame: Measurement) -> Innovation | None:
        h = frame.t - self.t
        if h < -1e-12:
            return None  # older than the state: ignored (frames arrive in order)
        t_prev = self.t
        z = self._predict(frame.t) if h > 0 else self.z
        rates = 0.5 * (self.z[self.n: self.nx] + z[self.n: self.nx])
        if self._tv and h > 0:
            Phi, Qd = _cached_van_loan(self, round(h, 12))
            self.P = Phi @ self.P @ Phi.T + Qd
        self.z, self.t = z, frame.t
        y = frame.vector()
        self.processed += 1
        if not np.all(np.isfinite(y)):
            self.rejected += 1
            return None
        u = self.belief.input_levels(np.array([any(
            s <= frame.t < e for s, e in self.driver.effective_intervals(
                i, frame.t - 1e-9, frame.t + 1e-9)) for i in range(self.n_a)], dtype=bool))
        nu = y - self.const - self.Dm @ u - self.H @ self.z
        if self._tv:
            S = self.H @ self.P @ self.H.T + self.R
            K = np.linalg.solve(S, self.H @ self.P).T
            S_inv = np.linalg.inv(S)
        else:
            S, K, S_inv = self.S_steady, self.K_steady, self._S_inv_steady
        if float(nu @ S_inv @ nu) > self.threshold:
            if self._in_a_row < self.settings.max_rejections:
                self.rejected += 1
                self._in_a_row += 1
                return Innovation(t_prev, frame.t, nu, S_inv, self.H, K, False,
                                  self._in_a_row, self.converged, self.resyncs, rates)
            # the filter lost track of the motion, not the sensor: take the frame with a fresh
            # uncertainty of the pose and rates. Once the filter has converged, the slow states
            # (rest-pose offset, IMU biases) keep theirs: losing the motion (a kick, a failed
            # valve) says nothing new of them, and a fresh offset uncertainty would let the
            # offset swallow a sudden force
            P = self.P0.copy()
            if self.converged:
                P[self.nx:, self.nx:] = self.P[self.nx:, self.nx:]
            self.P = P
            self._tv = True
            S = self.H @ self.P @ self.H.T + self.R
            K = np.linalg.solve(S, self.H @ self.P).T
            self.resyncs += 1
        self._in_a_row = 0
        out = Innovation(t_prev, frame.t, nu, S_inv, self.H, K, True, 0, self.converged,
                         self.resyncs, rates)
        self.z = self.z + K @ nu
        if self._tv:
            IKH = np.eye(self.nz) - K @ self.H
            self.P = IKH @ self.P @ IKH.T + K @ self.R @ K.T
            if np.abs(self.P - self.P_post).max() <= 1e-3 * np.abs(self.P_post).max():
                self.converged = True
                if self.settings.gain == "steady":
                    self._tv = False  # the steady gain from here on
        return out

    def update(self, frames: list[Measurement]) -> list[Innovation]:
        """Process the frames delivered since the last call, oldest first.

        Parameters
        ----------
        frames : list of Measurement

        Returns
        -------
        list of Innovation
            One per frame the filter tested (accepted or rejected by the gate; none for a lost
            frame, the first one, or one older than the state), in order: what a fault
            monitor watches.
        """
        out = []
        for frame in frames:
            if not self._started:  # start from the first pose seen, at rest
                if np.all(np.isfinite(frame.pose)):
                    self.z[: self.n] = frame.pose - self.robot.x_e
                    self.t = frame.t
                    self._started = True
                else:
                    self.processed += 1
                    self.rejected += 1
                    continue
            inn = self._update(frame)
            if inn is not None:
                out.append(inn)
        return out

    def predict(self, t_now: float, t_target: float, true_state: np.ndarray | None = None
                ) -> np.ndarray:
        """The state the controllers act on at ``t_target`` (from the frames processed).

        Parameters
        ----------
        t_now : float
            Sample time, s.
        t_target : float
            Time the coming command takes effect (``t_now`` + computation delay), s.
        true_state : ndarray, optional
            Unused (the filter never sees the truth).

        Returns
        -------
        ndarray, shape (2 n,)
            ``[dx - dx_s, xdot]``: deviation from the estimated rest pose and rates.
        """
        target = t_target if self.settings.predict else self.t
        z = self._predict(max(target, self.t))
        out = z[: self.nx].copy()
        out[: self.n] -= self._rest_pose(z)
        return out

    def estimate_time(self, t_now: float, t_target: float) -> float:
        """The time the estimate refers to: the instant the command takes effect, s.

        Parameters
        ----------
        t_now, t_target : float
            Sample time and the time the command takes effect, s.

        Returns
        -------
        float
        """
        return t_target

    def learning_time(self, states: str = "offset", left: float = 0.05,
                      horizon: float = 60.0) -> float:
        """How long the steady filter takes to learn a step of the slow states ``states``, s.

        The time after which less than ``left`` of a step in any one of them remains in its
        estimation error (the error ``e`` evolves as ``e <- (I - K H) Phi e`` per sensor
        period on noise-free frames). With ``"offset"``: how long a new constant force, the
        robot's rest-pose offset or a failed valve, takes to be learnt.

        Parameters
        ----------
        states : {"offset", "gyro_bias", "accel_bias"}
            Which slow states (KeyError when the filter has none).
        left : float
            Fraction of the step left, in (0, 1).
        horizon : float
            Longest time looked at, s (``inf`` when not learnt by then).

        Returns
        -------
        float
        """
        part = self.slices[states]
        Phi, _ = _cached_van_loan(self, round(self.period, 12))
        E = (np.eye(self.nz) - self.K_steady @ self.H) @ Phi
        e = np.zeros((self.nz, part.stop - part.start))
        e[part] = np.eye(part.stop - part.start)  # one step per state, in its own units
        for k in range(1, int(horizon / self.period) + 1):
            e = E @ e
            if np.max(np.abs(e[part])) < left:
                return k * self.period
        return math.inf

    def _rest_pose(self, z: np.ndarray) -> np.ndarray:
        if "offset" not in self.slices:
            return np.zeros(self.n)
        return self._rest @ z[self.slices["offset"]]

    @property
    def offset_pose(self) -> np.ndarray:
        """Estimated rest pose minus the nominal one, m and rad."""
        return self._rest_pose(self.z)

    @property
    def filtered(self) -> np.ndarray:
        """The estimate ``[dx, xdot]`` (from the nominal rest pose) at the last frame."""
        return self.z[: self.nx].copy()


def _cached_van_loan(kf: KalmanFilter, h: float) -> tuple[np.ndarray, np.ndarray]:
    cache = kf.__dict__.setdefault("_vl_cache", {})
    if h not in cache:
        cache[h] = van_loan(kf.Az, kf.GQG, h)
    return cache[h]


@dataclass(frozen=True)
class EstimatorType:
    """An estimator family: how to build it, and one line for listings.

    Attributes
    ----------
    build : callable
        ``build(settings, sensor, robot, model, told, Ts, belief) -> Estimator``.
    description : str
        One line for listings.
    """

    build: Callable[..., Any]
    description: str


#: The estimator types: ``[estimator] type`` -> family (the one list of them).
ESTIMATOR_TYPES: dict[str, EstimatorType] = {
    "exact": EstimatorType(
        lambda settings, sensor, robot, model, told, Ts, belief: ExactEstimator(robot.x_e),
        "the true state (the ideal world of the paper)"),
    "kalman": EstimatorType(
        lambda settings, sensor, robot, model, told, Ts, belief: KalmanFilter(
            settings, sensor, robot, model, told, Ts, belief),
        "Kalman filter on the sensor frames, with the commanded valve intervals"),
}
ESTIMATORS: tuple[str, ...] = tuple(ESTIMATOR_TYPES)


def make_estimator(settings: EstimatorSettings, sensor: SensorSettings, robot: Robot,
                   model: LinearModel, valves: ValveSettings, Ts: float,
                   belief: ActuatorBelief | None = None) -> Estimator:
    """The estimator ``settings`` describe (from :data:`ESTIMATOR_TYPES`).

    Parameters
    ----------
    settings : EstimatorSettings
    sensor : SensorSettings
    robot : Robot
        Nominal robot.
    model : LinearModel
        Its linear model.
    valves : ValveSettings
        The valves as the controllers are told.
    Ts : float
        Controller period, s.
    belief : ActuatorBelief, optional
        The controller side's actuator belief (default: a fresh one).

    Returns
    -------
    Estimator
    """
    return ESTIMATOR_TYPES[settings.type].build(settings, sensor, robot, model, valves, Ts,
                                                belief)
