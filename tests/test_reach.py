"""cap-reach: the robot's reach measured with its kinematics, written into its config."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from capgen.kinodynamics.optimizer import KinoDynamicSettings
from capgen.kinodynamics.whole_body import KinematicsSettings
from capgen.projection import PalmFan
from capgen.reach import (
    _largest_run,
    com_reachable,
    estimate_com_box,
    estimate_palm_rays,
    foot_reachable,
    palm_reach_grid,
    write_reach,
)
from capgen.robot import RobotModel, RobotReach, load_robot_config
from capgen.robot.robot_config import DEFAULT_CONF_DIR
from workflows.reach import run

SETTINGS = KinematicsSettings()


def test_the_nominal_com_is_reachable_and_one_metre_higher_is_not(talos: RobotModel) -> None:
    height = (
        talos.com(talos.q_reference)[2]
        - talos.frame_placement(talos.q_reference, "left_foot").translation[2]
    )
    assert com_reachable(talos, np.array([0.0, 0.0, height]), SETTINGS)
    assert not com_reachable(talos, np.array([0.0, 0.0, height + 1.0]), SETTINGS)


def test_com_box_brackets_the_nominal_com(talos: RobotModel) -> None:
    lower, upper, height = estimate_com_box(talos, SETTINGS, iterations=5)
    assert lower[2] < height < upper[2]
    assert upper[2] < height + 0.2  # a leg does not stretch 20 cm past half-sitting
    for axis in (0, 1):
        assert lower[axis] < 0.0 < upper[axis]


def test_a_normal_step_is_reachable_and_a_two_metre_one_is_not(talos: RobotModel) -> None:
    assert foot_reachable(talos, 0.1, 0.2, SETTINGS)
    assert not foot_reachable(talos, 2.0, 0.2, SETTINGS)


def test_write_reach_keeps_the_rest_of_the_file(tmp_path: Path) -> None:
    path = tmp_path / "talos.yaml"
    shutil.copy(DEFAULT_CONF_DIR / "robot" / "talos.yaml", path)
    original = [line for line in path.read_text().splitlines() if not line.startswith(" ")]
    rays = ((-50.0, 60.0, 0.45, 0.85), (-27.5, 0.0, 0.7, 0.85))
    reach = RobotReach(
        (-0.2, -0.3, 0.6), (0.3, 0.2, 0.9), (-0.4, 0.5), (0.1, 0.6), (0.2, 0.8), rays
    )
    write_reach(str(path), reach)
    once = path.read_text()
    write_reach(str(path), reach)
    assert path.read_text() == once  # idempotent: the section is replaced, not appended
    assert "# the knee stays bent below 0.90 m" in once  # other comments survive
    kept = [line for line in once.splitlines() if not line.startswith(" ")]
    assert [line for line in kept if not line.startswith("reach:")] == [
        line for line in original if not line.startswith("reach:")
    ]
    assert load_robot_config(path).reach == reach  # palm_rays included
    # a section without the table replaces one with it, and still loads (no table)
    old = RobotReach((-0.2, -0.3, 0.6), (0.3, 0.2, 0.9), (-0.4, 0.5), (0.1, 0.6), (0.2, 0.8))
    write_reach(str(path), old)
    assert "palm_rays" not in path.read_text()
    loaded = load_robot_config(path).reach
    assert loaded == old and loaded is not None and loaded.palm_rays == ()


def test_cap_reach_writes_the_measured_section(tmp_path: Path) -> None:
    shutil.copytree(DEFAULT_CONF_DIR / "robot", tmp_path / "robot")
    path = run("g1", conf_dir=tmp_path)
    reach = load_robot_config(path).reach
    assert reach is not None
    assert reach.com_lower_in_foot[2] < 0.67 < reach.com_upper_in_foot[2]  # G1 half-sitting
    assert reach.foot_forward[0] < 0.0 < reach.foot_forward[1]
    assert reach.palm_rays  # at least one reachable ray of the palm fan
    assert reach.palm_distance == (
        min(r[2] for r in reach.palm_rays),
        max(r[3] for r in reach.palm_rays),
    )


def test_a_wall_below_the_shoulder_is_reached_and_one_high_above_is_not(
    talos: RobotModel,
) -> None:
    # rays of the fan: 50 deg down and 40 deg up (its highest), 60 deg out to the left
    fan = PalmFan(elevation_deg=(-50.0, 40.0), azimuth_deg=(60.0,))
    grid = palm_reach_grid(talos, "left_palm", np.array([0.6, 0.85]), KinoDynamicSettings(), fan)
    assert grid.tolist() == [[True, True], [False, False]]
    reach = talos.config.reach
    assert reach is not None
    # the shipped table agrees: the high wall is on no ray, the low one inside its interval
    assert all(not (e == 40.0 and a == 60.0) for e, a, _, _ in reach.palm_rays)
    assert any(e == -50.0 and a == 60.0 and n <= 0.6 <= f for e, a, n, f in reach.palm_rays)


def test_palm_rays_keep_the_reachable_depths_of_each_ray(talos: RobotModel) -> None:
    fan = PalmFan(elevation_deg=(-50.0, 40.0), azimuth_deg=(60.0,))
    rays = estimate_palm_rays(talos, SETTINGS, fan, depth_min=0.15, depth_step=0.15)
    # depths 0.15, 0.30 (too near), 0.45, 0.60, 0.75 (reached); the high ray is left out
    assert rays == ((-50.0, 60.0, 0.45, 0.75),)


def test_largest_run_of_reachable_depths() -> None:
    assert _largest_run([False, True, True, False, True, True, True], 2) == (4, 6)
    assert _largest_run([True, True, False, True, True], 2) == (0, 1)  # the nearer of equals
    assert _largest_run([False, True, False], 2) is None  # one isolated depth is no interval
    assert _largest_run([False, True, False], 1) == (1, 1)
