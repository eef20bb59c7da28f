"""Closed loops of the MPC recorded by one version of the code and compared, bit for bit, by
another: a change meant to remove overhead only must not move a single number.

Usage::

    PYTHONPATH=/work/main/src python benchmarks/bit_identity.py record ref.npz
    PYTHONPATH=src python benchmarks/bit_identity.py check ref.npz
    python benchmarks/bit_identity.py check ref.npz --t-end 0.5 --cases real-robot:MPC

Every case runs the MPC of a shipped scenario on the deterministic work budget
(:func:`cdpr_damping.experiment.with_budget`, ``"work"``): no wall clock decides anything, so
two runs of the same code give the same numbers, and two versions of the code give the same
numbers exactly when they compute the same thing. The cases cover the binary MPC (with and
without the switching penalty, with and without an input delay, the free-response
terminal weight), the on-time MPC (ideal and real robot), the spatial robot (binary and
on-time) and a stuck-open valve with reconfiguration (the QP re-condensed in the middle of
the run, a constant input in the prediction).

The two-stage rows of ``real-robot`` (PWM, ST) cover the Kalman filter and the detector
without a solver.

``record`` saves every array of each :class:`~cdpr_damping.runlog.RunLog` (poses, rates,
tensions, valve states, commands ``cmd_open`` / ``cmd_close``, estimates, measurements, the
health the detector believed) and every per-step diagnostic of the MPC (objective, bound,
gap, status, work, nodes) except the three that measure time (``solve_time``,
``solve_cpu``, ``step_time``). ``check`` runs the same cases and compares every array byte
for byte (stricter than ``numpy.array_equal``: ``-0.0`` is not ``0.0``); it prints the
first difference of each array that differs and exits with status 1 when any does.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

#: (scenario, controller, changes to its settings): the cases, ``scenario:controller``.
CASES: dict[str, tuple[str, str, dict]] = {
    "real-robot:PWM": ("real-robot", "PWM", {}),
    "real-robot:ST": ("real-robot", "ST", {}),
    "real-robot:MPC": ("real-robot", "MPC", {}),
    "real-robot:MPC-ws": ("real-robot", "MPC-ws", {}),
    "real-robot:MPC-ot": ("real-robot", "MPC-ot", {}),
    "paper-table3:MPC": ("paper-table3", "MPC", {}),
    "paper-table3-extended:MPC-P": ("paper-table3-extended", "MPC-P", {}),
    "paper-table3-extended:MPC-ot": ("paper-table3-extended", "MPC-ot", {}),
    "real-robot-tuned:MPC-ot": ("real-robot-tuned", "MPC-ot", {}),
    "faults:MPC": ("faults", "MPC", {}),
    "spatial-demo:MPC": ("spatial-demo", "MPC", {}),
    "spatial-demo:MPC-ot": ("spatial-demo", "MPC", {"input": "on-time",
                                                    "switch_penalty": 0.5}),
}
#: Diagnostics that measure time: they differ from run to run, and are not compared.
TIMING = ("solve_time", "solve_cpu", "step_time")


def run_case(key: str, t_end: float) -> dict[str, np.ndarray]:
    """The arrays of one case's run log (``field`` and ``diagnostics/key``)."""
    from cdpr_damping.experiment import with_budget
    from cdpr_damping.scenario import build_controller, load_scenario

    scenario, controller, changes = CASES[key]
    sc = load_scenario(scenario).replace(t_end=t_end)
    spec = sc.controller(controller)
    if changes:
        spec = spec.with_params(**changes)
    log = sc.simulate(build_controller(with_budget(spec, "work")))
    out = {}
    for fld in dataclasses.fields(log):
        value = getattr(log, fld.name)
        if isinstance(value, np.ndarray):
            out[fld.name] = value
    for name, value in log.diagnostics.items():
        if name not in TIMING:
            out[f"diagnostics/{name}"] = np.asarray(value)
    return out


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """True when the arrays hold the same bytes (stricter than ``numpy.array_equal``:
    ``-0.0`` differs from ``0.0``, NaN equals NaN of the same bits)."""
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def first_difference(a: np.ndarray, b: np.ndarray) -> str:
    """Where two arrays first differ, in words."""
    if a.shape != b.shape:
        return f"shape {a.shape} against {b.shape}"
    if a.dtype != b.dtype:
        return f"dtype {a.dtype} against {b.dtype}"
    ab, bb = (np.ascontiguousarray(v).reshape(-1).view(np.uint8).reshape(v.size, -1)
              for v in (a, b))
    i = np.unravel_index(int(np.flatnonzero(np.any(ab != bb, axis=1))[0]), a.shape)
    return f"at {tuple(int(j) for j in i)}: {a[i]!r} against {b[i]!r}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("action", choices=("record", "check"))
    p.add_argument("file", help="the .npz of the reference runs")
    p.add_argument("--t-end", type=float, default=2.0, help="length of each run, s")
    p.add_argument("--cases", default=",".join(CASES),
                   help="comma-separated scenario:controller keys (default: all)")
    a = p.parse_args(argv)
    import cdpr_damping

    keys = a.cases.split(",")
    unknown = [k for k in keys if k not in CASES]
    if unknown:
        p.error(f"unknown case(s) {', '.join(unknown)}; known: {', '.join(CASES)}")
    print(f"cdpr_damping from {cdpr_damping.__file__}")
    if a.action == "record":
        arrays: dict[str, np.ndarray] = {"t_end": np.array(a.t_end)}
        for key in keys:
            t0 = time.perf_counter()
            for name, value in run_case(key, a.t_end).items():
                arrays[f"{key}/{name}"] = value
            print(f"  {key}: recorded ({time.perf_counter() - t0:.1f} s)", flush=True)
        np.savez_compressed(a.file, **arrays)
        return 0
    ref = np.load(a.file)
    t_end = float(ref["t_end"])
    bad = 0
    for key in keys:
        t0 = time.perf_counter()
        got = run_case(key, t_end)
        names = sorted(n[len(key) + 1:] for n in ref.files if n.startswith(key + "/"))
        if not names:
            print(f"  {key}: not in {a.file}")
            bad += 1
            continue
        diffs = []
        for name in names:
            r = ref[f"{key}/{name}"]
            if name not in got:
                diffs.append(f"{name}: missing")
            elif not same_bits(r, got[name]):
                diffs.append(f"{name}: {first_difference(got[name], r)}")
        extra = sorted(set(got) - set(names))
        steps = len(got["step_t"])
        print(f"  {key}: {len(names)} arrays, {steps} steps, "
              + ("identical" if not diffs else f"{len(diffs)} DIFFER")
              + (f" (new arrays not compared: {', '.join(extra)})" if extra else "")
              + f" ({time.perf_counter() - t0:.1f} s)", flush=True)
        for d in diffs:
            print(f"      {d}")
        bad += bool(diffs)
    print("all identical" if not bad else f"{bad} case(s) differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
