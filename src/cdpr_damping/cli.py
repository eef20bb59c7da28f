"""Command line: ``cdpr-damping robot show|list``, ``simulate``, ``compare``, ``realtime``."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["main"]


def _progress(label: str):
    """A progress callback: one updating line on a terminal, a line per quarter otherwise."""
    t0 = time.perf_counter()
    tty = sys.stderr.isatty()
    shown = [0.0]

    def report(frac: float) -> None:
        if not tty and frac < 1.0 and frac - shown[0] < 0.25:
            return
        shown[0] = frac
        text = f"  {label:<16s} {100 * frac:5.1f} %  {time.perf_counter() - t0:6.1f} s"
        if tty:
            sys.stderr.write("\r" + text + ("\n" if frac >= 1.0 else ""))
        else:
            sys.stderr.write(text + "\n")
        sys.stderr.flush()

    return report


# -- robot ------------------------------------------------------------------------------------
def robot_summary(name: str) -> dict:
    """Everything ``robot show`` prints, as JSON-friendly data (SI units)."""
    from .kinematics import W_ax
    from .linear import linearize, modal_analysis
    from .robot import load_robot
    from .statics import equilibrium_residual

    robot = load_robot(name)
    lm = linearize(robot)
    freqs, modes = modal_analysis(lm.M, lm.K_x)
    W = W_ax(robot, robot.x_e)
    _, sv, vt = np.linalg.svd(W)
    rank = int(np.sum(sv > 1e-9 * sv[0])) if sv.size else 0
    null = vt[rank:].T
    return {
        "name": robot.name, "kind": robot.kind, "source": robot.source,
        "description": robot.description, "n": robot.n, "n_c": robot.n_c, "n_a": robot.n_a,
        "mass_kg": robot.mass, "x_e": robot.x_e.tolist(),
        "tau_e_N": robot.tau_e.tolist(), "l2_m": robot.l2.tolist(),
        "equilibrium_residual": float(np.abs(equilibrium_residual(robot)).max()),
        "K_x": lm.K_x.tolist(), "natural_frequencies_Hz": freqs.tolist(),
        "mode_shapes": modes.tolist(), "W_ax": W.tolist(), "W_ax_rank": rank,
        "W_ax_null_space": null.tolist(),
    }


def _fmt_matrix(a, fmt="{:10.4g}") -> str:
    a = np.atleast_2d(np.asarray(a, dtype=float))
    return "\n".join("    " + " ".join(fmt.format(v) for v in row) for row in a)


def cmd_robot(args) -> int:
    from .robot import shipped_robots

    if args.action == "list":
        for name in shipped_robots():
            print(name)
        return 0
    s = robot_summary(args.name)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"{s['name']} ({s['kind']}, n = {s['n']}, {s['n_c']} cables, {s['n_a']} thrusters)"
          f"  [{s['source']}]")
    if s["description"]:
        print(f"  {s['description']}")
    print(f"  equilibrium pose x_e      : {np.round(s['x_e'], 6).tolist()}  (m, rad)")
    print(f"  tensions tau_e            : {np.round(s['tau_e_N'], 3).tolist()}  N")
    print(f"  free lengths l2           : {np.round(s['l2_m'], 5).tolist()}  m")
    print(f"  static residual           : {s['equilibrium_residual']:.2e}  N")
    print("  stiffness K_x (SI: N/m, N/rad, N m/m, N m/rad):")
    print(_fmt_matrix(s["K_x"]))
    print("  natural frequencies (Hz)  : " + ", ".join(f"{f:.3f}"
                                                    for f in s["natural_frequencies_Hz"]))
    print("  mode shapes (columns, mass-normalised):")
    print(_fmt_matrix(s["mode_shapes"]))
    print(f"  thruster wrench matrix W_ax (N, N m per open valve), rank {s['W_ax_rank']}:")
    print(_fmt_matrix(s["W_ax"]))
    null = np.asarray(s["W_ax_null_space"])
    if null.size:
        print("  null space of W_ax (columns):")
        print(_fmt_matrix(null))
    return 0


# -- simulate ---------------------------------------------------------------------------------
def cmd_simulate(args) -> int:
    from .robot import load_robot
    from .simulate import simulate

    robot = load_robot(args.robot)
    if args.dx0 is None:
        dx0 = (np.array([0.030, -0.020, 0.050]) if robot.kind == "planar"
               else np.array([0.02, -0.02, 0.02, 0.02, -0.02, 0.02]))
    else:
        dx0 = np.array(args.dx0, dtype=float)
        if dx0.shape != (robot.n,):
            raise SystemExit(f"error: --dx0 needs {robot.n} numbers for robot {robot.name}")
    log = simulate(robot, None, dx0, t_end=args.t_end, h=args.h,
                   progress=None if args.quiet else _progress("open loop"))
    if args.out:
        print(f"wrote {log.save(args.out)}")
    dx = log.dx
    print(f"open loop of {robot.name}: {args.t_end:g} s from dx0 = {dx0.tolist()}")
    print("  final |dx| (m, rad): " + ", ".join(f"{abs(v):.3g}" for v in dx[-1]))
    print(f"  min / max cable tension: {log.tension.min():.3f} / {log.tension.max():.3f} N")
    if args.plot:
        from .report import plot_deviations

        print(f"wrote {plot_deviations([log], args.plot)}")
    return 0


# -- compare ----------------------------------------------------------------------------------
def run_scenario(scenario, only=None, solver=None, time_limit=None, quiet=False):
    """Run the open loop and every controller of ``scenario``; returns the list of RunLogs."""
    from .scenario import build_controller

    logs = [scenario.simulate(None, progress=None if quiet else _progress("open loop"))]
    for spec in scenario.controllers:
        if only and spec.name not in only:
            continue
        if spec.type == "mpc":
            if solver is not None:
                spec = spec.with_params(solver=solver)
            if time_limit is not None:
                spec = spec.with_params(time_limit=time_limit if time_limit > 0 else None)
        meta = {"scenario": scenario.name, "params": dict(spec.params)}
        logs.append(scenario.simulate(build_controller(spec), meta=meta,
                                      progress=None if quiet else _progress(spec.name)))
    return logs


def _reference_logs(scenario, reference: str, quiet: bool) -> list:
    """The MPC rows of ``scenario`` solved by another backend (``SOLVER[:SECONDS]``, default
    0.5 s per step), or a saved run log (``path.npz``) of such a run."""
    from dataclasses import replace

    from .runlog import RunLog
    from .scenario import build_controller

    if reference.endswith(".npz"):
        log = RunLog.load(reference)
        if log.robot != scenario.robot.name or abs(log.t_end - scenario.t_end) > 1e-9:
            raise ValueError(f"reference log {reference} is a run of {log.robot} over "
                             f"{log.t_end:g} s, not of scenario {scenario.name}")
        solver = log.meta.get("params", {}).get("solver", "?")
        limit = log.meta.get("params", {}).get("time_limit", "?")
        log.controller = f"{log.controller} ({solver} {limit} s, saved)"
        return [log]
    solver, _, limit_text = reference.partition(":")
    limit = float(limit_text) if limit_text else 0.5
    logs = []
    for spec in (s for s in scenario.controllers if s.type == "mpc"):
        name = f"{spec.name} ({solver} {limit:g} s)"
        ref = replace(spec.with_params(solver=solver, time_limit=limit), name=name)
        logs.append(scenario.simulate(
            build_controller(ref), progress=None if quiet else _progress(name),
            meta={"scenario": scenario.name, "reference": True, "params": dict(ref.params)}))
    return logs


def cmd_compare(args) -> int:
    from .metrics import evaluate
    from .report import format_table, plot_deviations, plot_valves, to_json
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if not args.quiet:
        print(f"scenario {scenario.name}: robot {scenario.robot.name}, dx0 = "
              f"{scenario.dx0.tolist()}, {scenario.t_end:g} s, Ts = {scenario.Ts:g} s",
              file=sys.stderr)
    logs = run_scenario(scenario, args.only, args.solver, args.time_limit, args.quiet)
    if args.reference:
        logs.extend(_reference_logs(scenario, args.reference, args.quiet))
    T_max = float(scenario.robot.T_max.max())
    mpc = [s for s in scenario.controllers if s.type == "mpc"]
    weights = None
    if mpc:
        from .controllers.mpc import Q_REF, R_REF

        weights = (mpc[0].params.get("Q", Q_REF), float(mpc[0].params.get("r", R_REF)))
    metrics = [evaluate(log, logs[0], T_max=T_max, weights=weights) for log in logs]
    print(format_table(metrics, scenario.t_end))
    if args.json:
        print(f"wrote {to_json(metrics, args.json, extra={'scenario': scenario.name})}")
    if args.plots:
        out = Path(args.plots)
        out.mkdir(parents=True, exist_ok=True)
        print(f"wrote {plot_deviations(logs, out / 'fig4_deviations.png')}")
        print(f"wrote {plot_valves(logs[1:], out / 'fig5_valves.png')}")
    if args.save_logs:
        out = Path(args.save_logs)
        out.mkdir(parents=True, exist_ok=True)
        for log in logs:
            log.save(out / f"{log.controller.replace(' ', '_').replace('/', '_')}.npz")
        print(f"wrote run logs to {out}")
    return 0


# -- realtime ---------------------------------------------------------------------------------
def cmd_realtime(args) -> int:
    from .realtime import run_realtime
    from .scenario import build_controller, load_scenario

    scenario = load_scenario(args.scenario)
    spec = scenario.controller(args.controller)
    if args.solver:
        spec = spec.with_params(solver=args.solver)
    if args.time_limit is not None:
        spec = spec.with_params(time_limit=args.time_limit if args.time_limit > 0 else None)
    t_end = args.t_end or scenario.t_end
    result = run_realtime(scenario.robot, build_controller(spec), scenario.dx0, t_end=t_end,
                          Ts=scenario.Ts, deadline=args.deadline, h=scenario.h,
                          xdot0=scenario.xdot0, valve_time=scenario.valve_time)
    print(result.summary())
    if args.out:
        print(f"wrote {result.log.save(args.out)}")
    return 1 if (args.strict and result.missed) else 0


# -- entry point ------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cdpr-damping",
        description="Elastic cable-driven parallel robots damped by on-off thrusters "
                    "(Khayour et al.): simulate, compare the two-stage and MPC controllers.")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("robot", help="inspect robot descriptions")
    rs = r.add_subparsers(dest="action", required=True)
    show = rs.add_parser("show", help="equilibrium, stiffness, modes, thruster wrench matrix")
    show.add_argument("name", help="shipped robot name or path to a .toml file")
    show.add_argument("--json", action="store_true", help="print JSON instead of text")
    rs.add_parser("list", help="list the shipped robots")
    r.set_defaults(func=cmd_robot)

    s = sub.add_parser("simulate", help="open-loop run of the nonlinear model")
    s.add_argument("--robot", default="planar-3c4t")
    s.add_argument("--t-end", type=float, default=10.0, help="duration, s")
    s.add_argument("--dx0", type=float, nargs="+", help="initial deviation (m, rad)")
    s.add_argument("--h", type=float, default=1e-3, help="largest RK4 step, s")
    s.add_argument("--out", help="save the run log (.npz)")
    s.add_argument("--plot", help="save a plot of the deviations (.png)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_simulate)

    c = sub.add_parser("compare", help="the paper's Table 3 and Figs. 4-5 (the main job)")
    c.add_argument("--scenario", default="paper-table3", help="shipped name or .toml path")
    c.add_argument("--json", help="write all metrics to this JSON file")
    c.add_argument("--plots", help="directory for fig4_deviations.png and fig5_valves.png")
    c.add_argument("--solver", help="MIQP backend of the MPC rows (default: the scenario's)")
    c.add_argument("--time-limit", type=float,
                   help="MPC solver deadline per step, s (0: none; default: the scenario's)")
    c.add_argument("--reference", metavar="SOLVER[:SECONDS]|LOG.npz",
                   help="add the MPC row solved by another backend, e.g. gurobi:0.5 (about "
                        "8 min for paper-table3), or a saved run log of such a row")
    c.add_argument("--only", nargs="+", help="run only these controllers")
    c.add_argument("--save-logs", help="directory to save every run log (.npz)")
    c.add_argument("--quiet", action="store_true", help="no progress on stderr")
    c.set_defaults(func=cmd_compare)

    rt = sub.add_parser("realtime", help="software-in-the-loop run paced to wall-clock time")
    rt.add_argument("--scenario", default="paper-table3")
    rt.add_argument("--controller", default="MPC")
    rt.add_argument("--solver")
    rt.add_argument("--time-limit", type=float, help="solver deadline per step, s")
    rt.add_argument("--deadline", type=float, help="step deadline, s (default: Ts)")
    rt.add_argument("--t-end", type=float, help="duration, s (default: the scenario's)")
    rt.add_argument("--out", help="save the run log (.npz)")
    rt.add_argument("--strict", action="store_true", help="exit 1 if a deadline was missed")
    rt.set_defaults(func=cmd_realtime)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, ImportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
