"""External disturbances of a run: impulsive kicks on the platform.

A kick is a constant wrench (force in N and moment about G in N m, world frame) applied for
``duration`` seconds from time ``t``: a push, a collision, a gust. The simulator splits its
steps at the kick's start and end, so the kick's impulse is exact.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import settings as chk
from .errors import SettingsError
from .settings import Settings

__all__ = ["Kick", "external_wrench", "next_kick_event"]


@dataclass(frozen=True, eq=False)
class Kick(Settings):
    """An impulsive disturbance (a ``[[kicks]]`` entry of a scenario).

    Parameters
    ----------
    t : float
        Start, s.
    duration : float
        Length, s (> 0).
    wrench : sequence of float
        World-frame force (N) then moment about G (N m): 3 numbers for a planar robot
        ``[F_y, F_z, N_x]``, 6 for a spatial one.
    """

    t: float = 0.0
    duration: float = 0.01
    wrench: Any = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", chk.number(self.t, "t", low=0.0))
        object.__setattr__(self, "duration", chk.number(self.duration, "duration", low=0.0,
                                                        low_open=True))
        object.__setattr__(self, "wrench", chk.vector(self.wrench, "wrench"))

    def check_robot(self, robot: Any) -> None:
        """Refuse a wrench of the wrong size for ``robot``.

        Parameters
        ----------
        robot : Robot

        Raises
        ------
        SettingsError
        """
        if self.wrench.shape != (robot.n,):
            raise SettingsError("wrench", f"must have {robot.n} entries (force, then moment) "
                                f"for robot {robot.name}", self.wrench.tolist())

    @property
    def impulse(self) -> np.ndarray:
        """The kick's impulse, N s and N m s."""
        return self.wrench * self.duration


def external_wrench(kicks: Sequence[Kick], t: float, n: int) -> np.ndarray:
    """Sum of the wrenches of the kicks active on ``[t, t + dt)``.

    Parameters
    ----------
    kicks : sequence of Kick
    t : float
        Time, s.
    n : int
        Pose dimension.

    Returns
    -------
    ndarray, shape (n,)
    """
    out = np.zeros(n)
    for k in kicks:
        if k.t - 1e-12 <= t < k.t + k.duration - 1e-12:
            out += k.wrench
    return out


def next_kick_event(kicks: Sequence[Kick], t: float) -> float:
    """The next start or end of a kick strictly after ``t``, s (``inf`` if none).

    Parameters
    ----------
    kicks : sequence of Kick
    t : float

    Returns
    -------
    float
    """
    times = [e for k in kicks for e in (k.t, k.t + k.duration) if e > t + 1e-12]
    return min(times, default=np.inf)
