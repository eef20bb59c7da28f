"""Campaigns: sampling, files, execution, resume, failures, statistics (fast checks)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pd = pytest.importorskip("pandas")
pytest.importorskip("pyarrow")
pytest.importorskip("tqdm")

from cdpr_damping.campaign import (  # noqa: E402
    CampaignDirError,
    CampaignFileError,
    campaign_from_dict,
    campaign_store,
    case_inputs,
    load_campaign,
    run_campaign,
)
from cdpr_damping.campaign.columns import RUN_COLUMNS, result_columns  # noqa: E402
from cdpr_damping.campaign.sampling import apply_inputs, linear_energy  # noqa: E402
from cdpr_damping.campaign.spec import apply_budget  # noqa: E402
from cdpr_damping.campaign.stats import describe, quantile, summarize, win_rate  # noqa: E402
from cdpr_damping.campaign.worker import Task, run_task  # noqa: E402
from cdpr_damping.controllers.mpc import MPCSettings  # noqa: E402
from cdpr_damping.linear import linearize  # noqa: E402
from cdpr_damping.scenario import load_scenario  # noqa: E402

BOX = {"low": [-0.03, -0.03, -0.05], "high": [0.03, 0.03, 0.05]}


def small(**changes) -> dict:
    data = {"scenario": "paper-table3", "controllers": ["PWM", "ST"], "cases": 6, "seed": 3,
            "t_end": 1.0, "budget": "wall", "sample": {"dx0": BOX}}
    data.update(changes)
    return data


def write(path: Path, data: dict) -> Path:
    from cdpr_damping.campaign._toml import dumps

    path.write_text(dumps(data))
    return path


def table(campaign, out, fmt="parquet"):
    return campaign_store(campaign, Path(out), fmt).read()


def comparable(df):
    return df.drop(columns=list(RUN_COLUMNS)).reset_index(drop=True)


# -- sampling ----------------------------------------------------------------------------------
def test_case_inputs_are_a_pure_function_of_seed_and_index():
    c = campaign_from_dict(small(cases=5))
    big = c.with_cases(40)
    a = [case_inputs(c, i) for i in range(5)]
    b = [case_inputs(big, i) for i in reversed(range(5))][::-1]  # other count, other order
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.dx0, y.dx0)
    # the documented seed: SeedSequence(seed).spawn(cases)[i]
    child = np.random.SeedSequence(3).spawn(5)[4]
    from cdpr_damping.campaign.sampling import case_seed_sequence

    assert np.array_equal(child.generate_state(4), case_seed_sequence(3, 4).generate_state(4))
    dx = np.array([x.dx0 for x in a])
    assert np.all(dx >= np.array(BOX["low"])) and np.all(dx <= np.array(BOX["high"]))
    assert len({tuple(r) for r in dx}) == 5  # distinct cases
    other = campaign_from_dict(small(cases=5, seed=4))
    assert not np.array_equal(case_inputs(other, 0).dx0, a[0].dx0)


def test_adding_a_sampled_quantity_keeps_the_other_draws():
    c1 = campaign_from_dict(small())
    c2 = campaign_from_dict(small(sample={"dx0": BOX, "xdot0": {"low": [-0.1] * 3,
                                                                 "high": [0.1] * 3}}))
    assert np.array_equal(case_inputs(c1, 2).dx0, case_inputs(c2, 2).dx0)
    assert case_inputs(c1, 2).xdot0 is None and np.any(case_inputs(c2, 2).xdot0 != 0)


@pytest.mark.parametrize("state", ["pose", "velocity", "both"])
def test_energy_level_sampling_has_the_asked_energy(state):
    c = campaign_from_dict(small(sample={"energy": {"level": 0.05, "state": state}}))
    lm = linearize(c.scenario.robot)  # independent: the energy written out by hand
    for i in range(4):
        inp = case_inputs(c, i)
        dx, xd = inp.dx0, inp.xdot0
        e = 0.5 * dx @ lm.K_x @ dx + 0.5 * xd @ lm.M @ xd
        assert e == pytest.approx(0.05, rel=1e-9)
        assert inp.energy == pytest.approx(0.05, rel=1e-9)
        assert (not np.any(dx)) == (state == "velocity")  # the other part is zero
        assert (not np.any(xd)) == (state == "pose")
    assert linear_energy(c.scenario, np.zeros(3), np.zeros(3)) == 0.0


def test_apply_inputs_changes_only_the_sampled_fields():
    c = campaign_from_dict(small())
    inp = case_inputs(c, 1)
    sc = apply_inputs(c.scenario, inp)
    assert np.array_equal(sc.dx0, inp.dx0)
    assert np.array_equal(sc.xdot0, c.scenario.xdot0) and sc.t_end == 1.0


# -- files -------------------------------------------------------------------------------------
BAD = [
    ({"cases": 0}, "cases", "0"),
    ({"cases": 2.5}, "cases", "2.5"),
    ({"seed": -1}, "seed", "-1"),
    ({"budget": "cpu"}, "budget", "cpu"),
    ({"t_end": 1.0005}, "t_end", "1.0005"),
    ({"timeout": 0}, "timeout", "0"),
    ({"controllers": ["PWM", "LQR"]}, "controllers", "LQR"),
    ({"controllers": []}, "controllers", "[]"),
    ({"scenario": "no-such-scenario"}, "scenario", "no-such-scenario"),
    ({"colour": "red"}, "colour", "unknown key"),
    ({"sample": {"dx0": {"low": [0, 0], "high": [1, 1]}}}, "sample.dx0", "3 entries"),
    ({"sample": {"dx0": {"low": [0, 0, 0], "high": [1, -1, 1]}}}, "sample.dx0.high[1]", "-1"),
    ({"sample": {"dx0": {"lo": [0, 0, 0], "high": [1, 1, 1]}}}, "sample.dx0", "low"),
    ({"sample": {"energy": {"level": -1.0}}}, "sample.energy.level", "-1"),
    ({"sample": {"energy": {"level": 1.0, "state": "spin"}}}, "sample.energy.state", "spin"),
    ({"sample": {"energy": {"level": 1.0}, "dx0": BOX}}, "sample.dx0", "energy"),
    ({"sample": {"simulation": {"h": {"low": 0.0, "high": 0.001}}}}, "sample.simulation.h",
     "0"),
    ({"sample": {"simulation": {"colour": 1.0}}}, "sample.simulation.colour", "unknown"),
    ({"sample": {"gravity": 1.0}}, "sample.gravity", "unknown key"),
]


@pytest.mark.parametrize(("change", "field", "shown"), BAD)
def test_bad_campaign_files_name_the_file_field_and_value(tmp_path, change, field, shown):
    path = write(tmp_path / "bad.toml", small(**change))
    with pytest.raises(CampaignFileError) as info:
        load_campaign(path)
    text = str(info.value)
    assert str(path) in text and f"'{field}'" in text and shown in text, text


def test_cli_rejects_a_bad_file_with_one_error_line(tmp_path, capsys):
    from cdpr_damping.cli import main

    path = write(tmp_path / "bad.toml", small(cases=-3))
    assert main(["campaign", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: campaign file") and "cases" in err[0]
    assert not (tmp_path / "o").exists()  # nothing ran
    for flags in (["--workers", "0"], ["--executor", "tcp://x"], ["--timeout", "-1"]):
        with pytest.raises(SystemExit) as info:  # argparse: one error line, status 2
            main(["campaign", str(path), "--out", str(tmp_path / "o"), *flags])
        assert info.value.code == 2
        assert capsys.readouterr().err.strip().splitlines()[-1].startswith(
            "cdpr-damping campaign: error:")


@pytest.mark.parametrize("command", ["campaign", "tune"])
def test_cli_lists_the_shipped_files_and_needs_spec_and_out(command, tmp_path, capsys):
    from cdpr_damping.cli import main
    from cdpr_damping.tomlio import shipped_names

    assert main([command, "--list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [ln.split()[0] for ln in lines] == shipped_names("campaigns")
    kinds = {ln.split()[0]: ln.split()[1] for ln in lines}
    assert kinds["paper-table3-mc"] == "campaign" and kinds["paper-table3-tune"] == "tune"
    for argv, missing in (([], "spec, --out"), (["paper-table3-mc"], "--out"),
                          (["--out", str(tmp_path / "o")], "spec")):
        with pytest.raises(SystemExit) as info:
            main([command, *argv])
        assert info.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert err == (f"cdpr-damping {command}: error: the following arguments are "
                       f"required: {missing} (or --list)")
    assert not (tmp_path / "o").exists()


def test_relative_scenario_path_resolves_against_the_campaign_file(tmp_path):
    sub = tmp_path / "scen"
    sub.mkdir()
    text = load_scenario("paper-table3").source  # shipped
    assert "shipped" in text
    from importlib import resources

    src = (resources.files("cdpr_damping") / "data" / "scenarios" / "paper-table3.toml")
    (sub / "mine.toml").write_text(src.read_text().replace('name = "paper-table3"',
                                                           'name = "mine"'))
    path = write(tmp_path / "c.toml", small(scenario="scen/mine.toml"))
    assert load_campaign(path).scenario.name == "mine"


def test_budget_work_moves_the_time_limit_to_the_work_limit():
    spec = load_scenario("paper-table3").controller("MPC")
    if "work_limit" not in MPCSettings.keys():
        with pytest.raises(Exception, match="work_limit"):
            apply_budget(spec, "work")
        pytest.skip("MPCSettings.work_limit has not landed: budget = 'work' is refused")
    moved = apply_budget(spec, "work")
    assert moved.settings.time_limit is None
    assert moved.settings.work_limit == spec.settings.time_limit
    assert apply_budget(spec, "wall") is spec


# -- execution ---------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.nokernels  # starts a worker while another compiles (conftest.py)
def test_process_pool_and_inline_give_the_same_rows_and_a_case_alone_too(tmp_path):
    c = campaign_from_dict(small())
    r1 = run_campaign(c, tmp_path / "pool", executor="process", workers=2, quiet=True)
    r2 = run_campaign(c, tmp_path / "inline", executor="inline", quiet=True)
    assert r1.ran == r2.ran == 12 and r1.failed == 0
    a, b = table(c, tmp_path / "pool"), table(c, tmp_path / "inline")
    assert len(a) == 12 and set(a["status"]) == {"ok"}
    pd.testing.assert_frame_equal(comparable(a), comparable(b))
    # one case re-run alone, outside any campaign, gives its row
    row = run_task(Task(c.scenario, case_inputs(c, 4), c.scenario.controller("ST")))
    stored = a[(a["case"] == 4) & (a["controller"] == "ST")].iloc[0]
    for k in ("N_s", "T_d_y", "T_d_theta", "gas_s", "J_cl", "improvement_z", "dx0_y"):
        assert row[k] == stored[k], k
    assert stored["version"] and stored["git"]


@pytest.mark.slow
@pytest.mark.nokernels  # starts a worker while another compiles (conftest.py)
def test_dask_local_cluster_and_a_joined_cluster_give_the_same_rows(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    import contextlib
    import logging

    from cdpr_damping.campaign import runner

    levels: dict = {}
    real = runner.open_executor

    @contextlib.contextmanager
    def spy(*args, **kwargs):  # the levels of the workers' loggers, read in the workers
        with real(*args, **kwargs) as handle:
            if handle.kind == "dask":
                levels.update(handle.client.run(
                    lambda: logging.getLogger("distributed").getEffectiveLevel()))
            yield handle

    monkeypatch.setattr(runner, "open_executor", spy)
    c = campaign_from_dict(small(cases=3))
    # one worker (a worker to start is about 3 s of CPU; the rows' order across workers is
    # the process pool's test)
    run_campaign(c, tmp_path / "dask", executor="dask", workers=1, quiet=True)
    # a worker logs nothing below CRITICAL (no heartbeat traceback at Ctrl-C)
    assert len(levels) == 1 and set(levels.values()) == {logging.CRITICAL}, levels
    run_campaign(c, tmp_path / "inline", executor="inline", quiet=True)
    ref = comparable(table(c, tmp_path / "inline"))
    pd.testing.assert_frame_equal(comparable(table(c, tmp_path / "dask")), ref)
    # an existing cluster joined by address (here on the loopback), as --executor tcp://...
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None,
                                  host="127.0.0.1") as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        run = run_campaign(c, tmp_path / "tcp", executor=address, quiet=True)
        assert "Dask cluster at " + address in run.executor
    pd.testing.assert_frame_equal(comparable(table(c, tmp_path / "tcp")), ref)


def test_an_unreachable_scheduler_is_an_error_before_any_run(tmp_path):
    pytest.importorskip("distributed")
    from cdpr_damping.campaign.executors import ExecutorError, open_executor

    with pytest.raises(ExecutorError, match="cannot reach the Dask scheduler at tcp://"):
        with open_executor("dask://127.0.0.1:9", connect_timeout=1.0):
            pass


def test_rerun_recomputes_nothing_and_more_cases_extend(tmp_path):
    c = campaign_from_dict(small(cases=3))
    run_campaign(c, tmp_path, executor="inline", quiet=True)
    seen = []
    again = run_campaign(c, tmp_path, executor="inline", quiet=True, on_row=seen.append)
    assert again.ran == 0 and again.before == 6 and not seen
    more = run_campaign(c.with_cases(4), tmp_path, executor="inline", quiet=True,
                        on_row=seen.append)
    assert more.ran == 2 and {r["case"] for r in seen} == {3}
    assert json.loads((tmp_path / "campaign.json").read_text())["cases"] == 4


def test_a_directory_of_another_campaign_is_refused(tmp_path):
    c = campaign_from_dict(small(cases=2))
    run_campaign(c, tmp_path, executor="inline", quiet=True)
    with pytest.raises(CampaignDirError, match="seed"):
        run_campaign(campaign_from_dict(small(cases=2, seed=9)), tmp_path, quiet=True)
    with pytest.raises(CampaignDirError, match="--format parquet"):
        run_campaign(c, tmp_path, fmt="csv", quiet=True)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("mine")
    with pytest.raises(CampaignDirError, match="not empty"):
        run_campaign(c, tmp_path / "other", quiet=True)


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_a_failing_run_is_recorded_and_the_campaign_goes_on(tmp_path, monkeypatch, fmt):
    import cdpr_damping.experiment as experiment

    real = experiment.run_controller

    def flaky(scenario, spec, *args, **kwargs):
        if spec.name == "ST" and abs(scenario.dx0[0] - case_inputs(c, 2).dx0[0]) < 1e-15:
            raise RuntimeError("solver exploded")
        return real(scenario, spec, *args, **kwargs)

    c = campaign_from_dict(small(cases=4))
    monkeypatch.setattr(experiment, "run_controller", flaky)
    run = run_campaign(c, tmp_path, executor="inline", quiet=True, fmt=fmt)
    assert run.ran == 8 and run.failed == 1 and run.unfinished == 0
    df = table(c, tmp_path, fmt)
    bad = df[df["status"] == "failed"]
    assert list(bad["case"]) == [2] and list(bad["controller"]) == ["ST"]
    assert "RuntimeError: solver exploded" in bad["error"].iloc[0]
    assert math.isnan(bad["gas_s"].iloc[0]) and bad["dx0_y"].iloc[0] == case_inputs(c, 2).dx0[0]
    s = summarize(c, df)
    assert s["controllers"]["ST"]["failed"] == 1 and s["controllers"]["ST"]["ok"] == 3
    # a failed row is a finished row: resuming does not retry it, unless asked to
    monkeypatch.setattr(experiment, "run_controller", real)
    assert run_campaign(c, tmp_path, executor="inline", quiet=True, fmt=fmt).ran == 0
    seen = []
    again = run_campaign(c, tmp_path, executor="inline", quiet=True, fmt=fmt,
                         retry_failed=True, on_row=seen.append)
    assert again.ran == 1 and again.failed == 0 and again.before == 7
    assert [(r["case"], r["controller"]) for r in seen] == [(2, "ST")]
    df = table(c, tmp_path, fmt)
    assert len(df) == 8 and set(df["status"]) == {"ok"}  # the new row replaced the old
    assert run_campaign(c, tmp_path, executor="inline", quiet=True, fmt=fmt,
                        retry_failed=True).ran == 0


def test_a_run_over_the_timeout_is_recorded_as_failed(tmp_path, monkeypatch):
    """A driven clock, not the machine's speed: every reading of the timeout's clock advances it
    by 1 s, so a run with a 3.5 s timeout fails at its fourth progress check (about 5 % of the
    run apart, after the open loop's); the campaign records it, and goes on."""
    from cdpr_damping.campaign import worker

    c = campaign_from_dict(small(controllers=["PWM", "MPC"], cases=1, t_end=2.0, timeout=3.5))
    readings = iter(range(10**6))
    monkeypatch.setattr(worker, "_clock", lambda: float(next(readings)))
    run = run_campaign(c, tmp_path, executor="inline", quiet=True)
    df = table(c, tmp_path).set_index("controller")
    assert run.failed == 2 and set(df["status"]) == {"failed"}
    for name in ("PWM", "MPC"):
        assert df.loc[name, "error"] == "timeout: the run exceeded 3.5 s of wall-clock time"
        assert df.loc[name, "wall_s"] == 5.0  # t0, four checks (the fourth > 3.5 s), the row


@pytest.mark.slow
def test_a_run_under_its_timeout_is_not_failed(tmp_path):
    """The timeout check itself never fails a run that finishes inside it (a timeout no machine
    approaches: the runs take well under a second)."""
    c = campaign_from_dict(small(controllers=["PWM", "MPC"], cases=1, t_end=2.0,
                                 timeout=3600.0))
    run = run_campaign(c, tmp_path, executor="inline", quiet=True)
    df = table(c, tmp_path).set_index("controller")
    assert run.failed == 0 and set(df["status"]) == {"ok"}, df["error"].tolist()


# the re-run inline (the same store code resumes, and two fewer worker processes to start:
# about 3 s of CPU each time); a re-run in a process pool after SIGKILL of the driver (alone,
# not its process group) is test_reliability.py's kill -9 test
@pytest.mark.parametrize(("fmt", "sig", "resume"), [("csv", signal.SIGKILL, "inline"),
                                                    ("parquet", signal.SIGINT, "inline")])
@pytest.mark.slow
@pytest.mark.nokernels  # starts a worker while another compiles (conftest.py)
def test_resume_after_a_killed_campaign(tmp_path, fmt, sig, resume):
    """Kill (or Ctrl-C) the driver and its workers part way; the re-run completes each row
    exactly once, equal to an uninterrupted run."""
    # 20 short runs: the kill comes after 3, and the other 17 take far longer than the
    # test's next poll (20 ms) even on a starved machine (it must not finish before the kill)
    c_data = small(cases=10, t_end=1.0)
    spec = write(tmp_path / "c.toml", c_data)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cdpr_damping.cli", "campaign", str(spec), "--out", str(out),
           "--workers", "2", "--quiet", "--no-plots", "--format", fmt]
    # SIGINT at its default in the child: a shell's background job (`pytest ... &`) inherits
    # SIGINT ignored, and Python then never turns Ctrl-C into KeyboardInterrupt
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    c = load_campaign(spec)
    store = campaign_store(c, out, fmt)
    keys = [(i, n) for i in range(10) for n in ("PWM", "ST")]
    deadline = time.monotonic() + 120
    try:
        while len(store.done_keys(keys)) < 3:
            assert proc.poll() is None, "the campaign ended before it could be killed"
            assert time.monotonic() < deadline
            store._csv_keys = None
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, sig)  # the whole group, as a terminal's Ctrl-C does
        code = proc.wait(timeout=60)
    assert code == (130 if sig == signal.SIGINT else -signal.SIGKILL)
    store._csv_keys = None
    partial = len(store.done_keys(keys))
    assert 3 <= partial < 20
    if fmt == "csv":  # a line cut in the middle by a kill
        with open(out / "results.csv", "a") as fh:
            fh.write("7,PWM,ok,,12")
    seen = []
    run = run_campaign(c, out, executor=resume, workers=2, fmt=fmt, quiet=True,
                       on_row=seen.append)
    assert run.before == partial and run.ran == 20 - partial == len(seen)
    resumed = table(c, out, fmt)
    assert len(resumed) == 20 and not resumed.duplicated(["case", "controller"]).any()
    # equal to an uninterrupted run: the first 3 cases (rows from before and after the kill;
    # case i is the same whatever the number of cases)
    ref_c = c.with_cases(3)
    run_campaign(ref_c, tmp_path / "ref", executor="inline", fmt=fmt, quiet=True)
    head = resumed[resumed["case"] < 3]
    pd.testing.assert_frame_equal(comparable(head), comparable(table(ref_c, tmp_path / "ref",
                                                                     fmt)))


