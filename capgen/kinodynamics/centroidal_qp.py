"""Solve the centroidal dynamics by SQP over sparse QPs, re-linearising the torque."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import piqp
import proxsuite
import scipy.sparse as sp

from capgen.geometry import FloatArray
from capgen.kinodynamics.centroidal_problem import (
    GRAVITY,
    N_TERMINAL,
    CentroidalQP,
    CentroidalQPBuilder,
    CentroidalReference,
    CentroidalSettings,
    Linearization,
    TorqueRows,
    corner_positions,
)
from capgen.kinodynamics.centroidal_state import CentroidalState, CentroidalTrajectory
from capgen.kinodynamics.contacts import ContactSchedule

_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED


@dataclass(frozen=True)
class CentroidalSolution:
    """Outcome of the centroidal SQP; ``found`` is data, not an exception.

    Attributes:
        found: Every QP solved to tolerance and the SQP converged (exact dynamics hold).
        at_rest: The terminal slack is within tolerance: ``l(T) = k(T) = 0`` with zero rates.
        reason: ``converged``, ``qp_failed:<status>`` or ``sqp_not_converged``.
        trajectory: Knot trajectory of the last iterate (``None`` if no QP was solved).
        terminal_slack: Largest terminal slack, mass-normalised (m/s, m^2/s, m/s^2, m^2/s^2).
        angular_momentum_excess: Largest excess of ``|k|`` over its bound / m [m^2/s].
        com_box_excess: Largest excess of the CoM over its box above the soles [m].
        torque_excess: Largest excess of a linearised joint torque over its row's bound
            (``TorqueRows.tau_max``: the optimiser's ``torque_row_margin`` of the limit), as a
            fraction of that bound (0 without torque rows).
        torque_residual: Largest error of the exact bilinear angular-momentum dynamics
            ``|k_{i+1} - k_i - dt sum (p - r_i) x f|`` / (m dt) [m^2/s^2].
        qp_primal_residual: Largest QP constraint violation recomputed here (mass-normalised).
        iterations: SQP iterations (not counting the torque-free first pass).
        build_time: Seconds spent building QPs.
        solve_time: Seconds spent inside ProxSuite.
    """

    found: bool
    at_rest: bool
    reason: str
    trajectory: CentroidalTrajectory | None
    terminal_slack: float
    angular_momentum_excess: float
    com_box_excess: float
    torque_excess: float
    torque_residual: float
    qp_primal_residual: float
    iterations: int
    build_time: float
    solve_time: float


#: QP backends the workspace can use. ``piqp`` (proximal interior point) is the default: on
#: these problems it is 5 to 25 times faster than ProxSuite's sparse backend and as accurate
#: (see docs/benchmarks.md); ``proxsuite`` stays selectable as the cross-check.
QP_BACKENDS: tuple[str, ...] = ("piqp", "proxsuite")


class QPWorkspace:
    """QP solver state of one worker: backend choice, tolerances, reusable settings.

    Attributes:
        backend: ``piqp`` or ``proxsuite``.
        eps_abs: Absolute tolerance on primal and dual residuals (mass-normalised units).
    """

    def __init__(self, backend: str = "piqp", eps_abs: float = 1e-6) -> None:
        if backend not in QP_BACKENDS:
            raise ValueError(f"qp backend '{backend}' is not one of {QP_BACKENDS}")
        self.backend = backend
        self.eps_abs = eps_abs

    def solve(self, qp: CentroidalQP) -> tuple[FloatArray, str]:
        """Solve ``qp``; returns ``(z, status)`` with status ``solved`` or the solver's name
        (``non_finite`` when a solver called a solution with NaN or inf entries solved).

        With PIQP, a QP it cannot finish (about 1 in 100 on one-step problems) is handed to
        ProxSuite before it counts as a failure: a failure labels nothing.
        """
        attempts = (
            (self._solve_piqp, self._solve_proxsuite)
            if self.backend == "piqp"
            else (self._solve_proxsuite,)
        )
        z, status = np.zeros(qp.H.shape[0]), "not_run"
        for attempt in attempts:
            z, status = attempt(qp)
            if status == "solved" and not np.all(np.isfinite(z)):
                status = "non_finite"
            if status == "solved":
                return z, status
        return z, status

    def _solve_piqp(self, qp: CentroidalQP) -> tuple[FloatArray, str]:
        lower = np.where(qp.lower <= -1e19, -np.inf, qp.lower)
        upper = np.where(qp.upper >= 1e19, np.inf, qp.upper)
        # On the knot-ordered variables: first the plain sparse LDLT, the fastest when it
        # converges (~23 iterations; it stalls on about 1 QP in 25), then PIQP's multistage
        # KKT solver, which solved all 212 QPs of two samples of one-step problems in <= 37
        # iterations; the condensed KKT in the natural order and ProxSuite (~1 s) come after.
        order = qp.layout.stage_order
        inverse = qp.layout.stage_order_inverse
        H = _permuted_csc(qp.H, order, inverse)
        g, A, C = qp.g[order], _permuted_csc(qp.A, order), _permuted_csc(qp.C, order)
        status = "not_run"
        for kkt, max_iter in (
            (piqp.KKTSolver.sparse_ldlt, 50),
            (piqp.KKTSolver.sparse_multistage, 200),
        ):
            x, status = self._piqp_once(H, g, A, qp.b, C, lower, upper, kkt, max_iter)
            if status == "solved" and not np.all(np.isfinite(x)):
                status = "non_finite"  # try the next KKT solver before ProxSuite
            if status == "solved":
                z = np.empty_like(x)
                z[order] = x
                return z, status
        return self._piqp_once(
            qp.H, qp.g, qp.A, qp.b, qp.C, lower, upper, piqp.KKTSolver.sparse_ldlt_cond, 1000
        )

    def _piqp_once(
        self,
        H: sp.csc_matrix,
        g: FloatArray,
        A: sp.csc_matrix,
        b: FloatArray,
        C: sp.csc_matrix,
        lower: FloatArray,
        upper: FloatArray,
        kkt: piqp.KKTSolver,
        max_iter: int,
    ) -> tuple[FloatArray, str]:
        solver = piqp.SparseSolver()
        solver.settings.eps_abs = self.eps_abs
        solver.settings.eps_rel = 1e-9
        solver.settings.max_iter = max_iter
        solver.settings.verbose = False
        solver.settings.kkt_solver = kkt
        solver.setup(sp.csc_matrix(H), g, sp.csc_matrix(A), b, sp.csc_matrix(C), lower, upper)
        result = solver.solve()
        x = np.array(solver.result.x)
        return x, ("solved" if result == piqp.PIQP_SOLVED else str(result.name))

    def _solve_proxsuite(self, qp: CentroidalQP) -> tuple[FloatArray, str]:
        solver = proxsuite.proxqp.sparse.QP(qp.H.shape[0], qp.A.shape[0], qp.C.shape[0])
        settings = solver.settings
        settings.eps_abs = self.eps_abs
        settings.eps_rel = 0.0
        # ProxSuite's default 1e-4 certificate declared feasible SQP steps infeasible here, and
        # warm starts from the previous SQP iterate made it 10x slower, so neither is used.
        settings.eps_primal_inf = 1e-9
        settings.eps_dual_inf = 1e-9
        settings.max_iter = 4000
        settings.verbose = False
        solver.init(qp.H, qp.g, qp.A, qp.b, qp.C, qp.lower, qp.upper)
        solver.solve()
        status = solver.results.info.status
        x = np.array(solver.results.x)
        return x, ("solved" if status == _SOLVED else str(status.name))


def _permuted_csc(
    M: sp.csc_matrix,
    order: npt.NDArray[np.int_],
    inverse: npt.NDArray[np.int_] | None = None,
) -> sp.csc_matrix:
    """``M[:, order]``, or ``M[order][:, order]`` given ``inverse`` (``inverse[order] =
    arange``), as the same canonical CSC arrays that SciPy's fancy indexing gives (columns
    gathered, row indices sorted within each column) without its overhead."""
    if not M.has_canonical_format:  # duplicates or unsorted rows: SciPy's own result
        return M[order][:, order] if inverse is not None else M[:, order]
    start = M.indptr[order]
    counts = M.indptr[1:][order] - start
    indptr = np.zeros(len(order) + 1, dtype=M.indptr.dtype)
    np.cumsum(counts, out=indptr[1:])
    # position in M of every entry of the permuted matrix, column after column
    source = np.arange(int(indptr[-1])) + np.repeat(start - indptr[:-1], counts)
    rows = M.indices[source]
    if inverse is not None:
        rows = inverse[rows]
        column = np.repeat(np.arange(len(order), dtype=np.int64), counts)
        sorted_ = np.argsort(column * M.shape[0] + rows)  # keys are unique: any sort
        source, rows = source[sorted_], rows[sorted_]
    permuted = sp.csc_matrix(
        (M.data[source], rows.astype(M.indices.dtype, copy=False), indptr),
        shape=(M.shape[0], len(order)),
    )
    permuted.has_canonical_format = True
    return permuted


def _violation(qp: CentroidalQP, z: FloatArray) -> float:
    """Largest violation of the QP's equality and inequality rows (mass-normalised)."""
    cz = qp.C @ z
    worst = max(
        np.max(np.abs(qp.A @ z - qp.b), initial=0.0),
        np.max(qp.lower - cz, initial=0.0),
        np.max(cz - qp.upper, initial=0.0),
    )
    return float(worst) if np.all(np.isfinite(z)) else np.inf


