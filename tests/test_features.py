"""Features: invariances (translation, yaw, mirror), layout and continuity for palms on walls."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from capgen.capture.problem import CaptureMotion, CaptureProblem
from capgen.errors import ProblemError
from capgen.features import (
    CAPTURE_FEATURE_NAMES,
    FEATURE_SCHEMA_VERSION,
    canonical_frames,
    feature_names,
    features,
    problem_features,
    rotations_from_rpy,
)
from capgen.geometry import rotation_from_rpy
from capgen.robot import RobotModel
from capgen.sampling import sample_problems

ONE_STEP = [m for m in CaptureMotion if m.is_one_step]


def _moved(problem: CaptureProblem, world: pin.SE3) -> CaptureProblem:
    """The whole problem carried by a rigid motion ``world`` (placements, points, vectors)."""
    return problem.moved(world)


@pytest.fixture(scope="module")
def sampled(talos: RobotModel) -> dict[CaptureMotion, list[CaptureProblem]]:
    """200 sampled problems per motion."""
    return {
        m: sample_problems(talos, m, 200, np.random.default_rng(10 + i))
        for i, m in enumerate(CaptureMotion)
    }


def test_feature_counts_match_names_and_docstring(
    sampled: dict[CaptureMotion, list[CaptureProblem]],
) -> None:
    assert FEATURE_SCHEMA_VERSION >= 1
    for motion, problems in sampled.items():
        X = problem_features(problems)
        assert X.shape == (200, len(feature_names(motion)))
        assert X.shape[1] == (17 if motion.is_one_step else 8)
    assert len(set(feature_names(CaptureMotion.ONE_STEP_FOOT))) == 17


def test_flat_left_sole_gives_world_offsets() -> None:
    """Known answer: a flat left sole at (1, 2, 0.1) facing +Y; CoM 0.8 m above, push along +X."""
    X = features(
        ["left"],
        [[1.0, 2.0, 0.1, 0.0, 0.0, np.pi / 2]],
        [[1.0, 2.0, 0.9]],
        [[10.0, 0.0, 0.0]],
        [[1.3, 2.0, 0.1, 0.0, 0.0, np.pi / 2]],
    )[0]
    names = feature_names(CaptureMotion.ONE_STEP_FOOT)
    expected = dict.fromkeys(names, 0.0)
    expected.update(
        com_in_foot_z_m=0.8,
        linear_momentum_in_foot_y_kgmps=-10.0,  # +X world is to the right of a sole facing +Y
        capture_position_in_foot_y_m=-0.3,
        capture_normal_in_foot_z=1.0,
        capture_x_axis_in_foot_x=1.0,
    )
    np.testing.assert_allclose(X, [expected[n] for n in names], atol=1e-12)


def test_sole_normal_encodes_tilt() -> None:
    """A sole pitched by 20 deg (toes down) has its normal tilted toward +X of the heading."""
    X = features(["left"], [[0, 0, 0, 0.0, np.radians(20), 1.0]], [[0, 0, 0.8]], [[0, 0, 0]])
    np.testing.assert_allclose(X[0, :2], [np.sin(np.radians(20)), 0.0], atol=1e-12)


def test_moved_problem_known_answers() -> None:
    """A quarter turn about Z through the origin, then 1 m along X: points and vectors."""
    problem = CaptureProblem(
        CaptureMotion.ONE_STEP_FOOT,
        "left",
        (0.0, 0.1, 0.0, 0.0, 0.0, 0.0),
        (0.05, 0.1, 0.85),
        (20.0, 0.0, 0.0),
        capture_pose=(0.4, -0.1, 0.0, 0.0, 0.0, 0.0),
    )
    world = pin.SE3(rotation_from_rpy(0.0, 0.0, np.pi / 2), np.array([1.0, 0.0, 0.0]))
    moved = problem.moved(world)
    assert moved.com_position == pytest.approx((0.9, 0.05, 0.85))
    assert moved.linear_momentum == pytest.approx((0.0, 20.0, 0.0), abs=1e-12)
    assert moved.stance_foot_pose == pytest.approx((0.9, 0.0, 0.0, 0.0, 0.0, np.pi / 2))
    assert moved.capture_pose == pytest.approx((1.1, 0.4, 0.0, 0.0, 0.0, np.pi / 2))
    assert problem.moved(pin.SE3.Identity()) == problem
    assert moved.stance_foot == "left" and moved.motion == problem.motion


@pytest.mark.parametrize("motion", list(CaptureMotion))
def test_invariant_to_translation_and_yaw(
    sampled: dict[CaptureMotion, list[CaptureProblem]], motion: CaptureMotion
) -> None:
    problems = sampled[motion][:50]
    reference = problem_features(problems)
    for yaw, shift in ((0.0, (3.0, -2.0, 0.5)), (2.5, (0.0, 0.0, 0.0)), (-1.2, (-4.0, 1.0, -1.0))):
        world = pin.SE3(rotation_from_rpy(0.0, 0.0, yaw), np.array(shift))
        moved = problem_features([_moved(p, world) for p in problems])
        np.testing.assert_allclose(moved, reference, atol=1e-9)


@pytest.mark.parametrize("motion", list(CaptureMotion))
def test_mirrored_problem_has_same_features(
    sampled: dict[CaptureMotion, list[CaptureProblem]], motion: CaptureMotion
) -> None:
    problems = sampled[motion][:50]
    assert {p.stance_foot for p in problems} == {"left", "right"}
    np.testing.assert_allclose(
        problem_features([p.mirrored() for p in problems]), problem_features(problems), atol=1e-12
    )


def test_canonical_rotation_of_a_mirrored_contact_is_proper(
    sampled: dict[CaptureMotion, list[CaptureProblem]],
) -> None:
    problems = sampled[CaptureMotion.ONE_STEP_FOOT][:50]
    frames = canonical_frames(
        [p.stance_foot for p in problems], [p.stance_foot_pose for p in problems]
    )
    rotations = frames.rotations(
        rotations_from_rpy([p.capture_pose[3:] for p in problems if p.capture_pose])
    )
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-12)


@pytest.mark.parametrize("motion", list(CaptureMotion))
def test_no_zero_variance_column(
    sampled: dict[CaptureMotion, list[CaptureProblem]], motion: CaptureMotion
) -> None:
    X = problem_features(sampled[motion])
    std = X.std(axis=0)
    low = [n for n, s in zip(feature_names(motion), std, strict=True) if s < 1e-3]
    assert not low, f"near-constant features: {low}"


@pytest.mark.parametrize("pitch_sign", [1.0, -1.0])
def test_palm_on_wall_is_continuous_through_gimbal_lock(pitch_sign: float) -> None:
    """Palm on a wall (pitch +-90 deg): Euler angles jump, the features do not."""
    stance = [[0.0, 0.085, 0.0, 0.0, 0.0, 0.0]]
    base = np.array([0.15, 0.58, 0.75, np.pi / 2, pitch_sign * np.pi / 2, 0.0])
    rows = []
    for eps in (-1e-6, 0.0, 1e-6):
        rpy = base[3:] + np.array([0.0, eps, 0.0])
        rotation = rotation_from_rpy(*rpy) @ rotation_from_rpy(0.0, 0.0, 1e-6)
        pose = np.concatenate([base[:3], pin.rpy.matrixToRpy(rotation)])
        rows.append(features(["left"], stance, [[0, 0, 0.85]], [[0, 40, 0]], [pose])[0])
    X = np.array(rows)
    assert np.max(np.abs(X - X[1])) < 1e-5
    capture = X[1, 8 + 3 :]
    assert len(capture) == len(CAPTURE_FEATURE_NAMES) - 3
    np.testing.assert_allclose(capture[:3], [0.0, -1.0, 0.0], atol=1e-9)  # normal back at robot


def test_rotations_from_rpy_matches_geometry() -> None:
    rpy = np.random.default_rng(0).uniform(-np.pi, np.pi, (20, 3))
    expected = np.array([rotation_from_rpy(*a) for a in rpy])
    np.testing.assert_allclose(rotations_from_rpy(rpy), expected, atol=1e-12)


def test_bad_inputs_name_the_field() -> None:
    with pytest.raises(ProblemError, match="stance_foot: 'middle' is not one of"):
        features(["middle"], [[0.0] * 6], [[0, 0, 0.8]], [[0, 0, 0]])
    with pytest.raises(ProblemError, match=r"com_position: expected shape \(1, 3\)"):
        features(["left"], [[0.0] * 6], [[0, 0]], [[0, 0, 0]])
    with pytest.raises(ProblemError, match="mixes zero-step and one-step"):
        zero = CaptureProblem(CaptureMotion.ZERO_STEP, "left", (0,) * 6, (0, 0, 0.8), (0, 0, 0))
        one = CaptureProblem(
            CaptureMotion.ONE_STEP_FOOT,
            "left",
            (0,) * 6,
            (0, 0, 0.8),
            (0, 0, 0),
            capture_pose=(0,) * 6,
        )
        problem_features([zero, one])
