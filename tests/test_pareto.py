"""The fair fight's machinery: families added by a tuning file, held-out fronts, the table."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("optuna")
pytest.importorskip("pandas")

from cdpr_damping.campaign._toml import dumps  # noqa: E402
from cdpr_damping.campaign.pareto import (  # noqa: E402
    FrontPoint,
    StudyReport,
    dominance,
    gas_budget_table,
    load_report,
    run_study,
)
from cdpr_damping.campaign.tune import TuneFileError, load_tuning  # noqa: E402
from cdpr_damping.scenario import load_scenario  # noqa: E402

OBJ = ["T_d_worst", "damp_gas_s", "damp_switches", "hold_gas_rate"]


def fight_file(tmp_path, **tune):
    data = {"scenario": "paper-table3", "cases": 1, "seed": 7, "t_end": 2.0, "budget": "wall",
            "sample": {"dx0": {"low": [-0.01, -0.01, -0.02], "high": [0.01, 0.01, 0.02]}},
            "tune": {"controllers": ["PWM", "PWPF", "cMPC"], "trials": 2, "batch": 2,
                     "seed": 3, "output": "fight-tuned", "objectives": OBJ,
                     "heldout": {"seed": 8, "cases": 1},
                     "quick": {"trials": 1},
                     "families": [{"name": "PWPF", "type": "two-stage", "modulation": "pwpf"},
                                  {"name": "cMPC", "type": "continuous-mpc", "N": 5,
                                   "qp_solver": "scipy", "modulation": "sigma-delta"}],
                     "space": {"PWM": {"K_f": {"low": 50.0, "high": 500.0, "log": True}},
                               "PWPF": {"U_on": {"low": 0.3, "high": 1.0},
                                        "U_off_fraction": {"low": 0.0, "high": 0.8}},
                               "cMPC": {"Q_scale": {"low": 0.1, "high": 10.0, "log": True},
                                        "N": {"low": 3, "high": 6}}},
                     **tune}}
    path = tmp_path / "fight.toml"
    path.write_text(dumps(data))
    return path


@pytest.mark.slow
def test_study_end_to_end(tmp_path):
    tuning = load_tuning(fight_file(tmp_path))
    assert [s.name for s in tuning.campaign.controllers] == ["PWM", "PWPF", "cMPC"]
    assert tuning.quick_preset().trials == 1
    report = run_study(tuning, tmp_path / "out", executor="inline", quiet=True)
    scen = load_scenario(tmp_path / "out" / "fight-tuned.toml")  # the families' knee points
    knee = next(p for p in report.points if p.family == "PWPF" and p.knee)
    st = scen.controller("PWPF").settings
    assert st.U_off == pytest.approx(knee.params["U_off"], rel=1e-5) and st.U_off < st.U_on
    cm = next(p for p in report.points if p.family == "cMPC" and p.knee)
    assert scen.controller("cMPC").settings.Q[0][0] == pytest.approx(cm.params["Q"][0][0],
                                                                     rel=1e-5)
    for p in report.points:  # every training front point scored on the held-out case
        assert set(OBJ) <= set(p.heldout) and set(p.train) == set(OBJ)
    again = load_report(tmp_path / "out" / "heldout.json")
    assert [p.heldout["damp_gas_s"] for p in again.points] == pytest.approx(
        [p.heldout["damp_gas_s"] for p in report.points])
    text = (tmp_path / "out" / "fight.txt").read_text()
    assert "held-out" in text and "PWPF" in text
    assert (tmp_path / "out" / "pareto_damp_gas_s_T_d_worst.png").read_bytes()[:4] == \
        b"\x89PNG"
    json.loads((tmp_path / "out" / "heldout.json").read_text())
    # the same call again resumes: every tuning and held-out run is found kept, none is run
    kept = sorted((tmp_path / "out").rglob("*.parquet"))
    assert kept
    rerun = run_study(tuning, tmp_path / "out", executor="inline", quiet=True)
    assert sorted((tmp_path / "out").rglob("*.parquet")) == kept
    assert [p.heldout for p in rerun.points] == [p.heldout for p in report.points]


def test_family_errors(tmp_path):
    with pytest.raises(TuneFileError, match="tune.heldout.seed"):
        load_tuning(fight_file(tmp_path, heldout={"seed": 7}))
    with pytest.raises(TuneFileError, match="already in scenario"):
        load_tuning(fight_file(tmp_path, controllers=["PWM"], space={"PWM": {"K_f": {
            "low": 50.0, "high": 500.0}}}, families=[{"name": "PWM", "type": "two-stage"}]))
    with pytest.raises(TuneFileError, match="Q_scale"):
        load_tuning(fight_file(tmp_path, space={
            "PWM": {"Q_scale": {"low": 1.0, "high": 2.0}}, "PWPF": {"U_on": {"low": 0.3,
                                                                            "high": 1.0}},
            "cMPC": {"N": {"low": 3, "high": 6}}}))


def _pt(fam, typ, trial, gas, td, sw, hold):
    return FrontPoint(fam, typ, trial, False, {}, {}, {"damp_gas_s": gas, "T_d_worst": td,
                                                       "damp_switches": sw,
                                                       "hold_gas_rate": hold,
                                                       "hold_switch_rate": 1.0})


def test_budget_table_and_dominance_by_hand():
    pts = [_pt("PWM", "two-stage", 0, 1.0, 2.0, 100, 0.5),
           _pt("PWM", "two-stage", 1, 4.0, 0.5, 300, 0.9),
           _pt("MPC", "mpc", 0, 0.8, 1.0, 50, 0.1),   # dominates PWM 0
           _pt("MPC", "mpc", 1, 5.0, 0.6, 20, 0.1)]   # dominates nothing (more gas than PWM 1)
    rep = StudyReport(["T_d_worst"], pts, ["PWM", "MPC"], 1, 1, 1, 2)
    rows = {r["budget"]: r for r in gas_budget_table(rep, [0.9, 1.0, 4.0, 10.0])}
    assert rows[0.9]["rows"]["PWM"] is None and rows[0.9]["best"] == "MPC"
    assert rows[4.0]["rows"]["PWM"]["T_d_worst"] == 0.5 and rows[4.0]["best"] == "PWM"
    assert rows[10.0]["best"] == "PWM" and rows[10.0]["rows"]["MPC"]["T_d_worst"] == 0.6
    dom = dominance(rep)
    assert dom["counts"]["MPC"]["PWM"] == 1 and dom["counts"]["PWM"]["MPC"] == 0
    assert [(f, t) for f, t, _ in dom["undominated_two_stage"]] == [("PWM", 1)]
    assert math.isfinite(rows[1.0]["rows"]["MPC"]["T_d_worst"])


def test_shipped_fight_files_agree():
    from cdpr_damping.campaign.sampling import case_inputs
    from cdpr_damping.campaign.spec import load_campaign

    tuning = load_tuning("real-robot-tune")
    assert tuning.heldout_seed != tuning.campaign.seed
    assert len({s.name for s in tuning.campaign.controllers}) == 9  # with the on-time MPC
    held = tuning.heldout().campaign
    camp = load_campaign("real-robot-pareto")  # the knee points on the same held-out cases
    assert {s.name for s in camp.controllers} == {s.name for s in tuning.campaign.controllers}
    labels = camp.labels
    for i in range(3):
        assert case_inputs(camp, i).columns(labels) == case_inputs(held, i).columns(labels)
        assert case_inputs(camp, i).columns(labels) != case_inputs(tuning.campaign,
                                                                   i).columns(labels)
    quick = tuning.quick_preset()
    assert quick.trials < tuning.trials and quick.campaign.cases < tuning.campaign.cases


def test_case_means_of_the_study():
    from cdpr_damping.campaign.pareto import case_mean

    inf, nan = float("inf"), float("nan")
    # a tank that lasts 10 min at one case's rate and forever at another's (no gas): at the
    # mean rate it lasts 20 min
    assert case_mean("hold_minutes", np.array([10.0, inf]), 6.0) == pytest.approx(20.0)
    assert case_mean("hold_minutes", np.array([inf, inf]), 6.0) == inf
    assert case_mean("disturbances_per_tank", np.array([2.0, 6.0, nan]), 6.0) == \
        pytest.approx(3.0)
    assert case_mean("T_d_worst", np.array([0.5, inf]), 6.0) == pytest.approx(3.25)
    assert case_mean("damp_gas_s", np.array([0.2, nan, 0.4]), 6.0) == pytest.approx(0.3)
