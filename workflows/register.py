"""``cap-register``: register the shipped model folders ``models/<motion>/`` into a registry.

    cap-register models/                         # every models/<motion>/ (= models=models/)
    cap-register models/zero_step                # one folder
    cap-register models/ tracking_uri=http://server:5000 accuracy_floor=0.95

Every folder is checked before anything is registered (:func:`captrain.shipped.read_shipped`:
an MLflow model of a capturability classifier whose feature schema is that of
:mod:`capgen.features`, named after its motion, with the ``metrics.json`` of ``cap-ship``); a bad
folder stops the command naming the folder and the fix, and nothing is registered. Then, per
folder, a run ``register-shipped-<motion>`` (experiment ``captrain``) logs the folder's
params, metrics and dataset hashes and the model files as its ``model`` artifact (so the
version's source is in the artifact store, not a local path), the model is registered as
``capturability-<motion>`` with the version tags of training, and the champion rule
(:func:`captrain.registry.promote_if_better`, floor ``accuracy_floor``) decides whether the
``champion`` alias moves; the run is tagged with the decision and its reason. There is no test
data here to score a champion on, so a champion scored on another test set (or a folder whose
``test_set_sha256`` is the older shard-file hash, like the ``models/zero_step`` shipped before
``test_content_sha256`` existed) is "not comparable" and the alias stays; ``cap-train`` scores
such a champion again on its own test set. A folder whose model a version of its name already
holds (the same model files, version tag ``shipped.files_sha256``,
:func:`captrain.shipped.files_sha256`; or the version and run its ``registered.json`` names)
is not registered again: running the command twice, or on a copy shipped from this registry,
changes nothing. ``accuracy_floor`` must be a
fraction in [0, 1], as for ``cap-train``.

The inverse, registry -> ``models/``, is ``cap-ship``.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import hydra
import mlflow
from hydra.utils import get_original_cwd
from mlflow import MlflowClient
from mlflow.entities.model_registry import ModelVersion
from mlflow.exceptions import MlflowException
from omegaconf import DictConfig, OmegaConf

from capgen.cli_text import override_value
from captrain.errors import ShippedModelError
from captrain.registry import CHAMPION, PromotionDecision, promote_if_better
from captrain.shipped import (
    REGISTERED_FILE,
    TAG_FILES_SHA,
    ShippedModel,
    files_sha256,
    read_shipped,
    redact_uri,
    shipped_folders,
)
from workflows.config import CONF_DIR, RegisterConfig
from workflows.generate import absolute_tracking_uri, default_tracking_uri, ensure_experiment
from workflows.train import FloorError, check_floor

#: Hydra options followed by a value (``--config-name train``): that value is no folder.
_VALUE_OPTIONS = frozenset(
    {"--cfg", "-c", "--package", "-p", "--config-path", "-cp", "--config-name", "-cn"}
    | {"--config-dir", "-cd", "--experimental-rerun"}
)
_INFO_OPTIONS = frozenset({"--info", "-i"})
_INFO_CHOICES = frozenset({"all", "config", "defaults", "defaults-tree", "plugins", "searchpath"})


@dataclass(frozen=True)
class Registration:
    """One registered folder: its version, the run that logged it and the champion decision.
    ``already`` is True when the registry held these files already (:func:`files_sha256`):
    nothing was registered, ``version`` and ``run_id`` are those of the earlier version."""

    shipped: ShippedModel
    name: str
    version: str
    run_id: str
    promotion: PromotionDecision
    already: bool = False


def run(cfg: RegisterConfig) -> list[Registration]:
    """Register every folder of ``cfg.models`` (module doc); paths should be absolute."""
    check_floor(cfg.accuracy_floor)
    uri = cfg.tracking_uri or default_tracking_uri(Path.cwd())
    folders = shipped_folders(Path(cfg.models))
    shipped = [read_shipped(f) for f in folders]  # all checked before any registration
    motions = [s.motion for s in shipped]
    twice = sorted({m for m in motions if motions.count(m) > 1})
    if twice:
        raise ShippedModelError(
            cfg.models,
            f"holds more than one {twice} model",
            "Keep one folder per motion (models/<motion>/)",
        )
    experiment_id = ensure_experiment(uri, cfg.experiment)
    mlflow.set_tracking_uri(uri)
    if mlflow.active_run() is not None:  # a run leaked by a caller would become our parent
        mlflow.end_run("KILLED")
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    return [_register(s, experiment_id, client, cfg.accuracy_floor) for s in shipped]


def _register(
    shipped: ShippedModel, experiment_id: str, client: MlflowClient, floor: float
) -> Registration:
    """One folder: a run that logs it, a registered version with tags, the champion rule;
    nothing when a version of ``name`` holds the same files (:func:`_same_files`)."""
    name = shipped.name
    source = shipped.registered
    digest = files_sha256(shipped.folder)
    earlier = _same_model(client, name, digest, shipped.registered)
    if earlier is not None:
        return _already(shipped, client, earlier)
    with mlflow.start_run(
        experiment_id=experiment_id, run_name=f"register-shipped-{shipped.motion}"
    ) as active:
        run_id = active.info.run_id
        if shipped.params:
            mlflow.log_params(shipped.params)
        mlflow.log_metrics({k: v for k, v in shipped.metrics.items() if v is not None})
        mlflow.set_tags(
            shipped.dataset
            | {"motion": shipped.motion, "shipped.folder": str(shipped.folder)}
            | {f"shipped.{k}": str(source[k]) for k in _SOURCE_KEYS if source.get(k) is not None}
        )
        with tempfile.TemporaryDirectory() as tmp:
            files = Path(tmp) / "model"
            shutil.copytree(
                shipped.folder, files, ignore=shutil.ignore_patterns(REGISTERED_FILE, ".*")
            )
            mlflow.log_artifacts(str(files), artifact_path="model")
        version = mlflow.register_model(
            f"runs:/{run_id}/model", name, tags=shipped.version_tags() | {TAG_FILES_SHA: digest}
        ).version
        promotion = promote_if_better(
            client,
            name,
            str(version),
            shipped.test_accuracy,
            shipped.test_set_sha256,
            floor,
            threshold=shipped.threshold,
        )
        mlflow.set_tags(
            {
                "registered_version": str(version),
                "promotion.promoted": str(promotion.promoted).lower(),
                "promotion.reason": promotion.reason,
            }
        )
    return Registration(shipped, name, str(version), run_id, promotion)


def _same_model(
    client: MlflowClient, name: str, digest: str, source: Mapping[str, Any]
) -> ModelVersion | None:
    """The earliest version of ``name`` that holds this folder's model, if any: one
    registered from a folder with the same model files (tag ``shipped.files_sha256``), or
    the version the folder was shipped from when that is in this registry (same version
    and run as its ``registered.json``: a ``cap-train`` version carries no digest)."""
    try:
        versions = client.search_model_versions(f"name='{name}'")
    except MlflowException:
        return None
    same = [
        v
        for v in versions
        if (v.tags or {}).get(TAG_FILES_SHA) == digest
        or (
            source.get("registered_name") == name
            and str(source.get("version")) == str(v.version)
            and source.get("run_id") is not None
            and source.get("run_id") == v.run_id
        )
    ]
    return min(same, key=lambda v: int(v.version)) if same else None


def _already(shipped: ShippedModel, client: MlflowClient, mv: ModelVersion) -> Registration:
    """The registration of a folder the registry holds already: no run, no version, the
    alias left where it is, and a reason that says so."""
    champion: str | None
    try:
        champion = str(client.get_model_version_by_alias(shipped.name, CHAMPION).version)
    except MlflowException:
        champion = None
    here = (
        "it is the champion"
        if champion == str(mv.version)
        else (f"the champion is v{champion}" if champion else "there is no champion")
    )
    tag = (mv.tags or {}).get(TAG_FILES_SHA)
    why = f"the same model files, {TAG_FILES_SHA} {tag[:12]}" if tag else "shipped from it"
    reason = (
        f"already registered as v{mv.version} ({why}): nothing registered, the alias "
        f"unchanged; {here}"
    )
    decision = PromotionDecision(champion == str(mv.version), reason, champion)
    return Registration(shipped, shipped.name, str(mv.version), mv.run_id or "", decision, True)


#: ``registered.json`` keys copied to the registering run as ``shipped.<key>`` tags.
_SOURCE_KEYS = ("registered_name", "version", "run_id", "tracking_uri")


def positional_to_override(argv: Sequence[str]) -> list[str]:
    """``cap-register models/`` -> ``cap-register models=models/``: a bare argument (no ``=``,
    not an option or an option's value) becomes the override ``models=<arg>``, quoted for
    Hydra when it holds characters outside ``[A-Za-z0-9_./:@+~-]``. One at most."""
    out: list[str] = []
    positional = 0
    skip = False
    for i, arg in enumerate(argv):
        if skip:
            skip = False
            out.append(arg)
            continue
        if arg in _VALUE_OPTIONS:
            skip = True
        elif arg in _INFO_OPTIONS:
            skip = i + 1 < len(argv) and argv[i + 1] in _INFO_CHOICES
        elif not arg.startswith(("-", "~", "+")) and "=" not in arg:
            positional += 1
            if positional > 1:
                raise SystemExit(
                    f"cap-register takes one folder (models/ or models/<motion>), got {arg!r} "
                    "as a second one"
                )
            arg = f"models={override_value(arg)}"
        out.append(arg)
    return out


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="register")
def _main(dict_cfg: DictConfig) -> None:
    """Hydra entry point: config -> :class:`RegisterConfig` -> :func:`run`; a bad folder
    exits with status 1, its error on stderr."""
    cfg = OmegaConf.to_object(dict_cfg)
    assert isinstance(cfg, RegisterConfig)
    cwd = Path(get_original_cwd())
    uri = absolute_tracking_uri(cfg.tracking_uri, cwd)
    models = str((cwd / cfg.models).resolve())
    try:
        check_floor(cfg.accuracy_floor)  # here, so that no later ValueError reads as this
        registrations = run(replace(cfg, models=models, tracking_uri=uri))
    except (ShippedModelError, FloorError) as e:
        print(f"cap-register: nothing registered: {e}", file=sys.stderr)
        sys.exit(1)
    for r in registrations:
        if r.already:
            print(f"{r.shipped.folder}: {r.promotion.reason} ({redact_uri(uri)})")
            continue
        verdict = "champion" if r.promotion.promoted else "not champion"
        print(
            f"registered {r.shipped.folder} as {r.name} v{r.version} (run {r.run_id}, test "
            f"accuracy {r.shipped.test_accuracy:.4f}) in {redact_uri(uri)}"
        )
        print(f"  {verdict}: {r.promotion.reason}")


def main() -> None:
    """Console script ``cap-register``: the positional folder rewritten (see
    :func:`positional_to_override`), then Hydra."""
    sys.argv = [sys.argv[0], *positional_to_override(sys.argv[1:])]
    _main()


if __name__ == "__main__":
    main()


__all__ = ["Registration", "main", "positional_to_override", "run"]
