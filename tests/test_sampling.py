"""Sampling: determinism per seed, independent shards, every problem valid and inside its ranges."""

from __future__ import annotations

from dataclasses import asdict, replace

import numpy as np
import pytest

from capgen.capture.problem import CaptureMotion, CaptureProblem
from capgen.features import rotations_from_rpy
from capgen.projection import arm_model, heading_frame
from capgen.robot import RobotModel
from capgen.sampling import (
    SamplingConfig,
    SamplingConfigError,
    com_box_in_foot,
    reachable_foot_grid,
    sample_palm_capture,
    sample_problems,
    sampling_cut,
    shard_seeds,
)

N = 200


@pytest.fixture(scope="module")
def sampled(talos: RobotModel) -> dict[CaptureMotion, list[CaptureProblem]]:
    """``N`` problems per motion from one seed each."""
    return {
        m: sample_problems(talos, m, N, np.random.default_rng(s))
        for m, s in zip(CaptureMotion, shard_seeds(5, 4), strict=True)
    }


def _tilt_deg(poses: np.ndarray) -> np.ndarray:
    """Angle of each pose's Z axis from world Z [deg]."""
    return np.degrees(np.arccos(np.clip(rotations_from_rpy(poses[:, 3:])[:, 2, 2], -1, 1)))


def test_same_seed_same_problems_and_shards_differ(talos: RobotModel) -> None:
    seeds = shard_seeds(42, 3)
    assert len(seeds) == 3
    again = shard_seeds(42, 3)
    for motion in (CaptureMotion.ZERO_STEP, CaptureMotion.ONE_STEP_PALM_SAME):
        a = sample_problems(talos, motion, 5, np.random.default_rng(seeds[0]))
        b = sample_problems(talos, motion, 5, np.random.default_rng(again[0]))
        c = sample_problems(talos, motion, 5, np.random.default_rng(seeds[1]))
        assert a == b
        assert sample_problems(talos, motion.value, 5, np.random.default_rng(seeds[0])) == a
        assert all(p.com_position != q.com_position for p, q in zip(a, c, strict=True))


def test_problems_are_valid_and_of_their_motion(
    sampled: dict[CaptureMotion, list[CaptureProblem]],
) -> None:
    for motion, problems in sampled.items():
        assert len(problems) == N
        assert all(CaptureProblem.from_dict(p.to_dict()) == p for p in problems)
        assert all(p.motion is motion for p in problems)
        assert all((p.capture_pose is not None) == motion.is_one_step for p in problems)
        share_left = np.mean([p.stance_foot == "left" for p in problems])
        assert 0.35 < share_left < 0.65


def test_stance_com_and_momentum_inside_ranges(
    talos: RobotModel, sampled: dict[CaptureMotion, list[CaptureProblem]]
) -> None:
    cfg = SamplingConfig()
    limits = talos.config.limits
    lower = np.array(limits.com_lower_in_foot) * [cfg.com_xy_scale, cfg.com_xy_scale, 1.0]
    upper = np.array(limits.com_upper_in_foot) * [cfg.com_xy_scale, cfg.com_xy_scale, 1.0]
    for problems in sampled.values():
        stance = np.array([p.stance_foot_pose for p in problems])
        assert _tilt_deg(stance).max() <= cfg.stance_tilt_max_deg + 1e-9
        assert _tilt_deg(stance).max() > 0.8 * cfg.stance_tilt_max_deg
        for p in problems:
            frame = heading_frame(p.stance_foot_pose)
            com = frame.rotation.T @ (np.array(p.com_position) - frame.translation)
            com[1] *= 1.0 if p.stance_foot == "left" else -1.0  # the box is the left foot's
            assert np.all(com >= lower - 1e-9) and np.all(com <= upper + 1e-9)
        momentum = np.array([p.linear_momentum for p in problems])
        magnitude = np.linalg.norm(momentum, axis=1)
        assert magnitude.max() <= talos.mass * cfg.momentum_per_mass_max_mps
        assert magnitude.max() > 0.9 * talos.mass
        elevation = np.degrees(np.arcsin(momentum[:, 2] / magnitude))
        assert np.abs(elevation).max() <= cfg.momentum_elevation_max_deg + 1e-9


