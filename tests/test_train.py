"""Training: metrics on known answers, the data loader and split, learning a known rule,
MLflow tracking with the champion rule, the Hydra config.

Data are synthetic shards in the real capgen format (:mod:`captrain.synthetic`, validated by
the real :func:`capgen.shards.validate_dataset`) labelled by a known linear rule, so a
classifier that learns must reach a high test accuracy. MLflow is a real SQLite store in a
temporary folder.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import mlflow
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from mlflow import MlflowClient
from omegaconf import OmegaConf
from ray_fixtures import ray_session

from capgen import shards
from capgen.capture.problem import CaptureMotion
from capgen.features import feature_names
from captrain.data import (
    examples_sha256,
    load_motion,
    read_shards,
    split,
    subset_mask,
    validation_mask,
)
from captrain.errors import CaptrainError, InvalidDatasetError
from captrain.inference import CapturabilityModel
from captrain.metrics import (
    brier_score,
    classification_report,
    expected_calibration_error,
    roc_auc,
    threshold_at_specificity,
    wilson_interval,
)
from captrain.model import load_classifier, save_classifier
from captrain.registry import CHAMPION, TAG_THRESHOLD, promote_if_better, registered_name
from captrain.synthetic import write_synthetic_dataset
from captrain.train import (
    PLATEAU_CUTS_TO_STOP,
    REASON_CLASSES,
    TrainSettings,
    check_same_labeler,
    reason_classes_of,
    reason_targets,
    touchdown_targets_of,
    train,
    training_targets,
)
from workflows import train as train_cli
from workflows.config import (
    CONF_DIR,
    MlflowConfig,
    SweepModelNames,
    SweepTrainNames,
    TrainConfig,
)

__all__ = ["ray_session"]  # fixture, re-exported for pytest

FAST = TrainSettings(hidden=(32, 32), learning_rate=3e-3, batch_size=64, max_epochs=40, patience=8)


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 600-row training dataset and a separately seeded 300-row test dataset."""
    root = tmp_path_factory.mktemp("synthetic")
    write_synthetic_dataset(root / "train", samples=600, seed=1, shard_size=150)
    write_synthetic_dataset(root / "test", samples=300, seed=2, shard_size=150)
    return root / "train", root / "test"


# --- metrics ---------------------------------------------------------------------------------


def test_wilson_interval_known_answers() -> None:
    assert wilson_interval(8, 10) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="successes <= trials"):
        wilson_interval(3, 2)


def test_roc_auc_brier_ece_known_answers() -> None:
    assert roc_auc([0, 0, 1, 1], [0.1, 0.4, 0.35, 0.8]) == pytest.approx(0.75)
    assert roc_auc([0, 1], [0.2, 0.9]) == 1.0
    assert roc_auc([0, 1, 0, 1], [0.5, 0.5, 0.5, 0.5]) == 0.5  # ties count one half
    assert np.isnan(roc_auc([1, 1], [0.2, 0.3]))
    assert brier_score([1, 0], [0.8, 0.3]) == pytest.approx(0.065)
    # Perfectly calibrated: 1 of 4 captured at 0.25, 3 of 4 at 0.75.
    labels = [1, 0, 0, 0, 1, 1, 1, 0]
    probabilities = [0.25] * 4 + [0.75] * 4
    assert expected_calibration_error(labels, probabilities) == pytest.approx(0.0)
    # Over-confident: 0.9 everywhere, half captured.
    assert expected_calibration_error([1, 0, 1, 0], [0.9] * 4) == pytest.approx(0.4)


def test_classification_report_counts_and_intervals() -> None:
    labels = np.array([1, 1, 1, 0, 0, 1, 0, 1, 1, 1], dtype=bool)
    p = np.array([0.9, 0.8, 0.7, 0.6, 0.2, 0.4, 0.1, 0.9, 0.8, 0.6])
    r = classification_report(labels, p)
    assert (r.tp, r.fp, r.tn, r.fn) == (6, 1, 2, 1)
    assert r.accuracy == 0.8 and r.accuracy_ci == wilson_interval(8, 10)
    assert r.precision == pytest.approx(6 / 7) and r.recall == pytest.approx(6 / 7)
    metrics = r.as_metrics()
    assert metrics["test_accuracy_ci95_lo"] == pytest.approx(0.4902, abs=1e-4)
    assert {"test_roc_auc", "test_brier", "test_ece", "test_recall_ci95_hi"} <= set(metrics)
    assert r.specificity == pytest.approx(2 / 3) and r.specificity_ci == wilson_interval(2, 3)
    assert metrics["test_balanced_accuracy"] == pytest.approx((6 / 7 + 2 / 3) / 2)
    assert {"test_balanced_precision_ci95_lo", "test_specificity_ci95_hi"} <= set(metrics)


def test_balanced_figures_are_those_of_the_same_classifier_on_a_half_captured_set() -> None:
    """Recall 0.9 and specificity 0.8 (known answer): on a set 20 % captured the precision is
    0.18 / (0.18 + 0.16) = 0.529; on a set half captured it is 0.9 / 1.1 = 0.818 and the
    accuracy 0.85. Repeating the captures four times (the same classifier on a balanced set)
    gives the same balanced figures, and there they equal the raw ones."""
    # 100 captures (90 found), 400 non-captures (320 rejected).
    labels = np.r_[np.ones(100, bool), np.zeros(400, bool)]
    p = np.r_[np.full(90, 0.9), np.full(10, 0.1), np.full(80, 0.9), np.full(320, 0.1)]
    r = classification_report(labels, p)
    assert r.precision == pytest.approx(90 / 170) and r.accuracy == pytest.approx(410 / 500)
    assert r.balanced_precision == pytest.approx(0.9 / 1.1)
    assert r.balanced_accuracy == pytest.approx(0.85)
    lo, hi = r.balanced_precision_ci
    assert lo < r.balanced_precision < hi and hi - lo < 0.1
    balanced = classification_report(
        np.r_[np.tile(labels[:100], 4), labels[100:]], np.r_[np.tile(p[:100], 4), p[100:]]
    )
    assert balanced.precision == pytest.approx(balanced.balanced_precision)
    assert balanced.accuracy == pytest.approx(balanced.balanced_accuracy)
    assert balanced.balanced_precision == pytest.approx(r.balanced_precision)
    # More test samples narrow the interval; an undefined figure gives (0, 1).
    assert balanced.balanced_accuracy_ci[1] - balanced.balanced_accuracy_ci[0] < (
        r.balanced_accuracy_ci[1] - r.balanced_accuracy_ci[0]
    )
    # Built from the Wilson intervals of recall and specificity: never narrower than both.
    (lr, _), (ls, _) = r.recall_ci, r.specificity_ci
    assert r.balanced_precision_ci[0] == pytest.approx(lr / (lr + 1 - ls))
    assert r.balanced_accuracy_ci[0] < r.balanced_accuracy
    perfect = classification_report(np.array([True, False]), np.array([0.9, 0.1]))
    assert perfect.balanced_accuracy == 1.0 == perfect.balanced_precision
    assert perfect.balanced_accuracy_ci[0] < 0.5 and perfect.balanced_precision_ci[0] < 0.5
    none_captured = classification_report(np.zeros(4, bool), np.full(4, 0.1))
    assert np.isnan(none_captured.balanced_precision)
    assert none_captured.balanced_precision_ci == (0.0, 1.0)


