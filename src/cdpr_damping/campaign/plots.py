"""Pictures of a campaign: distributions (empirical CDFs) and gas against J_cl.

Colours per controller come from :func:`cdpr_damping.report.controller_colors`, so a
controller has the same colour here as in the Table 3 figures.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.ticker
import numpy as np
from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global state

from ..report import controller_colors
from .spec import Campaign

__all__ = ["plot_cdfs", "plot_gas_vs_cost", "plot_campaign"]


def _runs(campaign: Campaign, df: Any) -> tuple[list[str], dict[str, str], Any]:
    """Controller names, their colours and the result rows that count (ok, within cases)."""
    names = [s.name for s in campaign.controllers]
    ok = df[(df["status"] == "ok") & (df["case"] < campaign.cases)]
    return names, controller_colors(names), ok


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Lay out ``fig`` and write it to ``path`` (PNG, parent directories made); the path."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def plot_cdfs(campaign: Campaign, df: Any, path: str | Path) -> Path:
    """Empirical CDFs of T_d per axis, N_s, gas and J_cl per controller, a panel per metric.

    Runs that never settle (``T_d = inf``) are not drawn: the curve then stays below 1, and
    the legend gives their share.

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
    names, colors, ok = _runs(campaign, df)
    panels = [(f"T_d_{lab}", f"damping time T_d of {lab} [s]", False)
              for lab in campaign.labels]
    panels += [("N_s", "valve switches N_s", True), ("gas_s", "gas [thruster-s]", True),
               ("J_cl", "closed-loop cost J_cl", True)]
    cols = 3
    rows = -(-len(panels) // cols)
    fig = Figure(figsize=(4.2 * cols, 3.3 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, (col, label, logx) in zip(axes.flat, panels, strict=False):
        spans: list[np.ndarray] = []
        for name in names:
            v = ok.loc[ok["controller"] == name, col].astype(float).to_numpy()
            v = v[~np.isnan(v)]
            if v.size == 0:
                continue
            finite = np.sort(v[np.isfinite(v)])
            never = 1.0 - finite.size / v.size
            text = name + (f" ({100 * never:.0f} % never settle)" if never > 0 else "")
            if finite.size == 0:
                ax.plot([], [], color=colors[name], label=text)
                continue
            y = np.arange(0, finite.size + 1) / v.size
            x = np.concatenate([finite[:1], finite])
            ax.step(x, y, where="post", color=colors[name], label=text)
            spans.append(finite)
        values = np.concatenate(spans) if spans else np.zeros(0)
        if logx and values.size and values.min() > 0 and values.max() / values.min() > 20:
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        else:
            ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        ax.set_xlabel(label)
        ax.set_ylabel("share of cases")
        ax.set_ylim(0, 1.02)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.suptitle(f"campaign {campaign.name}: {campaign.cases} cases of "
                 f"{campaign.scenario.name}, {campaign.scenario.t_end:g} s (empirical CDFs)")
    return save_figure(fig, path)


def plot_gas_vs_cost(campaign: Campaign, df: Any, path: str | Path) -> Path:
    """Scatter of gas against the closed-loop cost J_cl, one colour per controller.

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
    names, colors, ok = _runs(campaign, df)
    fig = Figure(figsize=(6.4, 4.6))
    ax = fig.subplots()
    for name in names:
        rows = ok[ok["controller"] == name]
        ax.scatter(rows["J_cl"].astype(float), rows["gas_s"].astype(float), s=12,
                   alpha=0.6, color=colors[name], label=f"{name} ({len(rows)} runs)",
                   edgecolors="none")
    ax.set_xscale("log")
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # no crowded minor labels
    gas = ok["gas_s"].astype(float)
    if len(gas) and gas.min() > 0 and gas.max() / gas.min() > 20:
        ax.set_yscale("log")
    ax.set_xlabel("closed-loop cost J_cl (eq. 32 under the MPC weights)")
    ax.set_ylabel("gas [thruster-s]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"campaign {campaign.name}: gas vs J_cl per run (lower left is better)",
                 fontsize=10)
    return save_figure(fig, path)


def plot_campaign(campaign: Campaign, df: Any, directory: str | Path) -> list[Path]:
    """Both figures into ``directory`` (``cdf.png``, ``gas_vs_J_cl.png``).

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
            plot_gas_vs_cost(campaign, df, d / "gas_vs_J_cl.png")]
