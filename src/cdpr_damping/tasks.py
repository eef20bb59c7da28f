"""The one task driver of campaigns, tuning and sweeps, and the local executors it restarts.

It streams tasks to an executor, hands each result back as it finishes, and survives lost
workers.

:func:`drive` takes the tasks as an iterable (a generator is read lazily: a campaign of a
million cases starts its first run at once and never holds more than a window of tasks) and
keeps at most ``window`` of them in flight. Each finished task's result goes to ``on_result``
at once (the campaign writes its row there, so Ctrl-C or a kill keeps every finished row, with
any executor, including ``inline``). A local process pool that loses a worker process (killed,
out of memory) is replaced and the runs that were in flight are submitted again; a Dask
``KilledWorker`` (a run that kills every worker it is given) goes to ``on_lost``.

The caller handles ``KeyboardInterrupt`` (it stops the executor with
:meth:`ExecutorHandle.terminate`).
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import (
    FIRST_COMPLETED,
    CancelledError,
    Executor,
    Future,
    ProcessPoolExecutor,
    wait,
)
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

__all__ = ["MAX_POOL_RESTARTS", "DriveReport", "ExecutorHandle", "InlineExecutor", "cpu_count",
           "drive", "make_process_pool"]


class InlineExecutor(Executor):
    """Runs each submitted call at once in this process (a done future)."""

    def submit(self, fn, /, *args, **kwargs) -> Future:  # type: ignore[override]
        """Run ``fn(*args, **kwargs)`` now.

        Parameters
        ----------
        fn : callable
            The call.
        *args
            Its positional arguments.
        **kwargs
            Its keyword arguments.

        Returns
        -------
        concurrent.futures.Future
        """
        fut: Future = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:
            if isinstance(exc, KeyboardInterrupt):
                raise
            fut.set_exception(exc)
        return fut


@dataclass
class ExecutorHandle:
    """An open executor.

    Attributes
    ----------
    executor : concurrent.futures.Executor
    description : str
        What it is, for messages (``"process pool of 2 workers"``).
    workers : int
        Number of workers (cores) it runs on.
    kind : str
        ``"process"``, ``"dask"``, ``"remote"`` or ``"inline"``.
    client : object
        The Dask client (Dask kinds only).
    """

    executor: Executor
    description: str
    workers: int
    kind: str
    client: Any = None

    def terminate(self) -> None:
        """Stop the runs in flight now (Ctrl-C): kill a local pool's worker processes."""
        if isinstance(self.executor, ProcessPoolExecutor):
            procs = getattr(self.executor, "_processes", None) or {}
            for proc in list(procs.values()):
                if proc.is_alive():
                    proc.terminate()
            self.executor.shutdown(wait=False, cancel_futures=True)


#: Seconds between a pool worker's checks that the driver process is still alive.
PARENT_POLL_S = 0.5


def _watch_parent(parent: int) -> None:
    """Exit at once when the driver process is gone (``kill -9`` of the campaign)."""
    import time

    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent:
            os._exit(1)


def _worker_init(parent: int) -> None:
    """A pool worker: Ctrl-C is the driver's (it stops the workers and keeps the finished
    rows), the worker exits when the driver dies (no orphan holding memory), and its BLAS
    runs on one thread (:mod:`cdpr_damping._blas`)."""
    import threading

    from . import _blas

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _blas.limit_this_process()  # small matrices: BLAS threads only compete for the cores
    if os.getppid() != parent:  # the driver died before this worker started
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name="cdpr-parent-watch").start()


def cpu_count() -> int:
    """Cores this process may use.

    Returns
    -------
    int
    """
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def make_process_pool(workers: int) -> ProcessPoolExecutor:
    """A local process pool whose workers ignore Ctrl-C.

    Parameters
    ----------
    workers : int

    Returns
    -------
    ProcessPoolExecutor
    """
    return ProcessPoolExecutor(max_workers=workers, initializer=_worker_init,
                               initargs=(os.getpid(),))




#: How often a local pool may lose a worker process before the driver gives up (the runs
#: not done are left for a re-run).
MAX_POOL_RESTARTS = 3


@dataclass
class DriveReport:
    """What :func:`drive` met.

    Attributes
    ----------
    done : int
        Results handed to ``on_result``.
    lost : int
        Tasks handed to ``on_lost`` (a Dask ``KilledWorker``).
    left : int
        Tasks neither done nor lost (infrastructure errors, too many pool restarts).
    restarts : int
        Local pools replaced after losing a worker.
    notes : list of str
        Infrastructure problems, one line each.
    """

    done: int = 0
    lost: int = 0
    left: int = 0
    restarts: int = 0
    notes: list[str] = field(default_factory=list)


