"""The supervisor's minimum durations (explicit-duration decoding, core/supervisor.py): each
hidden state a chain of its minimum in samples. What the chains mean for the table, for
the decoder's memory of loaded and empty travel, and, lag-aware, for what is output: a
phase whose evidence is too short for its minimum, seen whole within the lag, is not
output, whatever the evidence's confidence."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from can_gateway.core.contracts import FaultCode
from can_gateway.core.signals import SAMPLE_PERIOD_S, Phase
from can_gateway.core.supervisor import (
    MAX_MIN_DURATION_S,
    HiddenState,
    PhaseSupervisor,
    SupervisedPhase,
    SupervisorConfig,
)

DT = SAMPLE_PERIOD_S
T, L, U, X = Phase.TRAVEL, Phase.LOADING, Phase.UNLOADING, Phase.UNKNOWN
NO_MINIMUM = {"min_travel_s": DT, "min_loading_s": DT, "min_unloading_s": DT}


def probs(phase: Phase, confidence: float) -> list[float]:
    p = [(1.0 - confidence) / 2.0] * 3
    p[phase] = confidence
    return p


def drive(config: SupervisorConfig, script: list[tuple[Phase, int]], confidence: float):
    """The decisions, one per sample (flushed at the end), for phases held n samples each."""
    sup = PhaseSupervisor(config)
    out: list[SupervisedPhase] = []
    t = 0.0
    for phase, n in script:
        for _ in range(n):
            out.append(sup.step(t, probs(phase, confidence), True))
            t += DT
    return out + sup.flush(), sup


def test_a_minimum_is_a_chain_of_whole_samples() -> None:
    cfg = SupervisorConfig(**NO_MINIMUM)
    assert cfg.duration_samples() == (1, 1, 1, 1)
    cfg = SupervisorConfig(min_travel_s=1.0, min_loading_s=0.5, min_unloading_s=0.07)
    # travel's chain serves both travels; 0.07 s holds 3 whole samples, not 4
    assert cfg.duration_samples() == (50, 25, 50, 3)
    assert SupervisorConfig(min_loading_s=0.06).duration_samples()[1] == 3  # 0.06 / 0.02


@pytest.mark.parametrize(
    "bad",
    [
        {"min_loading_s": 0.0},
        {"min_unloading_s": 0.01},
        {"min_travel_s": math.nan},
        {"min_travel_s": MAX_MIN_DURATION_S + DT},
        {"min_loading_s": 4.0, "mean_loading_s": 3.5},  # a minimum beyond the mean
    ],
)
def test_a_bad_minimum_is_refused_with_a_clear_error(bad) -> None:
    with pytest.raises(ValueError, match="min_"):
        SupervisorConfig(**bad)


def test_the_chains_keep_the_mean_durations() -> None:
    """With self-loop scales 1 the last state of a chain leaves with one sample over the
    mean less the chain's walk, so the expected duration is still the mean."""
    cfg = SupervisorConfig(
        min_travel_s=1.0,
        min_loading_s=0.5,
        min_unloading_s=DT,
        travel_self_loop_scale=1.0,
        work_self_loop_scale=1.0,
    )
    a = cfg.transition_matrix()
    s = HiddenState
    for state, mean, chain in (
        (s.EMPTY_TRAVEL, cfg.mean_travel_s, 50),
        (s.LOADING, cfg.mean_loading_s, 25),
        (s.UNLOADING, cfg.mean_unloading_s, 1),
    ):
        leave = 1.0 - a[state][state]
        assert leave == pytest.approx(DT / (mean - (chain - 1) * DT), rel=1e-12)
        assert (chain - 1) * DT + DT / leave == pytest.approx(mean, rel=1e-12)
        assert sum(a[state]) == pytest.approx(1.0, abs=1e-15)
    # a minimum equal to its mean: the chain is walked and left at once
    tight = SupervisorConfig(mean_unloading_s=0.06, min_unloading_s=0.06)
    assert tight.transition_matrix()[s.UNLOADING][s.UNLOADING] == 0.0
    assert sum(tight.transition_matrix()[s.UNLOADING]) == pytest.approx(1.0)


