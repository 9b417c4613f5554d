"""Where a capture label's time goes: the compiled QP solvers against the code around them.

Labels ``--n`` benchmark problems per motion (``benchmarks/problems.py``, as
``benchmarks/labeler.py`` does, after the same 3 uncounted warm-up labels) on one core with a
wall-clock timer around each stage of the labeler, and reports each stage's own time (time
inside it, less the time of the stages it calls), per label:

- ``centroidal_qp_solve``: PIQP / ProxSuite set-up and solve of the centroidal QPs;
- ``centroidal_qp_build``: assembly of those QPs (and their reordering for the solver);
- ``centroidal_sqp``: the rest of the SQP (linearisation, residuals, convergence tests);
- ``knot_qp_solve``: every whole-body velocity QP (ProxSuite dense, PIQP dense with torque
  rows): those of the knots and those of the initial-state and touch-down pose fits;
- ``whole_body``: the rest of the whole-body tracking (Pinocchio kinematics, Jacobians, the
  knot QPs' matrices, joint bounds);
- ``initial_state``, ``swing_paths`` (the pose fits, less their velocity QPs), ``torques``
  (torque maps, rows, inverse dynamics);
- ``other``: everything else (problem parsing, canonical frames, checks, result).

cProfile is not used: it misses the bound methods of the solvers' pybind11 classes and the
Boost.Python functions of Pinocchio, so it charges their time to the wrong callers. The
figure a compiled SQP is judged by: with every stage but ``centroidal_qp_solve`` and
``knot_qp_solve`` at zero, a label would still take their sum. With ``--json`` the last line
of stdout is::

    {"n", "seed", "machine", "date", motion: {"labels", "wall_ms" (mean), "median_ms",
     "median_solver_ms", "median_solver_share", "stages_ms": {stage: mean ms per label},
     "calls_per_label": {timed callable: calls}}, ...}

(``median_solver_ms``: the median over labels of the two solver stages' time;
``median_solver_share``: the median of each label's solver time over its wall time.)

Run as ``.venv/bin/python benchmarks/profile_labeler.py --json --n 30``; record results in
``docs/benchmarks.md``.
"""

from __future__ import annotations

import os

# One core: thread pools read these at import time, so they are set before numpy is imported.
for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import datetime  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import types  # noqa: E402
from collections import defaultdict  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from labeler import (  # noqa: E402
    _machine,
    _pin_to_one_core,
    parse_problem_set,
    problem_set_parser,
    warmup_and_measured,
)

from capgen.capture.labeler import CaptureLabeler, CaptureSettings  # noqa: E402
from capgen.kinodynamics import centroidal_problem, centroidal_qp, optimizer, whole_body  # noqa: E402
from capgen.robot import load_robot, load_robot_config  # noqa: E402

#: (stage, owner, attribute): the callables timed, patched where their callers look them up.
STAGES: tuple[tuple[str, object, str], ...] = (
    ("centroidal_qp_solve", centroidal_qp.QPWorkspace, "_piqp_once"),
    ("centroidal_qp_solve", centroidal_qp.QPWorkspace, "_solve_proxsuite"),
    ("centroidal_qp_build", centroidal_problem.CentroidalQPBuilder, "__init__"),
    ("centroidal_qp_build", centroidal_problem.CentroidalQPBuilder, "build"),
    ("centroidal_qp_build", centroidal_qp, "_permuted_csc"),
    ("centroidal_sqp", optimizer, "solve_centroidal"),
    ("knot_qp_solve", whole_body._VelocityQP, "solve"),
    ("whole_body", optimizer, "track_centroidal"),
    ("initial_state", optimizer.KinoDynamicOptimizer, "initial_state"),
    ("swing_paths", optimizer.KinoDynamicOptimizer, "_swing_paths"),
    ("torques", optimizer, "torque_maps"),
    ("torques", optimizer, "joint_torques"),
    ("torques", optimizer, "_torque_rows"),
)


#: The stages that are compiled QP solvers (what a label would still cost with the rest free).
SOLVER_STAGES = ("centroidal_qp_solve", "knot_qp_solve")


