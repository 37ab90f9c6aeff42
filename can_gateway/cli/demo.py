"""`can-gateway demo`: the simulated machine and the gateway on a python-can virtual bus.

No hardware: a MachinePlayer thread plays simulated Y cycles (WL_Hydraulics +
WL_Drive every 20 ms) onto a virtual bus; the real service reads them, decides
and sends GW_PhaseCommand back. A terminal view redraws with plain ANSI codes
(one line per phase change when the output is not a terminal). At the end: the
phase sequence seen and the accuracy against the simulation's own truth.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import IO, Any

from can_gateway.analysis.truth import TruthLog
from can_gateway.core.contracts import Decision
from can_gateway.gateway.pipeline import TickResult

HELP = "simulated machine + gateway on a virtual bus, live view; no hardware needed"
DEMO_INPUT_TIMEOUT_S = 0.25

SHORT = {"travel": "T", "loading": "L", "unloading": "U", "unknown": "?"}
COLOURS = {
    "travel": "\033[32m",
    "loading": "\033[33m",
    "unloading": "\033[36m",
    "unknown": "\033[90m",
}
RESET = "\033[0m"
REDRAW_S = 0.2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, help="seconds to run (default: until Ctrl-C)")
    parser.add_argument("--seed", type=int, default=7, help="simulator seed (default 7)")
    parser.add_argument("--model", help="ONNX model (default: the shipped model)")
    parser.add_argument(
        "--config",
        type=Path,
        help="settings TOML (e.g. a [calibration]); the bus is always the demo's virtual one",
    )
    parser.add_argument(
        "--plain", action="store_true", help="no redrawing view: one line per phase change"
    )


class View:
    def __init__(self, stream: IO[str], plain: bool, service: Any, started: float) -> None:
        self.stream = stream
        self.plain = plain
        self.service = service
        self.started = started
        self.last: Decision | None = None
        self.strip: list[str] = []
        self.sequence: list[str] = []
        self.regen_ticks = 0
        self.ticks = 0
        self._next_draw = 0.0
        self._drawn_lines = 0
        self.decisions: list[tuple[float, str]] = []

    def on_tick(self, result: TickResult) -> None:
        d = result.decision
        self.ticks += 1
        self.regen_ticks += bool(d.regen)
        self.decisions.append((d.t, d.phase))
        self.strip.append(SHORT[d.phase])
        if len(self.strip) > 60:
            del self.strip[0]
        if not self.sequence or self.sequence[-1] != d.phase:
            self.sequence.append(d.phase)
            if self.plain:
                elapsed = time.monotonic() - self.started
                print(
                    f"{elapsed:6.2f} s  phase {d.phase:<9} confidence {d.confidence:.2f}  regen {int(d.regen)}  fault {d.fault or '-'}",
                    file=self.stream,
                    flush=True,
                )
        self.last = d
        now = time.monotonic()
        if not self.plain and now >= self._next_draw:
            self._next_draw = now + REDRAW_S
            self.draw()

    def draw(self) -> None:
        d = self.last
        if d is None:
            return
        c = self.service.pipeline.counters
        colour = COLOURS[d.phase]
        bar = "#" * int(round(20 * d.confidence))
        lines = [
            f"can-gateway demo   {time.monotonic() - self.started:6.1f} s   (Ctrl-C ends)",
            f"phase       {colour}{d.phase:<10}{RESET} model says {d.raw_phase:<10}",
            f"confidence  {d.confidence:.2f} [{bar:<20}]",
            f"regen       {'ON ' if d.regen else 'off'}   fault {d.fault or '-':<16}",
            f"last 1.2 s  {''.join(self.strip)}",
            f"frames in {c.frames_in}  accepted {c.frames_accepted}  rejected {sum(c.rejected.values())}  "
            f"commands {c.frames_out}  queue drops {self.service.queue_drops}",
        ]
        out = ""
        if self._drawn_lines:
            out += f"\033[{self._drawn_lines}F"
        out += "".join(f"\033[2K{line}\n" for line in lines)
        self.stream.write(out)
        self.stream.flush()
        self._drawn_lines = len(lines)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import io

    import can

    from can_gateway.cli import CliError, settings_or_error
    from can_gateway.gateway.runtime import StartupError, build_pipeline
    from can_gateway.live.service import GatewayService
    from can_gateway.logs import configure_logging
    from can_gateway.sim.player import MachinePlayer, endless_cycles

    if args.duration is not None and not args.duration > 0:
        raise CliError("--duration must be > 0 seconds")
    channel = f"can-gateway-demo-{os.getpid()}"
    overrides = {
        "bus": {"interface": "virtual", "channel": channel},
        # The simulated machine is a thread of this process: when the host stalls
        # (a shared box stalls a thread for 20-90 ms now and then, measured) the machine
        # falls silent with it, which a real ECU would not. The demo tolerates that much;
        # `run` keeps the 60 ms that a real bus needs.
        "gateway": {"input_timeout_s": DEMO_INPUT_TIMEOUT_S},
    }
    # Only the file: the service's CAN_GATEWAY_* environment is not the demo's.
    settings = settings_or_error(args.config, environ={}, overrides=overrides)
    try:
        pipeline = build_pipeline(settings, args.model)
    except StartupError as exc:
        raise CliError(f"{exc} (train one with `can-gateway train`, or pass --model)") from None
    log_buffer = io.StringIO()  # warnings would tear the live view; printed at the end
    log = configure_logging("warning", "console", log_buffer)

    stream = sys.stdout
    plain = args.plain or not stream.isatty()
    started = time.monotonic()
    service = GatewayService(
        settings, pipeline, log=log, on_ready=lambda: None, on_progress=lambda: None
    )
    view = View(stream, plain, service, started)
    service.on_tick = view.on_tick

    truth = TruthLog(endless_cycles(args.seed, t0=time.time()))
    machine_bus = can.Bus(interface="virtual", channel=channel)
    player = MachinePlayer(machine_bus, truth)

    async def main() -> int:
        if args.duration is not None:
            asyncio.get_running_loop().call_later(args.duration, service.stop)
        return await service.run()

    if plain:
        print(
            f"can-gateway demo: simulated machine (seed {args.seed}) and gateway on virtual bus {channel!r}",
            file=stream,
        )
    player.start()
    try:
        status = asyncio.run(main())
    except KeyboardInterrupt:
        status = 0
    finally:
        player.stop()
        machine_bus.shutdown()
    if not plain:
        view.draw()
    print_summary(view, service, truth, pipeline.period, stream)
    warnings = log_buffer.getvalue().strip()
    if warnings:
        print("log:\n" + warnings, file=sys.stderr)
    return status


def print_summary(
    view: View, service: Any, truth: TruthLog, period: float, stream: IO[str]
) -> None:
    from can_gateway.core.signals import Phase

    c = service.pipeline.counters
    seconds = view.ticks * period
    print("", file=stream)
    print(
        f"demo summary: {seconds:.1f} s, {view.ticks} decisions, {c.frames_out} commands sent",
        file=stream,
    )
    sequence = " -> ".join(view.sequence[:40]) + (" -> ..." if len(view.sequence) > 40 else "")
    print(f"phases seen ({max(len(view.sequence) - 1, 0)} changes): {sequence}", file=stream)
    matched = correct = matched_valid = correct_valid = 0
    seen_valid = False
    for t, phase in view.decisions:
        k = truth.phase_at(t, period)
        if k is None:
            continue
        ok = phase == Phase(k).label
        matched += 1
        correct += ok
        seen_valid = seen_valid or phase != "unknown"
        if seen_valid:
            matched_valid += 1
            correct_valid += ok
    if matched:
        after = (
            f", {100 * correct_valid / matched_valid:.1f} % after start-up" if matched_valid else ""
        )
        print(
            f"accuracy against the simulation's truth: {100 * correct / matched:.1f} % of {matched} decisions{after}",
            file=stream,
        )
    print(
        f"regeneration enabled {100 * view.regen_ticks / max(view.ticks, 1):.1f} % of the time",
        file=stream,
    )
    rejected = ", ".join(f"{k} {v}" for k, v in sorted(c.rejected.items())) or "none"
    print(
        f"frames: {c.frames_in} in, {c.frames_accepted} accepted, rejected: {rejected}; queue drops {service.queue_drops}",
        file=stream,
    )
