"""Tuning: Optuna multi-objective search of controller settings over a small campaign.

A tuning file is a campaign file (the cases every trial is scored on) plus a ``[tune]``
table::

    scenario = "paper-table3"
    cases = 16
    seed = 7
    [sample]
    dx0 = { low = [-0.03, -0.03, -0.05], high = [0.03, 0.03, 0.05] }

    [tune]
    controllers = ["PWM", "ST"]       # tuned one after the other, each its own study
    trials = 60                       # per controller
    batch = 4                         # trials asked (and told, in order) together
    objectives = ["J_cl", "gas_s"]    # result columns (T_d_worst: the largest T_d over the
                                      # axes from the disturbance, "never" counted as t_end)
    statistic = "mean"                # over the cases: "mean", "median" or "p90"
    sampler = "tpe"                   # "tpe" or "nsga2"
    seed = 3                          # the sampler's seed
    output = "paper-table3-tuned"     # name of the tuned scenario written out

    [tune.space.PWM]                  # per controller: settings fields and their ranges
    K_f = { low = 5.0, high = 2000.0, log = true, per_axis = true }
    dead_zone = { low = 0.0, high = 0.5, per_axis = true }

    [tune.space.ST]
    K_f = { low = 5.0, high = 2000.0, log = true, per_axis = true }
    on = { low = 0.05, high = 1.5 }
    off_fraction = { low = 0.0, high = 0.95 }   # off = off_fraction x on (keeps off < on)

    [[tune.families]]                 # optional: controllers added to the base scenario for
    name = "PWPF"                     # the study (and to the tuned scenario), tuned like
    type = "two-stage"                # its own; then name them in tune.controllers
    modulation = "pwpf"

    [tune.space.PWPF]
    U_on = { low = 0.3, high = 1.5 }
    U_off_fraction = { low = 0.0, high = 0.8 }  # U_off = U_off_fraction x U_on
    [tune.space.MPC]
    Q_scale = { low = 0.01, high = 100.0, log = true }  # Q = Q_scale x the scenario's Q
    hold_scale = { low = 0.0, high = 1.0 }  # hold_band = hold_scale x the settling band

    [tune.quick]                      # optional: the --quick preset's smaller numbers
    trials = 6
    cases = 2

Derived settings: ``off_fraction`` (Schmitt trigger), ``U_off_fraction`` (PWPF, keeps
``U_off < U_on``), ``Q_scale`` (a scale of the MPC's pose weight, one number instead of
one per axis) and ``hold_scale`` (the MPCs' ``hold_band`` as a fraction of the scenario's
settling band, one number for axes in m and in rad).

Objectives are minimised (maximised for a metric where higher is better, e.g. an RMS
improvement). A trial is one controller setting run on every case; a trial with a failed
run is marked failed. Trials run on the campaign executors, a batch at a time; the sampler
is seeded and each batch is told in trial order, so a tuning is reproducible whatever the
executor and the number of workers. The chosen setting is the Pareto-optimal trial closest
to the ideal point, each objective scaled to [0, 1] over the Pareto front.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import settings as chk
from ..controllers.registry import CONTROLLER_TYPES, ControllerSpec
from ..errors import NO_VALUE, CdprError, FileError, SettingsError
from ..tomlio import located, read_toml
from .columns import metric_columns
from .executors import open_executor
from .sampling import case_inputs
from .spec import Campaign, campaign_from_dict
from .stats import quantile
from .worker import Task, run_task

__all__ = ["ParamRange", "RunCache", "TuneFileError", "Tuning", "TuningInterrupted",
           "TuningResult", "load_tuning", "run_key", "run_tuning", "tuning_from_dict",
           "write_tuned_scenario"]

TUNE_KEYS: tuple[str, ...] = ("controllers", "trials", "batch", "objectives", "statistic",
                              "sampler", "seed", "output", "space", "families", "heldout",
                              "quick")
#: Keys of ``[tune.heldout]``: the held-out cases a study is scored on (another seed).
HELDOUT_KEYS: tuple[str, ...] = ("seed", "cases")
#: Keys of ``[tune.quick]``: the quick preset's smaller numbers.
QUICK_KEYS: tuple[str, ...] = ("trials", "cases", "heldout_cases", "batch")
STATISTICS: tuple[str, ...] = ("mean", "median", "p90")
SAMPLERS: tuple[str, ...] = ("tpe", "nsga2")
#: A holding cost undefined in a run that never settled is scored by the whole run's rate.
WHOLE_RUN_RATE: dict[str, str] = {"hold_gas_rate": "gas_s", "hold_switch_rate": "N_s"}
#: Derived parameter of the Schmitt trigger: ``off = off_fraction * on``.
OFF_FRACTION = "off_fraction"
#: Derived parameter of the PWPF: ``U_off = U_off_fraction * U_on``.
U_OFF_FRACTION = "U_off_fraction"
#: Derived parameter of the MPCs: ``Q = Q_scale * Q`` (the spec's own Q).
Q_SCALE = "Q_scale"
#: Derived parameter of the MPCs: ``hold_band = hold_scale * settling_band`` (the scenario's).
HOLD_SCALE = "hold_scale"
#: Derived parameters: name -> (the setting it sets, the one it is a fraction of, or None).
DERIVED: dict[str, tuple[str, str | None]] = {OFF_FRACTION: ("off", "on"),
                                              U_OFF_FRACTION: ("U_off", "U_on"),
                                              Q_SCALE: ("Q", None),
                                              HOLD_SCALE: ("hold_band", None)}


class TuneFileError(FileError):
    """A tuning file is invalid; the message names the file, the field and the value."""

    KIND = "tuning"


@dataclass(frozen=True, eq=False)
class ParamRange(chk.Settings):
    """The range of one tuned setting.

    Parameters
    ----------
    low, high : float
        Bounds (``low < high``; ``low > 0`` with ``log``).
    log : bool
        Sample on a log scale.
    per_axis : bool
        One value per pose axis (a diagonal ``K_f`` or ``Q``, a per-axis dead zone).
    integer : bool
        An integer setting (the MPC's horizon ``N``; set by the field, not the file).
    """

    low: float
    high: float
    log: bool = False
    per_axis: bool = False
    integer: bool = False

    def __post_init__(self) -> None:
        low = chk.number(self.low, "low")
        high = chk.number(self.high, "high", low=low, low_open=True)
        log = chk.boolean(self.log, "log")
        if log and not low > 0:
            raise SettingsError("low", "must be > 0 on a log scale", low)
        for name, value in (("low", low), ("high", high), ("log", log),
                            ("per_axis", chk.boolean(self.per_axis, "per_axis")),
                            ("integer", chk.boolean(self.integer, "integer"))):
            object.__setattr__(self, name, value)


@dataclass(frozen=True, eq=False)
class Tuning:
    """A validated tuning: the campaign its trials are scored on, and the search.

    Attributes
    ----------
    campaign : Campaign
        The cases (its controllers are the tuned ones, budget applied; its scenario has the
        ``tune.families`` added).
    space : dict
        ``{controller: {field: ParamRange}}``.
    trials, batch : int
        Trials per controller, trials per batch.
    objectives : tuple of str
    statistic : str
    sampler : str
    seed : int
    output : str
        Name of the tuned scenario.
    source : str
        The tuning file.
    heldout_seed : int or None
        Seed of the held-out cases (``[tune.heldout]``), never tuned on.
    heldout_cases : int
        Number of held-out cases.
    quick : dict
        The ``[tune.quick]`` preset (``trials``, ``cases``, ``heldout_cases``, ``batch``).
    """

    campaign: Campaign
    space: dict[str, dict[str, ParamRange]]
    trials: int = 40
    batch: int = 4
    objectives: tuple[str, ...] = ("J_cl", "gas_s")
    statistic: str = "mean"
    sampler: str = "tpe"
    seed: int = 0
    output: str = ""
    source: str = "<dict>"
    heldout_seed: int | None = None
    heldout_cases: int = 0
    quick: dict[str, int] = field(default_factory=dict)

    def heldout(self) -> Tuning:
        """The same tuning scored on the held-out cases (``[tune.heldout]``: its seed and
        number of cases).

        Returns
        -------
        Tuning

        Raises
        ------
        SettingsError
            The file has no ``[tune.heldout]``.
        """
        if self.heldout_seed is None:
            raise SettingsError("tune.heldout", "is missing (the held-out cases' seed)")
        return dataclasses.replace(self, campaign=dataclasses.replace(
            self.campaign, seed=self.heldout_seed, cases=self.heldout_cases))

    def quick_preset(self) -> Tuning:
        """The ``[tune.quick]`` preset: fewer trials, training and held-out cases.

        Returns
        -------
        Tuning
        """
        q = self.quick
        out = dataclasses.replace(self, trials=q.get("trials", self.trials),
                                  batch=q.get("batch", self.batch),
                                  heldout_cases=q.get("heldout_cases", self.heldout_cases))
        if "cases" in q:
            out = dataclasses.replace(out, campaign=out.campaign.with_cases(q["cases"]))
        return out

    def with_trials(self, trials: int) -> Tuning:
        """The same tuning with another number of trials per controller.

        Parameters
        ----------
        trials : int
            Trials per controller, >= 1.

        Returns
        -------
        Tuning
        """
        return dataclasses.replace(self, trials=chk.integer(trials, "trials", low=1))

    def directions(self) -> list[str]:
        """``"minimize"`` or ``"maximize"`` per objective (from the metric's direction).

        Returns
        -------
        list of str
        """
        better = {c.name: c.better for c in metric_columns(self.campaign.labels)}
        return ["maximize" if better.get(o) == "higher" else "minimize"
                for o in self.objectives]


def _parse_space(table: Any, spec: ControllerSpec, n: int, band: np.ndarray
                 ) -> dict[str, ParamRange]:
    where = f"tune.space.{spec.name}"
    own = set(CONTROLLER_TYPES[spec.type].settings.keys())
    allowed = own | {k for k, (target, _) in DERIVED.items() if target in own}
    table = chk.table_of(table, allowed, where, what=f"setting of a {spec.type} controller")
    if not table:
        raise SettingsError(where, "needs at least one setting to tune")
    out = {}
    for key, value in table.items():
        if key in DERIVED:
            target, of = DERIVED[key]
            if target in table:
                raise SettingsError(f"{where}.{key}", f"give {target} or {key}, not both")
            if of is not None and of not in table:
                raise SettingsError(f"{where}.{key}", f"needs {of} in the same table")
        value = chk.table(value, f"{where}.{key}")  # named in full already
        try:
            rng = ParamRange.from_dict(value, integer=key == "N")
        except TypeError as exc:
            raise SettingsError(f"{where}.{key}", "needs low and high", value) from exc
        except SettingsError as err:
            raise err.within(f"{where}.{key}") from err
        if key in (OFF_FRACTION, U_OFF_FRACTION) and not (rng.low >= 0 and rng.high < 1):
            raise SettingsError(f"{where}.{key}", "must lie in [0, 1)", [rng.low, rng.high])
        if key == Q_SCALE and (rng.per_axis or not rng.low > 0):
            raise SettingsError(f"{where}.{key}", "must be one positive number (not per axis)",
                                [rng.low, rng.high])
        if key == HOLD_SCALE and rng.per_axis:
            raise SettingsError(f"{where}.{key}", "must be one number (not per axis)",
                                [rng.low, rng.high])
        out[key] = rng
    for end in ("low", "high"):  # the controller's own checks at the corners of the space
        values = {k: [getattr(r, end)] * (n if r.per_axis else 1) for k, r in out.items()}
        try:
            spec.with_params(**_settings(spec, out, values, band))
        except SettingsError as err:
            raise SettingsError(f"{where}.{err.field}", f"at the {end} ends of the ranges: "
                                f"{err.problem}", err.value) from err
    return out


def _settings(spec: ControllerSpec, space: dict[str, ParamRange],
              values: dict[str, list[float]], band: np.ndarray) -> dict[str, Any]:
    """Settings changes from sampled values (one per axis where ``per_axis``); ``band``: the
    scenario's settling band (m, rad; :data:`HOLD_SCALE`)."""
    params: dict[str, Any] = {}
    for key, rng in space.items():
        got = [int(round(v)) if rng.integer else float(v) for v in values[key]]
        if key not in DERIVED:
            params[key] = got if rng.per_axis else got[0]
    for key in (OFF_FRACTION, U_OFF_FRACTION):
        if key in space:
            target, of = DERIVED[key]
            base = params.get(of, getattr(spec.settings, of))  # type: ignore[arg-type]
            params[target] = float(values[key][0]) * float(base)
    if Q_SCALE in space:
        params["Q"] = (float(values[Q_SCALE][0])
                       * np.asarray(spec.settings.Q, float)).tolist()  # type: ignore[attr-defined]
    if HOLD_SCALE in space:
        params["hold_band"] = (float(values[HOLD_SCALE][0]) * np.asarray(band, float)).tolist()
    return params


def tuning_from_dict(data: dict[str, Any], source: str = "<dict>",
                     base_dir: Path | None = None) -> Tuning:
    """Build a :class:`Tuning` from a parsed tuning file.

    Parameters
    ----------
    data : dict
    source : str
    base_dir : Path, optional

    Returns
    -------
    Tuning

    Raises
    ------
    TuneFileError
        Naming the file, the field and the value.
    """
    def fail(field_name: str, problem: str, value: Any = NO_VALUE) -> TuneFileError:
        return TuneFileError(source, field_name, problem, value)

    if not isinstance(data, dict):
        raise fail("", "must be a table", data)
    if "tune" not in data:
        raise fail("tune", "is missing (the [tune] table)")
    with located(source, TuneFileError):
        tune = chk.table_of(data["tune"], TUNE_KEYS, "tune")
    for key in ("controllers", "space"):
        if key not in tune:
            raise fail(f"tune.{key}", "is missing")
    if "controllers" in data:
        raise fail("controllers", "give the tuned controllers in tune.controllers")
    base = {k: v for k, v in data.items() if k != "tune"}
    families: list[ControllerSpec] = []
    raw_families = tune.get("families", [])
    if not isinstance(raw_families, list):
        raise fail("tune.families", "must be an array of tables ([[tune.families]])",
                   raw_families)
    for i, table in enumerate(raw_families):
        with located(source, TuneFileError, f"tune.families[{i}]"):
            families.append(ControllerSpec.from_dict(table))
    added = {f.name for f in families}
    names = tune["controllers"]
    if isinstance(names, list) and all(isinstance(n, str) for n in names):
        # the campaign checks the scenario's own (and refuses anything else); families after
        base["controllers"] = [n for n in names if n not in added] or None
    else:
        base["controllers"] = names
    if base["controllers"] is None:
        del base["controllers"]
    try:
        campaign = campaign_from_dict(base, source, base_dir)
    except FileError as err:
        raise TuneFileError(source, err.field.replace("controllers", "tune.controllers", 1)
                            if err.field.startswith("controllers") else err.field,
                            err.problem, err.value) from err
    with located(source, TuneFileError):
        if families:
            campaign = _with_families(campaign, families, names)
        n = campaign.scenario.robot.n
        space_table = chk.table(tune["space"], "tune.space")
        names = [s.name for s in campaign.controllers]
        for key in space_table:
            if key not in names:
                raise SettingsError(f"tune.space.{key}", "not one of tune.controllers: "
                                    + ", ".join(names))
        space = {}
        for spec in campaign.controllers:
            if spec.name not in space_table:
                raise SettingsError(f"tune.space.{spec.name}", "is missing (what to tune)")
            space[spec.name] = _parse_space(space_table[spec.name], spec, n,
                                            campaign.scenario.settling_band)
        objectives = tune.get("objectives", ["J_cl", "gas_s"])
        known = [c.name for c in metric_columns(campaign.labels) if c.better]
        if (not isinstance(objectives, list) or not objectives
                or not all(isinstance(o, str) for o in objectives)):
            raise SettingsError("tune.objectives", "must be a non-empty list of metric names",
                                objectives)
        for o in objectives:
            if o not in known:
                raise SettingsError("tune.objectives", "unknown metric; known: "
                                    + ", ".join(known), o)
        if len(set(objectives)) != len(objectives):
            raise SettingsError("tune.objectives", "must be distinct", objectives)
        heldout = chk.table_of(tune.get("heldout", {}), HELDOUT_KEYS, "tune.heldout")
        h_seed = heldout.get("seed")
        if h_seed is not None:
            h_seed = chk.integer(h_seed, "tune.heldout.seed", low=0)
            if h_seed == campaign.seed:
                raise SettingsError("tune.heldout.seed", "must differ from the training seed "
                                    f"{campaign.seed} (held-out cases are other cases)", h_seed)
        h_cases = chk.integer(heldout.get("cases", campaign.cases), "tune.heldout.cases",
                              low=1)
        quick = chk.table_of(tune.get("quick", {}), QUICK_KEYS, "tune.quick")
        quick = {k: chk.integer(v, f"tune.quick.{k}", low=1) for k, v in quick.items()}
        output = tune.get("output", f"{campaign.scenario.name}-tuned")
        if not isinstance(output, str) or not output or "/" in output:
            raise SettingsError("tune.output", "must be a scenario name (no path)", output)
        return Tuning(
            campaign=campaign, space=space,
            trials=chk.integer(tune.get("trials", 40), "tune.trials", low=1),
            batch=chk.integer(tune.get("batch", 4), "tune.batch", low=1),
            objectives=tuple(objectives),
            statistic=chk.choice(tune.get("statistic", "mean"), "tune.statistic", STATISTICS),
            sampler=chk.choice(tune.get("sampler", "tpe"), "tune.sampler", SAMPLERS),
            seed=chk.integer(tune.get("seed", 0), "tune.seed", low=0),
            output=output, source=source, heldout_seed=h_seed, heldout_cases=h_cases,
            quick=quick)


def _with_families(campaign: Campaign, families: list[ControllerSpec], names: Any
                   ) -> Campaign:
    """The campaign with ``families`` added to its scenario, its controllers in the order of
    ``tune.controllers`` (the families with the campaign's solver budget)."""
    from .spec import apply_budget

    scenario = campaign.scenario
    clash = [f.name for f in families if f.name in {s.name for s in scenario.controllers}]
    if clash:
        raise SettingsError("tune.families", f"names already in scenario {scenario.name}: "
                            + ", ".join(clash))
    scenario = scenario.replace(controllers=scenario.controllers + tuple(families))
    by_name = {s.name: s for s in campaign.controllers}
    by_name.update({f.name: apply_budget(f, campaign.budget) for f in families})
    if not isinstance(names, list) or any(n not in by_name for n in names):
        missing = [n for n in (names if isinstance(names, list) else []) if n not in by_name]
        raise SettingsError("tune.controllers", "not a controller of the scenario or of "
                            "tune.families: " + ", ".join(missing), names)
    return dataclasses.replace(campaign, scenario=scenario,
                               controllers=tuple(by_name[n] for n in names))


def load_tuning(name_or_path: str | Path) -> Tuning:
    """Load a tuning file by path (or shipped name in ``data/campaigns``).

    Parameters
    ----------
    name_or_path : str or Path

    Returns
    -------
    Tuning
    """
    doc = read_toml(name_or_path, "campaigns", TuneFileError)
    return tuning_from_dict(doc.data, doc.source, doc.base_dir)


# -- evaluation --------------------------------------------------------------------------------
def _suggest(trial: Any, space: dict[str, ParamRange], spec: ControllerSpec,
             labels: tuple[str, ...], band: np.ndarray) -> dict[str, Any]:
    values: dict[str, list[float]] = {}
    for key, rng in space.items():
        names = [f"{key}_{lab}" for lab in labels] if rng.per_axis else [key]
        values[key] = [trial.suggest_int(name, int(rng.low), int(rng.high), log=rng.log)
                       if rng.integer else trial.suggest_float(name, rng.low, rng.high,
                                                               log=rng.log)
                       for name in names]
    return _settings(spec, space, values, band)


def _objective_values(tuning: Tuning, rows: list[dict[str, Any]]) -> list[float] | None:
    if any(r["status"] != "ok" for r in rows):
        return None
    t_end = tuning.campaign.scenario.t_end
    out = []
    for o in tuning.objectives:
        v = np.array([float(r[o]) for r in rows])
        if o.startswith("T_d_"):  # never settled: the whole run
            v = np.where(np.isinf(v), t_end, v)
        elif o in WHOLE_RUN_RATE:  # never settled (no holding to measure): the whole run's rate
            whole = np.array([float(r[WHOLE_RUN_RATE[o]]) / t_end for r in rows])
            v = np.where(np.isnan(v), whole, v)
        if tuning.statistic == "mean":
            out.append(float(np.mean(v)))
        elif tuning.statistic == "median":
            out.append(quantile(v, 0.5))
        else:
            out.append(quantile(v, 0.9))
    return out


def run_key(spec: ControllerSpec) -> str:
    """The name under which a trial's runs are kept: the controller's name and a hash of its
    full settings (a resumed tuning finds the runs of a setting it has met before).

    Parameters
    ----------
    spec : ControllerSpec

    Returns
    -------
    str
    """
    text = json.dumps({"type": spec.type, **spec.settings.to_dict()}, sort_keys=True,
                      default=str)
    return f"{spec.name}@{hashlib.sha256(text.encode()).hexdigest()[:16]}"


class RunCache:
    """The runs of a tuning, kept in ``DIR/runs`` (a campaign directory of the tuning's
    cases whose rows are keyed by :func:`run_key`): a tuning that is interrupted, or loses a
    worker, resumes without running a trial twice.

    Parameters
    ----------
    tuning : Tuning
    directory : Path or None
        The tuning's output directory (``None``: nothing is kept).
    """

    def __init__(self, tuning: Tuning, directory: Path | None):
        from .runner import campaign_store, prepare_directory

        self.store = None
        self.reused = 0
        if directory is not None:
            runs = Path(directory) / "runs"
            prepare_directory(tuning.campaign, runs, "parquet")
            self.store = campaign_store(tuning.campaign, runs, "parquet")

    def rows(self, keys: list[tuple[int, str]]) -> dict[tuple[int, str], dict[str, Any]]:
        """The kept rows of ``keys`` (sound parts only).

        Parameters
        ----------
        keys : list of (case, run key)

        Returns
        -------
        dict
        """
        if self.store is None:
            return {}
        import pyarrow.parquet as pq

        out = {}
        for key in self.store.done_keys(keys):
            out[key] = pq.read_table(self.store.path / self.store.part_name(*key)
                                     ).to_pylist()[0]
        self.reused += len(out)
        return out

    def add(self, row: dict[str, Any]) -> None:
        """Keep one finished run.

        Parameters
        ----------
        row : dict
        """
        if self.store is not None:
            self.store.append(row)


def _evaluate(handle: Any, tuning: Tuning, specs: list[ControllerSpec], cache: RunCache
              ) -> list[tuple[list[float] | None, list[dict[str, Any]]]]:
    """Run every spec on every case (one batch), results in the order of ``specs``; runs
    kept in ``cache`` are not run again, and every finished run is kept there at once."""
    from ..tasks import drive

    keyed = [dataclasses.replace(spec, name=run_key(spec)) for spec in specs]
    cases = range(tuning.campaign.cases)
    rows = cache.rows([(i, k.name) for k in keyed for i in cases])
    tasks = [Task(tuning.campaign.scenario, case_inputs(tuning.campaign, i), k,
                  tuning.campaign.timeout)
             for k in keyed for i in cases if (i, k.name) not in rows]

    def keep(task: Task, row: dict[str, Any]) -> None:
        cache.add(row)
        rows[task.key] = row

    def lost(task: Task, exc: BaseException) -> None:
        rows[task.key] = {"status": "failed", "error": f"worker died running it ({exc})"}

    got = drive(handle, tasks, run_task, on_result=keep, on_lost=lost,
                describe=lambda t: f"case {t.inputs.case} {t.spec.name}")
    if got.left:
        raise TuningInterrupted(f"{got.left} runs could not be done ("
                                + "; ".join(got.notes[:3]) + "); re-run to resume")
    out = []
    for k in keyed:
        group = [rows[(i, k.name)] for i in cases]
        out.append((_objective_values(tuning, group), group))
    return out


class TuningInterrupted(CdprError):
    """Runs of a tuning could not be done (lost workers, a lost cluster); what is done is
    kept, and the same command resumes."""


@dataclass
class StudyResult:
    """The tuning of one controller.

    Attributes
    ----------
    controller : str
    trials : list of dict
        ``number``, ``params`` (settings), ``values`` (objectives, None if failed).
    pareto : list of int
        Trial numbers on the Pareto front.
    chosen : int or None
        The chosen trial.
    baseline : list of float or None
        The objectives of the scenario's own settings on the same cases.
    """

    controller: str
    trials: list[dict[str, Any]] = field(default_factory=list)
    pareto: list[int] = field(default_factory=list)
    chosen: int | None = None
    baseline: list[float] | None = None
    at_bound: list[str] = field(default_factory=list)

    @property
    def chosen_params(self) -> dict[str, Any] | None:
        """The settings of the chosen trial."""
        if self.chosen is None:
            return None
        return next(t["params"] for t in self.trials if t["number"] == self.chosen)


def choose(values: dict[int, list[float]], directions: list[str]) -> int | None:
    """The Pareto-optimal trial closest to the ideal point (objectives scaled over the front).

    Parameters
    ----------
    values : dict
        Trial number -> objective values (of the Pareto front).
    directions : list of str
        ``"minimize"`` / ``"maximize"`` per objective.

    Returns
    -------
    int or None
        The trial number (the lowest one among equals).
    """
    if not values:
        return None
    nums = sorted(values)
    V = np.array([values[k] for k in nums], float)
    V = np.where(np.array(directions) == "maximize", -V, V)
    lo, hi = V.min(axis=0), V.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    d = np.linalg.norm((V - lo) / span, axis=1)
    return nums[int(np.argmin(d))]


def _pareto(values: dict[int, list[float]], directions: list[str]) -> list[int]:
    sign = np.where(np.array(directions) == "maximize", -1.0, 1.0)
    items = {k: np.asarray(v, float) * sign for k, v in values.items()}
    front = []
    for k, v in items.items():
        dominated = any(np.all(w <= v) and np.any(w < v) for j, w in items.items() if j != k)
        if not dominated:
            front.append(k)
    return sorted(front)


def _study(handle: Any, tuning: Tuning, spec: ControllerSpec, quiet: bool,
           cache: RunCache) -> StudyResult:
    from ._deps import require

    optuna = require("optuna")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = (optuna.samplers.TPESampler(seed=tuning.seed, multivariate=True,
                                          constant_liar=True)
               if tuning.sampler == "tpe" else optuna.samplers.NSGAIISampler(seed=tuning.seed))
    study = optuna.create_study(directions=tuning.directions(), sampler=sampler,
                                study_name=f"{tuning.campaign.name}-{spec.name}")
    result = StudyResult(spec.name)
    result.baseline = _evaluate(handle, tuning, [spec], cache)[0][0]
    labels = tuning.campaign.labels
    tqdm = require("tqdm").tqdm
    bar = tqdm(total=tuning.trials, unit="trial", disable=quiet, desc=spec.name,
               dynamic_ncols=True)
    done = 0
    while done < tuning.trials:
        size = min(tuning.batch, tuning.trials - done)
        asked, specs, params = [], [], []
        for _ in range(size):
            trial = study.ask()
            p = _suggest(trial, tuning.space[spec.name], spec, labels,
                         tuning.campaign.scenario.settling_band)
            asked.append(trial)
            params.append(p)
            specs.append(spec.with_params(**p))
        for trial, p, (values, rows) in zip(asked, params, _evaluate(handle, tuning, specs, cache),
                                            strict=True):
            if values is None or not all(math.isfinite(v) for v in values):
                study.tell(trial, state=optuna.trial.TrialState.FAIL)
                errors = [r.get("error", "") for r in rows if r["status"] != "ok"]
                result.trials.append({"number": trial.number, "params": p, "values": None,
                                      "error": errors[0] if errors else "non-finite"})
            else:
                study.tell(trial, values)
                result.trials.append({"number": trial.number, "params": p,
                                      "values": values, "raw": dict(trial.params)})
        done += size
        bar.update(size)
    bar.close()
    ok = {t["number"]: t["values"] for t in result.trials if t["values"] is not None}
    result.pareto = _pareto(ok, tuning.directions())
    result.chosen = choose({k: ok[k] for k in result.pareto}, tuning.directions())
    if result.chosen is not None:
        raw = next(t["raw"] for t in result.trials if t["number"] == result.chosen)
        result.at_bound = at_bound(raw, tuning.space[spec.name], labels)
    return result


#: A chosen value within this share of its range (log range when sampled on a log scale) of
#: a bound counts as "at the bound".
BOUND_SHARE = 0.01


def at_bound(raw: dict[str, float], space: dict[str, ParamRange],
             labels: tuple[str, ...]) -> list[str]:
    """The sampled values that sit at a bound of their search range, described.

    Parameters
    ----------
    raw : dict
        Optuna's parameters of a trial (``K_f_theta``, ``on``, ...).
    space : dict
        Field -> :class:`ParamRange`.
    labels : tuple of str
        Pose axis names (for per-axis fields).

    Returns
    -------
    list of str
        E.g. ``"dead_zone_theta = 0.5 at the upper bound 0.5"``; empty when none is.
    """
    out = []
    for key, rng in space.items():
        names = [f"{key}_{lab}" for lab in labels] if rng.per_axis else [key]
        for name in names:
            if name not in raw:
                continue
            v = float(raw[name])
            f = ((math.log(v) - math.log(rng.low)) / (math.log(rng.high) - math.log(rng.low))
                 if rng.log else (v - rng.low) / (rng.high - rng.low))
            if f <= BOUND_SHARE:
                out.append(f"{name} = {v:.4g} at the lower bound {rng.low:g}")
            elif f >= 1.0 - BOUND_SHARE:
                out.append(f"{name} = {v:.4g} at the upper bound {rng.high:g}")
    return out


# -- outputs -----------------------------------------------------------------------------------
def _toml_value(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, float):
        return float(f"{v:.6g}")
    if isinstance(v, list):
        return [_toml_value(x) for x in v]
    return v


def write_tuned_scenario(tuning: Tuning, tuned: dict[str, dict[str, Any]], path: Path,
                         header: str = "") -> Path:
    """The base scenario's file with the tuned settings, as a new scenario file.

    Parameters
    ----------
    tuning : Tuning
    tuned : dict
        Controller name -> changed settings.
    path : Path
        The ``.toml`` file to write.
    header : str
        Comment lines put at the top.

    Returns
    -------
    Path

    Raises
    ------
    CdprError
        The written file does not load back as a scenario.
    """
    from ..scenario import ScenarioFileError, load_scenario
    from ._toml import dumps
    campaign = tuning.campaign
    ref = campaign.scenario_ref
    base_dir = Path(campaign.source).parent if Path(campaign.source).exists() else None
    ref_path = ref if base_dir is None or not (ref.endswith(".toml") or "/" in ref) \
        else str(base_dir / ref)
    doc = read_toml(ref_path, "scenarios", ScenarioFileError)
    data = json.loads(json.dumps(doc.data))  # a deep copy
    robot = data.get("robot")
    if doc.base_dir is not None and isinstance(robot, str) and (
            robot.endswith(".toml") or "/" in robot):
        # relative to the written file, so that the project can be moved as a whole
        data["robot"] = os.path.relpath((doc.base_dir / robot).resolve(),
                                        path.parent.resolve())
    data["name"] = tuning.output
    data["description"] = (f"{campaign.scenario.name} with " + ", ".join(tuned)
                           + f" tuned by cdpr-damping tune ({tuning.source})")
    have = {t.get("name") for t in data.get("controllers", [])}
    for spec in campaign.scenario.controllers:  # the study's families, as tables
        if spec.name not in have:
            data.setdefault("controllers", []).append(
                {"name": spec.name, "type": spec.type,
                 **{k: _toml_value(v) for k, v in spec.params.items()
                    if v is not None and v != {}}})
    for table in data.get("controllers", []):
        if table.get("name") in tuned:
            for key, value in tuned[table["name"]].items():
                table[key] = _toml_value(value)
    text = dumps(data)
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + ("\n" if lines else "") + text)
    try:
        load_scenario(path)
    except CdprError as exc:  # pragma: no cover - a bug, not a user error
        raise CdprError(f"the tuned scenario {path} does not load: {exc}") from exc
    return path


#: Units of the objectives on the Pareto plot's axes (the result table's units otherwise).
OBJECTIVE_UNITS = {"gas_s": "thruster-s", "J_cl": "MPC cost units", "T_d_worst": "s",
                   "N_s": "count", "gas_Ns": "N s"}


def objective_label(tuning: Tuning, objective: str) -> str:
    """An axis label for an objective: the statistic, the name and the unit.

    Parameters
    ----------
    tuning : Tuning
    objective : str

    Returns
    -------
    str
        E.g. ``"mean gas_s [thruster-s]"``.
    """
    units = {c.name: c.unit for c in metric_columns(tuning.campaign.labels)}
    unit = OBJECTIVE_UNITS.get(objective) or units.get(objective) or "-"
    return f"{tuning.statistic} {objective} [{unit}]"


def pareto_figure(tuning: Tuning, results: list[StudyResult]) -> Any:
    """The figure of :func:`plot_pareto` (not written).

    Parameters
    ----------
    tuning : Tuning
    results : list of StudyResult

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    from ..report import controller_style

    ox, oy = (tuning.objectives + tuning.objectives)[:2] if len(tuning.objectives) == 1 \
        else tuning.objectives[:2]
    fig = Figure(figsize=(5.6 * len(results), 5.0))
    axes = fig.subplots(1, len(results), squeeze=False)
    for ax, res in zip(axes.flat, results, strict=True):
        st = controller_style(res.controller)
        ok = [t for t in res.trials if t["values"] is not None]

        def xy(values: list[float]) -> tuple[float, float]:
            return values[0], values[min(1, len(values) - 1)]

        xs = [xy(t["values"])[0] for t in ok]
        ys = [xy(t["values"])[1] for t in ok]
        ax.scatter(xs, ys, s=16, color="0.7", label=f"trials ({len(ok)}), numbered", zorder=2)
        for t, x, y in zip(ok, xs, ys, strict=True):
            ax.annotate(str(t["number"]), (x, y), xytext=(3, 3), textcoords="offset points",
                        fontsize=6, color="0.35")
        front = sorted((t for t in ok if t["number"] in res.pareto),
                       key=lambda t: t["values"][0])
        fx = [xy(t["values"])[0] for t in front]
        fy = [xy(t["values"])[1] for t in front]
        ax.plot(fx, fy, color=st.color, lw=1.2, drawstyle="steps-post", zorder=3)
        ax.plot(fx, fy, ls="none", marker=st.marker, ms=8, color=st.color, zorder=5,
                label=f"Pareto front ({len(front)})")
        if res.chosen is not None:
            c = next(t for t in ok if t["number"] == res.chosen)
            # hollow, so that a front of one point stays visible under it
            ax.plot(*xy(c["values"]), "*", ms=20, mfc="none", mec="k", mew=1.4, zorder=6,
                    label=f"chosen (trial {res.chosen})")
        if res.baseline is not None:
            ax.plot(*xy(res.baseline), "X", color="0.15", ms=9, mec="w", zorder=4,
                    label="scenario's settings")
        if xs and min(xs) > 0 and max(xs) / min(xs) > 20:
            ax.set_xscale("log")
        ax.set_xlabel(objective_label(tuning, ox))
        ax.set_ylabel(objective_label(tuning, oy))
        ax.set_title(f"{res.controller}: {tuning.campaign.cases} cases, "
                     f"{tuning.campaign.scenario.t_end:g} s", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2,
                  frameon=False)
    fig.tight_layout()
    return fig


def plot_pareto(tuning: Tuning, results: list[StudyResult], path: Path) -> Path:
    """Trials (numbered), Pareto front, chosen point and the untuned baseline, a panel per
    controller, in the controller's colour and marker; axes with the objectives' units.

    Parameters
    ----------
    tuning : Tuning
    results : list of StudyResult
    path : Path

    Returns
    -------
    Path
    """
    from ..report import save_figure

    return save_figure(pareto_figure(tuning, results), path, dpi=110, layout=False)


def _fmt_values(v: list[float] | None) -> str:
    return "failed" if v is None else ", ".join(f"{x:.4g}" for x in v)


@dataclass
class TuningResult:
    """What a tuning produced.

    Attributes
    ----------
    tuning : Tuning
    studies : list of StudyResult
    written : list of Path
    reused : int
        Runs found done in ``DIR/runs`` (a resumed tuning) instead of run.
    """

    tuning: Tuning
    studies: list[StudyResult]
    written: list[Path] = field(default_factory=list)
    reused: int = 0

    @property
    def failures(self) -> list[str]:
        """One line per controller none of whose trials succeeded, with the first error.

        Returns
        -------
        list of str
        """
        out = []
        for s in self.studies:
            if s.chosen is None:
                errors = [t.get("error", "") for t in s.trials if t["values"] is None]
                first = next((e for e in errors if e), "no error recorded")
                out.append(f"every one of the {len(s.trials)} trials of {s.controller} "
                           f"failed; the first: {first}")
        return out

    def text(self) -> str:
        """A summary: per controller, the baseline and the chosen trial's objectives.

        Returns
        -------
        str
        """
        obj = ", ".join(self.tuning.objectives)
        lines = [f"tuning {self.tuning.campaign.name}: {self.tuning.trials} trials per "
                 f"controller on {self.tuning.campaign.cases} cases; objectives "
                 f"({self.tuning.statistic}): {obj}"]
        for s in self.studies:
            chosen = next((t for t in s.trials if t["number"] == s.chosen), None)
            values = chosen["values"] if chosen else None
            pick = (f"chosen trial {s.chosen} {_fmt_values(values)}" if chosen
                    else "no trial succeeded")
            lines.append(f"  {s.controller}: scenario's settings {_fmt_values(s.baseline)}; "
                         f"{pick}; Pareto front of {len(s.pareto)}")
            if chosen:
                for k, v in chosen["params"].items():
                    lines.append(f"      {k} = {json.dumps(_toml_value(v))}")
            for note in s.at_bound:
                lines.append(f"  warning: {s.controller}'s chosen {note} of its search range: "
                             "the best value may lie outside it; widen the range in "
                             "[tune.space] and tune again")
        return "\n".join(lines)


def run_tuning(tuning: Tuning, directory: Path, executor: str = "process",
               workers: int | None = None, quiet: bool = False) -> TuningResult:
    """Tune every controller of ``tuning``; write trials, the Pareto PNG and the scenario.

    Parameters
    ----------
    tuning : Tuning
    directory : Path
        Output: ``trials.json``, ``pareto.png``, ``<output>.toml``, and ``runs/`` (every run,
        kept as it finishes: the same call resumes an interrupted tuning).
    executor : str
        See :func:`~cdpr_damping.campaign.executors.open_executor`.
    workers : int, optional
    quiet : bool

    Returns
    -------
    TuningResult

    Raises
    ------
    TuningInterrupted
        Runs could not be done (lost workers); the finished ones are kept.
    """
    directory = Path(directory)
    cache = RunCache(tuning, directory)
    studies = []
    with open_executor(executor, workers) as handle:
        try:
            for spec in tuning.campaign.controllers:
                studies.append(_study(handle, tuning, spec, quiet, cache))
        except KeyboardInterrupt:
            handle.terminate()
            raise
    result = TuningResult(tuning, studies, reused=cache.reused)
    trials_path = directory / "trials.json"
    trials_path.write_text(json.dumps(
        {"source": tuning.source, "objectives": list(tuning.objectives),
         "directions": tuning.directions(), "statistic": tuning.statistic,
         "cases": tuning.campaign.cases, "seed": tuning.seed,
         "campaign": tuning.campaign.to_dict(),
         "studies": [dataclasses.asdict(s) for s in studies]}, indent=1, default=str) + "\n")
    result.written.append(trials_path)
    result.written.append(plot_pareto(tuning, studies, directory / "pareto.png"))
    tuned = {s.controller: s.chosen_params for s in studies if s.chosen_params is not None}
    if tuned:
        header = (f"{tuning.output}: written by cdpr-damping tune from {tuning.source}.\n"
                  f"Chosen (Pareto point nearest the ideal) on {tuning.campaign.cases} cases, "
                  f"objectives {', '.join(tuning.objectives)} ({tuning.statistic}).")
        result.written.append(write_tuned_scenario(tuning, tuned,
                                                   directory / f"{tuning.output}.toml", header))
    return result
