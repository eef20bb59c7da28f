"""The inputs of each case: a pure function of the campaign's seed and the case index.

Case ``i`` draws from ``numpy.random.SeedSequence(seed).spawn(cases)[i]`` (built directly as
``SeedSequence(seed, spawn_key=(i,))``, which is the same sequence whatever ``cases`` is), and
each sampled quantity from its own child stream keyed by the quantity's name, so that adding a
quantity to a campaign does not change the draws of the others, and nothing depends on the
worker, the order or the executor that runs the case.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..scenario import Scenario
from .spec import Box, Campaign, EnergySample, Fixed, Range

__all__ = ["CaseInputs", "apply_inputs", "case_inputs", "case_seed_sequence", "energy_state",
           "linear_energy"]


def case_seed_sequence(seed: int, case: int) -> np.random.SeedSequence:
    """The seed sequence of case ``case``: ``SeedSequence(seed).spawn(n)[case]`` for any n.

    Parameters
    ----------
    seed : int
        The campaign's seed.
    case : int
        Case index, from 0.

    Returns
    -------
    numpy.random.SeedSequence
    """
    return np.random.SeedSequence(seed, spawn_key=(case,))


def _stream(seed: int, case: int, quantity: str) -> np.random.Generator:
    """The generator of one sampled quantity of one case (its own child stream)."""
    parent = case_seed_sequence(seed, case)
    key = zlib.crc32(quantity.encode())
    return np.random.default_rng(np.random.SeedSequence(
        parent.entropy, spawn_key=(*parent.spawn_key, key)))


def _draw(rng: np.random.Generator, r: Range | Box | Fixed) -> Any:
    if isinstance(r, Fixed):
        return r.value
    if isinstance(r, Range):
        return r.low if r.fixed else float(rng.uniform(r.low, r.high))
    u = rng.uniform(size=len(r.low))
    return r.low + u * (r.high - r.low)


_MATRICES: dict[int, tuple[Any, np.ndarray, np.ndarray]] = {}


def _matrices(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """``K_x`` and ``M`` of the scenario's robot (linearised once per robot object)."""
    from ..linear import linearize

    robot = scenario.robot
    hit = _MATRICES.get(id(robot))
    if hit is None or hit[0] is not robot:
        lm = linearize(robot)
        if len(_MATRICES) > 16:
            _MATRICES.clear()
        hit = _MATRICES[id(robot)] = (robot, np.asarray(lm.K_x, float), np.asarray(lm.M, float))
    return hit[1], hit[2]


def linear_energy(scenario: Scenario, dx: np.ndarray, xdot: np.ndarray) -> float:
    """The linear model's energy ``1/2 dx' K_x dx + 1/2 xdot' M xdot`` in J.

    Parameters
    ----------
    scenario : Scenario
    dx : ndarray, shape (n,)
        Pose deviation, m and rad.
    xdot : ndarray, shape (n,)
        Rates, m/s and rad/s.

    Returns
    -------
    float
    """
    K, M = _matrices(scenario)
    K = 0.5 * (K + K.T)
    return float(0.5 * dx @ K @ dx + 0.5 * xdot @ M @ xdot)


def _sqrt_inv(S: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (S + S.T))
    if w.min() <= 0:
        raise ValueError("the energy sample needs a positive definite stiffness K_x and mass M")
    return V @ np.diag(1.0 / np.sqrt(w)) @ V.T


