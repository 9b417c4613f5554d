"""The classifier as an MLflow ``pyfunc``: a DataFrame of feature columns in, probabilities out.

The weights travel as the artifact ``classifier`` (the folder of
:func:`captrain.model.save_classifier`: ``spec.json`` and a ``state_dict``), so the model
loads with the plain MLflow client and accepts any batch size (no ``torch.export`` graph).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
from mlflow.pyfunc import PythonModel

from captrain.model import CapturabilityClassifier, load_classifier

ARTIFACT_KEY = "classifier"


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
