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
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from ..errors import CdprError, SettingsError
from ..tasks import ExecutorHandle, InlineExecutor, cpu_count, make_process_pool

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


def _probe() -> str:
    """Run on every Dask worker before a campaign: the package must import there."""
    from cdpr_damping import __version__  # imports the whole package on the worker

    return __version__


def _reachable(address: str, timeout: float) -> None:
    """Refuse a scheduler address that cannot be reached, saying why (refused, unknown host,
    timed out), before Dask's client retries it until its timeout."""
    import socket

    host, _, port = address.removeprefix("tcp://").rpartition(":")
    host = host.strip("[]")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except ConnectionRefusedError as exc:
        raise ExecutorError(f"cannot reach the Dask scheduler at {address}: connection "
                            "refused (no scheduler listens on that port; start one with "
                            "`dask scheduler`)") from exc
    except socket.gaierror as exc:
        raise ExecutorError(f"cannot reach the Dask scheduler at {address}: unknown host "
                            f"{host!r} ({exc.strerror})") from exc
    except TimeoutError as exc:
        raise ExecutorError(f"cannot reach the Dask scheduler at {address}: no answer "
                            f"within {timeout:g} s") from exc
    except OSError as exc:
        raise ExecutorError(f"cannot reach the Dask scheduler at {address}: "
                            f"{exc.strerror or exc}") from exc


def _quiet_worker_logs(distributed: Any) -> Any:
    """A worker plugin that sets the ``distributed`` loggers of each worker to CRITICAL
    (also on workers started later, e.g. after one was killed)."""

    class QuietLogs(distributed.WorkerPlugin):
        def setup(self, worker: Any) -> None:
            logging.getLogger("distributed").setLevel(logging.CRITICAL)

    return QuietLogs()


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
        # the workers inherit an ignored SIGINT, so that Ctrl-C reaches the driver alone
        # (which stops the cluster) and no worker prints a traceback
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1,
                                               processes=True, dashboard_address=None,
                                               silence_logs=logging.ERROR)
            client = distributed.Client(cluster)
        finally:
            signal.signal(signal.SIGINT, old)
        # the workers' own logs only at CRITICAL (silence_logs quiets the nannies alone): a
        # heartbeat can meet the scheduler closing under it at Ctrl-C and log an ERROR with
        # a traceback (seen once in a suite run); a run's failure reaches the driver as its
        # future's exception and is recorded in its row
        client.register_plugin(_quiet_worker_logs(distributed), name="cdpr-quiet-logs")
        desc = f"Dask LocalCluster of {n} workers"
    else:
        cluster = None
        _reachable(address, connect_timeout)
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
