"""Learning curve of a capturability classifier, also on a generation that is still running.

Trains the default ``cap-train`` classifier (``conf/train.yaml`` defaults: 3 x 256 ReLU,
dropout 0.1, Adam 5e-5, patience 30, temperature scaling) on nested shares of a training
folder's *finished* shards (:func:`captrain.data.read_shards`: every ``part-*.parquet`` there,
which the atomic write protocol renames into place only once complete) and scores each on a
complete, validated test set. It answers "how much data does this motion need?" hours before
the paper-scale set is done. It is exploratory on purpose: nothing goes to MLflow or the
registry, and the training folder is not validated (``cap-train`` is what trains models
that ship; with a complete folder, ``cap-train train_fraction=...`` gives the same curve as
tracked runs). With ``--json`` the last line of stdout is::

    {"motion", "train", "test", "shards", "rows", "captured_fraction", "test_rows",
     "settings", "date", "points": [{"fraction", "rows", "n_train", "n_val", "best_epoch",
     "temperature", "precision", "precision_ci", "recall", "recall_ci", "accuracy",
     "accuracy_ci", "specificity", "balanced_precision", "balanced_precision_ci",
     "balanced_accuracy", "balanced_accuracy_ci", "roc_auc", "brier", "ece", "wall_s",
     "test_errors_by_reason": {reason: [errors, samples]}}]}

Run as ``.venv/bin/python benchmarks/learning_curve.py --motion one_step_foot --train
/work/data/capture-v6/train --test /work/data/capture-v6/test --fractions 0.25,0.5,1 --json``.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from dataclasses import asdict, fields, replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
import pyarrow as pa  # noqa: E402
import pyarrow.dataset as pads  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from omegaconf.errors import OmegaConfBaseException  # noqa: E402

from capgen.capture.problem import MOTIONS  # noqa: E402
from captrain.data import LabelledData, load_motion, read_shards, subset_mask  # noqa: E402
from captrain.train import TrainSettings, train  # noqa: E402
from workflows.config import TrainConfig  # noqa: E402
from workflows.train import settings_of  # noqa: E402


def finished_shards(train_root: Path, motion: str) -> list[Path]:
    """The ``part-*.parquet`` files of ``train_root/<motion>`` (or ``train_root`` itself)."""
    folder = train_root / motion if (train_root / motion).is_dir() else train_root
    files = sorted(folder.glob("part-*.parquet"))
    if not files:
        raise SystemExit(f"--train: no part-*.parquet under {folder}; is it a capgen folder?")
    return files


def reasons_by_id(test_root: Path, motion: str) -> dict[str, str]:
    """``sample_id -> reason`` of the test set."""
    folder = test_root / motion if (test_root / motion).is_dir() else test_root
    table = pads.dataset(str(folder), format="parquet").to_table(columns=["sample_id", "reason"])
    ids, reasons = table.column("sample_id").to_pylist(), table.column("reason").to_pylist()
    return dict(zip(ids, reasons, strict=True))


def errors_by_reason(
    test: LabelledData, predicted: npt.NDArray[np.bool_], reasons: dict[str, str]
) -> dict[str, list[int]]:
    """``reason -> [wrong predictions, test samples]``, most frequent reason first."""
    total: Counter[str] = Counter()
    wrong: Counter[str] = Counter()
    for sample_id, p, y in zip(test.sample_ids, predicted, test.labels, strict=True):
        reason = reasons[str(sample_id)]
        total[reason] += 1
        wrong[reason] += int(bool(p) != bool(y))
    return {r: [wrong[r], n] for r, n in total.most_common()}


def with_overrides(
    config: TrainConfig, overrides: list[str], parser: argparse.ArgumentParser
) -> TrainConfig:
    """``config`` with each ``FIELD=VALUE`` of ``overrides`` applied, typed and checked by the
    :class:`TrainConfig` schema as ``cap-train`` would; an unknown field, a malformed item or
    a value of the wrong type is a usage error naming it."""
    names = {f.name for f in fields(TrainConfig)} - {
        "data",
        "test_data",
        "mlflow",
        "motion",
        "model",
        "train",
        "allow_labeler_mismatch",  # cap-train's check of test_data; this script has none
        "allow_incomplete_data",  # this script reads the finished shards anyway
    } | {"model.hidden_units", "train.lr"}
    for item in overrides:
        name, sep, _ = item.partition("=")
        if not sep or name not in names:
            parser.error(
                f"--set {item!r}: give FIELD=VALUE with FIELD one of {', '.join(sorted(names))}"
            )
    try:
        merged = OmegaConf.merge(OmegaConf.structured(config), OmegaConf.from_dotlist(overrides))
    except OmegaConfBaseException as error:
        parser.error(f"--set: {error}".splitlines()[0])
    result = OmegaConf.to_object(merged)
    assert isinstance(result, TrainConfig)
    return result.resolved()


def write_predictions(
    path: Path, test: LabelledData, probabilities: npt.NDArray[np.floating[Any]]
) -> None:
    """Write ``sample_id``, the stored ``captured`` label and the model's calibrated
    ``probability`` of every test sample to the Parquet file ``path`` (parents made)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.table(
        {
            "sample_id": pa.array([str(i) for i in test.sample_ids], pa.string()),
            "captured": pa.array(np.asarray(test.labels, dtype=bool)),
            "probability": pa.array(np.asarray(probabilities, dtype=np.float64)),
        }
    )
    pq.write_table(table, path)


