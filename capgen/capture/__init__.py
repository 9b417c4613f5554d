"""Capture problems (push, stance, capture motion) and the labeler that decides them."""

from capgen.capture.labeler import CaptureLabeler, CaptureResult, CaptureSettings, capture_schedule
from capgen.capture.problem import MOTIONS, CaptureMotion, CaptureProblem, capture_end_effector

__all__ = [
    "MOTIONS",
    "CaptureLabeler",
    "CaptureMotion",
    "CaptureProblem",
    "CaptureResult",
    "CaptureSettings",
    "capture_end_effector",
    "capture_schedule",
]
