"""Fault injection on replay: a simulated bus log, mutated, through the real pipeline.

The log comes from the simulator (can_gateway.sim.simulate + write_bus_log) and
is read back with the replay reader, then frames are dropped, corrupted,
repeated, replayed, resized, re-addressed, stamped oddly or mixed with RTR,
error and foreign frames. The pipeline is the production one (build_pipeline
with a small real ONNX model), except for its strategy: an eager one that asks
for regeneration on every tick, so that any tick where the pipeline lets a
command through is visible as RegenEnable 1.

What every test holds (besides its own figures):
  - nothing raises, one command per tick once the J1939 claim stands (none in the
    250 ms after the Address Claimed of the first tick), ticks every 20 ms;
  - a tick is "safe" when its GW_PhaseCommand (decoded from the sent bytes)
    says Phase 3 (unknown) and RegenEnable 0. An independent oracle, built only
    from what was injected, says which ticks must be safe: every tick for
    which a message's last untouched frame is older than the 60 ms timeout,
    and the tick right after each frame that the checks must catch;
  - every injected frame is counted under its reason;
  - every tick also sends TSC1 to the engine (J1939-71 checksum good), with the
    override on (speed control) exactly in the ticks whose RegenEnable is 1: off
    on every fault, in every unknown phase (issue 19).
"""

from __future__ import annotations

import functools
import math
import random
from dataclasses import dataclass, field

import pytest
from gateway_fixtures import make_tiny_model

from can_gateway.adapters.logfile import read_frames
from can_gateway.codec.dbc import Codec
from can_gateway.config import Settings
from can_gateway.core import e2e
from can_gateway.core.contracts import Decoded, Frame
from can_gateway.core.j1939 import CLAIM_WAIT_S
from can_gateway.gateway.runtime import build_pipeline
from can_gateway.gateway.ticks import TickDriver
from can_gateway.sim.buslog import write_bus_log
from can_gateway.sim.simulate import simulate

P = 0.02
TIMEOUT_S = 0.06
SAFE_LATENCY_S = 0.1  # issue 6: safe command no later than 100 ms after the last valid frame
LOG_SECONDS = 16.0
HYD, DRV = "WL_Hydraulics", "WL_Drive"


@dataclass(frozen=True)
class EagerCommand:
    enable: bool
    power_limit_kw: float
    reason: str = "eager"


class EagerStrategy:
    """Asks for regeneration always; the pipeline alone must keep it off when inputs are bad."""

    def step(self, t, supervised, speed_kmh, accel_mps2, boom_dp_bar, direction, inputs_valid):
        return EagerCommand(True, 50.0)


@dataclass
class Injected:
    """A frame list with a tag per frame: None for untouched log frames, else the fault."""

    frames: list[Frame] = field(default_factory=list)
    tags: list[str | None] = field(default_factory=list)
    messages: list[str | None] = field(default_factory=list)  # the machine message a frame is of

    def add(self, frame: Frame, tag: str | None, message: str | None) -> None:
        self.frames.append(frame)
        self.tags.append(tag)
        self.messages.append(message)

    def count(self, tag: str) -> int:
        return sum(1 for x in self.tags if x == tag)


@dataclass(frozen=True)
class Tick:
    t: float  # when the command was sent (the tick instant)
    phase: int  # from the sent bytes
    regen: int
    fault: str | None
    override: int = 0  # TSC1 EngOverrideCtrlMode sent with it

    @property
    def safe(self) -> bool:
        return self.phase == 3 and self.regen == 0


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    return make_tiny_model(tmp_path_factory.mktemp("fault_model"), window=9)


@pytest.fixture(scope="module")
def log_frames(tmp_path_factory) -> list[Frame]:
    directory = tmp_path_factory.mktemp("fault_log")
    result = simulate(2, 21)
    write_bus_log(result, directory / "bus.log", seed=21)
    frames = list(read_frames(directory / "bus.log"))
    t0 = frames[0].t
    return [f for f in frames if f.t - t0 < LOG_SECONDS]