def test_a_loading_shorter_than_its_minimum_does_not_make_the_travel_loaded() -> None:
    """The decoder's memory: after an unloading (the travel is empty), 20 samples of
    loading evidence, then travel. Without a minimum the travel after it is loaded travel
    (the next work phase is unloading); with a minimum of 50 samples the short loading was
    none, the travel is still empty."""
    script = [(T, 50), (U, 100), (T, 100), (L, 20), (T, 100)]
    without, plain = drive(SupervisorConfig(lag_samples=0, **NO_MINIMUM), script, 0.9)
    with_minimum, chained = drive(SupervisorConfig(lag_samples=0, min_loading_s=1.0), script, 0.9)
    s = HiddenState
    assert L in [d.phase for d in without]  # the evidence is strong enough to be followed
    assert plain.belief[s.LOADED_TRAVEL] > 0.9
    assert chained.belief[s.EMPTY_TRAVEL] > 0.9
    # and a full-length loading does count with the minimum too
    _, long_loading = drive(
        SupervisorConfig(lag_samples=0, min_loading_s=1.0), [*script[:3], (L, 60), (T, 100)], 0.9
    )
    assert long_loading.belief[s.LOADED_TRAVEL] > 0.9


def test_the_minimum_is_what_rejects_a_short_blip() -> None:
    """Lag 6, a confident 3-sample loading inside travel: output without a minimum (the
    decoder follows confident evidence), not with one longer than the blip and the lag."""
    script = [(T, 100), (L, 3), (T, 100)]
    lag = SupervisorConfig(lag_samples=6, evidence_weight=1.0)
    without, _ = drive(replace(lag, **NO_MINIMUM), script, 0.99)
    with_minimum, _ = drive(replace(lag, min_loading_s=0.3), script, 0.99)
    assert L in [d.phase for d in without]
    assert L not in [d.phase for d in with_minimum]


def runs_of(out: list[SupervisedPhase]) -> list[tuple[Phase, int]]:
    seq: list[tuple[Phase, int]] = []
    for d in out:
        if seq and seq[-1][0] == d.phase:
            seq[-1] = (d.phase, seq[-1][1] + 1)
        else:
            seq.append((d.phase, 1))
    return seq


