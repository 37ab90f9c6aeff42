"""The phase supervisor as a kernel over arrays of samples, its state explicit.

`core.supervisor.PhaseSupervisor` is the specification: this module restates its
`step` rules (fault of a sample, fixed-lag smoothing, the Y-cycle grammar, the mode
table) as one function over a run of samples, written in the subset of Python that
numba compiles (numbers and numpy arrays only, no objects), so that replay can decide
a whole batch in one call. Interpreted it gives the same answers, bit for bit
(`tests/test_supervisor_kernel.py` holds it to the specification under Hypothesis;
the golden logs hold the pipeline).

Encodings: phases are `Phase` values (UNKNOWN 3), faults `FaultCode` values with 0 for
none, modes and events the indices of `MODES` and `EVENTS`; the belief is one value per
state of the minimum-duration chains, the chains end to end (`I_CHAIN`, `I_FIRST`,
`I_LAST`), added left to right from 0.0 as the specification adds them. `SupervisorKernel` packs a
`SupervisorConfig` into the kernel's tables once and carries the state between calls.

Pure: no I/O, no clock (time is the `t` array). Compiling it is the caller's business
(`replay/jit.py`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Final

import numpy as np

from can_gateway.core.contracts import FaultCode
from can_gateway.core.signals import SAMPLE_PERIOD_S, Phase
from can_gateway.core.supervisor import (
    _PROBABILITY_FLOOR,
    INPUT_FAULTS,
    KNOWN_PHASES,
    MODE_TRANSITIONS,
    Event,
    Mode,
    SupervisedPhase,
    SupervisorConfig,
)

MODES: Final = tuple(Mode)
EVENTS: Final = tuple(Event)
_M = {mode: i for i, mode in enumerate(MODES)}
_E = {event: i for i, event in enumerate(EVENTS)}

# Mode and event indices as the kernel's constants (numba reads module globals as such).
STARTING: Final = _M[Mode.STARTING]
TRACKING: Final = _M[Mode.TRACKING]
HOLDING: Final = _M[Mode.HOLDING]
RECOVERING: Final = _M[Mode.RECOVERING]
SEARCHING: Final = _M[Mode.SEARCHING]
FAULT: Final = _E[Event.FAULT]
NO_WINDOW: Final = _E[Event.NO_WINDOW]
PENDING: Final = _E[Event.PENDING]
CONFIDENT: Final = _E[Event.CONFIDENT]
UNSURE: Final = _E[Event.UNSURE]
DETOUR: Final = _E[Event.DETOUR]
HOLD_EXPIRED: Final = _E[Event.HOLD_EXPIRED]

UNKNOWN: Final = int(Phase.UNKNOWN)
NO_FAULT: Final = 0
INPUT_INVALID: Final = int(FaultCode.INPUT_INVALID)
MODEL_FAULT: Final = int(FaultCode.MODEL_FAULT)
LOW_CONFIDENCE: Final = int(FaultCode.LOW_CONFIDENCE)
STARTING_FAULT: Final = int(FaultCode.STARTING)
FLOOR: Final = _PROBABILITY_FLOOR
INFINITY: Final = math.inf

# state_i slots
S_MODE, S_PHASE, S_LAST_KNOWN, S_GOOD, S_BLIND, S_FAULT = 0, 1, 2, 3, 4, 5
S_HAS_LAST_T, S_HAS_LOW_SINCE, S_HAS_LAST_ARRIVAL, S_HEAD, S_COUNT = 6, 7, 8, 9, 10
N_STATE_I: Final = 11
# state_f slots (the belief is 0..3)
S_LAST_T, S_LOW_SINCE, S_LAST_ARRIVAL = 4, 5, 6
N_STATE_F: Final = 7
# pend_i slots (one row per sample waiting for its lag)
P_GIVEN, P_HAS_PROBS, P_VALID, P_INPUT_FAULT, P_FAULT = 0, 1, 2, 3, 4
N_PEND_I: Final = 5
# params_f slots: the transition matrix row-major 0..15, then
F_INV_PRIOR, F_WEIGHT, F_MIN_CONF, F_HOLD_S, F_TOLERANCE = 16, 19, 20, 21, 22
N_PARAMS_F: Final = 23
# params_i slots; then per hidden state its chain's length, first and last state (the
# states of a minimum duration, core/supervisor.py), 4 slots each
I_LAG, I_FORGET_AFTER, I_RECOVERY = 0, 1, 2
I_CHAIN, I_FIRST, I_LAST = 3, 7, 11
N_PARAMS_I: Final = 15


def supervise(
    params_f: np.ndarray,
    params_i: np.ndarray,
    transitions: np.ndarray,
    successors: np.ndarray,
    n_successors: np.ndarray,
    is_input_fault: np.ndarray,
    initial: np.ndarray,
    state_i: np.ndarray,
    state_f: np.ndarray,
    states: np.ndarray,
    work: np.ndarray,
    pend_t: np.ndarray,
    pend_i: np.ndarray,
    pend_probs: np.ndarray,
    pend_evidence: np.ndarray,
    t_in: np.ndarray,
    given_in: np.ndarray,
    probs_in: np.ndarray,
    valid_in: np.ndarray,
    input_fault_in: np.ndarray,
    out_t: np.ndarray,
    out_phase: np.ndarray,
    out_raw: np.ndarray,
    out_confidence: np.ndarray,
    out_fault: np.ndarray,
    out_changed: np.ndarray,
    out_placeholder: np.ndarray,
) -> None:
    """PhaseSupervisor.step for each sample i of the inputs in turn; decision i in the
    outputs. A placeholder (the first `lag` samples) has out_t = the sample's own t: the
    caller computes its lagged time as the specification rounds it. `states`: the belief
    per state of the chains (b0..b3 in state_f are its sums per hidden state); `work`:
    three rows of as many, scratch."""
    a = params_f
    lag = params_i[I_LAG]
    forget_after = params_i[I_FORGET_AFTER]
    recovery = params_i[I_RECOVERY]
    weight = params_f[F_WEIGHT]
    min_conf = params_f[F_MIN_CONF]
    hold_s = params_f[F_HOLD_S]
    tol = params_f[F_TOLERANCE]
    inv0 = params_f[F_INV_PRIOR]
    inv1 = params_f[F_INV_PRIOR + 1]
    inv2 = params_f[F_INV_PRIOR + 2]
    n_states = states.shape[0]
    predicted = work[0]
    beta = work[1]
    moved = work[2]

    mode = state_i[S_MODE]
    phase = state_i[S_PHASE]
    last_known = state_i[S_LAST_KNOWN]
    good = state_i[S_GOOD]
    blind = state_i[S_BLIND]
    cur_fault = state_i[S_FAULT]
    has_last_t = state_i[S_HAS_LAST_T] != 0
    has_low_since = state_i[S_HAS_LOW_SINCE] != 0
    has_last_arrival = state_i[S_HAS_LAST_ARRIVAL] != 0
    head = state_i[S_HEAD]
    count = state_i[S_COUNT]
    b0 = state_f[0]
    b1 = state_f[1]
    b2 = state_f[2]
    b3 = state_f[3]
    last_t = state_f[S_LAST_T]
    low_since = state_f[S_LOW_SINCE]
    last_arrival = state_f[S_LAST_ARRIVAL]

    n = t_in.shape[0]
    for i in range(n):
        # ---- arrival: the sample's model output checked once, its fault, its evidence
        t = t_in[i]
        given = given_in[i] != 0
        valid = valid_in[i] != 0
        input_fault = input_fault_in[i]
        p0 = probs_in[i, 0]
        p1 = probs_in[i, 1]
        p2 = probs_in[i, 2]
        has_probs = (
            given
            and math.isfinite(p0)
            and -tol <= p0 <= 1.0 + tol
            and math.isfinite(p1)
            and -tol <= p1 <= 1.0 + tol
            and math.isfinite(p2)
            and -tol <= p2 <= 1.0 + tol
            and not abs(p0 + p1 + p2 - 1.0) > tol
        )
        t_finite = math.isfinite(t)
        a_fault = NO_FAULT
        if not t_finite or (has_last_arrival and t < last_arrival):
            a_fault = INPUT_INVALID
        elif not valid:
            a_fault = input_fault if is_input_fault[input_fault] else INPUT_INVALID
        elif given and not has_probs:
            a_fault = MODEL_FAULT
        if t_finite:
            last_arrival = t
            has_last_arrival = True
        e0 = e1 = e2 = e3 = 0.0
        if has_probs:
            e_travel = (p0 if p0 > FLOOR else FLOOR) * inv0
            e_loading = (p1 if p1 > FLOOR else FLOOR) * inv1
            e_unloading = (p2 if p2 > FLOOR else FLOOR) * inv2
            if weight != 1.0:
                e_travel = e_travel**weight
                e_loading = e_loading**weight
                e_unloading = e_unloading**weight
            e0, e1, e2, e3 = e_travel, e_loading, e_travel, e_unloading

        # ---- with a lag the sample waits; the oldest waiting one is decided
        use_lookahead = False
        forced = NO_FAULT
        # without a lag the sample is decided at once; with one, the oldest waiting
        d_t = t
        d_given = given
        d_has_probs = has_probs
        d_valid = valid
        d_input_fault = input_fault
        d_p0, d_p1, d_p2 = p0, p1, p2
        d_e0, d_e1, d_e2, d_e3 = e0, e1, e2, e3
        if lag > 0:
            full = count == lag
            if full:  # the oldest (at head) is decided; the new sample takes its slot
                d_t = pend_t[head]
                d_given = pend_i[head, P_GIVEN] != 0
                d_has_probs = pend_i[head, P_HAS_PROBS] != 0
                d_valid = pend_i[head, P_VALID] != 0
                d_input_fault = pend_i[head, P_INPUT_FAULT]
                d_p0 = pend_probs[head, 0]
                d_p1 = pend_probs[head, 1]
                d_p2 = pend_probs[head, 2]
                d_e0 = pend_evidence[head, 0]
                d_e1 = pend_evidence[head, 1]
                d_e2 = pend_evidence[head, 2]
                d_e3 = pend_evidence[head, 3]
            slot = head if full else (head + count) % lag
            pend_t[slot] = t
            pend_i[slot, P_GIVEN] = 1 if given else 0
            pend_i[slot, P_HAS_PROBS] = 1 if has_probs else 0
            pend_i[slot, P_VALID] = 1 if valid else 0
            pend_i[slot, P_INPUT_FAULT] = input_fault
            pend_i[slot, P_FAULT] = a_fault
            pend_probs[slot, 0] = p0
            pend_probs[slot, 1] = p1
            pend_probs[slot, 2] = p2
            pend_evidence[slot, 0] = e0
            pend_evidence[slot, 1] = e1
            pend_evidence[slot, 2] = e2
            pend_evidence[slot, 3] = e3
            if not full:  # fewer than lag samples yet: an UNKNOWN placeholder
                count += 1
                out_t[i] = t
                out_phase[i] = UNKNOWN
                out_raw[i] = UNKNOWN
                out_confidence[i] = 0.0
                out_fault[i] = a_fault if a_fault != NO_FAULT else cur_fault
                out_changed[i] = False
                out_placeholder[i] = True
                continue
            head = (head + 1) % lag
            # the samples after it, oldest first: the first fault among them acts at once
            for k in range(lag):
                f = pend_i[(head + k) % lag, P_FAULT]
                if f != NO_FAULT:
                    forced = f
                    break
            use_lookahead = forced == NO_FAULT

        # ---- decide the sample d
        previous_phase = phase
        if d_has_probs:  # first maximum, as the specification's probs.index(max(probs))
            raw = 0
            top_p = d_p0
            if d_p1 > top_p:
                raw, top_p = 1, d_p1
            if d_p2 > top_p:
                raw = 2
        else:
            raw = UNKNOWN
        d_finite = math.isfinite(d_t)
        fault = NO_FAULT
        if not d_finite or (has_last_t and d_t < last_t):
            fault = INPUT_INVALID
        elif not d_valid:
            fault = d_input_fault if is_input_fault[d_input_fault] else INPUT_INVALID
        elif not d_has_probs:  # none while the window (re)fills, starting or recovering
            refilling = not d_given and (mode == STARTING or mode == RECOVERING)
            if not refilling:
                fault = MODEL_FAULT
        if fault == NO_FAULT and forced != NO_FAULT:
            fault = forced
        candidate = UNKNOWN
        belief = 0.0
        if fault != NO_FAULT or not d_has_probs:
            if mode != STARTING:  # predict blind
                blind += 1
                reset_belief = blind >= forget_after
                if reset_belief:
                    last_known = UNKNOWN
                else:
                    for j in range(4):
                        length = params_i[I_CHAIN + j]
                        f = params_i[I_FIRST + j]
                        inflow = 0.0
                        for u in range(4):
                            aij = a[4 * u + j]
                            if aij != 0.0 and (u != j or length == 1):
                                inflow += states[params_i[I_LAST + u]] * aij
                        predicted[f] = inflow
                        if length > 1:
                            for k in range(f + 1, f + length - 1):
                                predicted[k] = states[k - 1]
                            predicted[f + length - 1] = (
                                states[f + length - 2] + states[f + length - 1] * a[5 * j]
                            )
                    total = 0.0
                    for k in range(n_states):
                        total += predicted[k]
                    reset_belief = not (total > 0.0 and total < INFINITY)
                    if not reset_belief:
                        scale = 1.0 / total
                        for k in range(n_states):
                            states[k] = predicted[k] * scale
                        b0 = b1 = b2 = b3 = 0.0
                        for k in range(params_i[I_FIRST], params_i[I_FIRST] + params_i[I_CHAIN]):
                            b0 += states[k]
                        for k in range(
                            params_i[I_FIRST + 1], params_i[I_FIRST + 1] + params_i[I_CHAIN + 1]
                        ):
                            b1 += states[k]
                        for k in range(
                            params_i[I_FIRST + 2], params_i[I_FIRST + 2] + params_i[I_CHAIN + 2]
                        ):
                            b2 += states[k]
                        for k in range(
                            params_i[I_FIRST + 3], params_i[I_FIRST + 3] + params_i[I_CHAIN + 3]
                        ):
                            b3 += states[k]
                if reset_belief:
                    b0, b1, b2, b3 = initial[0], initial[1], initial[2], initial[3]
                    for k in range(n_states):
                        states[k] = 0.0
                    states[params_i[I_LAST]] = b0
                    states[params_i[I_LAST + 1]] = b1
                    states[params_i[I_LAST + 2]] = b2
                    states[params_i[I_LAST + 3]] = b3
            if fault != NO_FAULT:
                event = FAULT
                cur_fault = fault
                good = 0
            else:
                event = NO_WINDOW
        else:
            # forward-filter update with the sample's evidence
            for j in range(4):
                length = params_i[I_CHAIN + j]
                f = params_i[I_FIRST + j]
                inflow = 0.0
                for u in range(4):
                    aij = a[4 * u + j]
                    if aij != 0.0 and (u != j or length == 1):
                        inflow += states[params_i[I_LAST + u]] * aij
                predicted[f] = inflow
                if length > 1:
                    for k in range(f + 1, f + length - 1):
                        predicted[k] = states[k - 1]
                    predicted[f + length - 1] = (
                        states[f + length - 2] + states[f + length - 1] * a[5 * j]
                    )
            total = 0.0
            for j in range(4):
                ej = d_e0 if j == 0 else (d_e1 if j == 1 else (d_e2 if j == 2 else d_e3))
                f = params_i[I_FIRST + j]
                for k in range(f, f + params_i[I_CHAIN + j]):
                    predicted[k] = predicted[k] * ej
            for k in range(n_states):
                total += predicted[k]
            if total > 0.0 and total < INFINITY:
                scale = 1.0 / total
                for k in range(n_states):
                    states[k] = predicted[k] * scale
                b0 = b1 = b2 = b3 = 0.0
                for k in range(params_i[I_FIRST], params_i[I_FIRST] + params_i[I_CHAIN]):
                    b0 += states[k]
                for k in range(
                    params_i[I_FIRST + 1], params_i[I_FIRST + 1] + params_i[I_CHAIN + 1]
                ):
                    b1 += states[k]
                for k in range(
                    params_i[I_FIRST + 2], params_i[I_FIRST + 2] + params_i[I_CHAIN + 2]
                ):
                    b2 += states[k]
                for k in range(
                    params_i[I_FIRST + 3], params_i[I_FIRST + 3] + params_i[I_CHAIN + 3]
                ):
                    b3 += states[k]
            else:
                b0, b1, b2, b3 = initial[0], initial[1], initial[2], initial[3]
                for k in range(n_states):
                    states[k] = 0.0
                states[params_i[I_LAST]] = b0
                states[params_i[I_LAST + 1]] = b1
                states[params_i[I_LAST + 2]] = b2
                states[params_i[I_LAST + 3]] = b3
            blind = 0
            good += 1
            s0, s1, s2, s3 = b0, b1, b2, b3
            if use_lookahead:  # the filtered belief times the backward message
                for k in range(n_states):
                    beta[k] = 1.0
                for q in range(lag - 1, -1, -1):
                    r = (head + q) % lag
                    if pend_i[r, P_HAS_PROBS] != 0:  # its evidence
                        for j in range(4):
                            ej = pend_evidence[r, j]
                            f = params_i[I_FIRST + j]
                            for k in range(f, f + params_i[I_CHAIN + j]):
                                beta[k] = beta[k] * ej
                    # in a chain the message of the next state; the last: the table's row
                    for u in range(4):
                        f = params_i[I_FIRST + u]
                        last = params_i[I_LAST + u]
                        for k in range(f, last):
                            moved[k] = beta[k + 1]
                        h = 0.0
                        for j in range(4):
                            aij = a[4 * u + j]
                            if aij != 0.0:
                                h += aij * beta[last if u == j else params_i[I_FIRST + j]]
                        moved[last] = h
                    total = 0.0
                    for k in range(n_states):
                        total += moved[k]
                    for k in range(n_states):
                        beta[k] = moved[k] / total
                total = 0.0
                for k in range(n_states):
                    predicted[k] = states[k] * beta[k]
                    total += predicted[k]
                if total > 0.0 and math.isfinite(total):
                    s0 = s1 = s2 = s3 = 0.0
                    f = params_i[I_FIRST]
                    for k in range(f, f + params_i[I_CHAIN]):
                        s0 += predicted[k] / total
                    f = params_i[I_FIRST + 1]
                    for k in range(f, f + params_i[I_CHAIN + 1]):
                        s1 += predicted[k] / total
                    f = params_i[I_FIRST + 2]
                    for k in range(f, f + params_i[I_CHAIN + 2]):
                        s2 += predicted[k] / total
                    f = params_i[I_FIRST + 3]
                    for k in range(f, f + params_i[I_CHAIN + 3]):
                        s3 += predicted[k] / total
            # the best phase the grammar allows after the last known one
            by0 = s0 + s2
            by1 = s1
            by2 = s3
            best = successors[last_known, 0]
            best_belief = by0 if best == 0 else (by1 if best == 1 else by2)
            for k in range(1, n_successors[last_known]):
                p = successors[last_known, k]
                value = by0 if p == 0 else (by1 if p == 1 else by2)
                if value > best_belief:
                    best, best_belief = p, value
            top = by0
            if by1 > top:
                top = by1
            if by2 > top:
                top = by2
            candidate = best
            belief = best_belief
            # classify
            # the recovery counts the good samples that arrived: this one and its look-ahead
            arrived = good
            if use_lookahead:
                for q in range(lag):
                    if pend_i[q, P_HAS_PROBS] != 0:
                        arrived += 1
            if mode == RECOVERING and arrived < recovery:
                event = PENDING
            elif belief >= min_conf:
                event = CONFIDENT
            else:
                expired = False
                if mode == TRACKING or mode == HOLDING:
                    since = low_since if has_low_since else d_t
                    expired = d_t - since >= hold_s
                if expired:
                    event = HOLD_EXPIRED
                elif top >= min_conf:
                    event = DETOUR
                else:
                    event = UNSURE
        if d_finite:
            last_t = d_t
            has_last_t = True

        next_mode = transitions[mode, event]
        if next_mode == TRACKING or next_mode == HOLDING:
            if candidate != phase or next_mode == TRACKING:
                has_low_since = False
            if next_mode == HOLDING and not has_low_since:
                low_since = d_t
                has_low_since = True
            phase = candidate
            last_known = candidate
            confidence = min(max(belief, 0.0), 1.0)
            reported = NO_FAULT if next_mode == TRACKING else LOW_CONFIDENCE
        else:
            phase = UNKNOWN
            has_low_since = False
            confidence = 0.0
            reported = LOW_CONFIDENCE if next_mode == SEARCHING else cur_fault
        mode = next_mode
        out_t[i] = d_t
        out_phase[i] = phase
        out_raw[i] = raw
        out_confidence[i] = confidence
        out_fault[i] = reported
        out_changed[i] = phase != previous_phase
        out_placeholder[i] = False

    state_i[S_MODE] = mode
    state_i[S_PHASE] = phase
    state_i[S_LAST_KNOWN] = last_known
    state_i[S_GOOD] = good
    state_i[S_BLIND] = blind
    state_i[S_FAULT] = cur_fault
    state_i[S_HAS_LAST_T] = 1 if has_last_t else 0
    state_i[S_HAS_LOW_SINCE] = 1 if has_low_since else 0
    state_i[S_HAS_LAST_ARRIVAL] = 1 if has_last_arrival else 0
    state_i[S_HEAD] = head
    state_i[S_COUNT] = count
    state_f[0] = b0
    state_f[1] = b1
    state_f[2] = b2
    state_f[3] = b3
    state_f[S_LAST_T] = last_t
    state_f[S_LOW_SINCE] = low_since
    state_f[S_LAST_ARRIVAL] = last_arrival


SuperviseKernel = Callable[..., None]

_PHASES: Final = tuple(Phase)
_FAULTS: Final = {int(code): code for code in FaultCode}


class SupervisorKernel:
    """A PhaseSupervisor's step over runs of samples: the configuration packed into the
    kernel's tables once, the state carried from call to call. `kernel` is `supervise`
    itself or its compiled form (replay/jit.py)."""

    def __init__(
        self, config: SupervisorConfig | None = None, kernel: SuperviseKernel = supervise
    ) -> None:
        cfg = config if config is not None else SupervisorConfig()
        self.config = cfg
        self.kernel = kernel
        self.lag = cfg.lag_samples
        params_f = np.zeros(N_PARAMS_F)
        params_f[:16] = [v for row in cfg.transition_matrix() for v in row]
        params_f[F_INV_PRIOR : F_INV_PRIOR + 3] = [1.0 / p for p in cfg.class_prior]
        params_f[F_WEIGHT] = cfg.evidence_weight
        params_f[F_MIN_CONF] = cfg.min_confidence
        params_f[F_HOLD_S] = cfg.hold_low_confidence_s
        params_f[F_TOLERANCE] = cfg.probability_sum_tolerance
        self._params_f = params_f
        chain = cfg.duration_samples()
        first = [sum(chain[:i]) for i in range(len(chain))]
        last = [f + n - 1 for f, n in zip(first, chain, strict=True)]
        self._params_i = np.array(
            [
                cfg.lag_samples,
                cfg.forget_after_samples,
                cfg.recovery_samples,
                *chain,
                *first,
                *last,
            ],
            dtype=np.int64,
        )
        self._last = last
        self._work = np.zeros((3, sum(chain)))
        transitions = np.full((len(MODES), len(EVENTS)), -1, dtype=np.int64)
        for (mode, event), next_mode in MODE_TRANSITIONS.items():
            transitions[_M[mode], _E[event]] = _M[next_mode]
        self._transitions = transitions
        # Known phases allowed after each phase (UNKNOWN last), itself first, as the spec's.
        successors = np.zeros((len(_PHASES), len(KNOWN_PHASES)), dtype=np.int64)
        n_successors = np.zeros(len(_PHASES), dtype=np.int64)
        for phase in _PHASES:
            allowed: tuple[Phase, ...]
            if phase == Phase.UNKNOWN:
                allowed = KNOWN_PHASES
            else:
                allowed = (
                    phase,
                    *(p for p in KNOWN_PHASES if p != phase and cfg.allows(phase, p)),
                )
            successors[phase, : len(allowed)] = [int(p) for p in allowed]
            n_successors[phase] = len(allowed)
        self._successors = successors
        self._n_successors = n_successors
        is_input_fault = np.zeros(max(_FAULTS) + 1, dtype=np.bool_)
        for code in INPUT_FAULTS:
            is_input_fault[int(code)] = True
        self._is_input_fault = is_input_fault
        self._initial = np.array(cfg.initial_belief())
        slots = max(1, self.lag)
        self._pend_t = np.zeros(slots)
        self._pend_i = np.zeros((slots, N_PEND_I), dtype=np.int64)
        self._pend_probs = np.zeros((slots, 3))
        self._pend_evidence = np.zeros((slots, 4))
        self.reset()

    def reset(self) -> None:
        """As PhaseSupervisor.reset: STARTING, the prior, nothing waiting."""
        self._state_i = np.zeros(N_STATE_I, dtype=np.int64)
        self._state_i[S_MODE] = STARTING
        self._state_i[S_PHASE] = UNKNOWN
        self._state_i[S_LAST_KNOWN] = UNKNOWN
        self._state_i[S_FAULT] = STARTING_FAULT
        self._state_f = np.zeros(N_STATE_F)
        self._state_f[:4] = self._initial
        self._states = np.zeros(self._work.shape[1])  # each hidden state's in its last
        self._states[self._last] = self._initial

    def run(
        self,
        t: np.ndarray,
        given: np.ndarray,
        probabilities: np.ndarray,
        inputs_valid: np.ndarray,
        input_fault: np.ndarray,
    ) -> list[SupervisedPhase]:
        """Step each sample in turn (t float64 [n], given and inputs_valid bool [n],
        probabilities float64 [n, 3] (rows where not given are ignored), input_fault
        int64 [n] FaultCode values); the decisions, as PhaseSupervisor.step gives them."""
        n = len(t)
        out_t = np.empty(n)
        out_phase = np.empty(n, dtype=np.int64)
        out_raw = np.empty(n, dtype=np.int64)
        out_confidence = np.empty(n)
        out_fault = np.empty(n, dtype=np.int64)
        out_changed = np.empty(n, dtype=np.bool_)
        out_placeholder = np.empty(n, dtype=np.bool_)
        self.kernel(
            self._params_f,
            self._params_i,
            self._transitions,
            self._successors,
            self._n_successors,
            self._is_input_fault,
            self._initial,
            self._state_i,
            self._state_f,
            self._states,
            self._work,
            self._pend_t,
            self._pend_i,
            self._pend_probs,
            self._pend_evidence,
            t,
            given,
            probabilities,
            inputs_valid,
            input_fault,
            out_t,
            out_phase,
            out_raw,
            out_confidence,
            out_fault,
            out_changed,
            out_placeholder,
        )
        lag_s = self.lag * SAMPLE_PERIOD_S
        phases, faults = _PHASES, _FAULTS
        out = []
        for ti, phase, raw, confidence, fault, changed, placeholder in zip(
            out_t.tolist(),
            out_phase.tolist(),
            out_raw.tolist(),
            out_confidence.tolist(),
            out_fault.tolist(),
            out_changed.tolist(),
            out_placeholder.tolist(),
            strict=True,
        ):
            if placeholder and math.isfinite(ti):
                ti = round(ti - lag_s, 6)
            out.append(
                SupervisedPhase(
                    ti,
                    phases[phase],
                    phases[raw],
                    confidence,
                    faults[fault] if fault else None,
                    changed,
                )
            )
        return out
