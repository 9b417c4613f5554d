"""The kinematic model of a humanoid, built once per process from a :class:`RobotConfig`.

Only the kinematic/inertial Pinocchio model is built: visual geometry of Talos pickles to
~137 MB and must never travel to Ray workers.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from capgen.errors import CapgenError, FrameNotFound, RobotConfigError
from capgen.geometry import FloatArray
from capgen.robot.robot_config import EndEffectorConfig, RobotConfig, axis_vector

_ROBOTS_SUBDIR = Path("cmeel.prefix") / "share" / "example-robot-data" / "robots"


def example_robot_data_dir() -> Path:
    """Folder of the robots shipped by the ``example-robot-data`` wheel, found offline.

    ``EXAMPLE_ROBOT_DATA_DIR`` overrides the search; otherwise every ``sys.path`` entry is
    searched for ``cmeel.prefix/share/example-robot-data/robots``.
    """
    override = os.environ.get("EXAMPLE_ROBOT_DATA_DIR")
    if override:
        return Path(override)
    for entry in sys.path:
        candidate = Path(entry) / _ROBOTS_SUBDIR
        if candidate.is_dir():
            return candidate
    raise CapgenError(
        "example-robot-data not found: `pip install example-robot-data` (6.x, not the "
        "'-loaders' package), or set EXAMPLE_ROBOT_DATA_DIR to its robots folder"
    )


@dataclass(frozen=True)
class EndEffector:
    """A contact end-effector of the built model.

    Attributes:
        name: Role (``left_foot``, ...).
        frame_id: Pinocchio frame id of the contact frame.
        corners_in_contact: (4, 3) patch corners in the contact frame [m].
    """

    name: str
    frame_id: int
    corners_in_contact: FloatArray


def _resolve(path: str, root: Path) -> str:
    p = Path(path)
    return str(p if p.is_absolute() else root / p)


def _contact_rotation(ee: EndEffectorConfig) -> FloatArray:
    z_axis = np.array(axis_vector(ee.normal_axis))
    x_axis = np.array(axis_vector(ee.forward_axis))
    return np.column_stack([x_axis, np.cross(z_axis, x_axis), z_axis])


def _add_contact_frame(model: pin.Model, name: str, ee: EndEffectorConfig) -> int:
    frames = [f.name for f in model.frames]
    if ee.parent is None:
        if not model.existFrame(ee.frame):
            raise FrameNotFound(ee.frame, frames)
        fid = model.getFrameId(ee.frame)
        if ee.normal_axis != "+z" or ee.forward_axis != "+x" or any(ee.offset_xyz):
            raise RobotConfigError(
                f"end_effectors.{name}.parent",
                "offset and axes need a 'parent' frame; the URDF frame is used as is otherwise",
            )
        return int(fid)
    if not model.existFrame(ee.parent):
        raise FrameNotFound(ee.parent, frames)
    parent_id = model.getFrameId(ee.parent)
    parent = model.frames[parent_id]
    placement_in_parent = pin.SE3(_contact_rotation(ee), np.array(ee.offset_xyz, dtype=float))
    frame = pin.Frame(
        ee.frame,
        parent.parentJoint,
        parent_id,
        parent.placement * placement_in_parent,
        pin.FrameType.OP_FRAME,
    )
    return int(model.addFrame(frame))


def _reference_posture(model: pin.Model, config: RobotConfig, root: Path) -> FloatArray:
    q = pin.neutral(model)
    if config.srdf is not None and config.srdf_posture is not None:
        pin.loadReferenceConfigurations(model, _resolve(config.srdf, root), False)
        names = [entry.key() for entry in model.referenceConfigurations]
        if config.srdf_posture not in names:
            raise RobotConfigError(
                "srdf_posture", f"'{config.srdf_posture}' not in the SRDF; known: {names}"
            )
        q = np.array(model.referenceConfigurations[config.srdf_posture], dtype=float)
    for joint, value in config.posture.items():
        if not model.existJointName(joint):
            raise RobotConfigError(f"posture.{joint}", "no such joint in the URDF")
        jid = model.getJointId(joint)
        q[model.joints[jid].idx_q] = value
    return np.asarray(q)


class RobotModel:
    """Pinocchio model, reference posture and contact end-effectors of one humanoid.

    Attributes:
        config: The configuration it was built from.
        model: Pinocchio model with a free-flyer root and the contact frames added.
        data: A Pinocchio data for scratch use by the owner of this object (not thread-safe).
        mass: Total mass [kg].
        q_reference: Reference posture (``nq``), base at the URDF origin.
        end_effectors: Contact end-effectors by role.
        q_lower, q_upper: Joint position limits (``nq``, base rows unbounded) with the margin.
        tau_max: Allowed joint torque magnitudes (``nv - 6``) [N m].
        v_max: Allowed joint speeds (``nv - 6``) [rad/s]; ``inf`` where the URDF gives none
            (a zero or missing limit).
    """

    def __init__(self, config: RobotConfig) -> None:
        self.config = config
        root = example_robot_data_dir()
        urdf = _resolve(config.urdf, root)
        if not Path(urdf).is_file():
            raise RobotConfigError("urdf", f"{urdf} does not exist")
        self.model: pin.Model = pin.buildModelFromUrdf(urdf, pin.JointModelFreeFlyer())
        self.end_effectors: dict[str, EndEffector] = {}
        for name, ee in config.end_effectors.items():
            fid = _add_contact_frame(self.model, name, ee)
            corners = np.array(
                [
                    [sx * ee.half_length, sy * ee.half_width, 0.0]
                    for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))
                ]
            )
            self.end_effectors[name] = EndEffector(name, fid, corners)
        self.data: pin.Data = self.model.createData()
        self.mass = float(sum(inertia.mass for inertia in self.model.inertias))
        self.q_reference = _reference_posture(self.model, config, root)
        margin = config.limits.position_margin
        self.q_lower = np.array(self.model.lowerPositionLimit, dtype=float)
        self.q_upper = np.array(self.model.upperPositionLimit, dtype=float)
        self.q_lower[7:] += margin
        self.q_upper[7:] -= margin
        self.q_lower[:7] = -np.inf
        self.q_upper[:7] = np.inf
        self.tau_max = config.limits.torque_scale * np.array(self.model.effortLimit[6:])
        urdf_speed = np.array(self.model.velocityLimit[6:], dtype=float)
        self.v_max = np.where(urdf_speed > 0.0, config.limits.velocity_scale * urdf_speed, np.inf)

    @property
    def name(self) -> str:
        """Robot name from its config."""
        return self.config.name

    @property
    def nq(self) -> int:
        """Configuration dimension."""
        return int(self.model.nq)

    @property
    def nv(self) -> int:
        """Velocity dimension."""
        return int(self.model.nv)

    def frame_placement(self, q: FloatArray, name: str) -> pin.SE3:
        """Placement of an end-effector's contact frame in the world for configuration ``q``."""
        fid = self.end_effectors[name].frame_id
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, fid).copy()

    def com(self, q: FloatArray) -> FloatArray:
        """Centre of mass in the world [m]."""
        return np.array(pin.centerOfMass(self.model, self.data, q, False))


_CACHE: dict[str, RobotModel] = {}


def load_robot(config: RobotConfig) -> RobotModel:
    """Build (once per process, per distinct config) the :class:`RobotModel` of a config."""
    key = repr(config)
    if key not in _CACHE:
        _CACHE[key] = RobotModel(config)
    return _CACHE[key]
