"""The labeler's search over touch-downs and swing weights, with scripted optimiser verdicts.

What is tested here is the order of the attempts and which one decides, not physics: each
touch-down's verdict is scripted. The physics of the same search is tested with the real
optimiser in ``test_labeler_physics.py`` (a foot sample that only the retry weight
captures).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import pytest

from capgen.capture.labeler import CaptureLabeler, CaptureSettings
from capgen.kinodynamics.contacts import ContactSchedule
from capgen.kinodynamics.optimizer import KinoDynamicResult
from capgen.robot import RobotModel

STANCE = [0.0, 0.085, 0.0, 0.0, 0.0, 0.0]
COM = [0.0, 0.085, 0.86]
PUSH = [0.0, -30.0, 0.0]


class ScriptedOptimizer:
    """Answers each touch-down (``None``: zero-step) with a scripted reason, recording the
    touch-downs it was asked; ``touchdown_error`` is infinite for the reasons listed in
    ``static``, as the optimiser reports a pose out of reach even statically."""

    def __init__(self, reasons: dict[float | None, str], static: tuple[float, ...] = ()) -> None:
        self.reasons = reasons
        self.static = static
        self.calls: list[float | None] = []

    def optimize(
        self, schedule: ContactSchedule, state: Any, keep_trajectories: bool = False
    ) -> KinoDynamicResult:
        starts = [c.t_start for c in schedule.contacts if c.t_start > 1e-9]
        touchdown = round(starts[0], 6) if starts else None
        self.calls.append(touchdown)
        reason = self.reasons[touchdown]
        error = math.inf if touchdown in self.static else 0.001
        return KinoDynamicResult(reason == "feasible", reason, 1, {"touchdown_error": error}, {})


def _problem(motion: str) -> dict[str, Any]:
    problem: dict[str, Any] = {
        "motion": motion,
        "stance_foot": "left",
        "stance_foot_pose": STANCE,
        "com_position": COM,
        "linear_momentum": PUSH,
    }
    if motion != "zero_step":
        problem["capture_pose"] = [0.0, -0.25, 0.0, 0.0, 0.0, 0.0]
    return problem


def _scripted(
    talos: RobotModel,
    first: dict[float | None, str],
    retry: dict[float | None, str] | None = None,
    static: tuple[float, ...] = (),
) -> tuple[CaptureLabeler, ScriptedOptimizer, ScriptedOptimizer]:
    labeler = CaptureLabeler(talos, CaptureSettings())
    first_optimizer = ScriptedOptimizer(first, static)
    retry_optimizer = ScriptedOptimizer(retry or {}, static)
    labeler.optimizer = first_optimizer  # type: ignore[assignment]
    labeler._foot_retries = (retry_optimizer,)  # type: ignore[assignment]
    return labeler, first_optimizer, retry_optimizer


def test_a_foot_problem_with_no_capture_is_retried_at_its_whole_body_rejections(
    talos: RobotModel,
) -> None:
    labeler, first, retry = _scripted(
        talos,
        {0.2: "torque_limit", 0.4: "dynamics_infeasible", 0.6: "no_consensus"},
        {0.2: "kinematics_unreachable", 0.6: "feasible"},
    )
    result = labeler.label(_problem("one_step_foot"))
    assert first.calls == [0.2, 0.4, 0.6]
    assert retry.calls == [0.2, 0.6]  # not 0.4: the dynamics rejected it
    assert result.captured is True and result.touchdown_s == pytest.approx(0.6)
    assert result.attempts == (
        (0.2, "torque_limit"),
        (0.4, "dynamics_infeasible"),
        (0.6, "no_consensus"),
        (0.2, "kinematics_unreachable"),
        (0.6, "feasible"),
    )


def test_a_capture_at_the_first_weight_keeps_its_touchdown_and_is_not_retried(
    talos: RobotModel,
) -> None:
    labeler, first, retry = _scripted(
        talos,
        {0.2: "torque_limit", 0.4: "feasible", 0.6: "feasible"},
        {0.2: "feasible"},  # the retry weight would capture earlier: not asked
    )
    result = labeler.label(_problem("one_step_foot"))
    assert result.captured is True and result.touchdown_s == pytest.approx(0.4)
    assert first.calls == [0.2, 0.4] and retry.calls == []


def test_a_pose_out_of_reach_even_statically_is_not_retried(talos: RobotModel) -> None:
    labeler, _, retry = _scripted(
        talos,
        {0.2: "kinematics_unreachable", 0.4: "kinematics_unreachable", 0.6: "torque_limit"},
        {0.4: "kinematics_unreachable", 0.6: "torque_limit"},
        static=(0.2,),
    )
    result = labeler.label(_problem("one_step_foot"))
    assert retry.calls == [0.4, 0.6]
    assert result.captured is False


def test_a_retry_that_gets_further_decides_the_reason(talos: RobotModel) -> None:
    labeler, _, _ = _scripted(
        talos,
        {0.2: "kinematics_unreachable", 0.4: "dynamics_infeasible", 0.6: "dynamics_infeasible"},
        {0.2: "torque_limit"},
    )
    result = labeler.label(_problem("one_step_foot"))
    assert result.captured is False and result.reason == "torque_limit"


def test_an_undecided_retry_leaves_the_problem_unlabelled(talos: RobotModel) -> None:
    labeler, _, _ = _scripted(
        talos,
        {0.2: "torque_limit", 0.4: "torque_limit", 0.6: "torque_limit"},
        {0.2: "solver_failed", 0.4: "torque_limit", 0.6: "torque_limit"},
    )
    result = labeler.label(_problem("one_step_foot"))
    assert result.captured is None  # the retry at 0.2 s could not tell: no honest negative


@pytest.mark.parametrize("motion", ["one_step_palm_same", "one_step_palm_opposite", "zero_step"])
def test_no_other_motion_is_retried(talos: RobotModel, motion: str) -> None:
    times = (None,) if motion == "zero_step" else (0.2, 0.4, 0.6)
    labeler, first, retry = _scripted(
        talos, dict.fromkeys(times, "torque_limit"), dict.fromkeys(times, "feasible")
    )
    result = labeler.label(_problem(motion))
    assert result.captured is False and result.reason == "torque_limit"
    assert first.calls == list(times) and retry.calls == []


def test_retry_weights_equal_to_the_first_or_repeated_run_once(talos: RobotModel) -> None:
    settings = CaptureSettings(foot_swing_retry_weights=(300.0, 100.0, 100.0, 50.0))
    assert settings.optimizer.kinematics.w_swing_foot == 300.0
    retries = CaptureLabeler(talos, settings)._foot_retry_optimizers()
    assert [o.settings.kinematics.w_swing_foot for o in retries] == [100.0, 50.0]
    for optimizer in retries:  # only the weight differs from the configured optimiser
        assert replace(optimizer.settings.kinematics, w_swing_foot=300.0) == (
            settings.optimizer.kinematics
        )
    none = CaptureLabeler(talos, replace(settings, foot_swing_retry_weights=()))
    assert none._foot_retry_optimizers() == ()