# -- statistics --------------------------------------------------------------------------------
def test_quantiles_and_worst_against_hand_computed_values():
    v = [4.0, 1.0, 3.0, 2.0, math.inf]  # sorted: 1 2 3 4 inf
    assert quantile(v, 0.5) == 3.0
    assert quantile(v, 0.1) == pytest.approx(1.4)  # h = 0.4: 1 + 0.4 (2 - 1)
    assert quantile(v, 0.75) == 4.0  # h = 3 exactly
    assert quantile(v, 0.9) == math.inf  # h = 3.6: towards inf
    assert quantile([2.0, 8.0], 0.25) == 3.5
    finite = np.array([0.3, 7.0, 2.5, 1.0, 9.0, 4.0])
    for q in (0.1, 0.37, 0.5, 0.9):
        assert quantile(finite, q) == pytest.approx(np.quantile(finite, q))
    d = describe([1.0, 2.0, math.nan, math.inf], "lower")
    assert d["n"] == 3 and d["never"] == 1 and d["worst"] == math.inf and d["best"] == 1.0
    assert d["median"] == 2.0 and d["mean"] == 1.5
    up = describe([10.0, -5.0, 20.0], "higher")
    assert up["worst"] == -5.0 and up["best"] == 20.0


def test_win_rates_against_hand_counts():
    a = [1.0, 2.0, 3.0, math.inf, 5.0, math.nan]
    b = [2.0, 2.0, 1.0, math.inf, 9.0, 1.0]
    w = win_rate(a, b, "lower")  # pairs 1-5: win, tie, loss, tie, win
    assert w == {"n": 5, "win": 0.4, "tie": 0.4, "loss": pytest.approx(0.2)}
    h = win_rate([10.0, 0.0], [5.0, 1.0], "higher")
    assert h["win"] == 0.5 and h["loss"] == 0.5


