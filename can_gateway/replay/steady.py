"""Steady runs: the array reader's frames booked and ticked as one kernel call, while nothing happens.

Most of a log is the steady state: every machine message arrives intact, plausible
and in sequence, every tick finds all of them fresh, no error frame, no gap. Frame by
frame that state costs the same Python as a fault does (`TickDriver.apply`,
`Pipeline.on_frame`, `InputMonitor.accept_steady`, `InputMonitor.sample`). Here one
function over a chunk's arrays (`steady_run`, in the subset of Python numba compiles)
restates exactly those steps for such frames: the tick grid (ticks due before a
frame, the early tick once every message is in), the monitor's steady booking
(counter one step on, last valid stamp, timeout, no clock step) and the test that a
tick's sample would be valid (every message fresh, recovery over, no bus fault
held). It stops before the first frame or tick that would do anything else, which
then goes the objects' way. Each owner hands out the state a run starts from and books
what it did (`TickDriver.steady_state` / `run_steady`, `InputMonitor.steady_state` /
`book_steady_run`, `Pipeline.bus_fault_held_until` / `book_steady_frames`), and the
run's ticks are prepared with the samples it took (`Pipeline.prepare(t, row, sampled)`).
The kernel calls one helper, `sample_is_clean`, which replay/jit.py compiles with it.

So no rule is decided here that the objects do not decide: a run only ever takes the
path the objects would have taken for the same frames, and the damaged-log comparison
of the two readers, the golden logs and `tests/test_steady.py` hold it to them.
Without numba the array reader books every frame through the objects (interpreted,
this kernel would be slower than they are).

Pure: no I/O, no clock (time is the frames' stamps).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Final, NamedTuple

import numpy as np
import numpy.typing as npt

from can_gateway.core.e2e import COUNTER_MODULO
from can_gateway.core.features import LowPass
from can_gateway.core.features_kernel import low_pass
from can_gateway.core.monitor import SteadyBooking
from can_gateway.core.signals import INPUT_SIGNALS
from can_gateway.gateway.pipeline import Pipeline, TickResult
from can_gateway.gateway.ticks import SteadyGrid, TickDriver
from can_gateway.replay.array_decode import Candidates

# Slots of the float state (`floats`) and of the integer state (`ints`).
F_LAST_TICK_T: Final = 0  # TickDriver._last_tick_t
F_EARLY_FLOOR: Final = 1  # TickDriver._early_floor
# InputMonitor._last_frame_t; after a run that booked frames also TickDriver.last_frame_t
# (both are the stamp of the last frame booked)
F_MONITOR_LAST_T: Final = 2
F_BUS_FAULT_UNTIL: Final = 3  # Pipeline._bus_fault_until
F_MAX_GAP_S: Final = 4
F_PERIOD: Final = 5
F_FORWARD_JUMP_S: Final = 6
F_BACKWARDS_TOLERANCE_S: Final = 7
FLOAT_SLOTS: Final = 8

I_K: Final = 0  # TickDriver._k, grid index of the next tick
I_SEEN: Final = 1  # TickDriver._seen as a bit mask of message indices
I_SEEN_K: Final = 2  # TickDriver._seen_k (-1: None)
I_CLEAN: Final = 3  # InputMonitor._clean_samples
I_RECOVERY: Final = 4  # MonitorConfig.recovery_samples
I_EARLY_TICKS: Final = 5  # TickDriver.early_ticks
I_ALL_SEEN: Final = 6  # the mask with every message's bit
I_TICKS_PER_FRAME: Final = 7  # most ticks one frame can run (a gap of max_gap_s)
INT_SLOTS: Final = 8

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def sample_is_clean(
    now: float,
    floats: FloatArray,
    clean: int,
    recovery: int,
    last_valid_t: FloatArray,
    timeout_s: FloatArray,
) -> bool:
    """Would InputMonitor.sample(now) give a valid sample, and prepare() hold no bus fault?"""
    if now < floats[F_BUS_FAULT_UNTIL] or clean + 1 < recovery:
        return False
    tolerance = floats[F_BACKWARDS_TOLERANCE_S]
    for j in range(len(last_valid_t)):
        age = now - last_valid_t[j]
        if not (age <= timeout_s[j] and age >= -tolerance):  # stale, expired or clock trouble
            return False
    return True


def steady_run(
    t: FloatArray,
    message: IntArray,
    previous: IntArray,
    previous_t: FloatArray,
    counter: IntArray,
    values: FloatArray,
    start: int,
    first_frame: int,
    grid: FloatArray,
    grid_k: int,
    floats: FloatArray,
    ints: IntArray,
    last_counter: IntArray,
    last_valid_t: FloatArray,
    timeout_s: FloatArray,
    last_accepted: IntArray,
    last_row: IntArray,
    booked: IntArray,
    columns: IntArray,
    current: FloatArray,
    tick_t: FloatArray,
    tick_values: FloatArray,
) -> tuple[int, int]:
    """Book frames start.. of one chunk while they are steady; returns (the first frame not
    booked, ticks run). Per frame i: `message[i]` its message index (-1: no candidate),
    `previous[i]` the frame number of its message's previous candidate, `counter`, and
    `values[i, s]` its message's signals; `columns[m, s]` the INPUT_SIGNALS column of
    signal s of message m (-1: none). `grid[g]` is the tick time of grid index grid_k + g.
    State in and out: `floats`, `ints` (slots above), per message `last_counter`,
    `last_valid_t`, `last_accepted` (frame number), `last_row` (row of its last booked
    frame, -1), `booked` (frames booked), and `current`, the sample's values. The ticks
    run go to `tick_t` and `tick_values` (their samples)."""
    n = len(t)
    k = ints[I_K]
    seen = ints[I_SEEN]
    seen_k = ints[I_SEEN_K]
    clean = ints[I_CLEAN]
    recovery = ints[I_RECOVERY]
    all_seen = ints[I_ALL_SEEN]
    per_frame = ints[I_TICKS_PER_FRAME]
    early_ticks = ints[I_EARLY_TICKS]
    last_tick_t = floats[F_LAST_TICK_T]
    early_floor = floats[F_EARLY_FLOOR]
    monitor_last = floats[F_MONITOR_LAST_T]
    max_gap = floats[F_MAX_GAP_S]
    period = floats[F_PERIOD]
    forward_jump = floats[F_FORWARD_JUMP_S]
    grid_end = grid_k + len(grid)
    width = columns.shape[1]
    inputs = len(current)
    capacity = len(tick_t)
    ticks = 0
    i = start
    while i < n:
        m = message[i]
        if m < 0 or previous[i] != last_accepted[m]:
            break  # not an intact, plausible frame following the last one taken
        now = t[i]
        # InputMonitor.accept_steady's conditions (the ticks before the frame change none)
        if (
            last_counter[m] < 0
            or counter[i] != (last_counter[m] + 1) % COUNTER_MODULO
            or last_valid_t[m] != previous_t[i]
            or now - previous_t[i] > timeout_s[m]
            or now < monitor_last
            or now - monitor_last > forward_jump
        ):
            break
        if ticks + per_frame + 1 > capacity or k >= grid_end:
            break
        # TickDriver.apply: the ticks due before this frame
        due = grid[k - grid_k]
        if not now < due:
            if not math.isfinite(now) or now - due > max_gap:
                break  # a gap: the grid moves, the inputs reset
            stopped = False
            while due <= now:
                if not sample_is_clean(due, floats, clean, recovery, last_valid_t, timeout_s):
                    stopped = True
                    break
                tick_t[ticks] = due
                tick_values[ticks, :] = current
                ticks += 1
                clean += 1
                last_tick_t = due
                early_floor = math.inf
                k += 1
                if k >= grid_end:
                    stopped = True
                    break
                due = grid[k - grid_k]
            if stopped:
                break
        elif now < last_tick_t and not now >= early_floor:
            break  # late, or the clock stepped back
        # The early tick this frame would complete (TickDriver._sample_complete), judged
        # with the frame booked, before booking it.
        new_seen = seen
        new_seen_k = seen_k
        early = False
        if now > last_tick_t:
            if new_seen_k != k:
                new_seen = 0
                new_seen_k = k
            new_seen |= 1 << m
            early = new_seen == all_seen
        if early:
            saved = last_valid_t[m]
            last_valid_t[m] = now
            fit = sample_is_clean(due, floats, clean, recovery, last_valid_t, timeout_s)
            last_valid_t[m] = saved
            if not fit:
                break
        # Book the frame (InputMonitor.accept_steady, Pipeline.on_frame).
        seen = new_seen
        seen_k = new_seen_k
        last_counter[m] = counter[i]
        last_valid_t[m] = now
        monitor_last = now
        last_accepted[m] = first_frame + i
        last_row[m] = i
        booked[m] += 1
        for s in range(width):
            c = columns[m, s]
            if c >= 0:
                current[c] = values[i, s]
        if early:
            early_ticks += 1
            tick_t[ticks] = due
            for c in range(inputs):
                tick_values[ticks, c] = current[c]
            ticks += 1
            clean += 1
            last_tick_t = due
            k += 1
            early_floor = last_tick_t - period - 1e-9
        i += 1
    ints[I_K] = k
    ints[I_SEEN] = seen
    ints[I_SEEN_K] = seen_k
    ints[I_CLEAN] = clean
    ints[I_EARLY_TICKS] = early_ticks
    floats[F_LAST_TICK_T] = last_tick_t
    floats[F_EARLY_FLOOR] = early_floor
    floats[F_MONITOR_LAST_T] = monitor_last
    return i, ticks


# steady_run itself or its compiled form (replay/jit.py); its signature is steady_run's
SteadyKernel = Callable[..., tuple[int, int]]


class SteadyKernels(NamedTuple):
    """The two kernels a steady run calls: the frames (steady_run) and the features'
    low-pass (core.features_kernel.low_pass), both compiled (replay/jit.py) or both not."""

    run: SteadyKernel
    low_pass: LowPass


INTERPRETED: Final = SteadyKernels(steady_run, low_pass)  # for the tests that hold them


class SteadyRuns:
    """The array reader's steady runs over one pipeline and its TickDriver (module docs).

    `run(...)` books frames from `start` of a chunk while they are steady and returns the
    first one it did not; the reader takes that one the objects' way. Runs exist only
    where every message the monitor watches has an array decoder, no signal is in two of
    them and every model input is in one: elsewhere `for_pipeline` gives None.
    """

    def __init__(
        self,
        pipeline: Pipeline,
        driver: TickDriver,
        names: Sequence[str],
        columns: IntArray,
        kernel: SteadyKernel,
        low_pass: LowPass,
    ) -> None:
        self.pipeline = pipeline
        self.low_pass = low_pass
        self.driver = driver
        self.names = tuple(names)
        self._index = {name: m for m, name in enumerate(self.names)}
        self.columns = columns
        self.kernel = kernel
        self.signal_names: tuple[tuple[str, ...], ...] = ()
        self.period = driver.period
        config = pipeline.monitor.config
        self.floats = np.zeros(FLOAT_SLOTS)
        self.floats[F_MAX_GAP_S] = driver.max_gap_s
        self.floats[F_PERIOD] = driver.period
        self.floats[F_FORWARD_JUMP_S] = config.forward_jump_s
        self.floats[F_BACKWARDS_TOLERANCE_S] = config.backwards_tolerance_s
        self.ints = np.zeros(INT_SLOTS, dtype=np.int64)
        self.ints[I_RECOVERY] = config.recovery_samples
        self.ints[I_ALL_SEEN] = (1 << len(self.names)) - 1
        self.ints[I_TICKS_PER_FRAME] = int(driver.max_gap_s / driver.period) + 3
        self._grid = np.empty(0)
        self._grid_k = 0
        self.runs = 0  # runs that booked at least one frame
        self.frames = 0  # frames they booked

    @classmethod
    def for_pipeline(
        cls,
        pipeline: Pipeline,
        driver: TickDriver,
        signal_names: Sequence[Sequence[str]],
        message_names: Sequence[str],
        kernels: SteadyKernels | None,
    ) -> SteadyRuns | None:
        """Steady runs for this reader's decoders (`message_names[m]` with `signal_names[m]`),
        or None where they do not apply (no compiled kernel, a pipeline without the array
        feed, the monitor watching messages without a decoder, or the decoders' signals
        not making the sample)."""
        if (
            kernels is None
            or not pipeline.has_steady_runs
            or not message_names
            or len(message_names) > 62
        ):
            return None
        watched = set(pipeline.monitor.watched_messages)
        if watched != set(message_names) or set(pipeline.machine_messages) != watched:
            return None
        width = max(len(s) for s in signal_names)
        columns = np.full((len(message_names), width), -1, dtype=np.int64)
        covered: set[str] = set()
        for m, names in enumerate(signal_names):
            for s, name in enumerate(names):
                if name in covered:
                    return None  # which message's value a sample takes is the monitor's order
                covered.add(name)
                if name in INPUT_SIGNALS:
                    columns[m, s] = INPUT_SIGNALS.index(name)
        if not set(INPUT_SIGNALS) <= covered:
            return None
        runs = cls(pipeline, driver, message_names, columns, kernels.run, kernels.low_pass)
        runs.signal_names = tuple(tuple(s) for s in signal_names)
        return runs

    def run(
        self,
        t: FloatArray,
        cand: Candidates,
        start: int,
        first_frame: int,
        last_accepted: IntArray,
        out: list[TickResult],
    ) -> int:
        """Book the steady frames from `start` (their ticks' results go to `out`); returns
        the first frame not booked (`start` when the run did not begin)."""
        grid_state = self.driver.steady_state()
        if grid_state is None:
            return start
        held_until = self.pipeline.bus_fault_held_until
        monitor_state = self.pipeline.monitor.steady_state()
        if held_until is None or monitor_state is None:
            return start
        names = self.names
        n = len(t)
        floats, ints = self.floats, self.ints
        floats[F_LAST_TICK_T] = grid_state.last_tick_t
        floats[F_EARLY_FLOOR] = grid_state.early_floor
        floats[F_MONITOR_LAST_T] = monitor_state.last_frame_t
        floats[F_BUS_FAULT_UNTIL] = held_until
        k = grid_state.k
        ints[I_K] = k
        ints[I_SEEN] = sum(1 << self._index[name] for name in grid_state.seen)
        ints[I_SEEN_K] = grid_state.seen_k if grid_state.seen_k is not None else -1
        ints[I_CLEAN] = monitor_state.clean_samples
        ints[I_EARLY_TICKS] = grid_state.early_ticks
        last_counter = np.array([monitor_state.last_counter[m] for m in names], dtype=np.int64)
        last_valid_t = np.array([monitor_state.last_valid_t[m] for m in names])
        timeout_s = np.array([monitor_state.timeout_s[m] for m in names])
        current = np.array([monitor_state.values[s] for s in INPUT_SIGNALS], dtype=np.float64)
        grid_k, grid = self._grid_from(k, float(t[-1]))
        last_row = np.full(len(names), -1, dtype=np.int64)
        booked = np.zeros(len(names), dtype=np.int64)
        capacity = (n - start) + int(ints[I_TICKS_PER_FRAME]) + 1
        tick_t = np.empty(capacity)
        tick_values = np.empty((capacity, len(INPUT_SIGNALS)))
        stop, ticks = self.kernel(
            t,
            cand.message,
            cand.previous,
            cand.previous_t,
            cand.counter,
            cand.values,
            start,
            first_frame,
            grid,
            grid_k,
            floats,
            ints,
            last_counter,
            last_valid_t,
            timeout_s,
            last_accepted,
            last_row,
            booked,
            self.columns,
            current,
            tick_t,
            tick_values,
        )
        if stop == start and ticks == 0:
            return start
        self._book(ticks, cand, last_counter, last_valid_t, last_row, booked)
        self.driver.run_steady(
            SteadyGrid(
                int(ints[I_K]),
                float(floats[F_LAST_TICK_T]),
                float(floats[F_EARLY_FLOOR]),
                float(floats[F_MONITOR_LAST_T]) if stop > start else grid_state.last_frame_t,
                tuple(name for m, name in enumerate(names) if int(ints[I_SEEN]) >> m & 1),
                int(ints[I_SEEN_K]) if ints[I_SEEN_K] >= 0 else None,
                int(ints[I_EARLY_TICKS]),
            ),
            tick_t[:ticks].tolist(),
            tick_values[:ticks],
            out,
            self.low_pass,
        )
        if stop > start:
            self.runs += 1
            self.frames += stop - start
        return int(stop)

    def _book(
        self,
        ticks: int,
        cand: Candidates,
        last_counter: IntArray,
        last_valid_t: FloatArray,
        last_row: IntArray,
        booked: IntArray,
    ) -> None:
        """The monitor's and the pipeline's part of what the run did."""
        bookings = []
        last_message = None
        last_frame = -1
        for m, name in enumerate(self.names):
            frames = int(booked[m])
            if not frames:
                continue
            row = int(last_row[m])
            signals = self.signal_names[m]
            values = dict(zip(signals, cand.values[row, : len(signals)].tolist(), strict=True))
            bookings.append(
                SteadyBooking(name, frames, int(last_counter[m]), float(last_valid_t[m]), values)
            )
            if row > last_frame:
                last_frame, last_message = row, name
        monitor = self.pipeline.monitor
        last_t = float(self.floats[F_MONITOR_LAST_T])
        monitor.book_steady_run(bookings, last_t, ticks)
        if last_message is not None:
            self.pipeline.book_steady_frames(int(booked.sum()), last_message)

    def _grid_from(self, k: int, last_t: float) -> tuple[int, FloatArray]:
        """Tick times from grid index k to past `last_t`, each rounded as TickDriver rounds
        it (Python's round, which numpy's does not always match), kept while they cover."""
        grid, grid_k = self._grid, self._grid_k
        if grid_k <= k and k - grid_k < len(grid) and grid[-1] > last_t:
            return grid_k, grid
        period = self.period
        end = max(k + 2, math.ceil(last_t / period) + 2)
        self._grid = np.array([round(j * period, 6) for j in range(k, end)])
        self._grid_k = k
        return k, self._grid
