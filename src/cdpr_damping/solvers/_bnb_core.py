"""Compiled kernels of the ``bnb`` backend (numba ``@njit(cache=True)``).

Everything here also runs as plain Python with ``NUMBA_DISABLE_JIT=1`` (slowly).

Notation (see :mod:`cdpr_damping.solvers.bnb` for the derivation)::

    H = W W' + R + d I,  R PSD (dropped),  d <= lambda_min(H)
    relaxation  P(x) = 1/2 |W'x|^2 + eps/2 |x|^2 + c'x,   c = f + (d - eps)/2,
    which equals J(x) - 1/2 x'Rx <= J(x) on binary x, and its Lagrange dual
    g(lam) = -1/2 |lam|^2 + sum_i phi_i(c_i + w_i' lam)  (w_i = row i of W),
    phi(s) = min_{x in [0,1]} (s x + eps/2 x^2), or s x_i + eps/2 x_i for a fixed x_i.

Any ``lam`` gives a valid lower bound ``g(lam)``; a semismooth Newton method maximises it.
"""

from __future__ import annotations

import time

import numba
import numpy as np
from numba import njit

__all__ = ["bnb_search", "local_search", "objective_nb"]

# status codes returned by bnb_search
ST_OPTIMAL = 0
ST_TIME = 1
ST_NODES = 2


@njit(cache=True)
def _now() -> float:
    with numba.objmode(t="float64"):
        t = time.perf_counter()
    return t


# Small dense kernels written as loops: no BLAS/LAPACK call inside the search, so that a
# multi-threaded BLAS cannot oversubscribe the (shared, 2-core) CPU and spoil the deadline.
_FM = {"reassoc", "contract", "nsz", "arcp"}  # no 'nnan'/'ninf': infinities are used


@njit(cache=True, fastmath=_FM)
def _dot(a, b):
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@njit(cache=True, fastmath=_FM)
def _matvec(A, v, out):
    """out = A v (A row-major)."""
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(A.shape[1]):
            acc += A[i, j] * v[j]
        out[i] = acc


@njit(cache=True, fastmath=_FM)
def _rmatvec(A, v, out):
    """out = A' v (A row-major), skipping zero entries of v."""
    out[:] = 0.0
    for i in range(A.shape[0]):
        vi = v[i]
        if vi != 0.0:
            for j in range(A.shape[1]):
                out[j] += A[i, j] * vi


@njit(cache=True, fastmath=_FM)
def _grad(H, f, x, g):
    """g = H x + f for a 0/1 vector x (H symmetric: rows are columns)."""
    g[:] = f
    n = x.shape[0]
    for i in range(n):
        if x[i] != 0.0:
            for j in range(n):
                g[j] += H[i, j]


@njit(cache=True, fastmath=_FM)
def _chol_solve(M, b):
    """Solve M y = b for SPD M (overwritten by its Cholesky factor); returns y."""
    m = M.shape[0]
    for j in range(m):
        acc = M[j, j]
        for q in range(j):
            acc -= M[j, q] * M[j, q]
        if acc <= 0.0:
            acc = 1e-300
        ljj = np.sqrt(acc)
        M[j, j] = ljj
        for i in range(j + 1, m):
            acc = M[i, j]
            for q in range(j):
                acc -= M[i, q] * M[j, q]
            M[i, j] = acc / ljj
    y = b.copy()
    for i in range(m):
        acc = y[i]
        for q in range(i):
            acc -= M[i, q] * y[q]
        y[i] = acc / M[i, i]
    for i in range(m - 1, -1, -1):
        acc = y[i]
        for q in range(i + 1, m):
            acc -= M[q, i] * y[q]
        y[i] = acc / M[i, i]
    return y


@njit(cache=True)
def objective_nb(H, f, x):
    """1/2 x'Hx + f'x for a 0/1 vector x."""
    g = np.empty(x.shape[0])
    _grad(H, f, x, g)
    return 0.5 * (_dot(x, g) + _dot(x, f))


