"""Argument types of the command line (``argparse`` ``type=``), checked before anything runs.

One definition for :mod:`cdpr_damping.cli` and :mod:`cdpr_damping.campaign.cli`: a bad value
is an ``argparse.ArgumentTypeError``, which argparse prints as one ``error:`` line (exit 2).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = ["finite", "nonnegative", "positive", "positive_int"]


def _float(kind: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
        if kind == "positive" and not v > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
        if kind == "nonnegative" and v < 0:
            raise argparse.ArgumentTypeError(f"must be >= 0 (0: no limit), got {text!r}")
        return v

    parse.__name__ = f"{kind} number"
    return parse


positive = _float("positive")
nonnegative = _float("nonnegative")
finite = _float("finite")


def positive_int(text: str) -> int:
    """An integer >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return v
