"""Hypothesis properties of the phase supervisor, for any sequence of (dt, probabilities, validity).

The grammar across UNKNOWN (never loading next to unloading once UNKNOWN is removed),
UNKNOWN whenever inputs are invalid or faulted, the fields the strategy reads consistent,
determinism, and reset() forgetting.

The sequences are built from segments (a phase held for a while, confident or not, with noise,
NaN, missing or malformed outputs, invalid inputs, clock jumps), so that the supervisor really
enters, holds and leaves phases instead of sitting in UNKNOWN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from can_gateway.core.contracts import FaultCode
from can_gateway.core.signals import SAMPLE_PERIOD_S, Phase
from can_gateway.core.supervisor import (
    INPUT_FAULTS,
    KNOWN_PHASES,
    Y_CYCLE_TRANSITIONS,
    PhaseSupervisor,
    SupervisedPhase,
    SupervisorConfig,
)

Y_ORDER = (Phase.TRAVEL, Phase.LOADING, Phase.TRAVEL, Phase.UNLOADING)


@dataclass(frozen=True)
class Sample:
    t: float
    probabilities: np.ndarray | None
    inputs_valid: bool
    input_fault: FaultCode

    @property
    def good_probabilities(self) -> bool:
        p = self.probabilities
        return (
            p is not None
            and p.shape == (3,)
            and bool(np.all(np.isfinite(p)))
            and bool(np.all(p >= 0))
            and abs(float(p.sum()) - 1.0) <= 1e-3
        )


# Weighted by repetition: mostly clean phases, so that switches between phases happen often.
KINDS = ("peaked",) * 12 + ("noisy", "noisy", "nan", "none", "badsum", "wrongshape")


@st.composite
def segment(
    draw: st.DrawFn, phase: Phase | None = None
) -> list[tuple[float, np.ndarray | None, bool, FaultCode]]:
    kind = draw(st.sampled_from(KINDS))
    if phase is None:
        phase = draw(st.sampled_from(KNOWN_PHASES))
    length = draw(st.integers(1, 60))
    confidence = draw(st.one_of(st.floats(0.3, 1.0), st.floats(0.55, 1.0)))
    dt = draw(
        st.one_of(
            *[st.just(SAMPLE_PERIOD_S)] * 8,
            st.just(0.0),
            st.floats(0.0, 0.1),
            st.floats(-2.0, 5.0),  # clock jumps, also backwards
        )
    )
    invalid_every = draw(st.sampled_from([0] * 8 + [1, 2, 7]))  # 0: inputs valid throughout
    input_fault = draw(st.sampled_from(sorted(INPUT_FAULTS)))
    flicker = draw(st.lists(st.integers(0, 59), max_size=4))
    noise = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(noise)
    out = []
    for i in range(length):
        p: np.ndarray | None
        ph = phase if i not in flicker else KNOWN_PHASES[(phase + 1 + i % 2) % 3]
        if kind == "peaked":
            p = np.full(3, (1.0 - confidence) / 2.0)
            p[ph] = confidence
        elif kind == "noisy":
            p = rng.dirichlet(np.ones(3))
        elif kind == "nan":
            p = np.array([np.nan, confidence, 1.0 - confidence])
        elif kind == "none":
            p = None
        elif kind == "badsum":
            p = np.array([confidence, confidence, 0.5])
        else:
            p = np.array([confidence, 1.0 - confidence])
        valid = not (invalid_every and i % invalid_every == 0)
        out.append((dt if i == 0 else SAMPLE_PERIOD_S, p, valid, input_fault))
    return out


@st.composite
def sequences(draw: st.DrawFn) -> list[Sample]:
    if draw(st.booleans()):  # phases in any order
        segs = draw(st.lists(segment(), min_size=1, max_size=25))
    else:  # phases in Y-cycle order, so that every allowed switch is exercised
        n = draw(st.integers(1, 25))
        segs = [draw(segment(Y_ORDER[i % 4])) for i in range(n)]
    t = draw(st.floats(-100.0, 100.0))
    samples = []
    for seg in segs:
        for dt, p, valid, fault in seg:
            t += dt
            samples.append(Sample(t, p, valid, fault))
    return samples


def drive(config: SupervisorConfig, samples: list[Sample]) -> list[SupervisedPhase]:
    sup = PhaseSupervisor(config)
    return [sup.step(s.t, s.probabilities, s.inputs_valid, s.input_fault) for s in samples]


def arrival_faults(samples: list[Sample]) -> list[bool]:
    """Whether each sample is a fault as soon as it arrives: a clock that is not finite or
    steps back, invalid inputs, probabilities that are there but unusable."""
    out, last_t = [], None
    for s in samples:
        bad_time = not np.isfinite(s.t) or (last_t is not None and s.t < last_t)
        out.append(
            bad_time
            or not s.inputs_valid
            or (s.probabilities is not None and not s.good_probabilities)
        )
        if np.isfinite(s.t):
            last_t = s.t
    return out


def check_invariants(
    config: SupervisorConfig, samples: list[Sample], out: list[SupervisedPhase]
) -> None:
    """The properties every config must keep. Output i is about sample i - lag (before it,
    an UNKNOWN placeholder); a sample is decided as good only if it and every sample that
    arrived after it (up to output i) are free of faults: a fault acts at once."""
    lag = config.lag_samples
    at_arrival = arrival_faults(samples)
    previous = Phase.UNKNOWN
    last_t: float | None = None
    last_known = Phase.UNKNOWN  # the grammar's memory, as the header defines it
    blind = 0  # consecutive samples without evidence
    good_since_fault: int | None = None  # None: no fault yet
    arrived_good: int | None = None  # good model outputs arrived since the last arrival fault
    low_since: float | None = None  # first sample of the current low-confidence stretch
    assert len(out) == len(samples)
    for i, d in enumerate(out):
        newest = samples[i]
        if at_arrival[i]:
            arrived_good = 0
        elif arrived_good is not None and newest.probabilities is not None:
            arrived_good += 1
        # Output is always well-formed.
        assert isinstance(d.phase, Phase) and isinstance(d.raw_phase, Phase)
        assert 0.0 <= d.confidence <= 1.0
        assert d.fault is None or isinstance(d.fault, FaultCode)
        assert d.changed == (d.phase != previous)
        # The fields the strategy reads agree: UNKNOWN always says why, a phase without a
        # fault is a confident one, LOW_CONFIDENCE on a phase is an unsure one.
        if d.phase == Phase.UNKNOWN:
            assert d.fault is not None and d.confidence == 0.0
        elif d.fault is None:
            assert d.confidence >= config.min_confidence
        else:
            assert d.fault == FaultCode.LOW_CONFIDENCE
            assert d.confidence < config.min_confidence
        assert d.fault_value == (0 if d.fault is None else int(d.fault))
        # A fault acts at once, whatever the lag: never a phase while the newest is faulty.
        if at_arrival[i] or any(at_arrival[max(i - lag + 1, 0) : i + 1]):
            assert d.phase == Phase.UNKNOWN and d.fault is not None
        if i < lag:  # nothing to decide yet
            assert d.phase == Phase.UNKNOWN and d.raw_phase == Phase.UNKNOWN
            if np.isfinite(newest.t):
                assert d.t == round(newest.t - lag * SAMPLE_PERIOD_S, 6)
            previous = d.phase
            continue
        k = i - lag
        s = samples[k]
        assert d.t == s.t or (np.isnan(d.t) and np.isnan(s.t))
        bad_time = last_t is not None and s.t < last_t
        later_fault = any(at_arrival[k + 1 : i + 1])
        good = s.inputs_valid and not bad_time and s.good_probabilities and not later_fault
        if not s.inputs_valid:
            assert d.phase == Phase.UNKNOWN
            assert d.fault in INPUT_FAULTS or bad_time
        if not good:
            assert d.phase == Phase.UNKNOWN
        assert (d.raw_phase == Phase.UNKNOWN) == (not s.good_probabilities)
        if s.good_probabilities and s.probabilities is not None:
            assert d.raw_phase == int(np.argmax(s.probabilities))
        # The grammar, across UNKNOWN: never a known phase the table forbids after the
        # last known one, in particular never loading <-> unloading, unless the
        # decoder forgot (forget_after_s without evidence).
        blind = 0 if good else blind + 1
        if blind >= config.forget_after_samples:
            last_known = Phase.UNKNOWN
        if d.phase != Phase.UNKNOWN:
            if config.allowed_transitions <= Y_CYCLE_TRANSITIONS:
                assert {last_known, d.phase} != {Phase.LOADING, Phase.UNLOADING}
            assert config.allows(last_known, d.phase)
            last_known = d.phase
        assert config.allows(previous, d.phase)
        # Recovery: after a fault, a known phase needs recovery_samples good samples arrived
        # (the one decided and those of its look-ahead, so at least as many in wall time).
        fault_here = bad_time or not s.inputs_valid or not s.good_probabilities or later_fault
        window_refill = s.probabilities is None and s.inputs_valid and not bad_time
        if fault_here and not (window_refill and not later_fault):
            good_since_fault = 0
        elif good and good_since_fault is not None:
            good_since_fault += 1
        if previous == Phase.UNKNOWN and d.phase != Phase.UNKNOWN and good_since_fault is not None:
            assert arrived_good is not None and arrived_good >= config.recovery_samples
        # Low confidence is held for less than hold_low_confidence_s in one phase.
        if d.phase == Phase.UNKNOWN or d.fault is None:
            low_since = None
        else:
            if low_since is None or d.phase != previous:
                low_since = s.t
            assert s.t - low_since < config.hold_low_confidence_s or s.t == low_since
        previous = d.phase
        if np.isfinite(s.t):
            last_t = s.t


SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(sequences())
def test_properties_default_config(samples: list[Sample]) -> None:
    config = SupervisorConfig()
    out = drive(config, samples)
    check_invariants(config, samples, out)
    # Deterministic: the same samples give the same decisions.
    assert drive(config, samples) == out


@st.composite
def configs(draw: st.DrawFn) -> SupervisorConfig:
    allowed = draw(
        st.sampled_from(
            [
                Y_CYCLE_TRANSITIONS,
                Y_CYCLE_TRANSITIONS - {(Phase.TRAVEL, Phase.UNLOADING)},
                Y_CYCLE_TRANSITIONS | {(Phase.LOADING, Phase.UNLOADING)},
            ]
        )
    )
    means = [draw(st.floats(0.02, 30.0)), draw(st.floats(0.02, 10.0)), draw(st.floats(0.02, 10.0))]
    # minimum durations anywhere up to the mean (1.0 s at most: chains of 50 states)
    minimums = [draw(st.floats(0.02, max(0.02, min(m, 1.0)))) for m in means]
    return SupervisorConfig(
        mean_travel_s=means[0],
        mean_loading_s=means[1],
        mean_unloading_s=means[2],
        min_travel_s=minimums[0],
        min_loading_s=minimums[1],
        min_unloading_s=minimums[2],
        redig_share=draw(st.floats(0.0, 1.0)),
        out_of_order_share=draw(st.floats(0.0, 1.0)),
        class_prior=draw(st.tuples(*[st.floats(0.01, 1.0)] * 3)),
        evidence_weight=draw(st.floats(0.05, 1.0)),
        travel_self_loop_scale=draw(st.floats(0.01, 1.0)),
        work_self_loop_scale=draw(st.floats(0.01, 1.0)),
        min_confidence=draw(st.floats(0.0, 1.0)),
        hold_low_confidence_s=draw(st.floats(0.0, 2.0)),
        recovery_samples=draw(st.integers(1, 12)),
        forget_after_s=draw(st.sampled_from([0.0, 0.1, 0.5, 10.0])),
        lag_samples=draw(st.sampled_from([0, 0, 1, 2, 3, 10])),
        allowed_transitions=allowed,
    )


@SETTINGS
@given(configs(), sequences())
def test_properties_any_config(config: SupervisorConfig, samples: list[Sample]) -> None:
    out = drive(config, samples)
    check_invariants(config, samples, out)


@SETTINGS
@given(sequences(), sequences())
def test_reset_forgets_everything(first: list[Sample], second: list[Sample]) -> None:
    config = SupervisorConfig()
    sup = PhaseSupervisor(config)
    for s in first:
        sup.step(s.t, s.probabilities, s.inputs_valid, s.input_fault)
    sup.reset()
    again = [sup.step(s.t, s.probabilities, s.inputs_valid, s.input_fault) for s in second]
    assert again == drive(config, second)


@SETTINGS
@given(
    st.sampled_from([Phase.LOADING, Phase.UNLOADING]),
    st.integers(1, 489),  # the default forgets after 500 blind samples, the lag's 10 included
    st.sampled_from(sorted(INPUT_FAULTS | {FaultCode.MODEL_FAULT})),
    st.floats(0.8, 1.0),
)
def test_a_work_phase_is_never_followed_by_the_other_across_unknown(
    work: Phase, unknown_samples: int, fault: FaultCode, confidence: float
) -> None:
    # The case: loading, a short UNKNOWN, then a model that says unloading.
    other = Phase.UNLOADING if work == Phase.LOADING else Phase.LOADING
    sup = PhaseSupervisor()
    t = 0.0
    out = []
    for phase, n, valid in ((work, 100, True), (work, unknown_samples, False), (other, 100, True)):
        for _ in range(n):
            p = np.full(3, (1.0 - confidence) / 2.0)
            p[phase] = confidence
            if fault == FaultCode.MODEL_FAULT and not valid:
                p, valid_now = np.array([np.nan, 0.5, 0.5]), True
            else:
                valid_now = valid
            out.append(sup.step(t, p, valid_now, fault))
            t += SAMPLE_PERIOD_S
    known = [d.phase for d in out if d.phase != Phase.UNKNOWN]
    runs = [p for i, p in enumerate(known) if i == 0 or p != known[i - 1]]
    lag = sup.lag_samples
    # the fault acts at once: the lag's samples before it are given up too (no evidence)
    assert unknown_samples + lag < sup.config.forget_after_samples
    assert runs[0] == work and Phase.TRAVEL in runs and runs[-1] == other
    assert all(
        {a, b} != {Phase.LOADING, Phase.UNLOADING} for a, b in zip(runs, runs[1:], strict=False)
    )
    assert all(d.phase == Phase.UNKNOWN for d in out[100 : 100 + unknown_samples + lag])


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5)),
            st.one_of(
                st.none(),
                st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5),
                st.text(max_size=3),
                st.integers(),
            ),
            st.booleans(),
            st.sampled_from(list(FaultCode)),
        ),
        max_size=40,
    )
)
def test_garbage_never_crashes(steps: list[tuple[object, object, bool, FaultCode]]) -> None:
    lagged, filtered = PhaseSupervisor(), PhaseSupervisor(SupervisorConfig(lag_samples=0))
    for t, p, valid, fault in steps:
        d = lagged.step(t, p, valid, fault)  # type: ignore[arg-type]
        assert isinstance(d.phase, Phase) and 0.0 <= d.confidence <= 1.0
        if not valid:  # at once; the fault is the decided sample's own if it has one
            assert d.phase == Phase.UNKNOWN and d.fault is not None
        d = filtered.step(t, p, valid, fault)  # type: ignore[arg-type]
        assert isinstance(d.phase, Phase) and 0.0 <= d.confidence <= 1.0
        if not valid:  # the decided sample is the one that arrived
            assert d.phase == Phase.UNKNOWN and d.fault in INPUT_FAULTS
    assert len(lagged.flush()) == min(len(steps), lagged.lag_samples)