@njit(cache=True)
def local_search(H, f, x, max_moves, two_flip, deadline):
    """Best-improvement 1-flip (then 2-flip) descent from the binary plan ``x`` (in place).

    Returns the objective of the final plan. Flipping ``i`` changes J by
    ``(1 - 2 x_i) g_i + H_ii / 2`` with ``g = Hx + f``; flipping ``i`` and ``j`` by the sum
    of both plus ``(1 - 2x_i)(1 - 2x_j) H_ij``. Stops at ``deadline`` (perf_counter s).
    """
    n = x.shape[0]
    g = np.empty(n)
    _grad(H, f, x, g)
    val = 0.5 * (_dot(x, g) + _dot(x, f))
    dlt = np.empty(n)
    for mv in range(max_moves):
        best = -1e-12 * max(1.0, abs(val))
        bi = -1
        for i in range(n):
            si = 1.0 - 2.0 * x[i]
            dlt[i] = si * g[i] + 0.5 * H[i, i]
            if dlt[i] < best:
                best = dlt[i]
                bi = i
        bj = -1
        if bi < 0 and two_flip:
            if _now() > deadline:
                break
            for i in range(n):
                si = 1.0 - 2.0 * x[i]
                for j in range(i + 1, n):
                    d2 = dlt[i] + dlt[j] + si * (1.0 - 2.0 * x[j]) * H[i, j]
                    if d2 < best:
                        best = d2
                        bi = i
                        bj = j
        if bi < 0:
            break
        for idx in (bi, bj):
            if idx < 0:
                continue
            si = 1.0 - 2.0 * x[idx]
            x[idx] = 1.0 - x[idx]
            for j in range(n):
                g[j] += si * H[j, idx]
        val += best
        if (mv & 15) == 15 and _now() > deadline:
            break
    return 0.5 * (_dot(x, g) + _dot(x, f))


@njit(cache=True)
def block_search(H, f, x, b, max_rounds, deadline):
    """Descent over time-step pattern moves (in place); returns the final objective.

    A move sets the ``b`` variables of one time step, or of two consecutive time steps, to
    any of their ``2^b`` (``4^b``) patterns, e.g. a +x pulse followed by a -x pulse, which
    no 1- or 2-flip reaches. The change of J for a change ``delta`` on the index set ``B``
    is ``delta' g_B + 1/2 delta' H_BB delta`` with ``g = Hx + f``. Only for ``b <= 4``.
    """
    return block_search_from(H, f, x, b, max_rounds, deadline, 0)


@njit(cache=True)
def block_search_from(H, f, x, b, max_rounds, deadline, t_lo):
    """:func:`block_search` restricted to the time steps ``>= t_lo`` (in place)."""
    n = x.shape[0]
    g = np.empty(n)
    _grad(H, f, x, g)
    val = 0.5 * (_dot(x, g) + _dot(x, f))
    if b > 4 or n % b != 0:
        return val
    nb = n // b
    P = 1 << b
    D1 = np.empty((nb, P))
    dl = np.empty((nb, P, b))
    for _ in range(max_rounds):
        if _now() > deadline:
            break
        for t in range(t_lo, nb):
            o = t * b
            for p in range(P):
                acc = 0.0
                for i in range(b):
                    di = float((p >> i) & 1) - x[o + i]
                    dl[t, p, i] = di
                    acc += di * g[o + i]
                for i in range(b):
                    di = dl[t, p, i]
                    if di != 0.0:
                        for j in range(b):
                            acc += 0.5 * di * dl[t, p, j] * H[o + i, o + j]
                D1[t, p] = acc
        best = -1e-12 * max(1.0, abs(val))
        bt = -1
        bp = 0
        bq = -1
        for t in range(t_lo, nb):
            for p in range(P):
                if D1[t, p] < best:
                    best = D1[t, p]
                    bt = t
                    bp = p
                    bq = -1
        for t in range(t_lo, nb - 1):
            if (t & 7) == 7 and _now() > deadline:
                break
            o = t * b
            # exact pruning: |cross term| <= sum |H_(t, t+1)| (every |delta_i| <= 1)
            cmax = 0.0
            for i in range(b):
                for j in range(b):
                    cmax += abs(H[o + i, o + b + j])
            m1 = np.inf
            for q in range(P):
                m1 = min(m1, D1[t + 1, q])
            for p in range(P):
                if D1[t, p] + m1 - cmax >= best:
                    continue
                for q in range(P):
                    acc = D1[t, p] + D1[t + 1, q]
                    if acc - cmax >= best:
                        continue
                    for i in range(b):
                        di = dl[t, p, i]
                        if di != 0.0:
                            for j in range(b):
                                acc += di * dl[t + 1, q, j] * H[o + i, o + b + j]
                    if acc < best:
                        best = acc
                        bt = t
                        bp = p
                        bq = q
        if bt < 0:
            break
        for blk in range(2):
            t = bt + blk
            pat = bp if blk == 0 else bq
            if pat < 0:
                continue
            o = t * b
            for i in range(b):
                di = dl[t, pat, i]
                if di != 0.0:
                    x[o + i] += di
                    for j in range(n):
                        g[j] += di * H[o + i, j]
        val += best
    return 0.5 * (_dot(x, g) + _dot(x, f))


