"""Capture labels with known physical answers (Talos, the real optimiser)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from palm_problems import (
    OPPOSITE_SIDE_KNOWN_LABELS,
    SAME_SIDE_KNOWN_LABELS,
    opposite_palm_on_a_wall,
    palm_on_a_wall,
)

import capgen.capture.labeler as labeler_module
from capgen.capture.labeler import CaptureLabeler, CaptureSettings, capture_schedule
from capgen.capture.problem import CaptureProblem
from capgen.kinodynamics import CentroidalSettings, CentroidalState, QPWorkspace, solve_centroidal
from capgen.kinodynamics.optimizer import KinoDynamicSettings
from capgen.kinodynamics.whole_body import KinematicsSettings
from capgen.robot import RobotModel, load_robot, load_robot_config

FOOT = [0.0, 0.085, 0.0, 0.0, 0.0, 0.0]
COM = [0.0, 0.085, 0.86]

#: Labeler v7's iteration budget (``KinoDynamicSettings`` fields; v8 raised it to 20 / 10 / 5):
#: the tests of a mechanism that v8's extra iterations would also rescue run at it.
V7_BUDGET: dict[str, Any] = {"max_iterations": 5, "torque_slack": 1.1, "consensus_slack": 2.0}


def _zero_step(
    mass: float,
    velocity: list[float],
    com: list[float] | None = None,
    foot: list[float] | None = None,
) -> dict:
    return {
        "motion": "zero_step",
        "stance_foot": "left",
        "stance_foot_pose": foot or FOOT,
        "com_position": com or COM,
        "linear_momentum": [mass * v for v in velocity],
    }


def test_standing_still_is_captured(labeler: CaptureLabeler) -> None:
    res = labeler.label(_zero_step(labeler.robot.mass, [0, 0, 0]))
    assert res.captured is True and res.reason == "captured"


def test_small_push_along_the_foot_is_captured(labeler: CaptureLabeler) -> None:
    res = labeler.label(_zero_step(labeler.robot.mass, [0.15, 0, 0]))
    assert res.captured is True


def test_standing_on_a_tilted_foot_is_captured(labeler: CaptureLabeler) -> None:
    foot = [0.0, 0.085, 0.0, math.radians(10), math.radians(-10), 0.4]
    com = [0.0, 0.085, 0.86]
    assert labeler.label(_zero_step(labeler.robot.mass, [0, 0, 0], com, foot)).captured


def test_lateral_push_of_2_m_per_s_is_dynamics_infeasible(labeler: CaptureLabeler) -> None:
    res = labeler.label(_zero_step(labeler.robot.mass, [0, 2.0, 0]))
    assert res.captured is False
    assert res.reason == "dynamics_infeasible"


@pytest.mark.slow
@pytest.mark.parametrize("azimuth_deg", [0, 90, 180, 270, 45])
def test_zero_step_capture_is_monotone_in_push_magnitude(
    labeler: CaptureLabeler, azimuth_deg: float
) -> None:
    """From a CoM over the foot, a harder push in the same direction is never easier."""
    a = math.radians(azimuth_deg)
    direction = [math.cos(a), math.sin(a), 0.0]
    labels = [
        labeler.label(_zero_step(labeler.robot.mass, [s * d for d in direction])).captured
        for s in np.linspace(0.0, 0.9, 10)
    ]
    assert labels[0] is True and labels[-1] is False
    first_failure = labels.index(False)
    assert all(label is False for label in labels[first_failure:]), labels


def test_mirrored_problem_gets_the_same_label(labeler: CaptureLabeler) -> None:
    m = labeler.robot.mass
    problems = [
        _zero_step(m, [0.2, 0.1, 0.0]),
        _zero_step(m, [0.0, 0.6, 0.0]),
        {
            "motion": "one_step_foot",
            "stance_foot": "left",
            "stance_foot_pose": FOOT,
            "com_position": COM,
            "linear_momentum": [0, -0.5 * m, 0],
            "capture_pose": [0.0, -0.25, 0.0, 0.0, 0.0, 0.0],
        },
    ]
    for raw in problems:
        problem = CaptureProblem.from_dict(raw)
        a, b = labeler.label(problem), labeler.label(problem.mirrored())
        assert (a.captured, a.reason, a.touchdown_s) == (b.captured, b.reason, b.touchdown_s)


#: A sampled v6 test problem (``zero_step-1000-00000-0097``) whose world-frame label changed
#: when the whole problem was turned by 2.555 rad about Z and shifted 2 cm: the |k| bound and
#: the CoM trust region are boxes in the optimiser's axes (benchmarks/label_stability.py).
TURNED_PROBLEM = {
    "motion": "zero_step",
    "stance_foot": "left",
    "stance_foot_pose": [-0.0648291073, -1.7703540068, 0.0963004339, 0.0418138028,
                         -0.2811134630, 1.5056735169],
    "com_position": [-0.0809770539, -1.6654046570, 0.9232875569],
    "linear_momentum": [15.2001178727, 3.4061589735, -2.2344962915],
}  # fmt: skip
TURN = pin.SE3(
    pin.rpy.rpyToMatrix(0.0, 0.0, 2.554955682075896), np.array([-0.0004001881, 0.0211733124, 0.0])
)


def test_a_problem_turned_and_shifted_in_the_world_gets_the_same_label(
    labeler: CaptureLabeler, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Gravity is the only direction the physics knows: carrying the whole problem by a
    rigid motion about Z must not change its label (the features do not change)."""
    problem = CaptureProblem.from_dict(TURNED_PROBLEM)
    turned = problem.moved(TURN)
    a, b = labeler.label(problem), labeler.label(turned)
    assert (a.captured, a.reason, a.touchdown_s) == (b.captured, b.reason, b.touchdown_s)
    assert a.reason == "dynamics_infeasible"
    for quarter in range(1, 4):  # and any other heading, any place
        moved = problem.moved(
            pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, 1.1 * quarter), np.array([2.0, -1.0, 0.3]))
        )
        assert labeler.label(moved).reason == a.reason
    # Labelled in the world frame, as labeler v6 did, the two differ: the test can tell.
    monkeypatch.setattr(labeler_module, "canonical_problem", lambda p: p.canonical())
    assert labeler.label(problem).captured != labeler.label(turned).captured


