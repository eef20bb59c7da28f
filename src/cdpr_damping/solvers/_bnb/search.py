"""The one node loop of ``bnb``: depth-first branch and bound with dual bounds and
reduced-cost fixing, for binary variables (:mod:`.tree`) or semi-continuous ones
(:mod:`.semi`).

:func:`search` pops a node (fixings, parent multipliers, parent bound), bounds it by
:func:`.dual.maximise_dual` on the boxes ``[lo_i, hi_i]`` of its "on" variables (binary: the
box ``[1, 1]``), finds an incumbent from its relaxed solution, tightens it by reduced-cost
fixing and branches. The relaxation and the branching are the variables' kind's: for binary
variables the start, node and tail heuristics of :mod:`.heuristics`, the fixing, branching
and children of :mod:`.tree`, and a leaf is an evaluation; for semi-continuous ones the
coordinate moves of :mod:`.semi`, its fixing, branching and children, a leaf is a box QP,
and the incumbent's support moves end the search.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .budget import limit_hit, now, over, part_limits, reading, work_done
from .dual import maximise_dual
from .heuristics import node_incumbent, start_incumbent, tail_search
from .linalg import copy_to, objective_nb
from .options import BRANCHING, ST_NODES, ST_OPTIMAL
from .semi import (
    TREE_SHARE,
    _branch_sc,
    _children_sc,
    _fix_sc,
    project,
    sc_descent,
    sc_exchange,
    sc_objective,
)
from .tree import choose_branch, fix_by_reduced_costs, push_children, push_patterns

__all__ = ["search"]

#: ``branching = "score"`` as the kernels receive it (its index: no strings in the kernels).
_SCORE = BRANCHING.index("score")


@njit(cache=True)
def search(H, f, W, c, semi, lo, hi, on_cost, cands, lam0, opts, lim, x_best, x_root,
           lam_root, stats):
    """Depth-first branch and bound over binary or semi-continuous variables.

    Parameters
    ----------
    H, f : ndarray
        The problem ``min 1/2 x'Hx + f'x`` (cost units) over binary ``x`` or, with
        ``semi``, over ``x_i in {0} U [lo_i, hi_i]``.
    W, c : ndarray
        Low-rank factor of ``H - dI`` (n x k) and the relaxation's linear term (binary:
        ``f + (d - eps)/2``; semi-continuous: see :class:`~cdpr_damping.solvers.bnb.
        BnBSolver`); ``eps = opts.prox``.
    semi : bool
        Semi-continuous variables (else binary).
    lo, hi : ndarray, shape (n,)
        The "on" box of each variable, ``0 < lo <= hi`` (binary: ones).
    on_cost : ndarray, shape (n,)
        Fixed charge of each nonzero semi-continuous variable (zeros: none; binary: unused).
    cands : ndarray, shape (m, n)
        Candidate plans for the start incumbent (binary: rounded at 0.5; semi-continuous:
        projected with :func:`.semi.project`).
    lam0 : ndarray, shape (k,)
        Root multipliers to start from.
    opts : BnBOptions
        Resolved options (no ``None``; ``branching`` as its index in ``BRANCHING``: binary,
        see :func:`.tree.choose_branch`; semi-continuous, ``"score"`` ranks by the dual
        score, any other rule branches on the first free variable in time order).
    lim : Limits
        Deadline and work budget.
    x_best, x_root, lam_root : ndarray
        Outputs: the incumbent, the root relaxed solution and the root multipliers.
    stats : ndarray of STATS_DTYPE, shape (1,)
        Output statistics (zeroed by the caller).
    """
    n, k = W.shape
    st = stats[0]
    eps = opts.prox
    block = opts.block_size
    rule = opts.branching  # index in BRANCHING: 0 first, 1 block, 2 score, 3 step
    patterns = not semi and rule == 3 and block <= 4
    c_leaf = c                  # semi-continuous leaves: exact charges, added as constants
    t_start = now()
    lim_all = lim
    v = np.empty(n)
    if semi:
        c = c + on_cost / hi    # the convex envelope of the charges on the box
        lim = part_limits(lim, st, TREE_SHARE)  # the rest: the support moves at the end
        ub = np.inf
        for q in range(cands.shape[0]):
            project(cands[q], lo, hi, v)
            val = sc_descent(H, f, v, lo, hi, on_cost, 4 * n, lim, st)
            if val < ub:
                ub = val
                copy_to(x_best, v)
    else:
        ub = start_incumbent(H, f, cands, opts, lim, st, x_best)
    st["heuristic_time"] = now() - t_start
    # ---- search state ---------------------------------------------------------------------
    cap = n + 2
    if patterns:
        cap = (n // block + 2) * (1 << block)
    pat_b = np.empty(16)
    st_fix = np.empty((cap, n), dtype=np.int8)
    st_lam = np.empty((cap, k))
    st_nb = np.empty(cap)
    st_fix[0, :] = -1
    copy_to(st_lam[0], lam0)
    st_nb[0] = -np.inf
    sp = 1
    s = np.empty(n)
    x = np.empty(n)
    xc = np.empty(n)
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
    st["root_bound"] = -np.inf
    cur_nb = np.inf          # bound of a node interrupted by the limits
    # binary: tail re-planning runs on the incumbent once the share 1 - tail_frac of what is
    # left of the limits after the start heuristics is spent (at once without limits; never
    # when the tree is exhausted before: no cost to certify)
    tail_due = semi or not (opts.tail_frac > 0.0 and opts.tail_rounds > 0
                            and (block <= 4 or opts.wide_tail)
                            and n % block == 0)
    unlimited = lim.deadline == np.inf and lim.work_limit == np.inf
    tail_lim = lim if semi else part_limits(lim, st, 1.0 - opts.tail_frac)
    while sp > 0:
        t_node, w_node = reading(lim, st)
        if not tail_due and nodes > 0 and (unlimited or over(tail_lim, t_node, w_node)):
            tail_due = True
            ub = tail_search(H, f, x_best, ub, block, 1, opts.tail_rounds, lim, st,
                             opts.wide_tail)
            t_node, w_node = reading(lim, st)
        hit = limit_hit(lim, t_node, w_node)
        if hit >= 0:
            status = hit
            break
        if nodes >= opts.max_nodes:
            status = ST_NODES
            break
        cur_nb = np.inf
        sp -= 1
        copy_to(fixed, st_fix[sp])
        copy_to(lam, st_lam[sp])
        nb = st_nb[sp]
        st["tree_ops"] += float(n + k)
        st["calls"] += 1.0
        tol = max(opts.atol, opts.rtol * abs(ub))
        if nb >= ub - tol:
            lb_closed = min(lb_closed, nb)
            continue
        cur_nb = nb
        root = nodes == 0
        nodes += 1
        # ---- bound: maximise the dual from the parent's multipliers ----------------------
        iters = opts.max_newton if root else opts.max_newton_child
        best_g, pruned, timed = maximise_dual(W, c, eps, fixed, lam, ub, iters, root, opts,
                                              lim, st, s, x, z, r, d, lam_t, u_dir, lo, hi)
        if root:
            st["root_newton_iters"] = st["newton_iters"]
            st["root_time"] = now() - t_start
            st["root_bound"] = best_g
            copy_to(x_root, x)
            copy_to(lam_root, lam)
        tol = max(opts.atol, opts.rtol * abs(ub))
        if pruned or best_g >= ub - tol:
            lb_closed = min(lb_closed, max(nb, best_g))
            cur_nb = np.inf
            continue
        nbg = max(nb, best_g)
        cur_nb = nbg
        # ---- incumbent from the relaxed solution ----------------------------------------
        if not semi:  # rounded at 0.5
            ub = node_incumbent(H, f, x, xc, ub, nbg, root, opts, lim, st, x_best)
        elif opts.node_search > 0:  # rounded on/off and improved
            for i in range(n):
                if fixed[i] == 0:
                    v[i] = 0.0
                elif fixed[i] == 1:
                    v[i] = min(max(x[i], lo[i]), hi[i])
                else:
                    v[i] = 0.0 if x[i] < 0.5 * lo[i] else min(max(x[i], lo[i]), hi[i])
            if opts.node_search >= 2 or root:
                val = sc_descent(H, f, v, lo, hi, on_cost, 2 * n if root else n, lim, st)
            else:
                val = sc_objective(H, f, v, on_cost, st)
            if val < ub:
                ub = val
                copy_to(x_best, v)
        if timed >= 0:
            status = timed
            break
        tol = max(opts.atol, opts.rtol * abs(ub))
        if nbg >= ub - tol:
            lb_closed = min(lb_closed, nbg)
            cur_nb = np.inf
            continue
        # ---- reduced-cost fixing, then branching -----------------------------------------
        thr = ub - tol
        if semi:
            gcur, dead, lbc = _fix_sc(s, eps, fixed, best_g, thr, lo, hi, st)
        else:
            gcur, dead, lbc = fix_by_reduced_costs(s, eps, fixed, best_g, thr, st)
        lb_closed = min(lb_closed, lbc)
        if dead or gcur >= thr:
            lb_closed = min(lb_closed, gcur)
            cur_nb = np.inf
            continue
        nbg = max(nbg, gcur)
        cur_nb = nbg
        if semi:
            bi = _branch_sc(s, eps, fixed, lo, hi, rule == _SCORE)
        else:
            bi = choose_branch(s, eps, fixed, rule, block)
        st["tree_ops"] += float(n)
        if bi < 0 and not semi:
            # leaf: every variable fixed; its value is the exact objective
            for i in range(n):
                xc[i] = 1.0 if fixed[i] == 1 else 0.0
            val = objective_nb(H, f, xc)
            st["tree_ops"] += float(n * n)
            if val < ub:
                ub = val
                copy_to(x_best, xc)
            lb_closed = min(lb_closed, val)
            cur_nb = np.inf
            continue
        if bi < 0:
            # leaf: a box QP over the "on" variables; its plan came from the rounding above,
            # its bound is the node's dual bound, raised by Newton to convergence
            if nbg < thr:
                charge = 0.0
                for i in range(n):
                    if fixed[i] == 1:
                        charge += on_cost[i]
                # np.bool_, not a literal True (which would compile maximise_dual a second
                # time, for the type Literal[bool](True))
                g2, _pr, timed = maximise_dual(W, c_leaf, eps, fixed, lam, ub - charge,
                                               opts.max_newton, np.bool_(True), opts, lim, st,
                                               s, x, z, r, d, lam_t, u_dir, lo, hi)
                g2 += charge
                for i in range(n):
                    v[i] = 0.0 if fixed[i] == 0 else min(max(x[i], lo[i]), hi[i])
                val = sc_descent(H, f, v, lo, hi, on_cost, n, lim, st)
                if val < ub:
                    ub = val
                    copy_to(x_best, v)
                nbg = max(nbg, g2)
                if timed >= 0:
                    lb_closed = min(lb_closed, nbg)
                    cur_nb = np.inf
                    status = timed
                    break
            lb_closed = min(lb_closed, nbg)
            cur_nb = np.inf
            continue
        if semi:
            sp, lbc = _children_sc(st_fix, st_lam, st_nb, sp, fixed, lam, bi, s, eps, gcur,
                                   nbg, thr, lo, hi, st)
        elif patterns:
            sp, lbc = push_patterns(st_fix, st_lam, st_nb, sp, fixed, lam, bi, s, eps, gcur,
                                    nbg, ub - tol, block, pat_b, st)
        else:
            sp, lbc = push_children(st_fix, st_lam, st_nb, sp, fixed, lam, bi, s, eps, gcur,
                                    nbg, ub - tol, st)
        lb_closed = min(lb_closed, lbc)
        cur_nb = np.inf
    if semi and (nodes > 0 or cands.shape[0] > 0):  # the incumbent's support, continuous part
        ub = min(ub, sc_exchange(H, f, x_best, lo, hi, on_cost, max(1, opts.block_size),
                                 lim_all, st))
    # ---- proven bound ---------------------------------------------------------------------
    lb = min(lb_closed, ub)
    if status != ST_OPTIMAL:
        lb = min(lb, cur_nb)
        for q in range(sp):
            lb = min(lb, st_nb[q])
    st["objective"] = ub
    st["bound"] = lb
    st["status"] = status
    st["nodes"] = nodes
    st["work"] = work_done(lim, st)
