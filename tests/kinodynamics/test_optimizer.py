"""The kino-dynamic optimiser on schedules (no capture problems, no canonicalisation):
symmetry, wider support, restart from a whole-body state, and its output checked from scratch."""

from __future__ import annotations

import math

import numpy as np
import pytest

from capgen.errors import ProblemError
from capgen.geometry import mirror_axial, mirror_point, mirror_pose, rotation_from_rpy
from capgen.kinodynamics.centroidal_problem import GRAVITY
from capgen.kinodynamics.centroidal_qp import QPWorkspace
from capgen.kinodynamics.centroidal_state import CentroidalState
from capgen.kinodynamics.contacts import ContactPhase, ContactSchedule
from capgen.kinodynamics.optimizer import KinoDynamicOptimizer, KinoDynamicResult
from capgen.robot import RobotModel

FOOT = (0.0, 0.085, 0.0, 0.0, 0.0, 0.0)
COM = np.array([0.0, 0.085, 0.86])


@pytest.fixture(scope="module")
def optimizer(talos: RobotModel) -> KinoDynamicOptimizer:
    return KinoDynamicOptimizer(talos)


def _phase(
    robot: RobotModel, name: str, pose: tuple[float, ...], t_start: float = 0.0
) -> ContactPhase:
    ee = robot.config.end_effectors[name]
    return ContactPhase(name, tuple(pose), t_start, math.inf, ee.half_length, ee.half_width)


def _stance(
    robot: RobotModel, side: str = "left", pose: tuple[float, ...] = FOOT, horizon: float = 1.5
) -> ContactSchedule:
    return ContactSchedule((_phase(robot, f"{side}_foot", pose),), horizon, 0.1)


def _state(
    com: np.ndarray, linear: np.ndarray, angular: np.ndarray | None = None
) -> CentroidalState:
    return CentroidalState(
        np.asarray(com, dtype=float),
        np.asarray(linear, dtype=float),
        np.zeros(3) if angular is None else np.asarray(angular, dtype=float),
    )


@pytest.fixture(scope="module")
def one_step_foot(
    talos: RobotModel, optimizer: KinoDynamicOptimizer
) -> tuple[ContactSchedule, KinoDynamicResult]:
    """Pushed toward -y at 0.5 m/s on the left foot, the right foot lands at y = -0.25 m at
    t = 0.2 s."""
    schedule = ContactSchedule(
        (
            _phase(talos, "left_foot", FOOT),
            _phase(talos, "right_foot", (0.0, -0.25, 0.0, 0.0, 0.0, 0.0), t_start=0.2),
        ),
        1.2,
        0.1,
    )
    result = optimizer.optimize(schedule, _state(COM, [0.0, -0.5 * talos.mass, 0.0]))
    return schedule, result


@pytest.mark.parametrize(
    ("velocity", "feasible"), [([0.15, 0.0, 0.0], True), ([0.0, 2.0, 0.0], False)]
)
def test_mirrored_schedule_and_state_get_the_same_outcome(
    talos: RobotModel, optimizer: KinoDynamicOptimizer, velocity: list[float], feasible: bool
) -> None:
    linear = talos.mass * np.array(velocity)
    angular = np.array([0.4, -0.3, 0.2])  # [kg m^2/s], so the axial mirror matters
    left = optimizer.optimize(_stance(talos, "left"), _state(COM, linear, angular))
    right = optimizer.optimize(
        _stance(talos, "right", tuple(mirror_pose(FOOT))),
        _state(mirror_point(COM), mirror_point(linear), mirror_axial(angular)),
    )
    assert left.feasible is feasible, left.reason
    assert (right.feasible, right.reason) == (left.feasible, left.reason)
    assert left.centroidal is not None and right.centroidal is not None
    assert np.allclose(right.centroidal.com, left.centroidal.com @ np.diag([1, -1, 1]), atol=5e-3)


def test_two_feet_capture_a_lateral_push_one_foot_cannot(
    talos: RobotModel, optimizer: KinoDynamicOptimizer
) -> None:
    """0.5 m/s toward -y: its capture point (0.5 / omega ~ 0.15 m) lies outside a single sole
    but inside the support of two soles 0.25 m apart with the CoM between them."""
    push = [0.0, -0.5 * talos.mass, 0.0]
    left_pose = (0.0, 0.125, 0.0, 0.0, 0.0, 0.0)
    right_pose = (0.0, -0.125, 0.0, 0.0, 0.0, 0.0)
    single = optimizer.optimize(_stance(talos, "left", left_pose), _state([0.0, 0.125, 0.86], push))
    assert single.feasible is False and single.reason == "dynamics_infeasible"
    double = ContactSchedule(
        (_phase(talos, "left_foot", left_pose), _phase(talos, "right_foot", right_pose)), 1.5, 0.1
    )
    both = optimizer.optimize(double, _state([0.0, 0.0, 0.86], push))
    assert both.feasible, (both.reason, both.residuals)