def _trajectory(
    schedule: ContactSchedule, qp: CentroidalQP, z: FloatArray, mass: float
) -> tuple[CentroidalTrajectory, FloatArray, FloatArray]:
    """Knot trajectory of a QP solution, the mass-normalised forces (N+1, n_c, 4, 3) and the
    exact torques per unit mass (N+1, 3)."""
    lay = qp.layout
    corners = corner_positions(schedule)
    forces = np.zeros((lay.n_knots, len(schedule.contacts), 4, 3))
    knots, contacts = lay.block_indices
    forces[knots, contacts] = z[lay.force_offset : lay.slack_offset].reshape(-1, 4, 3)
    states = z[: lay.force_offset].reshape(lay.n_knots, 9)
    traj = CentroidalTrajectory(
        times=schedule.times,
        com=states[:, 0:3].copy(),
        linear_momentum=mass * states[:, 3:6],
        angular_momentum=mass * states[:, 6:9],
        forces=mass * forces,
        corners=corners,
        mass=mass,
    )
    return traj, forces, traj.interval_torques() / mass


def solve_centroidal(
    schedule: ContactSchedule,
    mass: float,
    initial: CentroidalState,
    angular_momentum_max: FloatArray,
    com_lower_in_foot: FloatArray,
    com_upper_in_foot: FloatArray,
    settings: CentroidalSettings,
    workspace: QPWorkspace,
    reference: CentroidalReference | None = None,
    warm_start: CentroidalTrajectory | None = None,
    builder: CentroidalQPBuilder | None = None,
    torque_rows: Sequence[TorqueRows] = (),
) -> CentroidalSolution:
    """Optimise the centroidal motion of a schedule from an initial state.

    A torque-free pass (or ``warm_start``) gives the first linearisation point; then each SQP
    iteration linearises the bilinear torque about the last iterate inside the CoM trust region
    until the CoM step and the exact torque residual are below tolerance. Pass the ``builder``
    of this schedule to reuse its constant part across calls (consensus iterations).
    """
    build_time = solve_time = 0.0
    t_build = time.perf_counter()
    if builder is None:
        builder = CentroidalQPBuilder(
            schedule, mass, angular_momentum_max, com_lower_in_foot, com_upper_in_foot, settings
        )
    build_time += time.perf_counter() - t_build
    state0 = (initial.com, initial.linear_momentum, initial.angular_momentum)
    lin: Linearization | None = None
    if warm_start is not None:
        lin = _linearization_of(warm_start, mass)
    else:
        t0 = time.perf_counter()
        qp0 = builder.build(*state0, linearization=None, reference=reference)
        t1 = time.perf_counter()
        z, status = workspace.solve(qp0)
        solve_time += time.perf_counter() - t1
        build_time += t1 - t0
        if status != "solved":
            return CentroidalSolution(
                False,
                False,
                f"qp_failed:{status}",
                None,
                np.inf,
                np.inf,
                np.inf,
                np.inf,
                np.inf,
                np.inf,
                0,
                build_time,
                solve_time,
            )
        traj0, forces0, _ = _trajectory(schedule, qp0, z, mass)
        lin = Linearization(
            com=traj0.com, linear_momentum=traj0.linear_momentum / mass, forces=forces0
        )
    traj: CentroidalTrajectory | None = None
    converged = False
    iterations = 0
    slack = k_excess = com_excess = torque_excess = residual = violation = np.inf
    status = "not_run"
    for iteration in range(1, settings.max_iterations + 1):
        iterations = iteration
        t0 = time.perf_counter()
        qp = builder.build(*state0, linearization=lin, reference=reference, torque_rows=torque_rows)
        t1 = time.perf_counter()
        z, status = workspace.solve(qp)
        solve_time += time.perf_counter() - t1
        build_time += t1 - t0
        if status != "solved":
            break
        traj, forces, tau_exact = _trajectory(schedule, qp, z, mass)
        nf = qp.layout.slack_offset
        violation = _violation(qp, z)
        slack = float(np.max(z[nf : nf + N_TERMINAL]))
        n_bound = qp.layout.n_knots - 1
        k_excess = float(np.max(z[nf + N_TERMINAL : nf + N_TERMINAL + n_bound]))
        com_excess = float(np.max(z[nf + N_TERMINAL + n_bound : nf + N_TERMINAL + 2 * n_bound]))
        torque_excess = float(np.max(z[nf + N_TERMINAL + 2 * n_bound :]))
        residual = _torque_residual(traj, tau_exact, mass)
        step = float(np.max(np.abs(traj.com - lin.com)))
        lin = Linearization(
            com=traj.com, linear_momentum=traj.linear_momentum / mass, forces=forces
        )
        exact = residual < settings.torque_residual_tolerance and violation < 1e-4
        # Converged: the step vanished. Also done: an iterate that obeys the exact dynamics and
        # comes to rest within every bound is a capture whatever the next step would improve
        # (the label needs feasibility; only a claim of infeasibility needs convergence).
        feasible_now = exact and max(slack, k_excess, com_excess) <= settings.terminal_tolerance
        if exact and (step < settings.step_tolerance or feasible_now):
            converged = True
            break
    if status != "solved":
        reason = f"qp_failed:{status}"
    else:
        reason = "converged" if converged else "sqp_not_converged"
    found = converged and violation < 1e-4
    tol = settings.terminal_tolerance
    at_rest = found and _terminal_error(traj, mass) <= tol and k_excess <= tol and com_excess <= tol
    return CentroidalSolution(
        found,
        at_rest,
        reason,
        traj,
        slack,
        k_excess,
        com_excess,
        torque_excess,
        residual,
        violation,
        iterations,
        build_time,
        solve_time,
    )


