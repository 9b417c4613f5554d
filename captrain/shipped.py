"""Shipped models: MLflow model folders ``<models>/<motion>/`` with their metrics and config.

``cap-ship`` writes them from a registry, ``cap-register`` registers them into one, and
:class:`captrain.inference.CapturabilityModel` falls back to them when its registry has no
model. A folder holds:

- the MLflow model files of the registered version (``MLmodel``, ``python_model.pkl``,
  ``artifacts/classifier/`` with ``spec.json`` and the weights, the environment files and a
  two-row input example): ``mlflow.pyfunc.load_model(folder)`` loads it with a plain MLflow
  client, without this project installed (a DataFrame of the signature's feature columns in,
  the probability of capture out; :func:`make_self_contained`);
- ``metrics.json``: ``run_id``, ``metrics`` (every metric of the training run that logged it,
  last value: test accuracy, precision and recall with 95 % Wilson intervals, ROC AUC, Brier
  score, ECE, row counts, ...; non-finite values as ``null``) and ``dataset`` (the run's
  dataset hashes, :data:`captrain.registry.DATASET_HASH_TAGS`, ``test_set_sha256`` included;
  in a folder shipped before ``test_content_sha256`` existed, ``test_set_sha256`` is the older
  hash of the test shard files, not :func:`captrain.data.examples_sha256`);
- ``params.json``: the run's parameters as logged (strings); ``config.yaml``: the same, nested
  at the dots and typed;
- ``registered.json``: where it was copied from (registered name, version, aliases, version
  tags, run id, source, tracking URI without credentials).

A folder is replaced safely: the new copy is completed and checked in a hidden staging
folder beside it, then renamed over the old one (which is kept until then).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import math
import re
import shutil
import sys
import tempfile
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import mlflow.artifacts
import yaml
from mlflow import MlflowClient
from mlflow.entities import Run
from mlflow.entities.model_registry import ModelVersion
from mlflow.models import Model

from capgen.capture.problem import MOTIONS
from captrain.errors import (
    FeatureSchemaError,
    InconsistentModelError,
    ModelNotFoundError,
    ShippedModelError,
)
from captrain.inference import SHIPPED_RECORD, CapturabilityModel
from captrain.pyfunc import WEIGHTS_FORMAT, public_pin, write_python_model
from captrain.registry import (
    DATASET_HASH_TAGS,
    TAG_ACCURACY,
    TAG_TEST_SHA,
    registered_name,
    version_tags,
)

METRICS_FILE = "metrics.json"
PARAMS_FILE = "params.json"
CONFIG_FILE = "config.yaml"
REGISTERED_FILE = SHIPPED_RECORD
#: The files ``cap-ship`` writes beside the MLflow model files.
METADATA_FILES = (METRICS_FILE, PARAMS_FILE, CONFIG_FILE, REGISTERED_FILE)

#: This project's distribution, which a model folder must not require (it is on no index).
PROJECT_DISTRIBUTION = "capture-planner"

_SHIP_FIX = "Write it with `cap-ship motion=<motion>` from a registry that holds the model"


@dataclass(frozen=True)
class ShippedModel:
    """A checked shipped folder.

    Attributes:
        folder: The folder.
        motion: Motion of its classifier.
        feature_schema_version: Feature schema version of its classifier.
        metrics: ``metrics.json`` ``metrics`` (``test_accuracy`` always there).
        dataset: ``metrics.json`` ``dataset`` (``test_set_sha256`` always there).
        params: ``params.json`` (empty when absent).
        registered: ``registered.json`` (empty when absent).
    """

    folder: Path
    motion: str
    feature_schema_version: int
    metrics: dict[str, float | None]
    dataset: dict[str, str]
    params: dict[str, str] = field(default_factory=dict)
    registered: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """The registered name of its motion."""
        return registered_name(self.motion)

    @property
    def test_accuracy(self) -> float:
        value = self.metrics[TAG_ACCURACY]
        assert value is not None  # read_shipped checks it
        return value

    @property
    def test_set_sha256(self) -> str:
        return self.dataset[TAG_TEST_SHA]

    @property
    def threshold(self) -> float | None:
        """The threshold its test accuracy was measured at (``params.json``), if recorded."""
        try:
            return float(self.params["threshold"])
        except (KeyError, ValueError):
            return None

    def version_tags(self) -> dict[str, str]:
        """The tags a registered version of it carries (as training sets them)."""
        return version_tags(
            self.test_accuracy,
            self.test_set_sha256,
            self.motion,
            self.feature_schema_version,
            self.threshold,
        )


def ship_version(
    client: MlflowClient, tracking_uri: str, name: str, version: str, target: Path
) -> ShippedModel:
    """Copy version ``version`` of ``name`` into ``target`` with its metadata (module doc).

    The copy is downloaded, completed and checked (:func:`read_shipped`) in a staging folder
    beside ``target`` before it replaces ``target``; on any error ``target`` is left as it was
    and the staging folder is removed.
    """
    mv = client.get_model_version(name, version)
    if not mv.run_id:
        raise ModelNotFoundError(
            f"{name} v{version} has no run in {redact_uri(tracking_uri)}: its metrics are unknown, "
            "so it cannot be shipped; ship a version logged by cap-train or cap-register"
        )
    run = client.get_run(mv.run_id)
    source = client.get_model_version_download_uri(name, version)
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".ship-{target.name}-", dir=target.parent))
    try:
        folder = Path(
            mlflow.artifacts.download_artifacts(
                artifact_uri=source, dst_path=str(staging / "download"), tracking_uri=tracking_uri
            )
        )
        write_metadata(folder, mv, run, tracking_uri)
        make_self_contained(folder)
        shipped = read_shipped(folder)
        if target.name in MOTIONS and shipped.motion != target.name:
            raise ShippedModelError(
                str(target),
                f"{name} v{version} is a {shipped.motion} model",
                f"Ship it to a folder named {shipped.motion}",
            )
        replace_folder(folder, target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return replace(shipped, folder=target)


def make_self_contained(folder: Path) -> None:
    """Make an MLflow model folder load with a plain MLflow client (no ``capture-planner``).

    Rewrites ``python_model.pkl`` with the wrapper's code pickled by value
    (:func:`captrain.pyfunc.write_python_model`) and drops ``capture-planner`` (on no index)
    from ``requirements.txt`` and ``conda.yaml``, pinning the ``cloudpickle`` that wrote the
    pickle (MLmodel's ``cloudpickle_version`` too); the other pins (mlflow, torch, numpy,
    pandas) are kept as logged, less any local version label
    (:func:`captrain.pyfunc.public_pin`: ``torch==2.13.0+cpu`` -> ``torch==2.13.0``), and
    records ``weights_format`` (:data:`captrain.pyfunc.WEIGHTS_FORMAT`) in the MLmodel
    metadata. The weights and signature are not touched. For folders logged before the
    wrapper was pickled by value; idempotent. Each file is written to a temporary name and
    renamed. A by-value pickle holds bytecode, so a folder whose ``python_version`` is of
    another CPython minor version than this interpreter is refused (run it from a venv of
    that version)."""
    folder = Path(folder)
    if not (folder / "MLmodel").is_file():
        raise ShippedModelError(
            str(folder), "not an MLflow model folder (no MLmodel file)", _SHIP_FIX
        )
    mlmodel = Model.load(str(folder / "MLmodel"))
    flavor = mlmodel.flavors.get("python_function", {})
    logged_python = str(flavor.get("python_version", ""))
    running = f"{sys.version_info.major}.{sys.version_info.minor}"
    if logged_python.split(".")[:2] != running.split("."):
        raise ShippedModelError(
            str(folder),
            f"its python_version is {logged_python or 'not recorded'}, this interpreter is "
            f"{running}: a by-value pickle written here would not load there",
            f"Run make_self_contained from a Python {logged_python or '<its version>'} venv",
        )
    version = importlib.metadata.version("cloudpickle")
    metadata = mlmodel.metadata or {}
    if metadata.get("weights_format") != WEIGHTS_FORMAT or flavor.get("cloudpickle_version") != (
        version
    ):
        mlmodel.metadata = {**metadata, "weights_format": WEIGHTS_FORMAT}
        flavor["cloudpickle_version"] = version
        mlmodel_tmp = folder / ".MLmodel.tmp"
        mlmodel.save(str(mlmodel_tmp))
        mlmodel_tmp.replace(folder / "MLmodel")
    pickle_tmp = folder / ".python_model.pkl.tmp"
    write_python_model(pickle_tmp)
    pickle_tmp.replace(folder / "python_model.pkl")
    pin = f"cloudpickle=={version}"
    requirements = folder / "requirements.txt"
    if requirements.is_file():
        lines = _model_pins(requirements.read_text().splitlines(), pin)
        _replace_text(requirements, "".join(f"{line}\n" for line in lines))
    conda = folder / "conda.yaml"
    if conda.is_file():
        env = yaml.safe_load(conda.read_text())
        for dep in env.get("dependencies", []) if isinstance(env, dict) else []:
            if isinstance(dep, dict) and isinstance(dep.get("pip"), list):
                dep["pip"] = _model_pins([str(x) for x in dep["pip"]], pin)
        _replace_text(conda, yaml.safe_dump(env, sort_keys=False, default_flow_style=False))


def _model_pins(lines: list[str], cloudpickle_pin: str) -> list[str]:
    """``lines`` of pip requirements without this project's and without local version labels
    (:func:`captrain.pyfunc.public_pin`), with ``cloudpickle_pin`` in place of any
    cloudpickle line (after mlflow's, else first)."""

    def name(line: str) -> str:
        return re.split(r"[<>=!~\[; ]", line.strip(), maxsplit=1)[0].lower().replace("_", "-")

    kept = [
        public_pin(line.strip())
        for line in lines
        if line.strip() and name(line) not in (PROJECT_DISTRIBUTION, "cloudpickle")
    ]
    kept.insert(1 if kept and name(kept[0]) == "mlflow" else 0, cloudpickle_pin)
    return kept


def _replace_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def write_metadata(folder: Path, mv: ModelVersion, run: Run, tracking_uri: str) -> None:
    """Write the metadata files of the module doc into ``folder``."""
    tags = dict(mv.tags or {})
    metrics: dict[str, float | None] = {
        k: (float(v) if math.isfinite(v) else None) for k, v in sorted(run.data.metrics.items())
    }
    if TAG_ACCURACY not in metrics and TAG_ACCURACY in tags:
        metrics[TAG_ACCURACY] = float(tags[TAG_ACCURACY])
    dataset = {k: run.data.tags[k] for k in DATASET_HASH_TAGS if k in run.data.tags}
    if TAG_TEST_SHA not in dataset and TAG_TEST_SHA in tags:
        dataset[TAG_TEST_SHA] = tags[TAG_TEST_SHA]
    # a tracking URI may carry user:password@; the shipped files go into git
    params = {k: redact_uri(v) if "://" in v else v for k, v in sorted(run.data.params.items())}
    _write_json(
        folder / METRICS_FILE, {"run_id": run.info.run_id, "metrics": metrics, "dataset": dataset}
    )
    _write_json(folder / PARAMS_FILE, params)
    header = (
        f"# Parameters of MLflow run {run.info.run_id}, nested at the dots and typed\n"
        f"# (as logged, strings, in {PARAMS_FILE}).\n"
    )
    body = yaml.safe_dump(nested_config(params), sort_keys=True, default_flow_style=False)
    (folder / CONFIG_FILE).write_text(header + body)
    record = {
        "registered_name": mv.name,
        "version": str(mv.version),
        "aliases": sorted(mv.aliases or []),
        "tags": dict(sorted(tags.items())),
        "run_id": mv.run_id,
        "source": mv.source,
        "tracking_uri": redact_uri(tracking_uri),
    }
    _write_json(folder / REGISTERED_FILE, record)


def read_shipped(folder: Path) -> ShippedModel:
    """Check a shipped folder and read its metadata; :class:`ShippedModelError` names what is
    wrong and the fix (not a folder, not an MLflow model, not a capturability model, a feature
    schema other than :mod:`capgen.features`, a motion other than its name, no metrics)."""
    folder = Path(folder)
    where = str(folder)
    if not folder.is_dir():
        raise ShippedModelError(where, "no such folder", _SHIP_FIX)
    if not (folder / "MLmodel").is_file():
        raise ShippedModelError(where, "not an MLflow model folder (no MLmodel file)", _SHIP_FIX)
    try:
        model = CapturabilityModel.load(folder)
    except InconsistentModelError as e:
        raise ShippedModelError(
            where,
            f"its MLmodel and its network disagree ({e})",
            "Ship it again from the registry (cap-ship), which writes both from one version",
        ) from e
    except FeatureSchemaError as e:
        raise ShippedModelError(
            where,
            f"its feature schema is not the one of capgen.features ({e})",
            "Ship a model trained on data of the current feature schema (cap-train, then "
            "cap-ship), or register it from the code version it was trained with",
        ) from e
    except Exception as e:  # unpickling a foreign model can raise anything
        raise ShippedModelError(
            where, f"not a loadable capturability model ({type(e).__name__}: {e})", _SHIP_FIX
        ) from e
    if folder.name in MOTIONS and model.motion != folder.name:
        raise ShippedModelError(
            where,
            f"the folder is named {folder.name} but holds a {model.motion} model",
            f"Move it to a folder named {model.motion}",
        )
    metrics_doc = _read_json(folder / METRICS_FILE)
    metrics = metrics_doc.get("metrics") if isinstance(metrics_doc, dict) else None
    dataset = metrics_doc.get("dataset") if isinstance(metrics_doc, dict) else None
    accuracy = metrics.get(TAG_ACCURACY) if isinstance(metrics, dict) else None
    test_sha = dataset.get(TAG_TEST_SHA) if isinstance(dataset, dict) else None
    if not isinstance(accuracy, int | float) or not isinstance(test_sha, str):
        raise ShippedModelError(
            where,
            f"{METRICS_FILE} is missing or lacks metrics.{TAG_ACCURACY} and "
            f"dataset.{TAG_TEST_SHA} (the champion rule needs both)",
            _SHIP_FIX,
        )
    assert isinstance(metrics, dict) and isinstance(dataset, dict)
    params = _read_json(folder / PARAMS_FILE)
    registered = _read_json(folder / REGISTERED_FILE)
    return ShippedModel(
        folder=folder,
        motion=model.motion,
        feature_schema_version=model.classifier.spec.feature_schema_version,
        metrics={str(k): None if v is None else float(v) for k, v in metrics.items()},
        dataset={str(k): str(v) for k, v in dataset.items()},
        params={str(k): str(v) for k, v in params.items()} if isinstance(params, dict) else {},
        registered=registered if isinstance(registered, dict) else {},
    )


#: Version tag of a registered shipped folder: :func:`files_sha256` of the folder.
TAG_FILES_SHA = "shipped.files_sha256"


def files_sha256(folder: Path) -> str:
    """SHA-256 of a model folder's MLflow model files (their relative paths and bytes, in
    sorted order): not the metadata ``cap-ship`` writes from the version's run
    (:data:`METADATA_FILES`, which name that run and so differ between two registries
    holding the same model), nor hidden files. The same model, shipped from any registry,
    has the same digest, so that ``cap-register`` sees it is registered already."""
    digest = hashlib.sha256()
    for path in sorted(p for p in Path(folder).rglob("*") if p.is_file()):
        relative = path.relative_to(folder)
        if relative.as_posix() in METADATA_FILES or any(
            part.startswith(".") for part in relative.parts
        ):
            continue
        digest.update(relative.as_posix().encode() + b"\0")
        digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


def shipped_folders(path: Path) -> list[Path]:
    """The model folders ``path`` stands for: itself when it is one (has ``MLmodel``), else
    its visible sub-folders (``models/`` -> ``models/zero_step``, ...), sorted."""
    path = Path(path)
    if (path / "MLmodel").is_file():
        return [path]
    fix = (
        "Give the folder of shipped models (`cap-register models/`) or one model folder "
        "(`cap-register models/zero_step`); write them with `cap-ship`"
    )
    if not path.is_dir():
        raise ShippedModelError(str(path), "no such folder", fix)
    folders = sorted(p for p in path.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not folders:
        raise ShippedModelError(str(path), "holds no model folders", fix)
    return folders


def replace_folder(new: Path, target: Path) -> None:
    """Rename the complete folder ``new`` to ``target`` (same filesystem). An old ``target``
    is moved aside first and deleted only once ``new`` is in place (restored on failure), so
    the old copy is kept until the new one is complete; between the two renames ``target`` is
    briefly absent (a loader then falls back or fails; it never reads a half-written copy)."""
    old = None
    if target.exists():
        old = target.with_name(f".old-{target.name}-{uuid.uuid4().hex[:8]}")
        target.rename(old)
    try:
        new.rename(target)
    except BaseException as error:
        if old is not None:
            try:
                old.rename(target)
            except OSError as restore:
                raise ShippedModelError(
                    str(target),
                    f"could not put the new copy in place ({error}) nor the old one back "
                    f"({restore})",
                    f"the previous copy is in {old}; rename it to {target.name}",
                ) from error
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def nested_config(params: Mapping[str, str]) -> dict[str, Any]:
    """Flat MLflow params (``mlflow.experiment``) as a nested mapping of typed values."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        *parents, leaf = key.split(".")
        node = out
        for part in parents:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):  # a leaf of that name already: keep the key flat
                node, leaf = out, key
                break
            node = child
        node[leaf] = _typed(value)
    return out


def _typed(value: str) -> Any:
    """``"0.003"`` -> 0.003, ``"[32, 32]"`` -> [32, 32], ``"null"`` -> None, ``"True"`` ->
    True; anything else stays the string."""
    for parse in (json.loads, yaml.safe_load):
        try:
            parsed = parse(value)
        except (ValueError, yaml.YAMLError):
            continue
        if parsed is None or isinstance(parsed, bool | int | float | list):
            return parsed
        return value
    return value


def redact_uri(uri: str) -> str:
    """``uri`` without a ``user:password@`` part."""
    parts = urlsplit(uri)
    if "@" not in parts.netloc:
        return uri
    return urlunsplit(parts._replace(netloc=parts.netloc.rsplit("@", 1)[1]))


def _write_json(path: Path, value: object) -> None:
    path.write_text(json.dumps(value, indent=1, sort_keys=False, allow_nan=False) + "\n")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


__all__ = [
    "CONFIG_FILE",
    "METADATA_FILES",
    "METRICS_FILE",
    "PARAMS_FILE",
    "REGISTERED_FILE",
    "ShippedModel",
    "nested_config",
    "read_shipped",
    "redact_uri",
    "replace_folder",
    "ship_version",
    "shipped_folders",
    "write_metadata",
]
