"""Label balance of the sampled palm capture problems (``capgen.sampling``), on one core.

Samples ``--n`` problems of ``--motion`` with ``numpy.random.default_rng(--seed)`` and the
default ``SamplingConfig``, labels each with ``CaptureLabeler.label_safely`` (default
``CaptureSettings``) and, with ``--zero-step``, also the zero-step problem of the same state
(same stance, CoM and momentum, no palm): the no-palm baseline. Prints the captured fraction,
the reason counts and the reasons by push ``|l0|/m``, ray elevation and shoulder-wall depth
(the arm's ray in the stance sole's heading frame). With ``--jsonl PATH`` one record a problem
is written there.

    .venv/bin/python benchmarks/palm_balance.py --motion one_step_palm_same --n 120 --seed 2024
"""

from __future__ import annotations

import os

# One core: thread pools read these at import time, so they are set before numpy is imported.
for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import itertools  # noqa: E402
import json  # noqa: E402
from collections import Counter  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from capgen.capture.labeler import CaptureLabeler  # noqa: E402
from capgen.capture.problem import CaptureMotion, CaptureProblem  # noqa: E402
from capgen.projection import ArmModel, arm_model, heading_frame  # noqa: E402
from capgen.robot import load_robot, load_robot_config  # noqa: E402
from capgen.sampling import sample_problems  # noqa: E402

#: Bin edges of the breakdowns.
BINS: dict[str, tuple[float, ...]] = {
    "push_mps": (0.0, 0.2, 0.4, 0.6, 0.8, 1.01),
    "elevation_deg": (-90.0, -60.0, -40.0, -20.0, 0.0, 45.0),
    "depth_m": (0.0, 0.5, 0.6, 0.7, 0.8, 0.95),
}


def palm_ray(problem: CaptureProblem, arms: dict[str, ArmModel]) -> tuple[float, float]:
    """Elevation [deg] and depth [m] of the palm capture pose from the arm's shoulder."""
    assert problem.capture_pose is not None
    other = "right" if problem.stance_foot == "left" else "left"
    same = problem.motion is CaptureMotion.ONE_STEP_PALM_SAME
    arm = arms[problem.stance_foot if same else other]
    shoulder = arm.shoulder_in_world(problem.stance_foot_pose, problem.com_position)
    local = heading_frame(problem.stance_foot_pose).rotation.T @ (
        np.array(problem.capture_pose[:3]) - shoulder
    )
    depth = float(np.linalg.norm(local))
    return float(np.degrees(np.arcsin(local[2] / depth))), depth


def breakdown(records: list[dict[str, Any]], key: str) -> None:
    """Reason counts per bin of ``key``."""
    edges = BINS[key]
    for lo, hi in itertools.pairwise(edges):
        rows = [r for r in records if lo <= r[key] < hi]
        if rows:
            reasons = Counter(r["reason"] for r in rows)
            share = 100.0 * reasons["captured"] / len(rows)
            print(
                f"  {key} [{lo:.2f}, {hi:.2f}) n={len(rows)} captured {share:.0f} % {dict(reasons)}"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--robot", default="talos")
    parser.add_argument("--motion", default="one_step_palm_same")
    parser.add_argument("--n", type=int, default=120)
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--zero-step", action="store_true", help="also label the no-palm state")
    parser.add_argument("--jsonl", help="write one record a problem to this file")
    args = parser.parse_args()

    robot = load_robot(load_robot_config(args.robot))
    problems = sample_problems(robot, args.motion, args.n, np.random.default_rng(args.seed))
    labeler = CaptureLabeler(robot)
    arms = {side: arm_model(robot, f"{side}_palm") for side in ("left", "right")}
    records = []
    for i, problem in enumerate(problems):
        elevation, depth = palm_ray(problem, arms)
        result = labeler.label_safely(problem)
        record: dict[str, Any] = {
            "i": i,
            "reason": result.reason,
            "attempts": [reason for _, reason in result.attempts],
            "push_mps": float(np.linalg.norm(problem.linear_momentum)) / robot.mass,
            "elevation_deg": elevation,
            "depth_m": depth,
        }
        if args.zero_step:
            zero = dataclasses.replace(problem, motion=CaptureMotion.ZERO_STEP, capture_pose=None)
            record["zero_step_reason"] = labeler.label_safely(zero).reason
        records.append(record)
    if args.jsonl:
        with open(args.jsonl, "w") as stream:
            stream.writelines(json.dumps(r) + "\n" for r in records)

    reasons = Counter(r["reason"] for r in records)
    captured = reasons["captured"]
    share = 100.0 * captured / len(records)
    print(
        f"{args.robot} {args.motion} n={len(records)} seed={args.seed}: captured {captured} "
        f"({share:.1f} %), reasons {dict(reasons.most_common())}"
    )
    for key in BINS:
        breakdown(records, key)
    if args.zero_step:
        zero_captured = [r["zero_step_reason"] == "captured" for r in records]
        both = sum(
            z and r["reason"] == "captured" for z, r in zip(zero_captured, records, strict=True)
        )
        print(f"  zero-step of the same states: captured {sum(zero_captured)}, both {both}")


if __name__ == "__main__":
    main()
