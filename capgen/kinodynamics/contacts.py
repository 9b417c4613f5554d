"""Contact schedules: which end-effector touches where, and when.

The kino-dynamic optimiser takes a schedule, not a capture problem, so that capture tests, step
transitions and whole footstep plans all reuse it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from capgen.errors import ProblemError
from capgen.geometry import FloatArray, pose_to_se3

_TIME_EPS = 1e-9


@dataclass(frozen=True)
class ContactPhase:
    """One end-effector held on one rectangular patch during ``[t_start, t_end]`` [s].

    Attributes:
        end_effector: Role of the end-effector (``left_foot``, ``right_palm``, ...).
        pose: Contact frame pose in the world ``[x, y, z, roll, pitch, yaw]`` (m, rad); its Z
            axis is the surface normal pointing toward the robot.
        t_start: Time the contact is made [s] (0 for a contact held from the start).
        t_end: Time the contact is broken [s] (``inf`` for a contact held to the end).
        half_length: Half extent of the patch along the contact X axis [m].
        half_width: Half extent of the patch along the contact Y axis [m].
    """

    end_effector: str
    pose: tuple[float, ...]
    t_start: float
    t_end: float
    half_length: float
    half_width: float

    def __post_init__(self) -> None:
        if len(self.pose) != 6:
            raise ProblemError(
                f"contacts.{self.end_effector}.pose",
                f"expected [x, y, z, roll, pitch, yaw], got {self.pose}",
            )
        if not self.t_end >= self.t_start:
            raise ProblemError(f"contacts.{self.end_effector}.t_end", "must be >= t_start")

    @property
    def placement(self) -> pin.SE3:
        """Placement of the contact frame in the world (``oMc``)."""
        return pose_to_se3(self.pose)

    def corners_in_world(self) -> FloatArray:
        """(4, 3) positions of the patch corners in the world [m]."""
        m = self.placement
        local = np.array(
            [
                [sx * self.half_length, sy * self.half_width, 0.0]
                for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))
            ]
        )
        return np.asarray(local @ m.rotation.T + m.translation, dtype=np.float64)

    def is_active(self, t: float) -> bool:
        """Whether the contact can carry force at time ``t`` [s]."""
        return self.t_start - _TIME_EPS <= t <= self.t_end + _TIME_EPS


@dataclass(frozen=True)
class ContactSchedule:
    """Contacts over a fixed horizon, discretised in knots ``t_i = i * dt``, ``i = 0..N``.

    Attributes:
        contacts: The contact phases.
        horizon: Duration [s]; a multiple of ``dt``.
        dt: Knot spacing [s].
    """

    contacts: tuple[ContactPhase, ...]
    horizon: float
    dt: float

    def __post_init__(self) -> None:
        if not (self.dt > 0.0 and math.isfinite(self.dt)):
            raise ProblemError("dt", f"must be a positive number of seconds, got {self.dt}")
        steps = self.horizon / self.dt
        if not math.isfinite(steps) or steps < 1 or abs(steps - round(steps)) > 1e-6:
            raise ProblemError(
                "horizon", f"{self.horizon} s must be a positive multiple of dt = {self.dt} s"
            )
        if not self.contacts:
            raise ProblemError("contacts", "a schedule needs at least one contact")
        names = [c.end_effector for c in self.contacts]
        for c in self.contacts:
            if not all(math.isfinite(v) for v in c.pose):
                raise ProblemError(f"contacts.{c.end_effector}.pose", "must be finite")
            # contacts are made and broken on knots: the kinematics places a touch-down on its
            # knot (hard row, touch-down error), so one between knots would go unchecked
            for name, t in (("t_start", c.t_start), ("t_end", c.t_end)):
                k = t / self.dt
                if math.isfinite(t) and abs(k - round(k)) > 1e-6:
                    raise ProblemError(
                        f"contacts.{c.end_effector}.{name}",
                        f"{t} s is not on a knot: use a multiple of dt = {self.dt} s",
                    )
        for i in range(self.n_intervals + 1):
            if not self.active_contacts(i):
                raise ProblemError("contacts", f"no contact is active at knot {i}: {names}")

    @property
    def n_intervals(self) -> int:
        """Number of intervals ``N``; there are ``N + 1`` knots."""
        return round(self.horizon / self.dt)

    @property
    def times(self) -> FloatArray:
        """Knot times ``0, dt, ..., horizon`` [s]."""
        return np.arange(self.n_intervals + 1, dtype=np.float64) * self.dt

    def active_contacts(self, knot: int) -> list[int]:
        """Indices of the contacts that carry force at a knot."""
        t = knot * self.dt
        return [j for j, c in enumerate(self.contacts) if c.is_active(t)]

    def contact(self, end_effector: str) -> ContactPhase | None:
        """The (first) phase of an end-effector, or ``None`` if it never touches."""
        return next((c for c in self.contacts if c.end_effector == end_effector), None)
