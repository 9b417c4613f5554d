"""Capture problems: one push, one stance, one way to recover (the paper's four motions)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np
import pinocchio as pin

from capgen.errors import ProblemError
from capgen.geometry import mirror_axial, mirror_point, mirror_pose, pose_to_se3, se3_to_pose

#: Largest distance of the CoM from the standing sole a problem may state [m].
MAX_COM_DISTANCE = 3.0
#: Largest linear or angular momentum magnitude a problem may state [kg m/s, kg m^2/s].
MAX_MOMENTUM = 1e4


class CaptureMotion(str, Enum):
    """The paper's capture motions; palm sides are relative to the standing foot."""

    ZERO_STEP = "zero_step"
    ONE_STEP_FOOT = "one_step_foot"
    ONE_STEP_PALM_SAME = "one_step_palm_same"
    ONE_STEP_PALM_OPPOSITE = "one_step_palm_opposite"

    @property
    def is_one_step(self) -> bool:
        """Whether the motion makes a new contact."""
        return self is not CaptureMotion.ZERO_STEP


MOTIONS: tuple[str, ...] = tuple(m.value for m in CaptureMotion)
STANCE_FEET: tuple[str, ...] = ("left", "right")


def capture_end_effector(motion: CaptureMotion, stance_foot: str) -> str | None:
    """End-effector that makes the capture contact, or ``None`` for zero-step."""
    other = "right" if stance_foot == "left" else "left"
    return {
        CaptureMotion.ZERO_STEP: None,
        CaptureMotion.ONE_STEP_FOOT: f"{other}_foot",
        CaptureMotion.ONE_STEP_PALM_SAME: f"{stance_foot}_palm",
        CaptureMotion.ONE_STEP_PALM_OPPOSITE: f"{other}_palm",
    }[motion]


