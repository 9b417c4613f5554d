"""Labelled datasets on Ray: shards of hundreds of samples, deterministic, resumable.

The logic is pure and runs without Ray: :func:`label_shard` samples a shard's problems with
its own :class:`numpy.random.SeedSequence`, labels each one and returns an Arrow table. Ray
stays thin: one remote task per shard calls :func:`run_shard` (label, then
:func:`capgen.shards.write_shard_atomic`), so a task that Ray re-runs after a worker died
writes the same shard again. The driver :func:`generate` plans the shards, keeps those whose
final file already validates (a rerun after a killed driver finishes only the missing ones),
removes stale temporary files, bounds the tasks in flight with ``ray.wait``, shows one
progress bar and writes each motion's ``_manifest.json`` (atomically; ``complete: false``
while shards are missing) at the start, every few seconds while shards finish, and at the end
or when the run fails, so that a running or killed generation shows what it has done.

Determinism: the samples and labels of a shard depend only on the config (hashed by
:func:`config_hash`) and the shard index, never on which worker ran it or in what order;
workers run with one BLAS/OpenMP thread so that floating point sums are the same everywhere.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import importlib
import importlib.metadata
import json
import os
import socket
import subprocess
import sys
import time
import warnings
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import ray
from tqdm import tqdm

from capgen import shards
from capgen.capture.labeler import CaptureLabeler, CaptureResult, CaptureSettings
from capgen.capture.problem import MOTIONS, CaptureMotion, CaptureProblem
from capgen.errors import CapgenError
from capgen.machine import cpu_model
from capgen.reuse import (
    REUSE_CHECK_EVERY,
    REUSE_COUNTS,
    StoredLabel,
    check_reusable,
    earlier_touchdowns,
    reuse_action,
    settings_differences,
)
from capgen.robot import RobotConfig, RobotModel, load_robot

#: Environment of every generation task: one thread per worker process (one core each,
#: and bitwise reproducible BLAS reductions).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: Ray re-runs a shard whose worker process died this many times (system failures only:
#: an exception in our code is a bug and fails the shard).
MAX_RETRIES = 3
#: A run stops submitting shards once this many have failed (a bug that fails every shard
#: is not worth hours of failures); fewer failed shards let the others finish first.
FAILED_SHARDS_LIMIT = 3


class GenerationError(CapgenError):
    """A generation cannot go ahead as configured (the message says what to change)."""


@dataclass(frozen=True)
class Sampler:
    """Where problems come from (default: :mod:`capgen.sampling`).

    Attributes:
        sample_problems: ``(robot, motion, n, rng) -> n problems``.
        shard_seeds: ``(seed, n_shards) -> SeedSequence per shard``.
        name: Identifies the sampler in the config hash.
    """

    sample_problems: Callable[[RobotModel, str, int, np.random.Generator], Sequence[CaptureProblem]]
    shard_seeds: Callable[[int, int], Sequence[np.random.SeedSequence]]
    name: str
    #: ``robot config as plain data -> what else decides its samples`` (None: nothing), put
    #: in the config hash beside ``name`` when not None.
    robot_dependence: Callable[[Mapping[str, Any]], Any] | None = None


@dataclass(frozen=True)
class Featuriser:
    """The network inputs stored with each problem (default: :mod:`capgen.features`).

    Attributes:
        feature_names: ``motion -> column names``.
        problem_features: ``problems -> (n, d)`` array, columns in ``feature_names`` order.
        schema_version: Version of the feature layout (stored in every shard).
        name: Identifies the featuriser in the config hash.
    """

    feature_names: Callable[[str], Sequence[str]]
    problem_features: Callable[[Sequence[CaptureProblem]], np.ndarray]
    schema_version: str
    name: str


def default_sampler() -> Sampler:
    """:mod:`capgen.sampling` (imported here, so this module works before it exists)."""
    sampling = importlib.import_module("capgen.sampling")
    defaults = getattr(sampling, "SamplingConfig", None)
    config = json.dumps(asdict(defaults()), sort_keys=True) if defaults is not None else ""
    # The name carries the sampling ranges, so the config hash changes with them.
    return Sampler(
        sampling.sample_problems,
        sampling.shard_seeds,
        f"capgen.sampling{config}",
        getattr(sampling, "sampling_cut", None),
    )


def _feature_names_of(motion: str) -> tuple[str, ...]:
    features = importlib.import_module("capgen.features")
    return tuple(features.feature_names(CaptureMotion(motion)))


def _problem_features(problems: Sequence[CaptureProblem]) -> np.ndarray:
    features = importlib.import_module("capgen.features")
    return np.asarray(features.problem_features(problems), dtype=float)


def default_featuriser() -> Featuriser:
    """:mod:`capgen.features` (imported here, like :func:`default_sampler`)."""
    features = importlib.import_module("capgen.features")
    return Featuriser(
        _feature_names_of,
        _problem_features,
        str(features.FEATURE_SCHEMA_VERSION),
        "capgen.features",
    )


@dataclass(frozen=True)
class GenerationSettings:
    """Everything that decides the samples and labels of one motion's dataset.

    Attributes:
        motion: One of :data:`capgen.capture.problem.MOTIONS`.
        samples: Number of samples [-].
        seed: Root seed; shard ``i`` samples with ``shard_seeds(seed, n)[i]``.
        robot: Robot config.
        shard_size: Samples per shard (one Ray task each) [-].
        capture: Labeler settings.
    """

    motion: str
    samples: int
    seed: int
    robot: RobotConfig
    shard_size: int = 200
    capture: CaptureSettings = field(default_factory=CaptureSettings)

    def __post_init__(self) -> None:
        if self.motion not in MOTIONS:
            raise GenerationError(f"motion: '{self.motion}' is not one of {MOTIONS} (or 'all')")
        for name in ("samples", "shard_size"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise GenerationError(
                    f"{name}: expected an integer >= 1, got {getattr(self, name)!r}"
                )
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise GenerationError(f"seed: expected an integer >= 0, got {self.seed!r}")

    @property
    def n_shards(self) -> int:
        """Number of shards; all hold ``shard_size`` samples but the last."""
        return -(-self.samples // self.shard_size)


def config_hash(settings: GenerationSettings, sampler: Sampler, featuriser: Featuriser) -> str:
    """SHA-256 of the canonical JSON of what decides the samples and labels.

    Motion, seed, sample and shard counts, the full robot config and labeler settings, the
    sampler, the feature layout and the shard layout; not where the data goes, nor Ray or
    MLflow settings (they change no label).
    """
    return _config_hash_of(asdict(settings), sampler, featuriser)


def _config_hash_of(plain: Mapping[str, Any], sampler: Sampler, featuriser: Featuriser) -> str:
    """:func:`config_hash` of settings given as plain data (``asdict``, or a manifest's
    ``settings``, which is the same JSON)."""
    payload = {
        "settings": plain,
        "sampler": sampler.name,
        "features": [featuriser.name, featuriser.schema_version],
        "shard_schema_version": shards.SHARD_SCHEMA_VERSION,
    }
    robot = plain.get("robot")
    if sampler.robot_dependence is not None and isinstance(robot, Mapping):
        dependence = sampler.robot_dependence(robot)
        if dependence is not None:  # absent when None: older hashes stay what they were
            payload["sampler_robot"] = dependence
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def code_version() -> str:
    """Package version plus the git commit (``+dirty`` with local changes) when in a checkout."""
    try:
        version = importlib.metadata.version("capture-planner")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    repo = Path(__file__).resolve().parents[1]
    if not (repo / ".git").exists():
        return version
    try:
        described = subprocess.run(
            ["git", "-C", str(repo), "describe", "--always", "--dirty", "--abbrev=12"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return version
    return f"{version}+git.{described}"


@dataclass(frozen=True)
class ShardSpec:
    """One unit of work: a shard of one motion.

    Attributes:
        motion: Capture motion.
        index: Shard index (0-based).
        rows: Samples in the shard.
        seed: Root seed of the dataset (part of every ``sample_id``).
        seed_sequence: The shard's own seed.
        config_hash: :func:`config_hash` of the dataset.
        code_version: :func:`code_version` of the driver.
        robot: Robot name.
        feature_schema_version: Feature layout version.
        source: With reuse, the source shard whose labels it reuses (:mod:`capgen.reuse`).
    """

    motion: str
    index: int
    rows: int
    seed: int
    seed_sequence: np.random.SeedSequence
    config_hash: str
    code_version: str
    robot: str
    feature_schema_version: str
    source: str | None = None

    @property
    def file_name(self) -> str:
        """File name of the shard."""
        return shards.shard_name(self.index)

    @property
    def ids(self) -> list[str]:
        """``sample_id`` of each row."""
        return shards.sample_ids(self.motion, self.seed, self.index, self.rows)

    def metadata(self) -> dict[str, str]:
        """Parquet file metadata of the shard."""
        return {
            shards.META_SCHEMA_VERSION: shards.SHARD_SCHEMA_VERSION,
            shards.META_FEATURE_SCHEMA_VERSION: self.feature_schema_version,
            shards.META_CONFIG_HASH: self.config_hash,
            shards.META_CODE_VERSION: self.code_version,
            shards.META_ROBOT: self.robot,
            shards.META_MOTION: self.motion,
            shards.META_SHARD: str(self.index),
        }


def plan_shards(
    settings: GenerationSettings,
    sampler: Sampler,
    featuriser: Featuriser,
    code: str,
) -> list[ShardSpec]:
    """The shards of one motion's dataset, in order."""
    seeds = list(sampler.shard_seeds(settings.seed, settings.n_shards))
    if len(seeds) != settings.n_shards:
        raise GenerationError(f"shard_seeds gave {len(seeds)} seeds for {settings.n_shards} shards")
    digest = config_hash(settings, sampler, featuriser)
    return [
        ShardSpec(
            motion=settings.motion,
            index=i,
            rows=min(settings.shard_size, settings.samples - i * settings.shard_size),
            seed=settings.seed,
            seed_sequence=seeds[i],
            config_hash=digest,
            code_version=code,
            robot=settings.robot.name,
            feature_schema_version=featuriser.schema_version,
        )
        for i in range(settings.n_shards)
    ]


