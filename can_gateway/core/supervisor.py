"""Phase supervisor: turns per-sample model probabilities into a plausible Y-cycle phase.

What belongs here: the supervisor's states, its transition tables and the pure
step function that walks them. Nothing else: no I/O, no clock (time is the `t`
argument), no knowledge of frames, windows or the model runtime. The pipeline
calls `PhaseSupervisor.step` once per 50 Hz sample.

Two tables drive it (h11 style, states are explicit enum values):

- `Y_CYCLE_TRANSITIONS`: which phase may follow which phase directly. In a Y
  cycle the machine travels between heap and truck, so travel <-> loading and
  travel <-> unloading are allowed and loading <-> unloading never is. A switch
  to UNKNOWN is always allowed, and from UNKNOWN any phase may be re-entered.
- `MODE_TRANSITIONS`: how the supervisor's `Mode` reacts to the `Event` a sample
  is classified as (fault, no window yet, confirmed candidate, ...).

Rules, in the order `step` applies them:

1. Time going backwards or not finite, inputs invalid, or probabilities that
   are non-finite, negative, of the wrong shape or not summing to ~1: UNKNOWN
   at once, with the fault's code (missing probabilities too, except while
   starting or recovering, when the pipeline's window is still filling: those
   samples neither count towards recovery nor break it). Leaving UNKNOWN then
   needs `recovery_samples` consecutive good samples.
2. A phase other than the current one becomes a candidate only while it is the
   arg-max with probability >= `enter_confidence`; it is accepted after
   `debounce_samples` consecutive such samples (removes 1..debounce-1 sample
   flicker, the paper's Fig. 7), once the current phase has lasted its minimum
   dwell and only if the table allows the switch; otherwise it waits.
3. The current phase is supported while its own probability is >=
   `exit_confidence` (hysteresis: entered at 0.6, kept down to 0.4). Unsupported,
   it is held (fault LOW_CONFIDENCE, phase kept) for less than
   `hold_low_confidence_s`, then the output is UNKNOWN (LOW_CONFIDENCE).

Detection delay: with a clean model output and a previous phase that has
already lasted its minimum dwell, a boundary is reported `debounce_samples - 1`
samples late (default 3 samples = 60 ms at 50 Hz): the switch happens on the
`debounce_samples`-th sample of the new phase. `boundary_delay_samples` says so.

Guarantee (the property tests hold the code to it): a non-UNKNOWN phase that
is followed by another non-UNKNOWN phase has lasted at least its minimum dwell
(time from the sample that entered it to the sample that left it). Only a
switch to UNKNOWN can cut a phase short: by a fault (invalid inputs, model
fault, bad time) always, and by LOW_CONFIDENCE only if `hold_low_confidence_s`
is shorter than the phase's minimum dwell (not so with the defaults).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from typing import Final, NamedTuple

import numpy as np

from can_gateway.core.signals import Phase


class FaultCode(IntEnum):
    """Values of the DBC's `FaultCode` signal of `GW_PhaseCommand`."""

    NONE = 0
    INPUT_TIMEOUT = 1
    INPUT_INVALID = 2
    MODEL_FAULT = 3
    BUS_FAULT = 4
    LOW_CONFIDENCE = 5
    STARTING = 6
    OUT_OF_DISTRIBUTION = 7

    @property
    def label(self) -> str:
        return self.name.lower()


KNOWN_PHASES: Final = (Phase.TRAVEL, Phase.LOADING, Phase.UNLOADING)

# Direct phase-to-phase switches a Y cycle allows (UNKNOWN is handled apart).
Y_CYCLE_TRANSITIONS: Final[frozenset[tuple[Phase, Phase]]] = frozenset(
    {
        (Phase.TRAVEL, Phase.LOADING),
        (Phase.LOADING, Phase.TRAVEL),
        (Phase.TRAVEL, Phase.UNLOADING),
        (Phase.UNLOADING, Phase.TRAVEL),
    }
)

