"""The supervisor's decoder against a plain numpy HMM written from the module docs.

The transition table (sticky self-transitions 1 - dt / mean duration under Kaldi's
self-loop scale, the mean less the minimum duration's walk, the exits' shares, the
grammar's drops), the minimum durations as chains of states expanded into one dense
matrix, the initial belief (in each chain's last state), the forward
filter (predict, weigh by the floored scaled likelihood, normalise), the blind predict and
the forgetting of a long fault, and the fixed-lag smoother's decision: each is computed
here with matrices, independently of the supervisor's unrolled loops, and must agree to
rounding.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_gateway.core.contracts import FaultCode
from can_gateway.core.signals import SAMPLE_PERIOD_S, Phase
from can_gateway.core.supervisor import (
    KNOWN_PHASES,
    Y_CYCLE_TRANSITIONS,
    HiddenState,
    PhaseSupervisor,
    SupervisorConfig,
)

DT = SAMPLE_PERIOD_S
# The examples that script the decoder sample by sample were written on the tuning before
# the minimum durations (evidence weight 1, travel self-loop scale 0.5, no minimum); the
# matrices hold the shipped tuning too (the property tests draw minimums).
SCRIPTED = {"evidence_weight": 1.0, "travel_self_loop_scale": 0.5, "min_travel_s": DT}
T, L, U, X = Phase.TRAVEL, Phase.LOADING, Phase.UNLOADING, Phase.UNKNOWN
E, LO, F, UN = HiddenState  # empty travel, loading, loaded (full) travel, unloading
PHASE_OF = {E: T, LO: L, F: T, UN: U}
FLOOR = 1e-6


def reference_matrix(cfg: SupervisorConfig) -> np.ndarray:
    mean = {
        E: cfg.mean_travel_s,
        LO: cfg.mean_loading_s,
        F: cfg.mean_travel_s,
        UN: cfg.mean_unloading_s,
    }
    chain = dict(zip(HiddenState, reference_chains(cfg), strict=True))
    odd, redig = cfg.out_of_order_share, cfg.redig_share
    exits = {
        E: {LO: 1 - odd, UN: odd},
        LO: {F: 1 - odd, UN: odd},
        F: {UN: 1 - redig, LO: redig},
        UN: {E: 1 - odd, LO: odd},
    }
    a = np.zeros((4, 4))
    for i in HiddenState:
        shares = {
            j: w
            for j, w in exits[i].items()
            if w > 0
            and (
                PHASE_OF[i] == PHASE_OF[j] or (PHASE_OF[i], PHASE_OF[j]) in cfg.allowed_transitions
            )
        }
        total = sum(shares.values())
        leave = min(DT / (mean[i] - (chain[i] - 1) * DT), 1.0) if total > 0 else 0.0
        scale = cfg.travel_self_loop_scale if PHASE_OF[i] == T else cfg.work_self_loop_scale
        if 0 < leave < 1:
            leave = leave**scale / (leave**scale + (1 - leave) ** scale)
        a[i, i] = 1 - leave
        for j, w in shares.items():
            a[i, j] += leave * (w / total)
    return a


def reference_chains(cfg: SupervisorConfig) -> list[int]:
    """Each hidden state's minimum in whole samples (at least one)."""
    minimum = (cfg.min_travel_s, cfg.min_loading_s, cfg.min_travel_s, cfg.min_unloading_s)
    return [max(1, math.floor(m / DT + 1e-6)) for m in minimum]


