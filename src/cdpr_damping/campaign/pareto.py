"""The fair fight: every family's tuned front scored on held-out cases, compared by gas budget.

:func:`run_study` tunes every controller of a tuning file (:func:`~.tune.run_tuning`: the
same Optuna budget and objectives for each family, on the training cases), then runs every
point of each family's training Pareto front on the *held-out* cases (``[tune.heldout]``:
another seed, never tuned on) and writes:

* ``heldout.json``: per front point its settings, training objectives and held-out metrics;
* ``pareto_<x>_<y>.png``: one figure per pair of objectives (:data:`PAIRS`; held-out values,
  one colour and marker per family, each family's knee point circled);
* ``fight.txt``: the training versus held-out scores of every family's knee point, the
  table "for each gas budget, every family's best damping time, its switches and holding
  cost", and where each family dominates (:func:`dominance`).

The knee point of a family is the tuning's chosen trial (the Pareto point nearest the ideal
on the training cases); the tuned scenario written by the tuning holds those.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .tune import RunCache, Tuning, TuningResult, _evaluate, _objective_values, run_tuning

__all__ = ["PAIRS", "FrontPoint", "StudyReport", "case_mean", "dominance", "gas_budget_table",
           "load_report", "plot_pairs", "run_study"]

#: Axis labels, with units, of the metrics the comparison shows.
LABELS: dict[str, str] = {
    "T_d_worst": "damping time from the kick, worst axis [s]",
    "damp_gas_s": "damping gas until settled [thruster-s]",
    "damp_switches": "valve switches until settled",
    "hold_gas_rate": "holding gas once settled [thruster-s per s]",
    "hold_switch_rate": "holding switches once settled [1/s]",
}
#: The figures: (x, y) pairs of held-out metrics.
PAIRS: tuple[tuple[str, str], ...] = (("damp_gas_s", "T_d_worst"),
                                      ("damp_gas_s", "damp_switches"),
                                      ("damp_gas_s", "hold_gas_rate"),
                                      ("T_d_worst", "hold_switch_rate"))
#: Held-out metrics kept per point besides the objectives (means over the cases).
EXTRA: tuple[str, ...] = ("T_d_worst", "damp_gas_s", "damp_switches", "hold_gas_rate",
                          "hold_switch_rate", "hold_cycles_per_hour", "hold_minutes",
                          "disturbances_per_tank", "gas_s", "N_s")
#: Endurances (a full tank's minutes of holding, disturbances per tank), averaged over the
#: cases as a tank at the cases' mean rate: the harmonic mean.
ENDURANCE: tuple[str, ...] = ("hold_minutes", "disturbances_per_tank")
#: The compared criteria of :func:`dominance` (all lower is better).
CRITERIA: tuple[str, ...] = ("damp_gas_s", "T_d_worst", "damp_switches", "hold_gas_rate")
#: Controller types of the MPC family.
MPC_TYPES: tuple[str, ...] = ("mpc", "continuous-mpc")


@dataclass
class FrontPoint:
    """One point of a family's training front, with its held-out scores.

    Attributes
    ----------
    family : str
        Controller name.
    type : str
        Controller type.
    trial : int
        Trial number in the family's study.
    knee : bool
        Whether it is the family's chosen trial (in the tuned scenario).
    params : dict
        The tuned settings.
    train : dict
        Objective -> value on the training cases (the tuning's statistic).
    heldout : dict
        Metric -> mean over the held-out cases (objectives and :data:`EXTRA`); empty if a
        held-out run failed.
    """

    family: str
    type: str
    trial: int
    knee: bool
    params: dict[str, Any]
    train: dict[str, float]
    heldout: dict[str, float] = field(default_factory=dict)


@dataclass
class StudyReport:
    """The fight's outcome.

    Attributes
    ----------
    objectives : list of str
    points : list of FrontPoint
    families : list of str
        In the tuning's order.
    training_cases, heldout_cases : int
    training_seed, heldout_seed : int
    wall_s : dict
        ``{"tuning": s, "heldout": s}`` of wall-clock time.
    written : list of Path
    """

    objectives: list[str]
    points: list[FrontPoint]
    families: list[str]
    training_cases: int
    heldout_cases: int
    training_seed: int
    heldout_seed: int
    wall_s: dict[str, float] = field(default_factory=dict)
    written: list[Path] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly (NaN and inf as null).

        Returns
        -------
        dict
        """
        def clean(v: Any) -> Any:
            if isinstance(v, float) and not math.isfinite(v):
                return None
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, list):
                return [clean(x) for x in v]
            return v

        d = dataclasses.asdict(self)
        d.pop("written")
        return clean(d)


