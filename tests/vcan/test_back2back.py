"""One test body, two buses: python-can's virtual bus (unit suite, any host) and
kernel SocketCAN on vcan0 (in the VM), as python-can's test/back2back_test.py does.

The body runs the real GatewayService on the bus while a scripted machine
sends both input messages every 20 ms plus frames the gateway must not take,
and a third party records what the gateway sends. On the virtual bus python-can
filters in software; on vcan0 the kernel applies the same acceptance filters.
The verdicts must not depend on which.
"""

from __future__ import annotations

import asyncio
import collections
import io
import itertools
import os
import threading
import time
import uuid
from pathlib import Path

import can
import pytest
from gateway_fixtures import cycle_signals, frames_from_signals, make_tiny_model

from can_gateway.codec.dbc import Codec
from can_gateway.config import Settings
from can_gateway.core import e2e
from can_gateway.core.contracts import Decoded, Frame
from can_gateway.gateway.runtime import build_pipeline
from can_gateway.live.service import GatewayService
from can_gateway.logs import configure_logging
from can_gateway.replay import replay_frames

from .conftest import IN_VM, SLOW

MACHINE_SECONDS = 4.0
# Frames of other ECUs on the same bus: a J1939 engine message and an 11-bit id.
FOREIGN = ((0x0CF00400, True), (0x123, False))


@pytest.fixture(scope="module")
def model_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    prepared = os.environ.get("VCAN_DATA")
    if prepared and (Path(prepared) / "tiny.onnx").exists():
        return Path(prepared) / "tiny.onnx"  # built on the host: onnx is slow to import in the VM
    return make_tiny_model(tmp_path_factory.mktemp("model"))


@pytest.fixture(
    params=[
        pytest.param("virtual", id="virtual"),
        pytest.param("socketcan", id="socketcan-vcan0", marks=pytest.mark.vcan),
    ]
)
def bus_settings(request: pytest.FixtureRequest) -> Settings:
    if request.param == "virtual" and IN_VM:
        pytest.skip("the VM run is for SocketCAN; the virtual bus runs in the unit suite")
    channel = "vcan0" if request.param == "socketcan" else f"b2b-{uuid.uuid4().hex}"
    # The emulated VM cannot keep a 20 ms cadence: both buses get the same
    # tolerant input timeout, so the verdicts stay comparable.
    return Settings.model_validate(
        {
            "bus": {"interface": request.param, "channel": channel},
            "gateway": {"input_timeout_s": 0.5},
        }
    )


class Machine(threading.Thread):
    """Sends the prepared frames on their 20 ms schedule, interleaved with foreign frames."""

    def __init__(self, bus: can.BusABC, frames: list[Frame]) -> None:
        super().__init__(daemon=True)
        self.bus = bus
        self.frames = frames
        self.sent: list[tuple[int, bytes]] = []

    def run(self) -> None:
        start = time.monotonic()
        t0 = self.frames[0].t
        for n, frame in enumerate(self.frames):
            time.sleep(max(0.0, start + (frame.t - t0) - time.monotonic()))
            self.bus.send(can.Message(arbitration_id=frame.can_id, data=frame.data))
            self.sent.append((frame.can_id, frame.data))
            if n % 20 == 0:
                for can_id, extended in FOREIGN:
                    self.bus.send(
                        can.Message(
                            arbitration_id=can_id, is_extended_id=extended, data=b"\x00" * 8
                        )
                    )


