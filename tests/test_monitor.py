"""Input monitor: E2E state machine, timeouts, plausibility, timestamps, counters."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import pytest

from can_gateway.core.contracts import Decoded, FaultCode, Rejected
from can_gateway.core.monitor import (
    E2E_ERROR_REASONS,
    IMPLAUSIBLE_REASONS,
    NO_DATA_REASONS,
    TRANSITIONS,
    CheckStatus,
    E2EState,
    InputMonitor,
    MonitorConfig,
)
from can_gateway.core.plausibility import MessageSpec, SignalLimits, default_message_specs

HYD = "WL_Hydraulics"
DRV = "WL_Drive"
PERIOD = 0.02


def FakeDecoded(message: str, values: dict[str, float], counter: int) -> Decoded:  # noqa: N802
    """The codec's Decoded for a frame from source address 0 (the tests' shorthand)."""
    return Decoded(message, values, counter, 0)


def FakeRejected(reason: str, message: str | None = None) -> Rejected:  # noqa: N802
    """The codec's Rejected; `reason` may be one RejectReason does not name (a future one)."""
    return Rejected(reason, message)  # type: ignore[arg-type]


HYD_VALUES = {"BucketCylPressureDiff": 20.0, "BoomCylPressureDiff": 80.0}
DRV_VALUES = {"VehicleSpeed": 8.0, "DriveCircuitPressureDiff": 120.0, "DirectionSelector": 1.0}
VALUES = {HYD: HYD_VALUES, DRV: DRV_VALUES}


@dataclass
class Feeder:
    """Sends both machine messages every 20 ms with running counters."""

    monitor: InputMonitor = field(default_factory=lambda: InputMonitor(default_message_specs()))
    t: float = 0.0
    counters: dict[str, int] = field(default_factory=lambda: {HYD: 0, DRV: 0})

    def frame(self, message: str, *, counter: int | None = None, t: float | None = None, **values):
        c = self.counters[message] if counter is None else counter
        self.counters[message] = (c + 1) % 16
        merged = {**VALUES[message], **values}
        return self.monitor.on_frame(
            self.t if t is None else t, message, FakeDecoded(message, merged, c)
        )

    def cycle(self, skip: tuple[str, ...] = ()):
        """One 20 ms cycle: both frames (unless skipped), then the tick's sample."""
        self.t = round(self.t + PERIOD, 6)
        for message in (HYD, DRV):
            if message not in skip:
                self.frame(message)
        return self.monitor.sample(self.t)


def started() -> Feeder:
    feeder = Feeder()
    for _ in range(5):
        sample = feeder.cycle()
    assert sample.valid
    return feeder


def test_starting_needs_min_ok_cycles_then_recovery_samples():
    feeder = Feeder()
    assert feeder.monitor.sample(0.0).fault == FaultCode.STARTING
    results = [feeder.cycle() for _ in range(5)]
    # 3 good frames to reach VALID (min_ok_cycles); from there 3 clean samples (recovery_samples).
    assert [s.valid for s in results] == [False, False, False, False, True]
    assert results[0].fault == FaultCode.STARTING and results[0].values is None
    assert feeder.monitor.status(HYD).state is E2EState.VALID
    assert results[2].fault == FaultCode.STARTING and results[2].values is None
    assert results[4].values == {**HYD_VALUES, **DRV_VALUES}
    assert results[4].stale == ()


def test_min_ok_and_recovery_are_configurable():
    config = MonitorConfig(min_ok_cycles=1, recovery_samples=1)
    feeder = Feeder(InputMonitor(default_message_specs(), config))
    assert feeder.cycle().valid


def test_timeout_three_cycles_after_last_valid_frame():
    feeder = started()
    last_valid = feeder.t
    assert feeder.cycle(skip=(DRV,)).valid  # 20 ms old
    assert feeder.cycle(skip=(DRV,)).valid  # 40 ms
    assert feeder.cycle(skip=(DRV,)).valid  # 60 ms: still inside the timeout
    late = feeder.cycle(skip=(DRV,))  # 80 ms
    assert not late.valid and late.fault == FaultCode.INPUT_TIMEOUT and late.stale == (DRV,)
    assert late.values is None
    assert feeder.t - last_valid == pytest.approx(0.08)
    assert feeder.monitor.counters()[f"event.{DRV}.timeout"] == 1
    # Just after 60 ms is already stale (no tick grid needed).
    assert feeder.monitor.sample(last_valid + 0.0601).fault == FaultCode.INPUT_TIMEOUT


def test_timeout_in_seconds_overrides_cycles():
    feeder = Feeder(InputMonitor(default_message_specs(), MonitorConfig(timeout_s=0.1)))
    for _ in range(5):
        feeder.cycle()
    last_valid = feeder.t
    assert feeder.monitor.sample(last_valid + 0.1).valid
    assert feeder.monitor.sample(last_valid + 0.1001).fault == FaultCode.INPUT_TIMEOUT
    with pytest.raises(ValueError):
        MonitorConfig(timeout_s=0.0)


def test_recovery_after_timeout_needs_consecutive_valid_samples():
    feeder = started()
    for _ in range(10):
        feeder.cycle(skip=(DRV,))
    # The sender's counter moved on meanwhile: the first frame after the gap resynchronises.
    feeder.counters[DRV] = 11
    recovered = [feeder.cycle() for _ in range(4)]
    assert [s.valid for s in recovered] == [False, False, True, True]
    assert recovered[0].fault == FaultCode.INPUT_TIMEOUT  # reported while recovering
    assert feeder.monitor.counters().get("verdict.wrong_sequence", 0) == 0


def test_recovery_samples_resets_on_any_fault():
    config = MonitorConfig(recovery_samples=5)
    feeder = Feeder(InputMonitor(default_message_specs(), config))
    assert [feeder.cycle().valid for _ in range(8)] == [False] * 6 + [True] * 2
    feeder.t += PERIOD
    feeder.frame(HYD, counter=feeder.counters[HYD] - 1)  # repeat
    assert not feeder.monitor.sample(feeder.t).valid
    assert [feeder.cycle().valid for _ in range(6)] == [False] * 4 + [True] * 2


def test_counter_checks():
    feeder = started()
    c = feeder.counters[HYD]
    assert feeder.frame(HYD, counter=c).check is CheckStatus.OK
    assert feeder.frame(HYD, counter=c).check is CheckStatus.REPEATED
    assert feeder.frame(HYD, counter=(c + 2) % 16).check is CheckStatus.OK_SOME_LOST
    assert feeder.frame(HYD, counter=(c + 5) % 16).check is CheckStatus.OK_SOME_LOST  # delta 3
    assert feeder.frame(HYD, counter=(c + 9) % 16).check is CheckStatus.WRONG_SEQUENCE  # delta 4
    counts = feeder.monitor.counters()
    assert counts["verdict.repeated"] == 1
    assert counts["verdict.ok_some_lost"] == 2
    assert counts["verdict.wrong_sequence"] == 1


