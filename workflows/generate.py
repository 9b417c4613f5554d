"""``cap-generate``: sample and label capture problems on Ray into Parquet shards.

    cap-generate motion=zero_step samples=10000 seed=0 out=data/generated
    cap-generate motion=all ray.address=auto mlflow.tracking_uri=http://server:5000

Writes ``<out>/<motion>/part-*.parquet`` and ``<out>/<motion>/_manifest.json`` (see
:mod:`capgen.shards`) and records the run in MLflow (experiment ``capgen``): the config as
parameters, counts, captured fractions and throughput as metrics, the manifests as
artifacts and each motion's dataset as a run input (lineage). The MLflow store and the
experiment are created here, in the driver, before any Ray worker starts. A rerun with the
same config finishes only the missing shards.
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
import sys
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import hydra
import mlflow
import ray
from hydra.utils import get_original_cwd
from mlflow.data.dataset_source_registry import resolve_dataset_source
from mlflow.data.meta_dataset import MetaDataset
from mlflow.entities import Experiment
from mlflow.exceptions import MlflowException
from mlflow.types import ColSpec, DataType, Schema
from omegaconf import DictConfig, OmegaConf

from capgen.capture.labeler import CaptureSettings
from capgen.capture.problem import MOTIONS
from capgen.generation import (
    WORKER_ENV,
    Featuriser,
    GenerationSettings,
    GenerationSummary,
    MotionSummary,
    Sampler,
    ShardsFailedError,
    check_output_folders,
    check_reuse_sources,
    config_hash,
    default_featuriser,
    default_sampler,
    folder_locks,
    generate,
)
from capgen.kinodynamics.optimizer import KinoDynamicSettings
from capgen.shards import MANIFEST_NAME, file_sha256
from capgen.tracking import default_tracking_uri, sqlite_path
from captrain.errors import CaptrainError
from captrain.focus import MANIFEST_KEY as FOCUS_MANIFEST_KEY
from captrain.focus import FocusError, focused_sampler, manifest_record, save_focus_copy
from captrain.inference import CapturabilityModel
from captrain.model import CapturabilityClassifier
from workflows.config import CONF_DIR, GenerateConfig, RayConfig, robot_config_of


def generation_settings(cfg: GenerateConfig) -> list[GenerationSettings]:
    """One :class:`GenerationSettings` per motion of the config (``all``: the four)."""
    motions = list(MOTIONS) if cfg.motion == "all" else [cfg.motion]
    robot = robot_config_of(cfg.robot)
    for name in ("max_iterations", "torque_slack", "consensus_slack"):
        value = getattr(cfg, name)
        least = 1.0 if name != "max_iterations" else KinoDynamicSettings.min_iterations
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= least):
            raise ValueError(
                f"{name}: {value!r} is not a number >= {least:g}; e.g. {name}="
                f"{getattr(KinoDynamicSettings, name)} (the default)"
            )
    optimizer = KinoDynamicSettings(
        qp_backend=cfg.qp_backend,
        max_iterations=cfg.max_iterations,
        torque_slack=cfg.torque_slack,
        consensus_slack=cfg.consensus_slack,
    )
    capture = CaptureSettings(dt=cfg.dt, optimizer=optimizer)
    return [
        GenerationSettings(
            motion=m,
            samples=cfg.samples,
            seed=cfg.seed,
            robot=robot,
            shard_size=cfg.shard_size,
            capture=capture,
        )
        for m in motions
    ]


def absolute_tracking_uri(uri: str | None, cwd: Path) -> str:
    """The MLflow tracking URI with a relative SQLite path made absolute against ``cwd``
    (``None``: the default store under ``cwd``); server URIs pass unchanged."""
    uri = uri or default_tracking_uri(cwd)
    if uri.startswith("sqlite:///") and not uri.startswith("sqlite:////"):
        uri = f"sqlite:///{(cwd / uri.removeprefix('sqlite:///')).resolve()}"
    return uri


def ensure_experiment(tracking_uri: str, name: str) -> str:
    """Create the MLflow store and the experiment if needed; returns its id.

    Done once in the driver before any worker starts (several processes creating a fresh
    SQLite store at once fail in its schema migration). A local SQLite store keeps its
    artifacts beside the database, in ``artifacts/``.
    """
    artifact_location = None
    db = sqlite_path(tracking_uri)
    if db is not None:
        db.parent.mkdir(parents=True, exist_ok=True)
        artifact_location = (db.parent / "artifacts").as_uri()
    client = mlflow.MlflowClient(tracking_uri)
    experiment: Experiment | None = client.get_experiment_by_name(name)
    if experiment is not None:
        return str(experiment.experiment_id)
    try:
        return str(client.create_experiment(name, artifact_location=artifact_location))
    except MlflowException:  # created meanwhile by another driver
        experiment = client.get_experiment_by_name(name)
        if experiment is None:
            raise
        return str(experiment.experiment_id)


#: The exit status of ``cap-generate`` when Ray's node did not start or the cluster of
#: ``ray.address`` does not answer, sysexits' EX_TEMPFAIL (a temporary failure: the same
#: command may work later, and it resumes);
#: ``scripts/paper_dataset.sh`` tries such a step again.
EXIT_RAY_UNAVAILABLE = 75

#: The start of what Ray raises when the raylet of a node it starts has not registered
#: within a fixed 30 s (``raylet_start_wait_time_s`` in ``ray/_private/node.py``, no setting).
RAY_STARTUP_TIMEOUT = "The current node timed out during startup"


class RayUnavailableError(RuntimeError):
    """Ray's in-process node did not start, or the cluster of ``ray.address`` does not
    answer: nothing was labelled, and the shards already written are kept."""


def check_ray_address(address: str, timeout_s: float = 5.0) -> None:
    """Refuse a ``host:port`` cluster address at which nothing accepts a connection.

    ``ray.init`` itself keeps retrying such an address for many minutes with warnings only
    (more than 5 min, Ray 2.60, 2026-12-25); one TCP connection says at once. ``auto``,
    ``local`` and ``ray://`` (Ray Client) addresses are left to Ray.

    Raises:
        RayUnavailableError: nothing listens at ``address`` (connection refused or timed out).
    """
    if address in ("auto", "local") or "://" in address:
        return
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        return  # not host:port; Ray says what is wrong with it
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as e:
        raise RayUnavailableError(
            f"ray.address: nothing answers at {address} ({e}). Start the cluster's head "
            f"there (`ray start --head --port={port}`), give the address it printed, or "
            "ray.address=auto on a node of the cluster; ray.address=null starts Ray in this "
            "process."
        ) from e


def ray_did_not_start(error: BaseException, cfg: RayConfig) -> RayUnavailableError | None:
    """The clear error for ``ray.init``'s ``error`` when it is Ray's start-up timeout, else
    ``None``. Ray says only that the node "timed out during startup"; on a single machine
    that means its processes got too little CPU in Ray's fixed 30 s (a busy machine, or a job
    lowered to a low priority before it started: docs/benchmarks.md, 2026-12-25)."""
    if RAY_STARTUP_TIMEOUT not in str(error):
        return None
    cpus = "all CPUs" if cfg.num_cpus is None else f"ray.num_cpus={cfg.num_cpus}"
    return RayUnavailableError(
        f"ray: the in-process Ray node ({cpus}) did not start within Ray's fixed 30 s "
        f"({error}). This machine is likely too busy, or this job was lowered to a low CPU "
        "priority before Ray started (lower it once its workers run: scripts/lowered.sh). "
        "Nothing was labelled and the shards already written are kept: run the same command "
        "again when the load allows, and it resumes."
    )


def connect_ray(cfg: RayConfig) -> bool:
    """Start or join Ray as configured; ``True`` when this call started it (then the caller
    shuts it down). An already initialised Ray (a test session, a notebook) is reused.

    Raises:
        RayUnavailableError: Ray's start-up timed out (:func:`ray_did_not_start`), or
            nothing answers at ``ray.address`` (:func:`check_ray_address`).
    """
    if cfg.num_cpus is not None and cfg.num_cpus < 1:
        raise ValueError(
            f"ray.num_cpus: {cfg.num_cpus} is not >= 1; e.g. ray.num_cpus=2, or null for all"
        )
    if ray.is_initialized():
        return False
    env = {"env_vars": dict(WORKER_ENV)}
    if cfg.address is not None:
        check_ray_address(cfg.address)
    try:
        if cfg.address is None:
            ray.init(num_cpus=cfg.num_cpus, include_dashboard=False, runtime_env=env)
        else:
            ray.init(address=cfg.address, runtime_env=env)
    except Exception as e:
        clear = ray_did_not_start(e, cfg)
        if clear is None:
            raise
        raise clear from e
    return True


def run(
    cfg: GenerateConfig,
    *,
    sampler: Sampler | None = None,
    featuriser: Featuriser | None = None,
) -> GenerationSummary:
    """Generate the datasets of ``cfg`` and record the run in MLflow (see the module doc).

    ``cfg.out`` and ``cfg.mlflow.tracking_uri`` should be absolute (:func:`main` makes them
    so). ``sampler`` and ``featuriser`` default to :mod:`capgen.sampling` and
    :mod:`capgen.features`.
    """
    settings = generation_settings(cfg)  # a bad motion/robot/count fails before any work
    if cfg.ray.num_cpus is not None and cfg.ray.num_cpus < 1:
        raise ValueError(
            f"ray.num_cpus: {cfg.ray.num_cpus} is not >= 1; e.g. ray.num_cpus=2, or null for all"
        )
    if cfg.max_in_flight is not None and cfg.max_in_flight < 1:
        raise ValueError(
            f"max_in_flight: {cfg.max_in_flight} is not >= 1; e.g. max_in_flight=4, or null "
            "for twice the cluster's CPUs"
        )
    focus = focus_of(cfg, settings, sampler, featuriser)
    if focus is not None:
        sampler = focus.sampler
    # a source to reuse and the output folders are checked (read only) before anything: a
    # bad one leaves no folder, no store and no run
    check_reuse_sources(settings, cfg.out, cfg.reuse, sampler, featuriser)
    check_output_folders(settings, cfg.out, sampler, featuriser)
    uri = cfg.mlflow.tracking_uri or default_tracking_uri(Path.cwd())
    experiment_id = ensure_experiment(uri, cfg.mlflow.experiment)
    mlflow.set_tracking_uri(uri)
    run_name = cfg.mlflow.run_name or f"generate-{cfg.motion}-{cfg.seed}"
    # The folders are locked first: a second driver on them is refused before it starts Ray,
    # opens a run or ends the live driver's run as stale.
    with folder_locks(cfg.out, [s.motion for s in settings]):
        return _run_locked(cfg, settings, uri, experiment_id, run_name, sampler, featuriser, focus)


@dataclass(frozen=True)
class Focus:
    """A focused generation's sampler, model and manifest record (:mod:`captrain.focus`)."""

    sampler: Sampler
    classifier: CapturabilityClassifier
    record: dict[str, Any]


