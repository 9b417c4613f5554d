"""Generation on Ray: deterministic shards, errors as rows, crash retry, resume after a killed
driver, a two-node cluster, MLflow tracking (local store and a real server), the Hydra CLIs.

Real Ray (one local instance for the session, plus a real two-node cluster in a subprocess),
real MLflow, real pyarrow and the real Talos labeler; until :mod:`capgen.sampling` lands the
problems come from the stand-in sampler of ``ray_fixtures``.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import asdict, replace
from pathlib import Path

import mlflow
import numpy as np
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest
import ray
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from ray_fixtures import mlflow_server, ray_session, standin_sampler

from capgen import generation as generation_module
from capgen.capture.labeler import CaptureLabeler, CaptureSettings
from capgen.capture.problem import MOTIONS, CaptureProblem
from capgen.cli_text import override_value
from capgen.generation import (
    CHANGED_DIR,
    FAILED_SHARDS_LIMIT,
    GenerationError,
    GenerationSettings,
    Sampler,
    ShardsFailedError,
    check_output_folders,
    config_hash,
    default_featuriser,
    default_sampler,
    generate,
    label_shard,
    plan_shards,
)
from capgen.machine import cpu_model
from capgen.robot import RobotModel, load_robot_config
from capgen.shards import MANIFEST_NAME, read_manifest, validate_dataset
from workflows import generate as generate_cli
from workflows import validate as validate_cli
from workflows.config import CONF_DIR, GenerateConfig, MlflowConfig, RayConfig, ValidateConfig

__all__ = ["mlflow_server", "ray_session"]  # fixtures, re-exported for pytest

TESTS = Path(__file__).resolve().parent
TALOS = load_robot_config("talos")


def _settings(samples: int = 20, seed: int = 11, shard_size: int = 5) -> GenerationSettings:
    return GenerationSettings("zero_step", samples, seed, TALOS, shard_size=shard_size)


def _table(out: Path, motion: str = "zero_step") -> pa.Table:
    return pads.dataset(out / motion, format="parquet").to_table().sort_by("sample_id")


def _ids(out: Path) -> list[str]:
    return list(_table(out).column("sample_id").to_pylist())


# --- pure: config hash, one shard ---------------------------------------------------------


def test_config_hash_covers_what_decides_labels_only() -> None:
    sampler, featuriser = standin_sampler(), default_featuriser()
    base = config_hash(_settings(), sampler, featuriser)
    assert base == config_hash(_settings(), standin_sampler(delay_s=1.0), featuriser)
    changed = [
        _settings(seed=12),
        _settings(samples=21),
        _settings(shard_size=4),
        replace(_settings(), capture=CaptureSettings(dt=0.05)),
        replace(_settings(), robot=load_robot_config("g1")),
    ]
    hashes = {config_hash(s, sampler, featuriser) for s in changed}
    assert base not in hashes and len(hashes) == len(changed)
    # The default sampler's cut to the measured reach is in the hash where it changes the
    # samples (G1), and only there (Talos: the hash of the data sets labelled before it).
    default = default_sampler()
    uncut = replace(default, robot_dependence=None)
    talos_settings = _settings()
    g1_settings = replace(_settings(), robot=load_robot_config("g1"))
    assert config_hash(talos_settings, default, featuriser) == config_hash(
        talos_settings, uncut, featuriser
    )
    assert config_hash(g1_settings, default, featuriser) != config_hash(
        g1_settings, uncut, featuriser
    )
    with pytest.raises(GenerationError, match="motion: 'two_step' is not one of"):
        GenerationSettings("two_step", 1, 0, TALOS)
    with pytest.raises(GenerationError, match="samples: expected an integer >= 1"):
        GenerationSettings("zero_step", 0, 0, TALOS)


class _FaultyLabeler(CaptureLabeler):
    """The real labeler, except that two problems raise: one an error ``label_safely``
    knows (RuntimeError), one it does not (KeyError, escaping it)."""

    def __init__(self, robot: RobotModel, runtime: CaptureProblem, key: CaptureProblem) -> None:
        super().__init__(robot)
        self.runtime, self.key = runtime, key

    def label(self, problem, keep_trajectories=False):  # type: ignore[no-untyped-def]
        if problem == self.runtime:
            raise RuntimeError("solver blew up")
        return super().label(problem, keep_trajectories)

    def label_safely(self, problem, keep_trajectories=False):  # type: ignore[no-untyped-def]
        if problem == self.key:
            raise KeyError("bug in one sample")
        return super().label_safely(problem, keep_trajectories)


class _RecordingSampler:
    """Wraps the stand-in to remember the problems it made."""

    def __init__(self) -> None:
        self.inner = standin_sampler().sample_problems
        self.problems: list[CaptureProblem] = []

    def __call__(self, robot, motion, n, rng):  # type: ignore[no-untyped-def]
        self.problems = list(self.inner(robot, motion, n, rng))
        return self.problems


def test_label_shard_is_deterministic_and_a_failing_sample_is_a_row(
    labeler: CaptureLabeler,
) -> None:
    featuriser = default_featuriser()
    spec = plan_shards(_settings(), standin_sampler(), featuriser, "test")[1]
    first = label_shard(spec, labeler, standin_sampler(), featuriser)
    again = label_shard(spec, labeler, standin_sampler(), featuriser)
    assert first.num_rows == 5
    assert first.drop_columns(["solve_ms"]).equals(again.drop_columns(["solve_ms"]))
    assert first.column("sample_id").to_pylist() == [
        f"zero_step-11-00001-{i:04d}" for i in range(5)
    ]
    assert set(first.column("reason").to_pylist()) <= {"captured", "dynamics_infeasible"}

    recording = _RecordingSampler()
    sampler = replace(standin_sampler(), sample_problems=recording)
    label_shard(spec, labeler, sampler, featuriser)
    faulty = _FaultyLabeler(labeler.robot, recording.problems[1], recording.problems[3])
    table = label_shard(spec, faulty, sampler, featuriser)
    assert table.column("captured").to_pylist()[1] is None
    assert table.column("reason").to_pylist()[1] == "error:RuntimeError"
    assert table.column("captured").to_pylist()[3] is None
    assert table.column("reason").to_pylist()[3] == "error:KeyError"
    keep = [0, 2, 4]
    for name in ("captured", "reason", "com_in_foot_x_m"):
        assert [table.column(name)[i] for i in keep] == [first.column(name)[i] for i in keep]


# --- Ray: a run, determinism, crash retry ------------------------------------------------


def test_generation_on_ray_is_deterministic_and_valid(ray_session: str, tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    summary = generate([_settings()], a, sampler=standin_sampler(), progress=False)
    generate([_settings()], b, sampler=standin_sampler(), progress=False, max_in_flight=1)
    assert validate_dataset(a) == [] and validate_dataset(b) == []
    motion = summary.motions[0]
    assert motion.computed == (0, 1, 2, 3) and motion.skipped == ()
    assert motion.rows == 20 and motion.captured + motion.not_captured + motion.unlabelled == 20
    assert 0 < motion.captured < 20  # a mix of labels
    assert _table(a).drop_columns(["solve_ms"]).equals(_table(b).drop_columns(["solve_ms"]))
    assert len(set(_ids(a))) == 20
    manifest = read_manifest(a / "zero_step")
    assert manifest["totals"]["captured"] == motion.captured
    assert all(s["node_id"] for s in manifest["shards"])
    # which CPU labelled each shard (labels are not bit-for-bit equal across CPU families)
    assert {s["cpu_model"] for s in manifest["shards"]} == {cpu_model()}
    # lineage: which code labelled each shard (a resumed dataset would list several)
    assert manifest["code_versions"] == [summary.code_version]
    assert {s["code_version"] for s in manifest["shards"]} == {summary.code_version}


def test_a_failed_motion_leaves_a_finished_one_complete(ray_session: str, tmp_path: Path) -> None:
    out = tmp_path / "out"
    standin = standin_sampler()
    generate([_settings()], out, sampler=standin, progress=False)
    assert read_manifest(out / "zero_step")["complete"]
    inner = standin.sample_problems

    def broken_for_foot(
        robot: RobotModel, motion: str, n: int, rng: np.random.Generator
    ) -> list[CaptureProblem]:
        if motion == "one_step_foot":
            raise RuntimeError("this sampler cannot do one_step_foot")
        return list(inner(robot, motion, n, rng))

    broken = Sampler(broken_for_foot, standin.shard_seeds, standin.name)
    foot = GenerationSettings("one_step_foot", 10, 3, TALOS, shard_size=5)
    with pytest.raises(Exception, match="cannot do one_step_foot"):
        generate([_settings(), foot], out, sampler=broken, progress=False)
    manifest = read_manifest(out / "zero_step")
    assert manifest["complete"] and manifest["totals"]["rows"] == 20


def test_a_failing_shard_lets_the_others_finish_and_is_named(
    ray_session: str, tmp_path: Path
) -> None:
    """A sampler that raises on one shard's seed: the run still labels every other shard,
    then fails naming that shard and its cause; a fixed rerun labels only that shard."""
    out = tmp_path / "out"
    standin = standin_sampler()
    inner = standin.sample_problems

    def broken_on_shard_2(
        robot: RobotModel, motion: str, n: int, rng: np.random.Generator
    ) -> list[CaptureProblem]:
        seed_sequence = rng.bit_generator.seed_seq
        assert isinstance(seed_sequence, np.random.SeedSequence)
        if seed_sequence.spawn_key == (2,):
            raise ValueError("no stance for this seed")
        return list(inner(robot, motion, n, rng))

    broken = Sampler(broken_on_shard_2, standin.shard_seeds, standin.name)
    settings = GenerationSettings("zero_step", 30, 5, TALOS, shard_size=5)
    with pytest.raises(ShardsFailedError) as failure:
        generate([settings], out, sampler=broken, progress=False, max_in_flight=2)
    message = str(failure.value)
    assert "zero_step/part-00002.parquet: ValueError: no stance for this seed" in message
    assert "25 of 30 samples are written and kept" in message
    assert failure.value.shards == (
        (out / "zero_step" / "part-00002.parquet", "ValueError: no stance for this seed"),
    )
    assert "not started" not in message  # a single failure stops nothing
    written = sorted(p.name for p in (out / "zero_step").glob("part-*.parquet"))
    assert written == [f"part-{i:05d}.parquet" for i in (0, 1, 3, 4, 5)]
    manifest = read_manifest(out / "zero_step")
    assert manifest["totals"]["shards_done"] == 5
    assert [e.get("failed") for e in manifest["shards"]] == [
        None,
        None,
        "ValueError: no stance for this seed",
        None,
        None,
        None,
    ]
    (reason,) = [p.reason for p in validate_dataset(out) if p.file.name == MANIFEST_NAME]
    assert "1 shard(s) failed in the last run (first: part-00002.parquet: ValueError" in reason

    motion = generate([settings], out, sampler=standin, progress=False).motions[0]
    assert motion.computed == (2,) and sorted(motion.skipped) == [0, 1, 3, 4, 5]
    assert validate_dataset(out) == []


def test_a_shard_changed_since_its_manifest_is_relabelled_not_adopted(
    ray_session: str, tmp_path: Path
) -> None:
    """A shard that still opens, with its ids and config, but is not the file the manifest
    recorded (edited or rotted on disk): a rerun labels it again instead of keeping it
    under a new hash."""
    out = tmp_path / "out"
    generate([_settings()], out, sampler=standin_sampler(), progress=False)
    path = out / "zero_step" / "part-00001.parquet"
    table = pq.read_table(path)
    values = table.column("captured").to_pylist()
    flipped = pa.array([not values[0], *values[1:]], type=pa.bool_())
    pq.write_table(
        table.set_column(
            table.schema.get_field_index("captured"), "captured", flipped
        ).replace_schema_metadata(table.schema.metadata),
        path,
    )
    assert "sha256" in str(validate_dataset(out))
    changed = pq.read_table(path)
    # A rerun that stops before it has labelled the shard again (here its sampler raises):
    # the changed file is already set aside, so no later run can adopt it.
    standin = standin_sampler()

    def broken(
        robot: RobotModel, motion: str, n: int, rng: np.random.Generator
    ) -> list[CaptureProblem]:
        raise ValueError("stopped")

    with pytest.raises(ShardsFailedError):
        generate(
            [_settings()],
            out,
            sampler=Sampler(broken, standin.shard_seeds, standin.name),
            progress=False,
        )
    (aside,) = (out / "zero_step" / CHANGED_DIR).iterdir()
    assert aside.name.startswith("part-00001.") and pq.read_table(aside).equals(changed)
    assert not path.exists() and "part-00001.parquet" in str(validate_dataset(out))
    motion = generate([_settings()], out, sampler=standin, progress=False).motions[0]
    assert motion.computed == (1,)
    assert pq.read_table(path).column("captured").equals(table.column("captured"))
    assert validate_dataset(out) == []
    assert pq.read_table(aside).equals(changed)  # kept, never read as a shard


def test_the_cause_of_a_failed_task_is_its_own_exception() -> None:
    from capgen.generation import _cause

    wrapped = ray.exceptions.RayTaskError("run_shard", "Traceback ...", ValueError("bad\nmore"))
    assert _cause(wrapped) == "ValueError: bad"
    crashed = ray.exceptions.WorkerCrashedError()
    assert _cause(crashed).startswith("WorkerCrashedError: ")
    error = ShardsFailedError("2 shard(s) failed", ((Path("a/part-00000.parquet"), "X: y"),))
    again = pickle.loads(pickle.dumps(error))
    assert str(again) == "2 shard(s) failed" and again.shards == error.shards


def test_a_run_whose_every_shard_fails_stops_submitting(ray_session: str, tmp_path: Path) -> None:
    standin = standin_sampler()

    def broken(robot: RobotModel, motion: str, n: int, rng: np.random.Generator) -> list:
        raise RuntimeError("this sampler is broken")

    settings = GenerationSettings("zero_step", 40, 5, TALOS, shard_size=5)
    with pytest.raises(ShardsFailedError, match=r"\(5 more shards were not started") as failure:
        generate(
            [settings],
            tmp_path / "out",
            sampler=Sampler(broken, standin.shard_seeds, standin.name),
            progress=False,
            max_in_flight=1,
        )
    assert len(failure.value.shards) == FAILED_SHARDS_LIMIT


@pytest.mark.slow
def test_a_worker_killed_mid_shard_is_retried(ray_session: str, tmp_path: Path) -> None:
    out = tmp_path / "out"
    marker = tmp_path / "crash-once"
    marker.touch()
    sampler = standin_sampler(delay_s=0.2, crash_marker=marker)
    summary = generate([_settings()], out, sampler=sampler, progress=False)
    assert not marker.exists()  # a worker did die (os._exit) mid-shard
    assert summary.motions[0].computed == (0, 1, 2, 3)
    ids = _ids(out)
    assert len(ids) == 20 and len(set(ids)) == 20
    assert validate_dataset(out) == []


# --- a killed driver, resumed -------------------------------------------------------------

_DRIVER = """
import json, sys
import ray
import ray_fixtures
from capgen.generation import GenerationSettings, generate
from capgen.robot import load_robot_config

