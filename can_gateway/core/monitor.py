"""Input monitor: which received values may the gateway act on, at a given time.

What belongs here: per received message an E2E receiver state machine in the
AUTOSAR style (counter sequence and CRC results over a sliding window), a
timeout from the last valid frame, plausibility of decoded values (range,
finite, rate of change, "not available"), timestamp sanity, and counters of
everything that was received. What does not: decoding bytes (the codec does
that and hands over its `Decoded | Rejected`), the clock (time is an argument),
logging and I/O.

A message's signals are usable at time t when all of these hold:
  - its E2E state is VALID,
  - its latest frame was OK or OK_SOME_LOST and plausible,
  - its latest valid frame is no older than the timeout,
  - no bad frame of it arrived since the previous sample.
A sample is valid only when every required message is usable and it is at
least the `recovery_samples`-th clean sample in a row (so after any fault,
recovery takes that many consecutive good samples); otherwise it carries no
values at all, so nothing downstream can compute from invalid data by mistake.

Timestamps: a frame older than the newest one (by up to `backwards_reset_s`)
is rejected and changes nothing; a bigger step back, or a step forward of more
than `forward_jump_s`, means the clock jumped: every message goes back to INIT.
A sample asked for a time before a message's latest frame is not valid.

Bus error frames are only counted here; what they do to the command is the
pipeline's business (it sees their error class).

Every frame handed to `on_frame` gets exactly one verdict reason, and
`counters()["frames"]` equals the sum of the `verdict.*` counters.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from numbers import Integral
from typing import Any, Final, NamedTuple

from can_gateway.core.contracts import Decoded, FaultCode, Rejected
from can_gateway.core.e2e import COUNTER_MODULO, counter_delta
from can_gateway.core.plausibility import (
    MessageSpec,
    SignalCheck,
    check_values,
    rate_interval,
    signal_checks,
)


class E2EState(Enum):
    """Receiver state of one message (AUTOSAR E2E state machine)."""

    NO_DATA = "no_data"
    INIT = "init"
    VALID = "valid"
    INVALID = "invalid"


class CheckStatus(Enum):
    """Result of the E2E check of one frame (AUTOSAR profile status)."""

    OK = "ok"
    OK_SOME_LOST = "ok_some_lost"  # counter jumped by 2..max_delta: frames lost, this one is fine
    REPEATED = "repeated"  # same counter as the previous frame: stale copy
    WRONG_SEQUENCE = "wrong_sequence"  # counter jumped by more than max_delta
    ERROR = "error"  # bad CRC, wrong length, undecodable


GOOD_CHECKS: Final = frozenset({CheckStatus.OK, CheckStatus.OK_SOME_LOST})


class _WindowEvent(Enum):
    """What the sliding window of check results says, the input of the transition table."""

    DATA = "data"  # first intact frame of a message
    ENOUGH_OK = "enough_ok"  # >= min_ok_cycles good and <= max_error_cycles bad in the window
    TOO_MANY_ERRORS = "too_many_errors"  # > max_error_cycles bad in the window
    UNDECIDED = "undecided"
    RESET = "reset"  # far-forward time jump


_S = E2EState
_E = _WindowEvent
# (state, event) -> next state. A pair missing here means "stay".
TRANSITIONS: Final[Mapping[tuple[E2EState, _WindowEvent], E2EState]] = {
    (_S.NO_DATA, _E.DATA): _S.INIT,
    (_S.INIT, _E.ENOUGH_OK): _S.VALID,
    (_S.INIT, _E.TOO_MANY_ERRORS): _S.INVALID,
    (_S.VALID, _E.TOO_MANY_ERRORS): _S.INVALID,
    (_S.INVALID, _E.ENOUGH_OK): _S.VALID,
    (_S.INIT, _E.RESET): _S.INIT,
    (_S.VALID, _E.RESET): _S.INIT,
    (_S.INVALID, _E.RESET): _S.INIT,
}


def next_state(state: E2EState, event: _WindowEvent) -> E2EState:
    return TRANSITIONS.get((state, event), state)


# Codec reject reasons (can_gateway.codec.dbc.RejectReason values) by what they mean here.
E2E_ERROR_REASONS: Final = frozenset({"bad_crc", "wrong_length", "decode_error"})
IMPLAUSIBLE_REASONS: Final = frozenset({"out_of_range", "not_finite"})
# Frames that carry no data for the message they name: nothing to judge it by. Any reason not
# listed anywhere here (a newer codec's) makes the message unusable: unknown is not OK.
NO_DATA_REASONS: Final = frozenset(
    {"remote_frame", "source_address", "not_extended", "unknown_id", "error_frame"}
)


@dataclass(frozen=True, slots=True)
class MonitorConfig:
    timeout_cycles: int = 3  # 3 x 20 ms = 60 ms from the last valid frame
    timeout_s: float | None = None  # if set, the same timeout in seconds for every message
    max_delta_counter: int = 3  # counter steps 2..3 are OK_SOME_LOST, more is WRONG_SEQUENCE
    window_size: int = 8  # check results remembered per message
    min_ok_cycles: int = 3  # good checks in the window to go VALID from INIT or INVALID
    max_error_cycles: int = 2  # more bad checks than this in the window: INVALID
    recovery_samples: int = 3  # consecutive clean samples (the last one valid) after any fault
    forward_jump_s: float = 1.0  # a frame this far after the previous one resets to INIT
    backwards_tolerance_s: float = 0.0  # frames older than the newest by more are rejected...
    backwards_reset_s: float = 1.0  # ...unless older by more than this: the clock was set back

    def __post_init__(self) -> None:
        if self.timeout_s is not None and not (
            math.isfinite(self.timeout_s) and self.timeout_s > 0
        ):
            raise ValueError("timeout_s must be a positive number of seconds")
        if not 1 <= self.max_delta_counter < COUNTER_MODULO:
            raise ValueError(f"max_delta_counter must be 1..{COUNTER_MODULO - 1}")
        if self.timeout_cycles < 1 or self.window_size < 1 or self.recovery_samples < 1:
            raise ValueError("timeout_cycles, window_size and recovery_samples must be >= 1")
        if not 1 <= self.min_ok_cycles <= self.window_size:
            raise ValueError("min_ok_cycles must be 1..window_size")
        if self.max_error_cycles < 0:
            raise ValueError("max_error_cycles must be >= 0")
        if self.forward_jump_s <= 0 or not 0 <= self.backwards_tolerance_s < self.backwards_reset_s:
            raise ValueError(
                "forward_jump_s must be > 0 and 0 <= backwards_tolerance_s < backwards_reset_s"
            )


@dataclass(frozen=True, slots=True)
class FrameVerdict:
    """What happened to one frame. `reason` is the single counter it was booked under."""

    reason: str
    accepted: bool  # its values were taken
    message: str | None = None
    check: CheckStatus | None = None
    state: E2EState | None = None  # the message's E2E state after this frame
    detail: str = ""


class InputSample(NamedTuple):  # immutable and cheap to build, once per tick
    values: dict[str, float] | None  # None unless valid
    valid: bool
    fault: FaultCode | None
    stale: tuple[str, ...]  # messages without a valid frame within their timeout


class SteadyState(NamedTuple):
    """What the array reader's steady runs start from (InputMonitor.steady_state)."""

    last_counter: dict[str, int]  # per message
    last_valid_t: dict[str, float]
    timeout_s: dict[str, float]
    values: dict[str, float]  # the sample's values, as sample() would merge them
    last_frame_t: float
    clean_samples: int


