"""Figures of labelled problems, and the CoP geometry behind them checked against physics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from capgen.capture.labeler import CaptureLabeler, CaptureResult
from capgen.kinodynamics.contacts import ContactPhase
from capgen.plotting import cop_in_sole, normal_forces, plot_capture, sole_frame
from capgen.robot import RobotModel

GRAVITY = 9.81  # [m/s^2]

PUSHED = {
    "id": "forward",
    "motion": "zero_step",
    "stance_foot": "left",
    "stance_foot_pose": [0, 0.085, 0, 0, 0, 0],
    "com_position": [0, 0.085, 0.86],
    "linear_momentum": [18, 0, 0],
}
STEP = {
    "motion": "one_step_foot",
    "stance_foot": "right",
    "stance_foot_pose": [0, -0.085, 0, 0, 0, 0],
    "com_position": [0, -0.085, 0.86],
    "linear_momentum": [0, 45, 0],
    "capture_pose": [0, 0.25, 0, 0, 0, 0],
}


@pytest.fixture(scope="module")
def pushed(labeler: CaptureLabeler) -> CaptureResult:
    result = labeler.label(PUSHED, keep_trajectories=True)
    assert result.captured is True, result.reason
    return result


def test_plot_with_trajectories(pushed: CaptureResult, tmp_path: Path) -> None:
    path = plot_capture(pushed, PUSHED, tmp_path / "sub" / "forward.png")

    assert path == tmp_path / "sub" / "forward.png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert path.stat().st_size > 10_000


def test_plot_one_step_right_stance(labeler: CaptureLabeler, tmp_path: Path) -> None:
    result = labeler.label(STEP, keep_trajectories=True)
    assert result.captured is True, result.reason

    path = plot_capture(result, STEP, tmp_path / "step.png")
    assert path.stat().st_size > 10_000


@pytest.mark.parametrize(
    "problem",
    [
        {**PUSHED, "motion": "two_step"},  # invalid: no motion result at all
        PUSHED,  # labelled without keep_trajectories
    ],
)
def test_plot_without_trajectories_states_the_reason(
    labeler: CaptureLabeler, problem: dict, tmp_path: Path
) -> None:
    result = labeler.label(problem)
    assert result.motion_result is None

    path = plot_capture(result, problem, tmp_path / "reason.png")
    assert path.stat().st_size > 5_000
    assert plot_capture(result, None, tmp_path / "no_problem.png").is_file()


def test_sole_frame_recovers_a_tilted_contact() -> None:
    phase = ContactPhase("left_foot", (0.3, 0.1, 0.05, 0.1, -0.2, 0.7), 0.0, np.inf, 0.1, 0.065)

    center, rotation, half_length, half_width = sole_frame(phase.corners_in_world())
    np.testing.assert_allclose(center, [0.3, 0.1, 0.05], atol=1e-12)
    np.testing.assert_allclose(rotation, phase.placement.rotation, atol=1e-12)
    assert (half_length, half_width) == pytest.approx((0.1, 0.065))


def test_cop_at_rest_is_under_the_com(pushed: CaptureResult, talos: RobotModel) -> None:
    """At rest the sole carries the weight and the CoP is the CoM's ground projection."""
    assert pushed.motion_result is not None
    trajectory = pushed.motion_result.centroidal
    assert trajectory is not None
    center, rotation, _, _ = sole_frame(trajectory.corners[0])
    com_in_sole = (trajectory.com[-1] - center) @ rotation

    np.testing.assert_allclose(cop_in_sole(trajectory)[-1], com_in_sole[:2], atol=5e-3)
    weight = normal_forces(trajectory)[-1].sum()
    assert weight == pytest.approx(talos.mass * GRAVITY, rel=1e-2)


def test_cop_is_ahead_of_the_com_while_braking(pushed: CaptureResult) -> None:
    """A forward push is braked by a backward ground force: CoP ahead of the CoM."""
    assert pushed.motion_result is not None and pushed.motion_result.centroidal is not None
    trajectory = pushed.motion_result.centroidal
    center, rotation, _, _ = sole_frame(trajectory.corners[0])
    com_x = ((trajectory.com[0] - center) @ rotation)[0]
    assert cop_in_sole(trajectory)[0, 0] > com_x + 0.02
