"""Shared pieces of the binary-QP solver backends: result type, errors, validation.

Every backend solves the same problem,

.. math::

    \\min_{x \\in \\{0, 1\\}^n} \\; J(x) = \\tfrac12 x^\\top H x + f^\\top x,

with ``H`` symmetric positive semidefinite, or, for the backends that accept the options
``lower`` and ``upper`` (``bnb``, ``gurobi``), over semi-continuous variables
``x_i in {0} U [lower_i, upper_i]`` (``0 < lower_i <= upper_i``; an on-time fraction, see
:mod:`cdpr_damping.controllers.mpc`). ``J`` has no constant term (in the MPC the
state-dependent constant ``x0' ... x0`` is left out), so ``J(0) = 0`` and the optimum is
``<= 0``. Objective values are in the cost units of the MPC (dimensionless weights times
squared state deviations).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "BOUND_OPTIONS",
    "DEFAULT_ATOL",
    "DEFAULT_RTOL",
    "MIQPSolver",
    "STATUSES",
    "STATUS_CODES",
    "Solution",
    "SolverNotInstalledError",
    "cheap_plan",
    "objective",
    "objective_semicontinuous",
    "optimality_tolerance",
    "project_semicontinuous",
    "validate_H",
    "validate_bounds",
    "validate_f",
    "validate_time_limit",
    "validate_warm_start",
]

#: Relative optimality tolerance: a plan is certified optimal when
#: ``objective - bound <= DEFAULT_RTOL * max(1, |objective|)`` (see :func:`optimality_tolerance`).
DEFAULT_RTOL: float = 1e-6
#: Absolute floor of the optimality tolerance, in cost units (the ``1`` in ``max(1, |J|)``
#: times :data:`DEFAULT_RTOL`).
DEFAULT_ATOL: float = 1e-6

#: The statuses a :class:`Solution` can carry. New statuses are appended, so that the codes
#: of :data:`STATUS_CODES` never move.
STATUSES: tuple[str, ...] = ("optimal", "time_limit", "node_limit", "error", "work_limit")
#: Numeric code of each status, as logged per step in a run's diagnostics (key ``"status"``):
#: ``optimal`` 0, ``time_limit`` 1, ``node_limit`` 2, ``error`` 3, ``work_limit`` 4. Only 0
#: counts as certified.
STATUS_CODES: dict[str, int] = {name: code for code, name in enumerate(STATUSES)}


def optimality_tolerance(
    obj: float, rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL
) -> float:
    """Allowed gap ``objective - bound`` for a plan to count as optimal.

    Parameters
    ----------
    obj : float
        Objective of the incumbent plan (cost units).
    rtol : float
        Relative tolerance.
    atol : float
        Absolute tolerance (cost units), used when ``|obj| < atol / rtol``.

    Returns
    -------
    float
        ``max(atol, rtol * |obj|)``; with the defaults ``1e-6 * max(1, |obj|)``.
    """
    return max(atol, rtol * abs(obj))


class SolverNotInstalledError(ImportError):
    """A known backend was asked for but its Python package is not installed."""


@dataclass
class Solution:
    """Result of one binary-QP solve.

    Attributes
    ----------
    x : ndarray, shape (n,)
        The best plan found, entries exactly 0.0 or 1.0 (semi-continuous: 0 or in
        ``[lower_i, upper_i]``). Always feasible, also when the solver ran out of time.
    objective : float
        ``J(x) = 1/2 x'Hx + f'x`` recomputed from ``x`` (cost units, no constant term).
    bound : float
        A proven lower bound on the optimal ``J`` (cost units); ``-inf`` when the solver
        proved nothing.
    status : str
        One of :data:`STATUSES`: ``"optimal"`` (certified within the solver's tolerance),
        ``"time_limit"`` (stopped by the wall-clock limit), ``"work_limit"`` (stopped by the
        deterministic work budget), ``"node_limit"``, or ``"error"`` (the plan is then only a
        fallback, e.g. the warm start or zeros).
    solve_time : float
        Wall-clock time of the solve, s.
    nodes : int
        Branch-and-bound nodes processed (0 for solvers that do not report them).
    solver : str
        Name of the backend.
    info : dict
        Backend-specific extras (e.g. raw status codes).
    """

    x: NDArray[np.float64]
    objective: float
    bound: float
    status: str
    solve_time: float
    nodes: int
    solver: str
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def gap(self) -> float:
        """Relative optimality gap ``(objective - bound) / max(1, |objective|)``.

        Dimensionless, ``>= 0`` up to round-off; ``inf`` when no bound is known. The
        denominator has the floor 1 (cost unit) because near equilibrium the optimum is close
        to 0 and a purely relative gap would be meaningless.
        """
        if not math.isfinite(self.bound):
            return float("inf")
        return max(0.0, (self.objective - self.bound) / max(1.0, abs(self.objective)))

    @property
    def certified(self) -> bool:
        """True when the plan is proven optimal (status ``"optimal"``)."""
        return self.status == "optimal"


def objective(H: NDArray[np.float64], f: NDArray[np.float64], x: NDArray[np.float64]) -> float:
    """Return ``1/2 x'Hx + f'x`` (cost units) for a 0/1 plan ``x``.

    Sums the entries of ``H`` and ``f`` selected by ``x`` (no BLAS call: this runs on the
    timed path of every solve, where a multi-threaded BLAS could oversubscribe the CPU).
    """
    idx = (x >= 0.5).ravel().nonzero()[0]  # np.flatnonzero, without its wrappers
    if idx.size == 0:
        return 0.0
    return float(0.5 * _submatrix(H, idx).sum() + f[idx].sum())


def _submatrix(H: NDArray[np.float64], idx: NDArray[np.intp]) -> NDArray[np.float64]:
    """``H[np.ix_(idx, idx)]``, the same C-ordered array (so its sums and products are the
    same to the last bit), built by two ``take`` calls (a third of the time)."""
    return H.take(idx, axis=0).take(idx, axis=1)


def cheap_plan(
    H: NDArray[np.float64],
    f: NDArray[np.float64],
    warm_start: NDArray[np.float64] | None,
    deadline: float,
    reason: str,
) -> Solution:
    """The best plan that costs no setup: zeros or the warm start, improved by 1-flip descent.

    Used when a time limit cannot cover a backend's setup (e.g. the eigen-decomposition of a
    large ``H``). Each move flips the variable that lowers ``J`` most (``(1 - 2 x_i) g_i +
    H_ii / 2`` with ``g = Hx + f``), at most ``2n`` moves, stopping at ``deadline``
    (``time.perf_counter()`` s); numpy only, no BLAS.

    Returns
    -------
    Solution
        Status ``"time_limit"``, bound ``-inf``, ``info["reason"] = reason``; the fields
        ``objective``, ``solve_time`` and ``solver`` are filled in by the caller.
    """
    n = H.shape[0]
    diag = np.diag(H).copy()
    best_x, best_v = np.zeros(n), 0.0
    starts = [np.zeros(n)] + ([warm_start] if warm_start is not None else [])
    moves = 0
    for x0 in starts:
        x = np.where(x0 >= 0.5, 1.0, 0.0)
        idx = np.flatnonzero(x)
        g = f + H[:, idx].sum(axis=1)
        v = objective(H, f, x)
        for _ in range(2 * n):
            if time.perf_counter() > deadline:
                break
            delta = (1.0 - 2.0 * x) * g + 0.5 * diag
            i = int(np.argmin(delta))
            if not delta[i] < -1e-12 * max(1.0, abs(v)):
                break
            g += (1.0 - 2.0 * x[i]) * H[:, i]
            x[i] = 1.0 - x[i]
            v += float(delta[i])
            moves += 1
        if v < best_v:
            best_x, best_v = x, v
    return Solution(x=best_x, objective=best_v, bound=-np.inf, status="time_limit",
                    solve_time=0.0, nodes=0, solver="",
                    info={"reason": reason, "cheap_plan_moves": moves})


def validate_bounds(lower: ArrayLike | None, upper: ArrayLike | None, n: int
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Check the "on" box of semi-continuous variables; ``None`` when both are ``None``.

    Parameters
    ----------
    lower, upper : array_like or float or None
        ``x_i in {0} U [lower_i, upper_i]``; a scalar applies to every variable; a missing
        ``upper`` is 1, a missing ``lower`` equals ``upper``.
    n : int
        Number of variables.

    Returns
    -------
    (lower, upper) : tuple of ndarray, shape (n,), or None

    Raises
    ------
    ValueError
        Unless ``0 < lower <= upper < inf`` everywhere.
    """
    if lower is None and upper is None:
        return None
    hi = np.broadcast_to(np.asarray(1.0 if upper is None else upper, dtype=np.float64),
                         (n,)).copy()
    lo = hi.copy() if lower is None else np.broadcast_to(
        np.asarray(lower, dtype=np.float64), (n,)).copy()
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("lower and upper must be finite")
    if np.any(lo <= 0.0) or np.any(hi < lo):
        raise ValueError("semi-continuous bounds need 0 < lower <= upper, got lower "
                         f"{lo.min():.6g}..{lo.max():.6g}, upper {hi.min():.6g}..{hi.max():.6g}")
    return lo, hi