def test_threshold_at_specificity_is_the_lowest_that_reaches_it() -> None:
    """Known answers: four non-captures at 0.1-0.4 and one capture; ties move the threshold
    past the whole tie; labels without non-captures, or a specificity outside [0, 1], are
    refused."""
    at = threshold_at_specificity
    labels = [False, False, False, False, True]
    probabilities = [0.1, 0.2, 0.3, 0.4, 0.9]
    threshold = at(labels, probabilities, 0.75)
    assert 0.3 < threshold <= np.nextafter(0.3, 1.0)  # 3 of 4 below it
    assert classification_report(labels, probabilities, threshold).specificity == 0.75
    assert at(labels, probabilities, 0.7) == threshold  # ceil(0.7 * 4) = 3 as well
    assert 0.4 < at(labels, probabilities, 0.99) < 0.9
    assert at(labels, probabilities, 0.0) == 0.0
    tied = at([False] * 4, [0.2, 0.2, 0.2, 0.4], 0.5)
    assert 0.2 < tied < 0.4  # all three 0.2s fall below: specificity 0.75, the least >= 0.5
    with pytest.raises(ValueError, match="no non-captures"):
        at([True, True], [0.3, 0.6], 0.9)
    with pytest.raises(ValueError, match=r"specificity: 1\.5"):
        at(labels, probabilities, 1.5)


# --- data ------------------------------------------------------------------------------------


def test_load_drops_and_counts_null_labels(datasets: tuple[Path, Path]) -> None:
    train_dir, _ = datasets
    data = load_motion(train_dir, "zero_step")
    table = pads.dataset(train_dir / "zero_step", format="parquet").to_table()
    nulls = table.column("captured").null_count
    assert nulls > 0
    assert data.dropped_null == nulls and len(data) == 600 - nulls
    assert data.features.shape == (len(data), 8)
    assert list(data.sample_ids) == sorted(data.sample_ids)
    assert len(data.manifest_sha256) == len(data.content_sha256) == 64


def test_examples_hash_is_the_identity_of_ids_features_and_labels() -> None:
    names = ("a", "b")
    ids = np.array(["s-2", "s-0", "s-1"])
    x = np.array([[0.1, -0.2], [1.0, 2.0], [-1e-9, 3.0]])
    y = np.array([True, False, True])
    h = examples_sha256(ids, x, y, names)
    assert len(h) == 64
    # Shard order does not matter; last-bit noise and a rounded -0.0 do not either.
    order = np.array([2, 0, 1])
    assert examples_sha256(ids[order], x[order], y[order], names) == h
    assert examples_sha256(ids, x * (1 + 1e-13), y, names) == h
    x_zero = x.copy()
    x_zero[2, 0] = 0.0
    assert examples_sha256(ids, x_zero, y, names) == h
    # What a metric is computed on does.
    assert examples_sha256(ids, x, ~y, names) != h
    x_moved = x.copy()
    x_moved[0, 1] += 1e-4
    assert examples_sha256(ids, x_moved, y, names) != h
    assert examples_sha256(np.array(["s-2", "s-0", "s-9"]), x, y, names) != h
    assert examples_sha256(ids, x, y, ("b", "a")) != h
    assert examples_sha256(ids[:2], x[:2], y[:2], names) != h
    with pytest.raises(ValueError, match="unique"):
        examples_sha256(np.array(["s", "s", "t"]), x, y, names)


def _retime_shards(folder: Path, extra_ms: float) -> None:
    """Rewrite every shard of ``folder`` with ``solve_ms + extra_ms`` (a regeneration on
    another machine), keeping schema and metadata, and the manifest's hashes consistent."""
    manifest = shards.read_manifest(folder)
    for entry in manifest["shards"]:
        path = folder / entry["file"]
        table = pq.read_table(path)
        index = table.schema.get_field_index("solve_ms")
        retimed = pc.add(table.column("solve_ms"), extra_ms)
        table = table.set_column(index, table.schema.field(index), retimed)
        entry["sha256"] = shards.write_shard_atomic(table, path).sha256
    shards.write_json_atomic(manifest, folder / shards.MANIFEST_NAME)


def test_regenerated_test_set_keeps_its_examples_hash(tmp_path: Path) -> None:
    """Same seed, other timings and another code version in the shard metadata (what a
    regeneration on another machine writes): other files, the same examples."""
    write_synthetic_dataset(tmp_path / "a", samples=120, seed=5, shard_size=60)
    write_synthetic_dataset(tmp_path / "b", samples=120, seed=5, shard_size=60, code_version="x")
    write_synthetic_dataset(tmp_path / "c", samples=120, seed=6, shard_size=60)
    write_synthetic_dataset(tmp_path / "d", samples=120, seed=5, shard_size=60)
    _retime_shards(tmp_path / "d" / "zero_step", 7.5)
    a, b, c, d = (load_motion(tmp_path / k, "zero_step") for k in "abcd")
    assert not np.array_equal(
        pads.dataset(tmp_path / "a" / "zero_step").to_table().column("solve_ms").to_numpy(),
        pads.dataset(tmp_path / "d" / "zero_step").to_table().column("solve_ms").to_numpy(),
    )
    assert len({a.content_sha256, b.content_sha256, d.content_sha256}) == 3
    assert a.examples_sha256 == b.examples_sha256 == d.examples_sha256
    assert a.examples_sha256 != c.examples_sha256
    assert a.examples_sha256 == examples_sha256(a.sample_ids, a.features, a.labels, a.feature_names)
    # A subset is other examples: its hash is its own rows'.
    half = a.subset(np.arange(len(a)) % 2 == 0)
    assert half.examples_sha256 != a.examples_sha256
    assert half.examples_sha256 == examples_sha256(
        half.sample_ids, half.features, half.labels, half.feature_names
    )