def test_counter_wraps_from_15_to_0():
    feeder = Feeder()
    for counter in (14, 15, 0, 1):
        verdict = feeder.frame(HYD, counter=counter)
        assert verdict.accepted
    assert feeder.monitor.counters().get("verdict.wrong_sequence", 0) == 0
    assert feeder.frame(HYD, counter=1).check is CheckStatus.REPEATED


def test_repeated_frame_invalidates_the_next_sample_and_is_not_used():
    feeder = started()
    feeder.t += PERIOD
    feeder.frame(DRV)
    verdict = feeder.frame(DRV, counter=feeder.counters[DRV] - 1, VehicleSpeed=9.0)
    assert not verdict.accepted and verdict.reason == "repeated"
    sample = feeder.monitor.sample(feeder.t)
    assert not sample.valid and sample.fault == FaultCode.INPUT_INVALID


def test_too_many_errors_in_window_goes_invalid_and_recovers():
    feeder = started()
    for _ in range(3):  # max_error_cycles = 2: the third error in the window
        feeder.t += PERIOD
        feeder.monitor.on_frame(feeder.t, HYD, FakeRejected("bad_crc", HYD))
    assert feeder.monitor.status(HYD).state is E2EState.INVALID
    assert feeder.monitor.counters()[f"event.{HYD}.invalid"] == 1
    # Good frames again: VALID only when the errors have left the window of 8.
    states = []
    for _ in range(8):
        feeder.cycle()
        states.append(feeder.monitor.status(HYD).state)
    assert states[:4] == [E2EState.INVALID] * 4
    assert states[5] is E2EState.VALID
    status = feeder.monitor.status(HYD)
    assert status.bad_checks == 3 and status.good_checks == 5 + 8


def test_corrupt_frames_in_no_data_do_not_start_the_machine():
    monitor = InputMonitor(default_message_specs())
    monitor.on_frame(0.0, HYD, FakeRejected("bad_crc", HYD))
    monitor.on_frame(0.0, HYD, FakeRejected("wrong_length", HYD))
    assert monitor.status(HYD).state is E2EState.NO_DATA
    assert monitor.status(HYD).bad_checks == 2


@pytest.mark.parametrize(
    ("message", "values", "reason"),
    [
        (DRV, {"VehicleSpeed": math.nan}, "not_finite"),
        (DRV, {"VehicleSpeed": math.inf}, "not_finite"),
        (HYD, {"BoomCylPressureDiff": -math.inf}, "not_finite"),
        (DRV, {"VehicleSpeed": 51.0}, "out_of_range"),
        (HYD, {"BucketCylPressureDiff": -400.5}, "out_of_range"),
        (DRV, {"DirectionSelector": 1.5}, "out_of_range"),
        (DRV, {"DirectionSelector": 3.0}, "not_available"),
        (DRV, {"VehicleSpeed": 8.0 + 2.5}, "implausible_rate"),  # 2.5 km/h in 20 ms
        (HYD, {"BucketCylPressureDiff": 20.0 - 350.0}, "implausible_rate"),  # 300 bar/cycle max
        (DRV, {"DirectionSelector": "forward"}, "missing_signal"),
    ],
)
def test_implausible_values_are_rejected_and_invalidate(message, values, reason):
    feeder = started()
    feeder.t += PERIOD
    verdict = feeder.frame(message, **values)
    assert not verdict.accepted and verdict.reason == reason
    assert verdict.check is CheckStatus.OK  # the wire was fine, the value is not
    sample = feeder.monitor.sample(feeder.t)
    assert not sample.valid and sample.values is None
    assert feeder.monitor.counters()[f"verdict.{reason}"] == 1


def test_rate_limit_scales_with_time_since_last_value():
    feeder = started()
    # 2.5 km/h is too much for 20 ms but fine after 40 ms (100 km/h/s).
    feeder.t += 2 * PERIOD
    assert feeder.frame(DRV, VehicleSpeed=10.5, counter=(feeder.counters[DRV] + 1) % 16).accepted
    # Bus jitter: a frame 1 ms after the previous one still counts as one cycle.
    feeder.t += 0.001
    assert feeder.frame(DRV, VehicleSpeed=12.0).accepted


def test_codec_range_rejections_count_as_implausible():
    feeder = started()
    feeder.t += PERIOD
    verdict = feeder.monitor.on_frame(feeder.t, DRV, FakeRejected("out_of_range", DRV))
    assert verdict.reason == "out_of_range" and not verdict.accepted
    assert not feeder.monitor.sample(feeder.t).valid


def test_a_rejection_for_an_unknown_reason_makes_the_message_unusable():
    """Fail safe: a reason the monitor does not know is not taken as "no data" (hypothesis
    found a valid sample right after such a rejection)."""
    feeder = started()
    feeder.t += PERIOD
    feeder.frame(DRV)
    verdict = feeder.monitor.on_frame(feeder.t, HYD, FakeRejected("something_new", HYD))
    assert not verdict.accepted
    assert feeder.monitor.counters()["verdict.something_new"] == 1
    assert not feeder.monitor.sample(feeder.t).valid
    # then it recovers like any fault: after recovery_samples clean cycles
    recovery = [feeder.cycle().valid for _ in range(MonitorConfig().recovery_samples)]
    assert recovery == [False] * (len(recovery) - 1) + [True]


def test_every_codec_reason_has_a_meaning_for_the_monitor():
    from can_gateway.core.contracts import RejectReason

    classes = (E2E_ERROR_REASONS, IMPLAUSIBLE_REASONS, NO_DATA_REASONS)
    assert {r.value for r in RejectReason} == set().union(*classes)
    assert sum(len(c) for c in classes) == len(RejectReason)  # each in exactly one


def test_frames_without_a_message_only_count():
    feeder = started()
    feeder.t += PERIOD
    for reason in ("unknown_id", "error_frame", "not_extended"):
        feeder.monitor.on_frame(feeder.t, None, FakeRejected(reason))
    feeder.monitor.on_frame(feeder.t, DRV, FakeRejected("remote_frame", DRV))
    feeder.monitor.on_frame(feeder.t, "Other", FakeDecoded("Other", {}, 0))
    feeder.frame(HYD)
    feeder.frame(DRV)
    assert feeder.monitor.sample(feeder.t).valid
    counts = feeder.monitor.counters()
    for reason in (
        "unknown_id",
        "error_frame",
        "not_extended",
        "remote_frame",
        "unmonitored_message",
    ):
        assert counts[f"verdict.{reason}"] == 1


