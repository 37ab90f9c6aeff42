"""The live service on python-can's virtual bus (no hardware), and its fault policy with scripted buses."""

from __future__ import annotations

import asyncio
import contextlib
import errno
import io
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import gateway_fixtures
import pytest
from gateway_fixtures import claim, cycle_signals

from can_gateway.codec.dbc import Codec
from can_gateway.config import Settings
from can_gateway.core import e2e
from can_gateway.core.contracts import Frame
from can_gateway.gateway.runtime import build_pipeline
from can_gateway.live import bus as busmod
from can_gateway.live.service import GatewayService
from can_gateway.logs import configure_logging
from can_gateway.replay import replay_frames

LOG = configure_logging("warning", "json", io.StringIO())


# gateway_fixtures' module-scoped models, under the names the tests ask for
model_path = gateway_fixtures.model_path


class ScriptedMachine(threading.Thread):
    """Sends both machine messages every 20 ms from an array of signals, like an ECU pair."""

    def __init__(self, bus: can.BusABC, seconds: float) -> None:
        super().__init__(daemon=True)
        self.bus = bus
        self.codec = Codec()
        self.signals, _ = cycle_signals(cycles=3, seed=11)
        self.n = int(seconds / 0.02)
        self.stop_event = threading.Event()

    def run(self) -> None:
        start = time.monotonic()
        for k in range(self.n):
            if self.stop_event.wait(max(0.0, start + k * 0.02 - time.monotonic())):
                return
            bucket, speed, direction, drive, boom = self.signals[k % len(self.signals)]
            hyd = self.codec.encode(
                "WL_Hydraulics",
                {"BucketCylPressureDiff": round(bucket, 1), "BoomCylPressureDiff": round(boom, 1)},
                k % 16,
            )
            drv = self.codec.encode(
                "WL_Drive",
                {
                    "VehicleSpeed": round(speed, 2),
                    "DriveCircuitPressureDiff": round(drive, 1),
                    "DirectionSelector": int(direction),
                },
                k % 16,
            )
            self.bus.send(
                can.Message(
                    arbitration_id=self.codec.frame_id("WL_Hydraulics"),
                    data=hyd,
                    is_extended_id=True,
                )
            )
            self.bus.send(
                can.Message(
                    arbitration_id=self.codec.frame_id("WL_Drive"), data=drv, is_extended_id=True
                )
            )


def run_service(service: GatewayService, seconds: float) -> int:
    async def main() -> int:
        asyncio.get_running_loop().call_later(seconds, service.stop)
        return await service.run()

    return asyncio.run(main())


@contextlib.contextmanager
def frames_on(channel: str, *, drain: bool = False) -> Iterator[list[can.Message]]:
    """Every frame sent on the virtual `channel` while the block runs. With `drain`, the
    listener's notifier thread may first hand over what it still holds (on a loaded box, the
    final safe command among them): up to 2 s, until 0.1 s pass without a new frame."""
    listener = can.Bus(interface="virtual", channel=channel)
    sent: list[can.Message] = []
    notifier = can.Notifier(listener, [sent.append])
    try:
        yield sent
    finally:
        if drain:
            seen, deadline = -1, time.monotonic() + 2.0
            while seen != len(sent) and time.monotonic() < deadline:
                seen = len(sent)
                time.sleep(0.1)
        notifier.stop()
        listener.shutdown()


