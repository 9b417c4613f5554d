"""Time the capture labeler on the fixed benchmark problem set, on one core.

Labels ``--n`` seeded problems per motion (see ``benchmarks/problems.py``) with the default
``CaptureSettings`` (the fidelity floor: dt 0.1 s, at least 3 dynamics/kinematics iterations,
every touch-down time tried in order, early exit on), after 3 uncounted warm-up labels per
motion (of the problems after the measured ones, so that no measured problem is in the
optimiser's cache of fitted initial states when timing starts). Progress and a summary line
per motion go to stderr; with ``--json`` the last line of stdout is one JSON object::

    {"robot", "n", "seed", "qp_backend", "machine", "date", "settings",
     "motions": {motion: {"median_ms", "p90_ms", "captured_fraction", "error_fraction",
                          "reasons", "total_s"}},
     motion: {"median_ms", "p90_ms", "captured_fraction"}, ...}

Errors (``captured is None``) count in ``error_fraction`` and in neither captured nor rejected.
Run as ``.venv/bin/python benchmarks/labeler.py --json`` (``make bench``); record results in
``docs/benchmarks.md``.
"""

from __future__ import annotations

import os

# One core: thread pools read these at import time, so they are set before numpy is imported.
for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from problems import benchmark_problems  # noqa: E402

from capgen.capture.labeler import CaptureLabeler, CaptureSettings  # noqa: E402
from capgen.capture.problem import MOTIONS  # noqa: E402
from capgen.kinodynamics.optimizer import KinoDynamicSettings  # noqa: E402
from capgen.machine import cpu_model  # noqa: E402
from capgen.robot import load_robot, load_robot_config  # noqa: E402

WARMUP_LABELS = 3
PROGRESS_EVERY = 20


@dataclass(frozen=True)
class MotionFigures:
    """Timings and outcomes of one motion's problems.

    Attributes:
        solve_ms: Wall time of each label [ms].
        captured: ``captured`` of each label (``None`` for an error).
        reasons: Count of each label's reason.
        total_s: Wall time of the whole motion, labels only [s].
    """

    solve_ms: tuple[float, ...]
    captured: tuple[bool | None, ...]
    reasons: dict[str, int]
    total_s: float

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures; fractions are of all ``n`` problems."""
        n = len(self.captured)
        ms = np.asarray(self.solve_ms)
        return {
            "median_ms": round(float(np.median(ms)), 3) if n else None,
            "p90_ms": round(float(np.percentile(ms, 90)), 3) if n else None,
            "captured_fraction": sum(c is True for c in self.captured) / n if n else None,
            "error_fraction": sum(c is None for c in self.captured) / n if n else None,
            "reasons": dict(sorted(self.reasons.items())),
            "total_s": round(self.total_s, 3),
        }


def _pin_to_one_core() -> int | None:
    """Pin this process to its first allowed CPU; returns it (None where unsupported)."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def warmup_and_measured(
    motion: str, n: int, seed: int, mass: float
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """``(warm_up, measured)``: the first ``n`` benchmark problems are measured; the warm-up
    labels are the ``WARMUP_LABELS`` problems after them, so that the optimiser's cache of
    fitted initial states holds none of the measured problems when timing starts (the first
    ``k`` problems of a motion do not depend on ``n``, see ``problems.py``)."""
    problems = benchmark_problems(motion, n + WARMUP_LABELS, seed, mass)
    return problems[n:], problems[:n]


def run_motion(
    labeler: CaptureLabeler,
    problems: list[dict[str, Any]],
    motion: str,
    warm_up: list[dict[str, Any]],
) -> MotionFigures:
    """Label ``warm_up`` (uncounted), then ``problems``, and collect the figures."""
    for problem in warm_up:
        labeler.label_safely(problem)
    solve_ms: list[float] = []
    captured: list[bool | None] = []
    reasons: Counter[str] = Counter()
    t0 = time.perf_counter()
    for i, problem in enumerate(problems, start=1):
        result = labeler.label_safely(problem)
        solve_ms.append(result.solve_ms)
        captured.append(result.captured)
        reasons[result.reason] += 1
        if i % PROGRESS_EVERY == 0:
            _log(f"  {motion}: {i}/{len(problems)}, median {np.median(solve_ms):.1f} ms")
    return MotionFigures(tuple(solve_ms), tuple(captured), dict(reasons), time.perf_counter() - t0)