def test_str_enum_reasons_are_booked_by_value():
    from can_gateway.core.contracts import Rejected, RejectReason

    monitor = InputMonitor(default_message_specs())
    monitor.on_frame(0.0, HYD, Rejected(RejectReason.BAD_CRC, HYD))
    assert monitor.counters()["verdict.bad_crc"] == 1


def test_backwards_frame_is_rejected_without_touching_state():
    feeder = started()
    before = feeder.monitor.status(DRV)
    verdict = feeder.frame(DRV, t=feeder.t - 0.5, VehicleSpeed=-30.0)
    assert verdict.reason == "time_backwards" and not verdict.accepted
    assert feeder.monitor.status(DRV) == before
    # The next genuine frame continues the sequence (the stale copy did not move the counter).
    feeder.counters[DRV] = (feeder.counters[DRV] - 1) % 16
    nxt = feeder.cycle()
    assert nxt.valid and nxt.values["VehicleSpeed"] == 8.0
    assert feeder.monitor.counters()["verdict.time_backwards"] == 1


def test_far_backward_jump_is_a_clock_reset():
    feeder = started()
    feeder.t -= 3600.0
    verdict = feeder.frame(HYD)
    assert verdict.accepted  # taken as the first frame on the new clock
    assert feeder.monitor.counters()["event.time_jump_backward"] == 1
    assert feeder.monitor.status(DRV).state is E2EState.INIT
    assert [feeder.cycle().valid for _ in range(6)] == [False] * 4 + [True] * 2


def test_sample_before_the_latest_frame_is_not_valid():
    feeder = started()
    sample = feeder.monitor.sample(feeder.t - 0.005)
    assert not sample.valid and sample.fault == FaultCode.INPUT_INVALID


def test_far_forward_jump_resets_to_init():
    feeder = started()
    feeder.t += 3600.0
    feeder.frame(HYD)
    counts = feeder.monitor.counters()
    assert counts["event.time_jump_forward"] == 1
    assert feeder.monitor.status(HYD).state is E2EState.INIT
    assert feeder.monitor.status(DRV).state is E2EState.INIT
    assert not feeder.monitor.sample(feeder.t).valid
    assert [feeder.cycle().valid for _ in range(6)] == [False] * 4 + [True] * 2


def test_non_finite_timestamps_are_rejected():
    feeder = started()
    verdict = feeder.frame(DRV, t=math.nan)
    assert verdict.reason == "bad_timestamp"
    assert feeder.monitor.sample(math.inf).valid is False


def test_malformed_decoded_result_is_an_error():
    monitor = InputMonitor(default_message_specs())
    assert monitor.on_frame(0.0, HYD, FakeDecoded(HYD, HYD_VALUES, 16)).reason == "malformed"
    assert monitor.on_frame(0.0, HYD, object()).reason == "malformed"  # type: ignore[arg-type]


def test_optional_message_does_not_block_samples():
    specs = dict(default_message_specs())
    specs["Extra"] = MessageSpec({"X": SignalLimits(0, 1)}, required=False)
    feeder = Feeder(InputMonitor(specs))
    for _ in range(5):
        sample = feeder.cycle()
    assert sample.valid and sample.stale == ("Extra",)


def test_counters_add_up():
    feeder = started()
    feeder.t += PERIOD
    feeder.frame(HYD, counter=3)
    feeder.monitor.on_frame(feeder.t, None, FakeRejected("unknown_id"))
    feeder.frame(DRV, t=0.0)
    counts = feeder.monitor.counters()
    verdicts = sum(v for k, v in counts.items() if k.startswith("verdict."))
    assert counts["frames"] == verdicts == 5 * 2 + 3


def test_transition_table_only_leaves_no_data_on_data():
    for (state, event), target in TRANSITIONS.items():
        if state is E2EState.NO_DATA:
            assert target is E2EState.INIT and event.value == "data"
        assert target is not E2EState.NO_DATA  # once heard, a sender is never "no data" again


def test_config_rejects_nonsense():
    with pytest.raises(ValueError):
        MonitorConfig(max_delta_counter=16)
    with pytest.raises(ValueError):
        MonitorConfig(min_ok_cycles=9, window_size=8)
    with pytest.raises(ValueError):
        InputMonitor({})


def test_default_specs_match_the_dbc():
    from can_gateway.codec.dbc import E2E_SIGNALS, Codec

    codec = Codec()
    for name, spec in default_message_specs().items():
        message = codec.message(name)
        dbc = {s.name: s for s in message.signals if s.name not in E2E_SIGNALS}
        assert set(dbc) == set(spec.signals)
        for signal, limits in spec.signals.items():
            assert (limits.minimum, limits.maximum) == (dbc[signal].minimum, dbc[signal].maximum)


def test_real_codec_frames_through_the_monitor():
    from can_gateway.codec.dbc import Codec

    codec = Codec()
    monitor = InputMonitor(default_message_specs())
    t = 0.0
    for k in range(6):
        t = round(t + PERIOD, 6)
        for name in (HYD, DRV):
            data = codec.encode(name, VALUES[name], k % 16)
            result = codec.decode(codec.frame_id(name), data)
            assert monitor.on_frame(t, name, result).accepted
        sample = monitor.sample(t)
    assert sample.valid and sample.values["VehicleSpeed"] == pytest.approx(8.0)
    corrupt = bytearray(codec.encode(DRV, DRV_VALUES, 6))
    corrupt[0] ^= 0x01
    verdict = monitor.on_frame(t + PERIOD, DRV, codec.decode(codec.frame_id(DRV), bytes(corrupt)))
    assert verdict.reason == "bad_crc" and verdict.check is CheckStatus.ERROR
    assert not monitor.sample(t + PERIOD).valid


# -- Tests added for mutation testing (tools/mutation.py): each pins a behaviour a
# -- surviving mutant changed (whole verdicts, the configuration's limits, boundaries).

from can_gateway.core.monitor import FrameVerdict  # noqa: E402


