"""Exceptions of :mod:`capgen`: one root, small subclasses that carry their evidence."""

from __future__ import annotations

from collections.abc import Iterable


class CapgenError(Exception):
    """Root of every error raised by :mod:`capgen`."""


class RobotConfigError(CapgenError):
    """A robot configuration file is missing a field or holds a wrong value.

    Attributes:
        field: Dotted path of the offending field, e.g. ``end_effectors.left_palm.parent``.
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"robot config field '{field}': {message}")


class FrameNotFound(CapgenError):
    """A frame named in a robot configuration does not exist in the URDF model."""

    def __init__(self, name: str, frames: Iterable[str]) -> None:
        self.name = name
        self.frames = sorted(frames)
        super().__init__(
            f"frame '{name}' is not in the robot model; declare it with 'parent' and "
            f"'offset' in the robot config, or use one of: {', '.join(self.frames)}"
        )


class ProblemError(CapgenError):
    """A capture problem (or contact schedule) has an invalid field.

    Attributes:
        field: Name of the offending field, e.g. ``linear_momentum``.
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"{field}: {message}")


class SurfaceError(CapgenError):
    """A surface polygon is malformed (too few vertices, not planar, not convex, bad tag)."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"surface {field}: {message}")


class SamplingConfigError(CapgenError):
    """A sampling configuration field is out of range."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"sampling config field '{field}': {message}")
