"""The capturability classifier: normalised inputs, K fully connected networks, a temperature.

Each member is the paper's fully connected network (ReLU hidden layers, dropout between
them, one capture logit out). A one-step classifier may have auxiliary outputs beside it
(``ClassifierSpec.touchdown_targets_s``): one logit per earlier touch-down time ``t`` of the
labeler, of "captured with a touch-down at or before ``t``"; and any classifier may have the
logits of the labeler's reason (``ClassifierSpec.reason_classes``: captured, or which check
failed). They are trained with the capture logit and never used at inference
(:mod:`captrain.train`). The classifier holds the input
normalisation ``z = (x - mean) / std`` (fitted on the training split) and the temperature
``T`` as buffers, so they are saved and loaded with the weights. Its probability is
``sigmoid(logit(p_bar) / T)`` where ``p_bar`` is the members' mean probability (for one
member, its logit is used directly).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from captrain.errors import CaptrainError

WEIGHTS_FILE = "classifier.pt"
SPEC_FILE = "spec.json"
#: An ensemble's mean probability is clipped to ``[eps, 1 - eps]`` before its logit.
PROBABILITY_EPS = 1e-7
_EPS = PROBABILITY_EPS


@dataclass(frozen=True)
class ClassifierSpec:
    """What fixes the shape of a classifier and the meaning of its inputs.

    Attributes:
        motion: Capture motion.
        feature_names: Input column names, in order.
        feature_schema_version: :data:`capgen.features.FEATURE_SCHEMA_VERSION` at training.
        hidden: Units of each hidden layer.
        dropout: Dropout probability between layers.
        ensemble: Number of member networks K.
        touchdown_targets_s: Touch-down times [s] of the auxiliary outputs (empty: none);
            output 0 is always the capture logit, these follow it.
        reason_classes: Reasons of the auxiliary softmax outputs that follow those (empty:
            none).
    """

    motion: str
    feature_names: tuple[str, ...]
    feature_schema_version: int
    hidden: tuple[int, ...] = (256, 256, 256)
    dropout: float = 0.1
    ensemble: int = 1
    touchdown_targets_s: tuple[float, ...] = ()
    reason_classes: tuple[str, ...] = ()

    @property
    def outputs(self) -> int:
        """Logits a member puts out: the capture logit and the auxiliary ones."""
        return 1 + len(self.touchdown_targets_s) + len(self.reason_classes)

    def __post_init__(self) -> None:
        if self.ensemble < 1:
            raise ValueError(f"ensemble must be >= 1, got {self.ensemble}")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"hidden must be positive layer sizes, got {self.hidden}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        times = self.touchdown_targets_s
        if any(t <= 0.0 for t in times) or list(times) != sorted(set(times)):
            raise ValueError(
                f"touchdown_targets_s must be increasing positive times [s], got {times}"
            )
        if len(set(self.reason_classes)) != len(self.reason_classes) or (
            len(self.reason_classes) == 1
        ):
            raise ValueError(
                f"reason_classes must be distinct and none or at least 2, got {self.reason_classes}"
            )


def mlp(inputs: int, hidden: Sequence[int], dropout: float, outputs: int = 1) -> nn.Sequential:
    """``Linear -> ReLU -> Dropout`` per hidden layer, then ``Linear`` to ``outputs`` logits."""
    layers: list[nn.Module] = []
    width = inputs
    for units in hidden:
        layers += [nn.Linear(width, units), nn.ReLU(), nn.Dropout(dropout)]
        width = units
    layers.append(nn.Linear(width, outputs))
    return nn.Sequential(*layers)


class CapturabilityClassifier(nn.Module):
    """Raw features ``(n, d)`` in, calibrated logits ``(n,)`` out (see the module doc)."""

    mean: torch.Tensor
    std: torch.Tensor
    temperature: torch.Tensor

    def __init__(self, spec: ClassifierSpec) -> None:
        super().__init__()
        self.spec = spec
        d = len(spec.feature_names)
        self.members = nn.ModuleList(
            mlp(d, spec.hidden, spec.dropout, spec.outputs) for _ in range(spec.ensemble)
        )
        self.register_buffer("mean", torch.zeros(d, dtype=torch.float64))
        self.register_buffer("std", torch.ones(d, dtype=torch.float64))
        self.register_buffer("temperature", torch.ones((), dtype=torch.float64))

    def set_normalisation(self, features: npt.NDArray[np.float64]) -> None:
        """Fit ``mean`` and ``std`` on training features (a constant column keeps std 1)."""
        mean = features.mean(axis=0)
        std = features.std(axis=0)
        std = np.where(std > 1e-12, std, 1.0)
        self.mean.copy_(torch.as_tensor(mean))
        self.std.copy_(torch.as_tensor(std))

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        return ((x.double() - self.mean) / self.std).float()

    def member_logits(self, x: torch.Tensor) -> torch.Tensor:
        """``(K, n)`` uncalibrated capture logits of the members (output 0)."""
        z = self.normalise(x)
        return torch.stack([m(z)[:, 0] for m in self.members])

    def uncalibrated_logits(self, x: torch.Tensor) -> torch.Tensor:
        """``(n,)`` logit of the members' mean probability."""
        logits = self.member_logits(x)
        if len(self.members) == 1:
            return logits[0]
        p = torch.sigmoid(logits).mean(dim=0).clamp(_EPS, 1.0 - _EPS)
        return torch.log(p) - torch.log1p(-p)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.uncalibrated_logits(x) / self.temperature.float()

    @torch.no_grad()
    def predict_proba(self, features: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Calibrated probability of capture of a batch ``(n, d)`` (or one row ``(d,)``)."""
        x = torch.as_tensor(np.atleast_2d(np.array(features, dtype=np.float64)))
        if x.shape[1] != len(self.spec.feature_names):
            raise ValueError(
                f"expected {len(self.spec.feature_names)} feature columns "
                f"{list(self.spec.feature_names)}, got {x.shape[1]}"
            )
        was_training = self.training
        self.eval()
        try:
            return torch.sigmoid(self(x)).double().numpy()
        finally:
            self.train(was_training)


class FrozenClassifier:
    """An inference-only copy of a :class:`CapturabilityClassifier`, for the planner's batches.

    It computes the same probability (the same normalisation in float64, the same float32
    layers, the capture logit only) with plain tensor operations: no ``nn.Module`` calls,
    no mode switches, no dropout layers, and no auxiliary outputs, which inference never
    uses. That overhead was a tenth to a fifth of a 300-query batch on an idle core, up to a
    quarter with the cores shared (``benchmarks/inference.py``, which times both). The copy
    does not follow later changes of the classifier's weights: freeze a trained classifier,
    and freeze it again after training it more.
    """

    def __init__(self, classifier: CapturabilityClassifier) -> None:
        self.spec = classifier.spec
        with torch.no_grad():
            self._mean = classifier.mean.detach().clone()
            self._std = classifier.std.detach().clone()
            self._temperature = float(classifier.temperature)
            self._members = tuple(frozen_layers(member) for member in classifier.members)

    @torch.inference_mode()
    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """``(n,)`` calibrated capture logits of raw features ``x`` ``(n, d)``."""
        z = ((x.double() - self._mean) / self._std).float()
        member_logits = []
        for layers in self._members:
            h = z
            for weight_t, bias in layers[:-1]:
                h = torch.relu(torch.addmm(bias, h, weight_t))
            weight_t, bias = layers[-1]
            member_logits.append(torch.addmm(bias, h, weight_t)[:, 0])
        if len(member_logits) == 1:
            logit = member_logits[0]
        else:
            p = torch.sigmoid(torch.stack(member_logits)).mean(dim=0).clamp(_EPS, 1.0 - _EPS)
            logit = torch.log(p) - torch.log1p(-p)
        return logit / self._temperature

    def predict_proba(self, features: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Calibrated probability of capture of a batch ``(n, d)`` (or one row ``(d,)``)."""
        # a copy, as the module's path makes: a read-only or negatively strided array (a
        # memmap, a reversed view) is not something torch.as_tensor can share
        x = torch.as_tensor(np.atleast_2d(np.array(features, dtype=np.float64)))
        if x.ndim != 2 or x.shape[1] != len(self.spec.feature_names):
            raise ValueError(
                f"expected {len(self.spec.feature_names)} feature columns "
                f"{list(self.spec.feature_names)}, got shape {tuple(x.shape)}"
            )
        return torch.sigmoid(self.logits(x)).double().numpy()


def frozen_layers(member: nn.Module) -> tuple[tuple[torch.Tensor, torch.Tensor], ...]:
    """``(W^T, b)`` of each ``Linear`` of an :func:`mlp` member, the last one cut to the
    capture logit (output 0); any other layer than ``Linear``, ``ReLU`` and ``Dropout`` (an
    architecture this copy does not know) is refused."""
    linears: list[nn.Linear] = []
    for layer in member.children():
        if isinstance(layer, nn.Linear):
            linears.append(layer)
        elif not isinstance(layer, nn.ReLU | nn.Dropout):
            raise TypeError(f"cannot freeze a member with a {type(layer).__name__} layer")
    *hidden, last = linears
    # clone first: ``t().contiguous()`` of a one-row weight is a view of the module's storage
    frozen = [
        (lin.weight.detach().clone().t().contiguous(), lin.bias.detach().clone()) for lin in hidden
    ]
    frozen.append(
        (last.weight.detach()[:1].clone().t().contiguous(), last.bias.detach()[:1].clone())
    )
    return tuple(frozen)


def save_classifier(classifier: CapturabilityClassifier, folder: Path) -> Path:
    """Write ``spec.json`` and ``classifier.pt`` (a plain ``state_dict``) into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / SPEC_FILE).write_text(json.dumps(asdict(classifier.spec), indent=1) + "\n")
    torch.save(classifier.state_dict(), folder / WEIGHTS_FILE)
    return folder


def load_spec(folder: Path) -> ClassifierSpec:
    """The :class:`ClassifierSpec` saved in ``folder``.

    A field this code does not know (a folder written by a newer ``captrain``, whose
    network may have outputs this one would mis-shape) is refused by name, not passed on
    to a ``TypeError``.
    """
    raw = json.loads((Path(folder) / SPEC_FILE).read_text())
    unknown = sorted(set(raw) - {f.name for f in fields(ClassifierSpec)})
    if unknown:
        raise CaptrainError(
            f"{Path(folder) / SPEC_FILE}: fields {unknown} are unknown to this captrain; the "
            "model was written by a newer capture-planner: update this checkout (git pull, "
            "then pip install -e .) to load it"
        )
    raw["feature_names"] = tuple(raw["feature_names"])
    raw["hidden"] = tuple(raw["hidden"])
    # absent from folders saved before the auxiliary outputs existed: none
    raw["touchdown_targets_s"] = tuple(float(t) for t in raw.get("touchdown_targets_s", ()))
    raw["reason_classes"] = tuple(str(r) for r in raw.get("reason_classes", ()))
    return ClassifierSpec(**raw)


def load_classifier(folder: Path) -> CapturabilityClassifier:
    """A classifier saved by :func:`save_classifier`, in eval mode."""
    classifier = CapturabilityClassifier(load_spec(folder))
    state = torch.load(Path(folder) / WEIGHTS_FILE, weights_only=True)
    classifier.load_state_dict(state)
    return classifier.eval()
