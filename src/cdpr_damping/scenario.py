"""Scenario files: robot, initial disturbance, duration, Ts, and the controllers to compare.

A scenario is a TOML file (shipped ones in ``data/scenarios``, loaded by name or by path)::

    name = "paper-table3"
    robot = "planar-3c4t"         # shipped robot name, or a path (relative to this file)
    dx0 = [0.030, -0.020, 0.050]  # initial pose deviation from x_e (m, rad)
    xdot0 = [0.0, 0.0, 0.0]       # optional initial rates (m/s, rad/s)
    t_end = 10.0                  # s
    Ts = 0.01                     # controller period, s

    [simulation]                  # optional: SimulationSettings
    h = 0.001                     # largest RK4 step, s
    compute_delay = 0.0           # s from a sample to its command taking effect

    # the real robot (all optional; defaults: the ideal world)
    [plant]                       # PlantSettings: the robot as built (factors, errors, seed)
    [sensor]                      # SensorSettings: pose noise, rate, latency, bias, IMU, seed
    [estimator]                   # EstimatorSettings: type = "exact" | "kalman", tuning
    [valves]                      # ValveSettings: delays, rise, min_on/off, scatter, seed
    [tank]                        # TankSettings: volume, pressure, regulator, ...
    [[faults]]                    # FaultSettings: valve (1-based), kind, t, factor
    [[kicks]]                     # Kick: t, duration, wrench (force N, moment N m)
    [fdi]                         # FaultDetectionSettings: detect, reconfigure, thresholds

    [[controllers]]               # any number; keys: name, type, and that type's settings
    name = "PWM"
    type = "two-stage"            # "two-stage" (TwoStageSettings) or "mpc" (MPCSettings)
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
    time_limit = 0.005            # s per step; 0 means no limit

The keys of each section are the fields of its settings dataclass (their docstrings give the
units and the rules); errors name the file, the field and the value.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import settings as chk
from .controllers.base import Controller
from .controllers.registry import CONTROLLER_TYPES, ControllerSpec
from .disturbances import Kick
from .errors import NO_VALUE, FileError, NotFoundError, SettingsError
from .estimation import EstimatorSettings, make_estimator
from .fdi import FaultDetectionSettings
from .linear import linearize
from .plant import PlantSettings
from .robot import Robot
from .robotfile import load_robot
from .runlog import RunLog
from .sensing import SensorSettings
from .simulate import SimulationSettings, check_in_run, check_run_combinations, check_run_timing
from .tomlio import located, read_toml, shipped_names
from .valves import FaultSettings, TankSettings, ValveSettings

__all__ = ["ControllerSpec", "Scenario", "ScenarioFileError", "build_controller", "check_in_run",
           "load_scenario", "scenario_from_dict", "shipped_scenarios"]

#: Top-level keys of a scenario file (the sections map onto settings dataclasses).
SCENARIO_KEYS: tuple[str, ...] = ("name", "description", "robot", "dx0", "xdot0", "t_end",
                                  "Ts", "simulation", "controllers", "plant", "sensor",
                                  "estimator", "valves", "tank", "faults", "kicks", "fdi",
                                  "settling_band")
#: The scenario's settings sections: key -> settings class (one table each).
SECTIONS: dict[str, type] = {"simulation": SimulationSettings, "plant": PlantSettings,
                             "sensor": SensorSettings, "estimator": EstimatorSettings,
                             "valves": ValveSettings, "fdi": FaultDetectionSettings}
#: The scenario's arrays of tables: key -> settings class of each entry.
LISTS: dict[str, type] = {"faults": FaultSettings, "kicks": Kick}


class ScenarioFileError(FileError):
    """A scenario file is invalid; the message names the file, the field and the value.

    See :class:`~cdpr_damping.errors.FileError` for the parameters.
    """

    KIND = "scenario"


@dataclass(frozen=True, eq=False)
class Scenario:
    """A reproducible comparison: robot, disturbance, duration, period and controllers.

    Validated when made (also by :meth:`replace`): the sizes against the robot, the timing,
    every controller's settings against the robot, unique controller names.

    Parameters
    ----------
    name : str
        Scenario name.
    robot : Robot
        The robot the controllers are designed for (nominal).
    dx0 : array_like, shape (n,)
        Initial deviation from the equilibrium pose, m and rad.
    xdot0 : array_like, shape (n,), optional
        Initial rates, m/s and rad/s (default zero).
    t_end : float
        Duration of every run, s.
    Ts : float
        Controller period, s.
    controllers : tuple of ControllerSpec
        The controllers compared.
    simulation : SimulationSettings
        Integration, logging and the computation delay.
    plant : PlantSettings
        The robot as built (default: the nominal robot).
    sensor : SensorSettings
        The sensors (default: perfect).
    estimator : EstimatorSettings
        How the controllers' state is obtained (default: exact).
    valves : ValveSettings
        The valves (default: ideal).
    tank : TankSettings or None
        The gas tank (default: none, unlimited supply).
    faults : tuple of FaultSettings
        Valve faults.
    kicks : tuple of Kick
        Impulsive disturbances.
    fdi : FaultDetectionSettings
        Valve fault detection and reconfiguration (default: on).
    settling_band : array_like, shape (n,), optional
        Half-widths of the settling band of the damping time T_d and of the settled
        (holding) part of a run, m and rad (default :func:`~cdpr_damping.metrics.default_tol`:
        the paper's 1 mm and 5 mrad); read by every score of the scenario's runs.
    description : str
        Free text.
    source : str
        Where the scenario came from.
    """

    name: str
    robot: Robot
    dx0: Any
    xdot0: Any = None
    t_end: float = 10.0
    Ts: float = 0.01
    controllers: tuple[ControllerSpec, ...] = ()
    simulation: SimulationSettings = field(default_factory=SimulationSettings)
    plant: PlantSettings = field(default_factory=PlantSettings)
    sensor: SensorSettings = field(default_factory=SensorSettings)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    valves: ValveSettings = field(default_factory=ValveSettings)
    tank: TankSettings | None = None
    faults: tuple[FaultSettings, ...] = ()
    kicks: tuple[Kick, ...] = ()
    fdi: FaultDetectionSettings = field(default_factory=FaultDetectionSettings)
    settling_band: Any = None
    description: str = ""
    source: str = "<dict>"

    def __post_init__(self) -> None:
        n = self.robot.n
        set_ = object.__setattr__
        set_(self, "dx0", chk.vector(self.dx0, "dx0", n))
        set_(self, "xdot0", np.zeros(n) if self.xdot0 is None
             else chk.vector(self.xdot0, "xdot0", n))
        set_(self, "t_end", chk.number(self.t_end, "t_end", low=0.0, low_open=True))
        set_(self, "Ts", chk.number(self.Ts, "Ts", low=0.0, low_open=True))
        if self.settling_band is None:
            from .metrics import default_tol

            set_(self, "settling_band", np.array(default_tol(self.robot.angle_axes)))
        else:
            set_(self, "settling_band", chk.vector(self.settling_band, "settling_band", n,
                                                   low=0.0, low_open=True))
        for key, cls in SECTIONS.items():
            if not isinstance(getattr(self, key), cls):
                raise SettingsError(key, f"must be {cls.__name__}", getattr(self, key))
        if self.tank is not None and not isinstance(self.tank, TankSettings):
            raise SettingsError("tank", "must be TankSettings or None", self.tank)
        check_run_timing(self.t_end, self.Ts, self.simulation, self.valves, self.sensor)
        for key in ("plant", "sensor", "estimator"):
            try:
                getattr(self, key).check_robot(self.robot)
            except SettingsError as err:
                raise err.within(key) from err
        for key, cls in LISTS.items():
            entries = tuple(getattr(self, key))
            for i, entry in enumerate(entries):
                if not isinstance(entry, cls):
                    raise SettingsError(f"{key}[{i}]", f"must be {cls.__name__}", entry)
                if isinstance(entry, FaultSettings) and entry.valve > self.robot.n_a:
                    raise SettingsError(f"{key}[{i}].valve", f"robot {self.robot.name} has "
                                        f"valves T1..T{self.robot.n_a}", entry.valve)
                if isinstance(entry, Kick):
                    try:
                        entry.check_robot(self.robot)
                    except SettingsError as err:
                        raise err.within(f"{key}[{i}]") from err
            set_(self, key, entries)
        specs = tuple(self.controllers)
        for i, spec in enumerate(specs):
            try:
                spec.settings.check_robot(self.robot)
            except SettingsError as err:
                raise err.within(f"controllers[{i}]") from err
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise SettingsError("controllers", "controller names must be unique", names)
        set_(self, "controllers", specs)
        self._check_combinations()

    def _check_combinations(self) -> None:
        """Refuse settings that contradict each other or cannot have an effect (each valid
        alone): the rules of :func:`~cdpr_damping.simulate.check_run_combinations` (one
        definition with :func:`~cdpr_damping.simulate.simulate`), and a Kalman filter whose
        steady gain does not exist for these noises."""
        check_run_combinations(self.t_end, self.Ts, self.valves, self.sensor,
                               self.estimator.type, self.faults, self.kicks,
                               [(f"controllers[{i}].N", getattr(spec.settings, "N", None))
                                for i, spec in enumerate(self.controllers)],
                               [(f"controllers[{i}].input", spec.settings.min_pulse)
                                for i, spec in enumerate(self.controllers)
                                if getattr(spec.settings, "input", None) == "on-time"])
        if self.estimator.type == "kalman":
            # the filter built once (about 2 ms): its steady gain must exist for these noises
            make_estimator(self.estimator, self.sensor, self.robot, linearize(self.robot),
                           self.valves.told(), self.Ts)

    # -- access -----------------------------------------------------------------------------
    def controller(self, name: str) -> ControllerSpec:
        """The controller called ``name`` (exact, else case-insensitive).

        Parameters
        ----------
        name : str
            Controller name.

        Returns
        -------
        ControllerSpec

        Raises
        ------
        NotFoundError
            Listing the scenario's controllers.
        """
        for spec in self.controllers:
            if spec.name == name:
                return spec
        folded = [s for s in self.controllers if s.name.lower() == name.lower()]
        if len(folded) == 1:
            return folded[0]
        raise NotFoundError(f"scenario {self.name!r} has no controller {name!r}; it has: "
                            f"{', '.join(s.name for s in self.controllers) or 'none'}")

    @property
    def cost_weights(self) -> tuple[np.ndarray, float]:
        """``(Q, r)`` of the closed-loop cost J_cl that scores every row: the weights of the
        scenario's first MPC, or the reference weights when it has none.

        Returns
        -------
        tuple
            ``Q`` (n, n) and ``r``.
        """
        from .controllers.mpc import MPCSettings

        mpc = [s for s in self.controllers if s.type == "mpc"]
        settings = mpc[0].settings if mpc else MPCSettings()
        Q = np.asarray(settings.Q)  # type: ignore[attr-defined]
        if Q.shape != (self.robot.n, self.robot.n):
            Q = np.eye(self.robot.n) * np.mean(np.diag(Q))
        return Q, float(settings.r)  # type: ignore[attr-defined]

    def replace(self, **changes: Any) -> Scenario:
        """A validated copy with some fields changed (``dx0``, ``t_end``, ``controllers``...).

        Parameters
        ----------
        **changes
            New field values.

        Returns
        -------
        Scenario
        """
        return dataclasses.replace(self, **changes)

    def simulate(self, controller: Controller | None = None, **overrides: Any) -> RunLog:
        """Run ``controller`` (``None``: the open loop) on this scenario.

        Parameters
        ----------
        controller : Controller or None
            The controller (fresh or reusable: it is reset).
        **overrides
            Keyword arguments of :func:`cdpr_damping.simulate.simulate` that replace the
            scenario's (e.g. ``dx0``, ``progress``, ``meta``).

        Returns
        -------
        RunLog
        """
        from .simulate import simulate

        kwargs = self.loop_options()
        kwargs.update(overrides)
        return simulate(self.robot, controller, **kwargs)

    def loop_options(self) -> dict[str, Any]:
        """The keywords of :func:`cdpr_damping.simulate.simulate` (and of the paced run,
        :func:`cdpr_damping.realtime.run_realtime`) that this scenario sets.

        Returns
        -------
        dict
            ``dx0``, ``t_end``, ``Ts``, ``xdot0``, ``simulation``, ``plant``, ``sensor``,
            ``estimator``, ``valves``, ``tank``, ``faults``, ``kicks``, ``fdi``.
        """
        return dict(
            dx0=self.dx0, t_end=self.t_end, Ts=self.Ts, xdot0=self.xdot0,
            simulation=self.simulation, plant=self.plant, sensor=self.sensor,
            estimator=self.estimator, valves=self.valves, tank=self.tank, faults=self.faults,
            kicks=self.kicks, fdi=self.fdi)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (what a run log or a result table keeps of the scenario).

        Returns
        -------
        dict
        """
        return {"name": self.name, "robot": self.robot.name, "dx0": self.dx0.tolist(),
                "xdot0": self.xdot0.tolist(), "t_end": self.t_end, "Ts": self.Ts,
                "settling_band": self.settling_band.tolist(),
                **{key: getattr(self, key).to_dict() for key in SECTIONS},
                "tank": None if self.tank is None else self.tank.to_dict(),
                **{key: [e.to_dict() for e in getattr(self, key)] for key in LISTS},
                "controllers": [{"name": s.name, "type": s.type, **s.params}
                                for s in self.controllers]}


def build_controller(spec: ControllerSpec) -> Controller:
    """Instantiate the controller described by ``spec``.

    Parameters
    ----------
    spec : ControllerSpec

    Returns
    -------
    Controller
    """
    return spec.build()


def shipped_scenarios() -> list[str]:
    """Names of the scenario files shipped with the package.

    Returns
    -------
    list of str
    """
    return shipped_names("scenarios")


def scenario_from_dict(data: dict[str, Any], source: str = "<dict>",
                       base_dir: Path | None = None) -> Scenario:
    """Build a :class:`Scenario` from a parsed scenario file.

    Parameters
    ----------
    data : dict
        The parsed TOML document (schema in the module docstring).
    source : str
        Where it came from, for error messages.
    base_dir : Path, optional
        Directory a relative robot path is resolved against.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioFileError
        Naming the file, the field and the value.
    """
    def fail(field_name: str, problem: str, value: Any = NO_VALUE) -> ScenarioFileError:
        return ScenarioFileError(source, field_name, problem, value)

    with located(source, ScenarioFileError):
        data = chk.table_of(data, SCENARIO_KEYS)
    robot_ref = data.get("robot")
    if not isinstance(robot_ref, str):
        raise fail("robot", "must be a robot name or a path", robot_ref)
    try:
        robot = load_robot(robot_ref, base_dir)
    except (FileError, NotFoundError) as exc:
        raise fail("robot", str(exc), robot_ref) from exc
    for key in ("dx0", "t_end", "Ts"):
        if key not in data:
            raise fail(key, "is missing")
    sections: dict[str, Any] = {}
    for key, cls in SECTIONS.items():
        with located(source, ScenarioFileError, key):
            sections[key] = cls.from_dict(data.get(key, {}))
    if "tank" in data:
        with located(source, ScenarioFileError, "tank"):
            sections["tank"] = TankSettings.from_dict(data["tank"])
    for key, cls in LISTS.items():
        raw_list = data.get(key, [])
        if not isinstance(raw_list, list):
            raise fail(key, f"must be an array of tables ([[{key}]])", raw_list)
        entries = []
        for i, table in enumerate(raw_list):
            with located(source, ScenarioFileError, f"{key}[{i}]"):
                entries.append(cls.from_dict(table))
        sections[key] = tuple(entries)
    raw = data.get("controllers", [])
    if not isinstance(raw, list):
        raise fail("controllers", "must be an array of tables ([[controllers]])", raw)
    specs = []
    for i, table in enumerate(raw):
        with located(source, ScenarioFileError, f"controllers[{i}]"):
            specs.append(ControllerSpec.from_dict(table))
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise fail("name", "must be a non-empty string", name)
    with located(source, ScenarioFileError):
        return Scenario(name=name, robot=robot, dx0=data["dx0"], xdot0=data.get("xdot0"),
                        t_end=data["t_end"], Ts=data["Ts"], controllers=tuple(specs),
                        **sections, settling_band=data.get("settling_band"),
                        description=str(data.get("description", "")), source=source)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by shipped name (e.g. ``"paper-table3"``) or by path to a TOML file.

    Parameters
    ----------
    name_or_path : str or Path
        Shipped name or path.

    Returns
    -------
    Scenario

    Raises
    ------
    NotFoundError
        Unknown name or missing file.
    ScenarioFileError
        Invalid file (names the file, the field and the value).
    """
    doc = read_toml(name_or_path, "scenarios", ScenarioFileError)
    return scenario_from_dict(doc.data, doc.source, doc.base_dir)


def controller_types() -> dict[str, str]:
    """The controller types a scenario can name, with a one-line description each.

    Returns
    -------
    dict of str to str
    """
    return {k: v.description for k, v in CONTROLLER_TYPES.items()}
