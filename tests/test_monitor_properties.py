"""Properties of the input monitor for any sequence of frames and samples (hypothesis).

The oracle here is independent of the monitor's internals: it only remembers,
per message, when a frame was last accepted and whether the last frame that
carried data for it was accepted.
"""

from __future__ import annotations

import math

from hypothesis import example, given, settings
from hypothesis import strategies as st

from can_gateway.core import contracts
from can_gateway.core.monitor import (
    GOOD_CHECKS,
    InputMonitor,
    MonitorConfig,
)
from can_gateway.core.plausibility import default_message_specs

HYD = "WL_Hydraulics"
DRV = "WL_Drive"
TIMEOUT_S = 0.06

# Verdicts that carry no data for their message, so they say nothing about its validity.
NO_DATA_REASONS = {
    "time_backwards",
    "bad_timestamp",
    "remote_frame",
    "source_address",
    "not_extended",
    "unknown_id",
    "error_frame",
    "unmonitored_message",
}


def Decoded(message: str, values: dict[str, float], counter: int) -> contracts.Decoded:  # noqa: N802
    """The codec's Decoded for a frame from source address 0 (the tests' shorthand)."""
    return contracts.Decoded(message, values, counter, 0)


def Rejected(reason: str, message: str | None = None) -> contracts.Rejected:  # noqa: N802
    return contracts.Rejected(reason, message)  # type: ignore[arg-type]


odd_floats = st.sampled_from([math.nan, math.inf, -math.inf, 1e9, -1e9, 0.0, 3.0, 2.5])
pressure = st.one_of(st.floats(-400, 400, allow_nan=False), odd_floats)
speed = st.one_of(st.floats(-50, 50, allow_nan=False), odd_floats)
direction = st.one_of(st.sampled_from([0.0, 1.0, 2.0, 3.0]), odd_floats)

hyd_values = st.fixed_dictionaries(
    {"BucketCylPressureDiff": pressure, "BoomCylPressureDiff": pressure}
)
drv_values = st.fixed_dictionaries(
    {"VehicleSpeed": speed, "DriveCircuitPressureDiff": pressure, "DirectionSelector": direction}
)
# Mostly steady 20 ms steps, sometimes jitter, gaps, backwards steps and big jumps.
time_step = st.one_of(
    st.just(0.02),
    st.just(0.0),
    st.floats(-0.05, 0.2, allow_nan=False),
    st.sampled_from([-10.0, 0.061, 0.08, 1.5, 3600.0, math.nan]),
)
counter = st.integers(0, 15)
reason = st.sampled_from(
    ["bad_crc", "wrong_length", "decode_error", "out_of_range", "not_finite", "remote_frame"]
    + ["unknown_id", "error_frame", "not_extended", "source_address", "something_new"]
)

decoded_op = st.one_of(
    st.tuples(st.just("decoded"), time_step, st.just(HYD), counter, hyd_values),
    st.tuples(st.just("decoded"), time_step, st.just(DRV), counter, drv_values),
    st.tuples(st.just("decoded"), time_step, st.just("Other"), counter, st.just({})),
)
# Steady well-formed traffic, so the monitor actually reaches VALID in many examples.
good_cycle_op = st.tuples(st.just("good_cycles"), st.integers(1, 8), counter, counter, st.none())
rejected_op = st.tuples(
    st.just("rejected"), time_step, st.sampled_from([HYD, DRV, None]), reason, st.none()
)
sample_op = st.tuples(st.just("sample"), time_step, st.none(), st.none(), st.none())
ops = st.lists(st.one_of(decoded_op, rejected_op, sample_op, good_cycle_op), max_size=60)


class Oracle:
    def __init__(self) -> None:
        self.last_accepted_t: dict[str, float] = {}
        self.last_data_accepted: dict[str, bool] = {}
        self.frames = 0
        self.accepted = 0

    def book(self, verdict, t: float) -> None:
        self.frames += 1
        if verdict.accepted:
            self.accepted += 1
            assert verdict.check in GOOD_CHECKS
            self.last_accepted_t[verdict.message] = t
        if verdict.message in (HYD, DRV) and verdict.reason not in NO_DATA_REASONS:
            self.last_data_accepted[verdict.message] = verdict.accepted