def _is_number(value: Any) -> bool:
    """A real number: int, float or a numpy number; not a bool, not text."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool | np.bool_
    )


def _vector(raw: Any, field: str, size: int) -> tuple[float, ...]:
    """``size`` finite numbers, or a :class:`ProblemError` naming ``field``."""
    if isinstance(raw, str | bytes) or not isinstance(raw, Sequence | np.ndarray):
        raise ProblemError(field, f"expected a list of {size} numbers, got {raw!r}")
    items = list(raw)
    if len(items) != size:
        raise ProblemError(field, f"expected {size} numbers, got {len(items)}: {raw!r}")
    if not all(_is_number(v) for v in items):
        raise ProblemError(field, f"expected {size} numbers (not text or booleans), got {raw!r}")
    values = tuple(float(v) for v in items)
    if not all(math.isfinite(v) for v in values):
        raise ProblemError(field, f"must be finite, got {list(values)}")
    return values


@dataclass(frozen=True)
class CaptureProblem:
    """A post-push state on one foot and the capture motion to test.

    Attributes:
        motion: Which capture motion.
        stance_foot: ``left`` or ``right``.
        stance_foot_pose: Standing sole pose ``[x, y, z, roll, pitch, yaw]`` (m, rad).
        com_position: CoM after the push [m].
        linear_momentum: Linear momentum after the push [kg m/s].
        angular_momentum: Angular momentum about the CoM [kg m^2/s] (0 in the paper).
        capture_pose: Pose of the capture contact for one-step motions (m, rad), else None.
    """

    motion: CaptureMotion
    stance_foot: str
    stance_foot_pose: tuple[float, ...]
    com_position: tuple[float, ...]
    linear_momentum: tuple[float, ...]
    angular_momentum: tuple[float, ...] = (0.0, 0.0, 0.0)
    capture_pose: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.motion, CaptureMotion):
            raise ProblemError("motion", f"'{self.motion}' is not one of {MOTIONS}")
        for name, size in (
            ("stance_foot_pose", 6),
            ("com_position", 3),
            ("linear_momentum", 3),
            ("angular_momentum", 3),
        ):
            object.__setattr__(self, name, _vector(getattr(self, name), name, size))
        if self.capture_pose is not None:
            object.__setattr__(self, "capture_pose", _vector(self.capture_pose, "capture_pose", 6))
        if self.stance_foot not in STANCE_FEET:
            raise ProblemError("stance_foot", f"'{self.stance_foot}' is not one of {STANCE_FEET}")
        if self.motion.is_one_step and self.capture_pose is None:
            raise ProblemError("capture_pose", f"is required for motion '{self.motion.value}'")
        if not self.motion.is_one_step and self.capture_pose is not None:
            raise ProblemError("capture_pose", "must be absent for motion 'zero_step'")
        offset = np.subtract(self.com_position, self.stance_foot_pose[:3])
        if np.linalg.norm(offset) > MAX_COM_DISTANCE:
            raise ProblemError(
                "com_position",
                f"is {np.linalg.norm(offset):.2f} m from the standing sole; at most "
                f"{MAX_COM_DISTANCE} m",
            )
        for name in ("linear_momentum", "angular_momentum"):
            if np.linalg.norm(getattr(self, name)) > MAX_MOMENTUM:
                raise ProblemError(name, f"magnitude above {MAX_MOMENTUM:g}: check the units")

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> CaptureProblem:
        """Parse the JSON form (see ``cap-label``); raises :class:`ProblemError` naming the
        offending field."""
        if not isinstance(raw, Mapping):
            raise ProblemError("problem", f"expected a JSON object, got {type(raw).__name__}")
        known = {
            "motion",
            "stance_foot",
            "stance_foot_pose",
            "com_position",
            "linear_momentum",
            "angular_momentum",
            "capture_pose",
            "id",
        }
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ProblemError(unknown[0], f"unknown field; valid fields are {sorted(known)}")
        for required in (
            "motion",
            "stance_foot",
            "stance_foot_pose",
            "com_position",
            "linear_momentum",
        ):
            if required not in raw:
                raise ProblemError(required, "is required")
        try:
            motion = CaptureMotion(raw["motion"])
        except ValueError as e:
            raise ProblemError("motion", f"'{raw['motion']}' is not one of {MOTIONS}") from e
        capture = raw.get("capture_pose")
        return cls(
            motion=motion,
            stance_foot=str(raw["stance_foot"]),
            stance_foot_pose=_vector(raw["stance_foot_pose"], "stance_foot_pose", 6),
            com_position=_vector(raw["com_position"], "com_position", 3),
            linear_momentum=_vector(raw["linear_momentum"], "linear_momentum", 3),
            angular_momentum=_vector(
                raw.get("angular_momentum", (0.0, 0.0, 0.0)), "angular_momentum", 3
            ),
            capture_pose=None if capture is None else _vector(capture, "capture_pose", 6),
        )

    def to_dict(self) -> dict[str, Any]:
        """The JSON form."""
        out: dict[str, Any] = {
            "motion": self.motion.value,
            "stance_foot": self.stance_foot,
            "stance_foot_pose": list(self.stance_foot_pose),
            "com_position": list(self.com_position),
            "linear_momentum": list(self.linear_momentum),
            "angular_momentum": list(self.angular_momentum),
        }
        if self.capture_pose is not None:
            out["capture_pose"] = list(self.capture_pose)
        return out

    def mirrored(self) -> CaptureProblem:
        """The same problem reflected across the world XZ plane (left and right swapped)."""
        return CaptureProblem(
            motion=self.motion,
            stance_foot="right" if self.stance_foot == "left" else "left",
            stance_foot_pose=tuple(mirror_pose(self.stance_foot_pose)),
            com_position=tuple(mirror_point(self.com_position)),
            linear_momentum=tuple(mirror_point(self.linear_momentum)),
            angular_momentum=tuple(mirror_axial(self.angular_momentum)),
            capture_pose=None
            if self.capture_pose is None
            else tuple(mirror_pose(self.capture_pose)),
        )

    def moved(self, world_from_world: pin.SE3) -> CaptureProblem:
        """The whole problem carried by the rigid motion ``world_from_world`` (placements,
        points and vectors alike). A move about the world Z axis leaves the features unchanged
        (:mod:`capgen.features`), and so it must leave the label: the labeler solves every
        problem moved into its sole's heading frame
        (:func:`capgen.capture.labeler.canonical_problem`), and
        ``benchmarks/label_stability.py --rigid`` checks that labels do not move."""
        rotation = world_from_world.rotation

        def moved_pose(pose: Sequence[float]) -> tuple[float, ...]:
            return tuple(float(v) for v in se3_to_pose(world_from_world * pose_to_se3(pose)))

        return CaptureProblem(
            motion=self.motion,
            stance_foot=self.stance_foot,
            stance_foot_pose=moved_pose(self.stance_foot_pose),
            com_position=tuple(
                float(v) for v in world_from_world.act(np.asarray(self.com_position, dtype=float))
            ),
            linear_momentum=tuple(float(v) for v in rotation @ np.asarray(self.linear_momentum)),
            angular_momentum=tuple(float(v) for v in rotation @ np.asarray(self.angular_momentum)),
            capture_pose=None if self.capture_pose is None else moved_pose(self.capture_pose),
        )

    def canonical(self) -> CaptureProblem:
        """The problem with the left foot standing (mirrored if the right foot stands).

        Humanoids are built symmetric, so the labeler solves only left-stance problems: a
        mirrored pair gets the same label by construction, not by luck of the URDF's last
        digits.
        """
        return self if self.stance_foot == "left" else self.mirrored()
