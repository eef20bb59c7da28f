"""The on-time MPC against the binary MPC with a switching penalty (issue 20's first goal).

Usage::

    python benchmarks/ontime_damping.py                  # the shipped MPC-ot, 8 cases + the paper's
    python benchmarks/ontime_damping.py --grid           # Q scale x w_s, 6 cases of another seed
    python benchmarks/ontime_damping.py --scenario real-robot   # the same on the real robot

The goal: at a damping time equal to or better than MPC-ws, fewer switches and less gas.
Both controllers of ``paper-table3-extended`` (ideal world; ``--scenario real-robot``: its
sensing, Kalman filter, valves, tank and robot as built; 10 s runs, the deterministic 5 ms
work budget, each scenario's own weights) start from the same initial deviations: the
paper's and ``--cases`` uniform ones in the disturbance box ``+-[30 mm, 30 mm, 50 mrad]`` drawn from
``numpy.random.SeedSequence(--seed)``. Per case, the damping time of every axis, the switch
count and the gas of MPC-ot are compared with MPC-ws's; a case is a *win* when all three
hold (every axis no slower, fewer switches, less gas).

The closed-loop cost ``J_cl`` (eq. 32 summed over the run, under the paper's weights) is
given too: the objective both MPCs minimise.

``--grid`` runs MPC-ot with its weights ``Q`` scaled by 1, 1.1, 1.25, 1.5 and switching
penalties ``w_s`` 0.25, 0.5, 1 (default seed 20261224, 6 cases): does any weighting reach
the goal? Nothing here is chosen or shipped from it.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from cdpr_damping import load_scenario, run_controller
from cdpr_damping.experiment import with_budget
from cdpr_damping.metrics import closed_loop_cost, damping_times, default_tol, gas, switch_count

SCENARIO = "paper-table3-extended"
#: Half-widths of the disturbance box, m, m, rad (the campaigns' ``[sample] dx0``).
BOX = np.array([0.03, 0.03, 0.05])
#: The paper's initial deviation, m, m, rad.
PAPER = (0.030, -0.020, 0.050)
GRID_Q = (1.0, 1.1, 1.25, 1.5)
GRID_WS = (0.25, 0.5, 1.0)


def initial_deviations(seed: int, k: int) -> list[tuple[float, ...]]:
    """``k`` deviations uniform in :data:`BOX`, from ``SeedSequence(seed)``."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    return [tuple(map(float, rng.uniform(-1.0, 1.0, 3) * BOX)) for _ in range(k)]


def run(job: tuple[str, str, float, float | None, tuple[float, ...]]) -> dict:
    """One 10 s run: damping time per axis (s), switches, gas (thruster-s)."""
    scenario, name, q_scale, w_s, dx0 = job
    job = job[1:]  # the tables key on (name, q_scale, w_s, dx0)
    sc = load_scenario(scenario).replace(dx0=np.asarray(dx0))
    spec = sc.controller(name)
    if name == "MPC-ot":
        st = spec.settings.replace(Q=(np.asarray(spec.settings.Q) * q_scale).tolist(),
                                   switch_penalty=(spec.settings.switch_penalty
                                                   if w_s is None else w_s))
        spec = type(spec)(spec.name, spec.type, st)
    log = run_controller(sc, with_budget(spec, "work"))
    ref = sc.controller("MPC-ws").settings  # J_cl under the paper's weights, for both
    return {"job": job, "T_d": damping_times(log.t, log.dx, default_tol(log.angles)),
            "N_s": switch_count(log.valve_times, log.valve_states),
            "gas": gas(log.valve_times, log.valve_states)[0],
            "J_cl": closed_loop_cost(log, np.diag(ref.Q), ref.r)}


