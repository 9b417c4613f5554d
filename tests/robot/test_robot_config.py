"""Robot configs load, and bad ones fail naming the field and the fix."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from capgen.errors import FrameNotFound, RobotConfigError
from capgen.robot import RobotModel, load_robot_config, robot_config_from_dict
from capgen.robot.robot_config import DEFAULT_CONF_DIR


def _raw(name: str) -> dict:
    with (DEFAULT_CONF_DIR / "robot" / f"{name}.yaml").open() as f:
        return yaml.safe_load(f)


@pytest.mark.parametrize("name", ["talos", "g1"])
def test_shipped_configs_load(name: str) -> None:
    cfg = load_robot_config(name)
    assert cfg.name == name
    assert set(cfg.end_effectors) == {"left_foot", "right_foot", "left_palm", "right_palm"}


def test_unknown_robot_lists_known_ones() -> None:
    with pytest.raises(RobotConfigError, match=r"known robots: .*talos"):
        load_robot_config("atlas")


def test_unknown_field_is_named() -> None:
    raw = _raw("talos")
    raw["limitz"] = {}
    with pytest.raises(RobotConfigError, match=r"'limitz'.*valid fields"):
        robot_config_from_dict(raw)


def test_missing_end_effector_is_named() -> None:
    raw = _raw("talos")
    del raw["end_effectors"]["left_palm"]
    with pytest.raises(RobotConfigError, match=r"missing \['left_palm'\]"):
        robot_config_from_dict(raw)


def test_bad_axis_lists_options() -> None:
    raw = _raw("talos")
    raw["end_effectors"]["left_palm"]["normal_axis"] = "up"
    with pytest.raises(RobotConfigError, match=r"normal_axis.*'\+z'"):
        robot_config_from_dict(raw)


def test_missing_frame_lists_frames(tmp_path: Path) -> None:
    raw = copy.deepcopy(_raw("talos"))
    raw["end_effectors"]["left_palm"]["parent"] = "no_such_link"
    with pytest.raises(FrameNotFound, match=r"no_such_link.*gripper_left_base_link"):
        RobotModel(robot_config_from_dict(raw))


def test_shipped_talos_config_has_the_reachable_palm_fan() -> None:
    reach = load_robot_config("talos").reach
    assert reach is not None and reach.palm_rays
    assert all(near <= far for _, _, near, far in reach.palm_rays)


def test_a_reach_section_without_palm_rays_still_loads() -> None:
    raw = copy.deepcopy(_raw("talos"))
    del raw["reach"]["palm_rays"]
    reach = robot_config_from_dict(raw).reach
    assert reach is not None and reach.palm_rays == ()  # the sampler falls back to the fan


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ([-50.0, 60.0, 0.45], r"'reach.palm_rays\[1\]'.*4 finite numbers"),
        ([-50.0, 60.0, 0.85, 0.45], r"'reach.palm_rays\[1\]'.*near_m <= far_m"),
        ([-50.0, "sixty", 0.45, 0.85], r"'reach.palm_rays\[1\]'.*elevation_deg"),
        ([120.0, 60.0, 0.45, 0.85], r"'reach.palm_rays\[1\]'.*elevation must be in"),
        ("-50, 60, 0.45, 0.85", r"'reach.palm_rays\[1\]'.*expected \[elevation_deg"),
    ],
)
def test_malformed_palm_ray_is_named(entry: object, message: str) -> None:
    raw = copy.deepcopy(_raw("talos"))
    raw["reach"]["palm_rays"] = [[-50.0, 60.0, 0.45, 0.85], entry]
    with pytest.raises(RobotConfigError, match=message):
        robot_config_from_dict(raw)


def test_palm_rays_that_are_not_a_list_are_named() -> None:
    raw = copy.deepcopy(_raw("talos"))
    raw["reach"]["palm_rays"] = {"elevation": -50.0}
    with pytest.raises(RobotConfigError, match=r"'reach.palm_rays'.*list of rays"):
        robot_config_from_dict(raw)


@pytest.mark.parametrize("name", ["torque_scale", "velocity_scale"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan")])
def test_a_limit_scale_that_is_not_positive_is_named(name: str, value: float) -> None:
    raw = _raw("talos")
    raw["limits"][name] = value
    with pytest.raises(RobotConfigError, match=rf"limits\.{name}.*> 0"):
        robot_config_from_dict(raw)


def test_joint_speed_limits_come_from_the_urdf_scaled() -> None:
    raw = _raw("talos")
    raw["limits"]["velocity_scale"] = 0.5
    full = RobotModel(load_robot_config("talos"))
    half = RobotModel(robot_config_from_dict(raw))
    assert full.v_max.shape == (full.nv - 6,)
    assert np.all(full.v_max > 0.0)
    np.testing.assert_allclose(half.v_max, 0.5 * full.v_max)
