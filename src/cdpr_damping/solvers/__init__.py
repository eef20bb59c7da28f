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
from typing import Any

from numpy.typing import ArrayLike

from ._common import (
    DEFAULT_ATOL,
    DEFAULT_RTOL,
    STATUS_CODES,
    STATUSES,
    MIQPSolver,
    Solution,
    SolverNotInstalledError,
    optimality_tolerance,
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
    "known_solvers",
    "make_solver",
    "optimality_tolerance",
    "solve_miqp",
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
        Object with ``.solve(f, time_limit=None, warm_start=None) -> Solution`` and
        ``.reset()``.

    Raises
    ------
    ValueError
        Unknown solver name, or invalid ``H``.
    SolverNotInstalledError
        Known backend whose package is missing (message carries the pip command).
    """
    cls = _solver_class(name)
    if H is None:
        raise ValueError("make_solver needs the Hessian H")
    return cls(H, **options)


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
        Wall-clock budget, s (``None``: none). On expiry the best plan so far is returned
        with status ``"time_limit"``.
    warm_start : array_like, shape (n,), optional
        Candidate plan used as first incumbent.
    **options
        Backend options (see :func:`make_solver`).

    Returns
    -------
    Solution
    """
    return make_solver(solver, H, **options).solve(f, time_limit=time_limit,
                                                   warm_start=warm_start,
                                                   work_limit=work_limit)
