"""Exceptions of :mod:`captrain`: one root, small subclasses that carry their evidence."""

from __future__ import annotations

from collections.abc import Sequence


class CaptrainError(Exception):
    """Root of every error raised by :mod:`captrain`."""


class InvalidDatasetError(CaptrainError):
    """A dataset failed :func:`capgen.shards.validate_dataset`; training refuses it.

    Attributes:
        problems: One ``"<file>: <reason>"`` line per bad file.
    """

    def __init__(self, root: str, problems: Sequence[object], hint: str = "") -> None:
        self.root = root
        self.problems = [str(p) for p in problems]
        lines = "\n  ".join(self.problems)
        super().__init__(
            f"dataset {root} failed validation ({len(self.problems)} problems); run "
            f"`cap-validate out={root} repair=true` or regenerate:\n  {lines}"
            + (f"\n{hint}" if hint else "")
        )


class FeatureSchemaError(CaptrainError):
    """Feature columns or their schema version differ from :mod:`capgen.features`."""

    #: What to do about a model whose inputs are not today's features.
    RETRAIN = (
        "Retrain the model on data of the current feature schema, or use the code version "
        "the model was trained with."
    )

    def __init__(
        self,
        what: str,
        expected: object,
        actual: object,
        reference: str = "capgen.features",
        fix: str = RETRAIN,
    ) -> None:
        self.expected = expected
        self.actual = actual
        super().__init__(
            f"{what}: feature schema mismatch; expected {expected!r} ({reference}), got "
            f"{actual!r}. {fix}"
        )


class InconsistentModelError(FeatureSchemaError):
    """A model folder's MLmodel signature and its network's ``spec.json`` name other
    feature columns (the folder was edited or assembled from two models)."""


class ModelNotFoundError(CaptrainError):
    """No model at a registry URI or local path, and no shipped fallback."""


class RegistryUnavailableError(CaptrainError):
    """The model registry could not be read (a server down, a wrong tracking URI): a load
    by registry URI stops instead of falling back to another model."""


class ShippedModelError(CaptrainError):
    """A folder of shipped models is not one ``cap-register`` can register.

    Attributes:
        folder: The folder refused.
        reason: What is wrong with it.
        fix: What to do about it.
    """

    def __init__(self, folder: str, reason: str, fix: str) -> None:
        self.folder = folder
        self.reason = reason
        self.fix = fix
        super().__init__(f"{folder}: {reason}. {fix}")
