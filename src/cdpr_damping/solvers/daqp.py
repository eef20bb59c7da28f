"""DAQP backend: DAQP's own branch and bound over binary-flagged bounds.

Install with ``pip install "cdpr-damping[daqp]"`` (or ``pip install daqp``).

The problem is passed as simple bounds ``0 <= x <= 1`` (no general constraints) whose
``sense`` flag is 16 (binary: one of the two bounds must hold with equality), which makes
DAQP run its built-in branch and bound with the dual active-set QP solver on the nodes.
"""

from __future__ import annotations

import time
from typing import Any

import daqp as _daqp  # noqa: E402  (import error => backend not registered)
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._common import MIQPSolver, Solution, objective

__all__ = ["DaqpSolver"]

_BINARY = 16  # DAQP sense flag for a binary constraint

#: DAQP exit flags (``DAQP_EXIT_*`` in the C sources) mapped to :class:`Solution` statuses.
_STATUS = {
    1: "optimal",        # DAQP_EXIT_OPTIMAL
    2: "optimal",        # DAQP_EXIT_SOFT_OPTIMAL
    -4: "node_limit",    # DAQP_EXIT_ITERLIMIT
    -7: "time_limit",    # DAQP_EXIT_TIMELIMIT (no incumbent)
}
#: Exit flag of DAQP's branch and bound (0.11) stopped by its time limit *with* an incumbent:
#: the returned plan is that (binary, feasible) incumbent; not a proof of optimality.
_FLAG_LIMIT_WITH_INCUMBENT = 5


class DaqpSolver(MIQPSolver):
    """DAQP mixed-integer QP solver for a fixed ``H``.

    Parameters
    ----------
    H : array_like, shape (n, n)
        Symmetric PSD Hessian. DAQP wants it positive definite: a singular ``H`` is shifted
        to ``H + delta I`` with the linear term ``f - delta/2``, the same objective on every
        binary plan (``x_i^2 = x_i``).
    settings : dict, optional
        Extra DAQP settings passed as keywords to ``daqp.solve`` (e.g. ``iter_limit``).
    block_size, threads : int, optional
        Accepted for interface compatibility; unused (DAQP is single threaded).
    **options
        Passed on to :class:`~cdpr_damping.solvers.MIQPSolver`, which raises ``ValueError``
        for a name the backend does not accept (a misspelt option is never ignored); every
        option of this backend is a named argument above, so any keyword here is an error.

    Notes
    -----
    The time limit is passed as DAQP's ``time_limit`` setting (s); DAQP checks it inside its
    branch and bound every 32 nodes and inside its QP iterations. DAQP does not return a
    proven lower bound when it stops early, so ``bound`` is ``-inf`` then; on a time limit
    the returned plan is the best of DAQP's iterate (if binary), the warm start and zeros
    (DAQP's MIQP has no MIP-start input). The limit passed to DAQP is what is left of
    ``time_limit`` after the call's own overhead.
    Exit flags: 1, 2 -> ``"optimal"``; -7, and 5 (the limit reached with an incumbent) ->
    ``"time_limit"``; -4 -> ``"node_limit"``; others -> ``"error"``.

    ``work_limit`` is not supported: DAQP has no deterministic limit over its whole branch
    and bound (its ``iter_limit`` bounds each node's QP), so ``solve(..., work_limit=...)``
    raises ``ValueError`` rather than silently running on the clock.
    """

    name = "daqp"

    def __init__(
        self,
        H: ArrayLike,
        settings: dict[str, Any] | None = None,
        block_size: int | None = None,
        threads: int | None = None,
        **options: Any,
    ) -> None:
        super().__init__(H, **options)
        n = self.n
        # DAQP needs a positive definite H. On binary x, x_i^2 = x_i, so H + delta I with the
        # linear term f - delta/2 is the same problem (same objective on every plan):
        # singular Hessians (e.g. low rank) are shifted by delta.
        ev = np.linalg.eigvalsh(self.H)
        scale = max(1.0, float(ev[-1]))
        self._delta = 0.0
        if ev[0] < 1e-6 * scale:
            self._delta = float(1e-6 * scale - ev[0] + 1e-3 * max(1e-12, np.mean(np.diag(self.H))))
        self._Hd = self.H + self._delta * np.eye(n)
        self._A = np.zeros((0, n), dtype=np.float64)
        self._bu = np.ones(n, dtype=np.float64)
        self._bl = np.zeros(n, dtype=np.float64)
        self._sense = np.full(n, _BINARY, dtype=np.int32)
        self._settings = dict(settings or {})

    def _solve(
        self,
        f: NDArray[np.float64],
        time_limit: float | None,
        warm_start: NDArray[np.float64] | None,
        t0: float,
        work_limit: float | None = None,
    ) -> Solution:
        if work_limit is not None:
            raise ValueError("solver 'daqp' has no deterministic work limit (its iter_limit "
                             "bounds each node's QP, not the branch and bound); use "
                             "time_limit, or the 'bnb' or 'gurobi' backend for work_limit")
        kw = dict(self._settings)
        if time_limit is not None:  # what is left of the call's limit (0 would mean none)
            kw["time_limit"] = max(1e-5, float(time_limit) - (time.perf_counter() - t0)
                                   - min(2e-4, 0.05 * time_limit))
        x, fval, flag, info = _daqp.solve(self._Hd, f - 0.5 * self._delta, self._A,
                                          self._bu.copy(), self._bl.copy(),
                                          self._sense.copy(), **kw)
        flag = int(flag)
        status = _STATUS.get(flag, "error")
        if flag == _FLAG_LIMIT_WITH_INCUMBENT and time_limit is not None:
            status = "time_limit"
        x = np.asarray(x, dtype=np.float64)
        binary = x.shape == (self.n,) and bool(np.all(np.isfinite(x))) and bool(
            np.all(np.minimum(np.abs(x), np.abs(x - 1.0)) <= 1e-6))
        if status == "optimal" and binary:
            bound = float(fval)
        else:
            bound = -np.inf
            if status == "optimal":
                status = "error"
            if not binary:
                x = np.zeros(self.n)
            # DAQP has no MIP start: the warm start (or zeros) is kept when it is better
            for cand in (warm_start, np.zeros(self.n)):
                if cand is not None and objective(self.H, f, cand) < objective(self.H, f, x):
                    x = cand.copy()
        return Solution(x=x, objective=np.nan, bound=bound, status=status, solve_time=0.0,
                        nodes=int(info.get("nodes", 0)), solver=self.name,
                        info={"exitflag": flag,
                              "daqp_solve_time": float(info.get("solve_time", 0.0))})
