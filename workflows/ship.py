"""``cap-ship``: copy registered classifiers into the shipped models folder ``models/<motion>/``.

    cap-ship motion=zero_step                     # the champion -> models/zero_step/
    cap-ship motion=all                           # the four champions
    cap-ship motion=zero_step version=3 tracking_uri=http://server:5000

Each folder is the MLflow model folder of the registered version (``mlflow.pyfunc.load_model(
"models/zero_step")`` loads it with a plain MLflow client) plus ``metrics.json``,
``params.json``, ``config.yaml`` and ``registered.json`` (the layout of
:mod:`captrain.shipped`). Every motion's version is resolved before anything is written, and
each folder is replaced atomically (an old copy stays until the new one is complete and
checked). :class:`captrain.inference.CapturabilityModel` falls back to these folders when its
registry has no model; ``cap-register models/`` puts them into a registry.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import hydra
from hydra.utils import get_original_cwd
from mlflow import MlflowClient
from mlflow.exceptions import MlflowException
from omegaconf import DictConfig, OmegaConf

from captrain.errors import CaptrainError, ModelNotFoundError
from captrain.registry import registered_name
from captrain.shipped import ShippedModel, redact_uri, ship_version
from workflows.config import CONF_DIR, ShipConfig
from workflows.generate import absolute_tracking_uri, default_tracking_uri
from workflows.train import motions_of


def run(cfg: ShipConfig) -> list[ShippedModel]:
    """Ship the chosen version of every motion of ``cfg``; returns what was written."""
    uri = cfg.tracking_uri or default_tracking_uri(Path.cwd())
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    motions = motions_of(cfg.motion)
    if cfg.version is not None and len(motions) > 1:
        raise ValueError("version=<n> ships one motion; give motion=<motion> with it")
    versions = {m: _version(client, uri, registered_name(m), cfg) for m in motions}
    out = Path(cfg.out)
    return [ship_version(client, uri, registered_name(m), versions[m], out / m) for m in motions]


#: MLflow error codes that mean "no such model, version or alias".
_NOT_FOUND = frozenset({"RESOURCE_DOES_NOT_EXIST", "INVALID_PARAMETER_VALUE", "NOT_FOUND"})


def _version(client: MlflowClient, uri: str, name: str, cfg: ShipConfig) -> str:
    where = redact_uri(uri)
    try:
        if cfg.version is not None:
            return str(client.get_model_version(name, str(cfg.version)).version)
        return str(client.get_model_version_by_alias(name, cfg.alias).version)
    except MlflowException as e:
        if e.error_code not in _NOT_FOUND:
            raise  # a refused connection or a 403 is not a missing model
        what = f"version {cfg.version}" if cfg.version is not None else f"alias @{cfg.alias}"
        raise ModelNotFoundError(
            f"{name} has no {what} in {where}; train it (cap-train), register it "
            "(cap-register), or give version=<n> / tracking_uri=<uri>"
        ) from e


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="ship")
def main(dict_cfg: DictConfig) -> None:
    """Hydra entry point: config -> :class:`ShipConfig` -> :func:`run`; a version that is not
    there exits with status 1 before anything is written; a copy that fails its checks
    exits the same way and leaves its folder as it was (with ``motion=all`` the motions
    before it are already replaced: the guarantee holds folder by folder)."""
    cfg = OmegaConf.to_object(dict_cfg)
    assert isinstance(cfg, ShipConfig)
    cwd = Path(get_original_cwd())
    uri = absolute_tracking_uri(cfg.tracking_uri, cwd)
    try:
        written = run(replace(cfg, out=str((cwd / cfg.out).resolve()), tracking_uri=uri))
    except CaptrainError as e:
        print(f"cap-ship: {e}", file=sys.stderr)
        sys.exit(1)
    for shipped in written:
        r = shipped.registered
        print(
            f"shipped {r.get('registered_name')} v{r.get('version')} (run {r.get('run_id')}, "
            f"test accuracy {shipped.test_accuracy:.4f}) to {shipped.folder}"
        )


if __name__ == "__main__":
    main()


__all__ = ["main", "run"]