class StageClock:
    """Own wall time per stage and call count per timed callable; nested stages are
    subtracted from their callers, so the stages and ``other`` add up to the total."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._inner: list[float] = []  # time of timed callees, per open stage

    def timed(self, stage: str, function: Callable[..., Any]) -> Callable[..., Any]:
        """``function`` with its own time charged to ``stage``."""

        @functools.wraps(function)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            self._inner.append(0.0)
            t0 = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - t0
                inner = self._inner.pop()
                self.seconds[stage] += elapsed - inner
                self.calls[function.__qualname__] += 1
                if self._inner:
                    self._inner[-1] += elapsed

        return wrapper

    def reset(self) -> None:
        """Forget what was counted (after the warm-up)."""
        self.seconds.clear()
        self.calls.clear()


@contextmanager
def instrumented(clock: StageClock) -> Iterator[None]:
    """Every callable of :data:`STAGES` timed by ``clock`` while inside; restored after.

    Only plain functions defined on their owner can be wrapped (a staticmethod, classmethod
    or inherited attribute would need its own handling): anything else is refused by name.
    """
    originals = []
    for _, owner, name in STAGES:
        original = vars(owner).get(name)
        if not isinstance(original, types.FunctionType):
            raise TypeError(
                f"STAGES entry {getattr(owner, '__name__', owner)}.{name} is "
                f"{type(original).__name__}, not a plain function defined there"
            )
        originals.append((owner, name, original))
    try:
        for (stage, owner, name), (_, _, original) in zip(STAGES, originals, strict=True):
            setattr(owner, name, clock.timed(stage, original))
        yield
    finally:
        for owner, name, original in originals:
            setattr(owner, name, original)


def profile_motion(
    labeler: CaptureLabeler, problems: list[dict[str, Any]], warm_up: list[dict[str, Any]]
) -> dict[str, Any]:
    """Label ``warm_up`` (uncounted), then ``problems`` with every stage timed; per-label
    figures."""
    clock = StageClock()
    with instrumented(clock):
        for problem in warm_up:
            labeler.label_safely(problem)
        clock.reset()
        label_ms, solver_ms = [], []
        t0 = time.perf_counter()
        for problem in problems:
            before = sum(clock.seconds.get(stage, 0.0) for stage in SOLVER_STAGES)
            t1 = time.perf_counter()
            labeler.label_safely(problem)
            label_ms.append((time.perf_counter() - t1) * 1e3)
            after = sum(clock.seconds.get(stage, 0.0) for stage in SOLVER_STAGES)
            solver_ms.append((after - before) * 1e3)
        wall = time.perf_counter() - t0
    n = len(problems)
    stages = dict(clock.seconds)
    stages["other"] = wall - sum(stages.values())
    ordered = sorted(stages.items(), key=lambda item: -item[1])
    return {
        "labels": n,
        "wall_ms": round(wall / n * 1e3, 2),
        "median_ms": round(float(np.median(label_ms)), 2),
        "median_solver_ms": round(float(np.median(solver_ms)), 2),
        "median_solver_share": round(float(np.median(np.divide(solver_ms, label_ms))), 3),
        "stages_ms": {stage: round(seconds / n * 1e3, 2) for stage, seconds in ordered},
        "calls_per_label": {name: round(c / n, 1) for name, c in sorted(clock.calls.items())},
    }


def main(argv: list[str] | None = None) -> None:
    """Run the profile; see the module docstring."""
    parser = problem_set_parser(__doc__.splitlines()[0], default_n=30)
    args = parse_problem_set(parser, argv)
    cpu = _pin_to_one_core()
    robot = load_robot(load_robot_config(args.robot))
    labeler = CaptureLabeler(robot, CaptureSettings())
    report: dict[str, Any] = {
        "n": args.n,
        "seed": args.seed,
        "machine": _machine(cpu),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    for motion in args.motions:
        warm_up, problems = warmup_and_measured(motion, args.n, args.seed, robot.mass)
        figures = profile_motion(labeler, problems, warm_up)
        report[motion] = figures
        stages = ", ".join(f"{g} {ms}" for g, ms in figures["stages_ms"].items())
        print(
            f"{motion}: mean {figures['wall_ms']} ms, median {figures['median_ms']} ms "
            f"(solvers {figures['median_solver_ms']} ms) [{stages}]",
            file=sys.stderr,
            flush=True,
        )
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
