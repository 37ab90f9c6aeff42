"""Live runs on python-can's virtual bus: machine + background traffic in, latency and CPU out.

One run: a fresh virtual channel; the gateway under test (the real
GatewayService on its own asyncio thread, or the naive loop); the simulated
machine (MachinePlayer, 50 Hz, WL_Hydraulics ~1 ms and WL_Drive ~6 ms after
each sample) and background traffic (29-bit, 8-byte frames of other J1939
PGNs at a fixed rate) sent from one traffic bus. Everything is in one
process: the virtual bus only exists in-process, so the load generators
share the interpreter (and its GIL) with the gateway, as a worst case.

Latency: the virtual bus stamps each frame when it is sent. The command's
stamp (as the traffic bus receives it) minus the send instant of the last
machine frame before it: the frame that completed the sample, since both
gateways decide as soon as a sample is complete. CPU: user + system time of
the gateway's own threads (/proc/self/task), over the measured stretch.
"""

from __future__ import annotations

import asyncio
import io
import math
import os
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

# Classic CAN at 100 % load, 29-bit identifier, 8 data bytes (issue 9's figures).
FULL_BUS_1M_FPS = 7600.0
FULL_BUS_250K_FPS = 1850.0
MACHINE_FPS = 100.0  # two machine messages every 20 ms
WARMUP_S = 1.0  # window fill and thread start-up are not measured

# J1939 PGNs other ECUs send (EEC1, EEC2, ET1, CCVS, LFE, fuel, ...), from a few source addresses.
_BACKGROUND_PGNS = (0xF004, 0xF003, 0xFEEE, 0xFEF1, 0xFEF2, 0xFEE9, 0xFEEF, 0xFEF5, 0xF001, 0xFE6C)
_BACKGROUND_SAS = (0x00, 0x0B, 0x17, 0x31)


def background_ids() -> list[int]:
    return [(6 << 26) | (pgn << 8) | sa for pgn in _BACKGROUND_PGNS for sa in _BACKGROUND_SAS]


class BackgroundTraffic:
    """Sends `fps` frames a second on `bus` in 1 ms bursts, on absolute deadlines."""

    def __init__(self, bus: Any, fps: float) -> None:
        import can

        self.bus = bus
        self.fps = fps
        self.sent = 0
        self.elapsed_s = 0.0
        self._messages = [
            can.Message(arbitration_id=i, is_extended_id=True, data=bytes([k % 256] * 8))
            for k, i in enumerate(background_ids())
        ]
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="background-traffic", daemon=True)

    def start(self) -> BackgroundTraffic:
        if self.fps > 0:
            self.thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self.thread.is_alive():
            self.thread.join(2.0)

    @property
    def achieved_fps(self) -> float:
        return self.sent / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def _run(self) -> None:
        messages, n = self._messages, len(self._messages)
        send = self.bus.send
        start = time.perf_counter()
        while not self._stop.is_set():
            now = time.perf_counter()
            due = int((now - start) * self.fps)
            # a generator that falls behind does not burst to catch up: it shows as a lower rate
            for _ in range(min(due - self.sent, int(self.fps * 0.005) + 1)):
                send(messages[self.sent % n])
                self.sent += 1
            self.elapsed_s = time.perf_counter() - start
            time.sleep(0.001)


def _thread_cpu_s(native_ids: list[int]) -> float:
    """CPU seconds of these threads: schedstat's nanoseconds on the CPU where the kernel
    has them, else stat's utime + stime in clock ticks (10 ms: a short run of a thread
    that is mostly asleep reads 0 there)."""
    ticks = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for tid in native_ids:
        task = Path(f"/proc/self/task/{tid}")
        try:
            total += int((task / "schedstat").read_text().split()[0]) / 1e9
            continue
        except (OSError, ValueError, IndexError):
            pass
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / ticks  # utime, stime
    return total


