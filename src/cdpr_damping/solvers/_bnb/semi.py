"""The semi-continuous search of ``bnb``: ``x_i in {0} U [lo_i, hi_i]``.

:func:`.search.search` with ``semi`` is the branch and bound for semi-continuous variables
(``0 < lo_i <= hi_i``), with the pieces of this module: it branches on on/off, relaxes a free
variable to the box ``[0, hi_i]`` and an "on" one to ``[lo_i, hi_i]``, and bounds every node
by the same Lagrange dual (:func:`.dual.maximise_dual` with the arrays ``lo, hi``), so the
work budget, the deadline and the warm starts behave as in the binary search. Its incumbent
heuristics are coordinate moves in the semi-continuous set (:func:`sc_descent`, the analogue
of 1-flip search: every variable may be switched off, or set to its best value in ``[lo_i,
hi_i]``), from the starting candidates and from the rounding of every node relaxation. The
binary pattern, re-timing and tail moves are not used here.

A fixed charge ``on_cost_i >= 0`` paid when ``x_i != 0`` (e.g. a switching penalty per
pulse) enters the relaxation through its convex envelope on the box, ``on_cost_i x_i /
hi_i`` (a lower bound, since ``x_i <= hi_i`` whenever it is paid), added to the linear term;
the leaves use the exact charge of their "on" variables.

A leaf (every variable fixed on or off) is not an evaluation as in the binary search: its
value is a box-constrained QP over the "on" variables. Its bound is the dual bound of the
node (valid), its plan the coordinate descent from the relaxed solution; a tree exhausted
with a leaf gap above the tolerance is reported by the wrapper (status ``"node_limit"``,
``info["leaf_gap"]``), never as ``"optimal"``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .budget import exhausted
from .dual import phi_box
from .linalg import _FM, chol_solve, copy_to, dot
from .tree import _push

__all__ = ["polish_support", "project", "sc_descent", "sc_exchange", "sc_objective"]


#: The share of the limits (what is left of the work budget and of the time to the deadline)
#: the semi-continuous tree may use; the rest goes to :func:`sc_exchange` on its incumbent.
TREE_SHARE = 0.85


@njit(cache=True)
def project(x, lo, hi, out):
    """The nearest-on/off feasible plan: ``x_i < lo_i / 2`` becomes 0, the rest is clipped
    to ``[lo_i, hi_i]`` (``out`` in place)."""
    for i in range(x.shape[0]):
        v = x[i]
        if v < 0.5 * lo[i]:
            out[i] = 0.0
        elif v < lo[i]:
            out[i] = lo[i]
        elif v > hi[i]:
            out[i] = hi[i]
        else:
            out[i] = v


@njit(cache=True, fastmath=_FM)
def _grad(H, f, v, g):
    """g = H v + f (H symmetric, zero entries of v skipped); returns the nonzeros of v."""
    copy_to(g, f)
    n = v.shape[0]
    m = 0
    for i in range(n):
        vi = v[i]
        if vi != 0.0:
            m += 1
            for j in range(n):
                g[j] += H[i, j] * vi
    return m


@njit(cache=True)
def _charges(v, on_cost):
    acc = 0.0
    for i in range(v.shape[0]):
        if v[i] != 0.0:
            acc += on_cost[i]
    return acc


@njit(cache=True)
def sc_objective(H, f, v, on_cost, st):
    """``1/2 v'Hv + f'v + sum_{v_i != 0} on_cost_i`` (counted)."""
    n = v.shape[0]
    g = np.empty(n)
    m = _grad(H, f, v, g)
    st["heuristic_ops"] += float(n * (2 + m) + 2 * n)
    st["calls"] += 1.0
    return 0.5 * (dot(v, g) + dot(v, f)) + _charges(v, on_cost)


@njit(cache=True)
def sc_descent(H, f, v, lo, hi, on_cost, max_moves, lim, st):
    """Best-improvement coordinate descent over ``{0} U [lo_i, hi_i]`` from ``v`` (in place).

    A move sets one variable to 0 or to its best value in ``[lo_i, hi_i]`` (the minimiser of
    the one-dimensional quadratic, clipped), the change of ``J`` being ``dt g_i +
    H_ii dt^2 / 2`` with ``g = Hv + f``. At most ``max_moves`` moves; stops at the limits.
    Switching a variable on adds its ``on_cost``, off removes it. Returns the objective of
    the final plan (recomputed).
    """
    n = v.shape[0]
    g = np.empty(n)
    m = _grad(H, f, v, g)
    st["heuristic_ops"] += float(n * (1 + m) + 2 * n)
    st["calls"] += 1.0
    val = 0.5 * (dot(v, g) + dot(v, f)) + _charges(v, on_cost)
    for mv in range(max_moves):
        if (mv & 15) == 15 and exhausted(lim, st):
            break
        best = -1e-12 * max(1.0, abs(val))
        bi = -1
        bt = 0.0
        for i in range(n):
            vi = v[i]
            hii = H[i, i]
            gi = g[i]
            if hii > 0.0:
                t = vi - gi / hii
            else:
                t = lo[i] if gi > 0.0 else hi[i]
            if t < lo[i]:
                t = lo[i]
            elif t > hi[i]:
                t = hi[i]
            dt = t - vi
            dl = dt * gi + 0.5 * hii * dt * dt
            if vi == 0.0:
                dl += on_cost[i]
            if dl < best:
                best = dl
                bi = i
                bt = t
            if vi != 0.0:
                dl = -vi * gi + 0.5 * hii * vi * vi - on_cost[i]
                if dl < best:
                    best = dl
                    bi = i
                    bt = 0.0
        # a scan costs about 7.5 binary flip evaluations (a division, two candidates,
        # branches the data decide): measured as the thread CPU time of this descent alone
        # from the start candidates of the on-time MPC's closed loops (planar and spatial,
        # N = 40): 1.1-1.4 s per nominal s when a scan counted 5 n (6 n a move with the
        # update; 4 n before), against 0.85 for the rest of the search
        st["heuristic_ops"] += 7.5 * n
        if bi < 0:
            break
        dv = bt - v[bi]
        v[bi] = bt
        for j in range(n):
            g[j] += dv * H[bi, j]
        st["heuristic_ops"] += float(n)
        val += best
    return sc_objective(H, f, v, on_cost, st)


@njit(cache=True)
def polish_support(H, f, v, lo, hi, on_cost, rounds, st):
    """The box QP of the plan's support solved by a primal active-set method (in place).

    The "on" variables stay on (``[lo_i, hi_i]``), the others at 0. The working set holds
    the variables at a bound; each iteration solves ``H_FF d = -g_F`` on the free ones and
    steps along ``d`` up to the first bound it meets (added to the working set); at a
    stationary point of the free set, the bound variable whose multiplier has the wrong sign
    (``g_i < 0`` at ``lo_i``, ``g_i > 0`` at ``hi_i``) is released, the most violated first.
    On a convex QP every step lowers ``J`` and the method ends at the KKT point in finitely
    many iterations (at most ``rounds``). A projected (clipped) Newton step is not enough:
    clipping the components that leave the box makes it an ascent direction whenever ``H``
    couples them to the others, and coordinate descent converges slowly on the
    ill-conditioned MPC Hessians. The plan is kept only if it lowers ``J``. Returns the
    objective.
    """
    n = v.shape[0]
    best = sc_objective(H, f, v, on_cost, st)
    A = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        if v[i] != 0.0:
            A[m] = i
            m += 1
    if m == 0:
        return best
    g = np.empty(n)
    w = v.copy()
    side = np.zeros(n, dtype=np.int8)  # -1 held at lo, +1 held at hi, 0 free
    for a in range(m):
        i = A[a]
        if w[i] <= lo[i]:
            w[i] = lo[i]
            side[i] = -1
        elif w[i] >= hi[i]:
            w[i] = hi[i]
            side[i] = 1
    F = np.empty(m, dtype=np.int64)
    gmax = 0.0
    for _it in range(rounds):
        _grad(H, f, w, g)
        st["heuristic_ops"] += float(n * (m + 1))
        q = 0
        for a in range(m):
            if side[A[a]] == 0:
                F[q] = A[a]
                q += 1
        blocked = False
        if q > 0:
            M = np.empty((q, q))
            rhs = np.empty(q)
            for a in range(q):
                rhs[a] = -g[F[a]]
                for b in range(q):
                    M[a, b] = H[F[a], F[b]]
            d = chol_solve(M, rhs)
            st["factor_ops"] += float(q * q * q) / 6.0 + 2.0 * q * q
            alpha = 1.0
            ba = -1
            bs = 0
            for a in range(q):
                i = F[a]
                if d[a] > 0.0 and w[i] + d[a] > hi[i]:
                    t = (hi[i] - w[i]) / d[a]
                    if t < alpha:
                        alpha, ba, bs = t, a, 1
                elif d[a] < 0.0 and w[i] + d[a] < lo[i]:
                    t = (lo[i] - w[i]) / d[a]
                    if t < alpha:
                        alpha, ba, bs = t, a, -1
            for a in range(q):
                i = F[a]
                w[i] = min(max(w[i] + alpha * d[a], lo[i]), hi[i])
            if ba >= 0:
                i = F[ba]
                side[i] = bs
                w[i] = hi[i] if bs > 0 else lo[i]
                blocked = True
        if blocked:
            continue
        # the free set is stationary: release the most violated bound, if any
        _grad(H, f, w, g)
        st["heuristic_ops"] += float(n * (m + 1))
        gmax = 0.0
        for a in range(m):
            gmax = max(gmax, abs(g[A[a]]))
        tol = 1e-12 * max(1.0, gmax)
        worst = -tol
        wi = -1
        for a in range(m):
            i = A[a]
            if side[i] == -1 and g[i] < worst:
                worst = g[i]
                wi = i
            elif side[i] == 1 and -g[i] < worst:
                worst = -g[i]
                wi = i
        if wi < 0:
            break
        side[wi] = 0
    val = sc_objective(H, f, w, on_cost, st)
    if val < best:
        copy_to(v, w)
        return val
    return best


@njit(cache=True)
def sc_exchange(H, f, v, lo, hi, on_cost, block, lim, st):
    """Support moves with the continuous part re-optimised (in place), each followed by
    :func:`polish_support`: one variable toggled (an "on" one switched off, an "off" one
    switched on at its best value alone), two of the same time step (``block`` variables
    per step) toggled together when both are on or both off, and a pulse moved by one step
    (``i`` off, ``i +- block`` on). The moves are tried in the order of their change of
    ``J`` with the other variables held (a quadratic in at most two variables); the first
    one that lowers ``J`` after the polish is kept and the scan restarts, until none does or
    the limits are hit. It finds what coordinate moves cannot: pulses worth dropping, adding
    or moving only once their neighbours are re-timed. Returns the objective."""
    n = v.shape[0]
    val = polish_support(H, f, v, lo, hi, on_cost, 4 * n, st)
    w = np.empty(n)
    g = np.empty(n)
    cap = n * (block + 2)
    mi = np.empty(cap, dtype=np.int64)
    mj = np.empty(cap, dtype=np.int64)
    est = np.empty(cap)
    dt = np.empty(n)
    for _sweep in range(2 * n):
        _grad(H, f, v, g)
        for i in range(n):  # the toggle's step of each variable alone
            if v[i] != 0.0:
                dt[i] = -v[i]
            elif H[i, i] <= 0.0:
                dt[i] = lo[i]
            else:
                dt[i] = min(max(-g[i] / H[i, i], lo[i]), hi[i])
        q = 0
        for i in range(n):
            ci = on_cost[i] if v[i] == 0.0 else -on_cost[i]
            e = dt[i] * g[i] + 0.5 * H[i, i] * dt[i] * dt[i] + ci
            mi[q], mj[q], est[q] = i, -1, e
            q += 1
            i0 = i - i % block
            for j in range(i + 1, min(i0 + block, n)):
                if (v[i] == 0.0) != (v[j] == 0.0):
                    continue
                cj = on_cost[j] if v[j] == 0.0 else -on_cost[j]
                e2 = (e + dt[j] * g[j] + 0.5 * H[j, j] * dt[j] * dt[j] + cj
                      + H[i, j] * dt[i] * dt[j])
                mi[q], mj[q], est[q] = i, j, e2
                q += 1
            if v[i] != 0.0:
                for j in (i - block, i + block):
                    if j < 0 or j >= n or v[j] != 0.0:
                        continue
                    t = min(max(v[i], lo[j]), hi[j])
                    e2 = (-v[i] * g[i] + 0.5 * H[i, i] * v[i] * v[i] + t * g[j]
                          + 0.5 * H[j, j] * t * t - H[i, j] * v[i] * t
                          + on_cost[j] - on_cost[i])
                    mi[q], mj[q], est[q] = i, -2 - j, e2
                    q += 1
        st["heuristic_ops"] += float(n * n + 2 * q)
        order = np.argsort(est[:q], kind="mergesort")
        st["heuristic_ops"] += float(q * 8)  # the sort
        v0 = val
        for a in range(q):
            if exhausted(lim, st):
                return val
            i, j = mi[order[a]], mj[order[a]]
            copy_to(w, v)
            if j == -1:
                w[i] = v[i] + dt[i]
            elif j >= 0:
                w[i] = v[i] + dt[i]
                w[j] = v[j] + dt[j]
            else:
                j = -2 - j
                w[i] = 0.0
                w[j] = min(max(v[i], lo[j]), hi[j])
            vw = polish_support(H, f, w, lo, hi, on_cost, 4 * n, st)
            if vw < val - 1e-12 * max(1.0, abs(val)):
                copy_to(v, w)
                val = vw
                break
        if not val < v0:
            break
    return val


@njit(cache=True)
def _fix_sc(s, eps, fixed, gcur, thr, lo, hi, st):
    """Reduced-cost fixing for semi-continuous variables (see ``tree.fix_by_reduced_costs``):
    switching a free ``x_i`` on raises the bound by ``phi_on - phi_free``, off by
    ``-phi_free``. Returns ``(gcur, dead, lb_closed)``."""
    n = s.shape[0]
    lbc = np.inf
    dead = False
    for i in range(n):
        if fixed[i] >= 0:
            continue
        ph = phi_box(s[i], eps, 0.0, hi[i])
        d1 = phi_box(s[i], eps, lo[i], hi[i]) - ph
        d0 = -ph
        if gcur + d1 >= thr:
            if gcur + d0 >= thr:
                dead = True
                gcur += min(d0, d1)
                break
            lbc = min(lbc, gcur + d1)
            fixed[i] = 0
            gcur += d0
            st["rc_fixed"] += 1
        elif gcur + d0 >= thr:
            lbc = min(lbc, gcur + d0)
            fixed[i] = 1
            gcur += d1
            st["rc_fixed"] += 1
    st["tree_ops"] += float(2 * n)
    return gcur, dead, lbc


@njit(cache=True)
def _branch_sc(s, eps, fixed, lo, hi, by_score):
    """First free variable in time order, or (``by_score``) the best dual score
    ``min(d0_i, d1_i)`` (first free when none is positive); -1 at a leaf."""
    n = s.shape[0]
    bi = -1
    best = 0.0
    for i in range(n):
        if fixed[i] >= 0:
            continue
        if not by_score:
            return i
        ph = phi_box(s[i], eps, 0.0, hi[i])
        sc = min(phi_box(s[i], eps, lo[i], hi[i]) - ph, -ph)
        if sc > best:
            best = sc
            bi = i
    if bi < 0:
        for i in range(n):
            if fixed[i] < 0:
                return i
    return bi


@njit(cache=True)
def _children_sc(st_fix, st_lam, st_nb, sp, fixed, lam, bi, s, eps, gcur, nbg, thr, lo, hi, st):
    """Push the two children (off, on) of ``x_bi`` whose bound is below ``thr``, the cheaper
    direction last (explored first; see ``tree.push_children``). Returns ``(sp, lb_closed)``."""
    ph = phi_box(s[bi], eps, 0.0, hi[bi])
    d1 = phi_box(s[bi], eps, lo[bi], hi[bi]) - ph
    d0 = -ph
    first = 1 if d1 <= d0 else 0
    lbc = np.inf
    for child in (1 - first, first):
        cb = gcur + (d1 if child == 1 else d0)
        if cb >= thr:
            lbc = min(lbc, cb)
            continue
        sp = _push(st_fix, st_lam, st_nb, sp, fixed, lam, max(nbg, cb), st)
        st_fix[sp - 1, bi] = child
    return sp, lbc