def focus_of(
    cfg: GenerateConfig,
    settings: list[GenerationSettings],
    sampler: Sampler | None,
    featuriser: Featuriser | None,
) -> Focus | None:
    """The focused sampler of ``cfg.focus`` (``None`` while ``focus.model`` is null).

    The model is loaded without the shipped fallback (a registry URI the registry cannot
    resolve is an error: a dataset must not be focused by another model than the one
    named) and must be of the one motion generated."""
    if cfg.focus.model is None:
        return None
    if len(settings) != 1:
        raise FocusError(
            f"focus.model: a focused generation labels the one motion of its model, not "
            f"motion={cfg.motion}; run cap-generate motion=<motion> per motion"
        )
    motion = settings[0].motion
    try:
        model = CapturabilityModel.load(
            cfg.focus.model,
            tracking_uri=cfg.focus.tracking_uri or cfg.mlflow.tracking_uri,
            fallback=False,
        )
    except CaptrainError as e:
        raise FocusError(f"focus.model: {e}") from e
    focused = focused_sampler(
        sampler or default_sampler(),
        featuriser or default_featuriser(),
        motion,
        model.classifier,
        cfg.focus.candidates,
        cfg.focus.rule,
    )
    record = manifest_record(model, cfg.focus.candidates, cfg.focus.rule, cfg.focus.model)
    return Focus(focused, model.classifier, record)


