"""Where a campaign's runs execute: a local process pool, a Dask cluster, or this process.

Every executor is a :class:`concurrent.futures.Executor` (Dask's through
``distributed.Client.get_executor``), so the campaign driver is the same for all:

``process`` (default)
    :class:`concurrent.futures.ProcessPoolExecutor` with one worker per core (``--workers``).
``dask``
    A :class:`distributed.LocalCluster` of ``--workers`` single-threaded worker processes.
``dask://HOST:PORT`` or ``tcp://HOST:PORT``
    An existing Dask cluster, joined with :class:`distributed.Client` (its scheduler and
    workers run elsewhere: ``dask scheduler`` / ``dask worker tcp://HOST:PORT``; every worker
    needs ``cdpr-damping`` installed, which is checked before any run is submitted).
``inline``
    In this process, one run after another (debugging, tests).
"""

from __future__ import annotations

import logging
import os
import signal
from collections.abc import Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from ..errors import CdprError, SettingsError

__all__ = ["ExecutorHandle", "InlineExecutor", "open_executor", "parse_executor"]

EXECUTOR_CHOICES = "process, dask, dask://HOST:PORT, tcp://HOST:PORT or inline"


class ExecutorError(CdprError):
    """An executor cannot be started or reached (a Dask scheduler that does not answer, ...)."""


def parse_executor(text: str) -> tuple[str, str | None]:
    """Check an ``--executor`` value before anything starts.

    Parameters
    ----------
    text : str

    Returns
    -------
    tuple
        ``(kind, address)``: kind ``"process"``, ``"dask"``, ``"remote"`` (with the
        scheduler's ``tcp://`` address) or ``"inline"``.

    Raises
    ------
    SettingsError
        Naming ``--executor`` and the value.
    """
    if text in ("process", "dask", "inline"):
        return text, None
    for scheme in ("dask://", "tcp://"):
        if text.startswith(scheme):
            rest = text[len(scheme):]
            host, _, port = rest.rpartition(":")
            if not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise SettingsError("--executor", f"must be {scheme}HOST:PORT", text)
            return "remote", f"tcp://{rest}"
    raise SettingsError("--executor", f"must be {EXECUTOR_CHOICES}", text)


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


def _ignore_sigint() -> None:
    """Workers leave Ctrl-C to the driver, which stops them and keeps the finished rows."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _probe() -> str:
    """Run on every Dask worker before a campaign: the package must import there."""
    from cdpr_damping import __version__  # imports the whole package on the worker

    return __version__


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
    return ProcessPoolExecutor(max_workers=workers, initializer=_ignore_sigint)


@contextmanager
def open_executor(text: str = "process", workers: int | None = None,
                  connect_timeout: float = 20.0) -> Iterator[ExecutorHandle]:
    """Open the executor named by ``text`` for the duration of the block.

    Parameters
    ----------
    text : str
        See :func:`parse_executor`.
    workers : int, optional
        Local workers (default: all cores); ignored by a remote cluster, whose size is its own.
    connect_timeout : float
        Seconds to wait for a remote scheduler.

    Yields
    ------
    ExecutorHandle

    Raises
    ------
    ExecutorError
        A scheduler that does not answer, or workers without the package.
    """
    kind, address = parse_executor(text)
    n = workers or cpu_count()
    if kind == "inline":
        yield ExecutorHandle(InlineExecutor(), "this process", 1, kind)
        return
    if kind == "process":
        handle = ExecutorHandle(make_process_pool(n), f"process pool of {n} workers", n, kind)
        try:
            yield handle
        finally:  # the driver may have replaced a broken pool
            handle.executor.shutdown(wait=True, cancel_futures=True)
        return
    from ._deps import require

    distributed = require("distributed")
    if kind == "dask":
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           dashboard_address=None,
                                           silence_logs=logging.ERROR)
        client = distributed.Client(cluster)
        desc = f"Dask LocalCluster of {n} workers"
    else:
        cluster = None
        try:
            client = distributed.Client(address, timeout=f"{connect_timeout}s")
        except (OSError, TimeoutError) as exc:
            raise ExecutorError(f"cannot reach the Dask scheduler at {address}: {exc}") from exc
        try:
            versions = client.run(_probe)
        except Exception as exc:
            client.close()
            raise ExecutorError(f"the Dask workers at {address} cannot import cdpr_damping "
                                f"({type(exc).__name__}: {exc}); install the package on every "
                                "worker machine (pip install cdpr-damping)") from exc
        n = max(1, sum(client.nthreads().values()))
        desc = f"Dask cluster at {address} ({len(versions)} workers, {n} threads)"
    try:
        yield ExecutorHandle(client.get_executor(pure=False), desc, n, kind, client)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