def energy_state(scenario: Scenario, energy: EnergySample, level: float,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A state of linear-model energy ``level`` in a uniformly random direction.

    ``w = [K^(1/2) dx; M^(1/2) xdot]`` is drawn uniform on the sphere ``|w|^2 = 2 level``
    (over the parts chosen by ``energy.state``), then mapped back.

    Parameters
    ----------
    scenario : Scenario
    energy : EnergySample
    level : float
        Energy, J.
    rng : numpy.random.Generator

    Returns
    -------
    tuple of ndarray
        ``dx`` (m, rad) and ``xdot`` (m/s, rad/s).
    """
    K, M = _matrices(scenario)
    n = scenario.robot.n
    parts = {"pose": 1, "velocity": 1, "both": 2}[energy.state]
    z = rng.standard_normal(parts * n)
    w = z / np.linalg.norm(z) * np.sqrt(2.0 * level)
    dx, xdot = np.zeros(n), np.zeros(n)
    if energy.state == "pose":
        dx = _sqrt_inv(K) @ w
    elif energy.state == "velocity":
        xdot = _sqrt_inv(M) @ w
    else:
        dx, xdot = _sqrt_inv(K) @ w[:n], _sqrt_inv(M) @ w[n:]
    return dx, xdot


@dataclass(frozen=True, eq=False)
class CaseInputs:
    """What case ``case`` changes in the base scenario (everything drawn).

    Attributes
    ----------
    case : int
    dx0, xdot0 : ndarray or None
        Initial deviation (m, rad) and rates (m/s, rad/s); ``None``: the scenario's.
    energy : float or None
        Linear-model energy of the initial state, J (when drawn by energy level).
    kick : dict or None
        ``{"t": s, "duration": s, "wrench": ndarray (n,)}``.
    fault : dict or None
        ``{"valve": int, "kind": str, "t": s, "factor": float}``.
    sections : dict
        ``{section: {field: value}}`` changes of settings sections (plant, sensor, ...).
    seeds : dict
        ``{section: seed}`` of the random sections.
    """

    case: int
    dx0: np.ndarray | None = None
    xdot0: np.ndarray | None = None
    energy: float | None = None
    kick: dict[str, Any] | None = None
    fault: dict[str, Any] | None = None
    sections: dict[str, dict[str, Any]] = field(default_factory=dict)
    seeds: dict[str, int] = field(default_factory=dict)

    def columns(self, labels: tuple[str, ...]) -> dict[str, Any]:
        """The inputs as flat result columns (``dx0_y``, ``kick_t``, ``plant_mass``, ...).

        Parameters
        ----------
        labels : tuple of str
            Pose axis labels.

        Returns
        -------
        dict
        """
        out: dict[str, Any] = {}
        for name in ("dx0", "xdot0"):
            value = getattr(self, name)
            if value is not None:
                out.update({f"{name}_{lab}": float(v) for lab, v in zip(labels, value,
                                                                        strict=True)})
        if self.energy is not None:
            out["energy_J"] = float(self.energy)
        if self.kick is not None:
            out["kick_t"] = float(self.kick["t"])
            out["kick_duration"] = float(self.kick["duration"])
            out.update({f"kick_wrench_{lab}": float(v)
                        for lab, v in zip(labels, self.kick["wrench"], strict=True)})
        if self.fault is not None:
            out.update(fault_valve=int(self.fault["valve"]), fault_kind=str(self.fault["kind"]),
                       fault_t=float(self.fault["t"]), fault_factor=float(self.fault["factor"]))
        for section, fields in self.sections.items():
            for fname, value in fields.items():
                if isinstance(value, str):  # a fixed value (Fixed): text, as TOML writes it
                    out[f"{section}_{fname}"] = value
                elif isinstance(value, bool | list | tuple | dict):
                    out[f"{section}_{fname}"] = json.dumps(value)
                elif np.ndim(value):
                    out.update({f"{section}_{fname}_{j}": float(v)
                                for j, v in enumerate(np.ravel(value))})
                else:
                    out[f"{section}_{fname}"] = float(value)
        for section, seed in self.seeds.items():
            out[f"seed_{section}"] = int(seed)
        return out


def case_inputs(campaign: Campaign, case: int) -> CaseInputs:
    """Draw the inputs of case ``case`` (a pure function of ``(campaign.seed, case)``).

    Parameters
    ----------
    campaign : Campaign
    case : int
        Case index, ``0 <= case``.

    Returns
    -------
    CaseInputs
    """
    if case < 0:
        raise ValueError(f"case index must be >= 0, got {case}")
    sample, seed, scenario = campaign.sample, campaign.seed, campaign.scenario
    dx0 = xdot0 = None
    energy = None
    if sample.energy is not None:
        level = _draw(_stream(seed, case, "energy.level"), sample.energy.level)
        dx_e, xdot_e = energy_state(scenario, sample.energy, level,
                                    _stream(seed, case, "energy.direction"))
        dx0, xdot0 = dx_e, xdot_e  # the part without energy is zero, not the scenario's
    if sample.dx0 is not None:
        dx0 = _draw(_stream(seed, case, "dx0"), sample.dx0)
    if sample.xdot0 is not None:
        xdot0 = _draw(_stream(seed, case, "xdot0"), sample.xdot0)
    if sample.energy is not None or sample.dx0 is not None or sample.xdot0 is not None:
        energy = linear_energy(scenario, scenario.dx0 if dx0 is None else dx0,
                               scenario.xdot0 if xdot0 is None else xdot0)
    kick = None
    if sample.kick is not None:
        k = sample.kick
        kick = {"t": _draw(_stream(seed, case, "kick.t"), k.t),
                "duration": _draw(_stream(seed, case, "kick.duration"), k.duration),
                "wrench": _draw(_stream(seed, case, "kick.wrench"), k.wrench)}
    fault = None
    if sample.fault is not None:
        f = sample.fault
        fault = {"valve": f.valve[int(_stream(seed, case, "fault.valve").integers(len(f.valve)))],
                 "kind": f.kind[int(_stream(seed, case, "fault.kind").integers(len(f.kind)))],
                 "t": _draw(_stream(seed, case, "fault.t"), f.t),
                 "factor": _draw(_stream(seed, case, "fault.factor"), f.factor)}
    sections = {s: {f: _draw(_stream(seed, case, f"{s}.{f}"), r) for f, r in fields.items()}
                for s, fields in sample.sections.items()}
    seeds = {s: int(_stream(seed, case, f"seed:{s}").integers(0, 2**31 - 1))
             for s in campaign.seeded_sections}
    return CaseInputs(case=case, dx0=dx0, xdot0=xdot0, energy=energy, kick=kick, fault=fault,
                      sections=sections, seeds=seeds)


def _kick(kick: dict[str, Any]) -> Any:
    """The :class:`~cdpr_damping.disturbances.Kick` of a case."""
    from ..disturbances import Kick

    return Kick(t=kick["t"], duration=kick["duration"], wrench=kick["wrench"].tolist())


def apply_inputs(scenario: Scenario, inputs: CaseInputs) -> Scenario:
    """The base scenario with a case's inputs (a validated copy).

    Parameters
    ----------
    scenario : Scenario
    inputs : CaseInputs

    Returns
    -------
    Scenario
    """
    changes: dict[str, Any] = {}
    if inputs.dx0 is not None:
        changes["dx0"] = inputs.dx0
    if inputs.xdot0 is not None:
        changes["xdot0"] = inputs.xdot0
    if inputs.kick is not None:
        changes["kicks"] = (*scenario.kicks, _kick(inputs.kick))  # after the scenario's own
    if inputs.fault is not None:
        from ..valves import FaultSettings

        f = inputs.fault
        extra = FaultSettings(valve=f["valve"], kind=f["kind"], t=f["t"],
                              **({"factor": f["factor"]}
                                 if f["kind"] in ("degraded", "intermittent") else {}))
        changes["faults"] = (*scenario.faults, extra)
    sections: dict[str, dict[str, Any]] = {}
    for name, fields in inputs.sections.items():
        sections.setdefault(name, {}).update(
            {f: (v.tolist() if isinstance(v, np.ndarray) else v) for f, v in fields.items()})
    for name, seed in inputs.seeds.items():
        sections.setdefault(name, {})["seed"] = seed
    for name, fields in sections.items():
        changes[name] = getattr(scenario, name).replace(**fields)
    return scenario.replace(**changes) if changes else scenario
