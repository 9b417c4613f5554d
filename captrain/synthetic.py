"""Synthetic datasets in the exact :mod:`capgen` shard format, labelled by a known rule.

For tests and demos of training without the optimiser: problems on a flat left sole with
a perturbed CoM and a horizontal push; the real features of :mod:`capgen.features`; the
label ``captured = features @ weights + bias > 0`` (a known, learnable rule), with a reason
and (one-step) a touch-down time that follow the rule's margin; a share of
rows marked not evaluated (``captured`` null). Shards, metadata and manifest are those of
:mod:`capgen.generation`, so :func:`capgen.shards.validate_dataset` accepts the folder.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from capgen import shards
from capgen.capture.labeler import CaptureResult
from capgen.capture.problem import CaptureMotion, CaptureProblem
from capgen.features import FEATURE_SCHEMA_VERSION, feature_names, problem_features

FOOT = (0.0, 0.085, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SyntheticRule:
    """``captured = features @ weights + bias > 0`` over the motion's feature columns."""

    weights: tuple[float, ...]
    bias: float = 0.0

    def labels(self, features: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        return np.asarray(features @ np.asarray(self.weights) + self.bias > 0.0)


def default_rule(motion: str) -> SyntheticRule:
    """CoM ahead of the sole [m] against forward and sideways momentum [kg m/s]."""
    d = len(feature_names(CaptureMotion(motion)))
    w = np.zeros(d)
    w[2] = -10.0  # com x [m]
    w[5] = -1.0 / 20.0  # momentum x [kg m/s]
    w[6] = 1.0 / 40.0  # momentum y [kg m/s]
    return SyntheticRule(tuple(float(v) for v in w), bias=0.2)


def _problems(motion: str, n: int, rng: np.random.Generator) -> list[CaptureProblem]:
    m = CaptureMotion(motion)
    out = []
    for _ in range(n):
        dx, dy = rng.uniform(-0.08, 0.08, 2)
        px, py = rng.uniform(-40.0, 40.0, 2)
        capture = None
        if m.is_one_step:
            capture = (float(rng.uniform(0.1, 0.5)), -0.1, 0.0, 0.0, 0.0, 0.0)
        out.append(
            CaptureProblem(
                m, "left", FOOT, (dx, 0.085 + dy, 0.86), (px, py, 0.0), capture_pose=capture
            )
        )
    return out


def _touchdowns(motion: str, margin: npt.NDArray[np.float64]) -> list[float | None]:
    """Touch-down time of a synthetic one-step capture: the earliest of the labeler's
    0.2 / 0.4 / 0.6 s for a clear capture (margin > 1), the latest near the boundary."""
    if not CaptureMotion(motion).is_one_step:
        return [None] * len(margin)
    return [0.2 if m > 1.0 else 0.4 if m > 0.5 else 0.6 for m in margin.tolist()]


def _reason(captured: bool, margin: float) -> str:
    """A labeler reason for a synthetic label: far from the boundary the CoM cannot even be
    placed (``initial_state_unreachable``), nearer it the dynamics fail."""
    if captured:
        return "captured"
    return "initial_state_unreachable" if margin < -1.0 else "dynamics_infeasible"


def write_synthetic_dataset(
    root: Path,
    motion: str = "zero_step",
    samples: int = 400,
    seed: int = 0,
    shard_size: int = 100,
    null_fraction: float = 0.05,
    rule: SyntheticRule | None = None,
    code_version: str = "synthetic",
) -> Path:
    """Write ``root/<motion>/part-*.parquet`` and ``_manifest.json``; returns the folder.

    ``code_version`` goes into the file metadata and the manifest only: two datasets that
    differ in it hold the same examples in different shard bytes (a regenerated test set).
    """
    rule = rule or default_rule(motion)
    names = feature_names(CaptureMotion(motion))
    schema = shards.shard_schema(motion, names)
    folder = Path(root) / motion
    config_hash = hashlib.sha256(f"synthetic:{motion}:{samples}:{seed}:{rule}".encode()).hexdigest()
    meta = {
        shards.META_SCHEMA_VERSION: shards.SHARD_SCHEMA_VERSION,
        shards.META_FEATURE_SCHEMA_VERSION: str(FEATURE_SCHEMA_VERSION),
        shards.META_CONFIG_HASH: config_hash,
        shards.META_CODE_VERSION: code_version,
        shards.META_ROBOT: "synthetic",
        shards.META_MOTION: motion,
    }
    rngs = [
        np.random.default_rng(s)
        for s in np.random.SeedSequence(seed).spawn(-(-samples // shard_size))
    ]
    entries = []
    for index, rng in enumerate(rngs):
        rows = min(shard_size, samples - index * shard_size)
        problems = _problems(motion, rows, rng)
        features = problem_features(problems)
        labels = rule.labels(features)
        null = rng.uniform(size=rows) < null_fraction
        margin = features @ np.asarray(rule.weights) + rule.bias
        touchdowns = _touchdowns(motion, margin)
        results = [
            CaptureResult(None, "error:Synthetic")
            if z
            else CaptureResult(bool(y), _reason(bool(y), float(m)), touchdown_s=t if y else None)
            for y, z, t, m in zip(labels, null, touchdowns, margin, strict=True)
        ]
        ids = shards.sample_ids(motion, seed, index, rows)
        table = shards.build_shard_table(
            schema, names, ids, problems, features, results, meta | {shards.META_SHARD: str(index)}
        )
        written = shards.write_shard_atomic(table, folder / shards.shard_name(index))
        entries.append(
            {"index": index, "file": written.path.name, "rows": rows, "sha256": written.sha256}
        )
    manifest = {
        "format": "capgen-shards",
        "schema_version": shards.SHARD_SCHEMA_VERSION,
        "feature_schema_version": FEATURE_SCHEMA_VERSION,
        "motion": motion,
        "seed": seed,
        "samples": samples,
        "shard_size": shard_size,
        "robot": "synthetic",
        "config_hash": config_hash,
        "code_version": code_version,
        "columns": shards.schema_to_json(schema),
        "complete": True,
        "shards": entries,
    }
    shards.write_json_atomic(manifest, folder / shards.MANIFEST_NAME)
    return folder
