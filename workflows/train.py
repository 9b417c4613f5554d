"""``cap-train``: train the capturability classifier of one motion (or all four) with MLflow.

    cap-train motion=zero_step data=data/capture-v1/train test_data=data/capture-v1/test
    cap-train motion=all data=... test_data=...          # or: python -m workflows.train ...
    cap-train -m motion=zero_step data=... test_data=... ensemble=1,5

Every dataset is validated and read before any run starts (a bad shard stops here, naming
the file). One parent run (experiment ``captrain``) holds one child run per motion: the
config as parameters, the training and test folders as dataset inputs (contexts
``training`` and ``testing``, the same datasets the generation runs logged: lineage),
per-epoch losses and accuracies, the test metrics with 95 % Wilson intervals, ROC AUC, Brier
score and ECE, the figures, the normalisation statistics and the dataset hashes; the model
is logged as a pyfunc, registered as ``capturability-<motion>`` and made ``champion`` by
:func:`captrain.registry.promote_if_better` (the run is tagged with the decision and its
reason; a champion scored on another test set is scored again on this one first, and that
accuracy is logged as ``promotion.champion_rescored_accuracy``). Runs end and torch's
thread count is restored whatever happens, so Hydra multirun jobs in one process do not leak
into each other. ``cap-ship`` copies a registered version into ``models/<motion>/``.
"""

from __future__ import annotations

import json
import sys
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import hydra
import mlflow
import pandas as pd
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from hydra.utils import get_original_cwd
from omegaconf import DictConfig, OmegaConf

from capgen.capture.problem import MOTIONS
from capgen.shards import INCOMPLETE_REASON, MANIFEST_NAME
from captrain.data import LabelledData, concat, load_motion, motion_dir_of
from captrain.errors import CaptrainError, InvalidDatasetError
from captrain.inference import CapturabilityModel
from captrain.metrics import classification_report
from captrain.plots import save_figures
from captrain.registry import (
    TAG_EXTRA_SHA,
    TAG_TEST_SHA,
    ChampionScorer,
    LoggedModel,
    PromotionDecision,
    log_classifier,
    promote_if_better,
    registered_name,
    version_tags,
)
from captrain.shipped import redact_uri
from captrain.train import (
    EpochLog,
    TrainResult,
    TrainSettings,
    check_extra,
    check_extra_labeler,
    check_same_labeler,
    check_test_is_separate,
    train,
)
from workflows.config import CONF_DIR, TrainConfig
from workflows.generate import (
    absolute_tracking_uri,
    default_tracking_uri,
    ensure_experiment,
    manifest_dataset,
)


@dataclass(frozen=True)
class MotionOutcome:
    """What training one motion produced."""

    motion: str
    run_id: str
    result: TrainResult
    model: LoggedModel
    promotion: PromotionDecision | None


def motions_of(motion: str) -> list[str]:
    """The motions a ``motion`` field stands for (``all``: the four)."""
    if motion == "all":
        return list(MOTIONS)
    if motion not in MOTIONS:
        raise ValueError(f"motion: {motion!r} is not one of {[*MOTIONS, 'all']}")
    return [motion]


def settings_of(cfg: TrainConfig) -> TrainSettings:
    return TrainSettings(
        hidden=tuple(cfg.hidden),
        dropout=cfg.dropout,
        learning_rate=cfg.learning_rate,
        batch_size=cfg.batch_size,
        max_epochs=cfg.max_epochs,
        patience=cfg.patience,
        val_fraction=cfg.val_fraction,
        train_fraction=cfg.train_fraction,
        ensemble=cfg.ensemble,
        calibrate=cfg.calibrate,
        threshold=cfg.threshold,
        operating_specificity=cfg.operating_specificity,
        seed=cfg.seed,
        touchdown_targets=cfg.touchdown_targets,
        reason_targets=cfg.reason_targets,
        lr_plateau_patience=cfg.lr_plateau_patience,
        lr_plateau_factor=cfg.lr_plateau_factor,
    )


class FloorError(ValueError):
    """``accuracy_floor`` is not a fraction in [0, 1]."""


def check_floor(accuracy_floor: float) -> None:
    """Refuse a champion floor that is not a fraction (``90`` for 90 %, a negative, NaN):
    used by ``cap-train`` and ``cap-register``, whose rule compares it with an accuracy."""
    if not 0.0 <= accuracy_floor <= 1.0:
        raise FloorError(
            f"accuracy_floor: {accuracy_floor} is not a fraction in [0, 1]; e.g. "
            "accuracy_floor=0.9 (not 90)"
        )


