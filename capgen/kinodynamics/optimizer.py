"""The iterative kino-dynamic optimiser: centroidal dynamics <-> whole-body kinematics.

Given a contact schedule and an initial state, it alternates the centroidal SQP (tracking the
kinematic CoM and angular momentum after the first pass) and the whole-body tracking (following
the dynamic CoM and momenta) until both agree, then checks every claim before calling the
motion feasible: the QPs solved and the SQP converged, the motion ends at rest, contacts held,
the swing end-effector reached its pose, joint position, speed and torque limits respected,
consensus reached.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from capgen.errors import ProblemError
from capgen.geometry import FloatArray
from capgen.kinodynamics.centroidal_problem import (
    CentroidalQPBuilder,
    CentroidalReference,
    CentroidalSettings,
    TorqueRows,
)
from capgen.kinodynamics.centroidal_qp import (
    QP_BACKENDS,
    CentroidalSolution,
    QPWorkspace,
    solve_centroidal,
)
from capgen.kinodynamics.centroidal_state import CentroidalState, CentroidalTrajectory
from capgen.kinodynamics.contacts import ContactPhase, ContactSchedule
from capgen.kinodynamics.inverse_dynamics import TorqueMap, joint_torques, torque_maps
from capgen.kinodynamics.whole_body import (
    InitialState,
    KinematicsSettings,
    SwingPath,
    WholeBodyTrajectory,
    fit_initial_state,
    free_end_effector_targets,
    kinematic_chain,
    reference_configuration_on,
    track_centroidal,
)
from capgen.robot.robot_model import RobotModel

#: Reasons that decide nothing: the run could not tell (labels ``captured = null``).
UNDECIDED: frozenset[str] = frozenset({"solver_failed", "dynamics_not_converged"})

#: Reasons a motion can be rejected, in the order they are checked.
REASONS: tuple[str, ...] = (
    "feasible",
    "solver_failed",
    "initial_state_unreachable",
    "dynamics_not_converged",
    "dynamics_infeasible",
    "kinematics_unreachable",
    "no_consensus",
    "torque_limit",
)


@dataclass(frozen=True)
class KinoDynamicSettings:
    """Settings and tolerances of the kino-dynamic optimiser.

    Attributes:
        centroidal: Centroidal SQP settings (friction, weights, trust region).
        kinematics: Whole-body kinematics settings.
        min_iterations: Dynamics/kinematics iterations at least (paper: 3).
        max_iterations: Iterations at most while consensus is not reached or a torque is
            over its limit. ``max_iterations``, ``consensus_slack`` and ``torque_slack`` are
            the *iteration budget*; labeler v8 raised it from 5 / 2 / 1.1 (v7) to 20 / 5 /
            10: on the v7 test sets 67 of the one-step foot's 394 ``torque_limit``,
            ``no_consensus`` and ``kinematics_unreachable`` rows then capture (and its one
            undecided row is decided), as do 30 of the first 40 same-side palm
            ``torque_limit`` and 13 of 40 ``no_consensus`` rows, passing every check; no
            label outside those rows changes, though 78 captures find an earlier touch-down
            (docs/benchmarks.md, "Labeler v8"). A dataset of a smaller budget is
            brought to a larger one by labelling only those rows again
            (:mod:`capgen.reuse`).
        consensus_slack: Past ``min_iterations``, iterate on only while every consensus error
            is within this many times its tolerance (far-apart ones never close the gap).
        qp_backend: ``piqp`` or ``proxsuite`` for the centroidal QPs.
        tol_initial_com: Largest CoM error of the fitted initial state [m].
        tol_initial_contact: Largest contact error of the fitted initial state [m, rad].
        tol_initial_momentum: Largest momentum error of ``v0``, mass-normalised [m/s, m^2/s].
        tol_contact: Largest drift of a held contact along the motion [m, rad].
        tol_touchdown: Largest error of the swing end-effector at touch-down [m, rad].
        tol_joint_limit: Largest joint-limit excursion [rad].
        tol_joint_velocity: Largest joint speed excess over its limit, as a fraction of the
            limit [-] (the knot QPs bound the speeds; this is their solver tolerance).
        tol_consensus_com: Largest CoM mismatch dynamics vs kinematics [m].
        tol_consensus_linear: Largest linear momentum mismatch / m [m/s].
        tol_consensus_angular: Largest angular momentum mismatch / m [m^2/s].
        check_torques: Whether the inverse-dynamics check runs (joint torques, and the
            floating-base wrench the forces leave unexplained).
        tol_base_wrench: Largest unexplained floating-base force or moment, as a fraction of
            the weight (N, and N m about the base) [-].
        torque_constraints: Whether, after the first pass, the dynamics carries the paper's
            torque limits linearised about the last whole-body motion.
        torque_row_threshold: Joints whose torque exceeds this fraction of the limit get a
            row (the others are far from binding) [-].
        torque_row_margin: The rows hold the linearised torque within this fraction of the
            limit [-]. The rows are linearised about the previous whole-body motion and the
            check runs on the next one, which moves the torque by a few per cent: with rows at
            100 % of the limit, motions the QP had pressed against it failed the check at
            1.00-1.02 of the limit (3 in 40 palm problems). The check itself stays at 100 %.
        torque_slack: Past ``min_iterations``, iterate on (up to ``max_iterations``) while
            the motion's largest joint torque is over its limit by at most this factor, even
            when dynamics and kinematics agree: the torque rows are linearised about the
            previous motion, and the next iterations' rows often bring it within the limit
            (the foot's ``torque_limit`` test rows were 1.13-2.07x over, 10 %-90 %, mostly
            at the shoulders' 22 N m roll joints).
        early_exit: Stop after the first dynamics pass when it cannot come to rest: later
            passes only change its cost (tracking), never its constraints.
    """

    centroidal: CentroidalSettings = field(default_factory=CentroidalSettings)
    kinematics: KinematicsSettings = field(default_factory=KinematicsSettings)
    min_iterations: int = 3
    max_iterations: int = 20
    consensus_slack: float = 5.0
    qp_backend: str = "piqp"
    tol_initial_com: float = 5e-3
    tol_initial_contact: float = 5e-3
    tol_initial_momentum: float = 1e-3
    tol_contact: float = 5e-3
    tol_touchdown: float = 1e-2
    tol_joint_limit: float = 1e-3
    tol_joint_velocity: float = 1e-3
    tol_consensus_com: float = 2e-2
    tol_consensus_linear: float = 5e-2
    tol_consensus_angular: float = 2e-2
    check_torques: bool = True
    tol_base_wrench: float = 0.1
    torque_constraints: bool = True
    torque_row_threshold: float = 0.8
    torque_row_margin: float = 0.95
    torque_slack: float = 10.0
    early_exit: bool = True

    def __post_init__(self) -> None:
        if self.qp_backend not in QP_BACKENDS:
            raise ValueError(
                f"qp_backend: {self.qp_backend!r} is not one of {QP_BACKENDS}; e.g. qp_backend=piqp"
            )


@dataclass(frozen=True)
class KinoDynamicResult:
    """Outcome of one optimisation; infeasibility is data, not an exception.

    Attributes:
        feasible: Every check passed.
        reason: First failed check (see ``REASONS``) or ``feasible``.
        iterations: Dynamics/kinematics iterations run.
        residuals: The numbers that decided, by name (a unit suffix where one applies, e.g.
            ``consensus_com_m``; ratios and mass-normalised errors as the settings define them).
        timings: Seconds per stage (``initial``, ``dynamics``, ``kinematics``, ``torques``).
        centroidal: Last centroidal trajectory, if any.
        whole_body: Last whole-body trajectory, if any.
        torques: Joint torques along the motion (N, nv - 6) [N m], if checked.
    """

    feasible: bool
    reason: str
    iterations: int
    residuals: dict[str, float]
    timings: dict[str, float]
    centroidal: CentroidalTrajectory | None = None
    whole_body: WholeBodyTrajectory | None = None
    torques: FloatArray | None = None


@dataclass
class _Run:
    """What one optimisation has gathered so far."""

    keep_trajectories: bool
    iterations: int = 0
    residuals: dict[str, float] = field(default_factory=dict)
    timings: dict[str, float] = field(
        default_factory=lambda: {"initial": 0.0, "dynamics": 0.0, "kinematics": 0.0, "torques": 0.0}
    )
    dyn: CentroidalSolution | None = None
    kin: WholeBodyTrajectory | None = None
    torques: FloatArray | None = None
    #: the torque maps of ``kin`` (the torque rows' linearisation, which the verdict reuses)
    kin_maps: list[TorqueMap] | None = None

    def result(self, feasible: bool, reason: str) -> KinoDynamicResult:
        keep = self.keep_trajectories
        return KinoDynamicResult(
            feasible,
            reason,
            self.iterations,
            self.residuals,
            self.timings,
            centroidal=self.dyn.trajectory if (keep and self.dyn is not None) else None,
            whole_body=self.kin if keep else None,
            torques=self.torques if keep else None,
        )

    def reject(self, reason: str) -> KinoDynamicResult:
        return self.result(False, reason)


#: Fits the optimiser keeps (least recently used dropped): a one-step label fits the same
#: initial state and the same static touch-down pose for each of its touch-down times.
FIT_CACHE_SIZE = 8


def _exact(values: object) -> tuple[str, tuple[int, ...], bytes]:
    """Key of an array's exact values (bytes, so that -0.0 and 0.0 or NaNs never mix)."""
    a = np.asarray(values, dtype=np.float64)
    return a.dtype.str, a.shape, a.tobytes()


def _state_key(state: CentroidalState) -> tuple[Hashable, ...]:
    return (_exact(state.com), _exact(state.linear_momentum), _exact(state.angular_momentum))


def _read_only(init: InitialState) -> InitialState:
    """``init`` with arrays that cannot be changed in place (it is shared from the cache)."""
    q, v = np.array(init.q), np.array(init.v)
    q.flags.writeable = False
    v.flags.writeable = False
    return InitialState(q, v, init.contact_error, init.com_error, init.momentum_error)


class KinoDynamicOptimizer:
    """Kino-dynamic optimiser of one robot; holds the QP workspace of its worker.

    Whole-body fits (initial state, static touch-down poses) are cached on their exact
    inputs (``FIT_CACHE_SIZE`` of them): a fit is a pure function of its inputs, so a cache hit
    returns what the fit would, and a result never depends on what ran before. The fitted
    arrays are read-only.
    """

    def __init__(self, robot: RobotModel, settings: KinoDynamicSettings | None = None) -> None:
        self.robot = robot
        self.settings = settings or KinoDynamicSettings()
        self.workspace = QPWorkspace(self.settings.qp_backend)
        self._fits: OrderedDict[Hashable, InitialState] = OrderedDict()

    def _cached_fit(self, key: Hashable, fit: Callable[[], InitialState]) -> InitialState:
        """``fit()``, or the result of an earlier call with the same ``key``."""
        init = self._fits.get(key)
        if init is None:
            init = _read_only(fit())
            self._fits[key] = init
            while len(self._fits) > FIT_CACHE_SIZE:
                self._fits.popitem(last=False)
        else:
            self._fits.move_to_end(key)
        return init

    def initial_state(self, schedule: ContactSchedule, state: CentroidalState) -> InitialState:
        """Fit ``(q0, v0)``: held contacts at ``t = 0`` on their poses, CoM and momenta matched,
        free end-effectors at their reference placement relative to the first held sole
        (arrays read-only)."""
        held = [c for c in schedule.contacts if c.is_active(0.0)]
        feet = [c for c in held if c.end_effector.endswith("foot")] or held
        free = [n for n in self.robot.end_effectors if n not in {c.end_effector for c in held}]
        key = (
            "initial",
            tuple((c.end_effector, _exact(c.pose)) for c in held),
            (feet[0].end_effector, _exact(feet[0].pose)),
            tuple(free),
            _state_key(state),
            self.settings.kinematics,
        )

        def fit() -> InitialState:
            return fit_initial_state(
                self.robot,
                {c.end_effector: c.placement for c in held},
                free_end_effector_targets(self.robot, feet[0], free),
                state,
                reference_configuration_on(self.robot, feet[0]),
                self.settings.kinematics,
            )

        return self._cached_fit(key, fit)

    def optimize(
        self,
        schedule: ContactSchedule,
        state: CentroidalState | None = None,
        q0: FloatArray | None = None,
        v0: FloatArray | None = None,
        keep_trajectories: bool = True,
    ) -> KinoDynamicResult:
        """Optimise a motion for ``schedule`` from a centroidal ``state`` or a whole-body
        ``(q0, v0)`` (angular momentum may be non-zero); see the module docstring."""
        s = self.settings
        run = _Run(keep_trajectories)
        t0 = time.perf_counter()
        state, init = self._start(schedule, state, q0, v0)
        run.timings["initial"] = time.perf_counter() - t0
        run.residuals.update(
            initial_com_m=init.com_error,
            initial_contact=init.contact_error,
            initial_momentum=init.momentum_error,
            # the pushed state's joint speeds over their limits: given, not chosen, so not a
            # check (the motion's own speeds from knot 1 on are: ``joint_velocity_ratio``)
            initial_velocity_ratio=float(np.max(np.abs(init.v[6:]) / self.robot.v_max)),
        )
        # every check reads "not within", so that a NaN fails it
        if not (
            init.com_error <= s.tol_initial_com
            and init.contact_error <= s.tol_initial_contact
            and init.momentum_error <= s.tol_initial_momentum
        ):
            return run.reject("initial_state_unreachable")
        swings = self._swing_paths(schedule, init, state)
        if swings is None:
            run.residuals["touchdown_error"] = np.inf
            return run.reject("kinematics_unreachable")
        early = self._iterate(schedule, state, init, swings, run)
        if early is not None:
            return run.reject(early)
        return self._verdict(schedule, run)

    def _start(
        self,
        schedule: ContactSchedule,
        state: CentroidalState | None,
        q0: FloatArray | None,
        v0: FloatArray | None,
    ) -> tuple[CentroidalState, InitialState]:
        """The centroidal state and the whole-body initial state of a run."""
        robot = self.robot
        if q0 is not None and v0 is not None:
            if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(v0))):
                raise ProblemError("q0", "q0 and v0 must be finite")
            pin.computeCentroidalMomentum(robot.model, robot.data, q0, v0)
            hg = robot.data.hg
            state = CentroidalState(
                np.array(robot.data.com[0]), np.array(hg.linear), np.array(hg.angular)
            )
            return state, _measured_initial_state(robot, schedule, q0, v0)
        if state is None:
            raise ValueError("optimize() needs a centroidal state or both q0 and v0")
        _check_finite(state)
        return state, self.initial_state(schedule, state)

    def _iterate(
        self,
        schedule: ContactSchedule,
        state: CentroidalState,
        init: InitialState,
        swings: dict[str, SwingPath],
        run: _Run,
    ) -> str | None:
        """Dynamics <-> kinematics iterations; the reason of an early rejection, else None
        (the last dynamics and kinematics are left in ``run``)."""
        s, robot = self.settings, self.robot
        limits = robot.config.limits
        bounds = (
            np.array(limits.angular_momentum_max),
            np.array(limits.com_lower_in_foot),
            np.array(limits.com_upper_in_foot),
        )
        builder = CentroidalQPBuilder(schedule, robot.mass, *bounds, s.centroidal)
        reference: CentroidalReference | None = None
        torque_rows: list[TorqueRows] = []
        worst_torque = 0.0
        for iteration in range(1, s.max_iterations + 1):
            run.iterations = iteration
            t1 = time.perf_counter()
            dyn = solve_centroidal(
                schedule, robot.mass, state, *bounds, s.centroidal, self.workspace,
                reference=reference,
                warm_start=run.dyn.trajectory if run.dyn is not None else None,
                builder=builder, torque_rows=torque_rows,
            )  # fmt: skip
            t2 = time.perf_counter()
            run.timings["dynamics"] += t2 - t1
            run.dyn = dyn
            _dynamics_residuals(run.residuals, dyn)
            if dyn.reason.startswith("qp_failed") or dyn.trajectory is None:
                return "solver_failed"  # a numerical failure decides nothing
            if not dyn.found:
                # No converged motion within the SQP iterations: if the last iterate is still
                # far from rest it is counted infeasible, else the run is undecided.
                far = _far_from_rest(dyn, s.centroidal)
                return "dynamics_infeasible" if far else "dynamics_not_converged"
            if not dyn.at_rest and s.early_exit:
                return "dynamics_infeasible"
            kin = track_centroidal(
                robot, schedule, dyn.trajectory, init, swings, s.kinematics,
                torque_margin=s.torque_row_margin if s.check_torques else None,
            )  # fmt: skip
            run.timings["kinematics"] += time.perf_counter() - t2
            run.kin, run.kin_maps = kin, None
            if kin.knot_failure is not None or not np.isfinite(kin.contact_error):
                run.residuals["contact_error"] = kin.contact_error
                run.residuals["knot_failure_drift"] = kin.knot_failure_drift
                # A failed knot QP rejects only when even the closest step within the joint
                # bounds misses its hard rows by more than the whole motion's contact
                # tolerance; a smaller (or unknown, NaN) miss decides nothing.
                if kin.knot_failure is not None and not kin.knot_failure_drift > s.tol_contact:
                    return "solver_failed"
                return "kinematics_unreachable"
            _consensus_residuals(run.residuals, dyn.trajectory, kin, robot.mass)
            reference = CentroidalReference(kin.com, kin.angular_momentum)
            if s.torque_constraints:
                run.kin_maps = torque_maps(robot, schedule, kin)
                torque_rows, worst_torque = _torque_rows(
                    robot,
                    run.kin_maps,
                    dyn.trajectory,
                    s.torque_row_threshold,
                    s.torque_row_margin,
                )
            # the torques of this (kinematics, forces) pair are the ones the verdict checks;
            # a near miss is linearisation error that the next iteration's rows can remove
            torque_near_miss = (
                s.torque_constraints and s.check_torques and 1.0 < worst_torque <= s.torque_slack
            )
            if iteration >= s.min_iterations and (
                (self._consensus(run.residuals) and not torque_near_miss)
                or not self._consensus(run.residuals, s.consensus_slack)
            ):
                break  # agreed, or too far apart for more iterations to close the gap
        return None

    def _verdict(self, schedule: ContactSchedule, run: _Run) -> KinoDynamicResult:
        """Every check on the last iteration, in the order of ``REASONS``."""
        s, robot = self.settings, self.robot
        dyn, kin = run.dyn, run.kin
        assert dyn is not None and kin is not None and dyn.trajectory is not None
        run.residuals.update(
            contact_error=kin.contact_error,
            touchdown_error=kin.touchdown_error,
            joint_limit_violation_rad=kin.joint_limit_violation,
            joint_velocity_ratio=kin.joint_velocity_ratio,
        )
        if not dyn.at_rest:
            return run.reject("dynamics_infeasible")
        if not (
            kin.contact_error <= s.tol_contact
            and kin.touchdown_error <= s.tol_touchdown
            and kin.joint_limit_violation <= s.tol_joint_limit
            and kin.joint_velocity_ratio <= 1.0 + s.tol_joint_velocity
        ):
            return run.reject("kinematics_unreachable")
        if not self._consensus(run.residuals):
            return run.reject("no_consensus")
        if s.check_torques:
            t3 = time.perf_counter()
            torques, base = joint_torques(robot, schedule, kin, dyn.trajectory, run.kin_maps)
            run.timings["torques"] = time.perf_counter() - t3
            ratio = float(np.max(np.abs(torques) / robot.tau_max[None, :]))
            run.residuals["torque_ratio"] = ratio
            base_residual = float(np.max(np.abs(base)))
            run.residuals["base_wrench_residual"] = base_residual
            run.torques = torques
            # the contact forces must move the floating base as the kinematics does
            if not base_residual <= s.tol_base_wrench * robot.mass * 9.81:
                return run.reject("no_consensus")
            if not ratio <= 1.0:
                return run.reject("torque_limit")
        return run.result(True, "feasible")

    def _consensus(self, residuals: dict[str, float], factor: float = 1.0) -> bool:
        """Dynamics and kinematics agree within ``factor`` times the tolerances."""
        s = self.settings
        return (
            residuals["consensus_com_m"] <= factor * s.tol_consensus_com
            and residuals["consensus_linear"] <= factor * s.tol_consensus_linear
            and residuals["consensus_angular"] <= factor * s.tol_consensus_angular
        )

    def _swing_paths(
        self, schedule: ContactSchedule, init: InitialState, state: CentroidalState
    ) -> dict[str, SwingPath] | None:
        """Paths of the end-effectors that make contact after ``t = 0``, or ``None`` when a
        contact pose cannot be reached even statically (then no motion can reach it)."""
        paths: dict[str, SwingPath] = {}
        robot = self.robot
        for c in schedule.contacts:
            if c.t_start <= 1e-9:
                continue
            contacts = [h for h in schedule.contacts if h.is_active(c.t_start)]
            key = (
                "static",
                tuple((h.end_effector, _exact(h.pose)) for h in contacts),
                _state_key(state),
                _exact(init.q),
                self.settings.kinematics,
            )

            def fit(contacts: list[ContactPhase] = contacts) -> InitialState:
                held = {h.end_effector: h.placement for h in contacts}
                return fit_initial_state(
                    robot, held, {}, state, init.q, self.settings.kinematics, com_weight=1e-2
                )

            static = self._cached_fit(key, fit)
            if not static.contact_error <= self.settings.tol_touchdown:
                return None
            is_foot = c.end_effector.endswith("foot")
            # Feet follow their Cartesian path alone; arms also follow the joint-space path to
            # the static solution (their Cartesian path to a wall crosses joint limits).
            chain_v, chain_q = ((), ()) if is_foot else kinematic_chain(robot, c.end_effector)
            clearance = robot.config.swing_clearance if is_foot else 0.0
            paths[c.end_effector] = SwingPath(
                c.end_effector,
                robot.frame_placement(init.q, c.end_effector),
                c.placement,
                c.t_start,
                clearance,
                init.q,
                static.q,
                chain_v,
                chain_q,
            )
        return paths


