"""cdpr-damping: elastic cable-driven parallel robots damped by on-off thrusters.

Implements Khayour et al., "Active damping of parallel robots driven by elastic cables using
on-off actuators through model predictive control allocation": the nonlinear model, the
two-stage controller (velocity feedback, thrust allocation, PWM / Schmitt trigger) and the
MIQP-based MPC allocation, with the paper's metrics and figures.

The names a user needs are importable from here::

    from cdpr_damping import load_scenario, compare
    result = compare(load_scenario("paper-table3"))
"""

from .controllers import (
    PWM,
    ControllerSpec,
    MPCController,
    MPCSettings,
    SchmittTrigger,
    TwoStageController,
    TwoStageSettings,
    ValveCommand,
)
from .errors import CdprError, FileError, ModelError, NotFoundError, SettingsError
from .experiment import Comparison, compare, run_controller, run_open_loop, score
from .linear import LinearModel, StateSpace, c2d, linearize, modal_analysis
from .metrics import Metrics, evaluate
from .robot import Robot
from .robotfile import RobotFileError, load_robot, robot_from_dict, shipped_robots
from .runlog import RunLog
from .scenario import Scenario, ScenarioFileError, load_scenario, shipped_scenarios
from .simulate import SimulationSettings, Simulator, simulate
from .solvers import Solution, make_solver, solve_miqp

__version__ = "0.2.0"
__all__ = [
    "PWM",
    "CdprError",
    "Comparison",
    "ControllerSpec",
    "FileError",
    "LinearModel",
    "MPCController",
    "MPCSettings",
    "Metrics",
    "ModelError",
    "NotFoundError",
    "Robot",
    "RobotFileError",
    "RunLog",
    "Scenario",
    "ScenarioFileError",
    "SchmittTrigger",
    "SettingsError",
    "SimulationSettings",
    "Simulator",
    "Solution",
    "StateSpace",
    "TwoStageController",
    "TwoStageSettings",
    "ValveCommand",
    "__version__",
    "c2d",
    "compare",
    "evaluate",
    "linearize",
    "load_robot",
    "load_scenario",
    "make_solver",
    "modal_analysis",
    "robot_from_dict",
    "run_controller",
    "run_open_loop",
    "score",
    "shipped_robots",
    "shipped_scenarios",
    "simulate",
    "solve_miqp",
]
