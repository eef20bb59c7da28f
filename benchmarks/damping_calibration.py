"""The cables' damping found by ``estimator-calibrate --damping`` against the truth (the
numbers of the manual page ``docs/tutorials/estimator-calibration.md``).

Usage::

    python benchmarks/damping_calibration.py [--t-end 4] [--controller PWM]

Each row: a ``real-robot`` run (its frames and commands) on a robot as built whose cables damp
``f_c`` times as much as the model's, with nothing else changed or with every other error of
``real-robot``'s ``[plant]`` too (mass, inertia, stiffness, thrust, anchors), calibrated
from its log; the factor found, its error, the likelihood evaluations and the wall time.
About a minute on 2 shared cores.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from cdpr_damping import load_scenario, run_controller
from cdpr_damping.calibration import calibrate_estimator, frames_from_log
from cdpr_damping.plant import PlantSettings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=4.0, help="record length, s")
    ap.add_argument("--controller", default="PWM")
    args = ap.parse_args()
    base = load_scenario("real-robot").replace(t_end=args.t_end)
    built = base.plant
    cases = [("only the damping", 1.0, PlantSettings(f_c=1.0)),
             ("only the damping", 1.5, PlantSettings(f_c=1.5)),
             ("only the damping", 0.5, PlantSettings(f_c=0.5)),
             ("every real-robot error", 1.5, replace(built, f_c=1.5)),
             ("every real-robot error", 1.0, replace(built, f_c=1.0))]
    print(f"{args.controller}, {args.t_end:g} s records of real-robot, rest segment: the last "
          "quarter\n")
    print("| robot as built | true factor | found | error | evaluations | wall (s) |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for what, truth, plant in cases:
            sc = base.replace(plant=plant)
            path = Path(tmp) / "run.npz"
            run_controller(sc, args.controller).save(path)
            t0 = time.perf_counter()
            cal = calibrate_estimator(frames_from_log(path), sc, damping=True,
                                      max_evaluations=40)
            wall = time.perf_counter() - t0
            found = cal.damping_scale
            print(f"| {what} | {truth:g} | {found:.3f} | {100 * (found / truth - 1):+.1f} % | "
                  f"{cal.evaluations} | {wall:.1f} |", flush=True)


if __name__ == "__main__":
    main()
