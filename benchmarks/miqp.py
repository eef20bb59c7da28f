"""Benchmark of the binary-QP backends on the MPC instances of a closed-loop run.

Usage::

    python benchmarks/miqp.py                  # paper-table3, 100 sampled instances
    python benchmarks/miqp.py --instances 300
    python benchmarks/miqp.py --quick          # 20 instances
    python benchmarks/miqp.py --plant linear   # undamped linear plant: harder instances

The closed loop of the scenario (paper-table3: 1000 steps = 10 s on the nonlinear model, as
``cdpr-damping compare`` runs it) is run with the MPC controller and ``bnb`` (5 ms deadline)
applying the first move; ``bnb`` is timed on *every* step of that run (with the state it
keeps between calls, as in the controller). ``K`` instances evenly spread over the run are
then re-solved by every backend, each given as warm start the previous step's ``bnb`` plan
shifted by one time step (the information a controller has). Times are wall clock on a
shared machine: read medians and ratios, not single values.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from cdpr_damping.solvers import available_solvers, make_solver

NA = 4  # thrusters per time step (planar-3c4t)


@dataclass
class Instances:
    """MPC instances: fixed ``H``, one ``f`` per sample, and the states they came from."""

    H: np.ndarray
    fs: list[np.ndarray]
    states: list[np.ndarray] = field(default_factory=list)
    block_size: int = NA


class _Recorder:
    """Wraps the MPC's solver: records every instance, its result and the plan."""

    def __init__(self, solver):
        self.solver = solver
        self.rec: dict[str, list] = {"f": [], "time": [], "obj": [], "certified": [],
                                     "nodes": [], "plan": []}

    def solve(self, f, time_limit=None, warm_start=None):
        sol = self.solver.solve(f, time_limit=time_limit, warm_start=warm_start)
        for key, value in (("f", f), ("time", sol.solve_time), ("obj", sol.objective),
                           ("certified", sol.certified), ("nodes", sol.nodes),
                           ("plan", sol.x)):
            self.rec[key].append(value)
        return sol

    def reset(self):
        self.solver.reset()


def collect_instances(scenario: str = "paper-table3", plant: str = "nonlinear",
                      t_end: float | None = None, deadline: float = 5e-3
                      ) -> tuple[Instances, dict[str, np.ndarray]]:
    """Record the MPC instances of a closed-loop run of ``scenario`` with ``bnb`` in the loop.

    ``plant="nonlinear"`` (default) runs the package's nonlinear simulator, as ``compare``
    does; ``plant="linear"`` closes the loop on the MPC's own prediction model (no cable
    damping: the oscillation never dies out, a harder stream of instances).

    Returns the instances and the per-step results of ``bnb`` in the loop: ``time`` (s),
    ``obj``, ``certified``, ``nodes``, ``plan``.
    """
    from cdpr_damping.linear import linearize
    from cdpr_damping.scenario import build_controller, load_scenario
    from cdpr_damping.simulate import simulate

    sc = load_scenario(scenario)
    t_end = sc.t_end if t_end is None else t_end
    spec = next(s for s in sc.controllers if s.type == "mpc")
    ctrl = build_controller(spec.with_params(solver="bnb", time_limit=deadline))
    model = linearize(sc.robot)
    ctrl.reset(sc.robot, model, sc.Ts)
    recorder = _Recorder(ctrl.solver)
    if plant == "nonlinear":
        reset = ctrl.reset

        def reset_and_record(robot, model, Ts):  # simulate() resets the controller
            reset(robot, model, Ts)
            recorder.solver = ctrl.solver
            ctrl.solver = recorder

        ctrl.reset = reset_and_record
        simulate(sc.robot, ctrl, sc.dx0, t_end=t_end, Ts=sc.Ts, xdot0=sc.xdot0, h=sc.h)
    else:
        ctrl.solver = recorder
        disc = model.c2d(sc.Ts)
        x = np.r_[sc.dx0, sc.xdot0]
        for k in range(int(round(t_end / sc.Ts))):
            u = ctrl.step(k * sc.Ts, x).states_at(0.0)
            x = disc.A @ x + disc.B @ u
    rec = recorder.rec
    inst = Instances(ctrl.problem.H, rec.pop("f"), block_size=ctrl.n_a)
    return inst, {k: np.array(v) for k, v in rec.items()}


def mpc_controller(scenario: str = "paper-table3", N: int | None = None,
                   **params) -> tuple[object, object]:
    """The scenario's first MPC controller, reset on its robot (``N`` and other parameters
    overridden when given): returns ``(controller, scenario)``; ``controller.problem`` holds
    ``H`` and the linear term."""
    from cdpr_damping.linear import linearize
    from cdpr_damping.scenario import build_controller, load_scenario

    sc = load_scenario(scenario)
    spec = next(s for s in sc.controllers if s.type == "mpc")
    if N is not None:
        params["N"] = N
    ctrl = build_controller(spec.with_params(**params))
    ctrl.reset(sc.robot, linearize(sc.robot), sc.Ts)
    return ctrl, sc


def state_instances(scenario: str = "paper-table3", kind: str = "box", K: int = 20,
                    seed: int = 0, N: int | None = None) -> Instances:
    """MPC instances at sampled states (not from any closed loop).

    ``kind="box"``: pose deviation uniform in the disturbance box ``+-[30 mm, 30 mm, 50 mrad]``
    (planar; spatial: ``+-20 mm`` / ``+-20 mrad`` on every coordinate, the robot's slack-free
    range), at rest. ``kind="near"``: near equilibrium, pose within +-1 mm / +-1 mrad and a
    random velocity within +-10 mm/s, +-20 mrad/s (a sub-millimetre oscillation's). The
    states follow ``numpy.random.default_rng(seed)``.
    """
    ctrl, sc = mpc_controller(scenario, N=N)
    n = sc.robot.n
    rng = np.random.default_rng(seed)
    if n == 3:
        box, vel = np.array([0.03, 0.03, 0.05]), np.array([0.01, 0.01, 0.02])
    else:
        box, vel = np.full(n, 0.02), np.r_[np.full(3, 0.01), np.full(3, 0.02)]
    states, fs = [], []
    for _ in range(K):
        if kind == "box":
            x0 = np.r_[rng.uniform(-box, box), np.zeros(n)]
        elif kind == "near":
            x0 = np.r_[rng.uniform(-1e-3, 1e-3, n), rng.uniform(-vel, vel)]
        else:
            raise ValueError(f"unknown state kind {kind!r}")
        states.append(x0)
        fs.append(ctrl.problem.linear_term(x0))
    return Instances(ctrl.problem.H, fs, states, block_size=ctrl.n_a)


def shifted(plan: np.ndarray, b: int = NA) -> np.ndarray:
    """The plan moved one time step earlier, closed valves appended (as the MPC does)."""
    return np.concatenate([plan[b:], np.zeros(b)])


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
    p.add_argument("--scenario", default="paper-table3")
    p.add_argument("--t-end", type=float, help="closed-loop duration, s (default: scenario's)")
    p.add_argument("--quick", action="store_true", help="20 instances")
    p.add_argument("--plant", choices=("nonlinear", "linear"), default="nonlinear",
                   help="close the loop on the nonlinear simulator (default) or on the MPC's "
                        "undamped linear model (harder instances)")
    args = p.parse_args(argv)
    K = 20 if args.quick else args.instances

    print(f"closed loop of {args.scenario} ({args.plant} plant) with bnb (5 ms deadline) ...",
          flush=True)
    inst, loop = collect_instances(args.scenario, args.plant, args.t_end)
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
