"""Kinematics and wrench matrices (paper eq. 1-8, 12).

Conventions (see the reference page of the documentation, ``docs/reference.md``):

* planar pose ``x = [y, z, theta]`` in the vertical (y, z) plane, ``theta`` counter-clockwise;
  spatial pose ``x = [x, y, z, phi, theta, psi]`` with XYZ Euler angles,
  ``R = Rx(phi) Ry(theta) Rz(psi)`` and ``omega = S(angles) d(angles)/dt`` (eq. 8).
* ``u_i`` is the unit vector from the platform attachment B_i to the frame anchor A_i, so a
  cable pulls the platform with ``tau_i u_i``. The paper's ``u_ci`` points the other way, hence
  the minus sign of its eq. 6; the resulting ``W_c`` is the same.
* a wrench is ``[force; moment about G]`` in the world frame; the planar moment is the scalar
  ``b x f = b_y f_z - b_z f_y``.
* the *generalised* wrench matrices map to the pose coordinates: ``W_cx = diag(I, S^T) W_c``
  and ``W_ax = diag(I, S^T) W_a diag(T_max)`` (eq. 12), so that ``W_ax @ u`` is the
  generalised force of binary valve commands ``u``.
"""

from __future__ import annotations

import numpy as np

from .robot import Robot

__all__ = [
    "cable_length_rates",
    "cable_lengths",
    "cable_vectors",
    "cable_wrench_matrix",
    "cross",
    "euler_rate_matrix",
    "euler_rate_matrix_derivatives",
    "generalized_wrench_matrix",
    "rotation_matrix",
    "thruster_wrench_matrix",
    "W_ax",
    "W_cx",
]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product along the last axis; for 2-vectors the scalar ``a_y b_z - a_z b_y``.

    Parameters
    ----------
    a, b : ndarray, shape (..., 2) or (..., 3)
        Vectors along the last axis (broadcast against each other), e.g. a lever arm in m
        and a force in N.

    Returns
    -------
    ndarray
        Shape ``(...)`` for 2-vectors (the planar moment ``a_y b_z - a_z b_y``), ``(..., 3)``
        for 3-vectors; unit: the product of the units of ``a`` and ``b`` (N m).
    """
    a = np.asarray(a)
    b = np.asarray(b)
    if a.shape[-1] == 2:
        return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return np.cross(a, b)


def rotation_matrix(robot_or_kind: Robot | str, x: np.ndarray) -> np.ndarray:
    """Rotation R_gb(x) from the body frame to the world frame (paper eq. 2).

    Parameters
    ----------
    robot_or_kind : Robot or {"planar", "spatial"}
        The robot, or its kind.
    x : ndarray, shape (n,)
        Pose (m, rad): ``[y, z, theta]`` planar, ``[x, y, z, phi, theta, psi]`` spatial (XYZ
        Euler angles, ``R = Rx(phi) Ry(theta) Rz(psi)``).

    Returns
    -------
    ndarray, shape (2, 2) planar or (3, 3) spatial
        Orthogonal matrix mapping body-frame vectors to world-frame vectors.
    """
    kind = robot_or_kind if isinstance(robot_or_kind, str) else robot_or_kind.kind
    if kind == "planar":
        c, s = np.cos(x[2]), np.sin(x[2])
        return np.array([[c, -s], [s, c]])
    phi, th, psi = x[3], x[4], x[5]
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th), np.cos(psi), \
        np.sin(psi)
    rx = np.array([[1, 0, 0], [0, cf, -sf], [0, sf, cf]])
    ry = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
    rz = np.array([[cp, -sp, 0], [sp, cp, 0], [0, 0, 1]])
    return rx @ ry @ rz


def euler_rate_matrix(robot_or_kind: Robot | str, x: np.ndarray) -> np.ndarray:
    """S(theta) of eq. 8: the angular velocity is ``omega = S(theta) d(theta)/dt``.

    Parameters
    ----------
    robot_or_kind : Robot or {"planar", "spatial"}
        The robot, or its kind.
    x : ndarray, shape (n,)
        Pose (m, rad); only the angles ``phi`` and ``theta`` matter.

    Returns
    -------
    ndarray, shape (1, 1) planar or (3, 3) spatial
        ``[[1.0]]`` for a planar robot; for XYZ Euler angles, the world-frame angular
        velocity (rad/s) per Euler-angle rate (rad/s).
    """
    kind = robot_or_kind if isinstance(robot_or_kind, str) else robot_or_kind.kind
    if kind == "planar":
        return np.ones((1, 1))
    phi, th = x[3], x[4]
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th)
    return np.array([[1.0, 0.0, st], [0.0, cf, -sf * ct], [0.0, sf, cf * ct]])


def euler_rate_matrix_derivatives(x: np.ndarray) -> np.ndarray:
    """Partial derivatives of the spatial S(theta) of eq. 8 with respect to the Euler angles.

    Parameters
    ----------
    x : ndarray, shape (6,)
        Spatial pose ``[x, y, z, phi, theta, psi]`` (m, rad).

    Returns
    -------
    ndarray, shape (3, 3, 3)
        ``dS/dphi``, ``dS/dtheta`` and ``dS/dpsi`` (per rad); the last is zero.
    """
    phi, th = x[3], x[4]
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th)
    d = np.zeros((3, 3, 3))
    d[0] = [[0, 0, 0], [0, -sf, -cf * ct], [0, cf, -sf * ct]]
    d[1] = [[0, 0, ct], [0, 0, sf * st], [0, 0, -cf * st]]
    return d


def _pose_split(robot: Robot, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=float)
    if x.shape != (robot.n,):
        raise ValueError(f"pose of robot {robot.name!r} must have shape ({robot.n},), "
                         f"got {x.shape}")
    return x[: robot.d], rotation_matrix(robot, x)


def cable_vectors(robot: Robot, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cable vectors and lever arms at pose x.

    Parameters
    ----------
    robot : Robot
        The robot.
    x : ndarray, shape (n,)
        Absolute pose (m, rad).

    Returns
    -------
    L : ndarray, shape (n_c, d)
        Vector from each platform attachment B_i to its anchor A_i, world frame, m.
    r : ndarray, shape (n_c, d)
        Lever arm ``b_ci = R b_i`` from G to B_i, world frame, m.
    """
    p, R = _pose_split(robot, x)
    r = robot.attachments @ R.T
    return robot.anchors - (p + r), r


