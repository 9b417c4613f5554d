"""How often does a model's decision change under label_stability.py's perturbation?

The baseline for ``benchmarks/label_stability.py``. That tool counts labels that flip when a
problem's CoM moves by ``--com-mm`` and its momentum is scaled by ``1 + --momentum-rel N(0, 1)``
per axis; a flip is label noise, or a boundary that runs within that distance. This tool
applies the same perturbation (the same ``perturbed`` function) ``--draws`` times to every
labelled sample of a test folder (or to those of ``--reasons`` only) and counts how often a
model's decision ``p >= threshold`` differs from its decision on the unperturbed sample. A
model's boundary is smooth, so its rate is what a boundary crossed by such a move gives; labels
that flip more often than that carry noise at that scale (docs/results.md, 2026-12-25).

With ``--json`` the last line of stdout is::

    {"model", "motion", "test", "reasons", "samples", "draws", "seed", "com_mm",
     "momentum_rel", "threshold", "flip_fraction", "samples_flipping_once",
     "by_reason": {stored reason: [decision changes, draws]}, "seconds"}

where ``flip_fraction`` is decision changes over ``samples * draws`` and
``samples_flipping_once`` the share of samples whose decision changes in at least one draw.

Run as ``.venv/bin/python benchmarks/decision_stability.py --model models/one_step_foot --test
/work/data/capture-v10/test --json``.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from label_stability import labelled_rows, perturbed  # noqa: E402  (beside this script)

from capgen.features import problem_features  # noqa: E402
from capgen.shards import MANIFEST_NAME, problems_from_table  # noqa: E402
from captrain.inference import CapturabilityModel  # noqa: E402
from captrain.shipped import ShippedModelError, read_shipped  # noqa: E402


def decision_stability(
    model: CapturabilityModel,
    folder: Path,
    threshold: float,
    draws: int,
    seed: int,
    com_mm: float,
    momentum_rel: float,
    reasons: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Count the decision changes of ``model`` on the labelled samples of ``folder`` (a
    motion folder); see the module docstring."""
    table = labelled_rows(folder, reasons)
    problems = problems_from_table(table)
    stored_reasons = np.array(table.column("reason").to_pylist())
    start = time.perf_counter()
    decided = model.predict_proba(problem_features(problems)) >= threshold
    rng = np.random.default_rng(seed)
    changes = np.zeros(len(problems), dtype=int)
    for _ in range(draws):
        moved = [perturbed(p, com_mm * 1e-3, momentum_rel, rng) for p in problems]
        changes += (model.predict_proba(problem_features(moved)) >= threshold) != decided
    by_reason: dict[str, list[int]] = {}
    for reason, _count in Counter(stored_reasons.tolist()).most_common():
        mask = stored_reasons == reason
        by_reason[reason] = [int(changes[mask].sum()), int(mask.sum()) * draws]
    return {
        "motion": model.motion,
        "test": str(folder),
        "reasons": list(reasons),
        "samples": len(problems),
        "draws": draws,
        "seed": seed,
        "com_mm": com_mm,
        "momentum_rel": momentum_rel,
        "threshold": threshold,
        "flip_fraction": float(changes.sum()) / (len(problems) * draws),
        "samples_flipping_once": float((changes > 0).mean()),
        "by_reason": by_reason,
        "seconds": time.perf_counter() - start,
    }


def main(argv: list[str] | None = None) -> None:
    """Run the count; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True, help="model folder")
    parser.add_argument("--test", type=Path, required=True, help="test data root (DIR)")
    parser.add_argument("--draws", type=int, default=10, help="perturbed copies per sample")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--com-mm", type=float, default=1.0, help="CoM move [mm]")
    parser.add_argument("--momentum-rel", type=float, default=1e-3, help="relative, per axis")
    parser.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="decision threshold (default: the shipped folder's params.json, else 0.5)",
    )
    parser.add_argument(
        "--reasons", default="", help="comma-separated stored reasons to count among (all)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON line at the end")
    args = parser.parse_args(argv)
    if args.draws < 1:
        parser.error(f"--draws: {args.draws} is not >= 1; pass e.g. 10")
    if not args.model.is_dir():
        parser.error(f"--model: {args.model} is not a folder; pass e.g. models/one_step_foot")
    model = CapturabilityModel.load(str(args.model))  # checks the feature schema
    threshold = args.threshold
    if threshold is None:
        try:
            threshold = read_shipped(args.model).threshold
        except ShippedModelError:  # not a cap-ship folder
            threshold = None
        threshold = 0.5 if threshold is None else threshold
    folder = args.test / model.motion
    if not (folder / MANIFEST_NAME).is_file():
        parser.error(f"--test: {folder} has no {MANIFEST_NAME}; give the test data root")
    report = decision_stability(
        model,
        folder,
        threshold,
        args.draws,
        args.seed,
        args.com_mm,
        args.momentum_rel,
        tuple(r for r in args.reasons.split(",") if r),
    )
    report = {"model": str(args.model), **report}
    print(json.dumps(report) if args.json else json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