def test_foot_captures_on_the_free_side_within_depth_and_tilt(
    sampled: dict[CaptureMotion, list[CaptureProblem]],
) -> None:
    cfg = SamplingConfig()
    for p in sampled[CaptureMotion.ONE_STEP_FOOT]:
        assert p.capture_pose is not None
        frame = heading_frame(p.stance_foot_pose)
        local = frame.rotation.T @ (np.array(p.capture_pose[:3]) - frame.translation)
        lateral = local[1] if p.stance_foot == "right" else -local[1]
        assert 0.15 - 1e-9 <= lateral <= 0.45 + 1e-9
        assert -0.3 - 1e-9 <= local[0] <= 0.5 + 1e-9
        assert abs(local[2]) <= cfg.foot_depth_max_m + 1e-9
    poses = np.array([p.capture_pose for p in sampled[CaptureMotion.ONE_STEP_FOOT]])
    assert _tilt_deg(poses).max() <= cfg.capture_tilt_max_deg + 1e-9


def _palm_ray(talos: RobotModel, p: CaptureProblem) -> tuple[str, np.ndarray, float, float, float]:
    """Arm side, shoulder-palm vector (world) and its depth [m], elevation and azimuth toward
    the arm's side [deg] in the stance sole's heading frame, of a palm capture problem."""
    assert p.capture_pose is not None
    same = p.motion is CaptureMotion.ONE_STEP_PALM_SAME
    side = p.stance_foot if same else ("right" if p.stance_foot == "left" else "left")
    arm = arm_model(talos, f"{side}_palm")
    to_palm = np.array(p.capture_pose[:3]) - arm.shoulder_in_world(
        p.stance_foot_pose, p.com_position
    )
    local = heading_frame(p.stance_foot_pose).rotation.T @ to_palm
    depth = float(np.linalg.norm(local))
    elevation = float(np.degrees(np.arcsin(local[2] / depth)))
    azimuth = float(np.degrees(np.arctan2((1.0 if side == "left" else -1.0) * local[1], local[0])))
    return side, to_palm, depth, elevation, azimuth


@pytest.mark.parametrize(
    "motion", [CaptureMotion.ONE_STEP_PALM_SAME, CaptureMotion.ONE_STEP_PALM_OPPOSITE]
)
def test_palm_captures_on_walls_within_reach(
    talos: RobotModel, sampled: dict[CaptureMotion, list[CaptureProblem]], motion: CaptureMotion
) -> None:
    cfg = SamplingConfig()
    reach = talos.config.reach
    assert reach is not None and reach.palm_rays
    for p in sampled[motion]:
        assert p.capture_pose is not None
        side, to_palm, depth, _, _ = _palm_ray(talos, p)
        assert reach.palm_distance[0] - 1e-9 <= depth <= reach.palm_distance[1] + 1e-9
        R = rotations_from_rpy(np.array([p.capture_pose[3:]]))[0]
        assert R[:, 2] @ to_palm < 0.0  # the normal faces the shoulder
        assert abs(R[2, 2]) <= np.sin(np.radians(cfg.capture_tilt_max_deg)) + 1e-9  # a wall
        lateral = (heading_frame(p.stance_foot_pose).rotation.T @ to_palm)[1]
        assert lateral * (1.0 if side == "left" else -1.0) >= -1e-9  # on the arm's side


def test_palm_captures_lie_on_reachable_rays_within_their_depths(talos: RobotModel) -> None:
    reach = talos.config.reach
    assert reach is not None and reach.palm_rays
    table = {(e, a): (near, far) for e, a, near, far in reach.palm_rays}
    seen = set()
    for motion, seed in ((CaptureMotion.ONE_STEP_PALM_SAME, 1), ("one_step_palm_opposite", 2)):
        for p in sample_problems(talos, motion, 25, np.random.default_rng(seed)):
            _, _, depth, elevation, azimuth = _palm_ray(talos, p)
            key = (round(elevation / 2.5) * 2.5, round(azimuth / 2.5) * 2.5)
            assert abs(key[0] - elevation) < 1e-6 and abs(key[1] - azimuth) < 1e-6
            assert key in table, f"ray {key} is not in the reachable fan"
            near, far = table[key]
            assert near - 1e-9 <= depth <= far + 1e-9
            seen.add(key)
    assert len(seen) > 20  # uniform over the table's 72 rays, not one of them