def reference_hmm(cfg: SupervisorConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hidden states expanded into their chains: the dense transition matrix (a chain
    walked one state a sample, its last state with the table's row), the initial belief
    (each state's in its chain's last), and the hidden state of each expanded one."""
    chain = reference_chains(cfg)
    first = np.cumsum([0, *chain[:-1]])
    last = first + np.asarray(chain) - 1
    a = reference_matrix(cfg)
    big = np.zeros((sum(chain), sum(chain)))
    for i in range(4):
        for k in range(chain[i] - 1):
            big[first[i] + k, first[i] + k + 1] = 1.0
        for j in range(4):
            big[last[i], last[i] if i == j else first[j]] += a[i, j]
    initial = np.zeros(sum(chain))
    initial[last] = reference_initial(cfg)
    return big, initial, np.repeat(np.arange(4), chain)


def fold(belief: np.ndarray, state_of: np.ndarray) -> np.ndarray:
    """The belief per hidden state: its chain's states summed."""
    return np.bincount(state_of, weights=belief, minlength=4)


def reference_initial(cfg: SupervisorConfig) -> np.ndarray:
    travel, loading, unloading = np.asarray(cfg.class_prior) / sum(cfg.class_prior)
    return np.array([travel / 2, loading, travel / 2, unloading])


def reference_evidence(cfg: SupervisorConfig, p: list[float]) -> np.ndarray:
    scaled = (np.maximum(p, FLOOR) / np.asarray(cfg.class_prior)) ** cfg.evidence_weight
    return np.array([scaled[0], scaled[1], scaled[0], scaled[2]])


def normalised(v: np.ndarray) -> np.ndarray:
    return v / v.sum()


configs = st.builds(
    SupervisorConfig,
    mean_travel_s=st.floats(0.5, 30.0),
    mean_loading_s=st.floats(0.02, 10.0),
    mean_unloading_s=st.floats(0.02, 10.0),
    redig_share=st.floats(0.0, 1.0),
    out_of_order_share=st.floats(0.0, 1.0),
    class_prior=st.tuples(st.floats(0.05, 1.0), st.floats(0.05, 1.0), st.floats(0.05, 1.0)),
    evidence_weight=st.floats(0.1, 1.0),
    travel_self_loop_scale=st.floats(0.05, 1.0),
    work_self_loop_scale=st.floats(0.01, 1.0),
    lag_samples=st.just(0),
    allowed_transitions=st.sampled_from(
        [Y_CYCLE_TRANSITIONS, Y_CYCLE_TRANSITIONS | {(L, U), (U, L)}, frozenset({(T, L), (L, T)})]
    ),
)


# minimum durations up to the shortest mean they may take
chained_configs = st.builds(
    SupervisorConfig,
    mean_travel_s=st.floats(0.5, 30.0),
    mean_loading_s=st.floats(0.3, 10.0),
    mean_unloading_s=st.floats(0.3, 10.0),
    redig_share=st.floats(0.0, 1.0),
    out_of_order_share=st.floats(0.0, 1.0),
    evidence_weight=st.floats(0.1, 1.0),
    travel_self_loop_scale=st.floats(0.05, 1.0),
    work_self_loop_scale=st.floats(0.01, 1.0),
    lag_samples=st.just(0),
    min_travel_s=st.sampled_from([DT, 0.04, 0.1, 0.5]),
    min_loading_s=st.sampled_from([DT, 0.06, 0.3]),
    min_unloading_s=st.sampled_from([DT, 0.04, 0.3]),
    allowed_transitions=st.sampled_from(
        [Y_CYCLE_TRANSITIONS, Y_CYCLE_TRANSITIONS | {(L, U), (U, L)}, frozenset({(T, L), (L, T)})]
    ),
)


@settings(max_examples=60, deadline=None)
@given(st.one_of(configs, chained_configs))
def test_the_transition_table_is_the_documented_one(cfg: SupervisorConfig) -> None:
    a = np.array(cfg.transition_matrix())
    assert np.allclose(a, reference_matrix(cfg), rtol=1e-12, atol=1e-15)
    assert np.allclose(a.sum(axis=1), 1.0)


@pytest.mark.parametrize(
    "cfg",
    [
        SupervisorConfig(),
        SupervisorConfig(travel_self_loop_scale=1.0, work_self_loop_scale=1.0),
        SupervisorConfig(mean_loading_s=DT, mean_unloading_s=DT),  # leave in one sample
        SupervisorConfig(redig_share=0.0, out_of_order_share=0.0),
        SupervisorConfig(redig_share=1.0, out_of_order_share=1.0),
        SupervisorConfig(min_loading_s=3.5, min_unloading_s=2.8),  # minimum = mean
        SupervisorConfig(min_travel_s=DT),  # no minimum
    ],
)
def test_the_transition_table_of_typical_and_edge_configs(cfg: SupervisorConfig) -> None:
    assert np.allclose(np.array(cfg.transition_matrix()), reference_matrix(cfg), atol=1e-15)


@pytest.mark.parametrize("prior", [(1 / 3, 1 / 3, 1 / 3), (0.81, 0.115, 0.075), (2.0, 1.0, 1.0)])
def test_the_initial_belief_is_the_prior_with_travel_split_in_two(prior) -> None:
    cfg = SupervisorConfig(class_prior=prior)
    assert np.allclose(cfg.initial_belief(), reference_initial(cfg), rtol=1e-12)
    assert np.allclose(PhaseSupervisor(cfg).belief, reference_initial(cfg), rtol=1e-12)


probability_rows = st.lists(
    st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0)).filter(
        lambda r: sum(r) > 0.05
    ),
    min_size=1,
    max_size=60,
)


