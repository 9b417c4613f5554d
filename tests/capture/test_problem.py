"""Capture problems: parsing, validation that names the field, and the left/right mirror."""

from __future__ import annotations

import math
from typing import Any

import pytest

from capgen.capture.labeler import CaptureLabeler
from capgen.capture.problem import MOTIONS, STANCE_FEET, CaptureMotion, CaptureProblem
from capgen.errors import ProblemError

FOOT = [0.0, 0.085, 0.0, 0.0, 0.0, 0.0]
COM = [0.0, 0.085, 0.86]


def _zero_step(**changes: Any) -> dict[str, Any]:
    raw: dict[str, Any] = {
        "motion": "zero_step",
        "stance_foot": "left",
        "stance_foot_pose": FOOT,
        "com_position": COM,
        "linear_momentum": [10.0, -5.0, 1.0],
    }
    raw.update(changes)
    return raw


def _one_step(**changes: Any) -> dict[str, Any]:
    return _zero_step(
        motion="one_step_foot", capture_pose=[0.1, -0.25, 0.0, 0.0, 0.0, 0.2], **changes
    )


# (raw problem, field the error must name, words the message must contain)
BAD_INPUTS: list[tuple[dict[str, Any], str, tuple[str, ...]]] = [
    (_zero_step(motion="hop"), "motion", ("hop", *MOTIONS)),
    (_zero_step(stance_foot="middle"), "stance_foot", ("middle", *STANCE_FEET)),
    (_zero_step(stance_foot_pose=[0.0, 0.085, 0.0, 0.0, 0.0]), "stance_foot_pose", ("6",)),
    (_zero_step(stance_foot_pose=[*FOOT, 0.0]), "stance_foot_pose", ("6",)),
    (_zero_step(com_position=[0.0, math.nan, 0.86]), "com_position", ("finite",)),
    (_zero_step(linear_momentum=[math.inf, 0.0, 0.0]), "linear_momentum", ("finite",)),
    (_zero_step(angular_momentum=[0.0, -math.inf, 0.0]), "angular_momentum", ("finite",)),
    (_zero_step(com_position=[0.0, "abc", 0.86]), "com_position", ("abc",)),
    (_zero_step(com_position="0 0.085 0.86"), "com_position", ("list",)),
    # a JSON string or boolean where a number belongs is a wrong type, not a number
    (_zero_step(com_position=["0", "0.085", "0.86"]), "com_position", ("0.085",)),
    (_zero_step(linear_momentum=[True, 0.0, 0.0]), "linear_momentum", ("True",)),
    (_zero_step(motion="one_step_foot"), "capture_pose", ("one_step_foot",)),
    (_zero_step(capture_pose=[0.0, -0.25, 0.0, 0.0, 0.0, 0.0]), "capture_pose", ("zero_step",)),
    (_zero_step(com_position=[0.0, 5.085, 0.86]), "com_position", ("5.07", "3.0")),
    (_zero_step(velocity=[1.0, 0.0, 0.0]), "velocity", ("unknown", "linear_momentum")),
    ({k: v for k, v in _zero_step().items() if k != "com_position"}, "com_position", ("required",)),
]
BAD_IDS = [f"{field}-{i}" for i, (_, field, _) in enumerate(BAD_INPUTS)]


@pytest.mark.parametrize(
    "raw", [_zero_step(), _one_step(), _one_step(stance_foot="right", angular_momentum=[1, 2, 3])]
)
def test_to_dict_round_trips_through_from_dict(raw: dict[str, Any]) -> None:
    problem = CaptureProblem.from_dict(raw)
    again = CaptureProblem.from_dict(problem.to_dict())
    assert again == problem
    assert again.to_dict() == problem.to_dict()
    assert {k: v for k, v in problem.to_dict().items() if k in raw} == raw