def test_step_in_the_push_direction_captures_and_against_it_does_not(
    labeler: CaptureLabeler,
) -> None:
    m = labeler.robot.mass
    push = [0.0, -0.5 * m, 0.0]  # to the right, away from the standing left foot
    zero = labeler.label({**_zero_step(m, [0, 0, 0]), "linear_momentum": push})
    assert zero.captured is False
    step = {
        "motion": "one_step_foot",
        "stance_foot": "left",
        "stance_foot_pose": FOOT,
        "com_position": COM,
        "linear_momentum": push,
    }
    along = labeler.label({**step, "capture_pose": [0.0, -0.25, 0.0, 0.0, 0.0, 0.0]})
    against = labeler.label({**step, "capture_pose": [0.0, 0.40, 0.0, 0.0, 0.0, 0.0]})
    assert along.captured is True and along.touchdown_s in (0.2, 0.4, 0.6)
    assert against.captured is False


def test_push_toward_a_wall_is_stopped_by_a_palm_contact_in_the_dynamics(
    labeler: CaptureLabeler,
) -> None:
    """The centroidal dynamics stops a push toward a wall with a palm on it, and cannot
    without it. (The same claim through the full labeler, on a wall where Talos' arm can
    make the contact in time, is the last test of this module.)"""
    robot = labeler.robot
    m = robot.mass
    push = [0.0, 0.5 * m, 0.0]  # toward +y, where the wall is
    problem = CaptureProblem.from_dict(
        {
            "motion": "one_step_palm_same",
            "stance_foot": "left",
            "stance_foot_pose": FOOT,
            "com_position": COM,
            "linear_momentum": push,
            # wall at y = 0.58 m beside the left hand, normal pointing back to the robot (-y)
            "capture_pose": [0.15, 0.58, 0.75, math.pi / 2, math.pi / 2, 0.0],
        }
    )
    state = CentroidalState(np.array(COM), np.array(push), np.zeros(3))
    limits = robot.config.limits
    args = (
        robot.mass,
        state,
        np.array(limits.angular_momentum_max),
        np.array(limits.com_lower_in_foot),
        np.array(limits.com_upper_in_foot),
        CentroidalSettings(),
        QPWorkspace(),
    )
    with_palm = solve_centroidal(capture_schedule(problem, robot, CaptureSettings(), 0.4), *args)
    zero = CaptureProblem.from_dict({**_zero_step(m, [0, 0, 0]), "linear_momentum": push})
    without = solve_centroidal(capture_schedule(zero, robot, CaptureSettings(), None), *args)
    assert with_palm.found and with_palm.at_rest
    assert not without.at_rest
    palm_force = with_palm.trajectory.forces[:, 1].sum(axis=1)  # (N+1, 3)
    assert palm_force[:, 1].min() < -50.0  # the wall pushes back along -y [N]


