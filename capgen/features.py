"""Network inputs of capture problems in the canonical frame (shared by training and planning).

**Canonical frame.** Right-stance problems are first mirrored across the world XZ plane
(``y -> -y``, :mod:`capgen.geometry`), so the standing foot is always the left one. The frame is
then the gravity-aligned heading frame of the standing sole (:func:`capgen.geometry.yaw_frame`):
origin at the sole, Z up (against gravity), X along the sole's heading. A point ``p`` of the world
maps to ``A (p - p_sole)`` and a free vector ``v`` to ``A v`` with ``A = Rz(heading)^T M``, where
``M`` is the mirror (or the identity for left stance). A contact rotation ``R`` maps to
``A R M``, a proper rotation (see :func:`capgen.geometry.mirror_pose`).

**Encoding.** SI units, nothing mass-normalised (the network normalises its inputs). Rotations are
encoded by columns of the rotation matrix, never by Euler angles, so palms on walls (pitch near
+-90 deg, where Tait-Bryan angles degenerate) are continuous inputs.

==========================  ===  ==================================================================
input                        d    columns
==========================  ===  ==================================================================
standing sole tilt           2    x, y of the sole normal (its Z axis) in the canonical frame; z is
                                  ``sqrt(1 - x^2 - y^2)``. The paper's foot x, y, z, yaw are 0 by
                                  construction of the frame and are dropped.
CoM ``r0``                   3    [m]
linear momentum ``l0``       3    [kg m/s]
**zero-step total**          8    (paper: 12)
capture contact position     3    [m] (one-step only)
capture contact rotation     6    normal (Z column) and X column of ``R`` in the canonical frame
**one-step total**          17    (paper: 18)
==========================  ===  ==================================================================

The angular momentum ``k0`` is not an input (the paper assumes ``k0 = 0``). Bump
:data:`FEATURE_SCHEMA_VERSION` whenever a column changes meaning or order.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from capgen.capture.problem import STANCE_FEET, CaptureMotion, CaptureProblem
from capgen.errors import ProblemError
from capgen.geometry import MIRROR_Y, FloatArray

BoolArray = npt.NDArray[np.bool_]

#: Version of the feature layout below; stored with datasets and trained models.
FEATURE_SCHEMA_VERSION = 1

_AXES = ("x", "y", "z")

ZERO_STEP_FEATURE_NAMES: tuple[str, ...] = (
    "sole_normal_in_foot_x",
    "sole_normal_in_foot_y",
    *(f"com_in_foot_{a}_m" for a in _AXES),
    *(f"linear_momentum_in_foot_{a}_kgmps" for a in _AXES),
)
CAPTURE_FEATURE_NAMES: tuple[str, ...] = (
    *(f"capture_position_in_foot_{a}_m" for a in _AXES),
    *(f"capture_normal_in_foot_{a}" for a in _AXES),
    *(f"capture_x_axis_in_foot_{a}" for a in _AXES),
)


def feature_names(motion: CaptureMotion | str) -> tuple[str, ...]:
    """Column names of :func:`features` for a motion (8 zero-step, 17 one-step)."""
    if CaptureMotion(motion).is_one_step:
        return ZERO_STEP_FEATURE_NAMES + CAPTURE_FEATURE_NAMES
    return ZERO_STEP_FEATURE_NAMES


def rotations_from_rpy(rpy: npt.ArrayLike) -> FloatArray:
    """Rotations ``Rz(yaw) Ry(pitch) Rx(roll)`` (n, 3, 3) of angles ``(n, 3)`` [rad], vectorised."""
    angles = np.asarray(rpy, dtype=float).reshape(-1, 3)
    cr, cp, cy = np.cos(angles).T
    sr, sp, sy = np.sin(angles).T
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
            np.stack([-sp, cp * sr, cp * cr], axis=-1),
        ],
        axis=1,
    )


def _headings(rotations: FloatArray) -> FloatArray:
    """Heading angles (n,) [rad] of frames, as :func:`capgen.geometry.yaw_frame` defines them."""
    x_axis = rotations[:, :, 0]
    z_axis = rotations[:, :, 2]
    flat = np.linalg.norm(x_axis[:, :2], axis=1) > 1e-6
    heading = np.where(flat[:, None], x_axis[:, :2], -np.sign(x_axis[:, 2:3]) * z_axis[:, :2])
    return np.asarray(np.arctan2(heading[:, 1], heading[:, 0]))


@dataclass(frozen=True, eq=False)
class CanonicalFrames:
    """Canonical frames of ``n`` problems (see the module docstring).

    Attributes:
        mirrored: (n,) whether the problem was mirrored (right stance).
        origin_in_world: (n, 3) standing sole origin in the world [m].
        world_to_canonical: (n, 3, 3) linear part ``A = Rz(heading)^T M``; improper
            (determinant -1) for mirrored rows.
    """

    mirrored: BoolArray
    origin_in_world: FloatArray
    world_to_canonical: FloatArray

    def points(self, points_in_world: npt.ArrayLike) -> FloatArray:
        """Points (n, 3) [m] of the world in the canonical frames."""
        offset = np.asarray(points_in_world, dtype=float) - self.origin_in_world
        return np.asarray(np.einsum("nij,nj->ni", self.world_to_canonical, offset))

    def vectors(self, vectors_in_world: npt.ArrayLike) -> FloatArray:
        """Free vectors (n, 3) (momenta, directions) of the world in the canonical frames."""
        return np.asarray(
            np.einsum("nij,nj->ni", self.world_to_canonical, np.asarray(vectors_in_world))
        )

    def rotations(self, rotations_in_world: npt.ArrayLike) -> FloatArray:
        """Contact rotations (n, 3, 3) of the world in the canonical frames (``A R M``)."""
        rotations = np.asarray(rotations_in_world, dtype=float)
        return np.asarray(self.world_to_canonical @ rotations @ _mirrors(self.mirrored))


def canonical_frames(
    stance_foot: Sequence[str], stance_foot_pose: npt.ArrayLike
) -> CanonicalFrames:
    """Canonical frames of ``n`` standing soles.

    Args:
        stance_foot: (n,) ``left`` or ``right`` per problem.
        stance_foot_pose: (n, 6) standing sole poses ``[x, y, z, roll, pitch, yaw]`` in the world
            (m, rad).
    """
    poses = _rows(stance_foot_pose, 6, "stance_foot_pose")
    mirrored = _mirrored(stance_foot, len(poses))
    mirror = _mirrors(mirrored)
    sole_rotations = mirror @ rotations_from_rpy(poses[:, 3:]) @ mirror
    heading = _headings(sole_rotations)
    c, s = np.cos(heading), np.sin(heading)
    zeros, ones = np.zeros_like(c), np.ones_like(c)
    heading_transposed = np.stack(
        [
            np.stack([c, s, zeros], -1),
            np.stack([-s, c, zeros], -1),
            np.stack([zeros, zeros, ones], -1),
        ],
        axis=1,
    )
    return CanonicalFrames(mirrored, poses[:, :3].copy(), heading_transposed @ mirror)


def features(
    stance_foot: Sequence[str],
    stance_foot_pose: npt.ArrayLike,
    com_position: npt.ArrayLike,
    linear_momentum: npt.ArrayLike,
    capture_pose: npt.ArrayLike | None = None,
) -> FloatArray:
    """Features (n, d) of ``n`` problems, columns as :func:`feature_names` (d = 8 or 17).

    Args:
        stance_foot: (n,) ``left`` or ``right``.
        stance_foot_pose: (n, 6) standing sole poses in the world (m, rad).
        com_position: (n, 3) CoM in the world [m].
        linear_momentum: (n, 3) linear momentum in the world [kg m/s].
        capture_pose: (n, 6) capture contact poses in the world (m, rad) for one-step motions,
            ``None`` for zero-step.
    """
    frames = canonical_frames(stance_foot, stance_foot_pose)
    n = len(frames.mirrored)
    poses = _rows(stance_foot_pose, 6, "stance_foot_pose")
    sole = frames.rotations(rotations_from_rpy(poses[:, 3:]))
    columns = [
        sole[:, :2, 2],
        frames.points(_rows(com_position, 3, "com_position", n)),
        frames.vectors(_rows(linear_momentum, 3, "linear_momentum", n)),
    ]
    if capture_pose is not None:
        capture = _rows(capture_pose, 6, "capture_pose", n)
        rotation = frames.rotations(rotations_from_rpy(capture[:, 3:]))
        columns += [frames.points(capture[:, :3]), rotation[:, :, 2], rotation[:, :, 0]]
    return np.concatenate(columns, axis=1)


def problem_features(problems: Sequence[CaptureProblem]) -> FloatArray:
    """Features (n, d) of problems that are all zero-step or all one-step."""
    if not problems:
        raise ProblemError("problems", "need at least one problem to know the feature layout")
    one_step = {p.motion.is_one_step for p in problems}
    if len(one_step) > 1:
        raise ProblemError("motion", "mixes zero-step and one-step problems; featurise per motion")
    capture = [p.capture_pose or () for p in problems] if one_step.pop() else None
    return features(
        [p.stance_foot for p in problems],
        [p.stance_foot_pose for p in problems],
        [p.com_position for p in problems],
        [p.linear_momentum for p in problems],
        capture,
    )


def _mirrors(mirrored: BoolArray) -> FloatArray:
    """(n, 3, 3) the XZ-plane mirror where ``mirrored``, else the identity."""
    return np.where(mirrored[:, None, None], MIRROR_Y, np.eye(3))


def _rows(values: npt.ArrayLike, width: int, field: str, n: int | None = None) -> FloatArray:
    """``values`` as an (n, width) float array, or a :class:`ProblemError` naming ``field``."""
    array = np.asarray(values, dtype=float)
    if array.ndim != 2 or array.shape[1] != width or (n is not None and len(array) != n):
        rows = "n" if n is None else str(n)
        raise ProblemError(field, f"expected shape ({rows}, {width}), got {array.shape}")
    return array


def _mirrored(stance_foot: Sequence[str], n: int) -> BoolArray:
    """(n,) ``True`` where the right foot stands; checks every entry."""
    feet = np.asarray(stance_foot, dtype=object).reshape(-1)
    if len(feet) != n:
        raise ProblemError("stance_foot", f"expected {n} entries, got {len(feet)}")
    bad = [f for f in feet if f not in STANCE_FEET]
    if bad:
        raise ProblemError("stance_foot", f"'{bad[0]}' is not one of {STANCE_FEET}")
    return np.asarray(feet == "right", dtype=bool)