def test_live_decisions_equal_a_replay_of_what_was_received(model_path):
    channel = f"live-{uuid.uuid4().hex}"
    settings = Settings.model_validate({"bus": {"interface": "virtual", "channel": channel}})
    received: list[Frame] = []
    live: list[dict] = []
    service = GatewayService(
        settings,
        build_pipeline(settings, model_path),
        log=LOG,
        handle_signals=False,
        recorder=received.append,
        on_tick=lambda r: live.append(r.decision),
    )
    start_clock = []
    service.on_ready = lambda: start_clock.append(service.driver.next_tick_t)
    machine_bus = can.Bus(interface="virtual", channel=channel)
    machine = ScriptedMachine(machine_bus, seconds=6.0)
    with frames_on(channel, drain=True) as sent:
        try:
            machine.start()
            assert run_service(service, 4.0) == 0
        finally:
            machine.stop_event.set()
            machine.join(2)
            machine_bus.shutdown()

    assert len(received) > 300 and len(live) > 190
    assert {d["phase"] for d in live} >= {"travel", "loading"}
    # ticks every 20 ms of the wall clock, one decision each
    ts = [d["t"] for d in live]
    assert all(abs(b - a - 0.02) < 1e-6 for a, b in zip(ts, ts[1:], strict=False))

    replayed: list[dict] = []
    replay_frames(
        build_pipeline(settings, model_path),
        received,
        on_decision=replayed.append,
        start_t=start_clock[0] - 0.02,
        # live may tick on after its last frame (some in flight at stop); +1 ms: float grid
        end_t=live[-1]["t"] + 0.021,
    )
    assert replayed[: len(live)] == live

    commands = [m for m in sent if e2e.pgn_of(m.arbitration_id) == 0xFF20]
    # the gateway's first frame is its J1939 Address Claimed; the 13 ticks until the claim
    # stands (250 ms) are decided and send no command
    ours = [m for m in sent if m.arbitration_id & 0xFF == 0x80]
    assert ours[0].arbitration_id == 0x18EEFF80
    held = service.pipeline.counters.commands_held // 2
    assert held == 13
    # every tick's command once the claim stands, plus the final safe one; minus those a
    # host stall made stale
    assert len(commands) + service.stale_skipped + held >= len(live)
    assert all(e2e.checksum_ok(0xFF20, bytes(m.data)) for m in commands)
    last = (
        Codec()
        .db.get_message_by_name("GW_PhaseCommand")
        .decode(bytes(commands[-1].data), decode_choices=False)
    )
    assert last["Phase"] == 3 and last["RegenEnable"] == 0  # the last word after stop()


class FlakyBus:
    """A bus whose send/recv fail on cue, as a vanished SocketCAN interface or full TX queue does."""

    def __init__(
        self, log: list[str], tx_full: int = 0, fail_after_sends: int | None = None
    ) -> None:
        self.log = log
        self.tx_full = tx_full
        self.fail_after_sends = fail_after_sends
        self.sent: list[can.Message] = []
        self.closed = False

    def fileno(self) -> int:
        raise NotImplementedError

    def recv(self, timeout=None):
        time.sleep(min(timeout or 0.01, 0.01))
        return None

    def send(self, msg, timeout=None):
        if self.tx_full > 0:
            self.tx_full -= 1
            raise can.CanOperationError(
                "Failed to transmit: No buffer space available", errno.ENOBUFS
            )
        if self.fail_after_sends is not None and len(self.sent) >= self.fail_after_sends:
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
        self.sent.append(msg)

    def shutdown(self):
        self.closed = True
        self.log.append("shutdown")

    channel_info = "flaky"  # python-can's Notifier names its thread with it


def test_interface_down_is_reopened_with_backoff_and_never_ends_the_service(model_path):
    settings = Settings.model_validate(
        {"bus": {"reconnect_initial_s": 0.05, "reconnect_max_s": 0.2}}
    )
    events: list[str] = []
    opened: list[FlakyBus] = []
    attempts: list[float] = []

    def factory():
        attempts.append(time.monotonic())
        n = len(attempts)
        if n in (2, 3, 4):  # the interface stays gone for a while
            raise can.CanOperationError("No such device", errno.ENODEV)
        bus = FlakyBus(events, fail_after_sends=10 if n == 1 else None)
        opened.append(bus)
        return bus

    service = GatewayService(
        settings,
        build_pipeline(settings, model_path),
        log=LOG,
        handle_signals=False,
        bus_factory=factory,
    )
    assert run_service(service, 1.5) == 0
    assert len(opened) == 2 and service.reconnects == 1
    gaps = [b - a for a, b in zip(attempts[1:], attempts[2:], strict=False)]
    assert gaps[1] > gaps[0] * 1.5  # exponential backoff
    assert service.tx_drops.get("bus_down", 0) > 0  # ticks went on while the bus was away
    assert len(opened[1].sent) > 20
    assert opened[0].closed and opened[1].closed


def test_full_transmit_queue_is_retried_then_dropped_and_counted(model_path):
    settings = Settings.model_validate({"bus": {"send_retries": 2, "send_retry_delay_s": 0.0}})
    bus = FlakyBus(
        [], tx_full=4
    )  # first command: 3 tries all full -> dropped; second: ok after 1 retry
    service = GatewayService(
        settings,
        build_pipeline(settings, model_path),
        log=LOG,
        handle_signals=False,
        bus_factory=lambda: bus,
    )
    assert run_service(service, 0.5) == 0
    assert service.tx_drops.get("tx_full") == 1
    assert len(bus.sent) > 10


