"""The analysis tools under ``benchmarks/`` that make claims about the labels:
``label_stability.py`` (known answers for its perturbation, and a run on real labels)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from capgen.capture.problem import CaptureMotion, CaptureProblem
from captrain.synthetic import write_synthetic_dataset

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _module(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


PROBLEM = CaptureProblem(
    CaptureMotion("zero_step"),
    "left",
    (0.0, 0.085, 0.0, 0.0, 0.0, 0.0),
    (0.01, 0.08, 0.86),
    (12.0, -4.0, 1.0),
)


def test_perturbation_moves_the_com_exactly_and_scales_the_momentum() -> None:
    perturbed = _module("label_stability").perturbed
    rng = np.random.default_rng(3)
    moved = perturbed(PROBLEM, 1e-3, 1e-3, rng)
    step = np.subtract(moved.com_position, PROBLEM.com_position)
    assert np.linalg.norm(step) == pytest.approx(1e-3, rel=1e-9)
    ratio = np.divide(moved.linear_momentum, PROBLEM.linear_momentum)
    assert np.all(np.abs(ratio - 1.0) < 6e-3) and not np.allclose(ratio, 1.0)
    assert moved.stance_foot_pose == PROBLEM.stance_foot_pose and moved.motion == PROBLEM.motion
    same = perturbed(PROBLEM, 0.0, 0.0, np.random.default_rng(3))
    assert same.com_position == PROBLEM.com_position
    assert same.linear_momentum == PROBLEM.linear_momentum


def test_label_stability_runs_the_real_labeler_and_is_deterministic(tmp_path: Path) -> None:
    """On stored problems (their synthetic labels differ from the labeler's, which is what a
    flip then counts), two runs with one seed agree, and the counts add up."""
    write_synthetic_dataset(tmp_path, samples=40, seed=4, shard_size=20, null_fraction=0.0)
    argv = [sys.executable, str(BENCHMARKS / "label_stability.py"), "--data", str(tmp_path)]
    argv += ["--motion", "zero_step", "--n", "3", "--seed", "5", "--json"]
    reports = [
        json.loads(
            subprocess.run(argv, check=True, capture_output=True, text=True, timeout=600)
            .stdout.strip()
            .splitlines()[-1]
        )
        for _ in range(2)
    ]
    first, second = reports
    assert (
        first["flips"] == second["flips"]
        and first["flips_by_transition"] == second["flips_by_transition"]
    )
    assert first["n"] == 3 == sum(first["samples_by_reason"].values())
    assert sum(first["flips_by_transition"].values()) == first["flips"] <= 3
    assert first["flip_fraction"] == first["flips"] / 3
    bad = subprocess.run([*argv[:-5], "--n", "999"], capture_output=True, text=True)
    assert bad.returncode != 0 and "--n: 999 is not in 1..40" in bad.stderr
