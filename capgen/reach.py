"""What a robot can reach, measured once with its own kinematics (``cap-reach``).

The samplers need the region of CoM positions above a standing sole and the intervals of
capture-pose offsets that the robot can actually reach; guessing them makes unbalanced data.
Each quantity here is a static whole-body IK question answered by
:func:`capgen.kinodynamics.whole_body.fit_initial_state` (joint limits as box constraints):

* CoM box: from the nominal CoM above the sole, bisect along each axis of the sole's heading
  frame for the farthest CoM that one foot can hold;
* free foot: on a grid of forward / lateral offsets, which ones both feet reach at once with
  the CoM within 5 cm of its nominal place between them (a stance, not a split);
* palm: for every ray of the palm fan (:class:`capgen.projection.PalmFan`) and depths on a
  grid along it, whether the palm reaches the wall the palm sampler builds there, checked as
  the labeler checks a touch-down before any dynamics (a static fit with the sole and the
  palm held, within ``tol_touchdown``); per ray the longest reachable run of depths
  ``[near, far]`` (``RobotReach.palm_rays``), the sampler's table of palm capture poses.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from capgen.geometry import FloatArray, pose_to_se3, rotation_from_rpy
from capgen.kinodynamics.centroidal_state import CentroidalState
from capgen.kinodynamics.contacts import ContactPhase, ContactSchedule
from capgen.kinodynamics.optimizer import KinoDynamicOptimizer, KinoDynamicSettings
from capgen.kinodynamics.whole_body import (
    KinematicsSettings,
    fit_initial_state,
    free_end_effector_targets,
    reference_configuration_on,
)
from capgen.projection import (
    PalmFan,
    arm_model,
    project_palms,
    square_surface,
    wall_facing_ray,
)
from capgen.robot.robot_config import RobotReach
from capgen.robot.robot_model import RobotModel

#: Largest position / orientation error of a contact counted as reached [m, rad].
CONTACT_TOLERANCE = 5e-3
#: Largest CoM error counted as reached [m].
COM_TOLERANCE = 5e-3
#: How far the CoM may leave its nominal place for a step or a palm to count as reached [m].
STANCE_COM_TOLERANCE = 0.05


@dataclass(frozen=True)
class ReachEstimate:
    """Measured reach of one robot.

    Attributes:
        reach: CoM box, free-foot and palm intervals (written into the robot config).
        nominal_com_height: Reference-posture CoM height above the sole [m].
    """

    reach: RobotReach
    nominal_com_height: float


def _left_stance(robot: RobotModel) -> ContactPhase:
    """The left sole held level at the world origin."""
    ee = robot.config.end_effectors["left_foot"]
    return ContactPhase("left_foot", (0.0,) * 6, 0.0, math.inf, ee.half_length, ee.half_width)


def _nominal_com_height(robot: RobotModel) -> float:
    """Reference-posture CoM height above the left sole [m]."""
    q_ref = robot.q_reference
    return float(robot.com(q_ref)[2] - robot.frame_placement(q_ref, "left_foot").translation[2])


def com_reachable(robot: RobotModel, com_in_foot: FloatArray, settings: KinematicsSettings) -> bool:
    """Whether the left foot alone holds the robot with its CoM at ``com_in_foot`` [m]."""
    stance = _left_stance(robot)
    free = [n for n in robot.end_effectors if n != "left_foot"]
    state = CentroidalState(np.asarray(com_in_foot, float), np.zeros(3), np.zeros(3))
    fit = fit_initial_state(
        robot,
        {"left_foot": stance.placement},
        free_end_effector_targets(robot, stance, free),
        state,
        reference_configuration_on(robot, stance),
        settings,
    )
    return fit.com_error <= COM_TOLERANCE and fit.contact_error <= CONTACT_TOLERANCE


def _bisect(reachable: Callable[[float], bool], lo: float, hi: float, iterations: int) -> float:
    """Largest ``t`` in ``[lo, hi]`` with ``reachable(t)``, assuming ``reachable(lo)``."""
    if reachable(hi):
        return hi
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if reachable(mid):
            lo = mid
        else:
            hi = mid
    return lo


def estimate_com_box(
    robot: RobotModel, settings: KinematicsSettings, span: float = 0.4, iterations: int = 8
) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
    """CoM box above a level left sole: the farthest reachable CoM along each axis of the
    sole frame from the nominal CoM (above the sole centre at the reference height)."""
    height = _nominal_com_height(robot)
    nominal = np.array([0.0, 0.0, height])
    lower, upper = nominal.copy(), nominal.copy()
    for axis in range(3):
        for sign in (-1.0, 1.0):
            direction = np.zeros(3)
            direction[axis] = sign

            def reachable(t: float, d: FloatArray = direction) -> bool:
                return com_reachable(robot, nominal + t * d, settings)

            extent = _bisect(reachable, 0.0, span, iterations)
            (upper if sign > 0 else lower)[axis] = nominal[axis] + sign * extent
    return (
        (float(lower[0]), float(lower[1]), float(lower[2])),
        (float(upper[0]), float(upper[1]), float(upper[2])),
        height,
    )


def foot_reachable(
    robot: RobotModel, offset_forward: float, offset_lateral: float, settings: KinematicsSettings
) -> bool:
    """Whether both soles reach the ground with the right one at the given offset from the
    left one (its heading frame; lateral positive toward the right, the free side) [m]."""
    left = pin.SE3.Identity()
    right = pin.SE3(rotation_from_rpy(0, 0, 0), np.array([offset_forward, -offset_lateral, 0.0]))
    mid = 0.5 * (left.translation + right.translation)
    height = _nominal_com_height(robot)
    state = CentroidalState(mid + np.array([0.0, 0.0, height]), np.zeros(3), np.zeros(3))
    stance = _left_stance(robot)
    fit = fit_initial_state(
        robot,
        {"left_foot": left, "right_foot": right},
        {},
        state,
        reference_configuration_on(robot, stance),
        settings,
    )
    # a stance, not a split: the CoM stays within STANCE_COM_TOLERANCE of its nominal height
    return fit.contact_error <= CONTACT_TOLERANCE and fit.com_error <= STANCE_COM_TOLERANCE


def estimate_foot_intervals(
    robot: RobotModel,
    settings: KinematicsSettings,
    forward: tuple[float, float] = (-0.6, 0.8),
    lateral: tuple[float, float] = (0.05, 0.8),
    steps: int = 15,
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Bounding intervals of the reachable free-foot offsets on a ``steps x steps`` grid."""
    xs = np.linspace(*forward, steps)
    ys = np.linspace(*lateral, steps)
    hits = [(x, y) for x in xs for y in ys if foot_reachable(robot, float(x), float(y), settings)]
    if not hits:
        raise RuntimeError("no free-foot offset is reachable: check the robot config")
    hx = [h[0] for h in hits]
    hy = [h[1] for h in hits]
    return (float(min(hx)), float(max(hx))), (float(min(hy)), float(max(hy)))


