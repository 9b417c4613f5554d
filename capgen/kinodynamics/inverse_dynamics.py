"""Joint torques of a kino-dynamic motion by inverse dynamics with the contact forces."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from capgen.geometry import FloatArray, skew
from capgen.kinodynamics.centroidal_state import CentroidalTrajectory
from capgen.kinodynamics.contacts import ContactSchedule
from capgen.robot.robot_model import RobotModel

if TYPE_CHECKING:  # whole_body linearises these torques in its knot QPs: no import cycle
    from capgen.kinodynamics.whole_body import WholeBodyTrajectory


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


def knot_motion(
    knot: int, v_now: FloatArray, v_next: FloatArray, dt: float
) -> tuple[FloatArray, FloatArray, float]:
    """Velocity, acceleration and its time step ``dt_a`` of the motion at a knot, timed as
    the dynamics is (see :func:`torque_maps`): ``a = (v_next - v_now) / dt_a`` with
    ``dt_a = dt``, or ``dt / 2`` at knot 0, and the velocity ``(v_now + v_next) / 2``."""
    dt_a = 0.5 * dt if knot == 0 else dt
    return 0.5 * (v_now + v_next), (v_next - v_now) / dt_a, dt_a


def knot_torque_map(
    robot: RobotModel,
    schedule: ContactSchedule,
    knot: int,
    q: FloatArray,
    v_now: FloatArray,
    v_next: FloatArray,
) -> TorqueMap:
    """Torque map of one knot at ``q`` with the knot velocities ``v_now`` (``v_i``) and
    ``v_next`` (``v_{i+1}``), timed as :func:`torque_maps` says; leaves ``robot.data`` with
    the joint Jacobians and frame placements of ``q``."""
    model, data = robot.model, robot.data
    v, a, _ = knot_motion(knot, v_now, v_next, schedule.dt)
    if knot == 0:
        weighted = [(0, j, 1.0) for j in schedule.active_contacts(0)]
    else:
        weighted = [(knot - 1, j, 0.5) for j in schedule.active_contacts(knot - 1)]
        weighted += [(knot, j, 0.5) for j in schedule.active_contacts(knot)]
    bias = np.array(pin.rnea(model, data, q, v, a))
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    columns = []
    for _, j, weight in weighted:
        contact = schedule.contacts[j]
        fid = robot.end_effectors[contact.end_effector].frame_id
        J = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        origin = data.oMf[fid].translation
        for corner in contact.corners_in_world():
            # the wrench of a force f at the corner, about the frame origin: [f; d x f]
            columns.append(weight * (J[:3].T + J[3:].T @ skew(corner - origin)))
    G = np.hstack(columns) if columns else np.zeros((robot.nv, 0))
    blocks = tuple((k, j) for k, j, _ in weighted)
    return TorqueMap(knot, blocks, bias[6:], G[6:], bias[:6], G[:6])


def knot_torque_velocity_gain(
    robot: RobotModel,
    knot: int,
    q: FloatArray,
    v_now: FloatArray,
    v_next: FloatArray,
    dt: float,
) -> FloatArray:
    """``d tau / d v_next`` (nv, nv) of a knot's RNEA torque (the forces do not depend on
    the velocities): ``M(q) / dt_a + (d RNEA / d v) / 2``, exact at ``v_next``."""
    v, a, dt_a = knot_motion(knot, v_now, v_next, dt)
    _, dtau_dv, dtau_da = pin.computeRNEADerivatives(robot.model, robot.data, q, v, a)
    return np.asarray(dtau_da) / dt_a + 0.5 * np.asarray(dtau_dv)


def torque_maps(
    robot: RobotModel, schedule: ContactSchedule, whole_body: WholeBodyTrajectory
) -> list[TorqueMap]:
    """Torque maps of knots ``0..N-1``, timed as the dynamics is.

    The knot velocities ``v_{i+1}`` are the means over interval ``i`` and the forces are held
    over each interval, so at knot ``i >= 1`` the motion's acceleration is
    ``(v_{i+1} - v_i) / dt`` with the velocity ``(v_i + v_{i+1}) / 2`` and the mean force
    ``(F_{i-1} + F_i) / 2``; at knot 0 the initial velocity ``v_0`` reaches the mean ``v_1``
    in half an interval under ``F_0``. The map is RNEA at ``q_i`` minus the Jacobian transpose
    of every corner point (:func:`knot_torque_map`).
    """
    vs = whole_body.v
    return [
        knot_torque_map(robot, schedule, i, whole_body.q[i], vs[i], vs[i + 1])
        for i in range(schedule.n_intervals)
    ]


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