def test_only_the_gateways_own_messages_leave(model_path):
    settings = Settings()
    bus = FlakyBus([])
    service = GatewayService(
        settings,
        build_pipeline(settings, model_path),
        log=LOG,
        handle_signals=False,
        bus_factory=lambda: bus,
    )
    service.bus = bus
    codec = Codec()
    service._send(codec.frame_id("GW_PhaseCommand", 0x80), bytes(8))
    assert bus.sent == [] and service.tx_refused == 1  # not before the J1939 claim stands
    claim(service.pipeline)
    service.tx_refused = 0
    for message in codec.db.messages:
        for sa in (0x00, 0x03, 0x21, 0x80, 0xFE):
            can_id = (message.frame_id & ~0xFF) | sa
            service._send(can_id, bytes(8))
    own = [codec.frame_id("GW_PhaseCommand", 0x80), codec.frame_id("TSC1", 0x80)]
    assert own[1] == 0x0C000080  # TSC1 to the engine at 0x00
    assert [m.arbitration_id for m in bus.sent] == own
    assert service.tx_refused == 4 * 5 - 2


def test_queue_drops_the_oldest_and_counts(model_path):
    settings = Settings.model_validate({"bus": {"receive_queue_size": 8}})
    service = GatewayService(
        settings, build_pipeline(settings, model_path), log=LOG, handle_signals=False
    )
    for i in range(20):
        service._push(can.Message(arbitration_id=i, is_extended_id=True))
    assert service.queue_drops == 12
    assert [m.arbitration_id for m in service.queue] == list(range(12, 20))


def test_acceptance_filters_match_by_pgn_or_by_source_address():
    codec = Codec()
    filters = busmod.acceptance_filters(codec, ("WL_Hydraulics", "WL_Drive"))
    bus = can.Bus(interface="virtual", channel=f"f-{uuid.uuid4().hex}", can_filters=filters)
    try:

        def passes(can_id: int) -> bool:
            return bus._matches_filters(can.Message(arbitration_id=can_id, is_extended_id=True))

        assert (
            passes(0x18FF1021) and passes(0x18FF10AA) and passes(0x0CFF1103)
        )  # any SA, any priority
        assert not passes(0x18FF2080) and not passes(0x18FEF100)
    finally:
        bus.shutdown()
    narrow = busmod.acceptance_filters(codec, ("WL_Hydraulics",), (0x21,))
    assert narrow == [{"can_id": 0x00FF1021, "can_mask": 0x03FFFFFF, "extended": True}]


def test_bus_errors_are_classified():
    assert busmod.is_reconnect_error(can.CanOperationError("x", errno.ENETDOWN))
    assert busmod.is_reconnect_error(OSError(errno.ENODEV, "No such device"))
    assert not busmod.is_reconnect_error(can.CanOperationError("x", errno.ENOBUFS))
    assert busmod.is_tx_full(can.CanOperationError("Failed to transmit", errno.ENOBUFS))
    assert busmod.is_tx_full(can.CanOperationError("Transmit buffer full"))


def test_sigterm_sends_the_safe_command_closes_and_returns_0_within_1_s(model_path):
    import os
    import signal

    channel = f"term-{uuid.uuid4().hex}"
    settings = Settings.model_validate({"bus": {"interface": "virtual", "channel": channel}})
    service = GatewayService(settings, build_pipeline(settings, model_path), log=LOG)
    marks: dict[str, float] = {}

    async def main() -> int:
        def term() -> None:
            marks["signal"] = time.monotonic()
            os.kill(os.getpid(), signal.SIGTERM)

        asyncio.get_running_loop().call_later(0.5, term)
        return await service.run()

    with frames_on(channel) as sent:
        assert asyncio.run(main()) == 0
        marks["done"] = time.monotonic()
        time.sleep(0.05)
    assert marks["done"] - marks["signal"] < 1.0
    assert service.bus is None  # closed
    db = Codec().db
    # The safe command, then TSC1 with the override off: the engine's own governor again.
    assert sent[-1].arbitration_id == 0x0C000080
    engine = db.get_message_by_name("TSC1").decode(bytes(sent[-1].data), decode_choices=False)
    assert engine["EngOverrideCtrlMode"] == 0
    last = db.get_message_by_name("GW_PhaseCommand").decode(
        bytes(sent[-2].data), decode_choices=False
    )
    assert last["Phase"] == 3 and last["RegenEnable"] == 0 and last["PhaseConfidence"] == 0


