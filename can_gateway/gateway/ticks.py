"""The 50 Hz tick grid: a Pipeline's ticks on the frames' own clock, identical live and on replay.

What belongs here: when ticks run (the absolute grid k * period, early ticks on a
complete sample, gaps and clock steps), batching a replay's ticks for one model
call (and scoring a batch in a second thread while the next is prepared), and
handing the results back in order. What does not: what a tick decides (that is
the Pipeline's), sockets, files, wall clocks.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from can_gateway.core.contracts import CheckedFrame, Event, Frame
from can_gateway.core.features import LowPass
from can_gateway.gateway.feeds import ScoreOutcome, Scorer
from can_gateway.gateway.pipeline import Pipeline, PreparedTick, TickResult

_NO_RESULTS: list[TickResult] = []  # shared, never appended to


def _predict_or_exception(scorer: Scorer, windows: np.ndarray) -> ScoreOutcome:
    try:
        return scorer.predict(windows)
    except Exception as exc:  # handed back to the pipeline thread, counted there
        return exc


class SteadyGrid(NamedTuple):
    """The TickDriver's grid state that a steady run reads and hands back."""

    k: int  # grid index of the next tick
    last_tick_t: float
    early_floor: float
    last_frame_t: float | None
    seen: tuple[str, ...]  # machine messages accepted in the period of tick seen_k
    seen_k: int | None
    early_ticks: int


