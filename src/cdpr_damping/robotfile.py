"""Robot files: the TOML format of a :class:`~cdpr_damping.robot.Robot`, loaded and checked.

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
from pathlib import Path
from typing import Any

import numpy as np

from . import settings as chk
from . import statics
from .errors import NO_VALUE, FileError, SettingsError
from .kinematics import rotation_matrix
from .robot import DIMENSIONS, Cable, Platform, Robot, Thruster
from .tomlio import located, read_toml, shipped_names

__all__ = ["RobotFileError", "load_robot", "robot_from_dict", "shipped_robots"]

#: Bounds that no cable robot of this package's kind reaches (a typo, not a design).
MAX_MASS = 1e5  # kg
MAX_SPECIFIC_STIFFNESS = 1e10  # N (a steel rope of 10 cm diameter is ~1e9 N)
MAX_LENGTH = 1e4  # m: every coordinate (anchors, attachments, thrusters, pose, free lengths)
MAX_THRUST = 1e6  # N

_TOP_KEYS = {"name", "kind", "gravity", "description", "platform", "cable_defaults", "cables",
             "thruster_defaults", "thrusters", "equilibrium"}
_PLATFORM_KEYS = {"mass", "inertia"}
_CABLE_KEYS = {"anchor", "attachment", "k_s", "f_c", "free_length"}
_THRUSTER_KEYS = {"position", "direction", "angle_deg", "T_max"}
_EQ_KEYS = {"pose", "tension_min"}


def _coords(value: Any, field: str, size: int) -> np.ndarray:
    """A vector of ``size`` coordinates (m, or rad for a pose's angles), each within
    ``MAX_LENGTH`` of zero."""
    return chk.vector(value, field, size, low=-MAX_LENGTH, high=MAX_LENGTH)


class RobotFileError(FileError):
    """A robot description is invalid; the message names the file, the field and the value.

    See :class:`~cdpr_damping.errors.FileError` for the parameters.
    """

    KIND = "robot"


def _keys(tbl: Any, allowed: set[str], where: str) -> dict[str, Any]:
    return chk.table_of(tbl, allowed, where)


def _required(tbl: dict, key: str, where: str) -> Any:
    if key not in tbl:
        raise SettingsError(f"{where}.{key}" if where else key, "is missing")
    return tbl[key]


def _inertia(platform: dict, kind: str) -> np.ndarray:
    name = "platform.inertia"
    value = _required(platform, "inertia", "platform")
    if kind == "planar":
        return np.array([[chk.number(value, name, low=0.0, low_open=True)]])
    try:
        arr = np.asarray(value, dtype=float) if isinstance(value, list) else None
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape not in {(3,), (3, 3)} or not np.all(np.isfinite(arr)):
        raise SettingsError(name, "must be [Ixx, Iyy, Izz] or a 3x3 matrix of numbers", value)
    inertia = np.diag(arr) if arr.shape == (3,) else arr
    if not np.allclose(inertia, inertia.T) or np.linalg.eigvalsh(inertia).min() <= 0:
        raise SettingsError(name, "must be symmetric positive definite", value)
    return inertia


def _parse(data: dict[str, Any], source: str) -> tuple[Robot, np.ndarray | None, list]:
    """The robot described by ``data`` (equilibrium not solved yet), its pose and free lengths."""
    _keys(data, _TOP_KEYS, "")
    kind = data.get("kind", "planar")
    if not isinstance(kind, str) or kind not in DIMENSIONS:
        raise SettingsError("kind", "must be 'planar' or 'spatial'", kind)
    n, d = DIMENSIONS[kind]
    name = data.get("name", Path(source).stem if source != "<dict>" else "robot")
    if not isinstance(name, str) or not name:
        raise SettingsError("name", "must be a non-empty string", name)
    gravity = chk.number(data.get("gravity", 9.81), "gravity", low=0.0)

    platform_tbl = _keys(data.get("platform", None), _PLATFORM_KEYS, "platform")
    mass = chk.number(_required(platform_tbl, "mass", "platform"), "platform.mass", low=0.0,
                      low_open=True, high=MAX_MASS)
    platform = Platform(mass=mass, inertia=_inertia(platform_tbl, kind))

    cdef = _keys(data.get("cable_defaults", {}), {"k_s", "f_c"}, "cable_defaults")
    cables_raw = data.get("cables")
    if not isinstance(cables_raw, list) or not cables_raw:
        raise SettingsError("cables", "must be a non-empty array of tables ([[cables]])",
                            cables_raw)
    cables = []
    for i, raw in enumerate(cables_raw):
        where = f"cables[{i}]"
        merged = {**cdef, **_keys(raw, _CABLE_KEYS, where)}
        free = merged.get("free_length")
        cables.append(Cable(
            anchor=_coords(_required(merged, "anchor", where), f"{where}.anchor", d),
            attachment=_coords(_required(merged, "attachment", where), f"{where}.attachment",
                               d),
            k_s=chk.number(_required(merged, "k_s", where), f"{where}.k_s", low=0.0,
                           low_open=True, high=MAX_SPECIFIC_STIFFNESS),
            f_c=chk.number(merged.get("f_c", 0.0), f"{where}.f_c", low=0.0),
            free_length=None if free is None else chk.number(free, f"{where}.free_length",
                                                             low=0.0, low_open=True,
                                                             high=MAX_LENGTH),
        ))
    if len(cables) < n:
        raise SettingsError(
            "cables", f"a {kind} robot needs at least {n} cables (one per pose coordinate): "
            "this package models robots whose cable lengths alone fix the pose, and with "
            f"fewer cables than the {n} coordinates of a {kind} pose some motion stretches no "
            "cable (see the manual, 'Your own robot', rules)", len(cables))

    tdef = _keys(data.get("thruster_defaults", {}), {"T_max"}, "thruster_defaults")
    thrusters_raw = data.get("thrusters", [])
    if not isinstance(thrusters_raw, list):
        raise SettingsError("thrusters", "must be an array of tables ([[thrusters]])",
                            thrusters_raw)
    thrusters = []
    for i, raw in enumerate(thrusters_raw):
        where = f"thrusters[{i}]"
        merged = {**tdef, **_keys(raw, _THRUSTER_KEYS, where)}
        if "direction" in merged and "angle_deg" in merged:
            raise SettingsError(f"{where}.direction",
                                "give either 'direction' or 'angle_deg', not both")
        if "angle_deg" in merged:
            if kind != "planar":
                raise SettingsError(f"{where}.angle_deg", "only planar robots accept an "
                                    "angle; give a 'direction' vector", merged["angle_deg"])
            ang = math.radians(chk.number(merged["angle_deg"], f"{where}.angle_deg",
                                          low=-360.0, high=360.0))
            direction = np.array([math.cos(ang), math.sin(ang)])
        else:
            direction = _coords(_required(merged, "direction", where), f"{where}.direction",
                                d)
        norm = float(np.linalg.norm(direction))
        if norm < 1e-12:
            raise SettingsError(f"{where}.direction", "must have a non-zero length",
                                direction.tolist())
        thrusters.append(Thruster(
            position=_coords(_required(merged, "position", where), f"{where}.position", d),
            direction=direction / norm,
            T_max=chk.number(_required(merged, "T_max", where), f"{where}.T_max", low=0.0,
                             low_open=True, high=MAX_THRUST),
        ))

    eq = _keys(data.get("equilibrium", {}), _EQ_KEYS, "equilibrium")
    pose = _coords(eq["pose"], "equilibrium.pose", n) if "pose" in eq else None
    tension_min = chk.number(eq.get("tension_min", 1.0), "equilibrium.tension_min", low=0.0)
    free = [c.free_length for c in cables]
    if any(f is not None for f in free) and not all(f is not None for f in free):
        raise SettingsError("cables.free_length",
                            "give a free length for every cable or for none", free)
    if pose is None and free[0] is None:
        raise SettingsError("equilibrium.pose",
                            "is missing: give the equilibrium pose or every cable's free_length")
    if pose is not None:
        R = rotation_matrix(kind, pose)
        for i, c in enumerate(cables):
            if np.linalg.norm(c.anchor - (pose[:d] + R @ c.attachment)) < 1e-9:
                raise SettingsError(f"cables[{i}].anchor", "coincides with the cable's "
                                    "attachment point at the equilibrium pose (zero cable "
                                    "length)", c.anchor.tolist())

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
    return robot, pose, free


def robot_from_dict(data: dict[str, Any], source: str = "<dict>") -> Robot:
    """Build a :class:`Robot` from a parsed robot description and solve its equilibrium.

    Parameters
    ----------
    data : dict
        The parsed TOML document (schema in the module docstring).
    source : str
        Where it came from, for error messages.

    Returns
    -------
    Robot
        With its equilibrium ``x_e``, ``tau_e`` and ``l2`` solved.

    Raises
    ------
    RobotFileError
        When a field is missing, unknown, of the wrong shape or out of range, or when the
        equilibrium needs a non-positive cable tension or the cable wrench matrix is singular.
    """
    try:
        robot, pose, free = _parse(data, source)
    except SettingsError as err:
        raise RobotFileError(source, err.field, err.problem, err.value) from err
    try:
        if free[0] is None:
            built = statics.equilibrium_from_pose(robot, pose)
        else:
            built = statics.equilibrium_from_free_lengths(robot, np.array(free), x_guess=pose)
    except statics.EquilibriumError as exc:
        raise RobotFileError(source, "equilibrium", str(exc),
                             NO_VALUE if pose is None else pose.tolist()) from exc
    _check_physical(built, source)
    return built


#: A robot is refused when its static equilibrium leaves more than this share of its weight
#: unbalanced (the equations cannot be solved accurately: absurd stiffness or mass).
MAX_RESIDUAL_SHARE = 1e-6
#: Smallest cable tension at equilibrium, as a share of the weight per cable (a cable this
#: slack goes loose at the first disturbance).
MIN_TENSION_SHARE = 1e-3
#: Shortest free length, as a share of the cable length at rest (an elongation of more
#: than 1000 times the free length is no elastic cable).
MIN_FREE_SHARE = 1e-3


def _check_physical(robot: Robot, source: str) -> None:
    """Refuse a robot that is not physically plausible (named field and value)."""
    from .dynamics import gravity_term
    from .kinematics import cable_lengths

    weight = max(float(np.linalg.norm(gravity_term(robot))), 1e-300)
    resid = float(np.abs(statics.equilibrium_residual(robot)).max())
    if not np.isfinite(resid) or resid > MAX_RESIDUAL_SHARE * weight + 1e-9:
        raise RobotFileError(source, "cable_defaults.k_s" if resid > 0 else "platform.mass",
                             f"the static equilibrium cannot be solved accurately: {resid:.3g} "
                             f"N of the robot's {weight:.3g} N weight stay unbalanced "
                             "(stiffness or mass out of any physical range?)",
                             [float(k) for k in robot.k_s])
    l1 = cable_lengths(robot, robot.x_e)
    short = np.flatnonzero(~(robot.l2 > MIN_FREE_SHARE * l1))
    if short.size:
        i = int(short[0])
        raise RobotFileError(source, f"cables[{i}]", f"the free length at rest would be "
                             f"{robot.l2[i]:.3g} m for a cable {l1[i]:.3g} m long: the cable "
                             "stretches more than 1000 times its length (mass or stiffness "
                             "out of range?)", float(robot.l2[i]))
    floor = MIN_TENSION_SHARE * weight / robot.n_c
    slack = np.flatnonzero(robot.tau_e < floor)
    if slack.size:
        i = int(slack[0])
        raise RobotFileError(source, f"cables[{i}]", f"the cable is nearly slack at rest "
                             f"(tension {robot.tau_e[i]:.3g} N, below {floor:.3g} N): the "
                             "first disturbance would slacken it", float(robot.tau_e[i]))


def shipped_robots() -> list[str]:
    """Names of the robot files shipped with the package.

    Returns
    -------
    list of str
    """
    return shipped_names("robots")


def load_robot(name_or_path: str | Path, base_dir: Path | None = None) -> Robot:
    """Load a robot by shipped name (e.g. ``"planar-3c4t"``) or by path to a TOML file.

    Parameters
    ----------
    name_or_path : str or Path
        Shipped name or path.
    base_dir : Path, optional
        Directory a relative path is resolved against (the referring scenario's).

    Returns
    -------
    Robot

    Raises
    ------
    NotFoundError
        Unknown name or missing file.
    RobotFileError
        Invalid description (names the file, the field and the value).
    """
    doc = read_toml(name_or_path, "robots", RobotFileError, base_dir)
    with located(doc.source, RobotFileError):
        return robot_from_dict(doc.data, doc.source)