def _torque_rows(
    robot: RobotModel,
    maps: list[TorqueMap],
    dyn: CentroidalTrajectory,
    threshold: float,
    margin: float,
) -> tuple[list[TorqueRows], float]:
    """Linearised torque limits (the paper's) of the joints whose torque along the current
    motion (its torque ``maps``) exceeds ``threshold`` of its limit, knot by knot, held within
    ``margin`` of it; and the largest torque of the current motion over its limit [-]."""
    rows = []
    worst = 0.0
    for m in maps:
        ratio = np.abs(m.bias - m.G @ m.forces(dyn)) / robot.tau_max
        worst = max(worst, float(np.max(ratio)))
        selected = np.nonzero(ratio > threshold)[0]
        if selected.size:
            rows.append(
                TorqueRows(
                    m.knot,
                    m.blocks,
                    m.G[selected],
                    m.bias[selected],
                    margin * robot.tau_max[selected],
                )
            )
    return rows, worst


def _measured_initial_state(
    robot: RobotModel, schedule: ContactSchedule, q0: FloatArray, v0: FloatArray
) -> InitialState:
    """A given ``(q0, v0)`` with its errors measured like a fitted one: held contacts on their
    poses (6D error) and still (their spatial velocity, counted as momentum error)."""
    model, data = robot.model, robot.data
    pin.computeJointJacobians(model, data, q0)
    pin.updateFramePlacements(model, data)
    contact_error = 0.0
    motion_error = 0.0
    for contact in schedule.contacts:
        if not contact.is_active(0.0):
            continue
        fid = robot.end_effectors[contact.end_effector].frame_id
        error = pin.log6(data.oMf[fid].actInv(contact.placement)).vector
        contact_error = max(contact_error, float(np.max(np.abs(error))))
        J = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL)
        motion_error = max(motion_error, float(np.max(np.abs(J @ v0))))
    return InitialState(q0, v0, contact_error, 0.0, motion_error)


