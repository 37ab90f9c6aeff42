"""Replay: a bus log's frames through a Pipeline on the log's clock (a library feature).

What belongs here: choosing the engine (`replay_log`: the array reader of
replay/arrays.py for candump logs, the frame reader otherwise or on request),
feeding recorded frames through the TickDriver with or without pacing
(`replay_frames`, the frame reader), handing results to the caller in one
way for both (`ResultSink`), and the decisions-JSONL line. Used by `replay`,
`evaluate`, `label` (through log_samples), the bench and the tests;
cli/replay.py only parses arguments and prints.
"""

from __future__ import annotations

import gc
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from can_gateway.core.contracts import Decision

if TYPE_CHECKING:
    from can_gateway.config import Settings
    from can_gateway.core.contracts import Event, Frame
    from can_gateway.gateway.pipeline import Pipeline, TickResult
    from can_gateway.gateway.ticks import TickDriver
    from can_gateway.replay.candump_arrays import FrameArrays

# How a log is read: `arrays` (the whole candump log as arrays, checked in bulk: replay/
# arrays.py) or `frames` (frame by frame through the code live runs). The same decisions
# and commands either way. The first names they had, `batch` and `stream`, still work.
READERS = ("arrays", "frames")
READER_ALIASES = {"batch": "arrays", "stream": "frames"}
ENGINES = READERS + tuple(READER_ALIASES)  # every name a user may give

# Windows scored per model call when replaying as fast as possible; the decisions are
# those of one call per tick (the pipeline's two-stage tick), only cheaper.
REPLAY_BATCH = 256
# GIL switch interval while a scorer thread runs beside the replay: the scorer wants the
# GIL back for a moment after each batch, and at Python's default (5 ms) it waits up to
# that long while this thread prepares ticks. 0.5 ms: 5 % faster replay, same decisions.
OVERLAP_SWITCH_INTERVAL_S = 0.0005


@dataclass
class ReplayStats:
    decisions: int = 0
    commands: int = 0  # GW_PhaseCommand frames
    engine_commands: int = 0  # TSC1 frames (each right after its tick's GW_PhaseCommand)
    network: int = 0  # the J1939 node's frames (Address Claimed, answers, DM1), before them
    first_t: float | None = None
    last_t: float | None = None
    wall_s: float = 0.0
    events: list[Event] = field(default_factory=list)

    @property
    def log_s(self) -> float:
        if self.first_t is None or self.last_t is None:
            return 0.0
        return self.last_t - self.first_t


