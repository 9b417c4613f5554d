"""Are a classifier's test errors wrong labels or unlearnt regions? Relabel their neighbours.

Reads the test predictions that ``benchmarks/learning_curve.py --predictions FILE`` writes
(``sample_id``, stored ``captured``, calibrated ``probability``), or makes them with a trained
model (``--model``: a model folder such as ``models/zero_step`` or a registry URI, loaded by
:class:`captrain.inference.CapturabilityModel`, the test set validated first), and draws two
groups of test samples of one motion:

- ``errors``: ``--n`` samples the classifier gets wrong (``probability >= --threshold`` differs
  from the stored label);
- ``control``: ``--n`` correctly classified samples, those whose probabilities are nearest the
  threshold (as close to the decision boundary as a classifier can tell, but learnt);

both among the samples whose stored reason is one of ``--reasons`` when it is given.

Each sample's problem gets ``--neighbours`` perturbed copies (the CoM moved by ``--com-mm`` in
a random direction, each linear momentum component scaled by ``1 + --momentum-rel * N(0, 1)``,
:func:`label_stability.perturbed`), labelled with this checkout's labeler (default
``CaptureSettings`` and ``--robot``; a data set whose manifest records other labeler settings
or another robot config is refused: run the tool from a checkout at the data's commit).
What the neighbours say:

- an error whose neighbours share its stored label lies inside a region of that label that the
  classifier has not learnt: more data, or a better model, can fix it;
- an error whose decided neighbours all take the other label (``isolated``) is a label that
  disagrees with everything around it: an isolated flip of the optimiser that no smooth
  classifier should learn, so the share of such errors bounds what more data can buy.

The test cannot see an optimiser that fails the same way over a whole region: its neighbours
share the failure. The control group says what "near the boundary" looks like for labels the
classifier did learn; it is chosen nearest the threshold, the errors are not, so each group's
distance from the threshold (``probability_distance``: mean and median ``|p - threshold|``)
is reported beside it. A neighbour the labeler could not decide (``captured`` null) is
counted in ``undecided`` and left out of the agreement. With ``--json`` the last line of
stdout is::

    {"data", "motion", "predictions", "model", "reasons", "n", "neighbours", "com_mm",
     "momentum_rel", "threshold", "seed", "test_rows", "test_errors", "seconds",
     "groups": {"errors" | "control": {"samples", "probability_distance": {"mean",
                "median"}, "neighbour_labels", "undecided", "agree_fraction", "isolated",
                "isolated_fraction", "unanimous", "by_stored_reason":
                {reason: {"samples", "agree_fraction", "isolated"}},
                "neighbour_reasons": {"<stored> -> <neighbour>": count}}}}

where ``agree_fraction`` is the share of decided neighbour labels equal to the stored label,
``isolated`` counts samples with decided neighbours of which none agrees and ``unanimous``
samples with every neighbour decided and agreeing. Run as ``.venv/bin/python
benchmarks/error_neighbourhood.py --data /work/data/capture-v7/test --motion one_step_foot
--predictions /tmp/foot_pred.parquet --n 60 --json``.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from dataclasses import asdict  # noqa: E402
from pathlib import Path  # noqa: E402
from types import ModuleType  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
import pyarrow as pa  # noqa: E402
import pyarrow.compute as pc  # noqa: E402
import pyarrow.dataset as pads  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from capgen.capture.labeler import CaptureLabeler, CaptureSettings  # noqa: E402
from capgen.capture.problem import MOTIONS, CaptureProblem  # noqa: E402
from capgen.robot import RobotConfig, load_robot, load_robot_config  # noqa: E402
from capgen.shards import MANIFEST_NAME, problems_from_table, read_manifest  # noqa: E402
from captrain.data import load_motion  # noqa: E402
from captrain.inference import CapturabilityModel  # noqa: E402

PROGRESS_EVERY = 10


def _sibling(name: str) -> ModuleType:
    """A script of this folder as a module (``benchmarks/`` is not a package)."""
    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name(f"{name}.py"))
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


perturbed = _sibling("label_stability").perturbed


def select_groups(
    captured: npt.NDArray[np.bool_],
    probability: npt.NDArray[np.floating[Any]],
    n: int,
    threshold: float,
    rng: np.random.Generator,
    eligible: npt.NDArray[np.bool_] | None = None,
) -> dict[str, npt.NDArray[np.intp]]:
    """Row indices of the two groups: ``errors``, up to ``n`` misclassified rows drawn at
    random, and ``control``, the ``n`` correctly classified rows nearest the threshold; only
    among the ``eligible`` rows when given."""
    predicted = probability >= threshold
    keep = np.ones(len(captured), bool) if eligible is None else np.asarray(eligible, bool)
    wrong = np.flatnonzero((predicted != captured) & keep)
    right = np.flatnonzero((predicted == captured) & keep)
    errors = np.sort(rng.choice(wrong, min(n, len(wrong)), replace=False))
    nearest = right[np.argsort(np.abs(probability[right] - threshold), kind="stable")[:n]]
    return {"errors": errors, "control": np.sort(nearest)}


def summarise(
    stored: list[bool], reasons: list[str], neighbours: list[list[tuple[bool | None, str]]]
) -> dict[str, Any]:
    """Agreement of each sample's neighbour labels with its stored label (see module doc).

    Undecided neighbours (``None``) are counted apart and left out of the agreement."""
    decided = [[c for c, _ in labels if c is not None] for labels in neighbours]
    agree = [sum(c == s for c in labels) for s, labels in zip(stored, decided, strict=True)]
    total = sum(len(labels) for labels in decided)
    by_reason: dict[str, dict[str, Any]] = {}
    for reason in sorted(set(reasons)):
        rows = [i for i, r in enumerate(reasons) if r == reason]
        count = sum(len(decided[i]) for i in rows)
        by_reason[reason] = {
            "samples": len(rows),
            "agree_fraction": sum(agree[i] for i in rows) / count if count else None,
            "isolated": sum(agree[i] == 0 < len(decided[i]) for i in rows),
        }
    transitions: Counter[str] = Counter(
        f"{reason} -> {neighbour_reason}"
        for reason, labels in zip(reasons, neighbours, strict=True)
        for _, neighbour_reason in labels
    )
    isolated = sum(a == 0 < len(labels) for a, labels in zip(agree, decided, strict=True))
    return {
        "samples": len(stored),
        "neighbour_labels": sum(len(labels) for labels in neighbours),
        "undecided": sum(len(labels) for labels in neighbours) - total,
        "agree_fraction": sum(agree) / total if total else None,
        "isolated": isolated,
        "isolated_fraction": isolated / len(stored) if stored else None,
        "unanimous": sum(
            a == len(labels) == len(all_labels)
            for a, labels, all_labels in zip(agree, decided, neighbours, strict=True)
        ),
        "by_stored_reason": by_reason,
        "neighbour_reasons": dict(transitions.most_common()),
    }


def check_labeler(folder: Path, capture: CaptureSettings, robot: RobotConfig) -> None:
    """Refuse a data set whose manifest records other labeler settings or robot config than
    the ones this run labels the neighbours with (the comparison would mix two labelers)."""
    settings = read_manifest(folder).get("settings", {})
    mine = {"capture": asdict(capture), "robot": asdict(robot)}
    differ = [
        key
        for key, value in mine.items()
        if key in settings and json.loads(json.dumps(value)) != settings[key]
    ]
    if differ:
        raise SystemExit(
            f"--data: {folder} was labelled with other {' and '.join(differ)} settings than "
            "this checkout's; run this tool from a checkout at the data's code_version "
            f"(in {folder / MANIFEST_NAME})"
        )


def _test_table(data: Path, motion: str) -> pa.Table:
    folder = data / motion
    if not (folder / MANIFEST_NAME).is_file():
        raise SystemExit(f"--data: {folder} has no {MANIFEST_NAME}; give the test dataset folder")
    table = pads.dataset(folder, format="parquet").to_table()
    return table.filter(pc.is_valid(table.column("captured")))


def model_predictions(model: str, data: Path, motion: str) -> pa.Table:
    """``sample_id``, ``captured`` and the model's ``probability`` of every labelled test
    sample of ``data/<motion>`` (validated by :func:`captrain.data.load_motion`)."""
    classifier = CapturabilityModel.load(model)
    if classifier.motion != motion:
        raise SystemExit(f"--model: {model} is a {classifier.motion} model, not {motion}")
    test = load_motion(data, motion)
    return pa.table(
        {
            "sample_id": pa.array([str(i) for i in test.sample_ids], pa.string()),
            "captured": pa.array(np.asarray(test.labels, dtype=bool)),
            "probability": pa.array(classifier.predict_proba(test.features)),
        }
    )


def _predictions(path: Path | pa.Table, table: pa.Table) -> tuple[pa.Table, pa.Table]:
    """The prediction rows (a file, or a table already made) and the test rows, both in the
    order of the predictions."""
    if isinstance(path, pa.Table):
        return _matched(path, table, "--model", "give the test set the model was scored on")
    if not path.is_file():
        raise SystemExit(
            f"--predictions: {path} does not exist; write it with benchmarks/learning_curve.py "
            "--predictions FILE"
        )
    predictions = pq.read_table(path)
    missing = {"sample_id", "captured", "probability"} - set(predictions.column_names)
    if missing:
        raise SystemExit(f"--predictions: {path} lacks the columns {sorted(missing)}")
    return _matched(
        predictions,
        table,
        f"--predictions: {path}",
        "give the test set the predictions were made on",
    )


def _matched(
    predictions: pa.Table, table: pa.Table, where: str, fix: str
) -> tuple[pa.Table, pa.Table]:
    index = pc.index_in(predictions.column("sample_id"), table.column("sample_id"))
    if index.null_count:
        raise SystemExit(
            f"{where}: {index.null_count} sample ids are not labelled test samples of "
            f"--data/--motion; {fix}"
        )
    rows = table.take(index)
    if rows.column("captured").to_pylist() != predictions.column("captured").to_pylist():
        raise SystemExit(f"{where}: the labels differ from those of --data")
    return predictions, rows


def neighbourhood(
    data: Path,
    motion: str,
    predictions_path: Path | None,
    n: int,
    neighbours: int,
    com_mm: float,
    momentum_rel: float,
    threshold: float,
    seed: int,
    robot: str,
    model: str | None = None,
    reasons: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Relabel the neighbours of both groups; see the module docstring."""
    if n < 1 or neighbours < 1:
        raise SystemExit("--n and --neighbours: give at least 1")
    if (predictions_path is None) == (model is None):
        raise SystemExit("--predictions or --model: give exactly one")
    table = _test_table(data, motion)
    robot_config = load_robot_config(robot)
    check_labeler(data / motion, CaptureSettings(), robot_config)
    source = model_predictions(model, data, motion) if model is not None else predictions_path
    assert source is not None
    predictions, table = _predictions(source, table)
    captured = np.asarray(predictions.column("captured").to_pylist(), dtype=bool)
    probability = np.asarray(predictions.column("probability").to_numpy(), dtype=float)
    rng = np.random.default_rng(seed)
    eligible = None
    if reasons:
        stored_reasons = np.asarray(table.column("reason").to_pylist(), dtype=str)
        unknown = set(reasons) - set(stored_reasons)
        if unknown:
            raise SystemExit(
                f"--reasons: {sorted(unknown)} never occur in --data; give some of "
                f"{sorted(set(stored_reasons))}"
            )
        eligible = np.isin(stored_reasons, list(reasons))
    groups = select_groups(captured, probability, n, threshold, rng, eligible)
    labeler = CaptureLabeler(load_robot(robot_config), CaptureSettings())
    start = time.perf_counter()
    report: dict[str, Any] = {}
    for name, rows in groups.items():
        subset = table.take(rows)
        problems: list[CaptureProblem] = problems_from_table(subset)
        stored = [bool(c) for c in subset.column("captured").to_pylist()]
        sample_reasons = [str(r) for r in subset.column("reason").to_pylist()]
        labels: list[list[tuple[bool | None, str]]] = []
        for i, problem in enumerate(problems):
            results = [
                labeler.label_safely(perturbed(problem, com_mm * 1e-3, momentum_rel, rng))
                for _ in range(neighbours)
            ]
            labels.append([(r.captured, r.reason) for r in results])
            if (i + 1) % PROGRESS_EVERY == 0:
                print(f"{name}: {i + 1}/{len(problems)}", file=sys.stderr, flush=True)
        distance = np.abs(probability[rows] - threshold)
        report[name] = {
            "samples": len(rows),
            "probability_distance": {
                "mean": float(distance.mean()) if len(rows) else None,
                "median": float(np.median(distance)) if len(rows) else None,
            },
        } | summarise(stored, sample_reasons, labels)
    return {
        "data": str(data),
        "motion": motion,
        "predictions": None if predictions_path is None else str(predictions_path),
        "model": model,
        "reasons": list(reasons),
        "n": n,
        "neighbours": neighbours,
        "com_mm": com_mm,
        "momentum_rel": momentum_rel,
        "threshold": threshold,
        "seed": seed,
        "test_rows": len(captured),
        "test_errors": int(((probability >= threshold) != captured).sum()),
        "seconds": time.perf_counter() - start,
        "groups": report,
    }