def _kept_focus_record(motion_dir: Path, record: dict[str, Any]) -> dict[str, Any]:
    """The focus record of a dataset resumed with the same model (e.g. from its copy
    beside the shards) is the first run's: where the model came from stays recorded."""
    with contextlib.suppress(OSError, ValueError):
        previous = json.loads((motion_dir / MANIFEST_NAME).read_text()).get(FOCUS_MANIFEST_KEY)
        if isinstance(previous, dict) and previous.get("model_sha256") == record["model_sha256"]:
            return previous
    return record


def _run_locked(
    cfg: GenerateConfig,
    settings: list[GenerationSettings],
    uri: str,
    experiment_id: str,
    run_name: str,
    sampler: Sampler | None,
    featuriser: Featuriser | None,
    focus: Focus | None = None,
) -> GenerationSummary:
    """:func:`run` once the folders are locked: Ray, the MLflow run, the generation."""
    extra: dict[str, Any] = {
        "generate_config": _plain_config(cfg),
        "generate_motions": [s.motion for s in settings],
    }
    if focus is not None:
        motion_dir = Path(cfg.out) / settings[0].motion
        save_focus_copy(focus.classifier, motion_dir)
        extra[FOCUS_MANIFEST_KEY] = _kept_focus_record(motion_dir, focus.record)
    started_ray = connect_ray(cfg.ray)
    try:
        with mlflow.start_run(experiment_id=experiment_id, run_name=run_name) as run:
            mlflow.log_params(_params(cfg))
            if focus is not None:
                resolved = focus.record["resolved"]
                mlflow.set_tags(
                    {
                        "focus.model_sha256": focus.record["model_sha256"],
                        "focus.model_location": str(resolved["location"]),
                        "focus.model_version": str(resolved["version"]),
                    }
                )
            ended = end_stale_runs(uri, experiment_id, cfg, run.info.run_id)
            if ended:
                mlflow.set_tag("capgen.resumes_runs", ",".join(ended))
            try:
                summary = generate(
                    settings,
                    cfg.out,
                    sampler=sampler,
                    featuriser=featuriser,
                    max_in_flight=cfg.max_in_flight,
                    progress=cfg.progress,
                    manifest_extra=extra,
                    lock=False,
                    reuse=cfg.reuse,
                )
            except BaseException as e:
                _log_partial(Path(cfg.out), settings, sampler, featuriser, e)
                raise
            log_generation_summary(summary)
    finally:
        if started_ray:
            ray.shutdown()
    return summary


