"""The planner's inference copy of a classifier gives the classifier's probabilities."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from capgen.features import FEATURE_SCHEMA_VERSION, feature_names
from captrain.inference import CapturabilityModel
from captrain.model import CapturabilityClassifier, ClassifierSpec, FrozenClassifier

MODELS = Path(__file__).resolve().parents[1] / "models"
SHIPPED = sorted(p.parent for p in MODELS.glob("*/MLmodel"))


def _classifier(ensemble: int, seed: int) -> CapturabilityClassifier:
    """A classifier with random weights, a fitted normalisation and a temperature != 1, with
    the auxiliary outputs of cap-train's one-step defaults (which inference must skip)."""
    torch.manual_seed(seed)
    names = tuple(feature_names("one_step_foot"))
    spec = ClassifierSpec(
        "one_step_foot",
        names,
        FEATURE_SCHEMA_VERSION,
        (64, 32),
        ensemble=ensemble,
        touchdown_targets_s=(0.2, 0.4),
        reason_classes=("captured", "dynamics_infeasible", "torque_limit"),
    )
    classifier = CapturabilityClassifier(spec)
    rng = np.random.default_rng(seed)
    classifier.set_normalisation(rng.normal(3.0, 2.0, size=(500, len(names))))
    classifier.temperature.fill_(1.3)
    return classifier.eval()


@pytest.mark.parametrize("ensemble", [1, 3])
def test_the_frozen_copy_gives_the_classifier_s_probabilities(ensemble: int) -> None:
    classifier = _classifier(ensemble, seed=ensemble)
    frozen = FrozenClassifier(classifier)
    x = np.random.default_rng(7).normal(3.0, 4.0, size=(300, len(classifier.spec.feature_names)))
    expected = classifier.predict_proba(x)
    got = frozen.predict_proba(x)
    assert got.shape == (300,) and got.dtype == np.float64
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-9)
    assert 0.05 < np.mean(expected > 0.5) < 0.95  # not a saturated, all-one-class test
    # one row, as the classifier takes it
    np.testing.assert_allclose(frozen.predict_proba(x[0]), expected[:1], rtol=1e-6, atol=1e-9)
    # a reversed view and a read-only array, as the classifier takes them
    np.testing.assert_allclose(frozen.predict_proba(x[::-1]), expected[::-1], rtol=1e-6, atol=1e-9)
    x.setflags(write=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # torch warns when it is given a read-only array
        read_only = frozen.predict_proba(x)
    np.testing.assert_allclose(read_only, expected, rtol=1e-6, atol=1e-9)


def test_the_frozen_copy_does_not_follow_later_training() -> None:
    classifier = _classifier(1, seed=0)
    frozen = FrozenClassifier(classifier)
    x = np.random.default_rng(1).normal(size=(20, len(classifier.spec.feature_names)))
    before = frozen.predict_proba(x)
    with torch.no_grad():
        for parameter in classifier.parameters():
            parameter.add_(1.0)
    np.testing.assert_array_equal(frozen.predict_proba(x), before)
    assert not np.allclose(classifier.predict_proba(x), before)


def test_a_wrong_number_of_columns_is_refused_naming_the_features() -> None:
    frozen = FrozenClassifier(_classifier(1, seed=0))
    with pytest.raises(ValueError, match="feature columns"):
        frozen.predict_proba(np.zeros((4, 3)))


def test_a_member_of_an_unknown_architecture_is_refused() -> None:
    classifier = _classifier(1, seed=0)
    classifier.members[0].insert(1, nn.Tanh())
    with pytest.raises(TypeError, match="Tanh"):
        FrozenClassifier(classifier)


@pytest.mark.parametrize("folder", SHIPPED, ids=[f.name for f in SHIPPED])
def test_a_shipped_model_predicts_through_the_frozen_copy_as_its_module(folder: Path) -> None:
    model = CapturabilityModel.load(folder)
    x = np.random.default_rng(2).normal(size=(200, len(model.feature_names)))
    np.testing.assert_allclose(
        model.predict_proba(x), model.classifier.predict_proba(x), rtol=1e-6, atol=1e-9
    )
