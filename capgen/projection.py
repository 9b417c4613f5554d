"""Capture-pose projection models: where a free foot or palm can make its capture contact.

One function family, used by sampling, planning and evaluation alike (DESIGN.md "Conventions"):

- **feet** (:func:`foot_capture_grid`): a grid of nominal placements around the standing sole, in
  its gravity-aligned heading frame (forward -0.3..0.5 m, lateral 0.15..0.45 m toward the free
  foot's side, yaw 0 and +-15 deg: 60 poses), each dropped along world -Z onto the highest foot
  surface within a step height, kept only if all four sole corners lie inside the polygon;
- **palms** (:func:`palm_capture_rays`): rays from the shoulder on a fan of 17 elevations x 9
  azimuths toward the arm's side, each intersected with the nearest palm surface within reach.

Contact frames follow the project convention: Z is the surface normal pointing toward the robot
(up for feet; toward the ray origin for palms). X is chosen continuously: a sole's X is its
heading projected vertically onto the surface (the sole keeps the grid's yaw); a palm's X (along
the fingers) is world -Z projected onto the surface, which is well defined because palm surfaces
flatter than ``min_surface_tilt_deg`` from horizontal are rejected (there -Z has no direction
along the surface).

For training data, :func:`random_tilted_surface` builds the paper's "random depth and tilt": a
square plane through a nominal point whose normal is tilted at random.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from capgen.errors import ProblemError, SurfaceError
from capgen.geometry import FloatArray, pose_to_se3, yaw_frame
from capgen.robot.robot_model import RobotModel

BoolArray = npt.NDArray[np.bool_]

#: What a surface may be touched with.
SURFACE_TAGS: tuple[str, ...] = ("foot", "palm", "both")
#: Sides of the robot (end-effector prefixes).
SIDES: tuple[str, ...] = ("left", "right")

_WORLD_Z = np.array([0.0, 0.0, 1.0])
#: Signs of a rectangular patch's corners along its X and Y axes.
_CORNER_SIGNS: tuple[tuple[int, int], ...] = ((1, 1), (1, -1), (-1, -1), (-1, 1))


@dataclass(frozen=True, eq=False)
class Surface:
    """A convex planar polygon of the world that feet and/or palms may touch.

    Attributes:
        vertices: (m, 3) corners in the world [m], in order around the polygon (m >= 3).
        tag: ``foot``, ``palm`` or ``both``.
        normal: Unit normal (Newell's method); the vertices run counter-clockwise about it.
    """

    vertices: FloatArray
    tag: str = "both"
    normal: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        vertices = np.asarray(self.vertices, dtype=float)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 3:
            raise SurfaceError("vertices", f"expected (m >= 3, 3) points, got {vertices.shape}")
        if not np.all(np.isfinite(vertices)):
            raise SurfaceError("vertices", "must be finite")
        if self.tag not in SURFACE_TAGS:
            raise SurfaceError("tag", f"'{self.tag}' is not one of {SURFACE_TAGS}")
        newell = np.cross(vertices, np.roll(vertices, -1, axis=0)).sum(axis=0)
        if np.linalg.norm(newell) < 1e-12:
            raise SurfaceError("vertices", "polygon has zero area")
        normal = newell / np.linalg.norm(newell)
        if np.max(np.abs((vertices - vertices[0]) @ normal)) > 1e-6:
            raise SurfaceError("vertices", "are not coplanar (tolerance 1e-6 m)")
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "normal", normal)
        if not np.all(self.contains(vertices)):
            raise SurfaceError("vertices", "polygon is not convex (or not ordered)")

    def supports(self, end_effector: str) -> bool:
        """Whether ``foot`` or ``palm`` contacts may be made on this surface."""
        return self.tag in (end_effector, "both")

    def contains(self, points: npt.ArrayLike, tolerance: float = 1e-9) -> BoolArray:
        """(k,) whether points (k, 3) on the surface's plane lie inside the polygon [m]."""
        rel = np.asarray(points, dtype=float)[:, None, :] - self.vertices[None]
        edges = np.roll(self.vertices, -1, axis=0) - self.vertices
        side = np.cross(edges[None], rel) @ self.normal
        return np.asarray(np.all(side >= -tolerance, axis=1))


@dataclass(frozen=True)
class FootGrid:
    """Nominal foot capture placements in the standing sole's heading frame.

    Attributes:
        forward_m: Offsets along the heading [m].
        lateral_m: Offsets toward the free foot's side [m] (positive numbers).
        yaw_deg: Yaws relative to the heading [deg].
    """

    forward_m: tuple[float, ...] = (-0.3, -0.1, 0.1, 0.3, 0.5)
    lateral_m: tuple[float, ...] = (0.15, 0.25, 0.35, 0.45)
    yaw_deg: tuple[float, ...] = (-15.0, 0.0, 15.0)

    def in_heading_frame(self, free_foot: str) -> FloatArray:
        """(k, 3) ``[x, y, yaw]`` (m, m, rad) of the grid for the free foot ``left``/``right``."""
        sign = _side_sign(free_foot)
        x, y, yaw = np.meshgrid(self.forward_m, self.lateral_m, self.yaw_deg, indexing="ij")
        return np.stack([x.ravel(), sign * y.ravel(), np.radians(yaw.ravel())], axis=1)


@dataclass(frozen=True)
class PalmFan:
    """Directions of palm capture rays from the shoulder, in the stance sole's heading frame.

    Attributes:
        elevation_deg: Ray angles above the horizontal [deg] (negative: downward).
        azimuth_deg: Ray angles from the heading toward the arm's side [deg].
    """

    elevation_deg: tuple[float, ...] = tuple(-80.0 + 7.5 * i for i in range(17))
    azimuth_deg: tuple[float, ...] = tuple(15.0 * i for i in range(9))

    def directions(self, heading_rad: float, side: str) -> FloatArray:
        """(k, 3) unit ray directions in the world for the arm ``side`` and a heading [rad]."""
        elevation, azimuth = np.meshgrid(
            np.radians(self.elevation_deg), np.radians(self.azimuth_deg), indexing="ij"
        )
        yaw = heading_rad + _side_sign(side) * azimuth.ravel()
        cos_e = np.cos(elevation.ravel())
        return np.stack([cos_e * np.cos(yaw), cos_e * np.sin(yaw), np.sin(elevation.ravel())], 1)


@dataclass(frozen=True)
class ArmModel:
    """Where an arm's rays start and how far they reach.

    Attributes:
        side: ``left`` or ``right``.
        shoulder_from_com_in_heading: Shoulder minus CoM in the reference posture, in the
            standing sole's heading frame [m]; the shoulder is assumed to move with the CoM.
        reach_m: Summed segment lengths from the shoulder joint to the palm frame [m], an upper
            bound on the shoulder-palm distance.
    """

    side: str
    shoulder_from_com_in_heading: tuple[float, float, float]
    reach_m: float

    def shoulder_in_world(
        self, stance_sole_in_world: pin.SE3 | npt.ArrayLike, com_in_world: npt.ArrayLike
    ) -> FloatArray:
        """Shoulder position in the world [m] for a standing sole and a CoM [m]."""
        heading = heading_frame(stance_sole_in_world)
        offset = heading.rotation @ np.asarray(self.shoulder_from_com_in_heading)
        return np.asarray(np.asarray(com_in_world, dtype=float) + offset)


def arm_model(robot: RobotModel, palm: str) -> ArmModel:
    """Arm of ``left_palm`` or ``right_palm`` from the robot's reference posture.

    The shoulder is the first joint of the palm's kinematic chain that the other palm's chain
    does not share (``arm_left_1_joint`` on Talos).
    """
    side = palm.removesuffix("_palm")
    _side_sign(side)
    other = f"{'right' if side == 'left' else 'left'}_palm"
    chain = _joint_chain(robot, palm)
    arm = [j for j in chain if j not in set(_joint_chain(robot, other))]
    model, data, q = robot.model, robot.data, robot.q_reference
    pin.forwardKinematics(model, data, q)
    points = [data.oMi[j].translation.copy() for j in reversed(arm)]
    points.append(robot.frame_placement(q, palm).translation)
    reach = float(np.linalg.norm(np.diff(np.array(points), axis=0), axis=1).sum())
    sole = heading_frame(robot.frame_placement(q, f"{side}_foot"))
    offset = sole.rotation.T @ (points[0] - robot.com(q))
    return ArmModel(side, (float(offset[0]), float(offset[1]), float(offset[2])), reach)


def heading_frame(stance_sole_in_world: pin.SE3 | npt.ArrayLike) -> pin.SE3:
    """Gravity-aligned heading frame of a standing sole given as placement or 6-D pose."""
    if isinstance(stance_sole_in_world, pin.SE3):
        return yaw_frame(stance_sole_in_world)
    return yaw_frame(pose_to_se3(stance_sole_in_world))


def rpy_from_rotations(rotations: npt.ArrayLike) -> FloatArray:
    """Angles ``(n, 3)`` ``[roll, pitch, yaw]`` [rad] of rotations (n, 3, 3), vectorised.

    At gimbal lock (``cos(pitch) < 1e-8``, e.g. a palm on a wall with the fingers straight down)
    roll is set to 0 and yaw carries the rotation about the vertical; ``Rz Ry Rx`` of the result
    gives back the rotation to ~1e-8.
    """
    R = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    cos_pitch = np.hypot(R[:, 0, 0], R[:, 1, 0])
    pitch = np.arctan2(-R[:, 2, 0], cos_pitch)
    locked = cos_pitch < 1e-8
    roll = np.where(locked, 0.0, np.arctan2(R[:, 2, 1], R[:, 2, 2]))
    yaw = np.where(locked, np.arctan2(-R[:, 0, 1], R[:, 1, 1]), np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    return np.stack([roll, pitch, yaw], axis=1)


def project_feet(
    positions_in_world: npt.ArrayLike,
    headings_rad: npt.ArrayLike,
    surfaces: Sequence[Surface],
    *,
    half_length: float,
    half_width: float,
    reference_height_m: float,
    max_step_height_m: float = 0.3,
    max_tilt_deg: float = 35.0,
) -> tuple[FloatArray, BoolArray]:
    """Drop nominal sole placements along world -Z onto foot surfaces.

    Each placement lands on the highest foot surface (tag ``foot`` or ``both``, tilt at most
    ``max_tilt_deg`` from horizontal) whose plane lies within ``max_step_height_m`` of
    ``reference_height_m`` (the standing sole's height) under it and which holds all four sole
    corners (``+-half_length`` along X, ``+-half_width`` along Y [m]).

    Args:
        positions_in_world: (k, 2) or (k, 3) nominal positions; only x, y are used [m].
        headings_rad: (k,) sole headings (yaw of the toes) in the world [rad].
        surfaces: Candidate surfaces.

    Returns:
        ``(poses, valid)``: (k, 6) contact poses in the world (NaN where invalid) and (k,) mask.
    """
    xy = np.asarray(positions_in_world, dtype=float)[:, :2]
    headings = np.asarray(headings_rad, dtype=float)
    best_z = np.full(len(xy), -np.inf)
    poses = np.full((len(xy), 6), np.nan)
    for surface in surfaces:
        normal = surface.normal * np.sign(surface.normal[2])
        if not surface.supports("foot") or normal[2] < np.cos(np.radians(max_tilt_deg)):
            continue
        origin = surface.vertices[0]
        z = origin[2] - (xy - origin[:2]) @ normal[:2] / normal[2]
        points = np.column_stack([xy, z])
        rise = -(np.cos(headings) * normal[0] + np.sin(headings) * normal[1]) / normal[2]
        toes = np.column_stack([np.cos(headings), np.sin(headings), rise])  # on the plane
        rotations = _contact_rotations(normal, toes)
        corners = _patch_corners(points, rotations, half_length, half_width)
        inside = surface.contains(corners.reshape(-1, 3)).reshape(len(xy), 4).all(axis=1)
        ok = inside & (np.abs(z - reference_height_m) <= max_step_height_m) & (z > best_z)
        best_z = np.where(ok, z, best_z)
        poses[ok] = np.column_stack([points, rpy_from_rotations(rotations)])[ok]
    return poses, np.isfinite(best_z)


def project_palms(
    origin_in_world: npt.ArrayLike,
    directions_in_world: npt.ArrayLike,
    surfaces: Sequence[Surface],
    *,
    reach_m: float,
    min_surface_tilt_deg: float = 30.0,
) -> tuple[FloatArray, BoolArray]:
    """Intersect rays from a shoulder with palm surfaces (tag ``palm`` or ``both``).

    Each ray keeps its nearest hit within ``reach_m`` [m] inside a polygon tilted at least
    ``min_surface_tilt_deg`` from horizontal. The contact Z faces the shoulder; X is world -Z
    projected onto the surface (fingers down the wall).

    Args:
        origin_in_world: (3,) shoulder position [m].
        directions_in_world: (k, 3) unit ray directions.

    Returns:
        ``(poses, valid)``: (k, 6) contact poses in the world (NaN where invalid) and (k,) mask.
    """
    origin = np.asarray(origin_in_world, dtype=float)
    directions = np.asarray(directions_in_world, dtype=float).reshape(-1, 3)
    best_t = np.full(len(directions), np.inf)
    poses = np.full((len(directions), 6), np.nan)
    for surface in surfaces:
        if not surface.supports("palm"):
            continue
        if abs(surface.normal[2]) > np.cos(np.radians(min_surface_tilt_deg)):
            continue
        denominator = directions @ surface.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (surface.vertices[0] - origin) @ surface.normal / denominator
        t = np.where(np.abs(denominator) > 1e-9, t, np.inf)
        hits = origin + np.where(np.isfinite(t), t, 0.0)[:, None] * directions
        ok = (t > 0.0) & (t <= reach_m) & (t < best_t) & surface.contains(hits)
        if not np.any(ok):
            continue
        best_t = np.where(ok, t, best_t)
        normal = -np.sign(denominator[ok])[:, None] * surface.normal
        rotations = _contact_rotations_per_row(normal, np.broadcast_to(-_WORLD_Z, normal.shape))
        poses[ok] = np.column_stack([hits[ok], rpy_from_rotations(rotations)])
    return poses, np.isfinite(best_t)


def foot_capture_grid(
    stance_sole_in_world: pin.SE3 | npt.ArrayLike,
    free_foot: str,
    surfaces: Sequence[Surface],
    *,
    half_length: float,
    half_width: float,
    grid: FootGrid | None = None,
    max_step_height_m: float = 0.3,
    max_tilt_deg: float = 35.0,
) -> FloatArray:
    """Foot capture poses (k', 6) in the world: the grid projected onto foot surfaces.

    Args:
        stance_sole_in_world: Standing sole placement, or its 6-D pose (m, rad).
        free_foot: ``left`` or ``right``, the foot that steps (the grid is on its side).
        surfaces: Candidate surfaces; see :func:`project_feet` for the other arguments.
    """
    positions, headings = foot_grid_nominal(stance_sole_in_world, free_foot, grid or FootGrid())
    poses, valid = project_feet(
        positions,
        headings,
        surfaces,
        half_length=half_length,
        half_width=half_width,
        reference_height_m=float(positions[0, 2]),
        max_step_height_m=max_step_height_m,
        max_tilt_deg=max_tilt_deg,
    )
    return poses[valid]


def foot_grid_nominal(
    stance_sole_in_world: pin.SE3 | npt.ArrayLike, free_foot: str, grid: FootGrid
) -> tuple[FloatArray, FloatArray]:
    """Nominal grid positions (k, 3) [m] at the sole's height and headings (k,) [rad], world."""
    heading = heading_frame(stance_sole_in_world)
    local = grid.in_heading_frame(free_foot)
    offsets = np.column_stack([local[:, :2], np.zeros(len(local))])
    positions = heading.translation + offsets @ heading.rotation.T
    yaw = float(np.arctan2(heading.rotation[1, 0], heading.rotation[0, 0]))
    return positions, yaw + local[:, 2]


def palm_capture_rays(
    stance_sole_in_world: pin.SE3 | npt.ArrayLike,
    shoulder_in_world: npt.ArrayLike,
    side: str,
    surfaces: Sequence[Surface],
    *,
    reach_m: float,
    fan: PalmFan | None = None,
    min_surface_tilt_deg: float = 30.0,
) -> FloatArray:
    """Palm capture poses (k', 6) in the world: the fan of rays projected onto palm surfaces.

    Args:
        stance_sole_in_world: Standing sole placement or pose; its heading orients the fan.
        shoulder_in_world: (3,) ray origin [m] (see :meth:`ArmModel.shoulder_in_world`).
        side: ``left`` or ``right``, the arm that reaches.
        surfaces: Candidate surfaces; see :func:`project_palms` for the other arguments.
    """
    heading = heading_frame(stance_sole_in_world)
    yaw = float(np.arctan2(heading.rotation[1, 0], heading.rotation[0, 0]))
    directions = (fan or PalmFan()).directions(yaw, side)
    poses, valid = project_palms(
        shoulder_in_world,
        directions,
        surfaces,
        reach_m=reach_m,
        min_surface_tilt_deg=min_surface_tilt_deg,
    )
    return poses[valid]


def wall_facing_ray(direction_in_world: npt.ArrayLike) -> FloatArray:
    """Unit normal of the vertical wall that faces back along a ray toward its origin: minus
    the ray's horizontal direction (the palm samplers' nominal wall, before any tilt)."""
    d = np.asarray(direction_in_world, dtype=float)
    horizontal = np.hypot(d[0], d[1])
    if horizontal < 1e-9:
        raise ProblemError("direction", "a vertical ray has no wall facing back along it")
    return np.array([-d[0] / horizontal, -d[1] / horizontal, 0.0])


def tilted_normal(
    nominal_normal: npt.ArrayLike, max_tilt_deg: float, rng: np.random.Generator
) -> FloatArray:
    """A unit vector within ``max_tilt_deg`` of ``nominal_normal``, uniform in solid angle."""
    normal = _unit(np.asarray(nominal_normal, dtype=float))
    u, v = _tangent_basis(normal)
    cos_tilt = rng.uniform(np.cos(np.radians(max_tilt_deg)), 1.0)
    azimuth = rng.uniform(-np.pi, np.pi)
    sin_tilt = np.sqrt(1.0 - cos_tilt**2)
    return _unit(cos_tilt * normal + sin_tilt * (np.cos(azimuth) * u + np.sin(azimuth) * v))


def random_tilted_surface(
    point_in_world: npt.ArrayLike,
    nominal_normal: npt.ArrayLike,
    rng: np.random.Generator,
    *,
    tag: str,
    max_tilt_deg: float = 25.0,
    half_size_m: float = 1.0,
) -> Surface:
    """Square surface (side ``2 half_size_m`` [m]) through a point, normal tilted at random.

    The normal is drawn by :func:`tilted_normal`; the caller moves ``point_in_world`` for the
    random depth.
    """
    normal = tilted_normal(nominal_normal, max_tilt_deg, rng)
    return square_surface(point_in_world, normal, half_size_m=half_size_m, tag=tag)


def square_surface(
    center_in_world: npt.ArrayLike, normal: npt.ArrayLike, *, half_size_m: float, tag: str
) -> Surface:
    """Square surface centred on a point with the given normal (counter-clockwise about it)."""
    unit = _unit(np.asarray(normal, dtype=float))
    u, v = _tangent_basis(unit)
    center = np.asarray(center_in_world, dtype=float)
    signs = ((1, 1), (-1, 1), (-1, -1), (1, -1))
    return Surface(np.array([center + half_size_m * (a * u + b * v) for a, b in signs]), tag)


def _contact_rotations(normal: FloatArray, forward: FloatArray) -> FloatArray:
    """(k, 3, 3) frames with Z = ``normal`` (3,) and X = ``forward`` (k, 3) projected on it."""
    return _contact_rotations_per_row(np.broadcast_to(normal, forward.shape), forward)


def _contact_rotations_per_row(normals: FloatArray, forward: FloatArray) -> FloatArray:
    """(k, 3, 3) frames with Z = ``normals`` (k, 3) and X = ``forward`` projected on the plane."""
    x = forward - np.sum(forward * normals, axis=1, keepdims=True) * normals
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return np.stack([x, np.cross(normals, x), normals], axis=2)


def _patch_corners(
    positions: FloatArray, rotations: FloatArray, half_length: float, half_width: float
) -> FloatArray:
    """(k, 4, 3) corners of rectangular patches in the world [m]."""
    local = np.array([[a * half_length, b * half_width, 0.0] for a, b in _CORNER_SIGNS])
    return positions[:, None, :] + np.einsum("kij,cj->kci", rotations, local)


def _joint_chain(robot: RobotModel, end_effector: str) -> list[int]:
    """Joint ids from an end-effector's parent joint up to (not including) the universe."""
    joint = robot.model.frames[robot.end_effectors[end_effector].frame_id].parentJoint
    chain = []
    while joint > 0:
        chain.append(int(joint))
        joint = robot.model.parents[joint]
    return chain


def _side_sign(side: str) -> float:
    """+1 for ``left``, -1 for ``right``."""
    if side not in SIDES:
        raise ProblemError("side", f"'{side}' is not one of {SIDES}")
    return 1.0 if side == "left" else -1.0


def _tangent_basis(normal: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors completing ``normal`` to a right-handed basis ``(u, v, normal)``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = _unit(np.cross(helper, normal))
    return u, np.cross(normal, u)


def _unit(vector: FloatArray) -> FloatArray:
    """``vector`` scaled to unit length."""
    return np.asarray(vector / np.linalg.norm(vector))
