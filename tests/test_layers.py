"""The package's layers: data flows one way, and a lower layer never imports a higher one.

The layers follow the data (robot file -> Robot -> linear model -> controller -> simulator ->
run log -> metrics -> report); every module of the package must be placed in one, so a new
module is a decision about where it belongs. The imports are read from the source (``ast``),
lazy imports inside functions included.
"""

from __future__ import annotations

import ast
import fnmatch
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "src" / "cdpr_damping"

#: Lowest first. A module may import modules of its own layer or of lower layers.
LAYERS: list[tuple[str, list[str]]] = [
    ("foundations", ["errors", "settings", "tomlio", "_argtypes", "_kernels", "robot", "outputs",
                     "tasks", "_blas",
                     "solvers", "solvers.*"]),
    ("model", ["kinematics", "dynamics", "statics", "robotfile", "controllability",
               "linear"]),
    ("controllers", ["controllers", "controllers.*"]),
    ("robot in the loop", ["valves", "sensing", "plant", "disturbances", "estimation",
                           "fdi", "actuators", "controller_side", "wire"]),
    ("simulator", ["runlog", "validity", "simulate", "realtime", "mujoco_bridge"]),
    ("link", ["link"]),
    ("scenario and scoring", ["scenario", "metrics", "report"]),
    ("experiment", ["experiment", "sweep", "worktime", "calibration"]),
    ("campaigns", ["campaign", "campaign.*"]),
    ("command line and package", ["cli", "campaign.cli", "__init__"]),
]
#: Names of the package root a low layer may read (facts, not code).
ROOT_FACTS = {"__version__"}


def _module(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__" and len(parts) > 1:
        parts = parts[:-1]
    return ".".join(parts)


def _layer(module: str) -> int:
    best = None
    for i, (_, patterns) in enumerate(LAYERS):
        for pat in patterns:
            if module == pat or fnmatch.fnmatchcase(module, pat):
                # the most specific pattern wins (campaign.cli before campaign.*)
                score = (pat == module, len(pat))
                if best is None or score > best[0]:
                    best = (score, i)
    if best is None:
        raise AssertionError(f"module {module!r} is in no layer: add it to LAYERS")
    return best[1]


def _imports(path: Path) -> set[str]:
    """Package modules imported by ``path`` (relative and absolute, at any depth)."""
    module = _module(path)
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    if module == "__init__":
        package = []
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
                target = base + (node.module.split(".") if node.module else [])
            elif node.module and node.module.split(".")[0] == "cdpr_damping":
                target = node.module.split(".")[1:]
            else:
                continue
            if not target:  # from cdpr_damping import x / from .. import x
                for alias in node.names:
                    if alias.name not in ROOT_FACTS:
                        out.add(alias.name if (ROOT / f"{alias.name}.py").exists()
                                or (ROOT / alias.name).is_dir() else "__init__")
                continue
            out.add(".".join(target))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "cdpr_damping":
                    out.add(".".join(parts[1:]) or "__init__")
    return out


MODULES = sorted(ROOT.rglob("*.py"))


def test_every_module_has_a_layer():
    for path in MODULES:
        _layer(_module(path))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: _module(p))
def test_no_upward_import(path):
    module = _module(path)
    own = _layer(module)
    upward = sorted(f"{dep} ({LAYERS[_layer(dep)][0]})" for dep in _imports(path)
                    if _layer(dep) > own)
    assert not upward, (f"{module} (layer {LAYERS[own][0]!r}) imports higher layers: "
                        + ", ".join(upward))


def test_the_check_can_fail():
    """An import of the command line from the model would be caught."""
    assert _layer("cli") > _layer("kinematics")
    assert _layer("campaign.cli") > _layer("campaign.runner")
    assert _layer("solvers._bnb.tree") == 0
