"""Options, statistics and limits of the ``bnb`` backend: each defined once, here.

:class:`BnBOptions` is the single source of the option names, defaults and types:
:class:`~cdpr_damping.solvers.bnb.BnBSolver` builds one from its keyword arguments with
:func:`make_options` (which refuses unknown names, listing the accepted ones), resolves its
automatic values (``None``) and hands it to the compiled kernels as it is (numba accepts a
named tuple of scalars). :data:`STATS_DTYPE` is the record the kernels fill (one field per
statistic, read by name); :class:`Limits` says when the search must stop.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, NamedTuple

import numpy as np

from .._common import DEFAULT_ATOL, DEFAULT_RTOL, STATUS_CODES

__all__ = ["BRANCHING", "BnBOptions", "Limits", "STATS_DTYPE", "make_options", "new_stats",
           "stats_dict"]

#: Branching rules (see ``branching`` in :class:`BnBOptions`).
BRANCHING: tuple[str, ...] = ("first", "block", "score", "step")

# Status codes the kernels store in the ``status`` statistic: those of the package (one
# definition, :data:`cdpr_damping.solvers.STATUS_CODES`; codes never move, new statuses are
# appended).
ST_OPTIMAL: int = STATUS_CODES["optimal"]
ST_TIME: int = STATUS_CODES["time_limit"]
ST_NODES: int = STATUS_CODES["node_limit"]
ST_WORK: int = STATUS_CODES["work_limit"]


class BnBOptions(NamedTuple):
    """Options of the ``bnb`` backend (every keyword of ``make_solver("bnb", H, ...)``).

    ``None`` means "automatic" and is resolved per ``H`` by the solver; the resolved tuple
    (no ``None`` left) is what the kernels receive.

    Attributes
    ----------
    block_size : int or None
        Variables per time step (thrusters, ``n_a``), variables ordered time-step-major. Used
        for branching order, pattern moves and for shifting the previous plan. ``None``
        (default): inferred from the time-step structure of ``H``
        (:func:`cdpr_damping.solvers.bnb.infer_block_size`); 1 when none is found.
    prox : float or None
        Proximal weight ``eps`` kept in the relaxation (cost units, ``> 0``). ``None``
        (default): ``prox_frac * d`` (``d`` the diagonal shift), or ``1e-3 * mean(diag H)``
        when ``H`` is singular.
    prox_frac : float
        Default ``eps`` as a multiple of ``d`` (default 1.0). ``eps < d`` tightens the
        relaxation by ``(d - eps)/2 * sum x_i(1 - x_i)`` but makes the dual Newton iteration
        stiffer; ``eps > d`` (any ``eps > 0`` gives a valid bound) loosens it by the same
        formula but makes nodes cheaper.
    rank_tol : float
        Eigenvalues of ``H - dI`` below ``rank_tol * lambda_max`` go to the dropped PSD
        remainder (default 1e-7): a smaller factor ``W`` makes every node cheaper, a larger
        remainder makes the bounds weaker (``benchmarks/miqp.py --anytime`` measures it).
    rtol, atol : float
        Optimality tolerances (defaults ``1e-6`` and ``1e-6`` cost units): a node is pruned
        when its bound is ``>= UB - max(atol, rtol |UB|)``.
    max_newton : int
        Newton iterations at the root (default 60).
    max_newton_child : int
        Newton iterations at the other nodes (default 10), warm-started from the parent.
    newton_tol : float
        A node's Newton iteration stops when the duality gap ``P(x(lam)) - g(lam)`` is below
        ``newton_tol * max(1, |P|)`` (default 1e-9).
    exact_line_search : bool
        Exact line search along each Newton direction (default True): ``g`` is concave and
        piecewise quadratic along a ray and its derivative costs O(n) once ``W d`` is known,
        so the maximiser is found by regula falsi; False uses Armijo backtracking.
    early_branch : bool
        Stop a node's Newton iteration (and branch) as soon as the relaxation provably lies
        below the incumbent (default True): its primal value ``P(x(lam))`` bounds the
        relaxation from above, so no Newton step can prune the node.
    early_branch_after : int
        Newton iterations a child node does at least before that test applies (default 1;
        0: a child whose parent multipliers already prove it cannot be pruned is branched
        at once, at the cost of a dual evaluation, without a Newton system).
    branching : {"first", "block", "score", "step"}
        ``"first"`` (default): first free variable in time order (earliest time step first);
        ``"block"``: best dual score in the earliest time step with a fractional variable;
        ``"score"``: best dual score anywhere; ``"step"``: all ``2^b`` patterns of the
        earliest time step with a free variable at once (``block_size <= 4``). The dual score
        of ``x_i`` is ``min(d0_i, d1_i)``, the bound increases of its two children at the
        current multipliers.
    max_nodes : int or None
        Node limit (status ``"node_limit"`` when hit). ``None`` (default): unlimited.
    two_flip : bool
        Also run 2-flip local search on the starting candidates (zeros, warm start, shifted
        plans); default True.
    start_best_first : bool
        Rank the starting candidates by objective and search them best first, the 2-flip
        search on the best one only (default True; False: in the given order, 2-flip on
        all).
    node_search : int
        Incumbent heuristic at every node: 0 none, 1 rounding of the relaxed solution,
        2 (default) rounding then 1-flip local search when the rounding is promising,
        3 rounding then 1- and 2-flip search.
    block_moves : int
        Rounds of time-step pattern moves (all patterns of one step or of two consecutive
        steps, ``block_size <= 4``) on the starting candidates (default 8; 0 disables).
    tail_frac : float
        Share of the budget left after the start heuristics reserved, at its end, for
        re-timing and tail re-planning moves on the incumbent (default 0.3; 0 disables).
        Without any budget they run at once; a tree exhausted before that point never pays.
    tail_rounds : int
        Pattern-move rounds per re-planned tail (default 4).
    wide_tail : bool
        Also run the re-timing and tail re-planning moves when a time step has more than 4
        variables (then without the pattern moves, which need ``block_size <= 4``); default
        True.
    root_polish : bool
        Improve the root rounding by 1-/2-flip search and ``block_moves`` rounds of pattern
        moves whatever its value (default True).
    warm_shift : bool
        Use the previous call's plan shifted by one time step as an extra incumbent and the
        previous root relaxation as the root warm start (default True). ``reset()`` forgets
        it.
    work_limit : float or None
        Default deterministic work budget of :meth:`~BnBSolver.solve` (nominal s, see
        :mod:`cdpr_damping.solvers.bnb`), used when ``solve`` gets no ``work_limit``.
        ``None`` (default): none.
    threads : int or None
        Accepted for interface compatibility; the search is single threaded.
    warmup : bool
        Compile the numba kernels at construction (default True), so that the first
        ``solve`` is not slowed down by JIT compilation.
    """

    block_size: int | None = None
    prox: float | None = None
    prox_frac: float = 1.0
    rank_tol: float = 1e-7
    rtol: float = DEFAULT_RTOL
    atol: float = DEFAULT_ATOL
    max_newton: int = 60
    max_newton_child: int = 10
    newton_tol: float = 1e-9
    exact_line_search: bool = True
    early_branch: bool = True
    early_branch_after: int = 1
    branching: str = "first"
    max_nodes: int | None = None
    two_flip: bool = True
    start_best_first: bool = True
    node_search: int = 2
    block_moves: int = 8
    tail_frac: float = 0.3
    tail_rounds: int = 4
    wide_tail: bool = True
    root_polish: bool = True
    warm_shift: bool = True
    work_limit: float | None = None
    threads: int | None = None
    warmup: bool = True


#: Value each automatic (``None``) option takes in the resolved tuple the kernels receive when
#: the solver has nothing better (``block_size``, ``prox`` and ``work_limit`` are resolved
#: per ``H`` / per call by the solver).
_UNLIMITED_NODES: int = int(np.iinfo(np.int64).max)

# Range checks: option -> (predicate, requirement text).
_RANGES: dict[str, tuple[Any, str]] = {
    "block_size": (lambda v: v >= 1, "a positive integer"),
    "prox": (lambda v: v > 0.0 and math.isfinite(v), "a positive number"),
    "prox_frac": (lambda v: v > 0.0 and math.isfinite(v), "a positive number"),
    "rank_tol": (lambda v: 0.0 <= v < 1.0, "in [0, 1)"),
    "rtol": (lambda v: v >= 0.0, ">= 0"),
    "atol": (lambda v: v >= 0.0, ">= 0"),
    "max_newton": (lambda v: v >= 0, ">= 0"),
    "max_newton_child": (lambda v: v >= 0, ">= 0"),
    "early_branch_after": (lambda v: v >= 0, ">= 0"),
    "newton_tol": (lambda v: v >= 0.0, ">= 0"),
    "branching": (lambda v: v in BRANCHING, f"one of {list(BRANCHING)}"),
    "max_nodes": (lambda v: v >= 0, ">= 0"),
    "node_search": (lambda v: 0 <= v <= 3, "0, 1, 2 or 3"),
    "block_moves": (lambda v: v >= 0, ">= 0"),
    "tail_frac": (lambda v: 0.0 <= v <= 1.0, "in [0, 1]"),
    "tail_rounds": (lambda v: v >= 0, ">= 0"),
    "work_limit": (lambda v: v >= 0.0, ">= 0 (nominal s)"),
    "threads": (lambda v: v >= 1, "a positive integer"),
}


def _kind(name: str) -> type:
    ann = BnBOptions.__annotations__[name]
    text = str(getattr(ann, "__forward_arg__", ann))  # "int | None", ForwardRef or not
    return {"int": int, "float": float, "bool": bool, "str": str}[text.split(" ")[0]]


def _coerce(name: str, value: Any) -> Any:
    kind = _kind(name)
    ok = True
    if kind is bool:
        ok = isinstance(value, bool | np.bool_) or (isinstance(value, numbers.Integral)
                                                   and value in (0, 1))
        value = bool(value) if ok else value
    elif kind is int:
        ok = (isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)
              and math.isfinite(value) and float(value) == int(value))
        value = int(value) if ok else value
    elif kind is float:
        ok = isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_) \
            and not math.isnan(value)
        value = float(value) if ok else value
    else:
        ok = isinstance(value, str)
    if ok and name in _RANGES:
        ok = bool(_RANGES[name][0](value))
    if not ok:
        need = _RANGES[name][1] if name in _RANGES else f"a {kind.__name__}"
        raise ValueError(f"bnb option {name} must be {need}, got {value!r}")
    return value


def make_options(**kwargs: Any) -> BnBOptions:
    """Validated :class:`BnBOptions` from keyword arguments.

    Raises
    ------
    ValueError
        On an unknown option name (the message lists the accepted ones) or a value of the
        wrong type or out of range (the message names the option).
    """
    unknown = sorted(set(kwargs) - set(BnBOptions._fields))
    if unknown:
        raise ValueError(f"solver 'bnb': unknown option(s) {', '.join(unknown)}; "
                         f"accepted: {', '.join(sorted(BnBOptions._fields))}")
    values = {}
    for name, value in kwargs.items():
        if value is None and BnBOptions._field_defaults[name] is None:
            values[name] = None
        else:
            values[name] = _coerce(name, value)
    return BnBOptions(**values)


def resolve(opts: BnBOptions, *, block_size: int, prox: float) -> BnBOptions:
    """The tuple handed to the kernels: every automatic value replaced by a concrete one, and
    ``branching`` by its index in :data:`BRANCHING` (no strings in the kernels: numba would
    compile its unicode operations on the first run, tens of seconds)."""
    return opts._replace(
        block_size=int(block_size), prox=float(prox),
        branching=BRANCHING.index(opts.branching),
        max_nodes=_UNLIMITED_NODES if opts.max_nodes is None else int(opts.max_nodes),
        work_limit=math.inf if opts.work_limit is None else float(opts.work_limit),
        threads=1 if opts.threads is None else int(opts.threads))


class Limits(NamedTuple):
    """When the search stops, and what its operations cost (passed to every kernel).

    Attributes
    ----------
    deadline : float
        ``time.perf_counter()`` value, s, after which the search stops (``inf``: none; the
        clock is then never read for a decision).
    work_limit : float
        Work budget, nominal s (``inf``: none). The work done is the weighted sum of the
        operation counters of :data:`STATS_DTYPE` with the weights below.
    w_tree, w_dual, w_factor, w_heuristic, w_pair, w_calls : float
        Nominal seconds per counted operation of each kind and per kernel call (the
        calibration, :data:`cdpr_damping.solvers.bnb.WORK_WEIGHTS`).
    """

    deadline: float
    work_limit: float
    w_tree: float
    w_dual: float
    w_factor: float
    w_heuristic: float
    w_pair: float
    w_calls: float


#: Statistics record filled by the kernels, one field per statistic (read by name).
#: Results: ``objective`` and ``bound`` (cost units), ``status`` (a code of
#: :data:`~cdpr_damping.solvers.STATUS_CODES`), ``nodes`` (nodes processed),
#: ``newton_iters`` (all nodes), ``rc_fixed`` (variables fixed by reduced costs),
#: ``root_bound`` (cost units), ``root_newton_iters``, ``root_time`` and ``heuristic_time``
#: (s from the start of the search to the end of the root / of the start heuristics),
#: ``work`` (nominal s, the weighted sum below). Operation counters (multiply-add sized
#: steps): ``tree_ops`` (node bookkeeping), ``dual_ops`` (dual evaluations and line
#: searches), ``factor_ops`` (Newton systems), ``heuristic_ops`` (one-flip, pattern and
#: re-timing moves), ``pair_ops`` (two-flip scans), ``calls`` (kernel calls: their fixed
#: cost, e.g. work-array allocation).
#: Internal state: ``last_iter_time`` (s) and ``last_iter_work`` (nominal s) of the last
#: Newton iteration, so that one that would overrun the limits is not started.
STATS_DTYPE = np.dtype([
    ("objective", np.float64), ("bound", np.float64), ("status", np.int64),
    ("nodes", np.int64), ("newton_iters", np.int64), ("rc_fixed", np.int64),
    ("root_bound", np.float64), ("root_newton_iters", np.int64), ("root_time", np.float64),
    ("heuristic_time", np.float64), ("work", np.float64),
    ("tree_ops", np.float64), ("dual_ops", np.float64), ("factor_ops", np.float64),
    ("heuristic_ops", np.float64), ("pair_ops", np.float64), ("calls", np.float64),
    ("last_iter_time", np.float64), ("last_iter_work", np.float64),
])

#: Fields of :data:`STATS_DTYPE` that are search state, not results.
_INTERNAL = ("last_iter_time", "last_iter_work")


def new_stats() -> np.ndarray:
    """A zeroed one-element statistics array (the kernels write into element 0)."""
    return np.zeros(1, dtype=STATS_DTYPE)


#: (position, name) of the fields :func:`stats_dict` returns.
_REPORTED = tuple((i, name) for i, name in enumerate(STATS_DTYPE.names)
                  if name not in _INTERNAL)


def stats_dict(stats: np.ndarray) -> dict[str, float | int]:
    """The statistics of a search as a plain dict (internal state left out): Python ``int``
    for the integer fields, ``float`` for the others."""
    rec = stats[0].item()  # one conversion of the whole record: a tuple of int and float
    return {name: rec[i] for i, name in _REPORTED}
