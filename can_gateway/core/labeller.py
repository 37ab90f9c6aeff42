"""Rule-based phase labeller: a whole recording's samples -> travel / loading / unloading.

What belongs here: the labeller's cues (what a sample shows, computed from the
decoded 50 Hz signals), its states, its transition table and the pure function
that walks them. Nothing else: no I/O, no clock, no model. `can-gateway label`
(cli/label.py) reads the log and writes the labels CSV around it.

It is where an integrator starts with unlabelled recordings, in the spirit of
Nilsson et al. 2014 (an automaton over the machine's signals, 93 % on measured
data): transparent rules, no neural network. It labels a WHOLE recording at
once and LOOKS AHEAD: a cue at sample i may use samples after i (where the
selector goes next, whether the bucket pressure falls to a dump, where the
roll-back ends), so it is an offline tool, not something to run on the bus.

The phase definitions it follows are DESIGN.md's (sim/driver.py's header):

- loading: from the first sample of the push into the heap (drive pressure
  rises to a push while forward at walking pace and not speeding up, boom
  unloaded) to the last sample before the selector leaves forward; a re-dig is
  a second loading interval;
- unloading: from the first sample of the dump tilt at the truck (bucket
  pressure falls from its carry level, boom loaded, near standstill) to the
  end of the bucket's roll-back (the roll-back's flow pressure drops away);
- travel: everything else, and every invalid sample.

Machines differ in scale, so every threshold is relative to the recording's
own robust statistics (`RecordingScale`: quantiles of speed and pressures),
never absolute bar or km/h. The fractions in `LabellerConfig` were tuned on
the classic simulator only (see `LabellerConfig` for what on, and the
agreement measured elsewhere).

Cues (`Cue`: what a sample shows) and the table `TRANSITIONS` (state, cue) -> state:

    TRAVEL      --PUSH_START-->      LOADING      (this sample is loading)
    LOADING     --LEAVES_FORWARD-->  BACKING_OUT  (this sample is still loading)
    BACKING_OUT --PUSH_START or REPUSH_START--> LOADING (a re-dig)
    BACKING_OUT --FAST or REDIG_TIMEOUT--> TRAVEL
    TRAVEL, BACKING_OUT --DUMP_START--> UNLOADING (this sample is unloading)
    UNLOADING   --ROLLBACK_END-->    TRAVEL       (this sample is still unloading)
    any         --INVALID-->         TRAVEL       (this sample is travel)

BACKING_OUT is labelled travel; it exists because a re-dig's push comes with
the boom already carrying the first part of the load, which outside the heap
would not be a push (REPUSH_START counts only there).

A sample may show several cues (the roll-back often ends as the selector
leaves forward); the first, in `Cue` order, that has a transition from the
current state is taken. A sample without such a cue keeps the state (e.g. a
push cue while unloading).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Final

import numpy as np
import numpy.typing as npt

from can_gateway.core.signals import INPUT_SIGNALS, SAMPLE_PERIOD_S, Direction, Phase

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_BUCKET = INPUT_SIGNALS.index("BucketCylPressureDiff")
_SPEED = INPUT_SIGNALS.index("VehicleSpeed")
_SELECTOR = INPUT_SIGNALS.index("DirectionSelector")
_DRIVE = INPUT_SIGNALS.index("DriveCircuitPressureDiff")
_BOOM = INPUT_SIGNALS.index("BoomCylPressureDiff")


class State(Enum):
    """What the machine is doing at a sample, as far as the labeller is concerned."""

    TRAVEL = "travel"
    LOADING = "loading"
    BACKING_OUT = "backing_out"  # travel, just after loading, still at walking pace: may re-dig
    UNLOADING = "unloading"

    __hash__ = object.__hash__  # singletons: identity hashing for the per-sample look-ups


class Cue(Enum):
    """What one sample shows; a sample may show several (taken in this order of priority)."""

    INVALID = "invalid"  # inputs not valid (timeout, damaged frame, not available)
    LEAVES_FORWARD = "leaves_forward"  # the next sample's selector is not forward
    ROLLBACK_END = "rollback_end"  # last sample of the bucket's roll-back after a dump
    PUSH_START = "push_start"  # first sample of a push into the heap, boom unloaded
    REPUSH_START = "repush_start"  # the same with the boom (partly) loaded: only a re-dig
    FAST = "fast"  # faster than walking pace: out of the heap
    REDIG_TIMEOUT = "redig_timeout"  # redig_within_s since backing out began (from the walker)
    DUMP_START = "dump_start"  # first sample of the dump tilt at the truck
    NONE = "none"

    __hash__ = object.__hash__


TRANSITIONS: Final[dict[tuple[State, Cue], State]] = {
    (State.TRAVEL, Cue.PUSH_START): State.LOADING,
    (State.TRAVEL, Cue.DUMP_START): State.UNLOADING,
    (State.LOADING, Cue.LEAVES_FORWARD): State.BACKING_OUT,
    (State.BACKING_OUT, Cue.PUSH_START): State.LOADING,
    (State.BACKING_OUT, Cue.REPUSH_START): State.LOADING,
    (State.BACKING_OUT, Cue.DUMP_START): State.UNLOADING,
    (State.BACKING_OUT, Cue.FAST): State.TRAVEL,
    (State.BACKING_OUT, Cue.REDIG_TIMEOUT): State.TRAVEL,
    (State.UNLOADING, Cue.ROLLBACK_END): State.TRAVEL,
    (State.TRAVEL, Cue.INVALID): State.TRAVEL,
    (State.LOADING, Cue.INVALID): State.TRAVEL,
    (State.BACKING_OUT, Cue.INVALID): State.TRAVEL,
    (State.UNLOADING, Cue.INVALID): State.TRAVEL,
}
# (state, cue) -> the label of the sample that shows the cue, where it differs from the state
# the sample leaves: a push or dump start belongs to the new phase, the last sample before
# the selector leaves forward and the roll-back's end to the old one, an invalid sample to none.
_SAMPLE_LABEL: Final[dict[tuple[State, Cue], State]] = {
    (State.TRAVEL, Cue.PUSH_START): State.LOADING,
    (State.TRAVEL, Cue.DUMP_START): State.UNLOADING,
    (State.BACKING_OUT, Cue.PUSH_START): State.LOADING,
    (State.BACKING_OUT, Cue.REPUSH_START): State.LOADING,
    (State.BACKING_OUT, Cue.DUMP_START): State.UNLOADING,
    (State.LOADING, Cue.INVALID): State.TRAVEL,
    (State.UNLOADING, Cue.INVALID): State.TRAVEL,
}
_PHASE_OF: Final = {
    State.TRAVEL: Phase.TRAVEL,
    State.LOADING: Phase.LOADING,
    State.BACKING_OUT: Phase.TRAVEL,
    State.UNLOADING: Phase.UNLOADING,
}


@dataclass(frozen=True)
class LabellerConfig:
    """Thresholds as fractions of the recording's own scales (`RecordingScale`).

    Tuned ONLY on the classic simulator, seeds 200-209 (12 cycles each, the default
    driver/site/material mix): 99.76 % of samples agree with its clean truth there.
    Measured, not tuned, on held-out recordings (simulate(40, 4242), (40, 7), single
    drivers, pressures scaled 0.6x / 1.5x, paved / soft sites, wet material, 50 m
    runs, a 6 t and a 16 t machine): 99.3-99.9 %. Most of what is left are
    boundaries a sample or three off.
    """

    walking_share: float = 0.6  # at most this share of the cruise speed while pushing
    standstill_share: float = 0.3  # near standstill (dumping): at most this share of cruise
    push_share: float = 0.5  # drive pressure of a push: this share of the push level
    push_hold_s: float = 0.3  # the push lasts at least this long (look-ahead)
    push_rise_s: float = 1.5  # how far back the start of the push's rise is searched
    push_flat_share: float = 0.01  # walking back, a rise per sample below this is the base
    push_rise_share: float = 0.06  # the push starts this share of the push level above its base
    speed_up_share: float = 0.1  # a push does not speed the machine up by more than this share
    speed_up_s: float = 1.0  # of the cruise speed within this (starting off does)
    redig_within_s: float = 9.0  # a re-dig's push comes this soon after the selector left forward
    dump_search_before_s: float = 1.5  # the dump's deepest bucket pressure: around the boom's
    dump_search_after_s: float = 2.5  # fall to the empty level
    dump_plateau_s: float = 5.0  # the carry level is read this far before the deepest point
    dump_drop_share: float = 0.04  # the tilt starts where the pressure is this far below carry
    rollback_s: float = 4.0  # the roll-back ends within this after the deepest point
    rollback_post_s: tuple[float, float] = (0.15, 0.5)  # the level after the roll-back
    boom_fall_hold_s: float = 1.0  # the boom stays unloaded this long after a dump
    smooth_samples: int = 5  # centred moving average of the pressures for the cues


@dataclass(frozen=True)
class RecordingScale:
    """Robust statistics of one recording (its valid samples) that the thresholds scale with."""

    cruise_kmh: float  # typical travel speed: 95th percentile of |speed|
    push_bar: float  # typical push: 97th percentile of the drive pressure
    boom_empty_bar: float  # 10th percentile of the boom pressure (bucket empty or on the ground)
    boom_loaded_bar: float  # 90th percentile (bucket loaded and lifted)

    @property
    def boom_mid_bar(self) -> float:
        return 0.5 * (self.boom_empty_bar + self.boom_loaded_bar)

    @classmethod
    def of(cls, signals: FloatArray, valid: npt.NDArray[np.bool_]) -> RecordingScale:
        ok = signals[valid]
        if len(ok) == 0:
            return cls(1.0, 1.0, 0.0, 1.0)
        speed = np.abs(ok[:, _SPEED])
        cruise = float(np.quantile(speed, 0.95))
        push = float(np.quantile(ok[:, _DRIVE], 0.97))
        lo, hi = np.quantile(ok[:, _BOOM], [0.10, 0.90])
        return cls(
            cruise_kmh=max(cruise, 1e-3),
            push_bar=max(push, 1e-3),
            boom_empty_bar=float(lo),
            boom_loaded_bar=float(max(hi, lo + 1e-3)),
        )


@dataclass(frozen=True)
class LabelledRecording:
    """The labels (0 travel, 1 loading, 2 unloading per sample) and what produced them."""

    phase: IntArray
    cues: dict[int, tuple[Cue, ...]]  # sample index -> the cues it shows (none: not listed)
    scale: RecordingScale
    invalid: int  # samples labelled travel because their inputs were invalid

    def intervals(self, phase: Phase) -> list[tuple[int, int]]:
        """[start, stop) sample ranges of `phase`."""
        mask = np.concatenate([[False], self.phase == int(phase), [False]])
        edges = np.flatnonzero(np.diff(mask.astype(np.int8)))
        return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def label_samples(
    signals: npt.ArrayLike,
    valid: npt.ArrayLike | None = None,
    config: LabellerConfig | None = None,
) -> LabelledRecording:
    """Label every sample of a recording: `signals` (N, 5) in INPUT_SIGNALS order, 50 Hz."""
    x = np.asarray(signals, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != len(INPUT_SIGNALS):
        raise ValueError(f"signals must be (N, {len(INPUT_SIGNALS)}), got {x.shape}")
    ok = np.all(np.isfinite(x), axis=1)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    ok &= np.isin(x[:, _SELECTOR], (Direction.NEUTRAL, Direction.FORWARD, Direction.REVERSE))
    cfg = config or LabellerConfig()
    scale = RecordingScale.of(x, ok)
    cues = recording_cues(_fill_invalid(x, ok), ok, scale, cfg)
    phase = np.empty(len(x), dtype=np.int64)
    state = State.TRAVEL
    none: tuple[Cue, ...] = ()
    redig_samples = _samples(cfg.redig_within_s)
    entered = 0  # sample at which the current state was entered
    for i in range(len(x)):
        shown = cues.get(i, none)
        if state is State.BACKING_OUT and i - entered >= redig_samples:
            shown = (*shown, Cue.REDIG_TIMEOUT)
        cue = next((c for c in shown if (state, c) in TRANSITIONS), Cue.NONE)
        phase[i] = int(_PHASE_OF[_SAMPLE_LABEL.get((state, cue), state)])
        after = TRANSITIONS.get((state, cue), state)
        if after is not state:
            entered = i + 1
        state = after
    return LabelledRecording(phase=phase, cues=cues, scale=scale, invalid=int(np.sum(~ok)))


def recording_cues(
    x: FloatArray, valid: npt.NDArray[np.bool_], scale: RecordingScale, cfg: LabellerConfig
) -> dict[int, tuple[Cue, ...]]:
    """Sample index -> the cues it shows, in `Cue` order; see the module header."""
    found: dict[Cue, npt.NDArray[np.int64]] = {}
    found[Cue.INVALID] = np.flatnonzero(~valid)
    forward = x[:, _SELECTOR] == Direction.FORWARD
    leaves = np.zeros(len(x), dtype=bool)
    # the selector of an invalid sample is not known to be forward
    leaves[:-1] = forward[:-1] & ~(forward[1:] & valid[1:])
    found[Cue.LEAVES_FORWARD] = np.flatnonzero(leaves)
    dumps = _dump_extent(x, scale, cfg)
    found[Cue.ROLLBACK_END] = np.asarray([end for _, _, end in dumps], dtype=np.int64)
    starts, boom_low = _push_starts(x, scale, cfg)
    found[Cue.PUSH_START] = starts[boom_low]
    found[Cue.REPUSH_START] = starts[~boom_low]
    found[Cue.FAST] = np.flatnonzero(np.abs(x[:, _SPEED]) > cfg.walking_share * scale.cruise_kmh)
    found[Cue.DUMP_START] = np.asarray([start for start, _, _ in dumps], dtype=np.int64)
    cues: dict[int, list[Cue]] = {}
    for cue in Cue:  # in priority order
        for i in found.get(cue, ()):
            cues.setdefault(int(i), []).append(cue)
    return {i: tuple(c) for i, c in cues.items()}


# -- cues ----------------------------------------------------------------------------


def _samples(seconds: float) -> int:
    return max(1, round(seconds / SAMPLE_PERIOD_S))


def _fill_invalid(x: FloatArray, valid: npt.NDArray[np.bool_]) -> FloatArray:
    """Invalid rows carry the last valid row (the first valid one before any): cues stay finite."""
    if valid.all() or not valid.any():
        return np.nan_to_num(x) if not valid.any() else x
    idx = np.where(valid, np.arange(len(x)), 0)
    np.maximum.accumulate(idx, out=idx)
    first = int(np.argmax(valid))
    idx[: first + 1] = first
    return x[idx]


def _smooth(v: FloatArray, k: int) -> FloatArray:
    if k <= 1 or len(v) < k:
        return v.copy()
    pad = k // 2
    padded = np.concatenate([np.full(pad, v[0]), v, np.full(k - 1 - pad, v[-1])])
    return np.convolve(padded, np.ones(k) / k, mode="valid")


def _future_max(v: FloatArray, k: int) -> FloatArray:
    """max(v[i+1 .. i+k]) for each i (v[i] itself at the end)."""
    n = len(v)
    out = v.copy()
    for j in range(1, min(k, n - 1) + 1):
        out[: n - j] = np.maximum(out[: n - j], v[j:])
    return out


def _future_min(v: FloatArray, k: int) -> FloatArray:
    return -_future_max(-v, k)


def _past_min(v: FloatArray, k: int) -> FloatArray:
    """min(v[i-k .. i]) for each i."""
    return _future_min(v[::-1], k)[::-1]


def _push_starts(
    x: FloatArray, scale: RecordingScale, cfg: LabellerConfig
) -> tuple[IntArray, npt.NDArray[np.bool_]]:
    """First sample of each push into the heap, and whether the boom was unloaded then.

    A push: selector forward, speed at most walking pace and neither rising in
    the next `speed_up_s` nor risen in the last (starting off is no push), drive
    pressure at least `push_share` of the recording's push level for
    `push_hold_s`. Its first sample is where the drive pressure's rise to it
    began: walking back from the push while the (smoothed) pressure falls, then
    forward again to where it is `push_rise_share` of the push level above that
    base, i.e. the bucket's touch.
    """
    drive = _smooth(x[:, _DRIVE], cfg.smooth_samples)
    speed = np.abs(x[:, _SPEED])
    forward = x[:, _SELECTOR] == Direction.FORWARD
    boom = _smooth(x[:, _BOOM], cfg.smooth_samples)
    hold = _samples(cfg.push_hold_s)
    pushing = drive >= cfg.push_share * scale.push_bar
    held = _future_min(pushing.astype(np.float64), hold) > 0.5  # pushing for `hold` samples
    forward_held = _future_min(forward.astype(np.float64), hold) > 0.5
    walking = speed <= cfg.walking_share * scale.cruise_kmh
    ahead = _samples(cfg.speed_up_s)
    margin = cfg.speed_up_share * scale.cruise_kmh
    # neither speeding up from here nor at the end of speeding up (a hard start's last second)
    not_speeding_up = (_future_max(speed, ahead) <= speed + margin) & (
        speed <= _past_min(speed, ahead) + margin
    )
    push = held & forward_held & walking & not_speeding_up
    onsets = np.flatnonzero(push & ~np.concatenate([[False], push[:-1]]))
    starts: list[int] = []
    flat = cfg.push_flat_share * scale.push_bar  # a rise per sample below this is the base
    back = _samples(cfg.push_rise_s)
    last = -1
    for c in onsets.tolist():
        lo = max(0, c - back, last + 1)
        j = c
        while j > lo and forward[j - 1] and drive[j - 1] < drive[j] - flat:
            j -= 1
        rise = np.flatnonzero(drive[j : c + 1] >= drive[j] + cfg.push_rise_share * scale.push_bar)
        start = j + (int(rise[0]) if len(rise) else 0)
        starts.append(min(c, max(lo, start)))
        last = c
    at = np.asarray(starts, dtype=np.int64)
    return at, boom[at] < scale.boom_mid_bar


def _dump_events(x: FloatArray, scale: RecordingScale, cfg: LabellerConfig) -> list[int]:
    """Samples where the boom pressure falls from loaded to empty near standstill (material out)."""
    boom = _smooth(x[:, _BOOM], cfg.smooth_samples)
    speed = np.abs(x[:, _SPEED])
    mid = scale.boom_mid_bar
    high = boom >= mid
    falls = np.flatnonzero(high[:-1] & ~high[1:]) + 1
    hold = _samples(cfg.boom_fall_hold_s)
    stays_low = _future_max(boom, hold) < mid
    still = speed <= cfg.standstill_share * scale.cruise_kmh
    return [int(i) for i in falls if stays_low[i] and still[i]]


def _dump_extent(
    x: FloatArray, scale: RecordingScale, cfg: LabellerConfig
) -> list[tuple[int, int, int]]:
    """(first tilt sample, deepest point, last roll-back sample) of each dump."""
    bucket = _smooth(x[:, _BUCKET], cfg.smooth_samples)
    n = len(x)
    out: list[tuple[int, int, int]] = []
    last_end = -1
    for fall in _dump_events(x, scale, cfg):
        lo = max(last_end + 1, fall - _samples(cfg.dump_search_before_s))
        hi = min(n, fall + _samples(cfg.dump_search_after_s))
        if hi <= lo:
            continue
        m = lo + int(np.argmin(bucket[lo:hi]))
        # start: where the pressure was last near its carry level before the deepest point
        p0 = max(last_end + 1, m - _samples(cfg.dump_plateau_s))
        if m - p0 < 2:
            continue
        carry = float(np.quantile(bucket[p0:m], 0.9))
        drop = cfg.dump_drop_share * (carry - bucket[m])
        above = np.flatnonzero(bucket[p0:m] >= carry - drop)
        start = p0 + (int(above[-1]) + 1 if len(above) else 0)
        # end: the roll-back's flow pressure drops away after its highest point
        r_hi = min(n, m + _samples(cfg.rollback_s))
        if r_hi - m < 3:
            continue
        peak = m + 1 + int(np.argmax(bucket[m + 1 : r_hi]))
        a, b = peak + _samples(cfg.rollback_post_s[0]), peak + _samples(cfg.rollback_post_s[1])
        post = float(np.median(bucket[a:b])) if b <= n and b > a else float(bucket[-1])
        half = 0.5 * (bucket[peak] + post)
        below = np.flatnonzero(bucket[peak:r_hi] <= half)
        end = peak + (int(below[0]) if len(below) else 0)
        start = min(max(start, 0), m)
        end = max(min(end, n - 1), m)
        out.append((start, m, end))
        last_end = end
    return out