address, out, delay = sys.argv[1], sys.argv[2], float(sys.argv[3])
ray.init(address=address, log_to_driver=False)
settings = GenerationSettings("zero_step", 30, 5, load_robot_config("talos"), shard_size=5)
summary = generate([settings], out, sampler=ray_fixtures.standin_sampler(delay), progress=False,
                   max_in_flight=2)
print(json.dumps({"computed": list(summary.motions[0].computed)}))
"""


def _wait_until_unchanged(folder: Path, quiet_s: float, timeout_s: float) -> None:
    """Return once the names, sizes and modification times of ``folder``'s files have not
    changed for ``quiet_s`` seconds (fail after ``timeout_s``)."""

    def listing() -> frozenset[tuple[str, int, int]]:
        entries = set()
        for path in folder.iterdir():
            with suppress(FileNotFoundError):
                info = path.stat()
                entries.add((path.name, info.st_size, info.st_mtime_ns))
        return frozenset(entries)

    deadline = time.monotonic() + timeout_s
    last, since = listing(), time.monotonic()
    while time.monotonic() - since < quiet_s:
        assert time.monotonic() < deadline, f"{folder} still changing after {timeout_s} s"
        time.sleep(0.25)
        now = listing()
        if now != last:
            last, since = now, time.monotonic()


def _done_in_manifest(out: Path) -> set[str]:
    """The shard files that the zero-step manifest lists as finished."""
    return {e["file"] for e in read_manifest(out / "zero_step")["shards"] if e["sha256"]}


@pytest.mark.slow
def test_a_killed_driver_is_resumed_with_only_the_missing_shards(
    ray_session: str, tmp_path: Path
) -> None:
    out, script = tmp_path / "out", tmp_path / "driver.py"
    script.write_text(_DRIVER)
    env = {**os.environ, "PYTHONPATH": f"{TESTS}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    driver = subprocess.Popen(
        [sys.executable, str(script), ray_session, str(out), "1.5"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 60
    # the running driver's manifest lists its first finished shard (not only at the end)
    while not (out / "zero_step" / MANIFEST_NAME).is_file() or not _done_in_manifest(out):
        assert driver.poll() is None, driver.communicate()
        assert time.monotonic() < deadline, "no finished shard in the manifest after 60 s"
        time.sleep(0.05)
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    # Ray kills the dead driver's running tasks, on a loaded machine not at once: wait until
    # the folder has not changed for longer than a task takes (a task killed in the middle of
    # its write leaves its temporary file, which the rerun must remove).
    _wait_until_unchanged(out / "zero_step", quiet_s=3.0, timeout_s=60.0)
    kept = {p.name: p.stat().st_mtime_ns for p in (out / "zero_step").glob("part-*.parquet")}
    assert 1 <= len(kept) < 6
    manifest = read_manifest(out / "zero_step")
    assert not manifest["complete"]
    assert 1 <= len(_done_in_manifest(out)) == manifest["totals"]["shards_done"]
    assert _done_in_manifest(out) <= set(kept)
    assert "incomplete: generation not finished (" in str(validate_dataset(out))
    stale = out / "zero_step" / ".tmp-part-00005-0123.parquet"
    stale.write_bytes(b"half a shard")

    settings = GenerationSettings("zero_step", 30, 5, TALOS, shard_size=5)
    summary = generate([settings], out, sampler=standin_sampler(), progress=False)
    motion = summary.motions[0]
    assert sorted(f"part-{i:05d}.parquet" for i in motion.skipped) == sorted(kept)
    assert len(motion.computed) == 6 - len(kept)
    # the planted file, and any temporary a task killed mid-write left, are removed
    assert stale in motion.removed_temporaries and not stale.exists()
    for removed in motion.removed_temporaries:
        assert removed.parent == out / "zero_step" and removed.name.startswith(".tmp-part-")
    assert not list((out / "zero_step").glob(".tmp-*"))
    assert {n: (out / "zero_step" / n).stat().st_mtime_ns for n in kept} == kept
    ids = _ids(out)
    assert len(ids) == 30 and len(set(ids)) == 30
    assert validate_dataset(out) == []


# --- a real two-node cluster --------------------------------------------------------------

_CLUSTER = """
import json, sys
import mlflow
import ray
from ray.cluster_utils import Cluster
from workflows import generate as generate_cli
from workflows.config import GenerateConfig, MlflowConfig, RayConfig

cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
cluster.add_node(num_cpus=1)
cluster.wait_for_nodes()
try:
    ray.init(address=cluster.address, log_to_driver=False)
    nodes = sorted(n["NodeID"] for n in ray.nodes() if n["Alive"])
    ips = sorted({n["NodeManagerAddress"] for n in ray.nodes()})
    ray.shutdown()
    # what `cap-generate ray.address=<head>` runs: the driver joins the cluster itself, with
    # the real sampler and labeler, and tracks the run in MLflow
    uri = "sqlite:///" + sys.argv[2]
    cfg = GenerateConfig(motion="zero_step", samples=16, seed=2, shard_size=4, out=sys.argv[1],
                         progress=False, ray=RayConfig(address=cluster.address),
                         mlflow=MlflowConfig(tracking_uri=uri))
    summary = generate_cli.run(cfg)
    assert not ray.is_initialized()  # the run left the cluster it joined
    (run,) = mlflow.MlflowClient(uri).search_runs(
        [mlflow.MlflowClient(uri).get_experiment_by_name("capgen").experiment_id])
    print(json.dumps({"nodes": nodes, "ips": ips, "address": cluster.address,
                      "rows": summary.motions[0].rows, "run_status": run.info.status,
                      "run_address": run.data.params["ray.address"]}))