#: Tag set on a run that :func:`end_stale_runs` marked ``KILLED``.
ENDED_BY_TAG = "capgen.ended_by"


def end_stale_runs(
    tracking_uri: str, experiment_id: str, cfg: GenerateConfig, current_run_id: str
) -> list[str]:
    """Mark ``KILLED`` the ``RUNNING`` generation runs of the same folder, motion and seed.

    A driver killed with its machine or session never ends its MLflow run, which then shows
    as running for ever. The next generation of the same data is what resumes that run's
    work (the shards it finished are kept), so it ends the stale run, tags it with
    :data:`ENDED_BY_TAG` (this run's id) and returns the ids it ended. Two drivers must not
    write one folder at the same time, so a run found here is not alive.
    """
    client = mlflow.MlflowClient(tracking_uri)
    params = _params(cfg)
    query = " and ".join(
        ["attributes.status = 'RUNNING'"]
        + [f"params.{key} = {_quoted(str(params[key]))}" for key in ("out", "motion", "seed")]
    )
    ended = []
    for stale in client.search_runs([experiment_id], filter_string=query):
        if stale.info.run_id == current_run_id:
            continue
        client.set_tag(stale.info.run_id, ENDED_BY_TAG, current_run_id)
        client.set_terminated(stale.info.run_id, status="KILLED")
        ended.append(stale.info.run_id)
    return ended


