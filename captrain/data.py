"""Labelled capture problems read from :mod:`capgen` shards, and the train/validation split.

A motion folder is validated with :func:`capgen.shards.validate_dataset` before anything is
read (a bad shard stops training, naming the file), its feature schema version is checked
against :data:`capgen.features.FEATURE_SCHEMA_VERSION`, then the feature columns and the
label are read with ``pyarrow.dataset``. Rows whose ``captured`` is null (problems that could
not be evaluated) are dropped and counted. Rows are sorted by ``sample_id``, so the arrays do
not depend on shard order.

The split is by a hash of ``sample_id``: a sample is in validation when the first 8 bytes of
``sha256(sample_id)``, read as a fraction of ``2**64``, are below ``val_fraction``. It is
stable across runs and machines and does not move a sample when the dataset grows.

Two identities are kept. ``content_sha256`` is that of the shard files (lineage: exactly
these bytes). ``examples_sha256`` (:func:`examples_sha256`) is that of what a metric is
computed on: the labelled rows' sample ids, features and labels, whatever else the shards
hold. Two generations of the same test set whose labels agree have the same examples hash
even though their shards differ (``solve_ms`` timings, the machine's name); the champion
rule of :mod:`captrain.registry` compares models on it.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow.dataset as pads

from capgen.capture.problem import CaptureMotion
from capgen.features import FEATURE_SCHEMA_VERSION, feature_names
from capgen.shards import (
    MANIFEST_NAME,
    finished_entries,
    read_manifest,
    validate_dataset,
)
from captrain.errors import CaptrainError, FeatureSchemaError, InvalidDatasetError

#: The entries of a manifest's ``settings`` that the labels of a test set must share with
#: those of the training data: the labeler's (``capture``) and the robot's (which also holds
#: the sampler's reach). ``motion``, ``samples``, ``seed`` and ``shard_size`` only choose
#: which problems are labelled.
LABELER_SETTINGS = ("capture", "robot")


@dataclass(frozen=True)
class LabelledData:
    """Features and labels of one motion.

    Attributes:
        motion: Capture motion.
        feature_names: Column names of ``features`` (:func:`capgen.features.feature_names`).
        sample_ids: ``(n,)`` sample ids, sorted.
        features: ``(n, d)`` inputs in the units of :mod:`capgen.features`.
        labels: ``(n,)`` ``True`` when captured.
        dropped_null: Rows dropped because ``captured`` was null.
        manifest_sha256: SHA-256 of the motion's ``_manifest.json`` (empty if in memory).
        content_sha256: SHA-256 of the shard hashes listed in the manifest: the identity
            of the data files, whatever the manifest's other entries.
        examples_sha256: :func:`examples_sha256` of the rows kept: the identity of what a
            test metric is computed on.
        touchdown_s: ``(n,)`` touch-down time of a one-step capture [s], NaN where not
            captured or for zero-step (``None``: not read); not part of the examples hash.
        reasons: ``(n,)`` the labeler's ``reason`` (``captured`` or the check that failed;
            ``None``: not read); not part of the examples hash.
        touchdown_times_s: The touch-down times [s] the labeler tried, from the manifest's
            settings (``None``: not known, e.g. shards read without their manifest).
        labeler_settings: What decided the labels, from the manifest's settings: its
            ``capture`` (labeler) and ``robot`` entries (``None``: not known).
        shards_used: Shard files read (0: not read through a manifest).
        shards_planned: Shards the manifest plans; more than ``shards_used`` when a
            generation still running was read (:func:`load_motion` ``finished_only``).
        focus: The manifest's record of a boundary-focused dataset (:mod:`captrain.focus`;
            ``None``: sampled from the default distribution). Such rows are for training
            only: neither a validation split nor a test metric means anything on them.
    """

    motion: str
    feature_names: tuple[str, ...]
    sample_ids: npt.NDArray[np.str_]
    features: npt.NDArray[np.float64]
    labels: npt.NDArray[np.bool_]
    dropped_null: int = 0
    manifest_sha256: str = ""
    content_sha256: str = ""
    examples_sha256: str = ""
    touchdown_s: npt.NDArray[np.float64] | None = None
    reasons: npt.NDArray[np.str_] | None = None
    touchdown_times_s: tuple[float, ...] | None = None
    labeler_settings: Mapping[str, Any] | None = None
    shards_used: int = 0
    shards_planned: int = 0
    focus: Mapping[str, Any] | None = None

    @property
    def complete(self) -> bool:
        """Whether every planned shard was read (``False`` also when not read through a
        manifest)."""
        return self.shards_planned > 0 and self.shards_used == self.shards_planned

    def __len__(self) -> int:
        return len(self.labels)

    def subset(self, mask: npt.NDArray[np.bool_]) -> LabelledData:
        """The rows where ``mask`` is true: the file hashes and counts are the whole
        dataset's, ``examples_sha256`` is that of the rows kept."""
        ids, x, y = self.sample_ids[mask], self.features[mask], self.labels[mask]
        return replace(
            self,
            sample_ids=ids,
            features=x,
            labels=y,
            examples_sha256=examples_sha256(ids, x, y, self.feature_names),
            touchdown_s=None if self.touchdown_s is None else self.touchdown_s[mask],
            reasons=None if self.reasons is None else self.reasons[mask],
        )


