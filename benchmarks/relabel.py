"""Relabel stored samples with this checkout's labeler and count what changed.

Every labeler version is judged against the previous one sample by sample: this reads the
samples ``[offset, offset + n)`` (by ``sample_id``) of one motion folder of a generated data
set (``DIR/<motion>/part-*.parquet``), rebuilds their problems from the raw columns
(``capgen.shards.problems_from_table``), labels them with the default ``CaptureSettings`` and
compares ``captured`` and ``reason`` with the stored ones. Progress goes to stderr; with
``--json`` the last line of stdout is one JSON object::

    {"data", "motion", "n", "offset", "stored_code_versions", "captured_stored",
     "captured_now", "unlabelled_stored", "unlabelled_now", "changed", "label_changes",
     "touchdown_changes", "transitions": {"<stored reason> -> <new reason>": count},
     "reasons", "model", "by_prediction", "settings"}

``changed`` counts samples whose reason changed, ``label_changes`` those whose ``captured``
changed, ``touchdown_changes`` the captures (stored and now) at another touch-down time.
Run as ``.venv/bin/python benchmarks/relabel.py --data /work/data/capture-v6/test --motion
zero_step --n 300``.

What a labeler setting would change: ``--reasons no_consensus --n 100000 --set
optimizer.max_iterations=10`` relabels only the samples of those stored reasons with that
``CaptureSettings`` field changed (dotted path, typed by the field's annotation; a tuple of
numbers is comma-separated, e.g. ``--set foot_swing_retry_weights=`` for none); with
``--model models/one_step_foot`` the report also has ``by_prediction``: every sample's
``stored reason -> new reason`` (unchanged ones too), split by whether that classifier
predicts the problem captured.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import typing  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import pyarrow as pa  # noqa: E402
import pyarrow.compute as pc  # noqa: E402
import pyarrow.dataset as pads  # noqa: E402

from capgen.capture.labeler import CaptureLabeler, CaptureSettings  # noqa: E402
from capgen.capture.problem import MOTIONS  # noqa: E402
from capgen.features import problem_features  # noqa: E402
from capgen.robot import load_robot, load_robot_config  # noqa: E402
from capgen.shards import MANIFEST_NAME, problems_from_table, read_manifest  # noqa: E402

PROGRESS_EVERY = 50


def with_settings(settings: Any, overrides: list[str]) -> Any:
    """``settings`` (a dataclass) with each ``dotted.field=VALUE`` applied; the value is typed
    by the field's annotation (bool, int, float, str, or a tuple of floats written
    comma-separated). An unknown field or a value of the
    wrong type raises ``ValueError`` naming it."""
    for item in overrides:
        path, sep, text = item.partition("=")
        if not sep:
            raise ValueError(f"--set {item!r}: give FIELD=VALUE, e.g. optimizer.max_iterations=10")
        settings = _replaced(settings, path.split("."), text, item)
    return settings


_KINDS = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _replaced(node: Any, names: list[str], text: str, item: str) -> Any:
    hints = typing.get_type_hints(type(node))
    known = {f.name for f in dataclasses.fields(node)}
    if names[0] not in known:
        raise ValueError(f"--set {item!r}: {names[0]!r} is not one of {sorted(known)}")
    current = getattr(node, names[0])
    if len(names) > 1:
        if not dataclasses.is_dataclass(current):
            raise ValueError(f"--set {item!r}: {names[0]!r} has no fields")
        return dataclasses.replace(node, **{names[0]: _replaced(current, names[1:], text, item)})
    kind = hints.get(names[0])
    if kind == tuple[float, ...]:
        try:
            weights = tuple(float(part) for part in text.split(",") if part.strip())
        except ValueError:
            raise ValueError(
                f"--set {item!r}: {names[0]} takes comma-separated numbers (none: empty)"
            ) from None
        return dataclasses.replace(node, **{names[0]: weights})
    if kind not in _KINDS:
        raise ValueError(f"--set {item!r}: {names[0]!r} is not a number, flag, string or tuple")
    try:
        if kind is bool:
            if text.lower() not in ("true", "false"):
                raise ValueError(text)
            value: Any = text.lower() == "true"
        else:
            value = kind(text)
    except ValueError:
        raise ValueError(f"--set {item!r}: {names[0]} takes {_KINDS[kind]}") from None
    return dataclasses.replace(node, **{names[0]: value})


def relabel(
    data: Path,
    motion: str,
    n: int,
    offset: int,
    robot: str,
    reasons: list[str] | None = None,
    settings: CaptureSettings | None = None,
    model: str | None = None,
) -> dict[str, Any]:
    """Relabel ``n`` stored samples of ``motion`` from ``offset`` (among those of the stored
    ``reasons``, if given) with ``settings``; see the module docstring."""
    folder = data / motion
    if not (folder / MANIFEST_NAME).is_file():
        raise SystemExit(f"error: {folder} has no {MANIFEST_NAME}; --data is the dataset folder")
    table = pads.dataset(folder, format="parquet").to_table()
    if reasons:
        stored = set(pc.unique(table.column("reason")).to_pylist())
        if unknown := sorted(set(reasons) - stored):
            raise SystemExit(
                f"error: --reasons {','.join(unknown)}: no such stored reason in {folder}; "
                f"it has {', '.join(sorted(str(r) for r in stored))}"
            )
        table = table.filter(pc.is_in(table.column("reason"), pa.array(reasons)))
    table = table.take(pc.sort_indices(table, sort_keys=[("sample_id", "ascending")]))
    table = table.slice(offset, n)
    problems = problems_from_table(table)
    stored_captured = table.column("captured").to_pylist()
    stored_reason = table.column("reason").to_pylist()
    stored_touchdown = table.column("touchdown_s").to_pylist()
    predicted: list[str | None] = [None] * len(problems)
    if model is not None and problems:
        from captrain.inference import CapturabilityModel  # torch only when asked for

        classifier = CapturabilityModel.load(model)
        if classifier.motion != motion:
            raise SystemExit(f"error: --model {model} is a {classifier.motion} model, not {motion}")
        p = classifier.predict_proba(problem_features(problems))
        predicted = ["predicted captured" if q >= 0.5 else "predicted not" for q in p]
    labeler = CaptureLabeler(
        load_robot(load_robot_config(robot)),
        settings if settings is not None else CaptureSettings(),
    )
    transitions: Counter[str] = Counter()
    by_prediction: Counter[str] = Counter()
    now_captured: list[bool | None] = []
    touchdown_changes = 0
    rows = zip(problems, stored_reason, predicted, strict=True)
    for i, (problem, old_reason, prediction) in enumerate(rows, 1):
        result = labeler.label_safely(problem)
        now_captured.append(result.captured)
        if (
            result.captured
            and stored_captured[i - 1]
            and result.touchdown_s != stored_touchdown[i - 1]
        ):
            touchdown_changes += 1
        if result.reason != old_reason:
            transitions[f"{old_reason} -> {result.reason}"] += 1
        if prediction is not None:
            by_prediction[f"{prediction}: {old_reason} -> {result.reason}"] += 1
        if i % PROGRESS_EVERY == 0:
            changed = sum(transitions.values())
            print(f"{motion}: {i}/{len(problems)}, {changed} changed", file=sys.stderr)
    manifest = read_manifest(folder)
    return {
        "data": str(data),
        "motion": motion,
        "n": len(problems),
        "offset": offset,
        "stored_code_versions": manifest.get("code_versions", [manifest.get("code_version")]),
        "captured_stored": sum(c is True for c in stored_captured),
        "captured_now": sum(c is True for c in now_captured),
        "unlabelled_stored": sum(c is None for c in stored_captured),
        "unlabelled_now": sum(c is None for c in now_captured),
        "changed": sum(transitions.values()),
        "label_changes": sum(a != b for a, b in zip(stored_captured, now_captured, strict=True)),
        "touchdown_changes": touchdown_changes,
        "transitions": dict(transitions.most_common()),
        "reasons": reasons,
        "model": model,
        "by_prediction": dict(sorted(by_prediction.items())) if model is not None else None,
    }


def main(argv: list[str] | None = None) -> None:
    """Run the comparison; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="dataset folder (DIR)")
    parser.add_argument("--motion", required=True, choices=MOTIONS)
    parser.add_argument("--n", type=int, default=300, help="samples to relabel")
    parser.add_argument(
        "--offset",
        type=int,
        default=0,
        help="first sample (by sample_id, among --reasons' samples)",
    )
    parser.add_argument("--robot", default="talos")
    parser.add_argument(
        "--reasons", default=None, help="only samples of these stored reasons, e.g. no_consensus"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a CaptureSettings field, dotted, e.g. optimizer.max_iterations=10 (repeatable)",
    )
    parser.add_argument("--model", default=None, help="classifier to split the result by")
    parser.add_argument("--json", action="store_true", help="print one JSON line at the end")
    args = parser.parse_args(argv)
    try:
        settings = with_settings(CaptureSettings(), args.overrides)
    except ValueError as error:
        parser.error(str(error))
    reasons = args.reasons.split(",") if args.reasons else None
    report = relabel(
        args.data, args.motion, args.n, args.offset, args.robot, reasons, settings, args.model
    )
    report["settings"] = args.overrides
    print(json.dumps(report) if args.json else json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
