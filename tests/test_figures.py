"""Every figure of every command, checked from its matplotlib Figure object.

The commands (``simulate --plot``, ``compare --plots``, ``campaign``, ``tune``) run on tiny
inputs; every figure they write passes through :func:`cdpr_damping.report.save_figure`, whose
hook collects it here. Each figure is then checked for:

- colours by controller *name*: every artist labelled with a controller's name (lines, marker
  collections, legend handles) has :func:`~cdpr_damping.report.controller_style`'s colour, in
  every figure of every command;
- units: every axis label of a visible axes names a unit in brackets (``[s]``, ``[-]``);
- legends that do not cover data: no data point of any axes falls inside a legend's box (the
  display extents compared after a draw).

The checker itself is tested on figures built to fail it.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PathCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from cdpr_damping import report
from cdpr_damping.cli import main
from cdpr_damping.report import controller_style

UNIT = re.compile(r"\[[^\]]+\]")
NAMES = ("open-loop", "PWM", "ST", "MPC", "MPC-ws", "MPC-ot")


# -- the checks --------------------------------------------------------------------------------
def _draw(fig: Figure):
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def _color_of(artist) -> tuple | None:
    if isinstance(artist, Line2D):
        return to_rgba(artist.get_color())
    if isinstance(artist, PathCollection):
        fc = artist.get_facecolors()
        ec = artist.get_edgecolors()
        return tuple(fc[0]) if len(fc) and fc[0][3] > 0 else (tuple(ec[0]) if len(ec) else None)
    if hasattr(artist, "get_facecolor"):
        return tuple(to_rgba(artist.get_facecolor()))
    return None


def colour_problems(fig: Figure, names=NAMES) -> list[str]:
    """Artists labelled with a controller name whose colour is not that name's."""
    out = []
    artists = []
    for ax in fig.axes:
        artists += list(ax.lines) + list(ax.collections)
        if ax.get_legend():
            artists += list(ax.get_legend().legend_handles)
    for legend in fig.legends:
        artists += list(legend.legend_handles)
    for a in artists:
        label = a.get_label() or ""
        name = label.split(" (")[0]
        if name not in names:
            continue
        got = _color_of(a)
        want = to_rgba(controller_style(name).color)
        if got is None or not np.allclose(got[:3], want[:3], atol=1e-3):
            out.append(f"{name}: colour {got} instead of {want}")
    return out


def unit_problems(fig: Figure) -> list[str]:
    """Axis labels without a unit in brackets; visible axes without a y label."""
    out = []
    for ax in fig.axes:
        if not ax.axison:
            continue
        for which, text in (("x", ax.get_xlabel()), ("y", ax.get_ylabel())):
            if text and not UNIT.search(text):
                out.append(f"{which} label {text!r} has no unit")
        if not ax.get_ylabel():
            out.append(f"axes {ax.get_title()!r} has no y label")
    bottoms = [ax for ax in fig.axes if ax.axison and ax.get_subplotspec() is not None
               and ax.get_subplotspec().is_last_row()]
    for ax in bottoms:
        if not ax.get_xlabel():
            out.append(f"bottom axes {ax.get_title()!r} has no x label")
    return out


def _data_points(ax) -> np.ndarray:
    """Display coordinates of the data points drawn in ``ax`` (inside its box)."""
    pts = []
    for line in ax.lines:
        xy = np.column_stack([np.asarray(line.get_xdata(), float),
                              np.asarray(line.get_ydata(), float)])
        if len(xy) and line.get_transform() == ax.transData:  # data lines, not axvline
            pts.append(ax.transData.transform(xy))
    for coll in ax.collections:
        if isinstance(coll, PathCollection) and len(coll.get_offsets()):
            pts.append(ax.transData.transform(np.asarray(coll.get_offsets(), float)))
        elif coll.get_transform() == ax.transData:  # bars (valve states): their corners
            for path in coll.get_paths():
                if len(path.vertices):
                    pts.append(ax.transData.transform(np.asarray(path.vertices, float)))
    if not pts:
        return np.zeros((0, 2))
    p = np.concatenate(pts)
    p = p[np.all(np.isfinite(p), axis=1)]
    box = ax.get_window_extent()
    inside = ((p[:, 0] >= box.x0) & (p[:, 0] <= box.x1) & (p[:, 1] >= box.y0)
              & (p[:, 1] <= box.y1))
    return p[inside]