@settings(max_examples=60, deadline=None)
@given(st.one_of(configs, chained_configs), probability_rows, st.sampled_from([None, 0.0, 1e-9]))
def test_the_forward_filter_is_predict_weigh_normalise(cfg, rows, hard_zero) -> None:
    sup = PhaseSupervisor(cfg)
    a, belief, of = reference_hmm(cfg)
    for k, raw in enumerate(rows):
        p = [float(v) / sum(raw) for v in raw]
        if hard_zero is not None:
            p = [hard_zero if i == k % 3 else v for i, v in enumerate(p)]
            p = [v / sum(p) for v in p]
        sup.step(k * DT, p, True)
        belief = normalised((belief @ a) * reference_evidence(cfg, p)[of])
        folded = fold(belief, of)
        assert np.allclose(sup.belief, folded, rtol=1e-9, atol=1e-300)
        assert np.allclose(sup.phase_belief(), [folded[0] + folded[2], folded[1], folded[3]])


def test_without_evidence_the_belief_moves_through_the_table_then_is_forgotten() -> None:
    cfg = SupervisorConfig(**SCRIPTED, lag_samples=0, forget_after_s=0.2)  # 10 samples
    sup = PhaseSupervisor(cfg)
    a, belief, of = reference_hmm(cfg)
    t = 0.0
    for _ in range(30):
        p = [0.1, 0.8, 0.1]
        sup.step(t, p, True)
        belief = normalised((belief @ a) * reference_evidence(cfg, p)[of])
        t += DT
    assert sup.phase == L
    for k in range(1, 10):  # invalid inputs: no evidence, predict only
        out = sup.step(t, None, False, FaultCode.INPUT_TIMEOUT)
        belief = normalised(belief @ a)
        assert np.allclose(sup.belief, fold(belief, of), rtol=1e-12), k
        assert out.fault == FaultCode.INPUT_TIMEOUT and sup.last_known_phase == L
        t += DT
    sup.step(t, None, False, FaultCode.INPUT_TIMEOUT)  # the tenth: forgotten
    assert np.allclose(sup.belief, reference_initial(cfg))
    assert sup.last_known_phase == X
    assert cfg.forget_after_samples == 10


@pytest.mark.parametrize(("seconds", "samples"), [(0.0, 1), (0.02, 1), (0.03, 2), (0.2, 10)])
def test_forgetting_counts_whole_samples(seconds: float, samples: int) -> None:
    assert SupervisorConfig(forget_after_s=seconds).forget_after_samples == samples


# A table with every transition the exits can have (loading <-> unloading allowed, a large
# out-of-order share): no entry the smoother reads is 0 but the four the docs rule out.
DENSE = {
    "allowed_transitions": Y_CYCLE_TRANSITIONS | {(L, U), (U, L)},
    "out_of_order_share": 0.3,
    "redig_share": 0.4,
    "mean_travel_s": 1.0,
    "travel_self_loop_scale": 1.0,
    "work_self_loop_scale": 1.0,
}


@settings(max_examples=40, deadline=None)
@given(probability_rows, st.integers(1, 6), st.sampled_from([{}, DENSE]))
def test_the_smoothed_decision_is_filter_times_backward_message(rows, lag, table) -> None:
    """The decision about sample k, made when sample k + lag arrives: the filtered belief at
    k times the backward message of samples k+1..k+lag; its confidence is the smoothed
    belief of the phase decided."""
    cfg = SupervisorConfig(lag_samples=lag, min_confidence=0.0, hold_low_confidence_s=10.0, **table)
    rows = [[float(v) / sum(r) for v in r] for r in rows] + [[0.9, 0.05, 0.05]] * lag
    sup = PhaseSupervisor(cfg)
    a, belief, of = reference_hmm(cfg)
    filtered = []
    for p in rows:
        belief = normalised((belief @ a) * reference_evidence(cfg, p)[of])
        filtered.append(belief)
    decisions = [sup.step(k * DT, p, True) for k, p in enumerate(rows)][lag:]
    last = X
    for k, decision in enumerate(decisions):
        beta = np.ones(len(of))
        for p in reversed(rows[k + 1 : k + 1 + lag]):
            beta = normalised(a @ (reference_evidence(cfg, p)[of] * beta))
        smoothed = fold(normalised(filtered[k] * beta), of)
        by_phase = {T: smoothed[0] + smoothed[2], L: smoothed[1], U: smoothed[3]}
        allowed = [ph for ph in KNOWN_PHASES if last == X or cfg.allows(last, ph)]
        assert decision.phase in allowed
        assert decision.confidence == pytest.approx(by_phase[decision.phase], rel=1e-9)
        assert by_phase[decision.phase] >= max(by_phase[ph] for ph in allowed) - 1e-12
        last = decision.phase


