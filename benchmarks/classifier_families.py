"""Is a classifier's gap to the paper in the network or in the labels? Other model families.

Trains, on the same training split as ``cap-train`` (the rows whose ``sample_id`` hash is not
in validation, :func:`captrain.data.split`), classifiers of families other than the shipped
fully connected network, and scores each on the separately seeded test set with the metrics
of ``cap-train`` (:func:`captrain.metrics.classification_report`, threshold 0.5):

- ``gradient_boosting``: scikit-learn's ``HistGradientBoostingClassifier`` (histogram
  gradient-boosted trees, early stopping on the validation split), a family with no
  smoothness prior, strong on tabular data of a few dozen columns;
- ``knn``: ``KNeighborsClassifier`` on the features standardised with the training split's
  statistics (``--k`` neighbours, distance-weighted): what the labels of a sample's nearest
  training problems say, with no model at all.

If very different families land within a point of the network on the same test set, the
network is not what limits the accuracy: the labels' decision pockets are (docs/results.md).
Nothing goes to MLflow; a research script, not part of the product (scikit-learn is a
dependency of MLflow's, not of ours). With ``--json`` the last line of stdout is::

    {"motion", "train", "test", "n_train", "n_val", "n_test", "date", "models":
     {family: {"accuracy", "accuracy_ci", "precision", "recall", "roc_auc", "brier", "ece",
      "errors" (wrong test predictions), "fit_s", "settings"}}}

Run as ``.venv/bin/python benchmarks/classifier_families.py --motion one_step_foot --train
/work/data/capture-v10/train --test /work/data/capture-v10/test --json``.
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
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402

from capgen.capture.problem import MOTIONS  # noqa: E402
from captrain.data import LabelledData, load_motion, split  # noqa: E402
from captrain.errors import CaptrainError  # noqa: E402
from captrain.metrics import classification_report  # noqa: E402


def report_of(
    labels: npt.NDArray[np.bool_], probabilities: npt.NDArray[np.float64]
) -> dict[str, Any]:
    """The test figures of one family, as the JSON line writes them."""
    report = classification_report(labels, probabilities)
    return {
        "accuracy": report.accuracy,
        "accuracy_ci": list(report.accuracy_ci),
        "precision": report.precision,
        "recall": report.recall,
        "roc_auc": report.roc_auc,
        "brier": report.brier,
        "ece": report.ece,
        "errors": report.fp + report.fn,
    }


def gradient_boosting(
    train: LabelledData, val: LabelledData, test: LabelledData, max_iter: int, seed: int
) -> tuple[npt.NDArray[np.float64], dict[str, Any]]:
    """Test probabilities of gradient-boosted trees, early-stopped on the validation split.

    Trees are added 50 at a time (warm start) until 200 more have not lowered the validation
    log loss (our split, not scikit-learn's own random one); the test probabilities are those
    of the tree count with the lowest validation loss.
    """
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.metrics import log_loss

    settings = {"learning_rate": 0.1, "max_leaf_nodes": 63}
    model = HistGradientBoostingClassifier(
        **settings, max_iter=50, early_stopping=False, random_state=seed, warm_start=True
    )
    best_loss, best_trees = float("inf"), 0
    for trees in range(50, max_iter + 1, 50):
        model.set_params(max_iter=trees)
        model.fit(train.features, train.labels)
        loss = float(log_loss(val.labels, model.predict_proba(val.features)[:, 1]))
        if loss < best_loss:
            best_loss, best_trees = loss, trees
        elif trees - best_trees >= 200:
            break
    losses = [
        float(log_loss(val.labels, p[:, 1])) for p in model.staged_predict_proba(val.features)
    ]
    best = int(np.argmin(losses))
    stages = model.staged_predict_proba(test.features)
    p_test = next(p for stage, p in enumerate(stages) if stage == best)
    return p_test[:, 1], {**settings, "trees": best + 1, "val_log_loss": losses[best]}


def nearest_neighbours(
    train: LabelledData, test: LabelledData, k: int
) -> tuple[npt.NDArray[np.float64], dict[str, Any]]:
    """Test probabilities of distance-weighted k nearest neighbours on standardised features."""
    from sklearn.neighbors import KNeighborsClassifier

    mean, std = train.features.mean(axis=0), train.features.std(axis=0)
    std[std == 0] = 1.0
    model = KNeighborsClassifier(n_neighbors=k, weights="distance")
    model.fit((train.features - mean) / std, train.labels)
    return model.predict_proba((test.features - mean) / std)[:, 1], {"k": k}


def main(argv: list[str] | None = None) -> int:
    """Train each family, score it on the test set, print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--motion", required=True, choices=MOTIONS)
    parser.add_argument("--train", type=Path, required=True, help="training data root")
    parser.add_argument("--test", type=Path, required=True, help="test data root")
    parser.add_argument("--val-fraction", type=float, default=0.2, help="as cap-train's")
    parser.add_argument(
        "--max-iter", type=int, default=2000, help="most boosted trees (a multiple of 50)"
    )
    parser.add_argument("--k", type=int, default=15, help="neighbours")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--families", default="gradient_boosting,knn")
    parser.add_argument("--json", action="store_true", help="print one JSON line at the end")
    args = parser.parse_args(argv)
    families = [f.strip() for f in args.families.split(",") if f.strip()]
    unknown = sorted(set(families) - {"gradient_boosting", "knn"})
    if unknown or not families:
        parser.error(f"--families: unknown {unknown}; choose from gradient_boosting, knn")
    if args.max_iter < 50 or args.max_iter % 50:
        parser.error(f"--max-iter: {args.max_iter} is not a positive multiple of 50")
    if args.k < 1:
        parser.error(f"--k: {args.k} neighbours; give at least 1")
    if not 0.0 < args.val_fraction < 1.0:
        parser.error(f"--val-fraction: {args.val_fraction} is not in (0, 1)")
    try:
        data = load_motion(args.train, args.motion)
        test = load_motion(args.test, args.motion)
    except CaptrainError as error:
        parser.error(f"--train / --test: {error}")
    train, val = split(data, args.val_fraction)
    sizes = f"train {len(train)}, validation {len(val)}, test {len(test)}"
    print(f"{args.motion}: {sizes}", file=sys.stderr)
    models: dict[str, Any] = {}
    for family in families:
        start = time.perf_counter()
        if family == "gradient_boosting":
            p, settings = gradient_boosting(train, val, test, args.max_iter, args.seed)
        else:
            p, settings = nearest_neighbours(train, test, args.k)
        figures = report_of(test.labels, p)
        models[family] = {**figures, "fit_s": time.perf_counter() - start, "settings": settings}
        print(
            f"{family}: accuracy {figures['accuracy']:.4f} precision {figures['precision']:.4f} "
            f"recall {figures['recall']:.4f} errors {figures['errors']} ({settings})",
            file=sys.stderr,
        )
    if args.json:
        print(
            json.dumps(
                {
                    "motion": args.motion,
                    "train": str(args.train),
                    "test": str(args.test),
                    "n_train": len(train),
                    "n_val": len(val),
                    "n_test": len(test),
                    "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
                    "models": models,
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