def check_run_settings(cfg: TrainConfig) -> None:
    """Refuse the job settings that :class:`TrainSettings` does not hold, naming the field."""
    if cfg.num_threads < 1:
        raise ValueError(f"num_threads: {cfg.num_threads} is not >= 1; e.g. num_threads=1")
    check_floor(cfg.accuracy_floor)
    if cfg.min_test_samples < 0:
        raise ValueError(
            f"min_test_samples: {cfg.min_test_samples} is negative; e.g. min_test_samples=5000"
        )


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """``torch.set_num_threads(n)`` for the block, the previous count restored after."""
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


#: Run tags of a job of a Hydra sweep (:func:`hydra_job_tags`): its overrides, and its number.
TAG_OVERRIDES = "hydra.overrides"
TAG_JOB_NUM = "hydra.job.num"


def run(cfg: TrainConfig, *, tags: Mapping[str, str] | None = None) -> list[MotionOutcome]:
    """Train every motion of ``cfg`` (see the module doc); paths should be absolute.

    ``tags`` go on the parent run and each motion's run (:func:`main` passes the Hydra job's,
    :func:`hydra_job_tags`); with :data:`TAG_JOB_NUM` the parent run is named
    ``train-<motion>-job<n>`` unless ``mlflow.run_name`` is set, so that the jobs of a sweep
    are told apart in the MLflow UI."""
    tags = dict(tags or {})
    cfg = cfg.resolved()  # model.hidden_units / train.lr into hidden / learning_rate
    motions = motions_of(cfg.motion)
    settings = settings_of(cfg)
    check_run_settings(cfg)
    data = {m: _load_training_data(cfg, m) for m in motions}  # validates first
    tests = {m: load_motion(Path(cfg.test_data), m) for m in motions}
    extra_parts = _load_extra_data(cfg, motions)
    for motion, test in tests.items():  # all refused before any run
        for name, labelled in (("data", data[motion]), ("test_data", test)):
            check_not_focused(name, labelled)
        check_test_is_separate(data[motion], test)
        parts = extra_parts[motion]
        for _, part in parts:  # each folder's labeler, not only the first's
            check_extra(data[motion], test, part)
            check_extra_labeler(parts[0][1], part, f"extra_data {parts[0][0]}")
        if not cfg.allow_labeler_mismatch:
            check_same_labeler(data[motion], test)
        samples = len(test) + test.dropped_null
        if samples < cfg.min_test_samples:
            raise CaptrainError(
                f"test_data: {motion} has {samples} samples, fewer than "
                f"min_test_samples={cfg.min_test_samples}; generate a larger separately seeded "
                f"test set (cap-generate samples=5000 seed=...) or set "
                f"min_test_samples={samples} for a small experiment"
            )
    extras = {m: _joined_extra(parts) for m, parts in extra_parts.items()}
    uri = cfg.mlflow.tracking_uri or default_tracking_uri(Path.cwd())
    experiment_id = ensure_experiment(uri, cfg.mlflow.experiment)
    mlflow.set_tracking_uri(uri)
    if mlflow.active_run() is not None:  # a run leaked by a caller would become our parent
        mlflow.end_run("KILLED")
    outcomes = []
    parent_name = f"train-{cfg.motion}"
    if TAG_JOB_NUM in tags:
        parent_name += f"-job{tags[TAG_JOB_NUM]}"
    with (
        torch_threads(cfg.num_threads),
        mlflow.start_run(
            experiment_id=experiment_id, run_name=cfg.mlflow.run_name or parent_name, tags=tags
        ),
    ):
        mlflow.log_params(_params(cfg))
        for motion in motions:
            with mlflow.start_run(
                experiment_id=experiment_id, run_name=f"train-{motion}", nested=True, tags=tags
            ) as child:
                _log_datasets(cfg, data[motion], tests[motion], extra_parts[motion])
                outcome = _train_motion(cfg, settings, data[motion], tests[motion], extras[motion])
                outcomes.append(replace(outcome, run_id=child.info.run_id))
    return outcomes