def _palm_on_a_wall_beside(
    labeler: CaptureLabeler, push_mps: float, wall_m: float, elevation_deg: float
) -> dict:
    """Left-stance palm problem: a wall ``wall_m`` beside the left shoulder (normal -y), the
    palm where the ray of ``elevation_deg`` (lateral, from the shoulder) meets it, pushed
    toward it (+y) at ``push_mps`` (tests/palm_problems.py)."""
    return palm_on_a_wall(labeler.robot, "left", push_mps, wall_m, elevation_deg).to_dict()


@pytest.mark.parametrize(
    ("push_mps", "wall_m", "elevation_deg"), [(0.1, 0.25, -65.0), (0.25, 0.25, -70.0)]
)
def test_a_robot_that_stands_can_also_touch_a_wall_beside_it(
    labeler: CaptureLabeler, push_mps: float, wall_m: float, elevation_deg: float
) -> None:
    """Touching a reachable wall must not make a robot that can stand fall: the palm capture
    is found and the palm is on the wall at touch-down. Before labeler v2 (d9d088a) the first
    case failed on the wrist torque (1.10x its limit, the torque rows held at 100 %). The
    second case of v2, (0.2, 0.2, -70), fails since joint speeds are bounded (the wrist,
    at its 1.76 rad/s, reaches the wall only at 0.6 s, and then needs 1.09x its torque):
    docs/design.md, "Known limits"."""
    problem = _palm_on_a_wall_beside(labeler, push_mps, wall_m, elevation_deg)
    zero = labeler.label({**problem, "motion": "zero_step", "capture_pose": None})
    palm = labeler.label(problem)
    assert zero.captured is True
    assert palm.captured is True, palm.attempts
    # the hard touch-down row puts the palm on the wall, not within the 1 cm tolerance
    assert palm.residuals["touchdown_error"] <= 2e-3
    assert palm.residuals["contact_error"] <= 2e-3


def _joint_speeds(robot: RobotModel, q: np.ndarray, dt: float) -> np.ndarray:
    """Joint speeds between knots, recomputed from the configurations alone [rad/s]."""
    return np.array(
        [pin.difference(robot.model, q[i], q[i + 1])[6:] / dt for i in range(len(q) - 1)]
    )


def test_a_captured_palm_motion_keeps_every_joint_within_its_speed_limit(
    labeler: CaptureLabeler,
) -> None:
    """The arm swings to the wall as fast as its wrist allows (such swings ran at up to
    2.18x the URDF limits before the limits were enforced), and no faster."""
    robot = labeler.robot
    palm = labeler.label(_palm_on_a_wall_beside(labeler, 0.1, 0.25, -65.0), keep_trajectories=True)
    assert palm.captured is True, palm.attempts
    assert palm.motion_result is not None and palm.motion_result.whole_body is not None
    speeds = _joint_speeds(robot, palm.motion_result.whole_body.q, labeler.settings.dt)
    ratio = np.max(np.abs(speeds) / robot.v_max)
    assert 0.99 < ratio <= 1.0 + 1e-3  # the bound is active, and holds
    assert palm.residuals["joint_velocity_ratio"] == pytest.approx(ratio, abs=1e-6)


@pytest.fixture(scope="module")
def slow_labeler() -> CaptureLabeler:
    """Talos with joint speeds capped at a tenth of the URDF limits."""
    config = load_robot_config("talos")
    slow = dataclasses.replace(
        config, limits=dataclasses.replace(config.limits, velocity_scale=0.1)
    )
    return CaptureLabeler(load_robot(slow))


def test_an_arm_too_slow_to_reach_the_wall_in_time_does_not_capture_with_it(
    slow_labeler: CaptureLabeler,
) -> None:
    """With joint speeds capped at a tenth of the URDF limits, the same wall cannot be
    touched by the last touch-down time (0.6 s), while standing needs no speed at all."""
    labeler = slow_labeler
    problem = _palm_on_a_wall_beside(labeler, 0.2, 0.2, -70.0)
    zero = labeler.label({**problem, "motion": "zero_step", "capture_pose": None})
    palm = labeler.label(problem)
    assert zero.captured is True
    assert palm.captured is False
    assert {reason for _, reason in palm.attempts} == {"kinematics_unreachable"}


