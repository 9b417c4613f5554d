"""Joint torques of a kino-dynamic motion by inverse dynamics with the contact forces."""

from __future__ import annotations

from collections.abc import Sequence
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
    """Joint torques at one knot as an affine map of the corner forces around it.

    ``tau = bias - G @ f`` with ``f`` the corner forces [N] of the ``(knot, contact)`` blocks in
    ``blocks`` stacked in that order (12 a block: 4 corners x 3), ``tau`` (nv - 6) [N m]; the
    floating-base rows come with it (``base_bias``, ``base_gain``).
    """

    knot: int
    blocks: tuple[tuple[int, int], ...]
    bias: FloatArray
    G: FloatArray
    base_bias: FloatArray
    base_gain: FloatArray

    def forces(self, centroidal: CentroidalTrajectory) -> FloatArray:
        """The stacked corner forces of ``blocks`` in a centroidal trajectory [N]."""
        return np.concatenate([centroidal.forces[i, j].reshape(-1) for i, j in self.blocks])


def torque_maps(
    robot: RobotModel, schedule: ContactSchedule, whole_body: WholeBodyTrajectory
) -> list[TorqueMap]:
    """Torque maps of knots ``0..N-1``, timed as the dynamics is.

    The knot velocities ``v_{i+1}`` are the means over interval ``i`` and the forces are held
    over each interval, so at knot ``i >= 1`` the motion's acceleration is
    ``(v_{i+1} - v_i) / dt`` with the velocity ``(v_i + v_{i+1}) / 2`` and the mean force
    ``(F_{i-1} + F_i) / 2``; at knot 0 the initial velocity ``v_0`` reaches the mean ``v_1``
    in half an interval under ``F_0``. The map is RNEA at ``q_i`` minus the Jacobian transpose
    of every corner point.
    """
    model, data = robot.model, robot.data
    dt = schedule.dt
    maps = []
    corners = [c.corners_in_world() for c in schedule.contacts]
    vs = whole_body.v
    for i in range(schedule.n_intervals):
        q = whole_body.q[i]
        if i == 0:
            v, a = 0.5 * (vs[0] + vs[1]), (vs[1] - vs[0]) / (0.5 * dt)
            weighted = [(0, j, 1.0) for j in schedule.active_contacts(0)]
        else:
            v, a = 0.5 * (vs[i] + vs[i + 1]), (vs[i + 1] - vs[i]) / dt
            weighted = [(i - 1, j, 0.5) for j in schedule.active_contacts(i - 1)]
            weighted += [(i, j, 0.5) for j in schedule.active_contacts(i)]
        bias = np.array(pin.rnea(model, data, q, v, a))
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        columns = []
        for _, j, weight in weighted:
            fid = robot.end_effectors[schedule.contacts[j].end_effector].frame_id
            J = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            origin = data.oMf[fid].translation
            for corner in corners[j]:
                # the wrench of a force f at the corner, about the frame origin: [f; d x f]
                columns.append(weight * (J[:3].T + J[3:].T @ skew(corner - origin)))
        G = np.hstack(columns) if columns else np.zeros((robot.nv, 0))
        blocks = tuple((k, j) for k, j, _ in weighted)
        maps.append(TorqueMap(i, blocks, bias[6:], G[6:], bias[:6], G[:6]))
    return maps


def joint_torques(
    robot: RobotModel,
    schedule: ContactSchedule,
    whole_body: WholeBodyTrajectory,
    centroidal: CentroidalTrajectory,
    maps: Sequence[TorqueMap] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Generalised forces ``tau = RNEA(q, v, a) - sum_c J_c' f_c`` at knots ``0..N-1``.

    Returns the joint torques (N, nv - 6) [N m] and the floating-base residual (N, 6) [N, N m],
    which is zero only for a motion that is dynamically consistent with the forces. ``maps``:
    ``torque_maps(robot, schedule, whole_body)`` when the caller has them already.
    """
    if maps is None:
        maps = torque_maps(robot, schedule, whole_body)
    torques = np.empty((len(maps), robot.nv - 6))
    base = np.empty((len(maps), 6))
    for m in maps:
        f = m.forces(centroidal)
        torques[m.knot] = m.bias - m.G @ f
        base[m.knot] = m.base_bias - m.base_gain @ f
    return torques, base
