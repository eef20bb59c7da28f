"""Speed and accuracy of the open-loop simulation, ours against MuJoCo as a yardstick.

For every shipped robot: a ``--t-end`` s open-loop run from the reference deviation (planar:
the reference (30 mm, -20 mm, 50 mrad); spatial: 20 mm and 20 mrad on every coordinate), sampled
every 10 ms from Python as a controller would be.

* ours: :func:`cdpr_damping.simulate.simulate` (RK4, 1 ms step, numba kernels), timed end to end
  (simulator set-up, the Python loop over the 10 ms periods, the log with its tensions), after a
  warm-up run that triggers the numba compilation;
* MuJoCo: the same robot built by :mod:`cdpr_damping.mujoco_bridge` (RK4, 1 ms step, stepped
  10 ms at a time from Python; model compiled once, outside the timing).

Real-time factor = simulated time / wall time (median of ``--repeats`` runs). Error = largest
pose deviation over the run (at the 10 ms samples) from a reference run: for ours the same run
with half the step, for MuJoCo a run with a 0.25 ms step; "vs other" compares ours and MuJoCo
at the 1 ms step. Positions in mm, angles in mrad.

Usage: ``python benchmarks/simulate.py [--repeats 7] [--t-end 10]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from cdpr_damping.robot import Robot
from cdpr_damping.robotfile import load_robot, shipped_robots
from cdpr_damping.simulate import SimulationSettings, simulate

TS = 0.01


def reference_dx0(robot: Robot) -> np.ndarray:
    if robot.kind == "planar":
        return np.array([0.030, -0.020, 0.050])
    return np.full(robot.n, 0.020)


def pose_error(robot: Robot, a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Largest position (mm) and angle (mrad) difference between two pose histories."""
    e = np.abs(a - b)
    return float(e[:, : robot.d].max() * 1e3), float(e[:, robot.d:].max() * 1e3)


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_ours(robot: Robot, dx0: np.ndarray, t_end: float, repeats: int) -> dict:
    simulate(robot, None, dx0, t_end=min(t_end, 0.1), Ts=TS)  # warm-up: numba compilation
    wall = median_time(lambda: simulate(robot, None, dx0, t_end=t_end, Ts=TS), repeats)
    x = simulate(robot, None, dx0, t_end=t_end, Ts=TS).x[::10]
    x_half = simulate(robot, None, dx0, t_end=t_end, Ts=TS,
                      simulation=SimulationSettings(h=0.5e-3)).x[::10]
    return {"rtf": t_end / wall, "wall": wall, "err": pose_error(robot, x, x_half), "x": x}


def bench_mujoco(robot: Robot, dx0: np.ndarray, t_end: float, repeats: int) -> dict | None:
    try:
        from cdpr_damping.mujoco_bridge import MujocoRobot
        sim = MujocoRobot(robot, timestep=1e-3, integrator="RK4")
    except ImportError:
        return None

    def run():
        return sim.run(dx0, t_end, TS, record_tension=False)

    run()  # warm-up
    wall = median_time(run, repeats)
    x = run().x
    x_fine = MujocoRobot(robot, timestep=0.25e-3).run(dx0, t_end, TS, record_tension=False).x
    return {"rtf": t_end / wall, "wall": wall, "err": pose_error(robot, x, x_fine), "x": x}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=7, help="timed runs per case (median)")
    parser.add_argument("--t-end", type=float, default=10.0, help="simulated time in s")
    args = parser.parse_args(argv)
    if args.repeats < 1 or not args.t_end > 0:
        parser.error("--repeats must be >= 1 and --t-end > 0")

    rows = []
    for name in shipped_robots():
        robot = load_robot(name)
        dx0 = reference_dx0(robot)
        ours = bench_ours(robot, dx0, args.t_end, args.repeats)
        mj = bench_mujoco(robot, dx0, args.t_end, args.repeats)
        vs = pose_error(robot, ours["x"], mj["x"]) if mj else None
        rows.append((name, "ours (RK4 1 ms)", ours, vs, None))
        if mj:
            rows.append((name, "MuJoCo (RK4 1 ms)", mj, vs, ours["rtf"] / mj["rtf"]))

    header = ("robot", "simulator", "x real time", "wall [ms]", "err pos [mm]",
              "err ang [mrad]", "ours-MuJoCo [mm / mrad]", "ours/MuJoCo")
    table = [header]
    for name, label, res, vs, ratio in rows:
        table.append((
            name, label, f"{res['rtf']:.0f}", f"{res['wall'] * 1e3:.1f}",
            f"{res['err'][0]:.1e}", f"{res['err'][1]:.1e}",
            "-" if vs is None else f"{vs[0]:.1e} / {vs[1]:.1e}",
            "" if ratio is None else f"{ratio:.2f}",
        ))
    widths = [max(len(r[i]) for r in table) for i in range(len(header))]
    print(f"open loop, {args.t_end:g} s simulated, sampled every {TS * 1e3:g} ms from Python, "
          f"median of {args.repeats}; err = vs half step (ours) / 0.25 ms step (MuJoCo)")
    for i, r in enumerate(table):
        print("  ".join(c.ljust(w) if j < 2 else c.rjust(w)
                        for j, (c, w) in enumerate(zip(r, widths, strict=True))))
        if i == 0:
            print("  ".join("-" * w for w in widths))
    if not any(label.startswith("MuJoCo") for _, label, *_ in rows):
        print('(MuJoCo not installed: pip install "cdpr-damping[mujoco]")')


if __name__ == "__main__":
    main()
