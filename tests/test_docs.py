"""The manual's command transcripts are the commands' own output.

``docs/_scripts/cli_help.py`` writes every ``--help`` text and the ``campaign --list`` table
into ``docs/_generated/``; the manual includes those files. These tests regenerate them in
memory and compare with the committed files, so a changed flag cannot leave a stale page.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "docs" / "_scripts" / "cli_help.py"
FIX = "run `python docs/_scripts/cli_help.py` and commit docs/_generated/"

pytestmark = pytest.mark.skipif(not SCRIPT.exists(), reason="not run from a source checkout")


def _script():
    spec = importlib.util.spec_from_file_location("cli_help", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# argparse's layout changes between Python versions (3.13 prints "-o, --out OUT"): the files
# are written with the version below and compared only there.
_SAME_PYTHON = sys.version_info[:2] == (3, 11)


@pytest.mark.skipif(not _SAME_PYTHON, reason="help files are generated with Python 3.11")
def test_generated_help_files_match_the_parser():
    module = _script()
    texts = module.help_texts()
    committed = {p.name for p in module.OUT.glob("*.txt")}
    assert committed == set(texts), f"help files differ in name: {FIX}"
    for name, text in texts.items():
        assert (module.OUT / name).read_text() == text, f"{name} is stale: {FIX}"


def test_generated_campaign_list_matches_the_shipped_files():
    module = _script()
    assert module.LIST_FILE.read_text() == module.campaign_list(), f"stale: {FIX}"


def test_generated_scenario_transcript_matches_the_command():
    module = _script()
    assert module.SHOW_FILE.read_text() == module.scenario_show(), f"stale: {FIX}"


def test_every_generated_file_is_included_by_a_page():
    pages = "".join(p.read_text() for p in (ROOT / "docs").rglob("*.md"))
    for path in (ROOT / "docs" / "_generated").rglob("*.txt"):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("docs/_generated/help/") and path.name.count("-") and "list" in path.name:
            continue  # `robot list` / `scenario list` need no page of their own
        assert rel in pages, f"{rel} is generated but no page includes it"
