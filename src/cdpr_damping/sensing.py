"""Sensing: what the controllers get is a measurement, not the state.

A pose sensor (motion capture, laser tracker) samples the platform pose every ``1 / rate``
seconds, adds a constant ``bias`` and white Gaussian noise of standard deviation
``pose_noise`` (per pose coordinate), and delivers the sample ``latency`` seconds later.
Velocity is not measured. A frame can be lost (``dropout``: the sample is NaN) or be a gross
outlier (``outlier_rate``: ``outlier_size`` times a standard normal added, e.g. a marker
swap). Optionally a platform IMU, sampled with the pose: a gyroscope (body angular rate,
rad/s) and an accelerometer (specific force in the body frame, m/s^2: what it reads at rest
is minus gravity), each with noise and bias.

A :class:`Measurement` carries its acquisition time; the estimator
(:mod:`cdpr_damping.estimation`) takes it from there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import settings as chk
from .errors import SettingsError
from .kinematics import euler_rate_matrix, rotation_matrix
from .robot import Robot
from .settings import Settings

__all__ = ["Measurement", "Sensor", "SensorSettings", "hermite_state", "imu_size"]


def imu_size(robot: Robot) -> tuple[int, int]:
    """Numbers of gyroscope and accelerometer channels: (1, 2) planar, (3, 3) spatial.

    Parameters
    ----------
    robot : Robot

    Returns
    -------
    tuple of int
    """
    return (robot.n - robot.d, robot.d)


@dataclass(frozen=True, eq=False)
class SensorSettings(Settings):
    """The sensors of the platform (defaults: a perfect pose sensor at every sample).

    Parameters
    ----------
    pose_noise : float or sequence of float
        Standard deviation of the white pose noise per coordinate, m and rad.
    rate : float or None
        Pose sampling rate, Hz (``None``: one sample at every controller sample).
    latency : float
        Delay from acquisition to delivery, s.
    bias : float or sequence of float
        Constant pose bias per coordinate, m and rad.
    dropout : float
        Probability that a frame is lost (NaN).
    outlier_rate : float
        Probability that a frame is a gross outlier.
    outlier_size : float
        Standard deviation of an outlier's error, m and rad.
    imu : bool
        Also sample a gyroscope and an accelerometer with each pose frame.
    gyro_noise, gyro_bias : float
        Gyroscope white noise std and constant bias on every channel, rad/s.
    accel_noise, accel_bias : float
        Accelerometer white noise std and constant bias on every channel, m/s^2.
    seed : int or None
        Seed of the noise (``None``: fresh noise every run).
    """

    pose_noise: Any = 0.0
    rate: float | None = None
    latency: float = 0.0
    bias: Any = 0.0
    dropout: float = 0.0
    outlier_rate: float = 0.0
    outlier_size: float = 0.05
    imu: bool = False
    gyro_noise: float = 0.0
    gyro_bias: float = 0.0
    accel_noise: float = 0.0
    accel_bias: float = 0.0
    seed: int | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "pose_noise", chk.std(self.pose_noise, "pose_noise"))
        set_(self, "bias", chk.vector(self.bias, "bias", scalar=True))
        if self.rate is not None:
            set_(self, "rate", chk.number(self.rate, "rate", low=0.0, low_open=True,
                                          high=1e5))
        set_(self, "latency", chk.number(self.latency, "latency", low=0.0, high=1.0))
        for name in ("dropout", "outlier_rate"):
            set_(self, name, chk.number(getattr(self, name), name, low=0.0, high=1.0,
                                        high_open=True))
        for name in ("outlier_size", "gyro_noise", "accel_noise"):
            set_(self, name, chk.std(getattr(self, name), name, vector_ok=False))
        for name in ("gyro_bias", "accel_bias"):
            set_(self, name, chk.number(getattr(self, name), name))
        set_(self, "imu", chk.boolean(self.imu, "imu"))
        set_(self, "seed", None if self.seed is None else chk.integer(self.seed, "seed",
                                                                      low=0))

    @property
    def perfect(self) -> bool:
        """No noise, bias, latency, loss or outlier on the pose."""
        return (not np.any(self.pose_noise) and not np.any(self.bias) and not self.latency
                and not self.dropout and not self.outlier_rate)

    @property
    def random(self) -> bool:
        """Whether the sensor draws from its seed (noise, dropouts, outliers)."""
        return bool(np.any(self.pose_noise) or self.dropout or self.outlier_rate
                    or (self.imu and (self.gyro_noise or self.accel_noise)))

    def period(self, Ts: float) -> float:
        """Pose sampling period, s (``Ts`` when ``rate`` is not given).

        Parameters
        ----------
        Ts : float
            Controller period, s.

        Returns
        -------
        float
        """
        return Ts if self.rate is None else 1.0 / self.rate

    def check_robot(self, robot: Robot) -> None:
        """Refuse per-coordinate values of the wrong size.

        Parameters
        ----------
        robot : Robot

        Raises
        ------
        SettingsError
        """
        chk.sized(self.pose_noise, robot.n, "pose_noise")
        chk.sized(self.bias, robot.n, "bias")

    def check_timing(self, Ts: float, dt_out: float) -> None:
        """Refuse a latency longer than the run can absorb.

        Any positive rate works: frame ``j`` is taken at its exact instant ``j / rate``, the
        plant's state there interpolated between the simulator's output steps
        (:func:`hermite_state`).

        Parameters
        ----------
        Ts : float
            Controller period, s.
        dt_out : float
            Simulator output step, s.

        Raises
        ------
        SettingsError
        """
        T = self.period(Ts)
        if self.rate is not None and not T <= 10 * Ts:
            raise SettingsError("rate", f"must be at least {0.1 / Ts:g} Hz (a frame at least "
                                f"every 10 controller periods, as for the latency)", self.rate)
        if self.latency > 10 * Ts:
            raise SettingsError("latency", f"must not exceed 10 controller periods "
                                f"({10 * Ts:g} s)", self.latency)


def hermite_state(t: float, t0: float, t1: float, s0: np.ndarray, s1: np.ndarray,
                  a0: np.ndarray, a1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The state ``[x, xdot]`` and accelerations at ``t`` in ``[t0, t1]`` (cubic Hermite).

    The pose is interpolated from its values and rates at both ends, the rates from theirs and
    the accelerations, each a cubic Hermite polynomial (fourth order in the step where the
    motion is smooth; where a valve switches inside the step the acceleration jumps, and the
    error of the pose is at most ``h^2 |jump| / 8``, below a micrometre for a 1 ms step). The
    accelerations are interpolated linearly.

    Parameters
    ----------
    t, t0, t1 : float
        Time and the step's ends, s (``t0 <= t <= t1``, ``t1 > t0``).
    s0, s1 : ndarray, shape (2 n,)
        Absolute states ``[x, xdot]`` at ``t0`` and ``t1``.
    a0, a1 : ndarray, shape (n,)
        Pose accelerations at ``t0`` and ``t1``.

    Returns
    -------
    state : ndarray, shape (2 n,)
    acc : ndarray, shape (n,)
    """
    h = t1 - t0
    u = (t - t0) / h
    h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
    h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
    n = len(a0)
    x0, v0, x1, v1 = s0[:n], s0[n:], s1[:n], s1[n:]
    x = h00 * x0 + h10 * h * v0 + h01 * x1 + h11 * h * v1
    v = h00 * v0 + h10 * h * a0 + h01 * v1 + h11 * h * a1
    return np.concatenate([x, v]), (1 - u) * a0 + u * a1


