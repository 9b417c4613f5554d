"""Parquet shards: schema names, atomic writes, and a validator that opens every shard."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest
from ray_fixtures import ray_session, standin_sampler

from capgen import shards
from capgen.capture.labeler import CaptureResult
from capgen.capture.problem import CaptureMotion, CaptureProblem
from capgen.generation import GenerationSettings, generate
from capgen.robot import load_robot_config
from capgen.shards import (
    MANIFEST_NAME,
    ShardError,
    build_shard_table,
    problems_from_table,
    raw_column_names,
    read_manifest,
    remove_stale_temporaries,
    shard_schema,
    validate_dataset,
    write_shard_atomic,
)

__all__ = ["ray_session"]  # the fixture, re-exported for pytest

SAMPLES, SHARD_SIZE, SEED = 15, 5, 3


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory, ray_session: str) -> Path:
    """A real 3-shard zero-step dataset (stand-in sampler, real labeler, real Ray)."""
    out = tmp_path_factory.mktemp("dataset")
    settings = GenerationSettings(
        "zero_step", SAMPLES, SEED, load_robot_config("talos"), shard_size=SHARD_SIZE
    )
    generate([settings], out, sampler=standin_sampler(), progress=False)
    return out


@pytest.fixture
def copy(dataset: Path, tmp_path: Path) -> Path:
    """A private copy of :func:`dataset` to damage."""
    return Path(shutil.copytree(dataset, tmp_path / "copy"))


def test_columns_name_frames_and_units() -> None:
    zero = raw_column_names("zero_step")
    one = raw_column_names("one_step_foot")
    assert "com_position_in_world_z_m" in zero
    assert "linear_momentum_in_world_y_kgmps" in zero
    assert "stance_foot_pose_in_world_roll_rad" in zero
    assert not any(name.startswith("capture_pose") for name in zero)
    assert one[-6:] == [
        "capture_pose_in_world_x_m",
        "capture_pose_in_world_y_m",
        "capture_pose_in_world_z_m",
        "capture_pose_in_world_roll_rad",
        "capture_pose_in_world_pitch_rad",
        "capture_pose_in_world_yaw_rad",
    ]
    schema = shard_schema("zero_step", ["com_in_foot_x_m"])
    assert schema.field("captured").nullable and schema.field("touchdown_s").nullable
    assert not schema.field("sample_id").nullable
    with pytest.raises(ShardError, match="differ from"):
        shard_schema("zero_step", ["com_position_in_world_z_m"])


@pytest.mark.parametrize("motion", ["zero_step", "one_step_palm_opposite"])
def test_the_problems_of_a_shard_are_rebuilt_from_its_raw_columns(motion: str) -> None:
    kind = CaptureMotion(motion)
    problems = [
        CaptureProblem(
            motion=kind,
            stance_foot=foot,
            stance_foot_pose=(0.1 * i, -0.2, 0.03, 0.1, -0.05, 1.0 + i),
            com_position=(0.02, 0.1 * i, 0.87),
            linear_momentum=(10.0 * i, -5.0, 1.5),
            angular_momentum=(0.5, -0.25 * i, 0.125),
            capture_pose=(0.3, 0.4, 0.9, 1.5, 0.0, -0.7 * i) if kind.is_one_step else None,
        )
        for i, foot in enumerate(("left", "right", "left"))
    ]
    names = ["feature_a"]
    results = [CaptureResult(i == 1, "captured" if i == 1 else "x", solve_ms=1.0) for i in range(3)]
    table = build_shard_table(
        shard_schema(motion, names),
        names,
        [f"{motion}-0-00000-{i:04d}" for i in range(3)],
        problems,
        np.zeros((3, 1)),
        results,
        {},
    )
    assert problems_from_table(table) == problems
    with pytest.raises(ShardError, match="raw problem columns missing"):
        problems_from_table(table.drop_columns(["com_position_in_world_z_m"]))


def test_atomic_write_replaces_whole_files_and_leaves_no_temporaries(tmp_path: Path) -> None:
    path = tmp_path / "part-00000.parquet"
    first = write_shard_atomic(pa.table({"a": [1, 2, 3]}), path)
    assert first.rows == 3 and len(first.sha256) == 64
    with pytest.raises(AttributeError):
        write_shard_atomic("not a table", path)  # type: ignore[arg-type]
    assert pq.read_table(path).column("a").to_pylist() == [1, 2, 3]  # old shard intact
    write_shard_atomic(pa.table({"a": [4]}), path)
    assert pq.read_table(path).column("a").to_pylist() == [4]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["part-00000.parquet"]


def test_stale_temporaries_are_removed(tmp_path: Path) -> None:
    (tmp_path / ".tmp-part-00003-dead.parquet").write_bytes(b"PAR1 half a shard")
    (tmp_path / "part-00000.parquet").write_bytes(b"kept")
    removed = remove_stale_temporaries(tmp_path)
    assert [p.name for p in removed] == [".tmp-part-00003-dead.parquet"]
    assert [p.name for p in tmp_path.iterdir()] == ["part-00000.parquet"]


def test_a_generated_dataset_is_valid_and_readers_skip_hidden_files(copy: Path) -> None:
    assert validate_dataset(copy) == []
    motion = copy / "zero_step"
    (motion / ".tmp-part-00001-abc.parquet").write_bytes(b"garbage")
    table = pads.dataset(motion, format="parquet").to_table()  # skips _manifest, .tmp-*
    assert table.num_rows == SAMPLES
    assert len(set(table.column("sample_id").to_pylist())) == SAMPLES
    manifest = read_manifest(motion)
    assert manifest["complete"] and manifest["totals"]["rows"] == SAMPLES
    assert [s["rows"] for s in manifest["shards"]] == [5, 5, 5]
    meta = pq.read_schema(motion / "part-00000.parquet").metadata
    assert meta[b"capgen.config_hash"].decode() == manifest["config_hash"]
    assert meta[b"capgen.robot"] == b"talos"
    assert meta[b"capgen.code_version"].decode() == manifest["code_version"]


def _reasons(root: Path) -> dict[str, str]:
    return {p.file.name: p.reason for p in validate_dataset(root)}


def test_truncated_shard_is_named(copy: Path) -> None:
    path = copy / "zero_step" / "part-00001.parquet"
    path.write_bytes(path.read_bytes()[:-100])
    reasons = _reasons(copy)
    assert list(reasons) == ["part-00001.parquet"]
    assert reasons["part-00001.parquet"].startswith("unreadable")


def test_missing_shard_and_extra_duplicate_are_named(copy: Path) -> None:
    motion = copy / "zero_step"
    shutil.copy(motion / "part-00000.parquet", motion / "part-00007.parquet")
    (motion / "part-00002.parquet").unlink()
    problems = validate_dataset(copy)
    reasons = [(p.file.name, p.reason) for p in problems]
    assert ("part-00002.parquet", "missing") in reasons
    assert ("part-00007.parquet", "not in the manifest") in reasons
    duplicate = [r for name, r in reasons if name == "part-00007.parquet" and "duplicate" in r]
    assert duplicate and "part-00000.parquet" in duplicate[0]


def test_schema_config_hash_and_rows_are_checked(copy: Path) -> None:
    motion = copy / "zero_step"
    table = pq.read_table(motion / "part-00000.parquet")
    extra = table.append_column("surprise", pa.array([0.0] * table.num_rows))
    pq.write_table(
        extra.replace_schema_metadata(table.schema.metadata), motion / "part-00000.parquet"
    )
    second = pq.read_table(motion / "part-00001.parquet")
    meta = dict(second.schema.metadata)
    meta[b"capgen.config_hash"] = b"0" * 64
    pq.write_table(second.replace_schema_metadata(meta), motion / "part-00001.parquet")
    manifest = json.loads((motion / MANIFEST_NAME).read_text())
    manifest["shards"][2]["rows"] = 6
    (motion / MANIFEST_NAME).write_text(json.dumps(manifest))
    reasons = _reasons(copy)
    assert reasons["part-00000.parquet"].startswith("schema differs from the manifest")
    assert "surprise" in reasons["part-00000.parquet"]
    assert reasons["part-00001.parquet"].startswith("config hash")
    assert reasons["part-00002.parquet"] == "5 rows, expected 6"


def test_a_shard_with_another_shards_rows_is_named(copy: Path) -> None:
    motion = copy / "zero_step"
    shutil.copy(motion / "part-00000.parquet", motion / "part-00001.parquet")
    problems = validate_dataset(copy)
    assert {p.file.name for p in problems} == {"part-00001.parquet"}
    assert [p.reason for p in problems] == [
        "sample_id column is not the shard's ids",
        f"duplicate sample_id zero_step-{SEED}-00000-0000 (also in {motion}/part-00000.parquet)",
    ]


def test_missing_or_unfinished_manifest_is_named(copy: Path, tmp_path: Path) -> None:
    motion = copy / "zero_step"
    manifest = json.loads((motion / MANIFEST_NAME).read_text())
    manifest["complete"] = False
    (motion / MANIFEST_NAME).write_text(json.dumps(manifest))
    shards_total = len(manifest["shards"])
    assert _reasons(copy) == {
        MANIFEST_NAME: f"incomplete: generation not finished ({shards_total} of {shards_total} "
        f"shards, {SAMPLES} of {SAMPLES} samples done); rerun the same cap-generate command "
        "to finish it"
    }
    (motion / MANIFEST_NAME).write_text("{not json")
    assert "not valid JSON" in _reasons(motion)[MANIFEST_NAME]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert [p.reason for p in validate_dataset(empty)] == [
        f"no <motion>/{MANIFEST_NAME} below this folder"
    ]


def test_folders_a_shard_needs_are_fsynced_into_their_parents(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each folder made for a shard is flushed into its parent (else a crash can keep the
    fsynced shard but lose the directory entry that leads to it); existing ones are not."""
    synced: list[Path] = []
    real = shards.fsync_dir

    def recording(folder: Path) -> None:
        synced.append(folder)
        real(folder)

    monkeypatch.setattr(shards, "fsync_dir", recording)
    shards.make_dirs_durable(tmp_path / "data" / "zero_step")
    assert synced == [tmp_path, tmp_path / "data"]
    synced.clear()
    shards.write_json_atomic({"a": 1}, tmp_path / "data" / "zero_step" / "x.json")
    assert synced == [tmp_path / "data" / "zero_step"]  # the file's folder only
