"""Relabel stored samples with this checkout's labeler and count what changed.

Every labeler version is judged against the previous one sample by sample: this reads the
samples ``[offset, offset + n)`` (by ``sample_id``) of one motion folder of a generated data
set (``DIR/<motion>/part-*.parquet``), rebuilds their problems from the raw columns
(``capgen.shards.problems_from_table``), labels them with the default ``CaptureSettings`` and
compares ``captured`` and ``reason`` with the stored ones. Progress goes to stderr; with
``--json`` the last line of stdout is one JSON object::

    {"data", "motion", "n", "offset", "stored_code_versions", "captured_stored",
     "captured_now", "unlabelled_stored", "unlabelled_now", "changed", "label_changes",
     "transitions": {"<stored reason> -> <new reason>": count}}

``changed`` counts samples whose reason changed, ``label_changes`` those whose ``captured``
changed. Run as ``.venv/bin/python benchmarks/relabel.py --data /work/data/capture-v6/test
--motion zero_step --n 300``.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import pyarrow.compute as pc  # noqa: E402
import pyarrow.dataset as pads  # noqa: E402

from capgen.capture.labeler import CaptureLabeler, CaptureSettings  # noqa: E402
from capgen.capture.problem import MOTIONS  # noqa: E402
from capgen.robot import load_robot, load_robot_config  # noqa: E402
from capgen.shards import MANIFEST_NAME, problems_from_table, read_manifest  # noqa: E402

PROGRESS_EVERY = 50


def relabel(data: Path, motion: str, n: int, offset: int, robot: str) -> dict[str, Any]:
    """Relabel ``n`` stored samples of ``motion`` from ``offset``; see the module docstring."""
    folder = data / motion
    if not (folder / MANIFEST_NAME).is_file():
        raise SystemExit(f"error: {folder} has no {MANIFEST_NAME}; --data is the dataset folder")
    table = pads.dataset(folder, format="parquet").to_table()
    table = table.take(pc.sort_indices(table, sort_keys=[("sample_id", "ascending")]))
    table = table.slice(offset, n)
    problems = problems_from_table(table)
    stored_captured = table.column("captured").to_pylist()
    stored_reason = table.column("reason").to_pylist()
    labeler = CaptureLabeler(load_robot(load_robot_config(robot)), CaptureSettings())
    transitions: Counter[str] = Counter()
    now_captured: list[bool | None] = []
    for i, (problem, old_reason) in enumerate(zip(problems, stored_reason, strict=True), 1):
        result = labeler.label_safely(problem)
        now_captured.append(result.captured)
        if result.reason != old_reason:
            transitions[f"{old_reason} -> {result.reason}"] += 1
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
        "transitions": dict(transitions.most_common()),
    }


def main(argv: list[str] | None = None) -> None:
    """Run the comparison; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="dataset folder (DIR)")
    parser.add_argument("--motion", required=True, choices=MOTIONS)
    parser.add_argument("--n", type=int, default=300, help="samples to relabel")
    parser.add_argument("--offset", type=int, default=0, help="first sample (by sample_id)")
    parser.add_argument("--robot", default="talos")
    parser.add_argument("--json", action="store_true", help="print one JSON line at the end")
    args = parser.parse_args(argv)
    report = relabel(args.data, args.motion, args.n, args.offset, args.robot)
    print(json.dumps(report) if args.json else json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