def test_a_push_toward_a_wall_is_captured_with_a_palm_on_it_and_not_without(
    labeler: CaptureLabeler,
) -> None:
    """The full labeler (whole body, torques, speeds): a 0.3 m/s push toward a wall 0.25 m
    beside the left shoulder topples the robot on its one foot, and is stopped by putting the
    left palm on the wall, which then pushes back (found by a sweep of pushes, walls and palm
    heights; at 0.25 m/s both capture)."""
    problem = _palm_on_a_wall_beside(labeler, 0.3, 0.25, -70.0)
    zero = labeler.label({**problem, "motion": "zero_step", "capture_pose": None})
    palm = labeler.label(problem, keep_trajectories=True)
    assert zero.captured is False and zero.reason == "dynamics_infeasible"
    assert palm.captured is True, palm.attempts
    assert palm.motion_result is not None and palm.motion_result.centroidal is not None
    palm_force = palm.motion_result.centroidal.forces[:, 1].sum(axis=1)  # (N+1, 3) [N]
    assert palm_force[:, 1].min() < -50.0  # the wall pushes the robot back along -y


def test_the_same_side_palm_known_answers_hold_for_the_problem_and_its_mirror_image(
    labeler: CaptureLabeler,
) -> None:
    """The same-side palm's known answers (tests/palm_problems.py, also the shipped model's):
    a push toward the wall stopped by the palm, standing still with it, and a push away from
    the wall, toward the unsupported side, that the contact cannot stop; each mirror image
    (standing on the right foot, the right palm on a wall at -y) gets the same label."""
    problems = [palm_on_a_wall(labeler.robot, "left", *case[:3]) for case in SAME_SIDE_KNOWN_LABELS]
    results = [labeler.label(problem) for problem in problems]
    for case, problem, result in zip(SAME_SIDE_KNOWN_LABELS, problems, results, strict=True):
        assert result.captured is case[3], (case, result.attempts)
        mirrored = labeler.label(problem.mirrored())
        assert (mirrored.captured, mirrored.touchdown_s) == (result.captured, result.touchdown_s)
    assert results[0].touchdown_s == pytest.approx(0.2), results[0].attempts
    assert results[2].reason == "dynamics_infeasible"


def test_the_free_arm_stops_a_push_away_from_the_standing_foot_on_a_wall_beside_it(
    labeler: CaptureLabeler,
) -> None:
    """Standing on the left foot, a 0.3 m/s push to the right (toward the unsupported side)
    topples the robot, and putting the right palm on a wall 0.25 m beside the right shoulder
    stops it at the first touch-down; the mirror image gets the same label. Standing still
    with that palm contact is capturable, and the same contact cannot stop a 0.6 m/s push the
    other way, away from the wall (found by a sweep of pushes, walls and palm heights;
    tests/palm_problems.py, also the shipped model's known answers)."""
    problems = [
        opposite_palm_on_a_wall(labeler.robot, *case[:3]) for case in OPPOSITE_SIDE_KNOWN_LABELS
    ]
    results = [labeler.label(problem) for problem in problems]
    for case, result in zip(OPPOSITE_SIDE_KNOWN_LABELS, results, strict=True):
        assert result.captured is case[3], (case, result.attempts)
    (toward, palm), (away, away_result) = (problems[0], results[0]), (problems[2], results[2])
    assert toward.linear_momentum[1] < 0 < away.linear_momentum[1]  # the cases in order
    zero = labeler.label({**toward.to_dict(), "motion": "zero_step", "capture_pose": None})
    assert zero.captured is False and zero.reason == "dynamics_infeasible"
    assert palm.touchdown_s == pytest.approx(0.2), palm.attempts
    mirrored = labeler.label(toward.mirrored())
    assert (mirrored.captured, mirrored.touchdown_s) == (palm.captured, palm.touchdown_s)
    assert away_result.reason == "dynamics_infeasible"