def test_decide_sequence_takes_one_validity_per_sample_and_refuses_unequal_lengths() -> None:
    for lag in (0, 2):
        sup = PhaseSupervisor(SupervisorConfig(lag_samples=lag, recovery_samples=1))
        n = 40
        t = [k * DT for k in range(n)]
        rows = [[0.9, 0.05, 0.05]] * n
        valid = [not (20 <= k < 23) for k in range(n)]
        out = sup.decide_sequence(t, rows, valid)
        assert len(out) == n and [d.t for d in out] == pytest.approx(t)
        assert all(out[k].phase == X for k in range(20, 23))
        assert out[30].phase == T and out[10].phase == T
        with pytest.raises(ValueError):
            PhaseSupervisor(SupervisorConfig(lag_samples=lag)).decide_sequence(t, rows[:-1])


# A table that treats every phase alike: every mean duration 1 s, each exit split evenly,
# every switch allowed. A model output that says nothing (flat) then leaves the three
# phases exactly tied.
ALL_SWITCHES = frozenset({(T, L), (L, T), (T, U), (U, T), (L, U), (U, L)})
SYMMETRIC = {
    "mean_travel_s": 1.0,
    "mean_loading_s": 1.0,
    "mean_unloading_s": 1.0,
    "redig_share": 0.5,
    "out_of_order_share": 0.5,
    "allowed_transitions": ALL_SWITCHES,
    "travel_self_loop_scale": 1.0,
    "work_self_loop_scale": 1.0,
    "lag_samples": 0,
    "min_travel_s": DT,  # no minimum: a chain would tell travel apart
}
FLAT = [1 / 3, 1 / 3, 1 / 3]


def test_a_tie_goes_to_the_first_phase_in_order() -> None:
    sup = PhaseSupervisor(SupervisorConfig(**SYMMETRIC, min_confidence=0.3))
    out = sup.step(0.0, FLAT, True)
    assert sup.phase_belief()[0] == sup.phase_belief()[1] == sup.phase_belief()[2]
    assert (out.phase, out.fault) == (T, None)  # nothing known yet: travel, first in order


def test_a_belief_of_exactly_min_confidence_is_confident() -> None:
    sup = PhaseSupervisor(SupervisorConfig(**SYMMETRIC, min_confidence=1 / 3))
    out = sup.step(0.0, FLAT, True)
    assert sup.phase_belief()[0] == 1 / 3
    assert (out.phase, out.fault, out.confidence) == (T, None, 1 / 3)


def test_a_confident_phase_the_grammar_forbids_is_reached_through_the_allowed_one() -> None:
    """Any grammar: here a one-way cycle travel -> loading -> unloading -> travel. After
    loading and a fault, a confident travel is output as unloading first (flagged)."""
    cycle = frozenset({(T, L), (L, U), (U, T)})
    cfg = SupervisorConfig(lag_samples=0, allowed_transitions=cycle, recovery_samples=1)
    sup = PhaseSupervisor(cfg)
    t = 0.0
    for _ in range(100):
        t += DT
        sup.step(t, [0.05, 0.9, 0.05], True)
    assert sup.phase == L
    t += DT
    assert sup.step(t, None, False).phase == X  # a fault: UNKNOWN, loading remembered
    out = [sup.step(t + k * DT, [0.9, 0.05, 0.05], True) for k in range(1, 4)]
    assert out[0].phase == U and out[0].fault is FaultCode.LOW_CONFIDENCE
    assert sup.last_known_phase in (U, T)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mean_loading_s": 0.01}, r"mean_loading_s must be >= one sample \(0\.02 s\)"),
        ({"mean_travel_s": 0.0}, r"mean_travel_s must be >= one sample \(0\.02 s\)"),
        ({"redig_share": 1.5}, r"redig_share must be in \[0, 1\]"),
        ({"out_of_order_share": -0.1}, r"out_of_order_share must be in \[0, 1\]"),
        ({"class_prior": (0.5, 0.5)}, "class_prior must be three positive numbers"),
        ({"evidence_weight": 1.5}, r"evidence_weight must be in \(0, 1\]"),
        ({"min_confidence": -0.1}, r"min_confidence must be in \[0, 1\]"),
        ({"work_self_loop_scale": 0.0}, r"work_self_loop_scale must be in \(0, 1\]"),
        ({"recovery_samples": 0}, "recovery_samples must be an integer >= 1"),
        ({"lag_samples": 51}, r"lag_samples must be an integer in \[0, 50\]"),
        ({"hold_low_confidence_s": -1.0}, "hold_low_confidence_s must be >= 0"),
        ({"forget_after_s": -1.0}, "forget_after_s must be >= 0"),
        ({"probability_sum_tolerance": -1.0}, "probability_sum_tolerance must be >= 0"),
    ],
)
def test_a_bad_setting_is_refused_naming_it_and_its_range(kwargs, message) -> None:
    with pytest.raises(ValueError, match=f"^SupervisorConfig: {message}$"):
        SupervisorConfig(**kwargs)


