"""Pin the behaviour of ``bnb`` on recorded instances under deterministic stops, and check it.

Usage::

    python benchmarks/bnb_pin.py record DIR  # closed-loop MPC instances -> DIR/instances.npz
    python benchmarks/bnb_pin.py pin DIR     # solve them, save the results -> DIR/pinned.npz
    python benchmarks/bnb_pin.py check DIR   # solve again, compare with DIR/pinned.npz

A restructuring of the branch and bound must not change what it returns. The instances are
recorded once (the closed loop of ``paper-table3`` on the nonlinear plant and on the undamped
linear plant, bnb in the loop; the loop itself depends on the machine's timing, the recorded
instances do not) and then solved under stops that do not depend on the clock: no deadline,
a node limit (``max_nodes``) and, when the solver has one, a work limit. Every result (plan,
objective, bound, status, nodes, Newton iterations, reduced-cost fixings) is compared exactly.
The solver keeps state between calls (the shifted previous plan), so each configuration runs
through its instance sequence in order with a fresh solver: one divergence propagates.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cdpr_damping.solvers import make_solver  # noqa: E402
from miqp import collect_instances  # noqa: E402

#: (label, instance set, every k-th instance, solver options, solve keywords)
CONFIGS: list[tuple[str, str, int, dict, dict]] = [
    ("default n200", "nonlinear", 5, {"max_nodes": 200}, {}),
    ("default n2000", "nonlinear", 25, {"max_nodes": 2000}, {}),
    ("linear n300", "linear", 5, {"max_nodes": 300}, {}),
    ("n0 no-shift", "nonlinear", 10, {"max_nodes": 0, "warm_shift": False}, {}),
    ("block n200", "nonlinear", 10, {"max_nodes": 200, "branching": "block"}, {}),
    ("score n200", "linear", 10, {"max_nodes": 200, "branching": "score"}, {}),
    ("step n100", "nonlinear", 10, {"max_nodes": 100, "branching": "step"}, {}),
    ("armijo n200", "nonlinear", 10, {"max_nodes": 200, "exact_line_search": False}, {}),
    ("ns0 n200", "linear", 10, {"max_nodes": 200, "node_search": 0, "two_flip": False}, {}),
    ("ns3 n200", "nonlinear", 10, {"max_nodes": 200, "node_search": 3}, {}),
    ("notail nopolish n300", "nonlinear", 10,
     {"max_nodes": 300, "tail_frac": 0.0, "root_polish": False, "block_moves": 0}, {}),
    ("eb off prox0.5 n200", "linear", 10,
     {"max_nodes": 200, "early_branch": False, "prox_frac": 0.5}, {}),
    ("b1 n200", "nonlinear", 10, {"max_nodes": 200, "block_size": 1}, {}),
]


def _random_instances(n: int = 48, count: int = 12, seed: int = 3):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n // 2))
    H = A @ A.T + 0.3 * np.eye(n)
    return 0.5 * (H + H.T), [rng.normal(size=n) * 4.0 for _ in range(count)]


def record(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    data = {}
    for plant in ("nonlinear", "linear"):
        t0 = time.perf_counter()
        inst, loop = collect_instances("paper-table3", plant)
        data[f"{plant}_H"] = inst.H
        data[f"{plant}_f"] = np.array(inst.fs)
        data[f"{plant}_warm"] = np.array([np.r_[p[4:], np.zeros(4)] for p in loop["plan"]])
        print(f"{plant}: {len(inst.fs)} instances in {time.perf_counter() - t0:.1f} s")
    H, fs = _random_instances()
    data["random_H"], data["random_f"] = H, np.array(fs)
    data["random_warm"] = np.zeros_like(data["random_f"])
    np.savez_compressed(out / "instances.npz", **data)
    print(f"wrote {out / 'instances.npz'}")


def _run(inst: dict, label: str, kind: str, every: int, opts: dict, kw: dict) -> dict:
    H, F, Wm = inst[f"{kind}_H"], inst[f"{kind}_f"], inst[f"{kind}_warm"]
    options = {"block_size": 4, **opts}
    s = make_solver("bnb", H, **options)
    rows = {"x": [], "objective": [], "bound": [], "status": [], "nodes": [],
            "newton_iters": [], "rc_fixed": [], "root_bound": [], "root_newton_iters": []}
    for i in range(0, len(F), every):
        ws = Wm[i - 1] if i > 0 else None
        sol = s.solve(F[i], warm_start=ws, **kw)
        rows["x"].append(sol.x)
        rows["objective"].append(sol.objective)
        rows["bound"].append(sol.bound)
        rows["status"].append(sol.status)
        rows["nodes"].append(sol.nodes)
        for key in ("newton_iters", "rc_fixed", "root_bound", "root_newton_iters"):
            rows[key].append(sol.info[key])
    return {f"{label}|{k}": np.array(v) for k, v in rows.items()}


def _solve_all(inst: dict) -> dict:
    res = {}
    H, fs = inst["random_H"], inst["random_f"]
    for label, kind, every, opts, kw in CONFIGS + [("random exact", "random", 1,
                                                      {"block_size": 1}, {})]:
        t0 = time.perf_counter()
        res.update(_run(inst, label, kind, every, opts, kw))
        print(f"  {label:<24s} {time.perf_counter() - t0:6.1f} s", flush=True)
    del H, fs
    return res


def pin(out: Path) -> None:
    inst = dict(np.load(out / "instances.npz"))
    res = _solve_all(inst)
    np.savez_compressed(out / "pinned.npz", **res)
    print(f"wrote {out / 'pinned.npz'}")


def check(out: Path, rtol: float = 1e-12) -> int:
    """Compare with the pinned results: plans, statuses and counts exactly, floats within
    ``rtol`` (relative, floor 1); a float difference within ``rtol`` is reported as round-off
    (e.g. a sum evaluated in another order), not as a change of behaviour."""
    inst = dict(np.load(out / "instances.npz"))
    ref = dict(np.load(out / "pinned.npz"))
    res = _solve_all(inst)
    bad = 0
    labels = sorted({k.split("|")[0] for k in ref})
    for label in labels:
        diffs, roundoff = [], []
        for key in [k for k in ref if k.startswith(label + "|")]:
            a, b = ref[key], res.get(key)
            field = key.split("|")[1]
            if b is not None and a.shape == b.shape and np.array_equal(a, b):
                continue
            if b is not None and a.dtype.kind == "f" and a.shape == b.shape and field != "x":
                fin = np.isfinite(a) & np.isfinite(b)
                if np.array_equal(np.isfinite(a), np.isfinite(b)):
                    dev = np.max(np.abs(a[fin] - b[fin]) / np.maximum(1.0, np.abs(a[fin])),
                                 initial=0.0)
                    ndiff = int(np.sum(a != b))
                    (roundoff if dev <= rtol else diffs).append(
                        f"{field}: {ndiff} differ (max rel {dev:.1e})")
                    continue
            diffs.append(f"{field}: differs")
        n = len(ref[label + "|objective"])
        if diffs:
            bad += 1
            print(f"DIFF      {label:<24s} ({n} solves): " + "; ".join(diffs + roundoff))
        elif roundoff:
            print(f"round-off {label:<24s} ({n} solves): " + "; ".join(roundoff))
        else:
            print(f"same      {label:<24s} ({n} solves)")
    print("all identical up to round-off" if not bad else f"{bad} configuration(s) differ")
    return 1 if bad else 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("action", choices=("record", "pin", "check"))
    p.add_argument("dir", type=Path)
    a = p.parse_args(argv)
    if a.action == "record":
        record(a.dir)
    elif a.action == "pin":
        pin(a.dir)
    else:
        return check(a.dir)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