#: Depth grid of the palm table along each ray from the shoulder: from this [m] ...
PALM_DEPTH_MIN = 0.20
#: ... to the arm's summed segment lengths in steps of this [m].
PALM_DEPTH_STEP = 0.05
#: Fewest contiguous reachable grid depths that make a ray's interval (one isolated depth is
#: a knife edge of the IK, not an interval to sample from).
PALM_MIN_RUN = 2

PalmRay = tuple[float, float, float, float]


def palm_wall_pose(shoulder: FloatArray, direction: FloatArray, depth: float) -> pin.SE3:
    """Palm contact on the untilted wall the palm sampler builds for a ray: vertical, facing
    back along the ray's horizontal direction, through ``shoulder + depth * direction`` [m],
    the pose from :func:`capgen.projection.project_palms`."""
    surface = square_surface(
        shoulder + depth * direction, wall_facing_ray(direction), half_size_m=1.0, tag="palm"
    )
    poses, valid = project_palms(
        shoulder, direction[None], [surface], reach_m=np.inf, min_surface_tilt_deg=0.0
    )
    assert valid[0], "a wall through a point on the ray is hit there"
    return pose_to_se3(poses[0])


def _largest_run(hits: Sequence[bool], min_run: int) -> tuple[int, int] | None:
    """First and last index of the longest run of ``True`` (the nearest of equal ones), or
    ``None`` when no run has ``min_run`` elements."""
    best: tuple[int, int] | None = None
    start = None
    for i, hit in enumerate([*hits, False]):
        if hit and start is None:
            start = i
        elif not hit and start is not None:
            if i - start >= min_run and (best is None or i - start > best[1] - best[0] + 1):
                best = (start, i - 1)
            start = None
    return best


