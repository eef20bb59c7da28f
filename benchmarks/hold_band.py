"""The MPCs' hold band: what it changes in damping and holding (a sweep, nothing chosen).

Usage::

    python benchmarks/hold_band.py                     # ideal world and real robot, 5 bands
    python benchmarks/hold_band.py --cases 4 --seed 7  # 4 more initial deviations per world
    python benchmarks/hold_band.py --worlds "real robot" --controllers MPC-ot   # one row block

Each MPC of the shipped scenarios (``paper-table3-extended``: the ideal world;
``real-robot``: motion capture and a Kalman filter, real valves, a tank, the robot as built)
runs with ``hold_band`` 0 (the shipped controller), then 0.25, 0.5, 1 and 1.5 times the
scenario's settling band (1 mm, 1 mm, 5 mrad; the fair fight's ``hold_scale``), on the
deterministic 5 ms work budget, from the scenario's own initial deviation and
``--cases`` others uniform in the campaigns' box ``+-[30 mm, 30 mm, 50 mrad]``
(``numpy.random.SeedSequence(--seed)``). Per band, over the runs: the switches and gas of the
whole run, the worst axis's damping time (the settling band of the scenario, 1 mm / 5 mrad),
the holding gas once settled (thruster-s per s, :func:`cdpr_damping.metrics.effort`), the
share of steps that held and the solver's CPU time per run. The fair fight
(``docs/fair-fight.md``) tunes the band with the other settings on training cases and reports
held-out cases; this sweep only shows what it does.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from cdpr_damping import load_scenario, run_controller
from cdpr_damping.experiment import disturbance_time, with_budget
from cdpr_damping.metrics import effort, gas, switch_count

#: Hold bands as fractions of the scenario's settling band (the tuning's ``hold_scale``).
SCALES = (0.0, 0.25, 0.5, 1.0, 1.5)
WORLDS = {"ideal": "paper-table3-extended", "real robot": "real-robot"}
CONTROLLERS = ("MPC", "MPC-ws", "MPC-ot")
BOX = np.array([0.03, 0.03, 0.05])


def run(job: tuple[str, str, float, tuple[float, ...] | None]) -> dict:
    scenario, name, scale, dx0 = job
    sc = load_scenario(scenario)
    if dx0 is not None:
        sc = sc.replace(dx0=np.asarray(dx0))
    band = (scale * np.asarray(sc.settling_band)).tolist()
    spec = with_budget(sc.controller(name).with_params(hold_band=band), "work")
    c0 = time.process_time()
    log = run_controller(sc, spec)
    cpu = time.process_time() - c0
    e = effort(log, sc.settling_band, disturbance_time(sc), sc.robot.T_max)
    hold = log.diagnostics.get("hold")
    return {"N_s": switch_count(log.valve_times, log.valve_states),
            "gas": gas(log.valve_times, log.valve_states)[0],
            "T_d": e.T_d_worst, "hold_gas": e.hold_gas_rate, "cpu": cpu,
            "held": float(np.nanmean(hold)) if hold is not None else 0.0}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=2, help="initial deviations beyond the scenario's")
    p.add_argument("--seed", type=int, default=20261226)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--worlds", nargs="+", choices=list(WORLDS), default=list(WORLDS))
    p.add_argument("--controllers", nargs="+", choices=CONTROLLERS, default=list(CONTROLLERS))
    a = p.parse_args()
    worlds = {w: WORLDS[w] for w in a.worlds}
    rng = np.random.default_rng(np.random.SeedSequence(a.seed))
    starts = [None] + [tuple(map(float, rng.uniform(-1, 1, 3) * BOX)) for _ in range(a.cases)]
    jobs = [(sc, name, b, x) for sc in worlds.values() for name in a.controllers
            for b in SCALES for x in starts]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.workers) as pool:
        rows = dict(zip(jobs, pool.map(run, jobs), strict=True))
    print(f"{len(jobs)} runs of 10 s in {time.perf_counter() - t0:.0f} s; means over "
          f"{len(starts)} initial deviations (the scenario's and {a.cases} of seed {a.seed})\n")
    print("| world | MPC | hold band / settling band | switches | gas [thr-s] | worst T_d [s] | "
          "holding gas [thr-s/s] | steps held | solver CPU per run [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for world, sc in worlds.items():
        for name in a.controllers:
            for b in SCALES:
                rs = [rows[(sc, name, b, x)] for x in starts]

                def m(key, rs=rs):
                    v = np.array([r[key] for r in rs], float)
                    return float(np.mean(v))

                print(f"| {world} | {name} | {b:g} | {m('N_s'):.0f} | {m('gas'):.3f} | "
                      f"{m('T_d'):.3f} | {m('hold_gas'):.4f} | {100 * m('held'):.0f} % | "
                      f"{m('cpu'):.1f} |")


if __name__ == "__main__":
    main()
