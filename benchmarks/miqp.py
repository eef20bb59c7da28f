"""Benchmark of the binary-QP backends on the MPC instances of a closed-loop run.

Usage::

    PYTHONPATH=src python benchmarks/miqp.py                # 100 sampled instances
    PYTHONPATH=src python benchmarks/miqp.py --instances 300
    PYTHONPATH=src python benchmarks/miqp.py --quick        # 20 instances

The closed loop (1000 steps = 10 s) is run with ``bnb`` (5 ms deadline) applying the first
move; ``bnb`` is timed on *every* step of that run (with the state it keeps between calls,
as in the controller). ``K`` instances evenly spread over the run are then re-solved by
every backend, each given as warm start the previous step's ``bnb`` plan shifted by one
time step (the information a controller has). Times are wall clock on a shared machine:
read medians and ratios, not single values.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cdpr_damping.solvers import available_solvers, make_solver

SCRATCH = Path("/work/scratch/mpc_ref.npz")
X0 = np.array([0.03, -0.02, 0.05, 0.0, 0.0, 0.0])  # m, m, rad, m/s, m/s, rad/s
NA = 4  # thrusters per time step


@dataclass
class Instances:
    """MPC instances: fixed ``H``, one ``f`` per sample, and the states they came from."""

    H: np.ndarray
    fs: list[np.ndarray]
    states: list[np.ndarray] = field(default_factory=list)
    block_size: int = NA


def collect_instances(steps: int = 1000, deadline: float = 5e-3,
                      source: Path = SCRATCH) -> tuple[Instances, dict[str, np.ndarray]]:
    """Run the closed loop of the linear model with ``bnb`` and record every MPC instance.

    TODO: replace by the package's closed loop on the nonlinear model once
    ``cdpr_damping`` provides the MPC controller (record ``H`` and the ``f`` of every call to
    the controller's solver); the rest of this benchmark only needs an :class:`Instances`.

    Returns
    -------
    Instances
        The instances (``f = F @ x0``).
    dict
        Per-step results of ``bnb`` in the loop: ``time`` (s), ``obj``, ``certified``,
        ``nodes``, ``plan`` (the plans, for warm starts).
    """
    d = np.load(source)
    H, F, Ad, Bd = d["H"], d["F"], d["Ad"], d["Bd"]
    solver = make_solver("bnb", H, block_size=NA)
    x = X0.copy()
    fs, states = [], []
    rec: dict[str, list] = {"time": [], "obj": [], "certified": [], "nodes": [], "plan": []}
    for _ in range(steps):
        f = F @ x
        sol = solver.solve(f, time_limit=deadline)
        fs.append(f)
        states.append(x.copy())
        rec["time"].append(sol.solve_time)
        rec["obj"].append(sol.objective)
        rec["certified"].append(sol.certified)
        rec["nodes"].append(sol.nodes)
        rec["plan"].append(sol.x)
        x = Ad @ x + Bd @ sol.x[:NA]
    return Instances(H, fs, states), {k: np.array(v) for k, v in rec.items()}


def collect_instances_package(robot: str = "planar-3c4t",
                              dx0: Sequence[float] = (0.03, -0.02, 0.05), t_end: float = 10.0,
                              deadline: float = 5e-3) -> tuple[Instances, dict[str, np.ndarray]]:
    """Instances of the package's closed loop: nonlinear plant + ``MPCController`` (bnb).

    Uses :func:`cdpr_damping.simulate.simulate` with ``record_problems=True``; the loop
    statistics are those of the controller's ``bnb`` calls as logged by the MPC (``plan``
    holds the recorded warm starts shifted back, i.e. the previous plans).
    """
    from cdpr_damping.controllers import MPCController
    from cdpr_damping.robot import load_robot
    from cdpr_damping.simulate import simulate

    rob = load_robot(robot)
    ctrl = MPCController(solver="bnb", time_limit=deadline, record_problems=True)
    times, objs, cert, nodes = [], [], [], []
    step = ctrl.step

    def logged_step(t, state):  # record the solver statistics of every sample
        cmd = step(t, state)
        sol = ctrl.last_solution
        times.append(sol.solve_time)
        objs.append(sol.objective)
        cert.append(sol.certified)
        nodes.append(sol.nodes)
        return cmd

    ctrl.step = logged_step
    simulate(rob, ctrl, np.asarray(dx0, dtype=float), t_end=t_end)
    H = ctrl.problem.H
    fs = [p["f"] for p in ctrl.problems]
    b = ctrl.n_a
    plans = [np.concatenate([p["warm_start"][:b] * 0, p["warm_start"][:-b]])
             for p in ctrl.problems[1:]] + [np.zeros(H.shape[0])]
    inst = Instances(H, fs, [p["state"] for p in ctrl.problems], block_size=b)
    rec = {"time": np.array(times), "obj": np.array(objs), "certified": np.array(cert),
           "nodes": np.array(nodes), "plan": np.array(plans)}
    return inst, rec


def shifted(plan: np.ndarray, b: int = NA) -> np.ndarray:
    """The plan moved one time step earlier, last step repeated."""
    return np.concatenate([plan[b:], plan[-b:]])


def default_configs() -> list[tuple[str, str, float, dict]]:
    """(label, solver, time limit s, options) of the compared runs."""
    cfg = [("bnb 5ms", "bnb", 5e-3, {"block_size": NA})]
    if "gurobi" in available_solvers:
        cfg += [(f"gurobi {lab}", "gurobi", tl, {"threads": 1})
                for lab, tl in (("10ms", 0.01), ("100ms", 0.1), ("1s", 1.0))]
    if "daqp" in available_solvers:
        cfg += [("daqp 100ms", "daqp", 0.1, {})]
    return cfg


def solve_all(inst: Instances, idx: Sequence[int], warm: Sequence[np.ndarray | None],
              configs: Sequence[tuple[str, str, float, dict]] | None = None,
              verbose: bool = True,
              replay_warm: Sequence[np.ndarray | None] | None = None,
              ) -> dict[str, dict[str, np.ndarray]]:
    """Solve the instances ``idx`` with every configuration.

    ``bnb`` solvers are stateful: they get the instances in order, after replaying the
    preceding instance (untimed, with warm start ``replay_warm[j]``) so that their kept
    state is close to that of the closed loop.

    Returns
    -------
    dict
        label -> {"time", "obj", "bound", "certified", "nodes"} arrays over ``idx``.
    """
    configs = list(configs or default_configs())
    out: dict[str, dict[str, np.ndarray]] = {}
    for label, name, tl, opts in configs:
        s = make_solver(name, inst.H, **opts)
        t_start = time.perf_counter()
        rows = []
        for j, i in enumerate(idx):
            if name == "bnb":
                s.reset()
                if i > 0:
                    rw = replay_warm[j] if replay_warm is not None else None
                    s.solve(inst.fs[i - 1], time_limit=tl, warm_start=rw)
            sol = s.solve(inst.fs[i], time_limit=tl, warm_start=warm[j])
            rows.append((sol.solve_time, sol.objective, sol.bound, sol.certified, sol.nodes))
        a = np.array(rows, dtype=float)
        out[label] = {"time": a[:, 0], "obj": a[:, 1], "bound": a[:, 2],
                      "certified": a[:, 3] > 0.5, "nodes": a[:, 4]}
        if verbose:
            print(f"  {label:<14s} done in {time.perf_counter() - t_start:6.1f} s", flush=True)
    return out


def report(res: dict[str, dict[str, np.ndarray]], ref: str = "bnb 5ms",
           idx: Sequence[int] | None = None) -> str:
    """Table: times (ms), certified share, gap to the best known value, ratios to ``ref``.

    ``gap`` is ``(objective - best) / max(1, |best|)`` with ``best`` the lowest objective any
    solver found for the instance; ``=best %`` the share of instances where it is <= 1e-6.
    ``idx`` (the closed-loop steps of the instances) only labels the goal lines.
    """
    idx = np.arange(len(res[ref]["obj"])) if idx is None else np.asarray(idx)
    objs = np.vstack([r["obj"] for r in res.values()])
    best = objs.min(axis=0)
    scale = np.maximum(1.0, np.abs(best))
    lines = [f"{'solver':<14s} {'med ms':>8s} {'p99 ms':>8s} {'max ms':>8s} {'cert %':>7s} "
             f"{'gap med':>9s} {'gap max':>9s} {'=best %':>8s} {'med/ref':>8s} {'p99/ref':>8s}"]
    rt = res[ref]["time"]
    for label, r in res.items():
        t = r["time"] * 1e3
        gap = (r["obj"] - best) / scale
        lines.append(
            f"{label:<14s} {np.median(t):8.2f} {np.percentile(t, 99):8.2f} {t.max():8.2f} "
            f"{100 * r['certified'].mean():7.1f} {np.median(gap):9.2e} {gap.max():9.2e} "
            f"{100 * np.mean(gap <= 1e-6):8.1f} {np.median(r['time']) / np.median(rt):8.1f} "
            f"{np.percentile(r['time'], 99) / np.percentile(rt, 99):8.1f}")
    # goals
    b = res[ref]
    if "gurobi 100ms" in res:
        g = res["gurobi 100ms"]
        worse = b["obj"] > g["obj"] + 1e-6 * np.maximum(1.0, np.abs(g["obj"]))
        lines.append(f"bnb 5ms worse than gurobi 100ms on {worse.sum()} / {len(worse)} instances"
                     + (f" (max excess {np.max((b['obj'] - g['obj'])[worse]):.3g}; steps "
                        f"{idx[worse].tolist()})" if worse.any() else ""))
    if "gurobi 1s" in res:
        g = res["gurobi 1s"]
        gc = g["certified"]
        same = b["certified"] & (np.abs(b["obj"] - g["obj"])
                                 <= 1e-6 * np.maximum(1.0, np.abs(g["obj"])))
        lines.append(f"gurobi 1s certified {gc.sum()} instances (steps {idx[gc].tolist()}); "
                     f"bnb 5ms certified the same optimum on {(same & gc).sum()} of them "
                     f"(steps {idx[same & gc].tolist()})")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--instances", type=int, default=100, help="instances re-solved by all backends")
    p.add_argument("--steps", type=int, default=1000, help="closed-loop steps (10 ms each)")
    p.add_argument("--quick", action="store_true", help="20 instances")
    p.add_argument("--source", choices=("scratch", "package"), default="scratch",
                   help="linear model of the scratch file (default) or the package's "
                        "nonlinear closed loop with the MPC controller")
    args = p.parse_args(argv)
    K = 20 if args.quick else args.instances

    print(f"closed loop ({args.source}): {args.steps} steps with bnb (5 ms deadline) ...",
          flush=True)
    if args.source == "package":
        inst, loop = collect_instances_package(t_end=args.steps * 0.01)
    else:
        inst, loop = collect_instances(args.steps)
    t = loop["time"] * 1e3
    print(f"bnb in the loop, all {len(t)} steps: median {np.median(t):.2f} ms, p99 "
          f"{np.percentile(t, 99):.2f} ms, max {t.max():.2f} ms, certified "
          f"{100 * loop['certified'].mean():.1f} %, median nodes {np.median(loop['nodes']):.0f}")
    cert_steps = np.flatnonzero(loop["certified"])
    if cert_steps.size:
        print(f"  certified steps: {cert_steps.size} (last at step {cert_steps.max()})")

    idx = np.unique(np.linspace(0, len(inst.fs) - 1, K).round().astype(int))
    warm = [shifted(loop["plan"][i - 1]) if i > 0 else None for i in idx]
    print(f"re-solving {len(idx)} instances with {', '.join(c[0] for c in default_configs())}")
    replay = [shifted(loop["plan"][i - 2]) if i > 1 else None for i in idx]
    res = solve_all(inst, idx, warm, replay_warm=replay)
    print(report(res, idx=idx))


if __name__ == "__main__":
    main()
