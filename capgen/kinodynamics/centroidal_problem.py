"""Build the centroidal dynamics QP of one SQP iteration (no solving here).

Decision variables, all mass-normalised: per knot ``i = 0..N`` the CoM ``r_i`` [m], ``l_i / m``
[m/s] and ``k_i / m`` [m^2/s]; the corner forces ``f / m`` [m/s^2] of every active contact at
every knot; then ``N_SLACK`` slacks. Dynamics (semi-implicit Euler) are equality rows:

    l_{i+1} = l_i + dt (m g + F_i),   r_{i+1} = r_i + dt l_{i+1} / m,
    k_{i+1} = k_i + dt sum_c (p_c - r_i) x f_c,

where the bilinear torque is linearised to first order in both ``r`` and ``f`` about the
previous iterate ``(r_bar, f_bar)``: ``(p - r) x f ~ (p - r_bar) x f + F_bar x (r - r_bar)``
(summed over corners), inside a trust region ``|r - r_bar|_inf <= delta``. Terminal
``l_N = k_N = 0`` and their rates are L1-elastic rows: slacks ``s >= |e|`` priced by ``rho``,
so that a trust region cannot make a capturable problem infeasible; the converged slack decides
the label. Every row touches one or two knots, so the KKT system is banded and ProxSuite's
sparse backend solves it in time linear in the horizon.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from capgen.geometry import FloatArray, skew, yaw_frame
from capgen.kinodynamics.contacts import ContactSchedule
from capgen.kinodynamics.friction import inscribed_pyramid_faces

GRAVITY: FloatArray = np.array([0.0, 0.0, -9.81])
#: Number of elastic terminal quantities: l_N, k_N, dl_N, dk_N (3 each).
N_TERMINAL = 12
# Slacks: the 12 terminal ones, then per knot 1..N one (L-inf) for the angular momentum bounds
# and one for the CoM box, so that every QP of the SQP stays feasible; all must vanish for a
# capture. Per-knot slacks keep the KKT system banded (one slack shared by every knot fills it).
_INF = 1e20


@dataclass(frozen=True)
class CentroidalSettings:
    """Settings of the centroidal optimisation (weights in mass-normalised units).

    Attributes:
        mu: Friction coefficient [-].
        n_faces: Faces of each inscribed friction pyramid (>= 8 keeps 0.92 mu).
        trust_region: Half width of the CoM trust region [m].
        max_iterations: SQP iterations at most.
        step_tolerance: SQP stops when the CoM moves less than this [m] ...
        torque_residual_tolerance: ... and the exact bilinear torque residual is below this
            [m^2/s^2] (angular momentum rate per unit mass).
        w_linear_momentum: Cost on |l/m|^2 [1/(m/s)^2] per knot.
        w_linear_momentum_rate: Cost on |dl/m|^2 [1/(m/s^2)^2].
        w_angular_momentum: Cost on |k/m|^2 [1/(m^2/s)^2].
        w_angular_momentum_rate: Cost on |dk/m|^2 [1/(m^2/s^2)^2].
        w_force: Cost on each |f/m|^2 corner force [1/(m/s^2)^2].
        w_track_com: Consensus cost on |r - r_kin|^2 [1/m^2].
        w_track_angular_momentum: Consensus cost on |(k - k_kin)/m|^2.
        terminal_penalty: Price of one unit of terminal slack (L1, mass-normalised).
        terminal_tolerance: Largest terminal slack still counted as "at rest".
        qp_eps_abs: Absolute tolerance of the QP solver.
    """

    mu: float = 0.5
    n_faces: int = 8
    trust_region: float = 0.05
    max_iterations: int = 10
    step_tolerance: float = 1e-3
    torque_residual_tolerance: float = 1e-3
    w_linear_momentum: float = 1.0
    w_linear_momentum_rate: float = 0.01
    w_angular_momentum: float = 1.0
    w_angular_momentum_rate: float = 0.01
    w_force: float = 1e-3
    w_track_com: float = 100.0
    w_track_angular_momentum: float = 100.0
    terminal_penalty: float = 1e3
    terminal_tolerance: float = 1e-3
    qp_eps_abs: float = 1e-7


@dataclass(frozen=True)
class Linearization:
    """Point ``(r_bar, f_bar)`` about which the torque is linearised (mass-normalised forces)."""

    com: FloatArray  # (N+1, 3) [m]
    forces: FloatArray  # (N+1, n_contacts, 4, 3) [m/s^2], zero where inactive


@dataclass(frozen=True)
class CentroidalReference:
    """Kinematic CoM and angular momentum the dynamics is pulled toward (consensus)."""

    com: FloatArray  # (N+1, 3) [m]
    angular_momentum: FloatArray  # (N+1, 3) [kg m^2/s]


@dataclass(frozen=True)
class VariableLayout:
    """Where every quantity sits in the decision vector.

    Attributes:
        n_knots: ``N + 1``.
        blocks: ``(knot, contact)`` of each force block (4 corners x 3), in order.
        force_offset: Index of the first force variable (after the 9 state variables a knot).
        slack_offset: Index of the first slack: 12 terminal ones, then ``N`` for the angular
            momentum bound and ``N`` for the CoM box (knots 1..N).
        n: Total number of variables.
    """

    n_knots: int
    blocks: tuple[tuple[int, int], ...]
    force_offset: int
    slack_offset: int
    n: int

    @classmethod
    def of(cls, schedule: ContactSchedule) -> VariableLayout:
        """Layout of a schedule: every active contact at every knot ``0..N``."""
        n_knots = schedule.n_intervals + 1
        blocks = tuple((i, j) for i in range(n_knots) for j in schedule.active_contacts(i))
        force_offset = 9 * n_knots
        slack_offset = force_offset + 12 * len(blocks)
        n = slack_offset + N_TERMINAL + 2 * (n_knots - 1)
        return cls(n_knots, blocks, force_offset, slack_offset, n)

    @property
    def n_slack(self) -> int:
        """Number of slacks."""
        return self.n - self.slack_offset

    def slack_angular_momentum(self, i: int) -> int:
        """Index of the angular momentum bound slack of knot ``i >= 1``."""
        return self.slack_offset + N_TERMINAL + (i - 1)

    def slack_com_box(self, i: int) -> int:
        """Index of the CoM box slack of knot ``i >= 1``."""
        return self.slack_offset + N_TERMINAL + (self.n_knots - 1) + (i - 1)

    def com(self, i: int) -> int:
        """Index of ``r_i``."""
        return 9 * i

    def lin(self, i: int) -> int:
        """Index of ``l_i / m``."""
        return 9 * i + 3

    def ang(self, i: int) -> int:
        """Index of ``k_i / m``."""
        return 9 * i + 6

    def force(self, b: int) -> int:
        """Index of the first corner force of block ``b``."""
        return self.force_offset + 12 * b


@dataclass(frozen=True)
class CentroidalQP:
    """``min 1/2 z'Hz + g'z  s.t.  A z = b,  l <= C z <= u`` (sparse CSC matrices)."""

    H: sp.csc_matrix
    g: FloatArray
    A: sp.csc_matrix
    b: FloatArray
    C: sp.csc_matrix
    lower: FloatArray
    upper: FloatArray
    layout: VariableLayout


def corner_positions(schedule: ContactSchedule) -> FloatArray:
    """(n_contacts, 4, 3) corner positions of every contact of a schedule [m]."""
    return np.stack([c.corners_in_world() for c in schedule.contacts])


class _Rows:
    """Accumulates sparse rows as COO triplets with their bounds."""

    def __init__(self) -> None:
        self.rows: list[FloatArray] = []
        self.cols: list[FloatArray] = []
        self.vals: list[FloatArray] = []
        self.lower: list[FloatArray] = []
        self.upper: list[FloatArray] = []
        self.count = 0

    def add(self, block: FloatArray, cols: FloatArray | range, lower: FloatArray,
            upper: FloatArray) -> None:
        """Append ``lower <= block @ z[cols] <= upper``."""
        block = np.atleast_2d(block)
        r, c = np.nonzero(block)
        self.rows.append(r + self.count)
        self.cols.append(np.asarray(cols)[c])
        self.vals.append(block[r, c])
        self.lower.append(np.broadcast_to(lower, block.shape[0]))
        self.upper.append(np.broadcast_to(upper, block.shape[0]))
        self.count += block.shape[0]

    def matrix(self, n: int) -> tuple[sp.csc_matrix, FloatArray, FloatArray]:
        m = sp.csc_matrix(
            (np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
            shape=(self.count, n),
        )
        return m, np.concatenate(self.lower), np.concatenate(self.upper)


def _span(start: int, size: int) -> range:
    return range(start, start + size)


def build_centroidal_qp(
    schedule: ContactSchedule,
    mass: float,
    initial_com: FloatArray,
    initial_linear_momentum: FloatArray,
    initial_angular_momentum: FloatArray,
    angular_momentum_max: FloatArray,
    com_lower_in_foot: FloatArray,
    com_upper_in_foot: FloatArray,
    settings: CentroidalSettings,
    linearization: Linearization | None = None,
    reference: CentroidalReference | None = None,
) -> CentroidalQP:
    """Assemble the QP of one SQP iteration (see the module docstring for the model).

    Args:
        schedule: Contacts and knots.
        mass: Robot mass [kg].
        initial_com, initial_linear_momentum, initial_angular_momentum: State at knot 0
            (m, kg m/s, kg m^2/s).
        angular_momentum_max: Bound on each component of ``k`` [kg m^2/s].
        com_lower_in_foot, com_upper_in_foot: CoM box relative to each active sole, in the
            sole's gravity-aligned heading frame [m].
        settings: Weights and tolerances.
        linearization: Previous iterate; ``None`` for the torque-free first pass (no torque
            rows' force terms, no trust region).
        reference: Kinematic trajectory to track (consensus iterations), or ``None``.
    """
    lay = VariableLayout.of(schedule)
    corners = corner_positions(schedule)
    H, g = _cost(schedule, lay, corners, mass, settings, linearization, reference)
    A, b = _dynamics_rows(schedule, lay, corners, mass, initial_com, initial_linear_momentum,
                          initial_angular_momentum, linearization)
    ineq = _Rows()
    _friction_rows(ineq, schedule, lay, settings)
    _state_rows(ineq, schedule, lay, mass, angular_momentum_max, com_lower_in_foot,
                com_upper_in_foot, settings, linearization)
    _terminal_rows(ineq, schedule, lay, corners, linearization)
    C, lower, upper = ineq.matrix(lay.n)
    return CentroidalQP(H, g, A, b, C, lower, upper, lay)


def _torque_terms(schedule: ContactSchedule, lay: VariableLayout, corners: FloatArray,
                  knot: int, linearization: Linearization | None
                  ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Linearised ``dk_i / m = Bf @ f_i + Br @ r_i + c``: returns (Bf, Br, c) with the columns
    of ``Bf`` in the order of ``_knot_force_cols``."""
    active = schedule.active_contacts(knot)
    if linearization is None:
        return np.zeros((3, 12 * len(active))), np.zeros((3, 3)), np.zeros(3)
    r_bar = linearization.com[knot]
    f_sum = linearization.forces[knot].sum(axis=(0, 1))
    Bf = np.hstack([skew(corners[j, c] - r_bar) for j in active for c in range(4)])
    Br = skew(f_sum)
    return Bf, Br, -Br @ r_bar


def _knot_force_cols(lay: VariableLayout, knot: int) -> list[int]:
    cols: list[int] = []
    for b, (i, _) in enumerate(lay.blocks):
        if i == knot:
            cols.extend(_span(lay.force(b), 12))
    return cols


def _cost(schedule: ContactSchedule, lay: VariableLayout, corners: FloatArray, mass: float,
          settings: CentroidalSettings, linearization: Linearization | None,
          reference: CentroidalReference | None) -> tuple[sp.csc_matrix, FloatArray]:
    """Block-diagonal cost: momenta and their rates, forces, consensus tracking, slacks."""
    blocks: list[tuple[list[int], FloatArray, FloatArray]] = []  # (cols, Q, q): 1/2 z'Qz + q'z
    eye3 = np.eye(3)
    for i in range(lay.n_knots):
        fcols = _knot_force_cols(lay, i)
        nfc = len(fcols)
        sum_f = np.tile(eye3, nfc // 12 * 4)  # (3, nfc): sum of the knot's corner forces
        Bf, Br, c = _torque_terms(schedule, lay, corners, i, linearization)
        cols = list(_span(lay.com(i), 9)) + fcols
        Q = np.zeros((9 + nfc, 9 + nfc))
        q = np.zeros(9 + nfc)
        Q[3:6, 3:6] += 2 * settings.w_linear_momentum * eye3
        Q[6:9, 6:9] += 2 * settings.w_angular_momentum * eye3
        Q[9:, 9:] += 2 * settings.w_force * np.eye(nfc)
        # |g + F_i|^2
        Q[9:, 9:] += 2 * settings.w_linear_momentum_rate * sum_f.T @ sum_f
        q[9:] += 2 * settings.w_linear_momentum_rate * sum_f.T @ GRAVITY
        # |Bf f + Br r + c|^2
        J = np.zeros((3, 9 + nfc))
        J[:, 0:3] = Br
        J[:, 9:] = Bf
        Q += 2 * settings.w_angular_momentum_rate * J.T @ J
        q += 2 * settings.w_angular_momentum_rate * J.T @ c
        if reference is not None:
            Q[0:3, 0:3] += 2 * settings.w_track_com * eye3
            q[0:3] -= 2 * settings.w_track_com * reference.com[i]
            Q[6:9, 6:9] += 2 * settings.w_track_angular_momentum * eye3
            q[6:9] -= 2 * settings.w_track_angular_momentum * reference.angular_momentum[i] / mass
        blocks.append((cols, Q, q))
    rows, cols_, vals = [], [], []
    g = np.zeros(lay.n)
    for cols, Q, q in blocks:
        idx = np.asarray(cols)
        rr, cc = np.meshgrid(idx, idx, indexing="ij")
        rows.append(rr.ravel())
        cols_.append(cc.ravel())
        vals.append(Q.ravel())
        g[idx] += q
    slack = np.arange(lay.slack_offset, lay.n)
    rows.append(slack)
    cols_.append(slack)
    vals.append(np.full(lay.n_slack, 1e-6))
    g[slack] += settings.terminal_penalty
    H = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols_))),
                      shape=(lay.n, lay.n))
    return H, g


