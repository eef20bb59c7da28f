"""Campaign throughput: runs per second against the number of workers, per executor.

A small campaign of ``paper-table3`` (``--cases`` initial deviations drawn in the box of
``paper-table3-mc``; PWM, ST and MPC, ``--t-end`` s each) is run into a fresh directory with
each executor (a local process pool, a Dask ``LocalCluster``) and each worker count. Times are
wall clock, end to end (executor start-up, every run, every row written), so they include the
Dask cluster's start. The MPC dominates (about 5 s of CPU per 10 s run); on a machine shared
with other work the numbers drop accordingly.

Usage: ``python benchmarks/campaign.py [--cases 6] [--t-end 10] [--workers 1 2]
[--executors process dask] [--budget wall|work] [--controllers PWM ST MPC]``
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from cdpr_damping.campaign import campaign_from_dict, run_campaign


def campaign(cases: int, t_end: float, budget: str, controllers: list[str]):
    return campaign_from_dict({
        "name": "bench", "scenario": "paper-table3", "controllers": controllers,
        "cases": cases, "seed": 11, "t_end": t_end, "budget": budget,
        "sample": {"dx0": {"low": [-0.03, -0.03, -0.05], "high": [0.03, 0.03, 0.05]}}})


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=6)
    p.add_argument("--t-end", type=float, default=10.0)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--executors", nargs="+", default=["process", "dask"])
    p.add_argument("--budget", choices=("wall", "work"), default="wall")
    p.add_argument("--controllers", nargs="+", default=["PWM", "ST", "MPC"])
    args = p.parse_args()
    c = campaign(args.cases, args.t_end, args.budget, args.controllers)
    load = os.getloadavg()[0]
    print(f"{args.cases} cases x {', '.join(args.controllers)} "
          f"({len(c.controllers) * args.cases} runs of {args.t_end:g} s), budget "
          f"{args.budget}; {os.cpu_count()} cores, load average {load:.2f} before the first run")
    rows = []
    for executor in args.executors:
        for workers in args.workers:
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                run = run_campaign(c, Path(tmp) / "out", executor=executor, workers=workers,
                                   quiet=True)
                wall = time.perf_counter() - t0
            rows.append((executor, workers, run.ran, run.failed, wall, run.ran / wall))
    base = {r[0]: r[5] for r in rows if r[1] == 1}  # runs/s of one worker, per executor
    print(f"{'executor':<10} {'workers':>7} {'runs':>5} {'failed':>6} {'wall [s]':>9} "
          f"{'runs/s':>7} {'speed-up':>8}")
    print("-" * 58)
    for executor, workers, ran, failed, wall, rate in rows:
        ref = base.get(executor)
        speed = f"{rate / ref:8.2f}" if ref else f"{'-':>8}"
        print(f"{executor:<10} {workers:>7} {ran:>5} {failed:>6} {wall:>9.1f} {rate:>7.3f} "
              f"{speed}")


if __name__ == "__main__":
    main()
