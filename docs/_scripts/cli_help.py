"""Write the ``--help`` text of every command into ``docs/_generated/help/``, and the output of
``cdpr-damping campaign --list`` and ``cdpr-damping scenario show paper-table3`` into
``docs/_generated/`` (included by the manual, so its transcripts are the command's own).

Usage: ``python docs/_scripts/cli_help.py`` (from the repository root). The test
``tests/test_docs.py`` fails, naming this command, when a committed file differs from what
the command line prints now.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

OUT = Path(__file__).resolve().parents[1] / "_generated" / "help"
WIDTH = "100"  # argparse wraps to $COLUMNS: fixed, so the files do not depend on a terminal


def _subparsers(parser):
    for action in parser._actions:  # argparse has no public accessor for its subparsers
        if action.__class__.__name__ == "_SubParsersAction":
            return action.choices
    return {}


def help_texts() -> dict[str, str]:
    """File name -> help text of the command and of every subcommand (two levels).

    Returns
    -------
    dict of str to str
    """
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = WIDTH
    try:
        from cdpr_damping.cli import build_parser

        top = build_parser()
        texts = {"cdpr-damping.txt": top.format_help()}
        for name, sub in _subparsers(top).items():
            texts[f"{name}.txt"] = sub.format_help()
            for inner, subsub in _subparsers(sub).items():
                texts[f"{name}-{inner}.txt"] = subsub.format_help()
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old
    return texts


def campaign_list() -> str:
    """What ``cdpr-damping campaign --list`` prints.

    Returns
    -------
    str
    """
    import contextlib
    import io

    from cdpr_damping.campaign.cli import list_shipped

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        list_shipped()
    return buf.getvalue()


LIST_FILE = OUT.parent / "campaign-list.txt"
SHOW_FILE = OUT.parent / "scenario-show-paper-table3.txt"


def scenario_show(name: str = "paper-table3") -> str:
    """What ``cdpr-damping scenario show NAME`` prints, the command line included.

    Returns
    -------
    str
    """
    import argparse
    import contextlib
    import io

    from cdpr_damping.cli import cmd_scenario

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        cmd_scenario(argparse.Namespace(action="show", name=name, json=False))
    return f"$ cdpr-damping scenario show {name}\n" + buf.getvalue()


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    LIST_FILE.write_text(campaign_list())
    SHOW_FILE.write_text(scenario_show())
    texts = help_texts()
    for stale in set(p.name for p in OUT.glob("*.txt")) - set(texts):
        (OUT / stale).unlink()
    for name, text in texts.items():
        (OUT / name).write_text(text)
    print(f"wrote {len(texts)} files into {OUT}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
