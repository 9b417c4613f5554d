"""``cap-reach``: measure what a robot reaches and write it into its config.

    cap-reach robot=talos        # or: python -m workflows.reach robot=g1

Writes the ``reach:`` section of ``conf/robot/<robot>.yaml`` (CoM box a sole holds, free-foot
offsets, palm distances and the reachable palm fan ``palm_rays``), keeping every other line of
the file.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from capgen.reach import estimate_reach, write_reach
from capgen.robot import load_robot, load_robot_config
from capgen.robot.robot_config import DEFAULT_CONF_DIR


@dataclass
class ReachConfig:
    """``cap-reach`` options.

    Attributes:
        robot: The robot: its config name (``conf/robot/<robot>.yaml``). Through Hydra the
            ``robot`` group is selected and this holds its content; the file written is the
            selected group option.
    """

    robot: Any = "talos"


ConfigStore.instance().store(name="reach_schema", node=ReachConfig)
#: Where Hydra finds ``reach.yaml`` (absolute: it reads a relative path as a package).
_CONF = str(DEFAULT_CONF_DIR)


def run(robot_name: str, conf_dir: Path = DEFAULT_CONF_DIR) -> Path:
    """Measure a robot's reach and write it into its config file; returns the file."""
    path = conf_dir / "robot" / f"{robot_name}.yaml"
    robot = load_robot(load_robot_config(path))
    estimate = estimate_reach(robot)
    write_reach(str(path), estimate.reach)
    reach = estimate.reach
    print(
        f"{path}: CoM box {reach.com_lower_in_foot}..{reach.com_upper_in_foot}, free foot "
        f"forward {reach.foot_forward} lateral {reach.foot_lateral}, palm distance "
        f"{reach.palm_distance} on {len(reach.palm_rays)} reachable fan rays "
        f"(nominal CoM height {estimate.nominal_com_height:.3f} m)",
        file=sys.stderr,
    )
    return path


@hydra.main(version_base="1.3", config_path=_CONF, config_name="reach")
def main(dict_cfg: DictConfig) -> None:
    """Hydra entry point: config -> :class:`ReachConfig` -> :func:`run`."""
    cfg = OmegaConf.to_object(dict_cfg)
    assert isinstance(cfg, ReachConfig)
    choice = HydraConfig.get().runtime.choices.get("robot")
    run(str(choice if choice is not None else cfg.robot))


if __name__ == "__main__":
    main()
