"""Label a capture problem with the kino-dynamic optimiser (pure: no Ray, no MLflow)."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from capgen.capture.problem import CaptureMotion, CaptureProblem, capture_end_effector
from capgen.errors import CapgenError, ProblemError
from capgen.geometry import pose_to_se3, yaw_frame
from capgen.kinodynamics.centroidal_state import CentroidalState
from capgen.kinodynamics.contacts import ContactPhase, ContactSchedule
from capgen.kinodynamics.optimizer import (
    REASONS,
    UNDECIDED,
    KinoDynamicOptimizer,
    KinoDynamicResult,
    KinoDynamicSettings,
)
from capgen.robot.robot_model import RobotModel


def canonical_problem(problem: CaptureProblem) -> CaptureProblem:
    """The problem the labeler solves: left stance (mirrored if the right foot stands), carried
    by the rigid motion that puts the standing sole's heading frame
    (:func:`capgen.geometry.yaw_frame`: its origin, gravity-aligned, heading along its X axis)
    on the world frame. The sole keeps its tilt, gravity its direction.

    Why: some bounds of the optimiser are boxes in world axes (the ``|k|`` bound of each
    component, the CoM trust region), and a box is not invariant under a turn about Z that is
    not a quarter turn. Labelled in the world frame, 2 % of sampled problems (4 + 5 of 400
    foot, 5 of 300 zero-step) changed label when the whole problem was turned about Z and
    shifted, while the features, which live in this frame, stayed the same
    (``benchmarks/label_stability.py --rigid``): noise no classifier can learn.
    """
    canonical = problem.canonical()
    heading = yaw_frame(pose_to_se3(canonical.stance_foot_pose))
    return canonical.moved(heading.inverse())


#: The checks after the dynamics, which judge the whole-body motion that the swinging foot's
#: path weight shapes: the touch-downs of a one-step foot problem with no capture that one of
#: them rejected are solved again at each of :attr:`CaptureSettings.foot_swing_retry_weights`.
FOOT_RETRY_REASONS: frozenset[str] = frozenset(
    {"kinematics_unreachable", "no_consensus", "torque_limit"}
)


@dataclass(frozen=True)
class CaptureSettings:
    """How capture problems become optimiser runs (DESIGN.md "capture problem defaults").

    Attributes:
        dt: Knot spacing [s].
        zero_step_horizon: Horizon of a zero-step capture [s].
        post_touchdown_horizon: Horizon after touch-down of a one-step capture [s].
        touchdown_times: Touch-down times tried in order, first success wins (at the
            configured weights; see ``foot_swing_retry_weights``) [s].
        optimizer: Kino-dynamic optimiser settings.
        foot_swing_retry_weights: Weights of the swinging foot's path with which a one-step
            foot problem that ``optimizer.kinematics.w_swing_foot`` does not capture is
            solved again (labeler v10): each touch-down whose attempt a check after the
            dynamics rejected (:data:`FOOT_RETRY_REASONS`), in touch-down order, at each
            weight in order; the first capture wins. A capture at the configured weight is
            never retried, so its touch-down stays the first that weight captures at. Why: a
            negative label means "the search found no motion", and neither 100 (v8) nor 300
            (v9) finds every motion the other finds: on the 5,000 foot test samples v9
            gained 65 of v8's rejections and lost 11 of its captures (docs/benchmarks.md,
            "Labeler v9"). Not retried: a rejection by the dynamics (their first pass does
            not depend on the weight; later passes do, through the kinematics' reference,
            but only 3 of 623 rejections on 400 foot test samples came there, and none of
            them captures at 100: "Labeler v10"), and a touch-down pose that cannot be
            reached even statically (``kinematics_unreachable`` with ``touchdown_error``
            infinite: no swing path, whatever its weight). A retry that cannot decide
            (``UNDECIDED``) makes a negative label ``None``, as any attempt does. Empty: no
            retry (v9) [1/(m/s)^2, 1/(rad/s)^2].
    """

    dt: float = 0.1
    zero_step_horizon: float = 1.5
    post_touchdown_horizon: float = 1.0
    touchdown_times: tuple[float, ...] = (0.2, 0.4, 0.6)
    optimizer: KinoDynamicSettings = field(default_factory=KinoDynamicSettings)
    foot_swing_retry_weights: tuple[float, ...] = (100.0,)

    def __post_init__(self) -> None:
        # Checked here, once, rather than by every problem's contact schedule: a bad value
        # would otherwise label a whole data set "error" (every sample the same exception).
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"dt: {self.dt!r} is not a positive number of seconds; e.g. dt=0.1")
        if not self.touchdown_times:
            raise ValueError("touchdown_times: empty; e.g. touchdown_times=[0.2,0.4,0.6]")
        for name, value in (
            ("zero_step_horizon", self.zero_step_horizon),
            ("post_touchdown_horizon", self.post_touchdown_horizon),
            *(("touchdown_times", t) for t in self.touchdown_times),
        ):
            steps = value / self.dt
            if not (math.isfinite(steps) and steps >= 1 and abs(steps - round(steps)) <= 1e-6):
                raise ValueError(
                    f"{name}: {value} s is not a positive multiple of dt = {self.dt} s (contacts "
                    "change on knots); choose dt dividing every horizon and touch-down time"
                )
        for w in self.foot_swing_retry_weights:
            if not (isinstance(w, (int, float)) and math.isfinite(w) and w > 0.0):
                raise ValueError(
                    f"foot_swing_retry_weights: {w!r} is not a positive weight; e.g. "
                    "foot_swing_retry_weights=(100.0,), or () for no retry"
                )


@dataclass(frozen=True)
class CaptureResult:
    """Label of one capture problem.

    Attributes:
        captured: ``True``/``False``, or ``None`` when the problem could not be evaluated
            (bad input, a solver failure, an unconverged optimisation that was near rest).
        reason: ``captured``, a rejection reason of the optimiser, or ``invalid:<field>: ...``
            / ``error:<type>`` for problems that could not be evaluated.
        touchdown_s: Touch-down time that captured (one-step), else ``None`` [s].
        solve_ms: Wall time of the whole label [ms].
        iterations: Dynamics/kinematics iterations of the deciding attempt.
        attempts: ``(touchdown_s, reason)`` of every attempt, in order (the retries of
            :attr:`CaptureSettings.foot_swing_retry_weights` follow the first pass, a
            touch-down once per weight tried).
        residuals: The numbers that decided the deciding attempt.
        timings: Seconds per stage of the deciding attempt.
        motion_result: The deciding optimiser result (trajectories in the frame of
            :func:`canonical_problem`: left stance, the standing sole's heading frame) when
            trajectories were asked for.
    """

    captured: bool | None
    reason: str
    touchdown_s: float | None = None
    solve_ms: float = 0.0
    iterations: int = 0
    attempts: tuple[tuple[float | None, str], ...] = ()
    residuals: Mapping[str, float] = field(default_factory=dict)
    timings: Mapping[str, float] = field(default_factory=dict)
    motion_result: KinoDynamicResult | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no trajectories)."""
        return {
            "captured": self.captured,
            "reason": self.reason,
            "touchdown_s": self.touchdown_s,
            "solve_ms": round(self.solve_ms, 3),
            "iterations": self.iterations,
            "attempts": [[t, r] for t, r in self.attempts],
            "residuals": {k: _finite_or_none(v) for k, v in self.residuals.items()},
        }


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def capture_schedule(
    problem: CaptureProblem, robot: RobotModel, settings: CaptureSettings, touchdown_s: float | None
) -> ContactSchedule:
    """Contact schedule of a (canonical or not) capture problem and touch-down time."""
    stance_name = f"{problem.stance_foot}_foot"
    ee = robot.config.end_effectors
    stance = ContactPhase(
        stance_name,
        tuple(problem.stance_foot_pose),
        0.0,
        np.inf,
        ee[stance_name].half_length,
        ee[stance_name].half_width,
    )
    capture_ee = capture_end_effector(problem.motion, problem.stance_foot)
    if capture_ee is None or problem.capture_pose is None:
        return ContactSchedule((stance,), settings.zero_step_horizon, settings.dt)
    if touchdown_s is None:
        raise ProblemError("touchdown_s", "a one-step schedule needs a touch-down time")
    capture = ContactPhase(
        capture_ee,
        tuple(problem.capture_pose),
        touchdown_s,
        np.inf,
        ee[capture_ee].half_length,
        ee[capture_ee].half_width,
    )
    return ContactSchedule(
        (stance, capture), touchdown_s + settings.post_touchdown_horizon, settings.dt
    )


class CaptureLabeler:
    """Decides capturability of problems for one robot; one instance per worker process."""

    def __init__(self, robot: RobotModel, settings: CaptureSettings | None = None) -> None:
        self.robot = robot
        self.settings = settings or CaptureSettings()
        self.optimizer = KinoDynamicOptimizer(robot, self.settings.optimizer)
        self._foot_retries: tuple[KinoDynamicOptimizer, ...] | None = None

    def _foot_retry_optimizers(self) -> tuple[KinoDynamicOptimizer, ...]:
        """One optimiser per retry weight of the swinging foot that differs from the configured
        one (:attr:`CaptureSettings.foot_swing_retry_weights`), built on first use."""
        if self._foot_retries is None:
            kinematics = self.settings.optimizer.kinematics
            weights = dict.fromkeys(
                w for w in self.settings.foot_swing_retry_weights if w != kinematics.w_swing_foot
            )
            self._foot_retries = tuple(
                KinoDynamicOptimizer(
                    self.robot,
                    replace(
                        self.settings.optimizer, kinematics=replace(kinematics, w_swing_foot=w)
                    ),
                )
                for w in weights
            )
        return self._foot_retries

    def label(
        self, problem: CaptureProblem | Mapping[str, Any], keep_trajectories: bool = False
    ) -> CaptureResult:
        """Label one problem; bad input gives ``captured=None`` and a reason naming the field.

        Right-stance problems are mirrored to left stance first (see
        :meth:`CaptureProblem.canonical`), and every problem is then carried into its
        standing sole's heading frame (:func:`canonical_problem`): the label cannot depend
        on where in the world, or facing which way, the robot stands, by construction.
        """
        t0 = time.perf_counter()
        try:
            parsed = (
                problem
                if isinstance(problem, CaptureProblem)
                else CaptureProblem.from_dict(problem)
            )
        except ProblemError as e:
            return CaptureResult(None, f"invalid:{e}", solve_ms=_ms(t0))
        canonical = canonical_problem(parsed)
        state = CentroidalState(
            np.array(canonical.com_position),
            np.array(canonical.linear_momentum),
            np.array(canonical.angular_momentum),
        )
        touchdowns: tuple[float | None, ...] = (
            self.settings.touchdown_times if canonical.motion.is_one_step else (None,)
        )
        attempts: list[tuple[float | None, str]] = []
        first_pass: list[tuple[float | None, KinoDynamicResult]] = []
        best: tuple[float | None, KinoDynamicResult] | None = None
        for touchdown in touchdowns:
            schedule = capture_schedule(canonical, self.robot, self.settings, touchdown)
            result = self.optimizer.optimize(schedule, state, keep_trajectories=keep_trajectories)
            attempts.append((touchdown, result.reason))
            first_pass.append((touchdown, result))
            if best is None or _progress(result) > _progress(best[1]):
                best = (touchdown, result)
            if result.feasible:
                break
        assert best is not None
        retry: list[float | None] = []
        if canonical.motion is CaptureMotion.ONE_STEP_FOOT and not best[1].feasible:
            # no capture: the touch-downs that a whole-body check rejected, at the retry weights
            retry = [t for t, r in first_pass if _weight_may_change(r)]
        for touchdown in retry:
            schedule = capture_schedule(canonical, self.robot, self.settings, touchdown)
            for optimizer in self._foot_retry_optimizers():
                result = optimizer.optimize(schedule, state, keep_trajectories=keep_trajectories)
                attempts.append((touchdown, result.reason))
                if _progress(result) > _progress(best[1]):
                    best = (touchdown, result)
                if result.feasible:
                    break
            if best[1].feasible:
                break
        touchdown, result = best
        captured: bool | None = result.feasible
        if not result.feasible and any(reason in UNDECIDED for _, reason in attempts):
            captured = None  # some attempt could not tell: no honest negative
        return CaptureResult(
            captured=captured,
            reason="captured" if result.feasible else result.reason,
            touchdown_s=touchdown if result.feasible else None,
            solve_ms=_ms(t0),
            iterations=result.iterations,
            attempts=tuple(attempts),
            residuals=result.residuals,
            timings=result.timings,
            motion_result=result if keep_trajectories else None,
        )

    def label_safely(
        self, problem: CaptureProblem | Mapping[str, Any], keep_trajectories: bool = False
    ) -> CaptureResult:
        """:meth:`label`, turning any exception into ``captured=None, reason=error:<type>``
        so that one bad sample never kills a batch."""
        t0 = time.perf_counter()
        try:
            return self.label(problem, keep_trajectories=keep_trajectories)
        except (
            CapgenError,
            ArithmeticError,
            ValueError,
            RuntimeError,
            np.linalg.LinAlgError,
        ) as e:
            return CaptureResult(None, f"error:{type(e).__name__}", solve_ms=_ms(t0))


def _weight_may_change(result: KinoDynamicResult) -> bool:
    """Whether another swinging-foot weight could change this rejected attempt: a whole-body
    check rejected it (:data:`FOOT_RETRY_REASONS`), and not for a touch-down pose out of
    reach even statically (no swing path was built, and none would be at any weight)."""
    if result.reason not in FOOT_RETRY_REASONS:
        return False
    static_miss = result.reason == "kinematics_unreachable" and not math.isfinite(
        result.residuals.get("touchdown_error", 0.0)
    )
    return not static_miss


def _progress(result: KinoDynamicResult) -> int:
    """How far an attempt got through the checks (a later rejection is a closer miss)."""
    return len(REASONS) if result.feasible else REASONS.index(result.reason)


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


__all__ = [
    "FOOT_RETRY_REASONS",
    "CaptureLabeler",
    "CaptureMotion",
    "CaptureResult",
    "CaptureSettings",
    "capture_schedule",
]