finally:
    cluster.shutdown()
"""


@pytest.mark.slow
def test_generation_on_a_two_node_cluster(tmp_path: Path) -> None:
    out, script = tmp_path / "out", tmp_path / "cluster.py"
    script.write_text(_CLUSTER)
    env = {
        **os.environ,
        "PYTHONPATH": f"{TESTS}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
        # Ray's switch for loopback node addresses: both nodes on 127.0.0.1.
        "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
    }
    done = subprocess.run(
        [sys.executable, str(script), str(out), str(tmp_path / "mlflow.db")],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert len(result["nodes"]) == 2
    assert result["ips"] == ["127.0.0.1"] and result["address"].startswith("127.0.0.1:")
    assert result["rows"] == 16
    assert result["run_status"] == "FINISHED" and result["run_address"] == result["address"]
    used = {s["node_id"] for s in read_manifest(out / "zero_step")["shards"]}
    assert used == set(result["nodes"])  # tasks ran on both nodes
    assert validate_dataset(out) == []
    assert len(set(_ids(out))) == 16


# --- the CLIs: Hydra config, MLflow, validate / repair ------------------------------------


def test_hydra_configs_compose_into_the_schemas() -> None:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = OmegaConf.to_object(
            compose("generate", ["motion=all", "samples=40", "ray.address=auto", "robot=g1"])
        )
        assert isinstance(cfg, GenerateConfig)
        assert (cfg.samples, cfg.shard_size, cfg.ray.address) == (40, 200, "auto")
        assert cfg.mlflow.experiment == "capgen" and cfg.mlflow.tracking_uri is None
        settings = generate_cli.generation_settings(cfg)
        assert [s.motion for s in settings] == [
            "zero_step",
            "one_step_foot",
            "one_step_palm_same",
            "one_step_palm_opposite",
        ]
        assert settings[0].robot.name == "g1"
        with pytest.raises(ConfigCompositionException):
            compose("generate", ["sample=40"])  # typo
        with pytest.raises(ConfigCompositionException):
            compose("generate", ["samples=many"])
        validate = OmegaConf.to_object(compose("validate", ["out=/data/x", "repair=true"]))
        assert isinstance(validate, ValidateConfig) and validate.repair


def _cli_config(out: Path, tracking_uri: str, **changes: object) -> GenerateConfig:
    cfg = GenerateConfig(samples=12, seed=4, shard_size=4, out=str(out), progress=False)
    return replace(cfg, mlflow=MlflowConfig(tracking_uri=tracking_uri), **changes)  # type: ignore[arg-type]


def _check_mlflow_run(uri: str, run_id: str, rows: int) -> None:
    client = mlflow.MlflowClient(uri)
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["samples"] == str(rows) and run.data.params["robot"] == "talos"
    assert run.data.metrics["samples"] == rows
    assert run.data.metrics["samples_per_s"] > 0
    assert 0.0 < run.data.metrics["captured_fraction.zero_step"] < 1.0
    artifacts = [a.path for a in client.list_artifacts(run_id, "manifests/zero_step")]
    assert artifacts == [f"manifests/zero_step/{MANIFEST_NAME}"]
    local = client.download_artifacts(run_id, artifacts[0])
    assert json.loads(Path(local).read_text())["totals"]["rows"] == rows
    assert run.inputs is not None
    (dataset_input,) = run.inputs.dataset_inputs
    assert dataset_input.dataset.name == "capgen-zero_step"
    assert "zero_step" in dataset_input.dataset.source
    assert [t.value for t in dataset_input.tags if t.key == "mlflow.data.context"] == ["generation"]


def _last_run_id(uri: str) -> str:
    client = mlflow.MlflowClient(uri)
    experiment = client.get_experiment_by_name("capgen")
    assert experiment is not None
    (run,) = client.search_runs(
        [experiment.experiment_id], order_by=["start_time DESC"], max_results=1
    )
    return str(run.info.run_id)


def test_cli_run_tracks_in_a_local_store_and_resumes(ray_session: str, tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"
    cfg = _cli_config(tmp_path / "data", uri)
    first = generate_cli.run(cfg, sampler=standin_sampler())
    assert mlflow.active_run() is None
    _check_mlflow_run(uri, _last_run_id(uri), 12)
    # a driver killed with its machine left its run RUNNING; the next generation ends it
    client = mlflow.MlflowClient(uri)
    experiment = client.get_experiment_by_name("capgen")
    assert experiment is not None
    stale = client.create_run(experiment.experiment_id, run_name="killed driver")
    for key, value in generate_cli._params(cfg).items():
        client.log_param(stale.info.run_id, key, value)
    other = client.create_run(experiment.experiment_id, run_name="another folder")
    client.log_param(other.info.run_id, "out", str(tmp_path / "elsewhere"))
    again = generate_cli.run(cfg, sampler=standin_sampler())
    ended = client.get_run(stale.info.run_id)
    resumed_by = _last_run_id(uri)
    assert ended.info.status == "KILLED"
    assert ended.data.tags[generate_cli.ENDED_BY_TAG] == resumed_by
    assert client.get_run(resumed_by).data.tags["capgen.resumes_runs"] == stale.info.run_id
    assert client.get_run(other.info.run_id).info.status == "RUNNING"
    assert again.motions[0].skipped == (0, 1, 2) and again.computed_samples == 0
    # a skipped shard keeps the record of the machine that labelled it
    shards_after = read_manifest(tmp_path / "data" / "zero_step")["shards"]
    assert all(s["node_id"] and s["cpu_model"] == cpu_model() for s in shards_after)
    run = mlflow.MlflowClient(uri).get_run(_last_run_id(uri))
    assert run.data.metrics["shards_skipped"] == 3
    assert first.motions[0].config_hash == again.motions[0].config_hash
    # another config is refused naming what differs, before any run is opened
    runs_before = len(mlflow.MlflowClient(uri).search_runs([experiment.experiment_id]))
    with pytest.raises(GenerationError, match="another config") as refused:
        generate_cli.run(replace(cfg, seed=5, samples=30), sampler=standin_sampler())
    assert "seed=" in str(refused.value) and "samples=" in str(refused.value)
    assert "resume it with the settings of its _manifest.json" in str(refused.value)
    assert len(mlflow.MlflowClient(uri).search_runs([experiment.experiment_id])) == runs_before


_HOLD_LOCK = """
import sys, time
from capgen.generation import folder_locks
with folder_locks(sys.argv[1], ["zero_step"]):
    print("locked", flush=True)
    time.sleep(60)
