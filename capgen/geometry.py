"""Poses, rotations and the left/right mirror used across the project.

A pose is ``[x, y, z, roll, pitch, yaw]`` in metres and radians with
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (Pinocchio's ``rpy`` convention), so a rotation of the
world about Z is a pure shift of ``yaw``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin

FloatArray = npt.NDArray[np.float64]

#: Reflection of the world across its XZ plane (y -> -y), the left/right mirror.
MIRROR_Y: FloatArray = np.diag([1.0, -1.0, 1.0])


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Rotation matrix ``Rz(yaw) Ry(pitch) Rx(roll)`` from Tait-Bryan angles [rad]."""
    return np.asarray(pin.rpy.rpyToMatrix(float(roll), float(pitch), float(yaw)))


def rpy_from_rotation(rotation: FloatArray) -> FloatArray:
    """Tait-Bryan angles ``[roll, pitch, yaw]`` [rad] of a rotation matrix."""
    return np.asarray(pin.rpy.matrixToRpy(np.asarray(rotation, dtype=float)))


def pose_to_se3(pose: npt.ArrayLike) -> pin.SE3:
    """Placement (``oMf``) of a ``[x, y, z, roll, pitch, yaw]`` pose."""
    p = np.asarray(pose, dtype=float)
    return pin.SE3(rotation_from_rpy(p[3], p[4], p[5]), p[:3].copy())


def se3_to_pose(placement: pin.SE3) -> FloatArray:
    """``[x, y, z, roll, pitch, yaw]`` of a placement."""
    return np.concatenate([placement.translation, rpy_from_rotation(placement.rotation)])


def yaw_frame(placement: pin.SE3) -> pin.SE3:
    """Gravity-aligned frame at a placement's origin with the heading (yaw) of its X axis.

    For a contact frame whose X axis is vertical (fingers straight up or down a wall) the
    heading is taken from its Z axis, with the sign that continues the heading of nearby
    frames tilted toward that pose (``-sign(X_z) Z_xy``), so the frame is always well defined.
    """
    rotation = placement.rotation
    x_axis = rotation[:, 0]
    if np.linalg.norm(x_axis[:2]) > 1e-6:
        heading = x_axis[:2]
    else:
        heading = -np.sign(x_axis[2]) * rotation[:2, 2]
    yaw = float(np.arctan2(heading[1], heading[0]))
    return pin.SE3(rotation_from_rpy(0.0, 0.0, yaw), placement.translation.copy())


def mirror_point(point: npt.ArrayLike) -> FloatArray:
    """Reflect a point (or free vector) across the world XZ plane."""
    return MIRROR_Y @ np.asarray(point, dtype=float)


def mirror_axial(vector: npt.ArrayLike) -> FloatArray:
    """Reflect an axial vector (angular momentum, torque) across the world XZ plane.

    An axial vector picks up the determinant of the reflection: ``-M v``.
    """
    return -(MIRROR_Y @ np.asarray(vector, dtype=float))


def mirror_pose(pose: npt.ArrayLike) -> FloatArray:
    """Mirror a contact pose across the world XZ plane, keeping a right-handed frame.

    The reflected frame ``M R M`` is a proper rotation (X stays forward, Z stays the normal,
    Y flips twice), which in angles is ``(x, -y, z, -roll, pitch, -yaw)``.
    """
    p = np.asarray(pose, dtype=float)
    return np.array([p[0], -p[1], p[2], -p[3], p[4], -p[5]])


def cross(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """``np.cross(a, b)`` of (broadcast) stacks of 3-vectors along the last axis: the same
    products and differences in the same order, so the same bits, without NumPy's overhead
    (tens of microseconds a call, which the SQP pays several times an iteration)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    out = np.empty(np.broadcast(a, b).shape)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    np.multiply(a1, b2, out=out[..., 0])
    out[..., 0] -= a2 * b1
    np.multiply(a2, b0, out=out[..., 1])
    out[..., 1] -= a0 * b2
    np.multiply(a0, b1, out=out[..., 2])
    out[..., 2] -= a1 * b0
    return out


def skew(vector: npt.ArrayLike) -> FloatArray:
    """Matrix ``[v]_x`` with ``[v]_x @ w == cross(v, w)``."""
    v = np.asarray(vector, dtype=float)
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
