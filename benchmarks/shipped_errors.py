"""Test errors of a shipped (or any saved) capturability model, by the labeler's reason.

Scores a model folder (``models/<motion>``, or any folder :class:`CapturabilityModel` loads)
on a complete, validated test set at the model's own threshold and counts its wrong
predictions per stored ``reason`` (``captured``, ``dynamics_infeasible``, ``no_consensus``,
...). It says where a model's errors are (missed captures, or the labeler's near-miss
pockets) without training anything: ``benchmarks/learning_curve.py`` gives the same
breakdown for the models it trains, with the same counting (its ``errors_by_reason``).

``--at-specificity S`` also scores the model at the threshold where its specificity on this
test set reaches ``S`` (e.g. the 0.96 that the paper's precision and recall imply on a
half-captured test set): where its ROC curve passes a published operating point. That
threshold is read off the test set itself, so its figures are not held-out ones. With
``--val-data DIR`` (a training data folder, finished shards only) the threshold is read off
that folder's validation split instead (the ``sample_id`` hash of :func:`captrain.data.split`
at the model's ``val_fraction``): held out for a model trained on any of that folder's samples
with the same ``val_fraction`` (its training rows are never validation rows), as
``cap-train operating_specificity=S`` chooses it.
With ``--json`` the last line of stdout is::

    {"model", "motion", "version", "test", "threshold", "test_rows", "errors", "accuracy",
     "errors_by_reason": {reason: [errors, samples]}, "metrics": {name: value},
     "at_specificity": null | {"target", "threshold", "chosen_on", "metrics",
                               "validation_rows", "validation_metrics"}, "date"}

where ``metrics`` are :meth:`ClassificationReport.as_metrics` (precision, recall,
specificity, balanced figures, with their 95 % intervals) at that threshold.

Run as ``.venv/bin/python benchmarks/shipped_errors.py --model models/one_step_palm_same
--test /work/data/capture-v10/test --json``.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from learning_curve import errors_by_reason, reasons_by_id  # noqa: E402  (beside this script)

from captrain.data import load_motion, split  # noqa: E402
from captrain.inference import CapturabilityModel  # noqa: E402
from captrain.metrics import classification_report, threshold_at_specificity  # noqa: E402
from captrain.shipped import ShippedModelError, read_shipped  # noqa: E402
from captrain.train import operating_point  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--model", type=Path, required=True, help="model folder, e.g. models/zero_step"
    )
    parser.add_argument(
        "--test", type=Path, required=True, help="test set root (capgen folder of the motion)"
    )
    parser.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="decision threshold (default: the shipped folder's params.json, else 0.5)",
    )
    parser.add_argument(
        "--at-specificity",
        type=float,
        default=None,
        help="also score at the threshold where the test specificity reaches this, in (0, 1)",
    )
    parser.add_argument(
        "--val-data",
        type=Path,
        default=None,
        help="with --at-specificity: read the threshold off this training data folder's "
        "validation split (held out) instead of the test set",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON line at the end")
    args = parser.parse_args(argv)
    if args.val_data is not None and args.at_specificity is None:
        parser.error("--val-data: only with --at-specificity S (e.g. --at-specificity 0.96)")
    if args.val_data is not None and not args.val_data.is_dir():
        parser.error(f"--val-data: {args.val_data} is not a folder; pass the training data root")
    if args.at_specificity is not None and not 0.0 < args.at_specificity < 1.0:
        parser.error(f"--at-specificity: {args.at_specificity} is not in (0, 1); pass e.g. 0.96")
    if not args.model.is_dir():
        parser.error(f"--model: {args.model} is not a folder; pass e.g. models/zero_step")
    model = CapturabilityModel.load(str(args.model))  # checks the feature schema
    try:
        shipped = read_shipped(args.model)
    except ShippedModelError:  # not a cap-ship folder
        shipped = None
    threshold = args.threshold
    if threshold is None:
        threshold = shipped.threshold if shipped is not None else None
        threshold = 0.5 if threshold is None else threshold
    test = load_motion(args.test, model.motion)  # validated: the yardstick must be complete
    reasons = reasons_by_id(args.test, model.motion)
    probabilities = model.predict_proba(test.features)
    predicted = probabilities >= threshold
    by_reason = errors_by_reason(test, predicted, reasons)
    report = classification_report(test.labels, probabilities, threshold)
    at_specificity = None
    if args.at_specificity is not None:
        validation = None
        if args.val_data is None:
            chosen = threshold_at_specificity(test.labels, probabilities, args.at_specificity)
            where = "read off this test set"
        else:
            params = shipped.params if shipped is not None else {}
            val_fraction = float(params.get("val_fraction", 0.2))
            data = load_motion(args.val_data, model.motion, finished_only=True)
            _, val_split = split(data, val_fraction)
            val_p = model.predict_proba(val_split.features)
            point = operating_point(
                args.at_specificity, val_split.labels, val_p, test.labels, probabilities
            )
            chosen, validation = point.threshold, point.validation
            where = (
                f"read off the {len(val_split)} validation rows of {args.val_data} at "
                f"val_fraction {val_fraction:g}: held out"
            )
        there = classification_report(test.labels, probabilities, chosen)
        at_specificity = {
            "target": args.at_specificity,
            "threshold": chosen,
            "chosen_on": "test" if validation is None else "validation",
            "metrics": there.as_metrics(prefix=""),
            "validation_rows": None if validation is None else validation.n,
            "validation_metrics": None if validation is None else validation.as_metrics(""),
        }
        print(
            f"at specificity >= {args.at_specificity:g} (threshold {chosen:.4f}, {where}): "
            f"test recall {there.recall:.4f}, specificity {there.specificity:.4f}, "
            f"balanced precision {there.balanced_precision:.4f}, balanced accuracy "
            f"{there.balanced_accuracy:.4f}",
            file=sys.stderr,
        )
    errors = sum(wrong for wrong, _ in by_reason.values())
    for reason, (wrong, n) in by_reason.items():
        print(f"  {reason}: {wrong} of {n}", file=sys.stderr)
    print(
        f"{model.motion} ({args.model}): {errors} errors of {len(test)}, accuracy "
        f"{1 - errors / len(test):.4f} at threshold {threshold:g}",
        file=sys.stderr,
    )
    if args.json:
        print(
            json.dumps(
                {
                    "model": str(args.model),
                    "motion": model.motion,
                    "version": model.resolved.version,
                    "test": str(args.test),
                    "threshold": threshold,
                    "test_rows": len(test),
                    "errors": errors,
                    "accuracy": 1 - errors / len(test),
                    "errors_by_reason": by_reason,
                    "metrics": report.as_metrics(prefix=""),
                    "at_specificity": at_specificity,
                    "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
