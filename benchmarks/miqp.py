"""Benchmark of the binary-QP backends on the MPC instances of a closed-loop run.

Usage::

    python benchmarks/miqp.py                  # paper-table3, 100 sampled instances
    python benchmarks/miqp.py --instances 300
    python benchmarks/miqp.py --quick          # 20 instances
    python benchmarks/miqp.py --plant linear   # undamped linear plant: harder instances
    python benchmarks/miqp.py --anytime        # best objective vs budget, 4 sources
    python benchmarks/miqp.py --anytime --budget work   # the same on work budgets
    python benchmarks/miqp.py --anytime --scenario spatial-demo --N 25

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
    #: Warm start of each instance (the previous sample's plan shifted by one step), or None.
    warm: list[np.ndarray | None] = field(default_factory=list)


class _Recorder:
    """Wraps the MPC's solver: records every instance, its result and the plan."""

    def __init__(self, solver):
        self.solver = solver
        self.rec: dict[str, list] = {"f": [], "time": [], "cpu": [], "obj": [],
                                     "certified": [], "nodes": [], "plan": []}

    def solve(self, f, time_limit=None, warm_start=None, work_limit=None):
        c0 = time.thread_time()
        sol = self.solver.solve(f, time_limit=time_limit, warm_start=warm_start,
                                work_limit=work_limit)
        cpu = time.thread_time() - c0
        for key, value in (("f", f), ("time", sol.solve_time), ("cpu", cpu),
                           ("obj", sol.objective),
                           ("certified", sol.certified), ("nodes", sol.nodes),
                           ("plan", sol.x)):
            self.rec[key].append(value)
        return sol

    def reset(self):
        self.solver.reset()


