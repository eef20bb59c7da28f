"""Robot descriptions: platform, cables, thrusters, and their TOML files (paper Sec. 2, Table 1).

A robot file is plain TOML (read with the standard library's :mod:`tomllib`)::

    name = "planar-3c4t"
    kind = "planar"          # "planar" (pose y, z, theta) or "spatial" (x, y, z, phi, theta, psi)
    gravity = 9.81           # m/s^2, along -z

    [platform]
    mass = 3.195             # kg
    inertia = 0.066          # kg m^2 about G (planar: scalar; spatial: [Ixx, Iyy, Izz] or 3x3)

    [cable_defaults]         # optional: values every [[cables]] entry inherits
    k_s = 504.0              # N, specific stiffness (stiffness of cable i is k_s / l2_i)
    f_c = 7.0                # N s/m, cable damping

    [[cables]]
    anchor = [-1.5, 2.0]     # frame anchor A_i, world frame, m
    attachment = [-0.25, -0.05]   # platform attachment B_i, body frame, m
    # free_length = 1.93     # l2_i, m (optional; see [equilibrium])

    [thruster_defaults]
    T_max = 2.0              # N, thrust of an open valve

    [[thrusters]]
    position = [0.25, 0.0]   # body frame, m
    angle_deg = 45           # planar only: force direction, angle from +y
    # direction = [1, 1]     # or a vector (body frame, any length > 0)

    [equilibrium]
    pose = [0.0, 0.0, 0.0]   # x_e: the free lengths are computed so that this pose is static
    # or give every cable a free_length: the static pose is then solved (forward statics),
    # starting from `pose` if given.
    tension_min = 1.0        # N, lower bound of the tension distribution when n_c > n

Every error names the file, the field and the offending value.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

__all__ = [
    "Cable",
    "Platform",
    "Robot",
    "RobotFileError",
    "Thruster",
    "load_robot",
    "robot_from_dict",
    "shipped_robots",
]

Kind = Literal["planar", "spatial"]
#: Number of pose coordinates n and of Cartesian coordinates d for each kind.
DIMENSIONS: dict[str, tuple[int, int]] = {"planar": (3, 2), "spatial": (6, 3)}


class RobotFileError(ValueError):
    """A robot description is invalid; the message names the file, the field and the value."""

    def __init__(self, source: str, field_name: str, problem: str, value: Any = None):
        self.source = source
        self.field = field_name
        self.value = value
        where = f"robot file {source}: field '{field_name}'"
        msg = f"{where}: {problem}"
        if value is not None:
            msg += f" (got {value!r})"
        super().__init__(msg)


@dataclass(frozen=True)
class Platform:
    """Rigid platform: mass m in kg and inertia about G in kg m^2 (body frame)."""

    mass: float
    inertia: np.ndarray  # (3, 3) spatial; (1, 1) planar (about the normal to the plane)


@dataclass(frozen=True)
class Cable:
    """Elastic cable from frame anchor A (world, m) to platform attachment B (body, m).

    Tension (paper eq. 13, never negative): ``tau = k_s / l2 * (l1 - l2) + f_c * dl1/dt``.
    """

    anchor: np.ndarray
    attachment: np.ndarray
    k_s: float  # N
    f_c: float  # N s/m
    free_length: float | None = None  # m


@dataclass(frozen=True)
class Thruster:
    """On-off thruster at ``position`` (body, m) pushing the platform along ``direction``.

    ``direction`` is a unit vector in the body frame: the direction of the force the thruster
    applies to the platform (the paper's ``-u_ai``). ``T_max`` in N is the thrust when open.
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
    source : str
        Where the description came from (file path or ``"<dict>"``).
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
        return len(self.cables)

    @property
    def n_a(self) -> int:
        return len(self.thrusters)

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
        """A copy of this robot with another equilibrium (pose, tensions, free lengths)."""
        from dataclasses import replace

        return replace(self, x_e=np.asarray(x_e, float), tau_e=np.asarray(tau_e, float),
                       l2=np.asarray(l2, float))


# ---------------------------------------------------------------------------------------------
# Loading and validation
# ---------------------------------------------------------------------------------------------

_TOP_KEYS = {"name", "kind", "gravity", "description", "platform", "cable_defaults", "cables",
             "thruster_defaults", "thrusters", "equilibrium"}
_PLATFORM_KEYS = {"mass", "inertia"}
_CABLE_KEYS = {"anchor", "attachment", "k_s", "f_c", "free_length"}
_THRUSTER_KEYS = {"position", "direction", "angle_deg", "T_max"}
_EQ_KEYS = {"pose", "tension_min"}


class _Reader:
    """Typed field access with errors that name the file and the field."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, field_name: str, problem: str, value: Any = None) -> RobotFileError:
        return RobotFileError(self.source, field_name, problem, value)

    def keys(self, table: Any, allowed: set[str], where: str) -> dict[str, Any]:
        if not isinstance(table, dict):
            raise self.fail(where, "must be a table", table)
        for key in table:
            if key not in allowed:
                raise self.fail(f"{where}.{key}" if where else key,
                                f"unknown key; allowed: {', '.join(sorted(allowed))}")
        return table

    def number(self, table: dict, key: str, where: str, *, positive: bool = False,
               nonnegative: bool = False, default: Any = ...) -> float:
        name = f"{where}.{key}" if where else key
        if key not in table:
            if default is ...:
                raise self.fail(name, "is missing")
            return default
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(name, "must be a number", value)
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(name, "must be finite", value)
        if positive and value <= 0:
            raise self.fail(name, "must be positive", value)
        if nonnegative and value < 0:
            raise self.fail(name, "must be non-negative", value)
        return value

    def vector(self, table: dict, key: str, where: str, length: int) -> np.ndarray:
        name = f"{where}.{key}"
        if key not in table:
            raise self.fail(name, "is missing")
        value = table[key]
        ok = isinstance(value, list) and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        if not ok or len(value) != length:
            raise self.fail(name, f"must be a list of {length} numbers", value)
        arr = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise self.fail(name, "must be finite", value)
        return arr


def _inertia(reader: _Reader, platform: dict, kind: str) -> np.ndarray:
    value = platform.get("inertia")
    name = "platform.inertia"
    if value is None:
        raise reader.fail(name, "is missing")
    if kind == "planar":
        izz = reader.number(platform, "inertia", "platform", positive=True)
        return np.array([[izz]])  # about the normal to the plane
    try:
        arr = np.asarray(value, dtype=float) if isinstance(value, list) else None
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape not in {(3,), (3, 3)} or not np.all(np.isfinite(arr)):
        raise reader.fail(name, "must be [Ixx, Iyy, Izz] or a 3x3 matrix of numbers", value)
    inertia = np.diag(arr) if arr.shape == (3,) else arr
    if not np.allclose(inertia, inertia.T) or np.linalg.eigvalsh(inertia).min() <= 0:
        raise reader.fail(name, "must be symmetric positive definite", value)
    return inertia


def robot_from_dict(data: dict[str, Any], source: str = "<dict>") -> Robot:
    """Build a :class:`Robot` from a parsed robot description and solve its equilibrium.

    Raises
    ------
    RobotFileError
        When a field is missing, unknown, of the wrong shape or out of range, or when the
        equilibrium needs a non-positive cable tension or the cable wrench matrix is singular.
    """
    from . import statics  # late import: statics needs Robot

    rd = _Reader(source)
    rd.keys(data, _TOP_KEYS, "")
    kind = data.get("kind", "planar")
    if kind not in DIMENSIONS:
        raise rd.fail("kind", "must be 'planar' or 'spatial'", kind)
    n, d = DIMENSIONS[kind]
    name = data.get("name", Path(source).stem if source != "<dict>" else "robot")
    if not isinstance(name, str) or not name:
        raise rd.fail("name", "must be a non-empty string", name)
    gravity = rd.number(data, "gravity", "", nonnegative=True, default=9.81)

    platform_tbl = rd.keys(data.get("platform", None), _PLATFORM_KEYS, "platform")
    mass = rd.number(platform_tbl, "mass", "platform", positive=True)
    platform = Platform(mass=mass, inertia=_inertia(rd, platform_tbl, kind))

    cdef = rd.keys(data.get("cable_defaults", {}), {"k_s", "f_c"}, "cable_defaults")
    cables_raw = data.get("cables")
    if not isinstance(cables_raw, list) or not cables_raw:
        raise rd.fail("cables", "must be a non-empty array of tables ([[cables]])", cables_raw)
    cables = []
    for i, raw in enumerate(cables_raw):
        where = f"cables[{i}]"
        rd.keys(raw, _CABLE_KEYS, where)
        merged = {**cdef, **raw}
        free = merged.get("free_length")
        cables.append(Cable(
            anchor=rd.vector(merged, "anchor", where, d),
            attachment=rd.vector(merged, "attachment", where, d),
            k_s=rd.number(merged, "k_s", where, positive=True),
            f_c=rd.number(merged, "f_c", where, nonnegative=True, default=0.0),
            free_length=None if free is None else rd.number(merged, "free_length", where,
                                                            positive=True),
        ))
    if len(cables) < n:
        raise rd.fail("cables", f"a {kind} robot needs at least {n} cables", len(cables))

    tdef = rd.keys(data.get("thruster_defaults", {}), {"T_max"}, "thruster_defaults")
    thrusters_raw = data.get("thrusters", [])
    if not isinstance(thrusters_raw, list):
        raise rd.fail("thrusters", "must be an array of tables ([[thrusters]])", thrusters_raw)
    thrusters = []
    for i, raw in enumerate(thrusters_raw):
        where = f"thrusters[{i}]"
        rd.keys(raw, _THRUSTER_KEYS, where)
        merged = {**tdef, **raw}
        if "direction" in merged and "angle_deg" in merged:
            raise rd.fail(f"{where}.direction", "give either 'direction' or 'angle_deg', not both")
        if "angle_deg" in merged:
            if kind != "planar":
                raise rd.fail(f"{where}.angle_deg", "only planar robots accept an angle; "
                              "give a 'direction' vector", merged["angle_deg"])
            ang = math.radians(rd.number(merged, "angle_deg", where))
            direction = np.array([math.cos(ang), math.sin(ang)])
        else:
            direction = rd.vector(merged, "direction", where, d)
        norm = float(np.linalg.norm(direction))
        if norm < 1e-12:
            raise rd.fail(f"{where}.direction", "must have a non-zero length",
                          direction.tolist())
        thrusters.append(Thruster(
            position=rd.vector(merged, "position", where, d),
            direction=direction / norm,
            T_max=rd.number(merged, "T_max", where, positive=True),
        ))

    eq = rd.keys(data.get("equilibrium", {}), _EQ_KEYS, "equilibrium")
    pose = rd.vector(eq, "pose", "equilibrium", n) if "pose" in eq else None
    tension_min = rd.number(eq, "tension_min", "equilibrium", nonnegative=True, default=1.0)
    free = [c.free_length for c in cables]
    if any(f is not None for f in free) and not all(f is not None for f in free):
        raise rd.fail("cables.free_length", "give a free length for every cable or for none",
                      free)
    if pose is None and free[0] is None:
        raise rd.fail("equilibrium.pose",
                      "is missing: give the equilibrium pose or every cable's free_length")
    if pose is not None:
        from .kinematics import rotation_matrix

        R = rotation_matrix(kind, pose)
        for i, c in enumerate(cables):
            if np.linalg.norm(c.anchor - (pose[:d] + R @ c.attachment)) < 1e-9:
                raise rd.fail(f"cables[{i}].anchor", "coincides with the cable's attachment "
                              "point at the equilibrium pose (zero cable length)",
                              c.anchor.tolist())

    arrays = {
        "anchors": np.array([c.anchor for c in cables]),
        "attachments": np.array([c.attachment for c in cables]),
        "k_s": np.array([c.k_s for c in cables]),
        "f_c": np.array([c.f_c for c in cables]),
        "thruster_positions": np.array([t.position for t in thrusters]).reshape(-1, d),
        "thruster_directions": np.array([t.direction for t in thrusters]).reshape(-1, d),
        "T_max": np.array([t.T_max for t in thrusters]),
    }
    for arr in arrays.values():
        arr.setflags(write=False)
    robot = Robot(
        name=name, kind=kind, gravity=gravity, platform=platform, cables=tuple(cables),
        thrusters=tuple(thrusters), x_e=np.zeros(n), tau_e=np.zeros(len(cables)),
        l2=np.zeros(len(cables)), tension_min=tension_min,
        description=str(data.get("description", "")), source=source, arrays=arrays,
    )
    try:
        if free[0] is None:
            return statics.equilibrium_from_pose(robot, pose)
        return statics.equilibrium_from_free_lengths(robot, np.array(free), x_guess=pose)
    except statics.EquilibriumError as exc:
        raise rd.fail("equilibrium", str(exc), None if pose is None else pose.tolist()) from exc


def _robot_dir():
    return resources.files("cdpr_damping") / "data" / "robots"


def shipped_robots() -> list[str]:
    """Names of the robot files shipped with the package."""
    return sorted(p.name.removesuffix(".toml") for p in _robot_dir().iterdir()
                  if p.name.endswith(".toml"))


def load_robot(name_or_path: str | Path) -> Robot:
    """Load a robot by shipped name (e.g. ``"planar-3c4t"``) or by path to a TOML file."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise FileNotFoundError(f"robot file {path} does not exist")
        text, source = path.read_text(), str(path)
    else:
        candidate = _robot_dir() / f"{name_or_path}.toml"
        if not candidate.is_file():
            raise ValueError(f"unknown robot {str(name_or_path)!r}; shipped robots: "
                             f"{', '.join(shipped_robots())}; or give a path to a .toml file")
        text, source = candidate.read_text(), f"{name_or_path}.toml (shipped)"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RobotFileError(source, "<syntax>", str(exc)) from exc
    return robot_from_dict(data, source)