def test_split_is_stable_disjoint_and_by_sample_id(datasets: tuple[Path, Path]) -> None:
    data = load_motion(datasets[0], "zero_step")
    train_split, val_split = split(data, 0.25)
    assert not set(train_split.sample_ids) & set(val_split.sample_ids)
    assert len(train_split) + len(val_split) == len(data)
    assert 0.15 < len(val_split) / len(data) < 0.35
    # A sample's side depends only on its id: the same on a subset, in any order.
    ids = data.sample_ids[::-1][:50]
    assert np.array_equal(
        validation_mask(ids, 0.25), validation_mask(data.sample_ids, 0.25)[::-1][:50]
    )


def test_training_subsets_are_nested_stable_and_split_like_the_whole(
    datasets: tuple[Path, Path],
) -> None:
    data = load_motion(datasets[0], "zero_step")
    small, large = subset_mask(data.sample_ids, 0.3), subset_mask(data.sample_ids, 0.6)
    assert not (small & ~large).any()  # nested
    assert 0.2 < small.mean() < 0.4 and 0.5 < large.mean() < 0.7
    assert subset_mask(data.sample_ids, 1.0).all()
    ids = data.sample_ids[::-1][:50]
    assert np.array_equal(subset_mask(ids, 0.3), small[::-1][:50])
    # Not the validation hash: the subset holds train and validation samples alike.
    val = validation_mask(data.sample_ids, 0.2)
    assert 0.1 < val[small].mean() < 0.3
    with pytest.raises(ValueError, match=r"train_fraction must be in \(0, 1\]"):
        subset_mask(data.sample_ids, 0.0)
    with pytest.raises(ValueError, match=r"train_fraction: 1\.5 is not in"):
        TrainSettings(train_fraction=1.5)


def test_train_fraction_trains_on_that_share(datasets: tuple[Path, Path], tmp_path: Path) -> None:
    data, test = load_motion(datasets[0], "zero_step"), load_motion(datasets[1], "zero_step")
    short = replace(FAST, max_epochs=2, train_fraction=0.5)
    result = train(short, data, test)
    kept = subset_mask(data.sample_ids, 0.5)
    assert result.n_train + result.n_val == kept.sum() < len(data)
    assert result.n_val == validation_mask(data.sample_ids[kept], short.val_fraction).sum()
    # A bad fraction stops cap-train before any run (no store is created).
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with pytest.raises(ValueError, match=r"train_fraction: 0\.0 is not in"):
        train_cli.run(_cfg(datasets, uri, train_fraction=0.0))
    assert not (tmp_path / "mlflow.db").exists()
    # A registered learning-curve model says what share it saw.
    (outcome,) = train_cli.run(_cfg(datasets, uri, train_fraction=0.5, max_epochs=2))
    client = MlflowClient(uri, uri)
    version = client.get_model_version(registered_name("zero_step"), str(outcome.model.version))
    assert version.tags["train_fraction"] == "0.5"
    assert client.get_run(outcome.run_id).data.metrics["rows_train"] == outcome.result.n_train


def test_read_shards_of_a_running_generation_and_its_learning_curve(
    datasets: tuple[Path, Path], tmp_path: Path
) -> None:
    """A generation still running (manifest incomplete, one shard not yet written) is refused by
    load_motion but its finished shards can be read, and benchmarks/learning_curve.py trains
    nested shares of them against a complete test set."""
    folder = tmp_path / "running" / "zero_step"
    shutil.copytree(datasets[0] / "zero_step", folder)
    (folder / "part-00003.parquet").unlink()
    with pytest.raises(InvalidDatasetError):
        load_motion(tmp_path / "running", "zero_step")
    finished = sorted(folder.glob("part-*.parquet"))
    data = read_shards(finished, "zero_step")
    whole = load_motion(datasets[0], "zero_step")
    assert len(data) + data.dropped_null == 450 and set(data.sample_ids) < set(whole.sample_ids)
    assert data.manifest_sha256 == data.content_sha256 == ""

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "learning_curve.py"
    argv = [sys.executable, str(script), "--motion", "zero_step", "--json"]
    argv += ["--train", str(tmp_path / "running"), "--test", str(datasets[1])]
    argv += ["--fractions", "0.5,1", "--learning-rate", "3e-3"]
    out = subprocess.run(argv, check=True, capture_output=True, text=True, timeout=600)
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["shards"] == 3 and summary["rows"] == len(data)
    half, full = summary["points"]
    assert (half["fraction"], full["fraction"]) == (0.5, 1.0)
    assert half["rows"] < full["rows"] == len(data) == full["n_train"] + full["n_val"]
    test = load_motion(datasets[1], "zero_step")
    assert sum(n for _, n in full["test_errors_by_reason"].values()) == len(test)
    wrong = sum(e for e, _ in full["test_errors_by_reason"].values())
    assert wrong == round((1 - full["accuracy"]) * len(test))
    assert full["accuracy"] > 0.8  # the known linear rule is learnt


def _stopped_generation(source: Path, target: Path, unfinished: int) -> Path:
    """A copy of the complete dataset ``source`` as a generation stopped before its last
    ``unfinished`` shards looks: those files absent, their ``sha256`` null in the
    manifest, which is flagged incomplete."""
    folder = target / "zero_step"
    shutil.copytree(source / "zero_step", folder)
    manifest = json.loads((folder / shards.MANIFEST_NAME).read_text())
    manifest["complete"] = False
    for entry in manifest["shards"][len(manifest["shards"]) - unfinished :]:
        (folder / entry["file"]).unlink()
        entry["sha256"] = None
    (folder / shards.MANIFEST_NAME).write_text(json.dumps(manifest))
    return folder


def test_a_stopped_generation_trains_on_its_finished_shards_only_when_asked(
    datasets: tuple[Path, Path], tmp_path: Path
) -> None:
    """cap-train refuses a generation that is not finished and names the way out;
    ``allow_incomplete_data=true`` trains on its finished shards, each still validated,
    and the run records how many of the planned shards it had."""
    running = tmp_path / "running"
    folder = _stopped_generation(datasets[0], running, unfinished=1)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with pytest.raises(InvalidDatasetError, match=r"incomplete(?s:.)*allow_incomplete_data=true"):
        train_cli.run(_cfg((running, datasets[1]), uri))
    assert not (tmp_path / "mlflow.db").exists()

    assert shards.validate_dataset(running, finished_only=True) == []
    data = load_motion(running, "zero_step", finished_only=True)
    whole = load_motion(datasets[0], "zero_step")
    assert (data.shards_used, data.shards_planned, data.complete) == (3, 4, False)
    assert (whole.shards_used, whole.shards_planned, whole.complete) == (4, 4, True)
    assert len(data) + data.dropped_null == 450 and set(data.sample_ids) < set(whole.sample_ids)
    assert data.content_sha256 not in ("", whole.content_sha256)

    (outcome,) = train_cli.run(_cfg((running, datasets[1]), uri, allow_incomplete_data=True))
    run = MlflowClient(uri, uri).get_run(outcome.run_id)
    assert run.data.metrics["dataset_shards_used"] == 3
    assert run.data.metrics["dataset_shards_planned"] == 4
    assert run.data.metrics["rows"] == len(data)
    assert run.data.tags["dataset_complete"] == "false"
    assert run.data.params["allow_incomplete_data"] == "True"

    # a finished shard that is gone or changed is still refused, and so is a folder with none
    (folder / "part-00000.parquet").unlink()
    with pytest.raises(InvalidDatasetError, match=r"part-00000.parquet: missing"):
        load_motion(running, "zero_step", finished_only=True)
    empty = _stopped_generation(datasets[0], tmp_path / "empty", unfinished=4)
    with pytest.raises(InvalidDatasetError, match=r"no finished shard yet"):
        load_motion(empty.parent, "zero_step", finished_only=True)


