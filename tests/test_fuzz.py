"""Fuzzing the files: every robot and scenario either loads and runs a short closed loop with
finite metrics, or is refused with a named field. No other outcome (Hypothesis)."""

from __future__ import annotations

import copy
import math
import tomllib

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from cdpr_damping import experiment  # noqa: E402
from cdpr_damping.errors import CdprError, SettingsError  # noqa: E402
from cdpr_damping.robotfile import robot_from_dict  # noqa: E402
from cdpr_damping.scenario import scenario_from_dict  # noqa: E402
from cdpr_damping.tomlio import data_dir  # noqa: E402

ROBOT = tomllib.loads((data_dir("robots") / "planar-3c4t.toml").read_text())
SCENARIO = tomllib.loads((data_dir("scenarios") / "real-robot.toml").read_text())

# values a user can type (TOML types), from plausible to absurd
numbers = st.one_of(
    st.floats(-10, 10), st.floats(-1e6, 1e6), st.sampled_from([0.0, -0.0, 1e-300, 1e300]),
    st.integers(-5, 50))
values = st.one_of(
    numbers, st.booleans(), st.text(max_size=5),
    st.lists(numbers, max_size=7), st.lists(st.lists(numbers, max_size=4), max_size=4),
    st.dictionaries(st.text(max_size=4), numbers, max_size=2))


def _paths(doc, prefix=()):
    """Every (path, value) leaf of a parsed TOML document."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list) and doc and isinstance(doc[0], dict):
        for i, v in enumerate(doc):
            yield from _paths(v, (*prefix, i))
    else:
        yield prefix, doc


ROBOT_PATHS = [p for p, _ in _paths(ROBOT)]
SCENARIO_PATHS = [p for p, _ in _paths(SCENARIO) if p[0] != "robot"]


def _mutated(doc, paths, edits, extra_keys):
    out = copy.deepcopy(doc)
    for index, value, delete in edits:
        path = paths[index % len(paths)]
        node = out
        for k in path[:-1]:
            node = node[k]
        if delete:
            node.pop(path[-1], None) if isinstance(node, dict) else None
        else:
            node[path[-1]] = value
    for key, value in extra_keys:
        out[key] = value
    return out


edits = st.lists(st.tuples(st.integers(0, 10_000), values, st.booleans()), min_size=1,
                 max_size=3)


def _refused_properly(err: Exception) -> None:
    assert isinstance(err, CdprError), f"{type(err).__name__}: {err}"
    if isinstance(err, SettingsError):
        assert err.field or "robot" in str(err), str(err)
    assert str(err)


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(edits=edits, extra=st.lists(st.tuples(st.sampled_from(["colour", "mass"]), values),
                                   max_size=1))
def test_robot_files(edits, extra):
    data = _mutated(ROBOT, ROBOT_PATHS, edits, extra)
    try:
        robot = robot_from_dict(data, "fuzz.toml")
    except Exception as err:  # noqa: BLE001 - the property is about the kind of error
        _refused_properly(err)
        return
    assert np.all(np.isfinite(robot.x_e)) and np.all(robot.tau_e > 0) and np.all(robot.l2 > 0)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(edits=edits)
def test_scenario_files(edits):
    data = _mutated(SCENARIO, SCENARIO_PATHS, edits, [])
    data["t_end"] = 0.05 if not isinstance(data.get("t_end"), float) else data["t_end"]
    try:
        sc = scenario_from_dict(data, "fuzz.toml")
        sc = sc.replace(t_end=min(sc.t_end, 0.05) if sc.t_end >= sc.Ts else sc.t_end)
        spec = sc.controllers[0] if sc.controllers else None
        if spec is not None and spec.type == "mpc":
            spec = spec.with_params(N=min(spec.settings.N, 5))
        open_loop = experiment.run_open_loop(sc)
        logs = [open_loop] + ([experiment.run_controller(sc, spec)] if spec else [])
        metrics = experiment.score(sc, logs, open_loop)
    except Exception as err:  # noqa: BLE001
        _refused_properly(err)
        return
    for m in metrics:
        assert all(math.isfinite(v) or v == math.inf for v in m.T_d)
        assert math.isfinite(m.gas_s) and m.cost is not None and math.isfinite(m.cost)