def _is_killed_worker(exc: BaseException) -> bool:
    return type(exc).__name__ == "KilledWorker"


def default_window(handle: ExecutorHandle) -> int:
    """Tasks kept in flight: one for ``inline``, else twice the workers (at least 4).

    Parameters
    ----------
    handle : ExecutorHandle

    Returns
    -------
    int
    """
    return 1 if handle.kind == "inline" else max(4, 2 * handle.workers)


def drive(handle: ExecutorHandle, tasks: Iterable[Any], fn: Callable[[Any], Any],
          on_result: Callable[[Any, Any], None],
          on_lost: Callable[[Any, BaseException], None] | None = None,
          describe: Callable[[Any], str] = str, window: int | None = None,
          max_restarts: int = MAX_POOL_RESTARTS, raise_errors: bool = False) -> DriveReport:
    """Run ``fn(task)`` for every task on ``handle``'s executor, results as they finish.

    Parameters
    ----------
    handle : ExecutorHandle
        The executor (a broken local process pool is replaced in it).
    tasks : iterable
        The tasks (picklable for a process pool or Dask); read lazily.
    fn : callable
        A top-level function of one task.
    on_result : callable
        ``on_result(task, result)``, called in this process as each task finishes.
    on_lost : callable, optional
        ``on_lost(task, exc)`` for a task Dask gave up on (``KilledWorker``); default: it is
        left undone, with a note.
    describe : callable
        A task's name in notes.
    window : int, optional
        Tasks in flight (default :func:`default_window`).
    max_restarts : int
        Local pools replaced at most.
    raise_errors : bool
        Raise the first exception a task raised (after cancelling the rest) instead of
        leaving the task undone with a note.

    Returns
    -------
    DriveReport
    """
    report = DriveReport()
    width = window or default_window(handle)
    source: Iterator[Any] = iter(tasks)
    retry: list[Any] = []  # in flight when a pool broke: submitted again first
    inflight: dict[Future, Any] = {}
    exhausted = False

    def fill() -> bool:
        """Submit up to the window; ``True`` when the pool is found broken on submitting."""
        nonlocal exhausted
        while len(inflight) < width:
            if retry:
                task = retry.pop(0)
            elif not exhausted:
                try:
                    task = next(source)
                except StopIteration:
                    exhausted = True
                    return False
            else:
                return False
            try:
                inflight[handle.executor.submit(fn, task)] = task
            except BrokenProcessPool:  # a worker died between two results
                retry.insert(0, task)
                return True
            if handle.kind == "inline":  # already done: hand it back before the next one
                return False
        return False

    broken = fill()
    while inflight or broken:
        finished = (wait(list(inflight), return_when=FIRST_COMPLETED)[0] if inflight
                    else set())
        for fut in finished:
            task = inflight.pop(fut)
            try:
                result = fut.result()
            except CancelledError:
                retry.append(task)
                continue
            except BrokenProcessPool:
                broken = True
                retry.append(task)
                continue
            except Exception as exc:
                if raise_errors and not _is_killed_worker(exc):
                    for other in inflight:
                        other.cancel()
                    raise
                if _is_killed_worker(exc) and on_lost is not None:
                    on_lost(task, exc)
                    report.lost += 1
                else:  # infrastructure (a lost scheduler, ...): left for a re-run
                    report.left += 1
                    report.notes.append(f"{describe(task)}: {type(exc).__name__}: {exc}")
                continue
            on_result(task, result)
            report.done += 1
        if broken:
            # every run in flight on the broken pool is lost with it: submit them again
            retry.extend(inflight.values())
            inflight.clear()
            report.restarts += 1
            report.notes.append(f"a worker process died; {len(retry)} runs submitted again "
                                f"to a new pool (restart {report.restarts} of {max_restarts})")
            handle.executor.shutdown(wait=False, cancel_futures=True)
            if report.restarts > max_restarts or handle.kind != "process":
                report.left += len(retry) + (0 if exhausted else _count(source))
                return report
            handle.executor = make_process_pool(handle.workers)
            broken = False
        broken = fill() or broken
    return report


def _count(source: Iterator[Any]) -> int:
    return sum(1 for _ in source)
