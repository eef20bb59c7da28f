"""Campaign files: a base scenario, its controllers, the number of cases, a seed, what is sampled.

A campaign is a TOML file (shipped examples in ``data/campaigns``)::

    scenario = "paper-table3"          # base scenario: shipped name, or a path (relative to
                                       # this file)
    controllers = ["PWM", "ST", "MPC"] # default: all of the scenario's
    cases = 200                        # number of sampled cases (>= 1)
    seed = 1                           # seed of numpy.random.SeedSequence (>= 0)
    t_end = 10.0                       # optional: duration of every run, s
    settling_band = [1e-3, 1e-3, 5e-3] # optional: the scenario's settling band, m and rad
    budget = "work"                    # MPC solver budget: "work" (deterministic, default)
                                       # or "wall" (the scenario's wall-clock time_limit)
    timeout = 120.0                    # optional: per-run timeout, s of wall-clock time

    [sample]                           # what is drawn per case (all optional)
    dx0 = { low = [-0.03, -0.03, -0.05], high = [0.03, 0.03, 0.05] }   # m, rad; uniform
    xdot0 = { low = [-0.1, -0.1, -0.2], high = [0.1, 0.1, 0.2] }       # m/s, rad/s; uniform
    energy = { level = 0.2, state = "pose" }  # J; instead of a box, see EnergySample
    seeds = true                       # fresh seeds of the scenario's random sections

    [sample.kick]                      # one impulsive disturbance per case (scenario.kicks)
    t = { low = 1.0, high = 3.0 }      # s; a number for a fixed time
    duration = 0.05                    # s; a number or { low, high }
    wrench = { low = [-5, -5, -0.5], high = [5, 5, 0.5] }   # N, N m; a list when fixed

    [sample.fault]                     # one valve fault per case (scenario.faults)
    valve = [1, 2, 3, 4]               # drawn uniformly from the list (or one valve)
    kind = ["stuck_closed", "stuck_open", "degraded"]   # drawn uniformly (or one kind)
    t = { low = 2.0, high = 8.0 }      # s
    factor = { low = 0.1, high = 0.5 } # degraded: thrust left; intermittent: miss chance

    [sample.plant]                     # any field of a settings section of the scenario
    mass = { low = 0.95, high = 1.05 } # (plant, sensor, valves, ...): a fixed value or
    k_s = 1.1                          # { low, high } drawn uniformly

    [sample.fdi]                       # a value other than a number: the same in every
    kick_rival = "fit"                 # case (a string, a boolean, a list)

Every controller runs on the same cases (paired comparison). The inputs of case ``i`` are a
pure function of ``(seed, i)`` (see :mod:`cdpr_damping.campaign.sampling`). Errors name the
file, the field and the value, before anything runs.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import settings as chk
from ..controllers.registry import ControllerSpec
from ..errors import NO_VALUE, FileError, NotFoundError, SettingsError
from ..scenario import Scenario, check_in_run, load_scenario
from ..settings import Settings
from ..tomlio import located, read_toml

__all__ = ["BUDGETS", "CAMPAIGN_KEYS", "Box", "Campaign", "CampaignFileError", "EnergySample",
           "FaultSample", "Fixed", "KickSample", "Range", "SampleSpec", "campaign_from_dict",
           "check_timeout", "load_campaign"]

#: Top-level keys of a campaign file.
CAMPAIGN_KEYS: tuple[str, ...] = ("name", "description", "scenario", "controllers", "cases",
                                  "seed", "t_end", "settling_band", "budget", "timeout", "sample")
#: MPC solver budgets: deterministic solver work, or the wall clock.
BUDGETS: tuple[str, ...] = ("work", "wall")
#: Which part of the state an energy level is spread over.
ENERGY_STATES: tuple[str, ...] = ("pose", "velocity", "both")
#: Keys of ``[sample]`` that are not scenario sections.
SAMPLE_KEYS: tuple[str, ...] = ("dx0", "xdot0", "energy", "seeds", "kick", "fault")
#: Largest number of cases of one campaign (the case index is stored as int64 anyway; this
#: catches a typo such as ``cases = 2e6`` written as an integer).
MAX_CASES = 10_000_000


class CampaignFileError(FileError):
    """A campaign file is invalid; the message names the file, the field and the value.

    See :class:`~cdpr_damping.errors.FileError` for the parameters.
    """

    KIND = "campaign"


def check_timeout(value: Any, field_name: str = "timeout") -> float | None:
    """The one rule for a per-run timeout (the campaign file's ``timeout``,
    :func:`~cdpr_damping.campaign.runner.run_campaign`'s, the command line's ``--timeout``
    alike): a finite number of seconds > 0, or ``None`` for no limit.

    Parameters
    ----------
    value : object
        Wall-clock seconds per run, or ``None``.
    field_name : str
        For the error.

    Returns
    -------
    float or None

    Raises
    ------
    SettingsError
    """
    if value is None:
        return None
    return chk.number(value, field_name, low=0.0, low_open=True)


def _is_range_table(value: Any) -> bool:
    return isinstance(value, dict) and set(value) == {"low", "high"}


@dataclass(frozen=True, eq=False)
class Range(Settings):
    """A scalar drawn uniformly in ``[low, high]`` (``low == high``: fixed).

    Parameters
    ----------
    low, high : float
        Bounds, in the unit of the sampled field; ``low <= high``.
    """

    low: float
    high: float

    def __post_init__(self) -> None:
        low = chk.number(self.low, "low")
        high = chk.number(self.high, "high", low=low)
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    @classmethod
    def parse(cls, value: Any, field_name: str) -> Range:
        """A number (fixed) or a ``{ low, high }`` table.

        Parameters
        ----------
        value : object
        field_name : str
            For the error message.

        Returns
        -------
        Range
        """
        if isinstance(value, dict):
            if not _is_range_table(value):
                raise SettingsError(field_name, "must be a number or { low = ..., high = ... }",
                                    value)
            try:
                return cls(value["low"], value["high"])
            except SettingsError as err:
                raise err.within(field_name) from err
        v = chk.number(value, field_name)
        return cls(v, v)

    @property
    def fixed(self) -> bool:
        """Whether nothing is drawn (``low == high``)."""
        return self.low == self.high


@dataclass(frozen=True, eq=False)
class Fixed(Settings):
    """A value other than a number, the same in every case (``kick_rival = "fit"``,
    ``reconfigure = false``): set on the scenario's section for the whole campaign.

    Parameters
    ----------
    value : object
        The field's value, as the scenario file writes it (checked by the section).
    """

    value: Any


@dataclass(frozen=True, eq=False)
class Box(Settings):
    """A vector drawn uniformly per component in ``[low_j, high_j]`` (fixed where equal).

    Parameters
    ----------
    low, high : sequence of float
        Bounds per component, same length, ``low <= high`` component-wise.
    """

    low: Any
    high: Any

    def __post_init__(self) -> None:
        low = chk.vector(self.low, "low")
        high = chk.vector(self.high, "high", len(low))
        bad = np.flatnonzero(high < low)
        if bad.size:
            raise SettingsError(f"high[{int(bad[0])}]", f"must be >= low[{int(bad[0])}] = "
                                f"{low[bad[0]]:g}", float(high[bad[0]]))
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    @classmethod
    def parse(cls, value: Any, field_name: str, size: int | None = None) -> Box:
        """A list (fixed) or a ``{ low = [...], high = [...] }`` table.

        Parameters
        ----------
        value : object
        field_name : str
            For the error message.
        size : int, optional
            Required length (the robot's pose dimension).

        Returns
        -------
        Box
        """
        if isinstance(value, dict):
            if not _is_range_table(value):
                raise SettingsError(field_name, "must be a list of numbers or "
                                    "{ low = [...], high = [...] }", value)
            try:
                box = cls(value["low"], value["high"])
            except SettingsError as err:
                raise err.within(field_name) from err
        else:
            v = chk.vector(value, field_name)
            box = cls(v, v)
        if size is not None and len(box.low) != size:
            raise SettingsError(field_name, f"must have {size} entries for this robot",
                                box.low.tolist())
        return box


@dataclass(frozen=True, eq=False)
class EnergySample(Settings):
    """Initial state of a given energy in a uniformly random direction.

    The state is drawn so that the linear model's energy ``1/2 dx' K_x dx + 1/2 xdot' M xdot``
    equals ``level``: ``w = [K_x^(1/2) dx; M^(1/2) xdot]`` is uniform on the sphere of radius
    ``sqrt(2 level)`` (restricted to the pose or the velocity part by ``state``).

    Parameters
    ----------
    level : float or Range
        Energy in J, > 0; a ``{ low, high }`` table draws it uniformly per case.
    state : {"pose", "velocity", "both"}
        Where the energy goes: the deviation only (rates zero), the rates only (deviation
        zero), or both. Default ``"pose"``.
    """

    level: Any
    state: str = "pose"

    def __post_init__(self) -> None:
        level = self.level if isinstance(self.level, Range) else Range.parse(self.level,
                                                                             "level")
        if not level.low > 0:
            raise SettingsError("level", "must be > 0 J", level.low)
        object.__setattr__(self, "level", level)
        object.__setattr__(self, "state", chk.choice(self.state, "state", ENERGY_STATES))


@dataclass(frozen=True, eq=False)
class KickSample(Settings):
    """One impulsive disturbance per case: a generalised wrench held for a duration.

    Parameters
    ----------
    t : Range
        Start time, s, within the run.
    duration : Range
        How long the wrench acts, s, > 0.
    wrench : Box
        Generalised wrench (N, N m per pose axis).
    """

    t: Any
    duration: Any
    wrench: Any

    def __post_init__(self) -> None:
        t = self.t if isinstance(self.t, Range) else Range.parse(self.t, "t")
        d = (self.duration if isinstance(self.duration, Range)
             else Range.parse(self.duration, "duration"))
        w = self.wrench if isinstance(self.wrench, Box) else Box.parse(self.wrench, "wrench")
        if t.low < 0:
            raise SettingsError("t", "must be >= 0 s", t.low)
        if not d.low > 0:
            raise SettingsError("duration", "must be > 0 s", d.low)
        for name, value in (("t", t), ("duration", d), ("wrench", w)):
            object.__setattr__(self, name, value)


def _choices(value: Any, field_name: str, check: Any) -> tuple[Any, ...]:
    """A list of allowed values drawn uniformly, or one value (a list of one)."""
    items = value if isinstance(value, list | tuple) else [value]
    if not items:
        raise SettingsError(field_name, "must not be empty", value)
    out = tuple(check(v, f"{field_name}") for v in items)
    if len(set(out)) != len(out):
        raise SettingsError(field_name, "must not repeat a value", list(value))
    return out


@dataclass(frozen=True, eq=False)
class FaultSample(Settings):
    """One valve fault per case: a valve, a kind, a start time and a factor, drawn.

    Parameters
    ----------
    valve : int or list of int
        Valve numbers (1-based) drawn uniformly.
    kind : str or list of str
        Fault kinds drawn uniformly (see :class:`~cdpr_damping.valves.FaultSettings`).
    t : Range
        Start time, s.
    factor : Range
        ``degraded``: thrust left, in (0, 1); ``intermittent``: chance of a missed opening.
    """

    valve: Any = 1
    kind: Any = "stuck_closed"
    t: Any = 0.0
    factor: Any = 0.5

    def __post_init__(self) -> None:
        from ..valves import FAULT_KINDS

        set_ = object.__setattr__
        set_(self, "valve", _choices(self.valve, "valve",
                                     lambda v, f: chk.integer(v, f, low=1)))
        set_(self, "kind", _choices(self.kind, "kind",
                                    lambda v, f: chk.choice(v, f, FAULT_KINDS)))
        t = self.t if isinstance(self.t, Range) else Range.parse(self.t, "t")
        if t.low < 0:
            raise SettingsError("t", "must be >= 0 s", t.low)
        set_(self, "t", t)
        set_(self, "factor", self.factor if isinstance(self.factor, Range)
             else Range.parse(self.factor, "factor"))

    def corners(self) -> list[dict[str, Any]]:
        """Every fault this sample can give at the ends of its ranges (for the checks).

        Returns
        -------
        list of dict
            ``FaultSettings`` fields.
        """
        return [{"valve": v, "kind": k, "t": t, "factor": f}
                for v in self.valve for k in self.kind
                for t in (self.t.low, self.t.high) for f in (self.factor.low, self.factor.high)]

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form.

        Returns
        -------
        dict
        """
        return {"valve": list(self.valve), "kind": list(self.kind), "t": self.t.to_dict(),
                "factor": self.factor.to_dict()}


@dataclass(frozen=True, eq=False)
class SampleSpec:
    """What is drawn per case.

    Attributes
    ----------
    dx0, xdot0 : Box or None
        Uniform boxes of the initial deviation (m, rad) and rates (m/s, rad/s); ``None``
        keeps the scenario's (or the energy sample's).
    energy : EnergySample or None
        Initial state of a given energy instead of a box.
    seeds : bool
        Draw fresh seeds per case for every scenario section that has a ``seed``.
    kick : KickSample or None
        One impulsive disturbance per case.
    fault : FaultSample or None
        One valve fault per case.
    sections : dict
        ``{section: {field: Range, Box or Fixed}}`` changes of the scenario's settings
        sections.
    """

    dx0: Box | None = None
    xdot0: Box | None = None
    energy: EnergySample | None = None
    seeds: bool = False
    kick: KickSample | None = None
    fault: FaultSample | None = None
    sections: dict[str, dict[str, Range | Box | Fixed]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (part of the campaign's identity).

        Returns
        -------
        dict
        """
        out: dict[str, Any] = {}
        for key in ("dx0", "xdot0", "energy", "kick", "fault"):
            value = getattr(self, key)
            if value is not None:
                out[key] = value.to_dict()
        out["seeds"] = self.seeds
        out["sections"] = {s: {f: r.to_dict() for f, r in fields.items()}
                           for s, fields in self.sections.items()}
        return out


def _sections(scenario: Scenario) -> dict[str, Settings]:
    """The scenario's settings sections present in it (``tank`` only when it has one)."""
    from ..scenario import SECTIONS

    names = [*SECTIONS, "tank"]
    return {k: getattr(scenario, k) for k in names
            if isinstance(getattr(scenario, k, None), Settings)}


def _seeded_sections(scenario: Scenario, sampled: Any = ()) -> list[str]:
    """Names of the scenario's settings sections that have a ``seed`` field and draw from
    it (``random``: noise, scatter, position errors), or may once sampled (``sampled``:
    the names of the sections the campaign samples)."""
    return [k for k, v in _sections(scenario).items()
            if "seed" in v.keys() and (getattr(v, "random", True) or k in sampled)]


#: Sampled numeric fields up to which every corner of the sampled box goes through the whole
#: scenario's checks (2^4 = 16 scenarios, 0.4-1 s on the real robot's, whose Kalman filter
#: and controllers are checked each time: a campaign file loads in about a second); beyond,
#: the ends and a seeded sample of corners. Rules between fields of one section are checked
#: at every corner of the section (below), which is cheap.
SCENARIO_CORNER_FIELDS = 4
#: Sampled numeric fields of one section up to which every corner of the section's box goes
#: through the section's own checks (2^12 settings objects, well under a second); beyond, a
#: seeded sample of this many corners.
SECTION_CORNER_FIELDS = 12
#: Corners of the seeded samples (fixed seed: the same check on every load).
SAMPLED_CORNERS = {"scenario": 16, "section": 2**12}


def _corners(k: int, limit: int, sample: int) -> list[tuple[int, ...]]:
    """Corners of a box of ``k`` dimensions as 0 (low) / 1 (high) per dimension: all
    ``2^k`` when ``k <= limit``, else a fixed seeded sample of ``sample`` distinct ones."""
    import itertools

    if k <= limit:
        return list(itertools.product((0, 1), repeat=k))
    rng = np.random.default_rng(20240522)
    picks = {tuple(int(b) for b in row) for row in rng.integers(0, 2, size=(sample, k))}
    return sorted(picks)


def _check_space(scenario: Scenario,
                 sections: dict[str, dict[str, Range | Box | Fixed]]) -> None:
    """Every sampled value must make a scenario its loader accepts, checked before anything
    runs through the scenario's own checks (timing against Ts, horizons against delays, a
    tank's regulator against its pressure, ...):

    1. each end of each range alone (the other fields as the scenario has them);
    2. every corner of the sampled box (each sampled numeric field at its low or its high
       end, the fixed values as given), through each section's own checks: all ``2^k``
       corners of a section's ``k`` sampled fields when ``k <= SECTION_CORNER_FIELDS``,
       else a fixed seeded sample of ``SAMPLED_CORNERS["section"]`` of them;
    3. every corner through the whole scenario's checks (rules across sections) when all
       sections together sample ``k <= SCENARIO_CORNER_FIELDS`` numeric fields, else the
       all-low and all-high corners and a fixed seeded sample of
       ``SAMPLED_CORNERS["scenario"]`` corners.

    A vector field (a ``Box``) is one field: all its components at their low, or all at
    their high, ends. The first failing corner is refused, every sampled field named with
    its value.
    """
    from .. import _blas

    def bound(r: Range | Box | Fixed, end: str) -> Any:
        if isinstance(r, Fixed):  # no range: the value is both its ends
            return r.value
        v = getattr(r, end)
        return v.tolist() if isinstance(v, np.ndarray) else v

    def fail(err: SettingsError, section: str, where: str) -> SettingsError:
        inner = err.within(section)
        return SettingsError(f"sample.{inner.field}",
                             f"{where}: {inner.problem}" if where else inner.problem,
                             inner.value)

    def scenario_with(changes: dict[str, dict[str, Any]], where: str) -> None:
        section = ""
        try:
            new = {}
            for section, fields in changes.items():
                new[section] = getattr(scenario, section).replace(**fields)
            section = ""
            scenario.replace(**new)
        except SettingsError as err:
            raise fail(err, section, where) from err

    def spans(r: Range | Box | Fixed) -> bool:
        return not isinstance(r, Fixed) and bool(np.any(np.asarray(r.high) != r.low))

    ends = ("low", "high")
    with _blas.single_threaded():  # many small factorisations: threads only cost here
        for key, fields in sections.items():  # 1. each end alone
            for fname, rng in fields.items():
                if isinstance(rng, Fixed):  # no range: the value alone
                    scenario_with({key: {fname: rng.value}}, "")
                    continue
                for end in ends:
                    scenario_with({key: {fname: bound(rng, end)}},
                                  f"at the {end} end of sample.{key}.{fname}")
        dims = [(k, f) for k, fields in sections.items() for f, r in fields.items()
                if spans(r)]

        def corner(bits: tuple[int, ...], where: list[tuple[str, str]]
                   ) -> tuple[dict[str, dict[str, Any]], str]:
            values = {k: {f: bound(r, "low") for f, r in fields.items()}
                      for k, fields in sections.items()}  # fixed values and single points
            for (k, f), b in zip(where, bits, strict=True):
                values[k][f] = bound(sections[k][f], ends[b])
            text = ", ".join(f"sample.{k}.{f} = {values[k][f]} ({ends[b]})"
                             for (k, f), b in zip(where, bits, strict=True))
            return values, f"at the corner of the sampled box {text}"

        # corners find a rule between two fields that holds at both ends of each (a
        # regulator below the tank's pressure); a rule that fails only inside the box (not
        # monotone in the fields) is not found by them, and fails the case that meets it
        for key in sections:  # 2. within each section, by the section's own checks
            mine = [d for d in dims if d[0] == key]
            for bits in _corners(len(mine), SECTION_CORNER_FIELDS,
                                 SAMPLED_CORNERS["section"]):
                values, where = corner(bits, mine)
                try:
                    getattr(scenario, key).replace(**values[key])
                except SettingsError as err:
                    raise fail(err, key, where) from err
        # 3. across sections, by the whole scenario's checks
        all_bits = _corners(len(dims), SCENARIO_CORNER_FIELDS, SAMPLED_CORNERS["scenario"])
        for bits in dict.fromkeys([(0,) * len(dims), (1,) * len(dims), *all_bits]):
            scenario_with(*corner(bits, dims))


def _work_budget_supported() -> bool:
    from ..controllers.mpc import MPCSettings

    return "work_limit" in MPCSettings.keys()


@dataclass(frozen=True, eq=False)
class Campaign:
    """A validated campaign: base scenario, controllers, cases, seed and sampling.

    Parameters
    ----------
    scenario : Scenario
        The base scenario (with the ``t_end`` override applied).
    controllers : tuple of ControllerSpec
        The controllers run on every case, with the budget applied to the MPC rows.
    cases : int
        Number of cases.
    seed : int
        Entropy of ``numpy.random.SeedSequence``.
    sample : SampleSpec
        What is drawn per case.
    budget : {"work", "wall"}
        MPC solver budget.
    timeout : float or None
        Per-run timeout, s of wall-clock time.
    name, description, source, scenario_ref : str
        Labels, the campaign file and how it named its scenario.
    """

    scenario: Scenario
    controllers: tuple[ControllerSpec, ...]
    cases: int
    seed: int
    sample: SampleSpec = field(default_factory=SampleSpec)
    budget: str = "work"
    timeout: float | None = None
    name: str = "campaign"
    description: str = ""
    source: str = "<dict>"
    scenario_ref: str = ""

    @property
    def labels(self) -> tuple[str, ...]:
        """Pose axis labels of the robot (``y``, ``z``, ``theta``)."""
        return tuple(self.scenario.robot.pose_labels)

    @property
    def seeded_sections(self) -> list[str]:
        """The scenario sections whose ``seed`` is drawn per case (when ``sample.seeds``)."""
        return (_seeded_sections(self.scenario, self.sample.sections) if self.sample.seeds
                else [])

    def with_cases(self, cases: int) -> Campaign:
        """The same campaign with another number of cases (the first cases are unchanged).

        Parameters
        ----------
        cases : int

        Returns
        -------
        Campaign
        """
        import dataclasses

        return dataclasses.replace(self, cases=chk.integer(cases, "cases", low=1,
                                                           high=MAX_CASES))

    def identity(self) -> dict[str, Any]:
        """What makes two campaigns the same (everything that changes a row, not ``cases``).

        Returns
        -------
        dict
        """
        return {"scenario": self.scenario.to_dict(),
                "controllers": [{"name": s.name, "type": s.type, **s.params}
                                for s in self.controllers],
                "seed": self.seed, "sample": self.sample.to_dict(), "budget": self.budget,
                "seeded_sections": self.seeded_sections}

    def fingerprint(self) -> str:
        """SHA-256 of :meth:`identity` (canonical JSON).

        Returns
        -------
        str
        """
        text = json.dumps(self.identity(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def to_dict(self) -> dict[str, Any]:
        """The resolved campaign, JSON-friendly (written to ``DIR/campaign.json``).

        Returns
        -------
        dict
        """
        return {"name": self.name, "description": self.description, "source": self.source,
                "scenario_ref": self.scenario_ref, "cases": self.cases,
                "timeout": self.timeout, **self.identity()}


def apply_budget(spec: ControllerSpec, budget: str) -> ControllerSpec:
    """The controller with the campaign's solver budget: on an MPC row, ``budget = "work"``
    moves the per-step ``time_limit`` to the deterministic ``work_limit``.

    Parameters
    ----------
    spec : ControllerSpec
    budget : {"work", "wall"}

    Returns
    -------
    ControllerSpec

    Raises
    ------
    SettingsError
        ``budget = "work"`` with a package whose MPC has no ``work_limit``.
    """
    if spec.type != "mpc" or budget == "wall":
        return spec
    if not _work_budget_supported():
        raise SettingsError("budget", "'work' needs MPCSettings.work_limit, which this "
                            "version of cdpr-damping lacks; use budget = 'wall'", budget)
    from ..experiment import with_budget

    return with_budget(spec, budget)


def _parse_sample(data: Any, scenario: Scenario) -> SampleSpec:
    table = chk.table(data, "sample")
    n = scenario.robot.n
    sections: dict[str, dict[str, Range | Box | Fixed]] = {}
    for key, value in table.items():
        if key in SAMPLE_KEYS:
            continue
        present = _sections(scenario)
        section = present.get(key)
        if section is None:
            raise SettingsError(f"sample.{key}", "unknown key; allowed: "
                                + ", ".join(sorted([*SAMPLE_KEYS, *present]))
                                + f" (the settings sections of scenario {scenario.name!r})")
        fields = chk.table_of(value, section.keys(), f"sample.{key}", what=f"field of {key}")
        parsed: dict[str, Range | Box | Fixed] = {}
        for fname, fvalue in fields.items():
            where = f"sample.{key}.{fname}"
            if fname == "seed":
                raise SettingsError(where, "seeds are drawn per case with sample.seeds = true")
            current = getattr(section, fname)
            vector_field = isinstance(current, np.ndarray) and current.ndim == 1
            if vector_field:
                parsed[fname] = Box.parse(fvalue, where, len(current))
            elif chk.is_number(fvalue) or isinstance(fvalue, dict):
                parsed[fname] = Range.parse(fvalue, where)
            else:  # a string, a boolean, a list: fixed (the section's own check refuses it)
                parsed[fname] = Fixed(fvalue)
        sections[key] = parsed
    _check_space(scenario, sections)
    dx0 = Box.parse(table["dx0"], "sample.dx0", n) if "dx0" in table else None
    xdot0 = Box.parse(table["xdot0"], "sample.xdot0", n) if "xdot0" in table else None
    energy = None
    if "energy" in table:
        etab = chk.table(table["energy"], "sample.energy")
        try:
            energy = EnergySample.from_dict(etab)
        except TypeError as exc:
            raise SettingsError("sample.energy", "needs level (J)", etab) from exc
        except SettingsError as err:
            raise err.within("sample.energy") from err
        clash = {"pose": ["dx0"], "velocity": ["xdot0"], "both": ["dx0", "xdot0"]}
        for key in clash[energy.state]:
            if key in table:
                raise SettingsError(f"sample.{key}", f"cannot be sampled together with "
                                    f"sample.energy of state {energy.state!r} (both set it)")
    kick = None
    if "kick" in table:
        ktab = chk.table(table["kick"], "sample.kick")
        missing = [k for k in ("t", "duration", "wrench") if k not in ktab]
        if missing:
            raise SettingsError("sample.kick", "needs " + ", ".join(missing), ktab)
        if not hasattr(scenario, "kicks"):
            raise SettingsError("sample.kick", "needs a scenario with kicks, which this "
                                "version of cdpr-damping lacks")
        try:
            kick = KickSample.from_dict(ktab)
        except SettingsError as err:
            raise err.within("sample.kick") from err
        if len(kick.wrench.low) != n:
            raise SettingsError("sample.kick.wrench", f"must have {n} entries for this robot",
                                kick.wrench.low.tolist())
        check_in_run(kick.t.high, scenario.t_end, "sample.kick.t")  # the scenario's rule
    fault = None
    if "fault" in table:
        ftab = chk.table(table["fault"], "sample.fault")
        try:
            fault = FaultSample.from_dict(ftab)
        except SettingsError as err:
            raise err.within("sample.fault") from err
        _check_faults(scenario, fault)
    seeds = chk.boolean(table.get("seeds", False), "sample.seeds")
    if seeds and not _seeded_sections(scenario, sections):
        raise SettingsError("sample.seeds", f"scenario {scenario.name!r} has nothing random "
                            "to draw a seed for (no sensor noise, valve thrust scatter or "
                            "as-built position errors)", seeds)
    return SampleSpec(dx0=dx0, xdot0=xdot0, energy=energy, seeds=seeds, kick=kick,
                      fault=fault, sections=sections)


def _check_faults(scenario: Scenario, fault: FaultSample) -> None:
    """Every fault the sample can draw, added to the scenario, through the scenario's rules
    (the valve exists, the time is within the run, one fault per valve, the factor)."""
    from ..valves import FaultSettings

    for corner in fault.corners():
        try:
            extra = FaultSettings(**{k: v for k, v in corner.items()
                                     if k != "factor" or corner["kind"] in
                                     ("degraded", "intermittent")})
            scenario.replace(faults=(*scenario.faults, extra))
        except SettingsError as err:
            name = err.field.rsplit(".", 1)[-1]
            raise SettingsError(f"sample.fault.{name}", f"the fault {corner}: {err.problem}",
                                err.value) from err


def campaign_from_dict(data: dict[str, Any], source: str = "<dict>",
                       base_dir: Path | None = None) -> Campaign:
    """Build a :class:`Campaign` from a parsed campaign file.

    Parameters
    ----------
    data : dict
        The parsed TOML document (schema in the module docstring).
    source : str
        Where it came from, for error messages.
    base_dir : Path, optional
        Directory a relative scenario path is resolved against.

    Returns
    -------
    Campaign

    Raises
    ------
    CampaignFileError
        Naming the file, the field and the value.
    """
    def fail(field_name: str, problem: str, value: Any = NO_VALUE) -> CampaignFileError:
        return CampaignFileError(source, field_name, problem, value)

    with located(source, CampaignFileError):
        data = chk.table_of(data, CAMPAIGN_KEYS)
    for key in ("scenario", "cases", "seed"):
        if key not in data:
            raise fail(key, "is missing")
    ref = data["scenario"]
    if not isinstance(ref, str) or not ref:
        raise fail("scenario", "must be a shipped scenario name or a path", ref)
    scenario_path = ref
    if base_dir is not None and (ref.endswith(".toml") or "/" in ref) and \
            not Path(ref).is_absolute():
        scenario_path = str(base_dir / ref)
    try:
        scenario = load_scenario(scenario_path)
    except (FileError, NotFoundError) as exc:
        raise fail("scenario", str(exc), ref) from exc
    with located(source, CampaignFileError):
        cases = chk.integer(data["cases"], "cases", low=1, high=MAX_CASES)
        seed = chk.integer(data["seed"], "seed", low=0)
        budget = chk.choice(data.get("budget", "work"), "budget", BUDGETS)
        timeout = check_timeout(data.get("timeout"))
        if "t_end" in data:
            t_end = chk.number(data["t_end"], "t_end", low=0.0, low_open=True)
            try:
                scenario = scenario.replace(t_end=t_end)
            except SettingsError as err:
                raise SettingsError("t_end", f"does not suit scenario {scenario.name!r} "
                                    f"({err})", data["t_end"]) from err
        if "settling_band" in data:
            scenario = scenario.replace(settling_band=data["settling_band"])
        names = data.get("controllers")
        if names is None:
            specs = list(scenario.controllers)
        else:
            if (not isinstance(names, list) or not names
                    or not all(isinstance(x, str) for x in names)):
                raise SettingsError("controllers", "must be a non-empty list of controller "
                                    "names", names)
            if len(set(names)) != len(names):
                raise SettingsError("controllers", "names must be unique", names)
            specs = []
            for name in names:
                try:
                    specs.append(scenario.controller(name))
                except NotFoundError as exc:
                    raise SettingsError("controllers", str(exc), name) from exc
        if not specs:
            raise SettingsError("controllers", f"scenario {scenario.name!r} has no "
                                "controllers to run")
        specs = [apply_budget(s, budget) for s in specs]
        sample = _parse_sample(data.get("sample", {}), scenario)
        name = data.get("name", Path(source).stem.removesuffix(" (shipped)")
                        .removesuffix(".toml"))
        if not isinstance(name, str) or not name:
            raise SettingsError("name", "must be a non-empty string", name)
        description = data.get("description", "")
        if not isinstance(description, str):
            raise SettingsError("description", "must be a string", description)
    return Campaign(scenario=scenario, controllers=tuple(specs), cases=cases, seed=seed,
                    sample=sample, budget=budget, timeout=timeout, name=name,
                    description=description, source=source, scenario_ref=ref)


def load_campaign(name_or_path: str | Path) -> Campaign:
    """Load a campaign by shipped name or by path to a TOML file.

    Parameters
    ----------
    name_or_path : str or Path

    Returns
    -------
    Campaign

    Raises
    ------
    NotFoundError
        Unknown name or missing file.
    CampaignFileError
        Invalid file (names the file, the field and the value).
    """
    doc = read_toml(name_or_path, "campaigns", CampaignFileError)
    return campaign_from_dict(doc.data, doc.source, doc.base_dir)
