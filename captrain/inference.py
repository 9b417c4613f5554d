"""Loading a trained classifier for the planner, and predicting probabilities of capture.

:meth:`CapturabilityModel.load` takes a registry URI (``models:/capturability-zero_step@champion``
or ``models:/capturability-zero_step/3``) or a local path (an MLflow model folder, or a
folder of :func:`captrain.model.save_classifier`). The registry is ``tracking_uri``, else
``MLFLOW_TRACKING_URI``, else the store every ``cap-*`` command defaults to
(:func:`capgen.tracking.default_tracking_uri`: ``./mlruns/mlflow.db``), so a model trained with
the defaults is found with the defaults. When the registry has no such registered model, or
no version under the alias, the load falls back (with a warning that names the registry) to
the shipped copy ``<shipped_dir>/<motion>`` (for a numbered version, only when that copy is
that version: its ``registered.json``; the motion of the name ``capturability-<motion>``;
default folder: the repository's ``models/``, written by ``cap-ship``, see
``models/README.md``). A registry that cannot be read (a server down, a wrong URI) or a
numbered version that does not exist is an error, never the fallback: either would hand
the planner another model than the one asked for. The loaded model's feature names and
feature schema version must equal those of :mod:`capgen.features` (else
:class:`~captrain.errors.FeatureSchemaError`), and :attr:`CapturabilityModel.resolved`
records what was loaded: for a folder with a ``registered.json`` (a shipped copy), the
registered name, version and run it was shipped from.
"""

from __future__ import annotations

import json
import logging
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import mlflow.artifacts
import numpy as np
import numpy.typing as npt
from mlflow import MlflowClient
from mlflow.exceptions import MlflowException
from mlflow.models import Model

from capgen.capture.problem import CaptureMotion
from capgen.features import FEATURE_SCHEMA_VERSION, feature_names
from capgen.tracking import default_tracking_uri, sqlite_path
from captrain.errors import (
    FeatureSchemaError,
    InconsistentModelError,
    ModelNotFoundError,
    RegistryUnavailableError,
)
from captrain.model import SPEC_FILE, CapturabilityClassifier, FrozenClassifier, load_classifier
from captrain.pyfunc import ARTIFACT_KEY
from captrain.registry import motion_of_registered

_LOG = logging.getLogger(__name__)

SHIPPED_DIR = Path(__file__).resolve().parents[1] / "models"
#: The file of a shipped folder that says where it was shipped from (written by ``cap-ship``).
SHIPPED_RECORD = "registered.json"
_MODELS_URI = re.compile(r"^models:/(?P<name>[^/@]+)(?:@(?P<alias>[^/]+)|/(?P<version>\d+))$")


@dataclass(frozen=True)
class ResolvedModel:
    """Which model a load resolved to.

    Attributes:
        requested: The URI or path asked for.
        source: ``registry``, ``local`` or ``shipped`` (the fallback).
        location: What was loaded: ``models:/<name>/<version>`` or a folder.
        name: Registered name, when known.
        version: Registered version: the one loaded from the registry, or for a shipped
            folder the one it was copied from (its ``registered.json``); else None.
        run_id: MLflow run that logged it, when known.
    """

    requested: str
    source: str
    location: str
    name: str | None = None
    version: str | None = None
    run_id: str | None = None