@dataclass
class LiveRun:
    kind: str  # "gateway" or "naive"
    background_fps_requested: float
    background_fps: float  # achieved
    duration_s: float
    latencies_us: list[float] = field(default_factory=list)
    # gateway: 20 ms periods of the window in which the machine completed a sample, and how
    # many of those periods' ticks sent a command, counted by tick once the gateway caught up;
    # naive/echo (answer each sample): samples sent and commands stamped within the window
    commands: int = 0
    samples: int = 0
    machine_frames_sent: int = 0
    machine_frames_lost: int = 0
    cpu_percent: float = 0.0
    deadline_commands: int = 0  # commands that answered no new machine frame
    early_tick_fraction: float = float("nan")  # gateway: ticks run on a completed sample

    def percentile(self, q: float) -> float:
        return float(np.percentile(self.latencies_us, q)) if self.latencies_us else float("nan")

    @property
    def total_fps(self) -> float:
        return self.background_fps + MACHINE_FPS

    @property
    def kept_up(self) -> bool:
        """No machine frame lost, a command for (nearly) every sample, the rate really offered."""
        return (
            self.machine_frames_lost == 0
            and self.samples > 0
            and self.commands >= self.samples - 2
            and self.background_fps >= 0.97 * self.background_fps_requested
        )


def command_latencies(
    machine: list[tuple[float, int]], commands: list[float], since: float
) -> tuple[list[float], int]:
    """Command stamp minus the send instant of the last machine frame before it, in us.

    A command with no machine frame since the previous command answers no frame (a
    deadline tick while the machine's sender thread was held up): not counted, but
    returned as the second value.
    """
    times = np.array([t for t, _ in machine])
    out = []
    unanswered = 0
    previous = -1
    for c in commands:
        if c < since:
            continue
        i = int(np.searchsorted(times, c)) - 1
        if i < 0 or i == previous:
            unanswered += 1
            continue
        previous = i
        out.append((c - times[i]) * 1e6)
    return out, unanswered


_MACHINES: dict[int, Any] = {}


def _machine(seed: int) -> Any:
    """Two simulated Y cycles (about 80 s, looped), simulated once per process."""
    if seed not in _MACHINES:
        from can_gateway.sim.simulate import simulate

        _MACHINES[seed] = simulate(2, seed)
    return _MACHINES[seed]


