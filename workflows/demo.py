"""Demo (``make demo``): the labeler on built-in problems, then the pipeline in miniature.

    python -m workflows.demo [out_dir=demo_output] [robot=g1] [pipeline=false]
    python -m workflows.demo train_samples=2000 test_samples=500

1. Label a few built-in capture problems with the kino-dynamic labeler, print a table and
   save one plot. Pushes are given as CoM velocities [m/s] and scaled by the robot's mass; the
   CoM starts above the stance sole, slightly below its height in the reference posture.
2. ``cap-generate``: zero-step training and separately seeded test data on an in-process Ray
   (``out_dir/data/{train,test}``, resumable: a rerun labels only missing shards).
3. ``cap-train``: a small classifier (2 x 64, Adam 3e-3: a few hundred samples, not the
   paper's 10^5) tracked in ``out_dir/mlflow.db`` and registered as
   ``capturability-zero_step`` with the champion rule.
4. Predictions for the built-in zero-step problems by the registered champion and by the
   shipped paper-scale model (``models/zero_step``), beside the labeler's labels.

Everything the demo writes is under ``out_dir``; ``mlflow ui --backend-store-uri
sqlite:///<out_dir>/mlflow.db`` shows its runs. The planner stage is not built yet.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO, Any

import hydra
import numpy as np
import ray
from hydra.utils import get_original_cwd
from omegaconf import DictConfig, OmegaConf

from capgen.capture.labeler import CaptureLabeler, CaptureResult, CaptureSettings
from capgen.capture.problem import CaptureProblem
from capgen.features import problem_features
from capgen.plotting import plot_capture
from capgen.robot import RobotModel, load_robot
from captrain.errors import CaptrainError
from captrain.inference import SHIPPED_DIR, CapturabilityModel
from workflows import generate as generate_cli
from workflows import train as train_cli
from workflows.config import (
    CONF_DIR,
    DemoConfig,
    GenerateConfig,
    MlflowConfig,
    RayConfig,
    TrainConfig,
    robot_config_of,
)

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
    captured one-step case into ``cfg.out_dir``, then (``cfg.pipeline``) run the pipeline of
    the module doc; returns the labeler's results in case order. ``cfg.out_dir`` should be
    absolute (:func:`main` makes it so)."""
    stream = stream or sys.stdout
    _check(cfg)
    robot = load_robot(robot_config_of(cfg.robot))
    labeler = CaptureLabeler(robot, CaptureSettings())
    cases = demo_cases(robot)
    print("1/4 the labeler on built-in problems", file=stream)
    results = [labeler.label(c.problem, keep_trajectories=True) for c in cases]
    print(_table(cases, results), file=stream)
    index = _plotted_case(cases, results)
    path = plot_capture(
        results[index],
        cases[index].problem,
        Path(cfg.out_dir) / f"demo_{_slug(cases[index].name)}.png",
    )
    print(f"plot of '{cases[index].name}': {path}", file=stream)
    if cfg.pipeline:
        run_pipeline(cfg, cases, results, stream)
    return results


def _check(cfg: DemoConfig) -> None:
    """Refuse sample counts the pipeline cannot train on, naming the field."""
    for name, value, least in (
        ("train_samples", cfg.train_samples, 50),
        ("test_samples", cfg.test_samples, 20),
    ):
        if value < least:
            raise ValueError(
                f"{name}: {value} is too few to train and test on; e.g. {name}={least * 10}"
            )


#: Small-data training of the demo (the paper's 5e-5 and 3 x 256 need 10^5 samples).
DEMO_TRAINING = {"hidden": [64, 64], "learning_rate": 3e-3, "max_epochs": 200, "patience": 30}


def run_pipeline(
    cfg: DemoConfig, cases: list[DemoCase], results: list[CaptureResult], stream: IO[str]
) -> train_cli.MotionOutcome:
    """Steps 2-4 of the module doc under ``cfg.out_dir``; returns the training outcome."""
    started_ray = generate_cli.connect_ray(RayConfig(num_cpus=cfg.num_cpus))  # once, for both
    try:
        return _pipeline(cfg, cases, results, stream)
    finally:
        if started_ray:
            ray.shutdown()


