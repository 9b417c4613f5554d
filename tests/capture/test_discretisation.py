"""Labels do not hinge on the knot spacing: halving ``dt`` changes few zero-step labels."""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np
import pytest

from capgen.capture.labeler import CaptureLabeler, CaptureSettings
from capgen.robot import RobotModel

FOOT = [0.0, 0.085, 0.0, 0.0, 0.0, 0.0]


def _random_zero_step(rng: np.random.Generator, mass: float) -> dict[str, Any]:
    """CoM within +-3 cm of the sole centre horizontally at 0.84..0.88 m, pushed by up to
    0.7 m/s in a random azimuth and an elevation within +-30 deg."""
    offset = rng.uniform(-0.03, 0.03, 2)
    height = rng.uniform(0.84, 0.88)
    speed = rng.uniform(0.0, 0.7)  # [m/s]
    azimuth = rng.uniform(-math.pi, math.pi)
    elevation = rng.uniform(-math.radians(30), math.radians(30))
    direction = np.array(
        [
            math.cos(elevation) * math.cos(azimuth),
            math.cos(elevation) * math.sin(azimuth),
            math.sin(elevation),
        ]
    )
    return {
        "motion": "zero_step",
        "stance_foot": "left",
        "stance_foot_pose": FOOT,
        "com_position": [FOOT[0] + offset[0], FOOT[1] + offset[1], height],
        "linear_momentum": (mass * speed * direction).tolist(),
    }


@pytest.mark.slow
def test_halving_the_knot_spacing_changes_few_labels(
    talos: RobotModel, labeler: CaptureLabeler
) -> None:
    assert labeler.settings.dt == pytest.approx(0.1)
    fine = CaptureLabeler(talos, CaptureSettings(dt=0.05))
    rng = np.random.default_rng(20260917)
    problems = [_random_zero_step(rng, talos.mass) for _ in range(100)]
    coarse = [labeler.label(p) for p in problems]
    fine_results = [fine.label(p) for p in problems]
    coarse_labels = [r.captured for r in coarse]
    fine_labels = [r.captured for r in fine_results]
    both = [
        (a, b)
        for a, b in zip(coarse, fine_results, strict=True)
        if a.captured is not None and b.captured is not None
    ]
    differ = Counter((a.reason, b.reason) for a, b in both if a.captured != b.captured)
    disagreements = sum(differ.values())
    print(
        f"\ndt 0.1 vs 0.05: {disagreements} of {len(both)} labels differ "
        f"{dict(differ)}; captured {coarse_labels.count(True)} (dt 0.1), "
        f"{fine_labels.count(True)} (dt 0.05)"
    )
    assert len(both) >= 95
    for labels in (coarse_labels, fine_labels):
        assert labels.count(True) >= 20 and labels.count(False) >= 20, labels
    assert disagreements <= 3
