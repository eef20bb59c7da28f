"""The fault detector's error rates from its two campaigns, as the field reports them.

Reads campaign directories of ``real-robot-fdi-false-alarms`` (fault-free runs: false alarms
per armed hour with the exact Poisson 95 % upper bound) and ``real-robot-fdi-delays`` (one
random fault per run: detection and identification delays per kind and controller, median,
p90 and max, and the share of runs detected and identified), and prints Markdown tables.
Only finished rows count: a campaign run at a reduced size (``--cases``) gives its own
exposure, stated in the table.

Usage: ``python benchmarks/fdi_campaigns.py DIR [DIR ...] [--plot fdi.png]`` (each a
campaign directory; ``--plot`` draws :func:`cdpr_damping.campaign.plots.detector_figure`).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from cdpr_damping.campaign.stats import detector_summary


def _ms(v: float) -> str:
    return "-" if v is None or math.isnan(v) else f"{1000 * v:.0f}"


def _pct(v: float) -> str:
    return "-" if v is None or math.isnan(v) else f"{100 * v:.0f} %"


def read_table(directory: Path):
    """The result table of a campaign directory (Parquet dataset or CSV)."""
    import pandas as pd

    meta = json.loads((directory / "campaign.json").read_text())
    path = directory / meta["results"]
    df = pd.read_parquet(path) if meta["format"] == "parquet" else pd.read_csv(
        path, keep_default_na=False, na_values={"fdi_detect_delay": [""],
                                                "fdi_identify_delay": [""],
                                                "fdi_exercised_delay": [""]})
    return meta, df


def table(directory: Path) -> str:
    meta, df = read_table(directory)
    src = meta["campaign"]
    summary = detector_summary(df)
    lines = [f"### {src['name']} ({len(df)} runs in {directory})", "",
             "| controller | runs | armed time | false alarms | rate /h | 95 % bound /h |",
             "|---|---|---|---|---|---|"]
    for name, s in summary.items():
        lines.append(f"| {name} | {s['runs']} | {s['armed_h'] * 60:.1f} min | "
                     f"{s['false_alarms']} | {s['rate_per_h']:.2f} | {s['bound_per_h']:.1f} |")
    kinds = [(n, k, v) for n, s in summary.items() for k, v in s["kinds"].items()]
    if kinds:
        lines += ["", "Delays from the fault's start (all runs), then from the first instant the "
                  "controller commanded the valve against its fault (exercised runs only: "
                  "before it no detector can see the fault).", "",
                  "| controller | kind | runs | detected | detect median / p90 / max (ms)"
                  " | identified | identify median / p90 / max (ms) | not exercised"
                  " | detect from exercise median / p90 / max (ms) | within 1 s |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for name, kind, v in kinds:
            d, i = v["detect"], v["identify"]
            ex = v.get("detect_exercised")
            lines.append(f"| {name} | {kind} | {v['runs']} | {v['detected']} | "
                         f"{_ms(d['median'])} / {_ms(d['p90'])} / {_ms(d['max'])} | "
                         f"{v['identified']} | {_ms(i['median'])} / {_ms(i['p90'])} / "
                         f"{_ms(i['max'])} | {v.get('unexercised', '-')} | "
                         + (f"{_ms(ex['median'])} / {_ms(ex['p90'])} / {_ms(ex['max'])} | "
                            f"{_pct(v['detected_within'])} |" if ex else "- | - |"))
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", type=Path)
    p.add_argument("--plot", type=Path, help="write the detector figure (PNG) here")
    args = p.parse_args()
    for d in args.dirs:
        print(table(d))
        print()
    if args.plot:
        from cdpr_damping.campaign.plots import detector_figure, save_figure

        fig = detector_figure([read_table(d)[1] for d in args.dirs])
        print("wrote", save_figure(fig, args.plot, dpi=110, layout=False))


if __name__ == "__main__":
    main()