def _dynamics_rows(schedule: ContactSchedule, lay: VariableLayout, corners: FloatArray,
                   mass: float, com0: FloatArray, lin0: FloatArray, ang0: FloatArray,
                   linearization: Linearization | None) -> tuple[sp.csc_matrix, FloatArray]:
    """Initial state and the (linearised) centroidal dynamics as equality rows."""
    eq = _Rows()
    eye3 = np.eye(3)
    dt = schedule.dt
    eq.add(np.eye(9), _span(lay.com(0), 9), np.concatenate(
        [com0, np.asarray(lin0) / mass, np.asarray(ang0) / mass]), 0.0)
    for i in range(lay.n_knots - 1):
        fcols = _knot_force_cols(lay, i)
        nfc = len(fcols)
        sum_f = np.tile(eye3, nfc // 12 * 4)
        # l_{i+1} - l_i - dt F_i = dt g
        eq.add(np.hstack([eye3, -eye3, -dt * sum_f]),
               list(_span(lay.lin(i + 1), 3)) + list(_span(lay.lin(i), 3)) + fcols,
               dt * GRAVITY, 0.0)
        # r_{i+1} - r_i - dt l_{i+1} = 0
        eq.add(np.hstack([eye3, -eye3, -dt * eye3]),
               list(_span(lay.com(i + 1), 3)) + list(_span(lay.com(i), 3))
               + list(_span(lay.lin(i + 1), 3)), np.zeros(3), 0.0)
        # k_{i+1} - k_i - dt (Bf f_i + Br r_i) = dt c
        Bf, Br, c = _torque_terms(schedule, lay, corners, i, linearization)
        eq.add(np.hstack([eye3, -eye3, -dt * Br, -dt * Bf]),
               list(_span(lay.ang(i + 1), 3)) + list(_span(lay.ang(i), 3))
               + list(_span(lay.com(i), 3)) + fcols, dt * c, 0.0)
    A, b, _ = eq.matrix(lay.n)
    return A, b


def _friction_rows(rows: _Rows, schedule: ContactSchedule, lay: VariableLayout,
                   settings: CentroidalSettings) -> None:
    faces = [np.kron(np.eye(4), inscribed_pyramid_faces(c.placement.rotation, settings.mu,
                                                         settings.n_faces))
             for c in schedule.contacts]
    for b, (_, j) in enumerate(lay.blocks):
        rows.add(faces[j], _span(lay.force(b), 12), -_INF, 0.0)


def _state_rows(rows: _Rows, schedule: ContactSchedule, lay: VariableLayout, mass: float,
                angular_momentum_max: FloatArray, com_lower: FloatArray, com_upper: FloatArray,
                settings: CentroidalSettings, linearization: Linearization | None) -> None:
    """Trust region on the CoM (hard), CoM box above active soles and ``|k|`` bound (elastic).

    The trust region is always feasible with the other rows elastic: the previous iterate's
    forces reproduce ``r_bar`` exactly.
    """
    k_max = np.asarray(angular_momentum_max, float) / mass
    lower, upper = np.asarray(com_lower, float), np.asarray(com_upper, float)
    one = np.ones((3, 1))
    for i in range(1, lay.n_knots):
        if linearization is not None:
            r_bar = linearization.com[i]
            rows.add(np.eye(3), _span(lay.com(i), 3), r_bar - settings.trust_region,
                     r_bar + settings.trust_region)
        kcols = [*_span(lay.ang(i), 3), lay.slack_angular_momentum(i)]
        rows.add(np.hstack([np.eye(3), one]), kcols, -k_max, _INF)
        rows.add(np.hstack([np.eye(3), -one]), kcols, -_INF, k_max)
        for j in schedule.active_contacts(i):
            contact = schedule.contacts[j]
            if not contact.end_effector.endswith("foot"):
                continue
            frame = yaw_frame(contact.placement)
            R_T = frame.rotation.T
            offset = R_T @ frame.translation
            ccols = [*_span(lay.com(i), 3), lay.slack_com_box(i)]
            rows.add(np.hstack([R_T, one]), ccols, lower + offset, _INF)
            rows.add(np.hstack([R_T, -one]), ccols, -_INF, upper + offset)


def _terminal_rows(rows: _Rows, schedule: ContactSchedule, lay: VariableLayout,
                   corners: FloatArray, linearization: Linearization | None) -> None:
    """``|e_j| <= s_j`` for e = (l_N, k_N, dl_N, dk_N) / m, and every slack ``>= 0``."""
    N = lay.n_knots - 1
    s0 = lay.slack_offset
    eye3 = np.eye(3)
    fcols = _knot_force_cols(lay, N)
    sum_f = np.tile(eye3, len(fcols) // 12 * 4)
    Bf, Br, c = _torque_terms(schedule, lay, corners, N, linearization)
    terms: list[tuple[FloatArray, list[int], FloatArray]] = [
        (eye3, list(_span(lay.lin(N), 3)), np.zeros(3)),
        (eye3, list(_span(lay.ang(N), 3)), np.zeros(3)),
        (sum_f, fcols, GRAVITY),
        (np.hstack([Br, Bf]), list(_span(lay.com(N), 3)) + fcols, c),
    ]
    for t, (E, cols, e0) in enumerate(terms):
        slack_cols = list(_span(s0 + 3 * t, 3))
        rows.add(np.hstack([E, -eye3]), cols + slack_cols, -_INF, -e0)
        rows.add(np.hstack([E, eye3]), cols + slack_cols, -e0, _INF)
    rows.add(np.eye(lay.n_slack), _span(s0, lay.n_slack), 0.0, _INF)