def test_summary_of_a_hand_made_table():
    c = campaign_from_dict(small(controllers=["PWM", "MPC"], cases=3))
    rows = []
    for case, (pwm, mpc) in enumerate([(100, 10), (200, 300), (300, 30)]):
        for name, ns in (("PWM", pwm), ("MPC", mpc)):
            rows.append({"case": case, "controller": name, "status": "ok", "N_s": ns,
                         "gas_s": ns / 100, "J_cl": 1.0, "T_d_y": 0.5, "T_d_z": 0.5,
                         "T_d_theta": math.inf if name == "PWM" else 0.1,
                         "improvement_y": 1.0, "improvement_z": 1.0,
                         "improvement_theta": float(case)})
    rows.append({"case": 5, "controller": "MPC", "status": "ok", "N_s": 0})  # beyond cases
    s = summarize(c, pd.DataFrame(rows))
    ns = s["controllers"]["MPC"]["metrics"]["N_s"]
    assert ns["median"] == 30 and ns["worst"] == 300 and ns["n"] == 3
    assert ns["p90"] == pytest.approx(30 + 0.8 * 270)
    td = s["controllers"]["PWM"]["metrics"]["T_d_theta"]
    assert td["median"] is None and td["never"] == 3  # inf in strict JSON
    w = s["win_rates"]["MPC vs PWM"]
    assert w["N_s"]["win"] == pytest.approx(2 / 3) and w["T_d_theta"]["win"] == 1.0
    assert w["J_cl"]["tie"] == 1.0
    json.dumps(s, allow_nan=False)  # strict JSON