#: File metadata key of a shard made with reuse: JSON counts of its rows by what was done.
META_REUSE = "capgen.reuse"
#: Largest difference between a source row's raw problem and the resampled one [-, m, rad]:
#: the same seed gives the same problem, up to the last bits of another CPU's libm.
REUSE_RAW_TOLERANCE = 1e-9


def label_shard(
    spec: ShardSpec,
    labeler: CaptureLabeler,
    sampler: Sampler,
    featuriser: Featuriser,
    source: pa.Table | None = None,
    check_every: int = REUSE_CHECK_EVERY,
) -> pa.Table:
    """Sample, label and tabulate one shard (pure: no Ray, no files).

    A labeler exception on one sample becomes that sample's row with ``captured`` null and
    reason ``error:<type>``; the shard goes on. With ``source`` (the same shard of a dataset
    labelled with a smaller iteration budget, :mod:`capgen.reuse`) the labels a larger budget
    reproduces are copied from it (the first and every ``check_every``-th of them labelled
    again as a check), and the other rows labelled; the counts go to the file metadata
    (:data:`META_REUSE`).
    """
    rng = np.random.default_rng(spec.seed_sequence)
    problems = list(sampler.sample_problems(labeler.robot, spec.motion, spec.rows, rng))
    if len(problems) != spec.rows:
        raise GenerationError(f"sampler gave {len(problems)} problems, {spec.rows} asked")
    metadata = spec.metadata()
    if source is None:
        results = [_label_one(labeler, problem) for problem in problems]
    else:
        results, counts = _reused_results(labeler, problems, spec.ids, source, check_every)
        metadata[META_REUSE] = json.dumps(counts, sort_keys=True)
    names = tuple(featuriser.feature_names(spec.motion))
    features = np.asarray(featuriser.problem_features(problems), dtype=float).reshape(spec.rows, -1)
    schema = shards.shard_schema(spec.motion, names)
    return shards.build_shard_table(schema, names, spec.ids, problems, features, results, metadata)