@pytest.fixture(scope="module")
def ids(log_frames) -> dict[int, str]:
    from can_gateway.codec.dbc import Codec

    codec = Codec()
    by_pgn = {codec.pgn(name): name for name in (HYD, DRV)}
    return {f.can_id: by_pgn[e2e.pgn_of(f.can_id)] for f in log_frames}


@pytest.fixture(scope="module")
def clean_ticks(model_path, log_frames, ids) -> list[Tick]:
    return replay(model_path, untouched(log_frames, ids))[0]


def replay(model_path, injected: Injected, *, decoder=None):
    """Run the frames through TickDriver + Pipeline; (ticks, pipeline)."""
    pipeline = build_pipeline(Settings(), model_path)
    pipeline.strategy = EagerStrategy()
    if decoder is not None:
        pipeline.codec = decoder(pipeline.codec)
    driver = TickDriver(pipeline)
    results = []
    for f in injected.frames:
        results += driver.frame(f)
    results += driver.finish()
    message = Codec().message("GW_PhaseCommand")
    tsc1 = Codec().message("TSC1")
    ticks = []
    first_t = None
    claimed = False
    for r in results:
        t = round(r.decision["t"] + pipeline.decision_lag_s, 6)  # the tick that decided it
        first_t = t if first_t is None else first_t
        claimed = claimed or t >= first_t + CLAIM_WAIT_S - 1e-9
        if not claimed:
            # the J1939 claim (Address Claimed at the first tick) does not stand yet: decided,
            # nothing sent; these ticks are not the faults' to judge
            assert r.command is None and r.engine_command is None, "a command before the claim"
            continue
        assert r.command is not None, "a tick without a command"
        can_id, data = r.command
        assert can_id == pipeline.commands.command_id and e2e.checksum_ok(
            Codec().pgn("GW_PhaseCommand"), data
        )
        values = message.decode(data, decode_choices=False)
        assert r.engine_command is not None, "a tick without TSC1"
        engine_id, engine_data = r.engine_command
        assert engine_id == pipeline.commands.engine_command_id and e2e.j1939_71_ok(
            engine_id, engine_data
        )
        override = int(tsc1.decode(engine_data, decode_choices=False)["EngOverrideCtrlMode"])
        assert override == int(values["RegenEnable"]), (t, override, values)
        ticks.append(
            Tick(
                t,
                int(values["Phase"]),
                int(values["RegenEnable"]),
                r.decision["fault"],
                override,
            )
        )
    return ticks, pipeline


def untouched(frames: list[Frame], ids) -> Injected:
    out = Injected()
    for f in frames:
        out.add(f, None, ids.get(f.can_id))
    return out


def must_be_safe(injected: Injected, ticks: list[Tick], caught: set[str]) -> set[float]:
    """Tick instants the oracle says must be safe (see the module docstring)."""
    last_clean: dict[str, float] = {}
    frames = sorted(
        zip(injected.frames, injected.tags, injected.messages, strict=True), key=lambda x: x[0].t
    )
    required: set[float] = set()
    i = 0
    tainted_until: dict[str, float] = {}
    for tick in ticks:
        while i < len(frames) and frames[i][0].t < tick.t:
            frame, tag, message = frames[i]
            if message is not None and tag is None:
                last_clean[message] = frame.t
            if message is not None and tag in caught:
                tainted_until[message] = tick.t
            i += 1
        for message in (HYD, DRV):
            last = last_clean.get(message)
            if last is None or tick.t - last > TIMEOUT_S + 1e-6:
                required.add(tick.t)
            if tainted_until.get(message) == tick.t:
                required.add(tick.t)
    return required


def check_common(injected: Injected, ticks: list[Tick], pipeline, caught: set[str]) -> None:
    steps = [b.t - a.t for a, b in zip(ticks, ticks[1:], strict=False)]
    assert all(abs(s - P) < 1e-6 for s in steps), "the command stream must keep its 50 Hz"
    unsafe = [t for t in ticks if t.t in must_be_safe(injected, ticks, caught) and not t.safe]
    assert not unsafe, f"{len(unsafe)} ticks sent a command from invalid inputs, first {unsafe[0]}"
    assert pipeline.counters.frames_in == len(injected.frames)
    rejected = sum(pipeline.counters.rejected.values())
    assert pipeline.counters.frames_accepted + rejected == len(injected.frames)


