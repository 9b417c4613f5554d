"""Whole-body kinematics of Talos, checked with Pinocchio's own functions."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from capgen.geometry import pose_to_se3
from capgen.kinodynamics import whole_body
from capgen.kinodynamics.centroidal_state import CentroidalState
from capgen.kinodynamics.contacts import ContactPhase, ContactSchedule
from capgen.kinodynamics.optimizer import KinoDynamicOptimizer, KinoDynamicSettings
from capgen.kinodynamics.whole_body import (
    InitialState,
    KinematicsSettings,
    _failure_of,
    _solve_dense_interior_point,
    fit_initial_state,
    free_end_effector_targets,
    reference_configuration_on,
)
from capgen.robot import RobotModel

FOOT = (0.0, 0.085, 0.0, 0.0, 0.0, 0.0)


def _stance(robot: RobotModel) -> ContactPhase:
    ee = robot.config.end_effectors["left_foot"]
    return ContactPhase("left_foot", FOOT, 0.0, math.inf, ee.half_length, ee.half_width)


def _fit(
    robot: RobotModel,
    com: list[float],
    linear: list[float] | None = None,
    angular: list[float] | None = None,
) -> InitialState:
    stance = _stance(robot)
    free = [name for name in robot.end_effectors if name != "left_foot"]
    state = CentroidalState(
        np.array(com, dtype=float),
        np.array(linear or [0.0, 0.0, 0.0], dtype=float),
        np.array(angular or [0.0, 0.0, 0.0], dtype=float),
    )
    return fit_initial_state(
        robot,
        {"left_foot": stance.placement},
        free_end_effector_targets(robot, stance, free),
        state,
        reference_configuration_on(robot, stance),
        KinematicsSettings(),
    )


def _within_limits(robot: RobotModel, q: np.ndarray, tol: float = 1e-9) -> bool:
    return bool(
        np.all(q[7:] >= robot.q_lower[7:] - tol) and np.all(q[7:] <= robot.q_upper[7:] + tol)
    )


def _joint_q_index(robot: RobotModel, joint: str) -> int:
    return int(robot.model.joints[robot.model.getJointId(joint)].idx_q)


def test_initial_state_meets_contact_com_and_momenta(talos: RobotModel) -> None:
    com = [0.02, 0.095, 0.85]
    linear = [0.3 * talos.mass, -0.2 * talos.mass, 0.05 * talos.mass]  # [kg m/s]
    angular = [2.0, -1.5, 1.0]  # [kg m^2/s]
    init = _fit(talos, com, linear, angular)
    model, data = talos.model, talos.data
    foot = talos.frame_placement(init.q, "left_foot")
    assert np.linalg.norm(foot.translation - np.array(FOOT[:3])) < 1e-3
    assert np.linalg.norm(pin.log3(foot.rotation.T @ pose_to_se3(FOOT).rotation)) < 1e-3
    assert np.linalg.norm(talos.com(init.q) - com) < 5e-3
    assert init.com_error == pytest.approx(np.linalg.norm(talos.com(init.q) - com))
    pin.computeCentroidalMomentum(model, data, init.q, init.v)
    h = np.concatenate([data.hg.linear, data.hg.angular])
    want = np.concatenate([linear, angular])
    assert np.linalg.norm(h - want) < 1e-6 * np.linalg.norm(want)
    # the held foot does not move: its spatial velocity J v vanishes
    pin.forwardKinematics(model, data, init.q, init.v)
    fid = talos.end_effectors["left_foot"].frame_id
    twist = pin.getFrameVelocity(model, data, fid, pin.ReferenceFrame.LOCAL).vector
    assert np.linalg.norm(twist) < 1e-8
    assert _within_limits(talos, init.q)


def test_a_com_one_metre_above_the_sole_is_reported_unreachable(talos: RobotModel) -> None:
    """Above the straight-leg height the fit cannot meet both the CoM and the held sole; it
    must say so in its errors, which must be the true ones."""
    com = [0.0, 0.085, 1.0]
    init = _fit(talos, com)
    settings = KinoDynamicSettings()
    true_com_error = float(np.linalg.norm(talos.com(init.q) - com))
    assert init.com_error == pytest.approx(true_com_error, abs=1e-9)
    assert init.com_error > settings.tol_initial_com
    foot = talos.frame_placement(init.q, "left_foot")
    true_contact_error = float(np.max(np.abs(pin.log6(foot.actInv(pose_to_se3(FOOT))).vector)))
    assert init.contact_error == pytest.approx(true_contact_error, abs=1e-9)
    assert _within_limits(talos, init.q)


def test_joint_limits_bind_when_the_com_asks_for_more(talos: RobotModel) -> None:
    """A CoM 0.35 m above the sole would need the knee bent past its limit (2.62 rad)."""
    init = _fit(talos, [0.0, 0.085, 0.35])
    assert _within_limits(talos, init.q)
    knee = _joint_q_index(talos, "leg_left_4_joint")
    assert init.q[knee] == pytest.approx(talos.q_upper[knee], abs=1e-6)
    assert init.com_error > KinoDynamicSettings().tol_initial_com


def test_tracking_a_zero_step_keeps_joints_in_limits_and_the_foot_still(talos: RobotModel) -> None:
    ee = talos.config.end_effectors["left_foot"]
    schedule = ContactSchedule(
        (ContactPhase("left_foot", FOOT, 0.0, math.inf, ee.half_length, ee.half_width),), 1.5, 0.1
    )
    state = CentroidalState(
        np.array([0.0, 0.085, 0.86]), talos.mass * np.array([0.3, 0.2, 0.0]), np.zeros(3)
    )
    result = KinoDynamicOptimizer(talos).optimize(schedule, state)
    assert result.feasible, result.reason
    wb = result.whole_body
    assert wb is not None and wb.q.shape == (schedule.n_intervals + 1, talos.nq)
    target = pose_to_se3(FOOT)
    for i, q in enumerate(wb.q):
        assert _within_limits(talos, q, tol=1e-6), i
        foot = talos.frame_placement(q, "left_foot")
        assert np.linalg.norm(foot.translation - target.translation) < 5e-3, i
        assert np.linalg.norm(pin.log3(foot.rotation.T @ target.rotation)) < 5e-3, i
    # the CoM it reports is the CoM of its configurations
    coms = np.array([talos.com(q) for q in wb.q])
    assert np.allclose(wb.com, coms, atol=1e-9)


def test_a_nan_state_does_not_poison_later_fits(
    talos: RobotModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One NaN problem in a worker must not spoil every later label of that worker: the fit
    keeps its box QP alive and warm-starts it from the previous (NaN) solution."""
    # own persistent QPs, so that the poisoning (if any) stays inside this test
    com = [0.0, 0.085, 0.86]
    before = _fit(talos, com)
    assert before.contact_error < 1e-4 and before.com_error < 5e-3
    poisoned = _fit(talos, [math.nan, 0.085, 0.86])
    assert not poisoned.com_error <= KinoDynamicSettings().tol_initial_com  # NaN or large
    after = _fit(talos, com)
    assert after.contact_error < 1e-4, after.contact_error
    assert after.com_error < 5e-3, after.com_error
    assert np.allclose(after.q, before.q, atol=1e-4)


