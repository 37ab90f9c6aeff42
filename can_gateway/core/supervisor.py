"""Phase supervisor: decodes the model's per-sample probabilities into a Y-cycle phase.

What belongs here: the supervisor's states, its tables (the Y-cycle grammar, the
decoder's transition probabilities, the modes) and the pure step function that
walks them. Nothing else: no I/O, no clock (time is the `t` argument), no
knowledge of frames, windows or the model runtime. The pipeline calls
`PhaseSupervisor.step` once per 50 Hz sample.

The decoder is an online HMM fixed-lag smoother over the model's outputs, as in
hybrid NN/HMM recognisers: the decision made when the sample at `t` arrives is
about the sample `lag_samples` (10, 200 ms) before it, from the forward filter's
belief there times the backward message of the samples since. Lag 0 is the
forward filter alone. A fault acts at once, lag or not: while any sample not
yet decided is faulty, the decision is UNKNOWN with that fault.
Hidden states follow the Y cycle, with travel split by what came before it:

    EMPTY_TRAVEL -> LOADING -> LOADED_TRAVEL -> UNLOADING -> EMPTY_TRAVEL
                       ^-------------'  (re-dig: a short reverse, then loading again)

Self-transitions are sticky, 1 - dt / mean duration of the phase (`mean_*_s`);
`redig_share` of the exits from loaded travel go back to loading, and
`out_of_order_share` of the exits from empty travel go to unloading (a second
dump, a missed loading): small, so that a machine that does something else is
followed, not locked out. Loading <-> unloading has no transition at all.
Travel and work phases have their own `*_self_loop_scale` (Kaldi's self-loop
scale): the durations give the shape of the table, the scales how much the
model's own smoothness is trusted. The evidence of a sample is the model's
scaled likelihood (p(class | x) / `class_prior`) ** `evidence_weight`.

Minimum durations (explicit-duration decoding, the expanded-state form of a
semi-Markov model): each hidden state is a chain of `min_*_s` / 20 ms states
walked one a sample, the last one with the self-loop, which takes the rest of
the mean duration. A phase is left only after its minimum, so every hypothesis
that enters it must hold it that long: a run of evidence too short for its
phase's minimum, seen whole within the lag, is outweighed by the evidence after
it and changes no segment of the output, and a loading shorter than its
minimum does not make the travel after it loaded. A minimum of one sample is
none (the chains are the four states).

Tables:

- `Y_CYCLE_TRANSITIONS`: which known phase may follow which in the output. The
  output grammar holds across UNKNOWN: the last known phase is remembered.
- `MODE_TRANSITIONS`: how the supervisor's `Mode` reacts to the `Event` a
  sample is classified as (fault, no window yet, confident, unsure, ...).

Rules, in the order `step` applies them:

1. Time going backwards or not finite, inputs invalid (the caller's fault:
   INPUT_INVALID, INPUT_TIMEOUT, BUS_FAULT or OUT_OF_DISTRIBUTION), or
   probabilities that are non-finite, negative, of the wrong shape or not
   summing to ~1 (MODEL_FAULT): UNKNOWN at once, with the fault's code.
   Missing probabilities while starting or recovering are the pipeline's window
   still filling: UNKNOWN with the current code, neither a fault nor a good
   sample. Without evidence the belief only moves through the transition table.
2. A good sample updates the belief (predict through the table, weigh by the
   evidence, normalise). After a fault, `recovery_samples` consecutive good
   samples must have arrived before a known phase is output again: the one
   decided and those of its look-ahead, so with a lag of 10 the first good
   sample is decided, 10 ticks on (they update the belief meanwhile); at the
   start, the first good sample may decide.
3. The output phase is the phase of highest belief among those the grammar
   allows after the last known output phase (itself, or a neighbour in
   `allowed_transitions`): a model that jumps loading -> unloading makes the
   output pass through travel for at least one sample.
4. Its belief is the decision's `confidence`. Below `min_confidence` the phase
   is kept with fault LOW_CONFIDENCE for less than `hold_low_confidence_s`,
   then the output is UNKNOWN (LOW_CONFIDENCE) until the belief is back.
   A known phase is entered from UNKNOWN only with a confident belief, in it or
   (flagged LOW_CONFIDENCE) in the phase it must be reached through: after
   loading and a fault, a confident unloading is output as travel first.
5. After `forget_after_s` (counted in 50 Hz samples) without evidence -- a long
   fault -- the belief returns to its initial value and the last known phase is
   forgotten: the machine may have done anything meanwhile. `reset()` forgets
   all, as at power-up.

Detection delay: the decisions come `lag_samples` ticks after their sample
(200 ms); on top of it, the decoder's own, from the true boundary: on the
study's training-domain runs with the shipped model, median 0.02 s into
loading and out of either work phase, 0.04 s into unloading, p95 0.02-0.08 s
(at lag 2, weight 1: 0.005-0.04 s, p95 0.02-0.07 s). What the lag buys is in
`SupervisorConfig`: the model's false runs are confident for 1-34 samples, and
only evidence after them tells them from a true phase. A run of evidence of k
samples inside another phase's, k up to a quarter of the lag, with the run's
phase's minimum k + lag or longer, changes no segment at all when each sample
is confident enough (tests/test_supervisor_durations.py).

Guarantees (the property tests hold the code to them): the sequence of known
phases output, UNKNOWN removed, never has loading next to unloading (nor any
pair outside `allowed_transitions`), unless `forget_after_s` or more without
evidence (a fault gives up the lag's samples before it too), or a `reset()`,
lies between them; UNKNOWN whenever inputs are invalid, time is bad or the
model output is unusable, for the sample decided and for any that arrived after
it; same inputs, same outputs.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from typing import Final, NamedTuple

import numpy as np

from can_gateway.core.contracts import FaultCode
from can_gateway.core.signals import SAMPLE_PERIOD_S, Phase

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
    {
        FaultCode.INPUT_INVALID,
        FaultCode.INPUT_TIMEOUT,
        FaultCode.BUS_FAULT,
        FaultCode.OUT_OF_DISTRIBUTION,
    }
)


class HiddenState(IntEnum):
    """The decoder's states; travel is split by the work phase before it."""

    EMPTY_TRAVEL = 0  # after unloading (or at the start): the next work phase is loading
    LOADING = 1
    LOADED_TRAVEL = 2  # after loading: unloading next, or a re-dig
    UNLOADING = 3