class SteadyBooking(NamedTuple):
    """One message's frames booked by a steady run (InputMonitor.book_steady_run)."""

    message: str
    frames: int
    last_counter: int
    last_valid_t: float
    values: dict[str, float]  # its last frame's


@dataclass(frozen=True, slots=True)
class MessageStatus:
    """Read-only view of one message's receiver state, for logs, metrics and tests."""

    state: E2EState
    last_check: CheckStatus | None
    last_good: bool
    good_checks: int
    bad_checks: int
    last_valid_t: float | None


@dataclass(slots=True)
class _Receiver:
    """Mutable per-message state; only InputMonitor touches it."""

    spec: MessageSpec
    timeout_s: float  # with a nanosecond of slack against float rounding
    window: deque[bool]  # True: good check, False: bad check
    window_ok: int = 0  # good checks in the window
    state: E2EState = E2EState.NO_DATA
    last_counter: int | None = None
    last_check: CheckStatus | None = None
    last_good: bool = False  # latest frame passed E2E and plausibility
    bad_since_sample: bool = False
    last_valid_t: float | None = None
    values: dict[str, float] = field(default_factory=dict)
    good_checks: int = 0
    bad_checks: int = 0
    good_verdict: FrameVerdict | None = None  # last verdict of an accepted frame, reused
    checks: tuple[SignalCheck, ...] = field(init=False, default=())  # spec.signals, flattened

    def __post_init__(self) -> None:
        self.checks = signal_checks(self.spec)


