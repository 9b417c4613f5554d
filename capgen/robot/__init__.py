"""Robot description: typed config files and the Pinocchio model built from them."""

from capgen.robot.robot_config import (
    END_EFFECTOR_NAMES,
    EndEffectorConfig,
    RobotConfig,
    RobotLimits,
    RobotReach,
    load_robot_config,
    robot_config_from_dict,
)
from capgen.robot.robot_model import EndEffector, RobotModel, example_robot_data_dir, load_robot

__all__ = [
    "END_EFFECTOR_NAMES",
    "EndEffector",
    "EndEffectorConfig",
    "RobotConfig",
    "RobotLimits",
    "RobotModel",
    "RobotReach",
    "example_robot_data_dir",
    "load_robot",
    "load_robot_config",
    "robot_config_from_dict",
]