def test_metrics_follow_the_pipeline(model_path):
    from prometheus_client import generate_latest

    from can_gateway.live.metrics import Metrics

    channel = f"metrics-{uuid.uuid4().hex}"
    settings = Settings.model_validate({"bus": {"interface": "virtual", "channel": channel}})
    metrics = Metrics()
    pipeline = build_pipeline(settings, model_path, metrics=metrics)
    service = GatewayService(settings, pipeline, log=LOG, metrics=metrics, handle_signals=False)
    machine_bus = can.Bus(interface="virtual", channel=channel)
    machine = ScriptedMachine(machine_bus, seconds=2.0)
    try:
        machine.start()
        bad_crc = can.Message(arbitration_id=0x18FF1021, data=bytes(8), is_extended_id=True)
        threading.Timer(0.7, machine_bus.send, (bad_crc,)).start()
        assert run_service(service, 1.5) == 0
    finally:
        machine.stop_event.set()
        machine.join(2)
        machine_bus.shutdown()
    text = generate_latest(metrics.registry).decode()
    samples = {
        line.split(" ")[0]: float(line.split(" ")[1])
        for line in text.splitlines()
        if line and not line.startswith("#")
    }
    assert samples["can_gateway_frames_in_total"] == pipeline.counters.frames_in > 100
    assert samples['can_gateway_frames_rejected_total{reason="bad_crc"}'] == 1
    skipped = samples["can_gateway_stale_commands_skipped_total"]
    assert skipped == service.stale_skipped
    assert samples["can_gateway_frames_out_total"] + skipped >= pipeline.counters.ticks
    assert samples["can_gateway_inference_seconds_count"] == pipeline.counters.predictions > 0
    assert any(k.startswith("can_gateway_phase_duration_seconds_count") for k in samples)


def test_every_metric_row_makes_the_attribute_declared_for_it() -> None:
    from prometheus_client import Counter, Gauge, Histogram

    from can_gateway.live.metrics import _METRICS, Metrics

    declared = Metrics.__annotations__  # postponed: the class names as strings
    rows = {row[0]: row[1] for row in _METRICS}
    assert set(rows) == set(declared)
    metrics = Metrics()
    kinds = {"counter": Counter, "gauge": Gauge, "histogram": Histogram}
    for attribute, kind in rows.items():
        assert declared[attribute] == kinds[kind].__name__, attribute
        assert type(getattr(metrics, attribute)) is kinds[kind], attribute


def test_a_dbc_without_the_models_signals_refuses_to_start(tmp_path, model_path):
    from can_gateway.gateway.runtime import StartupError

    dbc = Path(Codec().path).read_text().replace("SG_ BoomCylPressureDiff", "SG_ BoomPressure")
    bad = tmp_path / "other.dbc"
    bad.write_text(dbc)
    settings = Settings.model_validate({"gateway": {"dbc": str(bad)}})
    with pytest.raises(StartupError, match="no signal BoomCylPressureDiff in WL_Hydraulics"):
        build_pipeline(settings, model_path)


def test_a_bus_that_fails_right_after_opening_is_not_reopened_in_a_tight_loop(model_path):
    settings = Settings.model_validate(
        {"bus": {"reconnect_initial_s": 0.05, "reconnect_max_s": 0.4}}
    )
    opened: list[float] = []

    def factory():
        opened.append(time.monotonic())
        return FlakyBus([], fail_after_sends=0)  # interface "up" but every send: ENETDOWN

    service = GatewayService(
        settings,
        build_pipeline(settings, model_path),
        log=LOG,
        handle_signals=False,
        bus_factory=factory,
    )
    assert run_service(service, 1.6) == 0
    assert 2 <= len(opened) <= 8  # a tight loop would reopen hundreds of times
    gaps = [b - a for a, b in zip(opened, opened[1:], strict=False)]
    assert max(gaps) >= 0.3  # the backoff grew towards reconnect_max_s


def _command_counters(sent: list[can.Message]) -> list[int]:
    db = Codec().db.get_message_by_name("GW_PhaseCommand")
    return [
        int(db.decode(bytes(m.data), decode_choices=False)["Counter"])
        for m in sent
        if e2e.pgn_of(m.arbitration_id) == 0xFF20
    ]