def replay_frames(
    pipeline: Pipeline,
    frames: Iterable[Frame],
    *,
    on_decision: Callable[[Decision], None] | None = None,
    on_command: Callable[[float, int, bytes], None] | None = None,
    realtime: bool = False,
    start_t: float | None = None,
    end_t: float | None = None,
    batch: int = 1,
    overlap: bool = False,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> ReplayStats:
    """Feed frames (t, can_id, data, is_extended, is_remote, is_error) through a TickDriver.

    `start_t` anchors the tick grid before the first frame and `end_t` ticks on
    after the last one, to reproduce a live run that ticked before its first
    frame and after its last.
    """
    from can_gateway.gateway.ticks import TickDriver

    driver = TickDriver(pipeline, batch=batch, overlap=overlap)
    if start_t is not None:
        driver.start(start_t)
    switch_interval = sys.getswitchinterval()
    if overlap:
        sys.setswitchinterval(min(switch_interval, OVERLAP_SWITCH_INTERVAL_S))
    try:
        return _replay(
            driver, pipeline, frames, on_decision, on_command, realtime, end_t, sleep, clock
        )
    finally:
        sys.setswitchinterval(switch_interval)


def paced(
    frames: Iterable[Frame],
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> Iterator[Frame]:
    """The frames at the pace of their stamps, from the first one on (as python-can's
    io/player.py MessageSync): each is yielded once the wall clock has caught up with it."""
    wall0 = clock()
    log0: float | None = None
    for frame in frames:
        if log0 is None:
            log0 = frame.t
        ahead = (frame.t - log0) - (clock() - wall0)
        if ahead > 0:
            sleep(ahead)
        yield frame


class ResultSink:
    """Hands TickResults to the caller's callbacks and counts them (both readers)."""

    def __init__(
        self,
        pipeline: Pipeline,
        stats: ReplayStats,
        on_decision: Callable[[Decision], None] | None,
        on_command: Callable[[float, int, bytes], None] | None,
    ) -> None:
        self.lag_s = pipeline.decision_lag_s
        self.stats = stats
        self.on_decision = on_decision
        self.on_command = on_command

    def __call__(self, results: list[TickResult]) -> None:
        stats = self.stats
        on_decision, on_command = self.on_decision, self.on_command
        for r in results:
            stats.decisions += 1
            if on_decision is not None:
                on_decision(r.decision)
            sent_t = round(r.decision.t + self.lag_s, 6)  # its tick
            if r.network:  # the J1939 node's frames of the tick, before its command
                stats.network += len(r.network)
                if on_command is not None:
                    for can_id, data in r.network:
                        on_command(sent_t, can_id, data)
            if r.command is not None:
                stats.commands += 1
                if on_command is not None:
                    on_command(sent_t, r.command[0], r.command[1])
            if r.engine_command is not None:  # TSC1, right after its tick's GW_PhaseCommand
                stats.engine_commands += 1
                if on_command is not None:
                    on_command(sent_t, r.engine_command[0], r.engine_command[1])


def _replay(
    driver: TickDriver,
    pipeline: Pipeline,
    frames: Iterable[Frame],
    on_decision: Callable[[Decision], None] | None,
    on_command: Callable[[float, int, bytes], None] | None,
    realtime: bool,
    end_t: float | None,
    sleep: Callable[[float], None],
    clock: Callable[[], float],
) -> ReplayStats:
    stats = ReplayStats()
    wall0 = clock()
    emit = ResultSink(pipeline, stats, on_decision, on_command)
    for frame in paced(frames, sleep, clock) if realtime else frames:
        if stats.first_t is None:
            stats.first_t = frame.t
        results = driver.frame(frame)
        if results:
            emit(results)
        stats.last_t = frame.t
    if end_t is not None:
        emit(driver.advance(end_t))
    emit(driver.finish())
    stats.wall_s = clock() - wall0
    stats.events = pipeline.drain_events()
    return stats


def reader_name(name: str) -> str:
    """`arrays` or `frames` for any of ENGINES; ValueError for anything else."""
    if name not in ENGINES:
        raise ValueError(f"reader must be one of {READERS}, not {name!r}")
    return READER_ALIASES.get(name, name)


def pipeline_for(settings: Settings, model: str | Path | None, reader: str = "arrays") -> Pipeline:
    """The Pipeline a reader replays with (StartupError as build_pipeline raises it): the
    array reader's builds its windows per batch on arrays (feeds.ArrayFeed) and runs the
    decide stages a kernel restates as compiled kernels, one call a batch."""
    from can_gateway.gateway.runtime import build_pipeline

    if reader_name(reader) == "arrays":
        from can_gateway.replay.arrays import BATCH_WINDOWS

        pipeline = build_pipeline(settings, model, array_feed=True, max_batch=BATCH_WINDOWS)
        # The frame reader runs the code live runs; this one the compiled kernels when
        # numba is there (replay/jit.py), which the engine comparison and the golden logs
        # hold to it.
        from can_gateway.replay.jit import use_compiled_kernels

        use_compiled_kernels(pipeline)
        return pipeline
    return build_pipeline(settings, model)


def reads_as_arrays(reader: str, log: Path, realtime: bool = False) -> bool:
    """The array reader takes plain candump logs, unpaced; every other case (compressed logs
    included) is read frame by frame."""
    return reader_name(reader) == "arrays" and not realtime and log.suffix.lower() == ".log"


@contextmanager
def cyclic_gc_paused(paused: bool = True) -> Iterator[None]:
    """Python's cyclic garbage collector off for an unpaced replay, back on afterwards.

    Replay allocates and frees millions of small containers (ticks, decisions, rows) a
    machine hour, freed by reference counting; the collector's passes over them found
    nothing and cost 7-10 % of the wall time. What cycles replay does make (a stored
    exception and its traceback) are few and collected when it is switched back on.
    """
    if not paused or not gc.isenabled():
        yield
        return
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


class FrameTap(Protocol):
    """Sees a log's frames on their way into the engine and passes them on unchanged
    (the fleet counts source addresses): frame by frame for the frame reader, a chunk
    of arrays at a time (replay/candump_arrays.py's FrameArrays) for the array reader."""

    def frames(self, frames: Iterable[Frame]) -> Iterable[Frame]: ...
    def chunks(self, chunks: Iterable[FrameArrays]) -> Iterable[FrameArrays]: ...


def replay_log(
    pipeline: Pipeline,
    log: str | Path,
    *,
    reader: str = "arrays",
    on_decision: Callable[[Decision], None] | None = None,
    on_command: Callable[[float, int, bytes], None] | None = None,
    realtime: bool = False,
    progress: list[int] | None = None,
    overlap: bool = True,
    notes: list[str] | None = None,
    tap: FrameTap | None = None,
) -> ReplayStats:
    """Replay a log file with `reader` (build `pipeline` for it with `pipeline_for`).

    The array reader takes a candump log; paced (`realtime`) or other formats are read
    frame by frame. Both give the same decisions and commands.
    `progress[0]` counts bytes read; `notes` gets a sentence when a cut recording was read
    up to its cut (without it, such a log is a LogFormatError); `tap` sees the frames.
    """
    from can_gateway.adapters.logfile import read_frames

    path = Path(log)
    if not reads_as_arrays(reader, path, realtime):
        frames: Iterable[Frame] = read_frames(path, progress, notes)
        with cyclic_gc_paused(not realtime):
            return replay_frames(
                pipeline,
                frames if tap is None else tap.frames(frames),
                on_decision=on_decision,
                on_command=on_command,
                realtime=realtime,
                batch=1 if realtime else REPLAY_BATCH,
                overlap=overlap and not realtime,
            )
    from can_gateway.replay.arrays import replay_arrays
    from can_gateway.replay.candump_arrays import read_candump_arrays

    chunks: Iterable[FrameArrays] = read_candump_arrays(path, progress=progress, notes=notes)
    stats = ReplayStats()
    wall0 = time.monotonic()
    emit = ResultSink(pipeline, stats, on_decision, on_command)
    from can_gateway.replay.jit import compiled_steady_kernels

    with cyclic_gc_paused():
        stats.first_t, stats.last_t = replay_arrays(
            pipeline,
            chunks if tap is None else tap.chunks(chunks),
            emit,
            overlap=overlap,
            steady=compiled_steady_kernels(),
        )
    stats.wall_s = time.monotonic() - wall0
    stats.events = pipeline.drain_events()
    return stats