@pytest.mark.parametrize(
    ("velocity", "feasible"), [([0.15, 0.0, 0.0], True), ([0.5, 0.0, 0.0], False)]
)
def test_restarting_from_the_whole_body_state_gives_the_same_outcome(
    talos: RobotModel, optimizer: KinoDynamicOptimizer, velocity: list[float], feasible: bool
) -> None:
    schedule = _stance(talos)
    state = _state(COM, talos.mass * np.array(velocity))
    first = optimizer.optimize(schedule, state)
    assert first.feasible is feasible
    if first.whole_body is not None:
        q0, v0 = first.whole_body.q[0], first.whole_body.v[0]
    else:  # rejected before any tracking: restart from the fitted initial state
        init = optimizer.initial_state(schedule, state)
        q0, v0 = init.q, init.v
    again = optimizer.optimize(schedule, q0=q0, v0=v0)
    assert (again.feasible, again.reason) == (first.feasible, first.reason)
    assert again.centroidal is not None and first.centroidal is not None
    assert np.allclose(again.centroidal.com[0], first.centroidal.com[0], atol=5e-3)
    assert np.allclose(
        again.centroidal.linear_momentum[0], state.linear_momentum, atol=1e-3 * talos.mass
    )


def test_one_step_result_obeys_exact_dynamics_and_friction(
    talos: RobotModel, one_step_foot: tuple[ContactSchedule, KinoDynamicResult]
) -> None:
    """Recompute the bilinear dynamics and the friction cones of the returned trajectory."""
    schedule, result = one_step_foot
    assert result.feasible, result.reason
    traj = result.centroidal
    assert traj is not None
    mass, dt = talos.mass, traj.dt
    r, lin, ang, f = traj.com, traj.linear_momentum, traj.angular_momentum, traj.forces
    corners = np.array([c.corners_in_world() for c in schedule.contacts])  # (2, 4, 3)
    assert np.allclose(traj.corners, corners, atol=1e-12)
    for i in range(schedule.n_intervals + 1):
        inactive = [
            j for j in range(len(schedule.contacts)) if j not in schedule.active_contacts(i)
        ]
        assert np.all(f[i, inactive] == 0.0), i
    assert np.all(f[:2, 1] == 0.0)  # the right foot lands at knot 2 (t = 0.2 s)
    assert f[2:, 1, :, 2].sum(axis=1).min() > 0.0
    for i in range(schedule.n_intervals):
        total = f[i].sum(axis=(0, 1))
        torque = np.cross(corners - r[i], f[i]).sum(axis=(0, 1))
        assert np.allclose(lin[i + 1], lin[i] + dt * (mass * GRAVITY + total), atol=1e-4)
        # forces held over the interval, dynamics integrated exactly (zero-order hold)
        accel = GRAVITY + total / mass
        assert np.allclose(r[i + 1], r[i] + dt * lin[i] / mass + dt**2 / 2 * accel, atol=1e-6)
        drift = dt / 2 * lin[i] / mass + dt**2 / 6 * GRAVITY  # mean CoM travel beyond r_i
        torque = torque - np.cross(drift, total)
        assert np.allclose(ang[i + 1], ang[i] + dt * torque, atol=5e-3 * mass * dt)
    mu = 0.5
    for j, contact in enumerate(schedule.contacts):
        local = f[:, j] @ rotation_from_rpy(*contact.pose[3:])  # in the contact frame
        normal = local[..., 2]
        assert np.all(normal >= -1e-6)
        assert np.all(np.linalg.norm(local[..., :2], axis=-1) <= mu * normal + 1e-5)
    assert np.allclose(lin[-1], 0.0, atol=0.1) and np.allclose(ang[-1], 0.0, atol=0.1)


def test_torques_of_a_captured_motion_are_within_limits(
    talos: RobotModel, one_step_foot: tuple[ContactSchedule, KinoDynamicResult]
) -> None:
    schedule, result = one_step_foot
    assert result.feasible and result.torques is not None
    assert result.torques.shape == (schedule.n_intervals, talos.nv - 6)
    ratio = np.abs(result.torques) / talos.tau_max
    assert np.all(ratio <= 1.0)
    assert result.residuals["torque_ratio"] == pytest.approx(ratio.max())
    assert ratio.max() > 0.05  # the legs do carry the robot


