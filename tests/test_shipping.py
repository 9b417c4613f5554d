"""Shipped models: ``cap-ship`` (registry -> ``models/<motion>/``) and ``cap-register``
(``models/`` -> registry), the folder layout, plain-MLflow loading in a fresh process, the
champion rule on registration, refused folders and the positional ``cap-register models/``.

One small model is trained on synthetic capgen-format shards into a real temporary MLflow
SQLite store (no mocks); every registry below is a fresh SQLite store in ``tmp_path``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cloudpickle
import numpy as np
import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir
from mlflow import MlflowClient
from model_fixtures import train_small_champion
from omegaconf import OmegaConf
from plain_client import run_plain_client

from captrain.errors import ModelNotFoundError, ShippedModelError
from captrain.inference import CapturabilityModel
from captrain.pyfunc import (
    SELF_CONTAINED_MODULES,
    WEIGHTS_FORMAT,
    CapturabilityPyfunc,
    pickled_by_value,
    write_python_model,
)
from captrain.registry import CHAMPION, TAG_ACCURACY, TAG_TEST_SHA, registered_name
from captrain.shipped import METADATA_FILES, make_self_contained, read_shipped
from workflows import register as register_cli
from workflows import ship as ship_cli
from workflows.config import CONF_DIR, RegisterConfig, ShipConfig

NAME = registered_name("zero_step")
URI = f"models:/{NAME}@{CHAMPION}"
BATCH = np.array(
    [
        [0.0, 0.085, 0.03, 0.1, 0.86, 20.0, -5.0, 0.0],
        [0.0, 0.085, -0.05, 0.06, 0.86, -30.0, 10.0, 0.0],
    ]
)


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, str]:
    """A tracking URI holding ``capturability-zero_step`` v1 as champion, and its run id."""
    uri, outcome = train_small_champion(tmp_path_factory.mktemp("ship-source"), seed=5)
    assert outcome.result.test.accuracy >= 0.9  # above cap-register's default floor
    return uri, outcome.run_id


@pytest.fixture(scope="module")
def models(source: tuple[str, str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A shipped models folder (``<models>/zero_step``) shipped from ``source``; read only."""
    out = tmp_path_factory.mktemp("shipped") / "models"
    ship_cli.run(ShipConfig(out=str(out), tracking_uri=source[0]))
    return out


def _fresh(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'registry.db'}"


# --- cap-ship ----------------------------------------------------------------------------------


def test_ship_writes_a_small_folder_with_metadata_that_plain_mlflow_loads(
    source: tuple[str, str], tmp_path: Path
) -> None:
    uri, run_id = source
    out = tmp_path / "models"
    (shipped,) = ship_cli.run(ShipConfig(out=str(out), tracking_uri=uri))
    folder = out / "zero_step"
    assert shipped.folder == folder and sorted(p.name for p in out.iterdir()) == ["zero_step"]
    assert {"MLmodel", "python_model.pkl", *METADATA_FILES} <= {p.name for p in folder.iterdir()}
    assert sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) < 1_000_000

    client = MlflowClient(uri, uri)
    run = client.get_run(run_id)
    tags = client.get_model_version(NAME, "1").tags
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["run_id"] == run_id
    assert metrics["metrics"] == pytest.approx(run.data.metrics)
    for name in ("test_accuracy_ci95_lo", "test_precision", "test_recall_ci95_hi", "test_ece"):
        assert name in metrics["metrics"]
    assert {"test_roc_auc", "test_brier"} <= set(metrics["metrics"])
    assert metrics["dataset"][TAG_TEST_SHA] == tags[TAG_TEST_SHA]
    assert metrics["dataset"]["dataset_manifest_sha256"] == run.data.tags["dataset_manifest_sha256"]
    assert repr(metrics["metrics"][TAG_ACCURACY]) == tags[TAG_ACCURACY]
    registered = json.loads((folder / "registered.json").read_text())
    assert (registered["registered_name"], registered["version"]) == (NAME, "1")
    assert registered["run_id"] == run_id and registered["tracking_uri"] == uri
    assert registered["aliases"] == [CHAMPION]
    assert json.loads((folder / "params.json").read_text()) == run.data.params
    config = yaml.safe_load((folder / "config.yaml").read_text())
    assert config["hidden"] == [16, 16] and config["learning_rate"] == 0.003
    assert config["mlflow"]["experiment"] == "captrain" and config["mlflow"]["run_name"] is None
    requirements = (folder / "requirements.txt").read_text().splitlines()
    assert not any("+" in r for r in requirements)  # no index serves a local version
    metadata = yaml.safe_load((folder / "MLmodel").read_text())["metadata"]
    assert metadata["weights_format"] == WEIGHTS_FORMAT
    assert {r.split("==")[0] for r in requirements} == {
        "mlflow",
        "cloudpickle",
        "torch",
        "numpy",
        "pandas",
    }

    # A plain MLflow client in a fresh process, outside the repository and without this
    # project's packages: the signature's columns in, probabilities out.
    code = (
        "import json, sys, mlflow.pyfunc, pandas as pd\n"
        "m = mlflow.pyfunc.load_model(sys.argv[1])\n"
        "names = m.metadata.get_input_schema().input_names()\n"
        "frame = pd.DataFrame(json.loads(sys.argv[2]), columns=names)\n"
        "print(json.dumps([float(p) for p in m.predict(frame)]))\n"
    )
    done = run_plain_client(code, [str(folder), json.dumps(BATCH.tolist())], tmp_path)
    assert done.returncode == 0, done.stderr
    p = np.array(json.loads(done.stdout.strip().splitlines()[-1]))
    assert p.shape == (2,) and np.all((p >= 0.0) & (p <= 1.0))
    registry = CapturabilityModel.load(URI, tracking_uri=uri).predict_proba(BATCH)
    assert np.allclose(p, registry)


