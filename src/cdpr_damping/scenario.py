"""Scenario files: robot, initial disturbance, duration, Ts, and the controllers to compare.

A scenario is a TOML file (shipped ones in ``data/scenarios``, loaded by name or by path)::

    name = "paper-table3"
    robot = "planar-3c4t"         # shipped robot name, or a path (relative to this file)
    dx0 = [0.030, -0.020, 0.050]  # initial pose deviation from x_e (m, rad)
    xdot0 = [0.0, 0.0, 0.0]       # optional initial rates (m/s, rad/s)
    t_end = 10.0                  # s
    Ts = 0.01                     # controller period, s

    [simulation]                  # optional
    h = 0.001                     # largest RK4 step, s
    valve_time = 0.0              # valve opening/closing time, s (0: ideal valves)

    [[controllers]]
    name = "PWM"
    type = "two-stage"            # "two-stage" or "mpc"
    modulation = "pwm"            # two-stage: "pwm" or "schmitt"
    K_f = [1000.0, 1000.0, 1000.0]
    dead_zone = [0.05, 0.05, 0.05]

    [[controllers]]
    name = "MPC"
    type = "mpc"
    Q = [1e7, 4e7, 1e7]
    r = 0.1
    N = 40
    solver = "bnb"
    time_limit = 0.005            # s per step; 0 or absent in the file means no limit

Errors name the file, the field and the value.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .controllers.base import Controller
from .robot import Robot, RobotFileError, load_robot

__all__ = ["ControllerSpec", "Scenario", "ScenarioFileError", "build_controller",
           "load_scenario", "shipped_scenarios"]


class ScenarioFileError(ValueError):
    """A scenario is invalid; the message names the file, the field and the value."""

    def __init__(self, source: str, field_name: str, problem: str, value: Any = None):
        self.field = field_name
        msg = f"scenario file {source}: field '{field_name}': {problem}"
        if value is not None:
            msg += f" (got {value!r})"
        super().__init__(msg)


#: Accepted keys of each controller type (besides ``name`` and ``type``).
_CONTROLLER_KEYS: dict[str, set[str]] = {
    "two-stage": {"modulation", "K_f", "dead_zone", "on", "off", "allocation",
                  "at_current_pose"},
    "mpc": {"Q", "r", "N", "solver", "time_limit", "switch_penalty", "cable_damping",
            "solver_options", "terminal"},
}


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of a scenario: its name, type and parameters (SI)."""

    name: str
    type: str
    params: dict[str, Any] = field(default_factory=dict)

    def with_params(self, **params: Any) -> ControllerSpec:
        """A copy with some parameters replaced (e.g. another solver)."""
        return replace(self, params={**self.params, **params})


@dataclass(frozen=True)
class Scenario:
    """A reproducible comparison: robot, disturbance, duration, period and controllers."""

    name: str
    robot: Robot
    dx0: np.ndarray
    xdot0: np.ndarray
    t_end: float
    Ts: float
    controllers: tuple[ControllerSpec, ...]
    h: float = 1e-3
    valve_time: float = 0.0
    source: str = "<dict>"

    def simulate(self, controller: Controller | None = None, **overrides: Any):
        """Run ``controller`` (``None``: the open loop) on this scenario's robot, disturbance,
        duration, period and simulation settings; keyword arguments of
        :func:`cdpr_damping.simulate.simulate` override them (e.g. ``dx0``, ``progress``)."""
        from .simulate import simulate

        kwargs: dict[str, Any] = dict(dx0=self.dx0, t_end=self.t_end, Ts=self.Ts,
                                      xdot0=self.xdot0, h=self.h, valve_time=self.valve_time)
        kwargs.update(overrides)
        return simulate(self.robot, controller, **kwargs)

    def controller(self, name: str) -> ControllerSpec:
        for spec in self.controllers:
            if spec.name == name:
                return spec
        raise KeyError(f"scenario {self.name!r} has no controller {name!r}; it has "
                       f"{', '.join(s.name for s in self.controllers)}")


