"""PNG figures of a test evaluation: confusion matrix, ROC curve, reliability diagram."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt

from captrain.metrics import ClassificationReport, reliability, roc_curve


def save_figures(
    report: ClassificationReport,
    labels: npt.NDArray[np.bool_],
    probabilities: npt.NDArray[np.float64],
    folder: Path,
    title: str,
) -> list[Path]:
    """Write ``confusion_matrix.png``, ``roc_curve.png`` and ``reliability.png``."""
    folder.mkdir(parents=True, exist_ok=True)
    return [
        _confusion(report, folder / "confusion_matrix.png", title),
        _roc(labels, probabilities, report.roc_auc, folder / "roc_curve.png", title),
        _reliability(labels, probabilities, report.ece, folder / "reliability.png", title),
    ]


def _confusion(report: ClassificationReport, path: Path, title: str) -> Path:
    matrix = np.array([[report.tn, report.fp], [report.fn, report.tp]])
    fig, ax = plt.subplots(figsize=(4, 4))
    ax.imshow(matrix, cmap="Blues")
    for (i, j), count in np.ndenumerate(matrix):
        ax.text(j, i, str(count), ha="center", va="center")
    ax.set_xticks([0, 1], ["not captured", "captured"])
    ax.set_yticks([0, 1], ["not captured", "captured"])
    ax.set_xlabel("predicted")
    ax.set_ylabel("label")
    ax.set_title(f"{title}: accuracy {report.accuracy:.3f}")
    return _save(fig, path)


def _roc(
    labels: npt.NDArray[np.bool_], p: npt.NDArray[np.float64], auc: float, path: Path, title: str
) -> Path:
    fpr, tpr = roc_curve(labels, p)
    fig, ax = plt.subplots(figsize=(4, 4))
    ax.plot(fpr, tpr, label=f"AUC {auc:.3f}")
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.set_title(title)
    ax.legend(loc="lower right")
    return _save(fig, path)


def _reliability(
    labels: npt.NDArray[np.bool_], p: npt.NDArray[np.float64], ece: float, path: Path, title: str
) -> Path:
    r = reliability(labels, p)
    fig, ax = plt.subplots(figsize=(4, 4))
    full = r.count > 0
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.plot(r.confidence[full], r.frequency[full], "o-", label=f"ECE {ece:.3f}")
    ax.set_xlabel("predicted probability")
    ax.set_ylabel("observed frequency of capture")
    ax.set_title(title)
    ax.legend(loc="upper left")
    return _save(fig, path)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