# Faults a caller may report for invalid inputs (the pipeline knows which one it is).
INPUT_FAULTS: Final = frozenset(
    {FaultCode.INPUT_INVALID, FaultCode.INPUT_TIMEOUT, FaultCode.BUS_FAULT}
)


class Mode(Enum):
    """What the supervisor is doing; the output phase is UNKNOWN in all but TRACKING/HOLDING."""

    STARTING = "starting"  # no valid window seen yet
    TRACKING = "tracking"  # in a phase, the model supports it
    HOLDING = "holding"  # in a phase, the model does not support it: held for a bounded time
    RECOVERING = "recovering"  # after a fault: counting consecutive good samples
    SEARCHING = "searching"  # UNKNOWN with good inputs: waiting for a confident phase

    # Members are singletons: identity hashing is correct and skips Enum's Python-level
    # __hash__ on the per-sample table look-ups.
    __hash__ = object.__hash__


class Event(Enum):
    """What one sample amounts to, from the supervisor's point of view."""

    FAULT = "fault"  # invalid inputs, model fault or bad time
    NO_WINDOW = "no_window"  # no probabilities while starting or recovering (window refilling)
    CONFIRMED = "confirmed"  # a debounced, allowed candidate: enter it
    SUPPORTED = "supported"  # the current phase is confident enough
    UNSUPPORTED = "unsupported"  # the current phase is not, hold not yet expired
    HOLD_EXPIRED = "hold_expired"  # not supported for hold_low_confidence_s
    PENDING = "pending"  # good sample in an UNKNOWN mode, nothing to enter yet
    RECOVERED = "recovered"  # enough good samples after a fault, nothing to enter yet

    __hash__ = object.__hash__  # as Mode's


# (mode, event) -> next mode. A pair that is missing cannot happen (step asserts it).
MODE_TRANSITIONS: Final[dict[tuple[Mode, Event], Mode]] = {
    (Mode.STARTING, Event.FAULT): Mode.RECOVERING,
    (Mode.STARTING, Event.NO_WINDOW): Mode.STARTING,
    (Mode.STARTING, Event.PENDING): Mode.STARTING,
    (Mode.STARTING, Event.CONFIRMED): Mode.TRACKING,
    (Mode.TRACKING, Event.FAULT): Mode.RECOVERING,
    (Mode.TRACKING, Event.CONFIRMED): Mode.TRACKING,
    (Mode.TRACKING, Event.SUPPORTED): Mode.TRACKING,
    (Mode.TRACKING, Event.UNSUPPORTED): Mode.HOLDING,
    (Mode.TRACKING, Event.HOLD_EXPIRED): Mode.SEARCHING,
    (Mode.HOLDING, Event.FAULT): Mode.RECOVERING,
    (Mode.HOLDING, Event.CONFIRMED): Mode.TRACKING,
    (Mode.HOLDING, Event.SUPPORTED): Mode.TRACKING,
    (Mode.HOLDING, Event.UNSUPPORTED): Mode.HOLDING,
    (Mode.HOLDING, Event.HOLD_EXPIRED): Mode.SEARCHING,
    (Mode.RECOVERING, Event.FAULT): Mode.RECOVERING,
    (Mode.RECOVERING, Event.NO_WINDOW): Mode.RECOVERING,
    (Mode.RECOVERING, Event.PENDING): Mode.RECOVERING,
    (Mode.RECOVERING, Event.RECOVERED): Mode.SEARCHING,
    (Mode.RECOVERING, Event.CONFIRMED): Mode.TRACKING,
    (Mode.SEARCHING, Event.FAULT): Mode.RECOVERING,
    (Mode.SEARCHING, Event.PENDING): Mode.SEARCHING,
    (Mode.SEARCHING, Event.CONFIRMED): Mode.TRACKING,
}

