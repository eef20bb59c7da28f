"""Command line: ``cdpr-damping robot|scenario list|show``, ``simulate``, ``compare``,
``realtime``, ``estimator-calibrate``, ``calibrate``, ``campaign``, ``tune`` (the last two in
:mod:`cdpr_damping.campaign.cli`).

Every error a user can cause (a bad file, flag or value) is one ``error:`` line on stderr and
exit status 2; nothing the user types gives a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

from ._argtypes import finite, nonnegative, positive, positive_int

if TYPE_CHECKING:
    import numpy as np
# numpy and everything numerical are imported inside the commands that use them, so that
# `--version`, `--help` and the parsing of every command start in a fraction of a second.

__all__ = ["build_parser", "main"]


def _progress(label: str):
    """A progress callback: one updating line on a terminal, a line per quarter otherwise."""
    t0 = time.perf_counter()
    tty = sys.stderr.isatty()
    shown = [0.0]

    def report(frac: float) -> None:
        if not tty and frac < 1.0 and frac - shown[0] < 0.25:
            return
        shown[0] = frac
        text = f"  {label:<24s} {100 * frac:5.1f} %  {time.perf_counter() - t0:6.1f} s"
        if tty:
            sys.stderr.write("\r" + text + ("\n" if frac >= 1.0 else ""))
        else:
            sys.stderr.write(text + "\n")
        sys.stderr.flush()

    return report




# -- robot ------------------------------------------------------------------------------------
def robot_summary(name: str) -> dict:
    """Everything ``robot show`` prints, as JSON-friendly data (SI units).

    Parameters
    ----------
    name : str
        Shipped robot name or path.

    Returns
    -------
    dict
    """
    import numpy as np

    from .kinematics import W_ax
    from .linear import linearize, modal_analysis
    from .robotfile import load_robot
    from .statics import equilibrium_residual

    robot = load_robot(name)
    lm = linearize(robot)
    freqs, modes = modal_analysis(lm.M, lm.K_x)
    W = W_ax(robot, robot.x_e)
    from .controllability import wrench_cone

    if robot.n_a:
        _, sv, vt = np.linalg.svd(W)
        rank = int(np.sum(sv > 1e-9 * sv[0])) if sv.size else 0
        null = vt[rank:].T
    else:
        rank, null = 0, np.zeros((0, 0))
    cone = wrench_cone(W)
    survives = [i + 1 for i in range(robot.n_a)
                if wrench_cone(np.delete(W, i, axis=1)).spans]
    return {
        "name": robot.name, "kind": robot.kind, "source": robot.source,
        "description": robot.description, "n": robot.n, "n_c": robot.n_c, "n_a": robot.n_a,
        "pose_labels": list(robot.pose_labels),
        "mass_kg": robot.mass, "x_e": robot.x_e.tolist(),
        "tau_e_N": robot.tau_e.tolist(), "l2_m": robot.l2.tolist(),
        "equilibrium_residual": float(np.abs(equilibrium_residual(robot)).max()),
        "K_x": lm.K_x.tolist(), "natural_frequencies_Hz": freqs.tolist(),
        "mode_shapes": modes.tolist(), "W_ax": W.tolist(), "W_ax_rank": rank,
        "W_ax_null_space": null.tolist(),
        "thrusters_span": cone.spans,
        "thrusters_cone": cone.describe(robot.pose_labels),
        "spans_without_valve": survives,
    }


def _fmt_matrix(a, fmt="{:10.4g}") -> str:
    import numpy as np

    a = np.atleast_2d(np.asarray(a, dtype=float))
    return "\n".join("    " + " ".join(fmt.format(v) for v in row) for row in a)


def cmd_robot(args) -> int:
    import numpy as np

    from .robotfile import shipped_robots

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
    print(f"  pose                      : {', '.join(s['pose_labels'])}")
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
    if s["n_a"]:
        print(f"  thruster wrench matrix W_ax (N, N m per open valve), rank {s['W_ax_rank']}:")
        print(_fmt_matrix(s["W_ax"]))
    else:
        print("  no thrusters")
    null = np.asarray(s["W_ax_null_space"])
    if null.size:
        print("  null space of W_ax (columns):")
        print(_fmt_matrix(null))
    print(f"  thrusters: {s['thrusters_cone']}")
    for line in robot_rules(s):
        print(f"  {line}")
    if s["thrusters_span"]:
        print(f"  single valve failure: {single_failure_text(s['spans_without_valve'], s['n_a'])}")
    return 0


def single_failure_text(survives: list[int], n_a: int) -> str:
    """What losing one valve does, in words: which single losses leave every direction.

    Parameters
    ----------
    survives : list of int
        1-based numbers of the valves whose loss (alone) leaves every direction reachable.
    n_a : int
        Number of thrusters.

    Returns
    -------
    str
    """
    def names(nums: list[int]) -> str:
        return ", ".join(f"T{i}" for i in nums)

    lost = [i for i in range(1, n_a + 1) if i not in survives]
    if not lost:
        return "every direction stays reachable after losing any one valve"
    if not survives:
        return "losing any one valve leaves a direction the others cannot push in"
    return (f"every direction stays reachable after losing any one of {names(survives)}; "
            f"losing {names(lost)} is not tolerated (a direction the others cannot push in)")


def robot_rules(s: dict) -> list[str]:
    """The rules a robot's counts break, one sentence each (none when it keeps them).

    A robot needs at least ``n`` cables (checked when the file loads) and, to push in every
    direction of its ``n``-coordinate pose with push-only thrusters, at least ``n + 1``
    thrusters (a positively spanning set of ``n``-vectors has at least ``n + 1`` of them).

    Parameters
    ----------
    s : dict
        :func:`robot_summary`.

    Returns
    -------
    list of str
    """
    n, n_a = s["n"], s["n_a"]
    if 0 < n_a < n + 1:
        return [f"rule: pushing every way in {n} DoF takes at least {n + 1} thrusters (push-"
                f"only thrusters span the {n} directions only with {n + 1} or more); this "
                f"robot has {n_a}, so some direction is left to the cables' own damping"]
    return []


# -- scenario ---------------------------------------------------------------------------------
def cmd_scenario(args) -> int:
    from .scenario import load_scenario, shipped_scenarios

    if args.action == "list":
        names = shipped_scenarios()
        width = max((len(name) for name in names), default=0)
        for name in names:
            print(f"{name:<{width}s}  {load_scenario(name).description}")
        return 0
    sc = load_scenario(args.name)
    data = {"source": sc.source, "description": sc.description, **sc.to_dict()}
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    print(f"{sc.name}  [{sc.source}]")
    if sc.description:
        print(f"  {sc.description}")
    print(f"  robot {sc.robot.name}; dx0 = {sc.dx0.tolist()} (m, rad); xdot0 = "
          f"{sc.xdot0.tolist()}; t_end = {sc.t_end:g} s; Ts = {sc.Ts:g} s")
    from .scenario import LISTS, SECTIONS

    # the values as a scenario file writes them (None: "none"), so that a line can be copied
    for key in SECTIONS:
        note = "" if _not_default(sc, key) else "  (defaults)"
        print(f"  [{key}]{note} " + _fmt_settings(getattr(sc, key).to_table()))
    print("  [tank] " + ("none (unlimited gas)" if sc.tank is None
                         else _fmt_settings(sc.tank.to_table())))
    for key in LISTS:
        entries = getattr(sc, key)
        if not entries:
            print(f"  [[{key}]] none")
        for entry in entries:
            print(f"  [[{key}]] " + _fmt_settings(entry.to_table()))
    for spec in sc.controllers:
        print(f"  controller {spec.name} ({spec.type}):")
        for key, value in spec.settings.to_table().items():
            print(f"      {key} = {json.dumps(value)}")
        print(f"      -> {allocation_text(spec, sc.robot)}")
    return 0


def _not_default(scenario, key: str) -> bool:
    """Whether a scenario's section differs from the section's defaults."""
    from .scenario import SECTIONS

    return getattr(scenario, key).to_dict() != SECTIONS[key]().to_dict()


def _fmt_settings(d: dict) -> str:
    return ", ".join(f"{k} = {json.dumps(v)}" for k, v in d.items()) or "(empty)"


def allocation_text(spec, robot) -> str:
    """Which thrust allocation a controller uses on a robot, and why (one line).

    Parameters
    ----------
    spec : ControllerSpec
        The controller.
    robot : Robot
        The robot it runs on.

    Returns
    -------
    str
    """
    if spec.type != "two-stage":
        return "allocation: none (the MPC chooses the valve states directly)"
    from .controllers.two_stage import allocation_choice
    from .kinematics import W_ax

    W_t = W_ax(robot, robot.x_e) / robot.T_max
    used, why = allocation_choice(W_t, spec.params.get("allocation", "auto"))
    return f"allocation: {used} ({why})"


# -- outputs ----------------------------------------------------------------------------------
def _check_outputs(args, files: dict | None = None, dirs: dict | None = None) -> None:
    """Every output path of a command, checked before any work (one definition of the rules:
    :mod:`cdpr_damping.outputs`)."""
    from .outputs import PLOT_SUFFIXES, check_output_dir, check_output_file
    from .runlog import LOG_FORMATS

    kinds = {"log": LOG_FORMATS, "plot": PLOT_SUFFIXES}
    for attr, (flag, suffixes) in (files or {}).items():
        if getattr(args, attr, None):
            check_output_file(getattr(args, attr), flag, kinds.get(suffixes, suffixes))
    for attr, flag in (dirs or {}).items():
        if getattr(args, attr, None):
            check_output_dir(getattr(args, attr), flag)


# -- simulate ---------------------------------------------------------------------------------
def cmd_simulate(args) -> int:
    import numpy as np

    from .robotfile import load_robot
    from .simulate import SimulationSettings, simulate

    _check_outputs(args, files={"out": ("--out", "log"), "plot": ("--plot", "plot")})
    robot = load_robot(args.robot)
    if args.dx0 is None:
        dx0 = (np.array([0.030, -0.020, 0.050]) if robot.kind == "planar"
               else np.array([0.02, -0.02, 0.02, 0.02, -0.02, 0.02]))
    else:
        dx0 = _pose_arg(args.dx0, robot, "--dx0")
    xdot0 = None if args.xdot0 is None else _pose_arg(args.xdot0, robot, "--xdot0")
    log = simulate(robot, None, dx0, t_end=args.t_end, xdot0=xdot0,
                   simulation=SimulationSettings(h=args.h),
                   progress=None if args.quiet else _progress("open loop"))
    if args.out:
        for path in log.export(args.out):
            print(f"wrote {path}")
    dx = log.dx
    print(f"open loop of {robot.name}: {args.t_end:g} s from dx0 = {dx0.tolist()}")
    print("  final |dx| (m, rad): " + ", ".join(f"{abs(v):.3g}" for v in dx[-1]))
    print(f"  min / max cable tension: {log.tension.min():.3f} / {log.tension.max():.3f} N")
    slack = slack_text(log.t, log.tension)
    if slack:
        print(f"  {slack}")
    if args.plot:
        from .report import plot_deviations

        title = "Open-loop deviation from the equilibrium pose"
        print(f"wrote {plot_deviations([log], args.plot, title=title)}")
    return 0


def slack_text(t: np.ndarray, tension: np.ndarray) -> str:
    """Which cables went slack (zero tension) and when, in words; empty when none did.

    Parameters
    ----------
    t : ndarray, shape (K,)
        Output times, s.
    tension : ndarray, shape (K, n_c)
        Cable tensions, N (zero when slack).

    Returns
    -------
    str
    """
    import numpy as np

    slack = tension <= 0.0
    if not slack.any():
        return ""
    parts = []
    for i in np.flatnonzero(slack.any(axis=0)):
        first = float(t[np.argmax(slack[:, i])])
        share = 100.0 * slack[:, i].mean()
        parts.append(f"cable {i + 1} from {first:.3f} s ({share:.1f} % of the run)")
    return ("slack cables (tension 0: the cable went slack, the model's stiffness no longer "
            "holds): " + ", ".join(parts))


def _pose_arg(values, robot, flag: str) -> np.ndarray:
    import numpy as np

    from .errors import SettingsError

    if len(values) != robot.n:
        raise SettingsError(flag, f"needs {robot.n} numbers for robot {robot.name} "
                            f"({', '.join(robot.pose_labels)})", values)
    return np.array(values, dtype=float)


# -- compare ----------------------------------------------------------------------------------
def _scenario_with_overrides(args):
    """The scenario of ``args.scenario`` with the command line's ``--dx0``, ``--xdot0``,
    ``--t-end`` and ``--band``; a change the scenario refuses (a fault after a shorter
    ``--t-end``) names the option, its value and the scenario file."""
    from .errors import SettingsError
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario)
    given = {}  # scenario field -> (option, value as typed, value)
    if getattr(args, "dx0", None) is not None:
        given["dx0"] = ("--dx0", args.dx0, _pose_arg(args.dx0, scenario.robot, "--dx0"))
    if getattr(args, "xdot0", None) is not None:
        given["xdot0"] = ("--xdot0", args.xdot0,
                          _pose_arg(args.xdot0, scenario.robot, "--xdot0"))
    if getattr(args, "t_end", None) is not None:
        given["t_end"] = ("--t-end", args.t_end, args.t_end)
    if getattr(args, "band", None) is not None:
        given["settling_band"] = ("--band", args.band,
                                  _pose_arg(args.band, scenario.robot, "--band"))
    if not given:
        return scenario
    try:
        return scenario.replace(**{k: v[2] for k, v in given.items()})
    except SettingsError as err:
        def refuses(key: str) -> bool:
            try:
                scenario.replace(**{key: given[key][2]})
            except SettingsError:
                return True
            return False

        # the option that the scenario refuses alone, else all of them together
        blamed = next(([k] for k in given if refuses(k)), list(given))
        flags = [given[k][0] for k in blamed]
        typed = " ".join(f"{given[k][0]} " + (" ".join(f"{x:g}" for x in given[k][1])
                                               if isinstance(given[k][1], list)
                                               else f"{given[k][1]:g}") for k in blamed)
        raise SettingsError(", ".join(flags), f"{typed} does not suit scenario file "
                            f"{scenario.source} ({err})") from err


def _mpc_changes(args) -> dict:
    changes = {}
    if args.solver is not None:
        changes["solver"] = args.solver
    if args.time_limit is not None:
        changes["time_limit"] = args.time_limit or None  # 0: no limit
    if getattr(args, "work_limit", None) is not None:
        changes["work_limit"] = args.work_limit or None
        if args.time_limit is None:  # a work budget alone: the same plan on any load
            changes["time_limit"] = None
    return changes


def _budget(args) -> str:
    """compare's MPC budget: the work budget the scenario's deadline is worth by default (the
    same table on any machine); the wall clock when asked (--budget wall, or --time-limit)."""
    if args.budget is not None:
        return args.budget
    return "wall" if args.time_limit is not None else "work"


def _compile_notice(quiet: bool) -> None:
    """Say so when the compiled kernels are not in numba's cache yet (first run only)."""
    if quiet:
        return
    from importlib import resources

    cache = resources.files("cdpr_damping") / "__pycache__"
    try:
        cached = any(p.name.startswith("_kernels.rk4_span") for p in cache.iterdir())
    except (FileNotFoundError, NotADirectoryError, OSError):
        cached = False
    if not cached:
        print("compiling the numba kernels (first run only: about 35 s of CPU, then cached)",
              file=sys.stderr, flush=True)