def latency_after(ticks: list[Tick], last_valid_t: float) -> float:
    """Time from the last valid frame to the first safe command after it."""
    for tick in ticks:
        if tick.t > last_valid_t and tick.safe:
            return tick.t - last_valid_t
    return math.inf


# --------------------------------------------------------------------------- baseline


def test_clean_log_commands_regen_and_rejects_nothing(model_path, log_frames, ids):
    injected = untouched(log_frames, ids)
    ticks, pipeline = replay(model_path, injected)
    check_common(injected, ticks, pipeline, set())
    assert pipeline.counters.rejected == {}
    # The oracle would be vacuous if clean inputs were safe anyway: here they are not.
    assert sum(not t.safe and t.regen for t in ticks) > 0.9 * len(ticks)
    # every tick of the log decided; the 13 before the J1939 claim stands send nothing
    assert len(ticks) + pipeline.counters.commands_held // 2 == pytest.approx(
        LOG_SECONDS / P, abs=2
    )
    assert pipeline.counters.commands_held == 2 * math.ceil(CLAIM_WAIT_S / P - 1e-9)


# --------------------------------------------------------------------------- dropouts


@pytest.mark.parametrize(
    ("dropped", "shift_s"), [((HYD,), 0.0), ((DRV,), 0.0137), ((HYD, DRV), 0.0071)]
)
def test_dropout_goes_safe_within_100_ms_and_recovers(
    model_path, log_frames, ids, dropped, shift_s
):
    injected = Injected()
    gaps = [(3.0 + 3.0 * k, 0.15 + 0.1 * k) for k in range(4)]  # (start, length) after t0
    t0 = log_frames[0].t
    for f in log_frames:
        message = ids[f.can_id]
        rel = f.t - t0
        if message in dropped and any(s <= rel < s + n for s, n in gaps):
            continue
        injected.add(f._replace(t=round(f.t + shift_s, 6)), None, message)
    ticks, pipeline = replay(model_path, injected)
    check_common(injected, ticks, pipeline, set())

    latencies, recoveries = [], []
    for start, length in gaps:
        # The first of the dropped messages to time out decides when the command must be safe.
        last_valid = min(
            max(
                f.t
                for f, m in zip(injected.frames, injected.messages, strict=True)
                if m == message and f.t < t0 + shift_s + start
            )
            for message in dropped
        )
        latencies.append(latency_after(ticks, last_valid))
        resumed = t0 + shift_s + start + length
        recovered = next(t.t for t in ticks if t.t > resumed and not t.safe)
        recoveries.append(recovered - resumed)
    assert max(latencies) <= SAFE_LATENCY_S, latencies
    assert min(latencies) > TIMEOUT_S  # not before the timeout: no spurious early trip
    # Back to commands once frames resume: the monitor's 3 clean samples, the feature window
    # refilling (9 samples) and the supervisor's own recovery, all well under a second.
    assert max(recoveries) <= 0.5, recoveries
    assert sum(v for k, v in pipeline.monitor.counters().items() if k.endswith(".timeout")) >= len(
        gaps
    )
    assert pipeline.counters.rejected == {}  # nothing received was bad: nothing rejected


def test_single_dropped_frames_do_not_trip(model_path, log_frames, ids, clean_ticks):
    """One lost frame is OK_SOME_LOST (counter +2), inside the timeout: the gateway stays available."""
    injected = Injected()
    for k, f in enumerate(log_frames):
        if k % 50 == 7:
            continue
        injected.add(f, None, ids[f.can_id])
    ticks, pipeline = replay(model_path, injected)
    check_common(injected, ticks, pipeline, set())
    assert pipeline.monitor.counters()["verdict.ok_some_lost"] == len(log_frames) - len(
        injected.frames
    )
    assert sum(t.safe for t in ticks) <= sum(t.safe for t in clean_ticks) + 0.01 * len(ticks)


