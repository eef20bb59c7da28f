"""Tuning: a tiny Optuna budget writes a scenario that loads, reproducibly; bad files refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("optuna")
pytest.importorskip("pandas")

from cdpr_damping.campaign._toml import dumps  # noqa: E402
from cdpr_damping.campaign.tune import (  # noqa: E402
    TuneFileError,
    choose,
    load_tuning,
    run_tuning,
)
from cdpr_damping.scenario import load_scenario  # noqa: E402

SPACE = {"PWM": {"K_f": {"low": 5.0, "high": 2000.0, "log": True, "per_axis": True},
                 "dead_zone": {"low": 0.0, "high": 0.5}},
         "ST": {"K_f": {"low": 5.0, "high": 2000.0, "log": True},
                "on": {"low": 0.05, "high": 1.5},
                "off_fraction": {"low": 0.0, "high": 0.95}}}


def tuning_file(tmp_path, **tune):
    data = {"scenario": "paper-table3", "cases": 2, "seed": 7, "t_end": 1.0, "budget": "wall",
            "sample": {"dx0": {"low": [-0.03, -0.03, -0.05], "high": [0.03, 0.03, 0.05]}},
            "tune": {"controllers": ["PWM", "ST"], "trials": 3, "batch": 2, "seed": 3,
                     "output": "tiny-tuned", "space": SPACE, **tune}}
    path = tmp_path / "tune.toml"
    path.write_text(dumps(data))
    return path


@pytest.mark.slow
@pytest.mark.nokernels  # starts a worker while another compiles (conftest.py)
def test_tiny_tuning_writes_a_scenario_that_loads_and_is_reproducible(tmp_path):
    path = tuning_file(tmp_path)
    first = run_tuning(load_tuning(path), tmp_path / "a", executor="inline", quiet=True)
    again = run_tuning(load_tuning(path), tmp_path / "b", executor="inline", quiet=True)
    scen = load_scenario(tmp_path / "a" / "tiny-tuned.toml")
    assert scen.name == "tiny-tuned" and scen.t_end == 10.0  # the base scenario's duration
    pwm = first.studies[0]
    assert len(pwm.trials) == 3 and pwm.chosen in pwm.pareto
    chosen = pwm.chosen_params
    assert np.allclose(np.diag(scen.controller("PWM").settings.K_f), chosen["K_f"],
                       rtol=1e-5)
    st = scen.controller("ST").settings
    assert st.off < st.on  # off_fraction keeps the hysteresis band
    assert scen.controller("MPC").params == load_scenario("paper-table3").controller(
        "MPC").params  # untouched
    a = json.loads((tmp_path / "a" / "trials.json").read_text())["studies"]
    b = json.loads((tmp_path / "b" / "trials.json").read_text())["studies"]
    assert a == b  # seeded sampler, batches told in order: the same tuning
    assert (tmp_path / "a" / "pareto.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "a" / "tiny-tuned.toml").read_text() == \
        (tmp_path / "b" / "tiny-tuned.toml").read_text()
    assert again.studies[1].chosen == first.studies[1].chosen


@pytest.mark.parametrize(("tune", "field"), [
    ({"trials": 0}, "tune.trials"),
    ({"objectives": ["speed"]}, "tune.objectives"),
    ({"statistic": "max"}, "tune.statistic"),
    ({"controllers": ["PWM", "LQR"]}, "tune.controllers"),
    ({"controllers": [[]]}, "tune.controllers"),  # found by test_fuzz: a TypeError before
    ({"space": {"PWM": {"K_f": {"low": 5.0, "high": 1.0}}, "ST": SPACE["ST"]}},
     "tune.space.PWM.K_f.high"),
    ({"space": {"PWM": {"Q": {"low": 1.0, "high": 2.0}}, "ST": SPACE["ST"]}},
     "tune.space.PWM.Q"),
    ({"space": {"PWM": {"K_f": {"low": -1.0, "high": 2.0}}, "ST": SPACE["ST"]}},
     "tune.space.PWM.K_f"),
    ({"space": {"PWM": SPACE["PWM"]}}, "tune.space.ST"),
    ({"colour": 1}, "tune.colour"),
])
def test_bad_tuning_files_name_the_field(tmp_path, tune, field):
    path = tuning_file(tmp_path, **tune)
    with pytest.raises(TuneFileError) as info:
        load_tuning(path)
    assert str(path) in str(info.value) and f"'{field}" in str(info.value), str(info.value)


def test_choose_takes_the_pareto_point_nearest_the_ideal():
    front = {3: [1.0, 10.0], 5: [2.0, 2.0], 8: [10.0, 1.0]}
    assert choose(front, ["minimize", "minimize"]) == 5
    assert choose({1: [1.0, -5.0], 2: [2.0, -9.0]}, ["minimize", "maximize"]) in (1, 2)
    assert choose({}, ["minimize"]) is None


def test_the_mpc_weights_horizon_and_switch_penalty_can_be_tuned(tmp_path):
    data = {"scenario": "paper-table3", "cases": 1, "seed": 1, "t_end": 0.2, "budget": "wall",
            "tune": {"controllers": ["MPC"], "trials": 2, "batch": 2, "seed": 1,
                     "objectives": ["J_cl", "N_s"], "statistic": "median",
                     "space": {"MPC": {
                         "Q": {"low": 1e6, "high": 1e8, "log": True, "per_axis": True},
                         "r": {"low": 0.01, "high": 1.0, "log": True},
                         "switch_penalty": {"low": 0.0, "high": 1.0},
                         "N": {"low": 5, "high": 12}}}}}
    path = tmp_path / "mpc.toml"
    path.write_text(dumps(data))
    result = run_tuning(load_tuning(path), tmp_path / "out", executor="inline", quiet=True)
    (study,) = result.studies
    for trial in study.trials:
        p = trial["params"]
        assert isinstance(p["N"], int) and 5 <= p["N"] <= 12 and len(p["Q"]) == 3
        assert trial["values"] is not None
    mpc = load_scenario(tmp_path / "out" / "paper-table3-tuned.toml").controller("MPC")
    assert mpc.settings.N == study.chosen_params["N"]


def test_at_bound_names_the_values_at_their_search_bounds():
    from cdpr_damping.campaign.tune import ParamRange, at_bound

    space = {"dead_zone": ParamRange(0.0, 0.5, per_axis=True),
             "K_f": ParamRange(5.0, 2000.0, log=True)}
    raw = {"dead_zone_y": 0.2, "dead_zone_z": 0.0, "dead_zone_theta": 0.4999, "K_f": 5.1}
    notes = at_bound(raw, space, ("y", "z", "theta"))
    assert any(n.startswith("dead_zone_theta = 0.4999 at the upper bound 0.5") for n in notes)
    assert any(n.startswith("dead_zone_z = 0 at the lower bound 0") for n in notes)
    assert any(n.startswith("K_f = 5.1 at the lower bound 5") for n in notes)  # log scale
    assert not any("dead_zone_y" in n for n in notes)


def test_tuned_scenario_keeps_a_relative_robot_path(tmp_path):
    import shutil
    from importlib import resources

    from cdpr_damping.campaign.tune import write_tuned_scenario

    proj = tmp_path / "proj"
    (proj / "robots").mkdir(parents=True)
    src = resources.files("cdpr_damping") / "data" / "robots" / "planar-3c4t.toml"
    (proj / "robots" / "mine.toml").write_text(src.read_text())
    (proj / "scen.toml").write_text(
        'name = "mine"\nrobot = "robots/mine.toml"\ndx0 = [0.03, -0.02, 0.05]\nt_end = 1.0\n'
        'Ts = 0.01\n[[controllers]]\nname = "PWM"\ntype = "two-stage"\nmodulation = "pwm"\n')
    data = {"scenario": "scen.toml", "cases": 2, "seed": 7, "t_end": 1.0,
            "sample": {"dx0": {"low": [-0.03, -0.03, -0.05], "high": [0.03, 0.03, 0.05]}},
            "tune": {"controllers": ["PWM"], "trials": 2, "output": "mine-tuned",
                     "space": {"PWM": SPACE["PWM"]}}}
    (proj / "tune.toml").write_text(dumps(data))
    tuning = load_tuning(proj / "tune.toml")
    out = write_tuned_scenario(tuning, {"PWM": {"dead_zone": [0.1, 0.1, 0.1]}},
                               proj / "out" / "mine-tuned.toml")
    assert 'robot = "../robots/mine.toml"' in out.read_text()
    moved = tmp_path / "elsewhere"
    shutil.move(str(proj), moved)  # the project moves as a whole: the file still loads
    assert load_scenario(moved / "out" / "mine-tuned.toml").robot.name == "planar-3c4t"


def test_hold_scale_is_the_hold_band_as_a_fraction_of_the_settling_band(tmp_path):
    """``hold_scale`` sets the MPC's ``hold_band`` to that fraction of the scenario's own
    settling band (1 mm, 1 mm, 5 mrad here); per axis it is refused."""
    from cdpr_damping.campaign.tune import _settings

    space = {"MPC": {"r": {"low": 0.01, "high": 1.0}, "hold_scale": {"low": 0.0, "high": 1.5}},
             "PWM": SPACE["PWM"]}
    t = load_tuning(tuning_file(tmp_path, controllers=["PWM", "MPC"], space=space))
    band = t.campaign.scenario.settling_band
    np.testing.assert_allclose(band, [1e-3, 1e-3, 5e-3])
    spec = t.campaign.controllers[1]
    got = _settings(spec, t.space["MPC"], {"r": [0.1], "hold_scale": [0.4]}, band)
    np.testing.assert_allclose(got["hold_band"], [4e-4, 4e-4, 2e-3])
    assert spec.with_params(**got).settings.hold_band.tolist() == got["hold_band"]
    space["MPC"]["hold_scale"]["per_axis"] = True
    with pytest.raises(TuneFileError, match="tune.space.MPC.hold_scale"):
        load_tuning(tuning_file(tmp_path, controllers=["PWM", "MPC"], space=space))