def timeline(sequence, bucket_step: float = 0.0):
    """What an op sequence stands for, step by step: (t, the op's kind, its frames as
    (message, codec result) pairs), a step for each cycle of a good_cycles op. In a
    good cycle k the hydraulics frame's BucketCylPressureDiff is 10 + bucket_step * k.
    A step to a time that is not finite is taken there but leaves the clock where it was."""
    t = 0.0
    for op in sequence:
        kind = op[0]
        if kind == "good_cycles":
            _, cycles, c_hyd, c_drv, _ = op
            for k in range(cycles):
                t += 0.02
                hyd = {"BucketCylPressureDiff": 10.0 + bucket_step * k, "BoomCylPressureDiff": 50.0}
                drv = {
                    "VehicleSpeed": 5.0,
                    "DriveCircuitPressureDiff": 90.0,
                    "DirectionSelector": 1.0,
                }
                yield (
                    t,
                    kind,
                    [
                        (HYD, Decoded(HYD, hyd, (c_hyd + k) % 16)),
                        (DRV, Decoded(DRV, drv, (c_drv + k) % 16)),
                    ],
                )
            continue
        frame_t = t + op[1]
        if math.isfinite(frame_t):
            t = frame_t
        if kind == "decoded":
            yield frame_t, kind, [(op[2], Decoded(op[2], op[4], op[3]))]
        elif kind == "rejected":
            yield frame_t, kind, [(op[2], Rejected(op[3], op[2]))]
        else:
            yield frame_t, kind, []


def run(sequence, config: MonitorConfig | None = None) -> None:
    monitor = InputMonitor(default_message_specs(), config or MonitorConfig())
    oracle = Oracle()
    for t, kind, frames in timeline(sequence):
        for name, result in frames:
            oracle.book(monitor.on_frame(t, name, result), t)
        if kind not in ("decoded", "rejected"):  # after each good cycle, and a sample op
            check_sample(monitor.sample(t), t, oracle)

    counts = monitor.counters()
    assert counts["frames"] == oracle.frames
    assert sum(v for k, v in counts.items() if k.startswith("verdict.")) == oracle.frames
    assert counts.get("accepted", 0) == oracle.accepted


def check_sample(sample, t: float, oracle: Oracle) -> None:
    assert sample.valid == (sample.values is not None)
    assert sample.valid == (sample.fault is None)
    if not sample.valid:
        return
    assert math.isfinite(t)
    for name in (HYD, DRV):
        last = oracle.last_accepted_t.get(name)
        assert last is not None, f"valid sample without any accepted {name} frame"
        assert t - last <= TIMEOUT_S + 1e-9, f"{name} is {t - last:.3f} s old"
        assert t - last >= 0.0, f"{name}'s last frame is stamped after the sample"
        assert oracle.last_data_accepted[name], f"the last {name} frame was not OK"
    assert set(sample.values) == {
        "BucketCylPressureDiff",
        "BoomCylPressureDiff",
        "VehicleSpeed",
        "DriveCircuitPressureDiff",
        "DirectionSelector",
    }
    assert all(math.isfinite(v) for v in sample.values.values())
    assert sample.values["DirectionSelector"] in (0.0, 1.0, 2.0)


@settings(max_examples=200, deadline=None)
@given(ops)
# Found by hypothesis: a rejection for a reason the monitor did not know was taken as no data.
@example(
    [
        ("good_cycles", 4, 0, 0, None),
        ("rejected", 0.02, HYD, "something_new", None),
        ("sample", 0.02, None, None, None),
    ]
)
def test_any_sequence_is_safe_and_counted(sequence):
    run(sequence)


@settings(max_examples=100, deadline=None)
@given(ops, st.integers(1, 4), st.integers(1, 5), st.integers(1, 4))
def test_any_configuration_is_safe_and_counted(sequence, min_ok, recovery, max_delta):
    run(
        sequence,
        MonitorConfig(min_ok_cycles=min_ok, recovery_samples=recovery, max_delta_counter=max_delta),
    )


