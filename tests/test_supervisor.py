"""Example tests of the phase supervisor: scripted probability sequences, no bus, no clock."""

from __future__ import annotations

import numpy as np
import pytest

from can_gateway.core.signals import SAMPLE_PERIOD_S, Phase
from can_gateway.core.supervisor import (
    MODE_TRANSITIONS,
    Event,
    FaultCode,
    Mode,
    PhaseSupervisor,
    SupervisedPhase,
    SupervisorConfig,
)

DT = SAMPLE_PERIOD_S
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


def settled(phase: Phase = T, seconds: float = 2.0) -> tuple[PhaseSupervisor, float]:
    """A supervisor that has been in `phase` for `seconds`; returns it and the next sample time."""
    sup = PhaseSupervisor()
    n = round(seconds / DT)
    out = run(sup, [phase] * n)
    assert out[-1].phase == phase and out[-1].fault is None
    return sup, n * DT


def test_starts_unknown_starting_and_waits_for_a_window() -> None:
    sup = PhaseSupervisor()
    for i in range(10):  # window still filling: no probabilities, not a model fault
        d = sup.step(i * DT, None, True)
        assert (d.phase, d.raw_phase, d.fault, d.confidence) == (X, X, FaultCode.STARTING, 0.0)
        assert d.fault_value == 6
    out = run(sup, [L] * 6, t0=10 * DT)
    # The first confident window is entered after the debounce, i.e. boundary_delay_samples late.
    delay = sup.config.boundary_delay_samples
    assert delay == 3
    assert phases(out) == [X] * delay + [L] * (6 - delay)
    assert out[delay].changed and out[delay].fault is None and out[delay].fault_value == 0
    assert out[delay].confidence == pytest.approx(0.9)
    assert all(o.raw_phase == L for o in out)


@pytest.mark.parametrize("flicker_len", [1, 2, 3])
@pytest.mark.parametrize("flicker_phase", [L, U])
def test_isolated_flicker_is_removed(flicker_len: int, flicker_phase: Phase) -> None:
    sup, t0 = settled(T)
    labels = [flicker_phase] * flicker_len + [T] * 20 + [flicker_phase] * flicker_len + [T] * 5
    out = run(sup, labels, t0=t0)
    assert phases(out) == [T] * len(labels)
    assert not any(o.changed for o in out)
    assert [o.raw_phase for o in out] == labels  # raw output still shows the flicker


def test_flicker_at_a_boundary_does_not_add_extra_switches() -> None:
    # Paper Fig. 7: the model hesitates at a boundary (T L T L L L ...).
    sup, t0 = settled(T)
    labels = [L, T, L, L, T, L, L, L, L, L, L, L] + [L] * 50
    out = run(sup, labels, t0=t0)
    switches = [i for i, o in enumerate(out) if o.changed]
    assert len(switches) == 1 and out[switches[0]].phase == L
    # Accepted on the 4th consecutive loading sample (indices 5..8).
    assert switches[0] == 5 + sup.config.boundary_delay_samples


@pytest.mark.parametrize("debounce", [1, 2, 4, 6])
def test_genuine_change_accepted_within_documented_delay(debounce: int) -> None:
    cfg = SupervisorConfig(debounce_samples=debounce)
    sup = PhaseSupervisor(cfg)
    labels = [T] * 100 + [L] * 100 + [T] * 100 + [U] * 100 + [T] * 100
    out = run(sup, labels)
    delay = cfg.boundary_delay_samples
    assert delay == debounce - 1
    expected = [X] * delay + [T] * (100 - delay)
    for phase in (L, T, U, T):
        expected += [expected[-1]] * delay + [phase] * (100 - delay)
    assert phases(out) == expected


def test_switch_waits_for_minimum_dwell() -> None:
    sup, t0 = settled(T)
    cfg = sup.config
    # Enter loading, then the model says travel after only 0.2 s: held until loading's dwell.
    out = run(sup, [L] * 4 + [L] * 10 + [T] * 60, t0=t0)
    entered = next(i for i, o in enumerate(out) if o.phase == L)
    left = next(i for i, o in enumerate(out) if i > entered and o.phase != L)
    assert out[left].phase == T
    dwell = out[left].t - out[entered].t
    assert dwell >= cfg.min_dwell_loading_s
    assert dwell < cfg.min_dwell_loading_s + DT + 1e-9  # and not longer than needed
    # While held, travel is what the model says, loading is unsupported: flagged, not hidden.
    assert out[left - 1].fault == FaultCode.LOW_CONFIDENCE


def test_loading_to_unloading_never_switches_directly() -> None:
    sup, t0 = settled(L)
    cfg = sup.config
    out = run(sup, [U] * 200, t0=t0)
    seq = [L, *phases(out)]
    assert all({a, b} != {L, U} for a, b in zip(seq, seq[1:], strict=False))
    # Loading is held (flagged LOW_CONFIDENCE) for less than hold_low_confidence_s, then UNKNOWN.
    held = [o for o in out if o.phase == L]
    assert all(o.fault == FaultCode.LOW_CONFIDENCE for o in held)
    assert len(held) == round(cfg.hold_low_confidence_s / DT)
    first_unknown = len(held)
    assert out[first_unknown].phase == X and out[first_unknown].fault == FaultCode.LOW_CONFIDENCE
    # Then re-entered as unloading after a fresh debounce.
    entered = next(i for i, o in enumerate(out) if o.phase == U)
    assert entered - first_unknown == cfg.debounce_samples
    assert all(o.phase == U for o in out[entered:])


