"""Example tests of the phase supervisor: scripted probability sequences, no bus, no clock."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from can_gateway.core.contracts import FaultCode
from can_gateway.core.signals import SAMPLE_PERIOD_S, Phase
from can_gateway.core.supervisor import (
    MODE_TRANSITIONS,
    STATE_PHASE,
    Event,
    HiddenState,
    Mode,
    PhaseSupervisor,
    SupervisedPhase,
    SupervisorConfig,
)

DT = SAMPLE_PERIOD_S
# These examples script the decoder sample by sample on the tuning they were written for
# (evidence weight 1, travel self-loop scale 0.5, no minimum duration): what the table and the
# modes do, not what the shipped tuning does on a machine (test_supervisor_durations.py and the
# study's figures in SupervisorConfig). The forward filter (lag 0), each decision about the
# sample just given; the fixed lag of the default is test_supervisor_lag.py's.
SCRIPTED = {"evidence_weight": 1.0, "travel_self_loop_scale": 0.5, "min_travel_s": DT}


def scripted(**changes: object) -> SupervisorConfig:
    return SupervisorConfig(**{**SCRIPTED, **changes})  # type: ignore[arg-type]


FILTER = scripted(lag_samples=0)
T, L, U, X = Phase.TRAVEL, Phase.LOADING, Phase.UNLOADING, Phase.UNKNOWN


def probs(phase: Phase, confidence: float = 0.9) -> np.ndarray:
    """Probabilities with `confidence` on `phase`, the rest split evenly."""
    p = np.full(3, (1.0 - confidence) / 2.0)
    p[phase] = confidence
    return p


def run(
    sup: PhaseSupervisor,
    labels: list[Phase],
    t0: float = 0.0,
    confidence: float = 0.9,
) -> list[SupervisedPhase]:
    return [sup.step(t0 + i * DT, probs(ph, confidence), True) for i, ph in enumerate(labels)]


def phases(out: list[SupervisedPhase]) -> list[Phase]:
    return [o.phase for o in out]


def known_runs(out: list[SupervisedPhase]) -> list[Phase]:
    """The known phases output, UNKNOWN removed, one entry per run."""
    seq = [o.phase for o in out if o.phase != X]
    return [p for i, p in enumerate(seq) if i == 0 or p != seq[i - 1]]


def settled(phase: Phase = T, seconds: float = 2.0) -> tuple[PhaseSupervisor, float]:
    """A supervisor that has been in `phase` for `seconds`; returns it and the next sample time."""
    sup = PhaseSupervisor(FILTER)
    n = round(seconds / DT)
    out = run(sup, [phase] * n)
    assert out[-1].phase == phase and out[-1].fault is None
    return sup, n * DT


def test_starts_unknown_starting_and_waits_for_a_window() -> None:
    sup = PhaseSupervisor(FILTER)
    for i in range(10):  # window still filling: no probabilities, not a model fault
        d = sup.step(i * DT, None, True)
        assert (d.phase, d.raw_phase, d.fault, d.confidence) == (X, X, FaultCode.STARTING, 0.0)
        assert d.fault_value == 6
    out = run(sup, [L] * 6, t0=10 * DT)
    # No fault to recover from: the first confident window decides, with the decoder's belief.
    assert phases(out) == [L] * 6
    assert out[0].changed and out[0].fault is None and out[0].fault_value == 0
    assert 0.5 <= out[0].confidence < out[-1].confidence <= 1.0
    assert all(o.raw_phase == L for o in out)


@pytest.mark.parametrize("flicker_phase", [L, U])
@pytest.mark.parametrize("before", [T, L, U])
def test_single_sample_flicker_is_removed(flicker_phase: Phase, before: Phase) -> None:
    sup, t0 = settled(before)
    travel = run(sup, [T] * 200, t0=t0)
    assert travel[-1].phase == T
    labels = [flicker_phase] + [T] * 20 + [flicker_phase] + [T] * 5
    out = run(sup, labels, t0=t0 + 200 * DT)
    assert phases(out) == [T] * len(labels)
    assert not any(o.changed for o in out)
    assert [o.raw_phase for o in out] == labels  # raw output still shows the flicker


@pytest.mark.parametrize("length", [1, 2, 3, 4, 5])
def test_unsure_flicker_of_a_few_samples_is_removed(length: int) -> None:
    # A model that hesitates (0.6 on the wrong phase) for up to 5 samples does not switch.
    sup, t0 = settled(T)
    out = run(sup, [L] * length + [T] * 10 + [U] * length + [T] * 10, t0=t0, confidence=0.6)
    assert phases(out) == [T] * len(out)


@pytest.mark.parametrize(("confidence", "entry_delay"), [(0.8, 2), (0.9, 1), (0.99, 0)])
def test_clean_boundaries_switch_within_the_documented_delay(
    confidence: float, entry_delay: int
) -> None:
    # Header: entering a work phase costs 1 sample at 0.9 (2 at 0.8), leaving one 0.
    sup = PhaseSupervisor(FILTER)
    order = [T, L, T, U, T, L]
    labels = [ph for ph in order for _ in range(100)]
    out = run(sup, labels, confidence=confidence)
    for k in range(1, len(order)):
        start = 100 * k
        switch = next(i for i in range(start, start + 20) if out[i].phase == order[k])
        if order[k] == T:
            assert switch == start, (order[k - 1], order[k])
        else:
            assert switch - start <= entry_delay, (order[k - 1], order[k])
        assert all(o.phase == order[k] for o in out[switch : start + 100])
    assert known_runs(out) == order


def test_loading_to_unloading_jump_passes_through_travel() -> None:
    sup, t0 = settled(L)
    out = run(sup, [U] * 100, t0=t0)
    assert known_runs(out) == [T, U]
    # The model's jump is taken as soon as the grammar allows: travel for a sample or two,
    # flagged as unsure (the decoder believes unloading), then unloading.
    detour = [o for o in out if o.phase == T]
    assert out[0].phase == T and 1 <= len(detour) <= 2
    assert all(
        o.fault == FaultCode.LOW_CONFIDENCE and o.confidence < sup.config.min_confidence
        for o in detour
    )
    assert all(o.phase == U and o.fault is None for o in out[len(detour) :])
    # And back: unloading -> loading goes through travel too.
    out = run(sup, [L] * 100, t0=t0 + 100 * DT)
    assert known_runs(out) == [T, L]


@pytest.mark.parametrize("fault_samples", [1, 3, 20, 200])
@pytest.mark.parametrize(
    "fault", [FaultCode.INPUT_TIMEOUT, FaultCode.MODEL_FAULT, FaultCode.OUT_OF_DISTRIBUTION]
)
def test_grammar_holds_across_a_short_unknown_span(fault_samples: int, fault: FaultCode) -> None:
    sup, t0 = settled(L)
    t = t0
    for _ in range(fault_samples):
        if fault == FaultCode.MODEL_FAULT:
            d = sup.step(t, np.array([np.nan, 0.5, 0.5]), True)
        else:
            d = sup.step(t, probs(U), False, input_fault=fault)
        assert (d.phase, d.fault) == (X, fault)
        t += DT
    out = run(sup, [U] * 50, t0=t)
    assert sup.config.forget_after_samples > fault_samples
    # Known phases after the span: never unloading right after loading; the first
    # known sample is the travel the grammar requires, flagged as unsure.
    assert known_runs(out) == [T, U]
    first = next(o for o in out if o.phase != X)
    assert first.phase == T and first.fault == FaultCode.LOW_CONFIDENCE


def test_a_long_unknown_span_forgets_the_last_phase() -> None:
    sup, t0 = settled(L)
    cfg = sup.config
    n = cfg.forget_after_samples
    assert n == round(cfg.forget_after_s / DT)
    for i in range(n):
        sup.step(t0 + i * DT, probs(U), False, input_fault=FaultCode.BUS_FAULT)
    assert sup.last_known_phase == X
    out = run(sup, [U] * 20, t0=t0 + n * DT)
    # After recovery, unloading is entered directly: the machine may have done anything.
    assert phases(out) == [X] * (cfg.recovery_samples - 1) + [U] * (21 - cfg.recovery_samples)


def test_reset_forgets_the_last_phase() -> None:
    sup, t0 = settled(L)
    sup.reset()
    assert sup.mode == Mode.STARTING and sup.phase == X and sup.last_known_phase == X
    assert sup.belief == sup.config.initial_belief()
    d = sup.step(0.0, None, True)  # an earlier clock is fine after a reset
    assert (d.phase, d.fault) == (X, FaultCode.STARTING)
    out = run(sup, [U] * 5, t0=DT)
    assert phases(out) == [U] * 5


@pytest.mark.parametrize("input_fault", [FaultCode.INPUT_INVALID, FaultCode.OUT_OF_DISTRIBUTION])
def test_invalid_inputs_give_unknown_at_once_and_recover_after_recovery_samples(
    input_fault: FaultCode,
) -> None:
    sup, t0 = settled(T)
    cfg = sup.config
    d = sup.step(t0, probs(T), False, input_fault=input_fault)
    assert (d.phase, d.fault, d.changed, d.confidence) == (X, input_fault, True, 0.0)
    d = sup.step(t0 + DT, probs(T), False, input_fault=FaultCode.INPUT_TIMEOUT)
    assert (d.phase, d.fault) == (X, FaultCode.INPUT_TIMEOUT)
    d = sup.step(t0 + 2 * DT, probs(T), False, input_fault=FaultCode.BUS_FAULT)
    assert (d.phase, d.fault) == (X, FaultCode.BUS_FAULT)
    d = sup.step(t0 + 3 * DT, probs(T), False, input_fault=input_fault)
    assert (d.phase, d.fault) == (X, input_fault)
    d = sup.step(t0 + 4 * DT, probs(T), False, input_fault=FaultCode.STARTING)  # not an input fault
    assert (d.phase, d.fault) == (X, FaultCode.INPUT_INVALID)
    out = run(sup, [T] * 20, t0=t0 + 5 * DT)
    back = next(i for i, o in enumerate(out) if o.phase != X)
    # The last fault's code stays visible until recovery.
    assert all(o.fault == FaultCode.INPUT_INVALID for o in out[:back])
    assert back + 1 == cfg.recovery_samples
    assert out[back].phase == T and out[back].fault is None


def test_recovery_needs_consecutive_good_samples() -> None:
    cfg = scripted(lag_samples=0, recovery_samples=10)
    sup = PhaseSupervisor(cfg)
    run(sup, [T] * 50)
    t = 50 * DT
    for _ in range(3):  # 9 good samples, then a fault: the count starts again
        sup.step(t, probs(T), False)
        t += DT
        out = run(sup, [T] * 9, t0=t)
        t += 9 * DT
        assert all(o.phase == X for o in out)
    sup.step(t, probs(T), False)
    out = run(sup, [T] * 10, t0=t + DT)
    assert phases(out) == [X] * 9 + [T]


@pytest.mark.parametrize(
    "bad",
    [
        np.array([np.nan, 0.5, 0.5]),
        np.array([np.inf, 0.0, 0.0]),
        np.array([0.5, 0.5, 0.5]),  # does not sum to 1
        np.array([1.2, -0.1, -0.1]),  # sums to 1, not probabilities
        np.array([0.5, 0.5]),  # wrong shape
        np.array([[0.8, 0.1, 0.1], [0.8, 0.1, 0.1]]),
        np.array(["a", "b", "c"]),
        np.array([]),
        None,  # after the first window: the scorer gave nothing
    ],
)
def test_bad_model_output_is_a_model_fault(bad: np.ndarray | None) -> None:
    sup, t0 = settled(L)
    d = sup.step(t0, bad, True)
    assert (d.phase, d.raw_phase, d.fault, d.confidence) == (X, X, FaultCode.MODEL_FAULT, 0.0)
    # With invalid inputs as well, the inputs are the reported reason.
    d = sup.step(t0 + DT, bad, False)
    assert (d.phase, d.fault) == (X, FaultCode.INPUT_INVALID)


def test_nan_model_output_at_start_is_a_model_fault_not_starting() -> None:
    sup = PhaseSupervisor(FILTER)
    d = sup.step(0.0, np.array([np.nan, np.nan, np.nan]), True)
    assert (d.phase, d.fault) == (X, FaultCode.MODEL_FAULT)


def test_window_refill_after_a_fault_keeps_the_fault_code() -> None:
    sup, t0 = settled(T)
    sup.step(t0, probs(T), False, input_fault=FaultCode.INPUT_TIMEOUT)
    for i in range(1, 20):  # the pipeline refills its window: no probabilities
        d = sup.step(t0 + i * DT, None, True)
        assert (d.phase, d.fault) == (X, FaultCode.INPUT_TIMEOUT)
    out = run(sup, [T] * 5, t0=t0 + 20 * DT)
    assert phases(out) == [X] * 4 + [T]  # refill samples do not count towards recovery


def test_low_confidence_holds_the_phase_for_a_bounded_time() -> None:
    cfg = scripted(lag_samples=0, min_confidence=0.99)
    sup = PhaseSupervisor(cfg)
    out = run(sup, [T] * 100)
    assert out[-1].phase == T and out[-1].fault is None and out[-1].confidence >= 0.99
    t0 = 100 * DT
    n_hold = round(cfg.hold_low_confidence_s / DT)
    unsure = np.array([0.4, 0.35, 0.25])  # travel still the arg-max, the others close
    out = [sup.step(t0 + i * DT, unsure, True) for i in range(n_hold + 5)]
    held = [o for o in out if o.phase == T]
    assert 0 < len(held) <= n_hold
    assert all(o.fault == FaultCode.LOW_CONFIDENCE and o.confidence < 0.99 for o in held[1:])
    assert out[-1].phase == X and out[-1].fault == FaultCode.LOW_CONFIDENCE
    assert out[-1].confidence == 0.0
    # Confident again: back to travel without a fault.
    out = run(sup, [T] * 50, t0=t0 + (n_hold + 5) * DT)
    assert out[-1].phase == T and out[-1].fault is None


def test_time_going_backwards_is_a_fault_not_a_crash() -> None:
    sup, t0 = settled(T)
    d = sup.step(t0 - 5.0, probs(T), True)
    assert (d.phase, d.fault) == (X, FaultCode.INPUT_INVALID)
    out = run(sup, [T] * 10, t0=t0 - 5.0 + DT)  # the new clock is accepted from here
    assert phases(out) == [X] * 4 + [T] * 6
    for bad_t in (float("nan"), float("inf")):
        d = sup.step(bad_t, probs(T), True)
        assert (d.phase, d.fault) == (X, FaultCode.INPUT_INVALID)


def test_repeated_timestamps_are_accepted() -> None:
    sup = PhaseSupervisor(FILTER)
    out = [sup.step(1.0, probs(T), True) for _ in range(6)]
    assert phases(out) == [T] * 6


def test_mode_table_covers_every_reachable_event() -> None:
    # Each mode reacts to a fault and to a confident or unsure sample.
    for mode in Mode:
        assert MODE_TRANSITIONS[(mode, Event.FAULT)] == Mode.RECOVERING
        assert MODE_TRANSITIONS[(mode, Event.CONFIDENT)] == Mode.TRACKING
        assert (mode, Event.UNSURE) in MODE_TRANSITIONS
    for mode in (Mode.TRACKING, Mode.HOLDING):
        assert MODE_TRANSITIONS[(mode, Event.HOLD_EXPIRED)] == Mode.SEARCHING


def test_transition_matrix_follows_the_y_cycle() -> None:
    a = scripted().transition_matrix()
    for row in a:
        assert sum(row) == pytest.approx(1.0) and all(v >= 0.0 for v in row)
    for i in HiddenState:
        for j in HiddenState:
            if {STATE_PHASE[i], STATE_PHASE[j]} == {L, U}:
                assert a[i][j] == 0.0  # never loading <-> unloading
    s = HiddenState
    assert a[s.LOADING][s.EMPTY_TRAVEL] == 0.0  # after loading, the travel is loaded
    assert a[s.UNLOADING][s.LOADED_TRAVEL] == 0.0
    assert a[s.EMPTY_TRAVEL][s.UNLOADING] < a[s.LOADED_TRAVEL][s.UNLOADING]
    assert a[s.LOADED_TRAVEL][s.LOADING] < a[s.EMPTY_TRAVEL][s.LOADING]
    # Durations with self-loop scale 1: leaving probability = one sample / mean duration.
    plain = replace(scripted(), travel_self_loop_scale=1.0, work_self_loop_scale=1.0)
    b = plain.transition_matrix()
    assert 1.0 - b[s.LOADING][s.LOADING] == pytest.approx(DT / plain.mean_loading_s)
    assert 1.0 - b[s.EMPTY_TRAVEL][s.EMPTY_TRAVEL] == pytest.approx(DT / plain.mean_travel_s)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mean_loading_s": 0.0},
        {"mean_travel_s": float("nan")},
        {"redig_share": 1.5},
        {"out_of_order_share": -0.1},
        {"class_prior": (0.5, 0.5)},
        {"class_prior": (1.0, 0.0, 1.0)},
        {"evidence_weight": 0.0},
        {"travel_self_loop_scale": 2.0},
        {"work_self_loop_scale": float("inf")},
        {"min_confidence": 1.5},
        {"recovery_samples": 0},
        {"hold_low_confidence_s": -0.1},
        {"forget_after_s": float("nan")},
        {"lag_samples": -1},
        {"lag_samples": 51},
        {"lag_samples": 1.5},
        {"allowed_transitions": frozenset({(Phase.TRAVEL, Phase.UNKNOWN)})},
        {"allowed_transitions": frozenset({(Phase.TRAVEL, Phase.TRAVEL)})},
    ],
)
def test_bad_config_is_one_clear_error(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="SupervisorConfig: "):
        SupervisorConfig(**kwargs)  # type: ignore[arg-type]


def test_custom_transition_table_is_honoured() -> None:
    # A table that also allows loading -> unloading (not a Y cycle) may switch directly.
    cfg = scripted(
        lag_samples=2,
        allowed_transitions=SupervisorConfig().allowed_transitions | {(L, U)},
        out_of_order_share=0.5,
    )
    assert cfg.transition_matrix()[HiddenState.LOADING][HiddenState.UNLOADING] > 0.0
    sup = PhaseSupervisor(cfg)
    out = run(sup, [L] * 100 + [U] * 10)
    assert known_runs(out) == [L, U]
    # A table without travel -> unloading never outputs unloading after travel.
    cfg = scripted(lag_samples=0, allowed_transitions=frozenset({(T, L), (L, T), (U, T)}))
    sup = PhaseSupervisor(cfg)
    out = run(sup, [T] * 50 + [U] * 50)
    assert phases(out) == [T] * 100


# -- Tests added for coverage and mutation testing of the safety core.


def test_probabilities_as_a_list_of_non_floats_are_a_model_fault() -> None:
    sup = PhaseSupervisor(scripted(lag_samples=0))
    t = 0.0
    for _ in range(10):
        t += DT
        sup.step(t, [0.9, 0.05, 0.05], True)
    out = sup.step(t + DT, [1, 0, 0], True)  # ints: the pipeline's rows are floats
    assert out.phase is Phase.UNKNOWN and out.fault is FaultCode.MODEL_FAULT
    out = sup.step(t + 2 * DT, ["0.9", 0.05, 0.05], True)
    assert out.fault is FaultCode.MODEL_FAULT


def test_the_phase_belief_folds_both_travels_into_travel() -> None:
    sup = PhaseSupervisor(scripted(lag_samples=0))
    t = 0.0
    for _ in range(20):
        t += DT
        sup.step(t, [0.05, 0.9, 0.05], True)
    b = sup.belief
    assert sup.phase_belief() == (b[0] + b[2], b[1], b[3])
    assert abs(sum(sup.phase_belief()) - 1.0) < 1e-12
    assert sup.phase_belief()[1] > 0.5  # loading


@pytest.mark.parametrize("value", [None, "1.0", float("nan")])
def test_a_configuration_value_that_is_not_a_number_is_refused(value) -> None:
    with pytest.raises(ValueError, match="min_confidence must be"):
        SupervisorConfig(min_confidence=value)  # type: ignore[arg-type]


def test_a_top_belief_of_exactly_min_confidence_takes_the_detour() -> None:
    """Searching after loading, the evidence turns to unloading (not allowed after loading):
    when the unloading belief is exactly min_confidence the supervisor holds the allowed way
    there (travel, flagged), as for any belief at or above it; a hair below, it searches on."""
    import math

    loading = [[0.05, 0.9, 0.05]] * 40
    unclear = [[0.15, 0.45, 0.4]] * 70  # over hold_low_confidence_s: searching, loading last
    unloading = [[0.02, 0.02, 0.96]]
    samples = loading + unclear + unloading

    def run(min_confidence: float) -> tuple[PhaseSupervisor, list[SupervisedPhase]]:
        sup = PhaseSupervisor(scripted(lag_samples=0, min_confidence=min_confidence))
        out = [sup.step(round(k * SAMPLE_PERIOD_S, 6), p, True) for k, p in enumerate(samples)]
        return sup, out

    sup, out = run(0.5)
    top = sup.belief[3]  # the unloading belief after the switch
    assert out[-2].phase is Phase.UNKNOWN and sup.last_known_phase is Phase.TRAVEL
    assert top > 0.5 and sup.belief[0] + sup.belief[2] < 0.5 and sup.belief[1] < 0.5

    _, at = run(top)
    assert at[-2].phase is Phase.UNKNOWN and at[-2].fault is FaultCode.LOW_CONFIDENCE
    assert (at[-1].phase, at[-1].fault) == (Phase.TRAVEL, FaultCode.LOW_CONFIDENCE)
    _, above = run(math.nextafter(top, 1.0))
    assert (above[-1].phase, above[-1].fault) == (Phase.UNKNOWN, FaultCode.LOW_CONFIDENCE)


@pytest.mark.parametrize("belief", [(2.0, 2.0, 2.0, 2.0), (0.5, 1e-3, 3.0, 0.25)])
def test_a_sample_without_evidence_leaves_a_belief_that_sums_to_one(belief) -> None:
    """The blind step normalises whatever belief it is given (here one that was not):
    predicted through the table, then scaled to a total of 1, each state in proportion."""
    sup = PhaseSupervisor(scripted(lag_samples=0))
    sup.step(0.0, [0.9, 0.05, 0.05], True)  # out of STARTING: blind steps now predict
    sup.belief = belief
    a = sup.config.transition_matrix()
    predicted = [sum(belief[i] * a[i][j] for i in range(4)) for j in range(4)]
    sup.step(0.02, None, False, FaultCode.INPUT_TIMEOUT)
    assert sum(sup.belief) == pytest.approx(1.0, abs=1e-12)
    total = sum(predicted)
    assert sup.belief == pytest.approx([p / total for p in predicted], rel=1e-12)