def test_palm_sampler_without_a_table_draws_from_the_whole_fan(talos: RobotModel) -> None:
    cfg = SamplingConfig()
    arm = arm_model(talos, "left_palm")
    rng = np.random.default_rng(3)
    stance, com = np.zeros(6), np.array([0.0, 0.0, 0.87])
    to_palm = np.array(
        [sample_palm_capture(arm, stance, com, rng, cfg)[:3] for _ in range(50)]
    ) - arm.shoulder_in_world(stance, com)
    depths = np.linalg.norm(to_palm, axis=1)
    assert depths.min() >= cfg.palm_depth_min_m - 1e-9 and depths.max() <= arm.reach_m + 1e-9
    # rays above the horizontal, which the measured Talos table leaves out, are drawn too
    assert np.degrees(np.arcsin(to_palm[:, 2] / depths)).max() > 0.0


def test_config_checks_its_ranges() -> None:
    with pytest.raises(SamplingConfigError, match="'stance_tilt_max_deg': must be in"):
        SamplingConfig(stance_tilt_max_deg=120.0)
    with pytest.raises(SamplingConfigError, match="'com_xy_scale'"):
        SamplingConfig(com_xy_scale=0.0)
    with pytest.raises(SamplingConfigError, match="'foot_depth_max_m': must be a finite range"):
        SamplingConfig(foot_depth_max_m=-0.1)
    with pytest.raises(SamplingConfigError, match="'stance_xy_range_m'"):
        SamplingConfig(stance_xy_range_m=float("nan"))
    with pytest.raises(SamplingConfigError, match="'palm_depth_min_m'"):
        SamplingConfig(palm_depth_min_m=-1.0)


def test_com_and_foot_captures_inside_the_measured_reach(talos: RobotModel, g1: RobotModel) -> None:
    """The CoM box is cut to the one cap-reach measured (G1's optimiser bound starts lower
    than the CoM height it can hold), the foot grid to its measured offsets; on Talos the
    cut changes nothing, so its samples (and the v10 data set's) are the same as before."""
    cfg = SamplingConfig()
    for robot in (talos, g1):
        reach = robot.config.reach
        assert reach is not None
        lower, upper = com_box_in_foot(robot, cfg)
        assert np.all(lower >= np.array(reach.com_lower_in_foot) - 1e-12)
        assert np.all(upper <= np.array(reach.com_upper_in_foot) + 1e-12)
        problems = sample_problems(
            robot, CaptureMotion.ONE_STEP_FOOT, 200, np.random.default_rng(1)
        )
        for p in problems:
            frame = heading_frame(p.stance_foot_pose)
            com = frame.rotation.T @ (np.array(p.com_position) - frame.translation)
            com[1] *= 1.0 if p.stance_foot == "left" else -1.0  # the box is the left foot's
            assert np.all(com >= lower - 1e-9) and np.all(com <= upper + 1e-9)
            step = frame.rotation.T @ (np.array(p.capture_pose[:3]) - frame.translation)
            lateral = step[1] * (-1.0 if p.stance_foot == "left" else 1.0)  # toward the free side
            assert reach.foot_forward[0] - 1e-9 <= step[0] <= reach.foot_forward[1] + 1e-9
            assert reach.foot_lateral[0] - 1e-9 <= lateral <= reach.foot_lateral[1] + 1e-9
    limits = g1.config.limits
    assert limits.com_lower_in_foot[2] < g1.config.reach.com_lower_in_foot[2]  # cut on G1
    lower, upper = com_box_in_foot(talos, cfg)  # not on Talos
    scale = np.array([cfg.com_xy_scale, cfg.com_xy_scale, 1.0])
    assert np.array_equal(lower, np.array(talos.config.limits.com_lower_in_foot) * scale)
    assert np.array_equal(upper, np.array(talos.config.limits.com_upper_in_foot) * scale)
    assert reachable_foot_grid(talos, cfg.foot_grid) == cfg.foot_grid
    # What the config hash sees: nothing for Talos, the cut box and grid for G1.
    assert sampling_cut(asdict(talos.config)) is None
    cut = sampling_cut(asdict(g1.config))
    assert cut is not None and cut["com_lower_in_foot"][2] == g1.config.reach.com_lower_in_foot[2]
    assert 0.5 not in cut["foot_forward_m"] and -0.3 in cut["foot_forward_m"]
    # A grid with no offset the robot reaches is refused by name.
    far = replace(cfg.foot_grid, lateral_m=(1.5,))
    with pytest.raises(SamplingConfigError, match=r"foot_grid\.lateral_m.*measured reach"):
        reachable_foot_grid(talos, far)
