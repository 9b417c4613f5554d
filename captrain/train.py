"""Training: hash split, K members with early stopping, temperature scaling, test metrics.

Beyond the paper, a classifier also learns auxiliary targets that the labeler produced
anyway, as more outputs of the same network:

- ``touchdown_targets`` (one-step motions): the labeler tries the touch-downs 0.2, 0.4 and
  0.6 s in turn, so "captured with a touch-down at or before 0.2 s" and "... 0.4 s" are known
  for every sample, nested inside "captured" (one logit each);
- ``reason_targets``: the labeler's ``reason``, ``captured`` or the check of the most
  advanced attempt that failed (:data:`REASON_CLASSES`, one softmax), which says how a
  negative failed.

Each task weighs the same in the loss; early stopping, calibration and every metric use the
capture logit only. On 23k one-step-foot samples (labeler v6) they raised test accuracy
from 91.2 to 91.9 % with the defaults, and in a one-off check at Adam 5e-4 they lowered the
validation cross-entropy of the capture label in each of 4 seeds, +1.1 points of accuracy
on average; on 100k zero-step samples (v7) the reason output gave 97.6 -> 97.9 %
(docs/results.md, "Auxiliary targets").

:func:`train` is pure (no MLflow): it takes the labelled data, returns a :class:`TrainResult`
and reports each epoch through an optional callback. Every member is trained under its own
seed inside :func:`torch.random.fork_rng`, so the global torch RNG is left as it was and a
run is reproducible from ``settings.seed``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import torch
from scipy.optimize import minimize_scalar
from torch import nn

from capgen.capture.labeler import CaptureSettings
from capgen.capture.problem import CaptureMotion
from capgen.features import FEATURE_SCHEMA_VERSION
from capgen.kinodynamics.optimizer import REASONS, UNDECIDED
from capgen.reuse import settings_differences, short_repr
from captrain.data import LabelledData, concat, split, subset_mask
from captrain.errors import CaptrainError
from captrain.metrics import (
    ClassificationReport,
    classification_report,
    threshold_at_specificity,
)
from captrain.model import CapturabilityClassifier, ClassifierSpec


@dataclass(frozen=True)
class TrainSettings:
    """Hyper-parameters of one training (values of ``conf/train.yaml``).

    Attributes:
        hidden: Units of the hidden ReLU layers (the original code: 3 layers of 160-256).
        dropout: Dropout between layers (paper: 0.1).
        learning_rate: Adam step size (paper: 5e-5).
        batch_size: Samples per step.
        max_epochs: Epochs at most per member.
        patience: Epochs without a better validation loss before stopping.
        val_fraction: Share of ``sample_id`` hashes in validation.
        train_fraction: Share of the dataset used at all (:func:`captrain.data.subset_mask`,
            for learning curves; 1: all of it), split as the whole would be.
        ensemble: Member networks K (their mean probability is used).
        calibrate: Fit the temperature on the validation split.
        threshold: Probability at or above which a problem is predicted captured.
        operating_specificity: ``S``: also score the test set at the threshold where the
            *validation* split's specificity first reaches ``S``
            (:func:`captrain.metrics.threshold_at_specificity`): an operating point chosen
            without the test set, e.g. 0.96, the specificity the paper's palm figures imply
            on a half-captured test set (docs/results.md). ``None``: no operating point.
            It changes no prediction of the model (its output is the probability).
        seed: Root seed; member k uses ``seed + k``.
        touchdown_targets: For a one-step motion, also learn "captured with a touch-down at
            or before t" for the labeler's earlier touch-down times (see the module doc).
        reason_targets: Also learn the labeler's reason (see the module doc).
        lr_plateau_patience: ``P``: after more than ``P`` epochs without a validation loss
            0.01 % below the best, the step size is multiplied by ``lr_plateau_factor``
            (``ReduceLROnPlateau``'s rule); 0: a constant step size (the paper). At most
            ``patience - 2``, so that early stopping leaves a cut rate time to act. With it,
            a member also stops after :data:`PLATEAU_CUTS_TO_STOP` cuts in a row without a
            better validation loss (the rates after them gave nothing).
        lr_plateau_factor: Factor of each such reduction, in (0, 1).
    """

    hidden: tuple[int, ...] = (256, 256, 256)
    dropout: float = 0.1
    learning_rate: float = 5e-5
    batch_size: int = 256
    max_epochs: int = 200
    patience: int = 10
    val_fraction: float = 0.2
    train_fraction: float = 1.0
    ensemble: int = 1
    calibrate: bool = True
    threshold: float = 0.5
    operating_specificity: float | None = None
    seed: int = 0
    touchdown_targets: bool = True
    reason_targets: bool = True
    lr_plateau_patience: int = 0
    lr_plateau_factor: float = 0.2

    def __post_init__(self) -> None:
        _check_positive_ints(
            hidden=self.hidden,
            batch_size=(self.batch_size,),
            max_epochs=(self.max_epochs,),
            patience=(self.patience,),
            ensemble=(self.ensemble,),
        )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout: {self.dropout} is not in [0, 1); e.g. dropout=0.1")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0.0):
            raise ValueError(
                f"learning_rate: {self.learning_rate} is not a positive number; e.g. "
                "learning_rate=5e-5"
            )
        if not 0.0 < self.threshold < 1.0:
            raise ValueError(
                f"threshold: {self.threshold} is not a probability in (0, 1); e.g. threshold=0.5"
            )
        if self.operating_specificity is not None and not 0.0 < self.operating_specificity < 1.0:
            raise ValueError(
                f"operating_specificity: {self.operating_specificity} is not in (0, 1); e.g. "
                "operating_specificity=0.96, or null for no operating point"
            )
        if not 0.0 < self.train_fraction <= 1.0:
            raise ValueError(
                f"train_fraction: {self.train_fraction} is not in (0, 1]; give the share of "
                "the dataset to train on, e.g. train_fraction=0.3 (1: all of it)"
            )
        if self.lr_plateau_patience < 0:
            raise ValueError(
                f"lr_plateau_patience: {self.lr_plateau_patience} is negative; give epochs, "
                "e.g. lr_plateau_patience=5 (0: a constant learning rate)"
            )
        if self.lr_plateau_patience > max(0, self.patience - 2):
            raise ValueError(
                f"lr_plateau_patience: {self.lr_plateau_patience} with patience="
                f"{self.patience}: early stopping would end a member before a cut step size "
                f"is used; give lr_plateau_patience <= patience - 2, e.g. "
                f"lr_plateau_patience={max(1, min(5, self.patience - 2))}, or a larger patience"
            )
        if not 0.0 < self.lr_plateau_factor < 1.0:
            raise ValueError(
                f"lr_plateau_factor: {self.lr_plateau_factor} is not in (0, 1); e.g. "
                "lr_plateau_factor=0.2"
            )
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(
                f"val_fraction: {self.val_fraction} is not in (0, 1); e.g. val_fraction=0.2"
            )


#: With ``lr_plateau_patience``, a member stops after this many step-size cuts in a row
#: without a better validation loss in between (the last cut's rate is never tried: the
#: one before it gave nothing, so a smaller one would mostly cost time).
PLATEAU_CUTS_TO_STOP = 2


def _check_positive_ints(**values: Sequence[int]) -> None:
    """Raise naming the first field (keyword) whose values are empty or not all >= 1."""
    for name, ints in values.items():
        if len(ints) == 0 or any(int(v) < 1 for v in ints):
            shown = list(ints) if len(ints) != 1 else ints[0]
            raise ValueError(f"{name}: {shown} is not >= 1; e.g. {name}={_EXAMPLES[name]}")


_EXAMPLES = {
    "hidden": "[256,256,256]",
    "batch_size": 256,
    "max_epochs": 200,
    "patience": 30,
    "ensemble": 1,
}


@dataclass(frozen=True)
class EpochLog:
    """Losses (mean binary cross-entropy) and accuracies of one member after one epoch.

    The accuracies are those of the raw capture logit at 0 (probability 0.5 before
    temperature scaling), whatever ``threshold`` is: they follow training, while the test
    metrics use the calibrated probability at ``threshold``.
    """

    member: int
    epoch: int
    train_loss: float
    train_accuracy: float
    val_loss: float
    val_accuracy: float
    learning_rate: float = math.nan


@dataclass(frozen=True)
class TrainResult:
    """A trained classifier and what was measured on the way.

    Attributes:
        classifier: The calibrated classifier (eval mode).
        history: Every member's epochs, in order.
        best_epochs: Per member, the epoch whose weights were kept.
        temperature: Fitted temperature (1 when not calibrated).
        n_train, n_val: Rows of the splits (``n_train`` with the extra rows).
        n_extra: Extra training-only rows (:func:`train` ``extra``).
        test: Metrics on the test set.
        test_labels, test_probabilities: What the metrics were computed from (for plots).
        operating_point: With ``operating_specificity``: the threshold chosen on the
            validation split, and the metrics there on the validation and test sets.
    """

    classifier: CapturabilityClassifier
    history: list[EpochLog]
    best_epochs: list[int]
    temperature: float
    n_train: int
    n_val: int
    test: ClassificationReport
    test_labels: npt.NDArray[np.bool_] = field(repr=False)
    test_probabilities: npt.NDArray[np.float64] = field(repr=False)
    operating_point: OperatingPoint | None = None
    n_extra: int = 0


@dataclass(frozen=True)
class OperatingPoint:
    """A decision threshold chosen on the validation split, and what it gives.

    Attributes:
        target_specificity: The validation specificity asked for.
        threshold: The lowest threshold reaching it on the validation split.
        validation: Metrics of the validation split at ``threshold`` (calibrated model).
        test: Metrics of the test set at ``threshold``: held out, since the test set chose
            nothing.
    """

    target_specificity: float
    threshold: float
    validation: ClassificationReport
    test: ClassificationReport

    def as_metrics(self) -> dict[str, float]:
        """MLflow metrics under ``operating_point.``: the target, the threshold and both
        reports (``operating_point.val_recall``, ``operating_point.test_accuracy``, ...)."""
        prefix = "operating_point."
        return (
            {
                f"{prefix}target_specificity": self.target_specificity,
                f"{prefix}threshold": self.threshold,
            }
            | self.validation.as_metrics(f"{prefix}val_")
            | self.test.as_metrics(f"{prefix}test_")
        )


def operating_point(
    target_specificity: float,
    val_labels: npt.ArrayLike,
    val_probabilities: npt.ArrayLike,
    test_labels: npt.ArrayLike,
    test_probabilities: npt.ArrayLike,
) -> OperatingPoint:
    """The threshold where the validation specificity reaches ``target_specificity``, and
    the validation and test metrics there."""
    threshold = threshold_at_specificity(val_labels, val_probabilities, target_specificity)
    return OperatingPoint(
        target_specificity,
        threshold,
        classification_report(val_labels, val_probabilities, threshold),
        classification_report(test_labels, test_probabilities, threshold),
    )


EpochCallback = Callable[[EpochLog], None]


def check_test_is_separate(data: LabelledData, test_data: LabelledData) -> None:
    """Refuse a test set that shares samples with the training data (the same seed, or the
    same folder): its figures would be those of training, not of a test."""
    shared = np.intersect1d(data.sample_ids, test_data.sample_ids)
    if len(shared):
        raise CaptrainError(
            f"test_data: {len(shared)} of its {len(test_data)} samples are also in data "
            f"(e.g. {shared[0]}; a sample_id holds the generation seed): a test set must be "
            "generated separately, with another seed= than the training data"
        )


def check_same_labeler(data: LabelledData, test_data: LabelledData) -> None:
    """Refuse a test set labelled with other labeler or robot settings than the training
    data (e.g. another labeler version's defaults): its accuracy would measure the
    difference of the labelers as well as the model's errors. Unknown settings (data read
    without a manifest) are not compared.

    The check is of settings only, and conservative: a setting that does not touch this
    motion's labels (``foot_swing_retry_weights`` for a palm) is compared too, and a labeler
    change made in code alone, with no new setting, is not seen (the shards' code versions
    tell those apart)."""
    if data.labeler_settings is None or test_data.labeler_settings is None:
        return
    found = settings_differences(data.labeler_settings, test_data.labeler_settings)
    if found:
        path, old, new = found[0]
        more = f" and {len(found) - 1} more" if len(found) > 1 else ""
        raise CaptrainError(
            f"test_data: labelled with {'.'.join(path)}={short_repr(new)}, data with "
            f"{short_repr(old)}{more}: "
            "test a model on labels of the labeler it learnt from (generate the test set with "
            "the same checkout and settings, another seed=), or set "
            "allow_labeler_mismatch=true to score it on another labeler's labels on purpose"
        )


def check_extra(data: LabelledData, test_data: LabelledData, extra: LabelledData) -> None:
    """Refuse extra training rows of another motion or features, labelled with other
    settings than ``data``, or sharing samples with the training or test data."""
    if (extra.motion, extra.feature_names) != (data.motion, data.feature_names):
        raise CaptrainError(
            f"extra_data: a {extra.motion} dataset of features {list(extra.feature_names)}, "
            f"the data is {data.motion} of {list(data.feature_names)}"
        )
    for other, name in ((data, "data"), (test_data, "test_data")):
        shared = np.intersect1d(extra.sample_ids, other.sample_ids)
        if len(shared):
            raise CaptrainError(
                f"extra_data: {len(shared)} of its samples are also in {name} (e.g. "
                f"{shared[0]}; a sample_id holds the generation seed): generate extra data "
                "with another seed= than the training and test data"
            )
    check_extra_labeler(data, extra, "data")


def check_extra_labeler(reference: LabelledData, extra: LabelledData, name: str) -> None:
    """Refuse extra rows labelled with other labeler or robot settings than ``reference``
    (called ``name`` in the message); unknown settings are not compared."""
    if reference.labeler_settings is None or extra.labeler_settings is None:
        return
    found = settings_differences(reference.labeler_settings, extra.labeler_settings)
    if found:
        path, old, new = found[0]
        raise CaptrainError(
            f"extra_data: labelled with {'.'.join(path)}={short_repr(new)}, {name} with "
            f"{short_repr(old)}: extra rows must come from the labeler the data came "
            "from (generate them with the same settings)"
        )


def train(
    settings: TrainSettings,
    data: LabelledData,
    test_data: LabelledData,
    on_epoch: EpochCallback | None = None,
    extra: LabelledData | None = None,
) -> TrainResult:
    """Split ``data`` by ``sample_id`` hash, train, calibrate and evaluate on ``test_data``.

    ``extra`` rows (e.g. a boundary-focused dataset, :mod:`captrain.focus`) join the
    training split only: the validation split (early stopping, calibration, the operating
    point) stays a uniform sample of ``data``, and ``train_fraction`` applies to ``data``
    alone. The input normalisation is fitted on the training split with them."""
    if test_data.feature_names != data.feature_names:
        raise CaptrainError(
            f"test features {test_data.feature_names} differ from {data.feature_names}"
        )
    check_test_is_separate(data, test_data)
    if extra is not None:
        check_extra(data, test_data, extra)
    if settings.train_fraction != 1.0:
        data = data.subset(subset_mask(data.sample_ids, settings.train_fraction))
    train_split, val_split = split(data, settings.val_fraction)
    if len(train_split) == 0 or len(val_split) == 0:
        raise CaptrainError(f"{len(data)} rows give an empty train or validation split")
    if extra is not None:
        train_split = concat([train_split, extra])
    spec = ClassifierSpec(
        data.motion,
        data.feature_names,
        FEATURE_SCHEMA_VERSION,
        tuple(settings.hidden),
        settings.dropout,
        settings.ensemble,
        touchdown_targets_of(train_split, settings.touchdown_targets),
        reason_classes_of(train_split, settings.reason_targets),
    )
    with torch.random.fork_rng(devices=[]):  # construction draws initial weights
        torch.manual_seed(settings.seed)
        classifier = CapturabilityClassifier(spec)
    classifier.set_normalisation(train_split.features)
    history: list[EpochLog] = []
    best_epochs = [
        _fit_member(classifier, k, settings, train_split, val_split, history, on_epoch)
        for k in range(settings.ensemble)
    ]
    classifier.eval()
    temperature = _calibrate(classifier, val_split) if settings.calibrate else 1.0
    classifier.temperature.fill_(temperature)
    probabilities = classifier.predict_proba(test_data.features)
    chosen = None
    if settings.operating_specificity is not None:
        chosen = operating_point(
            settings.operating_specificity,
            val_split.labels,
            classifier.predict_proba(val_split.features),
            test_data.labels,
            probabilities,
        )
    return TrainResult(
        classifier=classifier,
        history=history,
        best_epochs=best_epochs,
        temperature=temperature,
        n_train=len(train_split),
        n_val=len(val_split),
        test=classification_report(test_data.labels, probabilities, settings.threshold),
        test_labels=test_data.labels,
        test_probabilities=probabilities,
        operating_point=chosen,
        n_extra=0 if extra is None else len(extra),
    )


def touchdown_targets_of(data: LabelledData, enabled: bool) -> tuple[float, ...]:
    """Touch-down times [s] of the auxiliary outputs: the labeler's touch-down times but the
    last (whose target is "captured" itself) for a one-step motion when ``enabled``, else
    none. The times are those the data's manifest records (``LabelledData.touchdown_times_s``),
    else the labeler's defaults.

    A capture at a later touch-down counts as a miss at the earlier ones even when an earlier
    attempt was undecided (``solver_failed``): the shards keep the final reason only, not
    every attempt's. On the v7 data no row is unlabelled, so such attempts are rare.

    Raises:
        CaptrainError: a captured row has no ``touchdown_s``, or one the labeler does not try.
    """
    if not enabled or not CaptureMotion(data.motion).is_one_step:
        return ()
    times = data.touchdown_times_s or CaptureSettings().touchdown_times
    fix = "set touchdown_targets=false to train on the capture label alone"
    if data.touchdown_s is None:
        raise CaptrainError(f"touchdown_targets: the {data.motion} data has no touchdown_s; {fix}")
    captured = data.touchdown_s[data.labels]
    missing = int(np.isnan(captured).sum())
    if missing:
        raise CaptrainError(
            f"touchdown_targets: {missing} captured {data.motion} rows have no touchdown_s; {fix}"
        )
    known = np.isclose(captured[:, None], np.asarray(times)[None, :], atol=1e-9).any(axis=1)
    if not known.all():
        raise CaptrainError(
            f"touchdown_targets: touchdown_s {sorted(set(captured[~known].tolist()))[:5]} are "
            f"not the labeler's touch-down times {times}; {fix}"
        )
    return tuple(float(t) for t in times[:-1])


#: The labeler's reasons of a decided label (``captured`` for ``feasible``), in the order of
#: its checks: the classes of ``reason_targets``.
REASON_CLASSES: tuple[str, ...] = (
    "captured",
    *(r for r in REASONS if r != "feasible" and r not in UNDECIDED),
)


def reason_classes_of(data: LabelledData, enabled: bool) -> tuple[str, ...]:
    """:data:`REASON_CLASSES` when ``enabled``, else none.

    Raises:
        CaptrainError: the data has no reasons, or one that is not a decided label's.
    """
    if not enabled:
        return ()
    fix = "set reason_targets=false to train on the capture label alone"
    if data.reasons is None:
        raise CaptrainError(f"reason_targets: the {data.motion} data has no reasons; {fix}")
    unknown = sorted(set(data.reasons.tolist()) - set(REASON_CLASSES))
    if unknown:
        raise CaptrainError(
            f"reason_targets: reasons {unknown[:5]} of the {data.motion} data are not among "
            f"{REASON_CLASSES}; {fix}"
        )
    if not np.array_equal(data.reasons == "captured", data.labels):
        raise CaptrainError(f"reason_targets: reason 'captured' disagrees with captured; {fix}")
    return REASON_CLASSES


def training_targets(data: LabelledData, touchdowns_s: tuple[float, ...]) -> torch.Tensor:
    """``(n, 1 + len(touchdowns_s))`` float targets: captured, then for each ``t`` captured
    with a touch-down at or before ``t``."""
    columns = [data.labels]
    if touchdowns_s:
        assert data.touchdown_s is not None  # checked by touchdown_targets_of
        touchdown = np.nan_to_num(data.touchdown_s, nan=np.inf)
        columns += [data.labels & (touchdown <= t + 1e-9) for t in touchdowns_s]
    return torch.as_tensor(np.column_stack(columns), dtype=torch.float32)


def reason_targets(data: LabelledData, classes: tuple[str, ...]) -> torch.Tensor | None:
    """``(n,)`` index of each row's reason in ``classes`` (``None`` without classes)."""
    if not classes:
        return None
    assert data.reasons is not None  # checked by reason_classes_of
    index = {c: i for i, c in enumerate(classes)}
    return torch.as_tensor([index[r] for r in data.reasons.tolist()], dtype=torch.long)


def _tensors(data: LabelledData) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.as_tensor(data.features), torch.as_tensor(data.labels, dtype=torch.float32)


def _fit_member(
    classifier: CapturabilityClassifier,
    k: int,
    settings: TrainSettings,
    train_split: LabelledData,
    val_split: LabelledData,
    history: list[EpochLog],
    on_epoch: EpochCallback | None,
) -> int:
    """Train member ``k`` with early stopping; keeps its best weights; returns that epoch."""
    member = classifier.members[k]
    touchdowns = classifier.spec.touchdown_targets_s
    z_train = classifier.normalise(_tensors(train_split)[0])
    y_train = training_targets(train_split, touchdowns)
    r_train = reason_targets(train_split, classifier.spec.reason_classes)
    z_val = classifier.normalise(_tensors(val_split)[0])
    y_val = _tensors(val_split)[1]
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(settings.seed + k)
        for layer in member.modules():
            if isinstance(layer, nn.Linear):
                layer.reset_parameters()
        generator = torch.Generator().manual_seed(settings.seed + k)
        optimiser = torch.optim.Adam(member.parameters(), lr=settings.learning_rate)
        schedule = (
            torch.optim.lr_scheduler.ReduceLROnPlateau(
                optimiser,
                factor=settings.lr_plateau_factor,
                patience=settings.lr_plateau_patience,
            )
            if settings.lr_plateau_patience > 0
            else None
        )
        best = (float("inf"), 0, {n: t.clone() for n, t in member.state_dict().items()})
        cuts_since_best = 0
        for epoch in range(1, settings.max_epochs + 1):
            lr = float(optimiser.param_groups[0]["lr"])
            train_loss, train_acc = _epoch(
                member, optimiser, z_train, y_train, r_train, settings, generator
            )
            val_loss, val_acc = _evaluate(member, z_val, y_val)
            log = EpochLog(k, epoch, train_loss, train_acc, val_loss, val_acc, lr)
            history.append(log)
            if on_epoch is not None:
                on_epoch(log)
            if val_loss < best[0]:
                best = (val_loss, epoch, {n: t.clone() for n, t in member.state_dict().items()})
                cuts_since_best = 0
            elif epoch - best[1] >= settings.patience:
                break
            if schedule is not None:
                schedule.step(val_loss)
                cuts_since_best += float(optimiser.param_groups[0]["lr"]) < lr
                if cuts_since_best >= PLATEAU_CUTS_TO_STOP:
                    break
    member.load_state_dict(best[2])
    return best[1]


def _epoch(
    member: nn.Module,
    optimiser: torch.optim.Optimizer,
    z: torch.Tensor,
    y: torch.Tensor,
    reasons: torch.Tensor | None,
    settings: TrainSettings,
    generator: torch.Generator,
) -> tuple[float, float]:
    """One pass over shuffled mini-batches, minimising the mean over tasks of their
    cross-entropy: the ``(n, b)`` binary targets ``y`` (the capture label first) on the first
    ``b`` outputs, the reason indices ``reasons`` (if any) on the softmax of the rest.
    Returns the capture output's (mean loss, accuracy) seen in training."""
    member.train()
    loss_fn = nn.BCEWithLogitsLoss(reduction="sum")
    binary = y.shape[1]
    tasks = binary + (reasons is not None)
    total_loss, correct = 0.0, 0
    for batch in torch.randperm(len(y), generator=generator).split(settings.batch_size):
        logits = member(z[batch])
        loss = loss_fn(logits[:, :binary], y[batch])
        if reasons is not None:
            loss = loss + nn.functional.cross_entropy(
                logits[:, binary:], reasons[batch], reduction="sum"
            )
        loss = loss / tasks
        optimiser.zero_grad()
        (loss / len(batch)).backward()
        optimiser.step()
        capture = logits[:, 0].detach()
        total_loss += float(loss_fn(capture, y[batch, 0]))
        correct += int(((capture >= 0) == (y[batch, 0] > 0.5)).sum())
    return total_loss / len(y), correct / len(y)


@torch.no_grad()
def _evaluate(member: nn.Module, z: torch.Tensor, y: torch.Tensor) -> tuple[float, float]:
    member.eval()
    logits = member(z)[:, 0]
    loss = nn.functional.binary_cross_entropy_with_logits(logits, y)
    return float(loss), float(((logits >= 0) == (y > 0.5)).float().mean())


@torch.no_grad()
def _calibrate(classifier: CapturabilityClassifier, val_split: LabelledData) -> float:
    """Temperature minimising the validation negative log-likelihood (``T`` in [0.05, 20])."""
    x, y = _tensors(val_split)
    logits = classifier.uncalibrated_logits(x).double().numpy()
    labels = y.double().numpy()

    def nll(log_t: float) -> float:
        scaled = logits / np.exp(log_t)
        return float(np.mean(np.logaddexp(0.0, scaled) - labels * scaled))

    solution = minimize_scalar(nll, bounds=(np.log(0.05), np.log(20.0)), method="bounded")
    return float(np.exp(solution.x))
