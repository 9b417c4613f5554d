"""The labeler benchmark's fixed, seeded problem set: a benchmark fixture, not the sampler.

The training sampler, with its own distributions and bookkeeping, comes later; this module only
draws a reproducible set of problems that exercises every capture motion with tilted feet and
hard pushes, so that timings and captured fractions can be compared from commit to commit.
Changing a range or the order of the draws changes the benchmark: record it in
``docs/benchmarks.md``.

Every problem stands on the left foot. Draws come from
``np.random.default_rng(np.random.SeedSequence([seed, motion_index]))`` with ``motion_index``
the position of the motion in :data:`MOTIONS`, so each motion's set is independent of ``n`` and
of the others (the first ``k`` of ``n`` problems are the ``k`` problems of a shorter run).

Ranges (uniform unless said otherwise; "heading frame" is the gravity-aligned frame at the
standing sole's centre with the heading (yaw) of its X axis, see ``capgen.geometry.yaw_frame``):

- Standing sole: ``x, y`` in [-1, 1] m, ``z = 0``, yaw in [-pi, pi]; its normal is drawn
  uniformly on the spherical cap within ``MAX_TILT`` = 25 deg of world Z.
- CoM in the heading frame: ``x, y`` in [-0.05, 0.05] m around the point above the sole centre,
  ``z`` in [0.80, 0.90] m (Talos' half-sitting CoM is 0.877 m above its sole).
- Linear momentum: magnitude in ``mass * [0, 1]`` kg m/s, azimuth in [-pi, pi], elevation in
  [-45, 45] deg from the horizontal plane. Angular momentum 0 (as in the paper).
- ``one_step_foot``: the right sole at ``x`` in [-0.3, 0.5] m, ``y`` in [-0.45, -0.15] m (to the
  right), height offset in [-0.1, 0.1] m, yaw in [-15, 15] deg relative to the stance heading,
  on a surface whose normal lies within 25 deg of world Z (same cap as the standing sole).
- ``one_step_palm_same``: the left palm on a wall to the left, at ``x`` in [0.0, 0.4] m, ``y`` in
  [0.3, 0.6] m, ``z`` in [0.8, 1.3] m; the contact normal (Z, out of the wall toward the robot)
  lies within 15 deg of the heading frame's -Y (``roll = +pi/2`` without jitter) and the
  fingers (X) point forward along the wall.
- ``one_step_palm_opposite``: the right palm on a wall to the right, at ``x`` in [0.0, 0.4] m,
  ``y`` in [-0.6, -0.3] m, ``z`` in [0.8, 1.3] m, normal within 15 deg of +Y. Offsets are from
  the left (standing) sole, itself about 0.085 m left of the body's centre line, so this wall
  is closer to the body than the mirror of the left one.

Palm targets are not filtered by reachability: a pose the arm cannot reach is a legitimate
negative, and the set holds reachable ones too.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from capgen.capture.problem import MOTIONS
from capgen.geometry import FloatArray, rotation_from_rpy, rpy_from_rotation

#: Largest angle of a sole's normal from world Z [rad].
MAX_TILT = np.deg2rad(25.0)
#: Largest angle of a palm's normal from the wall's nominal normal [rad].
MAX_WALL_JITTER = np.deg2rad(15.0)
#: Largest yaw of the capture foot relative to the stance heading [rad].
MAX_FOOT_YAW = np.deg2rad(15.0)
#: Largest elevation of the push from the horizontal plane [rad].
MAX_PUSH_ELEVATION = np.deg2rad(45.0)
#: Largest push per kilogram of robot [m/s].
MAX_PUSH_PER_KG = 1.0

COM_LOWER_IN_FOOT = (-0.05, -0.05, 0.80)  # [m] in the stance heading frame
COM_UPPER_IN_FOOT = (0.05, 0.05, 0.90)  # [m]
FOOT_LOWER_IN_FOOT = (-0.3, -0.45, -0.1)  # [m] capture sole in the stance heading frame
FOOT_UPPER_IN_FOOT = (0.5, -0.15, 0.1)  # [m]
PALM_SAME_LOWER_IN_FOOT = (0.0, 0.3, 0.8)  # [m] left palm, wall to the left
PALM_SAME_UPPER_IN_FOOT = (0.4, 0.6, 1.3)  # [m]
PALM_OPPOSITE_LOWER_IN_FOOT = (0.0, -0.6, 0.8)  # [m] right palm, wall to the right
PALM_OPPOSITE_UPPER_IN_FOOT = (0.4, -0.3, 1.3)  # [m]


def _cap_direction(rng: np.random.Generator, max_angle: float) -> FloatArray:
    """Unit vector drawn uniformly on the spherical cap within ``max_angle`` of +Z."""
    cos_angle = rng.uniform(np.cos(max_angle), 1.0)
    azimuth = rng.uniform(-np.pi, np.pi)
    sin_angle = np.sqrt(1.0 - cos_angle**2)
    return np.array([sin_angle * np.cos(azimuth), sin_angle * np.sin(azimuth), cos_angle])


def _sole_pose(position: FloatArray, yaw: float, normal_in_heading: FloatArray) -> list[float]:
    """Pose of a sole at ``position`` with heading ``yaw`` [rad] whose normal (Z) is
    ``normal_in_heading``, given in the sole's own heading frame.

    With ``R = Rz(yaw) Ry(pitch) Rx(roll)`` the normal in the heading frame is
    ``(cos(roll) sin(pitch), -sin(roll), cos(roll) cos(pitch))``, and X keeps the heading.
    """
    n = normal_in_heading
    roll = -float(np.arcsin(n[1]))
    pitch = float(np.arctan2(n[0], n[2]))
    return [*map(float, position), roll, pitch, float(yaw)]


def _wall_rotation(normal_in_heading: FloatArray) -> FloatArray:
    """Palm frame (in the heading frame) with Z = the normal and X as forward as possible."""
    z_axis = normal_in_heading / np.linalg.norm(normal_in_heading)
    forward = np.array([1.0, 0.0, 0.0])
    x_axis = forward - z_axis.dot(forward) * z_axis
    x_axis /= np.linalg.norm(x_axis)
    return np.column_stack([x_axis, np.cross(z_axis, x_axis), z_axis])


def _in_world(heading_in_world: pin.SE3, offset: FloatArray) -> FloatArray:
    return np.asarray(heading_in_world.act(offset), dtype=float)


def _foot_capture_pose(rng: np.random.Generator, heading_in_world: pin.SE3) -> list[float]:
    offset = rng.uniform(FOOT_LOWER_IN_FOOT, FOOT_UPPER_IN_FOOT)
    stance_yaw = float(rpy_from_rotation(heading_in_world.rotation)[2])
    yaw = stance_yaw + rng.uniform(-MAX_FOOT_YAW, MAX_FOOT_YAW)
    normal = _cap_direction(rng, MAX_TILT)
    return _sole_pose(_in_world(heading_in_world, offset), yaw, normal)


def _palm_capture_pose(
    rng: np.random.Generator, heading_in_world: pin.SE3, same_side: bool
) -> list[float]:
    lower, upper = (
        (PALM_SAME_LOWER_IN_FOOT, PALM_SAME_UPPER_IN_FOOT)
        if same_side
        else (PALM_OPPOSITE_LOWER_IN_FOOT, PALM_OPPOSITE_UPPER_IN_FOOT)
    )
    offset = rng.uniform(lower, upper)
    # Jitter drawn about +Z, then turned onto the wall normal (-Y left wall, +Y right wall).
    wall_roll = np.pi / 2 if same_side else -np.pi / 2
    normal = rotation_from_rpy(wall_roll, 0.0, 0.0) @ _cap_direction(rng, MAX_WALL_JITTER)
    rotation_palm_to_world = heading_in_world.rotation @ _wall_rotation(normal)
    position = _in_world(heading_in_world, offset)
    return [*map(float, position), *map(float, rpy_from_rotation(rotation_palm_to_world))]


def _push(rng: np.random.Generator, mass: float) -> list[float]:
    """Linear momentum after the push [kg m/s]."""
    magnitude = rng.uniform(0.0, MAX_PUSH_PER_KG * mass)
    azimuth = rng.uniform(-np.pi, np.pi)
    elevation = rng.uniform(-MAX_PUSH_ELEVATION, MAX_PUSH_ELEVATION)
    direction = np.array(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        ]
    )
    return [float(v) for v in magnitude * direction]


def _problem(rng: np.random.Generator, motion: str, mass: float) -> dict[str, Any]:
    position = np.array([*rng.uniform(-1.0, 1.0, size=2), 0.0])
    yaw = rng.uniform(-np.pi, np.pi)
    stance_pose = _sole_pose(position, yaw, _cap_direction(rng, MAX_TILT))
    heading_in_world = pin.SE3(rotation_from_rpy(0.0, 0.0, yaw), position)
    com = _in_world(heading_in_world, rng.uniform(COM_LOWER_IN_FOOT, COM_UPPER_IN_FOOT))
    problem: dict[str, Any] = {
        "motion": motion,
        "stance_foot": "left",
        "stance_foot_pose": stance_pose,
        "com_position": [float(v) for v in com],
        "linear_momentum": _push(rng, mass),
    }
    if motion == "one_step_foot":
        problem["capture_pose"] = _foot_capture_pose(rng, heading_in_world)
    elif motion in ("one_step_palm_same", "one_step_palm_opposite"):
        problem["capture_pose"] = _palm_capture_pose(
            rng, heading_in_world, motion == "one_step_palm_same"
        )
    return problem


def benchmark_problems(motion: str, n: int, seed: int, mass: float) -> list[dict[str, Any]]:
    """The first ``n`` benchmark problems of ``motion`` (JSON form, see ``CaptureProblem``).

    Args:
        motion: One of :data:`capgen.capture.problem.MOTIONS`.
        n: Number of problems.
        seed: Root seed; each motion gets its own stream ``SeedSequence([seed, motion_index])``.
        mass: Robot mass [kg], which scales the pushes.
    """
    if motion not in MOTIONS:
        raise ValueError(f"motion '{motion}' is not one of {MOTIONS}")
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if not mass > 0.0:
        raise ValueError(f"mass must be positive [kg], got {mass}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, MOTIONS.index(motion)]))
    return [_problem(rng, motion, mass) for _ in range(n)]


__all__ = ["MAX_TILT", "benchmark_problems"]
