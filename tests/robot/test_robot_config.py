"""Robot configs load, and bad ones fail naming the field and the fix."""

from __future__ import annotations

import copy
from pathlib import Path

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