def _check_finite(state: CentroidalState) -> None:
    for name, value in (
        ("com_position", state.com),
        ("linear_momentum", state.linear_momentum),
        ("angular_momentum", state.angular_momentum),
    ):
        if not np.all(np.isfinite(value)):
            raise ProblemError(f"state.{name}", f"must be finite, got {value}")


def _far_from_rest(dyn: CentroidalSolution, settings: CentroidalSettings) -> bool:
    """Whether an unconverged SQP's last iterate misses rest by 10x the tolerance."""
    worst = max(dyn.terminal_slack, dyn.angular_momentum_excess, dyn.com_box_excess)
    return bool(worst > 10.0 * settings.terminal_tolerance)


def _dynamics_residuals(residuals: dict[str, float], dyn: CentroidalSolution) -> None:
    residuals["terminal_slack"] = dyn.terminal_slack
    residuals["angular_momentum_excess"] = dyn.angular_momentum_excess
    residuals["com_box_excess_m"] = dyn.com_box_excess
    residuals["torque_excess"] = dyn.torque_excess
    residuals["torque_residual"] = dyn.torque_residual
    residuals["qp_violation"] = dyn.qp_primal_residual
    residuals["sqp_iterations"] = float(dyn.iterations)


def _interval_means(values: FloatArray) -> FloatArray:
    """Row 0 as is, row ``i + 1`` the mean of knots ``i`` and ``i + 1``."""
    out = values.copy()
    out[1:] = 0.5 * (values[:-1] + values[1:])
    return out


def _consensus_residuals(
    residuals: dict[str, float], dyn: CentroidalTrajectory, kin: WholeBodyTrajectory, mass: float
) -> None:
    """CoM at the knots; momenta as interval means (see ``WholeBodyTrajectory``)."""
    residuals["consensus_com_m"] = float(np.max(np.abs(dyn.com - kin.com)))
    residuals["consensus_linear"] = float(
        np.max(np.abs(_interval_means(dyn.linear_momentum) - kin.linear_momentum)) / mass
    )
    residuals["consensus_angular"] = float(
        np.max(np.abs(_interval_means(dyn.angular_momentum) - kin.angular_momentum)) / mass
    )
