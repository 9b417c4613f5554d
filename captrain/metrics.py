"""Test-set metrics of a binary classifier: pure numpy, no plotting.

Precision, recall and accuracy come with 95 % Wilson score intervals. Precision and accuracy
depend on the share of captures in the test set (its prevalence); recall and specificity do
not. The *balanced* figures are those the same classifier would score on a test set with as
many captures as non-captures: ``balanced_accuracy = (recall + specificity) / 2`` and
``balanced_precision = recall / (recall + 1 - specificity)``. They compare a test set of any
balance with one of 50 % (the paper's four precision / recall / accuracy triples each imply a
test set 47.6-53.3 % captured, docs/results.md). Their 95 % intervals are built from the
Wilson intervals ``[l_R, u_R]`` of recall and ``[l_S, u_S]`` of specificity (two independent
binomials), so that they never claim more than their parts: for the balanced accuracy
Newcombe's MOVER interval of a mean of two proportions, ``BA - sqrt((R - l_R)^2 + (S -
l_S)^2) / 2`` to ``BA + sqrt((u_R - R)^2 + (u_S - S)^2) / 2``; for the balanced precision,
which rises with recall and falls with ``F = 1 - S``, the conservative ``[l_R / (l_R + 1 -
l_S), u_R / (u_R + 1 - u_S)]``. ROC AUC is the
Mann-Whitney statistic (ties count one half); the Brier score is the mean squared error of
the probability; the expected calibration error (ECE) is
``sum_b n_b / n * |captured_b - mean_probability_b|`` over equal-width bins of the capture
probability (``captured_b``: the share of bin ``b``'s samples that were captured; the
reliability-diagram form for a probability of one class, not the top-label confidence).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

Z_95 = 1.959963984540054  # standard normal quantile of 0.975


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (``(0, 1)`` when ``trials == 0``)."""
    if trials < 0 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials, got {successes}/{trials}")
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    z2n = z * z / trials
    centre = (p + z2n / 2.0) / (1.0 + z2n)
    half = z * np.sqrt(p * (1.0 - p) / trials + z2n / (4.0 * trials)) / (1.0 + z2n)
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def roc_auc(labels: npt.ArrayLike, scores: npt.ArrayLike) -> float:
    """Area under the ROC curve (NaN when only one class is present)."""
    y = np.asarray(labels, dtype=bool)
    s = np.asarray(scores, dtype=float)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = _average_ranks(s)
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


def _average_ranks(values: FloatArray) -> FloatArray:
    """Ranks from 1, ties sharing their mean rank."""
    order = np.argsort(values, kind="mergesort")
    sorted_values = values[order]
    ranks = np.empty(len(values))
    start = 0
    while start < len(values):
        stop = start + 1
        while stop < len(values) and sorted_values[stop] == sorted_values[start]:
            stop += 1
        ranks[order[start:stop]] = (start + stop + 1) / 2.0
        start = stop
    return ranks