"""


@contextmanager
def _lock_holder(out: Path) -> Iterator[subprocess.Popen[str]]:
    """Another process holding ``out/zero_step``'s lock (a live driver) for the block; killed
    at its end, as a driver dies with its machine."""
    env = os.environ | {"PYTHONPATH": os.pathsep.join(sys.path)}
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD_LOCK, str(out)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        yield holder
    finally:
        holder.kill()
        holder.wait()


def test_a_folder_being_written_is_refused_to_a_second_driver(
    ray_session: str, tmp_path: Path
) -> None:
    """Another process holds the folder (a live driver): generate and cap-generate are
    refused naming the holder, before any shard or manifest; once it ends, the folder is free."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    cfg = _cli_config(tmp_path / "data", uri)
    with _lock_holder(tmp_path / "data") as holder:
        message = rf"out: .*zero_step is being written by another generation \(pid {holder.pid} on "
        with pytest.raises(GenerationError, match=message):
            generate([_settings()], tmp_path / "data", sampler=standin_sampler(), progress=False)
        with pytest.raises(GenerationError, match=message):
            generate_cli.run(cfg, sampler=standin_sampler())
        assert not list((tmp_path / "data" / "zero_step").glob("part-*"))
        assert not (tmp_path / "data" / "zero_step" / MANIFEST_NAME).exists()
    # The holder is gone (killed, as a driver with its machine): its lock went with it.
    summary = generate_cli.run(cfg, sampler=standin_sampler())
    assert summary.motions[0].rows == 12 and validate_dataset(tmp_path / "data") == []
    assert not generation_module._HELD_LOCKS  # this process let go of them too

    # A repair waits its turn too: a bad shard is left alone while a driver holds the folder.
    bad = tmp_path / "data" / "zero_step" / "part-00001.parquet"
    bad.write_bytes(bad.read_bytes()[:200])
    with _lock_holder(tmp_path / "data"):
        with pytest.raises(GenerationError, match=r"is being written by another generation"):
            validate_cli.run(
                ValidateConfig(
                    out=str(tmp_path / "data"),
                    repair=True,
                    progress=False,
                    mlflow=MlflowConfig(tracking_uri=uri),
                ),
                sampler=standin_sampler(),
                stream=io.StringIO(),
            )
        assert bad.stat().st_size == 200