def test_a_failed_knot_qp_is_measured_by_its_rows_not_its_status() -> None:
    """A knot QP that failed is judged by the closest step within the joint bounds: rows it
    can meet inside the box drift nothing (the failure was numerical), rows it cannot drift
    by the distance to the box over the knot."""
    dt = 0.1
    A = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    lower, upper = np.full(3, -1.0), np.full(3, 1.0)
    reachable = _failure_of("PROXQP_MAX_ITER_REACHED", A, np.array([0.5, 1.5]), lower, upper, dt)
    assert reachable.kind == "solver:PROXQP_MAX_ITER_REACHED"
    assert reachable.drift == pytest.approx(0.0, abs=1e-9)
    out_of_box = _failure_of("PROXQP_PRIMAL_INFEASIBLE", A, np.array([3.0, 0.0]), lower, upper, dt)
    assert out_of_box.drift == pytest.approx((3.0 - 1.0) * dt)
    # unbounded base rows (the solver's +-1e20) are no bound at all
    free = np.array([-1e20, -1e20, -1e20]), np.array([1e20, 1e20, 1e20])
    assert _failure_of("X", A, np.array([30.0, 0.0]), *free, dt).drift == pytest.approx(0.0)


def test_bounds_at_the_solver_infinity_are_no_bounds_for_the_row_check() -> None:
    """ProxSuite's +-1e20 marks an unbounded (base) coordinate: a row asking for more than
    1e20 must not read as out of the box."""
    A = np.array([[1.0, 0.0]])
    big = np.array([-1e20, -1e20]), np.array([1e20, 1e20])
    assert _failure_of("X", A, np.array([1e21]), *big, 0.1).drift == pytest.approx(0.0)