def _quoted(value: str) -> str:
    """``value`` as a string literal of an MLflow search filter."""
    return f'"{value}"' if "'" in value else f"'{value}'"


def _plain_config(cfg: GenerateConfig) -> dict[str, Any]:
    """The config as plain JSON data (robot as its full mapping)."""
    plain = asdict(cfg)
    plain["robot"] = asdict(robot_config_of(cfg.robot))
    return plain


def _params(cfg: GenerateConfig) -> dict[str, Any]:
    """Flattened config for MLflow parameters (the robot by name; its full config is in the
    manifests)."""
    return flat_params({**asdict(cfg), "robot": robot_config_of(cfg.robot).name})


def flat_params(plain: Mapping[str, Any]) -> dict[str, Any]:
    """A generation config as plain data (``asdict``, or a manifest's ``generate_config``)
    flattened one level for MLflow parameters: a robot mapping by its name, None as
    ``"null"``."""
    flat: dict[str, Any] = {}
    for key, value in plain.items():
        if key == "robot" and isinstance(value, Mapping):
            value = value.get("name", "null")
        if isinstance(value, Mapping):
            flat.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            flat[key] = value
    return {k: "null" if v is None else v for k, v in flat.items()}


def log_generation_summary(summary: GenerationSummary) -> None:
    """Metrics, manifests and dataset lineage of a finished generation (or repair), on the
    active run."""
    rows = sum(m.rows for m in summary.motions)
    mlflow.log_metrics(
        {
            "samples": rows,
            "samples_computed": summary.computed_samples,
            "shards_computed": sum(len(m.computed) for m in summary.motions),
            "shards_skipped": sum(len(m.skipped) for m in summary.motions),
            "seconds": summary.seconds,
            "samples_per_s": summary.samples_per_s,
        }
    )
    mlflow.set_tag("code_version", summary.code_version)
    for motion in summary.motions:
        _log_motion(motion)


def _log_partial(
    out: Path,
    settings: list[GenerationSettings],
    sampler: Sampler | None,
    featuriser: Featuriser | None,
    error: BaseException,
) -> None:
    """What a failed or interrupted generation finished, on its (then FAILED) run: each
    motion's manifest as written at the failure (the shards it lists are kept and a rerun
    resumes from them) and its rows done; a manifest of another config (the run was refused
    that folder) is not this run's and is left out; the shards that failed and why
    (``failed_shards.txt``, tag ``capgen.failed_shards``). Best effort: the run's own error
    matters more."""
    sampler = sampler or default_sampler()
    featuriser = featuriser or default_featuriser()
    for s in settings:
        path = out / s.motion / MANIFEST_NAME
        try:
            if not path.is_file():
                continue
            manifest = json.loads(path.read_text())
            if manifest.get("config_hash") != config_hash(s, sampler, featuriser):
                continue
            mlflow.log_artifact(str(path), artifact_path=f"manifests/{s.motion}")
            rows = float(manifest.get("totals", {}).get("rows", 0))
            mlflow.log_metric(f"samples_done.{s.motion}", rows)
        except Exception as e:  # the run's own error must not be hidden
            warnings.warn(f"{path}: not logged to MLflow ({e})", RuntimeWarning, stacklevel=2)
    with contextlib.suppress(Exception):
        mlflow.set_tag("capgen.ended_early", "true")
        if isinstance(error, ShardsFailedError):
            mlflow.set_tag("capgen.failed_shards", str(len(error.shards)))
            mlflow.log_text(str(error), "failed_shards.txt")


