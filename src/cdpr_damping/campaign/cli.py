"""The ``campaign``, ``tune`` and ``pareto`` subcommands of ``cdpr-damping`` (parsers and handlers).

Same rules as the rest of the command line: anything a user can type wrong is one ``error:``
line and exit status 2, checked before anything runs; Ctrl-C keeps every finished row and
exits 130.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .._argtypes import positive, positive_int
from ..outputs import check_output_dir

__all__ = ["add_parsers", "cmd_campaign", "cmd_pareto", "cmd_tune"]


def _executor(text: str) -> str:
    from ..errors import SettingsError
    from .executors import parse_executor

    try:
        parse_executor(text)
    except SettingsError as err:
        raise argparse.ArgumentTypeError(err.problem + f" (got {text!r})") from None
    return text


def list_shipped() -> int:
    """Print the shipped campaign and tuning files, one per line: name, kind, description.

    Returns
    -------
    int
        0.
    """
    from ..tomlio import read_toml, shipped_names
    from .spec import CampaignFileError

    names = shipped_names("campaigns")
    width = max((len(name) for name in names), default=0)
    for name in names:
        data = read_toml(name, "campaigns", CampaignFileError).data
        kind = "tune" if "tune" in data else "campaign"
        print(f"{name:<{width}s}  {kind:<8s}  {data.get('description', '')}")
    return 0


def _required(args) -> None:
    """``spec`` and ``--out`` are required unless ``--list`` is given (argparse's error)."""
    missing = [name for name, v in (("spec", args.spec), ("--out", args.out)) if v is None]
    if missing:
        args.parser.error("the following arguments are required: " + ", ".join(missing)
                          + " (or --list)")


def _write_json(path: Path, data: dict) -> Path:
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    return path


#: Written beside the figures: the fingerprint of the results they were drawn from.
FIGURES_STAMP = "figures.json"


def results_fingerprint(path: Path) -> str:
    """SHA-256 of a result table (a CSV file, or every part of a Parquet directory).

    Parameters
    ----------
    path : Path
        ``DIR/results.csv`` or ``DIR/results.parquet``.

    Returns
    -------
    str
        Hex digest; the same for the same rows, whatever the files' times.
    """
    import hashlib

    h = hashlib.sha256()
    files = sorted(path.rglob("*")) if path.is_dir() else [path]
    for f in files:
        if f.is_file():
            h.update(f.relative_to(path.parent).as_posix().encode() + b"\0")
            h.update(f.read_bytes())
    return h.hexdigest()


def _figures_current(out: Path, digest: str) -> list[Path] | None:
    """The figures of ``out`` if they were drawn from the results of fingerprint ``digest``."""
    try:
        stamp = json.loads((out / FIGURES_STAMP).read_text())
    except (OSError, ValueError):
        return None
    figures = [out / name for name in stamp.get("figures", [])]
    if stamp.get("results") != digest or not figures or not all(f.is_file() for f in figures):
        return None
    return figures


def finish_campaign(campaign, out: Path, fmt: str, plots: bool = True,
                    redraw: bool = False) -> dict:
    """Statistics, ``summary.json`` and figures of a campaign directory; prints the table.

    The figures are drawn only when the results changed since they were last drawn (their
    fingerprint is kept in ``figures.json``), or when ``redraw`` asks for it: a re-run with
    nothing left to do does not spend seconds redrawing the same pictures.

    Parameters
    ----------
    campaign : Campaign
    out : Path
    fmt : {"parquet", "csv"}
    plots : bool
        Write the PNG figures.
    redraw : bool
        Redraw the figures even when the results have not changed.

    Returns
    -------
    dict
        The summary.
    """
    from .runner import campaign_store
    from .stats import format_summary, summarize

    store = campaign_store(campaign, out, fmt)
    df = store.read()
    summary = summarize(campaign, df)
    print(format_summary(summary))
    written = [_write_json(out / "summary.json", summary)]
    if plots and len(df):
        digest = results_fingerprint(store.path)
        current = None if redraw else _figures_current(out, digest)
        if current is not None:
            print(f"figures up to date ({', '.join(f.name for f in current)}: the results "
                  "have not changed; --redraw-plots draws them again)")
        else:
            from .plots import plot_campaign

            figures = plot_campaign(campaign, df, out)
            written += figures
            _write_json(out / FIGURES_STAMP,
                        {"results": digest, "figures": [f.name for f in figures]})
    for path in written:
        print(f"wrote {path}")
    return summary


def cmd_campaign(args) -> int:
    """Run (or resume) a campaign, then write its statistics and figures.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``campaign`` arguments.

    Returns
    -------
    int
        0 done; 1 runs left unfinished (lost workers); 130 interrupted.
    """
    from .runner import run_campaign
    from .spec import load_campaign
    from .store import FORMATS

    if args.list:
        return list_shipped()
    _required(args)
    check_output_dir(args.out, "--out")
    campaign = load_campaign(args.spec)
    if args.cases is not None:
        campaign = campaign.with_cases(args.cases)
    out = Path(args.out)
    run = run_campaign(campaign, out, executor=args.executor, workers=args.workers,
                       fmt=args.format, timeout=args.timeout, quiet=args.quiet,
                       retry_failed=args.retry_failed)
    done = run.total - run.unfinished
    print(f"campaign {campaign.name}: {done} of {run.total} runs in {out / FORMATS[args.format]}"
          f" ({run.before} already there, {run.ran} run now in {run.wall_s:.1f} s"
          + (f", {run.runs_per_s:.2f} runs/s on {run.executor}" if run.ran else "")
          + (f"; {run.failed} failed" if run.failed else "") + ")", file=sys.stderr)
    for note in run.notes[:20]:
        print(f"  note: {note}", file=sys.stderr)
    if run.interrupted:
        print(f"error: interrupted; {done} of {run.total} runs are saved, re-run the same "
              "command to resume", file=sys.stderr)
        return 130
    finish_campaign(campaign, out, args.format, plots=not args.no_plots,
                    redraw=args.redraw_plots)
    if run.unfinished:
        print(f"error: {run.unfinished} runs did not finish (see the notes above); re-run the "
              "same command to run them", file=sys.stderr)
        return 1
    return 0


def cmd_tune(args) -> int:
    """Tune controllers of a scenario with Optuna over a small campaign.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``tune`` arguments.

    Returns
    -------
    int
    """
    from .tune import load_tuning, run_tuning

    if args.list:
        return list_shipped()
    _required(args)
    check_output_dir(args.out, "--out")
    tuning = load_tuning(args.spec)
    if args.trials is not None:
        tuning = tuning.with_trials(args.trials)
    try:
        result = run_tuning(tuning, Path(args.out), executor=args.executor,
                            workers=args.workers, quiet=args.quiet)
    except KeyboardInterrupt:
        print(f"error: interrupted; the finished runs are kept in {Path(args.out) / 'runs'}, "
              "re-run the same command to resume", file=sys.stderr)
        return 130
    print(result.text())
    if result.reused:
        print(f"resumed: {result.reused} runs were already done in {Path(args.out) / 'runs'}",
              file=sys.stderr)
    for path in result.written:
        print(f"wrote {path}")
    for line in result.failures:
        print(f"error: {line}", file=sys.stderr)
    return 1 if result.failures else 0


def cmd_pareto(args) -> int:
    """Tune every family of a tuning file, score the fronts on held-out cases, compare.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``pareto`` arguments.

    Returns
    -------
    int
    """
    from .pareto import load_report, run_study, summary_text, write_outputs
    from .tune import load_tuning

    if args.list:
        return list_shipped()
    if args.replot:
        report = load_report(Path(args.replot) / "heldout.json")
        for path in write_outputs(report, Path(args.replot)):
            print(f"wrote {path}")
        print(summary_text(report))
        return 0
    _required(args)
    tuning = load_tuning(args.spec)
    if args.quick:
        tuning = tuning.quick_preset()
    if args.trials is not None:
        tuning = tuning.with_trials(args.trials)
    tuning.heldout()  # an error line now if the file has no [tune.heldout]
    report = run_study(tuning, Path(args.out), executor=args.executor, workers=args.workers,
                       quiet=args.quiet)
    print(summary_text(report))
    for path in report.written:
        print(f"wrote {path}")
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``campaign`` and ``tune`` to the command's subparsers.

    Parameters
    ----------
    sub : argparse subparsers action
    """
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--executor", type=_executor, default="process",
                        help="process (default: a local pool), dask (a local Dask cluster), "
                             "dask://HOST:PORT or tcp://HOST:PORT (an existing Dask "
                             "cluster), inline (this process)")
    common.add_argument("--workers", type=positive_int,
                        help="local workers (default: all cores)")
    common.add_argument("--quiet", action="store_true", help="no progress bar")
    common.add_argument("--list", action="store_true",
                        help="list the shipped campaign and tuning files and exit")

    c = sub.add_parser("campaign", parents=[common],
                       help="Monte Carlo campaign: every controller on the same sampled cases",
                       description="Run (or resume) a campaign file into --out: one row per "
                                   "(case, controller), then summary.json, a text table and "
                                   "PNG figures.")
    c.add_argument("spec", nargs="?", help="campaign file (.toml) or shipped campaign name")
    c.add_argument("--out",
                   help="output directory (re-run the same command to resume)")
    c.add_argument("--format", choices=("parquet", "csv"), default="parquet",
                   help="result table: DIR/results.parquet (default) or DIR/results.csv")
    c.add_argument("--timeout", type=positive,
                   help="per-run wall-clock timeout, s (default: the file's, else none)")
    c.add_argument("--cases", type=positive_int,
                   help="number of cases instead of the file's (case i is the same either "
                        "way: raise it to extend a campaign)")
    c.add_argument("--retry-failed", action="store_true",
                   help="run again the runs whose row says failed (default: they count as "
                        "done)")
    c.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    c.add_argument("--redraw-plots", action="store_true",
                   help="redraw the figures even if the results have not changed since they "
                        "were drawn (default: only then)")
    c.set_defaults(func=cmd_campaign, parser=c)

    t = sub.add_parser("tune", parents=[common],
                       help="tune controller settings with Optuna over a small campaign",
                       description="Multi-objective tuning (Optuna) of controller settings "
                                   "over a small campaign; writes the Pareto front, a PNG "
                                   "and a tuned scenario file.")
    t.add_argument("spec", nargs="?", help="tuning file (.toml) or shipped name")
    t.add_argument("--out",
                   help="output directory: trials.json, pareto.png, the tuned scenario "
                        "file and runs/ (re-run the same command to resume)")
    t.add_argument("--trials", type=positive_int, help="trials per controller "
                   "(default: the file's)")
    t.set_defaults(func=cmd_tune, parser=t)

    pa = sub.add_parser("pareto", parents=[common],
                        help="the fair fight: tune every family alike, Pareto fronts on "
                             "held-out cases",
                        description="Tune every controller of a tuning file (same budget and "
                                    "objectives), run each family's front on the held-out "
                                    "cases of [tune.heldout], and write the figures, the "
                                    "gas-budget table and the dominance statement.")
    pa.add_argument("spec", nargs="?", help="tuning file (.toml) or shipped name "
                    "(real-robot-tune)")
    pa.add_argument("--out",
                    help="output directory: the tuning's files and runs/, the held-out runs "
                         "in heldout/, heldout.json, the figures and fight.txt (re-run the "
                         "same command to resume: runs already there are not run again)")
    pa.add_argument("--quick", action="store_true",
                    help="the file's [tune.quick] preset (fewer trials and cases)")
    pa.add_argument("--trials", type=positive_int, help="trials per family "
                    "(default: the file's or the preset's)")
    pa.add_argument("--replot", metavar="DIR",
                    help="only redraw the figures and the table from DIR/heldout.json")
    pa.set_defaults(func=cmd_pareto, parser=pa)
