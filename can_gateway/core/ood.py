"""Input envelope of a model and the streaming guard that says when inputs leave it.

What belongs here: fitting the envelope from a model's physical training
signals (`fit_envelope`, offline, numpy), its sidecar form (`InputEnvelope`,
the `input_envelope` key of `models/NAME.onnx.json`), the label-free
definition of "working time" (`working_mask`) that the fit, `calibrate` and the
acceptance figures share, and `OodGuard`, the pure per-sample check the
pipeline runs before the model. No I/O, no clock (time is the `t` argument).

The envelope has three parts:

- hard ranges: per continuous signal, [q0.1% - m, q99.9% + m] of the training
  samples with m = `range_margin_share` of that span + an absolute margin
  (15 bar, 2 km/h). Wide on purpose: they catch wiring-class faults (a sign
  flip, road travel far above what was trained), not a bigger machine;
- levels: per pressure, a decaying peak of |low-passed value| (low-pass 0.2 s
  against single-sample spikes; decay time constant 60 s, so the peak of the
  last lift or push is remembered across a whole Y cycle). A machine of the
  trained envelope never shows more than its training peaks; the limit is
  `level_margin` (1.4) x the 99.9 % quantile of the level over the training
  samples. A machine whose pressures are 3x shows 3x its peaks within one
  cycle and keeps the level above the limit for the following minute. At a
  start, a clock going back or after 1 s without samples the low-pass starts
  from rest (0), not at the sample: a first sample taken at a dig's peak is
  not seconds of that pressure, so the level reads low for a few time
  constants, never high (with no low-pass, prefilter 0, the level is the sample);
- reference: quantiles (5..95 %) of each signal over working time, which
  `can-gateway calibrate` maps a machine's own quantiles onto.

Hysteresis: the guard enters out-of-distribution after `enter_s` (0.1 s) of
continuous evidence (any range or level check failing) and leaves it after
`exit_s` (15 s) without any (a stretch within 1 ns of either counts as reaching it:
timestamps are floats). The long exit bridges the unloaded leg of a Y
cycle, where a machine with 3x pressures has its level dip under the limit
for 3-30 s (design seeds: with 3 s it left and re-entered once a cycle, with
15 s two to eight times in 30 cycles); a machine inside the envelope never
enters, so it costs nothing there. The decaying level adds its own slow hold.

Working time (no labels, no pressure scale): the machine moves
(|speed| >= 0.5 km/h), or its hydraulics are active: bucket or boom pressure
changed by more than 10 % of its own 5-95 % spread within the last 2 s.
Ratios only, so a machine whose pressures read 3x has the same working time.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, NamedTuple

import numpy as np
import numpy.typing as npt

from can_gateway.core.signals import INPUT_SIGNALS, INPUT_UNITS, SAMPLE_PERIOD_S

ENVELOPE_FORMAT: Final = "can-gateway-envelope/1"
SIDECAR_KEY: Final = "input_envelope"

PRESSURE_SIGNALS: Final = (
    "BucketCylPressureDiff",
    "DriveCircuitPressureDiff",
    "BoomCylPressureDiff",
)
# Signals with a hard range; the direction selector is an enum (the input monitor checks it).
RANGE_SIGNALS: Final = (*PRESSURE_SIGNALS, "VehicleSpeed")
# Working-time quantiles stored as the calibration reference.
REFERENCE_QUANTILES: Final = (0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95)
HYDRAULIC_SIGNALS: Final = ("BucketCylPressureDiff", "BoomCylPressureDiff")

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


# --------------------------------------------------------------------------- working time
@dataclass(frozen=True)
class WorkingDefinition:
    speed_kmh: float = 0.5  # moving at or above this |speed|
    hydraulic_window_s: float = 2.0  # ... or a pressure changed within this span
    hydraulic_change_share: float = 0.1  # by more than this share of its own 5-95 % spread

    def to_dict(self) -> dict[str, float]:
        return {
            "speed_kmh": self.speed_kmh,
            "hydraulic_window_s": self.hydraulic_window_s,
            "hydraulic_change_share": self.hydraulic_change_share,
        }


def working_mask(
    signals: npt.ArrayLike,
    valid: npt.ArrayLike | None = None,
    *,
    definition: WorkingDefinition | None = None,
    period_s: float = SAMPLE_PERIOD_S,
) -> BoolArray:
    """Which samples of one recording are working time (module docs); invalid samples never are."""
    d = definition or WorkingDefinition()
    x = np.asarray(signals, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != len(INPUT_SIGNALS):
        raise ValueError(f"expected shape (N, {len(INPUT_SIGNALS)}), got {x.shape}")
    ok = np.ones(len(x), dtype=bool) if valid is None else np.asarray(valid, dtype=bool).copy()
    ok &= np.all(np.isfinite(x), axis=1)
    working = ok & (np.abs(x[:, INPUT_SIGNALS.index("VehicleSpeed")]) >= d.speed_kmh)
    n = len(x)
    span = max(1, round(d.hydraulic_window_s / period_s))
    if n == 0 or not ok.any():
        out: npt.NDArray[np.bool_] = working & ok
        return out
    for name in HYDRAULIC_SIGNALS:
        column = x[:, INPUT_SIGNALS.index(name)].copy()
        q05, q95 = np.quantile(column[ok], [0.05, 0.95])
        threshold = d.hydraulic_change_share * float(q95 - q05)
        if not threshold > 0:
            continue
        # Running max - min over the last `span` samples (invalid samples do not count).
        hi = np.where(ok, column, -np.inf)
        lo = np.where(ok, column, np.inf)
        pad = span - 1
        hi_w = np.lib.stride_tricks.sliding_window_view(
            np.concatenate([np.full(pad, -np.inf), hi]), span
        ).max(axis=1)
        lo_w = np.lib.stride_tricks.sliding_window_view(
            np.concatenate([np.full(pad, np.inf), lo]), span
        ).min(axis=1)
        with np.errstate(invalid="ignore"):
            working |= ok & ((hi_w - lo_w) > threshold)
    result: npt.NDArray[np.bool_] = working
    return result


# --------------------------------------------------------------------------- envelope
@dataclass(frozen=True)
class EnvelopeConfig:
    """How `fit_envelope` draws the envelope around training data (values: module docs)."""

    range_quantiles: tuple[float, float] = (0.001, 0.999)
    range_margin_share: float = 0.5
    range_margin_bar: float = 15.0
    range_margin_kmh: float = 2.0
    level_tau_s: float = 60.0
    level_prefilter_tau_s: float = 0.2
    level_quantile: float = 0.999
    level_margin: float = 1.4
    enter_s: float = 0.1
    exit_s: float = 15.0
    working: WorkingDefinition = field(default_factory=WorkingDefinition)


# For a model trained on the domain-randomised simulator: its training data already spans
# machine classes and per-circuit pressure levels (+-25 %), so the envelope needs less
# margin than around one machine. Chosen on four fresh random-domain runs (seeds
# 900001-900004, none a study test run): no flag at 1x on any, 86-100 % of working samples
# flagged with every pressure 3x (the defaults: 78-99 %, since their level limits sat above
# the DBC's 400 bar, where a 3x machine's readings clip).
POPULATION_ENVELOPE: Final = EnvelopeConfig(range_margin_share=0.2, level_margin=1.2)


@dataclass(frozen=True)
class InputEnvelope:
    """The sidecar's `input_envelope`, checked; what OodGuard and calibrate read."""

    ranges: dict[str, tuple[float, float]]
    level_limits: dict[str, float]
    level_tau_s: float
    level_prefilter_tau_s: float
    enter_s: float
    exit_s: float
    reference_quantiles: tuple[float, ...]
    reference: dict[str, tuple[float, ...]]
    working: WorkingDefinition
    raw: dict[str, Any]  # the dict as stored, for the sidecar

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> InputEnvelope:
        """Parse and check a stored envelope; ValueError (one line) when it is malformed."""
        if not isinstance(d, Mapping):
            raise ValueError("input_envelope is not an object")
        if d.get("format") != ENVELOPE_FORMAT:
            raise ValueError(
                f"input_envelope format {d.get('format')!r}, expected {ENVELOPE_FORMAT!r}"
            )
        try:
            ranges = {name: (float(lo), float(hi)) for name, (lo, hi) in dict(d["ranges"]).items()}
            levels = d["levels"]
            limits = {name: float(v) for name, v in dict(levels["limit"]).items()}
            hysteresis = d["hysteresis"]
            ref = d["reference"]
            quantiles = tuple(float(q) for q in ref["quantiles"])
            reference = {
                name: tuple(float(v) for v in values)
                for name, values in dict(ref["signals"]).items()
            }
            w = d.get("working", {})
            working = WorkingDefinition(**{k: float(v) for k, v in dict(w).items()})
            env = cls(
                ranges=ranges,
                level_limits=limits,
                level_tau_s=float(levels["tau_s"]),
                level_prefilter_tau_s=float(levels["prefilter_tau_s"]),
                enter_s=float(hysteresis["enter_s"]),
                exit_s=float(hysteresis["exit_s"]),
                reference_quantiles=quantiles,
                reference=reference,
                working=working,
                raw=dict(d),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"input_envelope is malformed: {type(exc).__name__} {exc}") from None
        env._check()
        return env

    def _check(self) -> None:
        for name, (lo, hi) in self.ranges.items():
            if name not in RANGE_SIGNALS or not (
                math.isfinite(lo) and math.isfinite(hi) and lo < hi
            ):
                raise ValueError(f"input_envelope range of {name!r} is not a finite lo < hi")
        for name, limit in self.level_limits.items():
            if name not in PRESSURE_SIGNALS or not (math.isfinite(limit) and limit > 0):
                raise ValueError(f"input_envelope level limit of {name!r} is not > 0")
        for name in ("level_tau_s", "level_prefilter_tau_s", "enter_s", "exit_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"input_envelope {name} must be >= 0")
        if self.level_tau_s <= 0:
            raise ValueError("input_envelope level tau_s must be > 0")
        for name, values in self.reference.items():
            if name not in INPUT_SIGNALS or len(values) != len(self.reference_quantiles):
                raise ValueError(
                    f"input_envelope reference of {name!r} does not match its quantiles"
                )
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"input_envelope reference of {name!r} is not finite")