def _load_training_data(cfg: TrainConfig, motion: str) -> LabelledData:
    """``cfg.data``'s ``motion`` (:func:`captrain.data.load_motion`); a generation not yet
    finished is refused with the way to train on its finished shards meanwhile."""
    try:
        return load_motion(Path(cfg.data), motion, finished_only=cfg.allow_incomplete_data)
    except InvalidDatasetError as e:
        if any(INCOMPLETE_REASON in p for p in e.problems):
            hint = (
                "data: to train on the shards this generation has finished meanwhile, set "
                "allow_incomplete_data=true (each finished shard is still validated)"
            )
            raise InvalidDatasetError(e.root, e.problems, hint) from e
        raise


def _load_extra_data(
    cfg: TrainConfig, motions: Sequence[str]
) -> dict[str, list[tuple[Path, LabelledData]]]:
    """Per motion, the ``(folder, rows)`` of every ``cfg.extra_data`` folder that holds it
    (each validated like the data). Training several motions, a folder may hold some of
    them, but not none (a mistyped path is an error, not an empty extra).

    Raises:
        CaptrainError: a folder holds none of the motions trained.
    """
    parts: dict[str, list[tuple[Path, LabelledData]]] = {m: [] for m in motions}
    for root in map(Path, cfg.extra_data):
        held = [m for m in motions if _has_motion(root, m)]
        if not held:
            raise CaptrainError(
                f"extra_data: {root} holds no dataset of {', '.join(motions)} (no "
                f"<motion>/{MANIFEST_NAME} there); name a folder cap-generate wrote"
            )
        for motion in held:
            rows = load_motion(root, motion, finished_only=cfg.allow_incomplete_data)
            parts[motion].append((root, rows))
    return parts


def _joined_extra(parts: Sequence[tuple[Path, LabelledData]]) -> LabelledData | None:
    """The rows of ``parts`` as one dataset (``None`` without any)."""
    if not parts:
        return None
    try:
        return concat([rows for _, rows in parts])
    except CaptrainError as e:
        raise CaptrainError(f"extra_data: {e}") from e


def _has_motion(root: Path, motion: str) -> bool:
    try:
        motion_dir_of(root, motion)
    except CaptrainError:
        return False
    return True


def check_not_focused(name: str, data: LabelledData) -> None:
    """Refuse a boundary-focused dataset (:mod:`captrain.focus`) as training or test data:
    its validation split and its test metrics would be those of the boundary, not of the
    problems the planner meets."""
    if data.focus is not None:
        raise CaptrainError(
            f"{name}: the {data.motion} dataset is boundary-focused (its manifest's 'focus' "
            f"entry: model {str(data.focus.get('model'))!r}); a validation split or a test "
            "on it is biased towards the boundary: pass it as extra_data=[...] (training rows "
            "only) with uniform data= and test_data="
        )


def _log_datasets(
    cfg: TrainConfig,
    data: LabelledData,
    test: LabelledData,
    extra: Sequence[tuple[Path, LabelledData]] = (),
) -> None:
    """The training, extra and test folders as the run's dataset inputs (contexts
    ``training``, ``training-extra`` and ``testing``), each with the hash of the manifest
    as it was read and validated: the datasets the generation runs logged, so lineage links
    the runs."""
    inputs = [(Path(cfg.data), data, "training"), (Path(cfg.test_data), test, "testing")]
    inputs += [(root, rows, "training-extra") for root, rows in extra]
    for root, labelled, context in inputs:
        folder = motion_dir_of(root, labelled.motion)
        dataset = manifest_dataset(folder, labelled.motion, labelled.manifest_sha256)
        mlflow.log_input(dataset, context=context)