def test_the_strategies_reach_valid_samples():
    """Guard against a vacuous property: well-formed traffic does produce valid samples."""
    monitor = InputMonitor(default_message_specs())
    t, valid = 0.0, 0
    for k in range(10):
        t += 0.02
        monitor.on_frame(
            t, HYD, Decoded(HYD, {"BucketCylPressureDiff": 1.0, "BoomCylPressureDiff": 2.0}, k)
        )
        monitor.on_frame(
            t,
            DRV,
            Decoded(
                DRV,
                {"VehicleSpeed": 1.0, "DriveCircuitPressureDiff": 2.0, "DirectionSelector": 1.0},
                k,
            ),
        )
        valid += monitor.sample(t).valid
    assert valid == 6


# -- The batch engine's fast path (accept_steady) against on_frame, for any sequence.
# -- Added for mutation testing: accept_steady is the batch engine's way in, and the
# -- only check of it was the engines test over damaged logs.


class SteadyCaller:
    """Plays replay/arrays.py: offers each intact, plausible frame to accept_steady first."""

    def __init__(self, monitor: InputMonitor) -> None:
        from can_gateway.core.plausibility import signal_checks

        self.monitor = monitor
        self.checks = {m: signal_checks(s) for m, s in default_message_specs().items()}
        self.previous: dict[str, tuple[float, dict[str, float]]] = {}
        self.fast = 0

    def on_frame(self, t: float, name: str, result):
        from can_gateway.core.plausibility import check_values, rate_interval

        if isinstance(result, contracts.Decoded) and name in self.checks and math.isfinite(t):
            prev_t, prev_values = self.previous.get(name, (None, {}))
            accepted, _, _ = check_values(
                self.checks[name], result.values, prev_values, rate_interval(t, prev_t, 0.02)
            )
            if (
                accepted is not None
                and prev_t is not None
                and self.monitor.accept_steady(t, name, result.counter, accepted, prev_t)
            ):
                self.fast += 1
                self.previous[name] = (t, accepted)
                return None
        verdict = self.monitor.on_frame(t, name, result)
        if verdict.accepted:
            self.previous[name] = (t, {k: float(v) for k, v in result.values.items()})
        return verdict


def _both(sequence) -> tuple[InputMonitor, InputMonitor, SteadyCaller]:
    plain = InputMonitor(default_message_specs())
    steady = SteadyCaller(InputMonitor(default_message_specs()))

    def feed(frame_t: float, name: str, result) -> None:
        plain.on_frame(frame_t, name, result)
        steady.on_frame(frame_t, name, result)

    def compare(at: float) -> None:
        assert plain.counters() == steady.monitor.counters()
        for name in (HYD, DRV):
            assert plain.status(name) == steady.monitor.status(name)
        assert plain.sample(at) == steady.monitor.sample(at)

    for t, _, frames in timeline(sequence, bucket_step=1.0):
        for name, result in frames:
            feed(t, name, result)
        compare(t)
    return plain, steady.monitor, steady


@settings(max_examples=150, deadline=None)
@given(ops)
def test_accept_steady_books_a_frame_exactly_as_on_frame_would(sequence):
    _both(sequence)


def test_the_steady_state_takes_the_fast_path_and_a_fault_leaves_it():
    _, monitor, steady = _both([("good_cycles", 12, 0, 0, None)])
    # VALID after 3 good checks, a full window of 8 after 8 frames: frames 9.. of each
    assert steady.fast == 2 * (12 - 8)
    before = steady.fast
    # a counter jump (frame lost), a gap over the timeout, a step back: on_frame judges them
    _, _, steady = _both(
        [
            ("good_cycles", 12, 0, 0, None),
            (
                "decoded",
                0.02,
                HYD,
                14,
                {"BucketCylPressureDiff": 10.0, "BoomCylPressureDiff": 50.0},
            ),
            ("decoded", 0.1, HYD, 15, {"BucketCylPressureDiff": 10.0, "BoomCylPressureDiff": 50.0}),
            (
                "decoded",
                -0.01,
                DRV,
                12,
                {"VehicleSpeed": 5.0, "DriveCircuitPressureDiff": 90.0, "DirectionSelector": 1.0},
            ),
        ]
    )
    assert steady.fast == before


