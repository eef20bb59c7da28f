"""Controllers: one interface (:class:`Controller`), the two-stage controllers and the MPC.

* :mod:`.base`: :class:`Controller` protocol, :class:`ValveCommand`, :class:`OpenLoop`.
* :mod:`.modulation`: :class:`PWM` and :class:`SchmittTrigger` (thrusts -> valve commands).
* :mod:`.two_stage`: velocity feedback + thrust allocation + modulation (paper Sec. 3.1).
* :mod:`.mpc`: MIQP-based MPC allocation (paper Sec. 3.2).
"""

from .base import Controller, OpenLoop, ValveCommand
from .modulation import PWM, Modulator, SchmittTrigger
from .mpc import MPCController, condense
from .two_stage import (
    TwoStageController,
    allocate,
    positive_null_vector,
    two_stage_pwm,
    two_stage_schmitt,
)

__all__ = [
    "PWM",
    "Controller",
    "MPCController",
    "Modulator",
    "OpenLoop",
    "SchmittTrigger",
    "TwoStageController",
    "ValveCommand",
    "allocate",
    "condense",
    "positive_null_vector",
    "two_stage_pwm",
    "two_stage_schmitt",
]
