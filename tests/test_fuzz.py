"""Fuzzing the files: every robot and scenario either loads and runs a short closed loop with
finite metrics, or is refused with a named field. No other outcome (Hypothesis)."""

from __future__ import annotations

import copy
import math
import tomllib

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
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
# found by a random run: simulation.h = 1e-12 s made a 50 ms run last for hours (now refused)
@example(edits=[(79, 1e-12, False)])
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


# -- the real-robot sections, faults, kicks, detector; campaign and tuning files ------------------
#: The real-robot scenario with every section present (a fault, a kick, a detector table),
#: shortened so that a run takes a fraction of a second.
FULL = copy.deepcopy(SCENARIO)
FULL.update(t_end=0.05, faults=[{"valve": 2, "kind": "degraded", "t": 0.02, "factor": 0.5}],
            kicks=[{"t": 0.01, "duration": 0.01, "wrench": [2.0, 0.0, 0.0]}],
            fdi={"detect": True})
FULL["controllers"] = [c for c in FULL["controllers"] if c["type"] != "mpc"]
SECTION_KEYS = ["sensor", "estimator", "valves", "tank", "plant", "faults", "kicks", "fdi"]


def _section_fields(section: str) -> list[str]:
    from cdpr_damping.scenario import LISTS, SECTIONS
    from cdpr_damping.valves import TankSettings

    cls = {**SECTIONS, **LISTS, "tank": TankSettings}[section]
    return list(cls.keys())


section_edits = st.lists(
    st.tuples(st.sampled_from(SECTION_KEYS), st.integers(0, 100),
              st.one_of(values, st.just("none"), st.just(False))),
    min_size=1, max_size=3)


def _run_short(sc):
    spec = sc.controllers[0] if sc.controllers else None
    open_loop = experiment.run_open_loop(sc)
    logs = [open_loop] + ([experiment.run_controller(sc, spec)] if spec else [])
    return experiment.score(sc, logs, open_loop)


def _finite(metrics):
    for m in metrics:
        assert all(math.isfinite(v) or v == math.inf for v in m.T_d)
        assert math.isfinite(m.gas_s) and m.cost is not None and math.isfinite(m.cost)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(edits=section_edits)
# found by a random run: a pose noise std of 1e300 m squared to an infinite covariance, and the
# filter's Riccati solver raised numpy's "must not contain infs" (now refused: chk.STD_MAX)
@example(edits=[("sensor", 0, 1e300)])
@example(edits=[("estimator", 2, 1e300)])
# found by review: noises each within STD_MAX whose ratio leaves the filter's Riccati
# equation without a finite solution (scipy's LinAlgError; now refused naming [estimator])
@example(edits=[("sensor", 0, 1e6), ("estimator", 2, 0.0)])
@example(edits=[("sensor", 0, 1.0), ("estimator", 2, 0.0), ("estimator", 4, 1e-12)])
def test_real_robot_sections(edits):
    """Any field of [sensor], [estimator], [valves], [tank], [plant], [[faults]], [[kicks]],
    [fdi] set to any TOML value: a refusal naming the field, or a run with finite metrics."""
    data = copy.deepcopy(FULL)
    for section, index, value in edits:
        fields = _section_fields(section)
        name = fields[index % len(fields)]
        table = data[section][0] if section in ("faults", "kicks") else data[section]
        table[name] = value
    try:
        sc = scenario_from_dict(data, "fuzz.toml")
        metrics = _run_short(sc)
    except Exception as err:  # noqa: BLE001
        _refused_properly(err)
        return
    _finite(metrics)


CAMPAIGN = {"scenario": "real-robot", "controllers": ["PWM"], "cases": 2, "seed": 1,
            "t_end": 0.05, "budget": "wall",
            "sample": {"dx0": {"low": [-0.01, -0.01, -0.02], "high": [0.01, 0.01, 0.02]},
                       "seeds": True,
                       "kick": {"t": {"low": 0.0, "high": 0.03}, "duration": 0.01,
                                "wrench": {"low": [-2.0, -2.0, -0.2],
                                           "high": [2.0, 2.0, 0.2]}}}}
