"""Controllers: one interface (:class:`Controller`), the two-stage controllers and the MPC.

* :mod:`.base`: :class:`Controller` protocol, :class:`ValveCommand`, :class:`OpenLoop`.
* :mod:`.modulation`: :class:`PWM` and :class:`SchmittTrigger` (thrusts -> valve commands).
* :mod:`.two_stage`: velocity feedback + thrust allocation + modulation (paper Sec. 3.1).
* :mod:`.mpc`: MIQP-based MPC allocation (paper Sec. 3.2).
* :mod:`.registry`: the controller types a scenario names, :class:`ControllerSpec`.

Each controller family has one settings dataclass (:class:`TwoStageSettings`,
:class:`MPCSettings`), the single definition of its parameters, defaults and rules.
"""

from .base import Controller, OpenLoop, ValveCommand
from .modulation import PWM, Modulator, SchmittTrigger
from .mpc import MPCController, MPCSettings, condense
from .registry import CONTROLLER_TYPES, ControllerSpec
from .two_stage import (
    TwoStageController,
    TwoStageSettings,
    allocate,
    positive_null_vector,
    two_stage_pwm,
    two_stage_schmitt,
)

__all__ = [
    "CONTROLLER_TYPES",
    "PWM",
    "Controller",
    "ControllerSpec",
    "MPCController",
    "MPCSettings",
    "Modulator",
    "OpenLoop",
    "SchmittTrigger",
    "TwoStageController",
    "TwoStageSettings",
    "ValveCommand",
    "allocate",
    "condense",
    "positive_null_vector",
    "two_stage_pwm",
    "two_stage_schmitt",
]
