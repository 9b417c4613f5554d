"""Linearised friction cones: pyramids inscribed in the Coulomb cone."""

from __future__ import annotations

import math

import numpy as np

from capgen.geometry import FloatArray


def inscribed_pyramid_faces(
    rotation_contact_to_world: FloatArray, mu: float, n_faces: int = 8
) -> FloatArray:
    """Rows ``A`` (n_faces, 3) with ``A @ f <= 0`` iff force ``f`` lies in the pyramid.

    The pyramid's edges lie on the Coulomb cone of friction coefficient ``mu`` around the
    contact normal (the contact frame's Z axis), so the pyramid is inscribed: face ``j`` with
    tangential direction ``phi_j`` reads ``t(phi_j) . f <= mu cos(pi / n_faces) n . f``. Four
    faces give the familiar ``mu / sqrt(2)``; eight give ``0.92 mu``. The normal force is
    non-negative as a consequence (two opposite faces sum to ``0 <= n . f``).
    """
    if n_faces < 3:
        raise ValueError(f"n_faces must be >= 3, got {n_faces}")
    if not mu > 0.0:
        raise ValueError(f"mu must be > 0, got {mu}")
    x_axis, y_axis, normal = (rotation_contact_to_world[:, k] for k in range(3))
    phis = 2.0 * math.pi * (np.arange(n_faces) + 0.5) / n_faces
    tangents = np.outer(np.cos(phis), x_axis) + np.outer(np.sin(phis), y_axis)
    return np.asarray(tangents - mu * math.cos(math.pi / n_faces) * normal[None, :])