def palm_reach_grid(
    robot: RobotModel,
    palm: str,
    depths: FloatArray,
    settings: KinoDynamicSettings,
    fan: PalmFan | None = None,
    only: npt.NDArray[np.bool_] | None = None,
) -> npt.NDArray[np.bool_]:
    """(rays, depths) whether ``palm`` reaches the fan's wall at each depth, standing on the
    left sole at the world origin with the CoM at its nominal place (rays in the order of
    :meth:`PalmFan.directions`, toward the palm's side).

    The check is the labeler's before any dynamics (``KinoDynamicOptimizer._swing_paths``):
    the initial state fitted as :meth:`KinoDynamicOptimizer.initial_state` does (zero
    momentum), then a static fit with the sole and the palm held and a weak CoM target
    (``com_weight=1e-2``) from it; reached when its contact error is within
    ``settings.tol_touchdown``. ``only`` (same shape) skips the cells that are ``False``.
    """
    stance = _left_stance(robot)
    optimizer = KinoDynamicOptimizer(robot, settings)
    q_ref = reference_configuration_on(robot, stance)
    state = CentroidalState(robot.com(q_ref), np.zeros(3), np.zeros(3))
    init = optimizer.initial_state(ContactSchedule((stance,), 1.0, 0.1), state)
    if not (
        init.com_error <= settings.tol_initial_com
        and init.contact_error <= settings.tol_initial_contact
    ):
        raise RuntimeError("the nominal standing posture is not reachable: check the config")
    arm = arm_model(robot, palm)
    shoulder = arm.shoulder_in_world(stance.placement, state.com)
    directions = (fan or PalmFan()).directions(0.0, arm.side)
    reached = np.zeros((len(directions), len(depths)), dtype=bool)
    for k, direction in enumerate(directions):
        for j, depth in enumerate(depths):
            if only is not None and not only[k, j]:
                continue
            held = {
                stance.end_effector: stance.placement,
                palm: palm_wall_pose(shoulder, direction, float(depth)),
            }
            static = fit_initial_state(
                robot, held, {}, state, init.q, settings.kinematics, com_weight=1e-2
            )
            reached[k, j] = static.contact_error <= settings.tol_touchdown
    return reached


def estimate_palm_rays(
    robot: RobotModel,
    settings: KinematicsSettings,
    fan: PalmFan | None = None,
    depth_min: float = PALM_DEPTH_MIN,
    depth_step: float = PALM_DEPTH_STEP,
    min_run: int = PALM_MIN_RUN,
) -> tuple[PalmRay, ...]:
    """Reachable rays of the palm fan for the left arm: ``(elevation_deg, azimuth_deg,
    near_m, far_m)``, the longest contiguous run of grid depths (``depth_min`` to the arm's
    summed segment lengths, step ``depth_step``) reached standing on either foot.

    Both stances are measured as the labeler sees them after mirroring to left stance: the
    left palm (same-side motion) and the right palm with mirrored azimuths (opposite-side
    motion); a depth counts when both reach it. A ray without ``min_run`` such depths in a
    row is left out. About 2500 static fits (~30 s on Talos).
    """
    fan = fan or PalmFan()
    reach_m = arm_model(robot, "left_palm").reach_m
    depths = np.arange(depth_min, reach_m + 1e-9, depth_step)
    s = KinoDynamicSettings(kinematics=settings)
    same = palm_reach_grid(robot, "left_palm", depths, s, fan)
    both = same & palm_reach_grid(robot, "right_palm", depths, s, fan, only=same)
    elevation, azimuth = np.meshgrid(fan.elevation_deg, fan.azimuth_deg, indexing="ij")
    rays = []
    for k, row in enumerate(both):
        run = _largest_run(list(row), min_run)
        if run is not None:
            rays.append(
                (
                    float(elevation.ravel()[k]),
                    float(azimuth.ravel()[k]),
                    round(float(depths[run[0]]), 3),
                    round(float(depths[run[1]]), 3),
                )
            )
    if not rays:
        raise RuntimeError("no palm contact is reachable: check the robot config")
    return tuple(rays)


