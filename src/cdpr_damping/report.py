"""Tables, JSON files and figures of the metrics, laid out like the paper's Table 3, Figs. 4-5."""

from __future__ import annotations

import json
import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global state

from cdpr_damping.metrics import Metrics, damping_times, default_tol, gas, switch_counts
from cdpr_damping.runlog import RunLog
from cdpr_damping.solvers import STATUS_CODES

__all__ = ["Style", "axis_labels", "command_intervals", "controller_colors",
           "controller_style", "deviations_figure", "format_table", "plot_deviations",
           "plot_valves", "run_events", "save_figure", "to_json", "valves_figure",
           "zoom_window"]

OPEN_LOOP = "open-loop"
#: What the columns of :func:`format_table` mean, printed under it.
TABLE_LEGEND = ("N_s: valve switches (all valves); T_d: time after which the axis stays within "
                "its settling band\n(default 1 mm / 5 mrad); gas: open-valve time summed over "
                "the valves (thruster-seconds) and the impulse\nT_max x that; RMS improvement: "
                "100 (1 - RMS(closed loop) / RMS(open loop)) per axis, '-' where\nundefined "
                "(the open loop's RMS below a tenth of the settling band: nothing to damp).")
JSON_FORMAT = "cdpr-damping-metrics-1"


def axis_labels(n: int) -> list[str]:
    """Names of the pose axes of a pose with n coordinates.

    Parameters
    ----------
    n : int
        Pose dimension.

    Returns
    -------
    list of str
        ``["y", "z", "theta"]`` for n = 3, ``["x", "y", "z", "phi", "theta", "psi"]`` for
        n = 6, else ``["q1", ...]``. (Run logs carry their robot's labels; this is the
        fallback.)
    """
    if n == 3:
        return ["y", "z", "theta"]
    if n == 6:
        return ["x", "y", "z", "phi", "theta", "psi"]
    return [f"q{j + 1}" for j in range(n)]


@dataclass(frozen=True)
class Style:
    """How one controller is drawn in every figure.

    Attributes
    ----------
    color : str
        Matplotlib colour.
    marker : str
        Marker of its points.
    ls : str or tuple
        Line style (a dash pattern for a controller whose curves tend to coincide with
        another's, e.g. MPC-ws on top of MPC).
    lw : float
        Line width, points.
    """

    color: str
    marker: str
    ls: Any = "-"
    lw: float = 1.4


#: The styles of the controller names the shipped scenarios use: one colour and marker per
#: name in every figure of every command (the MPC is red everywhere).
NAMED_STYLES: dict[str, Style] = {
    OPEN_LOOP: Style("0.45", "x", (0, (4, 2)), 1.2),
    "PWM": Style("C0", "o"),
    "ST": Style("C1", "s"),
    "MPC": Style("C3", "^"),
    "MPC-ws": Style("C2", "v", (0, (5, 1.5)), 1.6),
    "MPC-ot": Style("C4", "D", (0, (3, 1, 1, 1)), 1.6),
    # the fair fight's other families (real-robot-tune): colours apart from the five above
    "PWPF": Style("C9", "P"),
    "remainder": Style("C5", "<"),
    "cMPC-SD": Style("C6", "h"),
    "cMPC-PWPF": Style("C8", "X"),
}
#: Colours, markers and dashes of other names, picked by a hash of the name (the same name
#: gets the same style in every figure and every run).
SPARE_COLORS = ("C5", "C6", "C8", "C9", "#1b5e20", "#6a1b9a", "#00838f", "#b8860b")
SPARE_MARKERS = ("P", "*", "h", "<", ">", "p", "X", "d")
SPARE_DASHES: tuple[Any, ...] = ("-", (0, (6, 2)), (0, (3, 1, 1, 1)), (0, (1, 1)))