def _train_motion(
    cfg: TrainConfig,
    settings: TrainSettings,
    data: LabelledData,
    test: LabelledData,
    extra: LabelledData | None = None,
) -> MotionOutcome:
    """Inside the active child run: train, log everything, register, promote."""
    mlflow.log_params(_params(cfg) | {"motion": data.motion})
    mlflow.log_metrics(
        {
            "rows": len(data),
            "rows_dropped_null": data.dropped_null,
            "test_rows": len(test),
            "test_rows_dropped_null": test.dropped_null,
            "dataset_shards_used": data.shards_used,
            "dataset_shards_planned": data.shards_planned,
        }
    )
    mlflow.set_tag("dataset_complete", str(data.complete).lower())
    if extra is not None:
        mlflow.log_metrics(
            {"rows_extra": len(extra), "rows_extra_dropped_null": extra.dropped_null}
        )
    result = train(
        settings, data, test, on_epoch=_epoch_logger(settings.ensemble, data.motion), extra=extra
    )
    mlflow.log_metrics(
        result.test.as_metrics()
        | {
            "rows_train": result.n_train,
            "rows_val": result.n_val,
            "temperature": result.temperature,
        }
        | {f"best_epoch.m{k}": e for k, e in enumerate(result.best_epochs)}
        | (result.operating_point.as_metrics() if result.operating_point else {})
    )
    hashes = {
        "dataset_manifest_sha256": data.manifest_sha256,
        "dataset_content_sha256": data.content_sha256,
        "test_manifest_sha256": test.manifest_sha256,
        "test_content_sha256": test.content_sha256,
        TAG_TEST_SHA: test.examples_sha256,
    }
    if extra is not None:
        hashes[TAG_EXTRA_SHA] = extra.content_sha256
    mlflow.set_tags(hashes)
    _log_artifacts(result, hashes, data.motion)
    name = registered_name(data.motion) if cfg.register else None
    tags = version_tags(
        result.test.accuracy,
        test.examples_sha256,
        data.motion,
        result.classifier.spec.feature_schema_version,
        settings.threshold,
    )
    if settings.train_fraction != 1.0:  # a learning-curve model says so in the registry too
        tags["train_fraction"] = repr(settings.train_fraction)
    example = pd.DataFrame(test.features[:2], columns=list(test.feature_names))
    model = log_classifier(result.classifier, example, name, tags)
    promotion = None
    if name is not None and model.version is not None:
        promotion = promote_if_better(
            mlflow.MlflowClient(),
            name,
            model.version,
            result.test.accuracy,
            test.examples_sha256,
            cfg.accuracy_floor,
            score_champion=champion_scorer(name, test, settings.threshold),
            threshold=settings.threshold,
        )
        mlflow.set_tags(
            {
                "registered_version": model.version,
                "promotion.promoted": str(promotion.promoted).lower(),
                "promotion.reason": promotion.reason,
            }
        )
        if promotion.champion_rescored_accuracy is not None:
            mlflow.log_metric(
                "promotion.champion_rescored_accuracy", promotion.champion_rescored_accuracy
            )
    return MotionOutcome(data.motion, "", result, model, promotion)


def champion_scorer(name: str, test: LabelledData, threshold: float) -> ChampionScorer:
    """Scores a registry version of ``name`` on ``test`` (accuracy at this run's
    ``threshold``), for a champion that was scored on another test set: the champion rule
    then compares like with like. Loading checks the version's feature schema against
    today's; whatever stops the version from being loaded or scored (a
    :class:`~captrain.errors.FeatureSchemaError`, an old pickle that no longer unpickles, a
    store that cannot be reached) becomes a :class:`~captrain.errors.CaptrainError`, so the
    rule says "not comparable" instead of failing the run."""

    def score(version: str) -> float:
        uri = f"models:/{name}/{version}"
        try:
            model = CapturabilityModel.load(
                uri, tracking_uri=mlflow.get_tracking_uri(), fallback=False
            )
            probabilities = model.predict_proba(test.features)
        except CaptrainError:
            raise
        except Exception as error:  # an old model may fail in any way: not comparable
            raise CaptrainError(f"{uri}: {type(error).__name__}: {error}") from error
        return classification_report(test.labels, probabilities, threshold).accuracy

    return score


#: Epochs between two progress lines on stderr (every epoch still goes to MLflow).
PROGRESS_EVERY = 10


def _epoch_logger(ensemble: int, motion: str) -> Any:
    """Per-epoch MLflow metrics, and a progress line on stderr every ``PROGRESS_EVERY``
    epochs so that a long training shows it is alive."""

    def log(e: EpochLog) -> None:
        suffix = f".m{e.member}" if ensemble > 1 else ""
        if e.epoch == 1 or e.epoch % PROGRESS_EVERY == 0:
            print(
                f"{motion} member {e.member} epoch {e.epoch}: train loss {e.train_loss:.4f},"
                f" val loss {e.val_loss:.4f}, val accuracy {e.val_accuracy:.4f}",
                file=sys.stderr,
                flush=True,
            )
        mlflow.log_metrics(
            {
                f"train_loss{suffix}": e.train_loss,
                f"train_accuracy{suffix}": e.train_accuracy,
                f"val_loss{suffix}": e.val_loss,
                f"val_accuracy{suffix}": e.val_accuracy,
                f"learning_rate{suffix}": e.learning_rate,
            },
            step=e.epoch,
        )

    return log