def build_controller(spec: ControllerSpec) -> Controller:
    """Instantiate the controller described by ``spec``."""
    p = dict(spec.params)
    if spec.type == "two-stage":
        from .controllers.two_stage import two_stage_pwm, two_stage_schmitt

        modulation = p.pop("modulation", "pwm")
        if modulation == "pwm":
            p.pop("on", None)
            p.pop("off", None)
            return two_stage_pwm(name=spec.name, **p)
        if modulation == "schmitt":
            return two_stage_schmitt(name=spec.name, **p)
        raise ValueError(f"controller {spec.name!r}: unknown modulation {modulation!r} "
                         "(use 'pwm' or 'schmitt')")
    if spec.type == "mpc":
        from .controllers.mpc import MPCController

        if p.get("time_limit", None) == 0:
            p["time_limit"] = None
        return MPCController(name=spec.name, **p)
    raise ValueError(f"unknown controller type {spec.type!r}; known: "
                     f"{', '.join(_CONTROLLER_KEYS)}")


def _scenario_dir():
    return resources.files("cdpr_damping") / "data" / "scenarios"


def shipped_scenarios() -> list[str]:
    """Names of the scenario files shipped with the package."""
    return sorted(p.name.removesuffix(".toml") for p in _scenario_dir().iterdir()
                  if p.name.endswith(".toml"))


def _vector(source, data, key, n, default=None):
    if key not in data:
        if default is None:
            raise ScenarioFileError(source, key, "is missing")
        return np.asarray(default, dtype=float)
    v = data[key]
    if not isinstance(v, list) or len(v) != n or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in v):
        raise ScenarioFileError(source, key, f"must be a list of {n} numbers", v)
    return np.asarray(v, dtype=float)


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)


def _positive(source, data, key, default=None, where=""):
    v = data.get(key, default)
    name = f"{where}.{key}" if where else key
    if v is None:
        raise ScenarioFileError(source, name, "is missing")
    if not _is_number(v) or not v > 0:
        raise ScenarioFileError(source, name, "must be a positive finite number", v)
    return float(v)


def _check_params(source: str, where: str, ctype: str, p: dict[str, Any], n: int) -> None:
    """Types, ranges and sizes (against the robot's n) of one controller's parameters."""
    def fail(key, problem):
        raise ScenarioFileError(source, f"{where}.{key}", problem, p[key])

    def sized(key, scalar_ok):
        v = p[key]
        if scalar_ok and _is_number(v):
            return
        a = np.asarray(v, dtype=object)
        flat = a.ravel().tolist()
        if not flat or not all(_is_number(x) for x in flat) or a.shape not in ((n,), (n, n)):
            fail(key, f"must be a list of {n} numbers" + (" or one number" if scalar_ok else ""))

    def number(key, minimum, strict):
        v = p[key]
        if not _is_number(v) or (v <= minimum if strict else v < minimum):
            fail(key, f"must be a number {'>' if strict else '>='} {minimum}")

    if ctype == "two-stage":
        for key, scalar_ok in (("K_f", False), ("dead_zone", True)):
            if key in p:
                sized(key, scalar_ok)
        if p.get("modulation", "pwm") not in ("pwm", "schmitt"):
            fail("modulation", "must be 'pwm' or 'schmitt'")
        for key in ("on", "off"):
            if key in p:
                number(key, 0.0, False)
        if p.get("on", 0.3) <= p.get("off", 0.1):
            raise ScenarioFileError(source, f"{where}.on", "must be above 'off'",
                                    p.get("on", 0.3))
    else:
        if "Q" in p:
            sized("Q", False)
        if "r" in p:
            number("r", 0.0, True)
        if "N" in p and (not isinstance(p["N"], int) or isinstance(p["N"], bool) or p["N"] < 1):
            fail("N", "must be a positive integer (steps)")
        if "time_limit" in p:
            number("time_limit", 0.0, False)
        if "switch_penalty" in p:
            number("switch_penalty", 0.0, False)
        if "cable_damping" in p and not isinstance(p["cable_damping"], bool):
            fail("cable_damping", "must be true or false")
        if "solver_options" in p and not isinstance(p["solver_options"], dict):
            fail("solver_options", "must be a table")


