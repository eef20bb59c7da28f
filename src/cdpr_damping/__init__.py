"""cdpr-damping: elastic cable-driven parallel robots damped by on-off thrusters.

Implements Khayour et al., "Active damping of parallel robots driven by elastic cables using
on-off actuators through model predictive control allocation": the nonlinear model, the
two-stage controller (velocity feedback, thrust allocation, PWM / Schmitt trigger) and the
MIQP-based MPC allocation, with the paper's metrics and figures.
"""

from .robot import Robot, RobotFileError, load_robot, shipped_robots

__version__ = "0.1.0"
__all__ = ["Robot", "RobotFileError", "load_robot", "shipped_robots", "__version__"]
