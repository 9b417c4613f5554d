"""Speed of the capturability classifier for the planner, on one core.

    .venv/bin/python benchmarks/inference.py --json [--hidden 128,128,128] [--ensemble 3]
    .venv/bin/python benchmarks/inference.py --json \
        --model models:/capturability-zero_step@champion [--tracking-uri URI]

Without ``--model`` a classifier of the given architecture (``--hidden``, default 3 x 256,
``cap-train``'s default and the zero-step and palm models' shape; the shipped one-step foot
model is ``--hidden 128,128,128 --ensemble 3``; one-step inputs, the auxiliary outputs of
``cap-train``'s defaults, ``--ensemble`` members) is built with random weights: speed does
not depend on the weights. Prints, as its last line, a JSON object with ``queries_per_s``
(batches of 1024 one-step inputs) and ``batch_300_ms`` (300 queries, one Worst-case CoM
expansion of the planner), both medians over repeats, with ``torch.set_num_threads(1)``, of
the planner's path
(:class:`captrain.model.FrozenClassifier`, what ``CapturabilityModel.predict_proba`` runs);
``module_queries_per_s`` and ``module_batch_300_ms`` are the same batches through the
``nn.Module`` (``CapturabilityClassifier.predict_proba``), timed alternately with them, and
``speedup_1024``, ``speedup_300`` their ratios. With ``--model``, ``model`` says what was
timed (:class:`captrain.inference.ResolvedModel`: registry version, local folder or the
shipped fallback); a registry URI is read from ``--tracking-uri``, else as
``CapturabilityModel.load`` reads it (``MLFLOW_TRACKING_URI``, else ``./mlruns/mlflow.db``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict
from datetime import datetime, timezone

import numpy as np
import torch

from capgen.capture.labeler import CaptureSettings
from capgen.features import FEATURE_SCHEMA_VERSION, feature_names
from capgen.machine import cpu_model
from captrain.inference import CapturabilityModel
from captrain.model import CapturabilityClassifier, ClassifierSpec, FrozenClassifier
from captrain.train import REASON_CLASSES


def _timed_pair(fns: tuple[Callable[[], object], ...], repeats: int) -> list[float]:
    """Median wall time [s] of each function, the functions called in turn (one warm-up each),
    so that a shared machine's load falls on both alike."""
    for fn in fns:
        fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return [statistics.median(t) for t in times]


def main() -> None:
    """Parse arguments, time the two batch sizes, print the JSON line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--model", default=None, help="registry URI or model folder")
    parser.add_argument("--tracking-uri", default=None, help="registry of a --model URI")
    parser.add_argument("--hidden", default="256,256,256", help="widths without --model")
    parser.add_argument("--ensemble", type=int, default=1, help="members K without --model")
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    if args.ensemble < 1:
        parser.error(f"--ensemble: {args.ensemble} is not >= 1; e.g. --ensemble 3")
    if args.model and args.ensemble != 1:
        parser.error("--ensemble: a --model has its own members; give one of the two")
    torch.set_num_threads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    if args.tracking_uri and not args.model:
        parser.error("--tracking-uri: only with a --model registry URI")
    resolved: dict[str, str | None] | None = None
    if args.model:
        model = CapturabilityModel.load(args.model, tracking_uri=args.tracking_uri)
        resolved = asdict(model.resolved)
        predict, names = model.predict_proba, model.feature_names
        module_predict = model.classifier.predict_proba
        hidden, ensemble = "from model", model.classifier.spec.ensemble
    else:
        motion = "one_step_foot"
        names = feature_names(motion)
        widths = tuple(int(w) for w in args.hidden.split(","))
        spec = ClassifierSpec(
            motion,
            tuple(names),
            FEATURE_SCHEMA_VERSION,
            widths,
            ensemble=args.ensemble,
            # the auxiliary outputs cap-train gives a one-step model by default
            touchdown_targets_s=CaptureSettings().touchdown_times[:-1],
            reason_classes=REASON_CLASSES,
        )
        classifier = CapturabilityClassifier(spec).eval()
        predict = FrozenClassifier(classifier).predict_proba
        module_predict = classifier.predict_proba
        hidden, ensemble = args.hidden, args.ensemble
    rng = np.random.default_rng(0)
    big = rng.normal(size=(1024, len(names)))
    small = rng.normal(size=(300, len(names)))
    t_big, m_big = _timed_pair((lambda: predict(big), lambda: module_predict(big)), args.repeats)
    t_small, m_small = _timed_pair(
        (lambda: predict(small), lambda: module_predict(small)), args.repeats
    )
    result = {
        "hidden": hidden,
        "ensemble": ensemble,
        "model": resolved,
        "queries_per_s": round(1024 / t_big, 1),
        "batch_300_ms": round(t_small * 1e3, 4),
        "module_queries_per_s": round(1024 / m_big, 1),
        "module_batch_300_ms": round(m_small * 1e3, 4),
        "speedup_1024": round(m_big / t_big, 3),
        "speedup_300": round(m_small / t_small, 3),
        "threads": 1,
        "machine": {
            "platform": platform.platform(),
            "cpu_model": cpu_model() or platform.machine(),
            "cpu_count": os.cpu_count(),
        },
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>14}: {value}")


if __name__ == "__main__":
    main()
