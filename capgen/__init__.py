"""capgen: the physics and data generation of the capture planner.

The kino-dynamic optimiser lives in :mod:`capgen.kinodynamics` (contacts, centroidal QP,
whole-body kinematics, consensus loop), the robot description in :mod:`capgen.robot`, and
capture problems and their labels in :mod:`capgen.capture`.
"""

from capgen.capture.labeler import CaptureLabeler, CaptureResult, CaptureSettings
from capgen.capture.problem import CaptureMotion, CaptureProblem
from capgen.errors import CapgenError, FrameNotFound, ProblemError, RobotConfigError
from capgen.robot import RobotModel, load_robot, load_robot_config

__all__ = [
    "CapgenError",
    "CaptureLabeler",
    "CaptureMotion",
    "CaptureProblem",
    "CaptureResult",
    "CaptureSettings",
    "FrameNotFound",
    "ProblemError",
    "RobotConfigError",
    "RobotModel",
    "load_robot",
    "load_robot_config",
]