def test_a_nan_state_is_an_error_not_a_label(talos: RobotModel) -> None:
    """A NaN state is meaningless input: the optimiser refuses it naming the field, instead of
    returning a verdict (a label of False for a meaningless input)."""
    state = _state([math.nan, 0.085, 0.86], [0.0, 0.0, 0.0])
    with pytest.raises(ProblemError, match="com_position"):
        KinoDynamicOptimizer(talos).optimize(_stance(talos), state, keep_trajectories=False)


def test_a_nan_problem_does_not_change_later_labels(talos: RobotModel) -> None:
    """No solver state carries over from one problem to the next (labels are order-free)."""
    optimizer = KinoDynamicOptimizer(talos)
    good = _state([0.0, 0.085, 0.86], [0.0, 0.0, 0.0])
    before = optimizer.optimize(_stance(talos), good, keep_trajectories=False)
    with pytest.raises(ProblemError):
        optimizer.optimize(_stance(talos), _state([math.nan, 0.085, 0.86], [0, 0, 0]))
    after = optimizer.optimize(_stance(talos), good, keep_trajectories=False)
    assert (before.feasible, before.reason) == (after.feasible, after.reason)
    # equal up to the last bits (multi-threaded BLAS may sum in another order)
    assert before.residuals.keys() == after.residuals.keys()
    for key, value in before.residuals.items():
        assert after.residuals[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key


class _NaNWorkspace(QPWorkspace):
    """A real workspace whose solutions come back with a NaN from both solvers, as broken
    solvers' would."""

    def _solve_piqp(self, qp):  # type: ignore[no-untyped-def]
        z, status = super()._solve_piqp(qp)
        z[0] = math.nan
        return z, status

    def _solve_proxsuite(self, qp):  # type: ignore[no-untyped-def]
        z, status = super()._solve_proxsuite(qp)
        z[0] = math.nan
        return z, status


def test_a_solver_returning_nan_decides_nothing(talos: RobotModel) -> None:
    """A 'solved' QP with NaN entries is a solver failure: no label, neither True nor False."""
    from capgen.capture.labeler import CaptureLabeler

    labeler = CaptureLabeler(talos)
    labeler.optimizer.workspace = _NaNWorkspace()
    result = labeler.label(
        {"motion": "zero_step", "stance_foot": "left", "stance_foot_pose": list(FOOT),
         "com_position": list(COM), "linear_momentum": [0.0, 0.0, 0.0]}
    )  # fmt: skip
    assert result.captured is None
    assert result.reason == "solver_failed"


def test_a_given_initial_state_off_its_contact_is_rejected(
    talos: RobotModel, optimizer: KinoDynamicOptimizer
) -> None:
    """(q0, v0) given directly are measured like fitted ones: a foot 3 cm off its pose fails."""
    schedule = _stance(talos)
    fitted = optimizer.initial_state(schedule, _state(COM, [0.0, 0.0, 0.0]))
    shifted = fitted.q.copy()
    shifted[0] += 0.03  # move the floating base, and with it the foot, 3 cm forward
    result = optimizer.optimize(schedule, q0=shifted, v0=fitted.v, keep_trajectories=False)
    assert result.reason == "initial_state_unreachable"
    assert result.residuals["initial_contact"] > 0.02
    ok = optimizer.optimize(schedule, q0=fitted.q, v0=fitted.v, keep_trajectories=False)
    assert ok.feasible, ok.reason


def test_fits_are_cached_read_only_and_those_of_a_fresh_optimizer(
    talos: RobotModel, one_step_foot: tuple[ContactSchedule, KinoDynamicResult]
) -> None:
    """The initial and static fits are cached on their exact inputs: a repeated run gets the
    same (read-only) fit, and the outcome of a fresh optimiser."""
    schedule, first = one_step_foot
    optimizer = KinoDynamicOptimizer(talos)
    state = _state(COM, [0.0, -0.5 * talos.mass, 0.0])
    init = optimizer.initial_state(schedule, state)
    assert optimizer.initial_state(schedule, state) is init
    assert not init.q.flags.writeable and not init.v.flags.writeable
    with pytest.raises(ValueError):
        init.q[0] = 1.0
    again = optimizer.optimize(schedule, state)
    assert (again.feasible, again.reason, again.iterations) == (
        first.feasible,
        first.reason,
        first.iterations,
    )
    for key, value in first.residuals.items():
        assert again.residuals[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    # another state is another fit
    shifted = _state(COM + np.array([0.01, 0.0, 0.0]), [0.0, 0.0, 0.0])
    other = optimizer.initial_state(schedule, shifted)
    assert other is not init and not np.array_equal(other.q, init.q)
