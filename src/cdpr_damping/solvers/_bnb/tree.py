"""The binary tree of ``bnb``: reduced-cost fixing, branching and children of binary
variables, for the node loop :func:`.search.search` (start, node and tail incumbents:
:mod:`.heuristics`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .dual import phi
from .linalg import copy_to

__all__ = ["choose_branch", "fix_by_reduced_costs", "push_children", "push_patterns"]


@njit(cache=True)
def fix_by_reduced_costs(s, eps, fixed, gcur, thr, st):
    """Reduced-cost fixing at the current multipliers (``fixed`` in place).

    At fixed ``lam`` the dual is separable: fixing the free ``x_i`` to 1 (0) raises the
    bound ``gcur`` by ``d1_i`` (``d0_i``). A side that would reach ``thr`` (incumbent minus
    tolerance) is closed and the variable fixed to the other side.

    Returns
    -------
    gcur : float
        The raised bound.
    dead : bool
        Both sides of some variable reach ``thr``: the node is closed.
    lb_closed : float
        Minimum bound over the closed sides (``inf`` if none).
    """
    n = s.shape[0]
    lbc = np.inf
    dead = False
    for i in range(n):
        if fixed[i] >= 0:
            continue
        ph = phi(s[i], eps)
        d1 = s[i] + 0.5 * eps - ph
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
    st["tree_ops"] += float(n)
    return gcur, dead, lbc


@njit(cache=True)
def choose_branch(s, eps, fixed, rule, block):
    """Index of the branching variable (-1 at a leaf: every variable fixed).

    ``rule`` 0 (``"first"``) and 3 (``"step"``): first free variable in time order; 1
    (``"block"``): best dual score ``min(d0_i, d1_i)`` in the earliest time step with a
    positive score; 2 (``"score"``): best dual score anywhere; first free variable when no
    score is positive.
    """
    n = s.shape[0]
    bi = -1
    bestsc = 0.0
    for i in range(n):
        if fixed[i] >= 0:
            continue
        if rule == 0 or rule == 3:   # first free in time order
            bi = i
            break
        ph = phi(s[i], eps)
        sc = min(s[i] + 0.5 * eps - ph, -ph)
        if rule == 1:      # most "fractional" (dual score) in the earliest block
            if sc > bestsc:
                bestsc = sc
                bi = i
            if bi >= 0 and (i + 1) % block == 0:
                break
        else:              # best dual score anywhere (cheap strong branching)
            if sc > bestsc:
                bestsc = sc
                bi = i
    if bi < 0:
        for i in range(n):
            if fixed[i] < 0:
                bi = i
                break
    return bi


@njit(cache=True)
def _push(st_fix, st_lam, st_nb, sp, fixed, lam, nb, st):
    copy_to(st_fix[sp], fixed)
    copy_to(st_lam[sp], lam)
    st_nb[sp] = nb
    st["tree_ops"] += float(fixed.shape[0] + lam.shape[0])
    return sp + 1


@njit(cache=True)
def push_children(st_fix, st_lam, st_nb, sp, fixed, lam, bi, s, eps, gcur, nbg, thr, st):
    """Push the two children of ``x_bi`` whose bound ``gcur + d`` is below ``thr``, the
    cheaper direction last (explored first). Returns ``(sp, lb_closed)``."""
    ph = phi(s[bi], eps)
    d1 = s[bi] + 0.5 * eps - ph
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


@njit(cache=True)
def push_patterns(st_fix, st_lam, st_nb, sp, fixed, lam, bi, s, eps, gcur, nbg, thr, block,
                  pat_b, st):
    """Block branching: push every pattern of the time step of ``x_bi`` at once (smallest
    bound explored first). At fixed ``lam`` the bound of each child is ``gcur`` plus the sum
    of its variables' increases (separable). Returns ``(sp, lb_closed)``."""
    n = s.shape[0]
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
            phq = phi(s[i], eps)
            cbp += (s[i] + 0.5 * eps - phq) if v01 == 1 else -phq
        pat_b[p] = cbp if okp else np.inf
    # largest bound first: smallest popped first
    order = np.argsort(-pat_b[:npat], kind="mergesort")
    lbc = np.inf
    for oi in range(npat):
        p = order[oi]
        cb = pat_b[p]
        if cb == np.inf:
            continue
        if cb >= thr:
            lbc = min(lbc, cb)
            continue
        sp = _push(st_fix, st_lam, st_nb, sp, fixed, lam, max(nbg, cb), st)
        for q in range(block):
            if o + q < n:
                st_fix[sp - 1, o + q] = (p >> q) & 1
    return sp, lbc