CAMPAIGN_PATHS = [p for p, _ in _paths(CAMPAIGN)]
sampled_fields = st.tuples(st.sampled_from(["sensor", "valves", "plant", "simulation", "tank",
                                            "fdi", "estimator"]),
                           st.integers(0, 100),
                           st.one_of(numbers, st.tuples(numbers, numbers).map(
                               lambda t: {"low": t[0], "high": t[1]})))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(edits=st.lists(st.tuples(st.integers(0, 10_000), values, st.booleans()), max_size=2),
       sampled=st.lists(sampled_fields, max_size=2))
def test_campaign_files(edits, sampled):
    """A campaign file with any edit and any sampled settings field: refused naming a field
    before anything runs, or every case runs with finite metrics (no row fails at run time
    for a value the loader let through)."""
    pytest.importorskip("pandas")
    from cdpr_damping.campaign.sampling import case_inputs
    from cdpr_damping.campaign.spec import campaign_from_dict
    from cdpr_damping.campaign.worker import Task, run_task

    data = _mutated(CAMPAIGN, CAMPAIGN_PATHS, edits, [])
    if isinstance(data.get("sample"), dict):
        for section, index, value in sampled:
            fields = [f for f in _section_fields(section) if f != "seed"] \
                if section not in ("simulation",) else ["h", "dt_out", "compute_delay"]
            data["sample"].setdefault(section, {})[fields[index % len(fields)]] = value
    try:
        c = campaign_from_dict(data, "fuzz-campaign.toml")
    except Exception as err:  # noqa: BLE001
        _refused_properly(err)
        return
    c = c.with_cases(min(c.cases, 2))
    for i in range(c.cases):
        for spec in c.controllers[:1]:
            if c.scenario.t_end > 0.2:
                return  # an edit made the runs long: the loader's verdict is what is tested
            row = run_task(Task(c.scenario, case_inputs(c, i), spec))
            assert row["status"] == "ok", row["error"]
            assert math.isfinite(row["J_cl"]) and math.isfinite(row["gas_s"])


TUNING = {"scenario": "paper-table3", "cases": 1, "seed": 1, "t_end": 0.05, "budget": "wall",
          "tune": {"controllers": ["PWM"], "trials": 1, "batch": 1,
                   "objectives": ["J_cl", "gas_s"],
                   "space": {"PWM": {"K_f": {"low": 5.0, "high": 2000.0, "log": True},
                                     "dead_zone": {"low": 0.0, "high": 0.5,
                                                   "per_axis": True}}}}}
TUNING_PATHS = [p for p, _ in _paths(TUNING)]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(edits=edits)
def test_tuning_files(edits):
    """A tuning file with any edit: refused naming a field, or a space whose corners are
    settings the controller accepts (every trial's settings are built from them)."""
    from cdpr_damping.campaign.tune import tuning_from_dict

    data = _mutated(TUNING, TUNING_PATHS, edits, [])
    try:
        tuning = tuning_from_dict(data, "fuzz-tune.toml")
    except Exception as err:  # noqa: BLE001
        _refused_properly(err)
        return
    assert tuning.trials >= 1 and tuning.objectives
    for spec in tuning.campaign.controllers:
        assert tuning.space[spec.name]


def test_the_fuzz_bases_run():
    """The unedited bases load and run (so an edit, not the base, decides each outcome)."""
    from cdpr_damping.campaign.spec import campaign_from_dict
    from cdpr_damping.campaign.tune import tuning_from_dict

    _finite(_run_short(scenario_from_dict(copy.deepcopy(FULL), "base.toml")))
    assert campaign_from_dict(copy.deepcopy(CAMPAIGN)).seeded_sections
    assert tuning_from_dict(copy.deepcopy(TUNING)).space["PWM"]
