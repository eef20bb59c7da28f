"""Pictures of a campaign: distributions (empirical CDFs) and gas against damping time.

Styles per controller name come from :func:`cdpr_damping.report.controller_style`, so a
controller has the same colour and marker here as in the Table 3 figures.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.ticker
import numpy as np
from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global state
from matplotlib.lines import Line2D

from ..report import Style, controller_style, save_figure
from .spec import Campaign

__all__ = ["DETECTOR_GOALS", "cdfs_figure", "detector_figure", "gas_vs_damping_figure",
           "plot_campaign", "plot_cdfs", "plot_gas_vs_damping", "save_figure",
           "worst_damping_time"]

#: The detector's goals drawn in :func:`detector_figure`: false alarms per armed hour (95 %
#: bound), and per fault kind the detection delay after the first exercise, s.
DETECTOR_GOALS: dict[str, float] = {"false_alarms_per_h": 2.0, "stuck_closed": 0.3,
                                    "stuck_open": 0.3, "degraded": 1.0}


def _runs(campaign: Campaign, df: Any) -> tuple[list[str], dict[str, Style], Any]:
    """Controller names, their styles and the result rows that count (ok, within cases)."""
    names = [s.name for s in campaign.controllers]
    ok = df[(df["status"] == "ok") & (df["case"] < campaign.cases)]
    return names, {name: controller_style(name) for name in names}, ok


def cdfs_figure(campaign: Campaign, df: Any) -> Figure:
    """The figure of :func:`plot_cdfs` (not written).

    Parameters
    ----------
    campaign : Campaign
    df : pandas.DataFrame

    Returns
    -------
    matplotlib.figure.Figure
    """
    names, styles, ok = _runs(campaign, df)
    panels = [(f"T_d_{lab}", f"damping time T_d of {lab} [s]", False)
              for lab in campaign.labels]
    panels += [("N_s", "valve switches N_s [count]", True),
               ("gas_s", "gas [thruster-s]", True),
               ("J_cl", "closed-loop cost J_cl [MPC cost units]", True)]
    cols = 3
    rows = -(-len(panels) // cols)
    fig = Figure(figsize=(4.2 * cols, 3.3 * rows + 0.9))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, (col, label, logx) in zip(axes.flat, panels, strict=False):
        spans: list[np.ndarray] = []
        never_text = []
        for name in names:
            v = ok.loc[ok["controller"] == name, col].astype(float).to_numpy()
            v = v[~np.isnan(v)]
            if v.size == 0:
                continue
            st = styles[name]
            finite = np.sort(v[np.isfinite(v)])
            never = 1.0 - finite.size / v.size
            if never > 0:
                never_text.append(f"{name} {100 * never:.0f} %")
            if finite.size == 0:
                continue
            y = np.arange(0, finite.size + 1) / v.size
            x = np.concatenate([finite[:1], finite])
            ax.step(x, y, where="post", color=st.color, ls=st.ls, lw=st.lw, label=name)
            spans.append(finite)
        values = np.concatenate(spans) if spans else np.zeros(0)
        if logx and values.size and values.min() > 0 and values.max() / values.min() > 20:
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        else:
            ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        ax.set_xlabel(label)
        ax.set_ylabel("share of cases [-]")
        ax.set_ylim(0, 1.02)
        ax.grid(True, alpha=0.3)
        if never_text:  # a curve ending below 1: say why, above the panel (not over the data)
            ax.set_title("never settle: " + ", ".join(never_text), fontsize=8)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    handles = [Line2D([], [], color=styles[n].color, ls=styles[n].ls, lw=styles[n].lw,
                      label=n) for n in names]
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.95),
               ncol=min(len(names), 6), fontsize=9, frameon=False)
    fig.suptitle(f"campaign {campaign.name}: {campaign.cases} cases of "
                 f"{campaign.scenario.name}, {campaign.scenario.t_end:g} s (empirical CDFs; "
                 "runs that never settle are not drawn)", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.45 / (3.3 * rows + 0.9)))
    return fig


def plot_cdfs(campaign: Campaign, df: Any, path: str | Path) -> Path:
    """Empirical CDFs of T_d per axis, N_s, gas and J_cl per controller, a panel per metric.

    Runs that never settle (``T_d = inf``) are not drawn: the curve then stays below 1, and
    the panel's title gives their share. One legend for the figure, above the panels.

    Parameters
    ----------
    campaign : Campaign
    df : pandas.DataFrame
        Result rows.
    path : str or Path
        PNG file.

    Returns
    -------
    Path
    """
    return save_figure(cdfs_figure(campaign, df), path, dpi=110, layout=False)


def worst_damping_time(campaign: Campaign, rows: Any) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the largest damping time over the axes (never settled: the run's length).

    Parameters
    ----------
    campaign : Campaign
    rows : pandas.DataFrame

    Returns
    -------
    T_d : ndarray
        s.
    settled : ndarray of bool
        Every axis settled within the run.
    """
    T = np.column_stack([rows[f"T_d_{lab}"].astype(float).to_numpy()
                         for lab in campaign.labels]) if len(rows) else np.zeros((0, 1))
    settled = np.all(np.isfinite(T), axis=1)
    worst = np.where(settled, np.max(np.where(np.isfinite(T), T, 0.0), axis=1),
                     campaign.scenario.t_end)
    return worst, settled