# --------------------------------------------------------------------------- corrupted frames


def test_crc_flips_are_counted_and_never_commanded(model_path, log_frames, ids):
    rng = random.Random(5)
    injected = Injected()
    for f in log_frames:
        if rng.random() < 0.02:
            data = bytearray(f.data)
            data[rng.randrange(8)] ^= 1 << rng.randrange(8)  # CRC-8 catches every single-bit error
            injected.add(f._replace(data=bytes(data)), "bad_crc", ids[f.can_id])
        else:
            injected.add(f, None, ids[f.can_id])
    ticks, pipeline = replay(model_path, injected)
    check_common(injected, ticks, pipeline, {"bad_crc"})
    assert pipeline.counters.rejected == {"bad_crc": injected.count("bad_crc")}
    assert injected.count("bad_crc") > 20


def test_sustained_corruption_is_safe_within_100_ms(model_path, log_frames, ids):
    t0 = log_frames[0].t
    injected = Injected()
    for f in log_frames:
        if 8.0 <= f.t - t0 < 9.0 and ids[f.can_id] == DRV:
            injected.add(f._replace(data=bytes(b ^ 0xFF for b in f.data)), "bad_crc", DRV)
        else:
            injected.add(f, None, ids[f.can_id])
    ticks, pipeline = replay(model_path, injected)
    check_common(injected, ticks, pipeline, {"bad_crc"})
    bad = [f.t for f, tag in zip(injected.frames, injected.tags, strict=True) if tag]
    last_valid = max(
        f.t
        for f, m in zip(injected.frames, injected.messages, strict=True)
        if m == DRV and f.t < bad[0]
    )
    assert latency_after(ticks, bad[0]) <= P  # a caught frame is safe on the next tick
    assert latency_after(ticks, last_valid) <= SAFE_LATENCY_S
    assert all(t.safe for t in ticks if bad[0] + P <= t.t <= bad[-1] + P)
    assert pipeline.monitor.counters()[f"event.{DRV}.invalid"] == 1  # E2E state machine: INVALID
    assert pipeline.counters.rejected == {"bad_crc": len(bad)}
    assert any(not t.safe for t in ticks if t.t > bad[-1] + 1.0)