def scenario_from_dict(data: dict[str, Any], source: str = "<dict>",
                       base_dir: Path | None = None) -> Scenario:
    """Build a :class:`Scenario` from parsed TOML (robot paths relative to ``base_dir``)."""
    allowed = {"name", "description", "robot", "dx0", "xdot0", "t_end", "Ts", "simulation",
               "controllers"}
    for key in data:
        if key not in allowed:
            raise ScenarioFileError(source, key,
                                    f"unknown key; allowed: {', '.join(sorted(allowed))}")
    robot_ref = data.get("robot")
    if not isinstance(robot_ref, str):
        raise ScenarioFileError(source, "robot", "must be a robot name or a path", robot_ref)
    path = Path(robot_ref)
    if base_dir is not None and path.suffix == ".toml" and not path.is_absolute():
        path = base_dir / path
    try:
        robot = load_robot(path if path.suffix == ".toml" else robot_ref)
    except (RobotFileError, ValueError, FileNotFoundError) as exc:
        raise ScenarioFileError(source, "robot", str(exc), robot_ref) from exc
    n = robot.n
    dx0 = _vector(source, data, "dx0", n)
    xdot0 = _vector(source, data, "xdot0", n, default=np.zeros(n))
    t_end = _positive(source, data, "t_end")
    if abs(t_end / 1e-3 - round(t_end / 1e-3)) > 1e-6:
        raise ScenarioFileError(source, "t_end", "must be a multiple of the 1 ms output step",
                                t_end)
    Ts = _positive(source, data, "Ts")
    if not (np.all(np.isfinite(dx0)) and np.all(np.isfinite(xdot0))):
        raise ScenarioFileError(source, "dx0", "dx0 and xdot0 must be finite", dx0.tolist())
    sim = data.get("simulation", {})
    for key in sim:
        if key not in {"h", "valve_time"}:
            raise ScenarioFileError(source, f"simulation.{key}",
                                    "unknown key; allowed: h, valve_time")
    h = _positive(source, sim, "h", 1e-3, where="simulation")
    valve_time = sim.get("valve_time", 0.0)
    if not _is_number(valve_time) or valve_time < 0:
        raise ScenarioFileError(source, "simulation.valve_time", "must be >= 0", valve_time)
    specs = []
    for i, raw in enumerate(data.get("controllers", [])):
        where = f"controllers[{i}]"
        if not isinstance(raw, dict):
            raise ScenarioFileError(source, where, "must be a table", raw)
        ctype = raw.get("type")
        if ctype not in _CONTROLLER_KEYS:
            raise ScenarioFileError(source, f"{where}.type",
                                    f"must be one of {', '.join(_CONTROLLER_KEYS)}", ctype)
        name = raw.get("name", ctype)
        params = {k: v for k, v in raw.items() if k not in {"name", "type"}}
        for key in params:
            if key not in _CONTROLLER_KEYS[ctype]:
                raise ScenarioFileError(
                    source, f"{where}.{key}",
                    f"unknown key for a {ctype} controller; allowed: "
                    f"{', '.join(sorted(_CONTROLLER_KEYS[ctype]))}")
        _check_params(source, where, ctype, params, n)
        spec = ControllerSpec(str(name), ctype, params)
        try:
            build_controller(spec)  # validate parameters now, not mid-comparison
        except (TypeError, ValueError) as exc:
            raise ScenarioFileError(source, where, str(exc)) from exc
        specs.append(spec)
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ScenarioFileError(source, "controllers", "controller names must be unique", names)
    return Scenario(name=str(data.get("name", Path(source).stem)), robot=robot, dx0=dx0,
                    xdot0=xdot0, t_end=t_end, Ts=Ts, controllers=tuple(specs), h=h,
                    valve_time=float(valve_time), source=source)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by shipped name (e.g. ``"paper-table3"``) or by path to a TOML file."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise FileNotFoundError(f"scenario file {path} does not exist")
        text, source, base = path.read_text(), str(path), path.parent
    else:
        candidate = _scenario_dir() / f"{name_or_path}.toml"
        if not candidate.is_file():
            raise ValueError(f"unknown scenario {str(name_or_path)!r}; shipped scenarios: "
                             f"{', '.join(shipped_scenarios())}; or give a path to a .toml file")
        text, source, base = candidate.read_text(), f"{name_or_path}.toml (shipped)", None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioFileError(source, "<syntax>", str(exc)) from exc
    return scenario_from_dict(data, source, base)
