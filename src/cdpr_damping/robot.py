"""The robot data model: platform, cables, thrusters, equilibrium (paper Sec. 2, Table 1).

A :class:`Robot` is built from a robot file by :func:`cdpr_damping.robotfile.load_robot`
(the file format lives there, with its schema); this module only holds the data and knows
nothing of files or of the statics that solve the equilibrium.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

__all__ = ["DIMENSIONS", "POSE_LABELS", "Cable", "Platform", "Robot", "Thruster"]

Kind = Literal["planar", "spatial"]
#: Number of pose coordinates n and of Cartesian coordinates d for each kind.
DIMENSIONS: dict[str, tuple[int, int]] = {"planar": (3, 2), "spatial": (6, 3)}
#: Names of the pose coordinates of each kind (positions first, then angles).
POSE_LABELS: dict[str, tuple[str, ...]] = {
    "planar": ("y", "z", "theta"),
    "spatial": ("x", "y", "z", "phi", "theta", "psi"),
}


@dataclass(frozen=True)
class Platform:
    """Rigid platform (paper Table 1).

    Parameters
    ----------
    mass : float
        Mass m, kg.
    inertia : ndarray, shape (3, 3) spatial or (1, 1) planar
        Inertia about the centre of gravity G in the body frame, kg m^2 (planar: about the
        normal to the plane).
    """

    mass: float
    inertia: np.ndarray  # (3, 3) spatial; (1, 1) planar (about the normal to the plane)


@dataclass(frozen=True)
class Cable:
    """Elastic cable from a frame anchor A to a platform attachment B.

    Tension (paper eq. 13, never negative): ``tau = k_s / l2 * (l1 - l2) + f_c * dl1/dt``.

    Parameters
    ----------
    anchor : ndarray, shape (d,)
        Frame anchor A_i, world frame, m.
    attachment : ndarray, shape (d,)
        Platform attachment B_i, body frame (from G), m.
    k_s : float
        Specific stiffness, N (the cable's stiffness is ``k_s / l2`` in N/m).
    f_c : float
        Damping coefficient, N s/m.
    free_length : float or None
        Free (unstretched) length l2, m; ``None`` when it is solved from the equilibrium pose.
    """

    anchor: np.ndarray
    attachment: np.ndarray
    k_s: float  # N
    f_c: float  # N s/m
    free_length: float | None = None  # m


@dataclass(frozen=True)
class Thruster:
    """On-off thruster at ``position`` pushing the platform along ``direction``.

    Parameters
    ----------
    position : ndarray, shape (d,)
        Position in the body frame (from G), m.
    direction : ndarray, shape (d,)
        Unit vector in the body frame: the direction of the force the thruster applies to
        the platform (the paper's ``-u_ai``).
    T_max : float
        Thrust when the valve is open, N.
    """

    position: np.ndarray
    direction: np.ndarray
    T_max: float


@dataclass(frozen=True)
class Robot:
    """A cable-driven parallel robot with on-board thrusters, at its static equilibrium.

    Built by :func:`load_robot`; the equilibrium fields (``x_e``, ``tau_e``, ``l2``) are solved
    at load time (see :mod:`cdpr_damping.statics`).

    Attributes
    ----------
    name, kind : str
        ``kind`` is ``"planar"`` (pose ``[y, z, theta]``) or ``"spatial"``
        (pose ``[x, y, z, phi, theta, psi]``, XYZ Euler angles).
    gravity : float
        Gravity acceleration in m/s^2 along -z.
    platform : Platform
    cables, thrusters : tuple
    x_e : ndarray, shape (n,)
        Static equilibrium pose (m, rad).
    tau_e : ndarray, shape (n_c,)
        Cable tensions at equilibrium (N), all positive.
    l2 : ndarray, shape (n_c,)
        Cable free lengths (m).
    tension_min : float
        Lower bound of the tension distribution of a redundant robot (n_c > n), N.
    description : str
        Free text from the robot file.
    source : str
        Where the description came from (file path or ``"<dict>"``).
    arrays : dict of str to ndarray
        The stacked, read-only geometry the kernels use (``anchors``, ``attachments``,
        ``k_s``, ``f_c``, ``thruster_positions``, ``thruster_directions``, ``T_max``); read
        them through the properties of the same names.
    """

    name: str
    kind: Kind
    gravity: float
    platform: Platform
    cables: tuple[Cable, ...]
    thrusters: tuple[Thruster, ...]
    x_e: np.ndarray
    tau_e: np.ndarray
    l2: np.ndarray
    tension_min: float = 0.0
    description: str = ""
    source: str = "<dict>"
    arrays: dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    # -- sizes ------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of pose coordinates (3 planar, 6 spatial)."""
        return DIMENSIONS[self.kind][0]

    @property
    def d(self) -> int:
        """Number of Cartesian coordinates (2 planar, 3 spatial)."""
        return DIMENSIONS[self.kind][1]

    @property
    def n_c(self) -> int:
        """Number of cables."""
        return len(self.cables)

    @property
    def n_a(self) -> int:
        """Number of thrusters (valves)."""
        return len(self.thrusters)

    @property
    def pose_labels(self) -> tuple[str, ...]:
        """Names of the pose coordinates: ``("y", "z", "theta")`` planar, six spatial."""
        return POSE_LABELS[self.kind]

    @property
    def angle_axes(self) -> tuple[bool, ...]:
        """Which pose coordinates are angles (rad) rather than positions (m)."""
        return tuple(j >= self.d for j in range(self.n))

    # -- stacked geometry (read-only arrays used by the kernels) -----------------------------
    @property
    def anchors(self) -> np.ndarray:
        """Frame anchors A_i, shape (n_c, d), world frame, m."""
        return self.arrays["anchors"]

    @property
    def attachments(self) -> np.ndarray:
        """Platform attachments B_i, shape (n_c, d), body frame, m."""
        return self.arrays["attachments"]

    @property
    def k_s(self) -> np.ndarray:
        """Specific stiffness of each cable, shape (n_c,), N."""
        return self.arrays["k_s"]

    @property
    def f_c(self) -> np.ndarray:
        """Damping of each cable, shape (n_c,), N s/m."""
        return self.arrays["f_c"]

    @property
    def thruster_positions(self) -> np.ndarray:
        """Thruster positions, shape (n_a, d), body frame, m."""
        return self.arrays["thruster_positions"]

    @property
    def thruster_directions(self) -> np.ndarray:
        """Unit force directions, shape (n_a, d), body frame."""
        return self.arrays["thruster_directions"]

    @property
    def T_max(self) -> np.ndarray:
        """Thrust of each open valve, shape (n_a,), N."""
        return self.arrays["T_max"]

    @property
    def mass(self) -> float:
        """Platform mass in kg."""
        return self.platform.mass

    @property
    def inertia_body(self) -> np.ndarray:
        """Inertia about G in the body frame in kg m^2: (3, 3) spatial, (1, 1) planar."""
        return self.platform.inertia

    @property
    def gravity_vector(self) -> np.ndarray:
        """Gravity acceleration vector in the world frame, shape (d,), m/s^2."""
        g = np.zeros(self.d)
        g[-1] = -self.gravity
        return g

    def with_equilibrium(self, x_e: np.ndarray, tau_e: np.ndarray, l2: np.ndarray) -> Robot:
        """A copy of this robot with another equilibrium (pose, tensions, free lengths).

        Parameters
        ----------
        x_e : ndarray, shape (n,)
            Equilibrium pose (m, rad).
        tau_e : ndarray, shape (n_c,)
            Tensions at the equilibrium (N).
        l2 : ndarray, shape (n_c,)
            Free lengths (m).

        Returns
        -------
        Robot
        """
        return replace(self, x_e=np.asarray(x_e, float), tau_e=np.asarray(tau_e, float),
                       l2=np.asarray(l2, float))
