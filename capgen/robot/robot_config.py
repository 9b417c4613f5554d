"""Typed robot configuration: what a humanoid is to the labeler, read from ``conf/robot/*.yaml``.

A robot is a config file, never code: the URDF and SRDF inside the installed
``example-robot-data`` package, the reference posture, the four contact end-effectors (two soles,
two palms) with their rectangular patches, and the limits the optimiser must respect.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from capgen.errors import RobotConfigError

#: The four contact end-effectors every robot config declares.
END_EFFECTOR_NAMES: tuple[str, ...] = ("left_foot", "right_foot", "left_palm", "right_palm")

_AXES: dict[str, tuple[float, float, float]] = {
    "+x": (1.0, 0.0, 0.0),
    "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0),
    "-z": (0.0, 0.0, -1.0),
}

#: Folder of the project's Hydra configs (``conf/``), next to the packages in a checkout.
DEFAULT_CONF_DIR = Path(__file__).resolve().parents[2] / "conf"


@dataclass(frozen=True)
class EndEffectorConfig:
    """One contact end-effector and its rectangular contact patch.

    Attributes:
        frame: Name of the contact frame. Its Z axis is the contact normal (pointing out of the
            surface toward the robot); X points to the toes (sole) or along the fingers (palm).
        parent: Frame of the URDF to attach ``frame`` to when the URDF lacks it, else ``None``.
        offset_xyz: Origin of the contact frame in ``parent`` [m].
        normal_axis: Axis of ``parent`` that becomes the contact normal (``+z``, ``-x``, ...).
        forward_axis: Axis of ``parent`` that becomes the contact frame's X axis.
        half_length: Half extent of the patch along the contact X axis [m].
        half_width: Half extent of the patch along the contact Y axis [m].
    """

    frame: str
    half_length: float
    half_width: float
    parent: str | None = None
    offset_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal_axis: str = "+z"
    forward_axis: str = "+x"


@dataclass(frozen=True)
class RobotLimits:
    """Limits that the kino-dynamic optimiser enforces for this robot.

    Attributes:
        angular_momentum_max: Bound on each component of the centroidal angular momentum that
            the whole body can produce, in the standing sole's gravity-aligned heading frame
            (the frame the labeler solves in since v7; sagittal x, lateral y, vertical z)
            [kg m^2/s].
        com_lower_in_foot: Lower corner of the box that holds the CoM relative to a standing
            sole, in the sole's gravity-aligned heading frame [m].
        com_upper_in_foot: Upper corner of that box [m].
        position_margin: Margin kept inside every URDF joint position limit [rad].
        torque_scale: Fraction of the URDF effort limits that the torque check allows [-].
        velocity_scale: Fraction of the URDF joint velocity limits that the whole-body motion
            may use [-] (a bound of its knot QPs and a check of the final motion).
    """

    angular_momentum_max: tuple[float, float, float] = (5.0, 5.0, 3.0)
    com_lower_in_foot: tuple[float, float, float] = (-0.3, -0.3, 0.55)
    com_upper_in_foot: tuple[float, float, float] = (0.3, 0.3, 1.05)
    position_margin: float = 0.0
    torque_scale: float = 1.0
    velocity_scale: float = 1.0


@dataclass(frozen=True)
class RobotReach:
    """What the robot can reach, measured with its kinematics by ``cap-reach``.

    Attributes:
        com_lower_in_foot, com_upper_in_foot: Box of CoM positions one standing sole can hold
            (statically, kinematics only), in the sole's heading frame [m]; the optimiser's own
            bound is ``limits``, this one is for sampling.
        foot_forward: Interval of the free sole's forward offset from the standing sole, in the
            standing sole's heading frame, that a static stance reaches [m].
        foot_lateral: Interval of its lateral offset toward the free side [m].
        palm_distance: Interval of palm contact distances from the shoulder that the arm
            reaches along a fan of rays [m] (the span of ``palm_rays`` when measured).
        palm_rays: Reachable rays of the palm fan (:class:`capgen.projection.PalmFan`) for the
            left arm, from its shoulder in the stance sole's heading frame (the right arm is
            the mirror): ``(elevation_deg, azimuth_deg, near_m, far_m)`` with the elevation
            above the horizontal, the azimuth from the heading toward the arm's side and
            ``[near, far]`` the depths along the ray of a wall the palm reaches (statically,
            standing on either foot). Rays without a reachable depth are left out. Empty in
            configs written before the table existed: the palm sampler then draws from the
            whole fan up to the arm's summed segment lengths.
    """

    com_lower_in_foot: tuple[float, float, float]
    com_upper_in_foot: tuple[float, float, float]
    foot_forward: tuple[float, float]
    foot_lateral: tuple[float, float]
    palm_distance: tuple[float, float]
    palm_rays: tuple[tuple[float, float, float, float], ...] = ()


@dataclass(frozen=True)
class RobotConfig:
    """A humanoid as the labeler sees it.

    Attributes:
        name: Short name (``talos``, ``g1``).
        urdf: URDF path relative to the ``example-robot-data`` robots folder (or absolute).
        srdf: SRDF path, same rule, or ``None`` when the robot has none.
        srdf_posture: Name of the SRDF group state used as reference posture, or ``None``.
        posture: Joint positions [rad] that override (or, without SRDF, define) the posture.
        end_effectors: The four contact end-effectors by role (see ``END_EFFECTOR_NAMES``).
        limits: Limits the optimiser respects.
        swing_clearance: Height the free foot is lifted above its reference placement [m].
        reach: Measured reach (``cap-reach``), or ``None`` before it was measured.
    """

    name: str
    urdf: str
    end_effectors: Mapping[str, EndEffectorConfig]
    srdf: str | None = None
    srdf_posture: str | None = None
    posture: Mapping[str, float] = field(default_factory=dict)
    limits: RobotLimits = field(default_factory=RobotLimits)
    swing_clearance: float = 0.05
    reach: RobotReach | None = None

    def __post_init__(self) -> None:
        missing = [n for n in END_EFFECTOR_NAMES if n not in self.end_effectors]
        if missing:
            raise RobotConfigError(
                "end_effectors", f"missing {missing}; a robot declares all of {END_EFFECTOR_NAMES}"
            )
        for name, ee in self.end_effectors.items():
            for axis_field in ("normal_axis", "forward_axis"):
                if getattr(ee, axis_field) not in _AXES:
                    raise RobotConfigError(
                        f"end_effectors.{name}.{axis_field}",
                        f"'{getattr(ee, axis_field)}' is not one of {sorted(_AXES)}",
                    )
            if ee.normal_axis[1] == ee.forward_axis[1]:
                raise RobotConfigError(
                    f"end_effectors.{name}.forward_axis", "must be orthogonal to normal_axis"
                )
            if not (ee.half_length > 0.0 and ee.half_width > 0.0):
                raise RobotConfigError(
                    f"end_effectors.{name}.half_length", "patch half extents must be > 0 [m]"
                )
        if self.srdf_posture is None and not self.posture:
            raise RobotConfigError("posture", "give 'srdf_posture' or explicit joint 'posture'")


def axis_vector(axis: str) -> tuple[float, float, float]:
    """Unit vector of an axis name such as ``+z`` or ``-x``."""
    return _AXES[axis]


def _as_triple(value: Any, field_name: str) -> tuple[float, float, float]:
    try:
        triple = tuple(float(v) for v in value)
    except (TypeError, ValueError) as e:
        raise RobotConfigError(field_name, f"expected 3 numbers, got {value!r}") from e
    if len(triple) != 3 or not all(math.isfinite(v) for v in triple):
        raise RobotConfigError(field_name, f"expected 3 finite numbers, got {value!r}")
    return (triple[0], triple[1], triple[2])


def robot_config_from_dict(raw: Mapping[str, Any]) -> RobotConfig:
    """Build a :class:`RobotConfig` from the plain mapping of a YAML file, checking every field."""
    known = {
        "name",
        "urdf",
        "srdf",
        "srdf_posture",
        "posture",
        "end_effectors",
        "limits",
        "swing_clearance",
        "reach",
    }
    unknown = sorted(set(raw) - known)
    if unknown:
        raise RobotConfigError(unknown[0], f"unknown field; valid fields are {sorted(known)}")
    for required in ("name", "urdf", "end_effectors"):
        if required not in raw:
            raise RobotConfigError(required, "is required")
    ees: dict[str, EndEffectorConfig] = {}
    for name, ee_raw in dict(raw["end_effectors"]).items():
        if name not in END_EFFECTOR_NAMES:
            raise RobotConfigError(f"end_effectors.{name}", f"not one of {END_EFFECTOR_NAMES}")
        ee = dict(ee_raw)
        try:
            ees[name] = EndEffectorConfig(
                frame=str(ee.pop("frame")),
                half_length=float(ee.pop("half_length")),
                half_width=float(ee.pop("half_width")),
                parent=ee.pop("parent", None),
                offset_xyz=_as_triple(
                    ee.pop("offset_xyz", (0, 0, 0)), f"end_effectors.{name}.offset_xyz"
                ),
                normal_axis=str(ee.pop("normal_axis", "+z")),
                forward_axis=str(ee.pop("forward_axis", "+x")),
            )
        except KeyError as e:
            raise RobotConfigError(f"end_effectors.{name}.{e.args[0]}", "is required") from e
        if ee:
            raise RobotConfigError(f"end_effectors.{name}.{next(iter(ee))}", "unknown field")
    limits_raw = dict(raw.get("limits", {}) or {})
    defaults = RobotLimits()
    limits = RobotLimits(
        angular_momentum_max=_as_triple(
            limits_raw.pop("angular_momentum_max", defaults.angular_momentum_max),
            "limits.angular_momentum_max",
        ),
        com_lower_in_foot=_as_triple(
            limits_raw.pop("com_lower_in_foot", defaults.com_lower_in_foot),
            "limits.com_lower_in_foot",
        ),
        com_upper_in_foot=_as_triple(
            limits_raw.pop("com_upper_in_foot", defaults.com_upper_in_foot),
            "limits.com_upper_in_foot",
        ),
        position_margin=float(limits_raw.pop("position_margin", defaults.position_margin)),
        torque_scale=float(limits_raw.pop("torque_scale", defaults.torque_scale)),
        velocity_scale=float(limits_raw.pop("velocity_scale", defaults.velocity_scale)),
    )
    if limits_raw:
        raise RobotConfigError(f"limits.{next(iter(limits_raw))}", "unknown field")
    for name in ("torque_scale", "velocity_scale"):
        value = getattr(limits, name)
        if not value > 0.0:  # NaN fails too
            raise RobotConfigError(
                f"limits.{name}", f"must be a fraction of the URDF limits > 0, got {value}"
            )
    return RobotConfig(
        name=str(raw["name"]),
        urdf=str(raw["urdf"]),
        srdf=raw.get("srdf"),
        srdf_posture=raw.get("srdf_posture"),
        posture={str(k): float(v) for k, v in dict(raw.get("posture", {}) or {}).items()},
        end_effectors=ees,
        limits=limits,
        swing_clearance=float(raw.get("swing_clearance", 0.05)),
        reach=_reach_from_dict(raw.get("reach")),
    )


def _interval(value: Any, field_name: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError) as e:
        raise RobotConfigError(field_name, f"expected [low, high] in metres, got {value!r}") from e
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise RobotConfigError(field_name, f"expected finite low <= high, got {value!r}")
    return (lo, hi)


def _palm_rays(raw: Any, field_name: str) -> tuple[tuple[float, float, float, float], ...]:
    """The ``palm_rays`` table: a list of ``[elevation_deg, azimuth_deg, near_m, far_m]``."""
    if raw is None:
        return ()
    if isinstance(raw, str | bytes | Mapping) or not isinstance(raw, Sequence):
        raise RobotConfigError(field_name, f"expected a list of rays, got {raw!r}")
    rays = []
    for i, entry in enumerate(raw):
        name = f"{field_name}[{i}]"
        if isinstance(entry, str | bytes | Mapping) or not isinstance(entry, Sequence):
            raise RobotConfigError(
                name, f"expected [elevation_deg, azimuth_deg, near_m, far_m], got {entry!r}"
            )
        try:
            values = tuple(float(v) for v in entry)
        except (TypeError, ValueError) as e:
            raise RobotConfigError(
                name, f"expected [elevation_deg, azimuth_deg, near_m, far_m], got {entry!r}"
            ) from e
        if len(values) != 4 or not all(math.isfinite(v) for v in values):
            raise RobotConfigError(
                name,
                f"expected 4 finite numbers [elevation_deg, azimuth_deg, near_m, far_m], "
                f"got {entry!r}",
            )
        elevation, azimuth, near, far = values
        if not -90.0 < elevation < 90.0:
            raise RobotConfigError(name, f"elevation must be in (-90, 90) deg, got {elevation}")
        if not 0.0 < near <= far:
            raise RobotConfigError(name, f"expected 0 < near_m <= far_m, got {near}, {far}")
        rays.append((elevation, azimuth, near, far))
    return tuple(rays)


def _reach_from_dict(raw: Any) -> RobotReach | None:
    if raw is None:
        return None
    intervals = {"foot_forward", "foot_lateral", "palm_distance"}
    boxes = {"com_lower_in_foot", "com_upper_in_foot"}
    required = intervals | boxes
    fields = required | {"palm_rays"}  # palm_rays: optional, configs before it still load
    values = dict(raw)
    unknown = sorted(set(values) - fields)
    if unknown:
        raise RobotConfigError(f"reach.{unknown[0]}", f"unknown field; valid: {sorted(fields)}")
    missing = sorted(required - set(values))
    if missing:
        raise RobotConfigError(f"reach.{missing[0]}", "is required (run cap-reach)")
    return RobotReach(
        com_lower_in_foot=_as_triple(values["com_lower_in_foot"], "reach.com_lower_in_foot"),
        com_upper_in_foot=_as_triple(values["com_upper_in_foot"], "reach.com_upper_in_foot"),
        palm_rays=_palm_rays(values.get("palm_rays"), "reach.palm_rays"),
        **{k: _interval(values[k], f"reach.{k}") for k in sorted(intervals)},
    )


def load_robot_config(name_or_path: str | Path, conf_dir: Path | None = None) -> RobotConfig:
    """Load a robot config by name (``conf/robot/<name>.yaml``) or by path to a YAML file."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        folder = (conf_dir or DEFAULT_CONF_DIR) / "robot"
        path = folder / f"{name_or_path}.yaml"
        if not path.is_file():
            known = sorted(p.stem for p in folder.glob("*.yaml")) if folder.is_dir() else []
            raise RobotConfigError("robot", f"no config '{path}'; known robots: {known}")
    with path.open() as stream:
        raw = yaml.safe_load(stream)
    if not isinstance(raw, Mapping):
        raise RobotConfigError("robot", f"{path} does not hold a mapping")
    return robot_config_from_dict(raw)