def project_semicontinuous(x: ArrayLike, lower: NDArray[np.float64],
                           upper: NDArray[np.float64]) -> NDArray[np.float64]:
    """The feasible plan nearest on/off: ``x_i < lower_i / 2`` becomes 0, the rest is clipped
    to ``[lower_i, upper_i]``.

    Parameters
    ----------
    x : array_like, shape (n,)
    lower, upper : ndarray, shape (n,)

    Returns
    -------
    ndarray
    """
    x = np.asarray(x, dtype=np.float64)
    # np.clip(x, lower, upper), without its Python-level argument handling
    return np.where(x < 0.5 * lower, 0.0, np.minimum(np.maximum(x, lower), upper))


def objective_semicontinuous(H: NDArray[np.float64], f: NDArray[np.float64],
                             x: NDArray[np.float64],
                             on_cost: NDArray[np.float64] | None = None) -> float:
    """``1/2 x'Hx + f'x + sum_{x_i != 0} on_cost_i`` (cost units) for any plan ``x``."""
    idx = x.ravel().nonzero()[0]
    if idx.size == 0:
        return 0.0
    xi = x[idx]
    extra = 0.0 if on_cost is None else float(on_cost[idx].sum())
    return float(0.5 * xi @ (_submatrix(H, idx) @ xi) + f[idx] @ xi) + extra


