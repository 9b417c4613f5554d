"""Joint torques of a kino-dynamic motion by inverse dynamics with the contact forces."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from capgen.geometry import FloatArray, skew
from capgen.kinodynamics.centroidal_state import CentroidalTrajectory
from capgen.kinodynamics.contacts import ContactSchedule
from capgen.kinodynamics.whole_body import WholeBodyTrajectory
from capgen.robot.robot_model import RobotModel


@dataclass(frozen=True)
class TorqueMap:
    """Joint torques of one knot as an affine map of its corner forces.

    ``tau = bias - G @ f`` with ``f`` the knot's corner forces of its active contacts
    stacked in schedule order (12 a contact: 4 corners x 3) [N], ``tau`` (nv - 6) [N m];
    the floating-base rows come with it (``base_bias``, ``base_gain``).
    """

    knot: int
    contacts: tuple[int, ...]
    bias: FloatArray
    G: FloatArray
    base_bias: FloatArray
    base_gain: FloatArray


def torque_maps(
    robot: RobotModel, schedule: ContactSchedule, whole_body: WholeBodyTrajectory
) -> list[TorqueMap]:
    """Torque maps of knots ``0..N-1``: ``RNEA(q_i, v_{i+1}, a_i)`` with ``a_i`` the finite
    difference of the knot velocities, minus the Jacobian transpose of every corner point."""
    model, data = robot.model, robot.data
    dt = schedule.dt
    maps = []
    corners = [c.corners_in_world() for c in schedule.contacts]
    for i in range(schedule.n_intervals):
        q, v = whole_body.q[i], whole_body.v[i + 1]
        a = (whole_body.v[i + 1] - whole_body.v[i]) / dt
        bias = np.array(pin.rnea(model, data, q, v, a))
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        active = tuple(schedule.active_contacts(i))
        columns = []
        for j in active:
            fid = robot.end_effectors[schedule.contacts[j].end_effector].frame_id
            J = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            origin = data.oMf[fid].translation
            for corner in corners[j]:
                # the wrench of a force f at the corner, about the frame origin: [f; d x f]
                columns.append(J[:3].T + J[3:].T @ skew(corner - origin))
        G = np.hstack(columns) if columns else np.zeros((robot.nv, 0))
        maps.append(TorqueMap(i, active, bias[6:], G[6:], bias[:6], G[:6]))
    return maps


def joint_torques(
    robot: RobotModel,
    schedule: ContactSchedule,
    whole_body: WholeBodyTrajectory,
    centroidal: CentroidalTrajectory,
) -> tuple[FloatArray, FloatArray]:
    """Generalised forces ``tau = RNEA(q, v, a) - sum_c J_c' f_c`` at knots ``0..N-1``.

    Returns the joint torques (N, nv - 6) [N m] and the floating-base residual (N, 6) [N, N m],
    which is zero only for a motion that is dynamically consistent with the forces.
    """
    maps = torque_maps(robot, schedule, whole_body)
    torques = np.empty((len(maps), robot.nv - 6))
    base = np.empty((len(maps), 6))
    for m in maps:
        f = centroidal.forces[m.knot, list(m.contacts)].reshape(-1)
        torques[m.knot] = m.bias - m.G @ f
        base[m.knot] = m.base_bias - m.base_gain @ f
    return torques, base
