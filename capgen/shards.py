"""Parquet shards of labelled capture problems: schema, atomic writes, manifest, validation.

A dataset is one folder per motion::

    DIR/<motion>/part-00000.parquet ... part-<n-1>.parquet
    DIR/<motion>/_manifest.json

Each shard holds the feature columns (:mod:`capgen.features`), the raw problem fields with
their frame and unit in the name (``com_position_in_world_z_m``), the label
(``captured`` is null when a problem could not be evaluated, ``reason``, ``touchdown_s``,
``solve_ms``) and ``sample_id = <motion>-<seed>-<shard:05d>-<row:04d>``. Its file metadata
carries the schema versions, the config hash, the code version and the robot.

Parquet has no transactions: a shard is written to ``.tmp-part-*-<uuid>.parquet`` in the same
folder, fsynced, renamed over its final name and the folder fsynced, so a reader sees a whole
shard or none (``pyarrow.dataset`` skips names starting with ``.`` and ``_``). A dataset's
schema is read from its first file only and ``exclude_invalid_files`` silently drops a
truncated one, so :func:`validate_dataset` opens every shard itself.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import uuid
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from capgen.capture.labeler import CaptureResult
from capgen.capture.problem import MOTIONS, CaptureMotion, CaptureProblem
from capgen.cli_text import override_value, shell_command
from capgen.errors import CapgenError
from capgen.robot import load_robot_config

#: Version of the shard layout (columns other than the features, metadata keys, manifest).
SHARD_SCHEMA_VERSION = "1"
MANIFEST_NAME = "_manifest.json"
TMP_PREFIX = ".tmp-"

#: File metadata keys of every shard.
META_SCHEMA_VERSION = "capgen.schema_version"
META_FEATURE_SCHEMA_VERSION = "capgen.feature_schema_version"
META_CONFIG_HASH = "capgen.config_hash"
META_CODE_VERSION = "capgen.code_version"
META_ROBOT = "capgen.robot"
META_MOTION = "capgen.motion"
META_SHARD = "capgen.shard"

_XYZ = ("x", "y", "z")
_POSE = (("x", "m"), ("y", "m"), ("z", "m"), ("roll", "rad"), ("pitch", "rad"), ("yaw", "rad"))


class ShardError(CapgenError):
    """A shard or manifest cannot be built or read as asked."""


#: How a :class:`Problem` reason for a manifest of an unfinished generation begins (a caller
#: that can use finished shards, e.g. ``cap-train allow_incomplete_data``, tells it apart).
INCOMPLETE_REASON = "incomplete: generation not finished"


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a dataset: the file and what is wrong with it.

    ``repairable`` is false where ``cap-validate repair=true`` cannot regenerate it (a
    motion folder without a manifest: the reason says which command can).
    """

    file: Path
    reason: str
    repairable: bool = True

    def __str__(self) -> str:
        return f"{self.file}: {self.reason}"


@dataclass(frozen=True)
class ShardFile:
    """A shard as written: final path, row count and content hash."""

    path: Path
    rows: int
    sha256: str


def shard_name(index: int) -> str:
    """File name of shard ``index``."""
    return f"part-{index:05d}.parquet"


def sample_ids(motion: str, seed: int, shard: int, rows: int) -> list[str]:
    """The ``sample_id`` of every row of a shard (unique across shards, seeds and motions)."""
    return [f"{motion}-{seed}-{shard:05d}-{i:04d}" for i in range(rows)]


def _pose_columns(name: str) -> list[str]:
    return [f"{name}_in_world_{axis}_{unit}" for axis, unit in _POSE]


def raw_column_names(motion: str) -> list[str]:
    """Columns of the raw problem fields (world frame, units in the names)."""
    names = ["stance_foot", *_pose_columns("stance_foot_pose")]
    names += [f"com_position_in_world_{a}_m" for a in _XYZ]
    names += [f"linear_momentum_in_world_{a}_kgmps" for a in _XYZ]
    names += [f"angular_momentum_about_com_in_world_{a}_kgm2ps" for a in _XYZ]
    if CaptureMotion(motion).is_one_step:
        names += _pose_columns("capture_pose")
    return names


