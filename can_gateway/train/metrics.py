"""Classification metrics over the three phases (numpy only: `evaluate` uses them without torch).

Confusion matrices have rows = truth, columns = predicted, in CLASS_NAMES order
(travel, loading, unloading). For single-label multi-class data micro-F1
equals accuracy; it is reported anyway because the paper does.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from can_gateway.core.signals import CLASS_NAMES

N_CLASSES = len(CLASS_NAMES)
LOADING, UNLOADING = 1, 2


def confusion_matrix(truth: npt.ArrayLike, predicted: npt.ArrayLike) -> npt.NDArray[np.int64]:
    t = np.asarray(truth, dtype=np.int64)
    p = np.asarray(predicted, dtype=np.int64)
    if t.shape != p.shape:
        raise ValueError(f"truth {t.shape} and predictions {p.shape} differ in shape")
    valid = (t >= 0) & (t < N_CLASSES) & (p >= 0) & (p < N_CLASSES)
    return np.bincount(t[valid] * N_CLASSES + p[valid], minlength=N_CLASSES**2).reshape(
        N_CLASSES, N_CLASSES
    )


def summary(truth: npt.ArrayLike, predicted: npt.ArrayLike) -> dict[str, Any]:
    """accuracy, f1_micro, f1_macro, per-class F1, confusion, loading<->unloading confusions, windows."""
    return summary_from_confusion(confusion_matrix(truth, predicted))


def summary_from_confusion(cm: npt.NDArray[np.int64]) -> dict[str, Any]:
    cm = np.asarray(cm, dtype=np.int64)
    total = int(cm.sum())
    tp = np.diag(cm).astype(np.float64)
    predicted = cm.sum(axis=0).astype(np.float64)
    actual = cm.sum(axis=1).astype(np.float64)
    denom = predicted + actual
    # A class absent from both truth and predictions counts as perfect (nothing to get wrong).
    f1 = np.where(denom > 0, 2 * tp / np.where(denom > 0, denom, 1.0), 1.0)
    accuracy = float(tp.sum() / total) if total else 0.0
    return {
        "accuracy": accuracy,
        "f1_micro": accuracy,
        "f1_macro": float(f1.mean()),
        "f1_per_class": {name: float(v) for name, v in zip(CLASS_NAMES, f1, strict=True)},
        "confusion": cm.tolist(),
        "loading_unloading_confusions": int(cm[LOADING, UNLOADING] + cm[UNLOADING, LOADING]),
        "windows": total,
    }
