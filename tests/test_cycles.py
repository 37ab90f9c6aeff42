"""The Y-cycle tracker (core/cycles.py) on hand-built phase sequences, and the event
scores (analysis/segments.py) against hand counts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_gateway.analysis.segments import edit_score, event_scores, f1_at, runs
from can_gateway.core.cycles import (
    LOADING,
    TRAVEL,
    UNKNOWN,
    UNLOADING,
    CycleConfig,
    CycleTracker,
    track_cycles,
)

P = 0.02  # 50 Hz
T, L, U, X = TRAVEL, LOADING, UNLOADING, UNKNOWN


def sequence(*parts: tuple[int, float]) -> tuple[list[float], list[int]]:
    """(t, phase) at 50 Hz from (phase, seconds) parts."""
    t: list[float] = []
    phase: list[int] = []
    for p, seconds in parts:
        for _ in range(round(seconds / P)):
            t.append(1000.0 + len(t) * P)
            phase.append(p)
    return t, phase


def cycles_of(*parts: tuple[int, float], energy: list[float] | None = None):
    t, phase = sequence(*parts)
    return track_cycles(t, phase, energy)


def test_two_plain_cycles_are_timed_loading_start_to_loading_start() -> None:
    counts = cycles_of((T, 5), (L, 4), (T, 8), (U, 3), (T, 10), (L, 4), (T, 8), (U, 3), (T, 6))
    assert len(counts.cycles) == 2
    first, second = counts.cycles
    assert first.start_t == pytest.approx(1005.0)
    assert first.loading_s == pytest.approx(4.0)
    assert first.loaded_travel_s == pytest.approx(8.0)
    assert first.unloading_s == pytest.approx(3.0)
    assert first.cycle_s == pytest.approx(4 + 8 + 3 + 10)
    assert first.loadings == 1
    # the last one has its unloading but no next loading: counted, not timed
    assert (
        second.cycle_s is None and second.end_t is None and second.unloading_s == pytest.approx(3)
    )
    assert counts.aborted == 0 and counts.unloading_without_loading == 0


def test_a_re_dig_is_one_cycle_with_two_loadings() -> None:
    counts = cycles_of((T, 5), (L, 3), (T, 4), (L, 2.5), (T, 8), (U, 3), (T, 10), (L, 3))
    assert len(counts.cycles) == 1
    c = counts.cycles[0]
    assert c.loadings == 2
    assert c.loading_s == pytest.approx(3 + 4 + 2.5)  # first start to last end
    assert c.cycle_s == pytest.approx(3 + 4 + 2.5 + 8 + 3 + 10)


def test_blips_are_not_segments() -> None:
    # a 0.1 s unloading and a 0.6 s loading inside travel, a 0.4 s travel inside loading
    counts = cycles_of(
        (T, 5),
        (U, 0.1),
        (T, 3),
        (L, 0.6),
        (T, 3),
        (L, 2),
        (T, 0.4),
        (L, 2),
        (T, 8),
        (U, 3),
        (T, 10),
        (L, 3),
    )
    assert len(counts.cycles) == 1
    c = counts.cycles[0]
    assert c.loadings == 1  # the travel blip did not make a re-dig
    assert c.start_t == pytest.approx(1000 + 5 + 0.1 + 3 + 0.6 + 3)
    assert c.cycle_s == pytest.approx(2 + 0.4 + 2 + 8 + 3 + 10)
    assert counts.unloading_without_loading == 0


def test_aborted_loading_and_unloading_without_loading() -> None:
    # the log starts loaded (an unloading with no loading), then a loading that a long
    # fault ends before any unloading, then one good cycle
    counts = cycles_of(
        (T, 3), (U, 3), (T, 5), (L, 4), (T, 2), (X, 5), (T, 5), (L, 4), (T, 8), (U, 3), (T, 2)
    )
    assert counts.unloading_without_loading == 1
    assert counts.aborted == 1
    assert len(counts.cycles) == 1
    assert counts.cycles[0].loading_s == pytest.approx(4)


def test_a_gap_mid_cycle_after_the_unloading_keeps_the_cycle_untimed() -> None:
    t, phase = sequence((T, 5), (L, 4), (T, 8), (U, 3), (T, 2))
    t2, phase2 = sequence((T, 5), (L, 4), (T, 8), (U, 3))
    t += [x + t[-1] + 30.0 for x in t2]  # 30 s without decisions
    counts = track_cycles(t, phase + phase2)
    assert len(counts.cycles) == 2
    assert counts.cycles[0].cycle_s is None  # its end is in the gap: not timed
    assert counts.cycles[0].unloading_s == pytest.approx(3)


def test_a_short_unknown_inside_a_loading_does_not_end_it() -> None:
    counts = cycles_of((T, 5), (L, 2), (X, 1.0), (L, 2), (T, 8), (U, 3), (T, 5), (L, 3))
    assert len(counts.cycles) == 1 and counts.aborted == 0
    assert counts.cycles[0].loading_s == pytest.approx(5)


def test_energy_per_cycle_is_the_rise_of_the_energy_input_over_the_cycle() -> None:
    t, phase = sequence((T, 5), (L, 4), (T, 8), (U, 3), (T, 10), (L, 4), (T, 1))
    energy = [0.5 * i for i in range(len(t))]  # 0.5 kJ a sample
    counts = track_cycles(t, phase, energy)
    c = counts.cycles[0]
    assert c.energy_kj == pytest.approx(0.5 * round(c.cycle_s / P))


def test_step_reports_a_cycle_when_the_next_loading_stands() -> None:
    tracker = CycleTracker(CycleConfig(min_loading_s=1.0))
    t, phase = sequence((T, 5), (L, 4), (T, 8), (U, 3), (T, 10), (L, 4))
    reported = [(ti, c) for ti, p in zip(t, phase, strict=True) if (c := tracker.step(ti, p))]
    assert len(reported) == 1
    when, cycle = reported[0]
    assert cycle.end_t == pytest.approx(1030.0)
    assert when == pytest.approx(1031.0)  # the next loading's minimum after its start
    assert tracker.completed == 1


def test_non_finite_time_is_ignored() -> None:
    tracker = CycleTracker()
    assert tracker.step(math.nan, LOADING) is None
    assert tracker.counts.cycles == []


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from([T, L, U, X]), st.floats(0.02, 12.0)), min_size=1, max_size=40
    )
)
def test_cycles_are_ordered_and_never_more_than_unloadings(parts) -> None:
    t, phase = sequence(*parts)
    if not t:
        return
    counts = track_cycles(t, phase)
    # each cycle needs an unloading run of its own (unknown between runs is no evidence)
    known = [p for p, s in parts if p != X and round(s / P) > 0]
    unloading_runs = sum(1 for i, p in enumerate(known) if p == U and (i == 0 or known[i - 1] != U))
    assert len(counts.cycles) <= unloading_runs
    for a, b in zip(counts.cycles, counts.cycles[1:], strict=False):
        assert a.start_t < b.start_t
        assert a.end_t is None or a.end_t <= b.start_t + 1e-9
    for c in counts.cycles:
        assert c.loading_s >= 1.0 - 1e-9 and c.loaded_travel_s >= -1e-9
        assert c.cycle_s is None or c.cycle_s > 0


# ---------------------------------------------------------------- event scores
def test_runs() -> None:
    lab, s, e = runs(np.array([0, 0, 1, 1, 1, 0]))
    assert lab.tolist() == [0, 1, 0] and s.tolist() == [0, 2, 5] and e.tolist() == [2, 5, 6]


def test_f1_and_edit_by_hand() -> None:
    truth = np.array([0] * 10 + [1] * 10 + [0] * 10)
    assert f1_at(truth, truth, 0.5) == 1.0
    assert edit_score(truth, truth) == 100.0
    # the loading split in two by a travel blip: 5 predicted segments against 3 true
    pred = np.array([0] * 10 + [1] * 4 + [0] * 2 + [1] * 4 + [0] * 10)
    # IoU of each loading half with the true loading: 4/10 -> hit at 10 % and 25 %
    # (the first half; the second is a false positive), none at 50 %
    p, r = 3 / 5, 3 / 3
    assert f1_at(pred, truth, 0.25) == pytest.approx(2 * p * r / (p + r))
    p50, r50 = 2 / 5, 2 / 3  # only the two travels match at 50 % (IoU 10/10 and 10/10)
    assert f1_at(pred, truth, 0.5) == pytest.approx(2 * p50 * r50 / (p50 + r50))
    # labels T L T L T against T L T: two insertions in 5
    assert edit_score(pred, truth) == pytest.approx((1 - 2 / 5) * 100)


def test_event_scores_count_spurious_segments_and_fragmentation() -> None:
    t, truth = sequence((T, 20), (L, 4), (T, 8), (U, 3), (T, 20))
    pred = list(truth)
    start = round(10 / P)
    pred[start : start + 5] = [U] * 5  # a spurious 0.1 s unloading in travel
    lo = round(22 / P)
    pred[lo : lo + 10] = [T] * 10  # a 0.2 s travel blip splitting the loading
    s = event_scores(np.array(t), np.array(truth), np.array(pred), P)
    assert s["spurious_work_segments"] == 1
    assert s["segments"]["unloading"]["spurious_segments"] == 1
    assert s["segments"]["loading"]["fragmentation"] == 2.0
    assert s["segments"]["unloading"]["fragmentation"] == 1.0
    hours = len(t) * P / 3600
    assert s["spurious_work_segments_per_hour"] == pytest.approx(1 / hours, rel=1e-3)
    # the cycle tracker does not count either blip: one cycle on both sides
    assert s["y_cycles"]["true"] == s["y_cycles"]["predicted"] == 1


def test_fleet_rebuilds_each_cycles_energy_from_the_decisions() -> None:
    """recovered_kj starts again at every entry into loading (blips too): the fleet's
    cycles carry the energy recovered from one cycle's loading start to the next."""
    from can_gateway.core.contracts import Decision
    from can_gateway.fleet.task import DecisionColumns, track_log_cycles

    names = ("travel", "loading", "unloading", "unknown")
    t, phase = sequence((T, 5), (L, 4), (T, 8), (U, 3), (T, 4), (L, 0.1), (T, 6), (L, 4), (T, 1))
    collect = DecisionColumns()
    account = 0.0
    previous = None
    for ti, p in zip(t, phase, strict=True):
        if p == L and previous not in (None, L):
            account = 0.0  # the regen account's reset, blips included
        account += 0.25  # 0.25 kJ a decision
        previous = p
        collect(Decision(ti, names[p], names[p], 0.9, True, None, round(account, 2)))
    counts = track_log_cycles(collect)
    assert len(counts.cycles) == 1  # the 0.1 s loading is a blip, not a cycle
    c = counts.cycles[0]
    assert c.cycle_s == pytest.approx(4 + 8 + 3 + 4 + 0.1 + 6)
    assert c.energy_kj == pytest.approx(0.25 * round(c.cycle_s / P), abs=0.02)