@pytest.mark.parametrize("table", [{}, DENSE])
def test_a_long_fault_keeps_the_belief_normalised_until_it_is_forgotten(table) -> None:
    """Up to forget_after_s (10 s, 500 samples) without evidence the belief only moves
    through the table, and stays a distribution all that time."""
    cfg = SupervisorConfig(**{**SCRIPTED, **table}, lag_samples=0)
    sup = PhaseSupervisor(cfg)
    a, belief, of = reference_hmm(cfg)
    t = 0.0
    for _ in range(50):
        sup.step(t, [0.1, 0.8, 0.1], True)
        belief = normalised((belief @ a) * reference_evidence(cfg, [0.1, 0.8, 0.1])[of])
        t += DT
    for k in range(1, cfg.forget_after_samples):
        sup.step(t, None, False)
        belief = normalised(belief @ a)
        t += DT
        assert abs(sum(sup.belief) - 1.0) < 1e-12, k
    assert np.allclose(sup.belief, fold(belief, of), rtol=1e-9)
    assert sup.last_known_phase == L
    sup.step(t, None, False)
    assert np.allclose(sup.belief, reference_initial(cfg)) and sup.last_known_phase == X


@pytest.mark.parametrize(
    "kwargs",
    [
        {"lag_samples": 50},  # MAX_LAG_SAMPLES, 1 s
        {"lag_samples": 0},
        {"mean_loading_s": DT, "mean_unloading_s": DT, "mean_travel_s": DT, "min_travel_s": DT},
        {"min_travel_s": 5.0, "min_loading_s": 3.5, "min_unloading_s": 2.8},  # 5 s, the means
        {"redig_share": 0.0, "out_of_order_share": 1.0},
        {"evidence_weight": 1.0, "min_confidence": 0.0},
        {"min_confidence": 1.0, "travel_self_loop_scale": 1.0, "work_self_loop_scale": 1.0},
        {"hold_low_confidence_s": 0.0, "forget_after_s": 0.0, "probability_sum_tolerance": 0.0},
        {"recovery_samples": 1},
    ],
)
def test_settings_on_their_limits_are_accepted(kwargs) -> None:
    cfg = SupervisorConfig(**kwargs)
    assert all(getattr(cfg, k) == v for k, v in kwargs.items())


def test_a_transition_that_is_not_a_pair_of_known_phases_is_named() -> None:
    with pytest.raises(
        ValueError,
        match=r"^SupervisorConfig: allowed_transitions: \(<Phase.TRAVEL: 0>, <Phase.UNKNOWN: 3>\)"
        r" is not a pair of two different known phases$",
    ):
        SupervisorConfig(allowed_transitions=frozenset({(T, X)}))


