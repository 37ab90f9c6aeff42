"""Pseudo-labels for `adapt` without hand labels: where the rule labeller and the model agree.

What belongs here: the selection rule (which samples of a log become training
targets, and why each other one is left out) and its summary for the report.
numpy only, no torch, no I/O: the inputs are the rule labeller's phases
(core/labeller.py) and the model's decisions after the phase supervisor
(core/supervisor.py: the Y-cycle grammar, a belief per decision), both per
sample of the same log; adapt (train/adapt.py) computes them and trains on
what is kept. Nothing here can see a truth or labels file: a sample is judged
by the two labellers and the inputs' validity only.

A sample is kept, with the phase both give it, when (in this order; the
first that fails is the reason it is left out):

1. `invalid`: its inputs are valid;
2. `no_decision`: the model decided about it (not while its window fills,
   not UNKNOWN);
3. `disagree`: the rule labeller and the supervised model give it the same phase;
4. `unsure`: the supervisor's belief in that phase is at least `min_confidence`;
   except that a run of samples left out for 3 or 4 that lies between two kept
   samples of different phases and is at most `boundary_shift_s` long is kept
   with the rule labeller's phase: a boundary the two place a few samples
   apart, and the rule labeller, which looks ahead, places it better (on the
   development machines it was right on 85 % of the samples of disagreements
   of at most 10 samples, the model on 15 %; of longer ones, on about half);
5. `near_doubt`: no sample left out for reasons 1-4 lies within `margin_s` of it
   (a boundary the two place a few samples apart is doubtful beyond the
   samples where they differ);
6. `short_span`: the run of kept samples of its phase it lies in is at least
   `min_span_s` long (a work phase the two agree on for a blink is more
   likely noise of both than a phase).

The thresholds were chosen on development machines only (tools/pseudo_label_eval.py,
`--set dev`), never on the machines the figures in docs/integrating.md are from.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from can_gateway.core.signals import CLASS_NAMES, SAMPLE_PERIOD_S

IntArray = npt.NDArray[np.int64]
UNLABELLED: Final = -1
KEPT: Final = -1  # `reason` of a kept sample
REASONS: Final = ("invalid", "no_decision", "disagree", "unsure", "near_doubt", "short_span")


@dataclass(frozen=True)
class SelectionRules:
    """How sure both labellers must be before a sample is a training target (module docs)."""

    min_confidence: float = 0.9
    margin_s: float = 0.1
    min_span_s: float = 0.5
    boundary_shift_s: float = 0.2

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_confidence <= 1.0:
            raise ValueError("min_confidence must be in [0, 1]")
        if not (self.margin_s >= 0.0 and self.min_span_s >= 0.0 and self.boundary_shift_s >= 0.0):
            raise ValueError("margin_s, min_span_s and boundary_shift_s must be >= 0")


@dataclass(frozen=True)
class PseudoLabels:
    """Per sample: the label kept (UNLABELLED where left out) and why it was left out."""

    labels: IntArray  # class index, UNLABELLED where left out
    reason: IntArray  # index into REASONS, KEPT where kept
    rule: IntArray  # the rule labeller's class per sample
    model: IntArray  # the supervised model's phase per sample (3: no decision / UNKNOWN)

    def summary(self) -> dict[str, Any]:
        """Samples kept per class, and left out per reason and per the rule labeller's class."""
        kept = self.reason == KEPT
        counts = np.bincount(self.labels[kept], minlength=len(CLASS_NAMES))
        left: dict[str, dict[str, int]] = {}
        for k, name in enumerate(REASONS):
            here = self.rule[self.reason == k]
            per = np.bincount(here, minlength=len(CLASS_NAMES))
            left[name] = {c: int(n) for c, n in zip(CLASS_NAMES, per, strict=True)}
        decided = self.model < len(CLASS_NAMES)
        return {
            "samples": len(self.labels),
            "kept": int(kept.sum()),
            "kept_per_class": {c: int(n) for c, n in zip(CLASS_NAMES, counts, strict=True)},
            "left_out_per_reason": left,
            "rule_model_agreement": (
                float(np.mean(self.rule[decided] == self.model[decided])) if decided.any() else None
            ),
        }


def _runs(mask: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(np.int8), 0]))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _keep_boundary_shifts(reason: IntArray, rule: IntArray, longest: int) -> None:
    """A doubt of the model (disagreement or low belief) of at most `longest` samples between
    two kept samples of different phases is a boundary the two place apart: the rule
    labeller's place is kept (it looks ahead; the model's boundaries lag or lead)."""
    doubt = np.isin(reason, (REASONS.index("disagree"), REASONS.index("unsure")))
    for a, b in _runs(doubt):
        if b - a > longest or a == 0 or b >= len(reason):
            continue
        if reason[a - 1] == KEPT and reason[b] == KEPT and rule[a - 1] != rule[b]:
            reason[a:b] = KEPT


def select_pseudo_labels(
    rule: npt.ArrayLike,
    model_phase: npt.ArrayLike,
    confidence: npt.ArrayLike,
    valid: npt.ArrayLike,
    rules: SelectionRules | None = None,
) -> PseudoLabels:
    """The samples both labellers agree on confidently (module docs), and why the rest are not.

    `rule`: the rule labeller's class per sample (0-2); `model_phase`: the supervised model's
    phase (0-2, anything else: no decision); `confidence`: its belief in that phase (0-1);
    `valid`: whether the sample's inputs are valid.
    """
    cfg = rules or SelectionRules()
    r = np.asarray(rule, dtype=np.int64)
    m = np.asarray(model_phase, dtype=np.int64)
    c = np.asarray(confidence, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    n = len(r)
    if not (len(m) == len(c) == len(ok) == n):
        raise ValueError("rule, model_phase, confidence and valid must have one value per sample")
    if n and (r.min() < 0 or r.max() >= len(CLASS_NAMES)):
        raise ValueError("rule labels must be class indices 0-2")
    decided = (m >= 0) & (m < len(CLASS_NAMES))
    reason = np.full(n, KEPT, dtype=np.int64)
    # Reasons 1-4, first failing one wins: assign from the last to the first.
    tests = (
        ~ok,
        ~decided,
        decided & (m != r),
        ~(c >= cfg.min_confidence),
    )
    for k in reversed(range(len(tests))):
        reason[tests[k]] = k
    shift = round(cfg.boundary_shift_s / SAMPLE_PERIOD_S)
    if shift:
        _keep_boundary_shifts(reason, r, shift)
    doubtful = reason != KEPT
    margin = round(cfg.margin_s / SAMPLE_PERIOD_S)
    if margin and doubtful.any():
        near = np.convolve(doubtful.astype(np.int64), np.ones(2 * margin + 1, np.int64), "same") > 0
        reason[near & ~doubtful] = REASONS.index("near_doubt")
    min_span = round(cfg.min_span_s / SAMPLE_PERIOD_S)
    kept = reason == KEPT
    for k in range(len(CLASS_NAMES)):
        for a, b in _runs(kept & (r == k)):
            if b - a < min_span:
                reason[a:b] = REASONS.index("short_span")
    labels = np.where(reason == KEPT, r, UNLABELLED).astype(np.int64)
    return PseudoLabels(labels=labels, reason=reason, rule=r, model=np.where(decided, m, 3))
