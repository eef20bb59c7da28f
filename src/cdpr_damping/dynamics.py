"""Nonlinear dynamics of the platform (paper eq. 5-13), reference implementation.

``state = [x, xdot]`` (pose and pose rates, SI). This module follows the paper's
Lagrangian form ``M(x) xddot + C(x, xdot) xdot + G = W(x) [tau; u]`` literally; the simulator
integrates the same model with compiled Newton-Euler kernels (:mod:`cdpr_damping._kernels`),
and the tests check that both agree.
"""

from __future__ import annotations

import numpy as np

from .kinematics import (
    W_cx,
    cable_length_rates,
    cable_lengths,
    euler_rate_matrix,
    euler_rate_matrix_derivatives,
    generalized_wrench_matrix,
    rotation_matrix,
    thruster_wrench_matrix,
)
from .robot import Robot

__all__ = [
    "cable_tensions",
    "coriolis_vector",
    "energy",
    "gravity_term",
    "mass_matrix",
    "state_derivative",
]


def cable_tensions(robot: Robot, x: np.ndarray, xdot: np.ndarray | None = None,
                   l2: np.ndarray | None = None) -> np.ndarray:
    """Cable tensions of eq. 13, clipped at zero (a cable never pushes).

    ``tau_i = max(k_s,i / l2_i (l1_i - l2_i) + f_c,i dl1_i/dt, 0)``.

    Parameters
    ----------
    robot : Robot
        The robot.
    x : ndarray, shape (n,)
        Absolute pose (m, rad).
    xdot : ndarray, shape (n,), optional
        Pose rates (m/s, rad/s) for the damping term (default: zero, the static tensions).
    l2 : ndarray, shape (n_c,), optional
        Free lengths, m (default: the robot's).

    Returns
    -------
    ndarray, shape (n_c,)
        Tensions, N, all >= 0.
    """
    l2 = robot.l2 if l2 is None else np.asarray(l2, dtype=float)
    tau = robot.k_s / l2 * (cable_lengths(robot, x) - l2)
    if xdot is not None:
        tau = tau + robot.f_c * cable_length_rates(robot, x, xdot)
    return np.maximum(tau, 0.0)


def _inertia_world(robot: Robot, x: np.ndarray) -> np.ndarray:
    if robot.kind == "planar":
        return robot.inertia_body
    R = rotation_matrix(robot, x)
    return R @ robot.inertia_body @ R.T


def mass_matrix(robot: Robot, x: np.ndarray) -> np.ndarray:
    """Mass matrix M(x) of eq. 10: ``diag(m I, S^T I_f S)`` with I_f the world inertia.

    Parameters
    ----------
    robot : Robot
        The robot.
    x : ndarray, shape (n,)
        Absolute pose (m, rad).

    Returns
    -------
    ndarray, shape (n, n)
        kg on the positions, kg m^2 on the angles.
    """
    d = robot.d
    S = euler_rate_matrix(robot, x)
    M = np.zeros((robot.n, robot.n))
    M[:d, :d] = robot.mass * np.eye(d)
    M[d:, d:] = S.T @ _inertia_world(robot, x) @ S
    return M