_PHASE_MODES: Final = frozenset({Mode.TRACKING, Mode.HOLDING})


@dataclass(frozen=True)
class SupervisorConfig:
    """Tuning of the supervisor.

    Tuned with the shipped CRDNN on two simulated logs (40 cycles seed 7, 30 cycles seed 99):
    a false phase the model holds for 4+ samples is kept for the whole minimum dwell, so long
    dwells cost accuracy (0.3/0.8/0.6 s: 98.28 / 96.85 %; these: 98.55 / 97.07 %; raw
    arg-max 98.91 / 97.33 %). enter_confidence 0.7 would cut the switches beyond the true
    ones from 42 to 32 on the first log (32 to 30 on the second) at no accuracy cost, but it
    stalls models whose confidence sits just under it (the tests' hand-set model: 0.69).
    The shortest simulated phases last 4.5 / 1.7 / 1.5 s (travel / loading / unloading).
    """

    min_dwell_travel_s: float = 0.15
    min_dwell_loading_s: float = 0.4
    min_dwell_unloading_s: float = 0.3
    # Consecutive confident samples a new phase needs; costs debounce_samples - 1 samples of delay.
    debounce_samples: int = 4
    enter_confidence: float = 0.6
    exit_confidence: float = 0.4  # the low-confidence threshold of the current phase
    hold_low_confidence_s: float = 1.0
    recovery_samples: int = 5
    probability_sum_tolerance: float = 1e-3
    allowed_transitions: frozenset[tuple[Phase, Phase]] = field(
        default_factory=lambda: Y_CYCLE_TRANSITIONS
    )

    def __post_init__(self) -> None:
        for name in ("min_dwell_travel_s", "min_dwell_loading_s", "min_dwell_unloading_s"):
            _require(_finite_at_least(getattr(self, name), 0.0), f"{name} must be >= 0")
        _require(
            isinstance(self.debounce_samples, int) and self.debounce_samples >= 1,
            "debounce_samples must be an integer >= 1",
        )
        _require(
            isinstance(self.recovery_samples, int) and self.recovery_samples >= 1,
            "recovery_samples must be an integer >= 1",
        )
        _require(
            0.0 <= self.exit_confidence <= self.enter_confidence <= 1.0,
            "need 0 <= exit_confidence <= enter_confidence <= 1",
        )
        _require(
            _finite_at_least(self.hold_low_confidence_s, 0.0), "hold_low_confidence_s must be >= 0"
        )
        _require(
            _finite_at_least(self.probability_sum_tolerance, 0.0),
            "probability_sum_tolerance must be >= 0",
        )
        for pair in self.allowed_transitions:
            _require(
                len(pair) == 2 and all(p in KNOWN_PHASES for p in pair) and pair[0] != pair[1],
                f"allowed_transitions: {pair!r} is not a pair of two different known phases",
            )

    def min_dwell_s(self, phase: Phase) -> float:
        if phase == Phase.TRAVEL:
            return self.min_dwell_travel_s
        if phase == Phase.LOADING:
            return self.min_dwell_loading_s
        if phase == Phase.UNLOADING:
            return self.min_dwell_unloading_s
        return 0.0

    def allows(self, from_phase: Phase, to_phase: Phase) -> bool:
        """May the output go from `from_phase` to `to_phase` from one sample to the next?"""
        if from_phase == to_phase or Phase.UNKNOWN in (from_phase, to_phase):
            return True
        return (from_phase, to_phase) in self.allowed_transitions

    @property
    def boundary_delay_samples(self) -> int:
        """Samples a clean phase boundary is reported late (after the old phase's dwell)."""
        return self.debounce_samples - 1


