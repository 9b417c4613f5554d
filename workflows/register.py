"""``cap-register``: copy a registered classifier into the shipped models folder.

    cap-register motion=zero_step               # the champion -> models/capturability-zero_step
    cap-register motion=all version=null out=models

The copy is the MLflow model folder itself, so :class:`captrain.inference.CapturabilityModel`
loads it as its fallback when the registry has no such model.
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import hydra
import mlflow.artifacts
from hydra.utils import get_original_cwd
from mlflow import MlflowClient
from omegaconf import DictConfig, OmegaConf

from captrain.errors import ModelNotFoundError
from captrain.inference import CapturabilityModel
from captrain.registry import champion_version, registered_name
from workflows.config import CONF_DIR, RegisterConfig
from workflows.generate import default_tracking_uri
from workflows.train import motions_of


def run(cfg: RegisterConfig) -> list[Path]:
    """Ship the chosen version of every motion of ``cfg``; returns the folders written."""
    uri = cfg.tracking_uri or default_tracking_uri(Path.cwd())
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    written = []
    for motion in motions_of(cfg.motion):
        name = registered_name(motion)
        version = str(cfg.version) if cfg.version is not None else champion_version(client, name)
        if version is None:
            raise ModelNotFoundError(f"{name} has no champion in {uri}; give version=<n>")
        source = client.get_model_version_download_uri(name, version)
        target = Path(cfg.out) / name
        staging = target.with_name(f".tmp-{name}")
        shutil.rmtree(staging, ignore_errors=True)
        staging.parent.mkdir(parents=True, exist_ok=True)
        downloaded = mlflow.artifacts.download_artifacts(
            artifact_uri=source, dst_path=str(staging), tracking_uri=uri
        )
        CapturabilityModel.load(downloaded)  # refuses a model of another feature schema
        shutil.rmtree(target, ignore_errors=True)
        Path(downloaded).rename(target)
        shutil.rmtree(staging, ignore_errors=True)
        written.append(target)
    return written


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="register")
def main(dict_cfg: DictConfig) -> None:
    """Hydra entry point: config -> :class:`RegisterConfig` -> :func:`run`."""
    cfg = OmegaConf.to_object(dict_cfg)
    assert isinstance(cfg, RegisterConfig)
    cwd = Path(get_original_cwd())
    uri = cfg.tracking_uri or default_tracking_uri(cwd)
    for path in run(replace(cfg, out=str((cwd / cfg.out).resolve()), tracking_uri=uri)):
        print(f"shipped {path}")


if __name__ == "__main__":
    main()


__all__ = ["main", "run"]
