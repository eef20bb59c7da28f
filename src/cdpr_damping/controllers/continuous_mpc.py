"""Continuous MPC + modulator: the cheap alternative to the binary MPC.

The same condensed model as :mod:`~cdpr_damping.controllers.mpc` (:func:`~.mpc.condense` of the
zero-order-hold model with the input delay, eq. 32-33, optional switching penalty), but each
valve's command per step is a duty ``u in [0, 1]`` instead of a binary: a box-constrained convex
QP ``min 1/2 U'HU + f'U, 0 <= U <= 1``, solved exactly every sample. The first step's duties are
then turned into valve pulses by a modulator (:mod:`~cdpr_damping.controllers.modulation`):
PWM, PWPF or sigma-delta.

QP solvers:

* ``"daqp"`` (default): DAQP's dual active-set method (Arnström, Bemporad & Axehill 2022), the
  one QP solver already an optional dependency of the package (``pip install
  "cdpr-damping[daqp]"``). It is made for exactly this problem (small dense MPC QPs with simple
  bounds), is exact (an active-set method terminates at the optimum, no tolerance on the
  constraints), deterministic, and warm-starts from the shifted plan's active set.
* ``"scipy"``: the same QP as the bounded least-squares problem ``min ||L'U + L^-1 f||^2``,
  ``0 <= U <= 1`` (``H = L L'``) by :func:`scipy.optimize.lsq_linear` (BVLS): no extra
  dependency, slower; the second method the tests compare DAQP with.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg
from scipy.optimize import lsq_linear

from .. import _blas
from .. import settings as chk
from ..errors import SettingsError
from ..linear import LinearModel, linearize
from ..settings import Settings
from ..solvers import STATUS_CODES
from .base import ActuatorInfo, ValveCommand, check_plan_robot
from .modulation import PWPF_REF, build_modulator, check_pwpf
from .mpc import (
    MAX_WEIGHT,
    Q_REF,
    R_REF,
    TERMINALS,
    condense,
    delayed_input_matrices,
    hold_coasting,
    in_hold_band,
    moves_in_flight,
    planned_inputs,
)

if TYPE_CHECKING:  # pragma: no cover
    from ..robot import Robot

__all__ = ["BoxQP", "ContinuousMPCController", "ContinuousMPCSettings", "QP_SOLVERS"]

QP_SOLVERS: tuple[str, ...] = ("daqp", "scipy")
#: Modulators of the first step's duties.
CONTINUOUS_MODULATIONS: tuple[str, ...] = ("pwm", "pwpf", "sigma-delta")


@dataclass(frozen=True, eq=False)
class ContinuousMPCSettings(Settings):
    """Settings of the continuous MPC + modulator, SI units.

    Parameters
    ----------
    Q : sequence of float or (n, n) array
        Weight on the pose deviation (per m^2, per rad^2), as the MPC's.
    r : float
        Weight on each valve's duty per step (``R = r I``), > 0.
    N : int
        Horizon in steps, >= 1 (default 20).
    switch_penalty : float
        ``w_s`` of ``sum_k ||u_k - u_{k-1}||^2`` on the duties, >= 0.
    cable_damping : bool
        Predict with the cable damping.
    terminal : {"paper", "free-response"}
        Terminal weight, as the MPC's.
    qp_solver : {"daqp", "scipy"}
        The QP method (module docstring).
    modulation : {"pwm", "pwpf", "sigma-delta"}
        How the first step's duties become pulses.
    K_m, T_m, U_on, U_off : float
        PWPF parameters (T_m in s), when ``modulation = "pwpf"``.
    hold_band : float or sequence of float
        A dead band on the pose deviation (m, m, rad), as the MPC's
        (:class:`~cdpr_damping.controllers.mpc.MPCSettings`): zero duties, no solve, while
        the robot left alone stays within it over the horizon; 0 (the default): never.
    """

    Q: Any = Q_REF
    r: float = R_REF
    N: int = 20
    switch_penalty: float = 0.0
    cable_damping: bool = False
    terminal: str = "paper"
    qp_solver: str = "daqp"
    modulation: str = "pwm"
    K_m: float = PWPF_REF["K_m"]
    T_m: float = PWPF_REF["T_m"]
    U_on: float = PWPF_REF["U_on"]
    U_off: float = PWPF_REF["U_off"]
    hold_band: Any = 0.0

    def __post_init__(self) -> None:
        Q = chk.matrix(self.Q, "Q", definite="psd", symmetric=True)
        if not np.any(Q):
            raise SettingsError("Q", "must not be zero (the MPC would never act)", Q.tolist())
        if np.abs(Q).max() > MAX_WEIGHT:
            raise SettingsError("Q", f"entries must not exceed {MAX_WEIGHT:g}", np.abs(Q).max())
        K_m, T_m, U_on, U_off = check_pwpf(self.K_m, self.T_m, self.U_on, self.U_off)
        for name, value in (
                ("Q", Q), ("r", chk.number(self.r, "r", low=0.0, low_open=True,
                                           high=MAX_WEIGHT)),
                ("N", chk.integer(self.N, "N", low=1)),
                ("switch_penalty", chk.number(self.switch_penalty, "switch_penalty", low=0.0)),
                ("cable_damping", chk.boolean(self.cable_damping, "cable_damping")),
                ("terminal", chk.choice(self.terminal, "terminal", TERMINALS)),
                ("qp_solver", chk.choice(self.qp_solver, "qp_solver", QP_SOLVERS)),
                ("modulation", chk.choice(self.modulation, "modulation",
                                          CONTINUOUS_MODULATIONS)),
                ("K_m", K_m), ("T_m", T_m), ("U_on", U_on), ("U_off", U_off),
                ("hold_band", chk.vector(self.hold_band, "hold_band", scalar=True, low=0.0))):
            object.__setattr__(self, name, value)
        if self.qp_solver == "daqp":
            _daqp()  # an install hint now, not at the first sample

    def check_robot(self, robot: Robot) -> None:
        """Refuse settings that do not fit ``robot`` (size of Q, no thrusters).

        Parameters
        ----------
        robot : Robot

        Raises
        ------
        SettingsError
        """
        check_plan_robot(self.Q, robot)
        chk.sized(self.hold_band, robot.n, "hold_band")


def _daqp() -> Any:
    try:
        import daqp
    except ImportError as exc:
        from ..solvers import SolverNotInstalledError

        raise SolverNotInstalledError(
            "the continuous MPC's qp_solver 'daqp' needs DAQP: pip install "
            "\"cdpr-damping[daqp]\" (or set qp_solver = \"scipy\")") from exc
    return daqp


class BoxQP:
    """``min 1/2 U'HU + f'U`` subject to ``0 <= U <= 1`` for a fixed positive definite H.

    Parameters
    ----------
    H : ndarray, shape (m, m)
        Symmetric positive definite Hessian.
    method : {"daqp", "scipy"}
        DAQP's dual active set, or BVLS on the Cholesky factor (module docstring).
    """

    def __init__(self, H: np.ndarray, method: str = "daqp"):
        self.H = np.ascontiguousarray(H, dtype=float)
        self.m = self.H.shape[0]
        self.method = chk.choice(method, "qp_solver", QP_SOLVERS)
        self.L = scipy.linalg.cholesky(self.H, lower=True)
        if method == "daqp":
            self._daqp = _daqp()
            self._A = np.zeros((0, self.m))
            self._sense = np.zeros(self.m, dtype=np.int32)

    def solve(self, f: np.ndarray) -> tuple[np.ndarray, int]:
        """The minimiser and the solver's exit flag (1: optimal).

        Parameters
        ----------
        f : ndarray, shape (m,)
            Linear term.

        Returns
        -------
        U : ndarray, shape (m,)
            In [0, 1].
        flag : int
            1 when the solver reports the optimum, else its flag (the clipped result is
            returned anyway).
        """
        f = np.asarray(f, dtype=float)
        if self.method == "daqp":
            x, _, flag, _ = self._daqp.solve(self.H, f, self._A, np.ones(self.m),
                                             np.zeros(self.m), self._sense.copy())
            x = np.asarray(x, dtype=float)
            flag = int(flag)
            if flag in (1, 2) and x.shape == (self.m,):
                return np.clip(x, 0.0, 1.0), 1
            return self._scipy(f), flag
        return self._scipy(f), 1

    def _scipy(self, f: np.ndarray) -> np.ndarray:
        b = -scipy.linalg.solve_triangular(self.L, f, lower=True)
        res = lsq_linear(self.L.T, b, bounds=(0.0, 1.0), method="bvls")
        return np.clip(res.x, 0.0, 1.0)


class ContinuousMPCController:
    """MPC with duties in [0, 1] (a box QP), then a modulator of the first step.

    Parameters
    ----------
    settings : ContinuousMPCSettings, optional
        Built from ``**fields`` when not given.
    name : str
        Name logged with the run (default ``"cMPC"``).
    **fields
        Fields of :class:`ContinuousMPCSettings`.

    Notes
    -----
    Faults are handled as the MPC does: only the usable valves are planned, a valve stuck
    open is a constant input of the prediction, and a delay of the thrust after the command
    is predicted (:func:`~cdpr_damping.controllers.mpc.delayed_input_matrices`).
    """

    def __init__(self, settings: ContinuousMPCSettings | None = None, *, name: str = "cMPC",
                 **fields: Any):
        if settings is None:
            settings = ContinuousMPCSettings(**fields)
        elif fields:
            settings = settings.replace(**fields)
        self.settings = settings
        self.name = name
        s = settings
        self.modulator = build_modulator(s.modulation, K_m=s.K_m, T_m=s.T_m, U_on=s.U_on,
                                         U_off=s.U_off)
        self.qp: BoxQP | None = None

    def reset(self, robot: Robot, model: LinearModel | None, Ts: float) -> None:
        """Condense the QP for ``robot`` at period Ts (once per run) and reset the modulator.

        Parameters
        ----------
        robot : Robot
            The robot the controller is told about (nominal).
        model : LinearModel or None
            Its continuous linear model (default: linearised from ``robot``).
        Ts : float
            Sampling period, s.
        """
        self.settings.check_robot(robot)
        cd = self.settings.cable_damping
        if model is None or not model.isctime() or (cd and not np.any(model.D_x)):
            model = linearize(robot, cable_damping=cd)
        self.robot, self.model, self.Ts = robot, model, float(Ts)
        self.n_a = robot.n_a
        self.actuators = ActuatorInfo(T_max=np.asarray(robot.T_max, float))
        self.modulator.reset(robot.n_a, robot.T_max, Ts)
        self._build()

    def set_actuators(self, info: Any) -> None:
        """Plan with what the controller is told of its valves (as the MPC), tell the
        modulator the valves' minimum pulses and delays.

        Parameters
        ----------
        info : ActuatorInfo
        """
        old = self.actuators
        self.actuators = info
        T = np.asarray(info.T_max, dtype=float)
        self.modulator.reset(T_max=np.where(T > 0, T, 1.0))
        if hasattr(self.modulator, "set_valves"):
            self.modulator.set_valves(info.min_on, info.min_off,
                                      info.delay_close - info.delay_open)
        if (abs(info.delay - old.delay) > 1e-12
                or np.max(np.abs(info.T_max - old.T_max)) > 1e-9
                or np.any(info.healthy != old.healthy)
                or np.any(info.stuck_open != old.stuck_open)):
            self._build()

    def _build(self) -> None:
        s, robot, info = self.settings, self.robot, self.actuators
        n = robot.n
        Q = np.array(s.Q)
        B = self.model.B * (info.T_max / np.asarray(robot.T_max, float))
        free = info.healthy & ~info.stuck_open
        self._free = np.flatnonzero(free)
        self.n_plan = len(self._free)
        Ad, Bs = delayed_input_matrices(self.model.A, B, self.Ts, info.delay)
        Bs_free, B_const = planned_inputs(Bs, info)
        P = None
        if s.terminal == "free-response":
            Ac = linearize(robot, cable_damping=True).c2d(self.Ts).A
            C = np.hstack([np.eye(n), np.zeros((n, n))])
            P = scipy.linalg.solve_discrete_lyapunov(Ac.T, C.T @ Q @ C)
        self.problem = None
        self.qp = None
        if self.n_plan:
            with _blas.single_threaded():
                self.problem = condense(Ad, Bs_free, Q, s.r, s.N, P=P,
                                        w_s=s.switch_penalty, B_const=B_const)
            self.qp = BoxQP(self.problem.H, s.qp_solver)
        self._u_prev = np.zeros(self.n_plan)
        self._past = np.zeros((len(Bs) - 1) * self.n_plan)
        self._hold = chk.sized(s.hold_band, n, "hold_band")
        self._coast = (hold_coasting(robot, B, self.Ts, info, s.N)
                       if self.n_plan and np.all(self._hold > 0) else None)
        self.n_fallbacks = 0

    def plan(self, state: np.ndarray) -> tuple[np.ndarray, int]:
        """The optimal duty plan ``U`` (time-step-major) for the measured state.

        Parameters
        ----------
        state : ndarray, shape (2 n,)
            ``[dx, xdot]``, SI.

        Returns
        -------
        U : ndarray, shape (N n_plan,)
        flag : int
            The QP solver's flag (1: optimal).
        """
        if self.problem is None or self.qp is None:
            raise RuntimeError("call reset(robot, model, Ts) first (and keep a usable valve)")
        f = self.problem.linear_term(np.asarray(state, float), self._u_prev, self._past)
        U, flag = self.qp.solve(f)
        if flag != 1:
            self.n_fallbacks += 1
            if self.n_fallbacks == 1:
                warnings.warn(f"continuous MPC {self.name!r}: DAQP exit flag {flag}; solved "
                              "by BVLS instead (later ones only counted)", RuntimeWarning,
                              stacklevel=2)
        return U, flag

    def step(self, t: float, state: np.ndarray) -> ValveCommand:
        """Solve the QP and modulate the first step's duties for the coming period.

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
        t0 = time.perf_counter()
        duty = np.zeros(self.n_a)
        if in_hold_band(self._coast, state, self._past, self._hold):
            # every valve closed, no solve (no status); the modulator forgets its memory (a
            # PWPF filter would otherwise keep a valve open): the valves are left alone
            self._u_prev = np.zeros(self.n_plan)
            self._past = moves_in_flight(self._past, self._u_prev)
            self.modulator.clear()
            return ValveCommand.from_states(duty, self.Ts, {
                "hold": 1.0, "step_time": time.perf_counter() - t0})
        info: dict[str, float] = {"status": float(STATUS_CODES["optimal"])}
        if self._coast is not None:
            info["hold"] = 0.0
        if self.problem is not None:
            U, flag = self.plan(state)
            move = U[: self.n_plan]
            info["status"] = float(STATUS_CODES["optimal" if flag == 1 else "error"])
            duty[self._free] = move
            self._u_prev = move
            self._past = moves_in_flight(self._past, move)
        T = np.asarray(self.actuators.T_max, float)
        cmd = self.modulator(duty * np.where(T > 0, T, 1.0))
        info["step_time"] = time.perf_counter() - t0
        return ValveCommand(cmd.open_at, cmd.close_at, info)