@pytest.mark.parametrize(("raw", "field", "words"), BAD_INPUTS, ids=BAD_IDS)
def test_each_validation_error_names_its_field(
    raw: dict[str, Any], field: str, words: tuple[str, ...]
) -> None:
    with pytest.raises(ProblemError) as info:
        CaptureProblem.from_dict(raw)
    assert info.value.field == field
    message = str(info.value)
    assert message.startswith(f"{field}:")
    for word in words:
        assert word in message, message


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("com_position", (math.nan, 0.085, 0.86)),
        ("linear_momentum", (0.0, math.inf, 0.0)),
        ("stance_foot_pose", (0.0, 0.085, 0.0)),
        ("com_position", (0.0, 0.86)),
    ],
)
def test_the_constructor_checks_what_from_dict_checks(field: str, value: tuple) -> None:
    """A problem built directly (as the labeler accepts one) is validated too: a NaN CoM must
    not reach the optimiser, where it came out as a label of False."""
    fields: dict[str, Any] = {
        "motion": CaptureMotion.ZERO_STEP,
        "stance_foot": "left",
        "stance_foot_pose": tuple(FOOT),
        "com_position": tuple(COM),
        "linear_momentum": (0.0, 0.0, 0.0),
        field: value,
    }
    with pytest.raises(ProblemError) as info:
        CaptureProblem(**fields)
    assert info.value.field == field


@pytest.mark.parametrize(
    "raw",
    [_zero_step(angular_momentum=[0.3, -0.2, 0.1]), _one_step(angular_momentum=[0.3, -0.2, 0.1])],
)
def test_mirroring_twice_is_the_identity(raw: dict[str, Any]) -> None:
    problem = CaptureProblem.from_dict(raw)
    assert problem.mirrored().mirrored() == problem
    assert problem.mirrored() != problem


def test_mirror_of_a_left_problem_stands_on_the_right() -> None:
    left = CaptureProblem.from_dict(_one_step(angular_momentum=[0.3, -0.2, 0.1]))
    right = left.mirrored()
    assert right.stance_foot == "right" and right.motion is left.motion
    assert right.stance_foot_pose == (0.0, -0.085, 0.0, -0.0, 0.0, -0.0)
    assert right.com_position == (0.0, -0.085, 0.86)
    assert right.linear_momentum == (10.0, 5.0, 1.0)
    # angular momentum is axial: -M k flips x and z, keeps y
    assert right.angular_momentum == (-0.3, -0.2, -0.1)
    assert right.capture_pose == (0.1, 0.25, 0.0, -0.0, 0.0, -0.2)


def test_canonical_stands_on_the_left() -> None:
    left = CaptureProblem.from_dict(_one_step())
    right = left.mirrored()
    assert left.canonical() is left
    assert right.canonical().stance_foot == "left"
    assert right.canonical() == left


@pytest.mark.parametrize(("raw", "field", "words"), BAD_INPUTS, ids=BAD_IDS)
def test_label_of_bad_input_is_none_and_names_the_field(
    labeler: CaptureLabeler, raw: dict[str, Any], field: str, words: tuple[str, ...]
) -> None:
    result = labeler.label(raw)
    assert result.captured is None
    assert result.reason.startswith(f"invalid:{field}:"), result.reason
    safe = labeler.label_safely(raw)
    assert (safe.captured, safe.reason) == (None, result.reason)


@pytest.mark.parametrize(
    "raw",
    [
        None,
        [1, 2, 3],
        "zero_step",
        {},
        {"motion": "zero_step"},
        _zero_step(linear_momentum={"x": 1.0}),
        _zero_step(com_position=[0.0, [0.085], 0.86]),
        _zero_step(linear_momentum=[1j, 0.0, 0.0]),
    ],
)
def test_label_safely_never_raises(labeler: CaptureLabeler, raw: Any) -> None:
    result = labeler.label_safely(raw)
    assert result.captured is None
    assert result.reason.startswith("invalid:")