def coriolis_vector(robot: Robot, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
    """Centrifugal and Coriolis forces ``C(x, xdot) xdot`` of eq. 11.

    ``[0; S^T (I_f Sdot thdot + w x I_f w)]`` with I_f the world-frame inertia, whose rate is
    accounted for through ``w x I_f w`` (Euler's equation in the world frame:
    ``d(I_f w)/dt = I_f wdot + w x I_f w``). Zero for a planar robot.

    Parameters
    ----------
    robot : Robot
        The robot.
    x : ndarray, shape (n,)
        Absolute pose (m, rad).
    xdot : ndarray, shape (n,)
        Pose rates (m/s, rad/s).

    Returns
    -------
    ndarray, shape (n,)
        Generalised forces, N on positions and N m on angles.
    """
    out = np.zeros(robot.n)
    if robot.kind == "planar":
        return out
    thd = xdot[3:]
    S = euler_rate_matrix(robot, x)
    dS = euler_rate_matrix_derivatives(x)
    S_dot = np.tensordot(thd, dS, axes=1)
    If = _inertia_world(robot, x)
    w = S @ thd
    out[3:] = S.T @ (If @ (S_dot @ thd) + np.cross(w, If @ w))
    return out


def gravity_term(robot: Robot) -> np.ndarray:
    """Gravity term G of eq. 9: ``[-m g; 0]`` with g the gravity vector.

    Parameters
    ----------
    robot : Robot
        The robot.

    Returns
    -------
    ndarray, shape (n,)
        N on positions (``G_z = +m g``, e.g. 31.34 N for the 3.195 kg reference platform),
        zero on angles.
    """
    G = np.zeros(robot.n)
    G[: robot.d] = -robot.mass * robot.gravity_vector
    return G


def state_derivative(robot: Robot, state: np.ndarray, thrust: np.ndarray | None = None,
                     l2: np.ndarray | None = None,
                     wrench: np.ndarray | None = None) -> np.ndarray:
    """Time derivative of ``state = [x, xdot]`` under thrusts and an external wrench.

    Solves eq. 9 for ``xddot`` with the tensions of eq. 13 and the thruster wrench of eq. 1-2
    (``thrust = T_max * u`` for binary valve commands, eq. 3).

    Parameters
    ----------
    robot : Robot
        The robot.
    state : ndarray, shape (2 n,)
        Absolute pose and rates (m, rad, m/s, rad/s).
    thrust : ndarray, shape (n_a,), optional
        Thrust of each thruster, N.
    l2 : ndarray, shape (n_c,), optional
        Free lengths, m (default the robot's).
    wrench : ndarray, shape (n,), optional
        External wrench on the platform in the world frame: force (N) then moment about G
        (N m), e.g. a kick.

    Returns
    -------
    ndarray, shape (2 n,)
        ``[xdot, xddot]``: pose rates (m/s, rad/s) and accelerations (m/s^2, rad/s^2).
    """
    n = robot.n
    state = np.asarray(state, dtype=float)
    x, xdot = state[:n], state[n:]
    tau = cable_tensions(robot, x, xdot, l2)
    Q = W_cx(robot, x) @ tau - gravity_term(robot) - coriolis_vector(robot, x, xdot)
    if thrust is not None and robot.n_a:
        Wa = generalized_wrench_matrix(robot, x, thruster_wrench_matrix(robot, x))
        Q = Q + Wa @ np.asarray(thrust, dtype=float)
    if wrench is not None:
        Q = Q + generalized_wrench_matrix(robot, x, np.diag(np.ones(n))) @ np.asarray(
            wrench, dtype=float)
    xddot = np.linalg.solve(mass_matrix(robot, x), Q)
    return np.concatenate([xdot, xddot])


def energy(robot: Robot, state: np.ndarray, l2: np.ndarray | None = None) -> float:
    """Total mechanical energy: kinetic + gravity + elastic energy of the taut cables.

    Parameters
    ----------
    robot : Robot
        The robot.
    state : ndarray, shape (2 n,)
        Absolute pose and rates (m, rad, m/s, rad/s).
    l2 : ndarray, shape (n_c,), optional
        Free lengths, m (default: the robot's).

    Returns
    -------
    float
        Energy in J (gravity measured from z = 0).
    """
    n = robot.n
    x, xdot = np.asarray(state[:n], float), np.asarray(state[n:], float)
    l2 = robot.l2 if l2 is None else l2
    kinetic = 0.5 * xdot @ mass_matrix(robot, x) @ xdot
    stretch = np.maximum(cable_lengths(robot, x) - l2, 0.0)
    elastic = 0.5 * np.sum(robot.k_s / l2 * stretch**2)
    potential = robot.mass * robot.gravity * x[robot.d - 1]
    return float(kinetic + elastic + potential)