_LABEL_FIELDS = (
    pa.field("sample_id", pa.string(), nullable=False),
    pa.field("motion", pa.string(), nullable=False),
)
_RESULT_FIELDS = (
    pa.field("captured", pa.bool_()),  # null: not evaluated (see reason)
    pa.field("reason", pa.string(), nullable=False),
    pa.field("touchdown_s", pa.float64()),  # null unless a one-step capture succeeded
    pa.field("solve_ms", pa.float64(), nullable=False),
)


def shard_schema(motion: str, feature_names: Sequence[str]) -> pa.Schema:
    """Arrow schema of a shard of ``motion`` (without file metadata)."""
    raw = raw_column_names(motion)
    fixed = [f.name for f in (*_LABEL_FIELDS, *_RESULT_FIELDS)]
    clash = sorted(set(feature_names) & set(raw + fixed))
    if clash or len(set(feature_names)) != len(feature_names):
        raise ShardError(f"feature names must be unique and differ from {raw + fixed}: {clash}")
    fields = [*_LABEL_FIELDS]
    fields += [pa.field(name, pa.float64(), nullable=False) for name in feature_names]
    fields.append(pa.field("stance_foot", pa.string(), nullable=False))
    fields += [pa.field(name, pa.float64(), nullable=False) for name in raw[1:]]
    fields += _RESULT_FIELDS
    return pa.schema(fields)


def build_shard_table(
    schema: pa.Schema,
    feature_names: Sequence[str],
    ids: Sequence[str],
    problems: Sequence[CaptureProblem],
    features: np.ndarray,
    results: Sequence[CaptureResult],
    metadata: Mapping[str, str],
) -> pa.Table:
    """One shard: a row per problem, its features (n, d) named ``feature_names`` and its
    label, in ``schema`` with file ``metadata``."""
    n = len(problems)
    if not (len(ids) == len(results) == n and features.shape[0] == n):
        raise ShardError(
            f"rows disagree: {len(ids)} ids, {n} problems, {features.shape[0]} feature rows, "
            f"{len(results)} results"
        )
    columns: dict[str, Any] = {"sample_id": list(ids), "motion": [p.motion.value for p in problems]}
    if features.shape[1] != len(feature_names):
        raise ShardError(f"{features.shape[1]} feature columns, {len(feature_names)} names")
    for j, name in enumerate(feature_names):
        columns[name] = features[:, j]
    columns["stance_foot"] = [p.stance_foot for p in problems]
    raw = np.array([raw_values(p) for p in problems], dtype=float).reshape(n, -1)
    for j, name in enumerate(raw_column_names(problems[0].motion.value)[1:] if n else []):
        columns[name] = raw[:, j]
    columns["captured"] = [r.captured for r in results]
    columns["reason"] = [r.reason for r in results]
    columns["touchdown_s"] = [r.touchdown_s for r in results]
    columns["solve_ms"] = [float(r.solve_ms) for r in results]
    missing = [f.name for f in schema if f.name not in columns]
    if missing:
        raise ShardError(f"columns without values: {missing}")
    table = pa.table({f.name: columns[f.name] for f in schema}, schema=schema)
    return table.replace_schema_metadata({k: str(v) for k, v in metadata.items()})


def raw_values(problem: CaptureProblem) -> list[float]:
    """A problem's raw fields in the order of :func:`raw_column_names` (after ``stance_foot``)."""
    values = [
        *problem.stance_foot_pose,
        *problem.com_position,
        *problem.linear_momentum,
        *problem.angular_momentum,
    ]
    if problem.capture_pose is not None:
        values += list(problem.capture_pose)
    return values