def _reused_results(
    labeler: CaptureLabeler,
    problems: Sequence[CaptureProblem],
    ids: Sequence[str],
    source: pa.Table,
    check_every: int,
) -> tuple[list[CaptureResult], dict[str, int]]:
    """The results of a shard's ``problems`` from the ``source`` shard's labels where they
    can be reused (see :mod:`capgen.reuse`), else from ``labeler``; and the counts of rows
    ``copied``, ``checked`` (of the rows that could be copied, the first and every
    ``check_every``-th, labelled again instead), ``earlier`` (only the earlier touch-down
    times tried) and ``relabelled`` (they add up to the shard's rows), and ``mismatches``
    (checks that disagreed: then the source's labeler is not this one, and every row of the
    shard that kept a stored label is labelled again, counted as ``relabelled``)."""
    if source.column("sample_id").to_pylist() != list(ids):
        raise GenerationError("reuse: the source shard's sample_id column is not this shard's")
    stored_problems = shards.problems_from_table(source)
    for sample_id, before, problem in zip(ids, stored_problems, problems, strict=True):
        a, b = np.array(shards.raw_values(before)), np.array(shards.raw_values(problem))
        if before.stance_foot != problem.stance_foot or not (
            a.shape == b.shape and np.all(np.abs(a - b) <= REUSE_RAW_TOLERANCE * (1 + np.abs(b)))
        ):
            raise GenerationError(
                f"reuse: {sample_id} of the source is another problem than this run samples "
                "(another sampler or seed): generate without reuse"
            )
    labels = [
        StoredLabel(row["captured"], row["reason"], row["touchdown_s"], row["solve_ms"])
        for row in source.select(["captured", "reason", "touchdown_s", "solve_ms"]).to_pylist()
    ]
    times = tuple(labeler.settings.touchdown_times)
    counts = dict.fromkeys(REUSE_COUNTS, 0)
    earlier_labelers: dict[tuple[float, ...], CaptureLabeler] = {}
    results: list[CaptureResult] = []
    copies: list[int] = []  # rows whose stored label was copied unchecked
    kept: list[int] = []  # later captures whose earlier attempts did not capture: stored kept
    for problem, label in zip(problems, labels, strict=True):
        stored = CaptureResult(label.captured, label.reason, label.touchdown_s, label.solve_ms)
        action = reuse_action(label, times)
        if action == "relabel":
            counts["relabelled"] += 1
            results.append(_label_one(labeler, problem))
        elif action == "earlier":
            counts["earlier"] += 1
            assert label.touchdown_s is not None
            earlier = earlier_touchdowns(label.touchdown_s, times)
            if earlier not in earlier_labelers:
                settings = replace(labeler.settings, touchdown_times=earlier)
                earlier_labelers[earlier] = CaptureLabeler(labeler.robot, settings)
            result = _label_one(earlier_labelers[earlier], problem)
            # an earlier capture, or an exception (which a full labelling also ends with)
            ended = result.captured is True or result.reason.startswith(("error:", "invalid:"))
            if not ended:
                kept.append(len(results))
            results.append(result if ended else stored)
        elif (counts["copied"] + counts["checked"]) % check_every == 0:
            counts["checked"] += 1
            fresh = _label_one(labeler, problem)
            same = (fresh.captured, fresh.reason, fresh.touchdown_s) == (
                stored.captured,
                stored.reason,
                stored.touchdown_s,
            )
            counts["mismatches"] += 0 if same else 1
            results.append(fresh)
        else:
            counts["copied"] += 1
            copies.append(len(results))
            results.append(stored)
    if counts["mismatches"]:
        # the source's labeler is not this one: none of its labels is trusted
        for i in copies + kept:
            results[i] = _label_one(labeler, problems[i])
        counts["copied"] -= len(copies)
        counts["earlier"] -= len(kept)
        counts["relabelled"] += len(copies) + len(kept)
    return results, counts


def _label_one(labeler: CaptureLabeler, problem: CaptureProblem) -> CaptureResult:
    """``label_safely``, and also its escapes: any exception of one sample is that sample's
    label (``error:<type>``), never the end of a shard of hundreds."""
    t0 = time.perf_counter()
    try:
        return labeler.label_safely(problem)
    except MemoryError:
        raise  # the machine's state, not the sample's: fail the shard (a rerun redoes it)
    except Exception as e:  # a bug on one sample is data about that sample
        return CaptureResult(None, f"error:{type(e).__name__}", solve_ms=_ms(t0))


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


@dataclass(frozen=True)
class ShardRecord:
    """What the manifest records of a finished shard.

    Attributes:
        index: Shard index.
        file: File name in the motion folder.
        rows: Rows.
        sha256: SHA-256 of the file.
        captured: Rows labelled ``True``.
        not_captured: Rows labelled ``False``.
        unlabelled: Rows with ``captured`` null.
        node_id: Ray node that computed it (``None`` if unknown).
        cpu_model: CPU model of the process that labelled it (``None`` if unknown; see
            :func:`capgen.machine.cpu_model`), so a dataset resumed on other hardware says so.
        seconds: Wall time of the task [s] (``None`` when not computed by this run).
        code_version: :func:`code_version` of the run that labelled it (from the file's
            metadata), so that a dataset resumed by newer code says so.
        reuse: Rows by what was done, for a shard made with reuse (:func:`label_shard`),
            else ``None``.
    """

    index: int
    file: str
    rows: int
    sha256: str
    captured: int
    not_captured: int
    unlabelled: int
    node_id: str | None = None
    cpu_model: str | None = None
    seconds: float | None = None
    code_version: str | None = None
    reuse: dict[str, int] | None = None


def _reuse_counts(metadata: Mapping[bytes, bytes]) -> dict[str, int] | None:
    text = metadata.get(META_REUSE.encode())
    return None if text is None else {str(k): int(v) for k, v in json.loads(text).items()}


def _record_of(
    path: Path,
    index: int,
    node_id: str | None,
    seconds: float | None,
    cpu: str | None = None,
) -> ShardRecord:
    captured = pq.read_table(path, columns=["captured"]).column(0).to_pylist()
    metadata = pq.read_schema(path).metadata or {}
    labelled_by = metadata.get(shards.META_CODE_VERSION.encode())
    return ShardRecord(
        index=index,
        file=path.name,
        rows=len(captured),
        sha256=shards.file_sha256(path),
        captured=sum(1 for c in captured if c is True),
        not_captured=sum(1 for c in captured if c is False),
        unlabelled=sum(1 for c in captured if c is None),
        node_id=node_id,
        cpu_model=cpu,
        seconds=seconds,
        code_version=None if labelled_by is None else labelled_by.decode(),
        reuse=_reuse_counts(metadata),
    )


_WORKER_LABELERS: dict[str, CaptureLabeler] = {}


def worker_labeler(settings: GenerationSettings) -> CaptureLabeler:
    """The labeler of a robot and labeler settings, built once per process (robot model and
    QP workspaces included) and reused by every shard that process runs."""
    key = repr((settings.robot, settings.capture))
    if key not in _WORKER_LABELERS:
        _WORKER_LABELERS[key] = CaptureLabeler(load_robot(settings.robot), settings.capture)
    return _WORKER_LABELERS[key]