def test_accept_steady_refuses_a_frame_after_a_clock_step_and_names_the_specs() -> None:
    monitor = InputMonitor(default_message_specs())
    assert monitor.message_spec(HYD) == default_message_specs()[HYD]
    assert monitor.message_spec("Other") is None
    _, _, steady = _both([("good_cycles", 12, 0, 0, None)])
    m = steady.monitor
    last_t, values = steady.previous[HYD]
    # the next counter, in time, but stamped before the newest frame (DRV's) or a jump ahead
    assert not m.accept_steady(last_t - 0.001, HYD, 12, values, last_t)
    assert not m.accept_steady(last_t + 1.5, HYD, 12, values, last_t)
    assert not m.accept_steady(last_t + 0.02, "Other", 12, values, last_t)
    assert m.accept_steady(last_t + 0.02, HYD, 12, values, last_t)


# -- Steady runs (replay/steady.py): steady_state says when a run may start, and
# -- book_steady_run books what it did as accept_steady and sample() would have.


def _steady_frames(monitor: InputMonitor, frames: int, samples_every: int = 2):
    """The frames a steady run would take next from `monitor`'s steady state: each message's
    counter one step on, 20 ms apart, alternating, with a sample after every
    `samples_every` frames. Returns them as (t, name, counter, values) and the sample times."""
    state = monitor.steady_state()
    assert state is not None
    counters = dict(state.last_counter)
    t = max(state.last_valid_t.values())
    names = list(counters)
    out, sample_times = [], []
    for i in range(frames):
        name = names[i % len(names)]
        if i % len(names) == 0:
            t = round(t + 0.02, 6)
        counters[name] = (counters[name] + 1) % 16
        values = {"BucketCylPressureDiff": 20.0 + i, "BoomCylPressureDiff": 80.0}
        if name == DRV:
            values = {"VehicleSpeed": 8.0, "DriveCircuitPressureDiff": 120.0 + i}
            values["DirectionSelector"] = 1.0
        out.append((t + 0.001 * (i % len(names)), name, counters[name], values))
        if (i + 1) % samples_every == 0:
            sample_times.append(round(t + 0.01, 6))
    return out, sample_times


def _run_both(sequence, frames: int):
    """A monitor after `sequence`, then a steady run's frames booked one by one through
    accept_steady and sample(), and in one book_steady_run: the two must agree."""
    from can_gateway.core.monitor import SteadyBooking

    plain = InputMonitor(default_message_specs())
    booked = InputMonitor(default_message_specs())
    for t, _, results in timeline(sequence):
        for name, result in results:
            plain.on_frame(t, name, result)
            booked.on_frame(t, name, result)
        plain.sample(t)
        booked.sample(t)
    if plain.steady_state() is None:
        return None
    start = plain.steady_state()
    # a run ticks only where the sample is valid: not while the monitor still recovers
    sampling = start.clean_samples + 1 >= plain.config.recovery_samples
    run, sample_times = _steady_frames(plain, frames)
    previous = dict(start.last_valid_t)
    samples = []
    for (t, name, counter, values), k in zip(run, range(len(run)), strict=True):
        assert plain.accept_steady(t, name, counter, values, previous[name])
        previous[name] = t
        if sampling and (k + 1) % 2 == 0:
            samples.append(plain.sample(sample_times[len(samples)]))
    bookings = []
    for name in (HYD, DRV):
        mine = [f for f in run if f[1] == name]
        if mine:
            bookings.append(SteadyBooking(name, len(mine), mine[-1][2], mine[-1][0], mine[-1][3]))
    last_t = run[-1][0] if run else start.last_frame_t
    booked.book_steady_run(bookings, last_t, len(samples))
    assert all(s.valid for s in samples), "a steady run only books valid samples"
    assert booked.counters() == plain.counters()
    for name in (HYD, DRV):
        assert booked.status(name) == plain.status(name)
    later = round(last_t + 0.015, 6)
    assert booked.sample(later) == plain.sample(later)
    assert booked.steady_state() == plain.steady_state()
    return plain


@settings(max_examples=150, deadline=None)
@given(ops, st.integers(0, 12))
def test_a_steady_run_books_as_accept_steady_and_sample_would(sequence, frames):
    _run_both(sequence, frames)