def cmd_compare(args) -> int:
    from .experiment import compare
    from .report import format_table, plot_deviations, plot_valves, to_json

    _check_outputs(args, files={"json": ("--json", ("json",))},
                   dirs={"plots": "--plots", "save_logs": "--save-logs"})
    _compile_notice(args.quiet)
    scenario = _scenario_with_overrides(args)
    if not args.quiet:
        print(f"scenario {scenario.name}: robot {scenario.robot.name}, dx0 = "
              f"{scenario.dx0.tolist()}, {scenario.t_end:g} s, Ts = {scenario.Ts:g} s",
              file=sys.stderr)
    budget = _budget(args)
    if not args.quiet:
        print(f"MPC solver budget: {budget} (" + (
            "the deterministic work the deadline is worth: the same table on any machine; "
            "--budget wall or --time-limit S for the wall clock)" if budget == "work" else
            "the wall-clock deadline: results depend on the machine's speed and load)"),
            file=sys.stderr)
        for spec in scenario.controllers:
            if spec.type == "two-stage" and (not args.only or spec.name in args.only):
                print(f"  {spec.name}: {allocation_text(spec, scenario.robot)}",
                      file=sys.stderr)
    result = compare(scenario, only=args.only, mpc_changes=_mpc_changes(args),
                     reference=args.reference, progress=None if args.quiet else _progress,
                     budget=budget)
    logs, metrics = result.logs, result.metrics
    print(format_table(metrics, scenario.t_end))
    if args.json:
        extra = {"scenario": scenario.to_dict(), "command": sys.argv[1:]}
        print(f"wrote {to_json(metrics, args.json, extra=extra)}")
    if args.plots:
        out = Path(args.plots)
        events = scenario_events(scenario)
        zoom = "auto" if args.zoom is None else (args.zoom or None)
        fig4 = plot_deviations(logs, out / "fig4_deviations.png", events=events, zoom=zoom)
        print(f"wrote {fig4}")
        print(f"wrote {plot_valves(logs, out / 'fig5_valves.png', events=events, zoom=zoom)}")
    if args.save_logs:
        out = Path(args.save_logs)
        for log in logs:
            stem = log.controller.replace(" ", "_").replace("/", "_")
            log.export(out / f"{stem}.{args.log_format}")
        print(f"wrote run logs ({args.log_format}) to {out}")
    return 0


