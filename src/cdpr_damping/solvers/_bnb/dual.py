"""The node bound of ``bnb``: the Lagrange dual of the node relaxation, maximised by Newton.

Notation (see :mod:`cdpr_damping.solvers.bnb` for the derivation)::

    H = W W' + R + d I,  R PSD (dropped),  d <= lambda_min(H)
    relaxation  P(x) = 1/2 |W'x|^2 + eps/2 |x|^2 + c'x,   c = f + (d - eps)/2,
    which equals J(x) - 1/2 x'Rx <= J(x) on binary x, and its Lagrange dual
    g(lam) = -1/2 |lam|^2 + sum_i phi_i(c_i + w_i' lam)  (w_i = row i of W),
    phi(s) = min_{x in [0,1]} (s x + eps/2 x^2), or s x_i + eps/2 x_i for a fixed x_i.

Semi-continuous variables ``x_i in {0} U [lo_i, hi_i]`` (0 < lo_i <= hi_i; binary:
``lo_i = hi_i = 1``) are relaxed to the box ``[0, hi_i]`` while free and to ``[lo_i, hi_i]``
once fixed "on" (``fixed[i] = 1``); every kernel takes the arrays ``lo, hi``. With
``lo = hi = 1`` every kernel does the same floating-point operations as the binary one.
For non-binary variables the relaxation is a lower bound of ``J`` only with ``c = f`` (no
part of the diagonal shift moved into the linear term, ``eps <= d``), see
:mod:`cdpr_damping.solvers.bnb`.

Any ``lam`` gives a valid lower bound ``g(lam)``; a semismooth Newton method maximises it.
Every kernel adds what it computed to the ``dual_ops`` / ``factor_ops`` counters of the
statistics record ``st`` (multiply-adds).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .budget import limit_hit, now, work_done
from .linalg import _FM, chol_solve, copy_to, dot, matvec, rmatvec

__all__ = ["dual_eval", "maximise_dual", "phi", "phi_box"]


@njit(cache=True)
def phi(s, eps):
    """Dual term of a free variable: min over x in [0,1] of s x + eps/2 x^2."""
    if s >= 0.0:
        return 0.0
    if s <= -eps:
        return s + 0.5 * eps
    return -0.5 * s * s / eps


@njit(cache=True)
def phi_box(s, eps, a, b):
    """min over x in [a, b] of s x + eps/2 x^2 (0 <= a <= b)."""
    x = -s / eps
    if x <= a:
        x = a
    elif x >= b:
        x = b
    return s * x + 0.5 * eps * x * x


@njit(cache=True)
def dual_eval(W, c, eps, fixed, lam, s, x, z, st, lo, hi):
    """Evaluate dual g(lam) and primal P(x(lam)); fills s = c + W lam, x = x(lam), z = W'x."""
    n, k = W.shape
    matvec(W, lam, s)
    g = 0.0
    for j in range(k):
        g -= 0.5 * lam[j] * lam[j]
    cx = 0.0
    xx = 0.0
    for i in range(n):
        si = s[i] + c[i]
        s[i] = si
        fi = fixed[i]
        if fi == 1:
            if lo[i] == hi[i]:
                xi = hi[i]
            else:
                xi = -si / eps
                if xi <= lo[i]:
                    xi = lo[i]
                elif xi >= hi[i]:
                    xi = hi[i]
            g += si * xi + 0.5 * eps * xi * xi
        elif fi == 0:
            xi = 0.0
        elif si >= 0.0:
            xi = 0.0
        elif si <= -eps * hi[i]:
            xi = hi[i]
            g += si * xi + 0.5 * eps * xi * xi
        else:
            xi = -si / eps
            g -= 0.5 * si * si / eps
        x[i] = xi
        cx += c[i] * xi
        xx += xi * xi
    m = rmatvec(W, x, z)
    zz = 0.0
    for j in range(k):
        zz += z[j] * z[j]
    P = 0.5 * zz + 0.5 * eps * xx + cx
    st["dual_ops"] += float(n * k + n + m * k + 2 * k)
    st["calls"] += 1.0
    return g, P


