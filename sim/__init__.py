"""PyBullet Panda simulator: Cartesian impedance, Ruckig twist reference, skill executor.

numpy + pybullet + ruckig (numba for the impedance law and the per-tick pose arithmetic);
imports neither `services` nor `models`. See docs/sim.md.
"""

from .clock import Pacer
from .execution import MAX_PIPELINE_DEPTH, Clock, ExecutionStatus, ExecutorOptions, Feedback
from .executor import Executor
from .goal import Workspace, validate_goal
from .guide import GuidePath, GuideSpring, path_through
from .impedance import Gains
from .records import Records
from .reference import Limits, ReferenceStatus
from .robot import Robot
from .source import FunctionSource, ThreadedSource, VelocitySource
from .teach import Recording, TeachGains, TeachMode, TeachPhase, teach_demonstration
from .world import HOME_JOINTS, RobotState, Simulation

__all__ = [
    "Simulation",
    "Robot",
    "RobotState",
    "Executor",
    "ExecutorOptions",
    "ExecutionStatus",
    "Clock",
    "Feedback",
    "Records",
    "Workspace",
    "Gains",
    "Limits",
    "ReferenceStatus",
    "VelocitySource",
    "FunctionSource",
    "ThreadedSource",
    "MAX_PIPELINE_DEPTH",
    "Pacer",
    "validate_goal",
    "HOME_JOINTS",
    "TeachMode",
    "TeachGains",
    "TeachPhase",
    "GuideSpring",
    "GuidePath",
    "Recording",
    "path_through",
    "teach_demonstration",
]