def run_shard(
    spec: ShardSpec,
    motion_dir: str,
    settings: GenerationSettings,
    sampler: Sampler,
    featuriser: Featuriser,
) -> ShardRecord:
    """Label one shard and write it atomically to ``motion_dir`` (the body of a Ray task);
    with ``spec.source``, reusing that shard's labels (:func:`label_shard`)."""
    t0 = time.perf_counter()
    source = None if spec.source is None else pq.read_table(spec.source)
    table = label_shard(spec, worker_labeler(settings), sampler, featuriser, source)
    written = shards.write_shard_atomic(table, Path(motion_dir) / spec.file_name)
    node = ray.get_runtime_context().get_node_id() if ray.is_initialized() else None
    captured = table.column("captured").to_pylist()
    return ShardRecord(
        index=spec.index,
        file=spec.file_name,
        rows=written.rows,
        sha256=written.sha256,
        captured=sum(1 for c in captured if c is True),
        not_captured=sum(1 for c in captured if c is False),
        unlabelled=sum(1 for c in captured if c is None),
        node_id=node,
        cpu_model=cpu_model(),
        seconds=time.perf_counter() - t0,
        code_version=spec.code_version,
        reuse=_reuse_counts(table.schema.metadata or {}),
    )


_shard_task = ray.remote(max_retries=MAX_RETRIES)(run_shard)


@dataclass(frozen=True)
class MotionSummary:
    """Outcome of one motion's dataset.

    Attributes:
        motion: Capture motion.
        motion_dir: Its folder.
        config_hash: Its config hash.
        manifest: Path of ``_manifest.json``.
        computed: Shard indices computed by this run.
        skipped: Shard indices whose valid file was already there.
        removed_temporaries: Stale ``.tmp-*`` files removed at start.
        set_aside: Shards found changed on disk and moved to ``_changed/`` (their new
            paths) before being labelled again.
        rows: Total rows.
        captured: Rows labelled ``True``.
        not_captured: Rows labelled ``False``.
        unlabelled: Rows with ``captured`` null.
    """

    motion: str
    motion_dir: Path
    config_hash: str
    manifest: Path
    computed: tuple[int, ...]
    skipped: tuple[int, ...]
    removed_temporaries: tuple[Path, ...]
    rows: int
    captured: int
    not_captured: int
    unlabelled: int
    set_aside: tuple[Path, ...] = ()

    @property
    def captured_fraction(self) -> float:
        """Captured among the labelled rows (``nan`` if none) [-]."""
        labelled = self.captured + self.not_captured
        return self.captured / labelled if labelled else float("nan")


@dataclass(frozen=True)
class GenerationSummary:
    """Outcome of :func:`generate`.

    Attributes:
        motions: One summary per motion.
        code_version: Code version recorded in the shards.
        seconds: Wall time of the whole run [s].
        computed_samples: Samples labelled by this run (skipped shards excluded).
    """

    motions: tuple[MotionSummary, ...]
    code_version: str
    seconds: float
    computed_samples: int

    @property
    def samples_per_s(self) -> float:
        """Throughput of this run [samples/s]."""
        return self.computed_samples / self.seconds if self.seconds > 0 else 0.0


@dataclass
class _MotionPlan:
    settings: GenerationSettings
    motion_dir: Path
    config_hash: str
    columns: list[dict[str, Any]]
    specs: list[ShardSpec]
    previous: dict[int, Mapping[str, Any]]
    removed: list[Path]
    records: dict[int, ShardRecord] = field(default_factory=dict)
    skipped: list[int] = field(default_factory=list)
    #: Shards that failed in this run: index -> cause (recorded in the manifest).
    failed: dict[int, str] = field(default_factory=dict)
    #: With reuse: the source folder, its config hash and code versions (for the manifest).
    reuse: dict[str, Any] | None = None
    #: Shards found changed on disk, moved into :data:`CHANGED_DIR` (their new paths).
    set_aside: list[Path] = field(default_factory=list)


#: Sub-folder of a motion folder keeping the shards found changed on disk (whole and of the
#: run's config, but not the files the manifest recorded): moved there before they are
#: labelled again, so that nothing written is lost and no later run adopts them. Not a
#: ``part-*`` name of the motion folder: validation and training never read it.
CHANGED_DIR = "_changed"


def _set_aside(path: Path, sha256: str) -> Path:
    """Move a changed shard into ``<motion_dir>/_changed/<stem>.<sha256[:12]>.parquet``
    (durably: both folders fsynced); returns its new path."""
    target_dir = path.parent / CHANGED_DIR
    shards.make_dirs_durable(target_dir)
    target = target_dir / f"{path.stem}.{sha256[:12]}{path.suffix}"
    os.replace(path, target)
    for folder in (target_dir, path.parent):
        shards.fsync_dir(folder)
    return target


#: File in a motion folder that its writing driver holds locked (``flock``), never removed.
LOCK_NAME = ".capgen.lock"
#: Seconds a failed run waits for its cancelled shard tasks to end before it unlocks.
CANCEL_WAIT_S = 30.0
#: ``(st_dev, st_ino)`` of the lock files this process holds (a second take is a bug).
_HELD_LOCKS: set[tuple[int, int]] = set()
#: ``flock`` errors of file systems without it (Lustre without ``-o flock``, NFS ``nolock``).
_NO_FLOCK = frozenset({errno.ENOSYS, errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL})


@contextmanager
def folder_locks(out_dir: Path | str, motions: Sequence[str]) -> Iterator[None]:
    """Hold an exclusive lock on each ``out_dir/<motion>/`` for the block.

    Two drivers on one folder would delete each other's temporary files (a resume cleans
    them at start), label every shard twice and overwrite each other's manifests; the second
    one (or a ``cap-validate repair=true`` while a generation runs) is refused instead, naming
    the holder. The lock is the folder's :data:`LOCK_NAME` file under ``flock``, released
    when the driver's process ends however it ends, so a killed driver never leaves a stale
    lock. On a cluster file system ``flock`` is only as good as the file system's support;
    one without it (ENOSYS, ENOLCK, EOPNOTSUPP, EINVAL) gets a warning and the generation
    goes on unlocked.

    Raises:
        GenerationError: Another process holds a folder's lock, or this one already does (a
            caller that holds them passes ``lock=False`` to :func:`generate`).
    """
    with ExitStack() as stack:
        for motion in motions:
            folder = Path(out_dir) / motion
            shards.make_dirs_durable(folder)
            fd = os.open(folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
            stack.callback(os.close, fd)  # closing releases the lock
            info = os.fstat(fd)
            key = (info.st_dev, info.st_ino)
            if key in _HELD_LOCKS:
                raise GenerationError(
                    f"out: {folder} is already locked by this process; a caller holding "
                    "folder_locks passes lock=False to generate"
                )
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 256, 0).decode(errors="replace").strip() or "unknown"
                raise GenerationError(
                    f"out: {folder} is being written by another generation ({holder}); wait "
                    "for it to end, or choose another out"
                ) from None
            except OSError as error:
                if error.errno not in _NO_FLOCK:
                    raise
                warnings.warn(
                    f"{folder / LOCK_NAME}: this file system cannot flock ({error.strerror}); "
                    "generating unlocked: run one driver at a time on this folder",
                    RuntimeWarning,
                    stacklevel=3,
                )
                continue
            _HELD_LOCKS.add(key)
            stack.callback(_HELD_LOCKS.discard, key)
            since = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
            os.ftruncate(fd, 0)
            os.pwrite(
                fd, f"pid {os.getpid()} on {socket.gethostname()} since {since}\n".encode(), 0
            )
        yield


