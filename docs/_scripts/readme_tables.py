"""Regenerate the README's comparison tables from the commands that print them.

Usage (from the repository root)::

    python docs/_scripts/readme_tables.py            # every table below, rewrites README.md
    python docs/_scripts/readme_tables.py main-job   # only the main job's table

Each table sits in README.md between ``<!-- table NAME: ... -->`` and ``<!-- end table -->``
and is the verbatim output of ``cdpr-damping ARGS`` (the deterministic part: the Table 3 block
and the closed-loop cost block; the solver statistics that follow give wall-clock solve times,
which depend on the machine, and are left out). The MPC rows run under the default work budget
(the deterministic solver work the 5 ms deadline is worth), so the tables are the same on any
machine and any load. ``tests/test_readme.py`` fails, naming this command, when the README's
main-job table differs from what ``cdpr-damping compare`` prints.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"

#: Table name -> the command-line arguments of ``cdpr-damping`` that print it.
TABLES: dict[str, list[str]] = {
    "main-job": ["compare", "--quiet"],
    "extended": ["compare", "--scenario", "paper-table3-extended", "--quiet"],
    "tuned": ["compare", "--scenario", "paper-table3-tuned", "--quiet"],
}

_BLOCK = re.compile(r"(<!-- table (?P<name>[\w-]+):[^\n]*-->\n```\n)(?P<body>.*?)(```\n"
                    r"<!-- end table -->)", re.S)


def deterministic_part(stdout: str) -> str:
    """The part of ``compare``'s output that does not depend on the machine.

    Parameters
    ----------
    stdout : str
        What ``cdpr-damping compare`` printed.

    Returns
    -------
    str
        Everything before the solver statistics (their solve times are wall-clock times),
        right-stripped, with a final newline.
    """
    head = stdout.split("\nSolver statistics", 1)[0]
    return head.rstrip() + "\n"


def table(name: str) -> str:
    """Run the command of table ``name`` in this process and return its deterministic part.

    Parameters
    ----------
    name : str
        A key of :data:`TABLES`.

    Returns
    -------
    str
    """
    from cdpr_damping.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(TABLES[name])
    if code != 0:
        raise SystemExit(f"cdpr-damping {' '.join(TABLES[name])} exited {code}")
    return deterministic_part(out.getvalue())


def readme_tables(text: str | None = None) -> dict[str, str]:
    """The tables the README shows now, by name.

    Parameters
    ----------
    text : str, optional
        README text (default: the file's).

    Returns
    -------
    dict of str to str
    """
    text = README.read_text() if text is None else text
    return {m["name"]: m["body"] for m in _BLOCK.finditer(text)}


def main(names: list[str]) -> int:
    text = README.read_text()
    present = readme_tables(text)
    for name in names or list(TABLES):
        if name not in TABLES:
            raise SystemExit(f"unknown table {name!r}; known: {', '.join(TABLES)}")
        if name not in present:
            raise SystemExit(f"README.md has no block '<!-- table {name}: ... -->'")
        body = table(name)
        text = _BLOCK.sub(lambda m, n=name, b=body: (m.group(1) + b + m.group(4))
                          if m["name"] == n else m.group(0), text)
        print(f"{name}: {'unchanged' if present[name] == body else 'updated'}")
    README.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
