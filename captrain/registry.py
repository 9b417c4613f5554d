"""Logging the classifier to MLflow, registering it and moving the ``champion`` alias.

The model is logged as a :class:`captrain.pyfunc.CapturabilityPyfunc` with a column
signature (the feature names), an input example of two rows, its wrapper's code pickled by
value (a plain MLflow client loads it) and explicit pip requirements (no environment
inference subprocess; not this project), and registered as ``capturability-<motion>``. Each
version carries the tags ``test_accuracy``, ``test_set_sha256``, ``test_threshold``,
``feature_schema_version`` and ``motion``.

Champion rule: the alias moves to the new version only if its test accuracy is at least
``floor`` and at least the current champion's on the same test set. ``test_set_sha256`` is
the test set's :func:`captrain.data.examples_sha256` (ids, features, labels; not timings).
When the champion was scored on another test set (or under an older hash), or its accuracy
tag is missing, the caller may pass a ``score_champion`` function that scores it on this one
(at the caller's threshold); without it, or when the champion cannot be scored (its feature
schema is not today's), the two are not comparable and the alias stays. A recorded accuracy
is compared as recorded when it was measured at the caller's threshold (the version's
``test_threshold`` tag; versions from before the tag are taken at their word), else the
champion is scored again as for another test set. The decision and its reason are returned
(and tagged on the run by the caller).
"""

from __future__ import annotations

import importlib.metadata
import math
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import mlflow
import mlflow.pyfunc
import pandas as pd
from mlflow import MlflowClient
from mlflow.exceptions import MlflowException
from mlflow.models import infer_signature

from captrain.errors import CaptrainError
from captrain.model import CapturabilityClassifier, save_classifier
from captrain.pyfunc import (
    ARTIFACT_KEY,
    MODEL_REQUIREMENTS,
    WEIGHTS_FORMAT,
    CapturabilityPyfunc,
    pickled_by_value,
    public_pin,
)

CHAMPION = "champion"
TAG_ACCURACY = "test_accuracy"
TAG_TEST_SHA = "test_set_sha256"
#: The probability threshold the version's ``test_accuracy`` was measured at.
TAG_THRESHOLD = "test_threshold"
#: Run tag of the extra training rows' content hash (``cap-train extra_data=``; absent
#: without them): :func:`captrain.data.concat` of the extra folders' shard hashes.
TAG_EXTRA_SHA = "extra_content_sha256"
#: Run tags of a training run that identify its data: the training dataset's manifest and
#: content (shard files) hashes, the test dataset's manifest and content hashes, the test
#: examples' hash (``test_set_sha256``, :func:`captrain.data.examples_sha256`) and, with
#: extra training rows, theirs (:data:`TAG_EXTRA_SHA`).
DATASET_HASH_TAGS = (
    "dataset_manifest_sha256",
    "dataset_content_sha256",
    "test_manifest_sha256",
    "test_content_sha256",
    TAG_TEST_SHA,
    TAG_EXTRA_SHA,
)
_PREFIX = "capturability-"


def registered_name(motion: str) -> str:
    """Registry name of a motion's classifier."""
    return f"{_PREFIX}{motion}"


def motion_of_registered(name: str) -> str:
    """The motion of a registered name (``capturability-zero_step`` -> ``zero_step``); a name
    without the prefix is returned as it is."""
    return name.removeprefix(_PREFIX)


def version_tags(
    test_accuracy: float,
    test_set_sha256: str,
    motion: str,
    feature_schema_version: int,
    threshold: float | None = None,
) -> dict[str, str]:
    """The tags of a registered version (module doc), as strings."""
    tags = {
        TAG_ACCURACY: repr(float(test_accuracy)),
        TAG_TEST_SHA: test_set_sha256,
        "motion": motion,
        "feature_schema_version": str(feature_schema_version),
    }
    if threshold is not None:
        tags[TAG_THRESHOLD] = repr(float(threshold))
    return tags


def model_requirements() -> list[str]:
    """The pinned pip requirements of a logged model: :data:`captrain.pyfunc.MODEL_REQUIREMENTS`
    at the versions installed here, without local labels (:func:`captrain.pyfunc.public_pin`).
    Not this project: the wrapper's code is in the pickle
    (:func:`captrain.pyfunc.pickled_by_value`), and ``capture-planner`` is on no index."""
    out = []
    for name in MODEL_REQUIREMENTS:
        try:
            out.append(public_pin(f"{name}=={importlib.metadata.version(name)}"))
        except importlib.metadata.PackageNotFoundError:
            out.append(name)
    return out


@dataclass(frozen=True)
class LoggedModel:
    """Where a logged model went: its URI in the run and its registered version (or None)."""

    model_uri: str
    version: str | None


def log_classifier(
    classifier: CapturabilityClassifier,
    example: pd.DataFrame,
    registered_model_name: str | None,
    tags: dict[str, str],
) -> LoggedModel:
    """Log ``classifier`` to the active run as ``model`` and register it when asked."""
    if len(example) < 2:
        raise ValueError(
            f"input example needs >= 2 rows (batch-1 examples pin shapes), got {len(example)}"
        )
    names = list(classifier.spec.feature_names)
    example = example[names].astype("float64")
    signature = infer_signature(example, classifier.predict_proba(example.to_numpy()))
    with tempfile.TemporaryDirectory() as tmp:
        folder = save_classifier(classifier, Path(tmp) / "classifier")
        with pickled_by_value():
            info = mlflow.pyfunc.log_model(
                name="model",
                python_model=CapturabilityPyfunc(),
                artifacts={ARTIFACT_KEY: str(folder)},
                signature=signature,
                input_example=example,
                pip_requirements=model_requirements(),
                registered_model_name=registered_model_name,
                metadata={
                    "motion": classifier.spec.motion,
                    "feature_names": names,
                    "feature_schema_version": classifier.spec.feature_schema_version,
                    "weights_format": WEIGHTS_FORMAT,
                },
            )
    version = info.registered_model_version
    if registered_model_name is not None and version is not None:
        client = MlflowClient()
        for key, value in tags.items():
            client.set_model_version_tag(registered_model_name, str(version), key, value)
    return LoggedModel(info.model_uri, None if version is None else str(version))


