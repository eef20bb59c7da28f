"""The package's own exact branch and bound for binary QPs (default backend ``"bnb"``).

Problem: ``min J(x) = 1/2 x'Hx + f'x`` over ``x in {0,1}^n``, ``H`` symmetric PSD.

Algorithm
---------
*Precomputed once per H* (:class:`BnBSolver` constructor):

1. Diagonal shift. For binary ``x``, ``x_i^2 = x_i``, so with ``d = lambda_min(H)`` (minus a
   round-off margin) ``J(x) = 1/2 x'(H - dI)x + (f + d/2)'x``: same binary optimum, but every
   box relaxation is tighter. For the MPC Hessians ``H = 2(G'QG + rI)`` this is ``d = 2r``.
2. Low-rank factor. ``H - dI = W W' + R`` from the eigen-decomposition, keeping the
   eigenvalues above ``rank_tol * lambda_max`` in ``W`` (n x k; for the MPC ``H - dI`` has
   at most the rank of the weighted pose outputs over the horizon, ``k << n``); the PSD
   remainder ``R`` is dropped from the relaxations (this only weakens them, never
   invalidates them).
3. A proximal weight ``eps > 0`` in the relaxation makes its dual smooth:
   ``P(x) = 1/2|W'x|^2 + eps/2|x|^2 + c'x`` with ``c = f + (d - eps)/2``; on binary ``x``
   this equals ``J(x) - 1/2 x'Rx <= J(x)`` for *any* ``eps > 0``. ``eps < d`` keeps part of
   the shift, ``eps > d`` gives it back and more; the default is ``eps = d`` (all of the
   shift moved to the proximal term, see ``prox_frac``).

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
start, the previous plan shifted by one time step (last step repeated, or zeros), ranked
by objective and improved best first by 1-flip local search (and 2-flip on the best one, so
that a short budget goes to the likeliest start); then time-step pattern moves on the best
of them (all
``2^b`` patterns of one step or ``4^b`` of two consecutive steps, e.g. a +x pulse followed by
a -x pulse, the typical near-equilibrium optimum that no 1-/2-flip reaches); plus the
rounding of every node relaxation, improved by 1-flip search (and pattern moves when it
beats the incumbent); the root rounding gets the full 1-/2-flip + pattern-move treatment
whatever its value (far from equilibrium the best plan is often near it and far from the
shifted plan). In the last ``tail_frac`` of the budget (time or work; at once when there is
none) the incumbent gets, when sparse (at most ``n/8`` valves open), segment
re-timing moves (the patterns of up to 8 consecutive steps moved one step earlier or later,
e.g. a pulse train started one step sooner, in at most a quarter of that budget), then tail
re-planning moves (both also with more than 4 variables per step, without the pattern
moves, with ``wide_tail``): for each time step ``t``, latest first, close every valve from ``t`` on
and re-plan the tail by 1-flip search and pattern moves; near equilibrium the depth-first
tree, branching in time order, never reaches the end of the horizon, where the better plans
differ by a re-timed pulse train. The root
multipliers are warm-started from the previous sample's root relaxation shifted by one
step.

*Limits.* The search stops at a wall-clock deadline (``time_limit``), at a deterministic work
budget (``work_limit``), at a node limit, or when the tree is exhausted, whichever comes
first. The clock is read (``numba.objmode`` + ``time.perf_counter``) only when there is a
deadline, before every node, every Newton iteration, every 16 local-search moves and every
pattern-move round. The work budget is checked at the same points: every kernel counts what
it computes (multiply-add sized steps of four kinds: tree bookkeeping, dual evaluations,
Newton systems, heuristic moves), and the work is the weighted sum of the counts in
*nominal seconds*, the weights (:data:`WORK_WEIGHTS`) being the time each operation takes
on the calibration machine (``python benchmarks/calibrate_work.py`` re-measures them). A
search stopped by work alone does not depend on the clock: the same plan on a loaded machine
as on an idle one, on every run. A Newton iteration that would likely overrun a limit
(judged by the cost of the previous one) is not started. The search kernels use
hand-written loops, not BLAS/LAPACK, so that a multi-threaded BLAS cannot oversubscribe the
CPU. The Python wrapper stops the search 0.4 ms (or 10 %) before ``time_limit`` and, alike,
before ``work_limit``, so that ``work_limit = time_limit`` costs about as much on the
calibration machine at the median. What a per-step deadline is worth in work, so that the
step fits it at the p99 (:func:`work_for_deadline`, :data:`DEADLINE_SHARE`), is what the
closed loops run on by default (:func:`cdpr_damping.experiment.with_budget`).

*Tolerances.* A node is pruned when its bound is ``>= UB - tol`` with
``tol = max(atol, rtol |UB|)`` (defaults ``1e-6 * max(1, |UB|)``); when the tree is exhausted
the result is ``"optimal"`` and ``bound`` is the minimum over the closed nodes' bounds. At a
limit the best plan is returned with status ``"time_limit"``, ``"work_limit"`` or
``"node_limit"`` and ``bound`` the minimum over the open nodes' bounds.

*Semi-continuous variables* (options ``lower``, ``upper``: ``x_i in {0} U [lower_i,
upper_i]``, e.g. the on-time fractions of :mod:`cdpr_damping.controllers.mpc`): the search of
:mod:`cdpr_damping.solvers._bnb.semi` branches on on/off and relaxes to the box (``[0, hi]``
free, ``[lo, hi]`` on). The diagonal shift is kept valid for non-binary ``x`` with
``x_i^2 >= lo_i x_i`` (and ``<= hi_i x_i``) on the feasible set: ``c = f + (d - eps)/2 lo``
when ``eps <= d`` (``hi`` when ``eps > d``), which is the binary formula for ``lo = hi = 1``
and ``c = f`` with the default ``eps = d``. The same limits, warm starts (the previous plan
shifted, the previous root relaxation) and statistics; its heuristics are coordinate moves
in the semi-continuous set (no pattern, re-timing or tail moves). A fixed charge
``on_cost_i`` of a nonzero ``x_i`` enters the relaxation as ``on_cost_i x_i / hi_i`` (its
convex envelope on ``[0, hi_i]``), exactly at the leaves. A leaf's value is a box
QP: when the tree is exhausted with a leaf bound farther than the tolerance below the plan,
the status is ``"node_limit"`` with ``info["leaf_gap"]``, never ``"optimal"``.

*Code.* The kernels live in :mod:`cdpr_damping.solvers._bnb`: the options
(:class:`BnBOptions`, the one definition of every option's name, default and type), the
budget, the dense loops, the dual bound, the heuristics, the binary and the semi-continuous
pieces of the tree, one module each, and the one node loop of both kinds of variables
(:mod:`cdpr_damping.solvers._bnb.search`).
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _blas
from ._bnb.linalg import rmatvec
from ._bnb.options import BnBOptions, Limits, make_options, new_stats, resolve, stats_dict
from ._bnb.search import search
from ._common import BOUND_OPTIONS, STATUSES, MIQPSolver, Solution, optimality_tolerance

__all__ = ["DEADLINE_SHARE", "SEMI_WORK_WEIGHTS", "WORK_WEIGHTS", "BnBOptions", "BnBSolver",
           "infer_block_size", "work_for_deadline"]

#: Calibration of the work budget: nominal seconds per counted operation of each kind
#: (tree bookkeeping, dual evaluations, Newton systems, heuristic moves) and per kernel call
#: (see :data:`~cdpr_damping.solvers._bnb.options.STATS_DTYPE`), fitted so that the
#: weighted work of a search is its duration on the calibration machine (the project's
#: 2-core shared Xeon VM, thread CPU time, minimum of 5 repeats; a zero weight: absorbed by
#: another counter in the fit). Re-measure with ``python benchmarks/calibrate_work.py``.
WORK_WEIGHTS: tuple[float, ...] = (0.0, 2.398e-10, 2.059e-10, 7.502e-10, 2.931e-09, 5.814e-07)

#: The calibration of the semi-continuous search, fitted as :data:`WORK_WEIGHTS` on the
#: on-time MPC's instances (planar and spatial N = 40, box and near-equilibrium states, with
#: the per-pulse charge): ``python benchmarks/calibrate_work.py --semi`` (3 repeats, machine
#: heavily loaded: the fits of three runs differed by up to 40 % per counter; the call and
#: pair counters are absorbed by the others).
SEMI_WORK_WEIGHTS: tuple[float, ...] = (7.891e-09, 4.411e-10, 2.443e-10, 4.734e-10, 0.0, 0.0)

#: The share of a per-step deadline that the deterministic work budget is worth, per kind of
#: variables (:func:`work_for_deadline`). The weights are fitted at the median time per
#: operation (about 0.8 s of thread CPU per nominal s in the closed loops), the budget must
#: fit the deadline at the p99 of the steps, with the rest of the step (0.2-0.3 ms at p99).
#: Measured with ``python benchmarks/step_time.py`` (N = 40, idle and beside a CPU burner):
#: at 80 % the on-time MPC's step p99 is 3.3-4.1 ms, 5.2-5.4 ms in the machine's slow
#: phases (2-5 % of the steps 40 % slower). The binary search keeps its whole deadline (p99
#: 4.0-4.8 ms, 6.3 ms in a slow phase): every binary result of the package was computed on
#: it, and 80 % would change them all.
DEADLINE_SHARE: dict[str, float] = {"binary": 1.0, "semi": 0.8}


def work_for_deadline(deadline: float, semi: bool = False) -> float:
    """The work budget (nominal s) that a per-step deadline (s) is worth.

    Parameters
    ----------
    deadline : float
        Time the step may take, s.
    semi : bool
        Semi-continuous variables (the on-time MPC) rather than binary ones.

    Returns
    -------
    float
        ``deadline`` times :data:`DEADLINE_SHARE` of the kind of variables.
    """
    return deadline * DEADLINE_SHARE["semi" if semi else "binary"]


_WARM = False


def _warmup() -> None:
    """Compile (or load from the numba cache) the kernels once per process."""
    global _WARM
    if not _WARM:
        _blas.controller()
        H = np.array([[2.0, 1.0, 0.0, 0.0], [1.0, 2.0, 0.0, 0.0],
                      [0.0, 0.0, 2.0, -1.0], [0.0, 0.0, -1.0, 2.0]])
        s = BnBSolver(H, block_size=2, warmup=False)
        s.solve(np.array([-1.0, 0.5, -2.0, 1.0]))
        s.solve(np.array([-1.0, 0.5, -2.0, 1.0]), time_limit=1.0, work_limit=1.0)
        s = BnBSolver(H, block_size=2, warmup=False, lower=0.25, upper=1.0)
        s.solve(np.array([-1.0, 0.5, -2.0, 1.0]))
        s.solve(np.array([-1.0, 0.5, -2.0, 1.0]), time_limit=1.0, work_limit=1.0)
        _WARM = True


def _kernels_ready() -> bool:
    """True when the search kernels are compiled in this process (or run as Python)."""
    return _WARM or not hasattr(search, "signatures") or bool(search.signatures)


def infer_block_size(H: NDArray[np.float64], max_block: int = 16) -> int:
    """Variables per time step of a condensed-MPC Hessian, from its structure; 1 if none.

    A condensed MPC Hessian (variables ordered time-step-major, ``b`` inputs per step) is
    close to shift-invariant along its diagonal by whole time steps: ``H[i + b, j + b]`` has
    the pattern of ``H[i, j]``, scaled by the slow decay along the horizon, while a shift by
    a number of variables that is not a multiple of ``b`` pairs different inputs. For every
    divisor ``b <= max_block`` of ``n`` with at least 3 steps, the cosine distance
    ``delta(b) = 1 - <A, B> / (|A| |B|)`` of ``A = H[b:, b:]`` and ``B = H[:-b, :-b]``
    (Frobenius) measures it; the answer is the smallest ``b`` within 20 % of the smallest
    ``delta``, accepted when ``delta(b) < delta(1) / 4`` (a shift by one variable must look
    clearly worse), else 1 (e.g. a random matrix, or a horizon too short to tell).

    Parameters
    ----------
    H : ndarray, shape (n, n)
        Symmetric matrix.
    max_block : int
        Largest block size tried.

    Returns
    -------
    int
        The inferred block size, or 1.
    """
    n = H.shape[0]

    def delta(b: int) -> float:
        A, B = H[b:, b:], H[:-b, :-b]
        na, nb = float(np.sqrt(np.sum(A * A))), float(np.sqrt(np.sum(B * B)))
        return 1.0 - float(np.sum(A * B)) / (na * nb) if na > 0 and nb > 0 else np.inf

    cands = [b for b in range(2, min(max_block, n // 3) + 1) if n % b == 0]
    if not cands:
        return 1
    ds = {b: delta(b) for b in cands}
    best = min(ds.values())
    b = min(b for b in cands if ds[b] <= 1.2 * best)
    return b if ds[b] < 0.25 * delta(1) else 1


def _budget(limit: float | None) -> float:
    """What the search may spend of a limit (s): 0.4 ms (or 10 %) are kept for the wrapper."""
    if limit is None:
        return np.inf
    return limit - min(4e-4, 0.1 * limit)


class BnBSolver(MIQPSolver):
    """Exact, anytime, deadline-safe branch and bound for a fixed ``H``.

    Parameters
    ----------
    H : array_like, shape (n, n)
        Symmetric positive semidefinite Hessian (cost units).
    lower, upper : array_like or float, optional
        Semi-continuous variables ``x_i in {0} U [lower_i, upper_i]`` (``0 < lower <=
        upper``; see :func:`~cdpr_damping.solvers._common.validate_bounds`); default binary.
    on_cost : array_like or float, optional
        Fixed charge of each nonzero semi-continuous variable (cost units, >= 0).
    **options
        The fields of :class:`BnBOptions` (names, defaults and meaning are defined there),
        e.g. ``block_size`` (thrusters per time step), ``max_nodes``, ``branching``.

    Attributes
    ----------
    settings : BnBOptions
        The options as given (``None`` for automatic values).
    options_resolved : BnBOptions
        The options the search runs with (automatic values resolved for this ``H``;
        ``branching`` as its index in ``BRANCHING``).
    shift : float
        Diagonal shift ``d`` (cost units).
    eps : float
        Proximal weight of the relaxation (cost units).
    W : ndarray, shape (n, k)
        Low-rank factor of ``H - dI``.
    Raises
    ------
    ValueError
        If ``H`` is not symmetric PSD, or on an unknown option or an invalid option value.

    """

    name = "bnb"
    SEMICONTINUOUS = True
    #: Setup model (see :meth:`MIQPSolver.setup_estimate`): the eigen-decomposition, O(n^3).
    SETUP_POWER = 3.0
    SETUP_RATE = 4e-10

    @classmethod
    def accepted_options(cls) -> frozenset[str]:
        """The option names: the fields of :class:`BnBOptions` and the bounds of
        semi-continuous variables (``lower``, ``upper``).

        Returns
        -------
        frozenset of str
        """
        return frozenset(BnBOptions._fields) | BOUND_OPTIONS

    @classmethod
    def setup_blocker(cls, n: int, options: dict[str, Any]) -> str | None:
        """Why bnb cannot be set up within a time limit now: its kernels not loaded yet.

        Parameters
        ----------
        n : int
            Order of H.
        options : dict
            Options (``warmup``).

        Returns
        -------
        str or None
        """
        if options.get("warmup", True) and not _kernels_ready():
            return ("bnb's compiled kernels are not loaded in this process yet (a one-off load); "
                    "call cdpr_damping.solvers.warmup() once at start-up")
        return None

    def __init__(self, H: ArrayLike, lower: ArrayLike | None = None,
                 upper: ArrayLike | None = None, on_cost: ArrayLike | None = None,
                 **options: Any) -> None:
        opts = make_options(**options)
        super().__init__(H, lower=lower, upper=upper, on_cost=on_cost)
        self.options = dict(options)
        self.settings = opts
        _blas.controller()  # (its first creation inspects the BLAS libraries: not timed)
        t_setup = time.perf_counter()
        with _blas.single_threaded():  # the whole setup: no BLAS threads
            block_size = (infer_block_size(self.H) if opts.block_size is None
                          else opts.block_size)
            ev, V = np.linalg.eigh(self.H)
        if opts.block_size is None:
            if block_size == 1 and self.n >= 64:
                warnings.warn(f"bnb: no time-step structure found in H (n = {self.n}) and no "
                              "block_size given; using block_size=1. For an MPC pass "
                              "block_size=<inputs per time step>", RuntimeWarning,
                              stacklevel=3)
        #: True when ``block_size`` was inferred from ``H``.
        self.block_size_inferred = opts.block_size is None
        lam_max = max(float(ev[-1]), 0.0)
        if ev[0] < -1e-9 * max(1.0, lam_max):
            raise ValueError(f"H must be positive semidefinite (min eigenvalue {ev[0]:.3g})")
        d = max(0.0, float(ev[0]) - 1e-12 * max(1.0, lam_max))
        if opts.prox is None:
            if d > 1e-9 * max(1.0, lam_max):
                eps = opts.prox_frac * d
            else:
                eps = 1e-3 * float(np.mean(np.diag(self.H)))
            eps = max(eps, 1e-12 * max(1.0, lam_max))
        else:
            eps = float(opts.prox)
        keep = (ev - d) > opts.rank_tol * max(1.0, lam_max)
        self.shift = d
        self.eps = eps
        self.W = np.ascontiguousarray(V[:, keep] * np.sqrt(ev[keep] - d))
        self.rank = int(keep.sum())
        self.block_size = int(block_size)
        self.options_resolved = resolve(opts, block_size=block_size, prox=eps)
        self._prev_x: NDArray[np.float64] | None = None
        self._prev_root: NDArray[np.float64] | None = None
        #: Duration of the setup for ``H`` (s), the kernel warm-up left out.
        self.setup_seconds = time.perf_counter() - t_setup
        if opts.warmup:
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
        work_limit: float | None = None,
    ) -> Solution:
        n = self.n
        opts = self.options_resolved
        # the start candidates, in this order: zeros, the warm start, the previous plan
        # shifted by one step (its last step repeated, then zeros), written in place
        shifted = opts.warm_shift and self._prev_x is not None
        cands_arr = np.zeros((1 + (warm_start is not None) + 2 * shifted, n))
        if warm_start is not None:
            cands_arr[1] = warm_start
        if shifted:
            b = self.block_size
            prev = self._prev_x
            cands_arr[-2, :-b] = prev[b:]
            cands_arr[-2, -b:] = prev[-b:]
            cands_arr[-1, :-b] = prev[b:]
        lam0 = np.zeros(self.rank)
        if opts.warm_shift and self._prev_root is not None:
            rmatvec(self.W, self._shift(self._prev_root, "repeat"), lam0)  # W'x, no BLAS
        if work_limit is None:
            work_limit = self.settings.work_limit
        deadline = np.inf if time_limit is None else t0 + _budget(time_limit)
        weights = WORK_WEIGHTS if self.bounds is None else SEMI_WORK_WEIGHTS
        lim = Limits(float(deadline), float(_budget(work_limit)), *weights)
        x_best = np.zeros(n)
        x_root = np.zeros(n)
        lam_root = np.zeros(self.rank)
        stats = new_stats()
        if self.bounds is None:
            c = f + 0.5 * (self.shift - self.eps)
            ones = np.ones(n)  # binary variables: the "on" box is [1, 1]
            search(self.H, f, self.W, c, False, ones, ones, np.zeros(n), cands_arr, lam0, opts,
                   lim, x_best, x_root, lam_root, stats)
        else:
            lo, hi = self.bounds
            # x_i^2 >= lo_i x_i (<= hi_i x_i) on the feasible set: the shift stays valid
            c = f + 0.5 * (self.shift - self.eps) * (lo if self.shift >= self.eps else hi)
            on_cost = np.zeros(n) if self.on_cost is None else self.on_cost
            search(self.H, f, self.W, c, True, lo, hi, on_cost, cands_arr, lam0, opts, lim,
                   x_best, x_root, lam_root, stats)
        info = stats_dict(stats)
        self._prev_x = x_best.copy()
        if info["nodes"] > 0:
            self._prev_root = x_root.copy()
        objective, bound = info.pop("objective"), info.pop("bound")
        status, nodes = STATUSES[info.pop("status")], info.pop("nodes")
        if (self.bounds is not None and status == "optimal"
                and objective - bound > optimality_tolerance(objective, opts.rtol, opts.atol)):
            status = "node_limit"  # tree exhausted, but a leaf's box QP left a gap
            info["leaf_gap"] = objective - bound
        return Solution(x=x_best, objective=objective, bound=bound, status=status,
                        solve_time=time.perf_counter() - t0, nodes=nodes, solver=self.name,
                        info=info)
