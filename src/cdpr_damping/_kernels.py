"""Compiled kernels of the nonlinear plant (numba): state derivative and RK4 spans.

These are the simulator's fast path. They implement the same model as
:mod:`cdpr_damping.dynamics` (paper eq. 5-13) in Newton-Euler form, ``m pddot = F + m g`` and
``I_f wdot + w x I_f w = N`` with ``w = S thdot``; the tests check both against each other.
With ``NUMBA_DISABLE_JIT=1`` they run as plain Python.

Parameters are packed in one float array ``P`` by :func:`pack_params` so that the kernels take
a fixed, small signature:

``P = [kind, n_c, n_a, m, g, I (9), A (n_c*3), B (n_c*3), k_s/l2 (n_c), l2 (n_c), f_c (n_c),
       thruster pos (n_a*3), thruster dir (n_a*3)]``
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["pack_params", "rhs", "rk4_span", "tensions"]

_HDR = 14  # kind, n_c, n_a, m, g, I(9)


def pack_params(kind: str, mass: float, inertia: np.ndarray, gravity: float,
                anchors: np.ndarray, attachments: np.ndarray, k_s: np.ndarray, l2: np.ndarray,
                f_c: np.ndarray, t_pos: np.ndarray, t_dir: np.ndarray) -> np.ndarray:
    """Pack a robot's parameters (2-D vectors are padded to 3-D) for the kernels."""
    def pad(a):
        a = np.asarray(a, dtype=float).reshape(len(a), -1)
        out = np.zeros((len(a), 3))
        out[:, : a.shape[1]] = a
        return out.ravel()

    n_c, n_a = len(anchors), len(t_pos)
    inertia3 = np.zeros((3, 3))
    if kind == "planar":
        inertia3[0, 0] = float(np.asarray(inertia).ravel()[0])
    else:
        inertia3[:] = inertia
    return np.concatenate([
        [0.0 if kind == "planar" else 1.0, n_c, n_a, mass, gravity], inertia3.ravel(),
        pad(anchors), pad(attachments), np.asarray(k_s) / np.asarray(l2), l2, f_c,
        pad(t_pos) if n_a else np.zeros(0), pad(t_dir) if n_a else np.zeros(0),
    ])


@njit(cache=True)
def _rot(P, s, R, S, Sdot):
    """Rotation R, Euler-rate matrix S and its time derivative, for the state s (spatial)."""
    phi, th, psi = s[3], s[4], s[5]
    dphi, dth = s[9], s[10]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(th), math.sin(th)
    cp, sp = math.cos(psi), math.sin(psi)
    R[0, 0] = ct * cp
    R[0, 1] = -ct * sp
    R[0, 2] = st
    R[1, 0] = cf * sp + sf * st * cp
    R[1, 1] = cf * cp - sf * st * sp
    R[1, 2] = -sf * ct
    R[2, 0] = sf * sp - cf * st * cp
    R[2, 1] = sf * cp + cf * st * sp
    R[2, 2] = cf * ct
    S[0, 0] = 1.0
    S[0, 1] = 0.0
    S[0, 2] = st
    S[1, 0] = 0.0
    S[1, 1] = cf
    S[1, 2] = -sf * ct
    S[2, 0] = 0.0
    S[2, 1] = sf
    S[2, 2] = cf * ct
    Sdot[:, :] = 0.0
    Sdot[0, 2] = ct * dth
    Sdot[1, 1] = -sf * dphi
    Sdot[1, 2] = -cf * ct * dphi + sf * st * dth
    Sdot[2, 1] = cf * dphi
    Sdot[2, 2] = -sf * ct * dphi - cf * st * dth