def generate(
    settings: Sequence[GenerationSettings],
    out_dir: Path | str,
    *,
    sampler: Sampler | None = None,
    featuriser: Featuriser | None = None,
    max_in_flight: int | None = None,
    progress: bool = True,
    manifest_extra: Mapping[str, Any] | None = None,
    manifest_every_s: float = 10.0,
    lock: bool = True,
    reuse: Path | str | None = None,
) -> GenerationSummary:
    """Generate (or finish) the datasets ``out_dir/<motion>/`` of ``settings`` on Ray.

    Ray must be initialised (local or cluster); with several nodes ``out_dir`` must be on a
    filesystem that every node sees at the same path.

    Args:
        settings: One entry per motion (distinct motions).
        out_dir: Dataset folder.
        sampler: Defaults to :func:`default_sampler`.
        featuriser: Defaults to :func:`default_featuriser`.
        max_in_flight: Tasks submitted at once; default twice the cluster's CPUs.
        progress: Show a progress bar (samples, rate, ETA) on stderr.
        manifest_extra: JSON-ready entries added to every manifest (e.g. the CLI config).
        manifest_every_s: While shards finish, a motion's manifest is rewritten at most this
            often (the first finished shard always writes it), so that a running or killed
            generation's manifest lists what is done; 0 rewrites it after every shard.
        lock: Hold :func:`folder_locks` on the motion folders for the run; ``False`` when
            the caller already holds them.
        reuse: A dataset folder of the same settings but a smaller iteration budget
            (:mod:`capgen.reuse`): each shard copies the labels of the same shard there that
            this budget reproduces and labels the others; a source shard that is missing or
            fails its checks is labelled in full. The result is the dataset this run would
            label without it.

    Raises:
        GenerationError: ``out_dir/<motion>`` holds a dataset of another config, or another
            process is writing it.
        ReuseError: ``reuse`` holds a dataset whose labels this run cannot reuse: other
            settings than a larger budget (named), or ``early_exit=False``.
        GenerationError: also when ``reuse`` is this run's own folder, has no readable
            manifest, or was sampled or featurised otherwise (:func:`check_reuse_sources`).
        ShardsFailedError: Some shards failed (named with their causes, also in the
            manifests); the shards started were finished and are kept (after
            :data:`FAILED_SHARDS_LIMIT` failures no more are started).
    """
    if not ray.is_initialized():
        raise GenerationError("generate: Ray is not initialised; call ray.init(...) first")
    motions = [s.motion for s in settings]
    if len(set(motions)) != len(motions):
        raise GenerationError(f"settings: each motion at most once, got {motions}")
    if max_in_flight is not None and max_in_flight < 1:
        raise GenerationError(
            f"max_in_flight: {max_in_flight} is not >= 1; e.g. max_in_flight=4, or null for "
            "twice the cluster's CPUs"
        )
    sampler = sampler or default_sampler()
    featuriser = featuriser or default_featuriser()
    # every source is checked (read only) before any folder is locked or written
    sources = check_reuse_sources(settings, out_dir, reuse, sampler, featuriser)
    with folder_locks(out_dir, motions) if lock else ExitStack():
        return _generate(
            settings,
            Path(out_dir),
            sampler,
            featuriser,
            max_in_flight,
            progress,
            dict(manifest_extra or {}),
            manifest_every_s,
            sources,
        )


def _generate(
    settings: Sequence[GenerationSettings],
    out: Path,
    sampler: Sampler,
    featuriser: Featuriser,
    max_in_flight: int | None,
    progress: bool,
    extra: dict[str, Any],
    manifest_every_s: float,
    sources: Mapping[str, tuple[Path, Mapping[str, Any]]],
) -> GenerationSummary:
    """:func:`generate` once its arguments are checked and its folders locked."""
    t0 = time.perf_counter()
    code = code_version()
    plans = [
        _prepare(s, out, sampler, featuriser, code, extra, sources.get(s.motion)) for s in settings
    ]

    def write_manifest(plan: _MotionPlan) -> None:
        """Rewrite a motion's manifest while the run goes on or fails: a progress record
        only (the shards are the data, and the end of a run writes it again), so a failed
        write warns and never stops the run or hides the error that ended it."""
        path = plan.motion_dir / shards.MANIFEST_NAME
        try:
            shards.write_json_atomic(_manifest(plan, code, extra, complete=True), path)
        except Exception as e:  # a progress record must not end the run
            warnings.warn(
                f"{path}: progress not recorded ({type(e).__name__}: {e})",
                RuntimeWarning,
                stacklevel=2,
            )

    try:
        computed = _run(
            plans, sampler, featuriser, max_in_flight, progress, write_manifest, manifest_every_s
        )
    except BaseException:
        # an interrupted or failed run leaves manifests that list every shard it finished
        for plan in plans:
            write_manifest(plan)
        raise
    summaries = tuple(_finish(plan, code, extra) for plan in plans)
    return GenerationSummary(summaries, code, time.perf_counter() - t0, computed)


def _prepare(
    settings: GenerationSettings,
    out: Path,
    sampler: Sampler,
    featuriser: Featuriser,
    code: str,
    extra: Mapping[str, Any],
    reuse: tuple[Path, Mapping[str, Any]] | None = None,
) -> _MotionPlan:
    """Plan a motion: clean stale temporaries, check the folder's config, keep valid shards;
    with ``reuse`` (a checked source folder and its manifest, :func:`_reuse_source`), find
    its valid shards for the missing ones."""
    motion_dir = out / settings.motion
    shards.make_dirs_durable(motion_dir)
    removed = shards.remove_stale_temporaries(motion_dir)
    specs = plan_shards(settings, sampler, featuriser, code)
    digest = specs[0].config_hash
    previous = _previous_manifest(motion_dir, digest, asdict(settings))
    names = tuple(featuriser.feature_names(settings.motion))
    columns = shards.schema_to_json(shards.shard_schema(settings.motion, names))
    plan = _MotionPlan(settings, motion_dir, digest, columns, specs, previous, removed)
    for spec in specs:
        path = motion_dir / spec.file_name
        if shards.check_shard(path, columns, spec.ids, digest) is None:
            old = previous.get(spec.index, {})
            record = _record_of(path, spec.index, old.get("node_id"), None, old.get("cpu_model"))
            if old.get("sha256") not in (None, record.sha256):
                # whole and of this config, but not the file the manifest recorded (changed
                # on disk since): set aside and relabelled, not adopted under a new hash (an
                # interrupted rerun would adopt it: this manifest forgets the old hash)
                plan.set_aside.append(_set_aside(path, record.sha256))
                continue
            plan.records[spec.index] = record
            plan.skipped.append(spec.index)
    if reuse is not None:
        _plan_reuse(plan, *reuse)
    elif isinstance(previous_reuse := _previous_reuse(motion_dir), Mapping):
        plan.reuse = dict(previous_reuse)  # resumed without reuse: the kept shards' source
    # complete already when every shard is there: a later motion of the same run that fails
    # must not leave this one flagged unfinished
    shards.write_json_atomic(
        _manifest(plan, code, extra, complete=True), motion_dir / shards.MANIFEST_NAME
    )
    return plan