def table(rows: list[dict], variants: list[tuple[float, float]]) -> str:
    ref = {r["job"][3]: r for r in rows if r["job"][0] == "MPC-ws"}
    lines = ["| MPC-ot: Q scale, w_s | wins | T_d no slower (every axis) | fewer switches | "
             "less gas | worst-axis T_d - MPC-ws's, mean (min, max), ms | switches / MPC-ws's "
             "| gas / MPC-ws's | lower J_cl |", "|---|---|---|---|---|---|---|---|---|"]
    for q, w in variants:
        mine = [r for r in rows if r["job"][:3] == ("MPC-ot", q, w)]
        d = np.array([1e3 * np.max(r["T_d"] - ref[r["job"][3]]["T_d"]) for r in mine])
        slow = d <= 1e-6
        fewer = np.array([r["N_s"] < ref[r["job"][3]]["N_s"] for r in mine])
        less = np.array([r["gas"] < ref[r["job"][3]]["gas"] for r in mine])
        ns = np.array([r["N_s"] / ref[r["job"][3]]["N_s"] for r in mine])
        gs = np.array([r["gas"] / ref[r["job"][3]]["gas"] for r in mine])
        lower = sum(r["J_cl"] < ref[r["job"][3]]["J_cl"] for r in mine)
        k = len(mine)
        lines.append(f"| {q:g}, {'shipped' if w is None else format(w, 'g')} | "
                     f"{int(np.sum(slow & fewer & less))} / {k} | "
                     f"{int(slow.sum())} | {int(fewer.sum())} | {int(less.sum())} | "
                     f"{d.mean():+.1f} ({d.min():+.1f}, {d.max():+.1f}) | "
                     f"{ns.mean():.2f} | {gs.mean():.2f} | {lower} |")
    return "\n".join(lines)


def per_case(rows: list[dict]) -> str:
    ref = {r["job"][3]: r for r in rows if r["job"][0] == "MPC-ws"}
    lines = ["| dx0 (mm, mm, mrad) | T_d y, z, theta (ms): MPC-ot / MPC-ws | switches | gas "
             "(thr-s) | J_cl |", "|---|---|---|---|---|"]
    for r in rows:
        if r["job"][0] != "MPC-ot":
            continue
        b = ref[r["job"][3]]
        dx = ", ".join(f"{1e3 * v:.1f}" for v in r["job"][3])
        td = ", ".join(f"{1e3 * a:.1f} / {1e3 * c:.1f}" for a, c in zip(r["T_d"], b["T_d"],
                                                                         strict=True))
        lines.append(f"| {dx} | {td} | {r['N_s']} / {b['N_s']} | "
                     f"{r['gas']:.3f} / {b['gas']:.3f} | {r['J_cl']:.0f} / {b['J_cl']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--grid", action="store_true", help="Q scale x w_s (see above)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the sampled deviations (default 20261225; --grid 20261224)")
    p.add_argument("--cases", type=int, default=None,
                   help="sampled deviations (default 8; --grid 6)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--scenario", default=SCENARIO,
                   help=f"scenario with MPC-ws and MPC-ot (default {SCENARIO})")
    a = p.parse_args(argv)
    seed = a.seed if a.seed is not None else (20261224 if a.grid else 20261225)
    k = a.cases if a.cases is not None else (6 if a.grid else 8)
    cases = initial_deviations(seed, k) if a.grid else [PAPER, *initial_deviations(seed, k)]
    variants = [(q, w) for q in GRID_Q for w in GRID_WS] if a.grid else [(1.0, None)]
    jobs = [(a.scenario, "MPC-ws", 1.0, None, c) for c in cases]
    jobs += [(a.scenario, "MPC-ot", q, w, c) for q, w in variants for c in cases]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.workers) as pool:
        rows = list(pool.map(run, jobs))
    print(f"{a.scenario}, {len(cases)} initial deviations "
          f"({'' if a.grid else 'the paper' + chr(39) + 's and '}{k} of seed {seed}), "
          f"{len(jobs)} runs in {time.perf_counter() - t0:.0f} s\n")
    print(table(rows, variants))
    if not a.grid:
        print()
        print(per_case(rows))


if __name__ == "__main__":
    main()
