"""When the search stops: the wall clock and the deterministic work counter.

A search has two limits (:class:`~.options.Limits`): a deadline on ``time.perf_counter()``
and a work budget in nominal seconds. The work done is counted, not timed: every kernel adds
the size of what it did to an operation counter of the statistics record (e.g. ``n`` for a
scan of the ``n`` one-flip moves, ``m^3/6`` for a Cholesky factor of order ``m``), and the
work is the weighted sum of the counters (the weights are the calibration, nominal seconds
per operation). Stopping on work alone makes the search, and so the plan, independent of
the machine's load and of the run. The clock is read only when there is a deadline.
"""

from __future__ import annotations

import time

import numba
import numpy as np
from numba import njit

from .options import ST_TIME, ST_WORK, Limits

__all__ = ["exhausted", "limit_hit", "now", "over", "part_limits", "reading", "work_done"]


@njit(cache=True)
def now() -> float:
    """``time.perf_counter()`` (s), also from compiled code."""
    with numba.objmode(t="float64"):
        t = time.perf_counter()
    return t


@njit(cache=True)
def work_done(lim, st) -> float:
    """Work done so far, nominal s: the operation counters of ``st`` weighted by ``lim``."""
    return (lim.w_tree * st["tree_ops"] + lim.w_dual * st["dual_ops"]
            + lim.w_factor * st["factor_ops"] + lim.w_heuristic * st["heuristic_ops"]
            + lim.w_pair * st["pair_ops"] + lim.w_calls * st["calls"])


@njit(cache=True)
def reading(lim, st):
    """Current ``(time, work)``; the time is 0.0 (not read) when there is no deadline."""
    t = now() if lim.deadline < np.inf else 0.0
    return t, work_done(lim, st)


@njit(cache=True)
def limit_hit(lim, t, w) -> int:
    """The status code of the limit of ``lim`` that the reading ``(t, w)`` passes (the work
    budget first), or -1 when it passes none."""
    if lim.work_limit < np.inf and w > lim.work_limit:
        return ST_WORK
    if lim.deadline < np.inf and t > lim.deadline:
        return ST_TIME
    return -1


@njit(cache=True)
def over(lim, t, w) -> bool:
    """True when the reading ``(t, w)`` passes the deadline or the work budget of ``lim``."""
    return limit_hit(lim, t, w) >= 0


@njit(cache=True)
def exhausted(lim, st) -> bool:
    """True when the work budget is spent or the deadline has passed."""
    if lim.work_limit < np.inf and work_done(lim, st) > lim.work_limit:
        return True
    return lim.deadline < np.inf and now() > lim.deadline


@njit(cache=True)
def part_limits(lim, st, frac):
    """Limits that end once the share ``frac`` of what is left of ``lim`` is spent.

    Each finite limit is moved to ``now + frac * (limit - now)`` (time and work alike); an
    infinite one stays infinite.
    """
    d = lim.deadline
    if d < np.inf:
        t = now()
        d = t + frac * (d - t)
    w = lim.work_limit
    if w < np.inf:
        w0 = work_done(lim, st)
        w = w0 + frac * (w - w0)
    return Limits(d, w, lim.w_tree, lim.w_dual, lim.w_factor, lim.w_heuristic, lim.w_pair,
                  lim.w_calls)