def test_non_finite_feature_is_refused_naming_the_column(tmp_path: Path) -> None:
    folder = write_synthetic_dataset(tmp_path, samples=40, shard_size=20, null_fraction=0.0)
    shard = folder / "part-00001.parquet"
    table = pq.read_table(shard)
    name = feature_names(CaptureMotion.ZERO_STEP)[3]
    column = table.column(name).to_numpy().copy()
    column[5] = np.nan
    table = table.set_column(table.schema.get_field_index(name), name, pa.array(column))
    pq.write_table(table, shard)
    with pytest.raises(CaptrainError, match=rf"feature column '{name}': 1 labelled rows are NaN"):
        read_shards(sorted(folder.glob("part-*.parquet")), "zero_step")


def test_bad_training_settings_are_refused_naming_the_field(
    datasets: tuple[Path, Path], tmp_path: Path
) -> None:
    for field_value, message in (
        ({"max_epochs": 0}, r"max_epochs: 0 is not >= 1; e\.g\. max_epochs=200"),
        ({"hidden": ()}, r"hidden: \[\] is not >= 1"),
        ({"hidden": (32, 0)}, r"hidden: \[32, 0\] is not >= 1"),
        ({"batch_size": -1}, r"batch_size: -1 is not >= 1"),
        ({"patience": 0}, r"patience: 0"),
        ({"ensemble": 0}, r"ensemble: 0"),
        ({"dropout": 1.0}, r"dropout: 1\.0 is not in \[0, 1\)"),
        ({"learning_rate": 0.0}, r"learning_rate: 0\.0 is not a positive number"),
        ({"threshold": 1.0}, r"threshold: 1\.0 is not a probability"),
        ({"operating_specificity": 1.0}, r"operating_specificity: 1\.0 is not in \(0, 1\)"),
        ({"lr_plateau_patience": -1}, r"lr_plateau_patience: -1 is negative"),
        ({"lr_plateau_factor": 1.0}, r"lr_plateau_factor: 1\.0 is not in \(0, 1\)"),
        (
            {"lr_plateau_patience": 9, "patience": 10},
            r"lr_plateau_patience: 9 with patience=10: .* lr_plateau_patience <= patience - 2",
        ),
    ):
        with pytest.raises(ValueError, match=message):
            TrainSettings(**field_value)  # type: ignore[arg-type]
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    for overrides, message in (
        ({"num_threads": 0}, r"num_threads: 0 is not >= 1"),
        ({"accuracy_floor": 90.0}, r"accuracy_floor: 90\.0 is not a fraction in \[0, 1\]"),
        ({"min_test_samples": -1}, r"min_test_samples: -1 is negative"),
        ({"model": SweepModelNames(hidden_units=0)}, r"model\.hidden_units: 0 is not >= 1"),
        ({"train": SweepTrainNames(lr=-1.0)}, r"train\.lr: -1\.0 is not a positive number"),
    ):
        with pytest.raises(ValueError, match=message):
            train_cli.run(_cfg(datasets, uri, **overrides))
    # The 5,000 test rows are the default: a 300-row test set is refused by name.
    with pytest.raises(CaptrainError, match=r"test_data: zero_step has 300 samples, fewer "):
        train_cli.run(_cfg(datasets, uri, min_test_samples=5000))
    assert not (tmp_path / "mlflow.db").exists()  # refused before any run


def test_test_set_sharing_samples_with_the_training_data_is_refused(
    datasets: tuple[Path, Path], tmp_path: Path
) -> None:
    data = load_motion(datasets[0], "zero_step")
    with pytest.raises(CaptrainError, match=r"test_data: \d+ of its \d+ samples are also in data"):
        train(FAST, data, data.subset(np.arange(len(data)) < 50))
    # cap-train refuses it before any MLflow run (no store is created).
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with pytest.raises(CaptrainError, match=r"test_data: 5\d\d of its 5\d\d samples are also"):
        train_cli.run(_cfg((datasets[0], datasets[0]), uri))
    assert not (tmp_path / "mlflow.db").exists()


def _with_labeler(source: Path, target: Path, max_iterations: int) -> Path:
    """A copy of a synthetic dataset whose manifest says it was labelled with
    ``max_iterations`` (as a cap-generate manifest's ``settings`` would)."""
    shutil.copytree(source, target)
    manifest_path = target / "zero_step" / shards.MANIFEST_NAME
    manifest = json.loads(manifest_path.read_text())
    settings = {"capture": {"optimizer": {"max_iterations": max_iterations}}, "robot": {"n": 1}}
    manifest["settings"] = {**settings, "seed": max_iterations, "samples": 1}
    manifest_path.write_text(json.dumps(manifest))
    return target


def test_a_test_set_of_another_labeler_is_refused_unless_asked_for(
    datasets: tuple[Path, Path], tmp_path: Path
) -> None:
    train_dir = _with_labeler(datasets[0], tmp_path / "train", 20)
    same = _with_labeler(datasets[1], tmp_path / "same", 20)
    other = _with_labeler(datasets[1], tmp_path / "other", 5)
    data = load_motion(train_dir, "zero_step")
    assert data.labeler_settings == {
        "capture": {"optimizer": {"max_iterations": 20}},
        "robot": {"n": 1},
    }  # seed and samples choose problems, not labels: not compared
    check_same_labeler(data, load_motion(same, "zero_step"))
    with pytest.raises(
        CaptrainError,
        match=r"test_data: labelled with capture\.optimizer\.max_iterations=5, data with 20.*"
        r"allow_labeler_mismatch=true",
    ):
        check_same_labeler(data, load_motion(other, "zero_step"))
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with pytest.raises(CaptrainError, match="allow_labeler_mismatch"):
        train_cli.run(_cfg((train_dir, other), uri, register=False))
    assert not (tmp_path / "mlflow.db").exists()  # refused before any run
    (outcome,) = train_cli.run(
        _cfg((train_dir, other), uri, register=False, allow_labeler_mismatch=True)
    )
    assert outcome.result.test.n == len(load_motion(other, "zero_step"))  # scored on them
    # data without manifest settings (older or synthetic sets) is not compared
    check_same_labeler(load_motion(datasets[0], "zero_step"), load_motion(other, "zero_step"))