def validate_H(H: ArrayLike, *, sym_tol: float = 1e-9) -> NDArray[np.float64]:
    """Check and return ``H`` as a C-contiguous float64 symmetric matrix.

    Raises
    ------
    ValueError
        If ``H`` is not a finite square symmetric 2-D array (relative asymmetry above
        ``sym_tol``). Tiny asymmetry is removed by symmetrising.
    """
    H = np.asarray(H, dtype=np.float64)
    if H.ndim != 2 or H.shape[0] != H.shape[1]:
        raise ValueError(f"H must be a square 2-D array, got shape {H.shape}")
    if H.shape[0] == 0:
        raise ValueError("H must have at least one row and column")
    if not np.all(np.isfinite(H)):
        raise ValueError("H contains non-finite entries (nan or inf)")
    scale = max(1.0, float(np.max(np.abs(H))))
    asym = float(np.max(np.abs(H - H.T)))
    if asym > sym_tol * scale:
        raise ValueError(f"H must be symmetric: max |H - H'| = {asym:.3g}")
    return np.ascontiguousarray(0.5 * (H + H.T))


def validate_f(f: ArrayLike, n: int) -> NDArray[np.float64]:
    """Check and return the linear term ``f`` as a float64 vector of length ``n``.

    Raises
    ------
    ValueError
        On wrong shape or non-finite entries.
    """
    f = np.asarray(f, dtype=np.float64)
    if f.ndim == 2 and 1 in f.shape:
        f = f.reshape(-1)
    if f.shape != (n,):
        raise ValueError(f"f must have shape ({n},) to match H, got {f.shape}")
    if not np.isfinite(f).all():
        raise ValueError("f contains non-finite entries (nan or inf)")
    return np.ascontiguousarray(f)