# The output phase of each hidden state.
STATE_PHASE: Final[tuple[Phase, ...]] = (
    Phase.TRAVEL,
    Phase.LOADING,
    Phase.TRAVEL,
    Phase.UNLOADING,
)


class Mode(Enum):
    """What the supervisor is doing; the output phase is UNKNOWN in all but TRACKING/HOLDING."""

    STARTING = "starting"  # no valid window seen yet
    TRACKING = "tracking"  # in a phase with a confident belief
    HOLDING = "holding"  # in a phase, belief below min_confidence: held for a bounded time
    RECOVERING = "recovering"  # after a fault: counting consecutive good samples
    SEARCHING = "searching"  # UNKNOWN with good inputs: waiting for a confident belief

    # Members are singletons: identity hashing is correct and skips Enum's Python-level
    # __hash__ on the per-sample table look-ups.
    __hash__ = object.__hash__


class Event(Enum):
    """What one sample amounts to, from the supervisor's point of view."""

    FAULT = "fault"  # invalid inputs, model fault or bad time
    NO_WINDOW = "no_window"  # no probabilities while starting or recovering (window refilling)
    PENDING = "pending"  # a good sample while recovering, fewer than recovery_samples yet
    CONFIDENT = "confident"  # the output phase's belief >= min_confidence
    UNSURE = "unsure"  # below it, hold not yet expired (or nothing to hold)
    DETOUR = "detour"  # the grammar forbids the confident phase: its allowed way there, unsure
    HOLD_EXPIRED = "hold_expired"  # below it for hold_low_confidence_s

    __hash__ = object.__hash__  # as Mode's


# (mode, event) -> next mode. A pair that is missing cannot happen (step asserts it).
MODE_TRANSITIONS: Final[dict[tuple[Mode, Event], Mode]] = {
    (Mode.STARTING, Event.FAULT): Mode.RECOVERING,
    (Mode.STARTING, Event.NO_WINDOW): Mode.STARTING,
    (Mode.STARTING, Event.CONFIDENT): Mode.TRACKING,
    (Mode.STARTING, Event.UNSURE): Mode.SEARCHING,
    (Mode.STARTING, Event.DETOUR): Mode.HOLDING,
    (Mode.TRACKING, Event.FAULT): Mode.RECOVERING,
    (Mode.TRACKING, Event.CONFIDENT): Mode.TRACKING,
    (Mode.TRACKING, Event.UNSURE): Mode.HOLDING,
    (Mode.TRACKING, Event.DETOUR): Mode.HOLDING,
    (Mode.TRACKING, Event.HOLD_EXPIRED): Mode.SEARCHING,  # hold_low_confidence_s == 0
    (Mode.HOLDING, Event.FAULT): Mode.RECOVERING,
    (Mode.HOLDING, Event.CONFIDENT): Mode.TRACKING,
    (Mode.HOLDING, Event.UNSURE): Mode.HOLDING,
    (Mode.HOLDING, Event.DETOUR): Mode.HOLDING,
    (Mode.HOLDING, Event.HOLD_EXPIRED): Mode.SEARCHING,
    (Mode.RECOVERING, Event.FAULT): Mode.RECOVERING,
    (Mode.RECOVERING, Event.NO_WINDOW): Mode.RECOVERING,
    (Mode.RECOVERING, Event.PENDING): Mode.RECOVERING,
    (Mode.RECOVERING, Event.CONFIDENT): Mode.TRACKING,
    (Mode.RECOVERING, Event.UNSURE): Mode.SEARCHING,
    (Mode.RECOVERING, Event.DETOUR): Mode.HOLDING,
    (Mode.SEARCHING, Event.FAULT): Mode.RECOVERING,
    (Mode.SEARCHING, Event.CONFIDENT): Mode.TRACKING,
    (Mode.SEARCHING, Event.UNSURE): Mode.SEARCHING,
    (Mode.SEARCHING, Event.DETOUR): Mode.HOLDING,
}

MAX_LAG_SAMPLES: Final = 50  # 1 s: a longer lag would make the commands too late to act on
MAX_MIN_DURATION_S: Final = 5.0  # a phase's minimum duration: its chain of 250 states at most
_PHASE_MODES: Final = frozenset({Mode.TRACKING, Mode.HOLDING})
_PROBABILITY_FLOOR: Final = 1e-6  # a model's hard 0 must not make a state impossible for good


