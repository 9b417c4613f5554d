"""What a robot can reach, measured once with its own kinematics (``cap-reach``).

The samplers need the region of CoM positions above a standing sole and the intervals of
capture-pose offsets that the robot can actually reach; guessing them makes unbalanced data.
Each quantity here is a static whole-body IK question answered by
:func:`capgen.kinodynamics.whole_body.fit_initial_state` (joint limits as box constraints):

* CoM box: from the nominal CoM above the sole, bisect along each axis of the sole's heading
  frame for the farthest CoM that one foot can hold;
* free foot: on a grid of forward / lateral offsets, which ones both feet reach at once with
  the CoM within 5 cm of its nominal place between them (a stance, not a split);
* palm: along a fan of rays from the shoulder, the nearest and farthest palm contact the arm
  reaches with the CoM within 5 cm of its nominal place.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from capgen.geometry import FloatArray, rotation_from_rpy
from capgen.kinodynamics.centroidal_state import CentroidalState
from capgen.kinodynamics.contacts import ContactPhase
from capgen.kinodynamics.whole_body import (
    KinematicsSettings,
    fit_initial_state,
    free_end_effector_targets,
    kinematic_chain,
    reference_configuration_on,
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


def palm_reachable(
    robot: RobotModel, distance: float, pitch: float, yaw: float, settings: KinematicsSettings
) -> bool:
    """Whether the left palm reaches a wall facing the shoulder at ``distance`` [m] along the
    ray of ``pitch`` (down positive) and ``yaw`` (outward positive) [rad], standing on the
    left sole at the world origin."""
    shoulder = _shoulder(robot)
    direction = np.array(
        [math.cos(pitch) * math.sin(yaw), math.cos(pitch) * math.cos(yaw), -math.sin(pitch)]
    )
    point = shoulder + distance * direction
    normal = -direction  # the wall faces the robot
    x_axis = np.array([0.0, 0.0, -1.0]) - normal * (-normal[2])  # fingers down the wall
    if np.linalg.norm(x_axis) < 1e-6:
        x_axis = np.array([1.0, 0.0, 0.0])
    x_axis /= np.linalg.norm(x_axis)
    rotation = np.column_stack([x_axis, np.cross(normal, x_axis), normal])
    palm = pin.SE3(rotation, point)
    stance = _left_stance(robot)
    q_guess = reference_configuration_on(robot, stance)
    state = CentroidalState(robot.com(q_guess), np.zeros(3), np.zeros(3))
    fit = fit_initial_state(
        robot, {"left_foot": stance.placement, "left_palm": palm}, {}, state, q_guess, settings
    )
    # reached by the arm, not by leaning the whole body over
    return fit.contact_error <= CONTACT_TOLERANCE and fit.com_error <= STANCE_COM_TOLERANCE


def _shoulder(robot: RobotModel) -> FloatArray:
    """Shoulder of the left arm (its chain's first joint) in the reference posture with the
    left sole at the world origin [m]."""
    stance = _left_stance(robot)
    q = reference_configuration_on(robot, stance)
    chain_v, _ = kinematic_chain(robot, "left_palm")
    first = min(chain_v)
    joint = next(j for j in range(1, robot.model.njoints) if robot.model.joints[j].idx_v == first)
    pin.forwardKinematics(robot.model, robot.data, q)
    return np.array(robot.data.oMi[joint].translation)


def estimate_palm_interval(robot: RobotModel, settings: KinematicsSettings) -> tuple[float, float]:
    """Nearest and farthest palm contact reached along a fan of rays (pitch 0..60 deg down,
    yaw -30..60 deg outward) from the shoulder [m]."""
    near, far = math.inf, 0.0
    for pitch in np.radians([0.0, 30.0, 60.0]):
        for yaw in np.radians([-30.0, 15.0, 60.0]):

            def reachable(d: float, p: float = float(pitch), y: float = float(yaw)) -> bool:
                return palm_reachable(robot, d, p, y, settings)

            distances = [d for d in np.linspace(0.15, 0.9, 16) if reachable(float(d))]
            if distances:
                near = min(near, float(min(distances)))
                far = max(far, float(max(distances)))
    if far == 0.0:
        raise RuntimeError("no palm contact is reachable: check the robot config")
    return near, far


def estimate_reach(robot: RobotModel, settings: KinematicsSettings | None = None) -> ReachEstimate:
    """Every measurement of this module for one robot (a few seconds)."""
    s = settings or KinematicsSettings()
    lower, upper, height = estimate_com_box(robot, s)
    forward, lateral = estimate_foot_intervals(robot, s)
    palm = estimate_palm_interval(robot, s)
    return ReachEstimate(RobotReach(lower, upper, forward, lateral, palm), height)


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
    )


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


__all__ = ["ReachEstimate", "estimate_reach", "reach_yaml_block", "write_reach"]