def curve_point(
    settings: TrainSettings,
    data: LabelledData,
    test: LabelledData,
    fraction: float,
    reasons: dict[str, str],
    predictions: Path | None = None,
) -> dict[str, Any]:
    """Train on ``fraction`` of ``data`` (nested hash subsets) and score on ``test``; with
    ``predictions``, write the test probabilities there (see :func:`write_predictions`)."""
    start = time.perf_counter()
    result = train(replace(settings, train_fraction=fraction), data, test)
    report = result.test
    predicted = result.test_probabilities >= settings.threshold
    if predictions is not None:
        write_predictions(predictions, test, result.test_probabilities)
    return {
        "fraction": fraction,
        "rows": int(subset_mask(data.sample_ids, fraction).sum()),
        "n_train": result.n_train,
        "n_val": result.n_val,
        "best_epoch": result.best_epochs[0] if len(result.best_epochs) == 1 else result.best_epochs,
        "temperature": result.temperature,
        "precision": report.precision,
        "precision_ci": list(report.precision_ci),
        "recall": report.recall,
        "recall_ci": list(report.recall_ci),
        "accuracy": report.accuracy,
        "accuracy_ci": list(report.accuracy_ci),
        "specificity": report.specificity,
        "balanced_precision": report.balanced_precision,
        "balanced_precision_ci": list(report.balanced_precision_ci),
        "balanced_accuracy": report.balanced_accuracy,
        "balanced_accuracy_ci": list(report.balanced_accuracy_ci),
        "roc_auc": report.roc_auc,
        "brier": report.brier,
        "ece": report.ece,
        "wall_s": time.perf_counter() - start,
        "test_errors_by_reason": errors_by_reason(test, predicted, reasons),
    }


def main(argv: list[str] | None = None) -> None:
    """Parse the command line, train one point per fraction, print the table and JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--motion", required=True, choices=list(MOTIONS))
    parser.add_argument("--train", type=Path, required=True, help="training data root or folder")
    parser.add_argument("--test", type=Path, required=True, help="complete test data root")
    parser.add_argument("--fractions", default="0.25,0.5,1", help="comma-separated, in (0, 1]")
    parser.add_argument("--learning-rate", type=float, default=None, help="default: conf's")
    parser.add_argument(
        "--no-touchdown-targets",
        action="store_true",
        help="train on the capture label alone (default: conf's touchdown_targets)",
    )
    parser.add_argument(
        "--no-reason-targets",
        action="store_true",
        help="no reason output (default: conf's reason_targets)",
    )
    parser.add_argument("--seed", type=int, default=None, help="default: conf's")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="any other cap-train setting (a TrainConfig field, YAML value), repeatable: "
        "--set max_epochs=600 --set hidden=[512,512,512]",
    )
    parser.add_argument(
        "--predictions",
        type=Path,
        default=None,
        help="write the last point's test predictions (sample_id, captured, probability) "
        "to this Parquet file, e.g. for benchmarks/error_neighbourhood.py",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON line at the end")
    args = parser.parse_args(argv)
    try:
        fractions = [float(f) for f in args.fractions.split(",")]
    except ValueError:
        parser.error(f"--fractions: {args.fractions!r} is not a list like 0.25,0.5,1")
    defaults = TrainConfig(data="", test_data="")
    if args.learning_rate is not None:
        defaults = replace(defaults, learning_rate=args.learning_rate)
    if args.no_touchdown_targets:
        defaults = replace(defaults, touchdown_targets=False)
    if args.no_reason_targets:
        defaults = replace(defaults, reason_targets=False)
    if args.seed is not None:
        defaults = replace(defaults, seed=args.seed)
    defaults = with_overrides(defaults, args.overrides, parser)
    settings = settings_of(defaults)  # the cap-train defaults, one place
    torch.set_num_threads(defaults.num_threads)

    shards = finished_shards(args.train, args.motion)
    data = read_shards(shards, args.motion)
    test = load_motion(args.test, args.motion)  # validated: the yardstick must be complete
    reasons = reasons_by_id(args.test, args.motion)
    print(
        f"{args.motion}: {len(shards)} finished shards, {len(data)} labelled rows "
        f"({data.labels.mean():.3f} captured); test {len(test)}",
        file=sys.stderr,
        flush=True,
    )
    points = []
    for fraction in fractions:
        point = curve_point(settings, data, test, fraction, reasons, args.predictions)
        points.append(point)
        print(
            f"  {fraction:g}: {point['rows']} rows, best epoch {point['best_epoch']}, "
            f"precision {point['precision']:.3f}, recall {point['recall']:.3f}, accuracy "
            f"{point['accuracy']:.4f} {point['accuracy_ci']}, {point['wall_s']:.0f} s",
            file=sys.stderr,
            flush=True,
        )
    if args.json:
        print(
            json.dumps(
                {
                    "motion": args.motion,
                    "train": str(args.train),
                    "test": str(args.test),
                    "shards": len(shards),
                    "rows": len(data),
                    "captured_fraction": float(data.labels.mean()),
                    "test_rows": len(test),
                    "settings": asdict(settings),
                    "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
                    "points": points,
                }
            )
        )


if __name__ == "__main__":
    main()