def test_gateway_back_to_back(bus_settings: Settings, model_path: Path) -> None:
    interface, channel = bus_settings.bus.interface, bus_settings.bus.channel
    codec = Codec()
    signals, _ = cycle_signals(cycles=1, seed=3)
    frames = frames_from_signals(codec, signals[: int(MACHINE_SECONDS / 0.02)])

    received: list[Frame] = []
    live: list[dict] = []
    held: list[bool] = []  # the tick sent no command: the J1939 claim did not stand yet
    service = GatewayService(
        bus_settings,
        build_pipeline(bus_settings, model_path),
        log=configure_logging("warning", "json", io.StringIO()),
        handle_signals=False,
        recorder=received.append,
        on_tick=lambda r: (live.append(r.decision), held.append(r.command is None)),
    )
    start_tick: list[float] = []
    ready = threading.Event()

    def on_ready() -> None:
        start_tick.append(service.driver.next_tick_t)
        ready.set()

    service.on_ready = on_ready
    loop = asyncio.new_event_loop()
    exit_status: list[int] = []
    runner = threading.Thread(
        target=lambda: exit_status.append(loop.run_until_complete(service.run()))
    )

    with (
        can.Bus(interface=interface, channel=channel) as machine_bus,
        can.Bus(interface=interface, channel=channel) as listener,
    ):
        sent: list[can.Message] = []
        notifier = can.Notifier(listener, [sent.append])
        try:
            runner.start()
            assert ready.wait(30 * SLOW), "the service did not get ready"
            machine = Machine(machine_bus, frames)
            machine.start()
            machine.join(60 * SLOW)
            assert not machine.is_alive()
            # A stop is handled before owed work (issue 16): let a gateway that lags behind
            # the machine (an emulated guest does) read every frame before it is stopped.
            deadline = time.monotonic() + 30 * SLOW
            while len(received) < len(machine.sent) and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)  # the ticks after the machine's last frame
        finally:
            loop.call_soon_threadsafe(service.stop)
            runner.join(30 * SLOW)
            time.sleep(0.2)  # the safe command reaches the listener
            notifier.stop()
    loop.close()

    assert exit_status == [0]
    # Every machine frame arrived, in order, byte for byte; no foreign frame got in.
    assert [(f.can_id, f.data) for f in received] == machine.sent
    assert len(machine.sent) == len(frames)

    # Decisions on the 20 ms grid, equal to a replay of exactly what was applied.
    assert len(live) > MACHINE_SECONDS / 0.02
    ts = [d["t"] for d in live]
    # on the absolute 20 ms grid, in order (a stall longer than max_gap_s may skip ahead)
    assert all(abs(t / 0.02 - round(t / 0.02)) < 1e-3 for t in ts)
    steps = [round((b - a) / 0.02) for a, b in itertools.pairwise(ts)]
    assert all(n >= 1 for n in steps) and steps.count(1) >= 0.95 * len(steps)
    outcomes = collections.Counter((d["phase"], d["fault"]) for d in live)
    assert {d["phase"] for d in live} >= {"travel", "loading"}, outcomes
    replayed: list[dict] = []
    replaying = build_pipeline(bus_settings, model_path)
    replay_frames(
        replaying,
        received,
        on_decision=replayed.append,
        start_t=start_tick[0] - 0.02,
    )
    # replay stops at the last frame; live ticked on for the 0.3 s after it
    # (it waited for the gateway to read every frame, so count the ticks up to the last frame;
    # the last supervisor-lag samples before it are decided only by ticks after it)
    up_to_last_frame = sum(d["t"] <= received[-1].t for d in live)
    lag = replaying.supervisor.lag_samples
    assert up_to_last_frame - lag <= len(replayed) <= len(live)
    assert live[: len(replayed)] == replayed

    # What a third party on the bus reads: the gateway's J1939 Address Claimed first; no
    # command in the first ticks until the claim stands (250 ms), then one protected command
    # per tick, then the safe one; after a hold-up of the (emulated) host, the owed ticks'
    # stale commands are not sent (counted), and the E2E counter jumps over them.
    ours = [m for m in sent if m.arbitration_id & 0xFF == 0x80]
    assert ours[0].arbitration_id == 0x18EEFF80
    commands = [m for m in sent if e2e.pgn_of(m.arbitration_id) == codec.pgn("GW_PhaseCommand")]
    assert commands[0].timestamp - ours[0].timestamp >= 0.25
    n_held = sum(held)
    assert n_held >= 13 and held[:n_held] == [True] * n_held  # the claim's ticks, first
    assert len(commands) + service.stale_skipped + service.claim_held == len(live) - n_held + 1
    decoded = [codec.decode(m.arbitration_id, bytes(m.data)) for m in commands]
    assert all(isinstance(d, Decoded) for d in decoded)
    counters = [d.counter for d in decoded if isinstance(d, Decoded)]
    steps = [e2e.counter_delta(a, b) for a, b in itertools.pairwise(counters)]
    gaps = [b.timestamp - a.timestamp for a, b in itertools.pairwise(commands)]
    # a step of 0 between frames 100 ms or more apart is the 4-bit counter wrapping over 15
    # skipped commands (a frame after a stall leaves late, so 16 ticks may take < 320 ms)
    steps = [n + 16 if n == 0 and g >= 5 * 0.02 else n for n, g in zip(steps, gaps, strict=True)]
    skipped = service.stale_skipped + service.claim_held
    assert all(n >= 1 for n in steps) and sum(n - 1 for n in steps) <= skipped
    phases = {0: "travel", 1: "loading", 2: "unloading", 3: "unknown"}
    sent_phases = [phases[int(d.values["Phase"])] for d in decoded[:-1] if isinstance(d, Decoded)]
    live_phases = iter(d["phase"] for d in live[n_held:])
    assert all(p in live_phases for p in sent_phases)  # in order, a subsequence of the ticks
    if skipped == 0:
        assert sent_phases == [d["phase"] for d in live[n_held:]]
    last = decoded[-1]
    assert isinstance(last, Decoded)
    assert last.values["Phase"] == 3 and last.values["RegenEnable"] == 0