def test_every_verdict_is_whole() -> None:
    feeder = started()
    m = feeder.monitor
    t = feeder.t
    V, E, OK = E2EState.VALID, CheckStatus.ERROR, CheckStatus.OK
    assert m.on_frame(math.nan, HYD, FakeRejected("bad_crc", HYD)) == FrameVerdict(
        "bad_timestamp", False, HYD, detail="nan"
    )
    assert m.on_frame(t - 0.5, HYD, FakeRejected("bad_crc", HYD)) == FrameVerdict(
        "time_backwards", False, HYD, detail="-0.500000 s"
    )
    assert m.on_frame(t, "Other", FakeDecoded("Other", {}, 0)) == FrameVerdict(
        "unmonitored_message", False, "Other"
    )
    assert m.on_frame(t, None, FakeRejected("unknown_id")) == FrameVerdict(
        "unknown_id", False, None
    )
    assert m.on_frame(t, "Other", FakeRejected("bad_crc", "Other")) == FrameVerdict(
        "bad_crc", False, "Other"
    )
    # the message comes from the result when the caller does not name it
    assert m.on_frame(t, None, FakeRejected("remote_frame", HYD)) == FrameVerdict(
        "remote_frame", False, HYD, None, V
    )
    assert m.on_frame(t, DRV, FakeRejected("out_of_range", DRV)) == FrameVerdict(
        "out_of_range", False, DRV, None, V
    )
    assert m.on_frame(t, HYD, FakeRejected("bad_crc", HYD)) == FrameVerdict(
        "bad_crc", False, HYD, E, V
    )
    assert m.on_frame(t, HYD, FakeDecoded(HYD, HYD_VALUES, 16)) == FrameVerdict(
        "malformed", False, HYD, E, V
    )
    assert m.on_frame(t, HYD, FakeDecoded(HYD, None, 1)) == FrameVerdict(  # type: ignore[arg-type]
        "malformed", False, HYD, E, E2EState.INVALID
    )
    feeder2 = started()
    m2, t2 = feeder2.monitor, feeder2.t + 0.02
    c = feeder2.counters[HYD]
    assert m2.on_frame(t2, None, FakeDecoded(HYD, HYD_VALUES, c)) == FrameVerdict(
        "ok", True, HYD, OK, V
    )
    assert m2.on_frame(t2, HYD, FakeDecoded(HYD, HYD_VALUES, c)) == FrameVerdict(
        "repeated", False, HYD, CheckStatus.REPEATED, V
    )
    c = feeder2.counters[DRV]
    bad = {**DRV_VALUES, "VehicleSpeed": 99.0}
    assert m2.on_frame(t2, DRV, FakeDecoded(DRV, bad, c)) == FrameVerdict(
        "out_of_range", False, DRV, OK, V, "VehicleSpeed=99.0"
    )
    assert m2.on_frame(t2, DRV, FakeDecoded(DRV, DRV_VALUES, (c + 2) % 16)) == FrameVerdict(
        "ok_some_lost", True, DRV, CheckStatus.OK_SOME_LOST, V
    )


def test_a_rejection_reason_given_as_an_enum_is_booked_under_its_value() -> None:
    from can_gateway.core.contracts import RejectReason

    feeder = started()
    reason = RejectReason.BAD_CRC
    verdict = feeder.monitor.on_frame(feeder.t, HYD, FakeRejected(reason, HYD))  # type: ignore[arg-type]
    assert verdict.reason == reason.value
    assert feeder.monitor.counters()[f"verdict.{reason.value}"] == 1


def test_an_integral_counter_of_another_type_is_its_int() -> None:
    import numpy as np

    feeder = started()
    c = feeder.counters[HYD]
    verdict = feeder.monitor.on_frame(
        feeder.t + 0.02,
        HYD,
        FakeDecoded(HYD, HYD_VALUES, np.int64(c)),  # type: ignore[arg-type]
    )
    assert verdict.accepted and verdict.check is CheckStatus.OK
    assert feeder.monitor.on_frame(
        feeder.t + 0.02,
        DRV,
        FakeDecoded(DRV, DRV_VALUES, 1.0),  # type: ignore[arg-type]
    ) == FrameVerdict("malformed", False, DRV, CheckStatus.ERROR, E2EState.VALID)


def test_counters_and_status_report_the_receivers() -> None:
    feeder = started()
    m = feeder.monitor
    counts = m.counters()
    assert counts[f"message.{HYD}.good_checks"] == 5
    assert counts[f"message.{HYD}.bad_checks"] == 0
    m.on_frame(feeder.t, HYD, FakeRejected("bad_crc", HYD))
    assert m.counters()[f"message.{HYD}.bad_checks"] == 1
    status = m.status(DRV)
    assert status.last_check is CheckStatus.OK
    assert status.last_good is True
    assert status.last_valid_t == feeder.t
    assert m.status(HYD).last_good is False


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"timeout_s": 0.0}, "timeout_s must be a positive number of seconds"),
        ({"timeout_s": math.inf}, "timeout_s must be a positive number of seconds"),
        ({"max_delta_counter": 0}, r"max_delta_counter must be 1\.\.15"),
        ({"max_delta_counter": 16}, r"max_delta_counter must be 1\.\.15"),
        ({"timeout_cycles": 0}, "timeout_cycles, window_size and recovery_samples must be >= 1"),
        ({"window_size": 0, "min_ok_cycles": 0}, "timeout_cycles, window_size and recovery"),
        ({"recovery_samples": 0}, "timeout_cycles, window_size and recovery_samples must be >= 1"),
        ({"min_ok_cycles": 9}, r"min_ok_cycles must be 1\.\.window_size"),
        ({"min_ok_cycles": 0}, r"min_ok_cycles must be 1\.\.window_size"),
        ({"max_error_cycles": -1}, "max_error_cycles must be >= 0"),
        ({"forward_jump_s": 0.0}, "forward_jump_s must be > 0 and 0 <= backwards_tolerance_s <"),
        ({"backwards_tolerance_s": 1.0}, "forward_jump_s must be > 0 and 0 <= backwards"),
        ({"backwards_tolerance_s": -0.1}, "forward_jump_s must be > 0 and 0 <= backwards"),
    ],
)
def test_the_configuration_refuses_what_cannot_work(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=f"^{message}"):
        MonitorConfig(**kwargs)


def test_the_configuration_takes_its_limits() -> None:
    MonitorConfig(timeout_cycles=1, window_size=1, min_ok_cycles=1, recovery_samples=1)
    MonitorConfig(min_ok_cycles=8, max_error_cycles=0, max_delta_counter=15)
    MonitorConfig(max_delta_counter=1, forward_jump_s=0.001, backwards_tolerance_s=0.99)
    with pytest.raises(ValueError, match="^InputMonitor needs at least one message spec$"):
        InputMonitor({})


def _exact_monitor(**config) -> InputMonitor:
    # cycle and timeout exact in binary, so a boundary is a boundary
    spec = MessageSpec({"s": SignalLimits(-10.0, 10.0)}, cycle_s=0.25)
    return InputMonitor(
        {"M": spec}, MonitorConfig(**{"min_ok_cycles": 1, "recovery_samples": 1, **config})
    )


