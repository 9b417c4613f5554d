"""Inscribed friction pyramids: known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from capgen.geometry import rotation_from_rpy
from capgen.kinodynamics.friction import inscribed_pyramid_faces


def _inside(faces: np.ndarray, f: np.ndarray) -> bool:
    return bool(np.all(faces @ f <= 1e-12))


@pytest.mark.parametrize("n_faces", [4, 8, 16])
def test_edges_lie_on_the_cone_and_faces_inside(n_faces: int) -> None:
    mu = 0.5
    faces = inscribed_pyramid_faces(np.eye(3), mu, n_faces)
    inscribed_mu = mu * math.cos(math.pi / n_faces)
    for phi in np.linspace(0, 2 * math.pi, 37):
        t = np.array([math.cos(phi), math.sin(phi), 0.0])
        assert _inside(faces, np.array([0, 0, 1.0]) + 0.999 * inscribed_mu * t)
        assert not _inside(faces, np.array([0, 0, 1.0]) + 1.001 * mu * t)
    assert not _inside(faces, np.array([0, 0, -1.0]))


def test_four_faces_give_mu_over_sqrt2_and_eight_keep_92_percent() -> None:
    mu = 0.5
    along_face_normal = np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0])
    f4 = inscribed_pyramid_faces(np.eye(3), mu, 4)
    assert _inside(f4, np.array([0, 0, 1.0]) + 0.999 * mu / math.sqrt(2) * along_face_normal)
    assert not _inside(f4, np.array([0, 0, 1.0]) + 1.001 * mu / math.sqrt(2) * along_face_normal)
    f8 = inscribed_pyramid_faces(np.eye(3), mu, 8)
    worst = mu * math.cos(math.pi / 8)
    assert worst > 0.92 * mu
    assert _inside(
        f8,
        np.array([0, 0, 1.0])
        + 0.999 * worst * np.array([math.cos(math.pi / 8), math.sin(math.pi / 8), 0.0]),
    )


def test_standing_on_25_degree_tilt_with_four_and_eight_faces() -> None:
    """Holding the weight on a 25 deg slope needs tan(25 deg) = 0.466 of friction along the
    slope. With the slope direction on a face normal, 4 faces offer mu/sqrt(2) = 0.354 (fails);
    with it on an edge, 8 faces offer the full mu = 0.5 (holds)."""
    tilt = math.radians(25)
    up = np.array([0.0, 0.0, 1.0])  # the ground must push straight up against gravity
    slope = rotation_from_rpy(0.0, tilt, 0.0)
    turned = slope @ rotation_from_rpy(0.0, 0.0, math.pi / 4)  # frame X 45 deg off the slope
    assert not _inside(inscribed_pyramid_faces(turned, 0.5, 4), up)
    assert _inside(inscribed_pyramid_faces(turned, 0.5, 8), up)
    assert _inside(inscribed_pyramid_faces(slope, 0.5, 4), up)  # slope along a 4-face edge