def validate_warm_start(x0: ArrayLike | None, n: int, binary: bool = True
                        ) -> NDArray[np.float64] | None:
    """Check a warm start and round it to a binary vector (entries >= 0.5 become 1; with
    ``binary=False`` it is returned as float64 values, unrounded).

    Raises
    ------
    ValueError
        On wrong shape or non-finite entries.
    """
    if x0 is None:
        return None
    x0 = np.asarray(x0, dtype=np.float64).reshape(-1)
    if x0.shape != (n,):
        raise ValueError(f"warm_start must have shape ({n},), got {x0.shape}")
    if not np.isfinite(x0).all():
        raise ValueError("warm_start contains non-finite entries")
    if not binary:
        return x0.copy()
    return (x0 >= 0.5).astype(np.float64)


def validate_time_limit(time_limit: float | None, name: str = "time_limit") -> float | None:
    """Check a time limit (s): ``None`` or ``inf`` (no limit) or a positive finite number.

    Raises
    ------
    ValueError
        On a non-numeric, non-positive or nan value (the message names ``name``).
    """
    if time_limit is None:
        return None
    try:
        t = float(time_limit)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number of seconds, "
                         f"got {time_limit!r}") from None
    if not np.isfinite(t) or t <= 0.0:
        if t == float("inf"):
            return None
        raise ValueError(f"{name} must be a positive number of seconds, got {time_limit!r}")
    return t


#: The options that make the variables semi-continuous (see :func:`validate_bounds`).
BOUND_OPTIONS: frozenset[str] = frozenset({"lower", "upper", "on_cost"})