@dataclass(frozen=True)
class SupervisorConfig:
    """Tuning of the supervisor.

    The evidence weight, the travel self-loop scale, the lag and the minimum durations
    were tuned (2026-12-24) on the 28 training-domain runs of the leave-domains-out study
    (can_gateway/train/leave_out.py `Plan`, its training split only, never a test run),
    replayed as bus logs through the pipeline with the shipped default model, for the
    event scores (analysis/segments.py) first and per-sample accuracy not below what it
    was (`tools/supervisor_tuning.py` decides the recorded inputs again under each
    configuration). 5.1 machine hours, 555 loadings, 524 unloadings. Before (lag 2,
    weight 1, travel scale 0.5, no minimum, the recovery counting decided samples):
    supervised 99.305 %, spurious work segments 6.23 per hour (32, all unloadings,
    1-34 samples long, 22 of them 8 or fewer), F1@50 median 0.960, Y cycles within 2 %
    on 28 of 28 runs. After: 99.337 %, 0.58 per hour (3), 0.982, 28 of 28. At the chosen
    point (lag 10, weight 0.45, travel scale 0.8, minimum travel 0.5 s), one thing
    changed at a time (supervised, spurious per hour, F1@50 median):

    - evidence weight 1.0: 99.311 %, 3.31, 0.981; 0.35: 99.329 %, 0.39, 0.973. Weight is
      what removes the blips: the model's false runs are confident for several samples,
      and at weight 1 a look-ahead of 10 counts each of them ten times.
    - lag 2: 99.211 %, 0.58, 0.961; 3: 99.288 %, 0.962; 5: 99.343 %, 0.967; 8: 99.342 %,
      0.978; 15: 99.321 %, 0.983; 20: 99.302 %, 0.988; 30: 99.257 %, 0.993 (0.58 spurious
      per hour throughout). 10 is the smallest lag with F1@50 >= 0.98.
    - minimum travel none / 1.0 / 2.0 s: 99.335 / 99.337 / 99.337 %, the events alike
      (the true travels are 2.58 s or longer). Worth little here, kept for what it
      guarantees (a travel blip shorter than it, seen whole within the lag, does not
      split a loading: tests/test_supervisor_durations.py).
    - minimum loading and unloading 0.1 s: 99.332 %, 1.36, 0.977; 0.5 s: 99.294 %, 2.92,
      0.971; 1.0 s: 99.299 %, 3.31, 0.981 (and one run's cycles off by more than 2 %).
      They cost at every lag and weight tried: a hypothesis that enters a work phase
      must then hold it, so a false entry the lag did not see through lasts its
      minimum. The true ones are 1.66 s (loading) and 1.34 s (unloading) or longer; the
      minimum stays one sample.
    - travel self-loop scale 0.5: 99.338 %, 0.78, 0.981.
    - the recovery counting decided samples only (as before): 99.307 %, 0.58, 0.982; with
      a lag of 10 every fault then cost 15 samples of unknown instead of 7.

    The rest was tuned with the shipped CRDNNs (crdnn_2bilstm_w25, crdnn_2lstm_w25) on simulator seeds
    100-104 only (20 cycles each, all five drivers). The mean durations and shares are
    those of these seeds' labels (travel 13.2 s, loading 3.5 s, unloading 2.8 s; 19 % of
    the exits from loaded travel are re-digs, none breaks the Y order). The rest was
    picked on the same seeds for the best supervised accuracy:

    - class_prior flat: the models were trained with class weights 1/4/7, which leave
      their posteriors close to flat priors; dividing by the true shares (0.81/0.115/
      0.075) gave 98.05 % against 98.77 % (bilstm, raw 98.63 %).
    - self-loop scales (Kaldi's), then: travel 0.5, work phases 0.02. The model's outputs are
      already smooth over its 25-sample window and its errors are runs of 4-40 samples;
      sticky work phases only delay true boundaries, while a sticky travel resists false
      entries into work phases and keeps the memory of loaded vs empty travel. Supervised
      accuracy bilstm / 2-LSTM (raw 98.63 / 98.51 %): one scale for all 1.0: 98.59 /
      98.49 %, 0.05: 98.79 / 98.69 %; travel 0.2 work 0.02: 98.84 / 98.76 %; travel 0.5
      work 0.02: 98.86 / 98.77 %; travel 1.0 work 0.02: 98.82 / 98.71 %. The
      grammar's travel split is worth 0.08 points (3-state-like shares: 98.71 %).
    """

    mean_travel_s: float = 13.0
    mean_loading_s: float = 3.5
    mean_unloading_s: float = 2.8
    redig_share: float = 0.2  # exits from loaded travel back to loading
    out_of_order_share: float = 0.02  # exits from empty travel to unloading (against the Y order)
    # Class frequencies the model's posteriors carry: evidence = (p / prior) ** weight.
    class_prior: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)
    # The acoustic scale of hybrid recognisers: the model's outputs are windows of 25
    # samples, so neighbouring samples are no independent evidence; over a lag of 10 at
    # weight 1 they outvote the table (see the class docstring for the figures).
    evidence_weight: float = 0.45
    # Kaldi's self-loop scale: the stay/leave log probabilities of a state times this
    # (1: the mean durations as they are; smaller: less sticky), for travel and work phases.
    travel_self_loop_scale: float = 0.8
    work_self_loop_scale: float = 0.02
    min_confidence: float = 0.5
    hold_low_confidence_s: float = 1.0
    recovery_samples: int = 5
    forget_after_s: float = 10.0
    probability_sum_tolerance: float = 1e-3
    # Fixed-lag smoothing: each decision is about the sample `lag_samples` before the newest,
    # with the evidence of the samples after it (0: the forward filter alone). 10 (200 ms,
    # the budget: docs/design.md "Decision lag") is the smallest lag whose segments reach a
    # median F1@50 of 0.98 on the study's training-domain runs without losing per-sample
    # accuracy (the class docstring); it was 2 (40 ms) when only accuracy counted.
    lag_samples: int = 10
    # Minimum durations (explicit-duration decoding): a hidden state is a chain of
    # round(min / one sample) states walked one a sample, the last one with the
    # self-loop; a phase is left only after its minimum. One sample: no minimum.
    min_travel_s: float = 0.5
    min_loading_s: float = SAMPLE_PERIOD_S
    min_unloading_s: float = SAMPLE_PERIOD_S
    allowed_transitions: frozenset[tuple[Phase, Phase]] = field(
        default_factory=lambda: Y_CYCLE_TRANSITIONS
    )

    def __post_init__(self) -> None:
        for name in ("mean_travel_s", "mean_loading_s", "mean_unloading_s"):
            _require(
                _finite_at_least(getattr(self, name), SAMPLE_PERIOD_S),
                f"{name} must be >= one sample ({SAMPLE_PERIOD_S} s)",
            )
        for phase in ("travel", "loading", "unloading"):
            low, mean = getattr(self, f"min_{phase}_s"), getattr(self, f"mean_{phase}_s")
            _require(
                _finite_at_least(low, SAMPLE_PERIOD_S)
                and low <= MAX_MIN_DURATION_S
                and low <= mean,
                f"min_{phase}_s must be in [{SAMPLE_PERIOD_S}, {MAX_MIN_DURATION_S}] s"
                f" and <= mean_{phase}_s",
            )
        for name in ("redig_share", "out_of_order_share"):
            value = getattr(self, name)
            _require(_finite(value) and 0.0 <= value <= 1.0, f"{name} must be in [0, 1]")
        _require(
            len(self.class_prior) == len(KNOWN_PHASES)
            and all(_finite(p) and p > 0.0 for p in self.class_prior),
            "class_prior must be three positive numbers",
        )
        _require(
            _finite(self.evidence_weight) and 0.0 < self.evidence_weight <= 1.0,
            "evidence_weight must be in (0, 1]",
        )
        _require(
            _finite(self.min_confidence) and 0.0 <= self.min_confidence <= 1.0,
            "min_confidence must be in [0, 1]",
        )
        for name in ("travel_self_loop_scale", "work_self_loop_scale"):
            value = getattr(self, name)
            _require(_finite(value) and 0.0 < value <= 1.0, f"{name} must be in (0, 1]")
        _require(
            isinstance(self.recovery_samples, int) and self.recovery_samples >= 1,
            "recovery_samples must be an integer >= 1",
        )
        _require(
            isinstance(self.lag_samples, int) and 0 <= self.lag_samples <= MAX_LAG_SAMPLES,
            f"lag_samples must be an integer in [0, {MAX_LAG_SAMPLES}]",
        )
        _require(
            _finite_at_least(self.hold_low_confidence_s, 0.0), "hold_low_confidence_s must be >= 0"
        )
        _require(_finite_at_least(self.forget_after_s, 0.0), "forget_after_s must be >= 0")
        _require(
            _finite_at_least(self.probability_sum_tolerance, 0.0),
            "probability_sum_tolerance must be >= 0",
        )
        for pair in self.allowed_transitions:
            _require(
                len(pair) == 2 and all(p in KNOWN_PHASES for p in pair) and pair[0] != pair[1],
                f"allowed_transitions: {pair!r} is not a pair of two different known phases",
            )

    def allows(self, from_phase: Phase, to_phase: Phase) -> bool:
        """May a known phase `to_phase` follow `from_phase` (UNKNOWN between them ignored)?"""
        if from_phase == to_phase or Phase.UNKNOWN in (from_phase, to_phase):
            return True
        return (from_phase, to_phase) in self.allowed_transitions

    def duration_samples(self) -> tuple[int, int, int, int]:
        """The minimum duration of each hidden state in samples: its chain's length."""
        travel, loading, unloading = (  # whole samples within the minimum (so <= the mean)
            max(1, math.floor(s / SAMPLE_PERIOD_S + 1e-6))
            for s in (self.min_travel_s, self.min_loading_s, self.min_unloading_s)
        )
        return (travel, loading, travel, unloading)

    @property
    def forget_after_samples(self) -> int:
        """Samples without evidence after which the belief and the last phase are forgotten."""
        return max(1, math.ceil(self.forget_after_s / SAMPLE_PERIOD_S - 1e-9))

    def transition_matrix(self) -> tuple[tuple[float, ...], ...]:
        """a[i][j] = P(hidden state j at the next sample | state i now), rows sum to 1.

        With minimum durations, the row of state i is that of the last state of its
        chain (a[i][i] its self-loop, a[i][j] its exit to the first state of j's chain),
        the mean durations kept: the self-loop's mean is the mean less the minimum."""
        stay = {
            HiddenState.EMPTY_TRAVEL: self.mean_travel_s,
            HiddenState.LOADING: self.mean_loading_s,
            HiddenState.LOADED_TRAVEL: self.mean_travel_s,
            HiddenState.UNLOADING: self.mean_unloading_s,
        }
        redig, odd = self.redig_share, self.out_of_order_share
        chain = self.duration_samples()
        s = HiddenState
        # Unnormalised shares of each state's exits; a share the table forbids is dropped.
        exits: dict[HiddenState, dict[HiddenState, float]] = {
            s.EMPTY_TRAVEL: {s.LOADING: 1.0 - odd, s.UNLOADING: odd},
            s.LOADING: {s.LOADED_TRAVEL: 1.0 - odd, s.UNLOADING: odd},
            s.LOADED_TRAVEL: {s.UNLOADING: 1.0 - redig, s.LOADING: redig},
            s.UNLOADING: {s.EMPTY_TRAVEL: 1.0 - odd, s.LOADING: odd},
        }
        rows = []
        for i in HiddenState:
            shares = {
                j: w
                for j, w in exits[i].items()
                if w > 0.0 and self.allows(STATE_PHASE[i], STATE_PHASE[j])
            }
            total = sum(shares.values())
            # The chain's first `chain - 1` samples are walked for sure; the self-loop
            # takes the rest of the mean (mean >= minimum: at least one sample).
            tail_mean = stay[i] - (chain[i] - 1) * SAMPLE_PERIOD_S
            leave = min(SAMPLE_PERIOD_S / tail_mean, 1.0) if total > 0.0 else 0.0
            scale = (
                self.travel_self_loop_scale
                if STATE_PHASE[i] == Phase.TRAVEL
                else self.work_self_loop_scale
            )
            if 0.0 < leave < 1.0:  # Kaldi's self-loop scale: log stay and log leave scaled
                scaled_leave = leave**scale
                leave = scaled_leave / (scaled_leave + (1.0 - leave) ** scale)
            row = [0.0] * len(HiddenState)
            row[i] = 1.0 - leave
            for j, w in shares.items():
                row[j] += leave * (w / total)  # the share first: leave * w may underflow
            rows.append(tuple(row))
        return tuple(rows)

    def initial_belief(self) -> tuple[float, ...]:
        """Belief at the start and after a forget: the class prior, travel split in two."""
        travel, loading, unloading = self.class_prior
        total = travel + loading + unloading
        return (
            travel / 2 / total,
            loading / total,
            travel / 2 / total,
            unloading / total,
        )


