"""Hypothesis properties of the phase supervisor, for any sequence of (dt, probabilities, validity).

The sequences are built from segments (a phase held for a while, confident or not, with noise,
NaN, missing or malformed outputs, invalid inputs, clock jumps), so that the supervisor really
enters, holds and leaves phases instead of sitting in UNKNOWN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from can_gateway.core.signals import SAMPLE_PERIOD_S, Phase
from can_gateway.core.supervisor import (
    INPUT_FAULTS,
    KNOWN_PHASES,
    FaultCode,
    PhaseSupervisor,
    SupervisedPhase,
    SupervisorConfig,
)

HARD_FAULTS = INPUT_FAULTS | {FaultCode.MODEL_FAULT}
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


def check_invariants(
    config: SupervisorConfig, samples: list[Sample], out: list[SupervisedPhase], strict: bool
) -> None:
    """The properties; `strict` adds those that hold for the default config's numbers."""
    previous = Phase.UNKNOWN
    last_t: float | None = None
    run_start: tuple[Phase, float] | None = None  # (phase, time it was entered)
    good_since_fault: int | None = None  # None: no fault yet
    low_since: float | None = None  # first sample of the current unsupported stretch
    for k, (s, d) in enumerate(zip(samples, out, strict=True)):
        # Output is always well-formed.
        assert isinstance(d.phase, Phase) and isinstance(d.raw_phase, Phase)
        assert 0.0 <= d.confidence <= 1.0
        assert d.fault is None or isinstance(d.fault, FaultCode)
        assert d.t == s.t
        assert d.changed == (d.phase != previous)
        # UNKNOWN always says why; a known phase only comes from a good sample.
        if d.phase == Phase.UNKNOWN:
            assert d.fault is not None and d.confidence == 0.0
        bad_time = last_t is not None and s.t < last_t
        if not s.inputs_valid:
            assert d.phase == Phase.UNKNOWN
            assert d.fault in INPUT_FAULTS or bad_time
        if bad_time or not s.good_probabilities:
            assert d.phase == Phase.UNKNOWN
        if s.good_probabilities and d.phase != Phase.UNKNOWN:
            assert s.probabilities is not None
            assert d.confidence == float(s.probabilities[d.phase])
        # Never a switch the table forbids, in particular never loading <-> unloading.
        assert {previous, d.phase} != {Phase.LOADING, Phase.UNLOADING}
        assert config.allows(previous, d.phase)
        # Minimum dwell: only a switch to UNKNOWN may end a phase early.
        if run_start is not None and d.phase != run_start[0]:
            phase, entered = run_start
            if d.phase != Phase.UNKNOWN:
                assert s.t - entered >= config.min_dwell_s(phase)
            elif strict and s.t - entered < config.min_dwell_s(phase):
                assert d.fault in HARD_FAULTS  # cut short by a fault, not by the hold
        # Debounce: a phase is entered only after debounce_samples consecutive confident samples.
        if d.phase != previous and d.phase != Phase.UNKNOWN:
            window = samples[k - config.debounce_samples + 1 : k + 1]
            assert len(window) == config.debounce_samples
            for x in window:
                assert x.good_probabilities and x.probabilities is not None
                assert int(np.argmax(x.probabilities)) == d.phase
                assert x.probabilities[d.phase] >= config.enter_confidence
        # Recovery: after a fault, re-entry needs recovery_samples good samples.
        fault_here = bad_time or not s.inputs_valid or not s.good_probabilities
        if fault_here and not (s.probabilities is None and s.inputs_valid and not bad_time):
            good_since_fault = 0
        elif s.good_probabilities and good_since_fault is not None:
            good_since_fault += 1
        if previous == Phase.UNKNOWN and d.phase != Phase.UNKNOWN:
            assert d.raw_phase == d.phase and d.confidence >= config.enter_confidence
            if good_since_fault is not None and any(
                not x.inputs_valid or (x.probabilities is not None and not x.good_probabilities)
                for x in samples[:k]
            ):
                assert good_since_fault >= config.recovery_samples
        # Low confidence is held for less than hold_low_confidence_s.
        unsupported = (
            d.phase != Phase.UNKNOWN
            and s.good_probabilities
            and s.probabilities is not None
            and s.probabilities[d.phase] < config.exit_confidence
        )
        if not unsupported:
            low_since = None
        else:
            if low_since is None or d.phase != previous:
                low_since = s.t
            assert s.t - low_since < config.hold_low_confidence_s
        if d.phase != previous:
            run_start = (d.phase, s.t) if d.phase != Phase.UNKNOWN else None
        previous = d.phase
        if np.isfinite(s.t):
            last_t = s.t


SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(sequences())
def test_properties_default_config(samples: list[Sample]) -> None:
    config = SupervisorConfig()
    out = drive(config, samples)
    check_invariants(config, samples, out, strict=True)


@st.composite
def configs(draw: st.DrawFn) -> SupervisorConfig:
    exit_c = draw(st.floats(0.0, 0.7))
    return SupervisorConfig(
        min_dwell_travel_s=draw(st.floats(0.0, 2.0)),
        min_dwell_loading_s=draw(st.floats(0.0, 2.0)),
        min_dwell_unloading_s=draw(st.floats(0.0, 2.0)),
        debounce_samples=draw(st.integers(1, 8)),
        enter_confidence=draw(st.floats(exit_c, 1.0)),
        exit_confidence=exit_c,
        hold_low_confidence_s=draw(st.floats(0.0, 2.0)),
        recovery_samples=draw(st.integers(1, 12)),
    )


@SETTINGS
@given(configs(), sequences())
def test_properties_any_config(config: SupervisorConfig, samples: list[Sample]) -> None:
    out = drive(config, samples)
    check_invariants(config, samples, out, strict=False)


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
    sup = PhaseSupervisor()
    for t, p, valid, fault in steps:
        d = sup.step(t, p, valid, fault)  # type: ignore[arg-type]
        assert isinstance(d.phase, Phase) and 0.0 <= d.confidence <= 1.0
        if not valid:
            assert d.phase == Phase.UNKNOWN and d.fault in INPUT_FAULTS