def test_the_pipeline_counts_the_cycles_of_its_decisions_as_they_come() -> None:
    """Replay of the golden two-cycle log: one y_cycle event when the second cycle's
    loading stands, timed as the tracker over the decisions times it; both cycles counted
    as fleet counts them; the truth has two, about as long."""
    from pathlib import Path

    from can_gateway.analysis.truth import read_truth
    from can_gateway.config import Settings
    from can_gateway.replay import pipeline_for, replay_log

    inputs = Path(__file__).parent / "golden" / "inputs"
    pipeline = pipeline_for(Settings(), None, "arrays")
    decisions = []
    stats = replay_log(pipeline, inputs / "clean.log", on_decision=decisions.append)
    events = [e for e in stats.events if e.name == "y_cycle"]
    offline = track_cycles([d.t for d in decisions], [PHASE[d.phase] for d in decisions])
    assert pipeline.counters.y_cycles == len(events) == 1
    assert pipeline.cycles.completed == len(offline.cycles) == 2
    first = offline.cycles[0]
    assert events[0].detail["cycle_s"] == round(first.cycle_s, 2)
    assert events[0].detail["start_t"] == round(first.start_t, 3)
    assert events[0].detail["loadings"] == first.loadings
    assert events[0].t > first.end_t  # told once the next loading has stood its minimum
    t, phase = read_truth(inputs / "truth.csv")
    truth = track_cycles(t, [PHASE[p] for p in phase])
    assert len(truth.cycles) == 2
    assert abs(truth.cycles[0].cycle_s - first.cycle_s) < 1.0


PHASE = {"travel": TRAVEL, "loading": LOADING, "unloading": UNLOADING, "unknown": UNKNOWN}
