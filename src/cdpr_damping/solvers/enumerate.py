"""Brute-force enumeration of all ``2^n`` binary plans (exact; the test oracle).

Only for small problems (``n <= 20``). The enumeration is vectorised in chunks: the plans
of one chunk are the rows of a 0/1 matrix ``X`` and their costs are
``1/2 rowsum((X H) * X) + X f``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._common import MIQPSolver, Solution

__all__ = ["EnumerateSolver", "MAX_N"]

#: Largest problem size the enumerator accepts (2^20 ~ 1e6 plans).
MAX_N: int = 20


class EnumerateSolver(MIQPSolver):
    """Exact solver that evaluates every binary plan.

    Parameters
    ----------
    H : array_like, shape (n, n)
        Symmetric Hessian, ``n <= 20``.
    chunk : int, optional
        Plans evaluated per vectorised chunk (default 65536).
    **options
        The structure hints ``block_size`` and ``threads``
        (:attr:`~cdpr_damping.solvers.MIQPSolver.HINTS`), accepted for interface
        compatibility and unused; :class:`~cdpr_damping.solvers.MIQPSolver` refuses any
        other name.

    Raises
    ------
    ValueError
        If ``n > 20``, or an option other than ``block_size`` and ``threads`` is given.

    Notes
    -----
    The time limit and the work limit are ignored (the run time is bounded by ``2^20``
    evaluations, well under a second; the result is deterministic anyway). Ties are broken
    towards the plan with the smallest integer code
    ``sum_i x_i 2^i``.
    """

    name = "enumerate"

    def __init__(self, H: ArrayLike, chunk: int = 65536, **options: Any) -> None:
        super().__init__(H, **options)
        if self.n > MAX_N:
            raise ValueError(
                f"the 'enumerate' solver is limited to n <= {MAX_N} variables, got n = {self.n}; "
                "use 'bnb' or 'gurobi' for larger problems"
            )
        self.chunk = int(chunk)
        self._bits = (1 << np.arange(self.n, dtype=np.int64))

    def _solve(
        self,
        f: NDArray[np.float64],
        time_limit: float | None,
        warm_start: NDArray[np.float64] | None,
        t0: float,
        work_limit: float | None = None,
    ) -> Solution:
        n = self.n
        total = 1 << n
        best_val = np.inf
        best_code = 0
        for start in range(0, total, self.chunk):
            codes = np.arange(start, min(total, start + self.chunk), dtype=np.int64)
            X = ((codes[:, None] & self._bits[None, :]) != 0).astype(np.float64)
            vals = 0.5 * np.einsum("ij,ij->i", X @ self.H, X) + X @ f
            i = int(np.argmin(vals))
            if vals[i] < best_val:
                best_val = float(vals[i])
                best_code = int(codes[i])
        x = ((best_code & self._bits) != 0).astype(np.float64)
        return Solution(x=x, objective=best_val, bound=best_val, status="optimal",
                        solve_time=0.0, nodes=total, solver=self.name)
