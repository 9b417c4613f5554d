"""Centroidal SQP: matrices with known answers, and solutions checked independently."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp

from capgen.errors import ProblemError
from capgen.geometry import rotation_from_rpy
from capgen.kinodynamics.centroidal_problem import (
    GRAVITY,
    CentroidalReference,
    CentroidalSettings,
    Linearization,
    VariableLayout,
    _Triplets,
    build_centroidal_qp,
)
from capgen.kinodynamics.centroidal_qp import (
    QP_BACKENDS,
    QPWorkspace,
    _permuted_csc,
    solve_centroidal,
)
from capgen.kinodynamics.centroidal_state import CentroidalState
from capgen.kinodynamics.contacts import ContactPhase, ContactSchedule

MASS = 90.0
K_MAX = np.array([5.0, 5.0, 3.0])
COM_LOW = np.array([-0.3, -0.3, 0.6])
COM_HIGH = np.array([0.3, 0.3, 1.0])


def _one_foot(pose: tuple[float, ...] = (0, 0, 0, 0, 0, 0)) -> ContactSchedule:
    return ContactSchedule((ContactPhase("left_foot", pose, 0.0, math.inf, 0.1, 0.065),), 1.5, 0.1)


def test_a_contact_made_between_knots_is_an_error_naming_it() -> None:
    stance = ContactPhase("left_foot", (0, 0, 0, 0, 0, 0), 0.0, math.inf, 0.1, 0.065)
    step = ContactPhase("right_foot", (0, -0.2, 0, 0, 0, 0), 0.25, math.inf, 0.1, 0.065)
    with pytest.raises(ProblemError, match=r"contacts\.right_foot\.t_start.*multiple of dt"):
        ContactSchedule((stance, step), 1.5, 0.1)
    on_knot = ContactPhase("right_foot", (0, -0.2, 0, 0, 0, 0), 0.6, math.inf, 0.1, 0.065)
    assert ContactSchedule((stance, on_knot), 1.6, 0.1).n_intervals == 16


def _solve(schedule: ContactSchedule, com: list[float], lin: list[float], backend: str = "piqp"):
    state = CentroidalState(np.array(com), np.array(lin), np.zeros(3))
    return solve_centroidal(
        schedule, MASS, state, K_MAX, COM_LOW, COM_HIGH, CentroidalSettings(), QPWorkspace(backend)
    )


def test_static_standing_satisfies_the_built_dynamics_rows() -> None:
    """Known answer: CoM still above the sole, each corner carrying m g / 4 straight up."""
    schedule = _one_foot()
    qp = build_centroidal_qp(
        schedule,
        MASS,
        np.array([0, 0, 0.9]),
        np.zeros(3),
        np.zeros(3),
        K_MAX,
        COM_LOW,
        COM_HIGH,
        CentroidalSettings(),
    )
    lay: VariableLayout = qp.layout
    z = np.zeros(lay.n)
    for i in range(lay.n_knots):
        z[lay.com(i) : lay.com(i) + 3] = [0, 0, 0.9]
    for b in range(len(lay.blocks)):
        z[lay.force(b) : lay.force(b) + 12] = np.tile(-GRAVITY / 4, 4)
    assert np.allclose(qp.A @ z, qp.b, atol=1e-12)
    cz = qp.C @ z
    assert np.all(cz >= qp.lower - 1e-12) and np.all(cz <= qp.upper + 1e-12)


def test_standing_still_is_at_rest() -> None:
    sol = _solve(_one_foot(), [0, 0, 0.88], [0, 0, 0])
    assert sol.found and sol.at_rest
    assert np.allclose(sol.trajectory.com, [0, 0, 0.88], atol=1e-4)


@pytest.mark.parametrize("backend", QP_BACKENDS)
def test_push_far_past_the_capture_point_cannot_stop(backend: str) -> None:
    # capture point 0.8 / omega = 0.24 m ahead of a sole 0.1 m long: far outside
    sol = _solve(_one_foot(), [0, 0, 0.88], [0.8 * MASS, 0, 0], backend)
    assert not sol.at_rest


@pytest.mark.parametrize("backend", QP_BACKENDS)
def test_solution_obeys_exact_dynamics_and_friction(backend: str) -> None:
    """Recompute the bilinear centroidal dynamics and the friction cones from scratch."""
    pose = (0.1, -0.2, 0.05, math.radians(10), math.radians(-15), 0.3)
    schedule = _one_foot(pose)
    com = [0.1, -0.2, 0.93]
    sol = _solve(schedule, com, [0.2 * MASS, -0.1 * MASS, 0.0], backend)
    assert sol.found and sol.at_rest
    traj = sol.trajectory
    dt = traj.dt
    f = traj.forces[:, 0]  # (N+1, 4, 3)
    corners = schedule.contacts[0].corners_in_world()
    r, lin, ang = traj.com, traj.linear_momentum, traj.angular_momentum
    weight = MASS * GRAVITY
    for i in range(len(traj.times) - 1):
        total = f[i].sum(axis=0)
        torque = sum(np.cross(corners[c] - r[i], f[i, c]) for c in range(4))
        assert np.allclose(lin[i + 1], lin[i] + dt * (weight + total), atol=1e-4)
        # forces held over the interval, dynamics integrated exactly (zero-order hold)
        accel = GRAVITY + total / MASS
        assert np.allclose(r[i + 1], r[i] + dt * lin[i] / MASS + dt**2 / 2 * accel, atol=1e-6)
        drift = dt / 2 * lin[i] / MASS + dt**2 / 6 * GRAVITY  # mean CoM travel beyond r_i
        torque = torque - np.cross(drift, total)
        assert np.allclose(ang[i + 1], ang[i] + dt * torque, atol=5e-3 * MASS * dt)
    # friction: tangential force within mu of the normal force, in the contact frame
    rot = rotation_from_rpy(*pose[3:])
    local = f @ rot  # (N+1, 4, 3) in the contact frame
    normal = local[..., 2]
    tangential = np.linalg.norm(local[..., :2], axis=-1)
    # solver tolerance 1e-6 m/s^2 per unit mass: 1e-4 N on a 90 kg robot
    assert np.all(normal >= -1e-3)
    assert np.all(tangential <= 0.5 * normal + 1e-3)
    # rest at the end: momenta and their rates vanish
    assert np.allclose(lin[-1], 0, atol=0.1) and np.allclose(ang[-1], 0, atol=0.1)
    assert np.allclose(f[-1].sum(axis=0), -weight, atol=0.1 * MASS)


def test_backends_agree_on_a_capturable_push() -> None:
    a = _solve(_one_foot(), [0, 0, 0.88], [0.3 * MASS, 0.1 * MASS, 0], "piqp")
    b = _solve(_one_foot(), [0, 0, 0.88], [0.3 * MASS, 0.1 * MASS, 0], "proxsuite")
    assert a.at_rest and b.at_rest
    assert np.allclose(a.trajectory.com, b.trajectory.com, atol=2e-3)


def _same_csc(a: sp.csc_matrix, b: sp.csc_matrix) -> bool:
    return (
        a.shape == b.shape
        and a.indptr.dtype == b.indptr.dtype
        and a.indices.dtype == b.indices.dtype
        and np.array_equal(a.indptr, b.indptr)
        and np.array_equal(a.indices, b.indices)
        and a.data.tobytes() == b.data.tobytes()
    )


def test_fast_sparse_assembly_and_permutation_give_scipys_arrays() -> None:
    """The QP handed to PIQP is the one SciPy's COO conversion and fancy indexing would give,
    array for array: a one-step QP with torque terms, tracking and a trust region."""
    stance = ContactPhase("left_foot", (0, 0.1, 0, 0, 0, 0), 0.0, math.inf, 0.1, 0.065)
    step = ContactPhase("right_foot", (0.2, -0.2, 0.05, 0.1, 0, 0.2), 0.4, math.inf, 0.1, 0.065)
    schedule = ContactSchedule((stance, step), 1.4, 0.1)
    rng = np.random.default_rng(0)
    K = schedule.n_intervals + 1
    lin = Linearization(
        com=np.array([0.0, 0.0, 0.88]) + 0.05 * rng.normal(size=(K, 3)),
        linear_momentum=0.3 * rng.normal(size=(K, 3)),
        forces=rng.normal(size=(K, 2, 4, 3)) + np.array([0.0, 0.0, 2.5]),
    )
    reference = CentroidalReference(
        0.88 + 0.01 * rng.normal(size=(K, 3)), 0.5 * rng.normal(size=(K, 3))
    )
    settings = CentroidalSettings()
    args = (schedule, MASS, np.array([0, 0, 0.88]), np.array([9.0, 0, 0]), np.zeros(3))
    bounds = (K_MAX, COM_LOW, COM_HIGH, settings)
    for qp in (
        build_centroidal_qp(*args, *bounds),
        build_centroidal_qp(*args, *bounds, linearization=lin, reference=reference),
    ):
        order = qp.layout.stage_order
        inverse = qp.layout.stage_order_inverse
        assert np.array_equal(order[inverse], np.arange(qp.layout.n))
        assert _same_csc(_permuted_csc(qp.H, order, inverse), qp.H[order][:, order])
        assert _same_csc(_permuted_csc(qp.A, order), qp.A[:, order])
        assert _same_csc(_permuted_csc(qp.C, order), qp.C[:, order])
    # COO triplets: distinct positions take the direct path, repeated ones SciPy's
    for rows, cols in (([3, 0, 2, 0], [1, 1, 0, 2]), ([3, 0, 3, 0], [1, 1, 1, 2])):
        trip = _Triplets()
        trip.add(np.array(rows), np.array(cols), np.array([0.5, -0.0, 1e-17, 3.0]))
        expected = sp.csc_matrix(
            (np.array([0.5, -0.0, 1e-17, 3.0]), (np.array(rows), np.array(cols))), shape=(4, 3)
        )
        assert _same_csc(trip.csc((4, 3)), expected)


def test_consensus_passes_bound_k_by_the_kinematic_momentum_where_it_is_larger() -> None:
    """Known answer on the built rows: with a kinematic reference that carries 20 kg m^2/s
    about x over interval 4, the bound on ``|k_x|`` of knots 4 and 5 (the knots of that
    interval) is 20 / m; every other bound stays ``angular_momentum_max / m``; so it does with
    the setting off, and in the kinematics-free first pass."""
    schedule = _one_foot()
    N = schedule.n_intervals
    k_ref = np.zeros((N + 1, 3))
    k_ref[5, 0] = -20.0  # row i + 1: the mean over interval i = 4
    k_ref[7, 1] = 1.0  # below the bound: changes nothing
    reference = CentroidalReference(np.tile([0.0, 0.0, 0.9], (N + 1, 1)), k_ref)

    def k_bounds(settings: CentroidalSettings, ref: CentroidalReference | None) -> np.ndarray:
        qp = build_centroidal_qp(
            schedule, MASS, np.array([0, 0, 0.9]), np.zeros(3), np.zeros(3),
            K_MAX, COM_LOW, COM_HIGH, settings, reference=ref,
        )  # fmt: skip
        lay = qp.layout
        # the rows k_i - s_i <= bound: one k variable and the knot's k-bound slack
        C = qp.C.tocsr()
        bound = np.full((N + 1, 3), np.nan)
        for row in range(C.shape[0]):
            cols = C.indices[C.indptr[row] : C.indptr[row + 1]]
            vals = C.data[C.indptr[row] : C.indptr[row + 1]]
            for i in range(1, N + 1):
                k_cols = range(lay.ang(i), lay.ang(i) + 3)
                s = lay.slack_angular_momentum(i)
                upper_row = s in cols and vals[list(cols).index(s)] < 0
                if len(cols) == 2 and upper_row and cols[0] in k_cols:
                    bound[i, cols[0] - lay.ang(i)] = qp.upper[row]
        return bound[1:] * MASS

    plain = np.tile(K_MAX, (N, 1))
    follows = k_bounds(CentroidalSettings(), reference)
    expected = plain.copy()
    expected[[3, 4], 0] = 20.0  # knots 4 and 5 (rows 3, 4 of knots 1..N)
    assert np.allclose(follows, expected)
    off = CentroidalSettings(angular_momentum_follows_kinematics=False)
    assert np.allclose(k_bounds(off, reference), plain)
    assert np.allclose(k_bounds(CentroidalSettings(), None), plain)
