"""Binary quadratic programming for the thruster MPC: ``min 1/2 x'Hx + f'x, x in {0,1}^n``.

One module per backend (``bnb``, ``enumerate``, ``gurobi``, ``daqp``), a lazy registry (a
backend's module, and so its dependency, is imported the first time it is asked for;
:data:`available_solvers` tries them all), and two entry points:

* :func:`make_solver` builds a reusable solver for a fixed ``H`` (everything depending on
  ``H`` is precomputed once); its ``.solve(f, time_limit=None, warm_start=None)`` is what
  the MPC controller calls every sample.
* :func:`solve_miqp` is the one-off convenience wrapper.

Backends
--------
``"bnb"`` (default)
    The package's exact branch and bound (numba compiled), anytime and deadline-safe.
``"enumerate"``
    Brute force over all ``2^n`` plans, ``n <= 20`` (test oracle).
``"gurobi"``
    Gurobi via ``gurobipy`` (``pip install "cdpr-damping[gurobi]"``).
``"daqp"``
    DAQP's branch and bound (``pip install "cdpr-damping[daqp]"``).

Optimality tolerance: a plan is ``"optimal"`` when ``objective - bound <=
1e-6 * max(1, |objective|)`` (cost units; ``J`` has no constant term, ``J(0) = 0``).

Examples
--------
>>> import numpy as np
>>> from cdpr_damping.solvers import make_solver
>>> H = np.array([[2.0, 1.0], [1.0, 2.0]]); f = np.array([-1.5, -1.0])
>>> sol = make_solver("bnb", H).solve(f)
>>> sol.x, sol.status
(array([1., 0.]), 'optimal')
"""

from __future__ import annotations

import importlib
import time
import zlib
from collections import OrderedDict
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ._common import (
    DEFAULT_ATOL,
    DEFAULT_RTOL,
    STATUS_CODES,
    STATUSES,
    MIQPSolver,
    Solution,
    SolverNotInstalledError,
    cheap_plan,
    optimality_tolerance,
    validate_f,
    validate_H,
    validate_time_limit,
    validate_warm_start,
)

__all__ = [
    "DEFAULT_ATOL",
    "DEFAULT_RTOL",
    "MIQPSolver",
    "STATUSES",
    "STATUS_CODES",
    "Solution",
    "SolverNotInstalledError",
    "available_solvers",
    "clear_cache",
    "known_solvers",
    "make_solver",
    "optimality_tolerance",
    "prepare",
    "solve_miqp",
    "warmup",
]

#: Every backend the package knows: name -> (module, class name, install hint or None).
_KNOWN: dict[str, tuple[str, str, str | None]] = {
    "bnb": ("bnb", "BnBSolver", None),
    "enumerate": ("enumerate", "EnumerateSolver", None),
    "gurobi": ("gurobi", "GurobiSolver",
               'pip install "cdpr-damping[gurobi]"  (or: pip install gurobipy)'),
    "daqp": ("daqp", "DaqpSolver", 'pip install "cdpr-damping[daqp]"  (or: pip install daqp)'),
}

#: Backends imported so far: name -> solver class.
_REGISTRY: dict[str, type[MIQPSolver]] = {}
#: Why a known backend failed to import: name -> error text.
_IMPORT_ERRORS: dict[str, str] = {}

#: Names of the known backends, default first.
known_solvers: list[str] = list(_KNOWN)