def motion_dir_of(root: Path, motion: str) -> Path:
    """``root/<motion>`` or ``root`` itself when it is that motion's folder."""
    root = Path(root)
    if (root / motion / MANIFEST_NAME).is_file():
        return root / motion
    if (root / MANIFEST_NAME).is_file() and read_manifest(root).get("motion") == motion:
        return root
    raise CaptrainError(f"no {motion}/{MANIFEST_NAME} under {root}: is it a capgen dataset?")


def load_motion(root: Path, motion: str, *, finished_only: bool = False) -> LabelledData:
    """Validate and read one motion of the dataset at ``root`` (see the module doc).

    With ``finished_only`` the dataset may still be generating (or have been stopped): its
    finished shards are validated in full and read, the rest are left out, and the result
    says how many of the planned shards it holds (``shards_used`` of ``shards_planned``).
    Its ``manifest_sha256`` is that of the manifest as read, which a running generation
    rewrites; ``content_sha256`` is that of the shards read, the data's identity.
    """
    folder = motion_dir_of(root, motion)
    # read once, before validating: a running generation rewrites the manifest, and the
    # shards this copy lists as finished are among those the validation below checks
    raw = (folder / MANIFEST_NAME).read_bytes()
    problems = validate_dataset(folder, finished_only=finished_only)
    if problems:
        raise InvalidDatasetError(str(folder), problems)
    manifest_sha256 = hashlib.sha256(raw).hexdigest()
    manifest = json.loads(raw)
    version = manifest.get("feature_schema_version")
    if str(version) != str(FEATURE_SCHEMA_VERSION):
        raise FeatureSchemaError(f"{folder / MANIFEST_NAME}", FEATURE_SCHEMA_VERSION, version)
    entries = finished_entries(manifest) if finished_only else list(manifest["shards"])
    shard_hashes = "\n".join(str(e["sha256"]) for e in entries)
    settings = manifest.get("settings", {})
    times = settings.get("capture", {}).get("touchdown_times")
    labeler = {k: settings[k] for k in LABELER_SETTINGS if k in settings}
    return replace(
        read_shards([folder / str(e["file"]) for e in entries], motion),
        manifest_sha256=manifest_sha256,
        content_sha256=hashlib.sha256(shard_hashes.encode()).hexdigest(),
        touchdown_times_s=None if times is None else tuple(float(t) for t in times),
        labeler_settings=labeler or None,
        shards_used=len(entries),
        shards_planned=len(manifest["shards"]),
        focus=manifest.get("focus"),
    )


