"""Pseudo-labels for `adapt` without labels: the selection rules, hand-built cases (no torch)."""

from __future__ import annotations

import numpy as np
import pytest

from can_gateway.train.pseudo import (
    KEPT,
    REASONS,
    UNLABELLED,
    SelectionRules,
    select_pseudo_labels,
)

T, L, U, UNKNOWN = 0, 1, 2, 3
# No margin and no minimum span unless a test asks for them: each rule on its own.
PLAIN = SelectionRules(min_confidence=0.9, margin_s=0.0, min_span_s=0.0, boundary_shift_s=0.0)


def _select(rule, model, conf=None, valid=None, rules=PLAIN):  # type: ignore[no-untyped-def]
    n = len(rule)
    conf = np.full(n, 0.99) if conf is None else np.asarray(conf, dtype=float)
    valid = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    return select_pseudo_labels(np.asarray(rule), np.asarray(model), conf, valid, rules)


def _why(sel) -> list[str]:  # type: ignore[no-untyped-def]
    return ["kept" if r == KEPT else REASONS[r] for r in sel.reason.tolist()]


def test_where_both_agree_confidently_the_label_is_theirs() -> None:
    sel = _select([T, T, L, L, U, U, T], [T, T, L, L, U, U, T])
    assert sel.labels.tolist() == [T, T, L, L, U, U, T]
    assert set(_why(sel)) == {"kept"}


def test_each_reason_and_the_first_one_wins() -> None:
    rule = [T, L, L, U, T, T, L]
    model = [T, L, T, U, UNKNOWN, T, L]
    conf = [0.99, 0.5, 0.99, 0.99, 0.0, 0.99, 0.95]
    valid = [True, True, True, True, True, False, True]
    sel = _select(rule, model, conf, valid)
    # 1: unsure; 2: disagree (travel vs loading); 4: no decision; 5: invalid (even though both
    # say travel, confidently); 6: 0.95 >= 0.9
    assert _why(sel) == ["kept", "unsure", "disagree", "kept", "no_decision", "invalid", "kept"]
    assert sel.labels.tolist() == [T, UNLABELLED, UNLABELLED, U, UNLABELLED, UNLABELLED, L]
    # a disagreement with low confidence is counted as a disagreement (the first reason)
    assert _why(_select([L], [T], [0.1])) == ["disagree"]


def test_a_boundary_placed_apart_leaves_out_its_neighbourhood() -> None:
    # Rule: loading from sample 20; model: from 23. 20-22 disagree; a margin of 0.1 s (5
    # samples) leaves out 15-19 and 23-27 too.
    rule = [T] * 20 + [L] * 40
    model = [T] * 23 + [L] * 37
    rules = SelectionRules(min_confidence=0.9, margin_s=0.1, min_span_s=0.0, boundary_shift_s=0.0)
    why = _why(_select(rule, model, rules=rules))
    assert why[20:23] == ["disagree"] * 3
    assert why[15:20] == ["near_doubt"] * 5 and why[23:28] == ["near_doubt"] * 5
    assert set(why[:15]) == {"kept"} and set(why[28:]) == {"kept"}


def test_a_blink_both_agree_on_is_left_out_as_a_short_span() -> None:
    # Both say loading for 10 samples (0.2 s) inside travel: shorter than min_span_s 0.5 s.
    rule = model = [T] * 40 + [L] * 10 + [T] * 40
    rules = SelectionRules(min_confidence=0.9, margin_s=0.0, min_span_s=0.5, boundary_shift_s=0.0)
    sel = _select(rule, model, rules=rules)
    assert set(_why(sel)[40:50]) == {"short_span"}
    assert set(_why(sel)[:40]) == {"kept"} and set(_why(sel)[50:]) == {"kept"}
    # 25 samples (0.5 s) are kept
    long = [T] * 40 + [L] * 25 + [T] * 40
    assert set(_why(_select(long, long, rules=rules))[40:65]) == {"kept"}


def test_the_summary_counts_kept_per_class_and_left_out_per_reason_and_rule_class() -> None:
    sel = _select([T, L, L, U, U], [T, L, T, U, UNKNOWN])
    s = sel.summary()
    assert s["samples"] == 5 and s["kept"] == 3
    assert s["kept_per_class"] == {"travel": 1, "loading": 1, "unloading": 1}
    assert s["left_out_per_reason"]["disagree"] == {"travel": 0, "loading": 1, "unloading": 0}
    assert s["left_out_per_reason"]["no_decision"] == {"travel": 0, "loading": 0, "unloading": 1}
    assert s["rule_model_agreement"] == pytest.approx(3 / 4)  # of the 4 decided samples


def test_bad_shapes_and_rules_are_refused() -> None:
    with pytest.raises(ValueError, match="one value per sample"):
        select_pseudo_labels(np.zeros(3, int), np.zeros(2, int), np.ones(3), np.ones(3, bool))
    with pytest.raises(ValueError, match="class indices"):
        _select([T, 5], [T, T])
    with pytest.raises(ValueError, match="min_confidence"):
        SelectionRules(min_confidence=1.5)


def test_a_short_doubt_between_two_phases_keeps_the_rule_labellers_boundary() -> None:
    # Rule: loading from 30; model: from 34 (a boundary 4 samples apart), then unsure for 3
    # samples at the end of loading; and a 4-sample loading blink by the rule labeller only,
    # inside travel (the same phase on both sides): that stays left out.
    rule = [T] * 30 + [L] * 30 + [T] * 30 + [L] * 4 + [T] * 30
    model = [T] * 34 + [L] * 26 + [T] * 64
    conf = np.full(len(rule), 0.99)
    conf[57:60] = 0.6
    rules = SelectionRules(min_confidence=0.9, margin_s=0.0, min_span_s=0.0, boundary_shift_s=0.1)
    sel = _select(rule, model, conf, rules=rules)
    assert sel.labels[30:34].tolist() == [L] * 4  # the rule labeller's place of the boundary
    assert sel.labels[57:60].tolist() == [L] * 3
    assert set(_why(sel)[90:94]) == {"disagree"}
    # longer than boundary_shift_s (5 samples): left out
    late = [T] * 37 + [L] * 23 + [T] * 64
    sel = _select(rule, late, rules=rules)
    assert set(_why(sel)[30:37]) == {"disagree"}
