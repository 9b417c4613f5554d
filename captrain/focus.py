"""Boundary-focused sampling: spend labels on the problems a classifier is least sure of.

A uniform training set spends most of its labels far from the capture boundary, where a
trained classifier is already right. A *focused* dataset draws ``candidates`` problems from
the default sampler for every sample it keeps, asks a trained classifier for each one's
probability of capture ``p``, and keeps one of them:

- ``rule="weighted"``: drawn with weights ``p (1 - p)`` (the variance of the label under the
  model: largest at ``p = 0.5``, never zero, so no region is left out);
- ``rule="nearest"``: the one with ``p`` nearest 0.5.

Only the kept problem is labelled (drawing and scoring the candidates is cheap beside it),
but a problem near the boundary takes longer to label: on the one-step foot with the shipped
model, 1.3 times a uniform one's time (``benchmarks/focus.py --label 150``,
docs/benchmarks.md). The lever was simulated, not
measured with new samples: on the one-step foot's labelled 100k (docs/results.md, "One-step
foot: rows chosen near the boundary, simulated on the labelled 100k"), rows picked from the
already labelled pool by a model trained on a uniform base made a set that matched a uniform
one 1.4 to more than 2.2 times its size, counting every label (base included; one seed
each).

A focused dataset is *biased towards the boundary*: its captured fraction and a classifier's
accuracy on it are not those of the default distribution. Train on it as extra training rows
only (``cap-train extra_data=[...]``, :func:`captrain.train.train` ``extra``), and validate
and test on uniform data.

Determinism and identity: the candidates come from the shard's own generator, the classifier
runs in float64 (:class:`Float64Network`), and the choice draws from the same generator, so
a shard is the same on every run, and on workers of other CPUs but for draws within about
1e-16 of a boundary (not tested on another CPU type). The classifier's identity
(:func:`classifier_sha256`: its spec and every weight) is part of the sampler's name and so
of the dataset's config hash: another model makes another dataset, which the folder of this
one refuses. ``cap-generate`` saves the model beside the shards (:data:`FOCUS_MODEL_DIR`) and
records it in the manifest (:data:`MANIFEST_KEY`), so that ``cap-validate repair=true`` can
rebuild exactly the same sampler, and a later resume can name the copy
(``focus.model=<out>/<motion>/_focus_model``) when the registry's alias has moved on.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from scipy.special import expit

from capgen.capture.problem import CaptureProblem
from capgen.generation import Featuriser, Sampler
from capgen.robot import RobotModel
from capgen.shards import TMP_PREFIX, fsync_dir, make_dirs_durable
from captrain.errors import CaptrainError
from captrain.inference import CapturabilityModel
from captrain.model import (
    PROBABILITY_EPS,
    CapturabilityClassifier,
    frozen_layers,
    load_classifier,
    save_classifier,
)

#: How a focused sampler keeps one of its candidates.
RULES = ("weighted", "nearest")
#: Folder of a motion's dataset that holds the focus model (a :func:`save_classifier` copy).
FOCUS_MODEL_DIR = "_focus_model"
#: Manifest entry that records the focus (:func:`manifest_record`).
MANIFEST_KEY = "focus"
#: How the candidates are scored (part of the config hash: a change of it changes samples).
SCORING = "float64-v1"
#: Floor of the weights ``p (1 - p)``: a pool the model is sure of everywhere is drawn from
#: uniformly instead of failing on zero weights.
WEIGHT_FLOOR = 1e-12


class FocusError(CaptrainError):
    """A focused generation cannot go ahead as configured (the message says what to change)."""


def classifier_sha256(classifier: CapturabilityClassifier) -> str:
    """SHA-256 of a classifier's spec and every tensor of its state (weights, normalisation,
    temperature): the identity of the probabilities it gives, wherever it was loaded from."""
    digest = hashlib.sha256(json.dumps(asdict(classifier.spec), sort_keys=True).encode())
    for name, tensor in sorted(classifier.state_dict().items()):
        array = tensor.detach().cpu().contiguous().numpy()
        digest.update(f"{name}:{array.dtype}:{array.shape}".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def choose_focused(
    probabilities: npt.ArrayLike, rule: str, rng: np.random.Generator
) -> npt.NDArray[np.int64]:
    """Index of the candidate kept in each row of ``probabilities`` ``(n, candidates)``.

    ``weighted`` draws one per row with weights ``p (1 - p)`` (floored at
    :data:`WEIGHT_FLOOR`) from ``rng`` (``n`` uniform draws, whatever the probabilities);
    ``nearest`` takes the ``p`` nearest 0.5 (the first on a tie) and draws nothing.
    """
    p = np.asarray(probabilities, dtype=float)
    if p.ndim != 2 or p.shape[1] < 1:
        raise ValueError(f"probabilities: expected shape (n, candidates), got {p.shape}")
    if rule == "nearest":
        return np.argmin(np.abs(p - 0.5), axis=1).astype(np.int64)
    if rule != "weighted":
        raise FocusError(f"focus.rule: '{rule}' is not one of {RULES}; e.g. focus.rule=weighted")
    weights = np.maximum(p * (1.0 - p), WEIGHT_FLOOR)
    cumulative = np.cumsum(weights, axis=1)
    u = rng.random(p.shape[0]) * cumulative[:, -1]
    chosen = (cumulative <= u[:, None]).sum(axis=1)
    return np.minimum(chosen, p.shape[1] - 1).astype(np.int64)


@dataclass(frozen=True, eq=False)  # numpy fields: compared (and hashed) by identity
class Float64Network:
    """A classifier's calibrated probability of capture computed in float64 (numpy).

    The same function as :class:`~captrain.model.FrozenClassifier` (normalisation, ReLU
    layers, the members' mean probability, the temperature), but in double precision: float32
    layers give probabilities that differ in the 7th or 8th digit between CPUs of other
    vector units (a helper's check on 2026-12-24, one machine: with ``ATEN_CPU_CAPABILITY``
    default against avx2, 173 of 4,000 rows differed, by up to 6e-8), which could flip a
    focused choice between two workers; in float64 the same check differed by about 1e-16.
    """

    mean: npt.NDArray[np.float64]
    std: npt.NDArray[np.float64]
    temperature: float
    members: tuple[tuple[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]], ...], ...]

    @classmethod
    def of(cls, classifier: CapturabilityClassifier) -> Float64Network:
        """The float64 copy of ``classifier``'s weights (its capture output only)."""
        with torch.no_grad():
            members = tuple(
                tuple((w.double().numpy().copy(), b.double().numpy().copy()) for w, b in layers)
                for layers in (frozen_layers(m) for m in classifier.members)
            )
            return cls(
                classifier.mean.detach().double().numpy().copy(),
                classifier.std.detach().double().numpy().copy(),
                float(classifier.temperature),
                members,
            )

    def predict_proba(self, features: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Calibrated probability of capture of each row of ``features`` ``(n, d)``."""
        z = (np.atleast_2d(np.asarray(features, dtype=np.float64)) - self.mean) / self.std
        logits = []
        for layers in self.members:
            h = z
            for weight_t, bias in layers[:-1]:
                h = np.maximum(h @ weight_t + bias, 0.0)
            weight_t, bias = layers[-1]
            logits.append((h @ weight_t + bias)[:, 0])
        if len(logits) == 1:
            logit = logits[0]
        else:
            p = np.clip(
                np.mean(expit(np.stack(logits)), axis=0), PROBABILITY_EPS, 1 - PROBABILITY_EPS
            )
            logit = np.log(p) - np.log1p(-p)
        return np.asarray(expit(logit / self.temperature), dtype=np.float64)


@dataclass(frozen=True)
class FocusedProblems:
    """``sample_problems`` of a focused :class:`~capgen.generation.Sampler` (picklable: Ray
    ships it to every worker with the classifier's weights).

    Attributes:
        base: The sampler the candidates come from, ``(robot, motion, n, rng) -> problems``.
        features: ``problems -> (n, d)`` features, the model's inputs.
        motion: The one motion this sampler serves (its model's).
        model: Float64 copy of the focus classifier.
        candidates: Candidates drawn per problem kept (>= 2).
        rule: One of :data:`RULES`.
    """

    base: Callable[[RobotModel, str, int, np.random.Generator], Sequence[CaptureProblem]]
    features: Callable[[Sequence[CaptureProblem]], np.ndarray]
    motion: str
    model: Float64Network
    candidates: int
    rule: str

    def __call__(
        self, robot: RobotModel, motion: str, n: int, rng: np.random.Generator
    ) -> list[CaptureProblem]:
        """``n`` problems, each kept from ``candidates`` drawn from ``base`` with ``rng``."""
        motion = str(getattr(motion, "value", motion))
        if motion != self.motion:
            raise FocusError(
                f"focus.model: a {self.motion} model cannot focus {motion} problems; name "
                f"a {motion} model"
            )
        pool = list(self.base(robot, motion, n * self.candidates, rng))
        if len(pool) != n * self.candidates:
            raise FocusError(f"the base sampler gave {len(pool)} of {n * self.candidates}")
        p = self.model.predict_proba(np.asarray(self.features(pool), dtype=float))
        chosen = choose_focused(p.reshape(n, self.candidates), self.rule, rng)
        return [pool[i * self.candidates + int(j)] for i, j in enumerate(chosen)]


def focused_sampler(
    base: Sampler,
    featuriser: Featuriser,
    motion: str,
    classifier: CapturabilityClassifier,
    candidates: int,
    rule: str = "weighted",
) -> Sampler:
    """A :class:`~capgen.generation.Sampler` that keeps one of ``candidates`` problems of
    ``base`` per sample by ``classifier``'s probabilities (see the module doc).

    Raises:
        FocusError: ``candidates`` is not an integer >= 2, ``rule`` is unknown, or the
            classifier is of another motion or takes other features than ``featuriser``
            gives.
    """
    if not (isinstance(candidates, int) and not isinstance(candidates, bool) and candidates >= 2):
        raise FocusError(
            f"focus.candidates: expected an integer >= 2 (candidates drawn per sample kept), "
            f"got {candidates!r}; e.g. focus.candidates=4"
        )
    if rule not in RULES:
        raise FocusError(f"focus.rule: '{rule}' is not one of {RULES}; e.g. focus.rule=weighted")
    if classifier.spec.motion != motion:
        raise FocusError(
            f"focus.model: a {classifier.spec.motion} model cannot focus {motion} samples; "
            f"name a {motion} model (e.g. models:/capturability-{motion}@champion)"
        )
    expected = tuple(featuriser.feature_names(motion))
    if tuple(classifier.spec.feature_names) != expected:
        raise FocusError(
            f"focus.model: the model takes {list(classifier.spec.feature_names)}, the "
            f"featuriser gives {list(expected)}; retrain it on data of these features"
        )
    identity = {
        "candidates": candidates,
        "rule": rule,
        "model": classifier_sha256(classifier),
        "scoring": SCORING,
    }
    problems = FocusedProblems(
        base.sample_problems,
        featuriser.problem_features,
        motion,
        Float64Network.of(classifier),
        candidates,
        rule,
    )
    return Sampler(
        problems,
        base.shard_seeds,
        f"{base.name}|focus{json.dumps(identity, sort_keys=True)}",
        base.robot_dependence,
    )


def manifest_record(
    model: CapturabilityModel, candidates: int, rule: str, requested: str
) -> dict[str, Any]:
    """The manifest's :data:`MANIFEST_KEY` entry: what focused the dataset and where its
    copy lies (relative to the motion folder)."""
    return {
        "model": requested,
        "resolved": asdict(model.resolved),
        "model_sha256": classifier_sha256(model.classifier),
        "candidates": candidates,
        "rule": rule,
        "copy": FOCUS_MODEL_DIR,
    }


def save_focus_copy(classifier: CapturabilityClassifier, motion_dir: Path) -> Path:
    """Save ``classifier`` as ``motion_dir/_focus_model`` and return that folder.

    A copy of the same model already there is kept; a readable copy of another model is
    refused (the folder was focused by that one); an unreadable one is replaced. The copy is
    written under a temporary name (``.tmp-focus-*``, removed by the next run's
    :func:`capgen.shards.remove_stale_temporaries` if this one is killed), fsynced and
    renamed into place.

    Raises:
        FocusError: the folder holds a readable copy of another model.
    """
    motion_dir = Path(motion_dir)
    target = motion_dir / FOCUS_MODEL_DIR
    wanted = classifier_sha256(classifier)
    if target.exists():
        try:
            found: str | None = classifier_sha256(load_classifier(target))
        except Exception:  # unreadable (half written by hand, truncated): replaced below
            found = None
        if found == wanted:
            return target
        if found is not None:
            raise FocusError(
                f"{target}: holds focus model {found[:12]}, not the {wanted[:12]} asked for: "
                f"this dataset was focused by that model; resume it with "
                f"focus.model={target}, or generate into another out"
            )
    make_dirs_durable(motion_dir)
    token = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp = motion_dir / f"{TMP_PREFIX}focus-{token}"
    tmp.mkdir()
    save_classifier(classifier, tmp)
    for path in tmp.iterdir():
        with path.open("rb") as stream:
            os.fsync(stream.fileno())
    fsync_dir(tmp)
    old = motion_dir / f"{TMP_PREFIX}old-focus-{token}"
    if target.exists():
        target.rename(old)
    tmp.rename(target)
    fsync_dir(motion_dir)
    shutil.rmtree(old, ignore_errors=True)
    return target


def sampler_from_manifest(
    motion_dir: Path, manifest: Mapping[str, Any], base: Sampler, featuriser: Featuriser
) -> Sampler:
    """The sampler that made a dataset: ``base`` for a uniform one, the focused sampler of
    its :data:`MANIFEST_KEY` record (rebuilt from the copy beside the shards, checked
    against the recorded hash) for a focused one.

    Raises:
        FocusError: the record is malformed, or the copy is missing or not the recorded
            model.
    """
    record = manifest.get(MANIFEST_KEY)
    if record is None:
        return base
    if not isinstance(record, Mapping) or not {"model_sha256", "candidates", "rule"} <= set(record):
        raise FocusError(
            f"{Path(motion_dir) / '_manifest.json'}: its '{MANIFEST_KEY}' entry lacks "
            "model_sha256, candidates or rule; the dataset cannot be resampled: generate anew"
        )
    copy = Path(motion_dir) / str(record.get("copy", FOCUS_MODEL_DIR))
    try:
        classifier = load_classifier(copy)
    except Exception as e:  # whatever a broken copy raises (KeyError of a bad spec.json, ...)
        raise FocusError(
            f"{copy}: the focus model of this dataset cannot be read ({type(e).__name__}: {e}); "
            "restore it (it is the model the manifest's 'focus' entry names) or generate anew"
        ) from e
    found = classifier_sha256(classifier)
    if found != record["model_sha256"]:
        raise FocusError(
            f"{copy}: holds model {found[:12]}, the manifest records "
            f"{str(record['model_sha256'])[:12]}; restore the recorded model or generate anew"
        )
    return focused_sampler(
        base,
        featuriser,
        str(manifest.get("motion")),
        classifier,
        int(record["candidates"]),
        str(record["rule"]),
    )
