"""The record of one closed-loop run: :class:`RunLog`.

A run log holds everything the metrics, reports and plots need, and nothing about how the
controller decided. It is saved to and loaded from a single ``.npz`` file without loss.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["RunLog"]


@dataclass
class RunLog:
    """Time histories of one simulated run.

    Attributes
    ----------
    t : ndarray, shape (K,)
        Output times in s, a uniform grid from 0 to the end of the run (both included).
    x : ndarray, shape (K, n)
        Platform pose at ``t`` (m, rad), absolute, in the world frame.
    xdot : ndarray, shape (K, n)
        Pose rates at ``t`` (m/s, rad/s).
    tension : ndarray, shape (K, n_c)
        Cable tensions at ``t`` in N (zero when a cable is slack).
    x_e : ndarray, shape (n,)
        Equilibrium pose (m, rad); ``dx = x - x_e`` is the paper's deviation.
    valve_times : ndarray, shape (M + 1,)
        Breakpoints of the valve commands in s, increasing, from 0 to the end of the run.
    valve_states : ndarray, shape (M, n_a), int8
        Valve command ``u_i`` (0 closed, 1 open) on ``[valve_times[j], valve_times[j+1])``.
        Consecutive rows may be equal (a breakpoint where nothing changed is allowed).
    Ts : float
        Controller sampling period in s.
    controller : str
        Name of the controller that made the run (``"open-loop"`` for none).
    robot : str
        Name of the robot.
    step_t : ndarray, shape (S,)
        Controller sampling instants in s.
    diagnostics : dict of str to ndarray, each shape (S,)
        Per-step controller diagnostics (for the MPC: objective, bound, gap, status code,
        solve time in s, node count), empty for controllers that report none.
    meta : dict
        JSON-serialisable extra information (scenario, solver, options, ...).
    """

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    tension: np.ndarray
    x_e: np.ndarray
    valve_times: np.ndarray
    valve_states: np.ndarray
    Ts: float
    controller: str = "open-loop"
    robot: str = ""
    step_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def dx(self) -> np.ndarray:
        """Deviation from the equilibrium pose, shape (K, n), in m and rad."""
        return self.x - self.x_e

    @property
    def t_end(self) -> float:
        """End time of the run in s."""
        return float(self.t[-1])

    @property
    def n_thrusters(self) -> int:
        return int(self.valve_states.shape[1])

    def valve_at(self, t: np.ndarray | float) -> np.ndarray:
        """Valve commands at time(s) ``t`` (right-continuous), shape (..., n_a)."""
        idx = np.searchsorted(self.valve_times, t, side="right") - 1
        idx = np.clip(idx, 0, len(self.valve_states) - 1)
        return self.valve_states[idx]

    def save(self, path: str | Path) -> Path:
        """Save to ``path`` (``.npz``); returns the path written."""
        path = Path(path)
        arrays = {
            "t": self.t,
            "x": self.x,
            "xdot": self.xdot,
            "tension": self.tension,
            "x_e": self.x_e,
            "valve_times": self.valve_times,
            "valve_states": self.valve_states,
            "step_t": self.step_t,
        }
        for key, value in self.diagnostics.items():
            arrays["diag__" + key] = np.asarray(value)
        header = {
            "Ts": self.Ts,
            "controller": self.controller,
            "robot": self.robot,
            "meta": self.meta,
            "format": "cdpr-damping-runlog-1",
        }
        arrays["header"] = np.array(json.dumps(header))
        with path.open("wb") as fh:
            np.savez_compressed(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> RunLog:
        """Load a run log written by :meth:`save`."""
        with np.load(Path(path), allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            diagnostics = {
                k[len("diag__"):]: data[k] for k in data.files if k.startswith("diag__")
            }
            return cls(
                t=data["t"],
                x=data["x"],
                xdot=data["xdot"],
                tension=data["tension"],
                x_e=data["x_e"],
                valve_times=data["valve_times"],
                valve_states=data["valve_states"],
                Ts=float(header["Ts"]),
                controller=header["controller"],
                robot=header["robot"],
                step_t=data["step_t"],
                diagnostics=diagnostics,
                meta=header["meta"],
            )