class TickDriver:
    """Runs a Pipeline's 50 Hz ticks on the frames' own clock; identical for live and replay.

    Ticks sit on the absolute grid k * period, so live and replay of the same
    frames tick at the same instants. Frames stamped before a tick are applied
    before it: a tick at T decides about the frames of [T - period, T). A frame
    stamped before a tick that already ran (late, live) is applied at that
    tick's time, so what was applied can be replayed exactly (`recorder`).
    Within `max_gap_s` a silent stretch gets all its ticks (a gap shows as it
    would live); a longer gap or a backward step re-anchors the grid and resets
    the inputs.

    Early ticks (`early`, the default): once every machine message has been
    accepted within the period of the next tick, that tick runs at once instead
    of waiting for its grid instant, so the command leaves right after the frame
    that completes the sample. The rule depends only on the frames' order and
    stamps, so replay ticks early exactly where live did; the grid instant stays
    the deadline for an incomplete period (timeouts, stale data, 50 Hz cycle).
    Frames that arrive after an early tick but are stamped within its period
    keep their stamps and go to the next tick (what the grid would have read
    late); only a frame stamped before that period is late.
    """

    BACKWARD_TOLERANCE_S = 1.0

    def __init__(
        self,
        pipeline: Pipeline,
        max_gap_s: float | None = None,
        recorder: Callable[[Frame], None] | None = None,
        batch: int = 1,
        overlap: bool = False,
        early: bool = True,
    ) -> None:
        if not 1 <= batch <= pipeline.max_batch:
            raise ValueError(f"batch must be 1..{pipeline.max_batch}")
        self.pipeline = pipeline
        self.batch = batch
        self._pending: list[PreparedTick] = []
        self._rows = 0
        # overlap: the model scores one batch in a worker thread (onnxruntime releases the
        # GIL) while this thread prepares the next; decisions and their order are unchanged.
        self._executor: ThreadPoolExecutor | None = None
        if overlap and batch > 1 and not pipeline.feed.scores_in_push:
            self._executor = ThreadPoolExecutor(1, thread_name_prefix="scorer")
        self._in_flight: tuple[list[PreparedTick], Future[ScoreOutcome] | None, int] | None = None
        self.period = pipeline.period
        self.max_gap_s = max_gap_s if max_gap_s is not None else pipeline.config.gateway.max_gap_s
        self.recorder = recorder
        self._k: int | None = None  # grid index of the next tick
        # Its time, rounded like every tick time: all grid comparisons use this one value,
        # so a frame stamped with a tick's time (a clamped late frame) compares the same
        # way live and on replay (k * 0.02 at epoch times is off by ulps).
        self._due = math.inf
        self._last_tick_t = -math.inf
        self.last_frame_t: float | None = None
        self.late_frames = 0
        self.early = early
        self.early_ticks = 0
        self._sample_messages = frozenset(pipeline.machine_messages)
        self._seen: set[str] = set()  # machine messages accepted in the period of tick _seen_k
        self._seen_k: int | None = None
        # after an early tick at T, frames stamped in [T - period, T) are on time, not late
        self._early_floor = math.inf

    @property
    def started(self) -> bool:
        return self._k is not None

    @property
    def next_tick_t(self) -> float | None:
        return None if self._k is None else self._due

    def start(self, t: float) -> None:
        """Anchor the grid at `t` (live: the service start); replay anchors at the first frame."""
        self._k = math.floor(t / self.period + 1e-9) + 1
        self._due = round(self._k * self.period, 6)

    def frame(self, frame: Frame) -> list[TickResult]:
        """Apply one frame; returns the results of the ticks that fell due before it."""
        return self.apply(frame)[1]

    def apply(
        self, frame: Frame, checked: CheckedFrame | None = None
    ) -> tuple[bool, list[TickResult]]:
        """Apply one frame (`checked`: what a reader of arrays found it to be, see
        Pipeline.on_frame); returns whether the pipeline took its values, and the results
        of the ticks that fell due before it."""
        results = _NO_RESULTS
        t = frame.t
        k = self._k
        if k is None:
            if not math.isfinite(t):
                return False, self._bad_timestamp()
            self.start(t)
        elif not t < self._due:  # a tick is due (or t is NaN/inf)
            if not math.isfinite(t):
                return False, self._bad_timestamp()
            results = self.advance(t)
        elif t < self._last_tick_t:  # stamped before a tick that already ran
            if t >= self._early_floor:
                pass  # in the period of the early tick just run: its own stamp, for the next tick
            elif t < self._last_tick_t - self.BACKWARD_TOLERANCE_S:
                self.pipeline.events.append(
                    Event(t, "clock_backwards", {"from": self._last_tick_t, "to": t})
                )
                self.pipeline.counters.clock("clock_backwards")
                self.pipeline.reset_inputs()
                self.start(t)
            else:
                self.late_frames += 1
                t = self._last_tick_t
        self.last_frame_t = t
        if t != frame.t:  # clamped late, or anchored anew: applied at the tick's time
            frame = frame._replace(t=t)
        accepted = self.pipeline.on_frame(frame, checked)
        if self.recorder is not None:
            self.recorder(frame)
        if accepted and self.early and self._sample_complete(t):
            self.early_ticks += 1
            assert self._k is not None
            results = results + self.advance(self._due)
            self._early_floor = self._last_tick_t - self.period - 1e-9
        return accepted, results

    def _sample_complete(self, t: float) -> bool:
        """Has every machine message now been accepted within the next tick's period?

        Only frames stamped after the last tick count: a late frame (stamped at that
        tick) or one of an early tick's period must not pull the next tick forward too,
        or ticks would run ahead of the frames.
        """
        name = self.pipeline.last_accepted
        if name is None or name not in self._sample_messages or not t > self._last_tick_t:
            return False
        if self._seen_k != self._k:
            self._seen.clear()
            self._seen_k = self._k
        self._seen.add(name)
        return len(self._seen) == len(self._sample_messages)

    def _bad_timestamp(self) -> list[TickResult]:
        self.pipeline.counters.frames_in += 1
        self.pipeline.counters.reject("bad_timestamp")
        return _NO_RESULTS

    def advance(self, now: float) -> list[TickResult]:
        """Run every tick due at or before `now`; returns the finished ticks' results in order."""
        out: list[TickResult] = []
        if self._k is None:
            return out
        first_due = self._due
        if now - first_due > self.max_gap_s:
            # Show the gap for max_gap_s as live would, then move the grid to `now`.
            self._run_until(first_due + self.max_gap_s, out)
            self.pipeline.events.append(Event(now, "clock_jump", {"from": first_due, "to": now}))
            self.pipeline.counters.clock("clock_jump")
            self.pipeline.reset_inputs()
            self.start(now)
            return out
        self._run_until(now, out)
        return out

    def _run_until(self, end: float, out: list[TickResult]) -> None:
        """Run the ticks of the grid due at or before `end`, in order."""
        assert self._k is not None
        while self._due <= end:
            t = self._due
            self._last_tick_t = t
            self._early_floor = math.inf
            self._k += 1
            self._due = round(self._k * self.period, 6)
            self._tick(t, out)

    def steady_state(self) -> SteadyGrid | None:
        """Where the grid stands, for a steady run of the array reader (replay/steady.py);
        None before the first frame, with a recorder or without early ticks."""
        if self._k is None or self.recorder is not None or not self.early or self.batch == 1:
            return None
        return SteadyGrid(
            self._k,
            self._last_tick_t,
            self._early_floor,
            self.last_frame_t,
            tuple(self._seen),
            self._seen_k,
            self.early_ticks,
        )

    def run_steady(
        self,
        grid: SteadyGrid,
        ticks: Sequence[float],
        samples: npt.NDArray[np.float64],
        out: list[TickResult],
        low_pass: LowPass,
    ) -> None:
        """What a steady run did: the grid where it left it, and its ticks, each with the
        sample it took, prepared a block at a time (Pipeline.prepare_steady) and
        flushed where _tick would flush them."""
        self._k = grid.k
        self._due = round(grid.k * self.period, 6)
        self._last_tick_t = grid.last_tick_t
        self._early_floor = grid.early_floor
        self.last_frame_t = grid.last_frame_t
        self._seen = set(grid.seen)
        self._seen_k = grid.seen_k
        self.early_ticks = grid.early_ticks
        done = 0
        while done < len(ticks):
            # a block ends where _tick would flush: a full batch of rows, or of ticks
            prepared = self.pipeline.prepare_steady(
                ticks[done:],
                samples[done:],
                self._rows,
                self.batch - self._rows,
                4 * self.batch - len(self._pending),
                low_pass,
            )
            done += len(prepared)
            self._pending.extend(prepared)
            self._rows += sum(p.window_row is not None for p in prepared)
            if self._rows == self.batch or len(self._pending) >= 4 * self.batch:
                self._flush(out)

    def _tick(self, t: float, out: list[TickResult], sampled: list[float] | None = None) -> None:
        if self.batch == 1:
            out.append(self.pipeline.tick(t))
            return
        prepared = self.pipeline.prepare(t, self._rows, sampled)
        self._pending.append(prepared)
        if prepared.window_row is not None:
            self._rows += 1
        # a long stretch without windows (invalid inputs) must not pile up ticks either
        if self._rows == self.batch or len(self._pending) >= 4 * self.batch:
            self._flush(out)

    def _flush(self, out: list[TickResult], final: bool = False) -> None:
        """Stage 2 of the pending ticks, in order, after one model call for all their windows."""
        if self._executor is not None:
            self._flush_overlapped(out, final)
            return
        if not self._pending:
            return
        scored = self.pipeline.score_rows(self._rows) if self._rows else None
        pending, self._pending, self._rows = self._pending, [], 0
        self._decide_all(pending, scored, out)

    def _decide_all(
        self, pending: list[PreparedTick], scored: np.ndarray | None, out: list[TickResult]
    ) -> None:
        out.extend(self.pipeline.decide_batch(pending, scored))

    def _flush_overlapped(self, out: list[TickResult], final: bool) -> None:
        pending, rows = self._pending, self._rows
        self._pending, self._rows = [], 0
        future = None
        if rows:
            windows = self.pipeline.take_rows(rows)
            scorer = self.pipeline.feed.scorer
            assert scorer is not None and self._executor is not None
            future = self._executor.submit(_predict_or_exception, scorer, windows)
        self._collect(out)  # the previous batch, scored meanwhile; its buffer is free again
        if pending:
            self._in_flight = (pending, future, rows)
        if final:
            self._collect(out)

    def _collect(self, out: list[TickResult]) -> None:
        if self._in_flight is None:
            return
        pending, future, rows = self._in_flight
        self._in_flight = None
        scored = self.pipeline.accept_scores(future.result(), rows) if future is not None else None
        self._decide_all(pending, scored, out)

    def finish(self) -> list[TickResult]:
        """End of a log: the tick that closes the last frame's period."""
        results = (
            self.advance(self.last_frame_t + self.period) if self.last_frame_t is not None else []
        )
        self._flush(results, final=True)
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
        return results