@njit(cache=True)
def _planar(P, s, thrust, out, tau):
    n_c = int(P[1])
    n_a = int(P[2])
    m = P[3]
    g = P[4]
    inertia = P[5]
    oA = _HDR
    oB = oA + 3 * n_c
    oK = oB + 3 * n_c
    oL = oK + n_c
    oF = oL + n_c
    oTp = oF + n_c
    oTd = oTp + 3 * n_a
    c, sn = math.cos(s[2]), math.sin(s[2])
    Fy = 0.0
    Fz = -m * g
    N = 0.0
    for i in range(n_c):
        by, bz = P[oB + 3 * i], P[oB + 3 * i + 1]
        ry = c * by - sn * bz
        rz = sn * by + c * bz
        Ly = P[oA + 3 * i] - (s[0] + ry)
        Lz = P[oA + 3 * i + 1] - (s[1] + rz)
        ln = math.sqrt(Ly * Ly + Lz * Lz)
        uy, uz = Ly / ln, Lz / ln
        vy = s[3] - s[5] * rz
        vz = s[4] + s[5] * ry
        t = P[oK + i] * (ln - P[oL + i]) - P[oF + i] * (uy * vy + uz * vz)
        if t < 0.0:
            t = 0.0
        tau[i] = t
        Fy += t * uy
        Fz += t * uz
        N += t * (ry * uz - rz * uy)
    for j in range(n_a):
        if thrust[j] != 0.0:
            py, pz = P[oTp + 3 * j], P[oTp + 3 * j + 1]
            dy, dz = P[oTd + 3 * j], P[oTd + 3 * j + 1]
            ay = c * py - sn * pz
            az = sn * py + c * pz
            ey = c * dy - sn * dz
            ez = sn * dy + c * dz
            Fy += thrust[j] * ey
            Fz += thrust[j] * ez
            N += thrust[j] * (ay * ez - az * ey)
    out[0] = s[3]
    out[1] = s[4]
    out[2] = s[5]
    out[3] = Fy / m
    out[4] = Fz / m
    out[5] = N / inertia


@njit(cache=True)
def _spatial(P, s, thrust, out, tau):
    n_c = int(P[1])
    n_a = int(P[2])
    m = P[3]
    g = P[4]
    Ib = P[5:14].reshape(3, 3)
    oA = _HDR
    oB = oA + 3 * n_c
    oK = oB + 3 * n_c
    oL = oK + n_c
    oF = oL + n_c
    oTp = oF + n_c
    oTd = oTp + 3 * n_a
    R = np.empty((3, 3))
    S = np.empty((3, 3))
    Sd = np.empty((3, 3))
    _rot(P, s, R, S, Sd)
    thd = s[9:12]
    w = S @ thd
    F = np.zeros(3)
    F[2] = -m * g
    N = np.zeros(3)
    r = np.empty(3)
    L = np.empty(3)
    for i in range(n_c):
        b = P[oB + 3 * i: oB + 3 * i + 3]
        for k in range(3):
            r[k] = R[k, 0] * b[0] + R[k, 1] * b[1] + R[k, 2] * b[2]
            L[k] = P[oA + 3 * i + k] - s[k] - r[k]
        ln = math.sqrt(L[0] * L[0] + L[1] * L[1] + L[2] * L[2])
        # velocity of the attachment point: pdot + w x r
        v0 = s[6] + w[1] * r[2] - w[2] * r[1]
        v1 = s[7] + w[2] * r[0] - w[0] * r[2]
        v2 = s[8] + w[0] * r[1] - w[1] * r[0]
        ldot = -(L[0] * v0 + L[1] * v1 + L[2] * v2) / ln
        t = P[oK + i] * (ln - P[oL + i]) + P[oF + i] * ldot
        if t < 0.0:
            t = 0.0
        tau[i] = t
        f0, f1, f2 = t * L[0] / ln, t * L[1] / ln, t * L[2] / ln
        F[0] += f0
        F[1] += f1
        F[2] += f2
        N[0] += r[1] * f2 - r[2] * f1
        N[1] += r[2] * f0 - r[0] * f2
        N[2] += r[0] * f1 - r[1] * f0
    for j in range(n_a):
        if thrust[j] != 0.0:
            pb = P[oTp + 3 * j: oTp + 3 * j + 3]
            db = P[oTd + 3 * j: oTd + 3 * j + 3]
            a = R @ pb
            e = R @ db * thrust[j]
            F += e
            N[0] += a[1] * e[2] - a[2] * e[1]
            N[1] += a[2] * e[0] - a[0] * e[2]
            N[2] += a[0] * e[1] - a[1] * e[0]
    If = R @ Ib @ R.T
    Iw = If @ w
    gyro = np.empty(3)
    gyro[0] = w[1] * Iw[2] - w[2] * Iw[1]
    gyro[1] = w[2] * Iw[0] - w[0] * Iw[2]
    gyro[2] = w[0] * Iw[1] - w[1] * Iw[0]
    wdot = np.linalg.solve(If, N - gyro)
    thdd = np.linalg.solve(S, wdot - Sd @ thd)
    for k in range(6):
        out[k] = s[6 + k]
    for k in range(3):
        out[6 + k] = F[k] / m
        out[9 + k] = thdd[k]


