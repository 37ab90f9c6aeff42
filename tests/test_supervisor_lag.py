"""The supervisor's fixed lag: decisions about the sample `lag_samples` back, smoothed with the
evidence since; faults at once; placeholders at the start; flush and offline alignment."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from can_gateway.core.contracts import FaultCode
from can_gateway.core.signals import SAMPLE_PERIOD_S, Phase
from can_gateway.core.supervisor import PhaseSupervisor, SupervisorConfig

DT = SAMPLE_PERIOD_S
T, L, U, X = Phase.TRAVEL, Phase.LOADING, Phase.UNLOADING, Phase.UNKNOWN


def probs(phase: Phase, confidence: float = 0.9) -> list[float]:
    p = [(1.0 - confidence) / 2.0] * 3
    p[phase] = confidence
    return p


def test_the_default_decides_the_sample_ten_back() -> None:
    sup = PhaseSupervisor()
    assert sup.lag_samples == SupervisorConfig().lag_samples == 10
    out = [sup.step(10.0 + i * DT, probs(T), True) for i in range(14)]
    # ten placeholders, timed ten periods before the sample that arrived, then each sample
    assert [d.t for d in out] == pytest.approx([9.8 + i * DT for i in range(14)])
    assert [d.phase for d in out[:10]] == [X] * 10
    assert all(d.fault == FaultCode.STARTING and d.raw_phase == X for d in out[:10])
    assert [d.phase for d in out[10:]] == [T] * 4


# The examples below were scripted on lag 2 with the tuning before the minimum durations
# (evidence weight 1, travel self-loop scale 0.5, no minimum): the lag's mechanics.
SCRIPTED = SupervisorConfig(
    lag_samples=2, evidence_weight=1.0, travel_self_loop_scale=0.5, min_travel_s=DT
)


def test_a_fault_acts_at_once_and_gives_up_the_samples_before_it() -> None:
    sup = PhaseSupervisor(SCRIPTED)
    out = [sup.step(i * DT, probs(T), True) for i in range(20)]
    assert out[-1].phase == T
    # the inputs time out: the decision of this very step (about a good sample) is UNKNOWN
    d = sup.step(20 * DT, None, False, FaultCode.INPUT_TIMEOUT)
    assert d.t == pytest.approx(18 * DT) and d.phase == X and d.fault == FaultCode.INPUT_TIMEOUT
    assert d.raw_phase == T  # the sample decided had a good model output
    d = sup.step(21 * DT, None, False, FaultCode.INPUT_TIMEOUT)
    assert d.phase == X and d.fault == FaultCode.INPUT_TIMEOUT
    # a model fault at once as well
    sup = PhaseSupervisor(SCRIPTED)
    for i in range(20):
        sup.step(i * DT, probs(L), True)
    d = sup.step(20 * DT, [float("nan"), 0.5, 0.5], True)
    assert d.phase == X and d.fault == FaultCode.MODEL_FAULT


def test_recovery_after_a_fault_counts_the_good_samples_arrived() -> None:
    cfg = replace(SCRIPTED, recovery_samples=5)
    sup = PhaseSupervisor(cfg)
    steps = [(probs(T), True)] * 30 + [(None, False)] * 10 + [(probs(T), True)] * 30
    out = [sup.step(i * DT, p, ok, FaultCode.INPUT_INVALID) for i, (p, ok) in enumerate(steps)]
    first_back = next(i for i in range(40, 70) if out[i].phase != X)
    # samples 40.. are good again; sample 40 + 4 is the fifth to arrive: at lag 2 the phase
    # comes back at that step (44), about sample 42, decided with the look-ahead 43 and 44
    assert first_back == 44
    assert out[first_back].t == pytest.approx(42 * DT)
    # a lag longer than the recovery: back with the first good sample, lag steps on
    long = PhaseSupervisor(replace(SCRIPTED, lag_samples=10, recovery_samples=5))
    out = [long.step(i * DT, p, ok, FaultCode.INPUT_INVALID) for i, (p, ok) in enumerate(steps)]
    first_back = next(i for i in range(40, 70) if out[i].phase != X)
    assert first_back == 50 and out[first_back].t == pytest.approx(40 * DT)


def test_the_smoother_enters_a_phase_on_its_first_sample_where_the_filter_is_late() -> None:
    labels = [T] * 100 + [L] * 50 + [T] * 100
    rows = [probs(p, 0.8) for p in labels]
    t = np.arange(len(labels)) * DT
    filtered = PhaseSupervisor(replace(SCRIPTED, lag_samples=0)).decide_sequence(t, rows)
    smoothed = PhaseSupervisor(SCRIPTED).decide_sequence(t, rows)
    assert len(smoothed) == len(filtered) == len(labels)
    assert [d.t for d in smoothed] == pytest.approx(t.tolist())
    enter_filtered = next(i for i, d in enumerate(filtered) if d.phase == L)
    enter_smoothed = next(i for i, d in enumerate(smoothed) if d.phase == L)
    assert enter_filtered == 102  # two samples late at 0.8 (the header's figure)
    assert enter_smoothed == 100
    assert sum(d.phase == p for d, p in zip(smoothed, labels, strict=True)) > sum(
        d.phase == p for d, p in zip(filtered, labels, strict=True)
    )


def test_a_flicker_the_filter_follows_is_smoothed_away() -> None:
    # travel, one very confident loading sample, travel: the filter at lag 0 follows it for a
    # sample; the look-ahead sees travel come back. (Runs of 2 samples or more the smoother
    # follows about as long as they last, where the filter clips their first samples.)
    rows = [probs(T, 0.9)] * 50 + [probs(L, 0.97)] + [probs(T, 0.9)] * 50
    t = np.arange(len(rows)) * DT
    filtered = PhaseSupervisor(replace(SCRIPTED, lag_samples=0)).decide_sequence(t, rows)
    smoothed = PhaseSupervisor(SCRIPTED).decide_sequence(t, rows)
    assert any(d.phase == L for d in filtered)
    assert all(d.phase == T for d in smoothed)


def test_flush_decides_what_waits_and_reset_forgets_it() -> None:
    sup = PhaseSupervisor(SupervisorConfig(lag_samples=3))
    for i in range(10):
        sup.step(i * DT, probs(U), True)
    rest = sup.flush()
    assert [d.t for d in rest] == pytest.approx([7 * DT, 8 * DT, 9 * DT])
    assert sup.flush() == []
    sup.step(10 * DT, probs(U), True)
    sup.reset()
    assert sup.flush() == []
    d = sup.step(0.0, probs(U), True)  # after reset: a placeholder again
    assert d.phase == X and d.fault == FaultCode.STARTING


def test_a_clock_stepping_back_is_a_fault_at_once() -> None:
    sup = PhaseSupervisor(SCRIPTED)
    for i in range(20):
        sup.step(100.0 + i * DT, probs(T), True)
    d = sup.step(50.0, probs(T), True)
    assert d.phase == X and d.fault == FaultCode.INPUT_INVALID