def test_the_dense_interior_point_fallback_solves_a_known_qp() -> None:
    """min |x - (1, 2, 3)|^2 / 2 with x0 + x1 = 1 and x2 <= 0.5: x = (0, 1, 0.5)."""
    x, solved = _solve_dense_interior_point(
        np.eye(3),
        -np.array([1.0, 2.0, 3.0]),
        np.array([[1.0, 1.0, 0.0]]),
        np.array([1.0]),
        np.full(3, -1e20),
        np.array([1e20, 1e20, 0.5]),
    )
    assert solved
    np.testing.assert_allclose(x, [0.0, 1.0, 0.5], atol=1e-6)


def test_a_knot_qp_failure_on_meetable_rows_decides_nothing(
    talos: RobotModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    """If every knot QP with hard rows failed (a solver that stalls), standing still is
    neither captured nor rejected: its rows are met by least squares, so the failure is the
    solver's (``solver_failed``, undecided), not the robot's."""
    real_solve = whole_body._VelocityQP.solve

    def stalling(self, H, g, A, b, lower, upper, rows=None):  # type: ignore[no-untyped-def]
        x, status = real_solve(self, H, g, A, b, lower, upper, rows)
        return (x, "PROXQP_MAX_ITER_REACHED") if A.shape[0] else (x, status)

    monkeypatch.setattr(whole_body._VelocityQP, "solve", stalling)
    ee = talos.config.end_effectors["left_foot"]
    schedule = ContactSchedule(
        (ContactPhase("left_foot", FOOT, 0.0, math.inf, ee.half_length, ee.half_width),), 1.5, 0.1
    )
    state = CentroidalState(np.array([0.0, 0.085, 0.86]), np.zeros(3), np.zeros(3))
    result = KinoDynamicOptimizer(talos).optimize(schedule, state)
    assert result.reason == "solver_failed"
    assert result.residuals["knot_failure_drift"] < 1e-6


def test_a_joint_outside_its_limits_is_rejected_not_a_crash(talos: RobotModel) -> None:
    """A given q0 with a joint 0.15 rad past its limit, more than its speed limit can undo in
    one knot: the speed box stays well-formed (the joint returns at full speed) and the
    motion is rejected on its joint limits."""
    init = _fit(talos, [0.0, 0.085, 0.86])
    q0 = init.q.copy()
    head = _joint_q_index(talos, "head_1_joint")
    q0[head] = talos.q_upper[head] + 0.15
    ee = talos.config.end_effectors["left_foot"]
    schedule = ContactSchedule(
        (ContactPhase("left_foot", FOOT, 0.0, math.inf, ee.half_length, ee.half_width),), 1.5, 0.1
    )
    result = KinoDynamicOptimizer(talos).optimize(schedule, q0=q0, v0=np.zeros(talos.nv))
    assert result.reason == "kinematics_unreachable"
    assert result.residuals["joint_limit_violation_rad"] == pytest.approx(0.15, abs=1e-6)