def test_short_and_long_frames(model_path, log_frames, ids):
    lengths = [0, 1, 7, 9, 12, 64]
    injected = Injected()
    for k, f in enumerate(log_frames):
        if k % 97 == 3:
            length = lengths[(k // 97) % len(lengths)]
            data = f.data[:length] if length < 8 else f.data + bytes(length - 8)
            injected.add(f._replace(data=data), "wrong_length", ids[f.can_id])
        else:
            injected.add(f, None, ids[f.can_id])
    ticks, pipeline = replay(model_path, injected)
    check_common(injected, ticks, pipeline, {"wrong_length"})
    assert pipeline.counters.rejected == {"wrong_length": injected.count("wrong_length")}


@functools.cache
def _pgn(message: str) -> int:
    from can_gateway.codec.dbc import Codec

    return Codec().pgn(message)


def _with_raw(f: Frame, message: str, start_bit: int, raw: int) -> bytes:
    """The frame with a 16-bit signal set to `raw`, counter kept and CRC recomputed."""
    data = bytearray(f.data)
    data[start_bit // 8 : start_bit // 8 + 2] = (raw & 0xFFFF).to_bytes(2, "little")
    return e2e.protect(_pgn(message), data, e2e.read_counter(data))


def test_out_of_range_values_with_a_good_crc(model_path, log_frames, ids):
    injected = Injected()
    for k, f in enumerate(log_frames):
        message = ids[f.can_id]
        if k % 89 == 5:
            # VehicleSpeed raw 0x7FFF = 327.67 km/h; BucketCylPressureDiff raw -32768 = -3276.8 bar
            data = _with_raw(f, message, 0, 0x7FFF if message == DRV else 0x8000)
            injected.add(f._replace(data=data), "out_of_range", message)
        else:
            injected.add(f, None, message)
    ticks, pipeline = replay(model_path, injected)
    check_common(injected, ticks, pipeline, {"out_of_range"})
    assert pipeline.counters.rejected == {"out_of_range": injected.count("out_of_range")}


def test_impossible_rate_of_change_with_a_good_crc(model_path, log_frames, ids):
    injected = Injected()
    t0 = log_frames[0].t
    for f in log_frames:
        message = ids[f.can_id]
        if message == DRV and int((f.t - t0) / P) % 150 == 75:
            speed = int.from_bytes(f.data[0:2], "little", signed=True)
            data = _with_raw(
                f, message, 0, speed + 2500 if speed < 0 else speed - 2500
            )  # 25 km/h jump
            injected.add(f._replace(data=data), "implausible_rate", message)
        else:
            injected.add(f, None, message)
    ticks, pipeline = replay(model_path, injected)
    check_common(injected, ticks, pipeline, {"implausible_rate"})
    assert pipeline.counters.rejected == {"implausible_rate": injected.count("implausible_rate")}


def test_nan_and_inf_from_a_broken_decoder(model_path, log_frames, ids):
    """The DBC's integer signals cannot decode to NaN; a defective decoder can, and is caught."""

    class NanDecoder:
        def __init__(self, inner):
            self.inner = inner
            self.k = 0

        def decode(self, *args, **kwargs):
            result = self.inner.decode(*args, **kwargs)
            self.k += 1
            if isinstance(result, Decoded) and self.k % 53 == 0:
                bad = math.nan if self.k % 2 else math.inf
                values = {name: bad for name in result.values}
                return Decoded(result.message, values, result.counter, result.source_address)
            return result

        def encode(self, *args, **kwargs):
            return self.inner.encode(*args, **kwargs)

    injected = Injected()
    for k, f in enumerate(log_frames, 1):
        injected.add(f, "not_finite" if k % 53 == 0 else None, ids[f.can_id])
    ticks, pipeline = replay(model_path, injected, decoder=NanDecoder)
    check_common(injected, ticks, pipeline, {"not_finite"})
    assert pipeline.counters.rejected == {"not_finite": injected.count("not_finite")}


# --------------------------------------------------------------------------- repeats and replays


def test_burst_of_repeated_frames(model_path, log_frames, ids):
    injected = Injected()
    t0 = log_frames[0].t
    bursts = 0
    for f in log_frames:
        injected.add(f, None, ids[f.can_id])
        if ids[f.can_id] == HYD and int((f.t - t0) / P) % 100 == 50:
            bursts += 1
            for j in range(1, 21):  # 20 copies within 2 ms
                injected.add(f._replace(t=round(f.t + 0.0001 * j, 6)), "repeated", HYD)
    ticks, pipeline = replay(model_path, injected)
    check_common(injected, ticks, pipeline, {"repeated"})
    assert pipeline.counters.rejected == {"repeated": 20 * bursts}
    assert bursts >= 5


def test_replay_attack_of_old_frames(model_path, log_frames, ids):
    """An attacker re-sends, beside the genuine sender, the frames it recorded 5 s earlier."""
    t0 = log_frames[0].t
    start, end = t0 + 8.0, t0 + 12.0
    by_time = [(f.t, f) for f in log_frames]
    injected = Injected()
    j = 0
    for f in log_frames:
        injected.add(f, None, ids[f.can_id])
        if start <= f.t < end:
            while by_time[j][0] < f.t - 5.0:
                j += 1
            old = by_time[j][1]
            injected.add(old._replace(t=round(f.t + 0.002, 6)), "replayed", ids[old.can_id])
    ticks, pipeline = replay(model_path, injected)
    check_common(injected, ticks, pipeline, set())
    during = [t for t in ticks if start + SAFE_LATENCY_S <= t.t <= end]
    assert during and all(t.safe for t in during), sum(not t.safe for t in during)
    replayed = injected.count("replayed")
    counts = pipeline.monitor.counters()
    # Every frame is booked once; the replayed ones also push genuine frames out of sequence.
    assert counts["frames"] == len(injected.frames)
    bad = sum(pipeline.counters.rejected.values())
    assert bad >= replayed
    assert set(pipeline.counters.rejected) <= {"repeated", "wrong_sequence", "implausible_rate"}
    # The attack ends: the genuine stream is valid again.
    assert any(not t.safe for t in ticks if t.t > end + 0.5)


# --------------------------------------------------------------------------- other frames on the bus


def test_foreign_rtr_and_standard_frames_change_nothing(model_path, log_frames, ids, clean_ticks):
    rng = random.Random(9)
    injected = Injected()
    hyd_id = next(i for i, m in ids.items() if m == HYD)
    for f in log_frames:
        injected.add(f, None, ids[f.can_id])
        r = rng.random()
        t = round(f.t + 0.0005, 6)
        if r < 0.05:
            injected.add(
                Frame(t, 0x18FE0000 | rng.getrandbits(8), rng.randbytes(8), True, False, False),
                "unknown_id",
                None,
            )
        elif r < 0.08:
            injected.add(
                Frame(t, rng.getrandbits(11), rng.randbytes(8), False, False, False),
                "not_extended",
                None,
            )
        elif r < 0.10:
            injected.add(Frame(t, hyd_id, b"", True, True, False), "remote_frame", None)
    ticks, pipeline = replay(model_path, injected)
    check_common(injected, ticks, pipeline, set())
    assert ticks == clean_ticks  # not a single decision changed
    assert pipeline.counters.rejected == {
        reason: injected.count(reason) for reason in ("unknown_id", "not_extended", "remote_frame")
    }


def test_error_frames_stop_regeneration(model_path, log_frames, ids):
    from can_gateway.gateway.pipeline import BUS_FAULT_HOLD_S

    t0 = log_frames[0].t
    injected = Injected()
    errors = []
    for f in log_frames:
        injected.add(f, None, ids[f.can_id])
        k = int((f.t - t0) / P)
        if ids[f.can_id] == DRV and k % 300 == 150:
            # SocketCAN error frame: controller problem (0x004), error passive on rx (data[1] 0x10)
            injected.add(
                Frame(
                    round(f.t + 0.001, 6),
                    0x004,
                    bytes([0, 0x10, 0, 0, 0, 0, 0, 0]),
                    False,
                    False,
                    True,
                ),
                "error_frame",
                None,
            )
            errors.append(f.t + 0.001)
    ticks, pipeline = replay(model_path, injected)
    check_common(injected, ticks, pipeline, set())
    assert pipeline.counters.rejected == {"error_frame": len(errors)}
    for t_error in errors:
        # A tick whose period holds the error frame may have run early, on its completing
        # sample, before the error frame arrived; every later tick decides after it.
        held = [t for t in ticks if t_error + P <= t.t < t_error + BUS_FAULT_HOLD_S]
        assert held and all(t.regen == 0 for t in held)
    assert pipeline.counters.error_frames == len(errors)


# --------------------------------------------------------------------------- clock


@pytest.mark.parametrize(("jump_s", "resets"), [(-30.0, True), (-0.5, False), (3600.0, True)])
def test_clock_jumps_do_not_corrupt_state(model_path, log_frames, ids, jump_s, resets):
    t0 = log_frames[0].t
    injected = Injected()
    for f in log_frames:
        t = f.t + (jump_s if f.t - t0 >= 8.0 else 0.0)
        injected.add(f._replace(t=round(t, 6)), None, ids[f.can_id])
    ticks, pipeline = replay(model_path, injected)
    assert pipeline.counters.frames_in == len(injected.frames)
    assert len(ticks) >= (LOG_SECONDS / P) * 0.9  # the command stream never stops for long
    jump_at = t0 + 8.0 + jump_s
    after = [t for t in ticks if jump_at < t.t < jump_at + 6.0]
    assert any(not t.safe for t in after)  # and it comes back
    if resets:
        # The monitor starts over (INIT: 3 good frames, then 3 clean samples) and the feature
        # window refills from frames of the new clock before the model may speak again.
        events = pipeline.monitor.counters()
        assert (
            events.get("event.time_jump_backward", 0) + events.get("event.time_jump_forward", 0)
            == 1
        )
        # Counted in time from the jump, not in ticks of the list: the TX log's stamps carry
        # the supervisor's lag, and the placeholders after the reset fall before the jump.
        first_command = next(t for t in after if not t.safe)
        assert first_command.t - jump_at >= (5 + pipeline.spec.window - 1) * P - 1e-9


# --------------------------------------------------------------------------- everything at once


def test_random_fault_mix(model_path, log_frames, ids):
    rng = random.Random(13)
    injected = Injected()
    t0 = log_frames[0].t
    history: list[Frame] = []
    for f in log_frames:
        message = ids[f.can_id]
        r = rng.random()
        if r < 0.01:
            continue  # dropped
        if r < 0.02:
            data = bytearray(f.data)
            data[rng.randrange(8)] ^= 1 << rng.randrange(8)
            injected.add(f._replace(data=bytes(data)), "bad_crc", message)
        elif r < 0.025:
            injected.add(f._replace(data=f.data[: rng.randrange(8)]), "wrong_length", message)
        elif r < 0.03:
            injected.add(f._replace(data=_with_raw(f, message, 0, 0x7FFF)), "out_of_range", message)
        else:
            injected.add(f, None, message)
        if r > 0.99 and history:
            old = rng.choice(history)
            injected.add(old._replace(t=round(f.t + 0.001, 6)), "replayed", ids[old.can_id])
        if 0.98 < r <= 0.985:
            injected.add(
                Frame(
                    round(f.t + 0.001, 6),
                    rng.getrandbits(29),
                    rng.randbytes(rng.randrange(9)),
                    True,
                    False,
                    False,
                ),
                "random",
                None,
            )
        history.append(f)
        if len(history) > 400:
            del history[:200]
    injected_frames = sorted(
        zip(injected.frames, injected.tags, injected.messages, strict=True), key=lambda x: x[0].t
    )
    injected = Injected(
        [x[0] for x in injected_frames],
        [x[1] for x in injected_frames],
        [x[2] for x in injected_frames],
    )
    ticks, pipeline = replay(model_path, injected)
    check_common(injected, ticks, pipeline, {"bad_crc", "wrong_length", "out_of_range"})
    rejected = pipeline.counters.rejected
    for reason in ("bad_crc", "wrong_length", "out_of_range"):
        assert rejected.get(reason, 0) == injected.count(reason)
    assert any(
        not t.safe for t in ticks if t.t > t0 + 2.0
    )  # the gateway still works between faults


def test_engine_override_is_off_on_every_fault_and_in_unknown_phase(model_path, log_frames, ids):
    """TSC1 with the eager strategy over a clean log and over corruption + a dropout."""
    injected = untouched(log_frames, ids)
    t0 = log_frames[0].t
    damaged = Injected()
    for f, tag, message in zip(injected.frames, injected.tags, injected.messages, strict=True):
        if 5.0 <= f.t - t0 < 6.0:
            continue  # a one-second dropout: input_timeout
        if 9.0 <= f.t - t0 < 9.5:
            damaged.add(f._replace(data=bytes(b ^ 0x10 for b in f.data)), "bad_crc", message)
            continue
        damaged.add(f, tag, message)
    for frames in (injected, damaged):
        ticks, _ = replay(model_path, frames)
        assert any(t.override == 1 for t in ticks)  # the eager strategy keeps it on otherwise
        assert all(t.override == 0 for t in ticks if t.fault is not None)
        assert all(t.override == 0 for t in ticks if t.phase == 3)
    faults = {t.fault for t in ticks if t.fault is not None}
    assert {"starting", "input_timeout"} <= faults, faults
