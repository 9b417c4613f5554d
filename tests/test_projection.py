"""Projection models: foot grid on surfaces, palm rays on walls, surfaces and angle round trips."""

from __future__ import annotations

import numpy as np
import pytest

from capgen.features import rotations_from_rpy
from capgen.projection import (
    FootGrid,
    PalmFan,
    Surface,
    SurfaceError,
    arm_model,
    foot_capture_grid,
    palm_capture_rays,
    project_feet,
    project_palms,
    random_tilted_surface,
    rpy_from_rotations,
    square_surface,
)
from capgen.robot import RobotModel

HL, HW = 0.10, 0.065  # [m] Talos sole patch half extents
LEFT_SOLE = np.array([0.0, 0.085, 0.0, 0.0, 0.0, 0.0])


def _floor(height: float = 0.0, half_size: float = 3.0) -> Surface:
    return square_surface([0.0, 0.0, height], [0, 0, 1], half_size_m=half_size, tag="foot")


def _wall_left(y: float) -> Surface:
    """Vertical palm wall at world ``y``, from x = -1..2 m and z = 0..2 m."""
    vertices = np.array([[-1.0, y, 0.0], [2.0, y, 0.0], [2.0, y, 2.0], [-1.0, y, 2.0]])
    return Surface(vertices, "palm")


def test_foot_grid_on_flat_floor() -> None:
    poses = foot_capture_grid(LEFT_SOLE, "right", [_floor()], half_length=HL, half_width=HW)
    assert len(poses) == 60
    np.testing.assert_allclose(poses[:, 2:5], 0.0, atol=1e-12)  # on the floor, flat
    lateral = poses[:, 1] - LEFT_SOLE[1]
    assert np.all((lateral <= -0.15 + 1e-12) & (lateral >= -0.45 - 1e-12))  # right of the sole
    np.testing.assert_allclose(sorted(set(np.round(np.degrees(poses[:, 5]), 9))), [-15, 0, 15])


def test_foot_grid_follows_the_sole_heading() -> None:
    """Known answer: a sole facing +Y; the forward 0.5 m, lateral 0.15 m, yaw 0 placement."""
    sole = np.array([1.0, 2.0, 0.2, 0.1, -0.05, np.pi / 2])
    floor = _floor(0.2)
    poses = foot_capture_grid(
        sole, "right", [floor], half_length=HL, half_width=HW, grid=FootGrid((0.5,), (0.15,), (0,))
    )
    np.testing.assert_allclose(poses, [[1.15, 2.5, 0.2, 0.0, 0.0, np.pi / 2]], atol=1e-12)


def test_foot_grid_is_empty_for_a_surface_out_of_step_height() -> None:
    assert (
        len(foot_capture_grid(LEFT_SOLE, "right", [_floor(-0.5)], half_length=HL, half_width=HW))
        == 0
    )
    assert (
        len(foot_capture_grid(LEFT_SOLE, "right", [_floor(-0.2)], half_length=HL, half_width=HW))
        == 60
    )


def test_foot_lands_on_highest_surface_and_skips_palm_only_surfaces() -> None:
    step = square_surface([0.0, 0.0, 0.1], [0, 0, 1], half_size_m=3.0, tag="both")
    wall = square_surface([0.0, 0.0, 0.2], [0, 0, 1], half_size_m=3.0, tag="palm")
    poses = foot_capture_grid(
        LEFT_SOLE, "right", [_floor(), step, wall], half_length=HL, half_width=HW
    )
    np.testing.assert_allclose(poses[:, 2], 0.1)


def test_sole_corner_outside_polygon_is_rejected() -> None:
    """A 0.3 m wide strip holds a sole centred on it, not one whose corner pokes 1 cm over."""
    strip = Surface(
        np.array([[-1, -0.15, 0], [1, -0.15, 0], [1, 0.15, 0], [-1, 0.15, 0.0]]), "foot"
    )
    inside = 0.15 - 0.065
    _, valid = project_feet(
        [[0.0, inside], [0.0, inside + 0.01]],
        [0.0, 0.0],
        [strip],
        half_length=HL,
        half_width=HW,
        reference_height_m=0.0,
    )
    assert valid.tolist() == [True, False]
    _, yawed = project_feet(
        [[0.0, inside]], [0.3], [strip], half_length=HL, half_width=HW, reference_height_m=0.0
    )
    assert not yawed[0]  # a yawed sole's corner leaves the strip


def test_foot_on_tilted_plane_has_its_normal_and_heading() -> None:
    normal = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    plane = square_surface([0.3, -0.2, 0.05], normal, half_size_m=1.0, tag="foot")
    poses, valid = project_feet(
        [[0.3, -0.2]], [0.4], [plane], half_length=HL, half_width=HW, reference_height_m=0.0
    )
    assert valid[0]
    R = rotations_from_rpy(poses[:, 3:])[0]
    np.testing.assert_allclose(R[:, 2], normal, atol=1e-12)
    np.testing.assert_allclose(poses[0, :3], [0.3, -0.2, 0.05], atol=1e-12)
    heading = np.arctan2(R[1, 0], R[0, 0])
    assert heading == pytest.approx(0.4, abs=1e-12)