def read_shards(paths: Sequence[Path], motion: str) -> LabelledData:
    """The labelled rows of the shard files ``paths`` of ``motion``, sorted by
    ``sample_id``, rows with ``captured`` null dropped and counted; the file hashes empty.

    Nothing is validated here: :func:`load_motion` validates a dataset first and is what
    training uses. This is for reading a generation that is still running (its finished
    shards, which the atomic write protocol of :mod:`capgen.shards` renames into place only
    once complete), e.g. ``benchmarks/learning_curve.py``.
    """
    names = feature_names(CaptureMotion(motion))
    table = pads.dataset([str(p) for p in paths], format="parquet").to_table(
        columns=["sample_id", *names, "captured", "touchdown_s", "reason"]
    )
    table = table.sort_by("sample_id")
    captured = table.column("captured").to_numpy(zero_copy_only=False)
    keep = np.array([c is not None for c in captured], dtype=bool)
    features = np.column_stack(
        [table.column(n).to_numpy().astype(np.float64) for n in names]
    ).reshape(len(keep), len(names))[keep]
    sample_ids = np.asarray(table.column("sample_id").to_pylist(), dtype=str)[keep]
    _check_finite(features, names, sample_ids)
    labels = np.asarray(captured[keep], dtype=bool)
    touchdown = table.column("touchdown_s").to_numpy(zero_copy_only=False).astype(np.float64)
    return LabelledData(
        motion=motion,
        feature_names=names,
        sample_ids=sample_ids,
        features=features,
        labels=labels,
        dropped_null=int((~keep).sum()),
        examples_sha256=examples_sha256(sample_ids, features, labels, names),
        touchdown_s=touchdown[keep],
        reasons=np.asarray(table.column("reason").to_pylist(), dtype=str)[keep],
    )


def _check_finite(
    features: npt.NDArray[np.float64], names: Sequence[str], sample_ids: npt.NDArray[np.str_]
) -> None:
    """Refuse NaN or infinite features of labelled rows: one would make the normalisation
    statistics, and so every prediction, NaN without any error (the shard schema forbids
    nulls, not NaN)."""
    bad = ~np.isfinite(features)
    if not bad.any():
        return
    column = int(np.flatnonzero(bad.any(axis=0))[0])
    rows = np.flatnonzero(bad[:, column])
    examples = ", ".join(str(i) for i in sample_ids[rows[:3]])
    raise CaptrainError(
        f"feature column {names[column]!r}: {len(rows)} labelled rows are NaN or infinite "
        f"(e.g. {examples}); a labelled problem needs finite features: regenerate their shards "
        "(delete them, rerun cap-generate with the same seed) or drop the rows"
    )


#: Decimals the features are rounded to before :func:`examples_sha256` hashes them. The
#: features are in m, rad and kg m/s, so 1e-6 is far below any physical difference, and far
#: above the last-bit differences that vectorised ``sin``/``cos`` give on different CPU
#: families, so a regenerated test set almost always keeps its identity (a value within one
#: ulp of a rounding boundary can still tip: the champion rule then scores the champion again,
#: it does not compare wrongly).
EXAMPLES_HASH_DECIMALS = 6


def examples_sha256(
    sample_ids: npt.ArrayLike,
    features: npt.ArrayLike,
    labels: npt.ArrayLike,
    feature_names: tuple[str, ...] | list[str],
) -> str:
    """SHA-256 of labelled examples, the samples taken in ``sample_id`` order (so shard order
    does not matter). Bytes hashed, in order: the feature names joined by tabs and a newline;
    the ids joined by newlines and a newline; the ``(n, d)`` features rounded to
    :data:`EXAMPLES_HASH_DECIMALS` decimals as row-major little-endian float64 (``-0.0`` as
    ``0.0``, every NaN as ``numpy.nan``); the labels as one byte each (0 or 1).

    Timings and every other shard column are left out on purpose: this is the identity a test
    accuracy belongs to.
    """
    ids = np.asarray(sample_ids, dtype=str)
    x = np.asarray(features, dtype=np.float64).reshape(len(ids), len(feature_names))
    y = np.asarray(labels, dtype=bool).reshape(len(ids))
    if len(set(ids.tolist())) != len(ids):
        raise ValueError("examples_sha256: sample ids must be unique")
    order = np.argsort(ids, kind="stable")
    # + 0.0 turns the -0.0 that rounding leaves of tiny negatives into 0.0 (same bytes).
    rounded = np.round(x[order], EXAMPLES_HASH_DECIMALS) + 0.0
    rounded[np.isnan(rounded)] = np.nan  # one bit pattern for every NaN
    digest = hashlib.sha256()
    digest.update("\t".join(feature_names).encode() + b"\n")
    digest.update("\n".join(ids[order].tolist()).encode() + b"\n")
    digest.update(rounded.astype("<f8").tobytes())
    digest.update(y[order].astype(np.uint8).tobytes())
    return digest.hexdigest()