def test_a_steady_run_after_good_cycles_is_booked_in_full():
    assert _run_both([("good_cycles", 12, 0, 0, None)], 10) is not None


def test_steady_state_is_there_only_in_the_steady_state():
    from can_gateway.core.monitor import SteadyState

    monitor = InputMonitor(default_message_specs())
    assert monitor.steady_state() is None  # NO_DATA
    t = 0.0

    def cycle(*, drive_counter_jump: int = 0, bad: str | None = None, sample: bool = True):
        nonlocal t
        t = round(t + 0.02, 6)
        k = round(t / 0.02)
        for name in (HYD, DRV):
            values = _VALUES[name]
            counter = (k + (drive_counter_jump if name == DRV else 0)) % 16
            if name == bad:
                monitor.on_frame(t, name, contracts.Rejected(contracts.RejectReason.BAD_CRC, name))
            else:
                monitor.on_frame(t, name, Decoded(name, values, counter))
        if sample:
            monitor.sample(t)

    for _ in range(4):
        cycle()
    assert monitor.steady_state() is None  # VALID, but the window is not full yet
    for _ in range(4):
        cycle()
    state = monitor.steady_state()
    assert isinstance(state, SteadyState)
    assert state.last_counter == {HYD: 8 % 16, DRV: 8 % 16}
    assert state.last_valid_t == {HYD: t, DRV: t}
    assert state.timeout_s == {HYD: TIMEOUT_S + 1e-9, DRV: TIMEOUT_S + 1e-9}
    assert state.values == {**_VALUES[HYD], **_VALUES[DRV]}
    assert state.last_frame_t == t
    assert state.clean_samples == 6  # the first two samples: STARTING, until VALID
    cycle(bad=DRV)  # a CRC error: a bad check in the window, the last frame not good
    assert monitor.steady_state() is None
    for _ in range(8):
        cycle()
    assert monitor.steady_state() is not None  # the window full of good checks again
    # an implausible value: not good, the window untouched; then a good frame, no sample yet
    t = round(t + 0.02, 6)
    monitor.on_frame(t, DRV, contracts.Rejected(contracts.RejectReason.OUT_OF_RANGE, DRV))
    assert monitor.steady_state() is None
    k = round(t / 0.02)
    monitor.on_frame(t, DRV, Decoded(DRV, _VALUES[DRV], k % 16))
    monitor.on_frame(t, HYD, Decoded(HYD, _VALUES[HYD], k % 16))
    assert monitor.steady_state() is None  # bad since the last sample
    monitor.sample(t)
    assert monitor.steady_state() is not None
    monitor.reset()
    assert monitor.steady_state() is None


_VALUES = {
    HYD: {"BucketCylPressureDiff": 20.0, "BoomCylPressureDiff": 80.0},
    DRV: {"VehicleSpeed": 8.0, "DriveCircuitPressureDiff": 120.0, "DirectionSelector": 1.0},
}


def test_the_watched_messages_are_the_specs_in_their_order():
    specs = default_message_specs()
    assert InputMonitor(specs).watched_messages == tuple(specs)


def test_a_run_of_frames_without_a_sample_books_only_the_frames():
    """A steady run that ends before its first tick: frames booked, no sample counted."""
    plain = _run_both([("good_cycles", 12, 0, 0, None)], 1)
    assert plain is not None
    from can_gateway.core.monitor import SteadyBooking

    monitor = InputMonitor(default_message_specs())
    for t, _, results in timeline([("good_cycles", 12, 0, 0, None)]):
        for name, result in results:
            monitor.on_frame(t, name, result)
        monitor.sample(t)
    state = monitor.steady_state()
    before = monitor.counters()
    t = max(state.last_valid_t.values()) + 0.02
    counter = (state.last_counter[HYD] + 1) % 16
    monitor.book_steady_run([SteadyBooking(HYD, 1, counter, t, _VALUES[HYD])], t, 0)
    after = monitor.counters()
    assert after["frames"] == before["frames"] + 1
    assert after["accepted"] == before["accepted"] + 1
    assert after.get("sample.valid") == before.get("sample.valid")
    assert monitor.steady_state().clean_samples == state.clean_samples
    assert monitor.status(HYD).last_valid_t == t