@njit(cache=True)
def _fractional(fixed, s, eps, lo, hi, i):
    """True when x_i(lam) lies strictly inside its box (free: [0, hi], on: [lo, hi])."""
    if fixed[i] < 0:
        return -eps * hi[i] < s[i] < 0.0
    if fixed[i] == 1:
        return -eps * hi[i] < s[i] < -eps * lo[i]
    return False


@njit(cache=True)
def _newton_dir(W, eps, fixed, s, r, d, st, lo, hi):
    """Newton direction d = (I + W_A'W_A/eps)^{-1} r via Woodbury, A = fractional set."""
    n, k = W.shape
    m = 0
    for i in range(n):
        if _fractional(fixed, s, eps, lo, hi, i):
            m += 1
    for j in range(k):
        d[j] = r[j]
    st["factor_ops"] += float(n + k)
    st["calls"] += 1.0
    if m == 0:
        return
    A = np.empty(m, dtype=np.int64)
    m = 0
    for i in range(n):
        if _fractional(fixed, s, eps, lo, hi, i):
            A[m] = i
            m += 1
    WA = np.empty((m, k))
    for a in range(m):
        for j in range(k):
            WA[a, j] = W[A[a], j]
    M = np.empty((m, m))
    for a in range(m):
        for b in range(a + 1):
            v = dot(WA[a], WA[b])
            M[a, b] = v
            M[b, a] = v
        M[a, a] += eps
    rhs = np.empty(m)
    matvec(WA, r, rhs)
    y = chol_solve(M, rhs)
    for a in range(m):
        ya = y[a]
        for j in range(k):
            d[j] -= WA[a, j] * ya
    fm = float(m)
    st["factor_ops"] += float(n) + 3.0 * fm * k + 0.5 * fm * (fm + 1.0) * k \
        + fm * fm * fm / 6.0 + fm * fm


@njit(cache=True, fastmath=_FM)
def _dir_slope(t, s, u, fixed, eps, lam_d, dd, fix1_u, lo, hi):
    """Derivative of g(lam + t d) in t (u = W d, lam_d = lam'd, dd = d'd)."""
    acc = -lam_d - t * dd + fix1_u
    for i in range(s.shape[0]):
        if fixed[i] < 0:
            si = s[i] + t * u[i]
            if si <= -eps * hi[i]:
                acc += hi[i] * u[i]
            elif si < 0.0:
                acc -= si / eps * u[i]
        elif fixed[i] == 1 and lo[i] < hi[i]:
            xi = -(s[i] + t * u[i]) / eps
            if xi <= lo[i]:
                xi = lo[i]
            elif xi >= hi[i]:
                xi = hi[i]
            acc += xi * u[i]
    return acc


@njit(cache=True)
def _exact_step(W, s, d, lam, fixed, eps, u, st, lo, hi):
    """Maximiser t >= 0 of the concave piecewise-quadratic g(lam + t d) (regula falsi).

    Each evaluation of the directional derivative costs O(n) once ``u = W d`` is known.
    """
    n, k = W.shape
    st["calls"] += 1.0
    matvec(W, d, u)
    lam_d = dot(lam, d)
    dd = dot(d, d)
    fix1_u = 0.0
    for i in range(n):
        if fixed[i] == 1 and lo[i] == hi[i]:
            fix1_u += hi[i] * u[i]
    evals = 1
    a = 0.0
    fa = _dir_slope(0.0, s, u, fixed, eps, lam_d, dd, fix1_u, lo, hi)
    if fa <= 0.0:
        st["dual_ops"] += float(n * k + 2 * k + n + evals * n)
        return 0.0
    b = 1.0
    fb = _dir_slope(b, s, u, fixed, eps, lam_d, dd, fix1_u, lo, hi)
    evals += 1
    while fb > 0.0 and b < 1e8:
        a = b
        fa = fb
        b *= 4.0
        fb = _dir_slope(b, s, u, fixed, eps, lam_d, dd, fix1_u, lo, hi)
        evals += 1
    if fb > 0.0:
        st["dual_ops"] += float(n * k + 2 * k + n + evals * n)
        return b
    side = 0
    t = b
    for _ in range(40):
        t = (a * fb - b * fa) / (fb - fa)
        ft = _dir_slope(t, s, u, fixed, eps, lam_d, dd, fix1_u, lo, hi)
        evals += 1
        if abs(ft) <= 1e-12 * (abs(fa) + 1e-300) or (b - a) <= 1e-12 * b:
            break
        if ft > 0.0:
            a = t
            fa = ft
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            b = t
            fb = ft
            if side == -1:
                fa *= 0.5
            side = -1
    st["dual_ops"] += float(n * k + 2 * k + n + evals * n)
    return t


