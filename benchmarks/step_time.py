"""Where a control step of the MPC spends its time, at N = 40 on the 5 ms deadline's work budget.

Usage::

    python benchmarks/step_time.py                  # the four cases, 3 s runs, idle
    python benchmarks/step_time.py --burn           # beside a CPU-burning neighbour
    python benchmarks/step_time.py --t-end 5 --cases planar,spatial-ot

Cases (each the closed loop of a shipped scenario, the MPC on the deterministic work
budget of :func:`cdpr_damping.experiment.with_budget`, ``time_limit = 5 ms`` turned into
the work it is worth, ``work_limit = 5 ms`` binary and 4 ms on-time, no deadline):
``planar`` and ``planar-ot`` are ``real-robot``'s
``MPC`` (binary) and ``MPC-ot`` (on-time, ``w_s = 2``), 4 valves x 40 steps; ``spatial``
and ``spatial-ot`` are ``spatial-demo``'s ``MPC`` (8 valves x 40 steps) and the same with
``input = "on-time"``, ``switch_penalty = 0.5`` (as ``benchmarks/ontime.py``).

Per control step (``MPCController.step``: the state check, the linear term, the warm start,
the solver's wrapper and kernel, the command) it measures the thread CPU time
(``time.thread_time_ns``, which a neighbour does not inflate) and the wall time, and
separately the same of the compiled search kernel (``search``; ``bnb_search`` /
``sc_search`` before it, the work-budgeted part), and the work the kernel reports (nominal
s). It prints, as median, p99 and max over the steps:

* ``step``: the whole step, CPU and wall;
* ``kernel``: the compiled search, CPU;
* ``outside``: step minus kernel (CPU): everything that is not the budgeted search;
* ``gc``: time the garbage collector ran inside steps;
* ``work``: nominal s of work done (the search may use ``work_limit - min(0.4 ms,
  10 %)``; a search can overrun it by the last operation started);
* ``cpu/work``: kernel CPU per nominal second, the machine's speed against the
  calibration's (above 1: slower than calibrated), over all steps and over the searches
  the budget stopped (``at budget``: at least 95 % of it spent; they make the p99);

the share of steps above 5 ms (CPU and wall), and the p99 split into its parts: the search
budget times the p99 ratio at budget, plus the p99 of the rest (and the budget that would
make that sum 5 ms). ``--burn`` starts ``nice -n 19 python3 -c
"while True: pass"`` beside the measurement and stops it (by its process id) afterwards.
The plans do not depend on the machine's speed: only the times move.
"""

from __future__ import annotations

import argparse
import gc
import os
import subprocess
import sys
import time

import numpy as np

#: (scenario, controller, changes to its settings).
CASES: dict[str, tuple[str, str, dict]] = {
    "planar": ("real-robot", "MPC", {}),
    "planar-ot": ("real-robot", "MPC-ot", {}),
    "spatial": ("spatial-demo", "MPC", {}),
    "spatial-ot": ("spatial-demo", "MPC", {"input": "on-time", "switch_penalty": 0.5}),
}
DEADLINE_MS = 5.0


class Recorder:
    """Per-step times of the controller's step and of the search kernel inside it."""

    def __init__(self) -> None:
        self.step_cpu: list[int] = []
        self.step_wall: list[int] = []
        self.kern_cpu: list[int] = []
        self.kern_wall: list[int] = []
        self.gc_ns: list[int] = []
        self.work: list[float] = []
        self._gc = 0
        self._gc_t0 = 0
        self._in_step = False
        self.work_limit = float("nan")

    def gc_callback(self, phase: str, info: dict) -> None:
        if not self._in_step:
            return
        if phase == "start":
            self._gc_t0 = time.thread_time_ns()
        else:
            self._gc += time.thread_time_ns() - self._gc_t0

    def wrap_kernel(self, kernel):
        def timed(*args):
            c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
            out = kernel(*args)
            self.kern_wall.append(time.perf_counter_ns() - w0)
            self.kern_cpu.append(time.thread_time_ns() - c0)
            return out
        return timed

    def wrap_step(self, ctrl):
        step = ctrl.step

        def timed(t, state):
            self._gc = 0
            self._in_step = True
            c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
            out = step(t, state)
            w1, c1 = time.perf_counter_ns(), time.thread_time_ns()
            self._in_step = False
            self.step_cpu.append(c1 - c0)
            self.step_wall.append(w1 - w0)
            self.gc_ns.append(self._gc)
            sol = ctrl.last_solution
            self.work.append(float(sol.info.get("work", np.nan)) if sol is not None
                             else np.nan)
            return out
        ctrl.step = timed


