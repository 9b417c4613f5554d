"""Training of the capturability classifier on labels from :mod:`capgen`.

Data (:mod:`captrain.data`: validated shards, hash split), model (:mod:`captrain.model`:
normalised MLP ensemble with a temperature), training (:mod:`captrain.train`), metrics
(:mod:`captrain.metrics`), MLflow logging and the champion rule (:mod:`captrain.registry`),
the shipped model folders ``models/<motion>/`` (:mod:`captrain.shipped`) and loading for the
planner (:mod:`captrain.inference`).
"""

from captrain.data import LabelledData, load_motion, split, validation_mask
from captrain.errors import (
    CaptrainError,
    FeatureSchemaError,
    InvalidDatasetError,
    ModelNotFoundError,
)
from captrain.inference import CapturabilityModel, ResolvedModel
from captrain.metrics import ClassificationReport, classification_report, wilson_interval
from captrain.model import CapturabilityClassifier, ClassifierSpec
from captrain.train import EpochLog, TrainResult, TrainSettings, train

__all__ = [
    "CaptrainError",
    "CapturabilityClassifier",
    "CapturabilityModel",
    "ClassificationReport",
    "ClassifierSpec",
    "EpochLog",
    "FeatureSchemaError",
    "InvalidDatasetError",
    "LabelledData",
    "ModelNotFoundError",
    "ResolvedModel",
    "TrainResult",
    "TrainSettings",
    "classification_report",
    "load_motion",
    "split",
    "train",
    "validation_mask",
    "wilson_interval",
]
