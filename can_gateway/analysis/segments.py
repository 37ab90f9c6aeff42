"""Event-level scores of a phase sequence against labels: segments, not samples.

Per-sample accuracy hides what an operator and a drive controller see: every short
blip is a phase change. These are the action-segmentation measures (Lea et al.,
"Temporal convolutional networks for action segmentation and detection", CVPR 2017,
the F1@k and edit score as MS-TCN computes them), on the labelled decisions:

- segments per class, predicted and true (a run of one phase; unknown is a class of
  its own on the predicted side, so a fault gap inside travel splits it);
- spurious segments per hour: predicted loading and unloading segments that overlap
  no true segment of their class;
- fragmentation per class: predicted segments of the class that overlap a true one,
  per true segment (1.0: each true segment seen as one);
- F1@{10,25,50}: a predicted segment is a hit when its IoU with a true segment of
  its class, not yet hit, is >= the threshold (the best such segment);
- edit score: 100 (1 - Levenshtein(predicted labels, true labels) / the longer);
- Y cycles (core/cycles.py) on the truth and on the prediction: counts, and the cycle
  time error of cycles matched by their start within CYCLE_MATCH_S.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from can_gateway.core.cycles import track_cycles

CLASSES = ("travel", "loading", "unloading")
UNKNOWN = 3
WORK = (1, 2)
OVERLAPS = (0.10, 0.25, 0.50)
CYCLE_MATCH_S = 5.0  # a predicted cycle starting further from a true one: not the same cycle

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


def runs(phase: IntArray) -> tuple[IntArray, IntArray, IntArray]:
    """(label, first index, end index exclusive) of each run of equal values."""
    phase = np.asarray(phase, dtype=np.int64)
    if len(phase) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    change = np.flatnonzero(np.diff(phase)) + 1
    starts = np.r_[0, change].astype(np.int64)
    ends = np.r_[change, len(phase)].astype(np.int64)
    return phase[starts], starts, ends


def _overlap(a0: IntArray, a1: IntArray, b0: int, b1: int) -> IntArray:
    out: IntArray = np.maximum(0, np.minimum(a1, b1) - np.maximum(a0, b0))
    return out


def f1_at(pred: IntArray, truth: IntArray, threshold: float) -> float | None:
    """Segmental F1 at IoU `threshold` (MS-TCN's f_score), None when both sides are empty."""
    p_lab, p0, p1 = runs(pred)
    t_lab, t0, t1 = runs(truth)
    hit = np.zeros(len(t_lab), dtype=bool)
    tp = fp = 0
    for lab, s, e in zip(p_lab.tolist(), p0.tolist(), p1.tolist(), strict=True):
        same = t_lab == lab
        inter = _overlap(t0, t1, s, e)
        union = np.maximum(t1, e) - np.minimum(t0, s)
        iou = np.where(same, inter / union, 0.0)
        k = int(np.argmax(iou)) if len(iou) else -1
        if k >= 0 and iou[k] >= threshold and not hit[k]:
            tp += 1
            hit[k] = True
        else:
            fp += 1
    fn = int((~hit).sum())
    if tp + fp + fn == 0:
        return None
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


def edit_score(pred: IntArray, truth: IntArray) -> float | None:
    """100 (1 - normalised Levenshtein distance) of the segment label sequences."""
    a = runs(pred)[0].tolist()
    b = runs(truth)[0].tolist()
    if not a and not b:
        return None
    row = list(range(len(b) + 1))
    for i, x in enumerate(a, 1):
        prev, row[0] = row[0], i
        for j, y in enumerate(b, 1):
            prev, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, prev + (x != y))
    return (1.0 - row[len(b)] / max(len(a), len(b))) * 100.0


def event_scores(t: FloatArray, truth: IntArray, pred: IntArray, period_s: float) -> dict[str, Any]:
    """The module's measures for labelled decisions at times `t` (truth codes 0-2,
    predicted codes 0-3)."""
    t = np.asarray(t, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.int64)
    pred = np.asarray(pred, dtype=np.int64)
    hours = len(t) * period_s / 3600.0
    p_lab, p0, p1 = runs(pred)
    t_lab, t0, t1 = runs(truth)
    per_class: dict[str, dict[str, Any]] = {}
    spurious = 0
    for k, name in enumerate(CLASSES):
        true_k = np.flatnonzero(t_lab == k)
        pred_k = np.flatnonzero(p_lab == k)
        overlapping = [
            int((_overlap(p0[pred_k], p1[pred_k], int(t0[i]), int(t1[i])) > 0).sum())
            for i in true_k
        ]
        lonely = sum(
            1
            for j in pred_k
            if not (_overlap(t0[true_k], t1[true_k], int(p0[j]), int(p1[j])) > 0).any()
        )
        if k in WORK:
            spurious += lonely
        per_class[name] = {
            "true_segments": len(true_k),
            "predicted_segments": len(pred_k),
            "spurious_segments": lonely,
            "fragmentation": round(float(np.mean(overlapping)), 4) if overlapping else None,
        }
    true_cycles = track_cycles(t.tolist(), truth.tolist())
    pred_cycles = track_cycles(t.tolist(), pred.tolist())
    starts = np.asarray([c.start_t for c in pred_cycles.cycles], dtype=np.float64)
    errors: list[float] = []
    for c in true_cycles.cycles:
        if not len(starts) or c.cycle_s is None:
            continue
        k = int(np.argmin(np.abs(starts - c.start_t)))
        other = pred_cycles.cycles[k].cycle_s
        if abs(starts[k] - c.start_t) <= CYCLE_MATCH_S and other is not None:
            errors.append(other - c.cycle_s)
    n_true, n_pred = len(true_cycles.cycles), len(pred_cycles.cycles)

    def rounded(v: float | None, digits: int = 4) -> float | None:
        return None if v is None else round(v, digits)

    return {
        "segments": per_class,
        "spurious_work_segments": spurious,
        "spurious_work_segments_per_hour": round(spurious / hours, 3) if hours > 0 else None,
        **{f"f1@{round(q * 100)}": rounded(f1_at(pred, truth, q)) for q in OVERLAPS},
        "edit_score": rounded(edit_score(pred, truth), 2),
        "y_cycles": {
            "true": n_true,
            "predicted": n_pred,
            "error_share": round((n_pred - n_true) / n_true, 4) if n_true else None,
            "aborted_predicted": pred_cycles.aborted,
            "matched": len(errors),
            "cycle_time_error_s": {
                "median": round(float(np.median(errors)), 3) if errors else None,
                "median_abs": round(float(np.median(np.abs(errors))), 3) if errors else None,
            },
        },
    }