def _hash_fraction_below(
    sample_ids: npt.ArrayLike, fraction: float, salt: str
) -> npt.NDArray[np.bool_]:
    """``True`` where the first 8 bytes of ``sha256(salt + sample_id)``, as a fraction of
    ``2**64``, are below ``fraction``."""
    limit = fraction * 2.0**64
    return np.array(
        [
            int.from_bytes(hashlib.sha256(f"{salt}{s}".encode()).digest()[:8], "big") < limit
            for s in np.asarray(sample_ids)
        ],
        dtype=bool,
    )


def validation_mask(sample_ids: npt.ArrayLike, val_fraction: float) -> npt.NDArray[np.bool_]:
    """``True`` for the samples in validation (hash of ``sample_id``, see the module doc)."""
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")
    return _hash_fraction_below(sample_ids, val_fraction, "")


#: Salt of the hash :func:`subset_mask` selects by (independent of the validation hash).
SUBSET_SALT = "subset:"


def subset_mask(sample_ids: npt.ArrayLike, fraction: float) -> npt.NDArray[np.bool_]:
    """``True`` for the samples a training on ``fraction`` of a dataset uses (learning
    curves): by a salted hash of ``sample_id``, so the subsets are nested (the 10 % subset is
    inside the 30 % one), stable, and split into train and validation as the whole is."""
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"train_fraction must be in (0, 1], got {fraction}")
    if fraction == 1.0:
        return np.ones(len(np.asarray(sample_ids)), dtype=bool)
    return _hash_fraction_below(sample_ids, fraction, SUBSET_SALT)


def concat(parts: Sequence[LabelledData]) -> LabelledData:
    """The rows of ``parts`` (one motion, the same feature columns) as one dataset, sorted by
    ``sample_id``; its ``content_sha256`` is that of the parts' content hashes in order,
    its counts their sums, its manifest hash and labeler settings the first part's.

    Raises:
        CaptrainError: the parts are of other motions or features, or share a sample id.
    """
    if not parts:
        raise ValueError("concat: no datasets")
    first = parts[0]
    for part in parts[1:]:
        if (part.motion, part.feature_names) != (first.motion, first.feature_names):
            raise CaptrainError(
                f"cannot join a {part.motion} dataset of {len(part.feature_names)} features "
                f"with a {first.motion} one of {len(first.feature_names)}"
            )
    ids = np.concatenate([p.sample_ids for p in parts])
    order = np.argsort(ids, kind="stable")
    ids = ids[order]
    repeated = ids[1:][ids[1:] == ids[:-1]]
    if len(repeated):
        raise CaptrainError(
            f"{len(repeated)} sample ids are in more than one of the datasets joined (e.g. "
            f"{repeated[0]}): datasets generated with the same seed share their ids; "
            "generate the extra one with another seed"
        )
    x = np.concatenate([p.features for p in parts])[order]
    y = np.concatenate([p.labels for p in parts])[order]

    def joined(values: Sequence[npt.NDArray[Any] | None]) -> npt.NDArray[Any] | None:
        if any(v is None for v in values):
            return None
        return np.concatenate([v for v in values if v is not None])[order]

    content = "\n".join(p.content_sha256 for p in parts)
    return replace(
        first,
        sample_ids=ids,
        features=x,
        labels=y,
        dropped_null=sum(p.dropped_null for p in parts),
        content_sha256=hashlib.sha256(content.encode()).hexdigest(),
        examples_sha256=examples_sha256(ids, x, y, first.feature_names),
        touchdown_s=joined([p.touchdown_s for p in parts]),
        reasons=joined([p.reasons for p in parts]),
        shards_used=sum(p.shards_used for p in parts),
        shards_planned=sum(p.shards_planned for p in parts),
    )


def split(data: LabelledData, val_fraction: float) -> tuple[LabelledData, LabelledData]:
    """``(train, validation)`` by the hash of ``sample_id``."""
    val = validation_mask(data.sample_ids, val_fraction)
    return data.subset(~val), data.subset(val)