def test_after_a_stall_owed_ticks_are_decided_but_only_the_current_command_is_sent(model_path):
    from prometheus_client import generate_latest

    from can_gateway.live.metrics import Metrics

    channel = f"stall-{uuid.uuid4().hex}"
    settings = Settings.model_validate({"bus": {"interface": "virtual", "channel": channel}})
    metrics = Metrics()
    received: list[Frame] = []
    live: list[dict] = []
    with_command: list[bool] = []
    service = GatewayService(
        settings,
        build_pipeline(settings, model_path, metrics=metrics),
        log=LOG,
        metrics=metrics,
        handle_signals=False,
        recorder=received.append,
        on_tick=lambda r: (live.append(r.decision), with_command.append(r.command is not None)),
    )
    start_clock = []
    service.on_ready = lambda: start_clock.append(service.driver.next_tick_t)
    machine_bus = can.Bus(interface="virtual", channel=channel)
    machine = ScriptedMachine(machine_bus, seconds=4.0)

    async def main() -> int:
        loop = asyncio.get_running_loop()
        # the host holds the gateway's thread for 8 ticks (0.16 s): the machine sends on
        loop.call_later(1.0, time.sleep, 0.16)
        loop.call_later(2.0, service.stop)
        return await service.run()

    with frames_on(channel, drain=True) as sent:
        try:
            machine.start()
            assert asyncio.run(main()) == 0
        finally:
            machine.stop_event.set()
            machine.join(2)
            machine_bus.shutdown()

    # every tick owed was decided: one decision per 20 ms, no gap across the stall
    ts = [d["t"] for d in live]
    assert len(ts) > 80
    assert all(abs(b - a - 0.02) < 1e-6 for a, b in zip(ts, ts[1:], strict=False))
    # ... and the decisions are a replay's of what was received
    replayed: list[dict] = []
    replay_frames(
        build_pipeline(settings, model_path),
        received,
        on_decision=replayed.append,
        start_t=start_clock[0] - 0.02,
        end_t=live[-1]["t"] + 0.021,
    )
    assert replayed[: len(live)] == live
    # only the newest tick of the stall went out; the others are counted
    assert service.stale_skipped >= 6
    # a loaded host may also hold up the start: then the J1939 claim left late and its
    # first 250 ms on the wire hold commands (claim_held) and the claim-stands DM1
    assert set(service.tx_drops) <= {"claim_pending"}
    not_sent = service.stale_skipped + service.claim_held
    counters = _command_counters(sent)  # the last one is the safe command
    assert len(counters) - 1 == sum(with_command) - not_sent
    # the E2E counter still counts every decided command (from 0): its jumps are the skipped ones
    counters = [-1, *counters]
    jumps = [(b - a - 1) % 16 for a, b in zip(counters, counters[1:], strict=False)]
    assert sum(jumps) == not_sent and max(jumps) >= 6
    text = generate_latest(metrics.registry).decode()
    assert f"can_gateway_stale_commands_skipped_total {float(service.stale_skipped)}" in text
    assert f"stale commands skipped {service.stale_skipped}" in service.status_line()


def test_a_claim_that_left_late_holds_the_commands_250_ms_on_the_wire(model_path):
    """A stall between the start and the first pass of the loop: the first pass decides
    the ticks owed, the claim stands on their clock, but its Address Claimed leaves only
    now; no command may follow it on the bus within 250 ms."""
    channel = f"late-claim-{uuid.uuid4().hex}"
    settings = Settings.model_validate({"bus": {"interface": "virtual", "channel": channel}})
    service = GatewayService(
        settings, build_pipeline(settings, model_path), log=LOG, handle_signals=False
    )
    service.on_ready = lambda: time.sleep(0.4)  # 20 ticks owed at the first pass

    async def main() -> int:
        asyncio.get_running_loop().call_later(1.5, service.stop)
        return await service.run()

    with frames_on(channel) as sent:
        assert asyncio.run(main()) == 0
        time.sleep(0.2)
    claim_t = next(m.timestamp for m in sent if m.arbitration_id == 0x18EEFF80)
    commands = [m for m in sent if e2e.pgn_of(m.arbitration_id) in (0xFF20, 0)]
    assert commands and commands[0].timestamp - claim_t >= 0.25
    assert service.claim_held >= 1
    # nothing but the claim in those 250 ms: the claim-stands DM1 of the owed ticks dropped
    early = [m for m in sent if m.timestamp - claim_t < 0.25]
    assert {m.arbitration_id for m in early} == {0x18EEFF80}
    assert service.tx_drops == {"claim_pending": 1}
    # the claim stood on the tick clock: the held commands were decided (counter advanced)
    assert service.pipeline.counters.commands_held == 2 * 13


