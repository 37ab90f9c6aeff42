"""Y cycles from a phase sequence: what an analyst counts, not every entry into loading.

A Y cycle is one loading, re-digs merged (DESIGN.md: a re-dig is a second loading
interval with a short reverse between, so loading - travel - loading is still one
cycle's loading), followed by one unloading. It is timed from the start of its
first loading to the start of the next cycle's first loading.

A phase run counts only once it has lasted its phase's minimum duration
(`CycleConfig`): a 0.1 s unloading inside travel or a 0.6 s loading blip is not a
segment, and a travel blip inside a loading does not split it. The minima come
from the training domain alone: about half the shortest true segment of 60
simulated cycles of the default domain (loading 2.12 s, unloading 1.68 s; travel
3.48 s, its minimum set lower so that a short reverse before a re-dig counts);
docs/cycles.md has the figures.

Unknown (a fault, a gap in the decisions) is no evidence either way; unknown or a
time gap longer than `max_gap_s` ends an open cycle as aborted (counted, not a
cycle), and an unloading with no loading before it is counted apart.

Pure: time is an argument; the same tracker runs over a labels file (the truth's
cycles) and over the gateway's decisions (its cycles), in evaluate and fleet.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

TRAVEL, LOADING, UNLOADING, UNKNOWN = 0, 1, 2, 3
PHASE_CODES = {"travel": TRAVEL, "loading": LOADING, "unloading": UNLOADING, "unknown": UNKNOWN}


@dataclass(frozen=True)
class CycleConfig:
    min_loading_s: float = 1.0
    min_unloading_s: float = 0.8
    min_travel_s: float = 1.0
    max_gap_s: float = 2.0  # unknown or no decisions for longer: an open cycle is aborted

    def minimum(self, phase: int) -> float:
        return (self.min_travel_s, self.min_loading_s, self.min_unloading_s)[phase]


class Cycle(NamedTuple):
    """One Y cycle. `end_t` / `cycle_s` are None for the last one of a stream (no next
    loading seen); `energy_kj` is what the energy input rose by over the cycle (None
    without one)."""

    start_t: float  # start of the first loading
    loading_s: float  # first loading start to last loading end (re-digs within)
    loadings: int  # 1, or more with re-digs
    loaded_travel_s: float  # last loading end to unloading start
    unloading_start_t: float
    unloading_s: float | None  # None while the unloading has not ended
    end_t: float | None
    cycle_s: float | None
    energy_kj: float | None


@dataclass
class CycleCounts:
    cycles: list[Cycle] = field(default_factory=list)
    aborted: int = 0  # cycles begun (a loading) that ended in a gap before unloading
    unloading_without_loading: int = 0


class _Open(NamedTuple):
    start_t: float
    loadings: int
    loading_end_t: float | None  # None while loading
    unloading_start_t: float | None
    unloading_end_t: float | None
    energy_start: float | None


class CycleTracker:
    """Feed it one (t, phase code, energy) per decision; it says when a cycle completes.

    `step` returns the Cycle that a new cycle's first loading closed (with its end and
    duration), else None; `finish` closes the stream (the open cycle, if it had its
    unloading, without an end). `counts` holds everything so far.
    """

    def __init__(self, config: CycleConfig | None = None) -> None:
        self.config = config or CycleConfig()
        self.counts = CycleCounts()
        self._run_phase = UNKNOWN
        self._run_start = math.nan
        self._last_t = math.nan
        self._confirmed = UNKNOWN  # the phase of the last run that lasted its minimum
        self._unknown_since: float | None = None
        self._open: _Open | None = None
        self._energy_at_run_start: float | None = None
        self._energy: float | None = None

    @property
    def completed(self) -> int:
        """Cycles with their unloading seen (the count an operator reads)."""
        return len(self.counts.cycles) + (
            1 if self._open is not None and self._open.unloading_start_t is not None else 0
        )

    def step(self, t: float, phase: int, energy_kj: float | None = None) -> Cycle | None:
        if not math.isfinite(t):
            return None
        closed: Cycle | None = None
        gap = not math.isnan(self._last_t) and t - self._last_t > self.config.max_gap_s
        if gap:
            closed = self._gap(self._last_t)
            self._run_phase = UNKNOWN
        self._last_t = t
        self._energy = energy_kj
        if phase == UNKNOWN or phase not in (TRAVEL, LOADING, UNLOADING):
            if self._unknown_since is None:
                self._unknown_since = t
            elif t - self._unknown_since > self.config.max_gap_s:
                closed = self._gap(self._unknown_since) or closed
                self._run_phase = UNKNOWN
            return closed
        self._unknown_since = None
        if phase != self._run_phase:
            self._run_phase = phase
            self._run_start = t
            self._energy_at_run_start = energy_kj
            if phase == self._confirmed:
                return closed  # a blip of another phase ended: the confirmed run goes on
        if phase != self._confirmed and t - self._run_start >= self.config.minimum(phase):
            closed = self._confirm(phase, self._run_start) or closed
        return closed

    def finish(self) -> Cycle | None:
        """The stream ended: the open cycle counts if its unloading was seen (no end)."""
        closed = None
        o = self._open
        if o is not None and o.unloading_start_t is not None:
            closed = self._cycle(o, None, None)
            self.counts.cycles.append(closed)
        # a cycle the stream cut before its unloading is neither a cycle nor aborted
        self._open = None
        return closed

    # ------------------------------------------------------------------ rules
    def _confirm(self, phase: int, start: float) -> Cycle | None:
        self._confirmed = phase
        o = self._open
        closed = None
        if phase == LOADING:
            if o is not None and o.unloading_start_t is not None:
                closed = self._cycle(o, start, self._energy_at_run_start)
                self.counts.cycles.append(closed)
                o = None
            if o is None:
                self._open = _Open(start, 1, None, None, None, self._energy_at_run_start)
            elif o.loading_end_t is not None:  # a re-dig: the cycle's loading goes on
                self._open = o._replace(loadings=o.loadings + 1, loading_end_t=None)
        elif phase == UNLOADING:
            if o is None or o.unloading_start_t is not None:
                self.counts.unloading_without_loading += 1
            else:
                self._open = o._replace(
                    loading_end_t=start if o.loading_end_t is None else o.loading_end_t,
                    unloading_start_t=start,
                )
        else:  # travel
            if o is not None and o.unloading_start_t is None and o.loading_end_t is None:
                self._open = o._replace(loading_end_t=start)
            elif o is not None and o.unloading_start_t is not None and o.unloading_end_t is None:
                self._open = o._replace(unloading_end_t=start)
        return closed

    def _gap(self, since: float) -> Cycle | None:
        """No evidence from `since` for longer than max_gap_s: a cycle without its unloading
        is aborted; one with it is complete, without an end time."""
        self._confirmed = UNKNOWN
        o = self._open
        self._open = None
        if o is None:
            return None
        if o.unloading_start_t is None:
            self.counts.aborted += 1
            return None
        cycle = self._cycle(o._replace(unloading_end_t=o.unloading_end_t or since), None, None)
        self.counts.cycles.append(cycle)
        return cycle

    def _cycle(self, o: _Open, end_t: float | None, energy_end: float | None) -> Cycle:
        assert o.unloading_start_t is not None and o.loading_end_t is not None
        energy = (
            energy_end - o.energy_start
            if energy_end is not None and o.energy_start is not None
            else None
        )
        unloading_end = o.unloading_end_t if o.unloading_end_t is not None else end_t
        return Cycle(
            start_t=o.start_t,
            loading_s=o.loading_end_t - o.start_t,
            loadings=o.loadings,
            loaded_travel_s=o.unloading_start_t - o.loading_end_t,
            unloading_start_t=o.unloading_start_t,
            unloading_s=None if unloading_end is None else unloading_end - o.unloading_start_t,
            end_t=end_t,
            cycle_s=None if end_t is None else end_t - o.start_t,
            energy_kj=energy,
        )


def track_cycles(
    t: Iterable[float],
    phase: Iterable[int],
    energy_kj: Sequence[float] | None = None,
    config: CycleConfig | None = None,
) -> CycleCounts:
    """The cycles of a whole phase sequence (phase codes as PHASE_CODES), stream closed."""
    tracker = CycleTracker(config)
    if energy_kj is None:
        for ti, p in zip(t, phase, strict=True):
            tracker.step(ti, p)
    else:
        for ti, p, e in zip(t, phase, energy_kj, strict=True):
            tracker.step(ti, p, e)
    tracker.finish()
    return tracker.counts