def _pipeline(
    cfg: DemoConfig, cases: list[DemoCase], results: list[CaptureResult], stream: IO[str]
) -> train_cli.MotionOutcome:
    out = Path(cfg.out_dir)
    uri = f"sqlite:///{out / 'mlflow.db'}"
    print(f"2/4 cap-generate: zero-step data on Ray into {out / 'data'}", file=stream)
    for split, samples, seed in (
        ("train", cfg.train_samples, cfg.seed),
        ("test", cfg.test_samples, cfg.seed + 1000),
    ):
        summary = generate_cli.run(
            GenerateConfig(
                motion="zero_step",
                samples=samples,
                seed=seed,
                shard_size=100,
                out=str(out / "data" / split),
                robot=cfg.robot,
                ray=RayConfig(num_cpus=cfg.num_cpus),
                mlflow=MlflowConfig(tracking_uri=uri, experiment="capgen"),
            )
        )
        (motion,) = summary.motions
        print(
            f"  {split}: {motion.rows} samples, {motion.captured_fraction:.1%} captured, "
            f"{len(motion.computed)} shards labelled, {len(motion.skipped)} kept from a "
            f"previous run, {summary.seconds:.0f} s",
            file=stream,
        )
    print("3/4 cap-train: a small zero-step classifier, tracked and registered", file=stream)
    (outcome,) = train_cli.run(
        TrainConfig(
            motion="zero_step",
            data=str(out / "data" / "train"),
            test_data=str(out / "data" / "test"),
            accuracy_floor=0.0,
            min_test_samples=0,
            mlflow=MlflowConfig(tracking_uri=uri, experiment="captrain"),
            **DEMO_TRAINING,  # type: ignore[arg-type]
        )
    )
    test = outcome.result.test
    lo, hi = test.accuracy_ci
    print(
        f"  test accuracy {test.accuracy:.1%} [{lo:.1%}, {hi:.1%}] on {test.n} samples, "
        f"ROC AUC {test.roc_auc:.3f}; capturability-zero_step v{outcome.model.version}",
        file=stream,
    )
    if outcome.promotion is not None:
        verdict = "champion" if outcome.promotion.promoted else "not promoted"
        print(f"  {verdict}: {outcome.promotion.reason}", file=stream)
    print(
        "4/4 capture probabilities for the built-in zero-step problems (the shipped model was "
        "trained on 100,000 samples)",
        file=stream,
    )
    robot = robot_config_of(cfg.robot).name
    print(_prediction_table(cases, results, uri, shipped_too=robot == "talos"), file=stream)
    print(f"runs: mlflow ui --backend-store-uri {uri}", file=stream)
    return outcome


def _prediction_table(
    cases: list[DemoCase], results: list[CaptureResult], uri: str, shipped_too: bool
) -> str:
    """The labeler's label beside the capture probability of the demo's champion and of the
    shipped Talos model (``-`` for another robot or when there is no shipped folder)."""
    zero = [i for i, c in enumerate(cases) if c.problem["motion"] == "zero_step"]
    features = problem_features([CaptureProblem.from_dict(cases[i].problem) for i in zero])
    champion = CapturabilityModel.load(
        "models:/capturability-zero_step@champion", tracking_uri=uri, fallback=False
    )
    shipped: CapturabilityModel | None = None
    if shipped_too:
        try:
            shipped = CapturabilityModel.load(SHIPPED_DIR / "zero_step")
        except CaptrainError:
            shipped = None
    p_champion = champion.predict_proba(features)
    p_shipped = shipped.predict_proba(features) if shipped is not None else None
    header = f"{'case':<30} {'labeler':<9} {'demo champion':>14} {'shipped model':>14}"
    rows = [header, "-" * len(header)]
    for k, i in enumerate(zero):
        shipped_text = "-" if p_shipped is None else f"{p_shipped[k]:.3f}"
        rows.append(
            f"{cases[i].name:<30} {results[i].captured!s:<9} {p_champion[k]:>14.3f} "
            f"{shipped_text:>14}"
        )
    return "\n".join(rows)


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