def _torque_residual(traj: CentroidalTrajectory, tau_exact: FloatArray, mass: float) -> float:
    dk = np.diff(traj.angular_momentum, axis=0) / (mass * traj.dt)
    return float(np.max(np.abs(dk - tau_exact[:-1])))


def _terminal_error(traj: CentroidalTrajectory | None, mass: float) -> float:
    """Largest terminal quantity recomputed from the exact dynamics, mass-normalised."""
    if traj is None:
        return np.inf
    f_sum = traj.forces[-1].sum(axis=(0, 1)) / mass
    tau = traj.interval_torques()[-1] / mass
    parts = np.concatenate(
        [
            np.abs(traj.linear_momentum[-1]) / mass,
            np.abs(traj.angular_momentum[-1]) / mass,
            np.abs(f_sum + GRAVITY),
            np.abs(tau),
        ]
    )
    # np.max propagates a NaN (Python's max() would drop it): a NaN is never "at rest"
    worst = float(np.max(parts))
    return worst if np.isfinite(worst) else np.inf


def _linearization_of(traj: CentroidalTrajectory, mass: float) -> Linearization:
    return Linearization(
        com=traj.com, linear_momentum=traj.linear_momentum / mass, forces=traj.forces / mass
    )


__all__ = ["N_TERMINAL", "CentroidalSolution", "QPWorkspace", "solve_centroidal"]
