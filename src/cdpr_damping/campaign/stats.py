"""Statistics of a campaign's result table: distributions per controller, paired win rates.

* Per controller and metric: median, p10, p90 (numpy's linear interpolation between order
  statistics; a quantile that reaches a never-settled ``T_d = inf`` is ``inf``), the worst
  value (largest, or smallest for a metric where higher is better), the mean of finite
  values, and how many runs never settled (``inf``).
* Paired win rates: for each pair (an MPC-type controller, a two-stage one) and each
  metric, over the cases where both runs are ``ok``: the share of cases where the first is
  strictly better, the share of ties (equal values, e.g. both never settle) and the share
  where it is worse.

Strict JSON: infinities are written as ``null`` (the ``never`` counts say how many).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .columns import Column, metric_columns
from .spec import Campaign

__all__ = ["describe", "detector_summary", "format_summary", "poisson_upper", "quantile",
           "summarize", "win_rate", "win_rates"]

def quantile(values: Sequence[float] | np.ndarray, q: float) -> float:
    """The ``q``-quantile (0..1) with linear interpolation, infinities allowed.

    Parameters
    ----------
    values : sequence of float
        No NaN (drop missing values first); ``inf`` allowed.
    q : float
        In [0, 1].

    Returns
    -------
    float
        ``nan`` for no values; ``inf`` when the interpolation reaches an infinite value.
    """
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return math.nan
    if np.isnan(v).any():
        raise ValueError("quantile of values with NaN: drop the missing values first")
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"q must be in [0, 1], got {q}")
    v = np.sort(v)
    h = (v.size - 1) * q
    lo, hi = math.floor(h), math.ceil(h)
    if lo == hi or v[lo] == v[hi]:
        return float(v[lo])
    if np.isinf(v[lo]) or np.isinf(v[hi]):  # interpolating towards an infinite value
        return float(v[hi] if np.isinf(v[hi]) else v[lo])
    return float(v[lo] + (h - lo) * (v[hi] - v[lo]))


def describe(values: Sequence[float] | np.ndarray, better: str | None = "lower"
             ) -> dict[str, float | int]:
    """Median, p10, p90, worst, mean (finite values) and the count of infinite values.

    Parameters
    ----------
    values : sequence of float
        NaN entries (missing) are dropped.
    better : {"lower", "higher", None}
        Direction: the worst is the maximum, or the minimum when higher is better.

    Returns
    -------
    dict
        ``n``, ``median``, ``p10``, ``p90``, ``worst``, ``best``, ``mean``, ``never``.
    """
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    finite = v[np.isfinite(v)]
    if v.size == 0:
        return {"n": 0, "median": math.nan, "p10": math.nan, "p90": math.nan,
                "worst": math.nan, "best": math.nan, "mean": math.nan, "never": 0}
    high = better == "higher"
    return {"n": int(v.size), "median": quantile(v, 0.5), "p10": quantile(v, 0.1),
            "p90": quantile(v, 0.9), "worst": float(v.min() if high else v.max()),
            "best": float(v.max() if high else v.min()),
            "mean": float(finite.mean()) if finite.size else math.nan,
            "never": int(np.isinf(v).sum())}


def win_rate(a: Sequence[float], b: Sequence[float], better: str = "lower"
             ) -> dict[str, float | int]:
    """Paired comparison: share of pairs where ``a`` is strictly better, tied, worse.

    Parameters
    ----------
    a, b : sequence of float
        Paired values (same cases, same order); pairs with a NaN are dropped.
    better : {"lower", "higher"}

    Returns
    -------
    dict
        ``n`` pairs and the shares ``win``, ``tie``, ``loss`` (0..1; NaN without pairs).
    """
    x, y = np.asarray(a, float), np.asarray(b, float)
    if x.shape != y.shape:
        raise ValueError("paired values must have the same length")
    keep = ~(np.isnan(x) | np.isnan(y))
    x, y = x[keep], y[keep]
    n = int(x.size)
    if n == 0:
        return {"n": 0, "win": math.nan, "tie": math.nan, "loss": math.nan}
    wins = (x > y) if better == "higher" else (x < y)
    ties = x == y
    return {"n": n, "win": float(wins.mean()), "tie": float(ties.mean()),
            "loss": float((~wins & ~ties).mean())}


def _ok(df: Any) -> Any:
    return df[df["status"] == "ok"]


def win_rates(df: Any, challenger: str, baseline: str, columns: list[Column]
              ) -> dict[str, dict[str, float | int]]:
    """Paired win rates of ``challenger`` against ``baseline`` on every directed metric.

    Parameters
    ----------
    df : pandas.DataFrame
        Result rows.
    challenger, baseline : str
        Controller names.
    columns : list of Column
        Metric columns (those with a direction are compared).

    Returns
    -------
    dict
        metric -> :func:`win_rate` result.
    """
    ok = _ok(df)
    a = ok[ok["controller"] == challenger].set_index("case")
    b = ok[ok["controller"] == baseline].set_index("case")
    cases = a.index.intersection(b.index)
    return {c.name: win_rate(a.loc[cases, c.name].astype(float).to_numpy(),
                             b.loc[cases, c.name].astype(float).to_numpy(), c.better)
            if c.name in a else win_rate([], [], c.better)
            for c in columns if c.better is not None}


def _pairs(campaign: Campaign, present: set[str]) -> list[tuple[str, str]]:
    mpc = [s.name for s in campaign.controllers if s.type == "mpc" and s.name in present]
    other = [s.name for s in campaign.controllers if s.type != "mpc" and s.name in present]
    return [(m, o) for m in mpc for o in other]


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def summarize(campaign: Campaign, df: Any) -> dict[str, Any]:
    """The campaign's statistics (what ``DIR/summary.json`` holds).

    Parameters
    ----------
    campaign : Campaign
    df : pandas.DataFrame
        Its result rows (rows of cases beyond ``campaign.cases`` are ignored).

    Returns
    -------
    dict
        ``controllers`` (runs, ok, failed, and per metric :func:`describe`), ``win_rates``
        (per pair ``"A vs B"``), ``detector`` (:func:`detector_summary`, when the detector
        ran), and what the table covers. Strict JSON (``inf`` -> null).
    """
    df = df[df["case"] < campaign.cases]
    columns = [c for c in metric_columns(campaign.labels) if c.kind != "str"]
    out: dict[str, Any] = {"campaign": campaign.name, "scenario": campaign.scenario.name,
                           "cases": campaign.cases, "t_end": campaign.scenario.t_end,
                           "budget": campaign.budget, "rows": int(len(df)),
                           "controllers": {}, "win_rates": {}}
    for spec in campaign.controllers:
        rows = df[df["controller"] == spec.name]
        ok = _ok(rows)
        out["controllers"][spec.name] = {
            "type": spec.type, "runs": int(len(rows)), "ok": int(len(ok)),
            "failed": int((rows["status"] != "ok").sum()),
            "metrics": {c.name: describe(ok[c.name].astype(float).to_numpy()
                                         if c.name in ok else [], c.better)
                        for c in columns}}
    present = set(df["controller"])
    for a, b in _pairs(campaign, present):
        out["win_rates"][f"{a} vs {b}"] = win_rates(df, a, b, columns)
    if len(df) and "fdi_false_alarms" in df and df["fdi_false_alarms"].notna().any():
        out["detector"] = detector_summary(df)
    return _json_safe(out)


def _num(v: float | None, digits: int = 3) -> str:
    if v is None:
        return "inf"
    if isinstance(v, float) and math.isnan(v):
        return "-"
    a = abs(v)
    if a >= 1e5:
        return f"{v:.3g}"
    if a >= 100 or float(v).is_integer():
        return f"{v:.0f}"
    return f"{v:.{digits}g}"


def format_summary(summary: dict[str, Any]) -> str:
    """The summary as text: a distribution table and a win-rate table.

    Parameters
    ----------
    summary : dict
        As returned by :func:`summarize` (or read back from ``summary.json``).

    Returns
    -------
    str
    """
    ctrls = summary["controllers"]
    names = list(ctrls)
    first = next(iter(ctrls.values()), None)
    metrics = list(first["metrics"]) if first else []
    lines = [f"campaign {summary['campaign']}: {summary['cases']} cases of scenario "
             f"{summary['scenario']}, {summary['t_end']:g} s, budget {summary['budget']}",
             "runs: " + ", ".join(f"{n} {c['ok']} ok / {c['failed']} failed"
                                  for n, c in ctrls.items()),
             "", "median [p10, p90] worst  (T_d inf: never settles within the run; "
             "'never' counts them)"]
    cells = {}
    for n in names:
        for m in metrics:
            d = ctrls[n]["metrics"][m]
            if not d["n"]:
                cells[n, m] = "-"
                continue
            text = (f"{_num(d['median'])} [{_num(d['p10'])}, {_num(d['p90'])}] "
                    f"{_num(d['worst'])}")
            if d.get("never"):
                text += f" never {d['never']}"
            cells[n, m] = text
    width = max([len(t) for t in cells.values()] + [len(n) for n in names] + [10])
    mw = max([len(m) for m in metrics] + [6])

    def line(label: str, texts: list[str], w: int) -> str:
        return (f"{label:<{mw}}  " + "  ".join(f"{t:<{w}}" for t in texts)).rstrip()

    lines.append(line("metric", names, width))
    lines.append("-" * (mw + 2 + (width + 2) * len(names) - 2))
    for m in metrics:
        if all(ctrls[n]["metrics"][m]["n"] == 0 for n in names):
            continue
        lines.append(line(m, [cells[n, m] for n in names], width))
    if summary["win_rates"]:
        pairs = list(summary["win_rates"])
        keys = list(next(iter(summary["win_rates"].values())))
        rows = {}
        for k in keys:
            row = []
            for p in pairs:
                w = summary["win_rates"][p][k]
                if w["win"] is None or (isinstance(w["win"], float) and math.isnan(w["win"])):
                    row.append("-")
                    continue
                t = f"{100 * w['win']:.1f}"
                if w["tie"]:
                    t += f" [{100 * w['tie']:.1f}]"
                row.append(t)
            rows[k] = row
        pw = max([len(p) for p in pairs] + [len(c) for row in rows.values() for c in row])
        lines += ["", "paired win rates: % of cases where the first is strictly better "
                  "(ties, e.g. both never settle, in brackets)",
                  line("metric", pairs, pw), "-" * (mw + 2 + (pw + 2) * len(pairs) - 2)]
        lines += [line(k, row, pw) for k, row in rows.items()]
        n_pairs = {p: v[keys[0]]["n"] for p, v in summary["win_rates"].items()}
        lines.append("paired cases: " + ", ".join(f"{p} {n}" for p, n in n_pairs.items()))
    return "\n".join(lines)


# -- the fault detector's error rates -----------------------------------------------------------
def poisson_upper(k: int, exposure: float, confidence: float = 0.95) -> float:
    """Exact one-sided upper confidence bound of a Poisson rate from ``k`` events in
    ``exposure`` (the rate ``lam`` with ``P(X <= k; lam exposure) = 1 - confidence``).

    Parameters
    ----------
    k : int
        Events counted (false alarms), >= 0.
    exposure : float
        Time watched, in the unit the rate is per (hours for alarms per hour), > 0.
    confidence : float
        In (0, 1).

    Returns
    -------
    float
        The bound (``-ln(1 - confidence) / exposure`` for ``k = 0``: 3.0 / T at 95 %).
    """
    if k < 0 or not exposure > 0 or not 0 < confidence < 1:
        raise ValueError(f"need k >= 0, exposure > 0, 0 < confidence < 1; got {k}, "
                         f"{exposure}, {confidence}")
    alpha = 1.0 - confidence

    def cdf(mu: float) -> float:  # P(X <= k) for a Poisson mean mu
        term = total = math.exp(-mu)
        for i in range(1, k + 1):
            term *= mu / i
            total += term
        return total

    lo, hi = 0.0, max(1.0, 2.0 * (k + 1))
    while cdf(hi) > alpha:
        hi *= 2.0
    for _ in range(200):  # bisection: cdf falls with mu
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cdf(mid) > alpha else (lo, mid)
    return 0.5 * (lo + hi) / exposure


def _spread(d: np.ndarray) -> dict[str, float]:
    """Median, p90 and max of delays (NaN when there are none), s."""
    return {"median": quantile(d, 0.5), "p90": quantile(d, 0.9),
            "max": float(d.max()) if d.size else math.nan}


def detector_summary(df: Any, confidence: float = 0.95, within: float = 1.0
                     ) -> dict[str, Any]:
    """The fault detector's figures of a campaign table, per controller.

    False alarms per armed hour with their upper confidence bound (from ``fdi_false_alarms``
    over ``fdi_armed_s``), and per fault kind the detection and identification delays
    (median, p90, max over the detected runs) with the share of runs detected and identified.
    A fault that the controller never exercises (``fdi_exercised_delay`` empty: it never
    commands the valve against the fault) leaves no trace in the motion: those runs are
    counted apart (``unexercised``), and the delays ``detect_exercised`` and
    ``identify_exercised`` are measured from the first exercise instead of the fault's start,
    with the share detected within ``within`` seconds of it.

    Parameters
    ----------
    df : pandas.DataFrame
        The result table (``status = "ok"`` rows are used).
    confidence : float
        Of the false-alarm bound.
    within : float
        Of the share ``detected_within``, s after the first exercise.

    Returns
    -------
    dict
        ``{controller: {"runs", "armed_h", "false_alarms", "rate_per_h", "bound_per_h",
        "kinds": {kind: {"runs", "detected", "identified", "detect": {...},
        "identify": {...}, "unexercised", "detect_exercised": {...},
        "identify_exercised": {...}, "detected_within"}}}}``; delays in s.
    """
    out: dict[str, Any] = {}
    ok = df[(df["status"] == "ok") & df["fdi_false_alarms"].notna()]
    for name, rows in ok.groupby("controller", sort=True):
        armed_h = float(rows["fdi_armed_s"].sum()) / 3600.0
        k = int(rows["fdi_false_alarms"].sum())
        entry: dict[str, Any] = {
            "runs": len(rows), "armed_h": armed_h, "false_alarms": k,
            "rate_per_h": k / armed_h if armed_h > 0 else math.nan,
            "bound_per_h": poisson_upper(k, armed_h, confidence) if armed_h > 0 else math.nan,
            "kinds": {}}
        if "fault_kind" in rows:
            for kind, group in rows.groupby("fault_kind", sort=True):
                if not kind:
                    continue
                item: dict[str, Any] = {"runs": len(group)}
                for col, key in (("fdi_detect_delay", "detect"),
                                 ("fdi_identify_delay", "identify")):
                    d = group[col].dropna().to_numpy(float)
                    item["detected" if key == "detect" else "identified"] = int(d.size)
                    item[key] = _spread(d)
                if "fdi_exercised_delay" in group:
                    ex = group["fdi_exercised_delay"].to_numpy(float)
                    seen = ~np.isnan(ex)
                    item["unexercised"] = int((~seen).sum())
                    for col, key in (("fdi_detect_delay", "detect_exercised"),
                                     ("fdi_identify_delay", "identify_exercised")):
                        d = group[col].to_numpy(float)[seen] - ex[seen]
                        item[key] = _spread(d[~np.isnan(d)])
                    d = group["fdi_detect_delay"].to_numpy(float)[seen] - ex[seen]
                    item["detected_within"] = (float(np.mean(np.nan_to_num(d, nan=np.inf)
                                                             <= within))
                                               if seen.any() else math.nan)
                entry["kinds"][str(kind)] = item
        out[str(name)] = entry
    return out
