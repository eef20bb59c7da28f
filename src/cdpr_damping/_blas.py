"""One BLAS thread for the package's numerical work (``threadpoolctl``).

Every matrix of the package is small (tens to a few hundred rows). A multi-threaded BLAS
(OpenBLAS, numpy's and scipy's wheels) splits such products across threads for no gain, and
its threads spin between calls: with two campaign workers on two cores each worker's second
BLAS thread takes a core from the other. The thread count also changes the last bits of a
product, and the MPC's branch and bound can turn such a bit into another plan: a campaign's
rows would then depend on where they ran (a Dask worker starts with one BLAS thread, a pool
worker with one per core).

Measured on a 2-core machine (2026-12-24): a 6-case real-robot campaign on two pool workers,
104 s with OpenBLAS's default two threads, 89 s with one; one of its 30 rows had another
switch count (176 against 138 for MPC-ws); the maximum-likelihood calibration test, 11.6 s
and 17.6 s of CPU against 9.9 s and 9.6 s.

So a closed-loop run (:func:`~cdpr_damping.simulate.simulate`, the paced and linked loops),
the MPC's condensing, the solver's setup and the estimator's calibration run inside
:func:`single_threaded`, and the package's worker processes are limited for their lifetime
(:func:`limit_this_process`). A caller's own numpy work outside these calls is left alone.

The limit is the process's, not a thread's (threadpoolctl sets the libraries' global thread
count): threads that run package calls at once share it, and the first to leave restores
the caller's limit while the others still run. The package's own executors never do that (a
pool worker is limited for its life, a Dask worker of the local cluster has one thread);
a caller running several in threads should call :func:`limit_this_process` first.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from typing import Any, ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")

_CONTROLLER: Any = None


def controller() -> Any:
    """The process's ``threadpoolctl.ThreadpoolController``, or None without threadpoolctl.

    Created once: it inspects the BLAS libraries loaded at that moment (about a
    millisecond), and controls only those. numpy and scipy each bring their own OpenBLAS;
    scipy's is loaded with ``scipy.linalg``, so both are imported first."""
    global _CONTROLLER
    if _CONTROLLER is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:  # pragma: no cover - a dependency, but degrade gracefully
            return None
        import numpy  # noqa: F401
        import scipy.linalg  # noqa: F401

        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER


@contextlib.contextmanager
def single_threaded() -> Iterator[None]:
    """BLAS and LAPACK on one thread inside the ``with`` block; the previous limits are
    restored on leaving it."""
    ctl = controller()
    if ctl is None:  # pragma: no cover
        yield
        return
    with ctl.limit(limits=1, user_api="blas"):
        yield


def limit_this_process() -> None:
    """One BLAS thread for the rest of this process's life (a worker process of the package,
    or the test suite's)."""
    ctl = controller()
    if ctl is not None:
        ctl.limit(limits=1, user_api="blas")


def single_threaded_call(fn: Callable[P, R]) -> Callable[P, R]:
    """Decorator: ``fn`` runs inside :func:`single_threaded`."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        with single_threaded():
            return fn(*args, **kwargs)

    return wrapper