def scenario_events(scenario) -> list[tuple[float, float, str]]:
    """The scenario's faults and kicks as figure events ``(start s, end s, label)``.

    Parameters
    ----------
    scenario : Scenario

    Returns
    -------
    list of tuple
    """
    events = [(f.t, f.t, f"T{f.valve} {f.kind}") for f in scenario.faults]
    events += [(k.t, k.t + k.duration, "kick") for k in scenario.kicks]
    return sorted(events)


# -- realtime ---------------------------------------------------------------------------------
def cmd_realtime(args) -> int:
    from .realtime import run_realtime

    _check_outputs(args, files={"out": ("--out", "log")})
    scenario = _scenario_with_overrides(args)
    spec = scenario.controller(args.controller)
    if spec.type == "mpc":
        changes = _mpc_changes(args)
        if changes:
            spec = spec.with_params(**changes)
    elif args.solver is not None or args.time_limit is not None:
        from .errors import SettingsError

        raise SettingsError("--solver/--time-limit", f"controller {spec.name} is not an MPC")
    options = scenario.loop_options()
    robot = scenario.robot
    result = run_realtime(robot, spec.build(), options.pop("dx0"), t_end=options.pop("t_end"),
                          Ts=options.pop("Ts"), deadline=args.deadline, **options)
    print(result.summary())
    if args.json:
        data = {"scenario": scenario.name, "controller": spec.name, "Ts": result.Ts,
                "deadline": result.deadline, "steps": len(result.compute),
                "missed": len(result.missed), "stages": result.budget()}
        Path(args.json).write_text(json.dumps(data, indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.out:
        for path in result.log.export(args.out):
            print(f"wrote {path}")
    return 1 if (args.strict and result.missed) else 0


# -- controller-server / plant-server ---------------------------------------------------------
def _controller_side(scenario, spec):
    from .controller_side import ControllerSide

    sim = scenario.simulation
    return ControllerSide(scenario.robot, spec.build(), scenario.Ts,
                          estimator=scenario.estimator, sensor=scenario.sensor,
                          valves=scenario.valves, fdi=scenario.fdi,
                          compute_delay=sim.compute_delay, h=sim.h)


def cmd_controller_server(args) -> int:
    import numpy as np

    from .experiment import with_budget
    from .link import parse_address, serve_controller

    scenario = _scenario_with_overrides(args)
    listen = parse_address(args.listen, "--listen", args.allow_remote)
    plant = parse_address(args.plant, "--plant", args.allow_remote)
    spec = with_budget(scenario.controller(args.controller), args.budget)
    warm = _controller_side(scenario, spec)  # load every compiled kernel before listening
    warm.step(0.0, [], np.concatenate([scenario.robot.x_e, np.zeros(scenario.robot.n)]))
    side = _controller_side(scenario, spec)
    report = serve_controller(side, listen, plant, watchdog=args.watchdog,
                              start_timeout=args.start_timeout)
    print(f"controller side: {report.samples} samples, {len(report.sent)} commands sent, "
          f"{report.resent} resent, {report.stale} stale, {report.bad} bad datagrams; "
          f"stopped: {report.reason}")
    if args.report:
        Path(args.report).write_text(json.dumps(vars(report)) + "\n")
    return 0 if report.reason in ("bye", "max samples") else 1


def cmd_plant_server(args) -> int:
    import math

    from .actuators import ActuatorBelief
    from .estimation import make_estimator
    from .linear import linearize
    from .link import parse_address, serve_plant
    from .simulate import RobotSide
    from .wire import closed_command

    sc = _scenario_with_overrides(args)
    listen = parse_address(args.listen, "--listen", args.allow_remote)
    controller = parse_address(args.controller, "--controller", args.allow_remote)
    told = sc.valves.told()
    needs_frames = make_estimator(sc.estimator, sc.sensor, sc.robot, linearize(sc.robot), told,
                                  sc.Ts, ActuatorBelief(sc.robot.T_max, told)).needs_frames

    def robot_side():
        return RobotSide(sc.robot, sc.plant, sc.simulation, sc.valves, sc.tank, sc.faults,
                         sc.kicks, sensor=sc.sensor if needs_frames else None, Ts=sc.Ts)

    warm = robot_side()  # load every compiled kernel before the first sample goes out
    warm.reset(sc.dx0, sc.xdot0, sc.Ts)
    warm.frames(0.0)
    warm.command(closed_command(sc.robot.n_a), sc.Ts, 0.0)
    warm.advance(sc.Ts)
    warm.sim.log()
    rig = robot_side()
    rig.reset(sc.dx0, sc.xdot0, sc.t_end)
    n_steps = math.ceil(sc.t_end / sc.Ts - 1e-9)
    report = serve_plant(rig, n_steps, sc.Ts, sc.simulation.compute_delay, listen, controller,
                         send_state=not needs_frames, mode=args.mode, timeout=args.timeout,
                         start_timeout=args.start_timeout)
    print(f"plant ({args.mode}): {len(report.applied)} commands applied, "
          f"{len(report.missed)} missed, {report.late} late, {report.resends} samples resent; "
          f"stopped: {report.reason}")
    if args.report:
        Path(args.report).write_text(json.dumps(vars(report)) + "\n")
    if args.out:
        log = rig.sim.log("udp", sc.Ts, {"scenario": sc.name, "link": args.mode})
        for path in log.export(args.out):
            print(f"wrote {path}")
    return 0 if report.reason == "done" else 1


# -- estimator-calibrate ----------------------------------------------------------------------
def cmd_estimator_calibrate(args) -> int:
    from .calibration import calibrate_estimator, load_frames
    from .errors import SettingsError
    from .scenario import load_scenario

    data = None
    name = args.scenario
    if name is None:
        if not str(args.log).endswith(".npz"):
            raise SettingsError("--scenario", "is needed with a CSV of frames (the robot, "
                                "sensor and valves the frames were recorded with)")
        data = load_frames(args.log)
        name = data.scenario
        if not name:
            raise SettingsError("--scenario", f"the log {args.log} names no scenario: give one")
    scenario = load_scenario(name)
    if data is None:
        data = load_frames(args.log, tuple(scenario.robot.pose_labels))
    rest = None if args.rest is None else tuple(args.rest)
    cal = calibrate_estimator(data, scenario, rest=rest, burn_in=args.burn_in,
                              max_evaluations=args.evaluations, damping=args.damping)
    if args.json:
        print(json.dumps(cal.to_dict(), indent=2))
    else:
        print(cal.text())
    if args.out:
        Path(args.out).write_text(cal.toml())
        print(f"wrote {args.out}")
    return 0


# -- calibrate --------------------------------------------------------------------------------
def cmd_calibrate(args) -> int:
    import numpy as np

    from .worktime import measure_work_cost

    cost = measure_work_cost(args.scenario, args.controller, work_limit=args.work_limit,
                             solves=args.solves, seed=args.seed)
    if args.json:
        print(json.dumps(cost.to_dict(), indent=2, allow_nan=False
                         if np.isfinite(cost.load) else True))
    else:
        print(cost.text())
    return 0


# -- entry point ------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``cdpr-damping`` command.

    Returns
    -------
    argparse.ArgumentParser
    """
    from . import __version__

    p = argparse.ArgumentParser(
        prog="cdpr-damping",
        description="Elastic cable-driven parallel robots damped by on-off thrusters "
                    "(Khayour et al.): simulate, compare the two-stage and MPC controllers.")
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("robot", help="inspect robot descriptions")
    rs = r.add_subparsers(dest="action", required=True)
    show = rs.add_parser("show", help="equilibrium, stiffness, modes, thruster wrench matrix")
    show.add_argument("name", help="shipped robot name or path to a .toml file")
    show.add_argument("--json", action="store_true", help="print JSON instead of text")
    rs.add_parser("list", help="list the shipped robots")
    r.set_defaults(func=cmd_robot)

    sc = sub.add_parser("scenario", help="inspect scenario files")
    ss = sc.add_subparsers(dest="action", required=True)
    sshow = ss.add_parser("show", help="robot, disturbance, timing, controllers and settings")
    sshow.add_argument("name", help="shipped scenario name or path to a .toml file")
    sshow.add_argument("--json", action="store_true", help="print JSON instead of text")
    ss.add_parser("list", help="list the shipped scenarios")
    sc.set_defaults(func=cmd_scenario)

    s = sub.add_parser("simulate", help="open-loop run of the nonlinear model")
    s.add_argument("--robot", default="planar-3c4t",
                   help="shipped robot name or path to a .toml file (default: planar-3c4t)")
    s.add_argument("--t-end", type=positive, default=10.0, help="duration, s")
    s.add_argument("--dx0", type=finite, nargs="+", help="initial deviation (m, rad)")
    s.add_argument("--xdot0", type=finite, nargs="+", help="initial rates (m/s, rad/s)")
    s.add_argument("--h", type=positive, default=1e-3, help="largest RK4 step, s")
    s.add_argument("--out", help="save the run log: .npz (loadable), .csv or .mat (MATLAB)")
    s.add_argument("--plot", help="save a plot of the deviations (.png)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_simulate)

    c = sub.add_parser("compare", help="the paper's Table 3 and Figs. 4-5 (the main job)")
    c.add_argument("--scenario", default="paper-table3", help="shipped name or .toml path")
    c.add_argument("--json", help="write all metrics to this JSON file")
    c.add_argument("--plots", help="directory for fig4_deviations.png and fig5_valves.png")
    c.add_argument("--zoom", type=nonnegative, metavar="SECONDS",
                   help="end of the transient zoom column of the figures, s (0: none; "
                        "default: from the damping times)")
    c.add_argument("--solver", help="MIQP backend of the MPC rows (default: the scenario's)")
    c.add_argument("--budget", choices=("work", "wall"),
                   help="how the MPC deadline is enforced: work (default: the deterministic "
                        "solver work the deadline is worth, the same table on any machine) or "
                        "wall (the wall clock; results depend on the machine's load)")
    c.add_argument("--time-limit", type=nonnegative,
                   help="MPC solver deadline per step on the wall clock, s (0: none; implies "
                        "--budget wall; default: the scenario's deadline as a work budget)")
    c.add_argument("--work-limit", type=nonnegative, metavar="SECONDS",
                   help="MPC solver work budget per step, nominal s (deterministic: the same "
                        "plans on any machine load; replaces the deadline unless --time-limit "
                        "is also given)")
    c.add_argument("--reference", metavar="SOLVER[:SECONDS]|LOG.npz",
                   help="add the MPC row solved by another backend, e.g. gurobi:0.5 (about "
                        "8 min for paper-table3), or a saved run log of such a row")
    c.add_argument("--only", nargs="+", metavar="NAME",
                   help="run only these controllers (names as in the scenario)")
    c.add_argument("--dx0", type=finite, nargs="+", help="initial deviation (m, rad)")
    c.add_argument("--xdot0", type=finite, nargs="+", help="initial rates (m/s, rad/s)")
    c.add_argument("--t-end", type=positive, help="duration, s")
    c.add_argument("--band", type=positive, nargs="+", metavar="TOL",
                   help="settling band per axis, m and rad (default: the scenario's)")
    c.add_argument("--save-logs", help="directory to save every run log")
    c.add_argument("--log-format", choices=("npz", "csv", "mat"), default="npz",
                   help="format of --save-logs: npz (lossless, loadable; default), csv, mat")
    c.add_argument("--quiet", action="store_true", help="no progress on stderr")
    c.set_defaults(func=cmd_compare)

    rt = sub.add_parser("realtime", help="the full stack of a scenario paced to wall-clock "
                                         "time, with its per-stage time budget")
    rt.add_argument("--scenario", default="paper-table3",
                    help="shipped scenario name or path to a .toml file (default: paper-table3)")
    rt.add_argument("--controller", default="MPC", help="name of one of the scenario's")
    rt.add_argument("--solver", help="MIQP backend, for an MPC controller (default: the "
                                     "scenario's)")
    rt.add_argument("--time-limit", type=nonnegative,
                    help="solver deadline per step, s (0: none)")
    rt.add_argument("--deadline", type=positive,
                    help="time from a tick to its command, s (default: the scenario's compute "
                         "delay, or Ts without one)")
    rt.add_argument("--t-end", type=positive, help="duration, s (default: the scenario's)")
    rt.add_argument("--out", help="save the run log (.npz, .csv or .mat)")
    rt.add_argument("--json", help="write the per-stage budget to this JSON file")
    rt.add_argument("--strict", action="store_true", help="exit 1 if a deadline was missed")
    rt.set_defaults(func=cmd_realtime)

    ec = sub.add_parser("estimator-calibrate",
                        help="Kalman filter noise settings from a recorded log",
                        description="Sensor noise from a rest segment of the log, process "
                                    "noise by maximising the likelihood of the filter's "
                                    "innovations; prints an [estimator] TOML snippet.")
    ec.add_argument("log", help="run log (.npz, from compare --save-logs) or CSV of frames "
                                "(columns t and the pose coordinates, absolute, SI)")
    ec.add_argument("--scenario", help="scenario the log was recorded with: robot, sensor "
                                       "timing, valves, starting [estimator] (default: the "
                                       "one the run log names; required for a CSV)")
    ec.add_argument("--rest", type=finite, nargs=2, metavar=("START", "END"),
                    help="rest segment, s (default: the last quarter of the record)")
    ec.add_argument("--burn-in", type=nonnegative, default=0.0, metavar="SECONDS",
                    help="seconds at the start the likelihood does not score (default 0)")
    ec.add_argument("--evaluations", type=positive_int, default=80,
                    help="replays of the log the likelihood search may use (default 80)")
    ec.add_argument("--damping", action="store_true",
                    help="also find the cables' damping the record fits best (a factor on "
                         "the robot file's f_c; the record needs motion)")
    ec.add_argument("--out", help="write the [estimator] snippet to this file")
    ec.add_argument("--json", action="store_true", help="print JSON instead of text")
    ec.set_defaults(func=cmd_estimator_calibrate)

    cal = sub.add_parser("calibrate",
                         help="what a nominal second of the work budget costs on this machine",
                         description="Solve a scenario's MPC problems at sampled states under "
                                     "a work budget and print the wall and CPU time per "
                                     "nominal second (median, p99): whether a work_limit fits "
                                     "a controller period on this computer.")
    cal.add_argument("--scenario", default="paper-table3",
                     help="shipped scenario name or .toml path (default: paper-table3)")
    cal.add_argument("--controller", help="its MPC controller (default: the first)")
    cal.add_argument("--work-limit", type=positive, default=5e-3, metavar="SECONDS",
                     help="budget per solve, nominal s (default: 0.005)")
    cal.add_argument("--solves", type=positive_int, default=60,
                     help="timed solves (default: 60; at least 4)")
    cal.add_argument("--seed", type=int, default=0, help="seed of the sampled states")
    cal.add_argument("--json", action="store_true", help="print JSON instead of text")
    cal.set_defaults(func=cmd_calibrate)

    cs = sub.add_parser("controller-server",
                        help="the controller side as a process: samples in, valve commands out "
                             "over UDP (wire format: docs/wire-format.md)")
    cs.add_argument("scenario", help="shipped scenario name or path to a .toml file")
    cs.add_argument("--controller", default="MPC", help="name of one of the scenario's")
    cs.add_argument("--listen", default="127.0.0.1:9870", metavar="HOST:PORT",
                    help="where the samples arrive (default 127.0.0.1:9870)")
    cs.add_argument("--plant", default="127.0.0.1:9871", metavar="HOST:PORT",
                    help="where the commands go (default 127.0.0.1:9871)")
    cs.add_argument("--watchdog", type=positive, default=0.5,
                    help="close every valve and stop after this long without a sample, s "
                         "(default 0.5)")
    cs.add_argument("--start-timeout", type=positive, default=120.0,
                    help="longest wait for the first sample, s (default 120)")
    cs.add_argument("--budget", choices=("work", "wall"), default="wall",
                    help="how an MPC's deadline is enforced: wall (default: the wall clock, "
                         "as on the target) or work (deterministic solver work)")
    cs.add_argument("--allow-remote", action="store_true",
                    help="accept addresses off this machine (default: loopback only)")
    cs.add_argument("--report", help="write what the server did (JSON) to this file")
    cs.set_defaults(func=cmd_controller_server)

    ps = sub.add_parser("plant-server",
                        help="the simulated robot behind the same UDP sockets, to rehearse "
                             "before connecting hardware")
    ps.add_argument("scenario", help="shipped scenario name or path to a .toml file")
    ps.add_argument("--listen", default="127.0.0.1:9871", metavar="HOST:PORT",
                    help="where the commands arrive (default 127.0.0.1:9871)")
    ps.add_argument("--controller", default="127.0.0.1:9870", metavar="HOST:PORT",
                    help="where the samples go (default 127.0.0.1:9870)")
    ps.add_argument("--mode", choices=("lockstep", "realtime"), default="realtime",
                    help="realtime (default: one sample every Ts of wall time, a command late "
                         "past the compute delay leaves the valves closed) or lockstep (wait "
                         "for each command: the in-process run exactly)")
    ps.add_argument("--t-end", type=positive, help="duration, s (default: the scenario's)")
    ps.add_argument("--timeout", type=positive, default=2.0,
                    help="lockstep: stop with the valves closed after this long without a "
                         "command, s (default 2)")
    ps.add_argument("--start-timeout", type=positive, default=120.0,
                    help="lockstep: longest wait for the first command, s (default 120)")
    ps.add_argument("--allow-remote", action="store_true",
                    help="accept addresses off this machine (default: loopback only)")
    ps.add_argument("--out", help="save the run log (.npz, .csv or .mat)")
    ps.add_argument("--report", help="write what the server did (JSON) to this file")
    ps.set_defaults(func=cmd_plant_server)

    from .campaign.cli import add_parsers as add_campaign_parsers

    add_campaign_parsers(sub)  # campaign, tune
    return p


_SHOWN_WARNINGS: set[str] = set()


def _show_warning_once(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as one ``warning:`` line on stderr, each text once per command (no source)."""
    text = str(message)
    if text in _SHOWN_WARNINGS:
        return
    _SHOWN_WARNINGS.add(text)
    print(f"warning: {text}", file=sys.stderr if file is None else file, flush=True)


def main(argv: list[str] | None = None) -> int:
    """Run the command line.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 success, 1 ``--strict`` failure, 2 an error (one ``error:`` line).
    """
    from .errors import CdprError

    args = build_parser().parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning_once
            _SHOWN_WARNINGS.clear()
            return args.func(args)
    except (CdprError, ImportError) as exc:  # ImportError: a missing optional extra, hinted
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (e.g. `| head`): stop quietly, as the docs of `signal` advise
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
