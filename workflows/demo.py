"""Demo: label a few built-in capture problems, print a table and save one plot.

    python -m workflows.demo [out_dir=demo_output] [robot=g1]

A stand-in for the end-to-end demo until the data-generation, training and planning stages
exist. Pushes are given as CoM velocities [m/s] and scaled by the robot's mass; the CoM starts
above the stance sole, slightly below its height in the reference posture.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO, Any

import hydra
import numpy as np
from hydra.utils import get_original_cwd
from omegaconf import DictConfig, OmegaConf

from capgen.capture.labeler import CaptureLabeler, CaptureResult, CaptureSettings
from capgen.plotting import plot_capture
from capgen.robot import RobotModel, load_robot
from workflows.config import CONF_DIR, DemoConfig, robot_config_of

#: CoM height of the demo problems below the reference posture's [m] (knees keep some bend).
COM_DROP = 0.015


@dataclass(frozen=True)
class DemoCase:
    """One built-in problem.

    Attributes:
        name: Short description.
        push: CoM velocity right after the push [m/s].
        problem: The problem in the ``cap-label`` JSON form.
    """

    name: str
    push: tuple[float, float, float]
    problem: dict[str, Any]


def demo_cases(robot: RobotModel) -> list[DemoCase]:
    """The built-in problems for ``robot``: standing sole ``[0, y_sole, 0]`` (left, or mirrored
    right), CoM above it; one-step captures step the other foot 0.335 m in or against the push."""
    q = robot.q_reference
    sole = robot.frame_placement(q, "left_foot").translation
    y_sole = round(float(sole[1]), 3)
    height = round(float(robot.com(q)[2] - sole[2]) - COM_DROP, 2)
    mass = robot.mass

    def case(
        name: str,
        push: tuple[float, float, float],
        motion: str = "zero_step",
        stance: str = "left",
        pitch: float = 0.0,
        capture_y: float | None = None,
    ) -> DemoCase:
        y = y_sole if stance == "left" else -y_sole
        problem: dict[str, Any] = {
            "id": name,
            "motion": motion,
            "stance_foot": stance,
            "stance_foot_pose": [0.0, y, 0.0, 0.0, pitch, 0.0],
            "com_position": [0.0, y, height],
            "linear_momentum": [round(mass * v, 3) for v in push],
        }
        if capture_y is not None:
            problem["capture_pose"] = [0.0, capture_y, 0.0, 0.0, 0.0, 0.0]
        return DemoCase(name, push, problem)

    return [
        case("standing still", (0.0, 0.0, 0.0)),
        case("small forward push", (0.2, 0.0, 0.0)),
        case("lateral push, no step", (0.0, 2.0, 0.0)),
        case("step with the push", (0.0, -0.5, 0.0), "one_step_foot", capture_y=y_sole - 0.335),
        case("step against the push", (0.0, -0.5, 0.0), "one_step_foot", capture_y=y_sole + 0.365),
        case(
            "step with the push, mirrored",
            (0.0, 0.5, 0.0),
            "one_step_foot",
            stance="right",
            capture_y=-(y_sole - 0.335),
        ),
        case("tilted sole, small push", (0.1, 0.0, 0.0), pitch=0.1),
    ]


def run(cfg: DemoConfig, stream: IO[str] | None = None) -> list[CaptureResult]:
    """Label the demo cases, print a table to ``stream`` (default stdout), plot the first
    captured one-step case into ``cfg.out_dir``; returns the results in case order."""
    stream = stream or sys.stdout
    robot = load_robot(robot_config_of(cfg.robot))
    labeler = CaptureLabeler(robot, CaptureSettings())
    cases = demo_cases(robot)
    results = [labeler.label(c.problem, keep_trajectories=True) for c in cases]
    print(_table(cases, results), file=stream)
    index = _plotted_case(cases, results)
    path = plot_capture(
        results[index],
        cases[index].problem,
        Path(cfg.out_dir) / f"demo_{_slug(cases[index].name)}.png",
    )
    print(f"plot of '{cases[index].name}': {path}", file=stream)
    return results


def _table(cases: list[DemoCase], results: list[CaptureResult]) -> str:
    header = (
        f"{'case':<30} {'motion':<14} {'push [m/s]':<19} {'captured':<9} "
        f"{'reason':<26} {'touchdown':<10} {'ms':>7}"
    )
    rows = [header, "-" * len(header)]
    for c, r in zip(cases, results, strict=True):
        push = "[" + ", ".join(f"{v:+.1f}" for v in c.push) + "]"
        touchdown = "-" if r.touchdown_s is None else f"{r.touchdown_s:.1f} s"
        rows.append(
            f"{c.name:<30} {c.problem['motion']:<14} {push:<19} {r.captured!s:<9} "
            f"{r.reason:<26} {touchdown:<10} {r.solve_ms:7.0f}"
        )
    return "\n".join(rows)


def _plotted_case(cases: list[DemoCase], results: list[CaptureResult]) -> int:
    """The first captured one-step case, else the first case with trajectories, else 0."""
    for i, (c, r) in enumerate(zip(cases, results, strict=True)):
        if r.captured and c.problem["motion"] != "zero_step":
            return i
    has_trajectory = [
        r.motion_result is not None and r.motion_result.centroidal is not None for r in results
    ]
    return int(np.argmax(has_trajectory)) if any(has_trajectory) else 0


def _slug(name: str) -> str:
    return "_".join(name.replace(",", "").split())


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="demo")
def main(dict_cfg: DictConfig) -> None:
    """Hydra entry point: config -> :class:`DemoConfig` -> :func:`run`."""
    cfg = OmegaConf.to_object(dict_cfg)
    assert isinstance(cfg, DemoConfig)
    run(replace(cfg, out_dir=str(Path(get_original_cwd()) / cfg.out_dir)))


if __name__ == "__main__":
    main()
