"""Joint torques of a standing robot against statics recomputed with Pinocchio."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from capgen.kinodynamics.centroidal_state import CentroidalState
from capgen.kinodynamics.contacts import ContactPhase, ContactSchedule
from capgen.kinodynamics.inverse_dynamics import joint_torques
from capgen.kinodynamics.optimizer import KinoDynamicOptimizer, KinoDynamicResult
from capgen.kinodynamics.whole_body import KnotTorque
from capgen.robot import RobotModel

FOOT = (0.0, 0.085, 0.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def standing(talos: RobotModel) -> tuple[ContactSchedule, KinoDynamicResult]:
    ee = talos.config.end_effectors["left_foot"]
    schedule = ContactSchedule(
        (ContactPhase("left_foot", FOOT, 0.0, math.inf, ee.half_length, ee.half_width),), 1.5, 0.1
    )
    state = CentroidalState(np.array([0.0, 0.085, 0.86]), np.zeros(3), np.zeros(3))
    result = KinoDynamicOptimizer(talos).optimize(schedule, state)
    assert result.feasible, result.reason
    return schedule, result


def _model_with_corner_frames(robot: RobotModel, name: str) -> tuple[pin.Model, list[int]]:
    """A copy of the model with one frame at each corner of an end-effector's patch."""
    model = pin.Model(robot.model)
    ee = robot.end_effectors[name]
    contact = model.frames[ee.frame_id]
    ids = []
    for k, corner in enumerate(ee.corners_in_contact):
        placement = contact.placement * pin.SE3(np.eye(3), corner)
        ids.append(
            model.addFrame(
                pin.Frame(
                    f"{name}_corner_{k}",
                    contact.parentJoint,
                    ee.frame_id,
                    placement,
                    pin.FrameType.OP_FRAME,
                )
            )
        )
    return model, ids


def test_standing_torques_are_gravity_minus_the_contact_forces(
    talos: RobotModel, standing: tuple[ContactSchedule, KinoDynamicResult]
) -> None:
    """tau = g(q) - sum_corners J_corner(q)' f_corner, with point Jacobians of frames placed
    at the corners (not the contact-frame wrench the implementation sums)."""
    schedule, result = standing
    assert result.whole_body is not None and result.centroidal is not None
    torques, _ = joint_torques(talos, schedule, result.whole_body, result.centroidal)
    assert result.torques is not None and np.allclose(torques, result.torques)
    model, corner_ids = _model_with_corner_frames(talos, "left_foot")
    data = model.createData()
    forces = result.centroidal.forces[:, 0]  # (N+1, 4, 3) world frame [N]
    assert np.abs(forces[:, :, 2].sum(axis=1) - talos.mass * 9.81).max() < 0.02 * talos.mass * 9.81
    for i in range(schedule.n_intervals):
        q = result.whole_body.q[i]
        tau = np.array(pin.computeGeneralizedGravity(model, data, q))
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        for fid, f in zip(corner_ids, forces[i], strict=True):
            J = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            tau -= J[:3].T @ f
        assert np.allclose(torques[i], tau[6:], atol=2.0), (i, np.abs(torques[i] - tau[6:]).max())


def test_standing_base_residual_is_small(
    talos: RobotModel, standing: tuple[ContactSchedule, KinoDynamicResult]
) -> None:
    """Standing still, the contact forces carry the robot: the floating-base rows of
    ``RNEA - J' f`` are a small fraction of the weight."""
    schedule, result = standing
    assert result.whole_body is not None and result.centroidal is not None
    _, base = joint_torques(talos, schedule, result.whole_body, result.centroidal)
    assert base.shape == (schedule.n_intervals, 6)
    weight = talos.mass * 9.81
    assert np.abs(base[:, :3]).max() < 0.05 * weight  # [N]
    assert np.abs(base[:, 3:]).max() < 0.05 * weight * 0.1  # [N m], 5 % of m g at 10 cm
    assert result.residuals["base_wrench_residual"] == pytest.approx(np.abs(base).max())


@pytest.mark.parametrize("velocity", [[0.2, 0.0, 0.0], [0.3, 0.2, 0.0], [0.0, 0.2, 0.0]])
def test_peak_torque_converges_as_the_knot_spacing_halves(
    talos: RobotModel, velocity: list[float]
) -> None:
    """The torque a motion needs is a property of the motion, not of the grid: halving ``dt``
    moves the peak torque ratio of a captured zero-step by a few percent at most."""
    ee = talos.config.end_effectors["left_foot"]
    stance = ContactPhase("left_foot", FOOT, 0.0, math.inf, ee.half_length, ee.half_width)
    state = CentroidalState(
        np.array([0.0, 0.085, 0.86]), talos.mass * np.array(velocity), np.zeros(3)
    )
    optimizer = KinoDynamicOptimizer(talos)
    peaks = []
    for dt in (0.1, 0.05):
        result = optimizer.optimize(ContactSchedule((stance,), 1.5, dt), state)
        assert result.torques is not None, (dt, result.reason)
        ratio = np.abs(result.torques) / talos.tau_max
        peaks.append(float(ratio.max()))
    assert abs(peaks[1] - peaks[0]) < 0.05, peaks


