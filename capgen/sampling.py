"""Random capture problems for training data (the paper's sampling, DESIGN.md "Sampling").

Per problem: the standing foot (left or right at random; the labeler mirrors), a sole pose with
random position and heading (irrelevant to the label by invariance, but they exercise the
features) and a tilt within ``stance_tilt_max_deg`` of world Z, uniform in solid angle; the CoM
uniform in the robot's CoM box (``limits.com_lower_in_foot..com_upper_in_foot``, the sole's heading
frame, mirrored for right stance) with its horizontal extent scaled by ``com_xy_scale`` and cut
to the box ``cap-reach`` measured (``reach.com_*_in_foot``, :func:`com_box_in_foot`); ``|l0|``
uniform in ``m * [0, momentum_per_mass_max_mps]`` with a direction uniform on the sphere band
within ``momentum_elevation_max_deg`` of the XY plane; for one-step motions a capture pose from
:mod:`capgen.projection` on a surface at random depth and tilt:

- foot: a random grid placement (the offsets inside the measured ``reach.foot_forward`` and
  ``reach.foot_lateral``, :func:`reachable_foot_grid`), on a plane through it raised or
  lowered by a depth uniform in ``+-foot_depth_max_m`` and tilted within
  ``capture_tilt_max_deg`` (uniform in solid angle);
- palm: a random ray of the robot's reachable fan (``reach.palm_rays`` of its config, measured
  by ``cap-reach``: the fan rays the arm reaches, each with its interval of depths), on a wall
  through the point at a depth uniform in the ray's interval, facing the shoulder horizontally
  and tilted within ``capture_tilt_max_deg``; a config without the table falls back to the
  whole fan and depths uniform in ``[palm_depth_min_m, summed arm segment lengths]``.

Every sampler takes an explicit :class:`numpy.random.Generator`; shards get theirs from
:func:`shard_seeds`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from capgen.capture.problem import CaptureMotion, CaptureProblem, capture_end_effector
from capgen.errors import SamplingConfigError
from capgen.geometry import MIRROR_Y, FloatArray
from capgen.projection import (
    ArmModel,
    FootGrid,
    PalmFan,
    arm_model,
    foot_grid_nominal,
    heading_frame,
    project_feet,
    project_palms,
    random_tilted_surface,
    tilted_normal,
    wall_facing_ray,
)
from capgen.robot.robot_model import RobotModel


@dataclass(frozen=True)
class SamplingConfig:
    """Every range of :func:`sample_problems`, with units."""

    stance_xy_range_m: float = 2.0  # [m] sole x, y uniform in [-r, r]
    stance_z_range_m: float = 0.3  # [m] sole z uniform in [-r, r]
    stance_tilt_max_deg: float = 25.0  # [deg] sole normal from world Z, uniform in solid angle
    # [-] scale of the CoM box's x, y extent about the sole origin. On Talos 0.35 (+-0.105 m)
    # gave 30 % zero-step (n=500) and 26 % one-step-foot (n=80) captures, the full box 17 % and 7 %.
    com_xy_scale: float = 0.35
    momentum_per_mass_max_mps: float = 1.0  # [m/s] |l0| uniform in m * [0, this]
    momentum_elevation_max_deg: float = 45.0  # [deg] l0 direction from the XY plane
    foot_depth_max_m: float = 0.1  # [m] capture plane offset along world Z, uniform in +-this
    # [m] shortest shoulder-wall distance along the ray, only without the config's palm_rays
    palm_depth_min_m: float = 0.3
    capture_tilt_max_deg: float = 25.0  # [deg] capture surface tilt from its nominal normal
    foot_grid: FootGrid = field(default_factory=FootGrid)
    palm_fan: PalmFan = field(default_factory=PalmFan)  # only without the config's palm_rays

    def __post_init__(self) -> None:
        for name in ("stance_tilt_max_deg", "momentum_elevation_max_deg", "capture_tilt_max_deg"):
            if not 0.0 <= getattr(self, name) <= 90.0:  # NaN fails too
                raise SamplingConfigError(name, "must be in [0, 90] deg")
        if not 0.0 < self.com_xy_scale <= 1.0:
            raise SamplingConfigError("com_xy_scale", "must be in (0, 1]")
        for name in (
            "stance_xy_range_m",
            "stance_z_range_m",
            "momentum_per_mass_max_mps",
            "foot_depth_max_m",
            "palm_depth_min_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):  # NaN fails too
                raise SamplingConfigError(name, f"must be a finite range >= 0, got {value}")


def shard_seeds(seed: int, n_shards: int) -> list[np.random.SeedSequence]:
    """Independent seed sequences of ``n_shards`` shards, ``SeedSequence(seed).spawn(n)``."""
    return list(np.random.SeedSequence(seed).spawn(n_shards))


def sample_problems(
    robot: RobotModel,
    motion: CaptureMotion | str,
    n: int,
    rng: np.random.Generator,
    config: SamplingConfig | None = None,
) -> list[CaptureProblem]:
    """``n`` random capture problems of one motion (enum or its value, e.g. ``zero_step``) for
    ``robot`` (see the module docstring)."""
    cfg = config or SamplingConfig()
    arms = {palm: arm_model(robot, palm) for palm in ("left_palm", "right_palm")}
    kind = CaptureMotion(motion)
    return [_sample_problem(robot, kind, rng, cfg, arms) for _ in range(n)]


def sample_stance_pose(rng: np.random.Generator, config: SamplingConfig) -> FloatArray:
    """Standing sole pose ``[x, y, z, roll, pitch, yaw]`` (m, rad) in the world."""
    xy = rng.uniform(-config.stance_xy_range_m, config.stance_xy_range_m, 2)
    z = rng.uniform(-config.stance_z_range_m, config.stance_z_range_m)
    yaw = rng.uniform(-np.pi, np.pi)
    normal = tilted_normal([0.0, 0.0, 1.0], config.stance_tilt_max_deg, rng)
    # In the heading frame Ry(pitch) Rx(roll) e_z = (cos r sin p, -sin r, cos r cos p).
    roll = -np.arcsin(normal[1])
    pitch = np.arctan2(normal[0], normal[2])
    return np.array([xy[0], xy[1], z, roll, pitch, yaw])


def sample_com(
    robot: RobotModel,
    stance_foot: str,
    stance_pose: FloatArray,
    rng: np.random.Generator,
    config: SamplingConfig,
) -> FloatArray:
    """CoM [m] in the world, uniform in :func:`com_box_in_foot` above the standing sole."""
    lower, upper = com_box_in_foot(robot, config)
    com_in_heading = rng.uniform(lower, upper)
    if stance_foot == "right":
        com_in_heading = MIRROR_Y @ com_in_heading
    frame = heading_frame(stance_pose)
    return np.asarray(frame.translation + frame.rotation @ com_in_heading)


def com_box_in_foot(robot: RobotModel, config: SamplingConfig) -> tuple[FloatArray, FloatArray]:
    """The box the CoM is drawn from, in a left standing sole's heading frame [m]: the
    optimiser's CoM bound (``limits.com_lower_in_foot..com_upper_in_foot``) with its x, y
    extent scaled by ``com_xy_scale``, cut to the box ``cap-reach`` measured the sole to hold
    (``reach.com_lower_in_foot..com_upper_in_foot``, when the config has it), so that no
    sampled CoM lies outside the robot's reachable region. On Talos the scaled bound lies
    inside the measured box, so the cut changes nothing there."""
    limits, reach = robot.config.limits, robot.config.reach
    return _com_box(
        limits.com_lower_in_foot,
        limits.com_upper_in_foot,
        None if reach is None else (reach.com_lower_in_foot, reach.com_upper_in_foot),
        config.com_xy_scale,
        robot.config.name,
    )


def _com_box(
    lower_in_foot: Sequence[float],
    upper_in_foot: Sequence[float],
    reach_box: tuple[Sequence[float], Sequence[float]] | None,
    com_xy_scale: float,
    robot_name: str,
) -> tuple[FloatArray, FloatArray]:
    """:func:`com_box_in_foot` from the config values themselves."""
    lower = np.array(lower_in_foot, dtype=float)
    upper = np.array(upper_in_foot, dtype=float)
    lower[:2] *= com_xy_scale
    upper[:2] *= com_xy_scale
    if reach_box is not None:
        lower = np.maximum(lower, reach_box[0])
        upper = np.minimum(upper, reach_box[1])
        for axis, name in enumerate("xyz"):
            if lower[axis] >= upper[axis]:
                raise SamplingConfigError(
                    "com_xy_scale" if axis < 2 else "robot.limits.com_lower_in_foot",
                    f"the CoM bound of robot.limits (x, y scaled by com_xy_scale) does not "
                    f"overlap the measured reach.com_*_in_foot along {name} "
                    f"([{lower[axis]:.3f}, {upper[axis]:.3f}] is empty); widen the bound or "
                    f"rerun cap-reach robot={robot_name}",
                )
    return lower, upper


def reachable_foot_grid(robot: RobotModel, grid: FootGrid) -> FootGrid:
    """``grid`` without the forward and lateral offsets outside the intervals ``cap-reach``
    measured a free sole to reach (``reach.foot_forward``, ``reach.foot_lateral``; the whole
    grid without a measured reach). On Talos every default offset is inside them."""
    reach = robot.config.reach
    if reach is None:
        return grid
    return _foot_grid(grid, reach.foot_forward, reach.foot_lateral, robot.config.name)


def _foot_grid(
    grid: FootGrid,
    forward_interval: Sequence[float],
    lateral_interval: Sequence[float],
    robot_name: str,
) -> FootGrid:
    """:func:`reachable_foot_grid` from the measured intervals themselves."""
    kept = []
    for name, offsets, (low, high) in (
        ("foot_grid.forward_m", grid.forward_m, forward_interval),
        ("foot_grid.lateral_m", grid.lateral_m, lateral_interval),
    ):
        inside = tuple(x for x in offsets if low <= x <= high)
        if not inside:
            raise SamplingConfigError(
                name,
                f"no offset inside the measured reach {[low, high]} of robot {robot_name}; "
                "give offsets inside it",
            )
        kept.append(inside)
    return FootGrid(kept[0], kept[1], grid.yaw_deg)


def sampling_cut(robot: Mapping[str, Any], config: SamplingConfig | None = None) -> Any:
    """What the cut to the measured reach changes for a robot config given as plain data
    (``asdict`` of a :class:`~capgen.robot.RobotConfig`, as the config hash sees it): None
    when it changes nothing (no ``reach``, or a bound and grid inside it, as on Talos), else
    the CoM box and foot offsets drawn from. The default sampler adds it to the config hash,
    so that a data set sampled before the cut (G1) is not resumed as the same config."""
    config = config or SamplingConfig()
    reach = robot.get("reach")
    if not isinstance(reach, Mapping):
        return None
    limits = robot["limits"]
    name = str(robot.get("name"))
    box_args = (limits["com_lower_in_foot"], limits["com_upper_in_foot"])
    lower, upper = _com_box(*box_args, None, config.com_xy_scale, name)
    reach_box = (reach["com_lower_in_foot"], reach["com_upper_in_foot"])
    cut_lower, cut_upper = _com_box(*box_args, reach_box, config.com_xy_scale, name)
    grid = _foot_grid(config.foot_grid, reach["foot_forward"], reach["foot_lateral"], name)
    if (
        np.array_equal(lower, cut_lower)
        and np.array_equal(upper, cut_upper)
        and grid == config.foot_grid
    ):
        return None
    return {
        "com_lower_in_foot": cut_lower.tolist(),
        "com_upper_in_foot": cut_upper.tolist(),
        "foot_forward_m": list(grid.forward_m),
        "foot_lateral_m": list(grid.lateral_m),
    }


def sample_momentum(mass: float, rng: np.random.Generator, config: SamplingConfig) -> FloatArray:
    """Linear momentum [kg m/s] in the world: ``|l|`` uniform in ``m [0, max]``, direction
    uniform on the sphere band within the elevation bound."""
    magnitude = mass * rng.uniform(0.0, config.momentum_per_mass_max_mps)
    sin_max = np.sin(np.radians(config.momentum_elevation_max_deg))
    sin_elevation = rng.uniform(-sin_max, sin_max)
    azimuth = rng.uniform(-np.pi, np.pi)
    cos_elevation = np.sqrt(1.0 - sin_elevation**2)
    direction = [cos_elevation * np.cos(azimuth), cos_elevation * np.sin(azimuth), sin_elevation]
    return np.asarray(magnitude * np.array(direction))


def sample_foot_capture(
    robot: RobotModel,
    stance_foot: str,
    stance_pose: FloatArray,
    rng: np.random.Generator,
    config: SamplingConfig,
) -> FloatArray:
    """Capture pose (6,) of the free foot: a grid placement on a plane at random depth and tilt."""
    free_foot = "right" if stance_foot == "left" else "left"
    grid = reachable_foot_grid(robot, config.foot_grid)
    positions, headings = foot_grid_nominal(stance_pose, free_foot, grid)
    index = int(rng.integers(len(positions)))
    point = positions[index] + [0.0, 0.0, rng.uniform(-1.0, 1.0) * config.foot_depth_max_m]
    surface = random_tilted_surface(
        point, [0.0, 0.0, 1.0], rng, tag="foot", max_tilt_deg=config.capture_tilt_max_deg
    )
    patch = robot.config.end_effectors[f"{free_foot}_foot"]
    poses, valid = project_feet(
        positions[index : index + 1],
        headings[index : index + 1],
        [surface],
        half_length=patch.half_length,
        half_width=patch.half_width,
        reference_height_m=float(stance_pose[2]),
        max_step_height_m=np.inf,
        max_tilt_deg=90.0,
    )
    assert valid[0], "a plane through the nominal point always holds the sole"
    return np.asarray(poses[0])


def sample_palm_capture(
    arm: ArmModel,
    stance_pose: FloatArray,
    com: FloatArray,
    rng: np.random.Generator,
    config: SamplingConfig,
    palm_rays: Sequence[tuple[float, float, float, float]] = (),
) -> FloatArray:
    """Capture pose (6,) of a palm: a fan ray hitting a wall at random depth and tilt.

    With the robot's reachable fan ``palm_rays`` (``RobotReach.palm_rays``, measured by
    ``cap-reach`` for the left arm: ``(elevation_deg, azimuth_deg, near_m, far_m)``), the ray
    is uniform among its rays (the azimuth mirrored for the right arm) and the depth uniform
    in the ray's ``[near, far]``. Without a table (configs measured before it) the ray is
    uniform on ``config.palm_fan`` and the depth on ``[palm_depth_min_m, arm.reach_m]``,
    where most walls are out of the arm's reach (the old, unbalanced behaviour).
    """
    shoulder = arm.shoulder_in_world(stance_pose, com)
    frame = heading_frame(stance_pose)
    yaw = float(np.arctan2(frame.rotation[1, 0], frame.rotation[0, 0]))
    if palm_rays:
        elevation, azimuth, near, far = palm_rays[int(rng.integers(len(palm_rays)))]
        ray = PalmFan(elevation_deg=(elevation,), azimuth_deg=(azimuth,))
        direction = ray.directions(yaw, arm.side)[0]
        depth = rng.uniform(near, far)
    else:
        directions = config.palm_fan.directions(yaw, arm.side)
        direction = directions[int(rng.integers(len(directions)))]
        depth = rng.uniform(min(config.palm_depth_min_m, arm.reach_m), arm.reach_m)
    surface = random_tilted_surface(
        shoulder + depth * direction,
        wall_facing_ray(direction),
        rng,
        tag="palm",
        max_tilt_deg=config.capture_tilt_max_deg,
    )
    poses, valid = project_palms(
        shoulder, direction[None], [surface], reach_m=np.inf, min_surface_tilt_deg=0.0
    )
    assert valid[0], "a wall through a point on the ray is hit there"
    return np.asarray(poses[0])


def _sample_problem(
    robot: RobotModel,
    motion: CaptureMotion,
    rng: np.random.Generator,
    config: SamplingConfig,
    arms: Mapping[str, ArmModel],
) -> CaptureProblem:
    """One random problem of ``motion``."""
    stance_foot = "left" if rng.integers(2) == 0 else "right"
    stance_pose = sample_stance_pose(rng, config)
    com = sample_com(robot, stance_foot, stance_pose, rng, config)
    momentum = sample_momentum(robot.mass, rng, config)
    capture_ee = capture_end_effector(motion, stance_foot)
    capture: FloatArray | None = None
    if capture_ee is not None and capture_ee.endswith("_foot"):
        capture = sample_foot_capture(robot, stance_foot, stance_pose, rng, config)
    elif capture_ee is not None:
        reach = robot.config.reach
        rays = reach.palm_rays if reach is not None else ()
        capture = sample_palm_capture(arms[capture_ee], stance_pose, com, rng, config, rays)
    return CaptureProblem(
        motion=motion,
        stance_foot=stance_foot,
        stance_foot_pose=tuple(stance_pose),
        com_position=tuple(com),
        linear_momentum=tuple(momentum),
        capture_pose=None if capture is None else tuple(capture),
    )