def collect_instances(scenario: str = "paper-table3", plant: str = "nonlinear",
                      t_end: float | None = None, deadline: float = 5e-3,
                      N: int | None = None) -> tuple[Instances, dict[str, np.ndarray]]:
    """Record the MPC instances of a closed-loop run of ``scenario`` with ``bnb`` in the loop.

    ``plant="nonlinear"`` (default) runs the package's nonlinear simulator, as ``compare``
    does; ``plant="linear"`` closes the loop on the MPC's own prediction model (no cable
    damping: the oscillation never dies out, a harder stream of instances).

    ``N`` overrides the MPC horizon. Returns the instances and the per-step results of
    ``bnb`` in the loop: ``time`` (s), ``cpu`` (thread CPU time, s), ``obj``, ``certified``,
    ``nodes``, ``plan``.
    """
    from cdpr_damping.linear import linearize
    from cdpr_damping.scenario import build_controller, load_scenario
    from cdpr_damping.simulate import simulate

    sc = load_scenario(scenario)
    t_end = sc.t_end if t_end is None else t_end
    spec = next(s for s in sc.controllers if s.type == "mpc")
    extra = {} if N is None else {"N": N}
    ctrl = build_controller(spec.with_params(solver="bnb", time_limit=deadline, **extra))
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
    inst.warm = [None] + [shifted(p, ctrl.n_a) for p in rec["plan"][:-1]]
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
    sampled state is that of the *previous* sample: bnb (5 ms work budget) plans there, its
    first move is applied on the linear model, and the instance is the next state, with the
    plan shifted by one step as warm start (what a controller has). The states follow
    ``numpy.random.default_rng(seed)``.
    """
    from cdpr_damping.linear import linearize

    ctrl, sc = mpc_controller(scenario, N=N)
    disc = linearize(sc.robot).c2d(sc.Ts)
    n, b = sc.robot.n, ctrl.n_a
    rng = np.random.default_rng(seed)
    if n == 3:
        box, vel = np.array([0.03, 0.03, 0.05]), np.array([0.01, 0.01, 0.02])
    else:
        box, vel = np.full(n, 0.02), np.r_[np.full(3, 0.01), np.full(3, 0.02)]
    prev = make_solver("bnb", ctrl.problem.H, block_size=b)
    states, fs, warm = [], [], []
    for _ in range(K):
        if kind == "box":
            xp = np.r_[rng.uniform(-box, box), np.zeros(n)]
        elif kind == "near":
            xp = np.r_[rng.uniform(-1e-3, 1e-3, n), rng.uniform(-vel, vel)]
        else:
            raise ValueError(f"unknown state kind {kind!r}")
        prev.reset()
        plan = prev.solve(ctrl.problem.linear_term(xp), work_limit=5e-3).x
        x0 = disc.A @ xp + disc.B @ plan[:b]
        states.append(x0)
        fs.append(ctrl.problem.linear_term(x0))
        warm.append(shifted(plan, b))
    return Instances(ctrl.problem.H, fs, states, block_size=b, warm=warm)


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


#: Budgets of the anytime curve, ms.
BUDGETS_MS: tuple[float, ...] = (1, 2, 5, 10, 20, 50, 100, 1000)


def anytime_sources(scenario: str = "paper-table3", K: int = 10, seed: int = 0,
                    N: int | None = None) -> dict[str, Instances]:
    """The instance sources of the anytime curve, ``K`` instances each: the scenario's closed
    loop on the nonlinear plant (``loop``) and on the undamped linear plant (``linear``),
    random states in the disturbance box (``box``) and near-equilibrium states with random
    velocity (``near``). Every instance carries a warm start (the previous sample's plan
    shifted by one step)."""
    out = {}
    if N is None:
        for name, plant in (("loop", "nonlinear"), ("linear", "linear")):
            inst, _ = collect_instances(scenario, plant)
            idx = np.unique(np.linspace(1, len(inst.fs) - 1, K).round().astype(int))
            out[name] = Instances(inst.H, [inst.fs[i] for i in idx], [],
                                  inst.block_size, [inst.warm[i] for i in idx])
    for kind in ("box", "near"):
        out[kind] = state_instances(scenario, kind, K, seed, N=N)
    return out


def bench_solver(name: str, inst: Instances, label: str = "", **bnb_options):
    """The backend ``name`` for the instances' ``H`` as the benchmarks run it (bnb with the
    block size and ``bnb_options``, others single threaded), or None (and a printed reason)
    when it fails."""
    opts = ({"block_size": inst.block_size, **bnb_options} if name == "bnb"
            else {"threads": 1})
    try:
        return make_solver(name, inst.H, **opts)
    except Exception as exc:  # noqa: BLE001  (e.g. a size-limited licence)
        print(f"  {label} {name}: {type(exc).__name__}: {exc}")
        return None


def _solve_budget(name, s, f, warm, budget_s, kind, block_size):
    if name == "bnb":
        s.reset()
    try:
        if kind == "time":
            sol = s.solve(f, time_limit=budget_s, warm_start=warm)
        else:
            sol = s.solve(f, work_limit=budget_s, warm_start=warm)
    except Exception as exc:  # noqa: BLE001  (e.g. a size-limited licence)
        return np.nan, -np.inf, False, f"{type(exc).__name__}: {exc}"
    return sol.objective, sol.bound, sol.certified, None


def anytime(sources: dict[str, Instances], budgets_ms=BUDGETS_MS,
            solver_names: Sequence[str] = ("bnb", "gurobi"), kind: str = "time",
            verbose: bool = True) -> dict[tuple[str, str, str], dict[str, np.ndarray]]:
    """Best objective against budget for each (source, solver, mode).

    ``mode`` is ``"cold"`` (no warm start, solver reset) or ``"warm"`` (the instance's warm
    start; bnb still reset, so both solvers get the same information). ``kind="time"``:
    wall-clock ``time_limit``; ``"work"``: deterministic ``work_limit`` (nominal s).
    Returns ``{(source, solver, mode): {"obj", "bound", "certified"}}``, arrays of shape
    (instances, budgets).
    """
    res = {}
    for src, inst in sources.items():
        for name in solver_names:
            if name not in available_solvers:
                continue
            s = bench_solver(name, inst, src)
            if s is None:
                continue
            t0 = time.perf_counter()
            for mode in ("cold", "warm"):
                shape = (len(inst.fs), len(budgets_ms))
                obj, bnd, cert = np.full(shape, np.nan), np.full(shape, -np.inf), \
                    np.zeros(shape, bool)
                err = None
                for i, f in enumerate(inst.fs):
                    w = inst.warm[i] if mode == "warm" and inst.warm else None
                    for j, b in enumerate(budgets_ms):
                        obj[i, j], bnd[i, j], cert[i, j], e = _solve_budget(
                            name, s, f, w, b * 1e-3, kind, inst.block_size)
                        err = err or e
                res[(src, name, mode)] = {"obj": obj, "bound": bnd, "certified": cert}
                if err and verbose:
                    print(f"  {src} {name} {mode}: {err}")
            if verbose:
                print(f"  {src:<7s} {name:<7s} done in {time.perf_counter() - t0:6.1f} s",
                      flush=True)
    return res


def anytime_report(res, budgets_ms=BUDGETS_MS) -> str:
    """Tables of the anytime curve and the goal lines of issue 10.

    Per source and mode, per solver and budget: the median and the worst gap to the best
    objective known for the instance (over every run), ``(obj - best) / max(1, |best|)``,
    and the share of instances on the best (gap <= 1e-6).
    """
    lines = []
    srcs = list(dict.fromkeys(k[0] for k in res))
    for src in srcs:
        keys = [k for k in res if k[0] == src]
        objs = np.concatenate([res[k]["obj"] for k in keys], axis=1)
        best = np.nanmin(objs, axis=1)
        scale = np.maximum(1.0, np.abs(best))
        lines.append(f"\nsource {src} ({len(best)} instances): gap to the best known objective "
                     "(median / max, x1e-6) and share at the best [%]")
        lines.append(f"{'solver':<7s} {'mode':<5s} " + " ".join(f"{b:>14g}" for b in budgets_ms)
                     + "   (budget, ms)")
        for k in keys:
            gap = (res[k]["obj"] - best[:, None]) / scale[:, None]
            cells = []
            for j in range(len(budgets_ms)):
                g = gap[:, j]
                if np.all(np.isnan(g)):
                    cells.append(f"{'-':>14s}")
                    continue
                cells.append(f"{np.nanmedian(g) * 1e6:5.0f}/{np.nanmax(g) * 1e6:5.0f} "
                             f"{100 * np.nanmean(g <= 1e-6):3.0f}")
            lines.append(f"{k[1]:<7s} {k[2]:<5s} " + " ".join(cells))
        for mode in ("cold", "warm"):
            b, g = res.get((src, "bnb", mode)), res.get((src, "gurobi", mode))
            if b is None or g is None or not {5, 10, 100, 1000} <= set(budgets_ms):
                continue
            j5, j10, j100 = (list(budgets_ms).index(x) for x in (5, 10, 100))
            go = g["obj"][:, j100]
            worse = b["obj"][:, j5] > go + 1e-6 * np.maximum(1.0, np.abs(go))
            ok = ~np.isnan(go)
            lines.append(f"  {mode}: bnb 5 ms worse than gurobi 100 ms on {int(np.sum(worse & ok))}"
                         f" / {int(ok.sum())}" + (
                             f" (max excess {np.nanmax(((b['obj'][:, j5] - go) / np.maximum(1.0, np.abs(go)))[worse]):.1e} rel)"  # noqa: E501
                             if np.any(worse & ok) else ""))
            gc = g["certified"][:, -1]
            same = b["certified"][:, j10] & (np.abs(b["obj"][:, j10] - g["obj"][:, -1])
                                              <= 1e-6 * np.maximum(1.0, np.abs(g["obj"][:, -1])))
            lines.append(f"  {mode}: gurobi certifies within 1 s on {int(gc.sum())}; bnb "
                         f"certifies the same optimum within 10 ms on {int((same & gc).sum())}"
                         f" of them (and certifies {int(b['certified'][:, j10].sum())} in all)")
            below = [int(np.sum(b["obj"][:, j] <= g["obj"][:, j] + 1e-6 * np.maximum(
                1.0, np.abs(g["obj"][:, j])))) for j in range(len(budgets_ms))]
            lines.append(f"  {mode}: instances where bnb <= gurobi at each budget: "
                         + ", ".join(f"{b_}ms {c}/{int(ok.sum())}"
                                     for b_, c in zip(budgets_ms, below, strict=True)))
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
    p.add_argument("--anytime", action="store_true",
                   help="anytime curve: best objective vs budget (1 ms .. 1 s) for bnb and "
                        "Gurobi, cold and warm, on four instance sources")
    p.add_argument("--per-source", type=int, default=10,
                   help="instances per source of the anytime curve (default 10)")
    p.add_argument("--budget", choices=("time", "work"), default="time",
                   help="anytime curve budgets as wall-clock time_limit (default) or as "
                        "deterministic work_limit")
    p.add_argument("--N", type=int, help="horizon override (anytime: state sources only)")
    args = p.parse_args(argv)
    if args.anytime:
        K = 4 if args.quick else args.per_source
        budgets = (1, 5, 100) if args.quick else BUDGETS_MS
        print(f"anytime curve on {args.scenario}: {K} instances per source, budgets "
              f"{budgets} ms ({args.budget})", flush=True)
        sources = anytime_sources(args.scenario, K, N=args.N)
        res = anytime(sources, budgets, kind=args.budget)
        print(anytime_report(res, budgets))
        return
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
