"""Loading classifiers for the planner: registry URI, local folders, the shipped fallback,
the feature schema check and batch predictions.

One small model is trained on synthetic capgen-format shards and registered in a real
temporary MLflow SQLite store; the loaded models are compared with the plain MLflow pyfunc.
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import mlflow.pyfunc
import numpy as np
import pandas as pd
import pytest
from model_fixtures import train_small_champion

from capgen.capture.problem import CaptureMotion
from capgen.features import FEATURE_SCHEMA_VERSION, feature_names
from captrain.errors import (
    FeatureSchemaError,
    ModelNotFoundError,
    RegistryUnavailableError,
    ShippedModelError,
)
from captrain.inference import CapturabilityModel
from captrain.model import CapturabilityClassifier, save_classifier
from captrain.shipped import read_shipped
from workflows import ship as ship_cli
from workflows.config import ShipConfig

URI = "models:/capturability-zero_step@champion"


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path]:
    """A tracking URI holding ``capturability-zero_step`` v1 as champion, and a batch."""
    root = tmp_path_factory.mktemp("inference")
    uri, _ = train_small_champion(root, seed=3)
    return uri, root


@pytest.fixture(scope="module")
def empty_store(tmp_path_factory: pytest.TempPathFactory) -> str:
    """A tracking URI of a store with no registered model."""
    return f"sqlite:///{tmp_path_factory.mktemp('empty') / 'mlflow.db'}"


def _batch(n: int = 5) -> np.ndarray:
    rng = np.random.default_rng(0)
    x = np.zeros((n, 8))
    x[:, 2:4] = rng.uniform(-0.08, 0.08, (n, 2))
    x[:, 4] = 0.86
    x[:, 5:7] = rng.uniform(-40.0, 40.0, (n, 2))
    return x


def test_loads_by_registry_uri_and_records_the_version(store: tuple[str, Path]) -> None:
    uri, _ = store
    model = CapturabilityModel.load(URI, tracking_uri=uri)
    assert model.resolved.source == "registry"
    assert (model.resolved.name, model.resolved.version) == ("capturability-zero_step", "1")
    assert model.resolved.location == "models:/capturability-zero_step/1"
    assert model.resolved.run_id
    p = model.predict_proba(_batch())
    assert p.shape == (5,) and np.all((p >= 0.0) & (p <= 1.0))
    assert model.predict_proba(_batch()[0]).shape == (1,)
    same = CapturabilityModel.load("models:/capturability-zero_step/1", tracking_uri=uri)
    assert np.array_equal(same.predict_proba(_batch()), p)
    padded = CapturabilityModel.load("models:/capturability-zero_step/01", tracking_uri=uri)
    assert padded.resolved.location == "models:/capturability-zero_step/1"


def test_shipped_copy_loads_locally_and_as_fallback_like_plain_mlflow(
    store: tuple[str, Path], empty_store: str, tmp_path: Path
) -> None:
    uri, _ = store
    (shipped,) = ship_cli.run(ShipConfig(out=str(tmp_path / "models"), tracking_uri=uri))
    folder = shipped.folder
    assert folder == tmp_path / "models" / "zero_step"  # <shipped_dir>/<motion>
    from_registry = CapturabilityModel.load(URI, tracking_uri=uri)
    registry = from_registry.predict_proba(_batch())
    local = CapturabilityModel.load(folder)
    assert local.resolved.source == "local"
    assert np.allclose(local.predict_proba(_batch()), registry)
    # A registry without the model falls back to the shipped copy, and records the version
    # and run it was shipped from (its registered.json).
    fallback = CapturabilityModel.load(
        URI, tracking_uri=empty_store, shipped_dir=tmp_path / "models"
    )
    assert fallback.resolved.source == "shipped" and fallback.resolved.location == str(folder)
    assert (fallback.resolved.name, fallback.resolved.version) == ("capturability-zero_step", "1")
    assert fallback.resolved.run_id == from_registry.resolved.run_id
    assert np.allclose(fallback.predict_proba(_batch()), registry)
    # The plain MLflow client: a DataFrame of feature columns in, probabilities out.
    pyfunc = mlflow.pyfunc.load_model(str(folder))
    frame = pd.DataFrame(_batch()[:4], columns=list(feature_names(CaptureMotion.ZERO_STEP)))
    assert np.allclose(pyfunc.predict(frame), registry[:4])
    # A folder of another motion's name holding this model is no fallback for that motion.
    shutil.copytree(folder, tmp_path / "models" / "one_step_foot")
    with pytest.raises(ModelNotFoundError, match="is a zero_step model, not one_step_foot"):
        CapturabilityModel.load(
            "models:/capturability-one_step_foot@champion",
            tracking_uri=empty_store,
            shipped_dir=tmp_path / "models",
        )


def test_no_model_anywhere_is_a_clear_error(empty_store: str, tmp_path: Path) -> None:
    empty = empty_store
    with pytest.raises(ModelNotFoundError, match="no shipped model at"):
        CapturabilityModel.load(URI, tracking_uri=empty, shipped_dir=tmp_path)
    with pytest.raises(ModelNotFoundError, match="expected models:/<name>@<alias>"):
        CapturabilityModel.load("models:/a/b/c", tracking_uri=empty)


def test_feature_schema_mismatch_is_a_clear_error(store: tuple[str, Path], tmp_path: Path) -> None:
    uri, _ = store
    good = CapturabilityModel.load(URI, tracking_uri=uri).classifier
    old = CapturabilityClassifier(
        replace(good.spec, feature_schema_version=FEATURE_SCHEMA_VERSION + 1)
    )
    save_classifier(old, tmp_path / "old")
    with pytest.raises(FeatureSchemaError, match="feature_schema_version: feature schema mismatch"):
        CapturabilityModel.load(tmp_path / "old")
    names = ("com_in_foot_x_m", *good.spec.feature_names[1:])
    renamed = CapturabilityClassifier(replace(good.spec, feature_names=names))
    save_classifier(renamed, tmp_path / "renamed")
    with pytest.raises(FeatureSchemaError, match="feature names: feature schema mismatch"):
        CapturabilityModel.load(tmp_path / "renamed")


def test_the_default_registry_is_the_store_the_commands_default_to(
    store: tuple[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``cap-train`` with no ``mlflow.tracking_uri`` writes ``./mlruns/mlflow.db``; a load with
    no ``tracking_uri`` reads that store (not MLflow's own default), else MLFLOW_TRACKING_URI."""
    uri, _ = store
    (tmp_path / "mlruns").mkdir()
    shutil.copy(uri.removeprefix("sqlite:///"), tmp_path / "mlruns" / "mlflow.db")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    model = CapturabilityModel.load(URI, shipped_dir=tmp_path / "no-models")
    assert (model.resolved.source, model.resolved.version) == ("registry", "1")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mlruns"]  # no ./mlflow.db made
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'elsewhere.db'}")
    with pytest.raises(ModelNotFoundError, match=r"elsewhere\.db and no shipped model"):
        CapturabilityModel.load(URI, shipped_dir=tmp_path / "no-models")
    assert not (tmp_path / "elsewhere.db").exists()  # a store that is not there stays so


