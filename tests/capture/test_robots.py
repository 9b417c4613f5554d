"""Both shipped robots (Talos, Unitree G1) load and label capture problems with known answers."""

from __future__ import annotations

from typing import Any

import pytest

from capgen.capture.labeler import CaptureLabeler, CaptureSettings
from capgen.capture.problem import CaptureProblem
from capgen.robot import RobotModel

# standing sole y [m] and CoM height above it [m] of each robot's reference posture
STANCES = {"talos": (0.085, 0.86), "g1": (0.119, 0.60)}


@pytest.fixture(scope="module")
def g1_labeler(g1: RobotModel) -> CaptureLabeler:
    return CaptureLabeler(g1, CaptureSettings())


def _zero_step(robot: RobotModel, velocity: list[float], side: str = "left") -> dict[str, Any]:
    y, height = STANCES[robot.name]
    y = y if side == "left" else -y
    return {
        "motion": "zero_step",
        "stance_foot": side,
        "stance_foot_pose": [0.0, y, 0.0, 0.0, 0.0, 0.0],
        "com_position": [0.0, y, height],
        "linear_momentum": [robot.mass * v for v in velocity],
    }


def test_g1_is_the_light_robot(g1: RobotModel, talos: RobotModel) -> None:
    assert 30.0 < g1.mass < 36.0 and talos.mass > 2 * g1.mass
    assert g1.name == "g1" and talos.name == "talos"


@pytest.mark.parametrize("name", ["talos", "g1"])
def test_standing_still_is_captured_within_torque_limits(
    name: str, labeler: CaptureLabeler, g1_labeler: CaptureLabeler
) -> None:
    lab = labeler if name == "talos" else g1_labeler
    assert lab.robot.name == name
    result = lab.label(_zero_step(lab.robot, [0.0, 0.0, 0.0]))
    assert result.captured is True and result.reason == "captured", result.reason
    assert 0.0 < result.residuals["torque_ratio"] < 1.0
    assert result.attempts == ((None, "feasible"),)


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_g1_pushed_sideways_at_2_m_per_s_is_not_captured(
    g1_labeler: CaptureLabeler, direction: float
) -> None:
    result = g1_labeler.label(_zero_step(g1_labeler.robot, [0.0, 2.0 * direction, 0.0]))
    assert result.captured is False
    assert result.reason == "dynamics_infeasible"
    assert "torque_ratio" not in result.residuals


@pytest.mark.parametrize("velocity", [[0.1, -0.05, 0.0], [0.2, 0.1, 0.0], [0.0, 0.25, 0.0]])
def test_g1_right_stance_label_equals_its_mirrored_left_label(
    g1_labeler: CaptureLabeler, velocity: list[float]
) -> None:
    right = CaptureProblem.from_dict(_zero_step(g1_labeler.robot, velocity, side="right"))
    left = right.mirrored()
    assert left.stance_foot == "left"
    a, b = g1_labeler.label(right), g1_labeler.label(left)
    assert (a.captured, a.reason, a.touchdown_s) == (b.captured, b.reason, b.touchdown_s)
    assert a.residuals.keys() == b.residuals.keys()
    for key, value in a.residuals.items():
        assert value == pytest.approx(b.residuals[key], rel=1e-6, abs=1e-9), key