def _log_artifacts(result: TrainResult, hashes: Mapping[str, str], motion: str) -> None:
    spec = result.classifier.spec
    normalisation = {
        "feature_names": list(spec.feature_names),
        "mean": result.classifier.mean.tolist(),
        "std": result.classifier.std.tolist(),
        "temperature": result.temperature,
    }
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        save_figures(result.test, result.test_labels, result.test_probabilities, folder, motion)
        (folder / "normalisation.json").write_text(json.dumps(normalisation, indent=1))
        (folder / "hashes.json").write_text(json.dumps(dict(hashes), indent=1))
        mlflow.log_artifacts(str(folder), artifact_path="evaluation")


def _params(cfg: TrainConfig) -> dict[str, Any]:
    """The config flattened to MLflow params (``mlflow.tracking_uri`` without credentials)."""
    flat: dict[str, Any] = {}
    for key, value in asdict(cfg).items():
        if isinstance(value, Mapping):
            flat.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            flat[key] = value
    if flat.get("mlflow.tracking_uri"):
        flat["mlflow.tracking_uri"] = redact_uri(str(flat["mlflow.tracking_uri"]))
    return {k: "null" if v is None else v for k, v in flat.items()}


def absolute(cfg: TrainConfig, cwd: Path) -> TrainConfig:
    """Relative paths of the config made absolute against ``cwd`` (the caller's folder)."""
    uri = absolute_tracking_uri(cfg.mlflow.tracking_uri, cwd)
    return replace(
        cfg,
        data=str((cwd / cfg.data).resolve()),
        test_data=str((cwd / cfg.test_data).resolve()),
        extra_data=[str((cwd / root).resolve()) for root in cfg.extra_data],
        mlflow=replace(cfg.mlflow, tracking_uri=uri),
    )


def hydra_job_tags() -> dict[str, str]:
    """The running Hydra job's command-line overrides (:data:`TAG_OVERRIDES`, a JSON list:
    an override may hold spaces) and, in a multirun, its job number (:data:`TAG_JOB_NUM`)."""
    hydra_cfg = HydraConfig.get()
    tags = {TAG_OVERRIDES: json.dumps(list(hydra_cfg.overrides.task))}
    if hydra_cfg.mode == RunMode.MULTIRUN:
        tags[TAG_JOB_NUM] = str(hydra_cfg.job.num)
    return tags


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="train")
def main(dict_cfg: DictConfig) -> None:
    """Hydra entry point: config -> :class:`TrainConfig` -> :func:`run`, the runs tagged
    with the job's overrides (:func:`hydra_job_tags`)."""
    cfg = OmegaConf.to_object(dict_cfg)
    assert isinstance(cfg, TrainConfig)
    for o in run(absolute(cfg, Path(get_original_cwd())), tags=hydra_job_tags()):
        t = o.result.test
        lo, hi = t.accuracy_ci
        print(
            f"{o.motion}: test accuracy {t.accuracy:.4f} [{lo:.4f}, {hi:.4f}], AUC "
            f"{t.roc_auc:.4f}, ECE {t.ece:.4f}; run {o.run_id}, version {o.model.version}"
        )
        print(
            f"  precision {t.precision:.4f}, recall {t.recall:.4f}; on a test set half "
            f"captures: precision {t.balanced_precision:.4f}, accuracy {t.balanced_accuracy:.4f}"
        )
        op = o.result.operating_point
        if op is not None:
            v, u = op.validation, op.test
            print(
                f"  at threshold {op.threshold:.4f} (validation specificity {v.specificity:.4f}"
                f" >= {op.target_specificity:g}): test recall {u.recall:.4f}, specificity "
                f"{u.specificity:.4f}, on a test set half captures: precision "
                f"{u.balanced_precision:.4f}, accuracy {u.balanced_accuracy:.4f}"
            )
        if o.promotion is not None:
            verdict = "champion" if o.promotion.promoted else "not promoted"
            print(f"  {verdict}: {o.promotion.reason}")


if __name__ == "__main__":
    main()


__all__ = ["MotionOutcome", "absolute", "main", "motions_of", "run", "settings_of", "torch_threads"]