def problems_from_table(table: pa.Table) -> list[CaptureProblem]:
    """The capture problems of a shard's rows, rebuilt from its raw problem columns (the
    inverse of :func:`build_shard_table`'s raw fields): to relabel stored samples with
    another labeler version and compare, sample by sample."""
    if table.num_rows == 0:
        return []
    motions = table.column("motion").to_pylist()
    if len(set(motions)) != 1:
        raise ShardError(f"a table of one motion is needed, got {sorted(set(motions))}")
    motion = CaptureMotion(motions[0])
    names = raw_column_names(motion.value)
    missing = [name for name in names if name not in table.column_names]
    if missing:
        raise ShardError(f"raw problem columns missing: {missing}")
    stance = table.column("stance_foot").to_pylist()
    raw = np.column_stack([table.column(name).to_numpy() for name in names[1:]])
    problems = []
    for foot, row in zip(stance, raw, strict=True):
        values = [float(x) for x in row]
        problems.append(
            CaptureProblem(
                motion=motion,
                stance_foot=foot,
                stance_foot_pose=tuple(values[0:6]),
                com_position=tuple(values[6:9]),
                linear_momentum=tuple(values[9:12]),
                angular_momentum=tuple(values[12:15]),
                capture_pose=tuple(values[15:21]) if motion.is_one_step else None,
            )
        )
    return problems