def check_reuse_sources(
    settings: Sequence[GenerationSettings],
    out_dir: Path | str,
    reuse: Path | str | None,
    sampler: Sampler | None = None,
    featuriser: Featuriser | None = None,
) -> dict[str, tuple[Path, Mapping[str, Any]]]:
    """Check, reading only, the source motion folder of every motion of a run with
    ``reuse`` (see :func:`generate`); returns each motion's folder and manifest (none without
    ``reuse``). A caller that locks the output folders itself calls this first."""
    if reuse is None:
        return {}
    sampler = sampler or default_sampler()
    featuriser = featuriser or default_featuriser()
    return {
        s.motion: _reuse_source(s, Path(out_dir), Path(reuse), sampler, featuriser)
        for s in settings
    }


def _reuse_source(
    settings: GenerationSettings,
    out: Path,
    reuse: Path,
    sampler: Sampler,
    featuriser: Featuriser,
) -> tuple[Path, Mapping[str, Any]]:
    """The source motion folder of a reusing run and its manifest, once checked: another
    folder than the run's, of the same sampler and featuriser (its config hash recomputed
    with this run's), with settings that differ at most by a larger budget
    (:func:`capgen.reuse.check_reusable`)."""
    source_dir = reuse / settings.motion
    if source_dir.resolve() == (out / settings.motion).resolve():
        raise GenerationError(
            f"reuse: {source_dir} is this run's own folder; give the folder of the dataset to "
            "reuse and a new out"
        )
    try:
        manifest = shards.read_manifest(source_dir)
    except shards.ShardError as e:
        raise GenerationError(f"reuse: {e}") from None
    check_reusable(manifest, asdict(settings), str(source_dir))
    if _config_hash_of(manifest["settings"], sampler, featuriser) != manifest.get("config_hash"):
        raise GenerationError(
            f"reuse: {source_dir} was sampled or featurised otherwise than this run samples "
            f"(sampler {sampler.name}, features {featuriser.name} "
            f"{featuriser.schema_version}): generate without reuse"
        )
    return source_dir, manifest


def _plan_reuse(plan: _MotionPlan, source_dir: Path, manifest: Mapping[str, Any]) -> None:
    """Record, for each shard still to label, the source shard whose labels it may reuse:
    one of the source's config with the shard's ids whose SHA-256 is the source manifest's."""
    entries = {int(e["index"]): e for e in manifest["shards"] if e.get("sha256")}
    for i, spec in enumerate(plan.specs):
        entry = entries.get(spec.index)
        if spec.index in plan.records or entry is None:
            continue
        path = (source_dir / str(entry["file"])).resolve()
        problem = shards.check_shard(path, plan.columns, spec.ids, str(manifest["config_hash"]))
        if problem is None and shards.file_sha256(path) == entry["sha256"]:
            plan.specs[i] = replace(spec, source=str(path))
    plan.reuse = {
        "source": str(source_dir.resolve()),
        "config_hash": manifest["config_hash"],
        "code_versions": manifest.get("code_versions", []),
    }


def _previous_reuse(motion_dir: Path) -> object:
    """The ``reuse`` entry of a motion folder's manifest, if it has one."""
    try:
        return shards.read_manifest(motion_dir).get("reuse")
    except shards.ShardError:
        return None


def _previous_manifest(
    motion_dir: Path, digest: str, settings: Mapping[str, Any]
) -> dict[int, Mapping[str, Any]]:
    """Shard entries of an existing manifest of the same config; a different config is an
    error (a folder holds one dataset) that names the settings that differ."""
    if not (motion_dir / shards.MANIFEST_NAME).is_file():
        _refuse_foreign_shards(motion_dir, digest)
        return {}
    try:
        manifest = shards.read_manifest(motion_dir)
    except shards.ShardError:
        # unreadable: its shards are re-checked one by one, but not overwritten when they are
        # another config's
        _refuse_foreign_shards(motion_dir, digest)
        return {}
    _refuse_foreign_manifest(motion_dir, manifest, digest, settings)
    return {int(e["index"]): e for e in manifest["shards"]}


#: How many differing settings a refusal names (the rest are counted).
_DIFFERENCES_NAMED = 6


def _refuse_foreign_manifest(
    motion_dir: Path, manifest: Mapping[str, Any], digest: str, settings: Mapping[str, Any]
) -> None:
    """Raise :class:`GenerationError` when ``manifest`` is of another config than ``digest``,
    naming each setting (dotted, as a ``cap-generate`` override) whose value differs."""
    if manifest.get("config_hash") == digest:
        return
    stored = manifest.get("settings")
    as_stored = json.loads(json.dumps(settings))  # tuples as lists, as the manifest has them
    differences = settings_differences(stored, as_stored) if isinstance(stored, Mapping) else []
    named = [
        f"{'.'.join(path)}={json.dumps(old)} there, {json.dumps(new)} in this run"
        for path, old, new in differences[:_DIFFERENCES_NAMED]
    ]
    if len(differences) > _DIFFERENCES_NAMED:
        named.append(f"and {len(differences) - _DIFFERENCES_NAMED} more")
    if not isinstance(stored, Mapping):
        why = "its manifest records no settings"
    elif named:
        why = "; ".join(named)
    else:
        why = "the same settings, another sampler, feature layout or shard schema version"
    raise GenerationError(
        f"{motion_dir} holds a dataset of another config ({why}; config "
        f"{str(manifest.get('config_hash'))[:12]}, this run's {digest[:12]}): resume it with "
        "the settings of its _manifest.json (generate_config) and this code, choose another "
        "'out', or delete that folder"
    )


