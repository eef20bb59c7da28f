"""How the MPC deadline is enforced off line: the work budget by default, the wall clock when
asked (experiment.with_budget, the one definition; the CLI's --budget / --time-limit)."""

from __future__ import annotations

import pytest

from cdpr_damping.cli import _budget, build_parser
from cdpr_damping.errors import SettingsError
from cdpr_damping.experiment import BUDGETS, with_budget
from cdpr_damping.scenario import load_scenario


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("paper-table3")


def test_work_moves_the_deadline_to_the_work_budget(scenario):
    mpc = scenario.controller("MPC")
    assert mpc.settings.time_limit == 0.005 and mpc.settings.work_limit is None
    work = with_budget(mpc, "work")
    assert work.settings.time_limit is None and work.settings.work_limit == 0.005
    assert with_budget(mpc, "wall") is mpc
    pwm = scenario.controller("PWM")
    assert with_budget(pwm, "work") is pwm  # not an MPC: nothing to change
    assert BUDGETS == ("work", "wall")


def test_the_on_time_search_gets_its_share_of_the_deadline(scenario):
    """With bnb, an on-time MPC's deadline is worth DEADLINE_SHARE["semi"] of it in work (the
    binary search keeps all of it); Gurobi's WorkLimit has its own calibration and gets the
    deadline unchanged."""
    from cdpr_damping.solvers import available_solvers
    from cdpr_damping.solvers.bnb import DEADLINE_SHARE, work_for_deadline

    assert 0.0 < DEADLINE_SHARE["semi"] < DEADLINE_SHARE["binary"] == 1.0
    ot = scenario.controller("MPC").with_params(input="on-time")
    work = with_budget(ot, "work")
    assert work.settings.time_limit is None
    assert work.settings.work_limit == pytest.approx(0.004)  # the documented 4 ms of 5
    assert work.settings.work_limit == work_for_deadline(0.005, semi=True)
    assert with_budget(ot, "wall") is ot
    if "gurobi" in available_solvers:
        grb = ot.with_params(solver="gurobi")
        assert with_budget(grb, "work").settings.work_limit == 0.005


def test_bad_budgets_are_refused_before_anything_runs(scenario):
    with pytest.raises(SettingsError, match="budget"):
        with_budget(scenario.controller("MPC"), "cpu")
    daqp = scenario.controller("MPC").with_params(solver="daqp")
    with pytest.raises(SettingsError, match="daqp"):
        with_budget(daqp, "work")
    assert with_budget(daqp, "wall") is daqp


@pytest.mark.parametrize(("argv", "budget"), [
    ([], "work"),                          # the default: deterministic
    (["--time-limit", "0.002"], "wall"),   # a wall-clock deadline is the explicit choice
    (["--budget", "wall"], "wall"),
    (["--budget", "work", "--time-limit", "0.002"], "work"),
    (["--work-limit", "0.002"], "work"),
])
def test_compare_resolves_its_budget(argv, budget):
    args = build_parser().parse_args(["compare", *argv])
    assert _budget(args) == budget