def test_the_pushed_velocity_is_given_and_the_motion_slows_it_within_the_limits(
    slow_labeler: CaptureLabeler,
) -> None:
    """The velocity right after a push is the problem's, not the motion's: over the capped
    limits it is recorded, not rejected, and from the first knot on every joint is within."""
    robot = slow_labeler.robot
    res = slow_labeler.label(_zero_step(robot.mass, [0.35, 0.0, 0.0]))
    assert res.captured is True, res.reason
    assert res.residuals["initial_velocity_ratio"] > 1.0
    assert res.residuals["joint_velocity_ratio"] <= 1.0 + 1e-3


def test_a_torque_just_over_its_limit_is_iterated_on_not_rejected(
    labeler: CaptureLabeler,
) -> None:
    """A zero-step sample of the test set (seed 1000, ``zero_step-1000-00001-0183``) whose
    strict label ends at 1.003x a joint's torque limit: the torque rows are linearised about
    the previous motion, and one more iteration (4 in all) brings it to 0.99x. Without
    ``torque_slack`` it is a ``torque_limit``. (Without the knot QPs' torque rows: with them
    it captures either way.) Found again for labeler v7: the case of v6 (1.05x -> 0.94x)
    captures under both settings once labelled in the sole's heading frame."""
    problem = {
        "motion": "zero_step",
        "stance_foot": "left",
        "stance_foot_pose": [0.8640773227922192, -0.03130015522845975, 0.08860882073718945,
                             -0.03407655886896328, -0.38780123987254267, 1.20339892662488],
        "com_position": [0.7669231701697752, -0.09636046140491736, 0.8017320348279212],
        "linear_momentum": [-1.8291361311501801, 6.8959297015001395, -2.166753775945305],
    }  # fmt: skip
    no_rows = dataclasses.replace(KinematicsSettings(), torque_rows=False)
    slack = KinoDynamicSettings(kinematics=no_rows)
    strict_torque = dataclasses.replace(slack, torque_slack=1.0)
    strict = CaptureLabeler(
        labeler.robot, dataclasses.replace(CaptureSettings(), optimizer=strict_torque)
    )
    rejected = strict.label(problem)
    iterated = CaptureLabeler(
        labeler.robot, dataclasses.replace(CaptureSettings(), optimizer=slack)
    ).label(problem)
    assert rejected.reason == "torque_limit" and rejected.residuals["torque_ratio"] > 1.0
    assert iterated.captured is True and iterated.iterations > 3
    assert iterated.residuals["torque_ratio"] <= 1.0


def test_a_palm_that_cannot_meet_its_pose_in_time_is_judged_on_the_miss(
    labeler: CaptureLabeler,
) -> None:
    """A sampled palm problem (test set, seed 1000, sample 00000-0001) whose arm cannot put
    the palm exactly on its pose by 0.2 s at its joints' speed limits: the knot's hard rows are
    met as closely as the bounds allow (3.4 mm short), the motion goes on and its checks decide.
    Labeler v3.1 stopped there and left the label undecided (``captured`` null), as it did
    190 of 5,000 palm labels."""
    problem = {
        "motion": "one_step_palm_same",
        "stance_foot": "left",
        "stance_foot_pose": [
            0.703992268101389, -0.15236021074885242, -0.15616679792989177,
            0.1303897852015792, -0.12784305143691285, 2.588258475025494,
        ],
        "com_position": [0.6316533177649084, -0.11925528816376971, 0.5687690881369951],
        "linear_momentum": [4.900442405259201, 1.580075394666134, 1.5472634568098615],
        "capture_pose": [
            0.41038182927469696, -0.46846729691380107, 0.7091250857436713,
            0.0, 1.5334264569651963, 1.3719048322638163,
        ],
    }  # fmt: skip
    res = labeler.label(problem)
    assert res.captured is False
    assert "solver_failed" not in {reason for _, reason in res.attempts}