def _load(name: str) -> type[MIQPSolver] | None:
    """Import backend ``name`` once (its class, or None when its dependency is missing)."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    if name in _IMPORT_ERRORS:
        return None
    mod, cls, _hint = _KNOWN[name]
    try:
        module = importlib.import_module(f"{__name__}.{mod}")
    except ImportError as exc:
        _IMPORT_ERRORS[name] = f"{type(exc).__name__}: {exc}"
        return None
    _REGISTRY[name] = getattr(module, cls)
    return _REGISTRY[name]


def __getattr__(attr: str) -> Any:
    # ``available_solvers`` is computed on first use: it imports every backend.
    if attr == "available_solvers":
        return [name for name in _KNOWN if _load(name) is not None]
    raise AttributeError(f"module {__name__!r} has no attribute {attr!r}")


def _solver_class(name: str) -> type[MIQPSolver]:
    if not isinstance(name, str) or name not in _KNOWN:
        installed = [n for n in _KNOWN if _load(n) is not None]
        raise ValueError(
            f"unknown solver {name!r}; known solvers: {', '.join(known_solvers)} "
            f"(installed: {', '.join(installed) or 'none'})"
        )
    cls = _load(name)
    if cls is None:
        hint = _KNOWN[name][2]
        why = _IMPORT_ERRORS.get(name, "not installed")
        raise SolverNotInstalledError(
            f"solver {name!r} is not available ({why}); install it with: {hint}"
        )
    return cls


def make_solver(name: str = "bnb", H: ArrayLike | None = None, **options: Any) -> MIQPSolver:
    """Build a reusable solver for a fixed Hessian.

    Parameters
    ----------
    name : str
        Backend name, one of :data:`known_solvers` (default ``"bnb"``).
    H : array_like, shape (n, n)
        Symmetric positive semidefinite Hessian (cost units).
    **options
        Backend options, e.g. ``block_size`` (thrusters per time step; variables are ordered
        time-step-major) and ``threads`` (Gurobi). See the backend classes.

    Returns
    -------
    MIQPSolver
        Object with ``.solve(f, time_limit=None, warm_start=None, work_limit=None) ->
        Solution`` and ``.reset()``.

    Raises
    ------
    ValueError
        Unknown solver name or option, or invalid ``H``.
    SolverNotInstalledError
        Known backend whose package is missing (message carries the pip command).

    Notes
    -----
    The construction (the setup for ``H``) is not timed by any limit: build the solver once,
    outside the control loop. Its duration updates the backend's setup-time model used by
    :func:`solve_miqp`.
    """
    cls = _solver_class(name)
    if H is None:
        raise ValueError("make_solver needs the Hessian H")
    t0 = time.perf_counter()
    solver = cls(H, **options)
    # a backend that measures its own setup (bnb: without the one-off kernel warm-up) says so
    cls.record_setup(solver.n, getattr(solver, "setup_seconds", time.perf_counter() - t0))
    return solver


#: Solvers built by :func:`solve_miqp`, by (backend, options, H contents); most recent last.
_ONE_SHOT: OrderedDict[tuple, MIQPSolver] = OrderedDict()
#: How many per-H setups :func:`solve_miqp` keeps.
ONE_SHOT_CACHE_SIZE: int = 8


def _one_shot_key(name: str, H: np.ndarray, options: dict[str, Any]) -> tuple:
    return (name, H.shape[0], zlib.crc32(H.view(np.uint8)), repr(sorted(options.items())))


def _cached_solver(key: tuple, H: np.ndarray) -> MIQPSolver | None:
    solver = _ONE_SHOT.get(key)
    if solver is not None and np.array_equal(solver.H, H):  # contents, not just the checksum
        _ONE_SHOT.move_to_end(key)
        return solver
    return None


def clear_cache() -> None:
    """Forget the per-H setups kept by :func:`solve_miqp`."""
    _ONE_SHOT.clear()


def solve_miqp(
    H: ArrayLike,
    f: ArrayLike,
    solver: str = "bnb",
    time_limit: float | None = None,
    warm_start: ArrayLike | None = None,
    work_limit: float | None = None,
    **options: Any,
) -> Solution:
    """Solve ``min 1/2 x'Hx + f'x`` over ``x in {0,1}^n`` once.

    Parameters
    ----------
    H : array_like, shape (n, n)
        Symmetric positive semidefinite Hessian (cost units).
    f : array_like, shape (n,)
        Linear term (cost units).
    solver : str
        Backend name (default ``"bnb"``).
    time_limit : float, optional
        Wall-clock budget of the **whole call**, s (``None``: none), setup for ``H``
        included. When the setup cannot fit in it (e.g. the eigen-decomposition of a large
        ``H``, or bnb's compiled kernels not loaded yet in this process: call
        :func:`warmup` at start-up), the call returns at once the best plan that needs no
        setup (zeros or the warm start, improved by 1-flip descent) with status
        ``"time_limit"`` and ``info["reason"]``. On expiry the best plan so far is returned
        with status ``"time_limit"``.
    warm_start : array_like, shape (n,), optional
        Candidate plan used as first incumbent.
    work_limit : float, optional
        Deterministic work budget, nominal s (see :meth:`MIQPSolver.solve`); not counting
        the setup.
    **options
        Backend options (see :func:`make_solver`). For MPC problems pass ``block_size``, the
        number of thrusters per time step (variables ordered time-step-major): ``bnb``'s
        branching order, pattern moves and shifted plans work per time step. When it is
        missing, ``bnb`` infers it from the time-step structure of ``H``
        (:func:`cdpr_damping.solvers.bnb.infer_block_size`) and warns when it finds none in
        a large problem.

    Returns
    -------
    Solution
        ``solve_time`` is the wall time of the whole call; ``info["setup_time"]`` the part
        spent building the solver for ``H`` (0 when it came from the cache).

    Notes
    -----
    The setup for ``H`` is kept (up to :data:`ONE_SHOT_CACHE_SIZE` matrices, keyed on the
    contents of ``H``, the backend and the options), so repeated calls with the same ``H``
    pay it once; each call starts from a reset solver (no state from the previous call).
    The setup runs with single-threaded BLAS. For a control loop, build the solver once
    with :func:`make_solver` instead.
    """
    t_entry = time.perf_counter()
    cls = _solver_class(solver)
    tl = validate_time_limit(time_limit)
    Hv = validate_H(H)
    n = Hv.shape[0]
    key = _one_shot_key(solver, Hv, options)
    s = _cached_solver(key, Hv)
    setup_time = 0.0
    if s is None:
        reason = None
        if tl is not None:
            reason = cls.setup_blocker(n, options)
            remaining = tl - (time.perf_counter() - t_entry)
            if reason is None and cls.setup_estimate(n, options) > 0.5 * remaining:
                reason = (f"the setup of solver {solver!r} for this H (n = {n}, about "
                          f"{1e3 * cls.setup_estimate(n, options):.2g} ms) does not fit in "
                          f"time_limit = {1e3 * tl:.3g} ms; prepare it once with "
                          "cdpr_damping.solvers.prepare(H, ...) or use make_solver()")
        if reason is not None:
            fv = validate_f(f, n)
            ws = validate_warm_start(warm_start, n)
            sol = cheap_plan(Hv, fv, ws, t_entry + 0.8 * tl, reason)
            sol.solver = solver
            sol.solve_time = time.perf_counter() - t_entry
            sol.info["setup_time"] = 0.0
            return sol
        t_setup = time.perf_counter()
        prepare(Hv, solver, **options)
        s = _ONE_SHOT[key]
        setup_time = time.perf_counter() - t_setup
    s.reset()
    remaining = None
    if tl is not None:
        remaining = tl - (time.perf_counter() - t_entry)
        if remaining <= 1e-4:
            fv = validate_f(f, n)
            sol = cheap_plan(Hv, fv, validate_warm_start(warm_start, n),
                             t_entry + tl, "no time left after the setup")
            sol.solver = solver
            sol.solve_time = time.perf_counter() - t_entry
            sol.info["setup_time"] = setup_time
            return sol
    sol = s.solve(f, time_limit=remaining, warm_start=warm_start, work_limit=work_limit)
    sol.solve_time = time.perf_counter() - t_entry
    sol.info["setup_time"] = setup_time
    return sol


def prepare(H: ArrayLike, solver: str = "bnb", **options: Any) -> None:
    """Do the setup of :func:`solve_miqp` for ``H`` now, untimed, and keep it (the cache is
    keyed on the contents of ``H``, the backend and the options), so that later calls with
    a time limit do not pay it, however short the limit.

    Parameters
    ----------
    H : array_like, shape (n, n)
        Symmetric PSD Hessian.
    solver : str
        Backend name.
    **options
        Backend options (as for :func:`make_solver`).
    """
    Hv = validate_H(H)
    key = _one_shot_key(solver, Hv, options)
    if _cached_solver(key, Hv) is None:
        _ONE_SHOT[key] = make_solver(solver, Hv, **options)
        while len(_ONE_SHOT) > ONE_SHOT_CACHE_SIZE:
            _ONE_SHOT.popitem(last=False)


def warmup() -> None:
    """Load (or compile) bnb's numba kernels now, e.g. at the start-up of a control program,
    so that no later call pays for it (a first ``make_solver("bnb", ...)`` does the same)."""
    from .bnb import _warmup

    _warmup()
