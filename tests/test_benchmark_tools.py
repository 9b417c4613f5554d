"""The analysis tools under ``benchmarks/`` that make claims about the labels:
``label_stability.py`` (known answers for its perturbation, and a run on real labels) and
``focus.py``'s interval of the label cost ratio."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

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
    # --reasons draws among the samples of those stored reasons only
    only = subprocess.run(
        [*argv, "--reasons", "captured", "--n", "2", "--against", "stored"],
        check=True, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    report = json.loads(only.stdout.strip().splitlines()[-1])
    assert report["reasons"] == ["captured"] and report["samples_by_reason"] == {"captured": 2}
    unknown = subprocess.run([*argv, "--reasons", "torque_limt"], capture_output=True, text=True)
    assert unknown.returncode != 0
    assert "--reasons: torque_limt is no stored reason" in unknown.stderr


def test_error_groups_are_the_errors_and_the_learnt_rows_nearest_the_threshold() -> None:
    select = _module("error_neighbourhood").select_groups
    captured = np.array([True, True, False, False, True, False])
    probability = np.array([0.9, 0.2, 0.7, 0.1, 0.55, 0.45])  # rows 1 and 2 are wrong
    groups = select(captured, probability, 2, 0.5, np.random.default_rng(0))
    assert groups["errors"].tolist() == [1, 2]
    assert groups["control"].tolist() == [4, 5]  # |p - 0.5| = 0.05, the smallest learnt ones
    few = select(captured, probability, 5, 0.5, np.random.default_rng(0))
    assert few["errors"].tolist() == [1, 2] and len(few["control"]) == 4
    eligible = np.array([True, False, True, True, False, True])  # e.g. some stored reasons
    only = select(captured, probability, 5, 0.5, np.random.default_rng(0), eligible)
    assert only["errors"].tolist() == [2] and only["control"].tolist() == [0, 3, 5]


def test_error_neighbourhood_counts_agreement_and_isolated_labels() -> None:
    summarise = _module("error_neighbourhood").summarise
    stored = [True, False, True]
    reasons = ["captured", "dynamics_infeasible", "captured"]
    neighbours: list[list[tuple[bool | None, str]]] = [
        [(True, "captured"), (True, "captured")],  # unanimous
        [(True, "captured"), (None, "error:X")],  # isolated: no neighbour agrees
        [(True, "captured"), (False, "torque_limit")],
    ]
    report = summarise(stored, reasons, neighbours)
    assert report["samples"] == 3 and report["neighbour_labels"] == 6
    assert report["undecided"] == 1  # left out of the agreement: 3 of 5 decided agree
    assert report["agree_fraction"] == pytest.approx(3 / 5)
    assert report["isolated"] == 1 and report["isolated_fraction"] == pytest.approx(1 / 3)
    assert report["unanimous"] == 1
    undecided_only = summarise([True], ["captured"], [[(None, "error:X")]])
    assert undecided_only["isolated"] == 0 and undecided_only["agree_fraction"] is None
    assert report["by_stored_reason"]["captured"] == {
        "samples": 2,
        "agree_fraction": pytest.approx(3 / 4),
        "isolated": 0,
    }
    assert report["by_stored_reason"]["dynamics_infeasible"]["isolated"] == 1
    assert report["neighbour_reasons"]["captured -> captured"] == 3


def test_error_neighbourhood_refuses_data_of_another_labeler(tmp_path: Path) -> None:
    from dataclasses import asdict

    from capgen.capture.labeler import CaptureSettings
    from capgen.robot import load_robot_config

    check = _module("error_neighbourhood").check_labeler
    capture, robot = CaptureSettings(), load_robot_config("talos")
    settings = {"capture": asdict(capture), "robot": asdict(robot)}
    manifest = tmp_path / "_manifest.json"
    manifest.write_text(json.dumps({"shards": [], "settings": settings}))
    check(tmp_path, capture, robot)  # the same labeler: accepted
    settings["capture"]["dt"] = 0.05
    manifest.write_text(json.dumps({"shards": [], "settings": settings}))
    with pytest.raises(SystemExit, match=r"--data: .* other capture settings .*code_version"):
        check(tmp_path, capture, robot)


def test_error_neighbourhood_runs_the_real_labeler_on_stored_predictions(tmp_path: Path) -> None:
    """One error and one control sample, one neighbour each, with the real labeler; a
    predictions file that does not match the data is refused, naming the option."""
    import pyarrow as pa
    import pyarrow.dataset as pads
    import pyarrow.parquet as pq

    write_synthetic_dataset(tmp_path, samples=20, seed=4, shard_size=20, null_fraction=0.0)
    table = pads.dataset(tmp_path / "zero_step", format="parquet").to_table()
    ids = table.column("sample_id").to_pylist()
    captured = [bool(c) for c in table.column("captured").to_pylist()]
    probability = [0.9 if c else 0.1 for c in captured]
    probability[0] = 1.0 - probability[0]  # one error
    predictions = tmp_path / "pred.parquet"
    pq.write_table(
        pa.table({"sample_id": ids, "captured": captured, "probability": probability}),
        predictions,
    )
    argv = [sys.executable, str(BENCHMARKS / "error_neighbourhood.py"), "--data", str(tmp_path)]
    argv += ["--motion", "zero_step", "--predictions", str(predictions)]
    run = subprocess.run(
        [*argv, "--n", "1", "--neighbours", "1", "--json"],
        check=True,
        capture_output=True,
        text=True,
        timeout=600,
    )
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["test_rows"] == 20 and report["test_errors"] == 1
    for group in ("errors", "control"):
        assert report["groups"][group]["samples"] == 1
        assert report["groups"][group]["neighbour_labels"] == 1
    flipped = [not c for c in captured]
    pq.write_table(
        pa.table({"sample_id": ids, "captured": flipped, "probability": probability}),
        predictions,
    )
    bad = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert bad.returncode != 0 and "--predictions" in bad.stderr and "differ" in bad.stderr
    shipped = str(BENCHMARKS.parent / "models" / "zero_step")
    by_model = [*argv[:-2], "--model", shipped, "--n", "1", "--neighbours", "1", "--json"]
    run = subprocess.run(by_model, check=True, capture_output=True, text=True, timeout=600)
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["model"] == shipped and report["predictions"] is None
    assert report["test_rows"] == 20 and report["groups"]["control"]["samples"] == 1
    both = subprocess.run([*argv, "--model", shipped], capture_output=True, text=True)
    assert both.returncode != 0 and "not allowed with argument" in both.stderr


def test_learning_curve_set_overrides_are_typed_by_the_train_schema() -> None:
    import argparse

    from workflows.config import TrainConfig

    with_overrides = _module("learning_curve").with_overrides
    parser = argparse.ArgumentParser(prog="learning_curve.py")
    base = TrainConfig(data="", test_data="")
    config = with_overrides(base, ["max_epochs=600", "hidden=[512,512]", "ensemble=5"], parser)
    assert (config.max_epochs, config.hidden, config.ensemble) == (600, [512, 512], 5)
    assert config.learning_rate == base.learning_rate  # the rest untouched
    swept = with_overrides(base, ["model.hidden_units=128", "train.lr=2e-4"], parser)
    assert (swept.hidden, swept.learning_rate) == ([128, 128, 128], 2e-4)
    for bad in (["max_epochs=abc"], ["no_such_field=1"], ["max_epochs"]):
        with pytest.raises(SystemExit):
            with_overrides(base, bad, parser)


def test_relabel_settings_overrides_are_typed_by_the_dataclass_defaults() -> None:
    from capgen.capture.labeler import CaptureSettings

    with_settings = _module("relabel").with_settings
    base = CaptureSettings()
    changed = with_settings(
        base, ["optimizer.max_iterations=30", "optimizer.check_torques=false", "dt=0.1"]
    )
    assert changed.optimizer.max_iterations == 30 and changed.optimizer.check_torques is False
    assert changed.optimizer.tol_touchdown == base.optimizer.tol_touchdown  # the rest untouched
    assert base.optimizer.max_iterations == 20  # not modified in place
    # a float field whose default is written as an int takes any number
    assert (
        with_settings(base, ["optimizer.kinematics.w_com=50.5"]).optimizer.kinematics.w_com == 50.5
    )
    # a tuple of numbers is comma-separated, and empty for none
    assert with_settings(base, ["foot_swing_retry_weights="]).foot_swing_retry_weights == ()
    two = with_settings(base, ["foot_swing_retry_weights=100,200.5"])
    assert two.foot_swing_retry_weights == (100.0, 200.5)
    assert with_settings(base, ["touchdown_times=0.2,0.4"]).touchdown_times == (0.2, 0.4)
    for bad, message in (
        ("optimizer.max_iterations=ten", "max_iterations takes an integer"),
        ("optimizer.no_such=1", "'no_such' is not one of"),
        ("dt.x=1", "'dt' has no fields"),
        ("optimizer=1", "not a number, flag, string or tuple"),
        ("optimizer.max_iterations", "give FIELD=VALUE"),
        ("optimizer.check_torques=yes", "check_torques takes true or false"),
        ("foot_swing_retry_weights=100,heavy", "takes comma-separated numbers"),
        ("foot_swing_retry_weights=-1", "foot_swing_retry_weights: -1.0 is not a positive"),
    ):
        with pytest.raises(ValueError, match=message):
            with_settings(base, [bad])


def test_shipped_errors_counts_a_saved_models_wrong_predictions_by_reason(
    tmp_path: Path,
) -> None:
    """The shipped zero-step model on a synthetic test set: the per-reason counts are the
    model's own wrong predictions at its shipped threshold, counted here independently, and
    a missing model folder is a usage error naming ``--model``."""
    import pyarrow.dataset as pads

    from captrain.data import load_motion, split
    from captrain.inference import CapturabilityModel
    from captrain.metrics import threshold_at_specificity
    from captrain.shipped import read_shipped

    write_synthetic_dataset(tmp_path, samples=60, seed=7, shard_size=30, null_fraction=0.0)
    shipped = BENCHMARKS.parent / "models" / "zero_step"
    argv = [sys.executable, str(BENCHMARKS / "shipped_errors.py"), "--model", str(shipped)]
    argv += ["--test", str(tmp_path), "--json"]
    run = subprocess.run(
        [*argv, "--at-specificity", "0.9"], check=True, capture_output=True, text=True, timeout=600
    )
    report = json.loads(run.stdout.strip().splitlines()[-1])

    threshold = read_shipped(shipped).threshold
    threshold = 0.5 if threshold is None else threshold
    shipped_params = read_shipped(shipped).params
    test = load_motion(tmp_path, "zero_step")
    predicted = CapturabilityModel.load(str(shipped)).predict_proba(test.features) >= threshold
    table = pads.dataset(tmp_path / "zero_step", format="parquet").to_table()
    reason_of = dict(
        zip(table.column("sample_id").to_pylist(), table.column("reason").to_pylist(), strict=True)
    )
    expected: dict[str, list[int]] = {}
    for sample_id, p, y in zip(test.sample_ids, predicted, test.labels, strict=True):
        wrong_n = expected.setdefault(reason_of[str(sample_id)], [0, 0])
        wrong_n[0] += int(bool(p) != bool(y))
        wrong_n[1] += 1
    assert report["errors_by_reason"] == expected
    counts = [n for _, n in report["errors_by_reason"].values()]
    assert counts == sorted(counts, reverse=True)  # most frequent reason first
    assert report["test_rows"] == 60 == sum(n for _, n in expected.values())
    assert report["errors"] == sum(w for w, _ in expected.values())
    assert 0 < report["errors"] < 60  # synthetic labels: the physics model gets some wrong
    assert report["accuracy"] == pytest.approx(1 - report["errors"] / 60)
    assert report["threshold"] == threshold and report["motion"] == "zero_step"
    assert report["metrics"]["accuracy"] == pytest.approx(report["accuracy"])
    assert report["metrics"]["n"] == 60
    at = report["at_specificity"]
    assert at["target"] == 0.9 and at["metrics"]["specificity"] >= 0.9
    negatives = sum(n for r, (_, n) in expected.items() if r != "captured")
    below = at["metrics"]["specificity"] * negatives
    assert below == pytest.approx(np.ceil(0.9 * negatives))  # the lowest such threshold
    assert at["chosen_on"] == "test" and at["validation_rows"] is None
    # --val-data: the threshold from a training folder's validation split (held out), as
    # computed here from the sample_id hash at the model's val_fraction.
    val_root = tmp_path / "val_root"
    write_synthetic_dataset(val_root, samples=200, seed=8, shard_size=100, null_fraction=0.0)
    held_out = subprocess.run(
        [*argv, "--at-specificity", "0.9", "--val-data", str(val_root)],
        check=True,
        capture_output=True,
        text=True,
        timeout=600,
    )
    at_val = json.loads(held_out.stdout.strip().splitlines()[-1])["at_specificity"]
    _, val_split = split(load_motion(val_root, "zero_step"), float(shipped_params["val_fraction"]))
    model = CapturabilityModel.load(str(shipped))
    expected_threshold = threshold_at_specificity(
        val_split.labels, model.predict_proba(val_split.features), 0.9
    )
    assert at_val["chosen_on"] == "validation" and at_val["threshold"] == expected_threshold
    assert at_val["validation_rows"] == len(val_split) > 0
    assert at_val["validation_metrics"]["specificity"] >= 0.9
    assert at_val["metrics"]["n"] == 60  # scored on the test set
    lone = subprocess.run([*argv, "--val-data", str(val_root)], capture_output=True, text=True)
    assert lone.returncode != 0 and "--val-data: only with --at-specificity" in lone.stderr
    out_of_range = subprocess.run(
        [*argv, "--at-specificity", "1.5"], capture_output=True, text=True
    )
    assert out_of_range.returncode != 0 and "--at-specificity: 1.5 is not in (0, 1)" in (
        out_of_range.stderr
    )
    missing = [*argv[:3], str(tmp_path / "nowhere"), *argv[4:]]
    bad = subprocess.run(missing, capture_output=True, text=True, timeout=600)
    assert bad.returncode != 0 and "--model" in bad.stderr and "not a folder" in bad.stderr


def test_classifier_families_scores_each_family_on_the_test_set(tmp_path: Path) -> None:
    """Both families learn the synthetic capture rule well above the majority class, on
    cap-train's training split; each family's reported errors are its own wrong
    predictions, counted here independently; an unknown family is a usage error."""
    from captrain.data import load_motion, split

    write_synthetic_dataset(tmp_path / "train", samples=600, seed=4, null_fraction=0.0)
    write_synthetic_dataset(tmp_path / "test", samples=200, seed=5, null_fraction=0.0)
    argv = [sys.executable, str(BENCHMARKS / "classifier_families.py"), "--motion", "zero_step"]
    argv += ["--train", str(tmp_path / "train"), "--test", str(tmp_path / "test")]
    run = subprocess.run(
        [*argv, "--max-iter", "100", "--k", "5", "--json"],
        check=True,
        capture_output=True,
        text=True,
        timeout=600,
    )
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["n_test"] == 200 and report["n_train"] + report["n_val"] == 600
    test = load_motion(tmp_path / "test", "zero_step")
    majority = max(test.labels.mean(), 1 - test.labels.mean())
    for name in ("gradient_boosting", "knn"):
        figures = report["models"][name]
        assert figures["accuracy"] == pytest.approx(1 - figures["errors"] / 200)
        assert figures["accuracy"] > majority + 0.05, name
    train, val = split(load_motion(tmp_path / "train", "zero_step"), 0.2)
    assert len(train) == report["n_train"] and len(val) == report["n_val"]
    # kNN recounted from its own predictions, by hand: each test row's 5 nearest training
    # rows on standardised features, weighted by inverse distance.
    mean, std = train.features.mean(axis=0), train.features.std(axis=0)
    std[std == 0] = 1.0
    a, b = (train.features - mean) / std, (test.features - mean) / std
    distances = np.linalg.norm(b[:, None, :] - a[None, :, :], axis=2)
    nearest = np.argsort(distances, axis=1)[:, :5]
    weights = 1.0 / np.take_along_axis(distances, nearest, axis=1)
    p = (weights * train.labels[nearest]).sum(axis=1) / weights.sum(axis=1)
    assert report["models"]["knn"]["errors"] == int(((p >= 0.5) != test.labels).sum())
    # Boosted trees: the tree count is the validation optimum within the budget, and the
    # test figures are those of that many trees, refitted here without warm start.
    from sklearn.ensemble import HistGradientBoostingClassifier

    settings = report["models"]["gradient_boosting"]["settings"]
    assert 1 <= settings["trees"] <= 100
    refit = HistGradientBoostingClassifier(
        learning_rate=0.1,
        max_leaf_nodes=63,
        max_iter=settings["trees"],
        early_stopping=False,
        random_state=0,
    ).fit(train.features, train.labels)
    wrong = int((refit.predict(test.features) != test.labels).sum())
    assert report["models"]["gradient_boosting"]["errors"] == wrong
    for extra, message in (
        (["--families", "forest"], "--families: unknown ['forest']"),
        (["--families", ","], "--families: unknown []"),
        (["--max-iter", "120"], "--max-iter: 120 is not a positive multiple of 50"),
    ):
        bad = subprocess.run([*argv, *extra], capture_output=True, text=True, timeout=600)
        assert bad.returncode == 2 and message in bad.stderr, bad.stderr
    missing = [a if a != str(tmp_path / "test") else str(tmp_path / "nowhere") for a in argv]
    bad = subprocess.run(missing, capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "--train / --test:" in bad.stderr and "nowhere" in bad.stderr


def test_the_label_cost_ratio_interval_holds_known_answers() -> None:
    """``focus.py``'s bootstrap interval: a constant ratio has no spread, and one heavy-tailed
    pair widens the interval around the ratio of the means."""
    ratio_interval = _module("focus").ratio_interval
    assert ratio_interval([2.0] * 50, [1.0] * 50) == pytest.approx([2.0, 2.0])
    focused = [1.0] * 99 + [30.0]
    low, high = ratio_interval(focused, [1.0] * 100)
    assert low < 1.29 < high  # the ratio of the means, 129 / 100
    assert low >= 1.0 and high > 1.5


def test_decision_stability_counts_a_models_decision_changes(tmp_path: Path) -> None:
    """The shipped zero-step model on synthetic test samples: no move changes no decision,
    a move changes some at most once a draw, the counts add up by reason, and an unknown
    reason is refused by name."""
    write_synthetic_dataset(tmp_path, samples=40, seed=4, shard_size=20, null_fraction=0.0)
    shipped = BENCHMARKS.parent / "models" / "zero_step"
    argv = [sys.executable, str(BENCHMARKS / "decision_stability.py"), "--model", str(shipped)]
    argv += ["--test", str(tmp_path), "--draws", "3", "--json"]

    def report(*extra: str) -> dict[str, Any]:
        run = subprocess.run([*argv, *extra], check=True, capture_output=True, text=True)
        return dict(json.loads(run.stdout.strip().splitlines()[-1]))

    still = report("--com-mm", "0", "--momentum-rel", "0")
    assert still["flip_fraction"] == 0.0 and still["samples"] == 40
    moved = report("--com-mm", "50", "--momentum-rel", "0.2")
    assert moved == {
        **report("--com-mm", "50", "--momentum-rel", "0.2"),
        "seconds": moved["seconds"],
    }
    draws = sum(n for _, n in moved["by_reason"].values())
    changes = sum(k for k, _ in moved["by_reason"].values())
    assert draws == 40 * 3 and moved["flip_fraction"] == changes / draws
    assert 0 < moved["samples_flipping_once"] <= 1
    unknown = subprocess.run([*argv, "--reasons", "torque_limt"], capture_output=True, text=True)
    assert unknown.returncode != 0
    assert "--reasons: torque_limt is no stored reason" in unknown.stderr