def _summary_line(motion: str, figures: dict[str, Any]) -> str:
    reasons = ", ".join(f"{k} {v}" for k, v in figures["reasons"].items())
    return (
        f"{motion}: median {figures['median_ms']} ms, p90 {figures['p90_ms']} ms, "
        f"captured {figures['captured_fraction']}, errors {figures['error_fraction']}, "
        f"{figures['total_s']} s [{reasons}]"
    )


def _machine(cpu: int | None) -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_model": cpu_model() or platform.machine(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "pinned_cpu": cpu,
    }


def _table(report: dict[str, Any]) -> str:
    header = f"{'motion':<24} {'median_ms':>10} {'p90_ms':>10} {'captured':>9} {'errors':>7}"
    rows = [header, "-" * len(header)]
    for motion, f in report["motions"].items():
        rows.append(
            f"{motion:<24} {f['median_ms']:>10.1f} {f['p90_ms']:>10.1f} "
            f"{f['captured_fraction']:>9.3f} {f['error_fraction']:>7.3f}"
        )
    return "\n".join(rows)


def problem_set_parser(description: str, default_n: int) -> argparse.ArgumentParser:
    """The options that choose the benchmark problems (``--json``, ``--n``, ``--seed``,
    ``--robot``, ``--motions``), shared by the labeler benchmarks."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument(
        "--n", type=int, default=default_n, help=f"problems per motion (default {default_n})"
    )
    parser.add_argument("--seed", type=int, default=0, help="root seed of the problem set")
    parser.add_argument("--robot", default="talos", help="robot config name (default talos)")
    parser.add_argument(
        "--motions", nargs="+", choices=MOTIONS, default=list(MOTIONS), help="motions to time"
    )
    return parser


def parse_problem_set(
    parser: argparse.ArgumentParser, argv: list[str] | None
) -> argparse.Namespace:
    """Parse ``argv`` with ``parser``, refusing ``--n`` below 1 by name."""
    args = parser.parse_args(argv)
    if args.n < 1:
        parser.error(f"--n must be >= 1, got {args.n}")
    return args


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = problem_set_parser(__doc__.splitlines()[0], default_n=200)
    parser.add_argument(
        "--qp-backend", default="piqp", choices=("piqp", "proxsuite"), help="centroidal QPs"
    )
    return parse_problem_set(parser, argv)


def main(argv: list[str] | None = None) -> None:
    """Run the benchmark; see the module docstring."""
    args = _parse_args(argv)
    cpu = _pin_to_one_core()
    robot = load_robot(load_robot_config(args.robot))
    settings = CaptureSettings(optimizer=KinoDynamicSettings(qp_backend=args.qp_backend))
    labeler = CaptureLabeler(robot, settings)
    report: dict[str, Any] = {
        "robot": args.robot,
        "n": args.n,
        "seed": args.seed,
        "qp_backend": args.qp_backend,
        "machine": _machine(cpu),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "settings": {
            "dt": settings.dt,
            "touchdown_times": list(settings.touchdown_times),
            "min_iterations": settings.optimizer.min_iterations,
            "early_exit": settings.optimizer.early_exit,
            "check_torques": settings.optimizer.check_torques,
            "w_swing_foot": settings.optimizer.kinematics.w_swing_foot,
            "foot_swing_retry_weights": list(settings.foot_swing_retry_weights),
        },
        "motions": {},
    }
    for motion in args.motions:
        warm_up, problems = warmup_and_measured(motion, args.n, args.seed, robot.mass)
        figures = run_motion(labeler, problems, motion, warm_up).summary()
        _log(_summary_line(motion, figures))
        report["motions"][motion] = figures
        report[motion] = {k: figures[k] for k in ("median_ms", "p90_ms", "captured_fraction")}
    print(json.dumps(report) if args.json else _table(report))


if __name__ == "__main__":
    main()