def estimate_reach(robot: RobotModel, settings: KinematicsSettings | None = None) -> ReachEstimate:
    """Every measurement of this module for one robot (under a minute on Talos, most of it
    the palm table)."""
    s = settings or KinematicsSettings()
    lower, upper, height = estimate_com_box(robot, s)
    forward, lateral = estimate_foot_intervals(robot, s)
    rays = estimate_palm_rays(robot, s)
    palm = (min(r[2] for r in rays), max(r[3] for r in rays))
    return ReachEstimate(RobotReach(lower, upper, forward, lateral, palm, rays), height)


def reach_yaml_block(reach: RobotReach) -> str:
    """The ``reach:`` section of a robot config, with units and provenance in comments."""

    def fmt(values: tuple[float, ...]) -> str:
        return "[" + ", ".join(f"{v:.3f}" for v in values) + "]"

    return (
        "reach:                           # measured by cap-reach (static kinematics), [m]\n"
        f"  com_lower_in_foot: {fmt(reach.com_lower_in_foot)}  # CoM box a sole holds\n"
        f"  com_upper_in_foot: {fmt(reach.com_upper_in_foot)}\n"
        f"  foot_forward: {fmt(reach.foot_forward)}       # free sole offset, forward\n"
        f"  foot_lateral: {fmt(reach.foot_lateral)}       # free sole offset, to its side\n"
        f"  palm_distance: {fmt(reach.palm_distance)}      # palm contact from the shoulder\n"
        + _palm_rays_yaml(reach.palm_rays)
    )


def _palm_rays_yaml(rays: Sequence[PalmRay]) -> str:
    """The ``palm_rays`` table of the ``reach:`` section, one ray a line (empty when none)."""
    if not rays:
        return ""
    lines = [
        "  # reachable palm fan, left arm, stance sole's heading frame (right arm: mirror):\n",
        "  # [elevation_deg (up), azimuth_deg (toward the arm's side), near_m, far_m]\n",
        "  palm_rays:\n",
    ]
    lines += [f"    - [{e:.1f}, {a:.1f}, {n:.3f}, {f:.3f}]\n" for e, a, n, f in rays]
    return "".join(lines)


def write_reach(config_path: str, reach: RobotReach) -> None:
    """Replace (or append) the ``reach:`` section of a robot config file in place, keeping
    every other line and comment as it was; written to a temporary file and renamed."""
    import os
    import re
    import tempfile
    from pathlib import Path

    path = Path(config_path)
    text = path.read_text()
    block = reach_yaml_block(reach)
    pattern = re.compile(r"^reach:.*?(?=^\S|\Z)", re.S | re.M)
    text = pattern.sub(block, text) if pattern.search(text) else text.rstrip("\n") + "\n" + block
    fd, tmp = tempfile.mkstemp(prefix=f".tmp-{path.name}-", dir=path.parent)
    with os.fdopen(fd, "w") as stream:
        stream.write(text)
    os.replace(tmp, path)


__all__ = [
    "ReachEstimate",
    "estimate_palm_rays",
    "estimate_reach",
    "palm_reach_grid",
    "palm_wall_pose",
    "reach_yaml_block",
    "write_reach",
]