def test_arm_torques_of_a_step_are_held_by_the_knot_torque_rows(
    labeler: CaptureLabeler,
) -> None:
    """A one-step foot sample of the test set (``one_step_foot-1000-00015-0054``) that labeler
    v3.2 rejected as ``torque_limit`` at 1.98x a limit: the accelerations the kinematics chose
    needed torques no contact force could supply. With the joint-torque rows in the knot QPs
    (``KinematicsSettings.torque_rows``) the same step captures within the limits. Both run at
    labeler v7's iteration budget (:data:`V7_BUDGET`): v8's larger budget iterates on past the
    torque miss, so the rows' effect is shown where they alone decide."""
    problem = {
        "motion": "one_step_foot",
        "stance_foot": "left",
        "stance_foot_pose": [
            1.5830185166589992, 1.6563247557654193, -0.20750485520530054,
            -0.08039719379168733, 0.08298788836396356, 2.1941115953394625,
        ],
        "com_position": [1.633148448657214, 1.7502623607993184, 0.6473455910161241],
        "linear_momentum": [-13.225975293430425, 19.005916357230348, 6.364330701721041],
        "capture_pose": [
            1.6920811551864283, 2.104214631602589, -0.1826677763533729,
            0.3531108415850337, -0.0495860073711487, 1.9323122075403127,
        ],
    }  # fmt: skip
    v7 = KinoDynamicSettings(**V7_BUDGET)
    without_rows = dataclasses.replace(
        v7, kinematics=dataclasses.replace(v7.kinematics, torque_rows=False)
    )
    old = CaptureLabeler(
        labeler.robot, dataclasses.replace(CaptureSettings(), optimizer=without_rows)
    ).label(problem)
    new = CaptureLabeler(labeler.robot, dataclasses.replace(CaptureSettings(), optimizer=v7)).label(
        problem
    )
    assert old.reason == "torque_limit" and old.residuals["torque_ratio"] > 1.5
    assert new.captured is True, new.reason
    assert new.residuals["torque_ratio"] <= 1.0


def test_a_palm_capture_whose_arm_swing_carries_more_momentum_than_the_bound(
    labeler: CaptureLabeler,
) -> None:
    """A sampled palm problem (``one_step_palm_same-1000-00003-0066``, test set): the arm
    reaching the wall carries 8-13 kg m^2/s of angular momentum. With the dynamics' ``|k|``
    held at ``angular_momentum_max`` = [5, 5, 3] kg m^2/s in every pass (labeler v4.1) the two
    never agree (``no_consensus``, 0.048 m^2/s apart); with the bound raised to what the
    kinematics carries in the consensus passes, they agree and the motion passes every check
    (the forces explain the base motion, torques within limits): captured at 0.4 s, with the
    dynamics' momentum over the plain bound."""
    problem = {
        "motion": "one_step_palm_same",
        "stance_foot": "left",
        "stance_foot_pose": [
            -1.4965193029993755, 1.942828342332982, -0.24917130334391385,
            -0.24032555207566506, 0.14283283601466598, 1.0940333491919443,
        ],
        "com_position": [-1.4945878969752477, 1.9121489231401256, 0.5648084988280226],
        "linear_momentum": [2.4912463015061186, 12.689729594514086, -5.535976436992561],
        "capture_pose": [
            -1.6438795431477247, 2.257454683714514, 0.5882679871414179,
            3.141592653589793, 1.5474947765802696, 2.005130944310407,
        ],
    }  # fmt: skip
    k_max = np.array(labeler.robot.config.limits.angular_momentum_max)
    plain = KinoDynamicSettings(
        centroidal=CentroidalSettings(angular_momentum_follows_kinematics=False)
    )
    held = CaptureLabeler(
        labeler.robot, dataclasses.replace(CaptureSettings(), optimizer=plain)
    ).label(problem)
    assert held.captured is False and held.reason == "no_consensus"
    assert held.residuals["consensus_angular"] > 0.02
    res = labeler.label(problem, keep_trajectories=True)
    assert res.captured is True and res.touchdown_s == pytest.approx(0.4)
    assert res.motion_result is not None and res.motion_result.centroidal is not None
    k = np.abs(res.motion_result.centroidal.angular_momentum).max(axis=0)
    assert np.any(k > k_max + 1.0), k
    assert res.residuals["consensus_angular"] <= 0.02