def test_loading_travel_unloading_goes_through_travel() -> None:
    sup, t0 = settled(L)
    out = run(sup, [T] * 30 + [U] * 30, t0=t0)
    assert [p for i, p in enumerate(phases(out)) if i == 0 or p != out[i - 1].phase] == [L, T, U]


def test_invalid_inputs_give_unknown_at_once_and_recover_after_recovery_samples() -> None:
    sup, t0 = settled(T)
    cfg = sup.config
    d = sup.step(t0, probs(T), False)
    assert (d.phase, d.fault, d.changed, d.confidence) == (X, FaultCode.INPUT_INVALID, True, 0.0)
    d = sup.step(t0 + DT, probs(T), False, input_fault=FaultCode.INPUT_TIMEOUT)
    assert (d.phase, d.fault) == (X, FaultCode.INPUT_TIMEOUT)
    d = sup.step(t0 + 2 * DT, probs(T), False, input_fault=FaultCode.BUS_FAULT)
    assert (d.phase, d.fault) == (X, FaultCode.BUS_FAULT)
    out = run(sup, [T] * 20, t0=t0 + 3 * DT)
    back = next(i for i, o in enumerate(out) if o.phase != X)
    # The last fault's code stays visible until recovery.
    assert all(o.fault == FaultCode.BUS_FAULT for o in out[:back])
    assert back + 1 == max(cfg.recovery_samples, cfg.debounce_samples)
    assert out[back].phase == T and out[back].fault is None


def test_recovery_needs_consecutive_good_samples() -> None:
    cfg = SupervisorConfig(recovery_samples=10)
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
    sup = PhaseSupervisor()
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
    sup, t0 = settled(L)
    cfg = sup.config
    n_hold = round(cfg.hold_low_confidence_s / DT)
    unsure = np.array([0.34, 0.33, 0.33])  # loading at 0.33 < exit_confidence, nothing confident
    out = [sup.step(t0 + i * DT, unsure, True) for i in range(n_hold + 5)]
    assert all(o.phase == L and o.fault == FaultCode.LOW_CONFIDENCE for o in out[:n_hold])
    assert all(o.confidence == pytest.approx(0.33) for o in out[:n_hold])
    assert all(o.phase == X and o.fault == FaultCode.LOW_CONFIDENCE for o in out[n_hold:])
    assert all(o.confidence == 0.0 for o in out[n_hold:])
    assert all(o.raw_phase == T for o in out)
    # Unsure again but recovered within the hold: the phase stays and the hold restarts.
    sup, t0 = settled(L)
    t = t0
    for _ in range(3):
        for _ in range(n_hold - 1):
            assert sup.step(t, unsure, True).phase == L
            t += DT
        d = sup.step(t, probs(L), True)
        t += DT
        assert (d.phase, d.fault, d.changed) == (L, None, False)


def test_confidence_hysteresis() -> None:
    sup, t0 = settled(T)
    # Travel sagging to 0.45 (between exit 0.4 and enter 0.6) with loading the arg-max at 0.5:
    # travel stays, no fault, and loading below enter_confidence is no candidate.
    p = np.array([0.45, 0.5, 0.05])
    out = [sup.step(t0 + i * DT, p, True) for i in range(100)]
    assert all(o.phase == T and o.fault is None and o.raw_phase == L for o in out)
    assert all(o.confidence == pytest.approx(0.45) for o in out)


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
    sup = PhaseSupervisor()
    out = [sup.step(1.0, probs(T), True) for _ in range(6)]
    assert phases(out) == [X] * 3 + [T] * 3


def test_reset_goes_back_to_starting() -> None:
    sup, t0 = settled(U)
    sup.reset()
    assert sup.mode == Mode.STARTING and sup.phase == X
    d = sup.step(0.0, None, True)  # an earlier clock is fine after a reset
    assert (d.phase, d.fault) == (X, FaultCode.STARTING)


def test_mode_table_covers_every_reachable_event() -> None:
    # Each mode reacts to a fault; phase modes to every in-phase event.
    for mode in Mode:
        assert MODE_TRANSITIONS[(mode, Event.FAULT)] == Mode.RECOVERING
    for mode in (Mode.TRACKING, Mode.HOLDING):
        for event in (Event.CONFIRMED, Event.SUPPORTED, Event.UNSUPPORTED, Event.HOLD_EXPIRED):
            assert (mode, event) in MODE_TRANSITIONS


@pytest.mark.parametrize(
    "kwargs",
    [
        {"min_dwell_loading_s": -1.0},
        {"min_dwell_travel_s": float("nan")},
        {"debounce_samples": 0},
        {"recovery_samples": 0},
        {"enter_confidence": 0.3, "exit_confidence": 0.5},
        {"enter_confidence": 1.5},
        {"hold_low_confidence_s": -0.1},
        {"allowed_transitions": frozenset({(Phase.TRAVEL, Phase.UNKNOWN)})},
        {"allowed_transitions": frozenset({(Phase.TRAVEL, Phase.TRAVEL)})},
    ],
)
def test_bad_config_is_one_clear_error(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="SupervisorConfig: "):
        SupervisorConfig(**kwargs)  # type: ignore[arg-type]


def test_custom_transition_table_is_honoured() -> None:
    # A table that also allows loading -> unloading (not a Y cycle) switches directly.
    cfg = SupervisorConfig(
        allowed_transitions=SupervisorConfig().allowed_transitions | {(L, U)},
    )
    sup = PhaseSupervisor(cfg)
    out = run(sup, [L] * 100 + [U] * 10)
    assert out[99].phase == L and out[99 + cfg.debounce_samples].phase == U
    assert all(o.phase in (L, U) for o in out[cfg.debounce_samples :])