@dataclass(frozen=True)
class PromotionDecision:
    """Whether the new version became champion, and why (or why not)."""

    promoted: bool
    reason: str
    previous_version: str | None
    #: The champion's accuracy on this test set when it had to be scored again, else None.
    champion_rescored_accuracy: float | None = None


#: Scores a registered version (its number) on the caller's test set, at the caller's
#: threshold: its accuracy. Raises :class:`~captrain.errors.CaptrainError` (or
#: ``MlflowException``) when it cannot; :func:`promote_if_better` catches only those two.
ChampionScorer = Callable[[str], float]


def _finite_or_nan(text: str | None) -> float:
    """A tag's float, NaN when it is missing or not a number."""
    try:
        return float(text) if text is not None else math.nan
    except ValueError:
        return math.nan


def champion_version(client: MlflowClient, name: str) -> str | None:
    """The version the ``champion`` alias points to, or None."""
    try:
        return str(client.get_model_version_by_alias(name, CHAMPION).version)
    except MlflowException:
        return None


def promote_if_better(
    client: MlflowClient,
    name: str,
    version: str,
    test_accuracy: float,
    test_set_sha256: str,
    floor: float,
    score_champion: ChampionScorer | None = None,
    threshold: float | None = None,
) -> PromotionDecision:
    """Apply the champion rule (module doc) and move the alias when it allows.

    ``threshold`` is the one ``test_accuracy`` was measured at: a champion whose recorded
    accuracy was measured at another (its ``test_threshold`` tag) is scored again like one of
    another test set. A champion without the tag (older versions) is taken at its word.
    """
    current = champion_version(client, name)
    if not (math.isfinite(test_accuracy) and test_accuracy >= floor):
        return PromotionDecision(
            False, f"test accuracy {test_accuracy:.4f} is below the floor {floor:.4f}", current
        )
    if current == str(version):
        return PromotionDecision(False, f"v{version} is already champion", current)
    rescored: float | None = None
    where = "on the same test set"
    if current is not None:
        tags = client.get_model_version(name, current).tags
        best = _finite_or_nan(tags.get(TAG_ACCURACY))
        theirs = _finite_or_nan(tags.get(TAG_THRESHOLD))
        other_threshold = threshold is not None and math.isfinite(theirs) and theirs != threshold
        if tags.get(TAG_TEST_SHA) != test_set_sha256 or not math.isfinite(best) or other_threshold:
            if tags.get(TAG_TEST_SHA) != test_set_sha256:
                elsewhere = f"champion v{current} was scored on test set {tags.get(TAG_TEST_SHA)}"
            elif not math.isfinite(best):
                elsewhere = f"champion v{current} has no usable {TAG_ACCURACY} tag"
            else:
                elsewhere = (
                    f"champion v{current} was scored at threshold {theirs}, this model at "
                    f"{threshold}"
                )
            if score_champion is None:
                return PromotionDecision(
                    False,
                    f"{elsewhere}, this model on {test_set_sha256}: not comparable; promote "
                    "by hand if intended",
                    current,
                )
            try:
                best = rescored = float(score_champion(current))
            except (CaptrainError, MlflowException) as error:
                return PromotionDecision(
                    False,
                    f"{elsewhere} and cannot be scored on this one ({error}): not "
                    "comparable; promote by hand if intended",
                    current,
                )
            if not math.isfinite(best):
                return PromotionDecision(
                    False,
                    f"{elsewhere} and scores {best} on this one: not comparable; promote by "
                    "hand if intended",
                    current,
                )
            where = "re-scored on this test set"
            if tags.get(TAG_TEST_SHA) == test_set_sha256:
                where += (
                    f" at threshold {threshold}"
                    if other_threshold and math.isfinite(best)
                    else f" (no usable {TAG_ACCURACY} tag)"
                )
        if not test_accuracy >= best:
            return PromotionDecision(
                False,
                f"test accuracy {test_accuracy:.4f} is below champion v{current}'s {best:.4f} "
                + where,
                current,
                rescored,
            )
    # MLflow has no compare-and-set on aliases: read the alias again just before moving it,
    # so that a champion crowned meanwhile by a parallel job is not overwritten unjudged
    # (the window left is the two calls apart, not the whole decision with its re-scoring).
    now = champion_version(client, name)
    if now != current:
        return PromotionDecision(
            False,
            f"champion moved from v{current} to v{now} while this decision ran; run the rule "
            "again (cap-register or cap-train) to compare with it",
            now,
            rescored,
        )
    client.set_registered_model_alias(name, CHAMPION, version)
    if current is None:
        why = "no champion yet"
    else:
        why = f"at least champion v{current}'s {best:.4f} {where}"
    return PromotionDecision(
        True, f"test accuracy {test_accuracy:.4f} >= floor {floor:.4f}, {why}", current, rescored
    )