def run(key: str, t_end: float) -> Recorder:
    from cdpr_damping.experiment import with_budget
    from cdpr_damping.scenario import build_controller, load_scenario
    from cdpr_damping.solvers import bnb

    scenario, name, changes = CASES[key]
    sc = load_scenario(scenario).replace(t_end=t_end)
    spec = sc.controller(name)
    if changes:
        spec = spec.with_params(**changes)
    ctrl = build_controller(with_budget(spec, "work"))
    rec = Recorder()
    # the compiled search: ``search`` (one node loop), or ``bnb_search`` / ``sc_search`` in
    # older versions of the code (the script also measures those, for a before/after)
    names = [k for k in ("search", "bnb_search", "sc_search") if hasattr(bnb, k)]
    kernels = [getattr(bnb, k) for k in names]
    for k, kernel in zip(names, kernels, strict=True):
        setattr(bnb, k, rec.wrap_kernel(kernel))
    gc.callbacks.append(rec.gc_callback)
    try:
        rec.wrap_step(ctrl)
        sc.simulate(ctrl)
        rec.work_limit = float(ctrl.settings.work_limit)
    finally:
        for k, kernel in zip(names, kernels, strict=True):
            setattr(bnb, k, kernel)
        gc.callbacks.remove(rec.gc_callback)
    if len(rec.kern_cpu) != len(rec.step_cpu):
        raise RuntimeError(f"{key}: {len(rec.kern_cpu)} kernel calls for "
                           f"{len(rec.step_cpu)} steps")
    return rec


def _row(label: str, a: np.ndarray, unit: str = "ms", fmt: str = "8.3f") -> str:
    return (f"    {label:<14s} {np.median(a):{fmt}} {np.percentile(a, 99):{fmt}} "
            f"{np.max(a):{fmt}}  {unit}")


def report(key: str, rec: Recorder, work_limit: float) -> dict[str, float]:
    ms = 1e-6
    step_c, step_w = np.array(rec.step_cpu) * ms, np.array(rec.step_wall) * ms
    kern_c = np.array(rec.kern_cpu) * ms
    out_c = step_c - kern_c
    gc_ms = np.array(rec.gc_ns) * ms
    work = np.array(rec.work) * 1e3
    ratio = kern_c / work
    budget = 1e3 * (work_limit - min(4e-4, 0.1 * work_limit))
    scenario, name, changes = CASES[key]
    print(f"\n{key}: {scenario} {name}{' ' + str(changes) if changes else ''}, "
          f"{len(step_c)} steps; search budget {budget:.2f} ms nominal")
    print(f"    {'':<14s} {'median':>8s} {'p99':>8s} {'max':>8s}")
    print(_row("step CPU", step_c))
    print(_row("step wall", step_w))
    print(_row("kernel CPU", kern_c))
    print(_row("outside CPU", 1e3 * out_c, "us", "8.1f"))
    print(_row("gc in step", 1e3 * gc_ms, "us", "8.1f"))
    print(_row("work", work, "ms nominal"))
    print(_row("cpu/work", ratio, "s per nominal s"))
    full = work >= 0.95 * budget  # the searches the budget stopped: they make the p99
    if full.any():
        print(_row("  at budget", ratio[full], f"s per nominal s ({int(full.sum())} steps)"))
    over_c = 100 * np.mean(step_c > DEADLINE_MS)
    over_w = 100 * np.mean(step_w > DEADLINE_MS)
    print(f"    steps above {DEADLINE_MS:g} ms: {over_c:.1f} % (CPU), {over_w:.1f} % (wall)")
    r99 = float(np.percentile(ratio[full] if full.any() else ratio, 99))
    o99 = float(np.percentile(out_c, 99))
    print(f"    p99 step CPU = search budget x p99 ratio at budget + p99 outside: {budget:.2f} x "
          f"{r99:.3f} + {o99:.3f} = {budget * r99 + o99:.2f} ms (measured "
          f"{np.percentile(step_c, 99):.2f}); a {DEADLINE_MS:g} ms p99 needs a search budget "
          f"<= {(DEADLINE_MS - o99) / r99:.2f} ms nominal")
    return {"step_cpu_p99": float(np.percentile(step_c, 99)),
            "step_wall_p99": float(np.percentile(step_w, 99)),
            "outside_median_us": float(1e3 * np.median(out_c))}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--t-end", type=float, default=3.0, help="length of each run, s")
    p.add_argument("--cases", default=",".join(CASES), help="comma-separated, of "
                   + ", ".join(CASES))
    p.add_argument("--burn", action="store_true", help="a CPU-burning neighbour")
    a = p.parse_args(argv)
    import cdpr_damping
    from cdpr_damping.solvers import warmup

    keys = a.cases.split(",")
    unknown = [k for k in keys if k not in CASES]
    if unknown:
        p.error(f"unknown case(s) {', '.join(unknown)}")
    warmup()
    load = os.getloadavg()[0] / (os.cpu_count() or 1)
    print(f"cdpr_damping from {cdpr_damping.__file__}; load before: {load:.2f} per core; "
          f"neighbour: {'burning' if a.burn else 'none of ours'}")
    burner = None
    if a.burn:
        burner = subprocess.Popen(["nice", "-n", "19", sys.executable, "-c",
                                   "while True: pass"])
        time.sleep(0.2)
    try:
        for key in keys:
            rec = run(key, a.t_end)
            report(key, rec, rec.work_limit)
    finally:
        if burner is not None:
            burner.terminate()
            burner.wait(5)


if __name__ == "__main__":
    main()
