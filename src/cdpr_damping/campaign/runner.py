"""Run a campaign into a directory: resumable, one row per run as it finishes.

``DIR/campaign.json`` holds the resolved campaign (scenario, controllers with the budget
applied, seed, sampling) and its fingerprint; a directory made by a different campaign is
refused. Re-running the same campaign into the same directory runs only the missing
(case, controller) rows; raising ``cases`` extends a campaign (case ``i``'s inputs do not
depend on the number of cases).
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import CdprError
from ..tasks import MAX_POOL_RESTARTS, drive
from .columns import result_columns
from .executors import open_executor
from .sampling import case_inputs
from .spec import Campaign
from .store import FORMATS, ResultStore
from .worker import Task, package_provenance, run_task

__all__ = ["MAX_POOL_RESTARTS", "CampaignDirError", "CampaignRun", "campaign_keys",
           "campaign_store", "check_directory", "done_in", "plan_tasks", "prepare_directory",
           "run_campaign"]

JSON_FORMAT = "cdpr-damping-campaign-1"


class CampaignDirError(CdprError):
    """The output directory belongs to another campaign, or holds another format."""


@dataclass
class CampaignRun:
    """What one invocation did.

    Attributes
    ----------
    total : int
        Rows of the campaign (cases x controllers).
    before : int
        Rows already there when it started (resumed).
    ran : int
        Rows written by this invocation.
    failed : int
        Of those, rows with ``status = "failed"``.
    unfinished : int
        Rows still missing (interrupted, lost workers): re-run to finish them.
    wall_s : float
        Wall-clock time of this invocation, s.
    executor : str
        Description of the executor.
    interrupted : bool
        Stopped by Ctrl-C.
    notes : list of str
        Infrastructure problems met (lost workers, ...).
    """

    total: int
    before: int
    ran: int = 0
    failed: int = 0
    unfinished: int = 0
    wall_s: float = 0.0
    executor: str = ""
    interrupted: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def runs_per_s(self) -> float:
        """Rows written per second of wall-clock time by this invocation."""
        return self.ran / self.wall_s if self.wall_s > 0 else float("nan")


def campaign_store(campaign: Campaign, directory: Path, fmt: str) -> ResultStore:
    """The result table of ``campaign`` in ``directory`` (its columns from the campaign).

    Parameters
    ----------
    campaign : Campaign
    directory : Path
    fmt : {"parquet", "csv"}

    Returns
    -------
    ResultStore
    """
    inputs = case_inputs(campaign, 0).columns(campaign.labels)
    return ResultStore(directory, result_columns(campaign.labels, list(inputs), inputs), fmt)


def plan_tasks(campaign: Campaign, timeout: float | None = None,
               skip: set[tuple[int, str]] | frozenset = frozenset()) -> Iterator[Task]:
    """Every run of the campaign, longest first (MPC rows), then by case; made lazily (a
    million cases are never held at once).

    Parameters
    ----------
    campaign : Campaign
    timeout : float, optional
        Per-run timeout, s (default: the campaign's).
    skip : set of (case, controller)
        Keys not to make (done already).

    Yields
    ------
    Task
    """
    limit = campaign.timeout if timeout is None else timeout
    order = sorted(range(len(campaign.controllers)),
                   key=lambda k: campaign.controllers[k].type != "mpc")
    for k in order:
        spec = campaign.controllers[k]
        for i in range(campaign.cases):
            if (i, spec.name) not in skip:
                yield Task(campaign.scenario, case_inputs(campaign, i), spec, limit)


def campaign_keys(campaign: Campaign) -> Iterator[tuple[int, str]]:
    """Every ``(case, controller)`` of the campaign.

    Parameters
    ----------
    campaign : Campaign

    Yields
    ------
    tuple
    """
    for spec in campaign.controllers:
        for i in range(campaign.cases):
            yield i, spec.name


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str) + "\n")
    os.replace(tmp, path)


def check_directory(campaign: Campaign, directory: Path, fmt: str) -> None:
    """Refuse ``directory`` unless it is new, empty, or this campaign's in format ``fmt``
    (nothing is written).

    Parameters
    ----------
    campaign : Campaign
    directory : Path
    fmt : {"parquet", "csv"}

    Raises
    ------
    CampaignDirError
        Another campaign's directory, another format, a non-empty directory that is not a
        campaign's, or one that cannot be written.
    """
    from ..errors import SettingsError
    from ..outputs import check_output_dir

    meta_path = directory / "campaign.json"
    try:
        check_output_dir(directory, "--out")
    except SettingsError as err:
        raise CampaignDirError(str(err)) from err
    if meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise CampaignDirError(f"{meta_path} cannot be read ({exc}); not resuming "
                                   "into it") from exc
        if meta.get("fingerprint") != campaign.fingerprint():
            old, new = meta.get("campaign", {}), campaign.identity()
            diff = sorted(k for k in new if json.dumps(old.get(k), sort_keys=True,
                                                       default=str)
                          != json.dumps(new[k], sort_keys=True, default=str))
            raise CampaignDirError(
                f"{directory} holds results of a different campaign (differs in: "
                f"{', '.join(diff) or 'its fingerprint'}); use another --out directory")
        if meta.get("format") != fmt:
            raise CampaignDirError(f"{directory} holds {meta.get('format')} results; "
                                   f"resume it with --format {meta.get('format')}")
    elif directory.exists() and any(directory.iterdir()):
        raise CampaignDirError(f"--out {directory} is not empty and holds no campaign.json; "
                               "use a new or empty directory")


def _write_meta(campaign: Campaign, directory: Path, fmt: str) -> None:
    """Create ``directory`` and write its ``campaign.json`` (checked by
    :func:`check_directory` first)."""
    version, commit = package_provenance()
    try:
        directory.mkdir(parents=True, exist_ok=True)
        _write_json(directory / "campaign.json", {
            "format_version": JSON_FORMAT, "format": fmt, "results": FORMATS[fmt],
            "fingerprint": campaign.fingerprint(), "cases": campaign.cases,
            "version": version, "git": commit, "campaign": campaign.to_dict()})
    except OSError as exc:
        raise CampaignDirError(f"--out {directory} cannot be written: {exc.strerror or exc}"
                               ) from exc


def prepare_directory(campaign: Campaign, directory: Path, fmt: str) -> None:
    """Create ``directory`` for ``campaign``, or check that it is this campaign's
    (:func:`check_directory`, then its ``campaign.json`` written).

    Parameters
    ----------
    campaign : Campaign
    directory : Path
    fmt : {"parquet", "csv"}

    Raises
    ------
    CampaignDirError
        See :func:`check_directory`.
    """
    check_directory(campaign, directory, fmt)
    _write_meta(campaign, directory, fmt)


def _failed_row(task: Task, error: str) -> dict[str, Any]:
    version, commit = package_provenance()
    row = {"case": task.inputs.case, "controller": task.spec.name, "status": "failed",
           "error": error, "worker": "", "version": version, "git": commit}
    row.update(task.inputs.columns(tuple(task.scenario.robot.pose_labels)))
    return row


def done_in(campaign: Campaign, store: ResultStore) -> set[tuple[int, str]]:
    """The keys of ``campaign`` with a sound row in ``store``.

    Parameters
    ----------
    campaign : Campaign
    store : ResultStore

    Returns
    -------
    set of (case, controller)
    """
    return {k for k in store.present_keys(s.name for s in campaign.controllers)
            if k[0] < campaign.cases}


def run_campaign(campaign: Campaign, directory: str | Path, executor: str = "process",
                 workers: int | None = None, fmt: str = "parquet",
                 timeout: float | None = None, quiet: bool = False,
                 on_row: Callable[[dict[str, Any]], None] | None = None,
                 retry_failed: bool = False) -> CampaignRun:
    """Run (or resume) ``campaign`` into ``directory``.

    Parameters
    ----------
    campaign : Campaign
    directory : str or Path
        The campaign directory (created; refused if it belongs to another campaign).
    executor : str
        ``process`` (default), ``dask``, ``dask://HOST:PORT`` / ``tcp://HOST:PORT``, or
        ``inline`` (see :mod:`~cdpr_damping.campaign.executors`).
    workers : int, optional
        Local workers (default: all cores).
    fmt : {"parquet", "csv"}
        Result format.
    timeout : float, optional
        Per-run wall-clock timeout, s, finite and > 0 (default: the campaign file's, else
        none). It is cooperative and works on every executor, ``inline`` included: a run
        checks the clock at its progress callback (about every 5 % of the run) and stops
        with a ``failed`` row; a run is not interrupted inside one controller step.
    quiet : bool
        No progress bar.
    on_row : callable, optional
        Called with each row after it is written.
    retry_failed : bool
        Run again the runs whose row says ``status = "failed"`` (a timeout, an error); the
        new row replaces the old one. Default false: a failed row counts as done.

    Returns
    -------
    CampaignRun

    Raises
    ------
    CampaignDirError
        ``directory`` belongs to another campaign, or cannot be written.
    SettingsError
        An unknown ``fmt`` or ``executor``, a ``timeout`` that is not a finite number > 0.
    ExecutorError
        The executor cannot be started (nothing has been written to ``directory`` then).
    """
    from ..errors import SettingsError
    from .executors import parse_executor
    from .spec import check_timeout

    if fmt not in FORMATS:
        raise SettingsError("fmt", "must be one of " + ", ".join(repr(f) for f in FORMATS),
                            fmt)
    parse_executor(executor)
    timeout = check_timeout(timeout)
    directory = Path(directory)
    t0 = time.perf_counter()
    check_directory(campaign, directory, fmt)  # campaign.json once the executor answers
    store = campaign_store(campaign, directory, fmt)
    done = done_in(campaign, store)
    if retry_failed and done:
        rows = store.read()
        failed = rows.loc[rows["status"] != "ok", ["case", "controller"]]
        done -= {(int(c), str(n)) for c, n in failed.itertuples(index=False)}
    total = campaign.cases * len(campaign.controllers)
    report = CampaignRun(total=total, before=len(done))
    report.notes += [f"damaged result set aside, run again: {d}" for d in store.damaged]
    report.notes += store.foreign
    if len(done) == total:
        _write_meta(campaign, directory, fmt)
        report.wall_s = time.perf_counter() - t0
        return report
    from ._deps import require

    tqdm = require("tqdm").tqdm
    bar = None

    def record(row: dict[str, Any]) -> None:
        store.append(row)
        report.ran += 1
        report.failed += row["status"] != "ok"
        if bar is not None:
            bar.update(1)
            if report.failed:
                bar.set_postfix(failed=report.failed)
        if on_row is not None:
            on_row(row)

    try:
        with open_executor(executor, workers) as handle:
            _write_meta(campaign, directory, fmt)
            report.executor = handle.description
            if not quiet:
                print(f"campaign {campaign.name}: {total - len(done)} of {total} runs to do "
                      f"on {handle.description}", file=sys.stderr)
            bar = tqdm(total=total, initial=len(done), unit="run", file=sys.stderr,
                       disable=quiet, dynamic_ncols=True, smoothing=0.05)
            try:
                got = drive(handle, plan_tasks(campaign, timeout, done), run_task,
                            on_result=lambda _task, row: record(row),
                            on_lost=lambda task, exc: record(_failed_row(
                                task, f"worker died running it ({exc})")),
                            describe=lambda t: f"case {t.inputs.case} {t.spec.name}")
                report.notes += got.notes
            except KeyboardInterrupt:
                report.interrupted = True
                handle.terminate()
    finally:
        if bar is not None:
            bar.close()
        report.wall_s = time.perf_counter() - t0
        store._csv_keys = None
        report.unfinished = total - len(done_in(campaign, store))
    return report