_PLAIN_PREDICT = (
    "import json, sys, mlflow.pyfunc, pandas as pd\n"
    "m = mlflow.pyfunc.load_model(sys.argv[1])\n"
    "names = m.metadata.get_input_schema().input_names()\n"
    "frame = pd.DataFrame(json.loads(sys.argv[2]), columns=names)\n"
    "print(json.dumps([float(p) for p in m.predict(frame)]))\n"
)


def test_make_self_contained_mends_a_folder_whose_wrapper_was_pickled_by_name(
    models: Path, tmp_path: Path
) -> None:
    """A folder written before the wrapper was pickled by value (``python_model.pkl`` names
    ``captrain.pyfunc``, ``requirements.txt`` pins capture-planner, as the first shipped
    models did) fails on a plain client; :func:`make_self_contained` mends it in place."""
    folder = tmp_path / "zero_step"
    shutil.copytree(models / "zero_step", folder)
    with open(folder / "python_model.pkl", "wb") as f:
        cloudpickle.dump(CapturabilityPyfunc(), f)  # by name: what MLflow wrote before
    pins = (
        "mlflow==3.18.0\ntorch==2.13.0+cpu\nnumpy==2.4.6\npandas==3.1.2\n"
        "capture-planner==0.1.0\ncloudpickle==0.0.1\n"  # a stale pin is replaced
    )
    (folder / "requirements.txt").write_text(pins)
    conda = yaml.safe_load((folder / "conda.yaml").read_text())
    conda["dependencies"][-1]["pip"] = pins.split()
    (folder / "conda.yaml").write_text(yaml.safe_dump(conda))
    weights = (folder / "artifacts" / "classifier" / "classifier.pt").read_bytes()
    mlmodel = yaml.safe_load((folder / "MLmodel").read_text())
    del mlmodel["metadata"]["weights_format"]  # not recorded before
    (folder / "MLmodel").write_text(yaml.safe_dump(mlmodel))
    batch = json.dumps(BATCH.tolist())

    old = run_plain_client(_PLAIN_PREDICT, [str(folder), batch], tmp_path)
    assert old.returncode != 0 and "No module named 'captrain" in old.stderr

    make_self_contained(folder)
    make_self_contained(folder)  # idempotent
    done = run_plain_client(_PLAIN_PREDICT, [str(folder), batch], tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    p = json.loads(done.stdout.strip().splitlines()[-1])
    assert np.allclose(p, CapturabilityModel.load(str(folder)).predict_proba(BATCH))
    assert (folder / "requirements.txt").read_text().splitlines() == [
        "mlflow==3.18.0",
        f"cloudpickle=={cloudpickle.__version__}",
        "torch==2.13.0",
        "numpy==2.4.6",
        "pandas==3.1.2",
    ]
    pip = yaml.safe_load((folder / "conda.yaml").read_text())["dependencies"][-1]["pip"]
    assert "capture-planner==0.1.0" not in pip and pip[1].startswith("cloudpickle==")
    assert (folder / "artifacts" / "classifier" / "classifier.pt").read_bytes() == weights
    mended = yaml.safe_load((folder / "MLmodel").read_text())
    assert mended["metadata"]["weights_format"] == WEIGHTS_FORMAT
    assert mended["signature"] == mlmodel["signature"]
    assert not list(folder.glob(".*.tmp"))
    with pytest.raises(ShippedModelError, match="no MLmodel"):
        make_self_contained(tmp_path / "nowhere")
    # bytecode in the pickle: a folder of another CPython minor version is refused, untouched
    other = tmp_path / "other_python"
    shutil.copytree(folder, other)
    text = (other / "MLmodel").read_text()
    (other / "MLmodel").write_text(text.replace("python_version: 3.", "python_version: 2."))
    before = (other / "python_model.pkl").read_bytes()
    with pytest.raises(ShippedModelError, match=r"python_version is 2\."):
        make_self_contained(other)
    assert (other / "python_model.pkl").read_bytes() == before


def test_a_model_folder_without_a_classifier_artifact_is_refused(
    models: Path, tmp_path: Path
) -> None:
    """The planner reads the ``classifier`` artifact and never unpickles: an MLflow folder
    without one is not a capturability model, named."""
    folder = tmp_path / "zero_step"
    shutil.copytree(models / "zero_step", folder)
    mlmodel = yaml.safe_load((folder / "MLmodel").read_text())
    del mlmodel["flavors"]["python_function"]["artifacts"]
    (folder / "MLmodel").write_text(yaml.safe_dump(mlmodel))
    with pytest.raises(ModelNotFoundError, match=r"not a capturability model.*'classifier'"):
        CapturabilityModel.load(str(folder))


def test_pickled_by_value_nests_and_keeps_a_callers_registration(tmp_path: Path) -> None:
    import captrain.errors

    assert not cloudpickle.list_registry_pickle_by_value() & set(SELF_CONTAINED_MODULES)
    cloudpickle.register_pickle_by_value(captrain.errors)  # the caller's own
    try:
        with pickled_by_value():
            write_python_model(tmp_path / "inner.pkl")  # nested: registers nothing twice
            assert set(SELF_CONTAINED_MODULES) <= cloudpickle.list_registry_pickle_by_value()
        assert cloudpickle.list_registry_pickle_by_value() & set(SELF_CONTAINED_MODULES) == {
            "captrain.errors"
        }
    finally:
        cloudpickle.unregister_pickle_by_value(captrain.errors)
    with pytest.raises(RuntimeError), pickled_by_value():
        raise RuntimeError("log_model failed")
    assert not cloudpickle.list_registry_pickle_by_value() & set(SELF_CONTAINED_MODULES)


def test_reship_replaces_the_folder_and_a_failed_ship_keeps_the_old_one(
    source: tuple[str, str], tmp_path: Path
) -> None:
    uri, _ = source
    out = tmp_path / "models"
    ship_cli.run(ShipConfig(out=str(out), tracking_uri=uri))
    (out / "zero_step" / "stale.txt").write_text("from an older copy")
    ship_cli.run(ShipConfig(out=str(out), version=1, tracking_uri=uri))
    assert not (out / "zero_step" / "stale.txt").exists()
    (out / "zero_step" / "stale.txt").write_text("kept")
    with pytest.raises(ModelNotFoundError, match="has no version 99"):
        ship_cli.run(ShipConfig(out=str(out), version=99, tracking_uri=uri))
    with pytest.raises(ModelNotFoundError, match="capturability-one_step_foot has no alias"):
        ship_cli.run(ShipConfig(motion="all", out=str(out), tracking_uri=uri))
    assert (out / "zero_step" / "stale.txt").read_text() == "kept"
    assert sorted(p.name for p in out.iterdir()) == ["zero_step"]  # no staging left behind
    read_shipped(out / "zero_step")


# --- cap-register ------------------------------------------------------------------------------


def test_register_into_a_fresh_store_tags_and_crowns_then_the_rule_decides_again(
    source: tuple[str, str], models: Path, tmp_path: Path
) -> None:
    uri = _fresh(tmp_path)
    (first,) = register_cli.run(RegisterConfig(models=str(models), tracking_uri=uri))
    assert (first.name, first.version) == (NAME, "1")
    assert first.promotion.promoted and "no champion yet" in first.promotion.reason

    client = MlflowClient(uri, uri)
    original = MlflowClient(source[0], source[0]).get_model_version(NAME, "1").tags
    mv = client.get_model_version(NAME, "1")
    assert {k: mv.tags[k] for k in original} == original  # accuracy, test set, motion, schema
    assert str(client.get_model_version_by_alias(NAME, CHAMPION).version) == "1"
    assert mv.run_id == first.run_id and str(models) not in mv.source
    assert mv.source.startswith((tmp_path / "artifacts").as_uri())  # in the artifact store
    run = client.get_run(first.run_id)
    assert run.info.run_name == "register-shipped-zero_step"
    assert client.get_experiment(run.info.experiment_id).name == "captrain"
    assert run.data.metrics[TAG_ACCURACY] == first.shipped.test_accuracy
    assert run.data.tags["shipped.version"] == "1" and run.data.tags["shipped.run_id"] == source[1]
    assert run.data.tags["promotion.promoted"] == "true"
    model = CapturabilityModel.load(URI, tracking_uri=uri)
    assert model.resolved.version == "1"
    local = CapturabilityModel.load(models / "zero_step")
    assert np.allclose(model.predict_proba(BATCH), local.predict_proba(BATCH))

    # The same folder again (alone or with models/): the registry holds these files, so
    # nothing is registered, no run is logged and the alias stays.
    runs = len(client.search_runs([run.info.experiment_id]))
    for again in (models / "zero_step", models):
        (same,) = register_cli.run(RegisterConfig(models=str(again), tracking_uri=uri))
        assert same.already and (same.version, same.run_id) == ("1", first.run_id)
        assert same.promotion.promoted and "already registered as v1" in same.promotion.reason
    assert len(client.search_model_versions(f"name='{NAME}'")) == 1
    assert len(client.search_runs([run.info.experiment_id])) == runs
    assert str(client.get_model_version_by_alias(NAME, CHAMPION).version) == "1"

    # Another folder with the same accuracy on the same test set: a new version, and the
    # rule ("at least the champion's") moves the alias to it.
    other = _copy_with_params(models, tmp_path / "other", 1e-6, note="retrained")
    (second,) = register_cli.run(RegisterConfig(models=str(other), tracking_uri=uri))
    assert second.version == "2" and second.promotion.promoted and not second.already
    assert "at least champion v1" in second.promotion.reason
    assert str(client.get_model_version_by_alias(NAME, CHAMPION).version) == "2"
    # A floor above its accuracy: registered, but the champion stays.
    third_folder = _copy_with_params(models, tmp_path / "third", 2e-6, note="third")
    (third,) = register_cli.run(
        RegisterConfig(models=str(third_folder), tracking_uri=uri, accuracy_floor=1.0)
    )
    assert first.shipped.test_accuracy < 1.0
    assert third.version == "3" and not third.promotion.promoted
    assert "below the floor" in third.promotion.reason
    assert str(client.get_model_version_by_alias(NAME, CHAMPION).version) == "2"
    # A floor that is no fraction is refused before anything is registered.
    for floor in (90.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match=r"accuracy_floor: .* not a fraction in \[0, 1\]"):
            register_cli.run(
                RegisterConfig(models=str(other), tracking_uri=uri, accuracy_floor=floor)
            )
    assert len(client.search_model_versions(f"name='{NAME}'")) == 3

    # Round trip: shipping from this registry gives back the same metrics and hashes.
    (again,) = ship_cli.run(ShipConfig(out=str(tmp_path / "again"), tracking_uri=uri))
    assert again.metrics == pytest.approx(first.shipped.metrics)
    assert again.dataset == first.shipped.dataset
    assert again.registered["version"] == "2"
    # ... and that copy (its metadata names this registry's run, not the training run) is
    # the same model: registering it again changes nothing, here or in its first registry.
    (same,) = register_cli.run(RegisterConfig(models=str(again.folder), tracking_uri=uri))
    assert same.already and same.version == "2"
    assert len(client.search_model_versions(f"name='{NAME}'")) == 3
    (home,) = register_cli.run(RegisterConfig(models=str(models), tracking_uri=source[0]))
    assert home.already and home.version == "1" and "shipped from it" in home.promotion.reason


def _copy_with_params(models: Path, out: Path, shift: float, **extra: str) -> Path:
    """A copy of ``models/zero_step`` with other weights (one bias moved by ``shift``) and
    ``extra`` in its ``params.json``: another model of the same accuracy on the same test
    set, as a retraining gives."""
    folder = out / "zero_step"
    shutil.copytree(models / "zero_step", folder)
    params = json.loads((folder / "params.json").read_text())
    (folder / "params.json").write_text(json.dumps(params | extra))
    weights = folder / "artifacts" / "classifier" / "classifier.pt"
    state = torch.load(weights, weights_only=True)
    bias = next(k for k in state if k.endswith("bias"))
    state[bias] = state[bias] + shift
    torch.save(state, weights)
    return folder


def test_bad_folders_are_refused_naming_the_folder_and_the_fix(
    models: Path, tmp_path: Path
) -> None:
    uri = _fresh(tmp_path)
    bad = tmp_path / "bad"
    shutil.copytree(models / "zero_step", bad / "one_step_foot")  # a good model, wrong folder
    shutil.copytree(models / "zero_step", bad / "zero_step")
    spec_file = bad / "zero_step" / "artifacts" / "classifier" / "spec.json"
    spec = json.loads(spec_file.read_text())
    spec_file.write_text(json.dumps(spec | {"feature_schema_version": 999}))

    with pytest.raises(ShippedModelError, match="one_step_foot but holds a zero_step") as info:
        register_cli.run(RegisterConfig(models=str(bad), tracking_uri=uri))
    assert str(bad / "one_step_foot") in str(info.value)
    shutil.rmtree(bad / "one_step_foot")
    with pytest.raises(ShippedModelError, match="feature schema mismatch") as info:
        register_cli.run(RegisterConfig(models=str(bad), tracking_uri=uri))
    assert str(bad / "zero_step") in str(info.value) and "cap-ship" in str(info.value)
    (tmp_path / "empty" / "zero_step").mkdir(parents=True)
    with pytest.raises(ShippedModelError, match="not an MLflow model folder"):
        register_cli.run(RegisterConfig(models=str(tmp_path / "empty"), tracking_uri=uri))
    with pytest.raises(ShippedModelError, match="no such folder"):
        register_cli.run(RegisterConfig(models=str(tmp_path / "nowhere"), tracking_uri=uri))
    no_metrics = tmp_path / "no_metrics"
    shutil.copytree(models / "zero_step", no_metrics / "zero_step")
    (no_metrics / "zero_step" / "metrics.json").unlink()
    with pytest.raises(ShippedModelError, match=r"metrics\.json is missing"):
        register_cli.run(RegisterConfig(models=str(no_metrics), tracking_uri=uri))
    assert not (tmp_path / "registry.db").exists()  # no store was even opened


# --- the console form: cap-register models/ ----------------------------------------------------


def test_positional_folder_becomes_the_models_override() -> None:
    rewrite = register_cli.positional_to_override
    assert rewrite(["models/"]) == ["models=models/"]
    assert rewrite(["models/", "tracking_uri=x"]) == ["models=models/", "tracking_uri=x"]
    assert rewrite(["models=models/"]) == ["models=models/"]
    assert rewrite(["-cn", "register", "m/"]) == ["-cn", "register", "models=m/"]
    assert rewrite(["--cfg", "job", "m"]) == ["--cfg", "job", "models=m"]
    assert rewrite(["-i", "config"]) == ["-i", "config"]
    assert rewrite(["-m", "--info", "m"]) == ["-m", "--info", "models=m"]
    with pytest.raises(SystemExit, match="takes one folder"):
        rewrite(["a/", "b/"])
    odd = "/tmp/my models, v2/it's here"
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = OmegaConf.to_object(compose("register", overrides=rewrite([odd])))
    assert isinstance(cfg, RegisterConfig) and cfg.models == odd


def test_cap_register_main_positional_and_override_forms(
    models: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.chdir(tmp_path)  # Hydra's outputs/ go here
    uri = _fresh(tmp_path)
    monkeypatch.setattr("sys.argv", ["cap-register", str(models), f"tracking_uri={uri}"])
    register_cli.main()
    printed = capsys.readouterr().out
    assert f"as {NAME} v1" in printed and "champion: test accuracy" in printed
    monkeypatch.setattr("sys.argv", ["cap-register", f"models={models}", f"tracking_uri={uri}"])
    register_cli.main()  # the same folder, the override form: already there
    assert "already registered as v1" in capsys.readouterr().out
    client = MlflowClient(uri, uri)
    assert len(client.search_model_versions(f"name='{NAME}'")) == 1
    monkeypatch.setattr("sys.argv", ["cap-register", str(models), "accuracy_floor=90"])
    with pytest.raises(SystemExit) as exit_info:
        register_cli.main()
    assert exit_info.value.code == 1
    assert "accuracy_floor: 90.0 is not a fraction" in capsys.readouterr().err
    monkeypatch.setattr("sys.argv", ["cap-register", str(tmp_path / "nowhere")])
    with pytest.raises(SystemExit) as exit_info:
        register_cli.main()
    assert exit_info.value.code == 1
    assert "nothing registered" in capsys.readouterr().err