def test_bad_labeler_and_ray_settings_are_refused_naming_the_field(tmp_path: Path) -> None:
    """Values that would label a whole data set "error", or fail late in a worker, stop the
    driver before any work."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    cfg = _cli_config(tmp_path / "data", uri)
    for overrides, message in (
        ({"dt": 0.07}, r"zero_step_horizon: 1\.5 s is not a positive multiple of dt = 0\.07 s"),
        ({"dt": 0.0}, r"dt: 0\.0 is not a positive number of seconds"),
        ({"qp_backend": "osqp"}, r"qp_backend: 'osqp' is not one of \('piqp', 'proxsuite'\)"),
    ):
        with pytest.raises(ValueError, match=message):
            generate_cli.run(replace(cfg, **overrides), sampler=standin_sampler())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"touchdown_times: 0\.25 s is not a positive multiple"):
        CaptureSettings(touchdown_times=(0.2, 0.25))
    for overrides, message in (
        ({"ray": RayConfig(num_cpus=0)}, r"ray\.num_cpus: 0 is not >= 1"),
        ({"max_in_flight": 0}, r"max_in_flight: 0 is not >= 1"),
    ):
        with pytest.raises(ValueError, match=message):
            generate_cli.run(replace(cfg, **overrides), sampler=standin_sampler())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"ray\.num_cpus: 0 is not >= 1"):
        generate_cli.connect_ray(RayConfig(num_cpus=0))
    assert not (tmp_path / "data").exists() and not (tmp_path / "mlflow.db").exists()


def test_rays_start_up_timeout_becomes_an_error_that_says_what_to_do() -> None:
    """Ray's node start-up fails after a fixed 30 s with a generic exception; cap-generate
    turns it into an error that names the cause and says that a rerun resumes (exit 75)."""
    node_source = Path(ray.__file__).parent / "_private" / "node.py"
    assert generate_cli.RAY_STARTUP_TIMEOUT in node_source.read_text()  # still Ray's words
    raised = Exception(
        f"{generate_cli.RAY_STARTUP_TIMEOUT}. This could happen because some of the raylet "
        "failed to startup or the GCS has become overloaded."
    )
    clear = generate_cli.ray_did_not_start(raised, RayConfig(num_cpus=2))
    assert isinstance(clear, generate_cli.RayUnavailableError)
    for words in ("ray.num_cpus=2", "fixed 30 s", "too busy", "shards already written are kept"):
        assert words in str(clear)
    assert "all CPUs" in str(generate_cli.ray_did_not_start(raised, RayConfig()))
    assert generate_cli.ray_did_not_start(ValueError("num_cpus"), RayConfig()) is None
    assert generate_cli.EXIT_RAY_UNAVAILABLE == 75  # EX_TEMPFAIL, as scripts/ retry


def test_a_cluster_address_that_does_not_answer_is_refused_at_once(tmp_path: Path) -> None:
    """ray.init retries a dead host:port for many minutes; cap-generate refuses it in
    seconds, names ray.address and how to start a head, and exits 75 (EX_TEMPFAIL)."""
    with socket.socket() as probe:  # a port nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    address = f"127.0.0.1:{port}"
    with pytest.raises(generate_cli.RayUnavailableError, match=r"ray\.address: nothing answers"):
        generate_cli.check_ray_address(address)
    for left_to_ray in ("auto", "local", "ray://127.0.0.1:10001", "no-port-here"):
        generate_cli.check_ray_address(left_to_ray)
    result = subprocess.run(
        [sys.executable, "-m", "workflows.generate", "motion=zero_step", "samples=10",
         f"out={tmp_path / 'data'}", f"ray.address={address}",
         f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}",
         f"hydra.run.dir={tmp_path / 'hydra'}"],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == generate_cli.EXIT_RAY_UNAVAILABLE, result.stderr[-2000:]
    assert f"ray.address: nothing answers at {address}" in result.stderr
    assert f"ray start --head --port={port}" in result.stderr
    assert not list((tmp_path / "data").glob("*/part-*"))


def test_shards_of_another_config_without_a_manifest_are_neither_overwritten_nor_missed(
    ray_session: str, tmp_path: Path
) -> None:
    out = tmp_path / "data"
    generate([_settings(samples=10)], out, sampler=standin_sampler(), progress=False)
    (out / "zero_step" / MANIFEST_NAME).unlink()
    before = (out / "zero_step" / "part-00000.parquet").read_bytes()
    with pytest.raises(GenerationError, match=r"has no readable manifest and its part-00000"):
        generate([_settings(samples=10, seed=12)], out, sampler=standin_sampler(), progress=False)
    assert (out / "zero_step" / "part-00000.parquet").read_bytes() == before
    # The same config rewrites the manifest and keeps the shards.
    again = generate([_settings(samples=10)], out, sampler=standin_sampler(), progress=False)
    assert again.motions[0].skipped == (0, 1) and validate_dataset(out) == []
    # A motion folder that lost its manifest is reported, not skipped.
    stray = out / "one_step_foot"
    stray.mkdir()
    (stray / "part-00000.parquet").write_bytes(before)
    problems = validate_dataset(out)
    assert [str(p.file) for p in problems] == [str(stray / MANIFEST_NAME)]
    assert "missing beside 1 part files" in problems[0].reason


def test_a_failed_cli_generation_records_what_it_finished(ray_session: str, tmp_path: Path) -> None:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    standin = standin_sampler()

    def broken(robot: RobotModel, motion: str, n: int, rng: np.random.Generator) -> list:
        raise RuntimeError("this sampler is broken")

    with pytest.raises(Exception, match="this sampler is broken"):
        generate_cli.run(
            _cli_config(tmp_path / "data", uri, samples=24, max_in_flight=1),
            sampler=Sampler(broken, standin.shard_seeds, standin.name),
        )
    client = mlflow.MlflowClient(uri)
    run = client.get_run(_last_run_id(uri))
    assert run.info.status == "FAILED" and run.data.tags["capgen.ended_early"] == "true"
    assert run.data.metrics["samples_done.zero_step"] == 0
    logged = [a.path for a in client.list_artifacts(run.info.run_id, "manifests/zero_step")]
    assert logged == [f"manifests/zero_step/{MANIFEST_NAME}"]
    # which shards failed and why, on the run (the run stopped at the limit: 3 of 6 shards)
    assert run.data.tags["capgen.failed_shards"] == str(FAILED_SHARDS_LIMIT)
    failed = Path(
        mlflow.artifacts.download_artifacts(
            run_id=run.info.run_id, artifact_path="failed_shards.txt", tracking_uri=uri
        )
    ).read_text()
    assert "zero_step/part-00000.parquet: RuntimeError: this sampler is broken" in failed
    assert "(3 more shards were not started: the run stops submitting at 3 failures)" in failed


def test_max_in_flight_below_one_is_refused(ray_session: str, tmp_path: Path) -> None:
    with pytest.raises(GenerationError, match=r"max_in_flight: 0 is not >= 1"):
        generate([_settings()], tmp_path, sampler=standin_sampler(), max_in_flight=0)


@pytest.mark.slow
def test_cli_run_tracks_on_a_real_mlflow_server(
    ray_session: str, mlflow_server: str, tmp_path: Path
) -> None:
    cfg = _cli_config(tmp_path / "data", mlflow_server)
    generate_cli.run(cfg, sampler=standin_sampler())
    _check_mlflow_run(mlflow_server, _last_run_id(mlflow_server), 12)


@pytest.mark.slow
def test_validate_names_the_bad_shard_and_repair_regenerates_only_it(
    ray_session: str, tmp_path: Path
) -> None:
    out = tmp_path / "data"
    cfg = _cli_config(out, f"sqlite:///{tmp_path / 'mlflow.db'}")
    generate_cli.run(cfg, sampler=standin_sampler())
    motion = out / "zero_step"
    before = {p.name: p.stat().st_mtime_ns for p in motion.glob("part-*.parquet")}
    bad = motion / "part-00001.parquet"
    bad.write_bytes(bad.read_bytes()[:200])

    done = subprocess.run(
        [sys.executable, "-m", "workflows.validate", f"out={out}"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 1
    assert f"BAD {bad}: unreadable" in done.stdout

    # Another config (here the default sampler, not the stand-in the data was made with):
    # refused before anything is deleted.
    tracking = MlflowConfig(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    repair_cfg = ValidateConfig(out=str(out), repair=True, progress=False, mlflow=tracking)
    with pytest.raises(GenerationError, match=r"cannot repair .*zero_step: its config hashes"):
        validate_cli.run(repair_cfg)
    assert bad.stat().st_size == 200

    log_path = tmp_path / "validate.log"
    with log_path.open("w") as log:
        left = validate_cli.run(repair_cfg, sampler=standin_sampler(), stream=log)
    assert left == []
    assert "repaired: regenerated 1 shards" in log_path.read_text()
    # The repair is a generation run of its own (lineage of the regenerated shard).
    client = mlflow.MlflowClient(tracking.tracking_uri)
    experiment = client.get_experiment_by_name("capgen")
    assert experiment is not None
    repairs = client.search_runs(
        [experiment.experiment_id], filter_string="tags.`capgen.repair` = 'true'"
    )
    assert [r.info.status for r in repairs] == ["FINISHED", "FAILED"]  # newest first
    assert repairs[0].data.metrics["shards_computed"] == 1
    assert repairs[0].data.params["problems"] == "1"
    # ... with the config it regenerated by, as the generation run logged it
    generated = client.search_runs([experiment.experiment_id], order_by=["start_time ASC"])[0]
    assert "capgen.repair" not in generated.data.tags
    for key, value in generated.data.params.items():
        if key != "out":
            assert repairs[0].data.params[key] == value, key
    assert repairs[0].data.params["seed"] == str(cfg.seed)
    logged = {a.path for a in client.list_artifacts(repairs[0].info.run_id)}
    assert {"problems.txt", "manifests"} <= logged
    after = {p.name: p.stat().st_mtime_ns for p in motion.glob("part-*.parquet")}
    assert {n for n in after if after[n] != before[n]} == {"part-00001.parquet"}
    assert validate_dataset(out) == []
    ok = subprocess.run(
        [sys.executable, "-m", "workflows.validate", f"out={out}"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert ok.returncode == 0 and ok.stdout.startswith("OK ")


def test_a_motion_missing_from_a_motion_all_dataset_is_named(
    ray_session: str, tmp_path: Path
) -> None:
    """A ``motion=all`` dataset with a motion folder gone: validate names each missing motion
    with the fix (a repair cannot regenerate a folder without its manifest and says so)."""
    out = tmp_path / "data, it's"  # a sweep's comma and a quote, for the command's quoting
    # what cap-generate motion=all writes, with the zero-step folder's shards only; a robot
    # setting of its own (robot.limits.torque_scale=0.9)
    robot = asdict(load_robot_config("talos"))
    robot["limits"]["torque_scale"] = 0.9
    cfg = _cli_config(out, "unused", motion="all", samples=10, seed=3, shard_size=5, robot=robot)
    extra = {"generate_config": generate_cli._plain_config(cfg), "generate_motions": MOTIONS}
    (zero_step,) = generate_cli.generation_settings(replace(cfg, motion="zero_step"))
    generate([zero_step], out, sampler=standin_sampler(), progress=False, manifest_extra=extra)
    missing = [m for m in MOTIONS if m != "zero_step"]
    problems = validate_dataset(out)
    assert [p.file for p in problems] == [out / m / MANIFEST_NAME for m in missing]
    assert all("records a motion=all generation" in p.reason for p in problems)
    # a dataset of one motion, or a single motion folder, is not held to the four
    assert validate_dataset(out / "zero_step") == []
    # The command it names continues this dataset: every label-deciding setting (shard_size
    # too), out= the folder validated; composed by Hydra, it is not refused as another config.
    command = re.search(r"rerun `(cap-generate [^`]*)`", problems[0].reason)
    assert command is not None
    words = shlex.split(command[1])[1:]  # as a shell gives them to cap-generate
    assert words[0] == "motion=all" and f"out={override_value(str(out))}" in words
    assert {"samples=10", "seed=3", "shard_size=5", "robot=talos"} <= set(words)
    assert [w for w in words if w.startswith("++robot.")] == ["++robot.limits.torque_scale=0.9"]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        again = OmegaConf.to_object(compose("generate", words))
    assert isinstance(again, GenerateConfig)
    check_output_folders(
        generate_cli.generation_settings(again), out, sampler=standin_sampler()
    )  # not refused
    moved = tmp_path / "moved"
    shutil.copytree(out, moved)
    assert f"out={moved}`" in validate_dataset(moved)[0].reason
    assert (again.out, again.robot["limits"]["torque_scale"]) == (str(out), 0.9)
    # a repair leaves them to that command and still repairs what it can (a truncated shard)
    bad = out / "zero_step" / "part-00001.parquet"
    bad.write_bytes(bad.read_bytes()[:100])
    tracking = MlflowConfig(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    repair_cfg = ValidateConfig(out=str(out), repair=True, progress=False, mlflow=tracking)
    log = io.StringIO()
    assert validate_cli.run(repair_cfg, sampler=standin_sampler(), stream=log) == problems
    assert "repaired: regenerated 1 shards" in log.getvalue()
    assert log.getvalue().count("STILL BAD") == len(missing)
    # a motion folder with part files but no manifest is named once, not also as missing
    orphan = out / "one_step_foot"
    orphan.mkdir()
    shutil.copy(bad, orphan / "part-00000.parquet")
    reasons = {p.file: p.reason for p in validate_dataset(out)}
    assert len(reasons) == len(missing)
    assert reasons[orphan / MANIFEST_NAME].startswith("missing beside 1 part files")
    with pytest.raises(GenerationError, match=r"cannot repair .*one_step_foot.*: missing beside"):
        validate_cli.repair(validate_dataset(out), sampler=standin_sampler())


@pytest.mark.slow
def test_default_sampler_all_motions(ray_session: str, tmp_path: Path) -> None:
    """The real :mod:`capgen.sampling` and labeler end to end, for the four motions."""
    cfg = _cli_config(tmp_path / "data", f"sqlite:///{tmp_path / 'mlflow.db'}")
    summary = generate_cli.run(replace(cfg, motion="all", samples=2, shard_size=2))
    assert [m.rows for m in summary.motions] == [2, 2, 2, 2]
    assert validate_dataset(tmp_path / "data") == []
    for m in summary.motions:
        assert np.isfinite(
            pq.read_table(m.motion_dir / "part-00000.parquet")["solve_ms"].to_numpy()
        ).all()


def test_validate_reports_a_missing_folder_without_crashing(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere"
    log = io.StringIO()
    problems = validate_cli.run(ValidateConfig(out=str(missing)), stream=log)
    assert problems and "not a folder" in log.getvalue()
    # Problems a repair cannot mend stop it before Ray starts or a run opens.
    afile = tmp_path / "afile"
    afile.write_text("x")
    broken = tmp_path / "broken" / "zero_step"
    broken.mkdir(parents=True)
    (broken / MANIFEST_NAME).write_text('{"shards": [')
    tracking = MlflowConfig(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    for out, reason in ((afile, "not a folder"), (broken.parent, "not valid JSON")):
        log = io.StringIO()
        cfg = ValidateConfig(out=str(out), repair=True, progress=False, mlflow=tracking)
        (problem,) = validate_cli.run(cfg, stream=log)
        assert reason in problem.reason and not problem.repairable
        assert log.getvalue().startswith(f"BAD {problem.file}")
    assert "rerun the cap-generate command that made this folder" in problem.reason
    assert not (tmp_path / "mlflow.db").exists()  # no store, so no run
    # out (or a motion folder in it) that is a file is refused naming the field, before any
    # store is made; so is a reuse source that is a file.
    uri = f"sqlite:///{tmp_path / 'gen.db'}"
    for out in (afile, afile / "below"):
        with pytest.raises(GenerationError, match=r"out: .*afile is a file, not a folder"):
            generate_cli.run(_cli_config(out, uri), sampler=standin_sampler())
    with pytest.raises(GenerationError, match=r"reuse: .*afile/zero_step/_manifest\.json: cannot"):
        generate_cli.run(
            replace(_cli_config(tmp_path / "new", uri), reuse=str(afile)),
            sampler=standin_sampler(),
        )
    assert not (tmp_path / "gen.db").exists() and not (tmp_path / "new").exists()