# (the phase around, the blip's phase): a work phase inside travel (a spurious segment)
# and a travel inside a work phase (a loading split in two)
BLIPS = [(T, L), (T, U), (L, T), (U, T)]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    around_blip=st.sampled_from(BLIPS),
    lag=st.integers(2, 12),
    data=st.data(),
    weight_confidence=st.sampled_from([(1.0, 0.8), (0.5, 0.95)]),
)
def test_a_blip_seen_whole_within_the_lag_is_never_output(
    around_blip, lag, data, weight_confidence
) -> None:
    """Lag-aware: evidence of a phase for k samples, k <= lag / 4, inside evidence of
    another phase as confident, with the blip phase's minimum >= k + lag samples, changes
    no segment of the output. Every hypothesis that puts the blip phase at one of its
    samples must hold it through that sample's whole lag window, where lag + 1 - 2k
    samples more speak against it than for it; that outweighs what the table charges for
    staying in the phase around (a work phase's self-loop keeps about half its belief a
    sample) when each sample's evidence is strong enough: weight 1 from a confidence of
    0.8, weight 0.5 from 0.95. The known phases output are those of the same evidence
    without the blip (run for run), and a work blip is never output."""
    around, blip = around_blip
    weight, lowest = weight_confidence
    confidence = data.draw(st.floats(lowest, 0.99), label="confidence")
    k = data.draw(st.integers(1, max(1, lag // 4)), label="blip samples")
    minimum = data.draw(st.integers(k + lag, k + lag + 30), label="blip minimum") * DT
    key = {T: "min_travel_s", L: "min_loading_s", U: "min_unloading_s"}[blip]
    config = SupervisorConfig(
        lag_samples=lag, evidence_weight=weight, **{**NO_MINIMUM, key: minimum}
    )
    before = data.draw(st.integers(lag + 60, 200), label="before")
    out, _ = drive(config, [(around, before), (blip, k), (around, lag + 60)], confidence)
    plain, _ = drive(config, [(around, before + k + lag + 60)], confidence)
    assert known_runs(out) == known_runs(plain), runs_of(out)
    if blip != T:
        assert blip not in [d.phase for d in out]


def known_runs(out: list[SupervisedPhase]) -> list[Phase]:
    seq = [d.phase for d in out if d.phase != X]
    return [p for i, p in enumerate(seq) if i == 0 or p != seq[i - 1]]


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    cycles=st.lists(
        st.tuples(
            st.integers(40, 200),  # empty travel
            st.integers(1, 150),  # loading (short ones below the minimum)
            st.integers(40, 200),  # loaded travel
            st.integers(1, 120),  # unloading
        ),
        min_size=1,
        max_size=4,
    ),
    lag=st.sampled_from([0, 2, 5, 10]),
    confidence=st.floats(0.55, 0.99),
    gap=st.one_of(st.none(), st.tuples(st.integers(0, 600), st.integers(1, 40))),
)
def test_with_minimums_the_grammar_holds_and_faults_act_at_once(
    cycles, lag, confidence, gap
) -> None:
    """Y cycles of any lengths, some work phases shorter than their minimum, an input
    fault anywhere: never loading next to unloading (unknown removed), UNKNOWN at once for
    the fault's samples, a work phase output only from evidence of it."""
    config = SupervisorConfig(
        lag_samples=lag, min_travel_s=0.5, min_loading_s=0.8, min_unloading_s=0.6
    )
    sup = PhaseSupervisor(config)
    evidence: list[Phase] = []
    for cycle in cycles:
        for phase, n in zip((T, L, T, U), cycle, strict=True):
            evidence += [phase] * n
    out: list[SupervisedPhase] = []
    faulty = [False] * len(evidence)
    if gap is not None:
        start, n = gap
        for i in range(start, min(start + n, len(evidence))):
            faulty[i] = True
    for i, phase in enumerate(evidence):
        out.append(
            sup.step(i * DT, probs(phase, confidence), not faulty[i], FaultCode.INPUT_TIMEOUT)
        )
    out += sup.flush()
    assert len(out) == len(evidence) + lag
    decided = out[lag:]  # decision i is about sample i
    known = [d.phase for d in decided if d.phase != X]
    runs = [p for i, p in enumerate(known) if i == 0 or p != known[i - 1]]
    assert all({a, b} != {L, U} for a, b in zip(runs, runs[1:], strict=False))
    for i, d in enumerate(decided):
        if any(faulty[i : i + lag + 1]):  # its own fault, or one within its lag window
            assert d.phase == X and d.fault == FaultCode.INPUT_TIMEOUT
        if d.phase in (L, U):
            lo, hi = max(0, i - 200), i + 200
            assert d.phase in evidence[lo:hi]
    assert np.all(np.diff([d.t for d in decided]) > 0)


@pytest.mark.parametrize(
    "belief",
    [(0.0, 0.0, 0.0, 0.0), (math.inf, 0.0, 0.0, 0.0), (math.nan, 0.5, 0.5, 0.0)],
)
@pytest.mark.parametrize("minimum", [DT, 0.5])
def test_a_belief_that_cannot_be_normalised_starts_over_from_the_prior(belief, minimum) -> None:
    """The guard the floor makes unreachable from real input: a belief of zeros, an infinite
    or a NaN one, predicted without evidence, is the initial belief again, never a division
    by zero or a NaN carried on; with chains and without."""
    cfg = SupervisorConfig(lag_samples=0, min_travel_s=minimum)
    sup = PhaseSupervisor(cfg)
    sup.step(0.0, probs(T, 0.9), True)  # out of STARTING: blind steps now predict
    sup.belief = belief
    sup.step(DT, None, False, FaultCode.INPUT_TIMEOUT)
    assert sup.belief == pytest.approx(cfg.initial_belief(), rel=1e-15)
    assert all(math.isfinite(b) for b in sup.belief)
