"""Shared fixtures: one real robot model and labeler per test session (building them is slow)."""

from __future__ import annotations

import pytest

from capgen.capture.labeler import CaptureLabeler, CaptureSettings
from capgen.robot import RobotModel, load_robot, load_robot_config


@pytest.fixture(scope="session")
def talos() -> RobotModel:
    """The real Talos model from the installed example-robot-data."""
    return load_robot(load_robot_config("talos"))


@pytest.fixture(scope="session")
def g1() -> RobotModel:
    """The real Unitree G1 model from the installed example-robot-data."""
    return load_robot(load_robot_config("g1"))


@pytest.fixture(scope="session")
def labeler(talos: RobotModel) -> CaptureLabeler:
    """A Talos labeler with the default settings."""
    return CaptureLabeler(talos, CaptureSettings())