def load_report(path: str | Path) -> StudyReport:
    """Read a ``heldout.json`` written by :func:`run_study`.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    StudyReport
    """
    d = json.loads(Path(path).read_text())

    def num(x: Any) -> float:
        return math.nan if x is None else float(x)

    pts = [FrontPoint(p["family"], p["type"], p["trial"], p["knee"], p["params"],
                      {k: num(v) for k, v in p["train"].items()},
                      {k: num(v) for k, v in p["heldout"].items()}) for p in d["points"]]
    return StudyReport(d["objectives"], pts, d["families"], d["training_cases"],
                       d["heldout_cases"], d["training_seed"], d["heldout_seed"],
                       d.get("wall_s", {}))


def _heldout_values(tuning: Tuning, rows: list[dict[str, Any]]) -> dict[str, float]:
    objs = _objective_values(tuning, rows)
    if objs is None:
        return {}
    out = dict(zip(tuning.objectives, objs, strict=True))
    t_end = tuning.campaign.scenario.t_end
    for key in EXTRA:
        if key in out:
            continue
        v = np.array([float(r[key]) if r[key] is not None else math.nan for r in rows])
        out[key] = case_mean(key, v, t_end)
    return out


def case_mean(key: str, v: np.ndarray, t_end: float) -> float:
    """The mean of one criterion over the cases, as the study reports it.

    A damping time that never came (inf) counts as ``t_end``; an endurance
    (:data:`ENDURANCE`) is a tank's worth at the cases' mean rate, the harmonic mean (a case
    that uses no gas, inf, adds nothing to the rate); NaN (undefined) cases are left out.

    Parameters
    ----------
    key : str
        Column name.
    v : ndarray
        Its value per case.
    t_end : float
        Duration of the runs, s.

    Returns
    -------
    float
    """
    v = np.asarray(v, float)
    if key == "T_d_worst":
        v = np.where(np.isinf(v), t_end, v)
    if key in ENDURANCE:
        ok = ~np.isnan(v)
        if not ok.any():
            return math.nan
        rate = float(np.mean(1.0 / v[ok]))
        return math.inf if rate == 0.0 else 1.0 / rate
    return float(np.nanmean(v)) if np.isfinite(v).any() else math.nan


def run_study(tuning: Tuning, directory: Path, executor: str = "process",
              workers: int | None = None, quiet: bool = False) -> StudyReport:
    """Tune every family, score every front point on the held-out cases, compare.

    Parameters
    ----------
    tuning : Tuning
        With ``[tune.heldout]``.
    directory : Path
        Output directory (the tuning's files, ``heldout.json``, figures, ``fight.txt``).
    executor : str
        See :func:`~cdpr_damping.campaign.executors.open_executor` (``"dask"``: a local Dask
        cluster).
    workers : int, optional
    quiet : bool

    Returns
    -------
    StudyReport
    """
    import time

    from .executors import open_executor

    held = tuning.heldout()  # refuses a file without held-out cases before anything runs
    directory = Path(directory)
    t0 = time.perf_counter()
    result: TuningResult = run_tuning(tuning, directory, executor=executor, workers=workers,
                                      quiet=quiet)
    t1 = time.perf_counter()
    types = {s.name: s.type for s in tuning.campaign.controllers}
    specs = {s.name: s for s in tuning.campaign.controllers}
    points: list[FrontPoint] = []
    for study in result.studies:
        for t in study.trials:
            if t["number"] in study.pareto:
                points.append(FrontPoint(study.controller, types[study.controller],
                                         t["number"], t["number"] == study.chosen,
                                         t["params"], dict(zip(tuning.objectives, t["values"],
                                                               strict=True))))
    run_specs = [specs[p.family].with_params(**p.params) for p in points]
    cache = RunCache(held, directory / "heldout")  # held-out runs kept: a re-run resumes
    with open_executor(executor, workers) as handle:
        batch = max(1, tuning.batch)
        for i in range(0, len(points), batch):
            chunk = range(i, min(i + batch, len(points)))
            for j, (_, rows) in zip(chunk, _evaluate(handle, held,
                                                     [run_specs[k] for k in chunk], cache),
                                    strict=True):
                points[j].heldout = _heldout_values(held, rows)
    t2 = time.perf_counter()
    report = StudyReport(list(tuning.objectives), points,
                         [s.name for s in tuning.campaign.controllers],
                         tuning.campaign.cases, held.campaign.cases, tuning.campaign.seed,
                         held.campaign.seed, {"tuning": t1 - t0, "heldout": t2 - t1})
    report.written = list(result.written)
    path = directory / "heldout.json"
    path.write_text(json.dumps(report.to_dict(), indent=1, allow_nan=False) + "\n")
    report.written.append(path)
    report.written += write_outputs(report, directory)
    return report