def test_a_stop_signal_during_a_stall_comes_before_the_owed_ticks(model_path):
    import os
    import signal

    channel = f"stall-stop-{uuid.uuid4().hex}"
    settings = Settings.model_validate({"bus": {"interface": "virtual", "channel": channel}})
    decided_at: list[float] = []
    service = GatewayService(
        settings,
        build_pipeline(settings, model_path),
        log=LOG,
        on_tick=lambda r: decided_at.append(time.monotonic()),
    )
    marks: dict[str, float] = {}

    def stall_with_a_signal() -> None:
        os.kill(os.getpid(), signal.SIGTERM)
        marks["ticks"] = len(decided_at)
        marks["stall"] = time.monotonic()
        time.sleep(0.3)  # 15 ticks owed when the loop comes back

    async def main() -> int:
        asyncio.get_running_loop().call_later(0.5, stall_with_a_signal)
        return await service.run()

    with frames_on(channel) as sent:
        assert asyncio.run(main()) == 0
        time.sleep(0.1)
    assert marks["ticks"] > 10
    # nothing was decided after the stall: the stop came first
    assert len(decided_at) == marks["ticks"]
    assert all(t < marks["stall"] for t in decided_at)
    # the safe command came next (the first 13 ticks sent none: the J1939 claim)
    assert _command_counters(sent)[-1] == (len(decided_at) - 13) % 16
    db = Codec().db
    # the safe command, then TSC1 with the override off, are the last frames
    assert sent[-1].arbitration_id == 0x0C000080
    engine = db.get_message_by_name("TSC1").decode(bytes(sent[-1].data), decode_choices=False)
    assert engine["EngOverrideCtrlMode"] == 0
    last = db.get_message_by_name("GW_PhaseCommand").decode(
        bytes(sent[-2].data), decode_choices=False
    )
    assert last["Phase"] == 3 and last["RegenEnable"] == 0


def test_a_frame_that_waited_in_the_socket_keeps_its_stamp_another_clocks_gets_ours(model_path):
    # A gateway held up for 2.5 s reads frames the kernel stamped 2.5 s ago: their stamps
    # are right. Putting our time on them made them newer than frames that kept theirs.
    settings = Settings.model_validate({"bus": {"interface": "virtual", "channel": "unused"}})
    now = [1000.0]
    stamps: list[float] = []
    service = GatewayService(
        settings,
        build_pipeline(settings, model_path),
        log=LOG,
        handle_signals=False,
        clock=lambda: now[0],
        recorder=lambda f: stamps.append(f.t),
    )
    frame_id = Codec().frame_id("WL_Hydraulics")
    for stamp in (997.5, 998.0, 5.0, 1003.0):  # waited; waited; seconds since boot; ahead
        service._push(
            can.Message(
                timestamp=stamp, arbitration_id=frame_id, data=bytes(8), is_extended_id=True
            )
        )
    service._drain()
    assert stamps == [997.5, 998.0, 1000.0, 1000.0]
    assert service.restamped == 2


def test_y_cycles_reach_the_metrics() -> None:
    """The pipeline's cycle count as a counter, each completed cycle's time in the histogram
    (an untimed one, closed by a gap, is not observed)."""
    from types import SimpleNamespace

    from prometheus_client import generate_latest

    from can_gateway.core.contracts import Event
    from can_gateway.gateway.pipeline import PipelineCounters
    from can_gateway.live.metrics import Metrics

    metrics = Metrics()
    counters = PipelineCounters()
    counters.y_cycles = 3
    pipeline = SimpleNamespace(
        counters=counters,
        ood_active=False,
        node=None,
        regen_account=SimpleNamespace(total_energy_j=0.0, cycle_energy_j=0.0),
    )
    metrics.sync(pipeline)  # type: ignore[arg-type]
    metrics.sync(pipeline)  # type: ignore[arg-type]  (a delta: counted once)
    for cycle_s in (31.5, 42.0, None):
        metrics.on_event(Event(1.0, "y_cycle", {"cycle_s": cycle_s}))
    metrics.on_event(Event(1.0, "bus_fault", {"cycle_s": 99.0}))
    text = generate_latest(metrics.registry).decode()
    samples = {
        line.split(" ")[0]: float(line.split(" ")[1])
        for line in text.splitlines()
        if line and not line.startswith("#")
    }
    assert samples["can_gateway_y_cycles_total"] == 3
    assert samples["can_gateway_y_cycle_seconds_count"] == 2
    assert samples["can_gateway_y_cycle_seconds_sum"] == 73.5
    assert samples['can_gateway_y_cycle_seconds_bucket{le="35.0"}'] == 1