def _levels(x: FloatArray, t: FloatArray, tau_s: float, prefilter_tau_s: float) -> FloatArray:
    """The guard's level statistic over a recording, sample by sample (same code as OodGuard)."""
    tracker = _LevelTracker(range(x.shape[1]), tau_s, prefilter_tau_s)
    out = np.empty_like(x)
    for i in range(len(x)):
        out[i] = tracker.step(float(t[i]), x[i].tolist())
    return out


def fit_envelope(
    signals: npt.ArrayLike,
    valid: npt.ArrayLike | None = None,
    *,
    t: npt.ArrayLike | None = None,
    config: EnvelopeConfig | None = None,
    source: str = "",
    period_s: float = SAMPLE_PERIOD_S,
) -> dict[str, Any]:
    """The `input_envelope` sidecar dict from physical training signals (N, 5), INPUT_SIGNALS order.

    `signals` is one continuous recording (or recordings joined end to end:
    the level statistic then runs across the joint, which only makes it
    larger, i.e. the envelope wider); `valid` masks samples to ignore; `t`
    defaults to k * period. `source` says what the data was, for the sidecar.
    """
    cfg = config or EnvelopeConfig()
    x = np.asarray(signals, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != len(INPUT_SIGNALS):
        raise ValueError(f"expected shape (N, {len(INPUT_SIGNALS)}), got {x.shape}")
    ok = np.ones(len(x), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    ok = ok & np.all(np.isfinite(x), axis=1)
    if ok.sum() < 1000:
        raise ValueError(f"fit_envelope needs at least 1000 valid samples, got {int(ok.sum())}")
    times = np.arange(len(x)) * period_s if t is None else np.asarray(t, dtype=np.float64)
    good = x[ok]
    ranges: dict[str, list[float]] = {}
    for name in RANGE_SIGNALS:
        column = good[:, INPUT_SIGNALS.index(name)]
        lo, hi = (float(v) for v in np.quantile(column, cfg.range_quantiles))
        absolute = cfg.range_margin_kmh if INPUT_UNITS[name] == "km/h" else cfg.range_margin_bar
        margin = cfg.range_margin_share * (hi - lo) + absolute
        ranges[name] = [round(lo - margin, 3), round(hi + margin, 3)]
    pressure_idx = [INPUT_SIGNALS.index(n) for n in PRESSURE_SIGNALS]
    levels = _levels(x[ok][:, pressure_idx], times[ok], cfg.level_tau_s, cfg.level_prefilter_tau_s)
    training_levels = {
        name: float(np.quantile(levels[:, j], cfg.level_quantile))
        for j, name in enumerate(PRESSURE_SIGNALS)
    }
    working = working_mask(x, ok, definition=cfg.working, period_s=period_s)
    if working.sum() < 1000:
        raise ValueError(
            f"fit_envelope needs at least 1000 working samples, got {int(working.sum())}"
        )
    reference = {
        name: [round(float(v), 4) for v in np.quantile(x[working, i], REFERENCE_QUANTILES)]
        for i, name in enumerate(INPUT_SIGNALS)
        if name in RANGE_SIGNALS
    }
    return {
        "format": ENVELOPE_FORMAT,
        "description": (
            "inputs outside this envelope give fault out_of_distribution"
            " (can_gateway/core/ood.py explains every key)"
        ),
        "fitted_on": {
            "source": source,
            "samples": int(ok.sum()),
            "working_samples": int(working.sum()),
        },
        "ranges": ranges,
        "levels": {
            "statistic": "decaying peak of |low-passed pressure|",
            "tau_s": cfg.level_tau_s,
            "prefilter_tau_s": cfg.level_prefilter_tau_s,
            "quantile": cfg.level_quantile,
            "margin": cfg.level_margin,
            "training": {k: round(v, 3) for k, v in training_levels.items()},
            "limit": {k: round(cfg.level_margin * v, 3) for k, v in training_levels.items()},
        },
        "hysteresis": {"enter_s": cfg.enter_s, "exit_s": cfg.exit_s},
        "working": cfg.working.to_dict(),
        "reference": {
            "over": "working time",
            "quantiles": list(REFERENCE_QUANTILES),
            "signals": reference,
        },
    }


# --------------------------------------------------------------------------- guard
class _LevelTracker:
    """Per signal: a low-pass (against spikes) and a decaying peak of its magnitude; O(1) a step.

    Reads the columns `index` of each full sample row. The per-step factors are
    recomputed only when the sample spacing changes (at 50 Hz: once).
    """

    GAP_S: Final = 1.0  # a longer silence restarts the low-pass (its history is stale)

    def __init__(self, index: Sequence[int], tau_s: float, prefilter_tau_s: float) -> None:
        self.index = tuple(index)
        self.n = len(self.index)
        self.tau_s = tau_s
        self.prefilter_tau_s = prefilter_tau_s
        self._dt = -1.0
        self._alpha = 0.0
        self._decay = 1.0
        self.reset()

    def reset(self) -> None:
        self.last_t: float | None = None
        self.filtered = [0.0] * self.n
        self.level = [0.0] * self.n

    def step(self, t: float, row: Sequence[float]) -> list[float]:
        last = self.last_t
        self.last_t = t
        filtered, level = self.filtered, self.level
        if last is None or not t >= last or t - last > self.GAP_S:
            # Start (or time went back), or after a gap: the low-pass has no history and
            # starts from rest, so the sample it would start at (a dig's peak, say) cannot
            # stand for seconds of it; it reads low for its first time constants, never high.
            # Without a low-pass the level is the sample. The peak decays over the gap.
            decay = 0.0 if last is None or not t >= last else math.exp(-(t - last) / self.tau_s)
            at_rest = self.prefilter_tau_s > 0.0
            for j, i in enumerate(self.index):
                v = 0.0 if at_rest else row[i]
                filtered[j] = v
                m = v if v >= 0.0 else -v
                d = level[j] * decay
                level[j] = m if m > d else d
            return level
        dt = t - last
        if abs(dt - self._dt) > 1e-9:
            self._dt = dt
            self._alpha = dt / (self.prefilter_tau_s + dt) if dt > 0 else 0.0
            self._decay = math.exp(-dt / self.tau_s)
        a, decay = self._alpha, self._decay
        for j, i in enumerate(self.index):
            f = filtered[j]
            f += a * (row[i] - f)
            filtered[j] = f
            m = f if f >= 0.0 else -f
            d = level[j] * decay
            level[j] = m if m > d else d
        return level


class OodState(NamedTuple):
    """One guard verdict; `signal` and `check` say what put it out of distribution."""

    ood: bool
    signal: str | None = None
    check: str | None = None  # "range" or "level"
    value: float = 0.0
    limit: float = 0.0


_IN = OodState(False)


class OodGuard:
    """Streaming out-of-distribution check, one 50 Hz sample at a time (module docs).

    `step(t, values)` takes the sample's time and its five physical values in
    INPUT_SIGNALS order (after any per-machine calibration); state is explicit
    and `reset()` forgets it.
    """

    def __init__(self, envelope: InputEnvelope) -> None:
        self.envelope = envelope
        self._range_checks = [
            (INPUT_SIGNALS.index(name), name, lo, hi) for name, (lo, hi) in envelope.ranges.items()
        ]
        self._level_names = [n for n in PRESSURE_SIGNALS if n in envelope.level_limits]
        self._level_idx = [INPUT_SIGNALS.index(n) for n in self._level_names]
        self._level_limits = [envelope.level_limits[n] for n in self._level_names]
        self._tracker = _LevelTracker(
            self._level_idx, envelope.level_tau_s, envelope.level_prefilter_tau_s
        )
        self._enter_s = envelope.enter_s - 1e-9
        self._exit_s = envelope.exit_s - 1e-9
        self.reset()

    def reset(self) -> None:
        self.ood = False
        self.state = _IN
        self._evidence_since: float | None = None
        self._clear_since: float | None = None
        self._last_t: float | None = None
        self._tracker.reset()

    def step(self, t: float, values: Sequence[float]) -> OodState:
        if self._last_t is not None and not t >= self._last_t:
            self.reset()  # time went back: nothing learnt on the old clock holds
        self._last_t = t
        evidence = self._evidence(t, values)
        if evidence is not None:
            self._clear_since = None
            if self._evidence_since is None:
                self._evidence_since = t
            if not self.ood and t - self._evidence_since >= self._enter_s:
                self.ood = True
            if self.ood:
                self.state = evidence
        else:
            self._evidence_since = None
            if self.ood:
                if self._clear_since is None:
                    self._clear_since = t
                if t - self._clear_since >= self._exit_s:
                    self.ood = False
                    self.state = _IN
        return self.state if self.ood else _IN

    def _evidence(self, t: float, values: Sequence[float]) -> OodState | None:
        """The first failing check of this sample (ranges, then levels), or None."""
        found: OodState | None = None
        for i, name, lo, hi in self._range_checks:
            v = values[i]
            if not lo <= v <= hi:
                found = OodState(True, name, "range", float(v), hi if v > hi else lo)
                break
        levels = self._tracker.step(t, values)
        if found is None:
            for j, limit in enumerate(self._level_limits):
                if levels[j] > limit:
                    return OodState(True, self._level_names[j], "level", levels[j], limit)
        return found