def legend_problems(fig: Figure) -> list[str]:
    """Legends whose box holds data points of some axes."""
    renderer = _draw(fig)
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    out = []
    for legend in legends:
        box = legend.get_window_extent(renderer).shrunk(0.98, 0.98)
        for ax in fig.axes:
            p = _data_points(ax)
            hit = ((p[:, 0] > box.x0) & (p[:, 0] < box.x1) & (p[:, 1] > box.y0)
                   & (p[:, 1] < box.y1))
            if hit.any():
                out.append(f"a legend covers {int(hit.sum())} data points of axes "
                           f"{ax.get_title()!r}")
    return out


def all_problems(fig: Figure) -> list[str]:
    return colour_problems(fig) + unit_problems(fig) + legend_problems(fig)


def test_the_checker_finds_a_bad_figure():
    fig = Figure()
    ax = fig.subplots()
    x = np.linspace(0, 1, 200)
    ax.plot(x, 0 * x + 0.5, color="C0", label="MPC")  # MPC is not C0
    ax.plot(x, x, color=controller_style("PWM").color, label="PWM")
    ax.set_xlabel("time")  # no unit
    ax.legend(loc="center")  # on top of the lines
    problems = all_problems(fig)
    assert any("MPC: colour" in p for p in problems)
    assert any("has no unit" in p for p in problems)
    assert any("no y label" in p for p in problems)
    assert any("legend covers" in p for p in problems)
    good = Figure()
    ax = good.subplots()
    ax.plot(x, x, color=controller_style("MPC").color, label="MPC")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("y [mm]")
    good.legend(loc="upper center")
    good.tight_layout(rect=(0, 0, 1, 0.85))
    assert all_problems(good) == []


def test_styles_are_per_name_and_stable():
    assert controller_style("MPC") == controller_style("MPC")
    assert controller_style("MPC").color != controller_style("MPC-ws").color
    assert controller_style("MPC").ls != controller_style("MPC-ws").ls  # coinciding curves
    assert controller_style("my controller") == controller_style("my controller")
    # the position among the runs does not matter, only the name
    assert (report.controller_colors(["MPC"])["MPC"]
            == report.controller_colors(["PWM", "ST", "MPC"])["MPC"])


# -- every command -----------------------------------------------------------------------------
SCENARIO = """
name = "figures"
description = "tiny run with a fault and a kick"
robot = "planar-3c4t"
dx0 = [0.02, -0.01, 0.03]
t_end = 0.4
Ts = 0.01

[[faults]]
valve = 2
kind = "stuck_closed"
t = 0.1

[[kicks]]
t = 0.2
duration = 0.02
wrench = [5.0, 0.0, 0.0]

[[controllers]]
name = "PWM"
type = "two-stage"
modulation = "pwm"
K_f = [1000.0, 1000.0, 1000.0]
dead_zone = [0.05, 0.05, 0.05]

[[controllers]]
name = "ST"
type = "two-stage"
modulation = "schmitt"
K_f = [1000.0, 1000.0, 1000.0]
dead_zone = [0.05, 0.05, 0.05]

[[controllers]]
name = "MPC"
type = "mpc"
Q = [1.0e7, 4.0e7, 1.0e7]
r = 0.1
N = 8
solver = "bnb"
time_limit = 0.05

[[controllers]]
name = "MPC-ws"
type = "mpc"
Q = [1.0e7, 4.0e7, 1.0e7]
r = 0.1
N = 8
solver = "bnb"
time_limit = 0.05
switch_penalty = 0.5
"""

CAMPAIGN = """
name = "figures-mc"
description = "tiny campaign"
scenario = "figures.toml"
cases = 2
seed = 2
budget = "work"
[sample]
dx0 = { low = [-0.03, -0.03, -0.05], high = [0.03, 0.03, 0.05] }
"""

TUNE = """
name = "figures-tune"
description = "tiny tuning"
scenario = "figures.toml"
cases = 1
seed = 7
budget = "work"
[sample]
dx0 = { low = [-0.03, -0.03, -0.05], high = [0.03, 0.03, 0.05] }
[tune]
controllers = ["PWM", "MPC"]
trials = 3
batch = 3
objectives = ["T_d_worst", "gas_s"]
output = "figures-tuned"
[tune.space.PWM]
K_f = { low = 5.0, high = 2000.0, log = true }
[tune.space.MPC]
r = { low = 0.01, high = 1.0, log = true }
"""


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    pytest.importorskip("pandas")
    pytest.importorskip("optuna")
    d = tmp_path_factory.mktemp("figures")
    (d / "figures.toml").write_text(SCENARIO)
    (d / "mc.toml").write_text(CAMPAIGN)
    (d / "tune.toml").write_text(TUNE)
    collected: dict[str, Figure] = {}
    old = report.FIGURE_HOOK
    report.FIGURE_HOOK = lambda fig, path: collected.__setitem__(path.name, fig)
    try:
        runs = [["simulate", "--t-end", "0.5", "--plot", str(d / "simulate.png"), "--quiet"],
                ["compare", "--scenario", str(d / "figures.toml"), "--plots", str(d / "cmp"),
                 "--zoom", "0.2", "--quiet"],
                ["campaign", str(d / "mc.toml"), "--out", str(d / "mc"), "--executor",
                 "inline", "--quiet"],
                ["tune", str(d / "tune.toml"), "--out", str(d / "tune"), "--executor",
                 "inline", "--quiet"]]
        for argv in runs:
            assert main(argv) == 0, argv
    finally:
        report.FIGURE_HOOK = old
    return collected