def cable_lengths(robot: Robot, x: np.ndarray) -> np.ndarray:
    """Cable lengths l1(x): straight cables between the attachment points (paper Sec. 2.2).

    Parameters
    ----------
    robot : Robot
        The robot.
    x : ndarray, shape (n,)
        Absolute pose (m, rad).

    Returns
    -------
    ndarray, shape (n_c,)
        Distance from each platform attachment B_i to its frame anchor A_i, m.
    """
    L, _ = cable_vectors(robot, x)
    return np.linalg.norm(L, axis=1)


def cable_wrench_matrix(robot: Robot, x: np.ndarray) -> np.ndarray:
    """W_c(x) of eq. 6: the world-frame wrench on the platform per newton of cable tension.

    Parameters
    ----------
    robot : Robot
        The robot.
    x : ndarray, shape (n,)
        Absolute pose (m, rad).

    Returns
    -------
    ndarray, shape (n, n_c)
        Column i is ``[u_i; b_ci x u_i]``: the unit vector from B_i to A_i (force, N per N)
        and its moment about G (N m per N), world frame.
    """
    L, r = cable_vectors(robot, x)
    u = L / np.linalg.norm(L, axis=1)[:, None]
    m = cross(r, u)
    return np.vstack([u.T, m.T if m.ndim == 2 else m[None, :]])


def thruster_wrench_matrix(robot: Robot, x: np.ndarray) -> np.ndarray:
    """W_a(x) of eq. 1-2: the world-frame wrench on the platform per newton of thrust.

    Parameters
    ----------
    robot : Robot
        The robot.
    x : ndarray, shape (n,)
        Absolute pose (m, rad).

    Returns
    -------
    ndarray, shape (n, n_a)
        Column i is the thruster's force direction (N per N) and its moment about G
        (N m per N), world frame. Without ``T_max``: see :func:`W_ax`.
    """
    _, R = _pose_split(robot, x)
    dirs = robot.thruster_directions @ R.T
    arms = robot.thruster_positions @ R.T
    m = cross(arms, dirs)
    return np.vstack([dirs.T, m.T if m.ndim == 2 else m[None, :]])


def generalized_wrench_matrix(robot: Robot, x: np.ndarray, W: np.ndarray) -> np.ndarray:
    """``diag(I, S^T) W``: a world wrench matrix mapped to generalised forces (eq. 12).

    Parameters
    ----------
    robot : Robot
        The robot (planar robots have ``S = 1``: ``W`` is returned as it is).
    x : ndarray, shape (n,)
        Absolute pose (m, rad), where ``S`` is evaluated.
    W : ndarray, shape (n, k)
        World-frame wrenches (force, then moment about G) in columns.

    Returns
    -------
    ndarray, shape (n, k)
        Generalised forces on the pose coordinates (N on positions, N m on angles).
    """
    if robot.kind == "planar":
        return np.array(W, dtype=float)
    S = euler_rate_matrix(robot, x)
    out = np.array(W, dtype=float)
    out[3:] = S.T @ W[3:]
    return out


def W_cx(robot: Robot, x: np.ndarray) -> np.ndarray:
    """Generalised cable wrench matrix ``W_cx = diag(I, S^T) W_c`` of eq. 12.

    Parameters
    ----------
    robot : Robot
        The robot.
    x : ndarray, shape (n,)
        Absolute pose (m, rad).

    Returns
    -------
    ndarray, shape (n, n_c)
        Generalised force per newton of each cable's tension.
    """
    return generalized_wrench_matrix(robot, x, cable_wrench_matrix(robot, x))


def W_ax(robot: Robot, x: np.ndarray) -> np.ndarray:
    """Generalised thruster wrench matrix ``W_ax = T_max diag(I, S^T) W_a`` of eq. 12.

    Parameters
    ----------
    robot : Robot
        The robot.
    x : ndarray, shape (n,)
        Absolute pose (m, rad); the paper and the controllers use the equilibrium ``x_e``.

    Returns
    -------
    ndarray, shape (n, n_a)
        Generalised force of each open valve (N on positions, N m on angles): ``W_ax @ u``
        is the force of the binary valve commands ``u``. Includes each thruster's ``T_max``.
    """
    return generalized_wrench_matrix(robot, x, thruster_wrench_matrix(robot, x)) * robot.T_max


def cable_length_rates(robot: Robot, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
    """Rates of the cable lengths ``dl1/dt = -W_cx(x)^T xdot``.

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
    ndarray, shape (n_c,)
        Lengthening rate of each cable, m/s (negative when the attachment moves towards its
        anchor).
    """
    return -W_cx(robot, x).T @ np.asarray(xdot, dtype=float)