@pytest.mark.parametrize("knot", [0, 4])
def test_knot_torque_linearisation_matches_rnea_minus_corner_forces(
    talos: RobotModel, standing: tuple[ContactSchedule, KinoDynamicResult], knot: int
) -> None:
    """The whole-body QP's torque of knot ``i`` as a function of ``v_{i+1}`` (``KnotTorque``):
    at the iterate it is RNEA(q_i, v_mid, a) minus the point-Jacobian transposes of the
    corner forces, recomputed here independently (corner frames, the timing of the dynamics
    written out); its gain predicts that torque after a small step ``dv`` to second order."""
    schedule, result = standing
    assert result.whole_body is not None and result.centroidal is not None
    rng = np.random.default_rng(3)
    q = result.whole_body.q[knot]
    # frames on the foot at the schedule's corners (where the dynamics puts the forces)
    model = pin.Model(talos.model)
    foot = talos.end_effectors["left_foot"].frame_id
    placement = talos.frame_placement(q, "left_foot")
    corner_ids = [
        model.addFrame(
            pin.Frame(
                f"corner_{k}",
                model.frames[foot].parentJoint,
                foot,
                model.frames[foot].placement * pin.SE3(np.eye(3), placement.actInv(corner)),
                pin.FrameType.OP_FRAME,
            )
        )
        for k, corner in enumerate(schedule.contacts[0].corners_in_world())
    ]
    data = model.createData()
    # a moving knot, so velocity and acceleration terms count
    v_now = result.whole_body.v[knot] + 0.2 * rng.standard_normal(talos.nv)
    v_next = result.whole_body.v[knot + 1] + 0.2 * rng.standard_normal(talos.nv)
    forces = result.centroidal.forces[:, 0]

    def independent(v1: np.ndarray) -> np.ndarray:
        dt = schedule.dt
        if knot == 0:
            a, f = (v1 - v_now) / (dt / 2), forces[0]
        else:
            a, f = (v1 - v_now) / dt, 0.5 * (forces[knot - 1] + forces[knot])
        tau = np.array(pin.rnea(model, data, q, 0.5 * (v_now + v1), a))
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        for fid, fc in zip(corner_ids, f, strict=True):
            J = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            tau -= J[:3].T @ fc
        return tau[6:]

    torque = KnotTorque(schedule, result.centroidal, knot, q, v_now)
    tau0, gain = torque.linearised(talos, v_next)
    expected = independent(v_next)
    assert np.abs(expected).max() > 10.0  # not a trivial knot
    assert np.allclose(tau0, expected, atol=1e-6), np.abs(tau0 - expected).max()
    assert gain.shape == (talos.nv - 6, talos.nv)
    dv = 1e-2 * rng.standard_normal(talos.nv)
    step = independent(v_next + dv) - expected
    assert np.abs(step).max() > 0.1  # the step moves the torques
    # affine in dv up to the Coriolis term, quadratic in dv
    assert np.abs(tau0 + gain @ dv - independent(v_next + dv)).max() < 1e-3 * np.abs(step).max()
    # the dominant part is the mass matrix over the acceleration's time step
    dt_a = schedule.dt / 2 if knot == 0 else schedule.dt
    M = np.array(pin.crba(model, data, q))
    M = np.triu(M) + np.triu(M, 1).T
    assert np.abs(step - (M / dt_a)[6:] @ dv).max() < 0.05 * np.abs(step).max()


def test_knot_torque_rows_hold_only_the_joints_over_the_threshold(
    talos: RobotModel, standing: tuple[ContactSchedule, KinoDynamicResult]
) -> None:
    """The knot QP's torque rows (``_knot_torque_rows``): a joint gets a row only while its
    torque at the iterate is over the threshold; the row bounds the linearised torque
    ``tau0 + D dv`` by the limit; no joint over the threshold, or rows dropped, gives none."""
    from capgen.kinodynamics.whole_body import _knot_torque_rows

    schedule, result = standing
    assert result.whole_body is not None and result.centroidal is not None
    knot = 4
    q, v_now = result.whole_body.q[knot], result.whole_body.v[knot]
    v_next = result.whole_body.v[knot + 1]
    torque = KnotTorque(schedule, result.centroidal, knot, q, v_now)
    tau0, gain = torque.linearised(talos, v_next)
    limit = 0.95 * talos.tau_max
    # standing: the knees and ankles carry the weight, the arms hang
    threshold = np.full(talos.nv - 6, 0.5 * float(np.max(np.abs(tau0))))
    over = np.nonzero(np.abs(tau0) > threshold)[0]
    assert 0 < over.size < talos.nv - 6
    rows = _knot_torque_rows(talos, (torque, limit, threshold), v_next)
    assert rows is not None and rows.C.shape == (over.size, talos.nv)
    assert np.allclose(rows.C, gain[over])
    dv = np.zeros(talos.nv)  # the iterate itself: its torque within its bounds iff tau0 is
    assert np.allclose(rows.lower, -limit[over] - tau0[over])
    assert np.allclose(rows.upper, limit[over] - tau0[over])
    assert np.all(rows.lower <= rows.C @ dv) and np.all(rows.C @ dv <= rows.upper)
    assert _knot_torque_rows(talos, (torque, limit, np.abs(tau0) + 1.0), v_next) is None
    torque.dropped = True
    assert _knot_torque_rows(talos, (torque, limit, 0.0 * threshold), v_next) is None