class SupervisedPhase(NamedTuple):
    """One decision. `fault` is None when all is well; UNKNOWN always comes with a fault.

    A NamedTuple rather than a frozen dataclass: as immutable, and built 50 times a
    second without a setattr per field.
    """

    t: float
    phase: Phase
    raw_phase: Phase  # the model's arg-max, UNKNOWN when there are no usable probabilities
    confidence: float  # the decoder's belief in `phase` (0..1); 0 when UNKNOWN
    fault: FaultCode | None
    changed: bool  # phase differs from the previous decision's

    @property
    def fault_value(self) -> int:
        """The DBC's FaultCode value (0 for none)."""
        return int(self.fault) if self.fault is not None else int(FaultCode.NONE)


class _Arrival(NamedTuple):
    """A sample as it arrived, its model output checked once; with a lag it waits for
    `lag_samples` more before it is decided."""

    t: float
    given: bool  # probabilities were passed (None: the window is still filling)
    probs: list[float] | None  # the checked probabilities, None when missing or unusable
    inputs_valid: bool
    input_fault: FaultCode
    fault: FaultCode | None  # what it is as far as its arrival tells (None: good or no window)
    evidence: tuple[float, float, float, float] | None  # per hidden state; None: no evidence


class PhaseSupervisor:
    """Online HMM forward filter (or fixed-lag smoother) with the Y-cycle grammar, and a
    table-driven fault mode."""

    def __init__(self, config: SupervisorConfig | None = None) -> None:
        self.config = config if config is not None else SupervisorConfig()
        cfg = self.config
        # The 4x4 transition matrix, row-major, for an unrolled predict (no numpy per sample).
        self._a = tuple(v for row in cfg.transition_matrix() for v in row)
        # Each hidden state a chain of its minimum duration in samples (one: no minimum),
        # the chains end to end in one belief vector. _first / _last: each chain's first
        # and last state; _inflow[j]: the (last state of chain i, a[i][j]) pairs that enter
        # chain j, i in order, zeros left out (adding 0.0 changes no sum), the self-loop
        # among them only for a chain of one.
        chain = cfg.duration_samples()
        self._chain = chain
        self._first = tuple(sum(chain[:i]) for i in range(len(chain)))
        self._last = tuple(f + c - 1 for f, c in zip(self._first, chain, strict=True))
        self._inflow = tuple(
            tuple(
                (self._last[i], self._a[4 * i + j])
                for i in range(len(chain))
                if self._a[4 * i + j] != 0.0 and (i != j or chain[j] == 1)
            )
            for j in range(len(chain))
        )
        # _exits[i]: (a[i][j], the state its backward message comes from) for each j.
        self._exits = tuple(
            tuple(
                (self._a[4 * i + j], self._last[i] if i == j else self._first[j])
                for j in range(len(chain))
                if self._a[4 * i + j] != 0.0
            )
            for i in range(len(chain))
        )
        self._inverse_prior = tuple(1.0 / p for p in cfg.class_prior)
        self._weight = cfg.evidence_weight
        self._forget_after = cfg.forget_after_samples
        self._lag = cfg.lag_samples
        # Known phases allowed after each phase (indexed by its value, UNKNOWN last), itself
        # first: a tuple, because IntEnum's hash is Python code and this runs every sample.
        self._successors: tuple[tuple[Phase, ...], ...] = tuple(
            (phase, *(p for p in KNOWN_PHASES if p != phase and cfg.allows(phase, p)))
            for phase in KNOWN_PHASES
        ) + (KNOWN_PHASES,)
        self.reset()

    def reset(self) -> None:
        """Back to the start: UNKNOWN (STARTING) until the first valid window, all forgotten."""
        self.mode = Mode.STARTING
        self.phase = Phase.UNKNOWN
        self.last_known_phase = Phase.UNKNOWN  # the grammar's memory across UNKNOWN
        self.belief = self.config.initial_belief()
        self._last_t: float | None = None
        self._low_since: float | None = None  # first unsure sample of the current phase
        self._good_samples = 0  # consecutive good samples decided since the last fault
        self._blind_samples = 0  # consecutive samples without evidence
        self._fault = FaultCode.STARTING  # reported while in an UNKNOWN mode
        self._pending: collections.deque[_Arrival] = collections.deque()  # with a lag
        self._last_arrival_t: float | None = None

    @property
    def belief(self) -> tuple[float, ...]:
        """The decoder's belief per hidden state (each chain's states summed)."""
        return self._belief

    @belief.setter
    def belief(self, belief: Sequence[float]) -> None:
        """A belief per hidden state, each in its chain's last state (its minimum served),
        as at the start and after a forget."""
        states = [0.0] * (self._last[-1] + 1)
        for i, b in zip(self._last, belief, strict=True):
            states[i] = b
        self._states = states
        self._belief = tuple(belief)

    def _set_states(self, states: list[float]) -> None:
        self._states = states
        if len(states) == len(self._chain):  # no minimum anywhere: the chains are the states
            self._belief = tuple(states)
            return
        f = self._first
        self._belief = tuple(_sum(states[f[i] : f[i] + n]) for i, n in enumerate(self._chain))

    @property
    def lag_samples(self) -> int:
        """Samples between the newest input and the sample a decision is about."""
        return self._lag

    def step(
        self,
        t: float,
        probabilities: np.ndarray | list[float] | None,
        inputs_valid: bool,
        input_fault: FaultCode = FaultCode.INPUT_INVALID,
    ) -> SupervisedPhase:
        """Take the sample at time `t` (seconds, non-decreasing); decide the one `lag_samples`
        before it (the returned decision's `t`), with the evidence of the samples since.

        `input_fault` lets the caller say why inputs are invalid (INPUT_INVALID,
        INPUT_TIMEOUT, BUS_FAULT or OUT_OF_DISTRIBUTION); ignored while inputs are valid.

        With a lag, a fault acts at once: while any sample not yet decided is faulty, the
        decision is UNKNOWN with its fault (the good samples just before a fault are given
        up, never a phase after it). Until `lag_samples` samples have arrived (at the start,
        after `reset`) the decisions are UNKNOWN placeholders, timed `lag_samples` periods
        before the sample that arrived.
        """
        arrival = self._arrive(t, probabilities, inputs_valid, input_fault)
        if self._lag == 0:
            return self._decide(arrival, None, ())
        self._pending.append(arrival)
        if len(self._pending) <= self._lag:
            fault = self._pending[-1].fault or self._fault
            lagged_t = round(t - self._lag * SAMPLE_PERIOD_S, 6) if _finite(t) else t
            return SupervisedPhase(lagged_t, Phase.UNKNOWN, Phase.UNKNOWN, 0.0, fault, False)
        return self._decide_pending(self._pending.popleft())

    def flush(self) -> list[SupervisedPhase]:
        """Decide the samples still waiting for their lag (end of a recording), oldest first,
        each with the evidence that did come after it."""
        out = []
        while self._pending:
            out.append(self._decide_pending(self._pending.popleft()))
        return out

    def decide_sequence(
        self,
        t: Sequence[float] | np.ndarray,
        rows: Sequence[object],
        inputs_valid: bool | Sequence[bool] = True,
    ) -> list[SupervisedPhase]:
        """One decision per sample, decision i about sample i whatever the lag (offline use).
        `inputs_valid`: one flag for all samples, or one per sample."""
        valid = [inputs_valid] * len(t) if isinstance(inputs_valid, bool) else inputs_valid
        out = [
            self.step(float(ti), row, bool(ok))  # type: ignore[arg-type]
            for ti, row, ok in zip(t, rows, valid, strict=True)
        ]
        return out[self._lag :] + self.flush() if self._lag else out

    def _arrive(
        self, t: float, probabilities: object, inputs_valid: bool, input_fault: FaultCode
    ) -> _Arrival:
        """What a sample is on arrival: its model output checked (once), its fault (bad time,
        invalid inputs, unusable model output) and its evidence; the mode-dependent part
        waits for its decision."""
        probs = self._check_probabilities(probabilities)
        fault: FaultCode | None = None
        last = self._last_arrival_t
        if not _finite(t) or (last is not None and t < last):
            fault = FaultCode.INPUT_INVALID
        elif not inputs_valid:
            fault = input_fault if input_fault in INPUT_FAULTS else FaultCode.INPUT_INVALID
        elif probabilities is not None and probs is None:
            fault = FaultCode.MODEL_FAULT
        if _finite(t):
            self._last_arrival_t = t
        evidence = self._evidence(probs) if probs is not None else None
        return _Arrival(
            t, probabilities is not None, probs, inputs_valid, input_fault, fault, evidence
        )

    def _decide_pending(self, sample: _Arrival) -> SupervisedPhase:
        # Loops, not generators: this runs every sample (and compiles to plain C loops).
        forced: FaultCode | None = None
        evidence: list[tuple[float, float, float, float] | None] = []
        for p in self._pending:
            if p.fault is not None:
                forced = p.fault
                break
            evidence.append(p.evidence)
        return self._decide(sample, forced, tuple(evidence) if forced is None else ())

    def _decide(
        self,
        sample: _Arrival,
        forced_fault: FaultCode | None,
        lookahead: tuple[tuple[float, float, float, float] | None, ...],
    ) -> SupervisedPhase:
        """Decide `sample`: a fault of its own or `forced_fault` (a later sample's, with a
        lag), else the belief smoothed with the `lookahead` evidence."""
        cfg = self.config
        previous_phase = self.phase
        t, probs = sample.t, sample.probs
        model_ok = probs is not None
        # First maximum, as numpy's argmax.
        raw_phase = KNOWN_PHASES[probs.index(max(probs))] if probs is not None else Phase.UNKNOWN

        fault = self._fault_of(t, sample.given, model_ok, sample.inputs_valid, sample.input_fault)
        if fault is None and forced_fault is not None:
            fault = forced_fault
        candidate = Phase.UNKNOWN
        belief = 0.0
        if fault is not None or probs is None:
            if self.mode != Mode.STARTING:  # before any evidence the belief stays the prior
                self._predict_blind()
            if fault is not None:
                event = Event.FAULT
                self._fault = fault
                self._good_samples = 0
            else:  # window (re)filling while starting or recovering
                event = Event.NO_WINDOW
        else:
            assert sample.evidence is not None  # probs checked: its evidence was computed
            self._update(sample.evidence)
            self._good_samples += 1
            decided_on = self._smoothed(lookahead) if lookahead else self.belief
            candidate, belief, top_belief = self._best_allowed(decided_on)
            # the recovery counts the good samples that arrived: the one decided and those
            # of its look-ahead (all good, or the decision would be a fault's)
            ahead = 0
            for e in lookahead:
                if e is not None:
                    ahead += 1
            event = self._classify(t, belief, top_belief, self._good_samples + ahead)
        if _finite(t):
            self._last_t = t

        next_mode = MODE_TRANSITIONS.get((self.mode, event))
        assert next_mode is not None, f"no transition for {self.mode} on {event}"
        if next_mode in _PHASE_MODES:
            if candidate != self.phase or next_mode == Mode.TRACKING:
                self._low_since = None
            if next_mode == Mode.HOLDING and self._low_since is None:
                self._low_since = t
            self.phase = candidate
            self.last_known_phase = candidate
            confidence = min(max(belief, 0.0), 1.0)
            reported_fault: FaultCode | None = (
                None if next_mode == Mode.TRACKING else FaultCode.LOW_CONFIDENCE
            )
        else:
            self.phase = Phase.UNKNOWN
            self._low_since = None
            confidence = 0.0
            reported_fault = (
                FaultCode.LOW_CONFIDENCE if next_mode == Mode.SEARCHING else self._fault
            )
        self.mode = next_mode
        # Sample to sample; the grammar across UNKNOWN is _best_allowed's.
        assert previous_phase is self.phase or cfg.allows(previous_phase, self.phase)
        return SupervisedPhase(
            t, self.phase, raw_phase, confidence, reported_fault, self.phase != previous_phase
        )

    def phase_belief(self) -> tuple[float, float, float]:
        """The decoder's current belief per known phase (travel, loading, unloading)."""
        b = self.belief
        return (b[0] + b[2], b[1], b[3])

    # -- helpers -------------------------------------------------------------

    def _predict(self) -> list[float]:
        """The belief per state one sample later, before any evidence: each chain's
        states move one on, its last one stays by its self-loop, its first one takes the
        exits of the chains' last states."""
        states = self._states
        out: list[float] = []
        for j, n in enumerate(self._chain):
            inflow = 0.0
            for i, a in self._inflow[j]:
                inflow += states[i] * a
            if n == 1:
                out.append(inflow)
                continue
            f = self._first[j]
            out.append(inflow)
            out.extend(states[f : f + n - 2])
            out.append(states[f + n - 2] + states[f + n - 1] * self._a[5 * j])
        return out

    def _evidence(self, probs: list[float]) -> tuple[float, float, float, float]:
        """A sample's scaled likelihood per hidden state: (p / prior) ** evidence_weight."""
        inv = self._inverse_prior
        floor = _PROBABILITY_FLOOR
        p0, p1, p2 = probs
        e_travel = (p0 if p0 > floor else floor) * inv[0]
        e_loading = (p1 if p1 > floor else floor) * inv[1]
        e_unloading = (p2 if p2 > floor else floor) * inv[2]
        w = self._weight
        if w != 1.0:
            e_travel, e_loading, e_unloading = e_travel**w, e_loading**w, e_unloading**w
        return (e_travel, e_loading, e_travel, e_unloading)

    def _update(self, evidence: tuple[float, float, float, float]) -> None:
        """One forward-filter step with the sample's evidence."""
        predicted = self._predict()
        if len(predicted) == 4:  # chains of one: unrolled, this runs every sample
            e0, e1, e2, e3 = evidence
            weighed = [
                predicted[0] * e0,
                predicted[1] * e1,
                predicted[2] * e2,
                predicted[3] * e3,
            ]
        else:
            weighed = []
            for j, n in enumerate(self._chain):
                e = evidence[j]
                f = self._first[j]
                weighed.extend([x * e for x in predicted[f : f + n]])
        self._normalise(weighed)
        self._blind_samples = 0

    def _predict_blind(self) -> None:
        """A sample without evidence: the belief moves through the table; long spans forget."""
        self._blind_samples += 1
        if self._blind_samples >= self._forget_after:
            self.belief = self.config.initial_belief()
            self.last_known_phase = Phase.UNKNOWN
            return
        self._normalise(self._predict())

    def _normalise(self, states: list[float]) -> None:
        """Scaled to a total of 1, so that the belief never under- or overflows."""
        total = _sum(states)
        if not (total > 0.0 and total < math.inf):  # cannot happen with the floor; be safe
            self.belief = self.config.initial_belief()
            return
        scale = 1.0 / total
        self._set_states([x * scale for x in states])

    def _smoothed(
        self, lookahead: tuple[tuple[float, float, float, float] | None, ...]
    ) -> tuple[float, ...]:
        """The filtered belief times the backward message of the samples after it
        (a sample without evidence only moves through the table), normalised, per hidden
        state. In a chain the message of a state is that of the next one (the way is
        sure); the last state's is the table's row."""
        chain, first, last = self._chain, self._first, self._last
        n_states = last[-1] + 1
        beta = [1.0] * n_states
        for e in reversed(lookahead):
            if e is not None:
                weighed: list[float] = []
                for j, n in enumerate(chain):
                    ej = e[j]
                    f = first[j]
                    weighed.extend([x * ej for x in beta[f : f + n]])
                beta = weighed
            moved: list[float] = []
            for i, n in enumerate(chain):
                f = first[i]
                moved.extend(beta[f + 1 : f + n])
                h = 0.0
                for a, k in self._exits[i]:
                    h += a * beta[k]
                moved.append(h)
            total = _sum(moved)  # > 0: the evidence has a floor
            beta = [x / total for x in moved]
        states = self._states
        c = [f * b for f, b in zip(states, beta, strict=True)]
        total = _sum(c)
        if not (total > 0.0 and math.isfinite(total)):
            return self.belief  # cannot happen with the floor; the filter alone is safe
        if n_states == len(chain):
            return tuple(x / total for x in c)
        return tuple(
            _sum([x / total for x in c[f : f + n]]) for f, n in zip(first, chain, strict=True)
        )

    def _best_allowed(self, belief: tuple[float, ...]) -> tuple[Phase, float, float]:
        """(the phase of highest `belief` the grammar allows after the last known phase,
        its belief, the highest belief of any phase)."""
        b0, b1, b2, b3 = belief
        by_phase = (b0 + b2, b1, b3)
        allowed = self._successors[self.last_known_phase]
        best = allowed[0]
        best_belief = by_phase[best]
        for phase in allowed[1:]:
            value = by_phase[phase]
            if value > best_belief:  # ties keep the current phase, then KNOWN_PHASES order
                best, best_belief = phase, value
        top = by_phase[0]
        if by_phase[1] > top:
            top = by_phase[1]
        if by_phase[2] > top:
            top = by_phase[2]
        return best, best_belief, top

    def _classify(self, t: float, belief: float, top_belief: float, good: int) -> Event:
        cfg = self.config
        if self.mode == Mode.RECOVERING and good < cfg.recovery_samples:
            return Event.PENDING
        if belief >= cfg.min_confidence:
            return Event.CONFIDENT
        if self.mode in _PHASE_MODES:
            low_since = self._low_since if self._low_since is not None else t
            if t - low_since >= cfg.hold_low_confidence_s:
                return Event.HOLD_EXPIRED
        # Confident in a phase the grammar does not allow yet: take the allowed way there.
        return Event.DETOUR if top_belief >= cfg.min_confidence else Event.UNSURE

    def _check_probabilities(self, probabilities: object) -> list[float] | None:
        """The three probabilities as Python floats, or None when missing or unusable."""
        if probabilities is None:
            return None
        if type(probabilities) is list and len(probabilities) == len(KNOWN_PHASES):
            values = probabilities  # the pipeline's rows (ndarray.tolist() once per batch)
            if not (
                type(values[0]) is float and type(values[1]) is float and type(values[2]) is float
            ):
                return None
        else:
            try:
                probs = np.asarray(probabilities, dtype=np.float64).reshape(-1)
            except (TypeError, ValueError):
                return None
            if probs.shape != (len(KNOWN_PHASES),):
                return None
            # Three Python floats: far cheaper to check than numpy reductions, once per sample.
            values = probs.tolist()
        tol = self.config.probability_sum_tolerance
        for v in values:
            if not (math.isfinite(v) and -tol <= v <= 1.0 + tol):
                return None
        if abs(values[0] + values[1] + values[2] - 1.0) > tol:
            return None
        return values

    def _fault_of(
        self,
        t: float,
        given: bool,
        model_ok: bool,
        inputs_valid: bool,
        input_fault: FaultCode,
    ) -> FaultCode | None:
        """The sample's own fault; `given`: probabilities were passed at all."""
        if not _finite(t) or (self._last_t is not None and t < self._last_t):
            return FaultCode.INPUT_INVALID  # a clock that jumps back: windows are suspect
        if not inputs_valid:
            return input_fault if input_fault in INPUT_FAULTS else FaultCode.INPUT_INVALID
        if model_ok:
            return None
        if not given and self.mode in (Mode.STARTING, Mode.RECOVERING):
            return None  # the window is still (re)filling: not a new fault, not a good sample
        return FaultCode.MODEL_FAULT


def _sum(values: Sequence[float]) -> float:
    """Left to right from 0.0, as the kernel adds (sum() may compensate, and then differ)."""
    total = 0.0
    for x in values:
        total += x
    return total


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