def test_cli_campaign_writes_table_summary_and_figures(tmp_path, capsys):
    from cdpr_damping.cli import main

    spec = write(tmp_path / "c.toml", small(cases=3))
    out = tmp_path / "out"
    assert main(["campaign", str(spec), "--out", str(out), "--executor", "inline",
                 "--quiet", "--format", "csv"]) == 0
    text = capsys.readouterr().out
    assert "median [p10, p90] worst" in text and "T_d_theta" in text
    assert (out / "results.csv").exists() and (out / "summary.json").exists()
    for png in ("cdf.png", "gas_vs_T_d.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    meta = json.loads((out / "campaign.json").read_text())
    assert meta["format"] == "csv" and meta["campaign"]["seed"] == 3


def test_shipped_campaign_and_tuning_files_load():
    from cdpr_damping.campaign.tune import load_tuning

    if "work_limit" not in MPCSettings.keys():
        pytest.skip("MPCSettings.work_limit has not landed: the shipped files use budget "
                    "= 'work'")
    c = load_campaign("paper-table3-mc")
    assert c.cases == 200 and [s.name for s in c.controllers] == ["PWM", "ST", "MPC"]
    assert c.controllers[2].settings.time_limit is None
    t = load_tuning("paper-table3-tune")
    assert t.output == "paper-table3-tuned" and set(t.space) == {"PWM", "ST"}
    real = load_campaign("real-robot-mc")
    assert real.sample.kick is not None and set(real.seeded_sections) >= {"sensor", "valves"}


def test_the_shipped_tuned_scenario_is_paper_table3_with_other_two_stage_gains():
    base, tuned = load_scenario("paper-table3"), load_scenario("paper-table3-tuned")
    assert np.array_equal(base.dx0, tuned.dx0) and base.t_end == tuned.t_end
    assert tuned.controller("MPC").params == base.controller("MPC").params
    for name in ("PWM", "ST"):
        assert tuned.controller(name).settings.modulation == \
            base.controller(name).settings.modulation
        assert np.all(np.diag(tuned.controller(name).settings.K_f) < 100.0)


hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_finite = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(low=st.lists(_finite, min_size=3, max_size=3),
       width=st.lists(st.floats(-0.5, 0.5, allow_nan=False), min_size=3, max_size=3))
def test_any_box_is_sampled_inside_or_refused_naming_the_component(low, width):
    high = [lo + w for lo, w in zip(low, width, strict=True)]
    data = small(cases=3, sample={"xdot0": {"low": low, "high": high}})
    bad = [j for j in range(3) if high[j] < low[j]]
    if bad:
        with pytest.raises(CampaignFileError, match=rf"'sample\.xdot0\.high\[{bad[0]}\]'"):
            campaign_from_dict(data, "h.toml")
        return
    c = campaign_from_dict(data, "h.toml")
    for i in range(3):
        x = case_inputs(c, i).xdot0
        assert np.all(x >= np.array(low)) and np.all(x <= np.array(high))


# -- the real-robot sections: plant changes, kicks, noise seeds ----------------------------------
def test_plant_changes_are_drawn_checked_and_applied(tmp_path):
    sample = {"dx0": BOX, "plant": {"mass": {"low": 0.9, "high": 1.1}, "anchor_error": 0.002}}
    c = campaign_from_dict(small(sample=sample))
    masses = [case_inputs(c, i).sections["plant"]["mass"] for i in range(6)]
    assert all(0.9 <= m <= 1.1 for m in masses) and len(set(masses)) == 6
    sc = apply_inputs(c.scenario, case_inputs(c, 2))
    assert sc.plant.mass == masses[2] and sc.plant.anchor_error == 0.002
    cols = case_inputs(c, 2).columns(c.labels)
    assert cols["plant_mass"] == masses[2] and cols["plant_anchor_error"] == 0.002
    for bad, field in (({"mass": {"low": -1.0, "high": 1.0}}, "sample.plant.mass"),
                       ({"colour": 1.0}, "sample.plant.colour"),
                       ({"seed": 3}, "sample.plant.seed")):
        path = write(tmp_path / "bad.toml", small(sample={"plant": bad}))
        with pytest.raises(CampaignFileError, match=rf"'{field}'"):
            load_campaign(path)


def test_a_fixed_value_that_is_no_number_is_set_in_every_case(tmp_path):
    """``[sample.fdi] kick_rival = "fit"``: a string (or a boolean) is the same in every case,
    applied to the section and kept as a column; the section's own check refuses a bad one
    before anything runs, naming the field. The shipped kickfit campaigns are the calibrated
    ones with the option, case for case."""
    sample = {"dx0": BOX, "fdi": {"kick_rival": "fit", "reconfigure": False}}
    c = campaign_from_dict(small(scenario="real-robot", sample=sample, controllers=["PWM"],
                                 t_end=0.5))
    for i in (0, 3):
        sc = apply_inputs(c.scenario, case_inputs(c, i))
        assert sc.fdi.kick_rival == "fit" and sc.fdi.reconfigure is False
        cols = case_inputs(c, i).columns(c.labels)
        assert cols["fdi_kick_rival"] == "fit" and cols["fdi_reconfigure"] == "false"
    assert c.scenario.fdi.kick_rival == "significance"  # the base scenario is untouched
    for fmt in ("parquet", "csv"):  # the text columns stored and read back
        c1 = c.with_cases(1)
        run_campaign(c1, tmp_path / fmt, executor="inline", quiet=True, fmt=fmt)
        df = table(c1, tmp_path / fmt, fmt)
        assert set(df["fdi_kick_rival"]) == {"fit"} and set(df["fdi_reconfigure"]) == {"false"}
        assert set(df["status"]) == {"ok"}, df["error"].tolist()
    for bad, field, problem in (
            ({"kick_rival": "bogus"}, "sample.fdi.kick_rival", "must be one of"),
            ({"reconfigure": "yes"}, "sample.fdi.reconfigure", "")):
        path = write(tmp_path / "bad.toml", small(scenario="real-robot", sample={"fdi": bad}))
        with pytest.raises(CampaignFileError, match=rf"'{field}': {problem}"):
            load_campaign(path)
    data = Path(__file__).resolve().parents[1] / "benchmarks" / "data"
    for kind in ("false-alarms", "delays"):
        base = load_campaign(data / f"fdi-{kind}-calibrated.toml")
        fit = load_campaign(data / f"fdi-{kind}-calibrated-kickfit.toml")
        a = apply_inputs(base.scenario, case_inputs(base, 7))
        b = apply_inputs(fit.scenario, case_inputs(fit, 7))
        da, db = a.to_dict(), b.to_dict()
        assert db.pop("fdi") == a.fdi.replace(kick_rival="fit").to_dict()
        da.pop("fdi")
        assert {k: v for k, v in db.items() if k != "name"} == \
            {k: v for k, v in da.items() if k != "name"}


def test_a_sampled_kick_acts_at_its_time():
    from cdpr_damping.experiment import run_open_loop

    kick = {"t": {"low": 0.3, "high": 0.6}, "duration": 0.05,
            "wrench": {"low": [-5.0, -5.0, -0.5], "high": [5.0, 5.0, 0.5]}}
    c = campaign_from_dict(small(sample={"kick": kick}))
    inp = case_inputs(c, 1)
    assert 0.3 <= inp.kick["t"] <= 0.6 and inp.kick["duration"] == 0.05
    kicked = apply_inputs(c.scenario, inp)
    (k,) = kicked.kicks
    assert k.t == inp.kick["t"] and np.array_equal(k.wrench, inp.kick["wrench"])
    a, b = run_open_loop(c.scenario), run_open_loop(kicked)
    before = a.t < k.t - 1e-9
    assert np.array_equal(a.dx[before], b.dx[before])  # nothing happens before the kick
    assert np.abs(a.dx[-1] - b.dx[-1]).max() > 1e-4  # and it shows after
    for bad, field in (({**kick, "t": 2.0}, "sample.kick.t"),
                       ({**kick, "duration": 0.0}, "sample.kick.duration"),
                       ({**kick, "wrench": [1.0, 2.0]}, "sample.kick.wrench")):
        with pytest.raises(CampaignFileError, match=rf"'{field}'"):
            campaign_from_dict(small(sample={"kick": bad}), "k.toml")


def test_noise_seeds_are_drawn_per_case_and_make_runs_repeatable():
    sample = {"dx0": BOX, "seeds": True, "plant": {"anchor_error": 0.0005},
              "valves": {"thrust_scatter": 0.1}}
    c = campaign_from_dict(small(sample=sample, cases=3))
    assert set(c.seeded_sections) == {"plant", "valves"}  # the sensor draws nothing here
    seeds = [case_inputs(c, i).seeds for i in range(3)]
    assert seeds[0] != seeds[1] and case_inputs(c, 1).seeds == seeds[1]
    spec = c.scenario.controller("PWM")
    row_a = run_task(Task(c.scenario, case_inputs(c, 1), spec))
    row_b = run_task(Task(c.scenario, case_inputs(c, 1), spec))
    row_c = run_task(Task(c.scenario, case_inputs(c, 2), spec))
    assert row_a["status"] == "ok", row_a["error"]
    assert row_a["seed_valves"] == seeds[1]["valves"]
    assert row_a["J_cl"] == row_b["J_cl"] and row_a["N_s"] == row_b["N_s"]
    assert row_a["J_cl"] != row_c["J_cl"]


@pytest.mark.slow
def test_mpc_rows_under_the_work_budget_do_not_depend_on_the_load(tmp_path):
    """budget = "work": the same MPC rows on an idle worker, a loaded one and a pool."""
    if "work_limit" not in MPCSettings.keys():
        pytest.skip("MPCSettings.work_limit has not landed: no deterministic MPC budget yet")
    c = campaign_from_dict(small(controllers=["MPC"], cases=2, t_end=1.0, budget="work"))
    assert c.controllers[0].settings.time_limit is None
    run_campaign(c, tmp_path / "idle", executor="inline", quiet=True)
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        run_campaign(c, tmp_path / "loaded", executor="inline", quiet=True)
        run_campaign(c, tmp_path / "pool", executor="process", workers=2, quiet=True)
    finally:
        burner.kill()
        burner.wait()
    ref = comparable(table(c, tmp_path / "idle"))
    for name in ("loaded", "pool"):  # plans, statuses, metrics: all equal
        pd.testing.assert_frame_equal(comparable(table(c, tmp_path / name)), ref)


def test_a_missing_extra_is_one_error_line_with_the_install_hint(tmp_path, monkeypatch, capsys):
    import importlib

    from cdpr_damping.campaign import _deps
    from cdpr_damping.cli import main

    real = importlib.import_module

    def no_tqdm(name, *a, **k):
        if name == "tqdm":
            raise ImportError("No module named 'tqdm'")
        return real(name, *a, **k)

    monkeypatch.setattr(_deps.importlib, "import_module", no_tqdm)
    spec = write(tmp_path / "c.toml", small(cases=1))
    assert main(["campaign", str(spec), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: tqdm is needed") and 'cdpr-damping[campaign]' in err[-1]


def test_rows_count_the_fault_declarations_and_the_kicks_found(tmp_path):
    from cdpr_damping.disturbances import Kick
    from cdpr_damping.fdi import FaultDetectionSettings
    from cdpr_damping.valves import FaultSettings

    c = campaign_from_dict(small(controllers=["PWM"], cases=1, t_end=1.5))
    base = case_inputs(c, 0)
    stuck = (FaultSettings(valve=1, kind="stuck_open", t=0.5),)
    push = (Kick(t=0.8, duration=0.05, wrench=[5.0, -4.0, 0.1]),)  # beyond any valve
    on, off = FaultDetectionSettings(), FaultDetectionSettings(detect=False)
    for faults, kicks, fdi, declared, found in (((), (), on, 0, 0), (stuck, (), on, 1, 0),
                                                ((), push, on, 0, 1), ((), (), off, None, None)):
        sc = c.scenario.replace(faults=faults, kicks=kicks, fdi=fdi)
        row = run_task(Task(sc, base, c.controllers[0]))
        assert row["status"] == "ok", row["error"]
        for name, expected in (("fdi_declarations", declared), ("fdi_kicks", found)):
            got = row[name]
            assert (got is None or (isinstance(got, float) and math.isnan(got))) \
                if expected is None else got == expected, (name, got, expected)


@pytest.mark.slow
@pytest.mark.nokernels  # starts a worker while another compiles (conftest.py)
def test_figures_are_redrawn_only_when_the_results_change(tmp_path, capsys):
    """A re-run with nothing to do does not redraw the same figures; new rows, a missing
    figure or --redraw-plots do."""
    from cdpr_damping.campaign.cli import finish_campaign

    c = campaign_from_dict(small(cases=2, t_end=0.5))
    run_campaign(c, tmp_path, executor="inline", quiet=True)
    finish_campaign(c, tmp_path, "parquet")
    cdf = tmp_path / "cdf.png"
    assert cdf.is_file() and "wrote" in capsys.readouterr().out
    drawn = cdf.stat().st_mtime_ns
    finish_campaign(c, tmp_path, "parquet")  # nothing changed
    assert "figures up to date" in capsys.readouterr().out and cdf.stat().st_mtime_ns == drawn
    finish_campaign(c, tmp_path, "parquet", redraw=True)  # asked for
    assert f"wrote {cdf}" in capsys.readouterr().out
    run_campaign(c.with_cases(3), tmp_path, executor="inline", quiet=True)  # new rows
    finish_campaign(c.with_cases(3), tmp_path, "parquet")
    assert f"wrote {cdf}" in capsys.readouterr().out
    cdf.unlink()  # a figure gone
    finish_campaign(c.with_cases(3), tmp_path, "parquet")
    assert cdf.is_file()


def test_the_run_columns_are_columns_of_the_table():
    """What a comparison of rows leaves out (``RUN_COLUMNS``) names columns that exist."""
    names = {col.name for col in result_columns(("y", "z", "theta"), [])}
    assert set(RUN_COLUMNS) <= names and {"N_s", "T_d_worst", "case"} <= names - set(RUN_COLUMNS)