def run_live(
    kind: str,
    background_fps: float,
    duration_s: float,
    *,
    model: str | Path | None = None,
    seed: int = 11,
    warmup_s: float = WARMUP_S,
) -> LiveRun:
    """One measured run of `kind` for `duration_s` after the warm-up.

    "gateway": the real service; "naive": the reference loop; "echo": a loop that
    answers each completed sample at once without decoding: the floor this box
    and this harness set (thread wake-ups, the GIL, the virtual bus).
    """
    import can

    from can_gateway.sim.player import MachinePlayer

    channel = f"bench-{uuid.uuid4().hex}"
    traffic_bus = can.Bus(interface="virtual", channel=channel)
    machine_sent: list[tuple[float, int]] = []

    def stamp(can_id: int, data: bytes) -> bytes:
        machine_sent.append((time.time(), can_id))
        return data

    before = {t.ident for t in threading.enumerate()}
    service: Any = None
    naive: Any = None
    ticks_run: list[tuple[float, bool]] = []  # gateway: (decision's sample time, command sent)
    loop_box: list[asyncio.AbstractEventLoop] = []
    gateway_thread: threading.Thread | None = None
    if kind == "gateway":
        from can_gateway.config import Settings
        from can_gateway.gateway.runtime import build_pipeline
        from can_gateway.live.service import GatewayService
        from can_gateway.logs import configure_logging

        settings = Settings.model_validate({"bus": {"interface": "virtual", "channel": channel}})
        service = GatewayService(
            settings,
            build_pipeline(settings, model),
            log=configure_logging("error", "json", io.StringIO()),
            handle_signals=False,
            on_tick=lambda r: ticks_run.append((r.decision.t, r.command is not None)),
        )

        def serve() -> None:
            async def main() -> int:
                loop_box.append(asyncio.get_running_loop())
                return await service.run()

            asyncio.run(main())

        gateway_thread = threading.Thread(target=serve, name="gateway", daemon=True)
        gateway_thread.start()
        deadline = time.monotonic() + 10
        while not service.ready and time.monotonic() < deadline:
            time.sleep(0.01)
    elif kind == "echo":
        from can_gateway.bench.naive import EchoGateway, NaiveLoop

        naive_bus = can.Bus(interface="virtual", channel=channel)
        naive = NaiveLoop(naive_bus, EchoGateway()).start()
    elif kind == "naive":
        from can_gateway.bench.naive import NaiveGateway, NaiveLoop
        from can_gateway.paths import default_model

        naive_bus = can.Bus(interface="virtual", channel=channel)
        naive = NaiveLoop(naive_bus, NaiveGateway(model or default_model())).start()
    else:
        raise ValueError(f"unknown pipeline {kind!r}")

    player = MachinePlayer(traffic_bus, _machine(seed), loop=True, frame_hook=stamp)
    background = BackgroundTraffic(traffic_bus, background_fps)
    time.sleep(0.2)  # the gateway's threads are up: what is new now is the gateway
    mine = [
        t.native_id
        for t in threading.enumerate()
        if t.ident not in before and t.native_id is not None
    ]
    player.start()
    background.start()
    time.sleep(warmup_s)
    measured_from = time.time()
    cpu0, wall0 = _thread_cpu_s(mine), time.perf_counter()
    time.sleep(duration_s)
    cpu1, wall1 = _thread_cpu_s(mine), time.perf_counter()
    measured_to = time.time()
    background.stop()
    player.stop()
    time.sleep(0.1)  # the last commands land
    if service is not None:
        # A gateway held up by the host at the window's end still owes those ticks; one more
        # than a second behind has not kept up, and its missing commands count against it.
        catch_up = time.monotonic() + 1.0
        while (not ticks_run or ticks_run[-1][0] < measured_to) and time.monotonic() < catch_up:
            time.sleep(0.01)
        loop_box[0].call_soon_threadsafe(service.stop)
        assert gateway_thread is not None
        gateway_thread.join(5.0)
        counters = service.pipeline.counters
        received = counters.frames_accepted
        lost = player.frames_sent - received + service.queue_drops
    else:
        naive.stop()
        naive.bus.shutdown()
        lost = player.frames_sent - naive.gateway.decoded
    command_stamps = []
    while True:
        msg = traffic_bus.recv(0)
        if msg is None:
            break
        command_stamps.append(msg.timestamp)
    traffic_bus.shutdown()
    in_window = [c for c in command_stamps if measured_from <= c <= measured_to]
    latencies, unanswered = command_latencies(machine_sent, in_window, measured_from)
    early = float("nan")
    if service is not None and service.pipeline.counters.ticks:
        early = service.driver.early_ticks / service.pipeline.counters.ticks
    # the second frame of each sample completes it (the player sends both, nothing dropped)
    completed = [t for t, _ in machine_sent[1::2] if measured_from <= t <= measured_to]
    if service is not None:
        # The gateway answers per 20 ms tick, by design. After a host stall the in-process
        # machine sends the samples it owes in a burst, several in one period: one tick
        # answers them all. Per sent sample, that read as 0.7 commands per sample.
        period = service.pipeline.period
        # a tick's decision is about the sample of its period, decision_lag_s - period before
        # the period's start (look-ahead and the supervisor's lag)
        behind = service.pipeline.decision_lag_s - period
        periods = {math.floor(t / period) for t in completed}
        answered = {round((t + behind) / period) for t, sent in list(ticks_run) if sent}
        samples, commands = len(periods), len(periods & answered)
    else:
        samples, commands = len(completed), len(in_window)
    return LiveRun(
        kind=kind,
        background_fps_requested=background_fps,
        background_fps=background.achieved_fps,
        duration_s=duration_s,
        latencies_us=latencies,
        commands=commands,
        samples=samples,
        machine_frames_sent=player.frames_sent,
        machine_frames_lost=max(0, lost),
        cpu_percent=100.0 * (cpu1 - cpu0) / (wall1 - wall0),
        deadline_commands=unanswered,
        early_tick_fraction=early,
    )