def write_shard_atomic(table: pa.Table, path: Path) -> ShardFile:
    """Write ``table`` to ``path`` so that ``path`` only ever holds a whole shard.

    Temporary ``.tmp-<stem>-<uuid>.parquet`` beside ``path``, fsynced, ``os.replace``-d over
    ``path``, then the folder fsynced. Re-running with the same table is harmless, so a task
    that Ray retries is idempotent.
    """
    make_dirs_durable(path.parent)
    tmp = path.with_name(f"{TMP_PREFIX}{path.stem}-{uuid.uuid4().hex}{path.suffix}")
    try:
        with tmp.open("wb") as stream:
            pq.write_table(table, stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    fsync_dir(path.parent)
    return ShardFile(path, table.num_rows, file_sha256(path))


def write_json_atomic(data: Mapping[str, Any], path: Path) -> None:
    """JSON file written like :func:`write_shard_atomic` (temporary name, fsync, rename)."""
    make_dirs_durable(path.parent)
    tmp = path.with_name(f"{TMP_PREFIX}{path.name}-{uuid.uuid4().hex}")
    try:
        with tmp.open("w") as stream:
            json.dump(data, stream, indent=1, sort_keys=True)
            stream.write("\n")
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    fsync_dir(path.parent)


def make_dirs_durable(folder: Path) -> None:
    """``folder.mkdir(parents=True, exist_ok=True)``, and each folder it creates is fsynced
    into its parent, so that a machine that goes down right after keeps the folder (and the
    shards fsynced into it) instead of an orphaned directory entry."""
    missing: list[Path] = []
    for candidate in (folder, *folder.parents):
        if candidate.is_dir():
            break
        missing.append(candidate)
    folder.mkdir(parents=True, exist_ok=True)
    for created in reversed(missing):
        fsync_dir(created.parent)


def fsync_dir(folder: Path) -> None:
    """Fsync a folder, so that the entries renamed into or out of it survive a crash."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def remove_stale_temporaries(folder: Path) -> list[Path]:
    """Delete the ``.tmp-*`` files and folders (e.g. a focus model copy being written,
    :func:`captrain.focus.save_focus_copy`) a killed writer left in ``folder``; returns
    them."""
    stale = sorted(folder.glob(f"{TMP_PREFIX}*")) if folder.is_dir() else []
    for path in stale:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    return stale


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_manifest(motion_dir: Path) -> dict[str, Any]:
    """The ``_manifest.json`` of a motion folder (:class:`ShardError` if missing or bad)."""
    path = Path(motion_dir) / MANIFEST_NAME
    try:
        with path.open() as stream:
            manifest = json.load(stream)
    except FileNotFoundError as e:
        raise ShardError(f"{path}: no manifest; is this a motion folder of a dataset?") from e
    except json.JSONDecodeError as e:
        raise ShardError(f"{path}: not valid JSON: {e}") from e
    except (NotADirectoryError, IsADirectoryError, PermissionError, UnicodeDecodeError) as e:
        raise ShardError(f"{path}: cannot be read ({type(e).__name__}: {e})") from e
    if not isinstance(manifest, dict) or "shards" not in manifest:
        raise ShardError(f"{path}: not a capgen manifest (no 'shards')")
    return manifest


def schema_to_json(schema: pa.Schema) -> list[dict[str, Any]]:
    """Columns of a schema as ``[{name, type, nullable}]`` (what the manifest records)."""
    return [{"name": f.name, "type": str(f.type), "nullable": f.nullable} for f in schema]


def check_shard(
    path: Path,
    columns: Sequence[Mapping[str, Any]],
    ids: Sequence[str],
    config_hash: str,
) -> str | None:
    """Why the shard at ``path`` is not the expected one, or ``None`` when it is.

    Checks: the file opens as Parquet, its columns equal ``columns`` (name, type,
    nullability, order), its metadata has the schema version and ``config_hash``, and its
    ``sample_id`` column is exactly ``ids`` (which also fixes the row count).
    """
    if not path.is_file():
        return "missing"
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as e:
        return f"unreadable: {e}"
    actual = schema_to_json(table.schema)
    expected = [dict(c) for c in columns]
    if actual != expected:
        diff = _schema_difference(actual, expected)
        return f"schema differs from the manifest: {diff}"
    meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
    if meta.get(META_SCHEMA_VERSION) != SHARD_SCHEMA_VERSION:
        return (
            f"schema version {meta.get(META_SCHEMA_VERSION)!r}, expected {SHARD_SCHEMA_VERSION!r}"
        )
    if meta.get(META_CONFIG_HASH) != config_hash:
        return f"config hash {meta.get(META_CONFIG_HASH)!r}, expected {config_hash!r}"
    if table.num_rows != len(ids):
        return f"{table.num_rows} rows, expected {len(ids)}"
    if table.column("sample_id").to_pylist() != list(ids):
        return "sample_id column is not the shard's ids"
    return None


def _schema_difference(actual: list[dict[str, Any]], expected: list[dict[str, Any]]) -> str:
    names_a = [c["name"] for c in actual]
    names_e = [c["name"] for c in expected]
    if names_a != names_e:
        extra = sorted(set(names_a) - set(names_e))
        missing = sorted(set(names_e) - set(names_a))
        return f"columns extra {extra}, missing {missing}" + (
            "" if extra or missing else " (order differs)"
        )
    bad = [f"{a['name']}: {a['type']}" for a, e in zip(actual, expected, strict=True) if a != e]
    return f"types or nullability differ: {bad}"


def finished_entries(manifest: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    """The shard entries of a manifest that a generation has finished: those with their
    ``sha256`` recorded (a running or stopped generation records ``null`` for the rest)."""
    return [e for e in manifest["shards"] if isinstance(e, Mapping) and e.get("sha256")]


def validate_motion_dir(motion_dir: Path, *, finished_only: bool = False) -> list[Problem]:
    """Every problem of one motion folder (see :func:`validate_dataset`); with
    ``finished_only``, of its finished shards only (:func:`finished_entries`)."""
    motion_dir = Path(motion_dir)
    try:
        manifest = read_manifest(motion_dir)
    except ShardError as e:
        # a repair regenerates by the manifest's config: without one it cannot
        return [
            Problem(
                motion_dir / MANIFEST_NAME,
                f"{e}; rerun the cap-generate command that made this folder (it rewrites "
                "the manifest and keeps the valid shards)",
                repairable=False,
            )
        ]
    problems: list[Problem] = []
    if finished_only:
        entries = finished_entries(manifest)
        if not entries:
            problems.append(
                Problem(
                    motion_dir / MANIFEST_NAME,
                    "no finished shard yet (none has its sha256 in the manifest); wait for "
                    "the generation to write some, or rerun its cap-generate command",
                )
            )
    else:
        entries = list(manifest["shards"])
    if not finished_only and not manifest.get("complete", False):
        totals = manifest.get("totals", {})
        failed = [e for e in manifest["shards"] if isinstance(e, Mapping) and e.get("failed")]
        failures = (
            f"; {len(failed)} shard(s) failed in the last run (first: {failed[0].get('file')}: "
            f"{failed[0]['failed']}), which a rerun repeats if the sampler or featuriser raised"
            if failed
            else ""
        )
        problems.append(
            Problem(
                motion_dir / MANIFEST_NAME,
                f"{INCOMPLETE_REASON} ({totals.get('shards_done', '?')} of "
                f"{len(manifest['shards'])} shards, {totals.get('rows', '?')} of "
                f"{manifest.get('samples', '?')} samples done){failures}; rerun the same "
                "cap-generate command to finish it",
            )
        )
    listed = {entry["file"] for entry in manifest["shards"]}
    for path in sorted(motion_dir.glob("part-*.parquet")):
        if path.name not in listed:
            problems.append(Problem(path, "not in the manifest"))
    for entry in entries:
        path = motion_dir / entry["file"]
        ids = sample_ids(manifest["motion"], manifest["seed"], entry["index"], entry["rows"])
        reason = check_shard(path, manifest["columns"], ids, manifest["config_hash"])
        if reason is None and entry.get("sha256") and file_sha256(path) != entry["sha256"]:
            reason = "sha256 differs from the manifest"
        if reason is not None:
            problems.append(Problem(path, reason))
    return problems


def motion_dirs(root: Path) -> list[Path]:
    """The motion folders of a dataset root (or ``[root]`` when it is one itself)."""
    root = Path(root)
    if (root / MANIFEST_NAME).is_file():
        return [root]
    return sorted(p for p in root.iterdir() if p.is_dir() and (p / MANIFEST_NAME).is_file())


def validate_dataset(root: Path, *, finished_only: bool = False) -> list[Problem]:
    """Check every shard of a dataset; an empty list means it is whole.

    ``root`` is a dataset folder (``DIR`` with ``DIR/<motion>/_manifest.json``) or one motion
    folder. Each shard must open, have the manifest's columns, config hash and schema
    version, hold exactly its ``sample_id``s (so its row count matches the manifest) and
    the manifest's SHA-256; no ``part-*`` file may be missing from or extra to the manifest,
    and no ``sample_id`` may appear twice, across motions included. A subfolder of a dataset
    folder with ``part-*`` files but no manifest is a problem too, and so is a missing motion
    of a dataset generated with ``motion=all`` (its manifests say so).

    With ``finished_only`` a generation that is still running (or was stopped) passes when
    every shard it has finished (:func:`finished_entries`) passes these checks: the
    ``incomplete`` flag and the shards not yet written are not problems, a finished shard
    that is missing or changed still is, and so is a folder with no finished shard.
    """
    root = Path(root)
    if not root.is_dir():
        return [Problem(root, "not a folder", repairable=False)]
    folders = motion_dirs(root)
    if not folders:
        return [Problem(root, f"no <motion>/{MANIFEST_NAME} below this folder", repairable=False)]
    problems = [
        p for folder in folders for p in validate_motion_dir(folder, finished_only=finished_only)
    ]
    problems += _duplicates(folders)
    if folders != [root]:  # a dataset folder: a motion folder without its manifest is bad too
        orphans = []
        for folder in sorted(p for p in root.iterdir() if p.is_dir() and p not in folders):
            parts = len(list(folder.glob("part-*.parquet")))
            if parts:
                orphans.append(folder)
                problems.append(
                    Problem(
                        folder / MANIFEST_NAME,
                        f"missing beside {parts} part files: rerun the cap-generate command "
                        "that made them (it rewrites the manifest and keeps valid shards)",
                        repairable=False,
                    )
                )
        problems += _missing_motions(root, folders, orphans)
    return problems


#: ``generate_config`` keys that decide no label (where the data goes, how it is shown or
#: scheduled): left out of :func:`generate_command`; ``out`` is the folder validated.
_RUNTIME_KEYS = frozenset({"out", "progress", "max_in_flight", "reuse", "ray", "mlflow"})


def generate_command(config: Mapping[str, Any], root: Path) -> str | None:
    """The ``cap-generate`` command that continues the generation a manifest's
    ``generate_config`` records, into ``root`` (the folder as it is now, moved or not), for a
    POSIX shell: every setting that decides the samples and labels, the robot by its name
    plus ``++robot.<path>=`` for each value that differs from that robot's config, so that
    the command is not refused as another config. None when the robot is not one of
    ``conf/robot`` (a YAML file of its own), which no override rebuilds."""
    words = []
    for key in sorted(config, key=lambda k: (k != "motion", k)):
        value = config[key]
        if key in _RUNTIME_KEYS or key == "robot" or isinstance(value, Mapping) or value is None:
            continue
        words.append(f"{key}={override_value(value)}")
    robot = config.get("robot")
    if isinstance(robot, Mapping):
        robot_words = _robot_overrides(robot)
        if robot_words is None:
            return None
        words += robot_words
    words.append(f"out={override_value(str(root))}")
    return shell_command("cap-generate", words)


def _robot_overrides(robot: Mapping[str, Any]) -> list[str] | None:
    """``robot=<name>`` and a ``++robot.<path>=<value>`` per leaf of ``robot`` (a robot
    config as plain data) that differs from ``conf/robot/<name>.yaml``; None when there is
    no such file."""
    name = robot.get("name")
    try:
        named = json.loads(json.dumps(asdict(load_robot_config(str(name)))))
    except CapgenError:
        return None
    words = [f"robot={override_value(name)}"]
    for path, value in _differing_leaves(json.loads(json.dumps(robot)), named):
        words.append(f"++robot.{path}={override_value(value)}")
    return words


def _differing_leaves(actual: Any, reference: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """``(dotted path, value)`` of every leaf of ``actual`` that ``reference`` lacks or holds
    otherwise (mappings are descended; anything else is a leaf)."""
    if isinstance(actual, Mapping) and isinstance(reference, Mapping):
        for key, value in actual.items():
            path = f"{prefix}.{key}" if prefix else str(key)
            if key not in reference:
                yield path, value
            else:
                yield from _differing_leaves(value, reference[key], path)
    elif actual != reference:
        yield prefix, actual


def _missing_motions(
    root: Path, folders: Sequence[Path], reported: Sequence[Path]
) -> list[Problem]:
    """A problem for each motion absent from a dataset that a ``motion=all`` generation
    wrote (its manifests record the command's ``generate_config``, and the motions it
    writes as ``generate_motions``); ``reported`` folders are named already."""
    made_by_all: tuple[Path, Mapping[str, Any], list[str]] | None = None
    for folder in folders:  # the first manifest that says so is enough
        with contextlib.suppress(ShardError, OSError, ValueError):
            manifest = read_manifest(folder)
            config = manifest.get("generate_config") or {}
            if isinstance(config, Mapping) and config.get("motion") == "all":
                motions = manifest.get("generate_motions") or MOTIONS
                made_by_all = (folder, config, [str(m) for m in motions])
                break
    if made_by_all is None:
        return []
    folder, config, motions = made_by_all
    present = {f.name for f in (*folders, *reported)}
    command = generate_command(config, root)
    rerun = (
        f"rerun `{command}`"
        if command is not None
        else "rerun its cap-generate command (robot= the YAML file it was made with)"
    )
    return [
        Problem(
            root / motion / MANIFEST_NAME,
            f"missing: {folder / MANIFEST_NAME} records a motion=all generation of {motions}; "
            f"{rerun} to label this motion (the others' shards are kept)",
            repairable=False,
        )
        for motion in motions
        if motion not in present
    ]


def _duplicates(folders: Iterable[Path]) -> list[Problem]:
    """A problem for each ``part-*`` file that repeats a ``sample_id`` of an earlier one
    (unreadable files are reported by the shard checks)."""
    seen: dict[str, Path] = {}
    problems = []
    for folder in folders:
        for path in sorted(folder.glob("part-*.parquet")):
            with contextlib.suppress(OSError, pa.ArrowException):
                for sample in pq.read_table(path, columns=["sample_id"]).column(0).to_pylist():
                    if sample in seen and seen[sample] != path:
                        problems.append(
                            Problem(path, f"duplicate sample_id {sample} (also in {seen[sample]})")
                        )
                        break
                    seen[sample] = path
    return problems


__all__ = [
    "INCOMPLETE_REASON",
    "MANIFEST_NAME",
    "SHARD_SCHEMA_VERSION",
    "Problem",
    "ShardError",
    "ShardFile",
    "build_shard_table",
    "check_shard",
    "file_sha256",
    "finished_entries",
    "fsync_dir",
    "generate_command",
    "make_dirs_durable",
    "motion_dirs",
    "raw_column_names",
    "raw_values",
    "read_manifest",
    "remove_stale_temporaries",
    "sample_ids",
    "schema_to_json",
    "shard_name",
    "shard_schema",
    "validate_dataset",
    "validate_motion_dir",
    "write_json_atomic",
    "write_shard_atomic",
]
