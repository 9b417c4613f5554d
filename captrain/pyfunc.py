"""The classifier as an MLflow ``pyfunc``: a DataFrame of feature columns in, probabilities out.

The weights travel as the artifact ``classifier`` (the folder of
:func:`captrain.model.save_classifier`: ``spec.json`` and a ``state_dict``), so the model
accepts any batch size (no ``torch.export`` graph). The wrapper's code travels in
``python_model.pkl`` itself: :func:`pickled_by_value` makes cloudpickle store the classes and
functions of :data:`SELF_CONTAINED_MODULES` (this module, :mod:`captrain.model`,
:mod:`captrain.errors`; they import only mlflow, torch, numpy and pandas) by value rather than
by name. So a plain MLflow client without this project installed loads a model folder; a
pickle by name would import ``captrain``, whose package imports Pinocchio. The project itself
never unpickles it: :mod:`captrain.inference` reads the ``classifier`` artifact with today's
code.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cloudpickle
import numpy as np
import pandas as pd
from mlflow.pyfunc import PythonModel

from captrain.model import CapturabilityClassifier, load_classifier

ARTIFACT_KEY = "classifier"
#: The modules whose code is pickled into ``python_model.pkl`` (:func:`pickled_by_value`).
SELF_CONTAINED_MODULES = ("captrain.errors", "captrain.model", "captrain.pyfunc")
#: How the ``classifier`` artifact holds the network (recorded in each model's MLmodel
#: ``metadata.weights_format``): ``spec.json`` plus a ``torch.save`` of the ``state_dict``,
#: loaded with ``weights_only=True``; neither a pickled module nor a ``torch.export`` graph
#: (the ``pt2`` default of ``mlflow.pytorch``, which pins the example's batch size).
WEIGHTS_FORMAT = "spec.json + torch state_dict (weights_only)"
#: The distributions a model folder needs (its ``requirements.txt``): none of this project.
MODEL_REQUIREMENTS = ("mlflow", "cloudpickle", "torch", "numpy", "pandas")


def public_pin(requirement: str) -> str:
    """``requirement`` without a local version label (``torch==2.13.0+cpu`` ->
    ``torch==2.13.0``): PyPI serves no local versions (only the PyTorch index serves
    ``+cpu``), and ``==2.13.0`` still matches ``2.13.0+cpu`` where that wheel is on offer
    (PEP 440), as MLflow's own pins do; from PyPI alone it is the default (CUDA) build."""
    name, sep, version = requirement.partition("==")
    return f"{name}{sep}{version.split('+', 1)[0]}" if sep else requirement


class CapturabilityPyfunc(PythonModel):
    """``predict(DataFrame of the spec's feature columns) -> probability of capture``."""

    classifier: CapturabilityClassifier

    def load_context(self, context: Any) -> None:
        self.classifier = load_classifier(context.artifacts[ARTIFACT_KEY])

    def predict(self, context: Any, model_input: pd.DataFrame, params: Any = None) -> np.ndarray:
        names = list(self.classifier.spec.feature_names)
        missing = [n for n in names if n not in model_input.columns]
        if missing:
            raise ValueError(f"input lacks feature columns {missing}; expected {names}")
        return self.classifier.predict_proba(model_input[names].to_numpy(dtype=np.float64))


@contextlib.contextmanager
def pickled_by_value() -> Iterator[None]:
    """While open, cloudpickle stores :data:`SELF_CONTAINED_MODULES`' code by value (module
    doc); wrap ``mlflow.pyfunc.log_model`` in it. Only the modules it registered are
    unregistered on exit, so it nests and keeps a caller's own registrations. A by-value
    pickle holds bytecode: it loads on the CPython minor version that wrote it (the
    ``python_version`` MLflow records in MLmodel)."""
    registered = cloudpickle.list_registry_pickle_by_value()
    added = [name for name in SELF_CONTAINED_MODULES if name not in registered]
    for name in added:
        cloudpickle.register_pickle_by_value(sys.modules[name])
    try:
        yield
    finally:
        for name in added:
            cloudpickle.unregister_pickle_by_value(sys.modules[name])


def write_python_model(path: Path) -> None:
    """Write a self-contained ``python_model.pkl`` (:func:`pickled_by_value`) to ``path``:
    what ``mlflow.pyfunc.log_model`` writes for ``python_model=CapturabilityPyfunc()``."""
    with pickled_by_value(), open(path, "wb") as f:
        cloudpickle.dump(CapturabilityPyfunc(), f)