class MIQPSolver:
    """Base class of a reusable solver for a fixed ``H``.

    Subclasses precompute everything that depends on ``H`` in ``__init__`` and implement
    :meth:`_solve`. :meth:`solve` validates inputs, times the call and recomputes the
    objective from the returned plan.

    Parameters
    ----------
    H : array_like, shape (n, n)
        Symmetric positive semidefinite Hessian (cost units).
    lower, upper : array_like or float, optional
        Semi-continuous variables ``x_i in {0} U [lower_i, upper_i]`` (dimensionless;
        :func:`validate_bounds`), for backends with :attr:`SEMICONTINUOUS`; default binary.
    on_cost : array_like or float, optional
        With ``lower``/``upper``: a fixed charge ``on_cost_i >= 0`` (cost units) paid when
        ``x_i != 0``, added to ``J`` (e.g. a switching penalty per pulse). Default none.
    **options
        Backend options; see each backend.
    """

    name: str = "base"

    #: Structure hints every backend accepts and may ignore.
    HINTS: frozenset[str] = frozenset({"block_size", "threads"})
    #: True for backends that accept semi-continuous variables (:data:`BOUND_OPTIONS`).
    SEMICONTINUOUS: bool = False

    #: Model of the construction time (s) for a Hessian of order ``n``:
    #: ``rate * n ** SETUP_POWER``, the rate being the smallest of the last constructions
    #: timed by :func:`~cdpr_damping.solvers.make_solver` (:attr:`SETUP_RATE` before any):
    #: the cost of the computation itself, which a loaded machine only stretches, as it
    #: stretches the search.
    SETUP_POWER: float = 2.0
    SETUP_RATE: float = 1e-8

    @classmethod
    def setup_estimate(cls, n: int, options: dict[str, Any]) -> float:
        """Predicted construction time for order ``n``, s (no cache counted).

        Parameters
        ----------
        n : int
            Order of H.
        options : dict
            Backend options.

        Returns
        -------
        float
        """
        obs = cls.__dict__.get("_setup_rates")
        rate = float(min(obs)) if obs else cls.SETUP_RATE
        return rate * float(n) ** cls.SETUP_POWER

    @classmethod
    def record_setup(cls, n: int, seconds: float) -> None:
        """Add a measured construction to the setup-time model (the last 9 are kept).

        Parameters
        ----------
        n : int
            Order of H.
        seconds : float
            Measured construction time, s.
        """
        if n > 0 and seconds > 0.0:
            if "_setup_rates" not in cls.__dict__:
                cls._setup_rates = []
            cls._setup_rates.append(seconds / float(n) ** cls.SETUP_POWER)
            del cls._setup_rates[:-9]

    @classmethod
    def setup_blocker(cls, n: int, options: dict[str, Any]) -> str | None:
        """Why the backend cannot be set up right now within a time limit, if anything
        besides its setup time forbids it (e.g. kernels not compiled yet).

        Parameters
        ----------
        n : int
            Order of H.
        options : dict
            Backend options.

        Returns
        -------
        str or None
            The reason, or ``None``.
        """
        return None

    @classmethod
    def accepted_options(cls) -> frozenset[str]:
        """Names of the options the backend accepts (its constructor's keywords and
        :attr:`HINTS`).

        Returns
        -------
        frozenset of str
        """
        import inspect

        own = [p for p in inspect.signature(cls.__init__).parameters
               if p not in ("self", "H", "options")]
        return frozenset(own) | cls.HINTS

    def __init__(self, H: ArrayLike, lower: ArrayLike | None = None,
                 upper: ArrayLike | None = None, on_cost: ArrayLike | None = None,
                 **options: Any) -> None:
        unknown = sorted(set(options) - self.accepted_options())
        if unknown:  # a misspelt option must not be silently ignored
            raise ValueError(f"solver {self.name!r}: unknown option(s) {', '.join(unknown)}; "
                             f"accepted: {', '.join(sorted(self.accepted_options()))}")
        self.H = validate_H(H)
        self.n = self.H.shape[0]
        self.options = dict(options)
        bounds = validate_bounds(lower, upper, self.n)
        if bounds is not None and not self.SEMICONTINUOUS:
            raise ValueError(f"solver {self.name!r} does not handle semi-continuous variables "
                             "(options lower/upper); use 'bnb' or 'gurobi'")
        #: The "on" box ``(lower, upper)`` of semi-continuous variables, None when binary.
        self.bounds = bounds
        #: Fixed charge of each nonzero variable (cost units), None when there is none.
        self.on_cost = None
        if on_cost is not None:
            if bounds is None:
                raise ValueError("on_cost needs semi-continuous variables (lower/upper)")
            oc = np.broadcast_to(np.asarray(on_cost, dtype=np.float64), (self.n,)).copy()
            if not np.all(np.isfinite(oc)) or np.any(oc < 0.0):
                raise ValueError("on_cost must be finite and >= 0")
            self.on_cost = oc if np.any(oc) else None

    def solve(
        self,
        f: ArrayLike,
        time_limit: float | None = None,
        warm_start: ArrayLike | None = None,
        work_limit: float | None = None,
    ) -> Solution:
        """Minimise ``1/2 x'Hx + f'x`` over binary ``x``.

        Parameters
        ----------
        f : array_like, shape (n,)
            Linear term (cost units).
        time_limit : float, optional
            Wall-clock budget, s. ``None``: no limit.
        warm_start : array_like, shape (n,), optional
            A candidate plan (rounded to binary) used as first incumbent / MIP start.
        work_limit : float, optional
            Deterministic work budget, nominal s (``None``: none): the solver stops after the
            work it does in that time on the calibration machine, whatever the load, so that
            the plan is the same on every run. How each backend maps it is documented on the
            backend (``bnb``: counted work; ``gurobi``: its ``WorkLimit``).

        Returns
        -------
        Solution
        """
        t0 = time.perf_counter()
        f = validate_f(f, self.n)
        tl = validate_time_limit(time_limit)
        wl = validate_time_limit(work_limit, "work_limit")
        if self.bounds is None:
            ws = validate_warm_start(warm_start, self.n)
        else:
            ws = validate_warm_start(warm_start, self.n, binary=False)
            ws = None if ws is None else project_semicontinuous(ws, *self.bounds)
        sol = self._solve(f, tl, ws, t0, wl)
        if self.bounds is None:
            x = np.where(np.asarray(sol.x, dtype=np.float64) >= 0.5, 1.0, 0.0)
            sol.objective = objective(self.H, f, x)
        else:
            x = project_semicontinuous(sol.x, *self.bounds)
            sol.objective = objective_semicontinuous(self.H, f, x, self.on_cost)
        sol.x = x
        sol.bound = float(min(sol.bound, sol.objective)) if np.isfinite(sol.bound) else sol.bound
        sol.solve_time = time.perf_counter() - t0
        sol.solver = self.name
        return sol

    def _solve(
        self,
        f: NDArray[np.float64],
        time_limit: float | None,
        warm_start: NDArray[np.float64] | None,
        t0: float,
        work_limit: float | None = None,
    ) -> Solution:
        raise NotImplementedError

    def reset(self) -> None:
        """Forget any state kept between calls (no-op for stateless backends)."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n={self.n}, options={self.options})"