def test_a_fallback_is_logged_and_only_for_a_registry_without_the_model(
    store: tuple[str, Path],
    empty_store: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
) -> None:
    uri, _ = store
    ship_cli.run(ShipConfig(out=str(tmp_path / "models"), tracking_uri=uri))
    with caplog.at_level("WARNING", logger="captrain.inference"):
        fallback = CapturabilityModel.load(
            URI, tracking_uri=empty_store, shipped_dir=tmp_path / "models"
        )
    assert fallback.resolved.source == "shipped"
    assert f"not in the registry at {empty_store}; loaded the shipped model" in caplog.text
    # A numbered version is the fallback only when the shipped copy is that version.
    assert fallback.resolved.version == "1"
    same = CapturabilityModel.load(
        "models:/capturability-zero_step/1",
        tracking_uri=empty_store,
        shipped_dir=tmp_path / "models",
    )
    assert (same.resolved.source, same.resolved.version) == ("shipped", "1")
    with pytest.raises(ModelNotFoundError, match=r"is capturability-zero_step v1, not v7"):
        CapturabilityModel.load(
            "models:/capturability-zero_step/7",
            tracking_uri=empty_store,
            shipped_dir=tmp_path / "models",
        )
    # A numbered version the registry lacks is an error, not another model.
    with pytest.raises(ModelNotFoundError, match=r"has no version 99 .*\(versions: 1\)"):
        CapturabilityModel.load(
            "models:/capturability-zero_step/99", tracking_uri=uri, shipped_dir=tmp_path / "models"
        )
    # A registry that cannot be read (nothing listens on port 9) is an error, not the
    # shipped model.
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_TIMEOUT", "5")
    with pytest.raises(RegistryUnavailableError, match=r"127\.0\.0\.1:9 could not be read"):
        CapturabilityModel.load(
            URI, tracking_uri="http://127.0.0.1:9", shipped_dir=tmp_path / "models"
        )


def test_a_folder_whose_signature_and_network_disagree_is_named_as_such(
    store: tuple[str, Path], tmp_path: Path
) -> None:
    uri, _ = store
    (shipped,) = ship_cli.run(ShipConfig(out=str(tmp_path / "models"), tracking_uri=uri))
    good = list(feature_names(CaptureMotion.ZERO_STEP))
    spec_edited = tmp_path / "spec" / "zero_step"
    shutil.copytree(shipped.folder, spec_edited)
    spec_file = spec_edited / "artifacts" / "classifier" / "spec.json"
    spec_file.write_text(spec_file.read_text().replace(f'"{good[2]}"', '"com_x"'))
    with pytest.raises(FeatureSchemaError) as info:
        CapturabilityModel.load(spec_edited)
    text = str(info.value)  # the network's names against capgen.features, that side first
    assert "spec.json feature names" in text and "(capgen.features), got" in text
    assert text.index(repr(good[2])) < text.index("(capgen.features)") < text.index("'com_x'")
    signature_edited = tmp_path / "signature" / "zero_step"
    shutil.copytree(shipped.folder, signature_edited)
    mlmodel = signature_edited / "MLmodel"
    mlmodel.write_text(mlmodel.read_text().replace(good[2], "com_x"))
    with pytest.raises(FeatureSchemaError, match="MLmodel signature") as info:
        CapturabilityModel.load(signature_edited)
    assert "(the network's artifacts/classifier/spec.json)" in str(info.value)
    assert "MLmodel and its network disagree" in str(info.value)
    with pytest.raises(ShippedModelError, match="its MLmodel and its network disagree"):
        read_shipped(signature_edited)  # cap-register and cap-ship say so, not "retrain"