def test_invalid_shard_is_refused_naming_the_file(tmp_path: Path) -> None:
    folder = write_synthetic_dataset(tmp_path, samples=40, shard_size=20)
    shard = folder / "part-00001.parquet"
    shard.write_bytes(shard.read_bytes()[:100])  # truncated
    with pytest.raises(InvalidDatasetError, match=r"part-00001\.parquet") as info:
        load_motion(tmp_path, "zero_step")
    assert "cap-validate" in str(info.value)


# --- training --------------------------------------------------------------------------------


def test_learns_a_known_rule_and_leaves_global_rng_alone(datasets: tuple[Path, Path]) -> None:
    data, test = (load_motion(d, "zero_step") for d in datasets)
    rng_before = torch.get_rng_state()
    result = train(FAST, data, test)
    assert torch.equal(rng_before, torch.get_rng_state())
    assert result.test.accuracy > 0.9
    assert result.test.roc_auc > 0.95
    assert result.temperature > 0.0
    assert result.history[-1].epoch >= result.best_epochs[0]
    p = result.classifier.predict_proba(test.features)
    assert np.all((p >= 0.0) & (p <= 1.0))
    assert np.allclose(p, result.test_probabilities)
    assert result.operating_point is None  # none asked for


def test_operating_point_is_chosen_on_the_validation_split(datasets: tuple[Path, Path]) -> None:
    """The threshold is the one that reaches the specificity on the validation split (the
    split recomputed here from the ``sample_id`` hash), the test figures are those of the
    test probabilities at it, and the model and its 0.5 figures are those of a run without
    it (it chooses a threshold, it trains nothing)."""
    data, test = (load_motion(d, "zero_step") for d in datasets)
    with_point = train(replace(FAST, operating_specificity=0.9), data, test)
    op = with_point.operating_point
    assert op is not None and op.target_specificity == 0.9
    _, val_split = split(data, FAST.val_fraction)
    val_p = with_point.classifier.predict_proba(val_split.features)
    assert op.threshold == threshold_at_specificity(val_split.labels, val_p, 0.9)
    assert op.validation.n == len(val_split) and op.validation.specificity >= 0.9
    assert op.test == classification_report(
        test.labels, with_point.test_probabilities, op.threshold
    )
    without = train(FAST, data, test)
    assert np.array_equal(without.test_probabilities, with_point.test_probabilities)
    assert without.test == with_point.test
    metrics = op.as_metrics()
    assert metrics["operating_point.threshold"] == op.threshold
    assert metrics["operating_point.test_recall"] == op.test.recall
    assert metrics["operating_point.val_specificity"] == op.validation.specificity


def test_plateau_schedule_cuts_the_step_after_epochs_without_progress(
    datasets: tuple[Path, Path],
) -> None:
    """Every epoch logs the step size it trained with; with ``lr_plateau_patience`` it is
    cut by the factor after more than that many epochs without progress (and only then), and
    the member stops after two cuts in a row without a better validation loss; without it
    the step stays the configured one."""
    data, test = (load_motion(d, "zero_step") for d in datasets)
    constant = train(replace(FAST, max_epochs=12, patience=12), data, test)
    assert {e.learning_rate for e in constant.history} == {FAST.learning_rate}
    settings = replace(
        FAST, max_epochs=60, patience=60, lr_plateau_patience=1, lr_plateau_factor=0.5
    )
    result = train(settings, data, test)
    history = result.history
    rates = [e.learning_rate for e in history]
    assert rates[0] == FAST.learning_rate and min(rates) < FAST.learning_rate
    best, since_best, cuts, strict_best = math.inf, 0, [], math.inf
    for i, log in enumerate(history):
        if log.val_loss < best * (1 - 1e-4):  # ReduceLROnPlateau's default "better"
            best, since_best = log.val_loss, 0
        else:
            since_best += 1
        cut = since_best > 1
        if cut:
            since_best = 0  # ReduceLROnPlateau restarts its count after a cut
        if i + 1 < len(rates):
            assert rates[i + 1] == pytest.approx(rates[i] * (0.5 if cut else 1.0))
        if log.val_loss < strict_best:  # early stopping's "better": a new best epoch
            strict_best, cuts = log.val_loss, []
        cuts.append(cut)
    assert len(history) < settings.max_epochs  # stopped by the cuts, not the epoch cap
    assert sum(cuts) == PLATEAU_CUTS_TO_STOP and cuts[-1]  # the second cut ended it
    assert history[result.best_epochs[0] - 1].val_loss == strict_best


def test_seeded_training_repeats_and_ensemble_averages(datasets: tuple[Path, Path]) -> None:
    data, test = (load_motion(d, "zero_step") for d in datasets)
    short = replace(FAST, max_epochs=2, ensemble=2, calibrate=False)
    a, b = train(short, data, test), train(short, data, test)
    assert np.array_equal(a.test_probabilities, b.test_probabilities)
    x = torch.as_tensor(test.features[:5])
    with torch.no_grad():
        members = torch.sigmoid(a.classifier.member_logits(x)).mean(dim=0).double().numpy()
    assert np.allclose(a.classifier.predict_proba(test.features[:5]), members, atol=1e-6)


def test_touchdown_targets_are_nested_in_the_capture_label(tmp_path: Path) -> None:
    write_synthetic_dataset(tmp_path, "one_step_foot", samples=300, seed=3, shard_size=100)
    data = load_motion(tmp_path, "one_step_foot")
    assert data.touchdown_s is not None
    assert np.all(np.isnan(data.touchdown_s[~data.labels]))
    assert touchdown_targets_of(data, True) == (0.2, 0.4)
    assert touchdown_targets_of(data, False) == ()
    y = training_targets(data, (0.2, 0.4)).numpy().astype(bool)
    assert np.array_equal(y[:, 0], data.labels)
    assert np.array_equal(y[:, 1], data.touchdown_s == 0.2)  # NaN == 0.2 is False
    assert np.array_equal(y[:, 2], data.labels & (data.touchdown_s <= 0.4))
    assert np.all(y[:, 1] <= y[:, 2]) and np.all(y[:, 2] <= y[:, 0])  # nested
    assert 0 < y[:, 1].sum() < y[:, 2].sum() < y[:, 0].sum()  # every target has both classes
    zero = load_motion(write_synthetic_dataset(tmp_path / "z", samples=50).parent, "zero_step")
    assert touchdown_targets_of(zero, True) == ()  # no touch-down in a zero-step capture
    broken = replace(data, touchdown_s=np.where(data.labels, np.nan, data.touchdown_s))
    with pytest.raises(CaptrainError, match="captured one_step_foot rows have no touchdown_s"):
        touchdown_targets_of(broken, True)
    odd = replace(data, touchdown_s=np.where(data.labels, 0.3, np.nan))
    with pytest.raises(CaptrainError, match=r"\[0.3\] are not the labeler's touch-down times"):
        touchdown_targets_of(odd, True)
    # times the manifest records win over the labeler's defaults
    assert touchdown_targets_of(replace(odd, touchdown_times_s=(0.3, 0.5)), True) == (0.3,)