def test_a_frame_exactly_the_timeout_after_the_last_is_in_time() -> None:
    m = _exact_monitor(timeout_cycles=2)  # 0.5 s
    assert m.on_frame(1.0, "M", FakeDecoded("M", {"s": 1.0}, 0)).accepted
    assert m.sample(1.0).valid
    assert m.on_frame(1.5, "M", FakeDecoded("M", {"s": 1.0}, 1)).check is CheckStatus.OK
    assert m.sample(2.0).valid  # 0.5 s after the last valid frame: still in time
    assert m.counters().get("event.M.timeout") is None
    assert not m.sample(2.0 + 1e-6).valid
    assert m.counters()["event.M.timeout"] == 1
    # a frame just after the timeout starts the message over (counter not compared)
    assert m.on_frame(2.5 + 1e-6, "M", FakeDecoded("M", {"s": 1.0}, 9)).check is CheckStatus.OK


def test_a_frame_just_after_the_timeout_starts_its_message_over() -> None:
    m = _exact_monitor(timeout_cycles=2)  # 0.5 s
    m.on_frame(1.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    # exactly the timeout later: in time, the counter is compared (0 -> 5: out of sequence)
    assert m.on_frame(1.5, "M", FakeDecoded("M", {"s": 1.0}, 5)).check is CheckStatus.WRONG_SEQUENCE
    m2 = _exact_monitor(timeout_cycles=2)
    m2.on_frame(1.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    # later than that: the message starts over, any counter is fine
    assert m2.on_frame(1.5 + 1e-6, "M", FakeDecoded("M", {"s": 1.0}, 5)).check is CheckStatus.OK
    assert m2.counters()["event.M.timeout"] == 1


def test_a_step_back_of_exactly_the_reset_limit_is_a_stray_frame() -> None:
    m = _exact_monitor()
    m.on_frame(5.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    assert m.on_frame(4.0, "M", FakeDecoded("M", {"s": 1.0}, 1)).reason == "time_backwards"
    assert m.counters().get("event.time_jump_backward") is None
    m.on_frame(5.25, "M", FakeDecoded("M", {"s": 1.0}, 1))
    assert m.on_frame(4.0, "M", FakeDecoded("M", {"s": 1.0}, 2)).reason == "ok"
    assert m.counters()["event.time_jump_backward"] == 1


def test_a_step_forward_of_exactly_the_jump_limit_is_no_jump() -> None:
    m = _exact_monitor(timeout_cycles=8)
    m.on_frame(1.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    m.on_frame(2.0, "M", FakeDecoded("M", {"s": 1.0}, 1))
    assert m.counters().get("event.time_jump_forward") is None
    m.on_frame(3.0 + 2**-20, "M", FakeDecoded("M", {"s": 1.0}, 2))
    assert m.counters()["event.time_jump_forward"] == 1
    assert m.counters()["event.reset"] == 1


def test_a_stray_old_frame_does_not_move_the_newest_time() -> None:
    m = _exact_monitor()
    m.on_frame(5.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    m.on_frame(4.75, "M", FakeRejected("remote_frame", "M"))
    # 5.5 is within the forward limit of 5.0 (the newest), but not of 4.75 + ... either way
    # a frame at 4.9 is still older than the newest one and is refused
    assert m.on_frame(4.9, "M", FakeDecoded("M", {"s": 1.0}, 1)).reason == "time_backwards"


def test_with_a_tolerance_a_slightly_older_frame_is_taken_and_a_sample_before_it_is_not() -> None:
    m = _exact_monitor(backwards_tolerance_s=0.125)
    m.on_frame(5.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    assert m.on_frame(4.875, "M", FakeDecoded("M", {"s": 1.0}, 1)).accepted
    assert m.sample(5.0).valid
    # a sample 0.125 s before the latest valid frame: inside the tolerance
    assert m.sample(4.75).valid
    # further back than the tolerance: clock trouble, invalid
    sample = m.sample(4.75 - 2**-10)
    assert not sample.valid and sample.fault is FaultCode.INPUT_INVALID


def test_the_worst_fault_wins_and_a_timeout_before_any_good_check_is_starting() -> None:
    specs = {
        "A": MessageSpec({"s": SignalLimits(-10.0, 10.0)}, cycle_s=0.25),
        "B": MessageSpec({"s": SignalLimits(-10.0, 10.0)}, cycle_s=0.25),
    }
    m = InputMonitor(specs, MonitorConfig(min_ok_cycles=1, recovery_samples=1))
    m.on_frame(1.0, "A", FakeDecoded("A", {"s": 1.0}, 0))
    m.on_frame(1.0, "B", FakeDecoded("B", {"s": 1.0}, 0))
    assert m.sample(1.0).valid
    m.on_frame(1.25, "A", FakeRejected("bad_crc", "A"))  # A invalid, B silent
    s = m.sample(2.0)
    assert s.fault is FaultCode.INPUT_TIMEOUT and s.stale == ("A", "B")
    m2 = InputMonitor(specs, MonitorConfig(min_ok_cycles=2, recovery_samples=1))
    m2.on_frame(1.0, "A", FakeRejected("bad_crc", "A"))
    m2.on_frame(1.0, "B", FakeRejected("bad_crc", "B"))
    assert m2.sample(1.0).fault is FaultCode.STARTING  # never a good check: still starting
    assert m2.sample(3.0).fault is FaultCode.STARTING


def test_after_a_reset_recovery_starts_from_zero() -> None:
    m = _exact_monitor(recovery_samples=2, timeout_cycles=8)
    for k in range(4):
        m.on_frame(1.0 + 0.25 * k, "M", FakeDecoded("M", {"s": 1.0}, k))
        m.sample(1.0 + 0.25 * k)
    assert m.sample(1.75).valid
    m.reset()
    assert m.counters()["event.reset"] == 1
    seen = []
    for k in range(4):
        t = 2.0 + 0.25 * k
        m.on_frame(t, "M", FakeDecoded("M", {"s": 1.0}, (7 + k) % 16))
        seen.append(m.sample(t).valid)
    # the reset spoils the next sample (every message made unusable), then 2 clean ones
    assert seen == [False, False, True, True]


def test_after_a_reset_a_monitor_of_optional_messages_counts_its_clean_samples_anew() -> None:
    spec = MessageSpec({"s": SignalLimits(-10.0, 10.0)}, cycle_s=0.25, required=False)
    m = InputMonitor({"M": spec}, MonitorConfig(min_ok_cycles=1, recovery_samples=2))
    assert [m.sample(t).valid for t in (1.0, 1.25, 1.5)] == [False, True, True]
    m.reset()
    assert [m.sample(t).valid for t in (1.75, 2.0)] == [False, True]


def test_a_bad_frame_makes_the_next_sample_invalid_even_if_a_good_one_follows() -> None:
    m = _exact_monitor(timeout_cycles=8)
    m.on_frame(1.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    assert m.sample(1.0).valid
    m.on_frame(1.25, "M", FakeDecoded("M", {"s": 1.0}, 1))
    m.on_frame(1.3, "M", FakeRejected("out_of_range", "M"))
    m.on_frame(1.35, "M", FakeDecoded("M", {"s": 1.0}, 2))
    s = m.sample(1.5)
    assert not s.valid and s.fault is FaultCode.INPUT_INVALID
    assert m.sample(1.75).valid  # bad_since_sample is cleared by the sample


def test_a_sample_at_a_bad_time_is_invalid_and_names_every_message() -> None:
    feeder = started()
    s = feeder.monitor.sample(math.nan)
    assert s == feeder.monitor.sample(math.inf)
    assert not s.valid and s.fault is FaultCode.INPUT_INVALID and s.stale == (HYD, DRV)


def test_samples_are_counted() -> None:
    feeder = started()
    counts = feeder.monitor.counters()
    # 5 cycles: VALID after the 3rd frame of each, then 3 clean samples: valid on the 5th
    assert counts["sample.valid"] == 1
    assert counts["sample.recovering.starting"] == 2
    recovering = feeder.monitor.sample(feeder.t + 1.0)
    assert recovering.stale == (HYD, DRV)


def test_state_changes_and_timeouts_are_counted_under_the_messages_name() -> None:
    m = _exact_monitor(timeout_cycles=2)
    m.on_frame(1.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    counts = m.counters()
    assert counts["event.M.valid"] == 1 and "event.None.valid" not in counts
    m.on_frame(1.25, "M", FakeRejected("bad_crc", "M"))
    m.on_frame(1.3, "M", FakeRejected("bad_crc", "M"))
    m.on_frame(1.35, "M", FakeRejected("bad_crc", "M"))
    assert m.counters()["event.M.invalid"] == 1
    m.reset()
    assert m.counters()["event.M.init"] >= 1 and "event.None.init" not in m.counters()
    m2 = _exact_monitor(timeout_cycles=2)
    m2.on_frame(1.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    m2.on_frame(2.0, "M", FakeRejected("out_of_range", "M"))  # after the timeout
    assert m2.counters()["event.M.timeout"] == 1 and "event.None.timeout" not in m2.counters()


def test_values_in_any_mapping_are_taken() -> None:
    from types import MappingProxyType

    m = _exact_monitor()
    verdict = m.on_frame(1.0, "M", FakeDecoded("M", MappingProxyType({"s": 1.0}), 0))  # type: ignore[arg-type]
    assert verdict.accepted


def test_a_recovering_sample_names_no_stale_message() -> None:
    feeder = Feeder()
    for _ in range(4):
        sample = feeder.cycle()
    assert not sample.valid and sample.fault is FaultCode.STARTING and sample.stale == ()


# -- The E2E receiver against a plain model of its documented rules, the boundaries to the
# -- nanosecond of slack, the array reader's steady path against on_frame, odd inputs.

from collections import deque  # noqa: E402
from enum import Enum  # noqa: E402

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


class ModelReceiver:
    """AUTOSAR-style receiver as the module docs say it, written plainly: the counter check,
    a window of the last `window_size` check results, and the state table."""

    def __init__(self, cfg: MonitorConfig) -> None:
        self.cfg = cfg
        self.window: deque[bool] = deque(maxlen=cfg.window_size)
        self.state = E2EState.NO_DATA
        self.last_counter: int | None = None
        self.good = self.bad = 0

    def frame(self, kind: str, counter: int) -> CheckStatus:
        if kind == "crc":
            check = CheckStatus.ERROR
        elif self.last_counter is None:
            check = CheckStatus.OK
        else:
            delta = (counter - self.last_counter) % 16
            check = (
                CheckStatus.OK
                if delta == 1
                else CheckStatus.REPEATED
                if delta == 0
                else CheckStatus.OK_SOME_LOST
                if delta <= self.cfg.max_delta_counter
                else CheckStatus.WRONG_SEQUENCE
            )
        if kind != "crc":
            self.last_counter = counter
        good = check in (CheckStatus.OK, CheckStatus.OK_SOME_LOST)
        self.good += good
        self.bad += not good
        if self.state is E2EState.NO_DATA:
            if check is CheckStatus.ERROR:
                return check  # a corrupt frame says nothing about the sender
            self.state = E2EState.INIT
        self.window.append(good)
        ok = sum(self.window)
        errors = len(self.window) - ok
        if errors > self.cfg.max_error_cycles:
            self.state = {E2EState.INIT: E2EState.INVALID, E2EState.VALID: E2EState.INVALID}.get(
                self.state, self.state
            )
        elif ok >= self.cfg.min_ok_cycles:
            self.state = {E2EState.INIT: E2EState.VALID, E2EState.INVALID: E2EState.VALID}.get(
                self.state, self.state
            )
        return check


def script_frame(kind: str, counter: int) -> FakeRejected | FakeDecoded:
    """The frame a script's `kind` stands for: a bad CRC, or message M (s = 1) with `counter`."""
    return FakeRejected("bad_crc", "M") if kind == "crc" else FakeDecoded("M", {"s": 1.0}, counter)


frame_kinds = st.lists(
    st.tuples(
        st.sampled_from(["next"] * 8 + ["crc", "crc", "same", "skip1", "skip2", "jump"]),
        st.booleans(),  # try the array reader's steady path first
    ),
    min_size=1,
    max_size=80,
)


@settings(max_examples=150, deadline=None)
@given(
    frame_kinds,
    st.sampled_from(
        [
            MonitorConfig(),
            MonitorConfig(window_size=4, min_ok_cycles=2, max_error_cycles=1),
            MonitorConfig(window_size=6, min_ok_cycles=6, max_error_cycles=0, max_delta_counter=2),
        ]
    ),
)
def test_the_e2e_receiver_follows_its_documented_rules(frames, cfg) -> None:
    spec = MessageSpec({"s": SignalLimits(-10.0, 10.0)}, cycle_s=0.25)
    monitor = InputMonitor({"M": spec}, MonitorConfig(**{**_fields(cfg), "timeout_cycles": 8}))
    model = ModelReceiver(cfg)
    counter = 0
    for k, (kind, steady) in enumerate(frames):
        t = 1.0 + 0.25 * k
        step = {"next": 1, "same": 0, "skip1": 2, "skip2": 3, "jump": 7, "crc": 0}[kind]
        counter = (counter + step) % 16
        expected = model.frame(kind, counter)
        taken = False
        if steady and kind == "next" and model.state is E2EState.VALID:
            taken = monitor.accept_steady(
                t, "M", counter, {"s": 1.0}, monitor.status("M").last_valid_t or -1.0
            )
        if not taken:
            monitor.on_frame(t, "M", script_frame(kind, counter))
        status = monitor.status("M")
        assert status.state is model.state, (k, kind)
        assert status.last_check is expected
        assert (status.good_checks, status.bad_checks) == (model.good, model.bad)
        counts = monitor.counters()
        assert counts["frames"] == k + 1
        assert counts["frames"] == sum(v for key, v in counts.items() if key.startswith("verdict."))
        sample = monitor.sample(t)
        usable = model.state is E2EState.VALID and kind != "crc" and expected in GOOD
        assert sample.valid == (usable and sample.valid), k  # never valid unless usable
        if not usable:
            assert not sample.valid


GOOD = (CheckStatus.OK, CheckStatus.OK_SOME_LOST)


def _fields(cfg: MonitorConfig) -> dict:
    return {name: getattr(cfg, name) for name in cfg.__dataclass_fields__}


def test_a_good_frame_in_the_invalid_state_is_not_enough() -> None:
    """INVALID (too many errors), then one intact frame, with no bad frame since the last
    sample: still not usable until the window has enough good checks again."""
    m = _exact_monitor(min_ok_cycles=3, timeout_cycles=8)
    for k in range(8):
        m.on_frame(1.0 + 0.25 * k, "M", FakeDecoded("M", {"s": 1.0}, k))
    t = 3.0
    for _ in range(3):
        m.on_frame(t, "M", FakeRejected("bad_crc", "M"))
        t += 0.25
    assert m.status("M").state is E2EState.INVALID
    m.sample(t)  # the bad frames are behind this sample
    m.on_frame(t, "M", FakeDecoded("M", {"s": 1.0}, 8))
    status = m.status("M")
    assert status.state is E2EState.INVALID and status.last_good
    sample = m.sample(t)
    assert not sample.valid and sample.fault is FaultCode.INPUT_INVALID


def test_a_message_with_its_own_timeout_uses_it() -> None:
    specs = default_message_specs()
    own = {HYD: replace(specs[HYD], timeout_s=0.5), DRV: specs[DRV]}
    m = InputMonitor(own, MonitorConfig(min_ok_cycles=1, recovery_samples=1))
    m.on_frame(0.0, HYD, FakeDecoded(HYD, HYD_VALUES, 0))
    for k in range(1, 21):  # WL_Drive every 20 ms, WL_Hydraulics silent for 0.4 s
        m.on_frame(0.02 * k, DRV, FakeDecoded(DRV, DRV_VALUES, k % 16))
    sample = m.sample(0.4)
    assert sample.valid and sample.stale == ()


def test_ages_of_exactly_the_timeout_are_in_time_to_the_nanosecond() -> None:
    """The timeout has 1 ns of slack against float rounding: an age of exactly timeout + 1 ns
    is in time, for a sample, for the next frame and for the array reader's path."""
    timeout = 0.5
    slack = timeout + 1e-9  # what the monitor compares with
    m = _exact_monitor(timeout_s=timeout)
    m.on_frame(0.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    sample = m.sample(slack)
    assert sample.valid and sample.stale == ()
    assert m.counters().get("event.M.timeout") is None
    # the next frame exactly that late is compared with the counter before (not a restart)
    assert m.on_frame(slack, "M", FakeDecoded("M", {"s": 1.0}, 5)).check is (
        CheckStatus.WRONG_SEQUENCE
    )
    late = _exact_monitor(timeout_s=timeout)
    late.on_frame(0.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    assert not late.sample(timeout + 2e-9).valid
    assert late.sample(timeout + 2e-9).stale == ("M",)
    # the steady path takes a frame exactly that late, as on_frame does
    steady = _exact_monitor(timeout_s=timeout, window_size=3)
    for k in range(3):
        steady.on_frame(0.25 * k - 0.5, "M", FakeDecoded("M", {"s": 1.0}, k))
    assert steady.accept_steady(slack, "M", 3, {"s": 1.0}, 0.0)


def test_a_sample_within_a_nanosecond_before_the_latest_frame_is_not_named_stale() -> None:
    """Before the latest frame the sample is invalid (clock trouble); within 1 ns of it
    (float rounding) the message is still not named stale, further back it is."""
    m = _exact_monitor(timeout_s=0.5)
    m.on_frame(1e-9, "M", FakeDecoded("M", {"s": 1.0}, 0))
    sample = m.sample(0.0)
    assert not sample.valid and sample.fault is FaultCode.INPUT_INVALID
    assert sample.stale == ()
    earlier = m.sample(-1e-6)
    assert not earlier.valid and earlier.stale == ("M",)
    assert earlier.fault is FaultCode.INPUT_INVALID


def test_a_sample_half_a_second_before_the_latest_frame_names_it_stale() -> None:
    m = _exact_monitor(timeout_s=0.5)
    m.on_frame(2.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    sample = m.sample(1.5)
    assert not sample.valid and sample.stale == ("M",) and sample.fault is FaultCode.INPUT_INVALID


def test_the_steady_path_is_on_frame_for_steady_frames() -> None:
    """Frames 1 s apart (timeout 2 s: no timeout, and exactly the forward-jump limit: no
    jump): the array reader's path takes each one, and leaves the monitor as on_frame does."""
    cfg = {"timeout_s": 2.0, "window_size": 4}
    fast, slow = _exact_monitor(**cfg), _exact_monitor(**cfg)
    for k in range(4):
        for m in (fast, slow):
            m.on_frame(float(k), "M", FakeDecoded("M", {"s": 1.0}, k))
    for k in range(4, 12):
        assert fast.accept_steady(float(k), "M", k % 16, {"s": 1.0}, float(k - 1))
        slow.on_frame(float(k), "M", FakeDecoded("M", {"s": 1.0}, k % 16))
        assert fast.status("M") == slow.status("M")
        assert fast.sample(float(k)) == slow.sample(float(k))
    assert fast.counters() == slow.counters()


def test_the_steady_path_books_ok_when_no_frame_before_was_an_ok() -> None:
    """The first frame's values implausible (its counter check is OK, its verdict not),
    then only frames that lost some: the steady path's frame is the first 'ok' verdict."""
    m = _exact_monitor(timeout_s=2.0, window_size=3)
    assert m.on_frame(0.0, "M", FakeDecoded("M", {"s": 50.0}, 0)).reason == "out_of_range"
    assert m.on_frame(0.25, "M", FakeDecoded("M", {"s": 1.0}, 2)).reason == "ok_some_lost"
    assert m.on_frame(0.5, "M", FakeDecoded("M", {"s": 1.0}, 4)).reason == "ok_some_lost"
    assert "verdict.ok" not in m.counters() and m.status("M").state is E2EState.VALID
    assert m.accept_steady(0.75, "M", 5, {"s": 1.0}, 0.5)
    counts = m.counters()
    assert counts["verdict.ok"] == 1 and counts["frames"] == 4
    assert counts["frames"] == sum(v for key, v in counts.items() if key.startswith("verdict."))


@pytest.mark.parametrize("steady", [False, True])
def test_errors_are_counted_exactly_over_the_window(steady: bool) -> None:
    """A bad check leaving the full window while good ones replace good ones (on_frame or
    the array reader's path): the errors in the window are counted exactly, so two new
    ones are still within max_error_cycles (2) and three are not."""
    cfg = MonitorConfig(min_ok_cycles=3, recovery_samples=1, timeout_cycles=8)
    m = InputMonitor({"M": MessageSpec({"s": SignalLimits(-10.0, 10.0)}, cycle_s=0.25)}, cfg)
    model = ModelReceiver(cfg)
    t, counter = 0.0, 0
    script = ["next"] * 8 + ["crc"] + ["next"] * 7 + ["next"] * 9 + ["crc", "crc", "next", "crc"]
    for kind in script:
        t += 0.25
        if kind == "next":
            counter = (counter + 1) % 16
        model.frame(kind, counter)
        previous = m.status("M").last_valid_t
        taken = (
            steady
            and kind == "next"
            and previous is not None
            and m.accept_steady(t, "M", counter, {"s": 1.0}, previous)
        )
        if not taken:
            m.on_frame(t, "M", script_frame(kind, counter))
        assert m.status("M").state is model.state
    assert model.state is E2EState.INVALID  # the script's last error is the third


def test_a_malformed_first_frame_does_not_start_the_message_and_is_booked_under_it() -> None:
    m = _exact_monitor(max_error_cycles=0)
    verdict = m.on_frame(0.0, "M", FakeDecoded("M", {"s": 1.0}, 99))  # counter out of range
    assert verdict.reason == "malformed" and verdict.check is CheckStatus.ERROR
    status = m.status("M")
    assert status.state is E2EState.NO_DATA and status.last_check is CheckStatus.ERROR
    m.on_frame(0.25, "M", FakeDecoded("M", {"s": 1.0}, 0))
    m.on_frame(0.5, "M", FakeDecoded("M", {"s": 1.0}, -3))  # malformed: INVALID at once
    assert m.status("M").state is E2EState.INVALID
    assert m.counters()["event.M.invalid"] == 1


class MixedReason(str, Enum):  # noqa: UP042  (a str enum whose str() is not its value)
    BAD_CRC = "bad_crc"


def test_a_str_mixin_enum_reason_is_booked_by_its_value() -> None:
    m = _exact_monitor()
    m.on_frame(0.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    verdict = m.on_frame(0.25, "M", FakeRejected(MixedReason.BAD_CRC, "M"))  # type: ignore[arg-type]
    assert verdict.reason == "bad_crc" and verdict.check is CheckStatus.ERROR
    assert m.counters()["verdict.bad_crc"] == 1


def test_a_result_without_a_message_or_with_an_odd_name_is_unmonitored_not_a_crash() -> None:
    m = _exact_monitor()
    assert m.on_frame(0.0, None, object()).reason == "unmonitored_message"  # type: ignore[arg-type]
    odd = FakeDecoded(["M"], {"s": 1.0}, 0)  # type: ignore[arg-type]
    assert m.on_frame(0.0, None, odd).reason == "unmonitored_message"
    assert not m.on_frame(0.0, None, FakeRejected("bad_crc", ["M"])).accepted  # type: ignore[arg-type]
    assert m.counters()["frames"] == 3


def test_with_a_tolerance_an_older_frame_does_not_move_the_newest_time_back() -> None:
    m = _exact_monitor(backwards_tolerance_s=0.125, timeout_s=2.0)
    m.on_frame(1.0, "M", FakeDecoded("M", {"s": 1.0}, 0))
    m.on_frame(0.875, "M", FakeDecoded("M", {"s": 1.0}, 1))  # older, within the tolerance
    # 1.0 s after the newest frame (1.0): no forward jump, though 1.125 s after the older
    m.on_frame(2.0, "M", FakeDecoded("M", {"s": 1.0}, 2))
    assert m.counters().get("event.time_jump_forward") is None


def test_a_rejected_frame_naming_its_message_oddly_is_booked_not_a_crash() -> None:
    """Every frame gets a verdict: a rejection whose message name is not a string (not
    hashable, even) is booked under its reason, as a decoded frame's is unmonitored."""
    m = InputMonitor(default_message_specs())
    assert not m.on_frame(0.0, None, FakeRejected("bad_crc", ["M"])).accepted  # type: ignore[arg-type]
    assert m.on_frame(0.0, None, FakeDecoded(["M"], {}, 0)).reason == "unmonitored_message"  # type: ignore[arg-type]
    counts = m.counters()
    assert counts["frames"] == 2 and counts["verdict.bad_crc"] == 1


def test_the_callers_message_name_is_the_one_booked() -> None:
    """on_frame(t, message, result): the caller's name wins over the one in the result (the
    pipeline names every frame; a Rejected without a name is booked under it)."""
    m = _exact_monitor()
    assert m.on_frame(0.0, "M", FakeDecoded("other", {"s": 1.0}, 0)).accepted
    assert m.sample(0.0).valid
    bad = m.on_frame(0.25, "M", FakeRejected("bad_crc", None))
    assert bad.message == "M" and bad.check is CheckStatus.ERROR
    assert m.counters()["verdict.bad_crc"] == 1


def test_a_result_that_is_no_codec_result_is_malformed_after_good_frames_too() -> None:
    m = _exact_monitor()
    assert m.on_frame(0.0, "M", FakeDecoded("M", {"s": 1.0}, 0)).accepted
    verdict = m.on_frame(0.25, "M", object())  # type: ignore[arg-type]
    assert verdict.reason == "malformed" and not verdict.accepted
    assert not m.sample(0.25).valid  # the message is not usable after it
