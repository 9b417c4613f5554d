"""Palm problems, and opposite-side ones with known labels, shared by the labeler's physics
tests and the shipped model's (tests/capture/test_labeler_physics.py labels them with the
labeler).

Standing on the left foot (sole at ``FOOT``, CoM ``COM`` above it), a wall beside one
shoulder, that palm where one ray of the capture-pose fan meets it.
"""

from __future__ import annotations

import numpy as np

from capgen.capture.problem import CaptureProblem
from capgen.projection import PalmFan, arm_model, palm_capture_rays, square_surface
from capgen.robot import RobotModel

FOOT = [0.0, 0.085, 0.0, 0.0, 0.0, 0.0]  # left sole [m, rad]
COM = [0.0, 0.085, 0.86]  # [m]


def palm_on_a_wall(
    robot: RobotModel, arm: str, push_y_mps: float, wall_m: float, elevation_deg: float
) -> CaptureProblem:
    """Left-stance palm problem: a wall ``wall_m`` beside the shoulder of ``arm`` (``left``:
    the same-side palm, the wall at +y with normal -y; ``right``: the opposite side, at -y
    with normal +y), the palm where the ray of ``elevation_deg`` meets it, pushed along world
    y at ``push_y_mps`` (toward the wall: positive for ``left``, negative for ``right``)."""
    if arm not in ("left", "right"):
        raise ValueError(f"arm: {arm!r}, expected 'left' or 'right'")
    side = 1.0 if arm == "left" else -1.0
    foot, com = np.array(FOOT), np.array(COM)
    shoulder = arm_model(robot, f"{arm}_palm").shoulder_in_world(foot, com)
    wall = square_surface(
        shoulder + np.array([0.0, side * wall_m, 0.0]),
        [0.0, -side, 0.0],
        half_size_m=1.5,
        tag="palm",
    )
    fan = PalmFan(elevation_deg=(elevation_deg,), azimuth_deg=(90.0,))
    poses = palm_capture_rays(
        foot, shoulder, arm, [wall], reach_m=0.85, fan=fan, min_surface_tilt_deg=0.0
    )
    if len(poses) != 1:
        raise ValueError(f"the ray at {elevation_deg} deg meets the wall {len(poses)} times")
    return CaptureProblem.from_dict(
        {
            "motion": "one_step_palm_same" if arm == "left" else "one_step_palm_opposite",
            "stance_foot": "left",
            "stance_foot_pose": FOOT,
            "com_position": COM,
            "linear_momentum": [0.0, push_y_mps * robot.mass, 0.0],
            "capture_pose": [float(x) for x in poses[0]],
        }
    )


def opposite_palm_on_a_wall(
    robot: RobotModel, push_y_mps: float, wall_m: float, elevation_deg: float
) -> CaptureProblem:
    """:func:`palm_on_a_wall` with the right arm: the opposite-side palm problem."""
    return palm_on_a_wall(robot, "right", push_y_mps, wall_m, elevation_deg)


#: A palm problem with its label: (push along y [m/s], wall distance [m], palm ray
#: elevation [deg], the labeler's label).
KnownLabel = tuple[float, float, float, bool]

#: Opposite-side palm (:func:`opposite_palm_on_a_wall`): toward the wall, stopped by the palm
#: at 0.2 s (zero-step cannot); standing still with the contact; away from the wall, which
#: the contact cannot stop.
OPPOSITE_SIDE_KNOWN_LABELS: tuple[KnownLabel, ...] = (
    (-0.3, 0.25, -70.0, True),
    (0.0, 0.25, -65.0, True),
    (0.6, 0.25, -65.0, False),
)

#: Same-side palm (:func:`palm_on_a_wall` with the left arm): toward the wall, stopped by the
#: palm at 0.2 s (zero-step cannot); standing still with the contact (at 0.4 s); away from
#: the wall, toward the unsupported side, which the contact cannot stop.
SAME_SIDE_KNOWN_LABELS: tuple[KnownLabel, ...] = (
    (0.3, 0.25, -70.0, True),
    (0.0, 0.25, -65.0, True),
    (-0.6, 0.25, -65.0, False),
)