def controller_style(name: str) -> Style:
    """The style of a controller name (the same in every figure).

    Parameters
    ----------
    name : str
        Controller name.

    Returns
    -------
    Style
    """
    if name in NAMED_STYLES:
        return NAMED_STYLES[name]
    h = zlib.crc32(name.encode())
    return Style(SPARE_COLORS[h % len(SPARE_COLORS)],
                 SPARE_MARKERS[(h // 7) % len(SPARE_MARKERS)],
                 SPARE_DASHES[(h // 49) % len(SPARE_DASHES)])


def controller_colors(runs: Sequence[RunLog | str]) -> dict[str, str]:
    """One colour per controller name, the same in every figure (:func:`controller_style`).

    Parameters
    ----------
    runs : sequence of RunLog or str
        The runs (or their controller names).

    Returns
    -------
    dict of str to str
        Controller name -> matplotlib colour.
    """
    names = [run if isinstance(run, str) else run.controller for run in runs]
    return {name: controller_style(name).color for name in names}


def save_figure(fig: Figure, path: str | Path, dpi: int = 130, layout: bool = True) -> Path:
    """Write ``fig`` to ``path`` (PNG; parent directories made). Every figure goes through here.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : str or Path
    dpi : int
        Resolution, dots per inch.
    layout : bool
        Apply ``tight_layout`` first.

    Returns
    -------
    Path
    """
    if layout:
        fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FIGURE_HOOK(fig, path)
    fig.savefig(path, dpi=dpi)
    return path


def _no_hook(fig: Figure, path: Path) -> None:
    return None


#: Called with every figure before it is written (tests collect the figures through it).
FIGURE_HOOK = _no_hook


def _fmt_td(value: float, T: float) -> str:
    return f"{value:.3f}" if math.isfinite(value) else f"> {T:.3f}"


def _fmt_pct(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.1f}"


def _layout(groups: list[tuple[str, int]] | None, header: list[str], rows: list[list[str]]) -> str:
    """Columns right-aligned (names left-aligned) under an optional row of group labels.

    ``groups`` lists ``(label, span)`` pairs covering the columns; a label is centred over its
    span.
    """
    table = [header] + rows
    widths = [max(len(r[c]) for r in table) for c in range(len(header))]
    if groups:  # widen the columns of a span whose label does not fit, evenly
        start = 0
        for label, span in groups:
            room = sum(widths[start : start + span]) + 2 * (span - 1)
            extra = max(0, len(label) - room)
            for c in range(span):
                widths[start + c] += extra // span + (1 if c < extra % span else 0)
            start += span
    lines = []
    if groups:
        start, cells = 0, []
        for label, span in groups:
            cells.append(label.center(sum(widths[start : start + span]) + 2 * (span - 1)))
            start += span
        lines.append("  ".join(cells).rstrip())
    for i, r in enumerate(table):
        cells = [r[0].ljust(widths[0])] + [r[c].rjust(widths[c]) for c in range(1, len(r))]
        lines.append("  ".join(cells).rstrip())
        if i == 0:
            lines.append("-" * (sum(widths) + 2 * (len(widths) - 1)))
    return "\n".join(lines)


def format_table(metrics: Sequence[Metrics], T: float) -> str:
    """Text table like the paper's Table 3, one row per controller.

    Columns: ``N_s`` (valve switches) | ``T_d`` [s] per axis ("> T" if never settled) | gas
    in thruster-seconds (open-valve time summed over valves) and the impulse in N s | RMS
    improvement against the open loop per axis in % ("-" for the open loop). A solver block
    (median / max solve time in ms, share of steps certified optimal) follows when any run has
    solver statistics.

    Parameters
    ----------
    metrics : sequence of Metrics
        One per row.
    T : float
        Run duration, s.

    Returns
    -------
    str
    """
    if not metrics:
        return "(no runs)"
    axes = list(metrics[0].labels) or axis_labels(len(metrics[0].T_d))
    n = len(axes)
    groups = [("", 1), ("", 1), ("damping time T_d [s]", n), ("gas", 2),
              ("RMS improvement [%]", n)]
    header = ["controller", "N_s"] + axes + ["[thr-s]", "[N s]"] + axes
    rows = []
    for m in metrics:
        imp = [None] * n if m.improvement is None else list(m.improvement)
        rows.append(
            [m.controller, str(m.N_s)]
            + [_fmt_td(v, T) for v in m.T_d]
            + [f"{m.gas_s:.3f}", f"{m.gas_Ns:.3f}"]
            + [_fmt_pct(v) for v in imp]
        )
    text = _layout(groups, header, rows) + "\n" + TABLE_LEGEND
    costed = [m for m in metrics if m.cost is not None]
    if costed:
        c_rows = [[m.controller, f"{m.cost:.1f}"] for m in costed]
        text += ("\n\nClosed-loop cost J_cl under the MPC weights (eq. 32 summed over the run; "
                 "lower is better)\n"
                 + _layout([("", 2)], ["controller", "J_cl"], c_rows))
    estimated = [m for m in metrics if m.estimation and m.controller != OPEN_LOOP]
    if estimated and any(m.estimation["frames"] for m in estimated):
        n = len(axes)
        e_header = (["controller"] + [f"{a}" for a in axes] + [f"d{a}/dt" for a in axes]
                    + ["frames", "rejected"])
        e_rows = []
        for m in estimated:
            e = m.estimation
            e_rows.append([m.controller] + [f"{1e3 * v:.3f}" for v in e["rms"]]
                          + [str(e["frames"]), str(e["rejected"])])
        text += ("\n\nState the controller acted on: RMS error against the truth (from the real "
                 "rest pose), mm or mrad, and mm/s or mrad/s\n"
                 + _layout([("", 1), ("pose", n), ("rates", n), ("sensor frames", 2)],
                           e_header, e_rows))
    efforts = [m for m in metrics if m.effort and m.controller != OPEN_LOOP]
    if efforts:
        def num(v: float | None, f: str) -> str:
            return "-" if v is None or not math.isfinite(v) else format(v, f)

        d_rows = []
        for m in efforts:
            e = m.effort
            d_rows.append([m.controller, _fmt_td(e.T_d_worst, T), num(e.damping_gas_s, ".3f"),
                           str(e.damping_switches), num(e.hold_gas_rate, ".3f"),
                           num(e.hold_switch_rate, ".1f"), num(e.hold_cycles_per_hour, ".3g"),
                           num(e.hold_minutes, ".1f"), num(e.disturbances_per_tank, ".1f")])
        text += ("\n\nDamping (until settled) versus holding (after), T_d worst axis from the "
                 f"disturbance at {efforts[0].effort.t_disturbance:g} s\n"
                 + _layout([("", 1), ("damping", 3), ("holding", 3), ("tank", 2)],
                           ["controller", "T_d [s]", "gas [thr-s]", "switches",
                            "gas [thr-s/s]", "switches/s", "cycles/h", "hold [min]",
                            "per tank"], d_rows))
    tanked = [m for m in metrics if m.tank]
    if tanked:
        t_rows = [[m.controller, f"{1e3 * m.tank['used_kg']:.2f}",
                   f"{1e3 * m.tank['remaining_kg']:.1f}",
                   f"{m.tank['rejections_per_tank']:.1f}"] for m in tanked]
        text += "\n\nCold-gas tank\n" + _layout(
            [("", 4)], ["controller", "gas used [g]", "left [g]", "rejections per tank"],
            t_rows)
    faulted = [m for m in metrics if m.faults and (m.faults["faults"] or m.faults["false"])]
    if faulted:
        f_rows = []
        for m in faulted:
            for f in m.faults["faults"]:
                after = f["detected_after"]
                f_rows.append([m.controller, f"T{f['valve']} {f['kind']} at {f['t']:g} s",
                               "not found" if after is None else f"{1e3 * after:.0f} ms",
                               f["declared_kind"] or "-"])
            for d in m.faults["false"]:
                f_rows.append([m.controller, "none", f"T{d['valve']} at {d['t']:.3f} s",
                               d["kind"] + " (false)"])
        text += "\n\nValve faults: injected, time to detection and isolation\n" + _layout(
            None, ["controller", "fault", "detected after", "declared"], f_rows)
    warned = [m for m in metrics if m.warnings]
    if warned:
        text += "\n\nWarnings (where a run left its models' validity)"
        for m in warned:
            for w in m.warnings:
                text += f"\n  {m.controller}: {w}"
    solved = [m for m in metrics if m.solver]
    if solved:
        s_header = ["controller", "solves", "median [ms]", "max [ms]", "median [ms]",
                    "p99 [ms]", "certified optimal [%]", "failed"]
        s_rows = []
        for m in solved:
            s = m.solver or {}
            keys = ("solve_time_median", "solve_time_max", "cpu_time_median", "cpu_time_p99")
            ms = [f"{1e3 * s[k]:.2f}" if k in s else "-" for k in keys]
            share = f"{100 * s['share_optimal']:.1f}" if "share_optimal" in s else "-"
            s_rows.append([m.controller, str(s.get("n_solves", "-"))] + ms + [share]
                          + [str(s.get("n_errors", "-"))])
        text += ("\n\nSolver statistics (per controller step; CPU: what the budget cost on this "
                 "machine, see cdpr-damping calibrate)\n" + _layout(
                     [("", 2), ("wall time", 2), ("CPU time", 2), ("", 2)], s_header, s_rows))
    return text


def to_json(
    metrics: Sequence[Metrics], path: str | Path, extra: dict[str, Any] | None = None
) -> Path:
    """Write the metrics to ``path`` as strict JSON (conventions: :meth:`Metrics.to_dict`).

    The file holds ``{"format", "conventions", "metrics": [...], "extra"}``.

    Parameters
    ----------
    metrics : sequence of Metrics
        One per row.
    path : str or Path
        The ``.json`` file (parent directories are made).
    extra : dict, optional
        JSON-serialisable context (scenario, command line, ...).

    Returns
    -------
    Path
        The path written.
    """
    path = Path(path)
    doc = {
        "format": JSON_FORMAT,
        "conventions": {
            "units": "T_d and T in s, gas_s in thruster-seconds, gas_Ns in N s, improvement in %, "
            "solve times in s, share_optimal in 0..1, tol in m and rad",
            "T_d": "null where the axis never settles (T_d_settled false): report as '> T'",
            "improvement": "null for the open-loop reference itself",
            "status_codes": dict(STATUS_CODES),
        },
        "metrics": [m.to_dict() for m in metrics],
        "extra": extra,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return path


#: An event drawn on the time axes: ``(start s, end s, label)`` (end = start for an instant).
Event = tuple[float, float, str]


def run_events(logs: Sequence[RunLog]) -> list[Event]:
    """The faults and kicks the logs record (``fdi.faults``, ``meta["kicks"]``), once each.

    Parameters
    ----------
    logs : sequence of RunLog

    Returns
    -------
    list of Event
        Faults as instants labelled ``"T1 stuck_open"``, kicks as ``(t, t + duration,
        "kick")``, sorted by time.
    """
    events: set[Event] = set()
    for log in logs:
        faults = ([f.to_dict() for f in log.fdi.faults] if log.fdi is not None
                  else log.meta.get("faults", ()) or ())
        for f in faults:
            events.add((float(f["t"]), float(f["t"]), f"T{f['valve']} {f['kind']}"))
        for k in log.meta.get("kicks", ()) or ():
            events.add((float(k["t"]), float(k["t"]) + float(k.get("duration", 0.0)), "kick"))
    return sorted(events)


def _mark_events(ax: Any, events: Sequence[Event], legend: bool) -> None:
    """Faults as red dashed lines, kicks as purple spans, labelled once (for the legend)."""
    seen: set[str] = set()
    for t0, t1, label in events:
        kind = "kick" if label == "kick" else "fault"
        text = ("kick (external push)" if kind == "kick" else f"fault: {label}")
        show = legend and text not in seen
        seen.add(text)
        if t1 > t0:
            ax.axvspan(t0, t1, color="purple", alpha=0.25, lw=0, zorder=0.5,
                       label=text if show else None)
        ax.axvline(t0, color="purple" if kind == "kick" else "crimson", lw=1.0,
                   ls=(0, (1, 1)) if kind == "kick" else (0, (6, 2)), zorder=0.6,
                   label=text if show and t1 <= t0 else None)


def zoom_window(logs: Sequence[RunLog], tol: np.ndarray, share: float = 0.25) -> float | None:
    """End of the transient zoom, s: 1.5 x the median of the closed loops' finite damping
    times (over every controller and axis), within 5 % and ``share`` of the run.

    Parameters
    ----------
    logs : sequence of RunLog
    tol : ndarray
        Settling bands per axis, m and rad.
    share : float
        Longest zoom, as a share of the run.

    Returns
    -------
    float or None
        ``None`` when no closed loop settled on any axis.
    """
    t_end = max(log.t_end for log in logs)
    settled = [float(v) for log in logs if log.controller != OPEN_LOOP
               for v in damping_times(log.t, log.dx, tol) if math.isfinite(v) and v > 0]
    if not settled:  # no closed loop settled (or none at all): nothing to zoom on
        return None
    window = 1.5 * float(np.median(settled))
    return float(min(max(window, 0.05 * t_end, 5 * logs[0].Ts), share * t_end))


def _axis_symbol(name: str) -> str:
    return "\\" + name if name in ("theta", "phi", "psi") else name


def deviations_figure(
    logs: Sequence[RunLog],
    tol: Sequence[float] | None = None,
    title: str = "Deviation from the equilibrium pose",
    events: Sequence[Event] | None = None,
    zoom: float | str | None = "auto",
) -> Figure:
    """The figure of :func:`plot_deviations` (not written).

    Parameters
    ----------
    logs : sequence of RunLog
        The runs, see :func:`plot_deviations`.
    tol : sequence of float, optional
        Settling bands per axis, m and rad.
    title : str
        Figure title.
    events : sequence of (float, float, str), optional
        Faults and kicks to mark.
    zoom : float, "auto" or None
        End of the transient zoom, s.

    Returns
    -------
    matplotlib.figure.Figure
    """
    n = logs[0].dx.shape[1]
    angle = list(logs[0].angles)
    names = list(logs[0].labels)
    tol_arr = (np.asarray(default_tol(angle)) if tol is None
               else np.broadcast_to(np.asarray(tol, float), (n,)))
    events = run_events(logs) if events is None else list(events)
    window = zoom_window(logs, tol_arr) if zoom == "auto" else zoom
    t_end = max(log.t_end for log in logs)
    zoomed = window is not None and 0 < float(window) < t_end
    ncol = 2 if zoomed else 1
    fig = Figure(figsize=(11.5 if zoomed else 9, 2.1 * n + 1.3))
    grid = fig.subplots(n, ncol, sharex="col", squeeze=False,
                        gridspec_kw={"width_ratios": [2.2, 1]} if zoomed else None)
    panels = [(grid[:, 0], t_end)] + ([(grid[:, 1], float(window))] if zoomed else [])
    drawn_td = False
    closed = [log.controller for log in logs if log.controller != OPEN_LOOP]
    for i, log in enumerate(logs):
        st = controller_style(log.controller)
        t_d = damping_times(log.t, log.dx, tol_arr) if log.controller != OPEN_LOOP else None
        for col, (axes, t_max) in enumerate(panels):
            keep = log.t <= t_max + 1e-12
            for j, ax in enumerate(axes):
                ax.plot(log.t[keep], 1e3 * log.dx[keep, j], color=st.color, ls=st.ls,
                        lw=st.lw, zorder=1 if log.controller == OPEN_LOOP else 3 + i,
                        label=log.controller if (j == 0 and col == 0) else None)
                if t_d is not None and math.isfinite(t_d[j]) and 0 < t_d[j] <= t_max:
                    drawn_td = True
                    ax.axvline(t_d[j], color=st.color, ls=":", lw=1.0, zorder=2)
                    # a marker per controller at its T_d, stacked so that equal ones both show
                    k = closed.index(log.controller)
                    ax.plot([t_d[j]], [1.0 - 0.07 * (k + 1)], marker=st.marker, ms=5,
                            color=st.color, transform=ax.get_xaxis_transform(), zorder=6,
                            clip_on=False, ls="none")
    for col, (axes, t_max) in enumerate(panels):
        for j, ax in enumerate(axes):
            unit = "mrad" if angle[j] else "mm"
            ax.set_ylabel(f"$\\Delta {_axis_symbol(names[j])}$ [{unit}]")
            if np.isfinite(tol_arr[j]):
                band = 1e3 * tol_arr[j]
                ax.axhspan(-band, band, color="gold", alpha=0.3, lw=0, zorder=0,
                           label="settling band" if (j == 0 and col == 0) else None)
                if col == len(panels) - 1:
                    ax.text(1.005, 0.0, f"±{band:g} {unit}", transform=ax.get_yaxis_transform(),
                            fontsize=8, color="darkgoldenrod", va="center")
            ax.axhline(0.0, color="k", lw=0.5, zorder=0)
            ax.grid(True, alpha=0.3)
            _mark_events(ax, [e for e in events if e[0] <= t_max],
                         legend=(j == 0 and col == 0))
            ax.set_xlim(0.0, t_max)
        axes[-1].set_xlabel("time [s]")
        if zoomed:
            axes[0].set_title("transient (zoom)" if col == 1 else "whole run", fontsize=9)
    handles, labels = panels[0][0][0].get_legend_handles_labels()
    ncols = min(len(labels), 6)  # wrap long legends onto more rows instead of off the page
    rows = -(-len(labels) // ncols)
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.96), fontsize=9,
               ncol=ncols, frameon=False)
    note = " (dotted and markers: damping time $T_d$)" if drawn_td else ""
    fig.suptitle(f"{title}{note}")
    fig.tight_layout(rect=(0, 0, 1, 1.0 - 0.035 * rows))
    return fig


def plot_deviations(
    logs: Sequence[RunLog],
    path: str | Path,
    tol: Sequence[float] | None = None,
    title: str = "Deviation from the equilibrium pose",
    events: Sequence[Event] | None = None,
    zoom: float | str | None = "auto",
) -> Path:
    """Figure like the paper's Fig. 4: one subplot per axis of ``dx`` against time.

    Positions in mm, angles in mrad; one line per log in its controller's style
    (:func:`controller_style`: the same colour, marker and dashes in every figure), the
    settling bands shaded, each controller's ``T_d`` marked by a dotted vertical line and a
    marker (stacked, so that equal damping times all show), faults and kicks marked. By
    default a left column zooms on the transient (:func:`zoom_window`).

    Parameters
    ----------
    logs : sequence of RunLog
        The runs (same robot), one line each.
    path : str or Path
        The PNG file (parent directories are made).
    tol : sequence of float, optional
        Settling bands per axis, m and rad (default 1 mm and 5 mrad).
    title : str
        Figure title.
    events : sequence of (float, float, str), optional
        Faults and kicks to mark, ``(start s, end s, label)`` (default: those the logs
        record, :func:`run_events`).
    zoom : float, "auto" or None
        End of the transient zoom, s; ``"auto"`` (default): :func:`zoom_window`; ``None``:
        the whole run only.

    Returns
    -------
    Path
        The path written.
    """
    fig = deviations_figure(logs, tol, title, events, zoom)
    return save_figure(fig, path, dpi=130, layout=False)


def _open_intervals(times: np.ndarray, states: np.ndarray) -> list[tuple[float, float]]:
    """``(start, width)`` of the open spans of one valve's piecewise-constant state."""
    if states.size == 0:
        return []
    u = np.concatenate([[0], (states > 0).astype(int), [0]])
    edges = np.flatnonzero(np.diff(u))
    starts, ends = edges[::2], edges[1::2]
    return [(float(times[a]), float(times[b] - times[a])) for a, b in zip(starts, ends,
                                                                             strict=True)]


def command_intervals(log: RunLog, k: int) -> list[tuple[float, float]]:
    """``(start, width)`` of the spans in which the controller commanded valve k open.

    Parameters
    ----------
    log : RunLog
    k : int
        Valve index (0-based).

    Returns
    -------
    list of (float, float)
        Open spans of the command (merged where they touch), s.
    """
    return [(lo, hi - lo) for lo, hi in log.command_spans(k)]


def valves_figure(logs: Sequence[RunLog], events: Sequence[Event] | None = None,
                  zoom: float | str | None = "auto") -> Figure:
    """The figure of :func:`plot_valves` (not written).

    Parameters
    ----------
    logs : sequence of RunLog
        The runs, see :func:`plot_valves`.
    events : sequence of (float, float, str), optional
        Faults and kicks to mark.
    zoom : float, "auto" or None
        End of the transient zoom, s (``"auto"``: at most 30 periods).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.patches import Patch

    runs = [log for log in logs if log.controller != OPEN_LOOP] or list(logs)
    events = run_events(logs) if events is None else list(events)
    n_axes = logs[0].dx.shape[1]
    tol = np.asarray(default_tol(logs[0].angles)) if len(logs[0].angles) == n_axes else None
    window: float | str | None = zoom
    if zoom == "auto":  # the transient, at most 30 periods: dense PWM readable
        window = zoom_window(logs, tol) if tol is not None else None
        window = None if window is None else min(window, 30 * runs[0].Ts or window)
    t_end = max(log.t_end for log in runs)
    zoomed = window is not None and 0 < float(window) < t_end
    ncol = 2 if zoomed else 1
    fig = Figure(figsize=(11.5 if zoomed else 9, 1.9 * len(runs) + 1.9))
    grid = fig.subplots(len(runs), ncol, sharex="col", squeeze=False,
                        gridspec_kw={"width_ratios": [2.2, 1]} if zoomed else None)
    panels = [(grid[:, 0], t_end)] + ([(grid[:, 1], float(window))] if zoomed else [])
    any_cmd = False
    for r, log in enumerate(runs):
        n_a = log.n_thrusters
        color = controller_style(log.controller).color
        n_sw = switch_counts(log.valve_times, log.valve_states)
        open_s = gas(log.valve_times, log.valve_states)[1]
        for col, (axes, t_max) in enumerate(panels):
            ax = axes[r]
            for k in range(n_a):
                base = 1.5 * (n_a - 1 - k)
                if len(log.valve_states):
                    ax.broken_barh(_open_intervals(np.asarray(log.valve_times, float),
                                                   log.valve_states[:, k]),
                                   (base, 0.7), facecolors=color, edgecolor="none")
                cmd = command_intervals(log, k)
                if cmd:
                    any_cmd = True
                    ax.broken_barh(cmd, (base + 0.8, 0.25), facecolors="0.15",
                                   edgecolor="none")
                if col == len(panels) - 1:
                    note = f"{n_sw[k]} sw, {open_s[k]:.2f} s open"
                    ax.text(1.005, base + 0.5, note, transform=ax.get_yaxis_transform(),
                            fontsize=7, va="center")
            ax.set_yticks([1.5 * (n_a - 1 - k) + 0.5 for k in range(n_a)])
            ax.set_yticklabels([f"T{k + 1}" for k in range(n_a)])
            ax.set_ylim(-0.3, 1.5 * (n_a - 1) + 1.3)
            ax.set_ylabel("valve [open / closed]", fontsize=8)
            ax.set_xlim(0.0, t_max)
            _mark_events(ax, [e for e in events if e[0] <= t_max], legend=False)
            ax.grid(True, axis="x", alpha=0.3)
            title = (f"{log.controller}:  $N_s$ = {n_sw.sum()},  gas = {open_s.sum():.2f} "
                     "thruster-s")
            ax.set_title(title if col == 0 else f"{log.controller} (transient zoom)",
                         fontsize=9 if col else 10)
    for axes, _ in panels:
        axes[-1].set_xlabel("time [s]")
    handles = [Patch(facecolor="0.5", label="physical valve state: open (after delays, "
                                            "minimum pulse, faults), controller's colour")]
    if any_cmd:
        handles.append(Patch(facecolor="0.15", label="command: open (thin dark bar above)"))
    seen = {label for _, _, label in events}
    if any(label == "kick" for label in seen):
        handles.append(Patch(facecolor="purple", alpha=0.4, label="kick (external push)"))
    if any(label != "kick" for label in seen):
        from matplotlib.lines import Line2D

        handles.append(Line2D([], [], color="crimson", ls=(0, (6, 2)), label="fault"))
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.955), fontsize=8,
               ncol=2, frameon=False)
    fig.suptitle("Valve commands and physical valve states")
    rows = -(-len(handles) // 2)
    fig.tight_layout(rect=(0, 0, 0.9, 1.0 - 0.03 * rows))
    return fig


def plot_valves(logs: Sequence[RunLog], path: str | Path, events: Sequence[Event] | None = None,
                zoom: float | str | None = "auto") -> Path:
    """Figure like the paper's Fig. 5: what each controller commanded and what the valves did.

    One panel per controller (open-loop logs are skipped), thrusters T1..T_na offset
    vertically. The physical valve states (``valve_times`` / ``valve_states``: after the
    delays, the minimum pulses and the faults) are filled bars in the controller's colour;
    the commands (``cmd_start``, ``cmd_open``, ``cmd_close``) are thin dark bars just above.
    The panel title gives ``N_s`` and the gas (thruster-seconds), the right margin the switches
    and open time of each thruster; faults and kicks are marked. By default a left column
    zooms on the transient, where dense PWM is readable.

    Parameters
    ----------
    logs : sequence of RunLog
        The runs, one panel each.
    path : str or Path
        The PNG file (parent directories are made).
    events : sequence of (float, float, str), optional
        See :func:`plot_deviations`.
    zoom : float, "auto" or None
        See :func:`plot_deviations`.

    Returns
    -------
    Path
        The path written.
    """
    return save_figure(valves_figure(logs, events, zoom), path, dpi=130, layout=False)
