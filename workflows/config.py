"""Hydra schemas of the entry points: dataclasses in a ConfigStore, values in ``conf/*.yaml``.

``conf/label.yaml`` and ``conf/demo.yaml`` name these schemas first in their defaults list, so
Hydra checks every key and type against them at start: ``cap-label problem=...`` (a typo) or
``dt=fast`` fails with Hydra's own message before any work is done.

``robot`` is a Hydra config group (``conf/robot/<name>.yaml``), because Hydra treats
``robot=g1`` on the command line as a group choice as soon as that folder exists next to the
app configs. Through Hydra the field therefore holds the selected robot config as a mapping;
from Python it may also be a robot name or a path to a robot YAML file (see
:func:`capgen.robot.load_robot_config`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from capgen.robot import RobotConfig, load_robot_config, robot_config_from_dict

#: The repository's ``conf`` folder, as an absolute path: Hydra reads a relative
#: ``config_path`` as a Python package (``conf``) when the app runs as ``python -m`` or as a
#: console script, and ``conf`` is a plain folder.
CONF_DIR = str(Path(__file__).resolve().parents[1] / "conf")


@dataclass
class LabelConfig:
    """Configuration of ``cap-label``.

    Attributes:
        problems: Input JSONL file, one capture problem per line.
        out: Output JSONL file, one label per input line, same order (written atomically).
        robot: Robot config: a mapping (Hydra group ``robot``), a name or a YAML path.
        plot: Save one PNG per problem.
        plot_dir: Folder of the PNGs; default ``<out folder>/<out stem>_plots``.
        qp_backend: QP solver of the centroidal problems, ``piqp`` or ``proxsuite``.
        dt: Knot spacing of the optimiser [s].
    """

    problems: str = MISSING
    out: str = MISSING
    robot: Any = "talos"
    plot: bool = False
    plot_dir: str | None = None
    qp_backend: str = "piqp"
    dt: float = 0.1  # [s]


@dataclass
class DemoConfig:
    """Configuration of ``python -m workflows.demo``.

    Attributes:
        out_dir: Folder of the demo plot.
        robot: Robot config: a mapping (Hydra group ``robot``), a name or a YAML path.
    """

    out_dir: str = "demo_output"
    robot: Any = "talos"


def robot_config_of(robot: Any) -> RobotConfig:
    """The :class:`RobotConfig` a ``robot`` field stands for (mapping, name or YAML path)."""
    if isinstance(robot, dict):
        return robot_config_from_dict(robot)
    if isinstance(robot, str):
        return load_robot_config(robot)
    raise TypeError(f"robot: expected a robot config mapping, name or path, got {robot!r}")


def register_configs() -> None:
    """Register the schemas as ``label_schema`` and ``demo_schema`` (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="label_schema", node=LabelConfig)
    cs.store(name="demo_schema", node=DemoConfig)


register_configs()

__all__ = ["CONF_DIR", "DemoConfig", "LabelConfig", "register_configs", "robot_config_of"]