@njit(cache=True)
def rhs(P, s, thrust, out, tau):
    """State derivative ``out = d[x, xdot]/dt`` for thrusts ``thrust`` (N); writes tensions."""
    if P[0] == 0.0:
        _planar(P, s, thrust, out, tau)
    else:
        _spatial(P, s, thrust, out, tau)


@njit(cache=True)
def tensions(P, states, out):
    """Cable tensions (N) for each row of ``states`` (K, 2n) into ``out`` (K, n_c)."""
    nx = states.shape[1]
    d = np.empty(nx)
    thrust = np.zeros(int(P[2]))
    for k in range(states.shape[0]):
        rhs(P, states[k], thrust, d, out[k])


@njit(cache=True)
def rk4_span(P, s, t0, t1, h, a0, rate, T_max, grid_dt, k_next, out):
    """Integrate from t0 to t1 (s) with classical RK4, steps of at most ``h`` aligned with the
    output grid ``k * grid_dt``; store the state at each grid point reached in ``out[k]``.

    The thrust of thruster j over the span is ``T_max[j] * clip(a0[j] + rate[j] (t - t0))``
    (valve opening fraction, linear in time: constant for ideal valves, a ramp while a slow
    valve opens or closes). The span never contains a switching instant: the caller splits
    the period there, so the right-hand side is smooth on every step.

    Returns the updated state and the index of the next grid point to store.
    """
    nx = s.shape[0]
    n_a = T_max.shape[0]
    n_c = int(P[1])
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    tmp = np.empty(nx)
    thrust = np.empty(n_a)
    tau = np.empty(n_c)
    t = t0
    n_out = out.shape[0]
    while t < t1 - 1e-13:
        t_grid = k_next * grid_dt
        t_stop = t1
        on_grid = False
        if k_next < n_out and t_grid <= t1 + 1e-13:
            t_stop = t_grid
            on_grid = True
        # substeps of at most h up to t_stop
        nsub = int(math.ceil((t_stop - t) / h - 1e-9))
        if nsub < 1:
            nsub = 1
        dt = (t_stop - t) / nsub
        for _ in range(nsub):
            for j in range(n_a):
                a = a0[j] + rate[j] * (t - t0)
                thrust[j] = T_max[j] * min(max(a, 0.0), 1.0)
            rhs(P, s, thrust, k1, tau)
            for q in range(nx):
                tmp[q] = s[q] + 0.5 * dt * k1[q]
            for j in range(n_a):
                a = a0[j] + rate[j] * (t + 0.5 * dt - t0)
                thrust[j] = T_max[j] * min(max(a, 0.0), 1.0)
            rhs(P, tmp, thrust, k2, tau)
            for q in range(nx):
                tmp[q] = s[q] + 0.5 * dt * k2[q]
            rhs(P, tmp, thrust, k3, tau)
            for j in range(n_a):
                a = a0[j] + rate[j] * (t + dt - t0)
                thrust[j] = T_max[j] * min(max(a, 0.0), 1.0)
            for q in range(nx):
                tmp[q] = s[q] + dt * k3[q]
            rhs(P, tmp, thrust, k4, tau)
            for q in range(nx):
                s[q] += dt / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
            t += dt
        t = t_stop
        if on_grid:
            for q in range(nx):
                out[k_next, q] = s[q]
            k_next += 1
    return k_next
