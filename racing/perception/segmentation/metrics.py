"""Segmentation metrics from one confusion matrix: IoU, recall and precision per class, mIoU,
pixel accuracy, and the severe-error rate a driver cares about.

The confusion matrix counts pixels, rows the true class and columns the predicted one (the
same orientation as the ground matrix D). IoU is ``TP / (TP + FP + FN)`` (the paper's §5); a
class neither present nor predicted has no IoU and is left out of the mean. The severe-error
rate is the share of the pixels whose truth is not drivable (grass, barrier) that are predicted
drivable (road, marking, kerb): the mistake that steers a car off the track.
"""

from __future__ import annotations

import numpy as np

from racing.perception.segmentation.model import CLASSES

NOT_DRIVABLE = ("grass", "barrier")
DRIVABLE = ("road", "marking", "kerb")


def confusion_matrix(truth: np.ndarray, predicted: np.ndarray, n_classes: int = len(CLASSES)) -> np.ndarray:
    """(C, C) int64 pixel counts, ``[true, predicted]``."""
    truth, predicted = np.asarray(truth).ravel().astype(np.int64), np.asarray(predicted).ravel().astype(np.int64)
    if truth.shape != predicted.shape:
        raise ValueError(f"truth has {truth.size} pixels, the prediction {predicted.size}")
    if truth.size and (truth.min() < 0 or truth.max() >= n_classes or predicted.min() < 0
                       or predicted.max() >= n_classes):
        raise ValueError(f"class indices must be in 0..{n_classes - 1}")
    return np.bincount(truth * n_classes + predicted, minlength=n_classes * n_classes).reshape(n_classes, n_classes)


def _ratio(num: float, den: float) -> float | None:
    return float(num / den) if den > 0 else None


def severe_error_rate(confusion: np.ndarray, classes=CLASSES) -> float | None:
    rows = [classes.index(c) for c in NOT_DRIVABLE]
    cols = [classes.index(c) for c in DRIVABLE]
    return _ratio(confusion[np.ix_(rows, cols)].sum(), confusion[rows].sum())


def segmentation_scores(confusion: np.ndarray, classes=CLASSES) -> dict:
    """``classes.{name}.{iou,recall,precision}``, ``miou``, ``pixel_accuracy``, ``severe_error_rate``,
    ``confusion`` (nested lists); a ratio with nothing to divide by is None."""
    confusion = np.asarray(confusion, dtype=np.int64)
    tp = np.diag(confusion).astype(np.float64)
    truth, predicted = confusion.sum(1), confusion.sum(0)
    per_class = {}
    for k, name in enumerate(classes):
        per_class[name] = {"iou": _ratio(tp[k], truth[k] + predicted[k] - tp[k]),
                           "recall": _ratio(tp[k], truth[k]),
                           "precision": _ratio(tp[k], predicted[k])}
    ious = [v["iou"] for v in per_class.values() if v["iou"] is not None]
    return {"classes": per_class,
            "miou": float(np.mean(ious)) if ious else None,
            "pixel_accuracy": _ratio(tp.sum(), confusion.sum()),
            "severe_error_rate": severe_error_rate(confusion, classes),
            "confusion": confusion.tolist()}