def test_palm_rays_hit_a_wall_at_the_expected_distance() -> None:
    """Horizontal rays from a shoulder 0.4 m from the wall: hit at 0.4 / cos(azimuth - 90 deg)."""
    shoulder = np.array([0.0, 0.2, 1.3])
    fan = PalmFan(elevation_deg=(0.0,), azimuth_deg=(60.0, 90.0, 120.0))
    poses = palm_capture_rays(LEFT_SOLE, shoulder, "left", [_wall_left(0.6)], reach_m=0.9, fan=fan)
    distances = np.linalg.norm(poses[:, :3] - shoulder, axis=1)
    np.testing.assert_allclose(distances, 0.4 / np.cos(np.radians([30, 0, 30])), atol=1e-12)
    np.testing.assert_allclose(poses[:, 1], 0.6, atol=1e-12)
    R = rotations_from_rpy(poses[:, 3:])
    np.testing.assert_allclose(R[:, :, 2], np.tile([0, -1, 0], (3, 1)), atol=1e-12)  # to robot
    np.testing.assert_allclose(R[:, :, 0], np.tile([0, 0, -1], (3, 1)), atol=1e-12)  # fingers down


def test_palm_rays_respect_reach_side_and_tilt() -> None:
    shoulder = np.array([0.0, 0.2, 1.3])
    assert len(palm_capture_rays(LEFT_SOLE, shoulder, "left", [_wall_left(1.5)], reach_m=0.9)) == 0
    assert len(palm_capture_rays(LEFT_SOLE, shoulder, "right", [_wall_left(0.6)], reach_m=0.9)) == 0
    table = square_surface([0.3, 0.4, 0.8], [0, 0, 1], half_size_m=1.0, tag="palm")
    assert len(palm_capture_rays(LEFT_SOLE, shoulder, "left", [table], reach_m=0.9)) == 0
    assert len(PalmFan().elevation_deg) * len(PalmFan().azimuth_deg) == 153


def test_palm_takes_nearest_wall() -> None:
    direction = np.array([[0.0, 1.0, 0.0]])
    near, far = _wall_left(0.5), _wall_left(0.7)
    poses, valid = project_palms([0.0, 0.0, 1.0], direction, [far, near], reach_m=1.0)
    assert valid[0]
    assert poses[0, 1] == pytest.approx(0.5)


def test_talos_arm_reaches_the_known_wall_pose(talos: RobotModel) -> None:
    """The reachable left-palm pose [0.15, 0.58, 0.75] lies within the left arm's reach."""
    arm = arm_model(talos, "left_palm")
    shoulder = arm.shoulder_in_world(LEFT_SOLE, talos.com(talos.q_reference))
    assert 0.6 < arm.reach_m < 1.2
    assert np.linalg.norm(np.array([0.15, 0.58, 0.75]) - shoulder) < arm.reach_m
    mirrored = arm_model(talos, "right_palm")
    assert mirrored.reach_m == pytest.approx(arm.reach_m)
    assert mirrored.shoulder_from_com_in_heading[1] < 0.0 < arm.shoulder_from_com_in_heading[1]


def test_random_tilted_surface_within_bounds() -> None:
    rng = np.random.default_rng(3)
    for _ in range(100):
        surface = random_tilted_surface([1.0, 2.0, 0.3], [0, 0, 1], rng, tag="foot")
        assert np.degrees(np.arccos(abs(surface.normal[2]))) <= 25.0 + 1e-9
        assert abs((np.array([1.0, 2.0, 0.3]) - surface.vertices[0]) @ surface.normal) < 1e-12


def test_surface_rejects_bad_polygons() -> None:
    with pytest.raises(SurfaceError, match="tag: 'hand' is not one of"):
        Surface(np.eye(3), "hand")
    with pytest.raises(SurfaceError, match="not convex"):
        Surface(np.array([[0, 0, 0], [2, 0, 0], [0.5, 0.5, 0], [0, 2, 0.0]]), "foot")
    with pytest.raises(SurfaceError, match="not coplanar"):
        Surface(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.1], [0, 1, 0.0]]), "foot")
    with pytest.raises(SurfaceError, match="zero area"):
        Surface(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), "foot")


def test_rpy_round_trip_including_gimbal_lock() -> None:
    rng = np.random.default_rng(1)
    rpy = rng.uniform(-np.pi, np.pi, (200, 3))
    rpy[:50, 1] = np.pi / 2
    rpy[50:100, 1] = -np.pi / 2
    R = rotations_from_rpy(rpy)
    np.testing.assert_allclose(rotations_from_rpy(rpy_from_rotations(R)), R, atol=1e-9)