def main(argv: list[str] | None = None) -> None:
    """Run the check; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="test dataset folder (DIR)")
    parser.add_argument("--motion", required=True, choices=MOTIONS)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--predictions", type=Path, help="learning_curve.py --predictions file")
    source.add_argument("--model", help="model folder or registry URI to predict with")
    parser.add_argument("--n", type=int, default=60, help="samples per group")
    parser.add_argument("--neighbours", type=int, default=4, help="perturbed copies a sample")
    parser.add_argument("--com-mm", type=float, default=5.0, help="CoM move [mm]")
    parser.add_argument("--momentum-rel", type=float, default=0.01, help="relative, per axis")
    parser.add_argument("--threshold", type=float, default=0.5)
    parser.add_argument(
        "--reasons",
        default="",
        help="comma-separated stored reasons to draw both groups from (default: all)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--robot", default="talos")
    parser.add_argument("--json", action="store_true", help="print one JSON line at the end")
    args = parser.parse_args(argv)
    report = neighbourhood(
        args.data,
        args.motion,
        args.predictions,
        args.n,
        args.neighbours,
        args.com_mm,
        args.momentum_rel,
        args.threshold,
        args.seed,
        args.robot,
        args.model,
        tuple(r for r in args.reasons.split(",") if r),
    )
    print(json.dumps(report) if args.json else json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