@dataclass(frozen=True)
class Measurement:
    """One sensor frame.

    Attributes
    ----------
    t : float
        Acquisition time, s.
    pose : ndarray, shape (n,)
        Measured absolute pose, m and rad (NaN when the frame was lost).
    gyro : ndarray or None
        Body angular rate, rad/s.
    accel : ndarray or None
        Specific force in the body frame, m/s^2.
    """

    t: float
    pose: np.ndarray
    gyro: np.ndarray | None = None
    accel: np.ndarray | None = None

    def vector(self) -> np.ndarray:
        """Every channel stacked: pose, then gyroscope, then accelerometer.

        Returns
        -------
        ndarray
        """
        parts = [self.pose] + [p for p in (self.gyro, self.accel) if p is not None]
        return np.concatenate(parts)


class Sensor:
    """The sensors of one run, sampling the plant's true motion.

    Parameters
    ----------
    settings : SensorSettings
    robot : Robot
        The plant (the IMU is on its platform).
    Ts : float
        Controller period, s (the default pose rate).
    rng : numpy.random.Generator, optional
        Noise source (default: seeded by ``settings.seed``).
    """

    def __init__(self, settings: SensorSettings, robot: Robot, Ts: float,
                 rng: np.random.Generator | None = None):
        settings.check_robot(robot)
        self.settings = settings
        self.robot = robot
        self.period = settings.period(Ts)
        self.rng = np.random.default_rng(settings.seed) if rng is None else rng
        self.noise = chk.sized(settings.pose_noise, robot.n, "pose_noise")
        self.bias = chk.sized(settings.bias, robot.n, "bias")
        self.n_gyro, self.n_accel = imu_size(robot)
        self._next = 0  # index of the next frame to deliver

    def reset(self) -> None:
        """Start again at frame 0 (the noise stream continues)."""
        self._next = 0

    def _frame(self, t: float, state: np.ndarray, acc: np.ndarray) -> Measurement:
        s, rng, robot = self.settings, self.rng, self.robot
        n = robot.n
        x = state[:n]
        pose = x + self.bias + self.noise * rng.standard_normal(n)
        if s.outlier_rate and rng.random() < s.outlier_rate:
            pose = pose + s.outlier_size * rng.standard_normal(n)
        if s.dropout and rng.random() < s.dropout:
            pose = np.full(n, np.nan)
        gyro = accel = None
        if s.imu:
            R = rotation_matrix(robot, x)
            rates = state[n + robot.d:]
            if robot.kind == "planar":
                omega_b = rates.copy()
            else:
                omega_b = R.T @ (euler_rate_matrix(robot, x) @ rates)
            gyro = omega_b + s.gyro_bias + s.gyro_noise * rng.standard_normal(self.n_gyro)
            accel = (R.T @ (acc[: robot.d] - robot.gravity_vector) + s.accel_bias
                     + s.accel_noise * rng.standard_normal(self.n_accel))
        return Measurement(t, pose, gyro, accel)

    def deliver(self, t_now: float, history) -> list[Measurement]:
        """The frames acquired at ``j / rate`` that have arrived by ``t_now`` and were not
        delivered yet, oldest first.

        Parameters
        ----------
        t_now : float
            Current time, s.
        history : callable
            ``history(t) -> (state, acceleration)`` of the plant at a past grid time ``t``
            (absolute state ``[x, xdot]`` and pose accelerations).

        Returns
        -------
        list of Measurement
        """
        out = []
        while True:
            t = self._next * self.period
            if t + self.settings.latency > t_now + 1e-9:
                break
            state, acc = history(t)
            out.append(self._frame(t, state, acc))
            self._next += 1
        return out
