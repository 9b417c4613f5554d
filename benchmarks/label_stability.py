"""How stable are the labels under a push that is almost the same? Relabel perturbed problems.

Draws ``--n`` random samples of one motion folder of a generated data set, moves each
problem's CoM by ``--com-mm`` millimetres in a random direction and scales each component of
its linear momentum by ``1 + --momentum-rel * N(0, 1)``, labels the perturbed problem with
this checkout's labeler (default ``CaptureSettings``) and counts the samples whose
``captured`` flips against the reference: ``--against labeler`` (default) labels the
unperturbed problem with the same labeler (twice the time; right for any checkout),
``--against stored`` takes the stored label (right only when this checkout's labeler made the
data set). A classifier cannot be more accurate than the labels are stable: if a
1 mm move flips 5 % of the labels, no 98 % classifier exists, whatever the data. A true
boundary lies within 1 mm of only a small share of samples, so a flip rate far above that
share points at labels decided by solver noise rather than by the physics. ``--com-mm 0
--momentum-rel 0 --against stored`` relabels the stored problems themselves (determinism
check);
``--mirror`` relabels each problem mirrored left to right first
(:meth:`capgen.capture.problem.CaptureProblem.mirrored`, the same features): with no
perturbation, a flip is an asymmetry of the labeler that no classifier of the canonical
features can learn (none is expected: the labeler mirrors right-stance problems itself);
``--rigid`` carries each problem by a random rigid motion first, a turn about the world Z axis
(uniform in +-180 deg) and a horizontal shift (uniform in +-1 m per axis)
(:meth:`capgen.capture.problem.CaptureProblem.moved`): the features stay the same, so a flip
is a dependence of the labels on where the robot stands in the world, a hidden variable to
any classifier. ``--reasons torque_limit,no_consensus`` draws only among the samples whose
stored ``reason`` is one of those (e.g. the solution-dependent pockets, whose labels a classifier
gets wrong most often). With ``--json`` the last line of stdout is::

    {"data", "motion", "n", "seed", "com_mm", "momentum_rel", "mirror", "rigid", "against",
     "reasons",
     "flips", "flip_fraction", "samples_by_reason": {reference reason: count},
     "flips_by_transition": {"<reference> -> <perturbed>": count}, "seconds"}

Run as ``.venv/bin/python benchmarks/label_stability.py --data /work/data/capture-v6/test
--motion one_step_foot --n 200 --json``.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
import pyarrow as pa  # noqa: E402
import pyarrow.compute as pc  # noqa: E402
import pyarrow.dataset as pads  # noqa: E402

from capgen.capture.labeler import CaptureLabeler, CaptureSettings  # noqa: E402
from capgen.capture.problem import MOTIONS, CaptureProblem  # noqa: E402
from capgen.geometry import rotation_from_rpy  # noqa: E402
from capgen.robot import load_robot, load_robot_config  # noqa: E402
from capgen.shards import MANIFEST_NAME, problems_from_table  # noqa: E402

PROGRESS_EVERY = 25


def perturbed(
    problem: CaptureProblem, com_m: float, momentum_rel: float, rng: np.random.Generator
) -> CaptureProblem:
    """``problem`` with its CoM moved by ``com_m`` [m] in a uniformly random direction and each
    linear momentum component [kg m/s] scaled by ``1 + momentum_rel * N(0, 1)``."""
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    com = np.asarray(problem.com_position, dtype=float) + com_m * direction
    scale = 1.0 + momentum_rel * rng.normal(size=3)
    momentum = np.asarray(problem.linear_momentum, dtype=float) * scale
    return replace(
        problem,
        com_position=tuple(float(v) for v in com),
        linear_momentum=tuple(float(v) for v in momentum),
    )


def labelled_rows(folder: Path, reasons: tuple[str, ...] = ()) -> pa.Table:
    """The labelled rows of a motion folder (``captured`` not null), in ``sample_id`` order;
    with ``reasons``, only those whose stored ``reason`` is one of them (an unknown one is a
    usage error that lists the reasons there are)."""
    table = pads.dataset(folder, format="parquet").to_table()
    table = table.filter(pc.is_valid(table.column("captured")))
    if reasons:
        known = set(table.column("reason").to_pylist())
        unknown = sorted(set(reasons) - known)
        if unknown:
            raise SystemExit(
                f"--reasons: {', '.join(unknown)} is no stored reason of the labelled samples "
                f"in {folder}; they have {', '.join(sorted(known))}"
            )
        table = table.filter(pc.is_in(table.column("reason"), value_set=pa.array(reasons)))
    return table.take(pc.sort_indices(table, sort_keys=[("sample_id", "ascending")]))


def random_rigid_motion(rng: np.random.Generator) -> pin.SE3:
    """A turn about the world Z axis, uniform in +-pi, and a horizontal shift, uniform in
    +-1 m per axis."""
    yaw = rng.uniform(-np.pi, np.pi)
    shift = np.array([rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), 0.0])
    return pin.SE3(rotation_from_rpy(0.0, 0.0, yaw), shift)


def stability(
    data: Path,
    motion: str,
    n: int,
    seed: int,
    com_mm: float,
    momentum_rel: float,
    robot: str,
    mirror: bool = False,
    rigid: bool = False,
    against: str = "labeler",
    draw_reasons: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Relabel ``n`` perturbed samples of ``data/<motion>``; see the module docstring."""
    folder = data / motion
    if not (folder / MANIFEST_NAME).is_file():
        raise SystemExit(f"--data: {folder} has no {MANIFEST_NAME}; give the dataset folder")
    table = labelled_rows(folder, draw_reasons)
    if not 0 < n <= len(table):
        raise SystemExit(
            f"--n: {n} is not in 1..{len(table)} (labelled samples in {folder}"
            + (f" with reason {', '.join(draw_reasons)})" if draw_reasons else ")")
        )
    rng = np.random.default_rng(seed)
    table = table.take(np.sort(rng.choice(len(table), n, replace=False)))
    problems = problems_from_table(table)
    stored = table.column("captured").to_pylist()
    reasons = table.column("reason").to_pylist()
    labeler = CaptureLabeler(load_robot(load_robot_config(robot)), CaptureSettings())
    flips: Counter[str] = Counter()
    start = time.perf_counter()
    if against == "labeler":
        reference = [labeler.label_safely(p) for p in problems]
        stored = [r.captured for r in reference]
        reasons = [r.reason for r in reference]
    elif against != "stored":
        raise SystemExit(f"--against: {against!r} is not labeler or stored")
    for i, (problem, captured, reason) in enumerate(zip(problems, stored, reasons, strict=True)):
        base = problem.mirrored() if mirror else problem
        base = base.moved(random_rigid_motion(rng)) if rigid else base
        result = labeler.label_safely(perturbed(base, com_mm * 1e-3, momentum_rel, rng))
        if result.captured != captured:
            flips[f"{reason} -> {result.reason}"] += 1
        if (i + 1) % PROGRESS_EVERY == 0:
            print(f"{motion}: {i + 1}/{n}, {sum(flips.values())} flipped", file=sys.stderr)
    total = sum(flips.values())
    return {
        "data": str(data),
        "motion": motion,
        "n": n,
        "seed": seed,
        "com_mm": com_mm,
        "momentum_rel": momentum_rel,
        "mirror": mirror,
        "rigid": rigid,
        "against": against,
        "reasons": list(draw_reasons),
        "flips": total,
        "flip_fraction": total / n,
        "samples_by_reason": dict(Counter(reasons).most_common()),
        "flips_by_transition": dict(flips.most_common()),
        "seconds": time.perf_counter() - start,
    }


def main(argv: list[str] | None = None) -> None:
    """Run the check; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="dataset folder (DIR)")
    parser.add_argument("--motion", required=True, choices=MOTIONS)
    parser.add_argument("--n", type=int, default=200, help="samples to perturb and relabel")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--com-mm", type=float, default=1.0, help="CoM move [mm]")
    parser.add_argument("--momentum-rel", type=float, default=1e-3, help="relative, per axis")
    parser.add_argument("--mirror", action="store_true", help="relabel the mirrored problem")
    parser.add_argument("--rigid", action="store_true", help="move the problem rigidly first")
    parser.add_argument("--against", choices=("labeler", "stored"), default="labeler")
    parser.add_argument(
        "--reasons", default="", help="comma-separated stored reasons to draw among (all)"
    )
    parser.add_argument("--robot", default="talos")
    parser.add_argument("--json", action="store_true", help="print one JSON line at the end")
    args = parser.parse_args(argv)
    report = stability(
        args.data,
        args.motion,
        args.n,
        args.seed,
        args.com_mm,
        args.momentum_rel,
        args.robot,
        args.mirror,
        args.rigid,
        args.against,
        tuple(r for r in args.reasons.split(",") if r),
    )
    print(json.dumps(report) if args.json else json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