class SupervisedPhase(NamedTuple):
    """One decision. `fault` is None when all is well; UNKNOWN always comes with a fault.

    A NamedTuple rather than a frozen dataclass: as immutable, and built 50 times a
    second without a setattr per field.
    """

    t: float
    phase: Phase
    raw_phase: Phase  # the model's arg-max, UNKNOWN when there are no usable probabilities
    confidence: float  # probability of `phase` (0..1); 0 when UNKNOWN
    fault: FaultCode | None
    changed: bool  # phase differs from the previous decision's

    @property
    def fault_value(self) -> int:
        """The DBC's FaultCode value (0 for none)."""
        return int(self.fault) if self.fault is not None else int(FaultCode.NONE)


class PhaseSupervisor:
    """Debouncing, table-driven state machine over the model's per-sample probabilities."""

    def __init__(self, config: SupervisorConfig | None = None) -> None:
        self.config = config if config is not None else SupervisorConfig()
        self.reset()

    def reset(self) -> None:
        """Back to the start: UNKNOWN (STARTING) until the first valid window."""
        self.mode = Mode.STARTING
        self.phase = Phase.UNKNOWN
        self._last_t: float | None = None
        self._entered_t = 0.0  # when the current phase was entered
        self._low_since: float | None = None  # first unsupported sample of the current phase
        self._candidate: Phase | None = None
        self._candidate_count = 0
        self._good_samples = 0  # consecutive good samples since the last fault
        self._fault = FaultCode.STARTING  # reported while in an UNKNOWN mode

    def step(
        self,
        t: float,
        probabilities: np.ndarray | list[float] | None,
        inputs_valid: bool,
        input_fault: FaultCode = FaultCode.INPUT_INVALID,
    ) -> SupervisedPhase:
        """Decide the phase of the sample at time `t` (seconds, non-decreasing).

        `input_fault` lets the caller say why inputs are invalid (INPUT_INVALID,
        INPUT_TIMEOUT or BUS_FAULT); it is ignored while inputs are valid.
        """
        cfg = self.config
        previous_phase = self.phase
        probs, model_ok = self._check_probabilities(probabilities)
        # First maximum, as numpy's argmax.
        raw_phase = KNOWN_PHASES[probs.index(max(probs))] if probs is not None else Phase.UNKNOWN

        fault = self._fault_of(t, probabilities, model_ok, inputs_valid, input_fault)
        if fault is not None:
            event = Event.FAULT
            self._fault = fault
            self._good_samples = 0
            self._reset_candidate()
        elif probs is None:  # window (re)filling while starting or recovering
            event = Event.NO_WINDOW
            self._reset_candidate()  # the debounce needs consecutive confident samples
        else:
            self._good_samples += 1
            self._track_candidate(probs, raw_phase)
            event = self._classify(t, probs)
        if _finite(t):
            self._last_t = t

        next_mode = MODE_TRANSITIONS.get((self.mode, event))
        assert next_mode is not None, f"no transition for {self.mode} on {event}"
        self._apply(t, event, next_mode)

        if self.phase != Phase.UNKNOWN and probs is not None:
            confidence = float(min(max(probs[self.phase], 0.0), 1.0))
        else:
            confidence = 0.0
        if self.mode == Mode.TRACKING:
            reported_fault: FaultCode | None = None
        elif self.mode in (Mode.HOLDING, Mode.SEARCHING):
            reported_fault = FaultCode.LOW_CONFIDENCE
        else:
            reported_fault = self._fault
        assert previous_phase is self.phase or cfg.allows(previous_phase, self.phase)
        return SupervisedPhase(
            t=t,
            phase=self.phase,
            raw_phase=raw_phase,
            confidence=confidence,
            fault=reported_fault,
            changed=self.phase != previous_phase,
        )

    # -- helpers -------------------------------------------------------------

    def _check_probabilities(self, probabilities: object) -> tuple[list[float] | None, bool]:
        """(the three probabilities as Python floats or None, whether the output is usable)."""
        if probabilities is None:
            return None, False
        if type(probabilities) is list and len(probabilities) == len(KNOWN_PHASES):
            values = probabilities  # the pipeline's rows (ndarray.tolist() once per batch)
            if not all(type(v) is float for v in values):
                return None, False
        else:
            try:
                probs = np.asarray(probabilities, dtype=np.float64).reshape(-1)
            except (TypeError, ValueError):
                return None, False
            if probs.shape != (len(KNOWN_PHASES),):
                return None, False
            # Three Python floats: far cheaper to check than numpy reductions, once per sample.
            values = probs.tolist()
        tol = self.config.probability_sum_tolerance
        for v in values:
            if not (math.isfinite(v) and -tol <= v <= 1.0 + tol):
                return None, False
        if abs(values[0] + values[1] + values[2] - 1.0) > tol:
            return None, False
        return values, True

    def _fault_of(
        self,
        t: float,
        probabilities: object,
        model_ok: bool,
        inputs_valid: bool,
        input_fault: FaultCode,
    ) -> FaultCode | None:
        if not _finite(t) or (self._last_t is not None and t < self._last_t):
            return FaultCode.INPUT_INVALID  # a clock that jumps back: windows are suspect
        if not inputs_valid:
            return input_fault if input_fault in INPUT_FAULTS else FaultCode.INPUT_INVALID
        if model_ok:
            return None
        if probabilities is None and self.mode in (Mode.STARTING, Mode.RECOVERING):
            return None  # the window is still (re)filling: not a new fault, not a good sample
        return FaultCode.MODEL_FAULT

    def _reset_candidate(self) -> None:
        self._candidate = None
        self._candidate_count = 0

    def _track_candidate(self, probs: list[float], raw_phase: Phase) -> None:
        current = self.phase if self.mode in _PHASE_MODES else Phase.UNKNOWN
        if raw_phase == current or probs[raw_phase] < self.config.enter_confidence:
            self._reset_candidate()
        elif raw_phase == self._candidate:
            self._candidate_count += 1
        else:
            self._candidate = raw_phase
            self._candidate_count = 1

    def _classify(self, t: float, probs: list[float]) -> Event:
        cfg = self.config
        debounced = self._candidate is not None and self._candidate_count >= cfg.debounce_samples
        if self.mode not in _PHASE_MODES:
            recovering = self.mode == Mode.RECOVERING
            recovered = not recovering or self._good_samples >= cfg.recovery_samples
            if debounced and recovered:
                return Event.CONFIRMED
            return Event.RECOVERED if recovering and recovered else Event.PENDING
        if (
            debounced
            and self._candidate is not None
            and t - self._entered_t >= cfg.min_dwell_s(self.phase)
            and cfg.allows(self.phase, self._candidate)
        ):
            return Event.CONFIRMED
        if probs[self.phase] >= cfg.exit_confidence:
            return Event.SUPPORTED
        low_since = self._low_since if self._low_since is not None else t
        if t - low_since >= cfg.hold_low_confidence_s:
            return Event.HOLD_EXPIRED
        return Event.UNSUPPORTED

    def _apply(self, t: float, event: Event, next_mode: Mode) -> None:
        if event == Event.CONFIRMED:
            assert self._candidate is not None
            self.phase = self._candidate
            self._entered_t = t
            self._low_since = None
            self._reset_candidate()
        elif event == Event.SUPPORTED:
            self._low_since = None
        elif event == Event.UNSUPPORTED and self._low_since is None:
            self._low_since = t
        if next_mode not in _PHASE_MODES:
            if self.phase != Phase.UNKNOWN:
                # Fresh debounce on the way back, so UNKNOWN lasts >= debounce_samples.
                self._reset_candidate()
            self.phase = Phase.UNKNOWN
            self._low_since = None
        self.mode = next_mode


def _finite(value: float) -> bool:
    try:
        return math.isfinite(value)
    except TypeError:
        return False


def _finite_at_least(value: float, low: float) -> bool:
    return _finite(value) and value >= low


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(f"SupervisorConfig: {message}")
