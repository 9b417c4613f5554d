"""The models shipped in ``models/<motion>/``: what a fresh checkout gets without training.

Each shipped folder must load with a plain MLflow client in a fresh process (none of this
project's packages importable) and predict probabilities for its own input example, carry
the metrics it was shipped with, match the feature schema of :mod:`capgen.features`, and
make physical sense: a robot standing still is capturable, a push far past the capture
point is not, and a mirrored problem gets the same probability.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from palm_problems import (
    OPPOSITE_SIDE_KNOWN_LABELS,
    SAME_SIDE_KNOWN_LABELS,
    KnownLabel,
    palm_on_a_wall,
)
from plain_client import run_plain_client

from capgen.capture.problem import CaptureProblem
from capgen.features import problem_features
from capgen.robot import load_robot, load_robot_config
from captrain.inference import CapturabilityModel
from captrain.shipped import read_shipped

MODELS = Path(__file__).resolve().parents[1] / "models"
SHIPPED = sorted(p.parent for p in MODELS.glob("*/MLmodel"))
TALOS_MASS = 90.27  # [kg]; the shipped models are Talos models

pytestmark = pytest.mark.skipif(not SHIPPED, reason="no model shipped in models/ yet")

_PLAIN_LOAD = """
import json, sys
import mlflow.pyfunc
import pandas as pd

folder = sys.argv[1]
model = mlflow.pyfunc.load_model(folder)
example = json.load(open(f"{folder}/input_example.json"))
frame = pd.DataFrame(example["data"], columns=example["columns"])
print(json.dumps([float(p) for p in model.predict(frame)]))
"""


@pytest.mark.parametrize("folder", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_model_loads_with_plain_mlflow(folder: Path, tmp_path: Path) -> None:
    """Without this project's packages (``tests/plain_client.py``), outside the checkout."""
    done = run_plain_client(_PLAIN_LOAD, [str(folder)], tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    probabilities = json.loads(done.stdout.strip().splitlines()[-1])
    assert len(probabilities) >= 2
    assert all(0.0 <= p <= 1.0 for p in probabilities)


@pytest.mark.parametrize("folder", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_model_carries_its_metrics_and_schema(folder: Path) -> None:
    model = CapturabilityModel.load(str(folder))  # checks the feature schema
    assert model.motion == folder.name
    shipped = read_shipped(folder)  # raises on a folder cap-register would refuse
    assert shipped.motion == folder.name
    metrics = json.loads((folder / "metrics.json").read_text())["metrics"]
    assert 0.9 <= metrics["test_accuracy"] <= 1.0
    # the separately seeded paper-scale test set: 5,000 samples, of which the few the
    # labeler left undecided (captured null) are not scored
    assert metrics["test_n"] + metrics.get("test_rows_dropped_null", 0) >= 5000
    assert metrics.get("test_rows_dropped_null", 0) <= 0.01 * metrics["test_n"]
    uris = [v for v in shipped.params.values() if "://" in v]
    assert all("@" not in v for v in uris)  # no user:password@ in files that go into git


def _zero_step(push_kgmps: list[float], stance: str = "left") -> CaptureProblem:
    y = 0.085 if stance == "left" else -0.085
    return CaptureProblem.from_dict(
        {
            "motion": "zero_step",
            "stance_foot": stance,
            "stance_foot_pose": [0.0, y, 0.0, 0.0, 0.0, 0.0],
            "com_position": [0.0, y, 0.86],
            "linear_momentum": push_kgmps,
        }
    )


@pytest.mark.skipif(not (MODELS / "zero_step" / "MLmodel").is_file(), reason="not shipped")
def test_shipped_zero_step_model_knows_standing_from_falling() -> None:
    model = CapturabilityModel.load(str(MODELS / "zero_step"))
    m = TALOS_MASS
    standing = _zero_step([0.0, 0.0, 0.0])
    small = _zero_step([0.1 * m, 0.0, 0.0])
    far_side = _zero_step([0.0, 1.0 * m, 0.0])  # LIP capture point ~0.3 m beside the sole
    far_back = _zero_step([-1.0 * m, 0.0, 0.0])
    p = model.predict_proba(problem_features([standing, small, far_side, far_back]))
    assert p[0] > 0.9 and p[1] > 0.9
    assert p[2] < 0.1 and p[3] < 0.1
    # the mirror image, standing on the right foot and pushed to the right, is the same problem
    mirrored = _zero_step([0.0, -1.0 * m, 0.0], stance="right")
    pm = model.predict_proba(problem_features([far_side, mirrored]))
    assert np.isclose(pm[0], pm[1], atol=1e-9)


def _foot_step(push_kgmps: list[float], capture_xy_m: tuple[float, float]) -> CaptureProblem:
    """Standing on the left foot, CoM above it, stepping with the right foot to a flat
    ``capture_xy_m`` (the labeler's known-answer case in tests/capture/test_labeler_physics.py)."""
    return CaptureProblem.from_dict(
        {
            "motion": "one_step_foot",
            "stance_foot": "left",
            "stance_foot_pose": [0.0, 0.085, 0.0, 0.0, 0.0, 0.0],
            "com_position": [0.0, 0.085, 0.86],
            "linear_momentum": push_kgmps,
            "capture_pose": [*capture_xy_m, 0.0, 0.0, 0.0, 0.0],
        }
    )


@pytest.mark.skipif(not (MODELS / "one_step_foot" / "MLmodel").is_file(), reason="not shipped")
def test_shipped_foot_model_steps_along_a_push_not_against_it() -> None:
    """A push to the right that no zero-step capture stops (labeler: not captured) is
    caught by a right step along it (labeler: captured), not by a step to the left of the
    standing foot (labeler: not captured); its mirror image gets the same probability."""
    model = CapturabilityModel.load(str(MODELS / "one_step_foot"))
    push = [0.0, -0.5 * TALOS_MASS, 0.0]
    along, against = _foot_step(push, (0.0, -0.25)), _foot_step(push, (0.0, 0.40))
    p = model.predict_proba(problem_features([along, against]))
    assert p[0] > 0.9 and p[1] < 0.1
    pm = model.predict_proba(problem_features([along, along.mirrored()]))
    assert np.isclose(pm[0], pm[1], atol=1e-9)


_PALMS = [
    ("one_step_palm_same", "left", SAME_SIDE_KNOWN_LABELS),
    ("one_step_palm_opposite", "right", OPPOSITE_SIDE_KNOWN_LABELS),
]


@pytest.mark.parametrize(("motion", "arm", "cases"), _PALMS, ids=[m for m, _, _ in _PALMS])
def test_shipped_palm_model_gives_the_labelers_known_answers(
    motion: str, arm: str, cases: tuple[KnownLabel, ...]
) -> None:
    """The labeler's known answers for each palm (tests/palm_problems.py: a push toward a
    wall beside the palm's arm is stopped by the palm, standing still with it is capturable,
    a push away from the wall is not), at the classifier's threshold; the mirror image of
    each gets the same probability."""
    if not (MODELS / motion / "MLmodel").is_file():
        pytest.skip(f"{motion} not shipped")
    robot = load_robot(load_robot_config("talos"))
    model = CapturabilityModel.load(str(MODELS / motion))
    problems = [palm_on_a_wall(robot, arm, *case[:3]) for case in cases]
    p = model.predict_proba(problem_features(problems))
    threshold = float(read_shipped(MODELS / motion).params["threshold"])
    assert [bool(q >= threshold) for q in p] == [case[3] for case in cases], p
    pm = model.predict_proba(problem_features([q.mirrored() for q in problems]))
    assert np.allclose(p, pm, atol=1e-9)