def test_reason_targets_are_the_labelers_decided_reasons(tmp_path: Path) -> None:
    data = load_motion(write_synthetic_dataset(tmp_path, samples=300).parent, "zero_step")
    assert REASON_CLASSES == (
        "captured",
        "initial_state_unreachable",
        "dynamics_infeasible",
        "kinematics_unreachable",
        "no_consensus",
        "torque_limit",
    )
    assert reason_classes_of(data, True) == REASON_CLASSES
    assert reason_classes_of(data, False) == ()
    assert reason_targets(data, ()) is None
    index = reason_targets(data, REASON_CLASSES)
    assert index is not None and data.reasons is not None
    assert [REASON_CLASSES[i] for i in index.tolist()] == data.reasons.tolist()
    assert np.array_equal(index.numpy() == 0, data.labels)
    assert {"initial_state_unreachable", "dynamics_infeasible"} <= set(data.reasons.tolist())
    odd = replace(data, reasons=np.where(data.labels, "captured", "solver_failed"))
    with pytest.raises(CaptrainError, match=r"reasons \['solver_failed'\] .* are not among"):
        reason_classes_of(odd, True)
    flipped = replace(data, labels=~data.labels)
    with pytest.raises(CaptrainError, match="reason 'captured' disagrees with captured"):
        reason_classes_of(flipped, True)


def _outputs(classifier: torch.nn.Module) -> int:
    """Logits the last layer of the first member puts out."""
    linear = [m for m in classifier.modules() if isinstance(m, torch.nn.Linear)]
    return linear[-1].out_features


def test_a_classifier_with_auxiliary_outputs_predicts_capture_only(
    tmp_path: Path,
) -> None:
    for name, seed, n in (("train", 1, 600), ("test", 2, 300)):
        write_synthetic_dataset(tmp_path / name, "one_step_foot", samples=n, seed=seed)
    data, test = (load_motion(tmp_path / d, "one_step_foot") for d in ("train", "test"))
    result = train(FAST, data, test)
    classifier = result.classifier
    assert classifier.spec.touchdown_targets_s == (0.2, 0.4)
    assert classifier.spec.reason_classes == REASON_CLASSES
    assert _outputs(classifier) == classifier.spec.outputs == 1 + 2 + 6
    assert result.test.accuracy > 0.9
    p = classifier.predict_proba(test.features)
    assert p.shape == (len(test),) and np.allclose(p, result.test_probabilities)
    loaded = load_classifier(save_classifier(classifier, tmp_path / "saved"))
    assert loaded.spec == classifier.spec
    assert np.array_equal(loaded.predict_proba(test.features), p)
    plain = train(replace(FAST, touchdown_targets=False, reason_targets=False), data, test)
    assert plain.classifier.spec.touchdown_targets_s == plain.classifier.spec.reason_classes == ()
    assert _outputs(plain.classifier) == 1
    # a folder saved before the auxiliary outputs existed: no such keys in spec.json
    legacy = save_classifier(plain.classifier, tmp_path / "legacy")
    spec = json.loads((legacy / "spec.json").read_text())
    del spec["touchdown_targets_s"], spec["reason_classes"]
    (legacy / "spec.json").write_text(json.dumps(spec))
    old = load_classifier(legacy)
    assert old.spec == plain.classifier.spec
    assert np.array_equal(old.predict_proba(test.features), plain.test_probabilities)
    # a folder written by a newer captrain, with a spec field this code does not know
    newer = save_classifier(plain.classifier, tmp_path / "newer")
    spec = json.loads((newer / "spec.json").read_text())
    (newer / "spec.json").write_text(json.dumps({**spec, "future_outputs": [1]}))
    with pytest.raises(CaptrainError, match=r"\['future_outputs'\] are unknown.*update this"):
        load_classifier(newer)


# --- MLflow tracking, registry, champion rule --------------------------------------------------


def _cfg(datasets: tuple[Path, Path], uri: str, **overrides: object) -> TrainConfig:
    cfg = TrainConfig(
        data=str(datasets[0]),
        test_data=str(datasets[1]),
        hidden=[32, 32],
        learning_rate=3e-3,
        batch_size=64,
        max_epochs=40,
        patience=8,
        num_threads=1,
        accuracy_floor=0.8,
        min_test_samples=100,
        mlflow=MlflowConfig(tracking_uri=uri, experiment="captrain"),
    )
    return replace(cfg, **overrides)  # type: ignore[arg-type]


