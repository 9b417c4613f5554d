"""Boundary-focused sampling (captrain.focus): the choice rule, the sampler, a focused
``cap-generate`` (manifest record, model copy, resume, repair to the same bytes) and
``cap-train extra_data``. Real Ray, MLflow, pyarrow, Talos labeler and a small network trained
for real; the problems come from the stand-in sampler of ``ray_fixtures``."""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import mlflow
import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from hydra import compose, initialize_config_dir
from model_fixtures import train_small_champion
from omegaconf import OmegaConf
from ray_fixtures import ray_session, standin_sampler

from capgen.capture.problem import CaptureProblem
from capgen.generation import GenerationError, default_featuriser
from capgen.robot import RobotModel
from capgen.shards import MANIFEST_NAME, read_manifest, validate_dataset
from captrain.data import load_motion
from captrain.errors import CaptrainError
from captrain.focus import (
    FOCUS_MODEL_DIR,
    WEIGHT_FLOOR,
    Float64Network,
    FocusError,
    choose_focused,
    classifier_sha256,
    focused_sampler,
    sampler_from_manifest,
    save_focus_copy,
)
from captrain.model import (
    CapturabilityClassifier,
    ClassifierSpec,
    FrozenClassifier,
    load_classifier,
    save_classifier,
)
from captrain.synthetic import write_synthetic_dataset
from captrain.train import TrainSettings, train
from workflows import generate as generate_cli
from workflows import train as train_cli
from workflows import validate as validate_cli
from workflows.config import (
    CONF_DIR,
    FocusConfig,
    GenerateConfig,
    MlflowConfig,
    TrainConfig,
    ValidateConfig,
)

__all__ = ["ray_session"]  # fixture, re-exported for pytest


