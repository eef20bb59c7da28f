"""Draw a planar robot at its equilibrium: anchors, cables, platform, thrusters (a PNG).

Usage: ``python docs/_scripts/robot_figure.py ROBOT OUT.png`` (ROBOT: shipped name or path).
The figure of the reference robot in ``docs/img/`` was made with it.
"""

from __future__ import annotations

import sys

import numpy as np
from matplotlib.figure import Figure

from cdpr_damping import load_robot
from cdpr_damping.kinematics import rotation_matrix


def draw(name: str, path: str) -> None:
    robot = load_robot(name)
    if robot.kind != "planar":
        raise SystemExit("only planar robots are drawn")
    R = rotation_matrix(robot, robot.x_e)
    G = robot.x_e[:2]
    B = G + robot.attachments @ R.T
    fig = Figure(figsize=(11, 4.6))
    axes = fig.subplots(1, 2, gridspec_kw={"width_ratios": [3, 2]})
    for ax, zoom in zip(axes, (False, True), strict=True):
        _panel(robot, R, G, B, ax, zoom)
    fig.suptitle(f"{robot.name} at its equilibrium (red: the force of each thruster on the "
                 "platform)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _panel(robot, R, G, B, ax, zoom: bool) -> None:
    for i, (a, b) in enumerate(zip(robot.anchors, B, strict=True)):
        ax.plot([a[0], b[0]], [a[1], b[1]], color="0.3", lw=1.2)
        ax.plot(*a, marker="s", color="k", ms=6)
        ax.annotate(f"A{i + 1}", a, textcoords="offset points", xytext=(0, 8), ha="center")
        if zoom:
            ax.annotate(f"B{i + 1}", b, textcoords="offset points", fontsize=9,
                        xytext=(-16 if b[0] < 0 else 6, -12 if robot.attachments[i][1] < 0
                                else 4))
        else:
            mid = 0.5 * (a + b)
            ax.annotate(f"cable {i + 1}\n{robot.tau_e[i]:.3f} N", mid, fontsize=8,
                        color="0.3", textcoords="offset points", xytext=(6, 0))
    corners = np.array([[-0.25, -0.05], [0.25, -0.05], [0.25, 0.05], [-0.25, 0.05],
                        [-0.25, -0.05]])
    body = G + corners @ R.T
    ax.fill(body[:, 0], body[:, 1], color="C0", alpha=0.25)
    ax.plot(*G, marker="+", color="k", ms=10)
    ax.annotate("G", G, textcoords="offset points", xytext=(4, 4))
    scale = 0.12 if zoom else 0.18
    for k, (p, u) in enumerate(zip(robot.thruster_positions, robot.thruster_directions,
                                   strict=True)):
        start = G + R @ p
        d = R @ u * scale
        ax.annotate("", start + d, start, arrowprops={"arrowstyle": "->", "color": "C3",
                                                      "lw": 1.5})
        if zoom:
            ax.annotate(f"T{k + 1}", start + 1.3 * d, color="C3", ha="center", va="center",
                        fontsize=9)
    ax.set_aspect("equal")
    ax.set_xlabel("y [m]")
    ax.set_ylabel("z [m] (up)")
    ax.grid(True, alpha=0.3)
    if zoom:
        ax.set_xlim(-0.45, 0.45)
        ax.set_ylim(-0.2, 0.25)
        ax.set_title("the platform (T2 and T3 at (-0.25, 0), T1 and T4 at (0.25, 0))",
                     fontsize=9)


if __name__ == "__main__":
    draw(sys.argv[1], sys.argv[2])
