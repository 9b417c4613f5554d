"""What boundary-focused sampling (captrain.focus) costs and what it draws, without labelling.

    .venv/bin/python benchmarks/focus.py --json [--motion one_step_foot]
        [--model models/one_step_foot] [--candidates 4] [--samples 2000] [--rule weighted]
        [--label 100] [--seed 0]

Draws ``--samples`` problems from the default sampler and from the focused sampler of
``--model`` (``--candidates`` per sample kept, the same shard seed ``--seed``), on one thread
(the BLAS thread variables default to 1 before numpy loads), and
prints, as its last line, a JSON object with:

- ``uniform_ms_per_sample`` and ``focused_ms_per_sample``: the time to draw (and, focused, to
  featurise and score the candidates of) one sample, medians of 3 repeats; compare them with
  the labeler's seconds per sample (docs/benchmarks.md) to see the share focusing adds;
- ``uniform`` and ``focused``: under the model, the mean ``p``, the mean ``p (1 - p)`` and
  the share of samples with ``p`` within 0.1-0.9, i.e. how much nearer the boundary the
  focused draw is (no label is computed, so nothing here says the model is right there);
- with ``--label N``: ``uniform_label_s`` and ``focused_label_s``, the labeler's mean
  seconds per sample on the first ``N`` of each draw, labelled alternately (one uniform,
  one focused) in this process so that both see the same machine load, and their ratio
  ``label_cost_ratio`` (focused / uniform) with its 95 % bootstrap interval
  ``label_cost_ratio_ci95``, and the medians ``uniform_label_median_s`` and
  ``focused_label_median_s``; ``uniform_captured`` and ``focused_captured``
  the fractions labelled captured, and ``focused_model_accuracy`` the model's accuracy on
  the focused rows at 0.5.
"""

from __future__ import annotations

import os

# One core: thread pools read these at import time, so they are set before numpy is imported.
for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from datetime import datetime, timezone  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from capgen.capture.labeler import CaptureLabeler, CaptureSettings  # noqa: E402
from capgen.generation import default_featuriser, default_sampler  # noqa: E402
from capgen.machine import cpu_model  # noqa: E402
from capgen.robot import load_robot, load_robot_config  # noqa: E402
from captrain.focus import focused_sampler  # noqa: E402
from captrain.inference import CapturabilityModel  # noqa: E402


def boundary_stats(p: np.ndarray) -> dict[str, float]:
    """Mean ``p``, mean ``p (1 - p)`` and the share of ``p`` within 0.1-0.9."""
    return {
        "mean_p": float(p.mean()),
        "mean_p_1_minus_p": float((p * (1 - p)).mean()),
        "share_p_0.1_0.9": float(((p > 0.1) & (p < 0.9)).mean()),
    }


def ratio_interval(
    numerator: list[float], denominator: list[float], draws: int = 10_000, seed: int = 0
) -> list[float]:
    """95 % percentile-bootstrap interval of ``mean(numerator) / mean(denominator)``,
    resampling the ``(numerator[i], denominator[i])`` pairs (labelled one after the other,
    so a pair shares the machine's load). Label times are heavy-tailed (a problem that
    iterates to the budget takes ten times a quick rejection), so the mean ratio of a few
    hundred labels is uncertain by tens of percent; this says by how much."""
    a, b = np.asarray(numerator, dtype=float), np.asarray(denominator, dtype=float)
    index = np.random.default_rng(seed).integers(0, len(a), size=(draws, len(a)))
    ratios = a[index].mean(axis=1) / b[index].mean(axis=1)
    return [float(q) for q in np.quantile(ratios, [0.025, 0.975])]


def label_costs(drawn: dict[str, list[Any]], n: int, model: CapturabilityModel) -> dict[str, Any]:
    """Label the first ``n`` problems of each draw alternately; mean seconds, captured
    fractions, and the model's accuracy on the focused rows (undecided rows left out)."""
    labeler = CaptureLabeler(load_robot(load_robot_config("talos")), CaptureSettings())
    labeler.label(drawn["uniform"][0])  # warm-up: caches and first-call costs
    seconds: dict[str, list[float]] = {"uniform": [], "focused": []}
    captured: dict[str, list[bool | None]] = {"uniform": [], "focused": []}
    for i in range(n):
        for name in ("uniform", "focused"):
            t0 = time.perf_counter()
            result = labeler.label(drawn[name][i])
            seconds[name].append(time.perf_counter() - t0)
            captured[name].append(result.captured)
        print(f"labelled {i + 1} of {n} of each", flush=True)
    figures: dict[str, Any] = {}
    for name in ("uniform", "focused"):
        decided = [c for c in captured[name] if c is not None]
        figures[f"{name}_label_s"] = statistics.fmean(seconds[name])
        figures[f"{name}_captured"] = statistics.fmean(decided) if decided else None
        figures[f"{name}_label_median_s"] = statistics.median(seconds[name])
    figures["label_cost_ratio"] = figures["focused_label_s"] / figures["uniform_label_s"]
    figures["label_cost_ratio_ci95"] = ratio_interval(seconds["focused"], seconds["uniform"])
    features = default_featuriser().problem_features(drawn["focused"][:n])
    p = model.predict_proba(features)
    rows = [(pi > 0.5) == c for pi, c in zip(p, captured["focused"], strict=True) if c is not None]
    figures["focused_model_accuracy"] = statistics.fmean(rows) if rows else None
    figures["labelled_each"] = n
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--motion", default="one_step_foot")
    parser.add_argument("--model", default=None, help="default: models/<motion>")
    parser.add_argument("--candidates", type=int, default=4)
    parser.add_argument("--rule", default="weighted")
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--label", type=int, default=0, help="label N of each draw")
    parser.add_argument("--json", action="store_true", help="last line: the JSON figures")
    args = parser.parse_args()
    torch.set_num_threads(1)
    robot = load_robot(load_robot_config("talos"))
    model = CapturabilityModel.load(args.model or f"models/{args.motion}")
    featuriser = default_featuriser()
    base = default_sampler()
    focused = focused_sampler(
        base, featuriser, args.motion, model.classifier, args.candidates, args.rule
    )
    out: dict[str, Any] = {}
    drawn: dict[str, list[Any]] = {}
    for name, sampler in (("uniform", base), ("focused", focused)):
        times = []
        problems: list[Any] = []
        for _ in range(3):
            rng = np.random.default_rng(np.random.SeedSequence(args.seed))
            t0 = time.perf_counter()
            problems = list(sampler.sample_problems(robot, args.motion, args.samples, rng))
            times.append((time.perf_counter() - t0) / args.samples * 1e3)
        p = model.predict_proba(featuriser.problem_features(problems))
        out[f"{name}_ms_per_sample"] = statistics.median(times)
        out[name] = boundary_stats(p)
        drawn[name] = problems
        print(f"{name}: {out[f'{name}_ms_per_sample']:.2f} ms/sample, {out[name]}")
    if args.label:
        out |= label_costs(drawn, args.label, model)
    out |= {
        "motion": args.motion,
        "model": model.resolved.location,
        "model_version": model.resolved.version,
        "candidates": args.candidates,
        "rule": args.rule,
        "samples": args.samples,
        "seed": args.seed,
        "machine": f"{cpu_model()}, {os.cpu_count()} CPUs, {platform.python_version()}",
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
