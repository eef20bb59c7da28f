"""Compiled kernels of the ``bnb`` backend (numba ``@njit(cache=True)``), by concern.

* :mod:`.options`: :class:`BnBOptions` (every option, its default and its type: the one
  definition read by the solver, its error messages and the kernels), the statistics record
  :data:`STATS_DTYPE` and the search limits :class:`Limits`.
* :mod:`.budget`: the clock and the deterministic work counter (when to stop).
* :mod:`.linalg`: small dense loops (no BLAS on the search path).
* :mod:`.dual`: the node bound (the Lagrange dual of the relaxation, maximised by Newton).
* :mod:`.heuristics`: incumbents (local search, pattern, re-timing and tail moves).
* :mod:`.tree`: reduced-cost fixing, branching and children of binary variables.
* :mod:`.semi`: the same, and the coordinate moves, of semi-continuous variables.
* :mod:`.search`: the one depth-first node loop of both (final bound included).

Everything here also runs as plain Python with ``NUMBA_DISABLE_JIT=1`` (slowly). See
:mod:`cdpr_damping.solvers.bnb` for the algorithm.

Editing these kernels: numba's on-disk cache (``cache=True``) is invalidated by a change of
the function's own source file only, not by a change in a callee defined in another module
(the caller keeps the old callee compiled in). After editing a kernel, delete the
``__pycache__`` directories of this package (an installed release is not affected: all its
files are new).
"""
