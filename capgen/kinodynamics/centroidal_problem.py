"""Build the centroidal dynamics QP of one SQP iteration (no solving here).

Decision variables, all mass-normalised: per knot ``i = 0..N`` the CoM ``r_i`` [m], ``l_i / m``
[m/s] and ``k_i / m`` [m^2/s]; the corner forces ``f / m`` [m/s^2] of every active contact at
every knot; then the slacks. The forces are held constant over each interval and the dynamics
integrated exactly (zero-order hold), so the knot values are those of a continuous motion:

    l_{i+1} = l_i + dt (m g + F_i),
    r_{i+1} = r_i + dt l_i / m + dt^2 / 2 (g + F_i / m),
    k_{i+1} = k_i + dt [sum_c (p_c - r_i) x f_c - (dt / 2 l_i / m + dt^2 / 6 g) x F_i],

the last from integrating ``(p - r(t)) x F`` along the parabola ``r(t)``. Its bilinear terms
are linearised to first order in every factor about the previous iterate ``(r, l, f)_bar``:
``(p - r) x f ~ (p - r_bar) x f + F_bar x (r - r_bar)`` and the same for ``l x F``, inside a
trust region ``|r - r_bar|_inf <= delta``. Terminal ``l_N = k_N = 0`` and their rates are
L1-elastic rows: slacks ``s >= |e|`` priced by ``rho``, so that a trust region cannot make a
capturable problem infeasible; the converged slack decides the label. Every row touches one or
two knots, so the KKT system is banded and sparse solvers take time linear in the horizon.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from capgen.geometry import FloatArray, cross, yaw_frame
from capgen.kinodynamics.centroidal_state import GRAVITY
from capgen.kinodynamics.contacts import ContactSchedule
from capgen.kinodynamics.friction import inscribed_pyramid_faces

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
        max_iterations: SQP iterations at most (6 left some near-rest consensus passes
            unconverged, i.e. undecided labels; 10 did not, at the same cost).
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
        slack_quadratic: Quadratic weight on every slack, beside the L1 price.
        terminal_tolerance: Largest terminal slack still counted as "at rest".
        qp_eps_abs: Absolute tolerance of the QP solver.
        angular_momentum_follows_kinematics: In consensus passes (with a kinematic reference)
            the bound on each component of ``|k_i|`` is the larger of ``angular_momentum_max``
            and the kinematic motion's own ``|k|`` next to knot ``i``: the whole body makes
            that momentum (its joint speeds are within their limits, and the inverse-dynamics
            check asks the forces to explain it), so the dynamics may carry it. The first,
            kinematics-free pass keeps the plain bound.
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
    w_angular_momentum_rate: float = 0.1
    w_force: float = 1e-3
    w_track_com: float = 100.0
    w_track_angular_momentum: float = 1000.0
    terminal_penalty: float = 1e3
    slack_quadratic: float = 10.0
    terminal_tolerance: float = 1e-3
    qp_eps_abs: float = 1e-7
    angular_momentum_follows_kinematics: bool = True


@dataclass(frozen=True)
class Linearization:
    """Point ``(r, l, f)_bar`` about which the torque is linearised (mass-normalised)."""

    com: FloatArray  # (N+1, 3) [m]
    linear_momentum: FloatArray  # (N+1, 3) l / m [m/s]
    forces: FloatArray  # (N+1, n_contacts, 4, 3) [m/s^2], zero where inactive


@dataclass(frozen=True)
class CentroidalReference:
    """Kinematic CoM and angular momentum the dynamics is pulled toward (consensus).

    Attributes:
        com: (N+1, 3) CoM at the knots [m].
        angular_momentum: (N+1, 3) [kg m^2/s]: row 0 at knot 0, row ``i + 1`` the mean over
            interval ``i`` (tracked against ``(k_i + k_{i+1}) / 2``).
    """

    com: FloatArray
    angular_momentum: FloatArray


@dataclass(frozen=True)
class TorqueRows:
    """Linearised joint-torque limits of one knot (the paper's torque constraints).

    ``|bias - G f| <= tau_max`` for the selected joints, ``f`` the corner forces [N] of the
    ``(knot, contact)`` blocks in ``blocks`` stacked in that order, from the whole-body motion of
    the last iteration.
    """

    knot: int
    blocks: tuple[tuple[int, int], ...]
    G: FloatArray  # (n_joints, 12 * len(blocks)) [m]
    bias: FloatArray  # (n_joints,) [N m]
    tau_max: FloatArray  # (n_joints,) [N m]


@dataclass(frozen=True)
class VariableLayout:
    """Where every quantity sits in the decision vector.

    Attributes:
        n_knots: ``N + 1``.
        blocks: ``(knot, contact)`` of each force block (4 corners x 3), in order.
        force_offset: Index of the first force variable (after the 9 state variables a knot).
        slack_offset: Index of the first slack: 12 terminal ones, then ``N`` for the angular
            momentum bound and ``N`` for the CoM box (knots 1..N), ``N`` for joint torques
            (knots 0..N-1).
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
        n = slack_offset + N_TERMINAL + 3 * (n_knots - 1)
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

    def slack_torque(self, i: int) -> int:
        """Index of the joint-torque slack of knot ``i < N``."""
        return self.slack_offset + N_TERMINAL + 2 * (self.n_knots - 1) + i

    @functools.cached_property
    def stage_order(self) -> npt.NDArray[np.int_]:
        """Permutation that groups the variables by knot, for a multistage KKT solver.

        ``z[stage_order]`` lists, knot after knot, the state (9), the force blocks and the
        per-knot slacks of that knot, then the terminal slacks. PIQP's multistage backend
        finds the block-banded structure of this ordering; in the natural ordering (states,
        then forces, then slacks) the same QPs took 20x longer with it.
        """
        order: list[int] = []
        per_knot: list[list[int]] = [[] for _ in range(self.n_knots)]
        for b, (i, _) in enumerate(self.blocks):
            per_knot[i].extend(range(self.force(b), self.force(b) + 12))
        for i in range(self.n_knots):
            order.extend(range(self.com(i), self.com(i) + 9))
            order.extend(per_knot[i])
            if i >= 1:
                order.extend((self.slack_angular_momentum(i), self.slack_com_box(i)))
            if i < self.n_knots - 1:
                order.append(self.slack_torque(i))
        order.extend(range(self.slack_offset, self.slack_offset + N_TERMINAL))
        return np.asarray(order, dtype=np.int_)

    @functools.cached_property
    def block_indices(self) -> tuple[npt.NDArray[np.int_], npt.NDArray[np.int_]]:
        """Knot and contact of every force block, as two index arrays."""
        knots = np.array([i for i, _ in self.blocks], dtype=np.int_)
        contacts = np.array([j for _, j in self.blocks], dtype=np.int_)
        return knots, contacts

    @functools.cached_property
    def stage_order_inverse(self) -> npt.NDArray[np.int_]:
        """Inverse of :attr:`stage_order`: ``stage_order_inverse[stage_order] = arange(n)``."""
        inverse = np.empty(self.n, dtype=np.int_)
        inverse[self.stage_order] = np.arange(self.n)
        return inverse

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


def _skew_batch(v: FloatArray) -> FloatArray:
    """``[v]_x`` for a stack of vectors (..., 3) -> (..., 3, 3)."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


class _Triplets:
    """COO triplets of a sparse matrix, appended in vectorised chunks."""

    def __init__(self) -> None:
        self.rows: list[npt.NDArray[np.int64]] = []
        self.cols: list[npt.NDArray[np.int64]] = []
        self.vals: list[FloatArray] = []

    def add(self, rows: npt.ArrayLike, cols: npt.ArrayLike, vals: npt.ArrayLike) -> None:
        """Append entries ``(rows, cols, vals)``: rows and cols broadcast against each other,
        vals to their shape (copied by assignment: NumPy's broadcast functions cost more
        than the copy at these sizes)."""
        r, c = np.asarray(rows), np.asarray(cols)
        v = np.asarray(vals, dtype=float)
        shape = np.broadcast(r, c).shape
        out_r = np.empty(shape, dtype=r.dtype)
        out_r[...] = r
        out_c = np.empty(shape, dtype=c.dtype)
        out_c[...] = c
        out_v = np.empty(shape)
        out_v[...] = v
        self.rows.append(out_r.reshape(-1))
        self.cols.append(out_c.reshape(-1))
        self.vals.append(out_v.reshape(-1))

    def extend(self, other: _Triplets) -> None:
        self.rows += other.rows
        self.cols += other.cols
        self.vals += other.vals

    def compact(self) -> _Triplets:
        """The same entries, in the same order, as one chunk (cheaper to extend from)."""
        out = _Triplets()
        if self.rows:
            out.rows = [np.concatenate(self.rows)]
            out.cols = [np.concatenate(self.cols)]
            out.vals = [np.concatenate(self.vals)]
        return out

    def arrays(self) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], FloatArray]:
        """``(rows, cols, vals)`` of every entry, in order."""
        if not self.rows:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0)
        return np.concatenate(self.rows), np.concatenate(self.cols), np.concatenate(self.vals)

    def csc(self, shape: tuple[int, int]) -> sp.csc_matrix:
        """The matrix, in the canonical CSC form (rows sorted in each column, duplicates
        summed) that SciPy's COO conversion gives; built directly when no two entries share
        a position (the usual case here: SciPy's conversion costs more than the sort)."""
        rows, cols, vals = self.arrays()
        n_rows, n_cols = shape
        direct = (
            max(n_rows, n_cols, len(vals)) < np.iinfo(np.int32).max
            and len(vals) > 0
            and rows.min() >= 0
            and rows.max() < n_rows
            and cols.min() >= 0
            and cols.max() < n_cols
        )
        if direct:
            key = cols.astype(np.int64) * n_rows + rows
            order = np.argsort(key, kind="stable")
            key = key[order]
            if not np.any(key[1:] == key[:-1]):
                indptr = np.zeros(n_cols + 1, dtype=np.int32)
                np.cumsum(np.bincount(cols, minlength=n_cols), out=indptr[1:])
                matrix = sp.csc_matrix(
                    (vals[order], rows[order].astype(np.int32), indptr), shape=shape
                )
                matrix.has_canonical_format = True
                return matrix
        return sp.csc_matrix((vals, (rows, cols)), shape=shape)


class CentroidalQPBuilder:
    """Builds the QP of a schedule for any SQP iterate, fast.

    Everything that does not depend on the linearisation point (dynamics of ``r`` and ``l``,
    friction faces, bounds, most of the cost) is assembled once, vectorised; each
    :meth:`build` only fills in the torque terms, the trust region and the tracking targets.
    """

    def __init__(
        self,
        schedule: ContactSchedule,
        mass: float,
        angular_momentum_max: FloatArray,
        com_lower_in_foot: FloatArray,
        com_upper_in_foot: FloatArray,
        settings: CentroidalSettings,
    ) -> None:
        self.schedule = schedule
        self.mass = mass
        self.settings = settings
        lay = self.layout = VariableLayout.of(schedule)
        self.corners = corner_positions(schedule)
        K, N, n = lay.n_knots, lay.n_knots - 1, lay.n
        dt = schedule.dt
        self.blk_knot = np.array([i for i, _ in lay.blocks], dtype=int)
        self._block_index = {block: b for b, block in enumerate(lay.blocks)}
        self.blk_contact = np.array([j for _, j in lay.blocks], dtype=int)
        B = len(lay.blocks)
        # force variable index [block, corner, axis]
        self.fidx = (
            lay.force_offset
            + 12 * np.arange(B)[:, None, None]
            + 3 * np.arange(4)[None, :, None]
            + np.arange(3)[None, None, :]
        )
        ax = np.arange(3)
        knots = range(N)
        # --- equality rows, constant part
        eq = _Triplets()
        eq.add(np.arange(9), np.arange(9), 1.0)
        base = 9 + 9 * np.arange(N)[:, None]  # (N, 1)
        for offset, var in ((0, lay.lin), (3, lay.com), (6, lay.ang)):
            nxt = np.array([var(i + 1) for i in knots])[:, None] + ax
            now = np.array([var(i) for i in knots])[:, None] + ax
            eq.add(base + offset + ax, nxt, 1.0)
            eq.add(base + offset + ax, now, -1.0)
        # r_{i+1} - r_i - dt l_i - dt^2/2 F_i = dt^2/2 g  (forces held over the interval)
        eq.add(base + 3 + ax, np.array([lay.lin(i) for i in knots])[:, None] + ax, -dt)
        dyn = self.blk_knot < N
        self._dyn_blocks = np.nonzero(dyn)[0]
        rows_l = (9 + 9 * self.blk_knot[dyn])[:, None, None] + ax[None, None, :]
        eq.add(rows_l, self.fidx[dyn], -dt)
        eq.add(rows_l + 3, self.fidx[dyn], -0.5 * dt * dt)
        self._eq_const = eq
        self.n_eq = 9 + 9 * N
        b = np.zeros(self.n_eq)
        b[9:].reshape(N, 9)[:, 0:3] = dt * GRAVITY
        b[9:].reshape(N, 9)[:, 3:6] = 0.5 * dt * dt * GRAVITY
        self._b_const = b
        # torque entries (pattern) of the k rows (knots 0..N-1) and of the cost (0..N)
        self._tau_force_rows = (3 * self.blk_knot)[:, None, None, None] + ax[None, None, :, None]
        self._tau_force_cols = self.fidx[:, :, None, :]
        self._tau_com_rows = (3 * np.arange(K))[:, None, None] + ax[None, :, None]
        self._tau_com_cols = (9 * np.arange(K))[:, None, None] + ax[None, None, :]
        self._tau_lin_cols = self._tau_com_cols + 3
        # --- cost, constant part
        w = settings
        cost = _Triplets()
        lin_vars = (9 * np.arange(K))[:, None] + 3 + ax
        ang_vars = lin_vars + 3
        cost.add(lin_vars, lin_vars, 2 * w.w_linear_momentum)
        cost.add(ang_vars, ang_vars, 2 * w.w_angular_momentum)
        fvars = self.fidx.ravel()
        cost.add(fvars, fvars, 2 * w.w_force)
        slack = np.arange(lay.slack_offset, n)
        # a quadratic on the slacks next to their L1 price keeps the penalty exact (a slack
        # stays 0 while its multiplier is below the price) and stopped PIQP's stalls at the
        # iteration limit on one-step problems (a near-LP block is degenerate for it)
        cost.add(slack, slack, settings.slack_quadratic)
        self._H_const = cost.csc((n, n))
        sum_f = _Triplets()
        sum_f.add((3 * self.blk_knot)[:, None, None] + ax[None, None, :], self.fidx, 1.0)
        S = sum_f.csc((3 * K, n))
        self._H_const = self._H_const + 2 * w.w_linear_momentum_rate * (S.T @ S)
        self._g_const = 2 * w.w_linear_momentum_rate * (S.T @ np.tile(GRAVITY, K))
        self._g_const[slack] += w.terminal_penalty
        self._com_vars = (9 * np.arange(K))[:, None] + ax
        self._ang_vars = ang_vars
        mean = _Triplets()
        rows_k = 3 * np.arange(N)[:, None] + ax
        mean.add(rows_k, ang_vars[:-1], 0.5)
        mean.add(rows_k, ang_vars[1:], 0.5)
        self._ang_mean = mean.csc((3 * N, n))
        # angular momentum rate of knots < N as the k difference (k_{i+1} - k_i) / dt, equal to
        # the linearised torque on the dynamics rows but sparse: the torque form couples every
        # force and CoM variable of a knot and made the KKT system five times denser
        diff = _Triplets()
        diff.add(rows_k, ang_vars[1:], 1.0 / dt)
        diff.add(rows_k, ang_vars[:-1], -1.0 / dt)
        D = diff.csc((3 * N, n))
        self._H_const = self._H_const + 2 * w.w_angular_momentum_rate * (D.T @ D)
        # --- inequality rows, constant part (friction, bounds) and terminal pattern
        self._k_max = np.asarray(angular_momentum_max, float) / mass
        ineq_const, lo_const, up_const = self._constant_inequalities(
            self._k_max,
            np.asarray(com_lower_in_foot, float),
            np.asarray(com_upper_in_foot, float),
        )
        # one chunk each: every build extends from them
        self._eq_const = self._eq_const.compact()
        self._ineq_const = ineq_const.compact()
        self._lo_const, self._up_const = np.concatenate(lo_const), np.concatenate(up_const)

    @functools.cached_property
    def _tracking(self) -> tuple[sp.csc_matrix, sp.csc_matrix, sp.csr_matrix]:
        """Constant parts of the consensus cost: the CoM term's Hessian, the angular momentum
        term's Hessian ``w_k M'M`` (``M`` the interval means of ``k``) and ``M'``."""
        s, n = self.settings, self.layout.n
        diag = np.zeros(n)
        diag[self._com_vars.ravel()] = 2 * s.w_track_com
        M = self._ang_mean
        w_k = 2 * s.w_track_angular_momentum
        return sp.diags(diag, format="csc"), w_k * (M.T @ M), M.T

    def _constant_inequalities(
        self, k_max: FloatArray, com_lower: FloatArray, com_upper: FloatArray
    ) -> tuple[_Triplets, list[FloatArray], list[FloatArray]]:
        lay, settings = self.layout, self.settings
        N = lay.n_knots - 1
        ax = np.arange(3)
        rows = _Triplets()
        lows: list[FloatArray] = []
        ups: list[FloatArray] = []
        count = 0
        # friction: 4 corners x n_faces rows per block, A f <= 0
        faces = np.stack(
            [
                inscribed_pyramid_faces(c.placement.rotation, settings.mu, settings.n_faces)
                for c in self.schedule.contacts
            ]
        )  # (n_c, F, 3)
        nf = settings.n_faces
        B = len(lay.blocks)
        r = (
            count
            + (4 * nf * np.arange(B))[:, None, None, None]
            + (nf * np.arange(4))[None, :, None, None]
            + np.arange(nf)[None, None, :, None]
        )
        rows.add(r, self.fidx[:, :, None, :], faces[self.blk_contact][:, None, :, :])
        count += 4 * nf * B
        lows.append(np.full(4 * nf * B, -_INF))
        ups.append(np.zeros(4 * nf * B))
        # |k_i| <= k_max + s_i (knots 1..N), two rows per component
        self._k_rows = count
        knots = np.arange(1, N + 1)
        ang = (9 * knots + 6)[:, None] + ax
        s_k = np.array([lay.slack_angular_momentum(int(i)) for i in knots])[:, None]
        for sign, lo, up in ((1.0, -k_max, _INF), (-1.0, -_INF, k_max)):
            rr = count + 3 * (knots - 1)[:, None] + ax
            rows.add(rr, ang, 1.0)
            rows.add(rr, s_k, sign)
            count += 3 * N
            lows.append(np.broadcast_to(lo, (N, 3)).ravel())
            ups.append(np.broadcast_to(up, (N, 3)).ravel())
        # CoM box above every active sole, in the sole's heading frame, elastic per knot:
        # per (knot, sole) in this order 3 rows above the lower corner, 3 below the upper one
        contacts = self.schedule.contacts
        boxes = [
            (int(i), j)
            for i in knots
            for j in self.schedule.active_contacts(int(i))
            if contacts[j].end_effector.endswith("foot")
        ]
        if boxes:
            frames: dict[int, tuple[FloatArray, FloatArray]] = {}
            for _, j in boxes:
                if j not in frames:
                    frame = yaw_frame(contacts[j].placement)
                    R_T = frame.rotation.T
                    frames[j] = (R_T, R_T @ frame.translation)
            box_knots = np.array([i for i, _ in boxes])
            R_Ts = np.stack([frames[j][0] for _, j in boxes])  # (P, 3, 3)
            offsets = np.stack([frames[j][1] for _, j in boxes])  # (P, 3)
            com_cols = np.array([lay.com(i) for i in box_knots])[:, None] + ax
            box_slacks = np.array([lay.slack_com_box(i) for i in box_knots])[:, None]
            first = count + 6 * np.arange(len(boxes))[:, None]
            for half, sign in ((0, 1.0), (3, -1.0)):
                rr = first + half + ax  # (P, 3)
                rows.add(rr[:, :, None], com_cols[:, None, :], R_Ts)
                rows.add(rr, box_slacks, sign)
            box_lows = np.empty((len(boxes), 2, 3))
            box_lows[:, 0] = com_lower + offsets
            box_lows[:, 1] = -_INF
            box_ups = np.empty((len(boxes), 2, 3))
            box_ups[:, 0] = _INF
            box_ups[:, 1] = com_upper + offsets
            lows.append(box_lows.reshape(-1))
            ups.append(box_ups.reshape(-1))
            count += 6 * len(boxes)
        # terminal: |l_N|, |k_N|, |g + F_N| (dl), and slack positivity; dk rows are dynamic
        s0 = lay.slack_offset
        for t, cols in ((0, lay.lin(N) + ax), (1, lay.ang(N) + ax)):
            for sign, lo, up in ((-1.0, -_INF, 0.0), (1.0, 0.0, _INF)):
                rr = count + ax
                rows.add(rr, cols, 1.0)
                rows.add(rr, s0 + 3 * t + ax, sign)
                count += 3
                lows.append(np.full(3, lo))
                ups.append(np.full(3, up))
        last = self.blk_knot == N
        for sign, lo, up in ((-1.0, -_INF, -GRAVITY), (1.0, -GRAVITY, _INF)):
            rr = count + ax
            rows.add(rr[None, None, :] + 0 * self.fidx[last], self.fidx[last], 1.0)
            rows.add(rr, s0 + 6 + ax, sign)
            count += 3
            lows.append(np.broadcast_to(lo, 3).astype(float))
            ups.append(np.broadcast_to(up, 3).astype(float))
        rows.add(count + np.arange(lay.n_slack), s0 + np.arange(lay.n_slack), 1.0)
        count += lay.n_slack
        lows.append(np.zeros(lay.n_slack))
        ups.append(np.full(lay.n_slack, _INF))
        self._n_ineq_const = count
        return rows, lows, ups

    def _bounds_with_kinematic_momentum(
        self, reference: CentroidalReference
    ) -> tuple[FloatArray, FloatArray]:
        """The constant rows' bounds with each knot's ``|k|`` bound raised to the kinematic
        motion's ``|k|`` over the intervals next to it (mass-normalised)."""
        N = self.layout.n_knots - 1
        k_ref = np.abs(np.asarray(reference.angular_momentum, float)) / self.mass  # (N+1, 3)
        # knot i (1..N) borders interval i-1 (row i) and, below N, interval i (row i + 1)
        near = k_ref[1:].copy()
        near[:-1] = np.maximum(near[:-1], k_ref[2:])
        bound = np.maximum(self._k_max, near).ravel()  # (3N,)
        lo, up = self._lo_const.copy(), self._up_const.copy()
        start = self._k_rows
        lo[start : start + 3 * N] = -bound
        up[start + 3 * N : start + 6 * N] = bound
        return lo, up

    def _torque_map(self, linearization: Linearization | None) -> tuple[_Triplets, FloatArray]:
        """Sparse rows ``3i + a`` of the linearised torque per unit mass at every knot,
        ``dk_i / (m dt) = Bf f_i + Br r_i + Bl l_i + c_i``, and ``c`` (3K,)."""
        K = self.layout.n_knots
        dt = self.schedule.dt
        trip = _Triplets()
        c = np.zeros((K, 3))
        if linearization is None:
            return trip, c.ravel()
        r_bar, l_bar = linearization.com, linearization.linear_momentum
        f_sum = linearization.forces.sum(axis=(1, 2))  # (K, 3)
        # d/df of sum_c (p_c - r) x f_c - (dt/2 l + dt^2/6 g) x F at the iterate, per corner
        levers = self.corners[self.blk_contact] - r_bar[self.blk_knot][:, None, :]  # (B,4,3)
        drift = -(0.5 * dt * l_bar + dt * dt / 6.0 * GRAVITY)  # (K, 3): -(...) x F
        trip.add(
            self._tau_force_rows,
            self._tau_force_cols,
            _skew_batch(levers + drift[self.blk_knot][:, None, :]),
        )
        F_cross = _skew_batch(f_sum)  # (K, 3, 3): F x . = -(. x F)
        trip.add(self._tau_com_rows, self._tau_com_cols, F_cross)  # from -r x F
        trip.add(self._tau_com_rows, self._tau_lin_cols, 0.5 * dt * F_cross)  # from -dt/2 l x F
        c = -np.einsum("kab,kb->ka", F_cross, r_bar) + 0.5 * dt * cross(l_bar, f_sum)
        return trip, c.ravel()

    def build(
        self,
        initial_com: FloatArray,
        initial_linear_momentum: FloatArray,
        initial_angular_momentum: FloatArray,
        linearization: Linearization | None = None,
        reference: CentroidalReference | None = None,
        torque_rows: Sequence[TorqueRows] = (),
    ) -> CentroidalQP:
        """The QP at one SQP iterate (see :func:`build_centroidal_qp`); ``torque_rows`` adds
        joint-torque limits, elastic per knot, in units of the limit."""
        lay, s, mass = self.layout, self.settings, self.mass
        K, N, n = lay.n_knots, lay.n_knots - 1, lay.n
        dt = self.schedule.dt
        tau, c_tau = self._torque_map(linearization)
        # the torque map's entries are distinct (row, col) pairs: split by knot as they are
        tau_rows, tau_cols, tau_vals = tau.arrays()
        keep = tau_rows < 3 * N
        last = ~keep
        # equality rows: constant part plus -dt * (torque map) in the k rows of knots < N
        eq = _Triplets()
        eq.extend(self._eq_const)
        if tau.rows:
            knot, axis = np.divmod(tau_rows[keep], 3)
            eq.add(9 + 9 * knot + 6 + axis, tau_cols[keep], -dt * tau_vals[keep])
        A = eq.csc((self.n_eq, n))
        b = self._b_const.copy()
        b[:9] = np.concatenate(
            [
                initial_com,
                np.asarray(initial_linear_momentum) / mass,
                np.asarray(initial_angular_momentum) / mass,
            ]
        )
        b[9:].reshape(N, 9)[:, 6:9] = dt * c_tau.reshape(K, 3)[:N]
        # cost
        # the rate cost of knots < N sits in the constant part as k differences; the last
        # knot's torque is not tied to a k difference, so it is priced here
        J_last = sp.csc_matrix(
            (tau_vals[last], (tau_rows[last] - 3 * N, tau_cols[last])), shape=(3, n)
        )
        c_last_tau = c_tau[3 * N :]
        J_last_T = J_last.T
        H = self._H_const + 2 * s.w_angular_momentum_rate * (J_last_T @ J_last)
        g = self._g_const + 2 * s.w_angular_momentum_rate * (J_last_T @ c_last_tau)
        if reference is not None:
            track_com, track_k, M_T = self._tracking
            w_k = 2 * s.w_track_angular_momentum
            H = H + track_com + track_k
            g = g.copy()
            g[self._com_vars.ravel()] -= 2 * s.w_track_com * reference.com.ravel()
            g -= w_k * (M_T @ (reference.angular_momentum[1:].ravel() / mass))
        # inequalities: constant rows, terminal dk rows, trust region
        ineq = _Triplets()
        ineq.extend(self._ineq_const)
        lows, ups = [self._lo_const], [self._up_const]
        if reference is not None and s.angular_momentum_follows_kinematics:
            lows[0], ups[0] = self._bounds_with_kinematic_momentum(reference)
        count = self._n_ineq_const
        ax = np.arange(3)
        s_dk = lay.slack_offset + 9 + ax
        c_last = c_tau[3 * N : 3 * N + 3]
        for sign, lo, up in ((-1.0, np.full(3, -_INF), -c_last), (1.0, -c_last, np.full(3, _INF))):
            if tau.rows:
                ineq.add(count + tau_rows[last] - 3 * N, tau_cols[last], tau_vals[last])
            ineq.add(count + ax, s_dk, sign)
            count += 3
            lows.append(lo)
            ups.append(up)
        if linearization is not None:
            com_vars = self._com_vars[1:].ravel()
            r_bar = linearization.com[1:].ravel()
            ineq.add(count + np.arange(3 * N), com_vars, 1.0)
            count += 3 * N
            lows.append(r_bar - s.trust_region)
            ups.append(r_bar + s.trust_region)
        for rows in torque_rows:
            fcols = np.concatenate([self.fidx[self._block_index[b]].ravel() for b in rows.blocks])
            scale = (mass / rows.tau_max)[:, None]
            k = len(rows.bias)
            rr = count + np.arange(k)
            slack = lay.slack_torque(rows.knot)
            ratio = rows.bias / rows.tau_max
            # -(m / tau_max) G z -/+ s within [-1, 1] - bias / tau_max
            ineq.add(rr[:, None], fcols[None, :], -scale * rows.G)
            ineq.add(rr, slack, 1.0)
            lows.append(-1.0 - ratio)
            ups.append(np.full(k, _INF))
            ineq.add((rr + k)[:, None], fcols[None, :], -scale * rows.G)
            ineq.add(rr + k, slack, -1.0)
            lows.append(np.full(k, -_INF))
            ups.append(1.0 - ratio)
            count += 2 * k
        C = ineq.csc((count, n))
        return CentroidalQP(
            sp.csc_matrix(H),
            np.asarray(g).ravel(),
            A,
            b,
            C,
            np.concatenate(lows),
            np.concatenate(ups),
            lay,
        )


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
            terms, no trust region).
        reference: Kinematic trajectory to track (consensus iterations), or ``None``.
    """
    builder = CentroidalQPBuilder(
        schedule, mass, angular_momentum_max, com_lower_in_foot, com_upper_in_foot, settings
    )
    return builder.build(
        initial_com, initial_linear_momentum, initial_angular_momentum, linearization, reference
    )
