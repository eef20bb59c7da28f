"""One definition of "run a scenario's controllers and score them".

``compare`` (the CLI), sweeps, campaigns and the real-time run all go through this module:

* :func:`run_open_loop` and :func:`run_controller` simulate a scenario without and with one
  of its controllers (settings overrides allowed, validated);
* :func:`score` turns run logs into Table 3 :class:`~cdpr_damping.metrics.Metrics` against
  the open loop, with the closed-loop cost J_cl under the scenario's MPC weights;
* :func:`compare` does both for every (or some) controller, plus reference rows (the MPC
  solved by another backend, or a saved run log of one);
* :func:`with_budget` is the one definition of how an MPC's per-step deadline is enforced
  off line: by default (``budget = "work"``) as the deterministic solver work budget that
  deadline is worth (:func:`cdpr_damping.solvers.bnb.work_for_deadline`: the same length
  for binary inputs, 80 % of it for on-time inputs), so that a comparison gives the same
  table on any machine and any load; the wall clock (``budget = "wall"``) is the explicit
  choice for real-time behaviour.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from .controllers.registry import ControllerSpec
from .errors import NotFoundError, SettingsError
from .metrics import Metrics, evaluate
from .runlog import RunLog
from .scenario import Scenario

__all__ = ["BUDGETS", "Comparison", "compare", "reference_plan", "reference_runs",
           "disturbance_time", "run_controller", "run_open_loop", "score", "select",
           "with_budget"]

#: How an MPC's per-step deadline (``time_limit``) is enforced off line: ``"work"`` (the
#: default of :func:`compare` and of campaigns), the deterministic work budget of the same
#: length in nominal seconds; ``"wall"``, the wall clock.
BUDGETS: tuple[str, ...] = ("work", "wall")

#: A progress callback factory: ``progress(label) -> (fraction -> None)`` or ``None``.
ProgressFactory = Callable[[str], Callable[[float], None]] | None

OPEN_LOOP = "open-loop"


def _progress(factory: ProgressFactory, label: str) -> Callable[[float], None] | None:
    return None if factory is None else factory(label)


def run_open_loop(scenario: Scenario, progress: ProgressFactory = None) -> RunLog:
    """The uncontrolled run of ``scenario`` (valves closed): the reference of every row.

    Parameters
    ----------
    scenario : Scenario
    progress : callable, optional
        Progress factory ``label -> callback``.

    Returns
    -------
    RunLog
    """
    return scenario.simulate(None, progress=_progress(progress, OPEN_LOOP),
                             meta={"scenario": scenario.name})


def run_controller(scenario: Scenario, spec: ControllerSpec | str,
                   progress: ProgressFactory = None, **changes: Any) -> RunLog:
    """Run one controller of ``scenario`` on the plant.

    Parameters
    ----------
    scenario : Scenario
    spec : ControllerSpec or str
        The controller, or the name of one of the scenario's.
    progress : callable, optional
        Progress factory ``label -> callback``.
    **changes
        Settings of the controller to change for this run (validated), e.g. ``solver``.

    Returns
    -------
    RunLog
        With the controller's settings in ``meta["params"]``.
    """
    if isinstance(spec, str):
        spec = scenario.controller(spec)
    if changes:
        spec = spec.with_params(**changes)
    meta = {"scenario": scenario.name, "type": spec.type, "params": spec.params}
    return scenario.simulate(spec.build(), meta=meta, progress=_progress(progress, spec.name))


def score(scenario: Scenario, logs: Sequence[RunLog], open_loop: RunLog) -> list[Metrics]:
    """Table 3 metrics of each log against the open loop, J_cl under the scenario's weights,
    T_d in the scenario's settling band, the damping cost from its disturbance.

    Parameters
    ----------
    scenario : Scenario
    logs : sequence of RunLog
        Runs of the scenario (the open loop may be among them).
    open_loop : RunLog
        The uncontrolled run of the same scenario.

    Returns
    -------
    list of Metrics
    """
    T_max = scenario.robot.T_max if scenario.robot.n_a else 0.0
    return [evaluate(log, open_loop, tol=scenario.settling_band, T_max=T_max,
                     weights=scenario.cost_weights, t_disturbance=disturbance_time(scenario))
            for log in logs]


def disturbance_time(scenario: Scenario) -> float:
    """When the scenario's disturbance happens: its last kick's start within the run, s
    (0 without kicks: the initial deviation is the disturbance).

    Parameters
    ----------
    scenario : Scenario

    Returns
    -------
    float
    """
    starts = [k.t for k in scenario.kicks if k.t < scenario.t_end]
    return float(max(starts)) if starts else 0.0


def select(scenario: Scenario, only: Sequence[str] | None) -> list[ControllerSpec]:
    """The scenario's controllers named in ``only`` (all when ``None``), in file order.

    Parameters
    ----------
    scenario : Scenario
    only : sequence of str or None
        Names (exact, else case-insensitive).

    Returns
    -------
    list of ControllerSpec

    Raises
    ------
    NotFoundError
        A name the scenario does not have (its controllers are listed).
    """
    if only is None:
        return list(scenario.controllers)
    chosen = {scenario.controller(name).name for name in only}
    return [s for s in scenario.controllers if s.name in chosen]


@dataclass
class Comparison:
    """The runs of a comparison and their metrics (open loop first).

    Attributes
    ----------
    scenario : Scenario
    logs : list of RunLog
    metrics : list of Metrics
    """

    scenario: Scenario
    logs: list[RunLog]
    metrics: list[Metrics]


def reference_plan(scenario: Scenario, reference: str) -> list[ControllerSpec] | RunLog:
    """Check a reference request before anything runs: the specs to run, or the saved log.

    Parameters
    ----------
    scenario : Scenario
    reference : str
        ``SOLVER[:SECONDS]`` (default 0.5 s per step): the scenario's MPC rows solved by
        another backend; or the path of a saved run log (``.npz``) of an MPC run of this
        scenario.

    Returns
    -------
    list of ControllerSpec or RunLog

    Raises
    ------
    SettingsError
        A log of another robot or duration, a log that is not an MPC's, a bad time or solver.
    NotFoundError
        A log file that does not exist.
    """
    if reference.endswith(".npz"):
        path = Path(reference)
        if not path.is_file():
            raise NotFoundError(f"reference log {reference} does not exist")
        log = RunLog.load(path)
        if log.robot != scenario.robot.name or abs(log.t_end - scenario.t_end) > 1e-9:
            raise SettingsError("reference", f"log {reference} is a run of {log.robot} over "
                                f"{log.t_end:g} s, not of scenario {scenario.name}")
        params = log.meta.get("params", {})
        if log.meta.get("type") not in (None, "mpc") or "solver" not in params:
            raise SettingsError("reference", f"log {reference} is not a run of an MPC "
                                f"(controller {log.controller!r})")
        log.controller = (f"{log.controller} ({params['solver']} "
                          f"{params.get('time_limit')} s, saved)")
        return log
    solver, _, limit_text = reference.partition(":")
    try:
        limit = float(limit_text) if limit_text else 0.5
    except ValueError as exc:
        raise SettingsError("reference", "must be SOLVER[:SECONDS] or a .npz log",
                            reference) from exc
    if not (math.isfinite(limit) and limit > 0):
        raise SettingsError("reference", "the reference solver's time per step must be a "
                            "finite number of seconds > 0 (a reference solved to optimality "
                            "can take hours)", reference)
    mpcs = [s for s in scenario.controllers if s.type == "mpc"]
    if not mpcs:
        raise SettingsError("reference", f"scenario {scenario.name} has no MPC to re-solve")
    specs = []
    for spec in mpcs:
        try:
            ref = spec.with_params(solver=solver, time_limit=limit)
        except SettingsError as err:
            raise err.within("reference") from err
        specs.append(replace(ref, name=f"{spec.name} ({solver} {limit:g} s)"))
    return specs


def reference_runs(scenario: Scenario, reference: str | list[ControllerSpec] | RunLog,
                   progress: ProgressFactory = None) -> list[RunLog]:
    """Reference rows: the scenario's MPC rows solved by another backend, or a saved log.

    Parameters
    ----------
    scenario : Scenario
    reference : str, list of ControllerSpec or RunLog
        A request (see :func:`reference_plan`) or its checked plan.
    progress : callable, optional
        Progress factory ``label -> callback``.

    Returns
    -------
    list of RunLog
    """
    plan = reference_plan(scenario, reference) if isinstance(reference, str) else reference
    if isinstance(plan, RunLog):
        return [plan]
    logs = []
    for spec in plan:
        log = run_controller(scenario, spec, progress)
        log.meta["reference"] = True
        logs.append(log)
    return logs


def with_budget(spec: ControllerSpec, budget: str = "work") -> ControllerSpec:
    """The controller with its MPC deadline enforced as ``budget`` says.

    Parameters
    ----------
    spec : ControllerSpec
    budget : {"work", "wall"}
        ``"work"``: an MPC's per-step ``time_limit`` becomes the deterministic
        ``work_limit`` it is worth (nominal s; for bnb
        :func:`~cdpr_damping.solvers.bnb.work_for_deadline`: the same length for binary
        inputs, 80 % of it for on-time inputs, so that the step fits the deadline at p99
        outside the machine's slow phases, measured by ``benchmarks/step_time.py``)
        and no wall-clock limit is left, so the plans are the same on any machine and any
        load; ``"wall"``: unchanged.

    Returns
    -------
    ControllerSpec
        ``spec`` itself when there is nothing to change (not an MPC, ``"wall"``, no
        deadline).

    Raises
    ------
    SettingsError
        An unknown ``budget``, or ``"work"`` with a backend that has no deterministic work
        budget (``daqp``: use the wall clock).
    """
    if budget not in BUDGETS:
        raise SettingsError("budget", f"must be one of {', '.join(BUDGETS)}", budget)
    if spec.type != "mpc" or budget == "wall":
        return spec
    settings = spec.settings
    limit = settings.time_limit  # type: ignore[attr-defined]
    if limit is None:
        return spec
    if settings.solver == "daqp":  # type: ignore[attr-defined]
        raise SettingsError("budget", f"controller {spec.name}: solver 'daqp' has no "
                            "deterministic work budget; use the wall clock (--budget wall or "
                            "--time-limit S)", budget)
    if settings.solver == "bnb":  # type: ignore[attr-defined]
        from .solvers.bnb import work_for_deadline

        limit = work_for_deadline(limit, semi=settings.input == "on-time")  # type: ignore[attr-defined]
    return spec.with_params(work_limit=limit, time_limit=None)


def compare(scenario: Scenario, only: Sequence[str] | None = None,
            mpc_changes: dict[str, Any] | None = None, reference: str | None = None,
            progress: ProgressFactory = None, budget: str = "work") -> Comparison:
    """Run the open loop and the scenario's controllers, score every run (Table 3).

    Parameters
    ----------
    scenario : Scenario
    only : sequence of str, optional
        Names of the controllers to run (default: all).
    mpc_changes : dict, optional
        Settings changed on every MPC row (e.g. ``{"solver": "gurobi"}``), validated before
        any run starts.
    reference : str, optional
        Reference rows, see :func:`reference_runs`.
    progress : callable, optional
        Progress factory ``label -> callback``.
    budget : {"work", "wall"}
        How the MPC rows' deadline is enforced (see :func:`with_budget`), after
        ``mpc_changes`` apply: by default the deterministic work budget, the same table on
        any machine; ``"wall"`` for the wall-clock deadline.

    Returns
    -------
    Comparison
    """
    specs = select(scenario, only)  # everything checked before the first run
    if mpc_changes:
        specs = [s.with_params(**mpc_changes) if s.type == "mpc" else s for s in specs]
    specs = [with_budget(s, budget) for s in specs]
    plan = reference_plan(scenario, reference) if reference else None
    open_loop = run_open_loop(scenario, progress)
    logs = [open_loop] + [run_controller(scenario, s, progress) for s in specs]
    if plan is not None:
        logs.extend(reference_runs(scenario, plan, progress))
    return Comparison(scenario, logs, score(scenario, logs, open_loop))
