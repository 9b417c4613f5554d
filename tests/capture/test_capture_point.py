"""The labeler against the linear inverted pendulum's capture point on flat ground."""

from __future__ import annotations

import math

import numpy as np
import pytest

from capgen.capture.labeler import CaptureLabeler

SOLE_HALF = np.array([0.10, 0.065])  # Talos sole half extents [m] (conf/robot/talos.yaml)
FOOT_Y = 0.085


def _distance_outside(point: np.ndarray) -> float:
    """Signed distance of a point in the sole frame to the sole rectangle (< 0 inside)."""
    d = np.abs(point) - SOLE_HALF
    outside = np.linalg.norm(np.maximum(d, 0.0))
    return float(outside if outside > 0 else np.max(d))


@pytest.mark.slow
def test_capture_point_decides_zero_step_capture(labeler: CaptureLabeler) -> None:
    """xi = r + l / (m omega), omega = sqrt(g / h): captured whenever xi lies 3 cm or more
    inside the sole, not captured whenever it lies 10 cm or more outside (angular momentum and
    CoM height changes may widen the region a little, not more). 200 random horizontal pushes
    from random CoM positions over the sole."""
    rng = np.random.default_rng(20261212)
    mass = labeler.robot.mass
    height = 0.86
    omega = math.sqrt(9.81 / height)
    checked = {"inside": 0, "outside": 0}
    failures = []
    while sum(checked.values()) < 200:
        com_xy = rng.uniform(-1, 1, 2) * np.array([0.06, 0.03])
        want_inside = checked["inside"] <= checked["outside"]
        target = (
            rng.uniform(-1, 1, 2) * (SOLE_HALF - 0.03)
            if want_inside
            else _point_outside(rng, 0.10 + rng.uniform(0, 0.15))
        )
        velocity = (target - com_xy) * omega  # xi = com + v / omega
        xi = com_xy + velocity / omega
        margin = _distance_outside(xi)
        if -0.03 < margin < 0.10:
            continue
        problem = {
            "motion": "zero_step",
            "stance_foot": "left",
            "stance_foot_pose": [0.0, FOOT_Y, 0.0, 0.0, 0.0, 0.0],
            "com_position": [com_xy[0], FOOT_Y + com_xy[1], height],
            "linear_momentum": [mass * velocity[0], mass * velocity[1], 0.0],
        }
        result = labeler.label(problem)
        expected = margin <= -0.03
        checked["inside" if expected else "outside"] += 1
        if result.captured is not expected:
            failures.append((xi.round(3).tolist(), round(margin, 3), result.reason))
    assert not failures, failures


def _point_outside(rng: np.random.Generator, distance: float) -> np.ndarray:
    """A point at ``distance`` outside the sole rectangle, in a random direction."""
    angle = rng.uniform(0, 2 * math.pi)
    direction = np.array([math.cos(angle), math.sin(angle)])
    # walk out from the centre until the rectangle is left, then add the distance
    t = np.min(SOLE_HALF / np.maximum(np.abs(direction), 1e-9))
    edge = t * direction
    return edge + distance * direction