def test_tracked_run_registers_champion_and_worse_model_does_not_take_it(
    datasets: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    threads = torch.get_num_threads()
    (first,) = train_cli.run(
        _cfg(datasets, uri, num_threads=max(1, threads - 1) or 1, operating_specificity=0.9)
    )
    assert mlflow.active_run() is None and torch.get_num_threads() == threads
    # long trainings show progress on the console, not only in MLflow
    assert "zero_step member 0 epoch 1: train loss" in capsys.readouterr().err

    client = MlflowClient(uri, uri)
    run = client.get_run(first.run_id)
    assert run.data.params["learning_rate"] == "0.003" and run.data.params["motion"] == "zero_step"
    assert run.data.params["dropout"] == "0.1"
    parent = client.get_run(run.data.tags["mlflow.parentRunId"])
    assert client.get_experiment(parent.info.experiment_id).name == "captrain"
    assert run.info.experiment_id == parent.info.experiment_id
    epochs = client.get_metric_history(first.run_id, "val_loss")
    assert len(epochs) == len(first.result.history) and epochs[0].step == 1
    for name in (
        "test_accuracy",
        "test_accuracy_ci95_lo",
        "test_precision_ci95_hi",
        "test_recall",
        "test_roc_auc",
        "test_brier",
        "test_ece",
        "rows_dropped_null",
        "operating_point.threshold",
        "operating_point.test_balanced_precision",
    ):
        assert name in run.data.metrics
    # Lineage: the training and test folders are the run's dataset inputs, as generation
    # logs them (name capgen-<motion>, source the folder, digest from the manifest).
    assert run.inputs is not None
    inputs = {
        next(t.value for t in d.tags if t.key == "mlflow.data.context"): d.dataset
        for d in run.inputs.dataset_inputs
    }
    assert set(inputs) == {"training", "testing"}
    for context, folder in (("training", datasets[0]), ("testing", datasets[1])):
        dataset = inputs[context]
        assert dataset.name == "capgen-zero_step"
        assert dataset.digest == load_motion(folder, "zero_step").manifest_sha256[:16]
        assert str((folder / "zero_step").resolve()) in dataset.source
        assert "captured" in dataset.schema
    artifacts = {a.path for a in client.list_artifacts(first.run_id, "evaluation")}
    assert artifacts == {
        f"evaluation/{n}"
        for n in (
            "confusion_matrix.png",
            "roc_curve.png",
            "reliability.png",
            "normalisation.json",
            "hashes.json",
        )
    }
    name = registered_name("zero_step")
    assert str(client.get_model_version_by_alias(name, CHAMPION).version) == "1"
    assert first.promotion is not None and first.promotion.promoted

    # Same test set, a barely trained model: version 2 exists but champion stays on 1.
    (second,) = train_cli.run(
        _cfg(datasets, uri, max_epochs=1, learning_rate=1e-7, accuracy_floor=0.0)
    )
    assert second.model.version == "2"
    assert str(client.get_model_version_by_alias(name, CHAMPION).version) == "1"
    tags = client.get_run(second.run_id).data.tags
    assert tags["promotion.promoted"] == "false"
    assert "below champion v1" in tags["promotion.reason"]
    assert "on the same test set" in tags["promotion.reason"]  # compared by tags, no re-score
    assert second.promotion is not None and second.promotion.champion_rescored_accuracy is None
    assert mlflow.active_run() is None

    # Below the floor: not promoted, and the reason says so.
    (third,) = train_cli.run(
        _cfg(datasets, uri, max_epochs=1, learning_rate=1e-7, accuracy_floor=0.99)
    )
    assert third.promotion is not None and "below the floor" in third.promotion.reason


def test_champion_scored_on_another_test_set_is_scored_again_on_this_one(
    datasets: tuple[Path, Path], tmp_path: Path
) -> None:
    """A champion from another test set is compared on this one: a worse model is refused with
    the champion's re-scored accuracy, a good one is promoted."""
    other = tmp_path / "other_test"
    write_synthetic_dataset(other, samples=300, seed=3, shard_size=150)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri, uri)
    name = registered_name("zero_step")
    (first,) = train_cli.run(_cfg(datasets, uri))
    assert first.promotion is not None and first.promotion.promoted

    (worse,) = train_cli.run(
        _cfg((datasets[0], other), uri, max_epochs=1, learning_rate=1e-7, accuracy_floor=0.0)
    )
    assert worse.promotion is not None and not worse.promotion.promoted
    assert "re-scored on this test set" in worse.promotion.reason
    rescored = worse.promotion.champion_rescored_accuracy
    assert rescored is not None and rescored > worse.result.test.accuracy
    # The champion's accuracy on the other set, by hand, is what the rule used.
    test = load_motion(other, "zero_step")
    champion = CapturabilityModel.load(f"models:/{name}/1", tracking_uri=uri)
    by_hand = classification_report(test.labels, champion.predict_proba(test.features))
    assert rescored == pytest.approx(by_hand.accuracy)
    metrics = client.get_run(worse.run_id).data.metrics
    assert metrics["promotion.champion_rescored_accuracy"] == pytest.approx(rescored)

    # The champion's own config and seed: the same weights, so exactly its accuracy (>=).
    (same,) = train_cli.run(_cfg((datasets[0], other), uri, accuracy_floor=0.0))
    assert same.result.test.accuracy == pytest.approx(rescored)
    assert same.promotion is not None and same.promotion.promoted
    assert "re-scored on this test set" in same.promotion.reason
    assert str(client.get_model_version_by_alias(name, CHAMPION).version) == "3"


def test_champion_that_cannot_be_scored_is_not_comparable(
    datasets: tuple[Path, Path], tmp_path: Path
) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    train_cli.run(_cfg(datasets, uri))
    client = MlflowClient(uri, uri)
    name = registered_name("zero_step")
    (second,) = train_cli.run(
        _cfg(datasets, uri, max_epochs=1, learning_rate=1e-7, accuracy_floor=0.0)
    )
    assert second.model.version == "2"
    assert str(client.get_model_version_by_alias(name, CHAMPION).version) == "1"

    def cannot(version: str) -> float:
        raise CaptrainError(f"v{version} has feature schema 0")

    decision = promote_if_better(client, name, "2", 1.0, "another-test-set", 0.5, cannot)
    assert not decision.promoted and "cannot be scored" in decision.reason
    assert "feature schema 0" in decision.reason and "not comparable" in decision.reason
    assert decision.previous_version == "1" and decision.champion_rescored_accuracy is None
    without = promote_if_better(client, name, "2", 1.0, "another-test-set", 0.5)
    assert not without.promoted and "not comparable" in without.reason
    assert str(client.get_model_version_by_alias(name, CHAMPION).version) == "1"

    # The scorer loads registry versions only (never the shipped folder), and turns any
    # failure into a CaptrainError the rule can report.
    test = load_motion(datasets[1], "zero_step")
    score = train_cli.champion_scorer(name, test, 0.5)
    assert score("1") == pytest.approx(
        float(client.get_model_version(name, "1").tags["test_accuracy"])
    )
    with pytest.raises(CaptrainError, match="has no version 99 in the registry"):
        score("99")

    # A NaN accuracy never passes the floor; the champion itself is not promoted again.
    nan = promote_if_better(client, name, "2", float("nan"), "x", 0.0)
    assert not nan.promoted and "below the floor" in nan.reason
    again = promote_if_better(client, name, "1", 1.0, "x", 0.5)
    assert not again.promoted and "already champion" in again.reason

    # A champion without a usable accuracy tag is scored again, even on the same test set.
    same_set = client.get_model_version(name, "1").tags["test_set_sha256"]
    client.delete_model_version_tag(name, "1", "test_accuracy")
    rescored = promote_if_better(client, name, "2", 0.0, same_set, 0.0, lambda v: 0.25)
    assert not rescored.promoted and rescored.champion_rescored_accuracy == 0.25
    assert "no usable test_accuracy tag" in rescored.reason and "re-scored" in rescored.reason
    assert str(client.get_model_version_by_alias(name, CHAMPION).version) == "1"

    # A champion measured at another threshold is scored again at this one; without a scorer
    # the two are not comparable. cap-train recorded v1's threshold.
    assert client.get_model_version(name, "1").tags[TAG_THRESHOLD] == "0.5"
    client.set_model_version_tag(name, "1", "test_accuracy", "0.9")
    other = promote_if_better(client, name, "2", 0.95, same_set, 0.0, threshold=0.3)
    assert not other.promoted and "not comparable" in other.reason
    assert "scored at threshold 0.5, this model at 0.3" in other.reason
    again_at = promote_if_better(client, name, "2", 0.95, same_set, 0.0, lambda v: 0.96, 0.3)
    assert not again_at.promoted and again_at.champion_rescored_accuracy == 0.96
    assert "re-scored on this test set at threshold 0.3" in again_at.reason
    same_threshold = promote_if_better(client, name, "2", 0.95, same_set, 0.0, threshold=0.5)
    assert same_threshold.promoted  # 0.95 >= the recorded 0.9, both at 0.5
    client.set_registered_model_alias(name, CHAMPION, "1")

    # A parallel job crowns its own version (v3) while this decision re-scores the champion:
    # the rule does not overwrite what it has not judged.
    v2 = client.get_model_version(name, "2")
    third = client.create_model_version(name, v2.source, v2.run_id).version
    assert str(third) == "3"

    def crowned_meanwhile(version: str) -> float:
        client.set_registered_model_alias(name, CHAMPION, "3")
        return 0.0

    raced = promote_if_better(client, name, "2", 1.0, "another", 0.0, crowned_meanwhile)
    assert not raced.promoted and "champion moved from v1 to v3" in raced.reason
    assert str(client.get_model_version_by_alias(name, CHAMPION).version) == "3"


