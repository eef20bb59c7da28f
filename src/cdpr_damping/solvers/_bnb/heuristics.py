"""Incumbent heuristics of ``bnb``: local search and time-step moves on binary plans.

All work in place on a 0/1 plan ``x`` and return its objective ``1/2 x'Hx + f'x``; all stop
when the limits ``lim`` are reached and add what they computed to the ``heuristic_ops``
counter of the statistics record ``st`` (multiply-adds). Moves are evaluated from the
gradient ``g = Hx + f``: changing ``x`` by ``delta`` on the index set ``B`` changes ``J`` by
``delta' g_B + 1/2 delta' H_BB delta``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .budget import exhausted, part_limits
from .linalg import copy_to, dot, grad

__all__ = ["block_search", "block_search_from", "local_search", "node_incumbent",
           "shift_search", "start_incumbent", "tail_search"]


@njit(cache=True)
def _objective(H, f, x, st):
    """1/2 x'Hx + f'x for a 0/1 vector x (counted)."""
    n = x.shape[0]
    g = np.empty(n)
    ones = grad(H, f, x, g)
    st["heuristic_ops"] += float(n * (1 + ones) + 2 * n)
    st["calls"] += 1.0
    return 0.5 * (dot(x, g) + dot(x, f))


@njit(cache=True)
def local_search(H, f, x, max_moves, two_flip, lim, st):
    """Best-improvement 1-flip (then 2-flip) descent from the binary plan ``x`` (in place).

    Returns the objective of the final plan. Flipping ``i`` changes J by
    ``(1 - 2 x_i) g_i + H_ii / 2`` with ``g = Hx + f``; flipping ``i`` and ``j`` by the sum
    of both plus ``(1 - 2x_i)(1 - 2x_j) H_ij``. At most ``max_moves`` moves.
    """
    n = x.shape[0]
    g = np.empty(n)
    ones = grad(H, f, x, g)
    st["heuristic_ops"] += float(n * (1 + ones) + 2 * n)
    st["calls"] += 1.0
    val = 0.5 * (dot(x, g) + dot(x, f))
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
        st["heuristic_ops"] += float(n)
        bj = -1
        if bi < 0 and two_flip:
            if exhausted(lim, st):
                break
            for i in range(n):
                si = 1.0 - 2.0 * x[i]
                for j in range(i + 1, n):
                    d2 = dlt[i] + dlt[j] + si * (1.0 - 2.0 * x[j]) * H[i, j]
                    if d2 < best:
                        best = d2
                        bi = i
                        bj = j
            st["pair_ops"] += 0.5 * n * (n - 1)
        if bi < 0:
            break
        for idx in (bi, bj):
            if idx < 0:
                continue
            si = 1.0 - 2.0 * x[idx]
            x[idx] = 1.0 - x[idx]
            for j in range(n):
                g[j] += si * H[idx, j]
            st["heuristic_ops"] += float(n)
        val += best
        if (mv & 15) == 15 and exhausted(lim, st):
            break
    st["heuristic_ops"] += float(2 * n)
    return 0.5 * (dot(x, g) + dot(x, f))


@njit(cache=True)
def block_search(H, f, x, b, max_rounds, lim, st):
    """Descent over time-step pattern moves (in place); returns the final objective.

    A move sets the ``b`` variables of one time step, or of two consecutive time steps, to
    any of their ``2^b`` (``4^b``) patterns, e.g. a +x pulse followed by a -x pulse, which
    no 1- or 2-flip reaches. At most ``max_rounds`` moves; only for ``b <= 4``.
    """
    return block_search_from(H, f, x, b, max_rounds, lim, st, np.int64(0))


@njit(cache=True)
def block_search_from(H, f, x, b, max_rounds, lim, st, t_lo):
    """:func:`block_search` restricted to the time steps ``>= t_lo`` (in place)."""
    n = x.shape[0]
    g = np.empty(n)
    ones = grad(H, f, x, g)
    st["heuristic_ops"] += float(n * (1 + ones) + 2 * n)
    st["calls"] += 1.0
    val = 0.5 * (dot(x, g) + dot(x, f))
    if b > 4 or n % b != 0:
        return val
    nb = n // b
    P = 1 << b
    D1 = np.empty((nb, P))
    dl = np.empty((nb, P, b))
    for _ in range(max_rounds):
        if exhausted(lim, st):
            break
        ops = 0.0
        for t in range(t_lo, nb):
            o = t * b
            for p in range(P):
                acc = 0.0
                for i in range(b):
                    di = float((p >> i) & 1) - x[o + i]
                    dl[t, p, i] = di
                    acc += di * g[o + i]
                ops += b
                for i in range(b):
                    di = dl[t, p, i]
                    if di != 0.0:
                        for j in range(b):
                            acc += 0.5 * di * dl[t, p, j] * H[o + i, o + j]
                        ops += b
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
        ops += (nb - t_lo) * P
        for t in range(t_lo, nb - 1):
            if (t & 7) == 7:
                st["heuristic_ops"] += ops
                ops = 0.0
                if exhausted(lim, st):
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
            ops += b * b + P
            for p in range(P):
                ops += 1
                if D1[t, p] + m1 - cmax >= best:
                    continue
                for q in range(P):
                    acc = D1[t, p] + D1[t + 1, q]
                    ops += 1
                    if acc - cmax >= best:
                        continue
                    for i in range(b):
                        di = dl[t, p, i]
                        if di != 0.0:
                            for j in range(b):
                                acc += di * dl[t + 1, q, j] * H[o + i, o + b + j]
                    ops += b * b
                    if acc < best:
                        best = acc
                        bt = t
                        bp = p
                        bq = q
        st["heuristic_ops"] += ops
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
                    st["heuristic_ops"] += float(n)
        val += best
    st["heuristic_ops"] += float(2 * n)
    return 0.5 * (dot(x, g) + dot(x, f))


@njit(cache=True)
def shift_search(H, f, x, b, max_len, max_rounds, lim, st):
    """Descent over segment re-timing moves (in place); returns the final objective.

    A move shifts the patterns of the time steps ``a .. e-1`` (at most ``max_len`` of
    them) one step earlier or later, the vacated step closed, e.g. a pulse train started
    one step sooner. The change of J is ``delta' g + 1/2 delta' H delta`` over the changed
    entries only (cheap for the sparse near-equilibrium plans).
    """
    n = x.shape[0]
    g = np.empty(n)
    ones = grad(H, f, x, g)
    st["heuristic_ops"] += float(n * (1 + ones) + 2 * n)
    st["calls"] += 1.0
    val = 0.5 * (dot(x, g) + dot(x, f))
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
        ops = 0.0
        for a in range(nb):
            st["heuristic_ops"] += ops
            ops = 0.0
            if exhausted(lim, st):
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
                    ops += (hi - lo) * b + 1
                    if m == 0:
                        continue
                    acc = 0.0
                    for p in range(m):
                        acc += cd[p] * g[ci[p]]
                        row = ci[p]
                        for q in range(m):
                            acc += 0.5 * cd[p] * cd[q] * H[row, ci[q]]
                    ops += m * (m + 1)
                    if acc < best:
                        best = acc
                        ba = a
                        be = e
                        bdir = dirn
        st["heuristic_ops"] += ops
        if ba < 0:
            break
        copy_to(y, x)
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
                    g[q] += dv * H[j, q]
                st["heuristic_ops"] += float(n)
        st["heuristic_ops"] += float(2 * n)
        val += best
    st["heuristic_ops"] += float(2 * n)
    return 0.5 * (dot(x, g) + dot(x, f))


@njit(cache=True)
def tail_search(H, f, x_best, ub, b, step, rounds, lim, st, wide=False):
    """Tail re-planning moves on the incumbent ``x_best`` (in place); returns its objective.

    On sparse incumbents (at most ``n/8`` valves open) first segment re-timing moves
    (:func:`shift_search`, in at most a quarter of what is left of the limits). Then for
    ``t = T - step, T - 2 step, ...`` (latest first): close every valve from time step ``t``
    on, re-plan by 1-flip search, pattern moves on the steps ``>= t - 2`` and 1-flip search
    again; keep the result if it beats the incumbent. The depth-first tree branches in time
    order and so never revisits the end of the horizon within a short budget, where the
    near-equilibrium optimum differs from the shifted plan by a re-timed pulse train. With
    more than 4 variables per step (no pattern moves) it runs only when ``wide``.
    """
    n = x_best.shape[0]
    if n % b != 0 or (b > 4 and not wide):
        return ub
    nb = n // b
    xc = np.empty(n)
    copy_to(xc, x_best)
    ones = 0.0
    for i in range(n):
        ones += xc[i]
    st["heuristic_ops"] += float(2 * n)
    v = ub
    if ones <= n // 8:
        # re-timing moves first, on sparse (near-equilibrium) plans only, where they are
        # cheap; a quarter of what is left at most
        v = shift_search(H, f, xc, b, 8, 8, part_limits(lim, st, 0.25), st)
    if v < ub - 1e-12 * max(1.0, abs(ub)):
        v = local_search(H, f, xc, 2 * n, np.bool_(False), lim, st)
        ub = v
        copy_to(x_best, xc)
    t = nb - step
    while t >= 0:
        if exhausted(lim, st):
            break
        copy_to(xc, x_best)
        for i in range(t * b, n):
            xc[i] = 0.0
        st["heuristic_ops"] += float(2 * n)
        v = local_search(H, f, xc, 2 * n, np.bool_(False), lim, st)
        v2 = block_search_from(H, f, xc, b, rounds, lim, st, max(0, t - 2))
        if v2 < v - 1e-12 * max(1.0, abs(v)):
            v = local_search(H, f, xc, 2 * n, np.bool_(False), lim, st)
        if v < ub - 1e-12 * max(1.0, abs(ub)):
            ub = v
            copy_to(x_best, xc)
            st["heuristic_ops"] += float(n)
        t -= step
    return ub


@njit(cache=True)
def start_incumbent(H, f, cands, opts, lim, st, x_best):
    """The best of the candidate plans (rows of ``cands``), each improved by local search,
    then improved by ``opts.block_moves`` rounds of pattern moves; written to ``x_best``.

    With ``opts.start_best_first`` the candidates are first ranked by their objective and
    searched best first, the 2-flip search (``two_flip``) only on the best one, so that a
    short budget is spent on the likeliest start (the warm start, as a rule) instead of on
    the all-off plan. Returns the incumbent's objective.
    """
    n = H.shape[0]
    m = cands.shape[0]
    ub = np.inf
    xc = np.empty(n)
    order = np.arange(m)
    if opts.start_best_first:
        vals = np.empty(m)
        for r in range(m):
            for i in range(n):
                xc[i] = 1.0 if cands[r, i] >= 0.5 else 0.0
            vals[r] = _objective(H, f, xc, st)
        order = np.argsort(vals, kind="mergesort")
    for q in range(m):
        r = order[q]
        for i in range(n):
            xc[i] = 1.0 if cands[r, i] >= 0.5 else 0.0
        st["heuristic_ops"] += float(n)
        two = opts.two_flip and (q == 0 or not opts.start_best_first)
        v = local_search(H, f, xc, 4 * n, two, lim, st)
        if v < ub:
            ub = v
            copy_to(x_best, xc)
    if opts.block_moves > 0:
        copy_to(xc, x_best)
        v = block_search(H, f, xc, opts.block_size, opts.block_moves, lim, st)
        if v < ub - 1e-12 * max(1.0, abs(ub)):
            v = local_search(H, f, xc, 4 * n, opts.two_flip, lim, st)
            if v < ub:
                ub = v
                copy_to(x_best, xc)
    return ub


@njit(cache=True)
def node_incumbent(H, f, x, xc, ub, nbg, root, opts, lim, st, x_best):
    """Incumbent from the rounding of a node's relaxed solution ``x`` (workspace ``xc``).

    The rounding is improved by 1-flip search when promising (within a tenth of the gap
    ``ub - nbg`` above the incumbent; 1- and 2-flip with ``node_search = 3``) and by two
    rounds of pattern moves when it beats the incumbent. The root rounding gets the full
    start-plan treatment (1-/2-flip search and pattern moves) whatever its value, with
    ``root_polish``: far from equilibrium it is the start of plans that no descent from the
    shifted plan reaches. Updates ``x_best``; returns the incumbent's objective.
    """
    if opts.node_search <= 0:
        return ub
    n = x.shape[0]
    for i in range(n):
        xc[i] = 1.0 if x[i] >= 0.5 else 0.0
    v = _objective(H, f, xc, st)
    polish = root and opts.root_polish
    b = opts.block_size
    if polish:
        v = local_search(H, f, xc, 4 * n, opts.two_flip, lim, st)
        if opts.block_moves > 0:
            v2 = block_search(H, f, xc, b, opts.block_moves, lim, st)
            if v2 < v - 1e-12 * max(1.0, abs(v)):
                v = local_search(H, f, xc, 4 * n, opts.two_flip, lim, st)
    elif opts.node_search > 1 and v < ub + 0.1 * (ub - nbg):
        v = local_search(H, f, xc, 2 * n, opts.node_search > 2, lim, st)
    if v < ub and not polish:
        if opts.block_moves > 0:
            v2 = block_search(H, f, xc, b, np.int64(2), lim, st)
            if v2 < v - 1e-12 * max(1.0, abs(v)):
                v = local_search(H, f, xc, 2 * n, np.bool_(False), lim, st)
    if v < ub:
        ub = v
        copy_to(x_best, xc)
    return ub