class InputMonitor:
    """Validity of the received messages over time; feed frames, ask for samples."""

    def __init__(
        self, messages: Mapping[str, MessageSpec], config: MonitorConfig = MonitorConfig()
    ) -> None:
        if not messages:
            raise ValueError("InputMonitor needs at least one message spec")
        self.config = config
        self._receivers: dict[str, _Receiver] = {
            name: _Receiver(
                spec,
                (
                    spec.timeout_s
                    if spec.timeout_s is not None
                    else config.timeout_s
                    if config.timeout_s is not None
                    else config.timeout_cycles * spec.cycle_s
                )
                + 1e-9,
                deque(maxlen=config.window_size),
            )
            for name, spec in messages.items()
        }
        self._last_frame_t: float | None = None
        self._clean_samples = 0  # consecutive samples without fault
        self._last_fault = FaultCode.STARTING
        self._counters: dict[str, int] = {"frames": 0}

    # -- counting ---------------------------------------------------------

    def _count(self, key: str, n: int = 1) -> None:
        self._counters[key] = self._counters.get(key, 0) + n

    def _verdict(self, verdict: FrameVerdict) -> FrameVerdict:
        key = _VERDICT_KEYS.get(verdict.reason) or f"verdict.{verdict.reason}"
        counters = self._counters
        counters[key] = counters.get(key, 0) + 1
        if verdict.accepted:
            counters["accepted"] = counters.get("accepted", 0) + 1
        return verdict

    def counters(self) -> dict[str, int]:
        """`frames`, `accepted`, `verdict.<reason>` (one per frame), `event.<...>`, `message.<name>.<...>`."""
        out = dict(self._counters)
        for name, rx in self._receivers.items():
            out[f"message.{name}.good_checks"] = rx.good_checks
            out[f"message.{name}.bad_checks"] = rx.bad_checks
        return out

    def status(self, message: str) -> MessageStatus:
        rx = self._receivers[message]
        return MessageStatus(
            rx.state,
            rx.last_check,
            rx.last_good,
            rx.good_checks,
            rx.bad_checks,
            rx.last_valid_t,
        )

    # -- state changes ------------------------------------------------------

    def _set_state(self, name: str, rx: _Receiver, event: _WindowEvent) -> None:
        new = next_state(rx.state, event)
        if new is not rx.state:
            self._count(f"event.{name}.{new.value}")
            rx.state = new

    def _make_unusable(self, rx: _Receiver) -> None:
        rx.last_good = False
        rx.bad_since_sample = True

    def _record_check(self, name: str, rx: _Receiver, check: CheckStatus) -> None:
        good = check is CheckStatus.OK or check is CheckStatus.OK_SOME_LOST
        rx.last_check = check
        window = rx.window
        if good and rx.state is E2EState.VALID and len(window) == window.maxlen and window[0]:
            # The steady state: a good check replaces a good one, the counts and so the
            # state (VALID, reached with these counts) stay as they are.
            rx.good_checks += 1
            window.append(True)
            return
        if good:
            rx.good_checks += 1
        else:
            rx.bad_checks += 1
        if rx.state is E2EState.NO_DATA:
            # A corrupt frame says nothing about the sender; only an intact one starts it.
            if check is CheckStatus.ERROR:
                return
            self._set_state(name, rx, _WindowEvent.DATA)
        if len(window) == window.maxlen and window[0]:
            rx.window_ok -= 1  # the oldest result drops out
        window.append(good)
        rx.window_ok += good
        ok = rx.window_ok
        errors = len(window) - ok
        if errors > self.config.max_error_cycles:
            event = _WindowEvent.TOO_MANY_ERRORS
        elif ok >= self.config.min_ok_cycles:
            event = _WindowEvent.ENOUGH_OK
        else:
            event = _WindowEvent.UNDECIDED
        self._set_state(name, rx, event)

    def _is_stale(self, rx: _Receiver, t: float) -> bool:
        """No valid frame within the timeout before t (a frame stamped after t does not count)."""
        if rx.last_valid_t is None:
            return True
        age = t - rx.last_valid_t
        return age > rx.timeout_s or age < -self.config.backwards_tolerance_s - 1e-9

    def _expire(self, t: float) -> None:
        for name, rx in self._receivers.items():
            self._expire_one(name, rx, t)

    def _expire_one(self, name: str, rx: _Receiver, t: float) -> None:
        """A message whose last valid frame is older than the timeout starts over."""
        if rx.last_valid_t is not None and t - rx.last_valid_t > rx.timeout_s:
            if rx.last_good:
                self._count(f"event.{name}.timeout")
            self._make_unusable(rx)
            # The sender's counter moved on while we heard nothing: resynchronise.
            rx.last_counter = None
            rx.values.clear()
            rx.last_valid_t = None

    def reset(self) -> None:
        """Back to INIT for every message that has had data (after a clock jump, say)."""
        self._count("event.reset")
        for name, rx in self._receivers.items():
            self._make_unusable(rx)
            rx.window.clear()
            rx.window_ok = 0
            rx.last_counter = None
            rx.values.clear()
            rx.last_valid_t = None
            self._set_state(name, rx, _WindowEvent.RESET)
        self._clean_samples = 0

    # -- frames -------------------------------------------------------------

    def on_frame(self, t: float, message: str | None, result: Decoded | Rejected) -> FrameVerdict:
        """Book one received frame: `result` is the codec's Decoded or Rejected."""
        self._counters["frames"] += 1
        if not isinstance(t, (int, float)) or not math.isfinite(t):
            return self._verdict(FrameVerdict("bad_timestamp", False, message, detail=repr(t)))
        last = self._last_frame_t
        if last is not None and t < last - self.config.backwards_tolerance_s:
            if last - t <= self.config.backwards_reset_s:
                # A stray old frame: rejected without touching state, so it cannot rewind anything.
                return self._verdict(
                    FrameVerdict("time_backwards", False, message, detail=f"{t - last:+.6f} s")
                )
            # The clock was set back (a new log segment, a clock step): start over from INIT
            # rather than rejecting everything until the clock catches up.
            self._count("event.time_jump_backward")
            self.reset()
            last = None
        elif last is not None and t - last > self.config.forward_jump_s:
            self._count("event.time_jump_forward")
            self.reset()
        self._last_frame_t = t if last is None else max(t, last)

        if isinstance(result, Rejected):
            # booked by the reason's value (a reason this monitor does not know is judged as
            # not believable, below)
            name = message if message is not None else result.message
            reason = result.reason
            return self._on_rejected(
                t, name, reason.value if isinstance(reason, Enum) else str(reason)
            )
        if isinstance(result, Decoded):
            name = message if message is not None else result.message
            return self._on_decoded(t, name, result.counter, result.values)
        return self._on_decoded(t, message, None, None)  # not a codec result: malformed

    def _on_rejected(self, t: float, message: str | None, reason: str) -> FrameVerdict:
        if not isinstance(message, str) or (rx := self._receivers.get(message)) is None:
            return self._verdict(FrameVerdict(reason, False, message))
        self._expire_one(message, rx, t)
        if reason in E2E_ERROR_REASONS:
            self._record_check(message, rx, CheckStatus.ERROR)
            self._make_unusable(rx)
            return self._verdict(FrameVerdict(reason, False, message, CheckStatus.ERROR, rx.state))
        if reason in NO_DATA_REASONS:
            return self._verdict(FrameVerdict(reason, False, message, None, rx.state))
        # Intact on the wire but the value is not believable (or rejected for a reason this
        # monitor does not know): not usable, E2E window untouched.
        self._make_unusable(rx)
        return self._verdict(FrameVerdict(reason, False, message, None, rx.state))

    def _on_decoded(self, t: float, message: Any, counter: Any, values: Any) -> FrameVerdict:
        rx = self._receivers.get(message) if isinstance(message, str) else None
        if rx is None:
            return self._verdict(FrameVerdict("unmonitored_message", False, str(message)))
        last_valid_t = rx.last_valid_t
        if last_valid_t is not None and t - last_valid_t > rx.timeout_s:
            self._expire_one(message, rx, t)
        if type(counter) is not int:
            counter = int(counter) if isinstance(counter, Integral) else -1
        if not 0 <= counter < COUNTER_MODULO or (
            type(values) is not dict and not isinstance(values, Mapping)
        ):
            self._record_check(message, rx, CheckStatus.ERROR)
            self._make_unusable(rx)
            return self._verdict(
                FrameVerdict("malformed", False, message, CheckStatus.ERROR, rx.state)
            )

        check = self._check_counter(rx, counter)
        rx.last_counter = counter
        self._record_check(message, rx, check)
        if check is not CheckStatus.OK and check is not CheckStatus.OK_SOME_LOST:
            self._make_unusable(rx)
            return self._verdict(FrameVerdict(check.value, False, message, check, rx.state))

        accepted, problem, detail = self._plausible_values(rx, t, values)
        if accepted is None:
            self._make_unusable(rx)
            return self._verdict(FrameVerdict(problem, False, message, check, rx.state, detail))

        rx.values = accepted
        rx.last_valid_t = t
        rx.last_good = True
        verdict = rx.good_verdict
        if verdict is None or verdict.check is not check or verdict.state is not rx.state:
            # Verdicts are immutable: reuse one while the check result and state stay the same.
            verdict = rx.good_verdict = FrameVerdict(check.value, True, message, check, rx.state)
        return self._verdict(verdict)

    # -- the array reader's steady state ---------------------------------------

    @property
    def watched_messages(self) -> tuple[str, ...]:
        """The messages this monitor judges, in the order a sample merges their values."""
        return tuple(self._receivers)

    def message_spec(self, message: str) -> MessageSpec | None:
        """The limits a message is judged by (the array reader checks them on arrays)."""
        rx = self._receivers.get(message)
        return rx.spec if rx is not None else None

    def accept_steady(
        self,
        t: float,
        message: str,
        counter: int,
        values: dict[str, float],
        previous_valid_t: float,
    ) -> bool:
        """`on_frame` for an intact frame in the steady state, or False having changed nothing.

        The caller (replay/arrays.py) has decoded the frame and checked its values on
        arrays against `message_spec(message)`, rates against the frame accepted at
        `previous_valid_t`. Taken here only when on_frame would do exactly this: the
        message VALID with a full window of good checks, the counter one step on, no
        timeout, no time step back or far forward; anything else goes to on_frame.
        The damaged-log test of the two replay engines holds the two paths equal.
        """
        rx = self._receivers.get(message)
        if (
            rx is None
            or rx.state is not E2EState.VALID
            or rx.window_ok != self.config.window_size
            or rx.last_counter is None
            or counter != (rx.last_counter + 1) % COUNTER_MODULO
            or rx.last_valid_t != previous_valid_t
            or t - previous_valid_t > rx.timeout_s
        ):
            return False
        last = self._last_frame_t
        if last is None or t < last or t - last > self.config.forward_jump_s:
            return False
        counters = self._counters
        counters["frames"] += 1
        counters["verdict.ok"] = counters.get("verdict.ok", 0) + 1
        counters["accepted"] = counters.get("accepted", 0) + 1
        self._last_frame_t = t
        self._book_good(rx, 1, counter, t, values)
        rx.window.append(True)
        rx.last_good = True
        return True

    def steady_state(self) -> SteadyState | None:
        """The state a steady run starts from (replay/steady.py), or None unless every message
        is in the one accept_steady books and sample() takes: VALID with a full window of
        good checks, its last frame good and no bad one since the last sample."""
        last_frame_t = self._last_frame_t
        if last_frame_t is None:  # no frame yet (every message is then NO_DATA too)
            return None
        last_counter: dict[str, int] = {}
        last_valid_t: dict[str, float] = {}
        timeout_s: dict[str, float] = {}
        values: dict[str, float] = {}
        window = self.config.window_size
        for name, rx in self._receivers.items():
            if (
                rx.state is not E2EState.VALID
                or rx.window_ok != window
                or not rx.last_good
                or rx.bad_since_sample
                or rx.last_counter is None
                or rx.last_valid_t is None
            ):
                return None
            last_counter[name] = rx.last_counter
            last_valid_t[name] = rx.last_valid_t
            timeout_s[name] = rx.timeout_s
            values.update(rx.values)
        return SteadyState(
            last_counter, last_valid_t, timeout_s, values, last_frame_t, self._clean_samples
        )

    def book_steady_run(
        self, booked: Sequence[SteadyBooking], last_frame_t: float, samples: int
    ) -> None:
        """What a steady run did, booked as accept_steady and sample() would have: the
        frames of each message (accepted, their checks good), then `samples` valid samples."""
        counters = self._counters
        frames = 0
        for b in booked:
            rx = self._receivers[b.message]
            self._book_good(rx, b.frames, b.last_counter, b.last_valid_t, b.values)
            frames += b.frames  # the window stays full of good checks
        # a steady state has had good frames, so these keys exist; and no message was bad
        # since the last sample, so there is nothing for a sample to clear
        counters["frames"] += frames
        counters["verdict.ok"] += frames
        counters["accepted"] += frames
        if samples:
            self._count("sample.valid", samples)
            self._clean_samples += samples
        self._last_frame_t = last_frame_t

    @staticmethod
    def _book_good(
        rx: _Receiver, frames: int, counter: int, t: float, values: dict[str, float]
    ) -> None:
        """`frames` good frames of one message in the steady state, the last with `counter`,
        stamp `t` and `values` (accept_steady books one, book_steady_run a run's)."""
        rx.last_counter = counter
        rx.last_check = CheckStatus.OK
        rx.good_checks += frames
        rx.values = values
        rx.last_valid_t = t

    def _check_counter(self, rx: _Receiver, counter: int) -> CheckStatus:
        if rx.last_counter is None:
            return CheckStatus.OK  # first frame, or first after a timeout: nothing to compare
        delta = counter_delta(rx.last_counter, counter)
        if delta == 1:
            return CheckStatus.OK
        if delta == 0:
            return CheckStatus.REPEATED
        if delta <= self.config.max_delta_counter:
            return CheckStatus.OK_SOME_LOST
        return CheckStatus.WRONG_SEQUENCE

    def _plausible_values(
        self, rx: _Receiver, t: float, values: Mapping[str, Any]
    ) -> tuple[dict[str, float] | None, str, str]:
        """(the message's values, "", "") or (None, reason, detail): core/plausibility.py's
        table, with rates against the previous accepted value."""
        dt = rate_interval(t, rx.last_valid_t, rx.spec.cycle_s)
        return check_values(rx.checks, values, rx.values, dt)

    # -- samples ------------------------------------------------------------

    def sample(self, t: float) -> InputSample:
        """The latest values of all messages at time t, if (and only if) they may be used."""
        if not isinstance(t, (int, float)) or not math.isfinite(t):
            return self._invalid(FaultCode.INPUT_INVALID, tuple(self._receivers))
        self._expire(t)
        stale_names: list[str] = []
        fault: FaultCode | None = None
        for name, rx in self._receivers.items():
            stale = self._is_stale(rx, t)
            if stale:
                stale_names.append(name)
            candidate = self._message_fault(rx, t, stale) if rx.spec.required else None
            rx.bad_since_sample = False
            if candidate is not None and (fault is None or _PRIORITY[candidate] > _PRIORITY[fault]):
                fault = candidate
        stale_all = tuple(stale_names)
        if fault is not None:
            return self._invalid(fault, stale_all)
        self._clean_samples += 1
        if self._clean_samples < self.config.recovery_samples:
            # Still recovering: report what made the inputs invalid last.
            self._count(f"sample.recovering.{self._last_fault.label}")
            return InputSample(None, False, self._last_fault, stale_all)
        values: dict[str, float] = {}
        for rx in self._receivers.values():
            values.update(rx.values)
        self._count("sample.valid")
        return InputSample(values, True, None, stale_all)

    def _invalid(self, fault: FaultCode, stale: tuple[str, ...]) -> InputSample:
        self._clean_samples = 0
        self._last_fault = fault
        self._count(f"sample.invalid.{fault.label}")
        return InputSample(None, False, fault, stale)

    def _message_fault(self, rx: _Receiver, t: float, stale: bool) -> FaultCode | None:
        if rx.state is E2EState.NO_DATA:
            return FaultCode.STARTING
        if rx.last_valid_t is not None and t - rx.last_valid_t < -self.config.backwards_tolerance_s:
            return (
                FaultCode.INPUT_INVALID
            )  # asked about a time before its latest frame: clock trouble
        if stale:
            return FaultCode.INPUT_TIMEOUT if rx.good_checks else FaultCode.STARTING
        if rx.state is E2EState.INIT and rx.last_good:
            return FaultCode.STARTING
        if rx.state is not E2EState.VALID or not rx.last_good or rx.bad_since_sample:
            return FaultCode.INPUT_INVALID
        return None


_VERDICT_KEYS: Final = {c.value: f"verdict.{c.value}" for c in CheckStatus}
_PRIORITY: Final = {
    FaultCode.STARTING: 0,
    FaultCode.INPUT_INVALID: 1,
    FaultCode.INPUT_TIMEOUT: 2,
}