def _log_motion(motion: MotionSummary) -> None:
    m = motion.motion
    metrics: dict[str, float] = {
        f"captured.{m}": motion.captured,
        f"not_captured.{m}": motion.not_captured,
        f"unlabelled.{m}": motion.unlabelled,
    }
    if motion.captured + motion.not_captured:
        metrics[f"captured_fraction.{m}"] = motion.captured_fraction
    mlflow.log_metrics(metrics)
    mlflow.log_artifact(str(motion.manifest), artifact_path=f"manifests/{m}")
    manifest_sha = file_sha256(motion.manifest)
    mlflow.set_tags(
        {
            f"dataset.{m}": str(motion.motion_dir.resolve()),
            f"dataset.{m}.manifest_sha256": manifest_sha,
            f"config_hash.{m}": motion.config_hash,
        }
    )
    mlflow.log_input(
        manifest_dataset(motion.motion_dir, motion.motion, manifest_sha), context="generation"
    )


def manifest_dataset(motion_dir: Path, motion: str, manifest_sha: str) -> MetaDataset:
    """A motion folder as an MLflow dataset, built from its manifest alone (no data is
    loaded): name ``capgen-<motion>``, source the folder's absolute path, schema the shard
    columns, digest the first 16 hex digits of the manifest's SHA-256. Generation and
    training log the same folder as the same dataset, which links their runs."""
    with (motion_dir / MANIFEST_NAME).open() as stream:
        columns = json.load(stream)["columns"]
    types = {"string": DataType.string, "bool": DataType.boolean, "double": DataType.double}
    schema = Schema([ColSpec(types.get(c["type"], DataType.string), c["name"]) for c in columns])
    with warnings.catch_warnings():  # mlflow registers the local source class twice
        warnings.filterwarnings("ignore", "The specified dataset source can be interpreted")
        source = resolve_dataset_source(str(motion_dir.resolve()))
    return MetaDataset(  # type: ignore[abstract]  # mlflow's own stub; profile is optional
        source, name=f"capgen-{motion}", digest=manifest_sha[:16], schema=schema
    )


def _absolute(cfg: GenerateConfig, cwd: Path) -> GenerateConfig:
    """Relative paths of the config made absolute against ``cwd`` (the caller's folder)."""
    uri = absolute_tracking_uri(cfg.mlflow.tracking_uri, cwd)
    return replace(
        cfg,
        out=str((cwd / cfg.out).resolve()),
        reuse=None if cfg.reuse is None else str((cwd / cfg.reuse).resolve()),
        focus=replace(cfg.focus, model=_absolute_model(cfg.focus.model, cwd)),
        mlflow=replace(cfg.mlflow, tracking_uri=uri),
    )


def _absolute_model(model: str | None, cwd: Path) -> str | None:
    """A model folder made absolute against ``cwd``; a ``models:/`` URI unchanged."""
    if model is None or model.startswith("models:/"):
        return model
    return str((cwd / model).resolve())


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="generate")
def main(dict_cfg: DictConfig) -> None:
    """Hydra entry point: config -> :class:`GenerateConfig` -> :func:`run`."""
    cfg = OmegaConf.to_object(dict_cfg)
    assert isinstance(cfg, GenerateConfig)
    try:
        summary = run(_absolute(cfg, Path(get_original_cwd())))
    except RayUnavailableError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(EXIT_RAY_UNAVAILABLE) from e
    for motion in summary.motions:
        print(
            f"{motion.motion}: {motion.rows} samples in {motion.motion_dir} "
            f"({len(motion.computed)} shards computed, {len(motion.skipped)} kept), "
            f"captured {motion.captured}, not {motion.not_captured}, "
            f"unlabelled {motion.unlabelled}"
        )
        for path in motion.set_aside:
            print(f"  changed on disk since the manifest, set aside and labelled again: {path}")
    print(f"{summary.computed_samples} samples labelled at {summary.samples_per_s:.1f} samples/s")


if __name__ == "__main__":
    main()


__all__ = [
    "ENDED_BY_TAG",
    "EXIT_RAY_UNAVAILABLE",
    "RAY_STARTUP_TIMEOUT",
    "RayUnavailableError",
    "check_ray_address",
    "connect_ray",
    "default_tracking_uri",
    "end_stale_runs",
    "ensure_experiment",
    "focus_of",
    "generation_settings",
    "log_generation_summary",
    "main",
    "ray_did_not_start",
    "run",
]