@njit(cache=True)
def shift_search(H, f, x, b, max_len, max_rounds, deadline):
    """Descent over segment re-timing moves (in place); returns the final objective.

    A move shifts the patterns of the time steps ``a .. e-1`` (at most ``max_len`` of
    them) one step earlier or later, the vacated step closed, e.g. a pulse train started
    one step sooner. The change of J is ``delta' g + 1/2 delta' H delta`` over the changed
    entries only (cheap for the sparse near-equilibrium plans). Stops at ``deadline``.
    """
    n = x.shape[0]
    g = np.empty(n)
    _grad(H, f, x, g)
    val = 0.5 * (_dot(x, g) + _dot(x, f))
    if n % b != 0:
        return val
    nb = n // b
    ci = np.empty(n, dtype=np.int64)
    cd = np.empty(n)
    y = np.empty(n)
    for _ in range(max_rounds):
        best = -1e-9 * max(1.0, abs(val))
        ba = -1
        be = -1
        bdir = 0
        for a in range(nb):
            if _now() > deadline:
                break
            for e in range(a + 1, min(nb, a + max_len) + 1):
                for dirn in (-1, 1):
                    if dirn == -1 and a == 0:
                        continue
                    lo = a - 1 if dirn == -1 else a
                    hi = e if dirn == -1 else min(e + 1, nb)
                    m = 0
                    for t in range(lo, hi):
                        src = t + 1 if dirn == -1 else t - 1
                        for i in range(b):
                            if src < a or src >= e:
                                v = 0.0
                            else:
                                v = x[src * b + i]
                            dv = v - x[t * b + i]
                            if dv != 0.0:
                                ci[m] = t * b + i
                                cd[m] = dv
                                m += 1
                    if m == 0:
                        continue
                    acc = 0.0
                    for p in range(m):
                        acc += cd[p] * g[ci[p]]
                        row = ci[p]
                        for q in range(m):
                            acc += 0.5 * cd[p] * cd[q] * H[row, ci[q]]
                    if acc < best:
                        best = acc
                        ba = a
                        be = e
                        bdir = dirn
        if ba < 0:
            break
        y[:] = x
        lo = ba - 1 if bdir == -1 else ba
        hi = be if bdir == -1 else min(be + 1, nb)
        for t in range(lo, hi):
            src = t + 1 if bdir == -1 else t - 1
            for i in range(b):
                y[t * b + i] = 0.0 if (src < ba or src >= be) else x[src * b + i]
        for j in range(n):
            dv = y[j] - x[j]
            if dv != 0.0:
                x[j] = y[j]
                for q in range(n):
                    g[q] += dv * H[q, j]
        val += best
    return 0.5 * (_dot(x, g) + _dot(x, f))


@njit(cache=True)
def tail_search(H, f, x_best, ub, b, step, rounds, deadline):
    """Tail re-planning moves on the incumbent ``x_best`` (in place); returns its objective.

    For ``t = T - step, T - 2 step, ...`` (latest first): close every valve from time step
    ``t`` on, re-plan by 1-flip search, pattern moves on the steps ``>= t - 2`` and 1-flip
    search again; keep the result if it beats the incumbent. The depth-first tree branches
    in time order and so never revisits the end of the horizon within the deadline, where
    the near-equilibrium optimum differs from the shifted plan by a re-timed pulse train.
    """
    n = x_best.shape[0]
    if b > 4 or n % b != 0:
        return ub
    nb = n // b
    xc = np.empty(n)
    xc[:] = x_best
    ones = 0.0
    for i in range(n):
        ones += xc[i]
    v = ub
    if ones <= n // 8:
        # re-timing moves first, on sparse (near-equilibrium) plans only, where they are
        # cheap; a quarter of the remaining time at most
        t_sh = deadline
        if deadline < np.inf:
            t_now = _now()
            t_sh = t_now + 0.25 * (deadline - t_now)
        v = shift_search(H, f, xc, b, 8, 8, t_sh)
    if v < ub - 1e-12 * max(1.0, abs(ub)):
        v = local_search(H, f, xc, 2 * n, False, deadline)
        ub = v
        x_best[:] = xc
    t = nb - step
    while t >= 0:
        if _now() > deadline:
            break
        xc[:] = x_best
        for i in range(t * b, n):
            xc[i] = 0.0
        v = local_search(H, f, xc, 2 * n, False, deadline)
        v2 = block_search_from(H, f, xc, b, rounds, deadline, max(0, t - 2))
        if v2 < v - 1e-12 * max(1.0, abs(v)):
            v = local_search(H, f, xc, 2 * n, False, deadline)
        if v < ub - 1e-12 * max(1.0, abs(ub)):
            ub = v
            x_best[:] = xc
        t -= step
    return ub


