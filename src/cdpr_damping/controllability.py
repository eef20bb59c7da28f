"""What the thrusters can do: the wrench directions a set of on-off valves can push in.

Thrusters only push (``t_i >= 0``), so a set of valves with wrench columns ``w_i`` (the
columns of ``W_ax``) reaches the cone ``{W t, t >= 0}``. It can push in every direction of
the pose space when that cone is the whole space (*positive spanning*: rank ``n`` and a
strictly positive vector in the null space of ``W``, the condition of the paper's thrust
allocation). Otherwise there is a direction ``d`` with ``w_i . d <= 0`` for every valve: no
combination of thrusts has a positive component along it. :func:`wrench_cone` finds one with
a small linear program (:func:`scipy.optimize.linprog`), so that a missing direction can be
named, e.g. after a valve failed.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import linprog

__all__ = ["WrenchCone", "wrench_cone"]


@dataclass(frozen=True)
class WrenchCone:
    """The wrench cone of a set of thrusters.

    Attributes
    ----------
    rank : int
        Rank of the wrench matrix.
    spans : bool
        True when the valves can push in every direction of the pose space.
    missing : ndarray or None
        A unit direction (generalised force, pose-space coordinates) no combination of the
        valves can push along, when ``spans`` is false.
    """

    rank: int
    spans: bool
    missing: np.ndarray | None

    def describe(self, labels: tuple[str, ...]) -> str:
        """One sentence for a message: what the valves can or cannot do.

        Parameters
        ----------
        labels : tuple of str
            Pose axis names.

        Returns
        -------
        str
        """
        if self.spans:
            return "the valves can push in every direction"
        d = self.missing
        parts = ", ".join(f"{v:+.2f} {a}" for v, a in zip(d, labels, strict=True)
                          if abs(v) >= 0.005)
        return (f"the valves cannot push along ({parts}) (rank {self.rank} of "
                f"{len(labels)}): that direction is uncontrolled")


def wrench_cone(W: np.ndarray, tol: float = 1e-9) -> WrenchCone:
    """The cone of generalised wrenches ``W t``, ``t >= 0``, and a missing direction if any.

    Parameters
    ----------
    W : ndarray, shape (n, k)
        Wrench of each thruster (a column each), e.g. ``W_ax`` restricted to healthy valves.
    tol : float
        Relative tolerance.

    Returns
    -------
    WrenchCone
    """
    W = np.ascontiguousarray(W, dtype=float)
    return _wrench_cone(W.shape, W.tobytes(), float(tol))


@lru_cache(maxsize=256)
def _wrench_cone(shape: tuple[int, ...], data: bytes, tol: float) -> WrenchCone:
    """:func:`wrench_cone` of the matrix with these bytes, kept: checking a campaign file
    builds a scenario per corner of its sampled box, each controller asking again of the
    same few matrices (a linear programme each). The result is read-only."""
    W = np.frombuffer(data, dtype=float).reshape(shape)
    n = W.shape[0]
    if W.shape[1] == 0:
        d = np.zeros(n)
        d[0] = 1.0
        d.setflags(write=False)
        return WrenchCone(0, False, d)
    scale = max(1.0, float(np.abs(W).max()))
    rank = int(np.linalg.matrix_rank(W, tol * scale * max(W.shape)))
    # a direction d != 0 with W' d <= 0: minimise sum_i w_i . d over the box |d| <= 1
    res = linprog(W.sum(axis=1), A_ub=W.T, b_ub=np.zeros(W.shape[1]),
                  bounds=[(-1.0, 1.0)] * n, method="highs")
    d = np.asarray(res.x) if res.status == 0 else np.zeros(n)
    if rank == n and (res.status != 0 or np.linalg.norm(d) < 1e-9 or res.fun > -tol * scale):
        # nothing pushes against the valves' sum: look for an orthogonal blind direction
        return WrenchCone(rank, True, None)
    if np.linalg.norm(d) < 1e-9:
        # rank deficient: any vector orthogonal to every column is missing
        _, _, Vt = np.linalg.svd(W.T)
        d = Vt[-1]
    missing = d / np.linalg.norm(d)
    missing.setflags(write=False)  # shared by every caller of the same matrix
    return WrenchCone(rank, False, missing)
