"""The package's own exact branch and bound for binary QPs (default backend ``"bnb"``).

Problem: ``min J(x) = 1/2 x'Hx + f'x`` over ``x in {0,1}^n``, ``H`` symmetric PSD.

Algorithm
---------
*Precomputed once per H* (:class:`BnBSolver` constructor):

1. Diagonal shift. For binary ``x``, ``x_i^2 = x_i``, so with ``d = lambda_min(H)`` (minus a
   round-off margin) ``J(x) = 1/2 x'(H - dI)x + (f + d/2)'x``: same binary optimum, but every
   box relaxation is tighter. For the MPC Hessians ``H = 2(G'QG + rI)`` this is ``d = 2r``.
2. Low-rank factor. ``H - dI = W W' + R`` from the eigen-decomposition, keeping the
   eigenvalues above ``rank_tol * lambda_max`` in ``W`` (n x k; k = 117 for the MPC, whose
   ``H - dI`` has rank 120 = pose outputs over the horizon, 3 of them below 4e-5); the PSD
   remainder ``R`` is dropped from the relaxations (this only weakens them, never
   invalidates them).
3. A proximal weight ``eps > 0`` in the relaxation makes its dual smooth:
   ``P(x) = 1/2|W'x|^2 + eps/2|x|^2 + c'x`` with ``c = f + (d - eps)/2``; on binary ``x``
   this equals ``J(x) - 1/2 x'Rx <= J(x)`` for *any* ``eps > 0``. ``eps < d`` keeps part of
   the shift, ``eps > d`` gives it back and more; the default is ``eps = d`` (all of the
   shift moved to the proximal term; ``eps = d/2`` certified 20 MPC instances about 7 %
   faster in one measurement, within the machine's noise, see ``prox_frac``).

*Node bound.* With some variables fixed, ``min_{box} P`` has the Lagrange dual (``z = W'x``)

    ``g(lam) = -1/2|lam|^2 + sum_i phi_i(c_i + w_i'lam)``,
    ``phi(s) = min_{x in [0,1]} s x + eps/2 x^2``

(``phi_i(s) = s + eps/2`` for ``x_i`` fixed to 1, ``0`` for fixed to 0), a concave C^1
function of only ``k`` variables. *Every* ``lam`` gives a valid lower bound, so the bound is
exact and safe whatever the convergence. It is maximised by a semismooth Newton method
(Hessian ``-(I + W_A'W_A/eps)`` with ``A`` the fractional variables, inverted by Woodbury in
``|A| x |A|``) with an exact line search (``g`` is piecewise quadratic along a ray and its
directional derivative costs O(n) once ``W d`` is known: regula falsi), warm-started from
the parent's multipliers. The
iteration stops as soon as the node is pruned (``g >= UB - tol``), as soon as it provably
cannot be pruned (the primal value ``P(x(lam)) < UB - tol``), or at convergence.

*Reduced-cost fixing.* At fixed ``lam`` the dual is separable, so fixing a free ``x_i`` to 1
(0) raises the bound by exactly ``d1_i`` (``d0_i``), both read off ``s = c + W lam``. A
variable whose one side would exceed the incumbent is fixed to the other side for the whole
subtree, and each child is created with the bound ``g + d_child`` (or not at all).

*Search.* Depth first; branching on the first free variable in time order (earliest time
step first), the child with the smaller bound increase first. Incumbents: zeros, the warm
start, the previous plan shifted by one time step (last step repeated, or zeros), all
improved by 1-/2-flip local search; then time-step pattern moves on the best of them (all
``2^b`` patterns of one step or ``4^b`` of two consecutive steps, e.g. a +x pulse followed by
a -x pulse, the typical near-equilibrium optimum that no 1-/2-flip reaches); plus the
rounding of every node relaxation, improved by 1-flip search (and pattern moves when it
beats the incumbent); the root rounding gets the full 1-/2-flip + pattern-move treatment
whatever its value (far from equilibrium the best plan is often near it and far from the
shifted plan). In the last ``tail_frac`` of the time budget (at once when there is no
deadline) the incumbent gets, when sparse (at most ``n/8`` valves open), segment
re-timing moves (the patterns of up to 8 consecutive steps moved one step earlier or later,
e.g. a pulse train started one step sooner, in at most a quarter of that time), then tail
re-planning moves: for each time step ``t``, latest first, close every valve from ``t`` on
and re-plan the tail by 1-flip search and pattern moves; near equilibrium the depth-first
tree, branching in time order, never reaches the end of the horizon, where the better plans
differ by a re-timed pulse train. The root
multipliers are warm-started from the previous sample's root relaxation shifted by one
step.

*Deadline.* The clock is read (``numba.objmode`` + ``time.perf_counter``) before every node,
every Newton iteration (skipped when the previous iteration's duration would overrun the
deadline), every 16 local-search moves and every pattern-move round; the search kernels use
hand-written loops, not BLAS/LAPACK, so that a multi-threaded BLAS cannot oversubscribe the
CPU. The Python wrapper stops the search 0.4 ms (or 10 %) before ``time_limit``.

*Tolerances.* A node is pruned when its bound is ``>= UB - tol`` with
``tol = max(atol, rtol |UB|)`` (defaults ``1e-6 * max(1, |UB|)``); when the tree is exhausted
the result is ``"optimal"`` and ``bound`` is the minimum over the closed nodes' bounds. At the
deadline the best plan is returned with status ``"time_limit"`` and ``bound`` the minimum
over the open nodes' bounds.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _bnb_core as core
from ._common import DEFAULT_ATOL, DEFAULT_RTOL, MIQPSolver, Solution

__all__ = ["BnBSolver"]

_BRANCH = {"first": 0, "block": 1, "score": 2, "step": 3}
_STATUS = {core.ST_OPTIMAL: "optimal", core.ST_TIME: "time_limit", core.ST_NODES: "node_limit"}


_WARM = False


def _warmup() -> None:
    """Compile (or load from the numba cache) the kernels once per process."""
    global _WARM
    if not _WARM:
        H = np.array([[2.0, 1.0, 0.0, 0.0], [1.0, 2.0, 0.0, 0.0],
                      [0.0, 0.0, 2.0, -1.0], [0.0, 0.0, -1.0, 2.0]])
        BnBSolver(H, block_size=2, warmup=False).solve(np.array([-1.0, 0.5, -2.0, 1.0]))
        _WARM = True


class BnBSolver(MIQPSolver):
    """Exact, anytime, deadline-safe branch and bound for a fixed ``H``.

    Parameters
    ----------
    H : array_like, shape (n, n)
        Symmetric positive semidefinite Hessian (cost units).
    block_size : int, optional
        Variables per time step (thrusters, ``n_a``), variables ordered time-step-major.
        Used for branching order and for shifting the previous plan. Default 1.
    prox : float, optional
        Proximal weight ``eps`` kept in the relaxation (cost units). Default
        ``prox_frac * d`` (``d`` the diagonal shift), or ``1e-3 * mean(diag H)`` when ``H``
        is singular.
    rank_tol : float, optional
        Eigenvalues of ``H - dI`` below ``rank_tol * lambda_max`` go to the dropped PSD
        remainder (default ``1e-9``; for the MPC Hessian this keeps 117 of the 120 non-flat
        ones, the 3 others being below 4e-5).
    prox_frac : float, optional
        Default ``eps`` as a multiple of ``d`` (default 1.0). ``eps < d`` tightens the
        relaxation by ``(d - eps)/2 * sum x_i(1 - x_i)`` but makes the dual Newton iteration
        stiffer; ``eps > d`` (any ``eps > 0`` gives a valid bound) loosens it by the same
        formula but makes nodes cheaper. Measured on 20 MPC instances (steps 6-63, ``d = 0.2``)
        with exact line search, total time to certify: 1.62 s (eps 0.1), 1.74 s (0.2),
        1.87 s (0.3), 2.25 s (0.5), 2.57 s (1.0).
    rtol, atol : float, optional
        Optimality tolerances (defaults ``1e-6`` and ``1e-6`` cost units).
    max_newton : int, optional
        Newton iterations at the root (default 60).
    max_newton_child : int, optional
        Newton iterations at the other nodes (default 10), warm-started from the parent.
    two_flip : bool, optional
        Also run 2-flip local search on the starting candidates (zeros, warm start, shifted
        plans); default True.
    node_search : int, optional
        Incumbent heuristic at every node: 0 none, 1 rounding of the relaxed solution,
        2 (default) rounding then 1-flip local search when the rounding is promising,
        3 rounding then 1- and 2-flip search.
    block_moves : int, optional
        Rounds of time-step pattern moves (all patterns of one step or of two consecutive
        steps, ``block_size <= 4``) on the starting candidates (default 8; 0 disables).
    tail_frac : float, optional
        Share of the time left after the start heuristics reserved, at its end, for
        re-timing and tail re-planning moves on the incumbent (default 0.3; 0 disables).
        A tree exhausted before that point never pays for it.
    tail_rounds : int, optional
        Pattern-move rounds per re-planned tail (default 4).
    root_polish : bool, optional
        Improve the root rounding by 1-/2-flip search and ``block_moves`` rounds of pattern
        moves whatever its value (default True).
    newton_tol : float, optional
        A node's Newton iteration stops when the duality gap ``P(x(lam)) - g(lam)`` is below
        ``newton_tol * max(1, |P|)`` (default 1e-9).
    exact_line_search : bool, optional
        Exact line search along each Newton direction (default True): ``g`` is concave and
        piecewise quadratic along a ray and its derivative costs O(n) once ``W d`` is known,
        so the maximiser is found by regula falsi; False uses Armijo backtracking.
    early_branch : bool, optional
        Stop a node's Newton iteration (and branch) as soon as the relaxation provably lies
        below the incumbent (default True).
    max_nodes : int, optional
        Node limit (status ``"node_limit"`` when hit). Default unlimited.
    branching : {"first", "block", "score"}, optional
        ``"first"`` (default): first free variable in time order (earliest time step first);
        ``"block"``: best dual score in the earliest time step with a fractional variable;
        ``"score"``: best dual score anywhere. The dual score of ``x_i`` is
        ``min(d0_i, d1_i)``, the bound increases of its two children at the current
        multipliers. Measured on the MPC instances, ``"first"`` certified the most.
    warm_shift : bool, optional
        Use the previous call's plan shifted by one time step as an extra incumbent and the
        previous root relaxation as the root warm start (default True). :meth:`reset`
        forgets it.
    threads : int, optional
        Accepted for interface compatibility; the search is single threaded.
    warmup : bool, optional
        Compile the numba kernels at construction (default True), so that the first
        :meth:`solve` is not slowed down by JIT compilation.
    """

    name = "bnb"

    def __init__(
        self,
        H: ArrayLike,
        block_size: int = 1,
        prox: float | None = None,
        rank_tol: float = 1e-9,
        prox_frac: float = 1.0,
        rtol: float = DEFAULT_RTOL,
        atol: float = DEFAULT_ATOL,
        max_newton: int = 60,
        max_newton_child: int = 10,
        two_flip: bool = True,
        node_search: int = 2,
        early_branch: bool = True,
        block_moves: int = 8,
        tail_frac: float = 0.3,
        tail_rounds: int = 4,
        root_polish: bool = True,
        newton_tol: float = 1e-9,
        exact_line_search: bool = True,
        max_nodes: int | None = None,
        branching: str = "first",
        warm_shift: bool = True,
        threads: int | None = None,
        warmup: bool = True,
        **options: Any,
    ) -> None:
        super().__init__(H, **options)
        if not isinstance(block_size, int | np.integer) or block_size < 1:
            raise ValueError(f"block_size must be a positive integer, got {block_size!r}")
        if branching not in _BRANCH:
            raise ValueError(f"branching must be one of {sorted(_BRANCH)}, got {branching!r}")
        self.block_size = int(block_size)
        self.rtol = float(rtol)
        self.atol = float(atol)
        self.max_newton = int(max_newton)
        self.max_newton_child = int(max_newton_child)
        self.two_flip = bool(two_flip)
        self.node_search = int(node_search)
        self.early_branch = bool(early_branch)
        self.block_moves = int(block_moves)
        self.tail_frac = float(tail_frac)
        self.tail_rounds = int(tail_rounds)
        self.root_polish = bool(root_polish)
        self.newton_tol = float(newton_tol)
        self.exact_ls = bool(exact_line_search)
        self.max_nodes = int(max_nodes) if max_nodes is not None else np.iinfo(np.int64).max
        self.branch_rule = _BRANCH[branching]
        self.warm_shift = bool(warm_shift)

        ev, V = np.linalg.eigh(self.H)
        lam_max = max(float(ev[-1]), 0.0)
        if ev[0] < -1e-9 * max(1.0, lam_max):
            raise ValueError(f"H must be positive semidefinite (min eigenvalue {ev[0]:.3g})")
        d = max(0.0, float(ev[0]) - 1e-12 * max(1.0, lam_max))
        if prox is None:
            if d > 1e-9 * max(1.0, lam_max):
                eps = prox_frac * d
            else:
                eps = 1e-3 * float(np.mean(np.diag(self.H)))
            eps = max(eps, 1e-12 * max(1.0, lam_max))
        else:
            eps = float(prox)
            if not eps > 0.0:
                raise ValueError("prox must be positive")
        keep = (ev - d) > rank_tol * max(1.0, lam_max)
        self.shift = d
        self.eps = eps
        self.W = np.ascontiguousarray(V[:, keep] * np.sqrt(ev[keep] - d))
        self.rank = int(keep.sum())
        self._prev_x: NDArray[np.float64] | None = None
        self._prev_root: NDArray[np.float64] | None = None
        if warmup:
            _warmup()

    # ------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous plan and root relaxation (e.g. after a state jump)."""
        self._prev_x = None
        self._prev_root = None

    def _shift(self, x: NDArray[np.float64], fill: str) -> NDArray[np.float64]:
        b = self.block_size
        out = np.empty_like(x)
        out[:-b] = x[b:]
        out[-b:] = x[-b:] if fill == "repeat" else 0.0
        return out

    def _solve(
        self,
        f: NDArray[np.float64],
        time_limit: float | None,
        warm_start: NDArray[np.float64] | None,
        t0: float,
    ) -> Solution:
        n = self.n
        cands = [np.zeros(n)]
        if warm_start is not None:
            cands.append(warm_start)
        lam0 = np.zeros(self.rank)
        if self.warm_shift and self._prev_x is not None:
            cands.append(self._shift(self._prev_x, "repeat"))
            cands.append(self._shift(self._prev_x, "zero"))
        if self.warm_shift and self._prev_root is not None:
            lam0 = self.W.T @ self._shift(self._prev_root, "repeat")
        cands_arr = np.ascontiguousarray(np.array(cands, dtype=np.float64))
        if time_limit is None:
            deadline = np.inf
        else:
            deadline = t0 + time_limit - min(4e-4, 0.1 * time_limit)
        c = f + 0.5 * (self.shift - self.eps)
        x_best = np.zeros(n)
        x_root = np.zeros(n)
        lam_root = np.zeros(self.rank)
        stats = np.zeros(10)
        core.bnb_search(self.H, f, self.W, c, self.eps, cands_arr, lam0, deadline,
                        self.max_nodes, self.rtol, self.atol, self.max_newton,
                        self.max_newton_child, self.branch_rule, self.block_size,
                        self.two_flip, self.node_search, self.early_branch, self.block_moves,
                        self.newton_tol, self.exact_ls, self.tail_frac, self.tail_rounds,
                        self.root_polish, x_best, x_root,
                        lam_root, stats)
        status = _STATUS[int(stats[2])]
        self._prev_x = x_best.copy()
        if stats[3] > 0:
            self._prev_root = x_root.copy()
        return Solution(x=x_best, objective=float(stats[0]), bound=float(stats[1]),
                        status=status, solve_time=time.perf_counter() - t0,
                        nodes=int(stats[3]), solver=self.name,
                        info={"root_bound": float(stats[4]), "newton_iters": int(stats[5]),
                              "rc_fixed": int(stats[6]), "root_newton_iters": int(stats[7]),
                              "root_time": float(stats[8]), "heuristic_time": float(stats[9])})