def test_invalid_dataset_stops_before_any_run(tmp_path: Path) -> None:
    folder = write_synthetic_dataset(tmp_path / "train", samples=40, shard_size=20)
    (folder / "part-00000.parquet").unlink()
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    cfg = _cfg((tmp_path / "train", tmp_path / "train"), uri)
    with pytest.raises(InvalidDatasetError, match=r"part-00000.parquet: missing"):
        train_cli.run(cfg)
    assert not (tmp_path / "mlflow.db").exists()


# --- Hydra config ------------------------------------------------------------------------------


def test_hydra_config_composes_with_paper_defaults() -> None:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        dict_cfg = compose("train", overrides=["data=d", "test_data=t", "motion=all", "ensemble=5"])
        cfg = OmegaConf.to_object(dict_cfg)
        assert isinstance(cfg, TrainConfig)
        assert (cfg.dropout, cfg.learning_rate, cfg.ensemble) == (0.1, 5e-5, 5)
        assert cfg.mlflow.experiment == "captrain"
        assert train_cli.motions_of(cfg.motion) == [
            "zero_step",
            "one_step_foot",
            "one_step_palm_same",
            "one_step_palm_opposite",
        ]
        with pytest.raises(ConfigCompositionException):
            compose("train", overrides=["data=d", "test_data=t", "learning_rat=1"])


def test_hydra_multirun_gives_one_clean_run_per_job(
    datasets: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The basic launcher runs both jobs in this process: neither may leak into the other.
    The sweep is written with the training issue's names (``model.hidden_units``,
    ``train.lr``), which fold into ``hidden`` and ``learning_rate``."""
    monkeypatch.chdir(tmp_path)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    threads = torch.get_num_threads()
    argv = [
        "cap-train",
        "-m",
        f"data={datasets[0]}",
        f"test_data={datasets[1]}",
        f"mlflow.tracking_uri={uri}",
        "hidden=[8]",
        "max_epochs=2",
        "register=false",
        "min_test_samples=100",
        f"num_threads={max(1, threads - 1)}",
        "model.hidden_units=8,16",
        "train.lr=2e-3",
    ]
    monkeypatch.setattr("sys.argv", argv)
    train_cli.main()
    assert mlflow.active_run() is None and torch.get_num_threads() == threads
    client = MlflowClient(uri, uri)
    experiment = client.get_experiment_by_name("captrain")
    assert experiment is not None
    runs = client.search_runs([experiment.experiment_id])
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    assert len(parents) == 2 and len(children) == 2
    assert {r.data.tags["mlflow.parentRunId"] for r in children} == {r.info.run_id for r in parents}
    assert sorted(r.data.params["hidden"] for r in children) == ["[16]", "[8]"]
    assert sorted(r.data.params["model.hidden_units"] for r in children) == ["16", "8"]
    assert {r.data.params["learning_rate"] for r in children} == {"0.002"}
    assert all(r.info.status == "FINISHED" for r in runs)
    # each job's runs say which job and overrides they are, so the UI tells them apart
    assert sorted(r.info.run_name for r in parents) == [
        "train-zero_step-job0",
        "train-zero_step-job1",
    ]
    for r in runs:
        units = r.data.params["model.hidden_units"]
        assert r.data.tags[train_cli.TAG_JOB_NUM] == {"8": "0", "16": "1"}[units]
        pairs = (o.split("=", 1) for o in json.loads(r.data.tags[train_cli.TAG_OVERRIDES]))
        overrides = {k: v for k, v in pairs}
        assert overrides["model.hidden_units"] == units and "train.lr" in overrides


@pytest.mark.slow
def test_end_to_end_on_really_generated_labels(
    ray_session: str, datasets: tuple[Path, Path], tmp_path: Path
) -> None:
    """Real capgen generation (sampler, Talos labeler, Ray) -> cap-train -> loaded model."""
    from capgen.generation import GenerationSettings, generate
    from capgen.robot import load_robot_config
    from captrain.inference import CapturabilityModel

    talos = load_robot_config("talos")
    for name, seed, n in (("train", 0, 80), ("test", 1, 40)):
        settings = GenerationSettings("zero_step", n, seed, talos, shard_size=20)
        generate([settings], tmp_path / name, progress=False)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    cfg = _cfg(
        (tmp_path / "train", tmp_path / "test"),
        uri,
        max_epochs=5,
        accuracy_floor=0.0,
        min_test_samples=0,
    )
    (outcome,) = train_cli.run(cfg)
    test = load_motion(tmp_path / "test", "zero_step")
    assert outcome.result.test.n == len(test) == 40 - test.dropped_null
    model = CapturabilityModel.load("models:/capturability-zero_step@champion", tracking_uri=uri)
    p = model.predict_proba(test.features)
    assert model.resolved.version == "1" and np.all((p >= 0.0) & (p <= 1.0))