class CapturabilityModel:
    """A classifier checked against :mod:`capgen.features`, for numpy batches."""

    def __init__(self, classifier: CapturabilityClassifier, resolved: ResolvedModel) -> None:
        check_feature_schema(classifier, resolved.location)
        self.classifier = classifier.eval()
        self.resolved = resolved
        self._frozen = FrozenClassifier(self.classifier)

    @property
    def motion(self) -> str:
        return self.classifier.spec.motion

    @property
    def feature_names(self) -> tuple[str, ...]:
        return self.classifier.spec.feature_names

    def predict_proba(self, features: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Probability of capture of each row of ``features`` ``(n, d)`` (or one row), by the
        :class:`~captrain.model.FrozenClassifier` copy made when the model was loaded."""
        return self._frozen.predict_proba(features)

    @classmethod
    def load(
        cls,
        uri_or_path: str | Path,
        *,
        tracking_uri: str | None = None,
        shipped_dir: Path = SHIPPED_DIR,
        fallback: bool = True,
    ) -> CapturabilityModel:
        """Load by registry URI or local path (see the module doc). With ``fallback=False`` a
        registry URI the registry cannot resolve is a :class:`ModelNotFoundError` instead of
        the shipped copy. A registry version is downloaded into a temporary folder that is
        removed once the model is in memory (nothing is left behind with a remote store)."""
        text = str(uri_or_path)
        match = _MODELS_URI.match(text)
        if match is None:
            if text.startswith("models:/"):
                raise ModelNotFoundError(
                    f"{text}: expected models:/<name>@<alias> or models:/<name>/<version>"
                )
            return cls(_load_folder(Path(text)), _resolved_folder(text, "local", Path(text)))
        name = match["name"]
        uri = resolve_tracking_uri(tracking_uri)
        # "07" is version 7 for every store (SQLite reads it as 7, a tracking server not)
        version = None if match["version"] is None else str(int(match["version"]))
        resolved = _resolve(text, name, match["alias"], version, uri)
        if resolved is None:
            if not fallback:
                raise ModelNotFoundError(f"{text}: not in the registry at {uri}")
            motion = motion_of_registered(name)
            shipped = Path(shipped_dir) / motion
            if not shipped.is_dir():
                raise ModelNotFoundError(
                    f"{text}: not in the registry at {uri} and no shipped model at {shipped}"
                )
            record = _resolved_folder(text, "shipped", shipped, name)
            wanted = version
            if wanted is not None and (record.name, record.version) != (name, wanted):
                raise ModelNotFoundError(
                    f"{text}: not in the registry at {uri}, and the shipped model at {shipped} "
                    f"is {record.name} v{record.version}, not v{wanted}; load "
                    f"models:/{name}@champion, or the folder {shipped} by path"
                )
            model = cls(_load_folder(shipped), record)
            if model.motion != motion:
                raise ModelNotFoundError(
                    f"{text}: the shipped model at {shipped} is a {model.motion} model, not "
                    f"{motion}; ship the right one with `cap-ship motion={motion}`"
                )
            _LOG.warning(
                "%s: not in the registry at %s; loaded the shipped model %s (version %s) "
                "instead (pass tracking_uri= or set MLFLOW_TRACKING_URI for another registry)",
                text,
                uri,
                shipped,
                model.resolved.version,
            )
            return model
        client = MlflowClient(tracking_uri=uri, registry_uri=uri)
        source = client.get_model_version_download_uri(name, str(resolved.version))
        with tempfile.TemporaryDirectory(prefix="capturability-") as tmp:
            local = mlflow.artifacts.download_artifacts(
                artifact_uri=source, dst_path=tmp, tracking_uri=uri
            )
            classifier = _load_folder(Path(local))
        return cls(classifier, resolved)


def resolve_tracking_uri(tracking_uri: str | None) -> str:
    """The registry a load reads: ``tracking_uri``, else ``MLFLOW_TRACKING_URI``, else the
    default store of the ``cap-*`` commands under the current folder."""
    return tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or default_tracking_uri(Path.cwd())


def _resolve(
    requested: str, name: str, alias: str | None, version: str | None, tracking_uri: str
) -> ResolvedModel | None:
    """The registry version a URI stands for; None when the registry has no such registered
    model or nothing under the alias (the fallback's cases). A SQLite store that does not
    exist has none and is not created."""
    db = sqlite_path(tracking_uri)
    if db is not None and not db.is_file():
        return None
    client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
    try:
        client.get_registered_model(name)
    except MlflowException as e:
        if e.error_code == "RESOURCE_DOES_NOT_EXIST":
            return None
        raise _unavailable(requested, tracking_uri, e) from e
    try:
        if alias is not None:
            mv = client.get_model_version_by_alias(name, alias)
        else:
            mv = client.get_model_version(name, str(version))
    except MlflowException as e:
        if alias is not None and e.error_code in {
            "INVALID_PARAMETER_VALUE",
            "RESOURCE_DOES_NOT_EXIST",
        }:
            return None
        if alias is None and e.error_code == "RESOURCE_DOES_NOT_EXIST":
            have = sorted(
                (int(v.version) for v in client.search_model_versions(f"name='{name}'")),
            )
            raise ModelNotFoundError(
                f"{requested}: {name} has no version {version} in the registry at "
                f"{tracking_uri} (versions: {', '.join(map(str, have)) or 'none'})"
            ) from e
        raise _unavailable(requested, tracking_uri, e) from e
    location = f"models:/{name}/{mv.version}"
    return ResolvedModel(requested, "registry", location, name, str(mv.version), mv.run_id)


def _unavailable(requested: str, tracking_uri: str, error: MlflowException) -> Exception:
    """The error of a registry that could not be read (not the fallback's case)."""
    first = str(error).splitlines()[0] if str(error) else type(error).__name__
    return RegistryUnavailableError(
        f"{requested}: the registry at {tracking_uri} could not be read ({first}); start "
        "the tracking server or fix tracking_uri / MLFLOW_TRACKING_URI, or load a model "
        "folder (e.g. models/zero_step) by path"
    )


def _resolved_folder(
    requested: str, source: str, folder: Path, name: str | None = None
) -> ResolvedModel:
    """What a folder is: its ``registered.json`` (if any) gives the name, version and run."""
    record: dict[str, object] = {}
    if (folder / SHIPPED_RECORD).is_file():
        try:
            loaded = json.loads((folder / SHIPPED_RECORD).read_text())
        except (OSError, ValueError):
            loaded = {}
        record = loaded if isinstance(loaded, dict) else {}

    def text(key: str) -> str | None:
        value = record.get(key)
        return None if value is None else str(value)

    return ResolvedModel(
        requested,
        source,
        str(folder),
        text("registered_name") or name,
        text("version"),
        text("run_id"),
    )


def _load_folder(folder: Path) -> CapturabilityClassifier:
    """A classifier from an MLflow pyfunc folder or a :func:`save_classifier` folder.

    An MLflow folder's ``classifier`` artifact is read with this checkout's
    :func:`load_classifier`; its ``python_model.pkl`` is not unpickled (no code from a model
    folder runs here, and a pickle written by another checkout's ``captrain`` cannot shadow
    today's classes)."""
    if (folder / SPEC_FILE).is_file():
        return load_classifier(folder)
    if not (folder / "MLmodel").is_file():
        raise ModelNotFoundError(f"{folder}: neither an MLflow model (MLmodel) nor {SPEC_FILE}")
    model = Model.load(str(folder / "MLmodel"))
    flavor = model.flavors.get("python_function", {})
    artifact = (flavor.get("artifacts") or {}).get(ARTIFACT_KEY) or {}
    path = artifact.get("path") if isinstance(artifact, dict) else None
    if not path or not (folder / path / SPEC_FILE).is_file():
        raise ModelNotFoundError(
            f"{folder}: not a capturability model (its python_function flavour has no "
            f"'{ARTIFACT_KEY}' artifact with a {SPEC_FILE}); log it with cap-train"
        )
    classifier = load_classifier(folder / path)
    check_feature_schema(classifier, str(folder / path / SPEC_FILE))
    signature = model.get_input_schema()
    if signature is not None and tuple(signature.input_names()) != classifier.spec.feature_names:
        raise InconsistentModelError(
            f"{folder} MLmodel signature",
            list(classifier.spec.feature_names),
            signature.input_names(),
            reference=f"the network's {path}/{SPEC_FILE}",
            fix="The folder's MLmodel and its network disagree (edited, or assembled from two "
            "models): log the model again with cap-train, or cap-ship it from the registry.",
        )
    return classifier


def check_feature_schema(classifier: CapturabilityClassifier, where: str) -> None:
    """Raise :class:`FeatureSchemaError` unless the model's inputs are today's features."""
    spec = classifier.spec
    if spec.feature_schema_version != FEATURE_SCHEMA_VERSION:
        raise FeatureSchemaError(
            f"{where} feature_schema_version", FEATURE_SCHEMA_VERSION, spec.feature_schema_version
        )
    expected = feature_names(CaptureMotion(spec.motion))
    if tuple(spec.feature_names) != expected:
        raise FeatureSchemaError(f"{where} feature names", list(expected), list(spec.feature_names))
