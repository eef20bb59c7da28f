"""Where a run leaves the validity of its models: warnings stored with the run.

* **slack cables**: a cable's tension reached zero (which cable, when, for how long): the
  straight-cable model holds, but the linear model the controllers use does not;
* **beyond the linear model**: the largest deviation of the run reaches poses where the
  stiffness matrix differs from the one at the rest pose by more than ``STIFFNESS_CHANGE``;
* **missed solver deadlines**: MPC steps whose solve took longer than the time limit.

:func:`run_warnings` returns the messages; :func:`~cdpr_damping.simulate.simulate` stores
them in ``log.meta["warnings"]`` and the reports print them once per run.
"""

from __future__ import annotations

import numpy as np

from .robot import Robot
from .runlog import RunLog

__all__ = ["STIFFNESS_CHANGE", "run_warnings"]

#: Relative change of K_x (spectral norm) from which the linear model is called out of range.
STIFFNESS_CHANGE = 0.2


def run_warnings(log: RunLog, model_robot: Robot, time_limit: float | None = None
                 ) -> list[str]:
    """The validity warnings of a run.

    Parameters
    ----------
    log : RunLog
        The run.
    model_robot : Robot
        The robot the controllers' linear model describes (nominal).
    time_limit : float, optional
        The MPC's solver deadline, s (for the deadline check).

    Returns
    -------
    list of str
    """
    from .statics import stiffness_matrix

    out = []
    dt = log.t[1] - log.t[0] if len(log.t) > 1 else 0.0
    slack = log.tension <= 0.0
    for i in np.flatnonzero(slack.any(axis=0)):
        first = float(log.t[np.argmax(slack[:, i])])
        total = slack[:, i].sum() * dt
        out.append(f"cable {i + 1} went slack at t = {first:.3f} s, for {total:.3f} s in all: "
                   "the linear model the controllers use does not hold then")
    k = int(np.argmax(np.abs(log.dx).max(axis=1))) if len(log.t) else 0
    if len(log.t):
        K0 = stiffness_matrix(model_robot)
        try:
            K1 = stiffness_matrix(model_robot, model_robot.x_e + log.dx[k])
            change = float(np.linalg.norm(K1 - K0, 2) / np.linalg.norm(K0, 2))
        except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - degenerate pose
            change = np.inf
        if change > STIFFNESS_CHANGE:
            dev = ", ".join(f"{a} {1e3 * v:+.1f} {'mrad' if ang else 'mm'}" for a, v, ang in
                            zip(log.labels, log.dx[k], log.angles, strict=False))
            out.append(f"the run reaches ({dev}) at t = {log.t[k]:.3f} s, where the stiffness "
                       f"differs by {100 * change:.0f} % from the rest pose's: beyond the "
                       "linear model's range")
    solve = log.diagnostics.get("solve_time")
    if time_limit and solve is not None:
        late = np.asarray(solve) > 1.2 * time_limit + 1e-4
        if late.any():
            out.append(f"{int(late.sum())} of {len(late)} MPC solves missed the "
                       f"{1e3 * time_limit:g} ms deadline (worst {1e3 * np.nanmax(solve):.2f} ms)")
    status = log.diagnostics.get("status")
    if status is not None and np.any(np.asarray(status) == 3):
        out.append(f"{int(np.sum(np.asarray(status) == 3))} MPC solves failed (the shifted plan "
                   "was applied instead)")
    tank = log.tank
    if tank is not None and tank.empty_at is not None:
        content = tank.used_kg + tank.remaining_kg
        out.append(f"the tank emptied at t = {tank.empty_at:.3f} s: its pressure fell below "
                   f"the empty pressure, the usable {tank.usable_kg * 1e3:.3g} g of its "
                   f"{content * 1e3:.3g} g of gas spent ({tank.used_kg * 1e3:.3g} g used by "
                   "the end of the run); from then on every valve's thrust falls with the "
                   "tank's pressure, and open-valve time no longer counts as gas")
    return out
