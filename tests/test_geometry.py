"""Poses, rotations and the left/right mirror: round trips and known answers."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from capgen.geometry import (
    MIRROR_Y,
    cross,
    mirror_axial,
    mirror_point,
    mirror_pose,
    pose_to_se3,
    rotation_from_rpy,
    se3_to_pose,
    yaw_frame,
)


def _random_poses(n: int, seed: int) -> np.ndarray:
    """(n, 6) poses with pitch at least 10 deg away from +-90 deg (the rpy singularity)."""
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-2.0, 2.0, (n, 3))
    roll = rng.uniform(-math.pi + 1e-3, math.pi - 1e-3, n)
    pitch = rng.uniform(-math.radians(80), math.radians(80), n)
    yaw = rng.uniform(-math.pi + 1e-3, math.pi - 1e-3, n)
    return np.column_stack([xyz, roll, pitch, yaw])


def test_rotation_is_rz_ry_rx() -> None:
    roll, pitch, yaw = 0.3, -0.4, 1.1
    rx = pin.AngleAxis(roll, np.array([1.0, 0, 0])).matrix()
    ry = pin.AngleAxis(pitch, np.array([0, 1.0, 0])).matrix()
    rz = pin.AngleAxis(yaw, np.array([0, 0, 1.0])).matrix()
    assert np.allclose(rotation_from_rpy(roll, pitch, yaw), rz @ ry @ rx, atol=1e-12)


def test_pose_round_trips_through_se3() -> None:
    for pose in _random_poses(200, seed=1):
        placement = pose_to_se3(pose)
        assert np.allclose(placement.rotation.T @ placement.rotation, np.eye(3), atol=1e-12)
        assert np.allclose(se3_to_pose(placement), pose, atol=1e-9)
        assert se3_to_pose(placement).shape == (6,)


def test_a_yaw_about_world_z_shifts_only_the_yaw() -> None:
    rng = np.random.default_rng(2)
    for pose in _random_poses(100, seed=3):
        angle = rng.uniform(-1.0, 1.0)
        turn = pin.SE3(rotation_from_rpy(0.0, 0.0, angle), np.zeros(3))
        turned = se3_to_pose(turn * pose_to_se3(pose))
        assert np.allclose(turned[:3], turn.rotation @ pose[:3], atol=1e-12)
        assert np.allclose(turned[3:5], pose[3:5], atol=1e-9)
        dyaw = math.remainder(turned[5] - pose[5] - angle, 2 * math.pi)
        assert abs(dyaw) < 1e-9


def test_mirror_pose_is_the_reflected_frame() -> None:
    """``mirror_pose`` is the placement ``(M p, M R M)`` with ``M = diag(1, -1, 1)``."""
    M = np.diag([1.0, -1.0, 1.0])
    assert np.array_equal(MIRROR_Y, M)
    for pose in _random_poses(100, seed=4):
        mirrored = pose_to_se3(mirror_pose(pose))
        original = pose_to_se3(pose)
        assert np.allclose(mirrored.translation, M @ original.translation, atol=1e-12)
        assert np.allclose(mirrored.rotation, M @ original.rotation @ M, atol=1e-12)
        assert np.linalg.det(mirrored.rotation) == pytest.approx(1.0)
        assert np.array_equal(mirror_pose(mirror_pose(pose)), pose)


def test_mirror_of_points_and_axial_vectors() -> None:
    v = np.array([0.3, -0.7, 1.1])
    assert np.array_equal(mirror_point(v), [0.3, 0.7, 1.1])
    assert np.array_equal(mirror_point(mirror_point(v)), v)
    assert np.array_equal(mirror_axial(mirror_axial(v)), v)
    # an axial vector transforms like a cross product: Ma x Mb = det(M) M (a x b) = -M (a x b)
    a, b = np.array([0.2, 0.5, -0.1]), np.array([-0.4, 0.3, 0.9])
    assert np.allclose(mirror_axial(np.cross(a, b)), np.cross(mirror_point(a), mirror_point(b)))


@pytest.mark.parametrize("pitch", [math.pi / 2, -math.pi / 2])
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
def test_yaw_frame_of_a_frame_with_vertical_x_is_well_defined(pitch: float, yaw: float) -> None:
    """A palm on a wall: X vertical, Z (the normal) horizontal. The heading comes from Z."""
    placement = pose_to_se3([0.2, 0.5, 1.0, 0.0, pitch, yaw])
    assert abs(abs(placement.rotation[2, 0]) - 1.0) < 1e-12  # X is vertical
    frame = yaw_frame(placement)
    assert np.all(np.isfinite(frame.rotation))
    assert np.allclose(frame.rotation[:, 2], [0, 0, 1], atol=1e-12)  # gravity-aligned
    assert np.allclose(frame.rotation.T @ frame.rotation, np.eye(3), atol=1e-12)
    assert np.allclose(frame.translation, placement.translation)
    # the heading is horizontal and determined by the frame alone (repeatable)
    assert np.allclose(frame.rotation[:2, 0], yaw_frame(placement.copy()).rotation[:2, 0])


@pytest.mark.parametrize("pitch", [math.pi / 2, -math.pi / 2])
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
def test_yaw_frame_is_continuous_as_x_turns_vertical(pitch: float, yaw: float) -> None:
    """A frame 1 mrad short of vertical X has (nearly) the heading of the vertical one: the
    heading must not flip by 180 deg when the X rule hands over to the Z rule."""
    vertical = yaw_frame(pose_to_se3([0.0, 0.0, 1.0, 0.0, pitch, yaw]))
    for tilt in (1e-3, 1e-5):
        near = pose_to_se3([0.0, 0.0, 1.0, 0.0, pitch - math.copysign(tilt, pitch), yaw])
        assert np.allclose(yaw_frame(near).rotation, vertical.rotation, atol=1e-6), tilt


def test_yaw_frame_of_a_level_frame_keeps_its_yaw() -> None:
    for pose in _random_poses(50, seed=5):
        level = pose_to_se3([*pose[:3], 0.0, 0.0, pose[5]])
        frame = yaw_frame(level)
        assert np.allclose(frame.rotation, level.rotation, atol=1e-12)
        # roll and pitch (away from vertical X) do not change the heading of X
        tilted = pose_to_se3([*pose[:3], pose[3], 0.5 * pose[4], pose[5]])
        assert np.allclose(yaw_frame(tilted).rotation, level.rotation, atol=1e-9)


def test_cross_gives_numpys_bits() -> None:
    """``cross`` replaces ``np.cross`` in the SQP: same products, same order, same bits."""
    rng = np.random.default_rng(3)
    for shape_a, shape_b in (((16, 2, 4, 3), (16, 2, 4, 3)), ((16, 3), (16, 3)), ((5, 3), (3,))):
        for _ in range(20):
            a = rng.normal(size=shape_a) * 10.0 ** rng.uniform(-8, 4)
            b = rng.normal(size=shape_b) * 10.0 ** rng.uniform(-8, 4)
            a[rng.random(shape_a) < 0.1] = 0.0
            b[rng.random(shape_b) < 0.1] = -0.0
            expected = np.cross(a, b)
            got = cross(a, b)
            assert got.shape == expected.shape and got.tobytes() == expected.tobytes()
