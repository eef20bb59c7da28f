"""Reliability under bad input and runtime faults (issue 22): every failing class has a test.

Contradictory settings, sampled spaces, damaged and unwritable outputs, runs lost or left
behind (Ctrl-C, kill -9, a killed worker, a damaged part), errors that name the right thing,
API misuse, and TOML that can say everything the settings can.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

pd = pytest.importorskip("pandas")
pytest.importorskip("pyarrow")
pytest.importorskip("tqdm")

from cdpr_damping.campaign import (  # noqa: E402
    CampaignFileError,
    campaign_from_dict,
    campaign_store,
    load_campaign,
    run_campaign,
)
from cdpr_damping.campaign._toml import dumps  # noqa: E402
from cdpr_damping.campaign.columns import RUN_COLUMNS  # noqa: E402
from cdpr_damping.errors import FileError, SettingsError  # noqa: E402
from cdpr_damping.scenario import load_scenario, scenario_from_dict  # noqa: E402
from cdpr_damping.tomlio import data_dir  # noqa: E402

#: Columns that depend on where and when a run executed, not on what it computed.
BOX = {"low": [-0.03, -0.03, -0.05], "high": [0.03, 0.03, 0.05]}
PAPER = tomllib.loads((data_dir("scenarios") / "paper-table3.toml").read_text())


def small(**changes) -> dict:
    data = {"scenario": "paper-table3", "controllers": ["PWM", "ST"], "cases": 4, "seed": 5,
            "t_end": 0.5, "budget": "wall", "sample": {"dx0": BOX}}
    data.update(changes)
    return data


def write(path: Path, data: dict) -> Path:
    path.write_text(dumps(data))
    return path


def rows(campaign, out, fmt="parquet"):
    df = campaign_store(campaign, Path(out), fmt).read()
    return df.drop(columns=list(RUN_COLUMNS)).reset_index(drop=True)


def reference(campaign, tmp_path, fmt="parquet"):
    out = tmp_path / f"ref-{fmt}"
    run_campaign(campaign, out, executor="inline", fmt=fmt, quiet=True)
    return rows(campaign, out, fmt)


def scenario(**changes) -> dict:
    data = {k: v for k, v in PAPER.items()}
    data.update(changes)
    return data


def refused(data: dict, field: str):
    with pytest.raises(FileError) as info:
        scenario_from_dict(data, "s.toml")
    assert info.value.field == field, str(info.value)
    assert "s.toml" in str(info.value)
    return info.value


# -- contradictory or ineffective settings -----------------------------------------------------
def test_two_faults_on_one_valve_are_refused():
    two = [{"valve": 2, "kind": "degraded", "t": 0.5, "factor": 0.5},
           {"valve": 2, "kind": "degraded", "t": 0.5, "factor": 0.5}]
    err = refused(scenario(faults=two), "faults[1].valve")
    assert "faults[0]" in str(err)
    other = [{"valve": 1, "kind": "stuck_closed", "t": 0.2},
             {"valve": 1, "kind": "stuck_open", "t": 0.2}]
    refused(scenario(faults=other), "faults[1].valve")
    ok = [{"valve": 1, "kind": "stuck_closed"}, {"valve": 2, "kind": "stuck_open"}]
    assert len(scenario_from_dict(scenario(faults=ok)).faults) == 2


def test_an_event_after_t_end_is_refused_by_one_rule_for_scenario_and_campaign(tmp_path):
    refused(scenario(faults=[{"valve": 1, "t": 10.0}]), "faults[0].t")
    refused(scenario(kicks=[{"t": 12.0, "wrench": [1.0, 0.0, 0.0]}]), "kicks[0].t")
    scenario_from_dict(scenario(kicks=[{"t": 9.99, "wrench": [1.0, 0.0, 0.0]}]))
    kick = {"t": {"low": 0.1, "high": 0.5}, "duration": 0.01, "wrench": [1.0, 0.0, 0.0]}
    with pytest.raises(CampaignFileError) as info:
        campaign_from_dict(small(sample={"kick": kick}))  # t_end = 0.5
    assert info.value.field == "sample.kick.t"
    assert "before the end of the run" in str(info.value)  # the scenario's words
    # a campaign t_end that ends the run before one of the scenario's faults
    sc = write(tmp_path / "f.toml", scenario(robot="planar-3c4t",
                                            faults=[{"valve": 1, "t": 2.0}]))
    with pytest.raises(CampaignFileError) as info:
        campaign_from_dict(small(scenario=str(sc), t_end=1.0))
    assert info.value.field == "t_end" and "faults[0].t" in str(info.value)


def test_a_sensor_without_a_kalman_estimator_is_refused():
    err = refused(scenario(sensor={"pose_noise": 0.001, "latency": 0.005}), "sensor")
    assert "kalman" in str(err)
    scenario_from_dict(scenario(sensor={"pose_noise": 0.001, "latency": 0.005},
                                estimator={"type": "kalman"}))


def test_valve_delays_beyond_the_mpc_horizon_are_refused():
    mpc = next(i for i, c in enumerate(PAPER["controllers"]) if c["type"] == "mpc")
    N = PAPER["controllers"][mpc]["N"]
    Ts = PAPER["Ts"]
    delay = min(1.0, N * Ts + 0.01)
    err = refused(scenario(valves={"delay_open": delay, "delay_close": delay}),
                  f"controllers[{mpc}].N")
    assert "never fire" in str(err)
    scenario_from_dict(scenario(valves={"delay_open": delay, "delay_close": delay,
                                        "known": False}))  # the MPC is not told: it fires
    # every controller with a horizon, not the MPC alone: the continuous MPC plans with the
    # same delays (audit: N = 5 with 0.1 s delays was accepted and never fired)
    cmpc = {"name": "cMPC", "type": "continuous-mpc", "N": 5}
    slow = {"delay_open": 0.1, "delay_close": 0.1}
    err = refused(scenario(controllers=[PAPER["controllers"][0], cmpc], valves=slow),
                  "controllers[1].N")
    assert "never fire" in str(err) and "N > 10" in str(err)
    scenario_from_dict(scenario(controllers=[PAPER["controllers"][0], {**cmpc, "N": 11}],
                                valves=slow))


def test_valves_that_leave_no_on_time_pulse_are_refused_at_load():
    """An on-time MPC whose shortest pulse does not fit the valves' minimum gap in a period
    is refused when the scenario loads (and by ``simulate()``), naming the controller's
    input: it used to load and fail at its first step, naming ``min_pulse``."""
    ot = {"name": "MPC-ot", "type": "mpc", "N": 10, "input": "on-time"}
    tight = {"min_on": 2e-3, "min_off": 9e-3}
    err = refused(scenario(controllers=[PAPER["controllers"][0], ot], valves=tight),
                  "controllers[1].input")
    assert "min_off = 0.009" in str(err) and "binary" in str(err)
    scenario_from_dict(scenario(controllers=[PAPER["controllers"][0], ot],
                                valves={**tight, "min_off": 7e-3}))  # 2 ms fit in 3 ms
    scenario_from_dict(scenario(controllers=[PAPER["controllers"][0],
                                             {**ot, "input": "binary"}], valves=tight))
    from cdpr_damping.controllers.mpc import MPCController
    from cdpr_damping.robotfile import load_robot
    from cdpr_damping.simulate import simulate
    from cdpr_damping.valves import ValveSettings

    with pytest.raises(SettingsError, match=r"controller\.input"):
        simulate(load_robot("planar-3c4t"), MPCController(input="on-time", N=10),
                 np.zeros(3), t_end=0.05, valves=ValveSettings(**tight))


def test_seeds_true_needs_something_random():
    with pytest.raises(CampaignFileError) as info:
        campaign_from_dict(small(sample={"dx0": BOX, "seeds": True}))
    assert info.value.field == "sample.seeds" and "nothing random" in str(info.value)
    c = campaign_from_dict(small(sample={"seeds": True,
                                         "valves": {"thrust_scatter": 0.05}}))
    assert c.seeded_sections == ["valves"]


@pytest.mark.parametrize(("section", "fields", "field"), [
    ("valves", {"min_on": {"low": 0.0, "high": 0.05}}, "sample.valves.min_on"),
    ("simulation", {"compute_delay": {"low": 0.0, "high": 0.02}},
     "sample.simulation.compute_delay"),
    ("valves", {"rise_time": {"low": 0.0, "high": 0.011}}, "sample.valves.rise_time"),
])
def test_sampled_ranges_are_checked_against_the_scenario_rules(section, fields, field):
    with pytest.raises(CampaignFileError) as info:
        campaign_from_dict(small(sample={section: fields}))
    assert info.value.field == field, str(info.value)
    assert "high end" in str(info.value)


def test_two_sampled_fields_that_interact_are_checked_at_every_corner():
    # each end alone is fine (against the other's scenario value) and so are all-low and
    # all-high; the corner regulator high, pressure low is not: it failed cases at run time
    tank = {"regulator": {"low": 3e5, "high": 9e5}, "pressure": {"low": 6.5e5, "high": 9.5e5}}
    data = small(scenario="real-robot", controllers=["PWM"], sample={"tank": tank})
    with pytest.raises(CampaignFileError) as info:
        campaign_from_dict(data, "c.toml")
    text = str(info.value)
    assert info.value.field == "sample.tank.regulator", text
    assert "corner" in text and "c.toml" in text
    assert "sample.tank.regulator = 900000.0 (high)" in text
    assert "sample.tank.pressure = 650000.0 (low)" in text
    tank["regulator"]["high"] = 6e5  # below every pressure the box holds: accepted
    campaign_from_dict(data)


def test_the_corners_checked_are_all_of_a_small_box_and_a_fixed_sample_of_a_large_one():
    from cdpr_damping.campaign.spec import _corners

    assert sorted(_corners(3, 6, 64)) == [(a, b, c) for a in (0, 1) for b in (0, 1)
                                          for c in (0, 1)]
    big = _corners(20, 6, 64)
    assert big == _corners(20, 6, 64) and 32 <= len(big) <= 64 and len(set(big)) == len(big)
    assert all(len(c) == 20 for c in big)


def test_a_sampled_sensor_rate_is_checked_before_anything_runs():
    # any rate is a valid frame rate (frames at their exact instants), 333 Hz included
    campaign_from_dict(small(scenario="real-robot", controllers=["PWM"],
                             sample={"sensor": {"rate": {"low": 100.0, "high": 333.0}}}))
    # but a frame less often than every 10 controller periods is refused up front
    data = small(scenario="real-robot", controllers=["PWM"],
                 sample={"sensor": {"rate": {"low": 5.0, "high": 333.0}}})
    with pytest.raises(CampaignFileError) as info:
        campaign_from_dict(data)
    assert info.value.field == "sample.sensor.rate", str(info.value)


# -- damaged results ---------------------------------------------------------------------------
def test_damaged_parquet_parts_are_set_aside_and_run_again(tmp_path):
    c = campaign_from_dict(small())
    ref = reference(c, tmp_path)
    out = tmp_path / "out"
    run_campaign(c, out, executor="inline", quiet=True)
    store = campaign_store(c, out, "parquet")
    garbage = store.path / store.part_name(1, "PWM")
    garbage.write_bytes(b"this is not parquet at all")
    cut = store.path / store.part_name(2, "ST")
    cut.write_bytes(cut.read_bytes()[:-20])
    swapped = store.path / store.part_name(3, "PWM")  # a whole part of another row
    swapped.write_bytes((store.path / store.part_name(0, "PWM")).read_bytes())
    assert len(store.read()) == 5  # reading alone sets the damaged parts aside
    run = run_campaign(c, out, executor="inline", quiet=True)
    assert run.before == 5 and run.ran == 3 and run.unfinished == 0
    pd.testing.assert_frame_equal(rows(c, out), ref)
    assert sorted(p.name for p in store.path.glob(".damaged-*")) == sorted(
        f".damaged-{p.name}" for p in (garbage, cut, swapped))


def test_a_foreign_file_among_the_parquet_parts_is_set_aside_not_read(tmp_path):
    c = campaign_from_dict(small(cases=2))
    ref = reference(c, tmp_path)
    out = tmp_path / "out"
    run_campaign(c, out, executor="inline", quiet=True)
    store = campaign_store(c, out, "parquet")
    (store.path / "extra.parquet").write_text("junk\n")  # not a part: a file copied in
    (store.path / "notes").mkdir()  # a directory the dataset reader would descend into
    (store.path / "notes" / "a.parquet").write_text("junk\n")
    run = run_campaign(c, out, executor="inline", quiet=True)  # resumes, nothing to do
    assert run.before == 4 and run.ran == 0 and run.unfinished == 0
    assert sum("extra.parquet: not a result part" in n for n in run.notes) == 1, run.notes
    assert any(n.startswith("notes: not a result part") for n in run.notes), run.notes
    pd.testing.assert_frame_equal(rows(c, out), ref)
    assert {p.name for p in store.path.glob(".foreign-*")} == {".foreign-extra.parquet",
                                                               ".foreign-notes"}
    assert len(pd.read_parquet(store.path)) == 4  # the directory reads as one dataset again
    # a foreign file that appears while the store is open is not read either
    (store.path / "late.parquet").write_text("junk\n")
    assert len(store.read()) == 4


def test_a_csv_of_other_columns_is_refused_naming_the_file(tmp_path, capsys):
    from cdpr_damping import cli

    data = small(cases=1)
    spec = str(write(tmp_path / "c.toml", data))
    out = tmp_path / "out"
    args = ["campaign", spec, "--out", str(out), "--executor", "inline", "--format", "csv",
            "--quiet", "--no-plots"]
    assert cli.main(args) == 0
    path = out / "results.csv"
    lines = path.read_text().splitlines(keepends=True)
    lines[0] = lines[0].replace("controller", "kontroller").replace("status", "state")
    path.write_text("".join(lines))
    before = path.read_bytes()
    capsys.readouterr()
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and "Traceback" not in err, err
    assert str(path) in err and "controller" in err and "kontroller" in err, err
    assert path.read_bytes() == before  # refused, not rewritten


def test_a_garbled_csv_line_is_dropped_and_run_again(tmp_path):
    c = campaign_from_dict(small())
    ref = reference(c, tmp_path, "csv")
    out = tmp_path / "out"
    run_campaign(c, out, executor="inline", quiet=True, fmt="csv")
    path = out / "results.csv"
    lines = path.read_text().splitlines(keepends=True)
    lines[3] = lines[3].replace(",ok,", ",ok,\x00garbage,", 1)  # one cell too many
    lines[5] = "3,ST,ok," + "zz," * (len(lines[0].split(",")) - 4) + "1\n"  # not numbers
    path.write_text("".join(lines))
    run = run_campaign(c, out, executor="inline", quiet=True, fmt="csv")
    assert run.ran == 2 and run.unfinished == 0
    assert any("garbled" in n for n in run.notes)
    pd.testing.assert_frame_equal(rows(c, out, "csv"), ref)


# -- unwritable outputs: refused before any work -----------------------------------------------
def _cli(args, capsys, monkeypatch):
    import importlib

    from cdpr_damping import cli

    def no_work(*a, **k):
        raise AssertionError("work started before the output was checked")

    for module, name in (("experiment", "compare"), ("simulate", "simulate"),
                         ("realtime", "run_realtime"), ("campaign.runner", "run_campaign"),
                         ("campaign.tune", "run_tuning")):
        monkeypatch.setattr(importlib.import_module(f"cdpr_damping.{module}"), name, no_work)
    code = cli.main(args)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("error: "), err
    assert "Traceback" not in err
    return err


def test_unwritable_outputs_are_refused_before_any_work(tmp_path, capsys, monkeypatch):
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    a_dir = tmp_path / "a-dir"
    a_dir.mkdir()
    spec = str(write(tmp_path / "c.toml", small()))
    cases = [
        (["campaign", spec, "--out", str(a_file)], "--out"),
        (["campaign", spec, "--out", str(a_file / "sub")], "--out"),
        (["tune", "paper-table3-tune", "--out", str(a_file / "sub")], "--out"),
        (["compare", "--save-logs", str(a_file)], "--save-logs"),
        (["compare", "--plots", str(a_file)], "--plots"),
        (["compare", "--json", str(a_dir)], "--json"),
        (["compare", "--json", str(a_file / "m.json")], "--json"),
        (["simulate", "--plot", str(tmp_path / "run.xyz")], "--plot"),
        (["simulate", "--out", str(tmp_path / "run.xlsx")], "--out"),
        (["realtime", "--out", str(a_dir)], "--out"),
    ]
    for args, flag in cases:
        err = _cli(args, capsys, monkeypatch)
        assert flag in err, (args, err)


def test_a_read_only_out_is_refused(tmp_path, capsys, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    real = os.access
    if os.geteuid() == 0:  # root writes anywhere: play the user the directory refuses
        monkeypatch.setattr("cdpr_damping.outputs.os.access",
                            lambda p, mode: False if Path(p) == ro else real(p, mode))
    spec = str(write(tmp_path / "c.toml", small()))
    try:
        assert "not writable" in _cli(["campaign", spec, "--out", str(ro)], capsys,
                                      monkeypatch)
        assert "not writable" in _cli(["campaign", spec, "--out", str(ro / "new")], capsys,
                                      monkeypatch)
        c = load_campaign(spec)
        from cdpr_damping.campaign import CampaignDirError

        with pytest.raises(CampaignDirError, match="not writable"):
            run_campaign(c, ro, executor="inline", quiet=True)
    finally:
        ro.chmod(0o755)


# -- runs lost or left behind ------------------------------------------------------------------
def test_inline_keeps_every_row_finished_before_ctrl_c(tmp_path):
    c = campaign_from_dict(small())
    out = tmp_path / "out"
    seen = []

    def interrupt_after_three(row):
        seen.append(row)
        if len(seen) == 3:
            raise KeyboardInterrupt

    run = run_campaign(c, out, executor="inline", quiet=True, on_row=interrupt_after_three)
    assert run.interrupted and run.ran == 3 and run.unfinished == 5
    assert len(campaign_store(c, out, "parquet").read()) == 3
    run = run_campaign(c, out, executor="inline", quiet=True)
    assert run.before == 3 and run.ran == 5
    pd.testing.assert_frame_equal(rows(c, out), reference(c, tmp_path))


def test_a_killed_worker_is_replaced_and_the_campaign_completes(tmp_path):
    c = campaign_from_dict(small(cases=6))
    out = tmp_path / "out"
    killed = []

    def kill_a_worker(row):
        if not killed:
            procs = [p for p in multiprocessing.active_children() if p.is_alive()]
            os.kill(procs[0].pid, signal.SIGKILL)
            killed.append(procs[0].pid)

    run = run_campaign(c, out, executor="process", workers=2, quiet=True,
                       on_row=kill_a_worker)
    assert killed and run.unfinished == 0 and run.ran == 12
    assert any("worker process died" in n for n in run.notes), run.notes
    pd.testing.assert_frame_equal(rows(c, out), reference(c, tmp_path))


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
@pytest.mark.nokernels  # starts a worker while another compiles (conftest.py)
def test_after_kill_9_of_the_driver_its_workers_exit_and_the_campaign_resumes(tmp_path):
    data = small(cases=8, t_end=1.0)
    spec = write(tmp_path / "c.toml", data)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "cdpr_damping.cli", "campaign", str(spec),
                             "--out", str(out), "--workers", "2", "--quiet", "--no-plots"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    c = load_campaign(spec)
    store = campaign_store(c, out, "parquet")
    deadline = time.monotonic() + 180
    try:
        while len(store.present_keys(["PWM", "ST"])) < 2:
            assert proc.poll() is None, "the campaign ended before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.05)
        workers = _children(proc.pid)
        assert workers
        os.kill(proc.pid, signal.SIGKILL)  # the driver alone, not its process group
        proc.wait(timeout=30)
        t0 = time.monotonic()
        while any(_alive(w) for w in workers) and time.monotonic() - t0 < 30:
            time.sleep(0.1)
        assert not any(_alive(w) for w in workers), "pool workers outlived their driver"
    finally:
        if proc.poll() is None:
            proc.kill()
    partial = len(store.present_keys(["PWM", "ST"]))
    assert 2 <= partial < 16
    run = run_campaign(c, out, executor="process", workers=2, quiet=True)
    assert run.before == partial and run.ran == 16 - partial
    pd.testing.assert_frame_equal(rows(c, out), reference(c, tmp_path))


@pytest.mark.slow
@pytest.mark.nokernels  # starts a worker while another compiles (conftest.py)
def test_ctrl_c_with_dask_prints_no_worker_traceback(tmp_path):
    pytest.importorskip("distributed")
    spec = write(tmp_path / "c.toml", small(cases=20, t_end=3.0))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "cdpr_damping.cli", "campaign", str(spec),
                             # one worker: the other dask test has two (a worker to start
                             # is about 3 s of CPU)
                             "--out", str(out), "--executor", "dask", "--workers", "1",
                             "--quiet", "--no-plots"], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            # SIGINT at its default in the child: a shell's background job
                            # inherits SIGINT ignored, and Ctrl-C would then do nothing
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    c = load_campaign(spec)
    store = campaign_store(c, out, "parquet")
    deadline = time.monotonic() + 240
    try:
        while len(store.present_keys(["PWM", "ST"])) < 2:
            assert proc.poll() is None
            assert time.monotonic() < deadline
            time.sleep(0.1)
    finally:
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C does
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err


def test_a_million_cases_stream_instead_of_being_materialised(tmp_path):
    import tracemalloc

    c = campaign_from_dict(small(controllers=["PWM"], cases=1_000_000, t_end=0.1))
    from cdpr_damping.campaign.runner import plan_tasks

    first = next(plan_tasks(c))  # a generator: no list of a million tasks
    assert first.inputs.case == 0
    seen = []

    def stop(row):
        seen.append(row)
        raise KeyboardInterrupt

    tracemalloc.start()
    run = run_campaign(c, tmp_path / "out", executor="inline", quiet=True, on_row=stop)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert run.interrupted and run.ran == 1 and run.unfinished == 999_999
    assert peak < 200e6, f"{peak / 1e6:.0f} MB for one row of a million-case campaign"


# -- errors that name the right thing ----------------------------------------------------------
def test_ts_off_the_output_grid_is_no_sensor_error():
    # frames are taken at their exact instants (any rate, any period): a period off the
    # output grid once blamed 'sensor.rate (got None)' in a file without [sensor]
    sc = scenario_from_dict(scenario(Ts=0.0125, simulation={"dt_out": 0.005}), "s.toml")
    assert sc.Ts == 0.0125
    with pytest.raises(FileError) as info:  # a rule that does hold names its own field
        scenario_from_dict(scenario(Ts=0.0125, simulation={"dt_out": 0.005,
                                                           "compute_delay": 0.02}), "s.toml")
    assert "sensor" not in info.value.field, str(info.value)


def test_a_tank_below_its_regulator_names_the_field_the_file_set():
    # only the pressure given: the default regulator (6 bar) is above it; the file never set
    # tank.regulator, so the error names tank.pressure and says where 6 bar comes from
    err = refused(scenario(tank={"volume": 1e-3, "pressure": 2e5}), "tank.pressure")
    assert "default" in str(err) and "600000 Pa" in str(err) and "200000" in str(err)
    # the regulator set equal to the pressure: the regulator's fault, the pressure named
    err = refused(scenario(tank={"volume": 1e-3, "pressure": 2e5, "regulator": 2e5}),
                  "tank.regulator")
    assert "'pressure' = 200000 Pa" in str(err) and "start empty" in str(err)
    err = refused(scenario(tank={"volume": 1e-3, "pressure": 2e5, "regulator": 3e5,
                                 "empty_pressure": 1e5}), "tank.regulator")
    assert "more than the tank holds" in str(err)
    # with an empty pressure of its own, a regulator at the tank's pressure is fine
    scenario_from_dict(scenario(tank={"volume": 1e-3, "pressure": 2e5, "regulator": 2e5,
                                      "empty_pressure": 1e5}))


def test_a_command_line_override_the_scenario_refuses_names_the_option_and_the_file(
        tmp_path, capsys, monkeypatch):
    sc = write(tmp_path / "f.toml", scenario(faults=[{"valve": 1, "t": 0.5}]))
    for extra in ([], ["--dx0", "0", "0", "0.01"]):  # the option at fault named alone
        err = _cli(["compare", "--scenario", str(sc), "--t-end", "0.3", *extra], capsys,
                   monkeypatch)
        assert "'--t-end'" in err and "--t-end 0.3" in err and str(sc) in err, err
        assert "faults[0].t" in err and "--dx0" not in err, err


def test_a_tuning_space_error_names_the_field_once():
    from cdpr_damping.campaign.tune import TuneFileError, tuning_from_dict

    data = small(controllers=None)
    data.pop("controllers")
    data["tune"] = {"controllers": ["PWM"], "space": {"PWM": {"K_f": 5.0}}}
    with pytest.raises(TuneFileError) as info:
        tuning_from_dict(data, "t.toml")
    assert info.value.field == "tune.space.PWM.K_f", str(info.value)


def test_a_refused_connection_is_not_reported_as_a_timeout():
    pytest.importorskip("distributed")
    import socket

    from cdpr_damping.campaign.executors import ExecutorError, open_executor

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ExecutorError) as info, open_executor(f"tcp://127.0.0.1:{port}",
                                                             connect_timeout=5):
        pass
    assert "connection refused" in str(info.value)
    assert "Timed out" not in str(info.value)


def test_a_tuning_whose_every_trial_fails_exits_1_with_the_reason(tmp_path, capsys):
    pytest.importorskip("optuna")
    from cdpr_damping import cli

    data = small(controllers=None, cases=1, timeout=1e-6)
    data.pop("controllers")
    data["tune"] = {"controllers": ["PWM"], "trials": 2, "batch": 2,
                    "space": {"PWM": {"dead_zone": {"low": 0.0, "high": 0.5}}}}
    spec = write(tmp_path / "t.toml", data)
    code = cli.main(["tune", str(spec), "--out", str(tmp_path / "out"), "--executor",
                     "inline", "--quiet"])
    out = capsys.readouterr()
    assert code == 1
    assert "no trial succeeded" in out.out and "chosen trial None" not in out.out
    assert "error: every one of the 2 trials of PWM failed; the first: timeout" in out.err


# -- API misuse --------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["PWM", "MPC"])
def test_a_controller_step_names_a_bad_state(name):
    from cdpr_damping.linear import linearize

    sc = load_scenario("paper-table3")
    ctrl = sc.controller(name).build()
    ctrl.reset(sc.robot, linearize(sc.robot), sc.Ts)
    x = np.zeros(2 * sc.robot.n)
    x[4] = np.nan
    with pytest.raises(SettingsError) as info:
        ctrl.step(0.0, x)
    assert info.value.field == "state[4]"
    with pytest.raises(SettingsError, match=r"shape \(6,\)") as info:
        ctrl.step(0.0, np.zeros(3))
    assert info.value.field == "state"


def test_simulate_applies_the_scenario_files_contradiction_checks():
    from cdpr_damping.disturbances import Kick
    from cdpr_damping.estimation import EstimatorSettings
    from cdpr_damping.realtime import run_realtime
    from cdpr_damping.sensing import SensorSettings
    from cdpr_damping.simulate import simulate
    from cdpr_damping.valves import FaultSettings, ValveSettings

    sc = load_scenario("paper-table3")
    robot, dx0 = sc.robot, sc.dx0
    noisy = SensorSettings(pose_noise=1e-4, rate=200.0)
    slow = ValveSettings(delay_open=0.5, delay_close=0.5)
    cases = [
        (dict(faults=(FaultSettings(valve=2, kind="stuck_closed", t=0.1),
                      FaultSettings(valve=2, kind="stuck_open", t=0.2))), "faults[1].valve"),
        (dict(faults=(FaultSettings(valve=1, t=0.5),)), "faults[0].t"),  # t_end = 0.5
        (dict(kicks=(Kick(t=0.7, duration=0.01, wrench=[1.0, 0.0, 0.0]),)), "kicks[0].t"),
        (dict(sensor=noisy), "sensor"),  # the exact estimator reads no sensor
    ]
    for kwargs, field in cases:
        for run in (simulate, run_realtime):
            with pytest.raises(SettingsError) as info:
                run(robot, None, dx0, t_end=0.5, **kwargs)
            assert info.value.field == field, (run.__name__, str(info.value))
    with pytest.raises(SettingsError, match="never fire") as info:  # the MPC's horizon
        simulate(robot, sc.controller("MPC").build(), dx0, t_end=0.5, valves=slow)
    assert info.value.field == "controller.N"
    # the same settings, made consistent, run
    simulate(robot, None, dx0, t_end=0.05, sensor=noisy,
             estimator=EstimatorSettings(type="kalman"))


def test_run_campaign_names_an_unknown_format(tmp_path):
    c = campaign_from_dict(small())
    with pytest.raises(SettingsError) as info:
        run_campaign(c, tmp_path / "out", fmt="xlsx")
    assert info.value.field == "fmt" and "parquet" in str(info.value)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("timeout", [-1.0, 0.0, float("inf"), float("nan"), "10"])
def test_run_campaign_refuses_a_bad_timeout_before_anything_runs(tmp_path, timeout):
    c = campaign_from_dict(small())
    with pytest.raises(SettingsError) as info:
        run_campaign(c, tmp_path / "out", executor="inline", quiet=True, timeout=timeout)
    assert info.value.field == "timeout", str(info.value)
    assert not (tmp_path / "out").exists()
    with pytest.raises(CampaignFileError) as info:  # the file's rule is the same one
        campaign_from_dict(small(timeout=timeout))
    assert info.value.field == "timeout"


def test_the_inline_executor_honours_the_timeout(tmp_path, monkeypatch):
    from cdpr_damping.campaign import worker

    ticks = iter(range(10**9))  # a clock that moves 1 s at every reading: no machine speed
    monkeypatch.setattr(worker, "_clock", lambda: float(next(ticks)))
    c = campaign_from_dict(small(cases=1))
    run = run_campaign(c, tmp_path / "out", executor="inline", quiet=True, timeout=2.5)
    assert run.ran == 2 and run.failed == 2
    df = campaign_store(c, tmp_path / "out", "parquet").read()
    assert all(e.startswith("timeout: the run exceeded 2.5 s") for e in df["error"]), df


def test_a_refused_executor_leaves_no_campaign_json_behind(tmp_path):
    pytest.importorskip("distributed")
    import socket

    from cdpr_damping.campaign.executors import ExecutorError

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    c = campaign_from_dict(small())
    out = tmp_path / "out"
    with pytest.raises(ExecutorError, match="connection refused"):
        run_campaign(c, out, executor=f"tcp://127.0.0.1:{port}", quiet=True)
    assert not out.exists()
    out.mkdir()  # an empty directory given: still empty after
    with pytest.raises(ExecutorError):
        run_campaign(c, out, executor=f"tcp://127.0.0.1:{port}", quiet=True)
    assert list(out.iterdir()) == []
    run_campaign(c, out, executor="inline", quiet=True)  # and usable as it is
    assert (out / "campaign.json").exists()


# -- TOML can say everything the settings can --------------------------------------------------
def _settings_classes():
    import cdpr_damping.campaign.spec  # noqa: F401 - registers the campaign's classes
    import cdpr_damping.campaign.tune  # noqa: F401
    import cdpr_damping.scenario  # noqa: F401
    from cdpr_damping.settings import Settings

    def subs(cls):
        for sub in cls.__subclasses__():
            yield sub
            yield from subs(sub)

    return sorted(set(subs(Settings)), key=lambda c: c.__qualname__)


#: Instances beyond the defaults: every optional field both set and left out.
EXAMPLES = {
    "Range": [{"low": 0.1, "high": 0.2}],
    "Box": [{"low": [0.0, 1.0], "high": [1.0, 2.0]}],
    "Fixed": [{"value": "fit"}, {"value": False}, {"value": ["a", "b"]}],
    "ParamRange": [{"low": 1.0, "high": 10.0, "log": True, "per_axis": True}],
    "EnergySample": [{"level": 0.2, "state": "both"}],
    "KickSample": [{"t": 1.0, "duration": 0.05, "wrench": [1.0, 0.0, 0.0]}],
    "TankSettings": [{"regulator": None}, {"regulator": 5e5, "empty_pressure": 4e5}],
    "SensorSettings": [{"rate": 200.0, "seed": 3, "pose_noise": [0.001, 0.002, 0.003]}],
    "ValveSettings": [{"fall_time": 0.002, "rise_time": 0.001, "seed": 1}],
    "MPCSettings": [{"time_limit": None, "work_limit": 0.01}],
    "FaultDetectionSettings": [{"learn_time": 0.5}],
    "PlantSettings": [{"seed": 4, "anchor_error": 0.001}],
    "FaultSettings": [{"kind": "intermittent", "seed": 2}],
}


def test_every_settings_class_round_trips_through_toml():
    classes = _settings_classes()
    assert {"TankSettings", "SensorSettings", "MPCSettings", "KickSample"} <= {
        c.__name__ for c in classes}
    for cls in classes:
        tables = list(EXAMPLES.get(cls.__name__, []))
        try:
            cls()
            tables.append({})
        except TypeError:  # required fields: the examples give them
            assert tables, f"{cls.__name__} needs an example in EXAMPLES"
        for table in tables:
            obj = cls(**table)
            text = dumps({"section": obj.to_table()})
            back = cls.from_dict(tomllib.loads(text)["section"])
            assert back.to_dict() == obj.to_dict(), (cls.__name__, text)
            for f in dataclasses.fields(obj):
                if getattr(obj, f.name) is None:
                    assert f'{f.name} = "none"' in text


@pytest.mark.parametrize("spelling", ['"none"', "false", '"None"'])
def test_no_regulator_has_a_spelling_in_the_file(spelling):
    from cdpr_damping.valves import TankSettings

    table = tomllib.loads(f"regulator = {spelling}")
    assert TankSettings.from_dict(table).regulator is None
    with pytest.raises(SettingsError, match="regulator"):
        TankSettings.from_dict(tomllib.loads('regulator = "nothing"'))


# -- tuning: the same task driver, resumable -----------------------------------------------------
def _tuning_data(**tune) -> dict:
    data = small(cases=2)
    data.pop("controllers")
    data["tune"] = {"controllers": ["PWM"], "trials": 4, "batch": 2, "seed": 3,
                    "output": "tiny-tuned",
                    "space": {"PWM": {"K_f": {"low": 5.0, "high": 2000.0, "log": True},
                                      "dead_zone": {"low": 0.0, "high": 0.5}}}, **tune}
    return data


def _studies(result) -> list:
    return [[(t["number"], t["params"], t["values"]) for t in s.trials] + [s.chosen]
            for s in result.studies]


def _kill_own_worker_once(task):
    """A run that kills its worker process the first time (marker file), then runs."""
    from cdpr_damping.campaign.worker import run_task

    marker = Path(os.environ["CDPR_TEST_KILL_MARKER"])
    if not marker.exists():
        marker.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return run_task(task)


def test_a_tuning_survives_a_killed_worker(tmp_path, monkeypatch):
    pytest.importorskip("optuna")
    from cdpr_damping.campaign import tune as tune_mod
    from cdpr_damping.campaign.tune import run_tuning, tuning_from_dict

    tuning = tuning_from_dict(_tuning_data(trials=2))
    ref = run_tuning(tuning, tmp_path / "ref", executor="inline", quiet=True)
    monkeypatch.setenv("CDPR_TEST_KILL_MARKER", str(tmp_path / "killed"))
    monkeypatch.setattr(tune_mod, "run_task", _kill_own_worker_once)
    got = run_tuning(tuning, tmp_path / "out", executor="process", workers=2, quiet=True)
    assert (tmp_path / "killed").exists()  # a worker did die
    assert _studies(got) == _studies(ref)


def test_a_tuning_resumes_where_it_stopped(tmp_path):
    pytest.importorskip("optuna")
    from cdpr_damping.campaign.tune import run_tuning, tuning_from_dict

    tuning = tuning_from_dict(_tuning_data())
    ref = run_tuning(tuning, tmp_path / "ref", executor="inline", quiet=True)
    first = run_tuning(tuning.with_trials(2), tmp_path / "out", executor="inline", quiet=True)
    assert first.reused == 0
    again = run_tuning(tuning, tmp_path / "out", executor="inline", quiet=True)
    assert again.reused == 2 * (1 + 2)  # the baseline and the first two trials, 2 cases each
    assert _studies(again) == _studies(ref)


@pytest.mark.slow
@pytest.mark.nokernels  # starts a worker while another compiles (conftest.py)
def test_a_killed_tuning_resumes_to_the_same_result(tmp_path, capsys):
    pytest.importorskip("optuna")
    import json

    spec = write(tmp_path / "t.toml", _tuning_data(trials=6))
    cmd = [sys.executable, "-m", "cdpr_damping.cli", "tune", str(spec), "--workers", "2",
           "--quiet", "--out"]
    out = tmp_path / "out"
    proc = subprocess.Popen([*cmd, str(out)], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 180
    try:
        while len(list((out / "runs" / "results.parquet").glob("case-*"))
                   if (out / "runs" / "results.parquet").is_dir() else []) < 4:
            assert proc.poll() is None, "the tuning ended before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    # the re-run of the same command, in this process (three fewer processes to start)
    from cdpr_damping.cli import main

    capsys.readouterr()
    assert main(["tune", str(spec), "--executor", "inline", "--quiet", "--out", str(out)]) == 0
    assert "resumed:" in capsys.readouterr().err
    from cdpr_damping.campaign.tune import load_tuning, run_tuning

    # the reference in this process (test_a_tuning_survives_a_killed_worker: inline = a pool)
    run_tuning(load_tuning(spec), tmp_path / "ref", executor="inline", quiet=True)

    def studies(d):
        return json.loads((d / "trials.json").read_text())["studies"]

    assert studies(out) == studies(tmp_path / "ref")


# -- the detector's campaigns: a fault per case, its columns, the false-alarm bound -------------
def test_poisson_upper_bound_against_the_chi_square_closed_form():
    from cdpr_damping.campaign.stats import poisson_upper

    assert poisson_upper(0, 1.5) == pytest.approx(-np.log(0.05) / 1.5, rel=1e-9)  # 2.0 / h
    stats = pytest.importorskip("scipy.stats")
    for k in range(0, 12):
        for conf in (0.9, 0.95, 0.99):
            exact = stats.chi2.ppf(conf, 2 * (k + 1)) / 2 / 0.7
            assert poisson_upper(k, 0.7, conf) == pytest.approx(exact, rel=1e-7)


def test_detector_columns_of_hand_made_declarations():
    from cdpr_damping.campaign.columns import fdi_values
    from cdpr_damping.valves import FaultSettings

    fault = FaultSettings(valve=3, kind="stuck_open", t=2.0)
    dets = [{"t": 0.4, "valve": 1, "kind": "degraded"}, {"t": 2.1, "valve": 2,
                                                          "kind": "stuck_open"},
            {"t": 2.5, "valve": 3, "kind": "stuck_open"}]
    v = fdi_values(dets, (fault,), 6.0)
    assert v["fdi_false_alarms"] == 1 and v["fdi_armed_s"] == 2.0
    assert v["fdi_detect_delay"] == pytest.approx(0.1) and v["fdi_first_valve"] == 2
    assert v["fdi_identify_delay"] == pytest.approx(0.5)
    v = fdi_values(dets, (), 6.0)
    assert v["fdi_false_alarms"] == 3 and v["fdi_armed_s"] == 6.0
    assert v["fdi_detect_delay"] is None
    assert fdi_values(None, (fault,), 6.0)["fdi_false_alarms"] is None  # detector off


def test_a_fault_is_exercised_when_the_command_first_asks_the_valve_against_it():
    from cdpr_damping.runlog import RunLog

    # valve 1 (index 0) commanded open on [0.02, 0.05) and [0.05, 0.06) (one span: they
    # touch), then [0.10, 0.105); valve 2 never; 0.01 s periods, 0.2 s of run
    S, Ts = 20, 0.01
    start = np.arange(S) * Ts
    op = np.full((S, 2), Ts)
    cl = np.full((S, 2), Ts)
    op[2:6, 0], cl[2:6, 0] = 0.0, 1.0  # whole periods 2..5: [0.02, 0.06)
    op[10, 0], cl[10, 0] = 0.0, 0.005  # [0.10, 0.105)
    t = np.linspace(0.0, 0.2, 3)
    log = RunLog(t=t, x=np.zeros((3, 3)), xdot=np.zeros((3, 3)), tension=np.zeros((3, 3)),
                 x_e=np.zeros(3), valve_times=np.array([0.0, 0.2]),
                 valve_states=np.zeros((1, 2), np.int8), Ts=Ts, controller="c",
                 robot="r", cmd_start=start, cmd_open=op, cmd_close=cl)
    spans = log.command_spans(0)
    assert spans == [pytest.approx((0.02, 0.06)), pytest.approx((0.10, 0.105))]
    assert log.exercised(1, "stuck_closed", 0.0) == pytest.approx(0.02)
    assert log.exercised(1, "degraded", 0.03) == pytest.approx(0.03)  # open at the start
    assert log.exercised(1, "stuck_closed", 0.07) == pytest.approx(0.10)
    assert log.exercised(1, "stuck_closed", 0.11) is None  # never again
    assert log.exercised(2, "degraded", 0.0) is None  # never commanded
    # stuck open: seen once the command says closed
    assert log.exercised(1, "stuck_open", 0.03) == pytest.approx(0.06)
    assert log.exercised(1, "stuck_open", 0.07) == pytest.approx(0.07)
    assert log.exercised(2, "stuck_open", 0.0) == pytest.approx(0.0)
    from cdpr_damping.campaign.columns import fdi_values
    from cdpr_damping.valves import FaultSettings

    f = FaultSettings(valve=1, kind="stuck_closed", t=0.07)
    v = fdi_values([{"t": 0.15, "valve": 1, "kind": "stuck_closed"}], (f,), 0.2,
                   log.exercised(1, "stuck_closed", 0.07))
    assert v["fdi_exercised_delay"] == pytest.approx(0.03)
    assert v["fdi_detect_delay"] == pytest.approx(0.08)


def test_the_detector_summary_counts_unexercised_faults_apart():
    import pandas as pd

    from cdpr_damping.campaign.stats import detector_summary

    nan = float("nan")
    df = pd.DataFrame({
        "status": ["ok"] * 4, "controller": ["A"] * 4, "fdi_false_alarms": [0] * 4,
        "fdi_armed_s": [2.0] * 4, "fault_kind": ["stuck_closed"] * 4,
        "fdi_exercised_delay": [0.5, 1.0, nan, 0.0],
        "fdi_detect_delay": [0.7, 2.5, nan, 0.3],
        "fdi_identify_delay": [0.9, nan, nan, 0.3]})
    k = detector_summary(df, within=1.0)["A"]["kinds"]["stuck_closed"]
    assert k["runs"] == 4 and k["detected"] == 3 and k["unexercised"] == 1
    assert k["detect_exercised"]["median"] == pytest.approx(0.3)  # 0.2, 0.3, 1.5
    assert k["detect_exercised"]["max"] == pytest.approx(1.5)
    assert k["identify_exercised"]["max"] == pytest.approx(0.4)
    assert k["detected_within"] == pytest.approx(2 / 3)


def test_a_sampled_fault_is_drawn_in_its_space_and_checked_by_the_scenario_rules():
    from cdpr_damping.campaign import case_inputs
    from cdpr_damping.campaign.sampling import apply_inputs

    fault = {"valve": [1, 2, 3, 4], "kind": ["stuck_closed", "stuck_open", "degraded"],
             "t": {"low": 0.1, "high": 0.4}, "factor": {"low": 0.1, "high": 0.5}}
    c = campaign_from_dict(small(sample={"fault": fault}, cases=40))
    drawn = [case_inputs(c, i).fault for i in range(40)]
    assert {d["valve"] for d in drawn} == {1, 2, 3, 4}
    assert {d["kind"] for d in drawn} == {"stuck_closed", "stuck_open", "degraded"}
    assert all(0.1 <= d["t"] <= 0.4 and 0.1 <= d["factor"] <= 0.5 for d in drawn)
    sc = apply_inputs(c.scenario, case_inputs(c, 7))
    (f,) = sc.faults
    assert (f.valve, f.kind, f.t) == (drawn[7]["valve"], drawn[7]["kind"], drawn[7]["t"])
    bad = [({"valve": [1, 5]}, "sample.fault.valve"),
           ({"t": {"low": 0.1, "high": 0.5}}, "sample.fault.t"),  # t_end = 0.5
           ({"kind": ["stuck_open", "melted"]}, "sample.fault.kind"),
           ({"kind": "degraded", "factor": {"low": 0.5, "high": 1.0}}, "sample.fault.factor")]
    for change, field in bad:
        with pytest.raises(CampaignFileError) as info:
            campaign_from_dict(small(sample={"fault": {**fault, **change}}))
        assert info.value.field == field, str(info.value)


def test_a_campaign_row_gives_the_detection_delay_of_its_fault():
    from cdpr_damping.campaign import case_inputs
    from cdpr_damping.campaign.worker import Task, run_task

    data = small(scenario="real-robot", controllers=["PWM"], cases=1, t_end=3.0,
                 sample={"fault": {"valve": 2, "kind": "stuck_open",
                                   "t": {"low": 1.5, "high": 2.0}}})
    c = campaign_from_dict(data)
    row = run_task(Task(c.scenario, case_inputs(c, 0), c.controllers[0]))
    assert row["status"] == "ok", row["error"]
    assert row["fault_kind"] == "stuck_open" and row["fault_valve"] == 2
    assert row["fdi_armed_s"] == pytest.approx(row["fault_t"])
    assert 0 < row["fdi_detect_delay"] < 1.0 and row["fdi_first_valve"] == 2
    assert row["fdi_identify_delay"] >= row["fdi_detect_delay"]