def test_with_a_lag_a_repeated_timestamp_is_no_fault() -> None:
    sup = PhaseSupervisor(SupervisorConfig(lag_samples=2))
    out = [sup.step(round(k // 2 * DT, 6), [0.9, 0.05, 0.05], True) for k in range(40)]
    assert all(d.phase == T and d.fault is None for d in out[5:])


def test_with_a_lag_an_unknown_fault_code_for_invalid_inputs_is_input_invalid() -> None:
    sup = PhaseSupervisor(SupervisorConfig(lag_samples=2))
    for k in range(20):
        sup.step(k * DT, [0.9, 0.05, 0.05], True)
    out = sup.step(20 * DT, [0.9, 0.05, 0.05], False, FaultCode.LOW_CONFIDENCE)
    assert (out.phase, out.fault) == (X, FaultCode.INPUT_INVALID)


@pytest.mark.parametrize(
    ("p", "ok"),
    [
        ([0.5, 0, 0.5], False),  # an int among floats: not the model's row
        (np.array([[0.8, 0.1, 0.1]]), True),  # one row of shape (1, 3)
        ([-0.5, 0.75, 0.75], True),  # tolerance 0.5: exactly -tol
        ([1.5, -0.25, -0.25], True),  # exactly 1 + tol
        ([1.6, -0.3, -0.3], False),  # above 1 + tol, though the sum is 1
        ([0.5, 0.5, 0.5], True),  # the sum off by exactly tol
        ([0.5, 0.5, 0.5001], False),
    ],
)
def test_probabilities_are_checked_against_their_tolerance(p, ok: bool) -> None:
    sup = PhaseSupervisor(SupervisorConfig(lag_samples=0, probability_sum_tolerance=0.5))
    out = sup.step(0.0, p, True)
    assert (out.fault is not FaultCode.MODEL_FAULT) == ok


def test_after_a_reset_a_fault_from_the_start_forgets_after_forget_after_s() -> None:
    cfg = SupervisorConfig(**SCRIPTED, lag_samples=0, forget_after_s=0.2)
    sup = PhaseSupervisor(cfg)
    sup.step(0.0, [0.1, 0.8, 0.1], True)
    sup.reset()
    a, belief, of = reference_hmm(cfg)
    sup.step(0.0, None, False)  # the first, while starting: the belief stays the prior
    assert np.allclose(sup.belief, fold(belief, of))
    for k in range(1, cfg.forget_after_samples):
        sup.step(k * DT, None, False)
        belief = normalised(belief @ a)
        assert np.allclose(sup.belief, fold(belief, of), rtol=1e-12), k


def test_a_timestamp_that_is_not_a_number_is_a_fault_not_a_crash_with_a_lag() -> None:
    sup = PhaseSupervisor(SupervisorConfig(lag_samples=2))
    out = sup.step(None, [0.9, 0.05, 0.05], True)  # type: ignore[arg-type]
    assert out.phase == X and out.fault is FaultCode.INPUT_INVALID


def test_the_hold_restarts_when_the_belief_came_back_in_between() -> None:
    """Unsure for 0.6 s, confident again, then unsure again: the phase is held (flagged
    LOW_CONFIDENCE) for the whole hold_low_confidence_s of the second stretch, not for
    what was left of the first."""
    cfg = SupervisorConfig(**SCRIPTED, lag_samples=0)
    sup = PhaseSupervisor(cfg)
    sure, unsure = [0.05, 0.9, 0.05], [0.15, 0.45, 0.4]
    stretches = [(sure, 100), (unsure, 30), (sure, 50), (unsure, 120)]
    rows = [p for p, n in stretches for _ in range(n)]
    out = [sup.step(k / 50, p, True) for k, p in enumerate(rows)]  # exact: k / 50 s
    first, second = out[100:130], out[180:]
    assert any(d.fault is FaultCode.LOW_CONFIDENCE and d.phase == L for d in first)
    assert out[179].phase == L and out[179].fault is None  # confident again
    held = [d for d in second if d.phase == L and d.fault is FaultCode.LOW_CONFIDENCE]
    # held for less than hold_low_confidence_s from its own start: 50 samples of 20 ms
    assert len(held) == round(cfg.hold_low_confidence_s / DT)
    assert second[-1].phase == X  # and then it is let go


def test_a_share_so_small_that_leave_times_it_underflows_still_gives_rows_of_one() -> None:
    """Found by the property above (2026-12-24): with redig_share 5e-324 and unloading not
    allowed, loaded travel's only exit is that share; leave * 5e-324 underflowed to 0 before
    the division by the total, so the row summed to 0.98. The share is taken first now."""
    cfg = SupervisorConfig(
        mean_travel_s=1.0,
        mean_loading_s=1.0,
        mean_unloading_s=1.0,
        redig_share=5e-324,
        out_of_order_share=0.0,
        travel_self_loop_scale=1.0,
        work_self_loop_scale=1.0,
        lag_samples=0,
        min_travel_s=DT,
        allowed_transitions=frozenset({(T, L), (L, T)}),
    )
    a = np.array(cfg.transition_matrix())
    assert np.allclose(a.sum(axis=1), 1.0, rtol=0, atol=1e-15), a
    assert a[2, 1] == pytest.approx(0.02)  # loaded travel leaves to loading, all of it