@njit(cache=True)
def maximise_dual(W, c, eps, fixed, lam, ub, iters, root, opts, lim, st,
                  s, x, z, r, d, lam_t, u, lo, hi):
    """Raise the node bound ``g(lam)`` by Newton steps from the multipliers ``lam`` (in place).

    Stops when the node is pruned (``g >= ub - tol``), when it provably cannot be (the primal
    value ``P(x(lam)) < ub - tol``, not at the root, with ``early_branch``), at convergence
    (duality gap below ``newton_tol``), after ``iters`` iterations, or when the next iteration
    would likely overrun the limits (judged by the cost of the last one). On return ``s``,
    ``x``, ``z`` belong to the final ``lam``.

    Returns
    -------
    best_g : float
        The bound reached (cost units).
    pruned : bool
        The bound reached the incumbent.
    timed : int
        The status code of the limit the next iteration would likely have overrun (the search
        must stop), or -1.
    """
    k = W.shape[1]
    g, P = dual_eval(W, c, eps, fixed, lam, s, x, z, st, lo, hi)
    best_g = g
    pruned = False
    timed = -1
    for it in range(iters):
        tol = max(opts.atol, opts.rtol * abs(ub))
        if best_g >= ub - tol:
            pruned = True
            break
        if opts.early_branch and P < ub - tol and it >= opts.early_branch_after and not root:
            break           # relaxation is below the incumbent: cannot prune, branch
        if P - best_g <= opts.newton_tol * max(1.0, abs(P)):
            break           # converged
        t_it0 = now() if lim.deadline < np.inf else 0.0
        w_it0 = work_done(lim, st)
        timed = limit_hit(lim, t_it0 + 1.5 * st["last_iter_time"],
                          w_it0 + 1.5 * st["last_iter_work"])
        if timed >= 0:
            break             # the next iteration would likely overrun the limits
        for j in range(k):
            r[j] = z[j] - lam[j]
        _newton_dir(W, eps, fixed, s, r, d, st, lo, hi)
        slope = 0.0
        for j in range(k):
            slope += r[j] * d[j]
        ok = False
        if opts.exact_line_search:
            t = _exact_step(W, s, d, lam, fixed, eps, u, st, lo, hi)
            for j in range(k):
                lam_t[j] = lam[j] + t * d[j]
            g_t, P_t = dual_eval(W, c, eps, fixed, lam_t, s, x, z, st, lo, hi)
            ok = t > 0.0 and g_t > best_g
        else:
            t = 1.0
            for _ls in range(30):
                for j in range(k):
                    lam_t[j] = lam[j] + t * d[j]
                g_t, P_t = dual_eval(W, c, eps, fixed, lam_t, s, x, z, st, lo, hi)
                if g_t >= best_g + 1e-4 * t * slope:
                    ok = True
                    break
                t *= 0.5
        st["newton_iters"] += 1
        if lim.deadline < np.inf:
            st["last_iter_time"] = now() - t_it0
        st["last_iter_work"] = work_done(lim, st) - w_it0
        if not ok:
            g, P = dual_eval(W, c, eps, fixed, lam, s, x, z, st, lo, hi)
            break
        copy_to(lam, lam_t)
        g = g_t
        P = P_t
        best_g = g
    return best_g, pruned, timed