def roc_curve(labels: npt.ArrayLike, scores: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """False and true positive rates at every distinct threshold, from (0, 0) to (1, 1)."""
    y = np.asarray(labels, dtype=bool)
    s = np.asarray(scores, dtype=float)
    thresholds = np.unique(s)[::-1]
    tp = np.array([(y & (s >= t)).sum() for t in thresholds], dtype=float)
    fp = np.array([(~y & (s >= t)).sum() for t in thresholds], dtype=float)
    tpr = np.concatenate([[0.0], tp / max(int(y.sum()), 1)])
    fpr = np.concatenate([[0.0], fp / max(int((~y).sum()), 1)])
    return fpr, tpr


def brier_score(labels: npt.ArrayLike, probabilities: npt.ArrayLike) -> float:
    """Mean squared difference of probability and label."""
    y = np.asarray(labels, dtype=float)
    return float(np.mean((np.asarray(probabilities, dtype=float) - y) ** 2))


@dataclass(frozen=True)
class Reliability:
    """Per-bin calibration: bin edges, mean confidence, observed frequency and count."""

    edges: FloatArray
    confidence: FloatArray  # NaN for empty bins
    frequency: FloatArray  # NaN for empty bins
    count: npt.NDArray[np.int64]


def reliability(labels: npt.ArrayLike, probabilities: npt.ArrayLike, bins: int = 10) -> Reliability:
    """Equal-width bins of the predicted probability (the last bin includes 1)."""
    y = np.asarray(labels, dtype=float)
    p = np.asarray(probabilities, dtype=float)
    edges = np.linspace(0.0, 1.0, bins + 1)
    index = np.clip(np.digitize(p, edges[1:-1], right=False), 0, bins - 1)
    count = np.bincount(index, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        confidence = np.bincount(index, weights=p, minlength=bins) / count
        frequency = np.bincount(index, weights=y, minlength=bins) / count
    return Reliability(edges, confidence, frequency, count)


def expected_calibration_error(
    labels: npt.ArrayLike, probabilities: npt.ArrayLike, bins: int = 10
) -> float:
    """``sum_b n_b / n |frequency_b - confidence_b|`` over non-empty bins."""
    r = reliability(labels, probabilities, bins)
    full = r.count > 0
    gaps = np.abs(r.frequency[full] - r.confidence[full])
    return float(np.sum(r.count[full] * gaps) / np.sum(r.count))


@dataclass(frozen=True)
class ClassificationReport:
    """Metrics of probabilities against labels at a decision threshold.

    Intervals are 95 % Wilson intervals, and for the balanced figures intervals built from
    the Wilson intervals of recall and specificity (module doc); ``precision`` is NaN when
    nothing is predicted captured, ``recall`` when nothing is captured.
    """

    n: int
    tp: int
    fp: int
    tn: int
    fn: int
    accuracy: float
    accuracy_ci: tuple[float, float]
    precision: float
    precision_ci: tuple[float, float]
    recall: float
    recall_ci: tuple[float, float]
    roc_auc: float
    brier: float
    ece: float

    @property
    def specificity(self) -> float:
        """Share of the non-captures predicted not captured (NaN without non-captures)."""
        return self.tn / (self.tn + self.fp) if self.tn + self.fp else float("nan")

    @property
    def specificity_ci(self) -> tuple[float, float]:
        """95 % Wilson interval of :attr:`specificity`."""
        return wilson_interval(self.tn, self.tn + self.fp)

    @property
    def balanced_accuracy(self) -> float:
        """Accuracy on a test set half captures: ``(recall + specificity) / 2``."""
        return (self.recall + self.specificity) / 2.0

    @property
    def balanced_accuracy_ci(self) -> tuple[float, float]:
        """95 % MOVER interval of :attr:`balanced_accuracy` (module doc)."""
        r, sp = self.recall, self.specificity
        if not (np.isfinite(r) and np.isfinite(sp)):
            return 0.0, 1.0
        (lr, ur), (ls, us) = self.recall_ci, self.specificity_ci
        centre = (r + sp) / 2.0
        lo = centre - float(np.hypot(r - lr, sp - ls)) / 2.0
        hi = centre + float(np.hypot(ur - r, us - sp)) / 2.0
        return max(0.0, lo), min(1.0, hi)

    @property
    def balanced_precision(self) -> float:
        """Precision on a test set half captures: ``recall / (recall + 1 - specificity)``
        (NaN when nothing would be predicted captured)."""
        return _balanced_precision(self.recall, self.specificity)

    @property
    def balanced_precision_ci(self) -> tuple[float, float]:
        """95 % conservative interval of :attr:`balanced_precision` (module doc)."""
        if not np.isfinite(self.balanced_precision):
            return 0.0, 1.0
        (lr, ur), (ls, us) = self.recall_ci, self.specificity_ci
        lo, hi = _balanced_precision(lr, ls), _balanced_precision(ur, us)
        return (0.0 if np.isnan(lo) else lo), (1.0 if np.isnan(hi) else hi)

    def as_metrics(self, prefix: str = "test_") -> dict[str, float]:
        """Flat ``{name: value}`` for MLflow (intervals as ``_lo``/``_hi``)."""
        out: dict[str, float] = {}
        names = ("accuracy", "precision", "recall", "specificity")
        for name in (*names, "balanced_accuracy", "balanced_precision"):
            lo, hi = getattr(self, f"{name}_ci")
            out |= {f"{prefix}{name}": getattr(self, name)}
            out |= {f"{prefix}{name}_ci95_lo": lo, f"{prefix}{name}_ci95_hi": hi}
        out |= {f"{prefix}roc_auc": self.roc_auc, f"{prefix}brier": self.brier}
        out |= {f"{prefix}ece": self.ece, f"{prefix}n": float(self.n)}
        return out


def _balanced_precision(recall: float, specificity: float) -> float:
    """``recall / (recall + 1 - specificity)``, NaN when that is 0 / 0 or undefined."""
    denominator = recall + 1.0 - specificity
    return recall / denominator if denominator > 0 else float("nan")


def classification_report(
    labels: npt.ArrayLike, probabilities: npt.ArrayLike, threshold: float = 0.5, bins: int = 10
) -> ClassificationReport:
    """All test metrics of ``probabilities`` (captured when ``>= threshold``)."""
    y = np.asarray(labels, dtype=bool)
    p = np.asarray(probabilities, dtype=float)
    predicted = p >= threshold
    tp, fp = int((predicted & y).sum()), int((predicted & ~y).sum())
    tn, fn = int((~predicted & ~y).sum()), int((~predicted & y).sum())
    n = len(y)

    def ratio(k: int, m: int) -> float:
        return k / m if m else float("nan")

    return ClassificationReport(
        n=n,
        tp=tp,
        fp=fp,
        tn=tn,
        fn=fn,
        accuracy=ratio(tp + tn, n),
        accuracy_ci=wilson_interval(tp + tn, n),
        precision=ratio(tp, tp + fp),
        precision_ci=wilson_interval(tp, tp + fp),
        recall=ratio(tp, tp + fn),
        recall_ci=wilson_interval(tp, tp + fn),
        roc_auc=roc_auc(y, p),
        brier=brier_score(y, p),
        ece=expected_calibration_error(y, p, bins),
    )


def threshold_at_specificity(
    labels: npt.ArrayLike, probabilities: npt.ArrayLike, specificity: float
) -> float:
    """The lowest threshold at which at least ``specificity`` of the non-captures fall below
    it (predicted not captured: ``p < threshold``): the float just above the k-th lowest
    non-capture probability, ``k = ceil(specificity * non-captures)``.

    An operating point by specificity: on a validation split (:func:`captrain.train.train`'s
    ``operating_specificity``) it is held out from the test set; on the test set itself
    (``benchmarks/shipped_errors.py --at-specificity``) it only says where the test ROC curve
    passes."""
    if not 0.0 <= specificity <= 1.0:
        raise ValueError(f"specificity: {specificity} is not in [0, 1]; e.g. 0.96")
    y = np.asarray(labels, dtype=bool)
    negatives = np.sort(np.asarray(probabilities, dtype=float)[~y])
    if negatives.size == 0:
        raise ValueError("the labels hold no non-captures: no specificity to reach")
    k = int(np.ceil(specificity * negatives.size))
    return 0.0 if k == 0 else float(np.nextafter(negatives[k - 1], np.inf))
