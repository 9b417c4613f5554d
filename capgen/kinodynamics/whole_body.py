"""Whole-body kinematics with Pinocchio: the initial state and the motion along the knots.

Two pure steps, each a small damped least-squares or QP problem per knot:

* :func:`fit_initial_state` finds ``(q0, v0)`` that puts the held contacts on their poses, the
  CoM on ``r0`` and the free end-effectors at their reference placement, then the
  least-kinetic-energy ``v0`` that keeps the contacts fixed and produces the given momenta.
* :func:`track_centroidal` moves the robot knot by knot: held contacts fixed (hard), the swing
  end-effector along its path to the capture pose at touch-down, the CoM and centroidal momentum
  of the dynamics tracked, joint position and speed limits respected (hard box constraints of
  ProxSuite dense QPs, with PIQP's dense interior-point solver as their fallback) and, when
  asked, each knot's joint torques (inverse dynamics with the dynamics' contact forces,
  linearised in the knot's velocity) within a margin of their limits.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import piqp
import proxsuite
from scipy.optimize import lsq_linear

from capgen.geometry import FloatArray, yaw_frame
from capgen.kinodynamics.centroidal_state import CentroidalState, CentroidalTrajectory
from capgen.kinodynamics.contacts import ContactPhase, ContactSchedule
from capgen.kinodynamics.inverse_dynamics import knot_torque_map, knot_torque_velocity_gain
from capgen.robot.robot_model import RobotModel

_BIG = 1e20
# The torque rows are met through the mass matrix, base included: unbounded, they asked for
# velocity corrections of 10 rad/s, and the held contacts' linearised rows drifted 5.7 cm
# (a palm problem that captured without them). Their corrections stay within this box
# [rad/s, m/s]; the plain knot QPs' corrections stayed under 1.
_ROWS_STEP_MAX = 2.0
# A knot whose held contacts drift more than this with the torque rows [m, rad] is tracked
# again without them (the plain knot QPs keep them under 1 mm over a whole motion; the
# motion's contact tolerance is 5 mm, and each knot corrects the previous knot's error, so
# drift does not add up over the knots). At 0.1 mm the fallback fired 15 times in one palm
# label's last 400 knot QPs, and a shoulder ended at 1.64x its limit; at 1 mm a palm on a
# wall beside a standing robot went over a torque limit that 2 mm (and 0.1 mm) kept.
_ROWS_CONTACT_DRIFT = 2e-3


@dataclass(frozen=True)
class KinematicsSettings:
    """Weights and tolerances of the whole-body kinematics.

    Attributes:
        ik_max_iterations: Gauss-Newton iterations of the initial-state fit.
        ik_damping: Levenberg-Marquardt damping of that fit [-].
        ik_step_tolerance: The fit stops when no joint moves more than this [rad].
        fit_w_contact: Weight of held contacts in the initial fit (6D, m and rad).
        fit_w_com: Weight of the CoM in the initial fit [1/m^2].
        fit_w_free: Weight of free end-effectors' reference placement in the initial fit.
        fit_w_posture: Weight of the reference posture in the initial fit [1/rad^2].

        Tracking terms are rates (errors over the knot spacing), so that their balance does not
        change with ``dt``:

        w_swing: Swinging palm toward its path [1/(m/s)^2, 1/(rad/s)^2].
        w_swing_foot: Swinging foot toward its path, same units (labeler v9; it was
            ``w_swing`` before). At 100 the foot, weighed against the momentum and CoM
            tracking, missed its touch-down pose by 1-2.5 cm in motions the dynamics had made
            feasible: 58 of the 193 ``kinematics_unreachable`` one-step foot test samples
            capture at 300 and pass every check (42 at 200, 59 at 500, 50 at 1000; a hard
            touch-down row, as the palms have, 29); the whole test set also loses 11 of v8's
            1,932 captures, so neither weight's search contains the other's: labeler v10
            solves a foot problem that 300 does not capture again at 100, at the touch-downs
            a whole-body check rejected (``CaptureSettings.foot_swing_retry_weights``).
            Palms keep 100: their
            touch-down is a hard row, and 300 captured none of 40 of their
            ``kinematics_unreachable`` samples.
        w_chain: Swing chain's joints toward their joint-space path [1/(rad/s)^2].
        w_com: CoM toward the dynamics' CoM [1/(m/s)^2].
        w_momentum: Centroidal momentum tracking, mass-normalised [1/(m/s)^2, 1/(m^2/s)^2].
        w_posture: Joints toward the reference posture at ``posture_gain`` [1/(rad/s)^2].
        w_acceleration: Regularisation of joint accelerations ``(v_{i+1} - v_i) / dt`` while
            tracking [1/(rad/s^2)^2]: no velocity jumps (they read as torque spikes), with the
            same effect whatever the knot spacing.
        contact_gain: Fraction of a contact's drift corrected per knot [-].
        posture_gain: Return rate toward the reference posture while tracking [1/s].
        knot_iterations: Gauss-Newton re-linearisations of each knot's velocity QP at most.
        knot_step_tolerance: They stop earlier once no velocity component's correction
            moves its coordinate more than this over the knot [rad, m]. The iteration is
            damped (acceleration regularisation) and converges linearly: in palm motions most
            knots use all four. Two fixed passes left a swinging arm's held contacts drifting
            5-10 mm (tolerance 5 mm); four bring them under 1 mm.
        touchdown_hard_palms: At the touch-down knot a swinging palm's pose is a hard row (as
            a held contact is), not a weighted term: weighted against the momentum and CoM
            tracking, palms stopped 1.3-1.8 cm short of the wall (tolerance 1 cm) in motions
            whose dynamics the palm had made feasible. Feet keep the weighted term: a hard
            row there turned 2 of 100 foot captures into torque spikes at touch-down
            (labeler v2), and at v9 it captured 29 of the 193 foot samples that
            ``w_swing_foot`` = 300 captures 58 of.
        torque_rows: Each knot QP holds the joint torques of its knot (inverse dynamics at
            ``q_i`` with the dynamics' contact forces, linearised in ``v_{i+1}``) within the
            margin :func:`track_centroidal` is given of their limits (inequality rows). The
            forces cannot fix the accelerations the kinematics chooses: one-step foot motions
            failed the torque check at the arms (shoulders, elbows) at 1.04-2.65x the limit.
            A knot whose QP fails with the rows, or whose held contacts drift with them, is
            solved again without them; the motion's torque check judges the result.
        torque_row_threshold: Only the joints whose linearised torque at the knot iterate
            exceeds this fraction of their limit get a row (re-selected at every iteration of
            the knot): with a row for every joint each knot QP took 0.9 ms instead of 0.12 ms
            and palm labels ran 2.1x slower; the rest are far from binding.
    """

    ik_max_iterations: int = 40
    ik_damping: float = 1e-6
    ik_step_tolerance: float = 1e-4
    fit_w_contact: float = 1e3
    fit_w_com: float = 1e2
    fit_w_free: float = 1.0
    fit_w_posture: float = 1e-2
    w_swing: float = 1e2
    w_swing_foot: float = 3e2
    w_chain: float = 0.1
    w_com: float = 100
    w_momentum: float = 1e3
    w_posture: float = 1e-2
    w_acceleration: float = 1e-3
    contact_gain: float = 1.0
    posture_gain: float = 1.0
    knot_iterations: int = 4
    knot_step_tolerance: float = 1e-5
    touchdown_hard_palms: bool = True
    torque_rows: bool = True
    torque_row_threshold: float = 0.8


@dataclass(frozen=True)
class InitialState:
    """Fitted initial whole-body state and how well it meets its targets.

    Attributes:
        q: (nq,) configuration.
        v: (nv,) velocity.
        contact_error: Largest 6D error of the held contacts (m and rad mixed, max-norm).
        com_error: Distance of the CoM from its target [m].
        momentum_error: Largest error of ``A_g v`` against ``(l0, k0)``, mass-normalised.
    """

    q: FloatArray
    v: FloatArray
    contact_error: float
    com_error: float
    momentum_error: float


@dataclass(frozen=True)
class WholeBodyTrajectory:
    """Knot values of the whole-body motion and its residuals.

    Attributes:
        times: (N+1,) [s].
        q: (N+1, nq) configurations.
        v: (N+1, nv) velocities (``v[i]`` moves ``q[i-1]`` to ``q[i]``; ``v[0]`` is ``v0``).
        com: (N+1, 3) CoM [m].
        linear_momentum: (N+1, 3) [kg m/s]: row 0 at knot 0, row ``i + 1`` the mean over
            interval ``i``, ``m (c_{i+1} - c_i) / dt``.
        angular_momentum: (N+1, 3) about the CoM [kg m^2/s]: row 0 at knot 0, row ``i + 1``
            that of ``v_{i+1}`` at the interval's midpoint configuration.
        contact_error: Largest drift of any held contact (max-norm of its 6D error).
        touchdown_error: 6D error of the swing end-effector at touch-down (0 without swing).
        joint_limit_violation: Largest excursion beyond a joint limit [rad].
        joint_velocity_ratio: Largest joint speed along the motion (knots 1..N) over its
            limit ``RobotModel.v_max`` [-].
        knot_failure: ``None``, or ``solver:<ProxSuite status>`` of a knot QP that failed
            (the tracking stops there; the errors are ``inf``). A knot whose hard rows cannot
            be met within the joint bounds is not a failure: its rows are met as closely as
            the bounds allow, and the contact and touch-down errors measure the miss.
        knot_failure_drift: Then the largest miss of its hard rows (held contacts and a
            palm's touch-down pose) over that knot [m, rad] with the step within the joint
            bounds that comes closest to meeting them (bounded least squares; an upper bound
            of the smallest miss, NaN if that fit did not converge): the solver's status
            alone is not trusted, the optimiser rejects the motion only when the miss alone
            exceeds its contact tolerance.
    """

    times: FloatArray
    q: FloatArray
    v: FloatArray
    com: FloatArray
    linear_momentum: FloatArray
    angular_momentum: FloatArray
    contact_error: float
    touchdown_error: float
    joint_limit_violation: float
    joint_velocity_ratio: float = 0.0
    knot_failure: str | None = None
    knot_failure_drift: float = 0.0


def _frame_error(model: pin.Model, data: pin.Data, fid: int, target: pin.SE3) -> FloatArray:
    """``log6(oMf^-1 oMt)`` in the local frame (translation [m], rotation [rad])."""
    return np.asarray(pin.log6(data.oMf[fid].actInv(target)).vector)


def _local_jacobian(model: pin.Model, data: pin.Data, fid: int) -> FloatArray:
    return np.asarray(pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL))


def fit_initial_state(
    robot: RobotModel,
    held: Mapping[str, pin.SE3],
    free_targets: Mapping[str, pin.SE3],
    state: CentroidalState,
    q_guess: FloatArray,
    settings: KinematicsSettings,
    com_weight: float | None = None,
) -> InitialState:
    """Initial ``(q0, v0)`` matching contacts, CoM and momenta (see the module docstring).

    Args:
        robot: The robot.
        held: Contact frame placements of the end-effectors in contact at ``t = 0``.
        free_targets: Desired placements of the free end-effectors (soft).
        state: ``r0`` [m], ``l0`` [kg m/s], ``k0`` [kg m^2/s].
        q_guess: Starting configuration (e.g. the reference posture moved onto the stance).
        settings: Weights and iteration limits.
        com_weight: Weight of the CoM target (a small one lets
            the CoM go where the contacts need it) instead of ``settings.fit_w_com``.
    """
    model, data = robot.model, robot.data
    q = q_guess.copy()
    ee = robot.end_effectors
    qp = _VelocityQP(robot.nv)  # fresh per fit: no warm start carries over between problems
    for _ in range(settings.ik_max_iterations):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        com = pin.centerOfMass(model, data, q, False)
        J_com = pin.jacobianCenterOfMass(model, data, q, False)
        rows, errs, weights = [], [], []
        for name, target in held.items():
            fid = ee[name].frame_id
            rows.append(pin.Jlog6(target.actInv(data.oMf[fid])) @ _local_jacobian(model, data, fid))
            errs.append(-_frame_error(model, data, fid, target))
            weights.append(np.full(6, settings.fit_w_contact))
        for name, target in free_targets.items():
            fid = ee[name].frame_id
            rows.append(_local_jacobian(model, data, fid))
            errs.append(-_frame_error(model, data, fid, target))
            weights.append(np.full(6, settings.fit_w_free))
        rows.append(J_com)
        errs.append(com - state.com)
        weights.append(np.full(3, settings.fit_w_com if com_weight is None else com_weight))
        J_post = np.zeros((robot.nv - 6, robot.nv))
        J_post[:, 6:] = np.eye(robot.nv - 6)
        rows.append(J_post)
        errs.append(q[7:] - robot.q_reference[7:])
        weights.append(np.full(robot.nv - 6, settings.fit_w_posture))
        J = np.vstack(rows)
        e = np.concatenate(errs)
        w = np.concatenate(weights)
        JW = J.T * w
        # Gauss-Newton step as a box QP: joint limits bind inside the step instead of a
        # clip after it (a clipped step stalled G1 with an ankle at its roll limit).
        dq_lower = np.full(robot.nv, -_BIG)
        dq_upper = np.full(robot.nv, _BIG)
        dq_lower[6:] = robot.q_lower[7:] - q[7:]
        dq_upper[6:] = robot.q_upper[7:] - q[7:]
        dq, status = qp.solve(
            JW @ J + settings.ik_damping * np.eye(robot.nv),
            JW @ e,
            np.zeros((0, robot.nv)),
            np.zeros(0),
            dq_lower,
            dq_upper,
        )
        if status != "solved":
            break
        q = pin.integrate(model, q, dq)
        q[7:] = np.clip(q[7:], robot.q_lower[7:], robot.q_upper[7:])
        if np.max(np.abs(dq)) < settings.ik_step_tolerance:
            break
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    contact_error = max(
        (
            float(np.max(np.abs(_frame_error(model, data, ee[n].frame_id, t))))
            for n, t in held.items()
        ),
        default=0.0,
    )
    com_error = float(np.linalg.norm(pin.centerOfMass(model, data, q, False) - state.com))
    v, momentum_error = _minimum_norm_velocity(robot, q, list(held), state)
    return InitialState(q, v, contact_error, com_error, momentum_error)


def _minimum_norm_velocity(
    robot: RobotModel, q: FloatArray, held: list[str], state: CentroidalState
) -> tuple[FloatArray, float]:
    """Least kinetic energy ``v`` (``min v' M v``) with held contacts still and
    ``A_g v = (l0, k0)``: the velocity an impulse at the CoM leaves (Gauss's principle), not
    an arbitrary Euclidean least norm that the motion must redistribute at once."""
    model, data = robot.model, robot.data
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    Ag = pin.computeCentroidalMap(model, data, q)
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    rows = [_local_jacobian(model, data, robot.end_effectors[n].frame_id) for n in held]
    target = [np.zeros(6) for _ in held]
    rows.append(np.asarray(Ag) / robot.mass)
    target.append(np.concatenate([state.linear_momentum, state.angular_momentum]) / robot.mass)
    J = np.vstack(rows)
    b = np.concatenate(target)
    Minv_Jt = np.linalg.solve(M, J.T)
    multipliers = np.linalg.lstsq(J @ Minv_Jt, b, rcond=None)[0]
    v = np.asarray(Minv_Jt @ multipliers, dtype=float)
    return v, float(np.max(np.abs(J @ v - b)))


@dataclass(frozen=True)
class SwingPath:
    """Path of a free end-effector from its start placement to a contact made at ``t_end``.

    Besides the Cartesian path, the joints that carry the end-effector (its kinematic chain)
    follow a joint-space path from ``q_start`` to ``q_end``, a static whole-body solution with
    the end-effector on its contact pose: a Cartesian path alone drove arms into their limits
    on the way to a wall.

    Attributes:
        name: End-effector role.
        start, end: Placements at ``t = 0`` and at touch-down.
        t_end: Touch-down time [s].
        clearance: Peak lift along world Z [m] (feet).
        q_start, q_end: Configurations at ``t = 0`` and a static one at touch-down.
        chain_v: Velocity indices of the chain's joints (floating base excluded).
        chain_q: Matching configuration indices.
    """

    name: str
    start: pin.SE3
    end: pin.SE3
    t_end: float
    clearance: float
    q_start: FloatArray
    q_end: FloatArray
    chain_v: tuple[int, ...]
    chain_q: tuple[int, ...]

    def chain_at(self, t: float) -> FloatArray:
        """Joint positions of the chain at time ``t`` [rad]: smooth-step interpolation."""
        tau = min(max(t / self.t_end, 0.0), 1.0) if self.t_end > 0 else 1.0
        s = tau * tau * (3.0 - 2.0 * tau)
        idx = list(self.chain_q)
        return np.asarray((1 - s) * self.q_start[idx] + s * self.q_end[idx])

    def at(self, t: float) -> pin.SE3:
        """Placement at time ``t`` [s]: smooth-step in position and rotation, lifted by a
        parabola of peak ``clearance`` [m] along world Z."""
        tau = min(max(t / self.t_end, 0.0), 1.0) if self.t_end > 0 else 1.0
        s = tau * tau * (3.0 - 2.0 * tau)
        p = (1 - s) * self.start.translation + s * self.end.translation
        p = p + np.array([0.0, 0.0, 4.0 * self.clearance * tau * (1.0 - tau)])
        rot = self.start.rotation @ pin.exp3(
            s * pin.log3(self.start.rotation.T @ self.end.rotation)
        )
        return pin.SE3(rot, p)


@dataclass(frozen=True)
class _Inequalities:
    """Two-sided inequality rows ``lower <= C v <= upper`` of a knot QP."""

    C: FloatArray
    lower: FloatArray
    upper: FloatArray


@dataclass
class KnotTorque:
    """The joint torques of knot ``knot`` (see ``inverse_dynamics.torque_maps``) as a
    function of the velocity ``v_next`` (``v_{i+1}``) that the knot QP chooses, with the
    dynamics' corner forces ``target.forces`` and ``v_now`` (``v_i``) fixed.

    ``linearised(robot, v_next)`` returns ``(tau0, D)``: the joint torques at ``v_next``
    and their gain ``d tau / d v_next`` (nv - 6, nv), so ``tau(v_next + dv) ~= tau0 + D dv``.
    ``dropped`` is set once a knot QP with these rows failed: the knot's later iterations
    go without them; ``used`` once a knot QP solved with rows (none are needed while every
    joint is below the row threshold).
    """

    schedule: ContactSchedule
    target: CentroidalTrajectory
    knot: int
    q: FloatArray
    v_now: FloatArray
    dropped: bool = False
    used: bool = False

    def torque(self, robot: RobotModel, v_next: FloatArray) -> FloatArray:
        """Joint torques (nv - 6) [N m] of the knot with ``v_next``."""
        m = knot_torque_map(robot, self.schedule, self.knot, self.q, self.v_now, v_next)
        return np.asarray(m.bias - m.G @ m.forces(self.target))

    def linearised(self, robot: RobotModel, v_next: FloatArray) -> tuple[FloatArray, FloatArray]:
        return self.torque(robot, v_next), self.gain(robot, v_next)

    def gain(self, robot: RobotModel, v_next: FloatArray) -> FloatArray:
        """``d tau / d v_next`` (nv - 6, nv) of the joint torques at ``v_next``."""
        gain = knot_torque_velocity_gain(
            robot, self.knot, self.q, self.v_now, v_next, self.schedule.dt
        )
        return np.asarray(gain[6:])


class _VelocityQP:
    """Persistent ProxSuite dense QPs (one per number of equality rows) for the per-knot
    velocity problem, updated in place and warm-started from their previous solution; knot
    QPs with torque rows go to PIQP's dense interior-point solver."""

    def __init__(self, nv: int) -> None:
        self.nv = nv
        self._qps: dict[int, proxsuite.proxqp.dense.QP] = {}

    def solve(
        self,
        H: FloatArray,
        g: FloatArray,
        A: FloatArray,
        b: FloatArray,
        v_lower: FloatArray,
        v_upper: FloatArray,
        rows: _Inequalities | None = None,
    ) -> tuple[FloatArray, str]:
        """Minimise ``1/2 v'Hv + g'v`` with ``A v = b``, ``v_lower <= v <= v_upper`` and
        ``rows`` (``lower <= C v <= upper``) if any; returns the solution and ``solved`` or
        the solver's status name."""
        if rows is not None:
            # Torque rows that the bounds and contacts cannot meet: ProxSuite ran to its
            # iteration limit on them (7-10 ms a knot QP, 70 % of the kinematics of palm
            # labels, and PIQP then proved 200 of 210 of them infeasible in 0.35 ms each)
            x, solved = _solve_dense_interior_point(H, g, A, b, v_lower, v_upper, rows)
            return x, "solved" if solved else "piqp_failed"
        n_eq = A.shape[0]
        qp = self._qps.get(n_eq)
        if qp is None:
            qp = proxsuite.proxqp.dense.QP(self.nv, n_eq, 0, True)
            # Gradients scale with the swing weight (1e4): an absolute 1e-9 was out of reach
            # within the iteration limit; 1e-6 is still a sub-micrometre step.
            qp.settings.eps_abs = 1e-6
            qp.settings.eps_rel = 1e-10
            qp.settings.max_iter = 300
            # ProxSuite's default 1e-4 infeasibility certificate called 16 knot QPs of 12 palm
            # problems infeasible; bounded least squares met 11 of their rows exactly
            qp.settings.eps_primal_inf = 1e-9
            qp.settings.eps_dual_inf = 1e-9
            qp.settings.verbose = False
            # Box bounds must be keywords: passed positionally they are silently ignored.
            qp.init(H, g, A, b, None, None, None, l_box=v_lower, u_box=v_upper)
            self._qps[n_eq] = qp
        else:
            qp.settings.initial_guess = (
                proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            )
            qp.update(H=H, g=g, A=A, b=b, l_box=v_lower, u_box=v_upper)
        qp.solve()
        status = qp.results.info.status
        x = np.array(qp.results.x)
        if status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED and np.all(np.isfinite(x)):
            return x, "solved"
        # ProxSuite stalls on a few ill-conditioned knots (5 of ~5,000 knot QPs of 12 palm
        # problems, 3 of them feasible); an interior-point method finishes those
        x_ip, solved = _solve_dense_interior_point(H, g, A, b, v_lower, v_upper)
        if solved:
            return x_ip, "solved"
        return x, str(status.name)


def _with_infinite_bounds(lower: FloatArray, upper: FloatArray) -> tuple[FloatArray, FloatArray]:
    """ProxSuite's +-``_BIG`` (an unbounded coordinate) as the +-inf that PIQP and SciPy
    expect (with +-1e20 PIQP ran to its iteration limit)."""
    return np.where(lower <= -_BIG, -np.inf, lower), np.where(upper >= _BIG, np.inf, upper)


def _solve_dense_interior_point(
    H: FloatArray,
    g: FloatArray,
    A: FloatArray,
    b: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    rows: _Inequalities | None = None,
) -> tuple[FloatArray, bool]:
    """The knot QP by PIQP's dense interior-point solver (the fallback of ProxSuite)."""
    solver = piqp.DenseSolver()
    solver.settings.eps_abs = 1e-6
    solver.settings.eps_rel = 1e-10
    solver.settings.max_iter = 200
    solver.settings.verbose = False
    solver.setup(
        np.asfortranarray(H),
        g,
        np.asfortranarray(A) if A.shape[0] else None,
        b if A.shape[0] else None,
        np.asfortranarray(rows.C) if rows else None,
        *(_with_infinite_bounds(rows.lower, rows.upper) if rows else (None, None)),
        *_with_infinite_bounds(lower, upper),
    )
    status = solver.solve()
    x = np.array(solver.result.x)
    return x, bool(status == piqp.PIQP_SOLVED and np.all(np.isfinite(x)))


def track_centroidal(
    robot: RobotModel,
    schedule: ContactSchedule,
    target: CentroidalTrajectory,
    initial: InitialState,
    swings: Mapping[str, SwingPath],
    settings: KinematicsSettings,
    torque_margin: float | None = None,
) -> WholeBodyTrajectory:
    """Whole-body motion along the knots that follows a centroidal trajectory.

    At each knot ``i + 1`` the velocity ``v`` that moves ``q_i`` to ``q_{i+1} = q_i + dt v``
    solves a QP that holds every contact active at both knots (hard rows), brings the swing
    end-effector to its path, tracks the CoM ``r_{i+1}`` and the momenta ``(l, k)_{i+1}`` of
    ``target`` and keeps every joint inside its position and speed limits (box rows). The QP
    is re-linearised at the predicted ``q_{i+1}`` (Gauss-Newton at position level) up to
    ``knot_iterations`` times, until the correction is below ``knot_step_tolerance``; a
    swinging palm's touch-down pose is a hard row at its touch-down knot
    (``touchdown_hard_palms``). With ``torque_margin`` (and ``settings.torque_rows``) the
    joint torques of knot ``i`` with the forces of ``target`` stay within that fraction of
    their limits ``RobotModel.tau_max``, linearised about each iterate (inequality rows).
    """
    model, data = robot.model, robot.data
    qp = _VelocityQP(robot.nv)  # fresh per motion: labels never depend on the previous one
    dt = schedule.dt
    n_knots = schedule.n_intervals + 1
    qs = np.empty((n_knots, robot.nq))
    vs = np.empty((n_knots, robot.nv))
    qs[0], vs[0] = initial.q, initial.v
    touchdown_error = 0.0
    contact_error = 0.0
    for i in range(n_knots - 1):
        t_now, t_next = i * dt, (i + 1) * dt
        held = [c for c in schedule.contacts if c.is_active(t_now) and c.is_active(t_next)]
        moving = {n: p for n, p in swings.items() if t_now < p.t_end - 1e-9}
        # the interval's mean momenta: exact for the dynamics' piecewise-constant forces
        h_target = np.concatenate(
            [
                target.linear_momentum[i] + target.linear_momentum[i + 1],
                target.angular_momentum[i] + target.angular_momentum[i + 1],
            ]
        ) / (2.0 * robot.mass)
        torque = (
            (
                KnotTorque(schedule, target, i, qs[i], vs[i]),
                torque_margin * robot.tau_max,
                settings.torque_row_threshold * robot.tau_max,
            )
            if settings.torque_rows and torque_margin is not None
            else None
        )
        v = vs[i].copy()
        for attempt in (torque, None) if torque is not None else (None,):
            v = vs[i].copy()
            for _ in range(settings.knot_iterations):
                q_next = pin.integrate(model, qs[i], v * dt)
                dv = _knot_correction(
                    robot, qp, qs[i], q_next, v, vs[i], held, moving, t_next,
                    target.com[i + 1], h_target, dt, settings, attempt,
                )  # fmt: skip
                if isinstance(dv, _KnotFailure):
                    return _failed(schedule, qs, vs, i, dv)
                v = v + dv
                if float(np.max(np.abs(dv))) * dt <= settings.knot_step_tolerance:
                    break
            if attempt is None or attempt[0].dropped or not attempt[0].used:
                break
            # the rows held: keep them unless the held contacts drifted (their rows are
            # linearised, and the torque rows can ask for large steps of the whole body)
            pin.framesForwardKinematics(model, data, pin.integrate(model, qs[i], v * dt))
            drift = max(
                (
                    float(np.max(np.abs(_frame_error(
                        model, data, robot.end_effectors[c.end_effector].frame_id, c.placement
                    ))))
                    for c in held
                ),
                default=0.0,
            )  # fmt: skip
            if drift <= _ROWS_CONTACT_DRIFT:
                break
        q_next = pin.integrate(model, qs[i], v * dt)
        vs[i + 1], qs[i + 1] = v, q_next
        pin.framesForwardKinematics(model, data, q_next)
        for c in held:
            err = _frame_error(
                model, data, robot.end_effectors[c.end_effector].frame_id, c.placement
            )
            contact_error = max(contact_error, float(np.max(np.abs(err))))
        for name, path in moving.items():
            if abs(t_next - path.t_end) < 1e-9:
                err = _frame_error(model, data, robot.end_effectors[name].frame_id, path.end)
                touchdown_error = max(touchdown_error, float(np.max(np.abs(err))))
    coms, lin, ang = _centroidal_of(robot, qs, vs, dt)
    violation = float(
        max(np.max(qs[:, 7:] - robot.q_upper[7:]), np.max(robot.q_lower[7:] - qs[:, 7:]), 0.0)
    )
    speed_ratio = float(np.max(np.abs(vs[1:, 6:]) / robot.v_max[None, :], initial=0.0))
    return WholeBodyTrajectory(
        schedule.times,
        qs,
        vs,
        coms,
        lin,
        ang,
        contact_error,
        touchdown_error,
        violation,
        joint_velocity_ratio=speed_ratio,
    )


@dataclass(frozen=True)
class _KnotFailure:
    """A knot QP that failed: ``solver:<status>``, and the miss of its hard rows [m, rad]
    by the least-squares step within the joint bounds (see ``WholeBodyTrajectory``)."""

    kind: str
    drift: float


def _closest_step(
    A: FloatArray, b: FloatArray, lower: FloatArray, upper: FloatArray
) -> FloatArray | None:
    """The step within the bounds that comes closest to ``A dv = b`` (bounded least
    squares), or ``None`` when that fit does not converge."""
    lower, upper = _with_infinite_bounds(lower, upper)
    # lsq_linear wants lower < upper: a joint pinned at one value gets a 1e-12 rad/s slot
    upper = np.maximum(upper, lower + 1e-12)
    fit = lsq_linear(A, b, bounds=(lower, upper), method="bvls", tol=1e-12)
    return np.asarray(fit.x) if fit.status >= 1 else None


def _failure_of(
    status: str, A: FloatArray, b: FloatArray, lower: FloatArray, upper: FloatArray, dt: float
) -> _KnotFailure:
    """Measure a failed knot QP by its hard rows, not by the solver's word: the closest
    step within the bounds (:func:`_closest_step`) misses them by ``|A dv - b|_inf dt``
    [m, rad] over the knot (NaN when that fit did not converge: no claim either way)."""
    if A.shape[0] == 0:
        return _KnotFailure(f"solver:{status}", 0.0)
    return _failure_from(status, A, b, _closest_step(A, b, lower, upper), dt)


def _failure_from(
    status: str, A: FloatArray, b: FloatArray, closest: FloatArray | None, dt: float
) -> _KnotFailure:
    """:func:`_failure_of` with the closest step already computed (``None``: not converged)."""
    if closest is None:
        return _KnotFailure(f"solver:{status}", float("nan"))
    return _KnotFailure(f"solver:{status}", float(np.max(np.abs(A @ closest - b))) * dt)


def _knot_torque_rows(
    robot: RobotModel, torque: tuple[KnotTorque, FloatArray, FloatArray], v_next: FloatArray
) -> _Inequalities | None:
    """Rows ``-limit <= tau0 + D dv <= limit`` of the joints whose torque at ``v_next`` is
    over the threshold (``torque`` = knot torque, limits and thresholds [N m]); ``None`` when
    no joint is, or the knot's rows were dropped."""
    knot_torque, limit, threshold = torque
    if knot_torque.dropped:
        return None
    tau0 = knot_torque.torque(robot, v_next)
    selected = np.nonzero(np.abs(tau0) > threshold)[0]
    if not selected.size:
        return None
    gain = knot_torque.gain(robot, v_next)[selected]
    tau, bound = tau0[selected], limit[selected]
    return _Inequalities(gain, -bound - tau, bound - tau)


def _knot_correction(
    robot: RobotModel,
    qp: _VelocityQP,
    q_now: FloatArray,
    q_next: FloatArray,
    v: FloatArray,
    v_prev: FloatArray,
    held: list[ContactPhase],
    moving: Mapping[str, SwingPath],
    t_next: float,
    com_target: FloatArray,
    h_target: FloatArray,
    dt: float,
    settings: KinematicsSettings,
    torque: tuple[KnotTorque, FloatArray, FloatArray] | None = None,
) -> FloatArray | _KnotFailure:
    """Velocity correction ``dv`` from the task errors and Jacobians at the predicted
    ``q_next``: a position error ``err`` asks for ``J dv = err / dt``; joints stay within their
    position limits at ``q_next`` and their speed limits, and with ``torque`` (the knot's
    torques, their limits and the row thresholds [N m]) the linearised torques of the joints
    over the threshold within those limits. A
    :class:`_KnotFailure` if its QP failed (also without the torque rows)."""
    model, data = robot.model, robot.data
    nv = robot.nv
    q_mid = pin.integrate(model, q_now, v * dt / 2)
    Ag = np.asarray(pin.computeCentroidalMap(model, data, q_mid)) / robot.mass
    pin.computeJointJacobians(model, data, q_next)
    pin.updateFramePlacements(model, data)
    com = pin.centerOfMass(model, data, q_next, False)
    J_com = pin.jacobianCenterOfMass(model, data, q_next, False)
    # |(v + dv - v_prev) / dt|^2: smooth joint velocities from knot to knot
    w_acc = settings.w_acceleration / (dt * dt)
    H = w_acc * np.eye(nv)
    g = w_acc * (v - v_prev)
    A_rows, b_rows = [], []
    for c in held:
        fid = robot.end_effectors[c.end_effector].frame_id
        A_rows.append(_local_jacobian(model, data, fid))
        b_rows.append(settings.contact_gain * _frame_error(model, data, fid, c.placement) / dt)
    for name, path in moving.items():
        fid = robot.end_effectors[name].frame_id
        J = _local_jacobian(model, data, fid)
        err = _frame_error(model, data, fid, path.at(t_next))
        touchdown = abs(t_next - path.t_end) < 1e-9
        if touchdown and settings.touchdown_hard_palms and name.endswith("palm"):
            # touch-down: the contact is made here, as a held contact is kept (hard rows)
            A_rows.append(J)
            b_rows.append(err / dt)
        else:
            w = settings.w_swing_foot if name.endswith("foot") else settings.w_swing
            H += w * J.T @ J
            g -= w * J.T @ (err / dt)
        # chain joints along their joint-space path: v + dv = (q_path - q_now) / dt
        if path.chain_v:
            iv, iq = list(path.chain_v), list(path.chain_q)
            H[iv, iv] += settings.w_chain
            g[iv] -= settings.w_chain * ((path.chain_at(t_next) - q_now[iq]) / dt - v[iv])
    H += settings.w_com * J_com.T @ J_com
    g -= settings.w_com * J_com.T @ ((com_target - com) / dt)
    # momentum of the new velocity: Ag (v + dv) = h
    H += settings.w_momentum * Ag.T @ Ag
    g -= settings.w_momentum * Ag.T @ (h_target - Ag @ v)
    # posture: joints drift back to the reference at posture_gain [1/s]
    joints = slice(6, nv)
    posture_rate = settings.posture_gain * (robot.q_reference[7:] - q_now[7:])
    H[joints, joints] += settings.w_posture * np.eye(nv - 6)
    g[joints] -= settings.w_posture * (posture_rate - v[6:])
    dv_lower = np.full(nv, -_BIG)
    dv_upper = np.full(nv, _BIG)
    # the new joint speeds, within their limits, and as far toward the position limits as
    # those allow: clipping both ends keeps lower <= upper even for a joint already outside
    # its position limits (then it returns at full speed; the limit check rejects the motion)
    speed_lower = np.clip((robot.q_lower[7:] - q_now[7:]) / dt, -robot.v_max, robot.v_max)
    speed_upper = np.clip((robot.q_upper[7:] - q_now[7:]) / dt, -robot.v_max, robot.v_max)
    dv_lower[6:] = speed_lower - v[6:]
    dv_upper[6:] = speed_upper - v[6:]
    A = np.vstack(A_rows) if A_rows else np.zeros((0, nv))
    b = np.concatenate(b_rows) if b_rows else np.zeros(0)
    rows = _knot_torque_rows(robot, torque, v) if torque is not None else None
    if torque is not None and rows is not None:
        knot_torque = torque[0]
        step_lower = np.maximum(dv_lower, -_ROWS_STEP_MAX)
        step_upper = np.minimum(dv_upper, _ROWS_STEP_MAX)
        if np.any(step_lower > step_upper):  # a joint outside its limits returns at full speed
            step_lower, step_upper = dv_lower, dv_upper
        dv, status = qp.solve(H, g, A, b, step_lower, step_upper, rows)
        if status == "solved":
            knot_torque.used = True
            return dv
        knot_torque.dropped = True
        # rows the joint bounds and contacts cannot meet (or a stalled solve): the knot
        # without them, as before; the motion's torque check judges it
    dv, status = qp.solve(H, g, A, b, dv_lower, dv_upper)
    if status == "solved":
        return dv
    if A.shape[0] == 0:
        return _KnotFailure(f"solver:{status}", 0.0)
    closest = _closest_step(A, b, dv_lower, dv_upper)
    failure = _failure_from(status, A, b, closest, dt)
    if closest is not None and failure.drift > 1e-9:
        # The hard rows cannot be met within the joint bounds (a palm that cannot reach its
        # touch-down pose in time at its joints' speed limits): meet them as closely as the
        # bounds allow, and let the motion's contact and touch-down checks judge the miss
        # they measure on the configurations.
        dv, status = qp.solve(H, g, A, A @ closest, dv_lower, dv_upper)
        if status == "solved":
            return dv
        failure = _failure_from(status, A, b, closest, dt)
    return failure


def _failed(
    schedule: ContactSchedule,
    qs: FloatArray,
    vs: FloatArray,
    knot: int,
    failure: _KnotFailure,
) -> WholeBodyTrajectory:
    """Trajectory of a tracking whose knot QP failed: the reached knots repeated, errors inf."""
    qs[knot + 1 :] = qs[knot]
    vs[knot + 1 :] = 0.0
    nan3 = np.full((len(qs), 3), np.nan)
    return WholeBodyTrajectory(
        schedule.times,
        qs,
        vs,
        nan3,
        nan3.copy(),
        nan3.copy(),
        np.inf,
        np.inf,
        np.inf,
        joint_velocity_ratio=np.inf,
        knot_failure=failure.kind,
        knot_failure_drift=failure.drift,
    )


def _centroidal_of(
    robot: RobotModel, qs: FloatArray, vs: FloatArray, dt: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """CoM at the knots and centroidal momenta over the intervals.

    Row ``i + 1`` of the momenta is the mean over interval ``i``: ``m (c_{i+1} - c_i) / dt``
    and the angular momentum of ``v_{i+1}`` at the midpoint configuration, to be compared with
    the dynamics' ``(h_i + h_{i+1}) / 2``. Row 0 is ``A_g(q_0) v_0``.
    """
    model, data = robot.model, robot.data
    coms = np.empty((len(qs), 3))
    lin = np.empty((len(qs), 3))
    ang = np.empty((len(qs), 3))
    for i, q in enumerate(qs):
        coms[i] = pin.centerOfMass(model, data, q, False)
    pin.computeCentroidalMomentum(model, data, qs[0], vs[0])
    lin[0], ang[0] = data.hg.linear, data.hg.angular
    lin[1:] = robot.mass * np.diff(coms, axis=0) / dt
    for i in range(1, len(qs)):
        q_mid = pin.integrate(model, qs[i - 1], vs[i] * dt / 2)
        pin.computeCentroidalMomentum(model, data, q_mid, vs[i])
        ang[i] = data.hg.angular
    return coms, lin, ang


def free_end_effector_targets(
    robot: RobotModel, stance: ContactPhase, free: list[str]
) -> dict[str, pin.SE3]:
    """Reference placements of free end-effectors relative to a standing sole.

    They are the placements of the reference posture expressed in the stance foot's
    gravity-aligned heading frame; a free foot is lifted by the robot's swing clearance.
    """
    q_ref = robot.q_reference
    stance_ref = yaw_frame(robot.frame_placement(q_ref, stance.end_effector))
    stance_now = yaw_frame(stance.placement)
    targets: dict[str, pin.SE3] = {}
    for name in free:
        ref = robot.frame_placement(q_ref, name)
        placement = stance_now * stance_ref.actInv(ref)
        if name.endswith("foot"):
            placement.translation = placement.translation + np.array(
                [0.0, 0.0, robot.config.swing_clearance]
            )
        targets[name] = placement
    return targets


def reference_configuration_on(robot: RobotModel, stance: ContactPhase) -> FloatArray:
    """Reference posture with its base moved so the stance sole's heading frame matches."""
    q = robot.q_reference.copy()
    foot_ref = yaw_frame(robot.frame_placement(q, stance.end_effector))
    base_ref = pin.XYZQUATToSE3(q[:7])
    base_new = yaw_frame(stance.placement) * foot_ref.actInv(base_ref)
    q[:7] = pin.SE3ToXYZQUAT(base_new)
    return q


def kinematic_chain(robot: RobotModel, name: str) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Velocity and configuration indices of the joints that move an end-effector and no
    other one (the arm without the torso, the leg without the base)."""
    model = robot.model

    def supporting(ee: str) -> set[int]:
        joint = model.frames[robot.end_effectors[ee].frame_id].parentJoint
        return {int(j) for j in model.supports[joint] if j > 1}

    shared = set().union(*(supporting(o) for o in robot.end_effectors if o != name))
    own = sorted(supporting(name) - shared)
    chain_v = tuple(int(model.joints[j].idx_v) for j in own)
    chain_q = tuple(int(model.joints[j].idx_q) for j in own)
    return chain_v, chain_q


__all__ = [
    "InitialState",
    "KinematicsSettings",
    "KnotTorque",
    "SwingPath",
    "WholeBodyTrajectory",
    "fit_initial_state",
    "free_end_effector_targets",
    "kinematic_chain",
    "reference_configuration_on",
    "track_centroidal",
]