def write_outputs(report: StudyReport, directory: Path) -> list[Path]:
    """The figures and ``fight.txt`` of a report.

    Parameters
    ----------
    report : StudyReport
    directory : Path

    Returns
    -------
    list of Path
    """
    directory = Path(directory)
    out = plot_pairs(report, directory)
    path = directory / "fight.txt"
    path.write_text(summary_text(report) + "\n")
    return out + [path]


def _front_2d(pts: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The non-dominated points of a 2-D minimisation, sorted by x."""
    front = []
    best = math.inf
    for x, y in sorted(pts):
        if y < best:
            front.append((x, y))
            best = y
    return front


def plot_pairs(report: StudyReport, directory: Path) -> list[Path]:
    """One figure per pair of :data:`PAIRS`: held-out points of every family's front.

    Parameters
    ----------
    report : StudyReport
    directory : Path

    Returns
    -------
    list of Path
    """
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter

    from ..report import controller_style
    from .plots import save_figure

    styles = {fam: controller_style(fam) for fam in report.families}
    paths = []
    for x, y in PAIRS:
        fig = Figure(figsize=(7.0, 5.0))
        ax = fig.subplots()
        for fam in report.families:
            pts = [p for p in report.points if p.family == fam and p.heldout
                   and math.isfinite(p.heldout.get(x, math.nan))
                   and math.isfinite(p.heldout.get(y, math.nan))]
            if not pts:
                continue
            xy = [(p.heldout[x], p.heldout[y]) for p in pts]
            m = styles[fam].marker
            ax.scatter(*zip(*xy, strict=True), color=styles[fam].color, marker=m, s=28,
                       alpha=0.8, label=fam)
            front = _front_2d(xy)
            ax.plot(*zip(*front, strict=True), color=styles[fam].color, lw=1.0, alpha=0.7,
                    drawstyle="steps-post")
            for p in pts:
                if p.knee:
                    ax.scatter([p.heldout[x]], [p.heldout[y]], s=140, facecolors="none",
                               edgecolors="k", marker=m, lw=1.4)
        ax.set_xlabel(LABELS.get(x, x))
        ax.set_ylabel(LABELS.get(y, y))
        for key, axis, scale in ((x, ax.xaxis, ax.set_xscale), (y, ax.yaxis, ax.set_yscale)):
            vals = [p.heldout.get(key, math.nan) for p in report.points if p.heldout]
            vals = [v for v in vals if math.isfinite(v)]
            pos = [v for v in vals if v > 0]
            if pos and max(pos) / min(pos) > 10:  # log; symlog when zeros must show
                if len(pos) < len(vals):
                    scale("symlog", linthresh=min(pos))
                    (ax.set_xlim if key == x else ax.set_ylim)(0.0, None)  # nonnegative
                else:
                    scale("log")
            if axis.get_scale() in ("log", "symlog"):  # plain numbers (0.3), not 3 x 10^-1
                axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
                axis.set_minor_formatter(FuncFormatter(
                    lambda v, _: f"{v:g}" if f"{v:g}"[0] in "25" else ""))
        ax.set_title(f"held-out cases ({report.heldout_cases}, seed {report.heldout_seed}): "
                     "each family's tuned front, knee circled", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, ncol=2)
        paths.append(save_figure(fig, Path(directory) / f"pareto_{x}_{y}.png"))
    return paths


def _budgets(report: StudyReport) -> list[float]:
    gas = [p.heldout["damp_gas_s"] for p in report.points if p.heldout
           and math.isfinite(p.heldout.get("damp_gas_s", math.nan))]
    if not gas:
        return []
    lo, hi = max(min(gas), 1e-3), max(gas)
    grid = [m * 10.0 ** e for e in range(-3, 4) for m in (1.0, 2.0, 5.0)]
    out = [g for g in grid if lo <= g <= 2 * hi]
    return out or [hi]


def gas_budget_table(report: StudyReport, budgets: list[float] | None = None
                     ) -> list[dict[str, Any]]:
    """For each gas budget, every family's best damping time and its switches and holding.

    A family's best point under budget ``B`` is its held-out front point with damping gas
    ``<= B`` and the shortest worst-axis damping time (ties: fewer switches).

    Parameters
    ----------
    report : StudyReport
    budgets : list of float, optional
        Damping gas budgets, thruster-seconds (default: a 1-2-5 grid over the range seen).

    Returns
    -------
    list of dict
        One per budget: ``budget`` and ``rows`` (family -> the point's held-out metrics or
        None), ``best`` (the family with the shortest damping time, or None).
    """
    budgets = _budgets(report) if budgets is None else budgets
    table = []
    for b in budgets:
        rows: dict[str, dict[str, float] | None] = {}
        for fam in report.families:
            ok = [p for p in report.points if p.family == fam and p.heldout
                  and p.heldout.get("damp_gas_s", math.inf) <= b]
            best = min(ok, key=lambda p: (p.heldout["T_d_worst"], p.heldout["damp_switches"]),
                       default=None)
            rows[fam] = None if best is None else dict(best.heldout, trial=best.trial)
        have = {f: r for f, r in rows.items() if r is not None}
        winner = min(have, key=lambda f: (have[f]["T_d_worst"], have[f]["damp_switches"]),
                     default=None)
        table.append({"budget": b, "rows": rows, "best": winner})
    return table


def _dominates(a: dict[str, float], b: dict[str, float]) -> bool:
    va = [a.get(c, math.inf) for c in CRITERIA]
    vb = [b.get(c, math.inf) for c in CRITERIA]
    va = [math.inf if math.isnan(v) else v for v in va]
    return all(x <= y for x, y in zip(va, vb, strict=True))


def dominance(report: StudyReport) -> dict[str, Any]:
    """Where each family dominates, and whether the MPC family dominates the two-stage one.

    A point dominates another when it is no worse in every criterion of :data:`CRITERIA`
    (damping gas, damping time, switches until settled, holding gas rate), held-out values.

    Parameters
    ----------
    report : StudyReport

    Returns
    -------
    dict
        ``counts[a][b]``: how many of family b's front points some point of family a
        dominates; ``undominated_two_stage``: the two-stage points no MPC-family point
        dominates (the issue's goal fails at each of them), as (family, trial, metrics).
    """
    pts = [p for p in report.points if p.heldout]
    counts = {a: {b: sum(any(_dominates(q.heldout, p.heldout) for q in pts if q.family == a)
                         for p in pts if p.family == b)
                  for b in report.families} for a in report.families}
    mpc = [q for q in pts if q.type in MPC_TYPES]
    two = [p for p in pts if p.type not in MPC_TYPES]
    und = [(p.family, p.trial, p.heldout) for p in two
           if not any(_dominates(q.heldout, p.heldout) for q in mpc)]
    binary = [q for q in pts if q.type == "mpc"]
    und_bin = [(p.family, p.trial, p.heldout) for p in two
               if not any(_dominates(q.heldout, p.heldout) for q in binary)]
    return {"counts": counts, "undominated_two_stage": und,
            "undominated_by_binary_mpc": und_bin, "two_stage_points": len(two)}


def _f(v: float | None, fmt: str) -> str:
    if v is not None and v == math.inf:
        return "inf"
    return "-" if v is None or not math.isfinite(v) else format(v, fmt)


def summary_text(report: StudyReport) -> str:
    """Training vs held-out scores, the gas-budget table and the dominance statement.

    Parameters
    ----------
    report : StudyReport

    Returns
    -------
    str
    """
    obj = report.objectives
    lines = [f"A fair fight: {len(report.families)} families, trained on "
             f"{report.training_cases} cases (seed {report.training_seed}), scored on "
             f"{report.heldout_cases} held-out cases (seed {report.heldout_seed}); "
             f"means over the cases"]
    if report.wall_s:
        lines.append("wall time: " + ", ".join(f"{k} {v:.0f} s"
                                               for k, v in report.wall_s.items()))
    lines += ["", "Knee point of every family: training -> held-out ("
              + ", ".join(obj) + ")"]
    for fam in report.families:
        knee = next((p for p in report.points if p.family == fam and p.knee), None)
        if knee is None:
            lines.append(f"  {fam:10s} no successful trial")
            continue
        tr = " ".join(_f(knee.train.get(o), ".3g") for o in obj)
        ho = " ".join(_f(knee.heldout.get(o), ".3g") for o in obj) if knee.heldout \
            else "failed"
        lines.append(f"  {fam:10s} train {tr:32s} held-out {ho}")
    lines += ["", "For each damping-gas budget: every family's best held-out point (shortest "
              "worst-axis damping time from the kick), its switches until settled and its",
              "holding cost once settled; * the fastest under that budget, - no point within it",
              ""]
    lines.append(f"{'gas <= [thr-s]':>14s}  {'family':10s} {'T_d [s]':>8s} {'switches':>9s} "
                 f"{'hold gas [thr-s/s]':>18s} {'hold switches [1/s]':>19s} "
                 f"{'hold [min/tank]':>15s}")
    for row in gas_budget_table(report):
        for k, fam in enumerate(report.families):
            r = row["rows"][fam]
            lead = f"{row['budget']:>14.3g}" if k == 0 else " " * 14
            if r is None:
                lines.append(f"{lead}  {fam:10s} {'-':>8s}")
                continue
            star = "*" if row["best"] == fam else " "
            lines.append(f"{lead} {star}{fam:10s} {_f(r['T_d_worst'], '.3f'):>8s} "
                         f"{_f(r['damp_switches'], '.0f'):>9s} "
                         f"{_f(r['hold_gas_rate'], '.4f'):>18s} "
                         f"{_f(r['hold_switch_rate'], '.1f'):>19s} "
                         f"{_f(r.get('hold_minutes'), '.0f'):>15s}")
    dom = dominance(report)
    lines += ["", "Dominance (held-out; a point dominates when no worse in damping gas, "
              "damping time, switches and holding gas):"]
    for a in report.families:
        parts = [f"{b} {dom['counts'][a][b]}" for b in report.families if b != a
                 and dom["counts"][a][b]]
        lines.append(f"  {a:10s} dominates front points of: " + (", ".join(parts) or "none"))
    n2 = dom["two_stage_points"]
    und = dom["undominated_two_stage"]
    lines.append(f"  two-stage front points not dominated by any MPC-family point: "
                 f"{len(und)} of {n2}")
    for fam, trial, h in und:
        lines.append(f"    {fam} trial {trial}: gas {_f(h.get('damp_gas_s'), '.3g')}, T_d "
                     f"{_f(h.get('T_d_worst'), '.3g')} s, switches "
                     f"{_f(h.get('damp_switches'), '.0f')}, hold "
                     f"{_f(h.get('hold_gas_rate'), '.3g')}")
    ub = dom["undominated_by_binary_mpc"]
    lines.append(f"  ... by any point of an mpc-type family (binary or on-time input): "
                 f"{len(ub)} of {n2}")
    return "\n".join(lines)