@njit(cache=True)
def _dual_eval(W, c, eps, fixed, lam, s, x, z):
    """Evaluate dual g(lam) and primal P(x(lam)); fills s = c + W lam, x = x(lam), z = W'x."""
    n, k = W.shape
    _matvec(W, lam, s)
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
            xi = 1.0
            g += si + 0.5 * eps
        elif fi == 0:
            xi = 0.0
        elif si >= 0.0:
            xi = 0.0
        elif si <= -eps:
            xi = 1.0
            g += si + 0.5 * eps
        else:
            xi = -si / eps
            g -= 0.5 * si * si / eps
        x[i] = xi
        cx += c[i] * xi
        xx += xi * xi
    _rmatvec(W, x, z)
    zz = 0.0
    for j in range(k):
        zz += z[j] * z[j]
    P = 0.5 * zz + 0.5 * eps * xx + cx
    return g, P


@njit(cache=True)
def _newton_dir(W, eps, fixed, s, r, d):
    """Newton direction d = (I + W_A'W_A/eps)^{-1} r via Woodbury, A = fractional free set."""
    n, k = W.shape
    m = 0
    for i in range(n):
        if fixed[i] < 0 and -eps < s[i] < 0.0:
            m += 1
    for j in range(k):
        d[j] = r[j]
    if m == 0:
        return
    A = np.empty(m, dtype=np.int64)
    m = 0
    for i in range(n):
        if fixed[i] < 0 and -eps < s[i] < 0.0:
            A[m] = i
            m += 1
    WA = np.empty((m, k))
    for a in range(m):
        for j in range(k):
            WA[a, j] = W[A[a], j]
    M = np.empty((m, m))
    for a in range(m):
        for b in range(a + 1):
            v = _dot(WA[a], WA[b])
            M[a, b] = v
            M[b, a] = v
        M[a, a] += eps
    rhs = np.empty(m)
    _matvec(WA, r, rhs)
    y = _chol_solve(M, rhs)
    for a in range(m):
        ya = y[a]
        for j in range(k):
            d[j] -= WA[a, j] * ya


@njit(cache=True, fastmath=_FM)
def _dir_slope(t, s, u, fixed, eps, lam_d, dd, fix1_u):
    """Derivative of g(lam + t d) in t (u = W d, lam_d = lam'd, dd = d'd)."""
    acc = -lam_d - t * dd + fix1_u
    for i in range(s.shape[0]):
        if fixed[i] < 0:
            si = s[i] + t * u[i]
            if si <= -eps:
                acc += u[i]
            elif si < 0.0:
                acc -= si / eps * u[i]
    return acc


@njit(cache=True)
def _exact_step(W, s, d, lam, fixed, eps, u):
    """Maximiser t >= 0 of the concave piecewise-quadratic g(lam + t d) (regula falsi).

    Each evaluation of the directional derivative costs O(n) once ``u = W d`` is known.
    """
    n, k = W.shape
    _matvec(W, d, u)
    lam_d = _dot(lam, d)
    dd = _dot(d, d)
    fix1_u = 0.0
    for i in range(n):
        if fixed[i] == 1:
            fix1_u += u[i]
    a = 0.0
    fa = _dir_slope(0.0, s, u, fixed, eps, lam_d, dd, fix1_u)
    if fa <= 0.0:
        return 0.0
    b = 1.0
    fb = _dir_slope(b, s, u, fixed, eps, lam_d, dd, fix1_u)
    while fb > 0.0 and b < 1e8:
        a = b
        fa = fb
        b *= 4.0
        fb = _dir_slope(b, s, u, fixed, eps, lam_d, dd, fix1_u)
    if fb > 0.0:
        return b
    side = 0
    t = b
    for _ in range(40):
        t = (a * fb - b * fa) / (fb - fa)
        ft = _dir_slope(t, s, u, fixed, eps, lam_d, dd, fix1_u)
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
    return t