def test_a_knot_keeps_its_torque_rows_while_its_contacts_drift_less_than_2_mm(
    labeler: CaptureLabeler, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A sampled palm problem (``one_step_palm_same-1000-00003-0013``, test set, right
    stance): with the knot QPs' torque rows the held contacts drift a fraction of a millimetre
    a knot. When knots drifting more than 0.1 mm were tracked again without their rows
    (labeler v5), a shoulder ended over its torque limit (``torque_limit``); allowed up to
    2 mm (the motion's contact tolerance is 5 mm), the rows stay and the step captures at
    0.4 s within the torque limits and with its contacts held. At labeler v7's iteration
    budget (:data:`V7_BUDGET`): with v8's the strict labeler also captures, at 0.6 s after 11
    iterations."""
    from capgen.kinodynamics import whole_body

    problem = {
        "motion": "one_step_palm_same",
        "stance_foot": "right",
        "stance_foot_pose": [
            -1.5264881581653968, 1.7541614257597966, 0.2570624350917428,
            0.2430511750512349, -0.15791330646367197, 3.0441247119859787,
        ],
        "com_position": [-1.4782591027728724, 1.7498215096532848, 1.014322604234788],
        "linear_momentum": [14.82860996417883, -23.108866514086774, -5.155883223485772],
        "capture_pose": [
            -1.2305098798559042, 2.239509974997936, 1.0878798377995853,
            3.141592653589793, 1.43556573840642, 0.768450644971708,
        ],
    }  # fmt: skip
    v7 = dataclasses.replace(labeler.settings, optimizer=KinoDynamicSettings(**V7_BUDGET))
    res = CaptureLabeler(labeler.robot, v7).label(problem)
    assert res.captured is True and res.touchdown_s == pytest.approx(0.4)
    assert res.residuals["torque_ratio"] <= 1.0
    assert res.residuals["contact_error"] <= labeler.settings.optimizer.tol_contact
    monkeypatch.setattr(whole_body, "_ROWS_CONTACT_DRIFT", 1e-4)
    strict = CaptureLabeler(labeler.robot, v7).label(problem)
    assert strict.captured is False
    assert "torque_limit" in {reason for _, reason in strict.attempts}


def test_a_swinging_foot_slowed_by_the_momentum_tracking_reaches_its_pose_at_weight_300(
    labeler: CaptureLabeler,
) -> None:
    """A one-step foot sample of the test set (``one_step_foot-1000-00000-0162``, right
    stance). With the swinging foot weighted as the palms (``w_swing_foot`` = 100, labeler
    v8) the kinematics, weighed against the momentum and CoM tracking, leaves the foot 1.4 cm
    short of its touch-down pose at 0.4 s (tolerance 1 cm) although no joint is at its speed
    limit: ``kinematics_unreachable``, a limit of the tracking weights and not of the robot.
    At labeler v9's 300 the same step lands within tolerance and passes every check."""
    problem = {
        "motion": "one_step_foot",
        "stance_foot": "right",
        "stance_foot_pose": [
            -0.9623503478988189, -1.9197630460008592, -0.08311442919149539,
            0.10020584185585789, -0.335321834159429, 1.5294379985128135,
        ],
        "com_position": [-1.0064875303471748, -1.8666398341855475, 0.7707541230674799],
        "linear_momentum": [22.025687414628663, -10.723211166232197, 14.323423226254176],
        "capture_pose": [
            -1.2245405260525901, -2.2091698712135583, -0.15195329782707956,
            0.2599506168926297, -0.32624506169100637, 1.2676386107136641,
        ],
    }  # fmt: skip
    optimizer = KinoDynamicSettings()
    assert optimizer.kinematics.w_swing_foot == 300.0
    as_palms = dataclasses.replace(
        optimizer, kinematics=dataclasses.replace(optimizer.kinematics, w_swing_foot=100.0)
    )
    old = CaptureLabeler(
        labeler.robot, dataclasses.replace(CaptureSettings(), optimizer=as_palms)
    ).label(problem)
    assert old.reason == "kinematics_unreachable"
    assert old.attempts[1] == (0.4, "kinematics_unreachable")
    assert 0.012 < old.residuals["touchdown_error"] < 0.02
    assert old.residuals["joint_velocity_ratio"] < 0.9
    new = labeler.label(problem)
    assert new.captured is True and new.touchdown_s == pytest.approx(0.4), new.reason
    assert new.residuals["touchdown_error"] <= 0.01
    assert new.residuals["contact_error"] <= 5e-3
    assert new.residuals["torque_ratio"] <= 1.0


def test_the_foot_swing_weight_changes_no_palm_label(labeler: CaptureLabeler) -> None:
    """Labeler v9 changed only the swinging foot's weight: in a palm motion no foot swings
    (the stance foot is held, the other one free), so a palm label is the same number for
    number whatever ``w_swing_foot`` is (to rounding: in one process the residuals of one
    problem move in their 9th-15th digit from label to label). That is why the palm data
    sets labelled at v8 are v9 labels."""
    problem = _palm_on_a_wall_beside(labeler, 0.25, 0.25, -70.0)
    optimizer = KinoDynamicSettings()
    other = dataclasses.replace(
        optimizer, kinematics=dataclasses.replace(optimizer.kinematics, w_swing_foot=1.0)
    )
    a = labeler.label(problem)
    settings = dataclasses.replace(CaptureSettings(), optimizer=other)
    b = CaptureLabeler(labeler.robot, settings).label(problem)
    assert a.captured is True
    assert (a.reason, a.attempts, a.iterations) == (b.reason, b.attempts, b.iterations)
    assert a.residuals.keys() == b.residuals.keys()
    for key, value in a.residuals.items():
        assert b.residuals[key] == pytest.approx(value, rel=1e-6, abs=1e-9), key


def test_a_foot_step_that_weight_300_drives_over_a_torque_limit_captures_at_the_retry_weight(
    labeler: CaptureLabeler,
) -> None:
    """A one-step foot sample of the test set (``one_step_foot-1000-00000-0120``, left
    stance, pushed at 1.0 m/s to the left). At labeler v9's single weight (``w_swing_foot`` =
    300) the step at 0.2 s ends over a joint's torque limit and the later touch-downs are
    dynamically infeasible: a negative. The foot path weighted at 100 (labeler v8's weight,
    v10's retry) makes the same step within every limit. A negative means that the search
    found no motion, so v10 tries both weights before it says so."""
    problem = {
        "motion": "one_step_foot",
        "stance_foot": "left",
        "stance_foot_pose": [
            0.07720695362184138, 0.21900294586770075, -0.11248278863809757,
            -0.13130141311391222, -0.03774103219645516, -2.949375962755772,
        ],
        "com_position": [0.09781960472067196, 0.29880214778563985, 0.6184755913822674],
        "linear_momentum": [8.033489770150434, 54.711302813618055, -18.125377134995233],
        "capture_pose": [
            0.2857160548903655, 0.7180259460272047, -0.07921319266670719,
            -0.10198100113399317, 0.3880509288449115, -2.6875765749566223,
        ],
    }  # fmt: skip
    assert labeler.settings.foot_swing_retry_weights == (100.0,)
    single = CaptureLabeler(
        labeler.robot, dataclasses.replace(labeler.settings, foot_swing_retry_weights=())
    ).label(problem)
    assert single.captured is False and single.reason == "torque_limit"
    assert single.attempts == (
        (0.2, "torque_limit"),
        (0.4, "dynamics_infeasible"),
        (0.6, "dynamics_infeasible"),
    )
    union = labeler.label(problem)
    assert union.captured is True and union.touchdown_s == pytest.approx(0.2), union.reason
    # the first pass, then the retry of the one touch-down a whole-body check rejected
    assert union.attempts == (*single.attempts, (0.2, "feasible"))
    assert union.residuals["torque_ratio"] <= 1.0
    assert union.residuals["touchdown_error"] <= 0.01
    assert union.residuals["contact_error"] <= 5e-3
    assert union.residuals["joint_velocity_ratio"] <= 1.0


def test_a_foot_push_far_past_any_capture_is_rejected_by_the_dynamics_and_not_retried(
    labeler: CaptureLabeler,
) -> None:
    """2.5 m/s to the right with the step to the left: every touch-down is dynamically
    infeasible, a verdict the swinging foot's weight cannot change, so it is not solved
    again at the retry weight (the search order itself: ``test_labeler_search.py``)."""
    far = {
        "motion": "one_step_foot",
        "stance_foot": "left",
        "stance_foot_pose": FOOT,
        "com_position": COM,
        "linear_momentum": [0.0, -2.5 * labeler.robot.mass, 0.0],
        "capture_pose": [0.0, 0.40, 0.0, 0.0, 0.0, 0.0],
    }
    result = labeler.label(far)
    assert result.captured is False
    assert result.attempts == tuple(
        (t, "dynamics_infeasible") for t in labeler.settings.touchdown_times
    )


@pytest.mark.parametrize("weight", [0.0, -100.0, math.inf, math.nan])
def test_a_retry_weight_that_is_not_positive_is_refused_naming_the_field(weight: float) -> None:
    with pytest.raises(ValueError, match="foot_swing_retry_weights"):
        CaptureSettings(foot_swing_retry_weights=(weight,))