def check_output_folders(
    settings: Sequence[GenerationSettings],
    out_dir: Path | str,
    sampler: Sampler | None = None,
    featuriser: Featuriser | None = None,
) -> None:
    """Refuse, reading only, a run whose ``out_dir/<motion>`` holds a manifest of another
    config (:class:`GenerationError` naming the settings that differ). :func:`generate` checks
    the same under its lock; a driver calls this first so that a refusal starts no Ray
    instance and opens no MLflow run."""
    sampler = sampler or default_sampler()
    featuriser = featuriser or default_featuriser()
    for folder in (Path(out_dir), *(Path(out_dir) / s.motion for s in settings)):
        existing = next((p for p in (folder, *folder.parents) if p.exists()), None)
        if existing is not None and not existing.is_dir():
            raise GenerationError(
                f"out: {existing} is a file, not a folder, so {folder} cannot be made; "
                "choose another out (a folder, created if missing)"
            )
    for s in settings:
        motion_dir = Path(out_dir) / s.motion
        if not (motion_dir / shards.MANIFEST_NAME).is_file():
            continue
        try:
            manifest = shards.read_manifest(motion_dir)
        except shards.ShardError:
            continue  # generate() re-checks its shards one by one
        _refuse_foreign_manifest(
            motion_dir, manifest, config_hash(s, sampler, featuriser), asdict(s)
        )


def _refuse_foreign_shards(motion_dir: Path, digest: str) -> None:
    """Without a readable manifest, the shards' own metadata says whose they are: one of
    another config (a readable file whose config hash differs) would be overwritten, so it
    is an error, as a manifest of another config is."""
    for path in sorted(motion_dir.glob("part-*.parquet")):
        try:
            metadata = pq.read_schema(path).metadata or {}
        except (OSError, pa.ArrowException):
            continue  # unreadable: a broken shard of any config, relabelled
        theirs = metadata.get(shards.META_CONFIG_HASH.encode(), b"").decode()
        if theirs and theirs != digest:
            raise GenerationError(
                f"{motion_dir} has no readable manifest and its {path.name} is of config "
                f"{theirs}, this run's config is {digest}: choose another 'out' or delete "
                "that folder"
            )


def _run(
    plans: Sequence[_MotionPlan],
    sampler: Sampler,
    featuriser: Featuriser,
    max_in_flight: int | None,
    progress: bool,
    write_manifest: Callable[[_MotionPlan], None],
    manifest_every_s: float,
) -> int:
    """Submit the missing shards, at most ``max_in_flight`` at once; returns samples computed.

    A motion's manifest is rewritten with ``write_manifest`` when one of its shards finishes
    and its last rewrite is at least ``manifest_every_s`` old. A shard that fails is
    collected and the others go on (new submissions stop at :data:`FAILED_SHARDS_LIMIT`
    failures); :class:`ShardsFailedError` names them at the end.
    """
    todo = deque(
        (plan, spec) for plan in plans for spec in plan.specs if spec.index not in plan.records
    )
    limit = max_in_flight or 2 * max(1, int(ray.cluster_resources().get("CPU", 1)))
    total = sum(s.rows for p in plans for s in p.specs)
    done_rows = sum(r.rows for p in plans for r in p.records.values())
    settings_refs = {id(p): ray.put(p.settings) for p in plans}
    # put once: a sampler may carry a model's weights (captrain.focus), hundreds of KB
    sampler_ref = ray.put(sampler)
    in_flight: dict[ray.ObjectRef, tuple[_MotionPlan, ShardSpec]] = {}
    computed = 0
    failed: list[_FailedShard] = []
    never_started = 0
    written_at: dict[int, float] = {}
    bar = tqdm(
        total=total,
        initial=done_rows,
        unit="sample",
        disable=not progress,
        file=sys.stderr,
        smoothing=0.05,
        desc="labelling",
    )
    try:
        while todo or in_flight:
            while todo and len(in_flight) < limit:
                plan, spec = todo.popleft()
                ref = _shard_task.options(runtime_env={"env_vars": WORKER_ENV}).remote(
                    spec,
                    str(plan.motion_dir),
                    settings_refs[id(plan)],
                    sampler_ref,
                    featuriser,
                )
                in_flight[ref] = (plan, spec)
            ready, _ = ray.wait(list(in_flight), num_returns=1)
            for ref in ready:
                plan, spec = in_flight.pop(ref)
                try:
                    record: ShardRecord = ray.get(ref)
                except ray.exceptions.RayError as e:
                    # one shard's failure (an exception in the sampler, featuriser or writer,
                    # or a worker that died more than MAX_RETRIES times) must not throw away
                    # the shards still running nor stop the others: finish them, then report
                    failure = _FailedShard(plan.motion_dir, spec, _cause(e))
                    failed.append(failure)
                    plan.failed[spec.index] = failure.cause
                    tqdm.write(f"shard failed: {failure}", file=sys.stderr)
                    if len(failed) >= FAILED_SHARDS_LIMIT and todo:
                        never_started = len(todo)
                        todo.clear()
                    write_manifest(plan)
                    written_at[id(plan)] = time.monotonic()
                    continue
                plan.records[spec.index] = record
                computed += record.rows
                bar.update(record.rows)
                bar.set_postfix_str(_postfix(plans), refresh=False)
                now = time.monotonic()
                if now - written_at.get(id(plan), -np.inf) >= manifest_every_s:
                    write_manifest(plan)
                    written_at[id(plan)] = now
    except BaseException as e:
        if failed and hasattr(e, "add_note"):  # Python >= 3.11; a Ctrl-C or another error
            # must not hide the shards that failed before it
            e.add_note(_failure_report(failed, done_rows + computed, total, never_started))
        raise
    finally:
        bar.close()
        for ref in in_flight:
            ray.cancel(ref)  # a running task gets a KeyboardInterrupt
        if in_flight:
            # let the cancelled tasks end before the caller releases the folder's lock (a
            # reused Ray outlives this driver); their shards, if any, are atomic and valid
            with contextlib.suppress(Exception):
                ray.wait(list(in_flight), num_returns=len(in_flight), timeout=CANCEL_WAIT_S)
    if failed:
        raise ShardsFailedError(
            _failure_report(failed, done_rows + computed, total, never_started),
            tuple((f.motion_dir / f.spec.file_name, f.cause) for f in failed),
        )
    return computed


@dataclass(frozen=True)
class _FailedShard:
    """A shard task that failed: where it belonged, which shard, and why."""

    motion_dir: Path
    spec: ShardSpec
    cause: str

    def __str__(self) -> str:
        return f"{self.motion_dir.name}/{self.spec.file_name}: {self.cause}"


def _cause(error: BaseException) -> str:
    """``Type: message`` of what failed in a task (the task's own exception, not Ray's
    wrapper with its traceback; a Ray error without one, e.g. a worker that kept dying,
    is itself the cause)."""
    cause = getattr(error, "cause", None)
    inner = cause if isinstance(cause, BaseException) else error
    first_line = (str(inner).strip().splitlines() or [""])[0]
    return f"{type(inner).__name__}: {first_line}"