@njit(cache=True)
def _phi(s, eps):
    """Dual term of a free variable: min over x in [0,1] of s x + eps/2 x^2."""
    if s >= 0.0:
        return 0.0
    if s <= -eps:
        return s + 0.5 * eps
    return -0.5 * s * s / eps


@njit(cache=True)
def bnb_search(H, f, W, c, eps, cands, lam0, deadline, max_nodes, rtol, atol,
               max_newton, max_newton_child, branch_rule, block, two_flip, node_search,
               early_branch, block_moves, newton_tol, exact_ls, tail_frac, tail_rounds,
               root_polish, x_best, x_root, lam_root, stats):
    """Depth-first branch and bound with dual Newton bounds and reduced-cost fixing.

    Parameters are documented in :class:`cdpr_damping.solvers.bnb.BnBSolver`. Outputs:
    ``x_best`` (incumbent), ``x_root`` (root relaxed solution), ``lam_root`` (root dual),
    ``stats = [objective, bound, status, nodes, root_bound, newton_iters, rc_fixed,
    root_newton_iters, root_time (s, from the start), start_heuristics_time (s)]``.
    """
    n, k = W.shape
    t_start = _now()
    # ---- incumbents from the candidate plans (zeros, warm start, shifted plan) ----------
    ub = np.inf
    xc = np.empty(n)
    for r in range(cands.shape[0]):
        for i in range(n):
            xc[i] = 1.0 if cands[r, i] >= 0.5 else 0.0
        v = local_search(H, f, xc, 4 * n, two_flip > 0, deadline)
        if v < ub:
            ub = v
            x_best[:] = xc
    if block_moves > 0:
        xc[:] = x_best
        v = block_search(H, f, xc, block, block_moves, deadline)
        if v < ub - 1e-12 * max(1.0, abs(ub)):
            v = local_search(H, f, xc, 4 * n, two_flip > 0, deadline)
            if v < ub:
                ub = v
                x_best[:] = xc
    t_heur = _now() - t_start
    # ---- search state ---------------------------------------------------------------------
    cap = n + 2
    if branch_rule == 3 and block <= 4:
        cap = (n // block + 2) * (1 << block)
    pat_b = np.empty(16)
    st_fix = np.empty((cap, n), dtype=np.int8)
    st_lam = np.empty((cap, k))
    st_nb = np.empty(cap)
    st_fix[0, :] = -1
    st_lam[0, :] = lam0
    st_nb[0] = -np.inf
    sp = 1
    s = np.empty(n)
    x = np.empty(n)
    z = np.empty(k)
    r = np.empty(k)
    d = np.empty(k)
    lam = np.empty(k)
    lam_t = np.empty(k)
    u_dir = np.empty(n)
    fixed = np.empty(n, dtype=np.int8)
    lb_closed = np.inf       # min bound over closed (pruned) parts of the tree
    status = ST_OPTIMAL
    nodes = 0
    newton_total = 0
    rc_fixed = 0
    root_bound = -np.inf
    cur_nb = np.inf          # bound of a node interrupted by the deadline
    t_iter = 0.0             # duration of the last Newton iteration, s
    root_newton = 0
    root_time = 0.0
    # tail re-planning runs on the incumbent in the last tail_frac of the time left after
    # the start heuristics (never when the tree is exhausted before: no cost to certify)
    tail_due = not (tail_frac > 0.0 and tail_rounds > 0 and block <= 4 and n % block == 0)
    t_tail = _now()
    if deadline < np.inf:
        t_tail += (1.0 - tail_frac) * (deadline - t_tail)
    while sp > 0:
        t_node = _now()
        if not tail_due and nodes > 0 and t_node > t_tail:
            tail_due = True
            ub = tail_search(H, f, x_best, ub, block, 1, tail_rounds, deadline)
            t_node = _now()
        if t_node > deadline:
            status = ST_TIME
            break
        if nodes >= max_nodes:
            status = ST_NODES
            break
        cur_nb = np.inf
        sp -= 1
        fixed[:] = st_fix[sp]
        lam[:] = st_lam[sp]
        nb = st_nb[sp]
        tol = max(atol, rtol * abs(ub))
        if nb >= ub - tol:
            lb_closed = min(lb_closed, nb)
            continue
        cur_nb = nb
        root = nodes == 0
        nodes += 1
        # ---- bound: maximise the dual from the parent's multipliers ----------------------
        g, P = _dual_eval(W, c, eps, fixed, lam, s, x, z)
        best_g = g
        pruned = False
        timed = False
        iters = max_newton if root else max_newton_child
        for it in range(iters):
            tol = max(atol, rtol * abs(ub))
            if best_g >= ub - tol:
                pruned = True
                break
            if early_branch and P < ub - tol and it > 0 and not root:
                break           # relaxation is below the incumbent: cannot prune, branch
            if P - best_g <= newton_tol * max(1.0, abs(P)):
                break           # converged
            t_it0 = _now()
            if t_it0 + 1.5 * t_iter > deadline:
                timed = True      # the next iteration would likely overrun the deadline
                break
            for j in range(k):
                r[j] = z[j] - lam[j]
            _newton_dir(W, eps, fixed, s, r, d)
            slope = 0.0
            for j in range(k):
                slope += r[j] * d[j]
            ok = False
            if exact_ls:
                t = _exact_step(W, s, d, lam, fixed, eps, u_dir)
                for j in range(k):
                    lam_t[j] = lam[j] + t * d[j]
                g_t, P_t = _dual_eval(W, c, eps, fixed, lam_t, s, x, z)
                ok = t > 0.0 and g_t > best_g
            else:
                t = 1.0
                for _ls in range(30):
                    for j in range(k):
                        lam_t[j] = lam[j] + t * d[j]
                    g_t, P_t = _dual_eval(W, c, eps, fixed, lam_t, s, x, z)
                    if g_t >= best_g + 1e-4 * t * slope:
                        ok = True
                        break
                    t *= 0.5
            newton_total += 1
            t_iter = _now() - t_it0
            if not ok:
                g, P = _dual_eval(W, c, eps, fixed, lam, s, x, z)
                break
            lam[:] = lam_t
            g = g_t
            P = P_t
            best_g = g
        if root:
            root_newton = newton_total
            root_time = _now() - t_start
            root_bound = best_g
            x_root[:] = x
            lam_root[:] = lam
        tol = max(atol, rtol * abs(ub))
        if pruned or best_g >= ub - tol:
            lb_closed = min(lb_closed, max(nb, best_g))
            cur_nb = np.inf
            continue
        nbg = max(nb, best_g)
        cur_nb = nbg
        # ---- incumbent from rounding the relaxed solution -------------------------------
        if node_search > 0:
            for i in range(n):
                xc[i] = 1.0 if x[i] >= 0.5 else 0.0
            v = objective_nb(H, f, xc)
            if root and root_polish:
                # the root rounding gets the full start-plan treatment (1-/2-flip search and
                # pattern moves) whatever its value: far from equilibrium it is the start
                # of plans that no descent from the shifted plan reaches
                v = local_search(H, f, xc, 4 * n, two_flip > 0, deadline)
                if block_moves > 0:
                    v2 = block_search(H, f, xc, block, block_moves, deadline)
                    if v2 < v - 1e-12 * max(1.0, abs(v)):
                        v = local_search(H, f, xc, 4 * n, two_flip > 0, deadline)
            elif node_search > 1 and v < ub + 0.1 * (ub - nbg):
                v = local_search(H, f, xc, 2 * n, node_search > 2, deadline)
            if v < ub and not (root and root_polish):
                if block_moves > 0:
                    v2 = block_search(H, f, xc, block, 2, deadline)
                    if v2 < v - 1e-12 * max(1.0, abs(v)):
                        v = local_search(H, f, xc, 2 * n, False, deadline)
            if v < ub:
                ub = v
                x_best[:] = xc
        if timed:
            status = ST_TIME
            break
        tol = max(atol, rtol * abs(ub))
        if nbg >= ub - tol:
            lb_closed = min(lb_closed, nbg)
            cur_nb = np.inf
            continue
        # ---- reduced-cost fixing and branching scores at the current multipliers --------
        # At fixed lam the dual is separable: fixing free x_i to 1 (0) raises g by d1 (d0).
        gcur = best_g
        thr = ub - tol
        dead = False
        for i in range(n):
            if fixed[i] >= 0:
                continue
            ph = _phi(s[i], eps)
            d1 = s[i] + 0.5 * eps - ph
            d0 = -ph
            if gcur + d1 >= thr:
                if gcur + d0 >= thr:
                    dead = True
                    gcur += min(d0, d1)
                    break
                lb_closed = min(lb_closed, gcur + d1)
                fixed[i] = 0
                gcur += d0
                rc_fixed += 1
            elif gcur + d0 >= thr:
                lb_closed = min(lb_closed, gcur + d0)
                fixed[i] = 1
                gcur += d1
                rc_fixed += 1
        if dead or gcur >= thr:
            lb_closed = min(lb_closed, gcur)
            cur_nb = np.inf
            continue
        nbg = max(nbg, gcur)
        cur_nb = nbg
        bi = -1
        bestsc = 0.0
        for i in range(n):
            if fixed[i] >= 0:
                continue
            if branch_rule == 0 or branch_rule == 3:   # first free in time order
                bi = i
                break
            ph = _phi(s[i], eps)
            sc = min(s[i] + 0.5 * eps - ph, -ph)
            if branch_rule == 1:      # most "fractional" (dual score) in the earliest block
                if sc > bestsc:
                    bestsc = sc
                    bi = i
                if bi >= 0 and (i + 1) % block == 0:
                    break
            else:                     # best dual score anywhere (cheap strong branching)
                if sc > bestsc:
                    bestsc = sc
                    bi = i
        if bi < 0:
            for i in range(n):
                if fixed[i] < 0:
                    bi = i
                    break
        if bi < 0:
            # leaf: every variable fixed; its value is the exact objective
            for i in range(n):
                xc[i] = 1.0 if fixed[i] == 1 else 0.0
            v = objective_nb(H, f, xc)
            if v < ub:
                ub = v
                x_best[:] = xc
            lb_closed = min(lb_closed, v)
            cur_nb = np.inf
            continue
        if branch_rule == 3 and block <= 4:
            # block branching: all patterns of the time step of bi at once; at fixed lam the
            # bound of each child is gcur + sum of its variables' increases (separable)
            o = (bi // block) * block
            npat = 1 << block
            for p in range(npat):
                cbp = gcur
                okp = True
                for q in range(block):
                    i = o + q
                    if i >= n:
                        if (p >> q) & 1:
                            okp = False
                        continue
                    v01 = (p >> q) & 1
                    if fixed[i] >= 0:
                        if fixed[i] != v01:
                            okp = False
                        continue
                    phq = _phi(s[i], eps)
                    cbp += (s[i] + 0.5 * eps - phq) if v01 == 1 else -phq
                pat_b[p] = cbp if okp else np.inf
            order = np.argsort(-pat_b[:npat])   # largest bound first: smallest popped first
            for oi in range(npat):
                p = order[oi]
                cb = pat_b[p]
                if cb == np.inf:
                    continue
                if cb >= ub - tol:
                    lb_closed = min(lb_closed, cb)
                    continue
                st_fix[sp, :] = fixed
                for q in range(block):
                    if o + q < n:
                        st_fix[sp, o + q] = (p >> q) & 1
                st_lam[sp, :] = lam
                st_nb[sp] = max(nbg, cb)
                sp += 1
            cur_nb = np.inf
            continue
        ph = _phi(s[bi], eps)
        d1 = s[bi] + 0.5 * eps - ph
        d0 = -ph
        first = 1 if d1 <= d0 else 0
        # push the other child first so that the cheaper direction is explored first
        for child in (1 - first, first):
            cb = gcur + (d1 if child == 1 else d0)
            if cb >= ub - tol:
                lb_closed = min(lb_closed, cb)
                continue
            st_fix[sp, :] = fixed
            st_fix[sp, bi] = child
            st_lam[sp, :] = lam
            st_nb[sp] = max(nbg, cb)
            sp += 1
        cur_nb = np.inf
    # ---- proven bound ---------------------------------------------------------------------
    lb = min(lb_closed, ub)
    if status != ST_OPTIMAL:
        lb = min(lb, cur_nb)
        for q in range(sp):
            lb = min(lb, st_nb[q])
    stats[0] = ub
    stats[1] = lb
    stats[2] = status
    stats[3] = nodes
    stats[4] = root_bound
    stats[5] = newton_total
    stats[6] = rc_fixed
    stats[7] = root_newton
    stats[8] = root_time
    stats[9] = t_heur
