"""Sweeps: cases are picklable and give the same metrics in a process pool as in-process."""

from __future__ import annotations

import pickle

from cdpr_damping.sweep import Case, run_cases


def test_sweep_in_process_and_in_pool(tmp_path):
    from importlib import resources

    text = (resources.files("cdpr_damping") / "data" / "scenarios" / "paper-table3.toml"
            ).read_text().replace("t_end = 10.0", "t_end = 1.0")
    path = tmp_path / "short.toml"
    path.write_text(text)
    cases = [Case(str(path), "PWM"), Case(str(path), "ST", dx0=(0.01, 0.0, 0.0), tag="small")]
    assert pickle.loads(pickle.dumps(cases[1])) == cases[1]
    local = run_cases(cases, max_workers=1)
    pooled = run_cases(cases, max_workers=2)
    assert [r["metrics"]["N_s"] for r in local] == [r["metrics"]["N_s"] for r in pooled]
    assert local[1]["case"]["tag"] == "small" and local[1]["case"]["dx0"] == [0.01, 0.0, 0.0]
    assert local[0]["metrics"]["N_s"] > 0