#: Failed shards a report lists one by one (a cluster may have many in flight).
_LISTED_FAILURES = 10


def _failure_report(
    failed: Sequence[_FailedShard], done: int, total: int, never_started: int
) -> str:
    """What failed, what is kept and what to do (the message of :class:`ShardsFailedError`)."""
    lines = [f"  {f}" for f in failed[:_LISTED_FAILURES]]
    if len(failed) > _LISTED_FAILURES:
        lines.append(f"  ... and {len(failed) - _LISTED_FAILURES} more (in the manifests)")
    stopped = (
        f" ({never_started} more shards were not started: the run stops submitting at "
        f"{FAILED_SHARDS_LIMIT} failures)"
        if never_started
        else ""
    )
    return (
        f"{len(failed)} shard(s) failed{stopped}; {done} of {total} samples are written and "
        "kept:\n" + "\n".join(lines) + "\nA rerun with the same config labels only the missing "
        "shards; an error of the sampler or featuriser comes back with the same seed, so fix "
        "it first."
    )


class ShardsFailedError(GenerationError):
    """Some shards failed; the run finished the shards it had started and kept every shard
    written (with :data:`FAILED_SHARDS_LIMIT` failures it started no more).

    Attributes:
        shards: ``(motion folder / file, cause)`` of each failed shard.
    """

    def __init__(self, message: str, shards: tuple[tuple[Path, str], ...]) -> None:
        super().__init__(message, shards)  # both in args: the error pickles (Ray, workers)
        self.shards = shards

    def __str__(self) -> str:
        return str(self.args[0])


def _postfix(plans: Sequence[_MotionPlan]) -> str:
    captured = sum(r.captured for p in plans for r in p.records.values())
    labelled = captured + sum(r.not_captured for p in plans for r in p.records.values())
    return f"captured {captured / labelled:.0%}" if labelled else ""


def _finish(plan: _MotionPlan, code: str, extra: Mapping[str, Any]) -> MotionSummary:
    manifest = _manifest(plan, code, extra, complete=True)
    mismatches = manifest.get("reuse", {}).get("rows", {}).get("mismatches", 0)
    if mismatches:
        warnings.warn(
            f"{plan.motion_dir}: {mismatches} reused label(s) disagreed with this labeler when "
            "labelled again, so the rest of their shards' stored labels were labelled again "
            "too; the source was labelled by other labeler code (its manifest's "
            "code_versions): generate without reuse",
            RuntimeWarning,
            stacklevel=2,
        )
    path = plan.motion_dir / shards.MANIFEST_NAME
    shards.write_json_atomic(manifest, path)
    totals = manifest["totals"]
    return MotionSummary(
        motion=plan.settings.motion,
        motion_dir=plan.motion_dir,
        config_hash=plan.config_hash,
        manifest=path,
        computed=tuple(sorted(set(plan.records) - set(plan.skipped))),
        skipped=tuple(plan.skipped),
        removed_temporaries=tuple(plan.removed),
        rows=totals["rows"],
        captured=totals["captured"],
        not_captured=totals["not_captured"],
        unlabelled=totals["unlabelled"],
        set_aside=tuple(plan.set_aside),
    )


def _manifest(
    plan: _MotionPlan, code: str, extra: Mapping[str, Any], complete: bool
) -> dict[str, Any]:
    """The JSON manifest of a motion folder (every planned shard; ``sha256`` null while
    a shard is missing)."""
    s = plan.settings
    entries = []
    for spec in plan.specs:
        record = plan.records.get(spec.index)
        entry: dict[str, Any] = {
            "index": spec.index,
            "file": spec.file_name,
            "rows": spec.rows,
            "seed": {
                "entropy": spec.seed_sequence.entropy,
                "spawn_key": list(spec.seed_sequence.spawn_key),
            },
            "sha256": None,
        }
        if record is not None:
            entry.update(asdict(record))
        elif spec.index in plan.failed:
            entry["failed"] = plan.failed[spec.index]  # in the last run; a rerun redoes it
        entries.append(entry)
    done = list(plan.records.values())
    captured = sum(r.captured for r in done)
    not_captured = sum(r.not_captured for r in done)
    first = plan.specs[0]
    return {
        "format": "capgen-shards",
        "schema_version": shards.SHARD_SCHEMA_VERSION,
        "feature_schema_version": first.feature_schema_version,
        "motion": s.motion,
        "seed": s.seed,
        "samples": s.samples,
        "shard_size": s.shard_size,
        "robot": s.robot.name,
        "config_hash": plan.config_hash,
        "code_version": code,
        # every code version that labelled a shard (more than one: resumed by other code)
        "code_versions": sorted({r.code_version for r in done if r.code_version is not None}),
        "settings": asdict(s),
        "columns": plan.columns,
        "complete": complete and len(done) == len(plan.specs),
        "shards": entries,
        "totals": {
            "shards": len(plan.specs),
            "shards_done": len(done),
            "rows": sum(r.rows for r in done),
            "captured": captured,
            "not_captured": not_captured,
            "unlabelled": sum(r.unlabelled for r in done),
            "captured_fraction": captured / (captured + not_captured)
            if captured + not_captured
            else None,
        },
        **({} if plan.reuse is None else {"reuse": _reuse_entry(plan, done)}),
        **extra,
    }


def _reuse_entry(plan: _MotionPlan, done: Sequence[ShardRecord]) -> dict[str, Any]:
    """The manifest's ``reuse``: the source, and the rows of the done shards by what was
    done (a shard without reuse counts: labelled in full)."""
    totals = dict.fromkeys(REUSE_COUNTS, 0)
    full = 0
    for record in done:
        if record.reuse is None:
            full += record.rows
        else:
            for key in totals:
                totals[key] += record.reuse.get(key, 0)
    assert plan.reuse is not None
    return {**plan.reuse, "rows": totals, "rows_labelled_in_full": full}


__all__ = [
    "FAILED_SHARDS_LIMIT",
    "MAX_RETRIES",
    "META_REUSE",
    "WORKER_ENV",
    "Featuriser",
    "GenerationError",
    "GenerationSettings",
    "GenerationSummary",
    "MotionSummary",
    "Sampler",
    "ShardRecord",
    "ShardSpec",
    "ShardsFailedError",
    "check_output_folders",
    "check_reuse_sources",
    "code_version",
    "config_hash",
    "default_featuriser",
    "default_sampler",
    "generate",
    "label_shard",
    "plan_shards",
    "run_shard",
    "worker_labeler",
]
