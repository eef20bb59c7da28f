"""The README's main-job table is what the main job prints.

``docs/_scripts/readme_tables.py`` writes it; the main job (``cdpr-damping compare``) runs its
MPC under the deterministic work budget equal to the deadline, so the table is the same on any
machine and any load, and this test can demand it character for character.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "docs" / "_scripts" / "readme_tables.py"
FIX = "run `python docs/_scripts/readme_tables.py main-job` and commit README.md"


@pytest.fixture(scope="module")
def tables():
    spec = importlib.util.spec_from_file_location("readme_tables", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_the_readme_shows_the_main_jobs_table(tables):
    shown = tables.readme_tables()
    assert "main-job" in shown, "README.md lost its main-job table block"
    printed = tables.table("main-job")  # runs `cdpr-damping compare --quiet`, in process
    assert shown["main-job"] == printed, FIX


def test_the_deterministic_part_stops_before_the_solve_times(tables):
    out = "a\nb  \n\nSolver statistics (per controller step)\nMPC 1000 5.1 ms\n"
    assert tables.deterministic_part(out) == "a\nb\n"
    assert tables.deterministic_part("a\n") == "a\n"


def test_a_changed_table_is_noticed(tables):
    """The check can fail: one digit changed in the README's copy is a difference."""
    shown = tables.readme_tables()["main-job"]
    text = ROOT.joinpath("README.md").read_text().replace(shown, shown.replace("972", "973"))
    assert tables.readme_tables(text)["main-job"] != shown