def gas_vs_damping_figure(campaign: Campaign, df: Any) -> Figure:
    """The figure of :func:`plot_gas_vs_damping` (not written).

    Parameters
    ----------
    campaign : Campaign
    df : pandas.DataFrame

    Returns
    -------
    matplotlib.figure.Figure
    """
    names, styles, ok = _runs(campaign, df)
    fig = Figure(figsize=(9.0, 5.0))
    ax = fig.subplots()
    by_case: dict[int, list[tuple[float, float]]] = {}
    for name in names:
        rows = ok[ok["controller"] == name]
        worst, settled = worst_damping_time(campaign, rows)
        gas_s = rows["gas_s"].astype(float).to_numpy()
        for case, x, y in zip(rows["case"].to_numpy(), worst, gas_s, strict=True):
            by_case.setdefault(int(case), []).append((float(x), float(y)))
        st = styles[name]
        ax.scatter(worst[settled], gas_s[settled], s=22, marker=st.marker, color=st.color,
                   label=f"{name} ({len(rows)} runs)", zorder=3)
        if (~settled).any():
            ax.scatter(worst[~settled], gas_s[~settled], s=22, marker=st.marker,
                       facecolors="none", edgecolors=st.color, zorder=3)
    for points in by_case.values():  # the controllers of one case, linked
        xs, ys = zip(*sorted(points), strict=True)
        ax.plot(xs, ys, color="0.75", lw=0.6, zorder=1)
    ax.plot([], [], color="0.75", lw=0.6, label="one case (its controllers linked)")
    ax.scatter([], [], s=22, marker="o", facecolors="none", edgecolors="0.3",
               label=f"hollow: an axis never settles (drawn at {campaign.scenario.t_end:g} s)")
    gas = ok["gas_s"].astype(float)
    if len(gas) and gas.min() > 0 and gas.max() / gas.min() > 20:
        ax.set_yscale("log")
    ax.set_xlabel("worst damping time over the axes, max T_d [s]")
    ax.set_ylabel("gas [thruster-s]")
    ax.grid(True, alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="center right", frameon=False)
    ax.set_title(f"campaign {campaign.name}: gas against damping time per run\n"
                 "(lower left is better)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 0.64, 1))
    return fig


def plot_gas_vs_damping(campaign: Campaign, df: Any, path: str | Path) -> Path:
    """Gas against the worst damping time, a point per run, the runs of a case linked.

    What a builder trades: how fast the platform settles against how much gas it takes. The
    damping time is the largest ``T_d`` over the axes (a run that never settles is drawn
    hollow at the run's length); one marker and colour per controller
    (:func:`~cdpr_damping.report.controller_style`); thin grey lines join the controllers
    of one case, so that a case's disturbance size does not pass for a controller's merit.

    Parameters
    ----------
    campaign : Campaign
    df : pandas.DataFrame
    path : str or Path
        PNG file.

    Returns
    -------
    Path
    """
    return save_figure(gas_vs_damping_figure(campaign, df), path, dpi=110, layout=False)


def plot_campaign(campaign: Campaign, df: Any, directory: str | Path) -> list[Path]:
    """Both figures into ``directory`` (``cdf.png``, ``gas_vs_T_d.png``).

    Parameters
    ----------
    campaign : Campaign
    df : pandas.DataFrame
    directory : str or Path

    Returns
    -------
    list of Path
    """
    d = Path(directory)
    return [plot_cdfs(campaign, df, d / "cdf.png"),
            plot_gas_vs_damping(campaign, df, d / "gas_vs_T_d.png")]


def detector_figure(tables: list[Any], confidence: float = 0.95) -> Figure:
    """The fault detector's error rates from detector campaigns: false alarms per armed hour
    (the observed rate and its upper confidence bound per controller, against the goal), and
    per fault kind the empirical CDF of the detection delay after the fault's first exercise
    (:meth:`~cdpr_damping.runlog.RunLog.exercised`; a run never detected keeps its curve
    below 1).

    Parameters
    ----------
    tables : list of pandas.DataFrame
        Result tables of detector campaigns (fault-free ones, one fault per run, or both).
    confidence : float
        Of the false-alarm bound.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import pandas as pd

    from .stats import detector_summary

    df = pd.concat(tables, ignore_index=True)
    ok = df[(df["status"] == "ok") & df["fdi_false_alarms"].notna()]
    summary = detector_summary(ok, confidence)
    names = list(summary)
    kinds = sorted(k for k in ok.get("fault_kind", pd.Series(dtype=str)).dropna().unique()
                   if k) if "fault_kind" in ok else []
    fig = Figure(figsize=(4.2 * (1 + len(kinds)), 3.9))
    axes = fig.subplots(1, 1 + len(kinds), squeeze=False)[0]
    ax = axes[0]
    goal = DETECTOR_GOALS["false_alarms_per_h"]
    for i, name in enumerate(names):
        st = controller_style(name)
        e = summary[name]
        ax.bar(i, e["bound_per_h"], color=st.color, alpha=0.35, width=0.6)
        ax.plot([i], [max(e["rate_per_h"], 1e-2)], st.marker, color=st.color, ms=7)
        ax.annotate(f"{e['false_alarms']} in\n{e['armed_h']:.2f} h", (i, e["bound_per_h"]),
                    ha="center", va="bottom", fontsize=8)
    ax.axhline(goal, color="k", ls="--", lw=1)
    ax.set_yscale("log")
    ax.set_xticks(range(len(names)), names)
    ax.set_xlabel("controller [name]")
    ax.set_ylabel("false alarms per armed hour [1/h]")
    ax.set_title(f"bar: {100 * confidence:.0f} % bound, mark: rate; dashed: goal {goal:g}/h",
                 fontsize=9)
    top = max([e["bound_per_h"] for e in summary.values()] + [goal])
    ax.set_ylim(1e-2, top * 4)
    for ax, kind in zip(axes[1:], kinds, strict=True):
        rows = ok[ok["fault_kind"] == kind]
        for name in names:
            r = rows[rows["controller"] == name]
            ex = r["fdi_exercised_delay"].to_numpy(float)
            seen = ~np.isnan(ex)
            if not seen.any():
                continue
            d = np.sort(1000 * (r["fdi_detect_delay"].to_numpy(float)[seen] - ex[seen]))
            found = d[~np.isnan(d)]
            st = controller_style(name)
            y = np.arange(1, found.size + 1) / seen.sum()
            ax.step(np.concatenate([[0.0], found]), np.concatenate([[0.0], y]), where="post",
                    color=st.color, ls=st.ls, lw=st.lw,
                    label=f"{name} ({found.size}/{seen.sum()})")
        ax.axvline(1000 * DETECTOR_GOALS.get(kind, 1.0), color="k", ls="--", lw=1)
        ax.set_xscale("symlog", linthresh=100.0)
        ax.set_ylim(0.0, 1.02)
        ax.set_xlabel("detection delay after the first exercise [ms]")
        ax.set_ylabel("share of exercised runs [fraction]")
        ax.set_title(f"{kind.replace('_', ' ')} (dashed: goal)", fontsize=9)
        ax.legend(fontsize=7, loc="upper left", title="detected / exercised",
                  title_fontsize=7)
    fig.tight_layout()
    return fig