EXPECTED = ("simulate.png", "fig4_deviations.png", "fig5_valves.png", "cdf.png",
            "gas_vs_T_d.png", "pareto.png")


@pytest.mark.slow
def test_the_figures_of_every_command(figures):
    """One test over the figures of the four commands, not one per check: with two xdist
    workers a module fixture is built once per worker that runs one of its tests (the four
    commands cost about 8 s each time)."""
    assert set(EXPECTED) <= set(figures)
    problems = {name: all_problems(figures[name]) for name in EXPECTED}
    assert problems == {name: [] for name in EXPECTED}  # colours, units and legends
    _the_mpc_has_one_colour_in_every_figure(figures)
    _faults_kicks_and_commands_are_drawn(figures)


def _the_mpc_has_one_colour_in_every_figure(figures):
    want = to_rgba(controller_style("MPC").color)
    seen = 0
    for fig in figures.values():
        for ax in fig.axes:
            for a in list(ax.lines) + list(ax.collections):
                if (a.get_label() or "").split(" (")[0] == "MPC":
                    assert np.allclose(_color_of(a)[:3], want[:3])
                    seen += 1
    assert seen >= 3  # deviations, cdf, gas vs damping time at least


def _faults_kicks_and_commands_are_drawn(figures):
    fig4 = figures["fig4_deviations.png"]
    labels = {t.get_text() for legend in fig4.legends for t in legend.get_texts()}
    assert "kick (external push)" in labels
    assert any(lab.startswith("fault: T2 stuck_closed") for lab in labels)
    assert len(fig4.axes) == 6  # whole run and the transient zoom, per axis
    fig5 = figures["fig5_valves.png"]
    labels = {t.get_text() for legend in fig5.legends for t in legend.get_texts()}
    assert any(lab.startswith("command: open") for lab in labels)
    assert any(lab.startswith("physical valve state") for lab in labels)
    assert "commands" not in fig5._suptitle.get_text().split(" and ")[-1]
    titles = [ax.get_title() for ax in fig5.axes if "N_s" in ax.get_title()]
    assert len(titles) == 4 and all(t.endswith("thruster-s") for t in titles)


def test_detector_figure_from_hand_made_tables():
    import pandas as pd

    from cdpr_damping.campaign.plots import detector_figure

    nan = float("nan")
    fa = pd.DataFrame({"status": ["ok"] * 4, "controller": ["PWM", "MPC", "PWM", "MPC"],
                       "fdi_false_alarms": [0, 1, 0, 0], "fdi_armed_s": [600.0] * 4})
    delays = pd.DataFrame({
        "status": ["ok"] * 4, "controller": ["PWM", "PWM", "MPC", "MPC"],
        "fdi_false_alarms": [0] * 4, "fdi_armed_s": [3.0] * 4,
        "fault_kind": ["stuck_closed", "degraded", "stuck_closed", "degraded"],
        "fdi_exercised_delay": [0.1, 0.0, 0.5, nan], "fdi_detect_delay": [0.25, 0.6, nan, 2.0],
        "fdi_identify_delay": [0.3, nan, nan, nan]})
    fig = detector_figure([fa, delays])
    axes = fig.axes
    assert [a.get_title().split(" (")[0] for a in axes[1:]] == ["degraded", "stuck closed"]
    assert all_problems(fig) == []
    # the ECDF of PWM's stuck-closed delay after the exercise steps to 1 at 150 ms
    line = next(ln for ln in axes[2].get_lines() if ln.get_label().startswith("PWM"))
    assert line.get_xdata()[-1] == pytest.approx(150.0) and line.get_ydata()[-1] == 1.0
    # MPC's exercised stuck-closed fault was never found: its curve stays at 0
    mpc = [ln for ln in axes[2].get_lines() if ln.get_label().startswith("MPC")]
    assert mpc and max(mpc[0].get_ydata()) == 0.0
