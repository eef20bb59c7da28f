"""Wall time of one-shot ``solve_miqp(H, f, time_limit=...)`` calls, setup included.

Usage::

    python benchmarks/one_shot.py                 # 5 ms limit, 30 calls per case
    python benchmarks/one_shot.py --limit 0.002 --calls 50
    python benchmarks/one_shot.py --no-burner     # skip the runs with a busy neighbour

Cases: the planar MPC Hessian (160 binaries) and the spatial one (320), near-equilibrium
states with random velocity (``miqp.state_instances(kind="near")``); every call is either
the first one for its ``H`` (the per-H setup cache cleared before each call: the setup is
inside the limit) or a repeated one (setup cached). Each case runs on an idle machine and
with a neighbour process keeping one core busy (as on a robot's control PC); "idle" means
no neighbour of ours (other users of a shared machine still count). The process is
warmed up first (``cdpr_damping.solvers.warmup()``). Goal of issue 10: whole-call wall time
<= 5.5 ms for ``time_limit = 5 ms``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cdpr_damping import solvers  # noqa: E402
from miqp import state_instances  # noqa: E402


def _spin(stop) -> None:
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x += 1


def run_case(H, fs, limit, first_call, block_size):
    t, c, statuses, setup = [], [], [], []
    for f in fs:
        if first_call:
            solvers.clear_cache()
        c0, t0 = time.thread_time(), time.perf_counter()
        sol = solvers.solve_miqp(H, f, time_limit=limit, block_size=block_size)
        t.append(time.perf_counter() - t0)
        c.append(time.thread_time() - c0)
        statuses.append(sol.status if "reason" not in sol.info else "cheap plan")
        setup.append(sol.info.get("setup_time", 0.0))
    return np.array(t) * 1e3, np.array(c) * 1e3, statuses, np.array(setup) * 1e3


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--limit", type=float, default=5e-3, help="time_limit, s")
    p.add_argument("--calls", type=int, default=30)
    p.add_argument("--no-burner", action="store_true")
    a = p.parse_args(argv)
    solvers.warmup()
    cases = [(scen, state_instances(scen, "near", a.calls, seed=1))
             for scen in ("paper-table3", "spatial-demo")]
    print(f"solve_miqp(H, f, time_limit={a.limit * 1e3:g} ms), {a.calls} calls per row; "
          "wall time of the whole call")
    print("wall time of the call, and in brackets the CPU time of the calling thread (which "
          "another process does not inflate)")
    print(f"{'H':<14s} {'n':>4s} {'calls':<8s} {'neighbour':<10s} {'med ms':>14s} "
          f"{'p99 ms':>14s} {'max ms':>14s} {'setup med ms':>13s}  statuses")
    for burn in ([False] if a.no_burner else [False, True]):
        proc = stop = None
        if burn:
            ctx = mp.get_context("fork")
            stop = ctx.Event()
            proc = ctx.Process(target=_spin, args=(stop,), daemon=True)
            proc.start()
            time.sleep(0.1)
        try:
            for scen, inst in cases:
                for first in (True, False):
                    t, c, st, setup = run_case(inst.H, inst.fs, a.limit, first,
                                               inst.block_size)
                    counts = {s: st.count(s) for s in dict.fromkeys(st)}
                    cells = " ".join(f"{fn(t):6.2f} ({fn(c):5.2f})" for fn in (
                        np.median, lambda a: np.percentile(a, 99), np.max))
                    print(f"{scen:<14s} {inst.H.shape[0]:4d} {'first' if first else 'repeat':<8s} "
                          f"{'busy' if burn else 'idle':<10s} {cells} {np.median(setup):13.2f}"
                          f"  {counts}", flush=True)
        finally:
            if proc is not None:
                stop.set()
                proc.join(5)


if __name__ == "__main__":
    main()