@pytest.fixture(scope="module")
def zero_step_model(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """A 2 x 16 zero-step network trained for real on synthetic data: its folder (a
    ``save_classifier`` copy) and the registry it is champion of."""
    root = tmp_path_factory.mktemp("focus_model")
    uri, outcome = train_small_champion(root, seed=3)
    folder = save_classifier(outcome.result.classifier, root / "model")
    return folder, uri


def _labelled_rows(shard: Path) -> list[dict[str, object]]:
    """A shard's rows without their timings (the only columns a rerun may change)."""
    table = pq.read_table(shard)
    kept = [c for c in table.column_names if not c.endswith("_ms")]
    return table.select(kept).to_pylist()


def _p_variance(model: CapturabilityClassifier, problems: Sequence[CaptureProblem]) -> float:
    p = model.predict_proba(default_featuriser().problem_features(problems))
    return float(np.mean(p * (1.0 - p)))


# --- the choice rule ----------------------------------------------------------------------


def test_weighted_choice_draws_in_proportion_to_p_times_one_minus_p() -> None:
    n = 20_000
    p = np.tile([0.5, 0.01, 0.99, 0.01], (n, 1))
    chosen = choose_focused(p, "weighted", np.random.default_rng(0))
    weights = p[0] * (1 - p[0])
    share = np.bincount(chosen, minlength=4) / n
    assert np.allclose(share, weights / weights.sum(), atol=0.01)
    # deterministic in the generator, and the rule "nearest" takes the p nearest 0.5
    again = choose_focused(p, "weighted", np.random.default_rng(0))
    assert np.array_equal(chosen, again)
    assert set(choose_focused(p, "nearest", np.random.default_rng(0))) == {0}
    # a pool the model is sure of everywhere is drawn uniformly, not refused
    sure = np.tile([0.0, 1.0, 1.0, 0.0], (n, 1))
    uniform = np.bincount(choose_focused(sure, "weighted", np.random.default_rng(1))) / n
    assert np.allclose(uniform, 0.25, atol=0.015) and WEIGHT_FLOOR > 0
    with pytest.raises(FocusError, match=r"focus.rule: 'sharpest'"):
        choose_focused(p, "sharpest", np.random.default_rng(0))


def test_the_model_hash_is_its_weights_not_its_file(zero_step_model: tuple[Path, str]) -> None:
    folder, _ = zero_step_model
    model = load_classifier(folder)
    assert classifier_sha256(model) == classifier_sha256(load_classifier(folder))
    with torch.no_grad():
        model.temperature.fill_(float(model.temperature) * 1.01)
    assert classifier_sha256(model) != classifier_sha256(load_classifier(folder))


def test_the_focus_network_is_the_classifier_in_float64(
    zero_step_model: tuple[Path, str],
) -> None:
    single = load_classifier(zero_step_model[0])
    spec = ClassifierSpec(
        "zero_step", single.spec.feature_names, single.spec.feature_schema_version, (8, 8), 0.1, 3
    )
    torch.manual_seed(0)
    ensemble = CapturabilityClassifier(spec)
    x = np.random.default_rng(0).normal(size=(500, len(spec.feature_names)))
    ensemble.set_normalisation(x)
    with torch.no_grad():
        ensemble.temperature.fill_(1.7)
    for classifier in (single, ensemble.eval()):
        reference = FrozenClassifier(classifier).predict_proba(x)
        assert np.allclose(Float64Network.of(classifier).predict_proba(x), reference, atol=1e-6)


def test_a_copy_of_another_model_is_refused_and_a_broken_one_replaced(
    zero_step_model: tuple[Path, str], tmp_path: Path
) -> None:
    model = load_classifier(zero_step_model[0])
    copy = save_focus_copy(model, tmp_path)
    assert save_focus_copy(model, tmp_path) == copy  # the same model: kept
    other = load_classifier(zero_step_model[0])
    with torch.no_grad():
        other.temperature.fill_(3.0)
    with pytest.raises(FocusError, match=r"_focus_model: holds focus model .* resume it with"):
        save_focus_copy(other, tmp_path)
    assert classifier_sha256(load_classifier(copy)) == classifier_sha256(model)
    (copy / "spec.json").write_text("{}")
    save_focus_copy(other, tmp_path)
    assert classifier_sha256(load_classifier(copy)) == classifier_sha256(other)
    assert sorted(p.name for p in tmp_path.iterdir()) == [FOCUS_MODEL_DIR]


# --- the sampler --------------------------------------------------------------------------


def test_a_focused_sampler_keeps_problems_nearer_the_boundary(
    zero_step_model: tuple[Path, str], talos: RobotModel
) -> None:
    model = load_classifier(zero_step_model[0]).train()
    base = standin_sampler()
    focused = focused_sampler(base, default_featuriser(), "zero_step", model, 8)
    assert model.training  # the caller's model is read, not switched to eval mode
    model.eval()
    problems = focused.sample_problems(talos, "zero_step", 400, np.random.default_rng(5))
    again = focused.sample_problems(talos, "zero_step", 400, np.random.default_rng(5))
    assert problems == again  # deterministic in the shard's generator
    uniform = list(base.sample_problems(talos, "zero_step", 400, np.random.default_rng(5)))
    # the kept problems' label variance under the model is well above the default's
    assert _p_variance(model, problems) > 1.5 * _p_variance(model, uniform)
    assert focused.name != base.name and classifier_sha256(model) in focused.name
    nearest = focused_sampler(base, default_featuriser(), "zero_step", model, 8, "nearest")
    assert nearest.name != focused.name


def test_a_focused_sampler_refuses_bad_settings_naming_the_field(
    zero_step_model: tuple[Path, str],
) -> None:
    model = load_classifier(zero_step_model[0])
    base, features = standin_sampler(), default_featuriser()
    with pytest.raises(FocusError, match=r"focus.candidates: expected an integer >= 2"):
        focused_sampler(base, features, "zero_step", model, 1)
    with pytest.raises(FocusError, match=r"focus.rule: 'best' is not one of"):
        focused_sampler(base, features, "zero_step", model, 4, "best")
    with pytest.raises(FocusError, match=r"focus.model: a zero_step model cannot focus"):
        focused_sampler(base, features, "one_step_foot", model, 4)


# --- cap-generate focus.model=..., cap-validate repair, cap-train extra_data ---------------


def _focused_config(out: Path, uri: str, model: str, **focus: object) -> GenerateConfig:
    return GenerateConfig(
        samples=12,
        seed=21,
        shard_size=4,
        out=str(out),
        progress=False,
        focus=FocusConfig(model=model, **focus),  # type: ignore[arg-type]
        mlflow=MlflowConfig(tracking_uri=uri),
    )


@pytest.mark.slow
def test_a_focused_generation_is_recorded_resumed_repaired_and_trained_on(
    ray_session: str, tmp_path: Path, zero_step_model: tuple[Path, str]
) -> None:
    folder, registry = zero_step_model
    out = tmp_path / "focused"
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    cfg = _focused_config(
        out, uri, "models:/capturability-zero_step@champion", tracking_uri=registry
    )
    first = generate_cli.run(cfg, sampler=standin_sampler())
    motion_dir = out / "zero_step"
    manifest = read_manifest(motion_dir)
    record = manifest["focus"]
    model = load_classifier(folder)
    assert record["model_sha256"] == classifier_sha256(model)
    assert record["resolved"]["source"] == "registry" and record["resolved"]["version"] == "1"
    assert (record["candidates"], record["rule"], record["copy"]) == (
        4,
        "weighted",
        FOCUS_MODEL_DIR,
    )
    assert (
        classifier_sha256(load_classifier(motion_dir / FOCUS_MODEL_DIR)) == record["model_sha256"]
    )
    assert validate_dataset(out) == []
    client = mlflow.MlflowClient(uri)
    experiment = client.get_experiment_by_name("capgen")
    assert experiment is not None
    (logged_run,) = client.search_runs([experiment.experiment_id])
    assert logged_run.data.tags["focus.model_sha256"] == record["model_sha256"]
    assert logged_run.data.params["focus.candidates"] == "4"

    # the uniform dataset of the same seed is another config; the focused one resumes,
    # also from its own model copy once the registry's alias would have moved on
    uniform = generate_cli.run(
        replace(cfg, focus=FocusConfig(), out=str(tmp_path / "u")), sampler=standin_sampler()
    )
    assert uniform.motions[0].config_hash != first.motions[0].config_hash
    again = generate_cli.run(
        replace(cfg, focus=FocusConfig(model=str(motion_dir / FOCUS_MODEL_DIR))),
        sampler=standin_sampler(),
    )
    assert again.computed_samples == 0 and again.motions[0].skipped == (0, 1, 2)
    # another focus model is refused the folder before anything is written
    other = load_classifier(folder)
    with torch.no_grad():
        other.temperature.fill_(2.0)
    other_dir = save_classifier(other, tmp_path / "other")
    with pytest.raises(GenerationError, match="another config"):
        generate_cli.run(
            replace(cfg, focus=FocusConfig(model=str(other_dir))), sampler=standin_sampler()
        )

    # a copy half written by a killed run is removed by the next one
    stale = motion_dir / ".tmp-focus-killed"
    stale.mkdir()
    (stale / "spec.json").write_text("{")
    generate_cli.run(cfg, sampler=standin_sampler())
    assert not stale.exists()

    # a damaged shard is repaired to the same samples and labels, by the copy beside the
    # shards (the default sampler stands in for the base: the manifest's focus rebuilds it)
    shard = motion_dir / "part-00001.parquet"
    before = _labelled_rows(shard)
    shard.write_bytes(shard.read_bytes()[:100])
    repair = ValidateConfig(
        out=str(out), repair=True, progress=False, mlflow=MlflowConfig(tracking_uri=uri)
    )
    assert validate_cli.run(repair, sampler=standin_sampler()) == []
    assert _labelled_rows(shard) == before
    assert read_manifest(motion_dir)["focus"] == record
    # ... and a missing copy is named before anything is deleted
    shutil.rmtree(motion_dir / FOCUS_MODEL_DIR)
    with pytest.raises(FocusError, match=r"_focus_model: the focus model of this dataset"):
        sampler_from_manifest(motion_dir, manifest, standin_sampler(), default_featuriser())
    shard.write_bytes(shard.read_bytes()[:100])
    with pytest.raises(GenerationError, match=r"cannot repair .*zero_step: .*_focus_model"):
        validate_cli.run(repair, sampler=standin_sampler())
    assert shard.stat().st_size == 100
    save_classifier(model, motion_dir / FOCUS_MODEL_DIR)
    assert validate_cli.run(repair, sampler=standin_sampler()) == []

    # cap-train: the focused rows join the training split only; as data= they are refused
    write_synthetic_dataset(tmp_path / "train", samples=300, seed=31, shard_size=150)
    write_synthetic_dataset(tmp_path / "test", samples=100, seed=32, shard_size=100)
    train_cfg = TrainConfig(
        data=str(tmp_path / "train"),
        test_data=str(tmp_path / "test"),
        extra_data=[str(out)],
        hidden=[8],
        max_epochs=3,
        accuracy_floor=0.0,
        min_test_samples=50,
        allow_labeler_mismatch=True,
        register=False,
        mlflow=MlflowConfig(tracking_uri=uri, experiment="captrain"),
    )
    (with_extra,) = train_cli.run(train_cfg)
    (without,) = train_cli.run(replace(train_cfg, extra_data=[]))
    assert with_extra.result.n_extra == 12 and without.result.n_extra == 0
    assert with_extra.result.n_val == without.result.n_val
    assert with_extra.result.n_train == without.result.n_train + 12
    logged = mlflow.MlflowClient(uri).get_run(with_extra.run_id)
    assert logged.data.metrics["rows_extra"] == 12
    assert logged.inputs is not None
    contexts = sorted(
        t.value
        for i in logged.inputs.dataset_inputs
        for t in i.tags
        if t.key == "mlflow.data.context"
    )
    assert logged.data.tags["extra_content_sha256"]
    assert contexts == ["testing", "training", "training-extra"]
    with pytest.raises(CaptrainError, match=r"data: the zero_step dataset is boundary-focused"):
        train_cli.run(replace(train_cfg, data=str(out), extra_data=[]))
    with pytest.raises(CaptrainError, match=r"extra_data: .* also in data"):
        train(
            TrainSettings(hidden=(8,), max_epochs=1),
            load_motion(out, "zero_step"),
            load_motion(tmp_path / "test", "zero_step"),
            extra=load_motion(out, "zero_step"),
        )
    # every extra folder's labeler is checked, not only the first's; a path that holds no
    # dataset is an error, not an empty extra
    relabelled = tmp_path / "relabelled"
    shutil.copytree(out, relabelled)
    manifest_path = relabelled / "zero_step" / MANIFEST_NAME
    edited = json.loads(manifest_path.read_text())
    edited["settings"]["capture"]["dt"] = 0.05
    manifest_path.write_text(json.dumps(edited))
    with pytest.raises(CaptrainError, match=r"extra_data: labelled with capture.dt=0.05"):
        train_cli.run(replace(train_cfg, extra_data=[str(out), str(relabelled)]))
    with pytest.raises(CaptrainError, match=r"extra_data: .*typo holds no dataset of zero_step"):
        train_cli.run(replace(train_cfg, extra_data=[str(tmp_path / "typo")]))


def test_a_focused_generation_refuses_motion_all_and_a_model_of_another_motion(
    tmp_path: Path, zero_step_model: tuple[Path, str]
) -> None:
    folder, _ = zero_step_model
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    cfg = _focused_config(tmp_path / "out", uri, str(folder))
    with pytest.raises(FocusError, match=r"focus.model: a focused generation labels the one"):
        generate_cli.run(replace(cfg, motion="all"))
    with pytest.raises(FocusError, match=r"focus.model: a zero_step model cannot focus"):
        generate_cli.run(replace(cfg, motion="one_step_foot"))
    with pytest.raises(FocusError, match=r"focus.model: .*not in the registry"):
        generate_cli.run(
            replace(
                cfg, focus=FocusConfig(model="models:/capturability-zero_step@x", tracking_uri=uri)
            )
        )
    assert not (tmp_path / "out").exists()


def test_the_readme_overrides_compose_into_the_schemas() -> None:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        generate = compose(
            "generate",
            overrides=[
                "motion=one_step_foot",
                "focus.model=models:/capturability-one_step_foot@champion",
                "focus.candidates=8",
            ],
        )
        trained = compose(
            "train", overrides=["data=/d", "test_data=/t", "extra_data=[/data/focused,/f-2]"]
        )
        default = compose("generate")
    focus = OmegaConf.to_object(generate).focus  # type: ignore[union-attr]
    assert focus == FocusConfig("models:/capturability-one_step_foot@champion", 8, "weighted")
    assert OmegaConf.to_object(trained).extra_data == ["/data/focused", "/f-2"]  # type: ignore[union-attr]
    assert OmegaConf.to_object(default).focus == FocusConfig()  # type: ignore[union-attr]
