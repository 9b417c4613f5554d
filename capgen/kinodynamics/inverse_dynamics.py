"""Joint torques of a kino-dynamic motion by inverse dynamics with the contact forces."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from capgen.geometry import FloatArray
from capgen.kinodynamics.centroidal_state import CentroidalTrajectory
from capgen.kinodynamics.contacts import ContactSchedule
from capgen.kinodynamics.whole_body import WholeBodyTrajectory
from capgen.robot.robot_model import RobotModel


def joint_torques(
    robot: RobotModel,
    schedule: ContactSchedule,
    whole_body: WholeBodyTrajectory,
    centroidal: CentroidalTrajectory,
) -> tuple[FloatArray, FloatArray]:
    """Generalised forces ``tau = RNEA(q, v, a) - sum_c J_c' w_c`` at knots ``0..N-1``.

    ``a`` is the finite difference of the knot velocities; each contact's corner forces are
    summed into a wrench at its frame (world-aligned). Returns the joint torques (N, nv - 6)
    [N m] and the floating-base residual (N, 6) [N, N m], which is zero only for a motion that
    is dynamically consistent with the forces.
    """
    model, data = robot.model, robot.data
    dt = schedule.dt
    n = schedule.n_intervals
    torques = np.empty((n, robot.nv - 6))
    base = np.empty((n, 6))
    frame_ids = [robot.end_effectors[c.end_effector].frame_id for c in schedule.contacts]
    for i in range(n):
        q, v = whole_body.q[i], whole_body.v[i + 1]
        a = (whole_body.v[i + 1] - whole_body.v[i]) / dt
        tau = np.array(pin.rnea(model, data, q, v, a))
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        for j, fid in enumerate(frame_ids):
            f = centroidal.forces[i, j]
            if not np.any(f):
                continue
            origin = data.oMf[fid].translation
            wrench = np.concatenate(
                [f.sum(axis=0), np.cross(centroidal.corners[j] - origin, f).sum(axis=0)]
            )
            J = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            tau -= J.T @ wrench
        torques[i] = tau[6:]
        base[i] = tau[:6]
    return torques, base
