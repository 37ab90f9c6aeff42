"""`can-gateway replay LOG`: the live pipeline over a bus log, on the log's clock.

Argument parsing and printing only; the replay itself is can_gateway.replay,
the truth it is scored against (`--truth`) can_gateway.analysis.truth.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

from can_gateway.analysis.truth import TruthError, read_truth, score_against_truth
from can_gateway.cli import add_log_argument
from can_gateway.core.contracts import Decision
from can_gateway.gateway.pipeline import Pipeline
from can_gateway.replay import ENGINES, READERS, ReplayStats, pipeline_for, replay_log

HELP = "run the live pipeline over a bus log (candump -L .log, .asc, .blf, .trc, ... )"

PROGRESS_MIN_BYTES = 4 << 20  # show progress only for logs of some size
# Events printed after the summary: the J1939 claim adds two at the start (claiming, claim
# stands), which must not push a damaged log's own events out of view.
EVENTS_SHOWN = 30


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_log_argument(parser)
    parser.add_argument(
        "--reader",
        choices=READERS,
        default="arrays",
        help="arrays: a candump log read as arrays (fastest); frames: frame by frame, the code"
        " live runs (both give the same decisions and commands)",
    )
    # The first names of the two readers (batch = arrays, stream = frames) still work.
    parser.add_argument(
        "--engine",
        dest="reader",
        choices=ENGINES,
        default=argparse.SUPPRESS,
        help=argparse.SUPPRESS,
    )
    parser.add_argument(
        "--realtime",
        action="store_true",
        help="keep the log's original timing (read frame by frame, paced)",
    )
    parser.add_argument("--out", type=Path, help="write the decisions as JSON Lines")
    parser.add_argument(
        "--tx-log",
        type=Path,
        help="write every frame the gateway would send (candump -L, log clock)",
    )
    parser.add_argument(
        "--model", help="ONNX model (its .onnx.json sidecar beside it); default: the shipped model"
    )
    parser.add_argument("--config", type=Path, help="settings TOML (same file as `run`)")
    parser.add_argument(
        "--truth", type=Path, help="truth.csv of a simulated log: print accuracy against it"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress, no summary")


def _progress(total: int, quiet: bool) -> tuple[list[int], Callable[[], None], Callable[[], None]]:
    """A byte counter the reader advances, plus update/close callbacks (tqdm if installed)."""
    counter = [0]
    if quiet or total < PROGRESS_MIN_BYTES:
        return counter, lambda: None, lambda: None
    try:
        from tqdm import tqdm
    except ImportError:
        state = {"next": 0.0}

        def update() -> None:
            now = time.monotonic()
            if now >= state["next"]:
                state["next"] = now + 1.0
                print(
                    f"\rreplay: {100.0 * counter[0] / total:5.1f} %",
                    end="",
                    file=sys.stderr,
                    flush=True,
                )

        return counter, update, lambda: print("", file=sys.stderr)
    bar = tqdm(
        total=total,
        unit="B",
        unit_scale=True,
        desc="replay",
        file=sys.stderr,
        leave=False,
        mininterval=0.5,
    )

    def update_bar() -> None:
        bar.update(counter[0] - bar.n)

    return counter, update_bar, bar.close


def run(args: argparse.Namespace) -> int:
    from can_gateway.adapters.logfile import CandumpWriter, LogFormatError
    from can_gateway.cli import CliError, settings_or_error
    from can_gateway.gateway.runtime import StartupError

    settings = settings_or_error(args.config)
    if not args.log.is_file():
        raise CliError(f"{args.log}: no such log file")
    try:
        pipeline = pipeline_for(settings, args.model, args.reader)
    except StartupError as exc:
        raise CliError(str(exc)) from None

    out: IO[str] | None = None
    tx: CandumpWriter | None = None
    try:
        truth = read_truth(args.truth) if args.truth else None
    except TruthError as exc:
        raise CliError(str(exc)) from None
    phases_seen: list[tuple[float, str]] = []
    try:
        out = args.out.open("w", encoding="utf-8", buffering=1 << 16) if args.out else None
        tx = CandumpWriter(args.tx_log) if args.tx_log else None
    except OSError as exc:
        raise CliError(f"cannot write output: {exc}") from None

    write = out.write if out is not None else None

    size = args.log.stat().st_size
    progress, update, close_progress = _progress(size, args.quiet)
    shows_progress = not args.quiet and size >= PROGRESS_MIN_BYTES
    seen = [0]

    def on_decision(d: Decision) -> None:
        if write is not None:
            write(d.line())
        if truth is not None:
            phases_seen.append((d.t, d.phase))
        if shows_progress:
            seen[0] += 1
            if seen[0] % 4096 == 0:
                update()

    notes: list[str] = []  # a cut recording, read up to the cut (adapters/logfile.py)
    try:
        stats = replay_log(
            pipeline,
            args.log,
            reader=args.reader,
            on_decision=on_decision,
            on_command=tx.write if tx is not None else None,
            realtime=args.realtime,
            progress=progress if shows_progress else None,
            notes=notes,
        )
    except LogFormatError as exc:
        raise CliError(str(exc)) from None
    finally:
        close_progress()
        if out is not None:
            out.close()
        if tx is not None:
            tx.close()

    for note in notes:
        print(f"replay: warning: {note}", file=sys.stderr)
    if not args.quiet:
        print_summary(pipeline, stats, sys.stdout)
        if truth is not None:
            score = score_against_truth(phases_seen, truth[0], truth[1], pipeline.period)
            print(
                f"against truth: accuracy {100 * score['accuracy']:.2f} % over {score['matched']} of "
                f"{score['truth_samples']} samples, direct loading<->unloading switches: {score['direct_switches']}"
            )
    return 0


def print_summary(pipeline: Pipeline, stats: ReplayStats, stream: IO[str]) -> None:
    c = pipeline.counters
    rejected = sum(c.rejected.values())
    print(
        f"frames: {c.frames_in} in, {c.frames_accepted} accepted, {rejected} rejected, {c.error_frames} error frames",
        file=stream,
    )
    for reason, n in sorted(c.rejected.items(), key=lambda kv: -kv[1]):
        print(f"  rejected {reason}: {n}", file=stream)
    print(
        f"decisions: {stats.decisions} ({c.predictions} model runs), commands: {stats.commands}",
        file=stream,
    )
    node = pipeline.node
    if node is not None:
        address = node.address
        print(
            f"j1939: {c.network_in} network frames in, {stats.network} sent, "
            f"{c.commands_held} commands held back, "
            f"address {'none' if address is None else f'{address:#04x}'} ({node.state.value})",
            file=stream,
        )
    total = sum(c.phase_ticks.values()) or 1
    parts = [
        f"{name} {n * pipeline.period:.1f} s ({100 * n / total:.1f} %)"
        for name, n in sorted(c.phase_ticks.items(), key=lambda kv: -kv[1])
    ]
    print("time per phase: " + ", ".join(parts), file=stream)
    if pipeline.ood_guard is not None:
        ood = c.out_of_distribution
        print(
            f"out of distribution: {ood} decisions ({100 * ood / total:.1f} %), "
            "phase unknown and no regeneration while so",
            file=stream,
        )
    speed = stats.log_s / stats.wall_s if stats.wall_s > 0 else float("inf")
    print(
        f"log {stats.log_s:.1f} s replayed in {stats.wall_s:.2f} s: {speed:.0f}x real time",
        file=stream,
    )
    # as fleet counts them: every cycle whose unloading was seen, the last one included
    completed = pipeline.cycles.completed
    if completed:
        timed = [
            e.detail["cycle_s"]
            for e in stats.events
            if e.name == "y_cycle" and e.detail["cycle_s"] is not None
        ]
        mean = f", mean cycle time {sum(timed) / len(timed):.1f} s" if timed else ""
        print(f"Y cycles: {completed}{mean}", file=stream)
    # one y_cycle event per cycle: counted above, not listed, so the faults stay in view
    shown = [e for e in stats.events if e.name != "y_cycle"]
    for event in shown[:EVENTS_SHOWN]:
        print(f"event at {event.t:.3f}: {event.name} {event.detail}", file=stream)
