"""Compiled kernels of the nonlinear plant (numba): state derivative and RK4 spans.

These are the simulator's fast path. They implement the same model as
:mod:`cdpr_damping.dynamics` (paper eq. 5-13) in Newton-Euler form, ``m pddot = F + m g`` and
``I_f wdot + w x I_f w = N`` with ``w = S thdot``; the tests check both against each other.
With ``NUMBA_DISABLE_JIT=1`` they run as plain Python.

Parameters are packed in one float array ``P`` by :func:`pack_params` so that the kernels take
a fixed, small signature:

``P = [kind, n_c, n_a, m, g, I (9), I^-1 (9), A (n_c*3), B (n_c*3), k_s/l2 (n_c), l2 (n_c),
       f_c (n_c), thruster pos (n_a*3), thruster dir (n_a*3)]``
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["pack_params", "rhs", "rk4_span", "tensions", "valve_fraction"]

_HDR = 23  # kind, n_c, n_a, m, g, I (9), I^-1 (9)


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
        (np.linalg.inv(inertia3) if kind == "spatial" else np.zeros((3, 3))).ravel(),
        pad(anchors), pad(attachments), np.asarray(k_s) / np.asarray(l2), l2, f_c,
        pad(t_pos) if n_a else np.zeros(0), pad(t_dir) if n_a else np.zeros(0),
    ])


@njit(cache=True)
def _layout(P):
    """Sizes, mass, gravity and the offsets of each block of the packed parameters ``P``."""
    n_c = int(P[1])
    n_a = int(P[2])
    oA = _HDR
    oB = oA + 3 * n_c
    oK = oB + 3 * n_c
    oL = oK + n_c
    oF = oL + n_c
    oTp = oF + n_c
    oTd = oTp + 3 * n_a
    return n_c, n_a, P[3], P[4], oA, oB, oK, oL, oF, oTp, oTd


@njit(cache=True)
def _planar(P, s, thrust, ext, out, tau):
    n_c, n_a, m, g, oA, oB, oK, oL, oF, oTp, oTd = _layout(P)
    inertia = P[5]
    c, sn = math.cos(s[2]), math.sin(s[2])
    Fy = ext[0]
    Fz = -m * g + ext[1]
    N = ext[2]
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
def _spatial(P, s, thrust, ext, out, tau):
    n_c, n_a, m, g, oA, oB, oK, oL, oF, oTp, oTd = _layout(P)
    oI = 5  # body inertia (row-major 3x3)
    oJ = 14  # its inverse
    phi, th, psi = s[3], s[4], s[5]
    dphi, dth, dpsi = s[9], s[10], s[11]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(th), math.sin(th)
    cp, sp = math.cos(psi), math.sin(psi)
    # R = Rx(phi) Ry(theta) Rz(psi)
    r00, r01, r02 = ct * cp, -ct * sp, st
    r10, r11, r12 = cf * sp + sf * st * cp, cf * cp - sf * st * sp, -sf * ct
    r20, r21, r22 = sf * sp - cf * st * cp, sf * cp + cf * st * sp, cf * ct
    # omega = S(angles) angle rates (world frame), eq. 8
    w0 = dphi + st * dpsi
    w1 = cf * dth - sf * ct * dpsi
    w2 = sf * dth + cf * ct * dpsi
    F0, F1, F2 = ext[0], ext[1], ext[2] - m * g
    N0, N1, N2 = ext[3], ext[4], ext[5]
    for i in range(n_c):
        b0, b1, b2 = P[oB + 3 * i], P[oB + 3 * i + 1], P[oB + 3 * i + 2]
        x0 = r00 * b0 + r01 * b1 + r02 * b2
        x1 = r10 * b0 + r11 * b1 + r12 * b2
        x2 = r20 * b0 + r21 * b1 + r22 * b2
        L0 = P[oA + 3 * i] - s[0] - x0
        L1 = P[oA + 3 * i + 1] - s[1] - x1
        L2 = P[oA + 3 * i + 2] - s[2] - x2
        ln = math.sqrt(L0 * L0 + L1 * L1 + L2 * L2)
        # velocity of the attachment point: pdot + w x r
        v0 = s[6] + w1 * x2 - w2 * x1
        v1 = s[7] + w2 * x0 - w0 * x2
        v2 = s[8] + w0 * x1 - w1 * x0
        ldot = -(L0 * v0 + L1 * v1 + L2 * v2) / ln
        t = P[oK + i] * (ln - P[oL + i]) + P[oF + i] * ldot
        if t < 0.0:
            t = 0.0
        tau[i] = t
        f0, f1, f2 = t * L0 / ln, t * L1 / ln, t * L2 / ln
        F0 += f0
        F1 += f1
        F2 += f2
        N0 += x1 * f2 - x2 * f1
        N1 += x2 * f0 - x0 * f2
        N2 += x0 * f1 - x1 * f0
    for j in range(n_a):
        if thrust[j] != 0.0:
            p0, p1, p2 = P[oTp + 3 * j], P[oTp + 3 * j + 1], P[oTp + 3 * j + 2]
            d0, d1, d2 = P[oTd + 3 * j], P[oTd + 3 * j + 1], P[oTd + 3 * j + 2]
            a0 = r00 * p0 + r01 * p1 + r02 * p2
            a1 = r10 * p0 + r11 * p1 + r12 * p2
            a2 = r20 * p0 + r21 * p1 + r22 * p2
            e0 = (r00 * d0 + r01 * d1 + r02 * d2) * thrust[j]
            e1 = (r10 * d0 + r11 * d1 + r12 * d2) * thrust[j]
            e2 = (r20 * d0 + r21 * d1 + r22 * d2) * thrust[j]
            F0 += e0
            F1 += e1
            F2 += e2
            N0 += a1 * e2 - a2 * e1
            N1 += a2 * e0 - a0 * e2
            N2 += a0 * e1 - a1 * e0
    # Euler's equation in the body frame: I_b wb' = N_b - wb x I_b wb
    wb0 = r00 * w0 + r10 * w1 + r20 * w2
    wb1 = r01 * w0 + r11 * w1 + r21 * w2
    wb2 = r02 * w0 + r12 * w1 + r22 * w2
    Nb0 = r00 * N0 + r10 * N1 + r20 * N2
    Nb1 = r01 * N0 + r11 * N1 + r21 * N2
    Nb2 = r02 * N0 + r12 * N1 + r22 * N2
    h0 = P[oI] * wb0 + P[oI + 1] * wb1 + P[oI + 2] * wb2
    h1 = P[oI + 3] * wb0 + P[oI + 4] * wb1 + P[oI + 5] * wb2
    h2 = P[oI + 6] * wb0 + P[oI + 7] * wb1 + P[oI + 8] * wb2
    q0 = Nb0 - (wb1 * h2 - wb2 * h1)
    q1 = Nb1 - (wb2 * h0 - wb0 * h2)
    q2 = Nb2 - (wb0 * h1 - wb1 * h0)
    ab0 = P[oJ] * q0 + P[oJ + 1] * q1 + P[oJ + 2] * q2
    ab1 = P[oJ + 3] * q0 + P[oJ + 4] * q1 + P[oJ + 5] * q2
    ab2 = P[oJ + 6] * q0 + P[oJ + 7] * q1 + P[oJ + 8] * q2
    # world angular acceleration, minus Sdot thdot, then S^-1 (closed form, det S = cos theta)
    v0 = r00 * ab0 + r01 * ab1 + r02 * ab2 - ct * dth * dpsi
    v1 = (r10 * ab0 + r11 * ab1 + r12 * ab2
          - (-sf * dphi * dth + (-cf * ct * dphi + sf * st * dth) * dpsi))
    v2 = (r20 * ab0 + r21 * ab1 + r22 * ab2
          - (cf * dphi * dth + (-sf * ct * dphi - cf * st * dth) * dpsi))
    y1 = cf * v1 + sf * v2
    y2 = (-sf * v1 + cf * v2) / ct
    y0 = v0 - st * y2
    for k in range(6):
        out[k] = s[6 + k]
    out[6] = F0 / m
    out[7] = F1 / m
    out[8] = F2 / m
    out[9] = y0
    out[10] = y1
    out[11] = y2


@njit(cache=True)
def rhs(P, s, thrust, ext, out, tau):
    """State derivative ``out = d[x, xdot]/dt`` for thrusts ``thrust`` (N) and an external
    world-frame wrench ``ext`` (force N, moment about G N m; shape (n,)); writes tensions."""
    if P[0] == 0.0:
        _planar(P, s, thrust, ext, out, tau)
    else:
        _spatial(P, s, thrust, ext, out, tau)


@njit(cache=True)
def tensions(P, states, out):
    """Cable tensions (N) for each row of ``states`` (K, 2n) into ``out`` (K, n_c)."""
    nx = states.shape[1]
    d = np.empty(nx)
    thrust = np.zeros(int(P[2]))
    ext = np.zeros(nx // 2)
    for k in range(states.shape[0]):
        rhs(P, states[k], thrust, ext, d, out[k])


@njit(cache=True)
def valve_fraction(a0, rate, target, k, dt):
    """Opening fraction of a valve ``dt`` s into a span, in [0, 1].

    ``clip(target + (a0 - target) exp(-k dt) + rate dt, 0, 1)``: constant (``rate = k = 0``)
    for an ideal valve, a linear ramp (``rate = +-1 / rise_time``, ``k = 0``) or a first-order
    lag towards ``target`` (``rate = 0``, ``k = 1 / time constant``).
    """
    v = target + (a0 - target) * math.exp(-k * dt) + rate * dt
    return min(max(v, 0.0), 1.0)


@njit(cache=True)
def _thrusts(a0, rate, target, k, T_max, dt, out):
    """Thrusts (N) ``dt`` s into a span: ``T_max * valve_fraction(...)`` per valve."""
    for j in range(T_max.shape[0]):
        out[j] = T_max[j] * valve_fraction(a0[j], rate[j], target[j], k[j], dt)


@njit(cache=True)
def rk4_span(P, s, t0, t1, h, a0, rate, target, k_lag, T_max, ext, grid_dt, k_next, out,
             acc):
    """Integrate from t0 to t1 (s) with classical RK4, steps of at most ``h`` aligned with the
    output grid ``k * grid_dt``; store the state at each grid point reached in ``out[k]``.

    The thrust of thruster j over the span is ``T_max[j] * valve_fraction(a0[j], rate[j],
    target[j], k_lag[j], t - t0)`` (constant for ideal valves, a ramp or a first-order lag
    while a real valve opens or closes); ``ext`` is a constant external world wrench (N, N m).
    The span never contains a switching instant: the caller splits the period there, so the
    right-hand side is smooth on every step.

    ``acc[k]`` receives the pose accelerations at grid point k (with the thrust there).

    Returns the index of the next grid point to store (the state ``s`` is updated in place).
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
            _thrusts(a0, rate, target, k_lag, T_max, t - t0, thrust)
            rhs(P, s, thrust, ext, k1, tau)
            for q in range(nx):
                tmp[q] = s[q] + 0.5 * dt * k1[q]
            _thrusts(a0, rate, target, k_lag, T_max, t + 0.5 * dt - t0, thrust)
            rhs(P, tmp, thrust, ext, k2, tau)
            for q in range(nx):
                tmp[q] = s[q] + 0.5 * dt * k2[q]
            rhs(P, tmp, thrust, ext, k3, tau)
            _thrusts(a0, rate, target, k_lag, T_max, t + dt - t0, thrust)
            for q in range(nx):
                tmp[q] = s[q] + dt * k3[q]
            rhs(P, tmp, thrust, ext, k4, tau)
            for q in range(nx):
                s[q] += dt / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
            t += dt
        t = t_stop
        if on_grid:
            for q in range(nx):
                out[k_next, q] = s[q]
            _thrusts(a0, rate, target, k_lag, T_max, t - t0, thrust)
            rhs(P, s, thrust, ext, k1, tau)
            for q in range(nx // 2):
                acc[k_next, q] = k1[nx // 2 + q]
            k_next += 1
    return k_next
