"""Feature preparation shared by training and serving, so the two cannot drift.

Only what can run online (the paper's rule): the direction selector mapped to
+1/0/-1, a causal first-order low-pass filter applied sample by sample,
normalisation with statistics of the training split, and sliding windows
labelled by their last sample (or, with a look-ahead, by an earlier one, which
delays every decision by `lookahead` samples).

The batch functions (for training) and `StreamingFeatures` (for the gateway)
compute the same numbers; a test holds them to it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from can_gateway.core.signals import INPUT_SIGNALS, SAMPLE_PERIOD_S, Direction

FloatArray = npt.NDArray[np.float64]
# core.features_kernel.low_pass or its compiled form: (inputs, state, alpha, restart) -> rows
LowPass = Callable[[FloatArray, FloatArray, float, bool], FloatArray]

DIRECTION_INDEX = INPUT_SIGNALS.index("DirectionSelector")
ALLOWED_WINDOWS = (9, 15, 25)


def direction_feature(selector: float) -> float:
    """Joystick F/N/R as +1/0/-1; 'not available' (or anything else) is NaN, i.e. invalid."""
    if selector == Direction.FORWARD:
        return 1.0
    if selector == Direction.REVERSE:
        return -1.0
    if selector == Direction.NEUTRAL:
        return 0.0
    return float("nan")


def physical_to_inputs(signals: npt.ArrayLike) -> FloatArray:
    """(N, 5) physical signals in INPUT_SIGNALS order -> model inputs (direction mapped)."""
    x = np.array(signals, dtype=np.float64, copy=True)
    if x.ndim != 2 or x.shape[1] != len(INPUT_SIGNALS):
        raise ValueError(f"expected shape (N, {len(INPUT_SIGNALS)}), got {x.shape}")
    d = x[:, DIRECTION_INDEX]
    mapped = np.full_like(d, np.nan)
    mapped[d == Direction.FORWARD] = 1.0
    mapped[d == Direction.REVERSE] = -1.0
    mapped[d == Direction.NEUTRAL] = 0.0
    x[:, DIRECTION_INDEX] = mapped
    return x


def lowpass_alpha(tau_s: float, period_s: float = SAMPLE_PERIOD_S) -> float:
    """Smoothing factor of the discrete first-order low-pass y += alpha * (x - y)."""
    if tau_s < 0 or period_s <= 0:
        raise ValueError("filter time constant must be >= 0 and sample period > 0")
    return period_s / (tau_s + period_s)


def lowpass(x: npt.ArrayLike, alpha: float) -> FloatArray:
    """Causal first-order low-pass over axis 0, started at the first sample (no start-up transient)."""
    data = np.asarray(x, dtype=np.float64)
    out = np.empty_like(data)
    if len(data) == 0:
        return out
    y = data[0].copy()
    for i in range(len(data)):
        y += alpha * (data[i] - y)
        out[i] = y
    return out


@dataclass(frozen=True)
class Normaliser:
    mean: tuple[float, ...]
    std: tuple[float, ...]

    @classmethod
    def fit(cls, x: npt.ArrayLike) -> Normaliser:
        data = np.asarray(x, dtype=np.float64)
        mean = np.nanmean(data, axis=0)
        std = np.nanstd(data, axis=0)
        std = np.where(std < 1e-6, 1.0, std)  # a constant input must not blow up
        return cls(tuple(float(v) for v in mean), tuple(float(v) for v in std))

    def apply(self, x: npt.ArrayLike) -> FloatArray:
        out: FloatArray = (np.asarray(x, dtype=np.float64) - np.asarray(self.mean)) / np.asarray(
            self.std
        )
        return out


@dataclass(frozen=True)
class FeatureSpec:
    """Everything needed to turn physical samples into model windows; stored in the model sidecar."""

    normaliser: Normaliser
    window: int = 25
    filter_tau_s: float = 0.1
    lookahead: int = 0
    sample_period_s: float = SAMPLE_PERIOD_S
    signals: tuple[str, ...] = field(default=INPUT_SIGNALS)

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ValueError("window must be >= 1")
        if not 0 <= self.lookahead < self.window:
            raise ValueError("lookahead must be in 0..window-1")
        if len(self.normaliser.mean) != len(self.signals) or len(self.normaliser.std) != len(
            self.signals
        ):
            raise ValueError("normalisation statistics do not match the signal count")

    @property
    def alpha(self) -> float:
        return lowpass_alpha(self.filter_tau_s, self.sample_period_s)

    @property
    def delay_s(self) -> float:
        """Decision delay the look-ahead costs."""
        return self.lookahead * self.sample_period_s

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["normaliser"] = {"mean": list(self.normaliser.mean), "std": list(self.normaliser.std)}
        d["signals"] = list(self.signals)
        d["delay_s"] = self.delay_s
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FeatureSpec:
        n = d["normaliser"]
        return cls(
            normaliser=Normaliser(tuple(map(float, n["mean"])), tuple(map(float, n["std"]))),
            window=_whole(d["window"], "window"),
            filter_tau_s=float(d["filter_tau_s"]),
            lookahead=_whole(d.get("lookahead", 0), "lookahead"),
            sample_period_s=float(d.get("sample_period_s", SAMPLE_PERIOD_S)),
            signals=tuple(d["signals"]),
        )


def _whole(value: object, name: str) -> int:
    """A count from a sidecar: an integer, or a float with no fraction (JSON may write 25.0);
    ValueError for anything else, so a window of 25.7 is refused rather than cut to 25."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name} must be a whole number, not {value!r}")
    if isinstance(value, float) and not (math.isfinite(value) and value.is_integer()):
        raise ValueError(f"{name} must be a whole number, not {value!r}")
    return int(value)


def filtered_inputs(
    signals: npt.ArrayLike, tau_s: float, period_s: float = SAMPLE_PERIOD_S
) -> FloatArray:
    """Physical signals of one continuous recording -> filtered model inputs (before normalisation)."""
    return lowpass(physical_to_inputs(signals), lowpass_alpha(tau_s, period_s))


def make_windows(features: npt.ArrayLike, window: int) -> FloatArray:
    """(N, F) -> (N - window + 1, window, F) read-only view; window k ends at sample k + window - 1."""
    data = np.asarray(features, dtype=np.float64)
    if len(data) < window:
        return np.empty((0, window, data.shape[1]))
    v = np.lib.stride_tricks.sliding_window_view(data, window, axis=0)  # (M, F, window)
    return np.swapaxes(v, 1, 2)


def window_labels(labels: npt.ArrayLike, window: int, lookahead: int = 0) -> npt.NDArray[np.int64]:
    """Label of each window: its last sample's, or `lookahead` samples earlier."""
    y = np.asarray(labels)
    if len(y) < window:
        return np.empty(0, dtype=np.int64)
    return y[window - 1 - lookahead : len(y) - lookahead].astype(np.int64)


def prepare(signals: npt.ArrayLike, spec: FeatureSpec) -> FloatArray:
    """Batch path: physical (N, 5) -> windows (N - window + 1, window, 5) as float32-ready float64."""
    x = spec.normaliser.apply(filtered_inputs(signals, spec.filter_tau_s, spec.sample_period_s))
    return make_windows(x, spec.window)


class WindowFeatures(Protocol):
    """What the pipeline needs of its features: one sample in, a full window (or None) out."""

    def push(
        self, sample: Sequence[float] | npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float32] | None: ...
    def reset(self) -> None: ...
    @property
    def latest(self) -> npt.NDArray[np.float32]: ...


class _FilteredRows:
    """The online low-pass, one sample at a time: what both feature paths of the engines share."""

    def __init__(self, spec: FeatureSpec) -> None:
        self.spec = spec
        self._alpha = spec.alpha
        self._state: list[float] = [0.0] * len(spec.signals)  # the low-pass filter's state
        self.count = 0  # samples since the last reset

    def reset(self) -> None:
        """Forget history (after invalid inputs): the next window is full only after `window` samples."""
        self.count = 0

    def _filtered(self, sample: Sequence[float] | npt.NDArray[np.float64]) -> list[float]:
        # Five values: Python floats beat numpy's per-call overhead, with the same IEEE
        # double operations in the same order as the batch path (filtered_inputs).
        row = sample.tolist() if isinstance(sample, np.ndarray) else [float(v) for v in sample]
        row[DIRECTION_INDEX] = direction_feature(row[DIRECTION_INDEX])
        if self.count == 0:
            state = row
        else:  # state += alpha * (row - state)
            alpha = self._alpha
            state = [s + alpha * (r - s) for s, r in zip(self._state, row, strict=True)]
        self._state = state
        self.count += 1
        return state


class StreamingFeatures(_FilteredRows):
    """Online path: one physical sample in, the current window out.

    The ring buffer holds each row twice (at i and i + window), so the newest
    `window` rows are always one contiguous slice: no allocation per sample.
    """

    def __init__(self, spec: FeatureSpec) -> None:
        super().__init__(spec)
        n = len(spec.signals)
        self._mean: list[float] = np.asarray(spec.normaliser.mean, dtype=np.float64).tolist()
        self._inv_std: list[float] = (
            1.0 / np.asarray(spec.normaliser.std, dtype=np.float64)
        ).tolist()
        self._buf = np.zeros((2 * spec.window, n), dtype=np.float32)
        self._pos = 0

    @property
    def latest(self) -> npt.NDArray[np.float32]:
        """The newest normalised sample [F] (a view; valid after a push)."""
        row: npt.NDArray[np.float32] = self._buf[self._pos + self.spec.window - 1]
        return row

    def reset(self) -> None:
        super().reset()
        self._pos = 0

    def push(
        self, sample: Sequence[float] | npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float32] | None:
        """Add one physical sample (INPUT_SIGNALS order); returns the (window, F) view once full."""
        state = self._filtered(sample)
        normed = [(s - m) * k for s, m, k in zip(state, self._mean, self._inv_std, strict=True)]
        w = self.spec.window
        pos = self._pos
        buf = self._buf
        buf[pos] = normed
        buf[pos + w] = normed
        self._pos = (pos + 1) % w
        if self.count < w:
            return None
        return buf[self._pos : self._pos + w]


class DeferredFeatures(_FilteredRows):
    """Batch path of the engines: the same filter per sample, normalisation and windows on arrays.

    `push` says whether a window is full, as StreamingFeatures does (returning a
    placeholder, not the window); `windows(n)` then builds the last n full windows
    at once, identical to the ones StreamingFeatures would have returned (the
    same doubles, the same rounding to float32). The rows of the last `window - 1`
    samples carry over to the next call, so windows may span calls.
    """

    def __init__(self, spec: FeatureSpec) -> None:
        super().__init__(spec)
        self._mean_a = np.asarray(spec.normaliser.mean, dtype=np.float64)
        self._inv_std_a = 1.0 / np.asarray(spec.normaliser.std, dtype=np.float64)
        self._rows: list[list[float]] = []
        self._ends: list[int] = []  # rows index of each full window's last sample
        self._starts: list[int] = []  # rows index of each first sample after a reset
        self._tail = np.zeros((0, len(spec.signals)), dtype=np.float32)
        self._placeholder = np.zeros((), dtype=np.float32)

    def push(
        self, sample: Sequence[float] | npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float32] | None:
        self._rows.append(self._filtered(sample))
        if self.count == 1:
            self._starts.append(len(self._rows) - 1)
        if self.count < self.spec.window:
            return None
        self._ends.append(len(self._rows) - 1)
        return self._placeholder

    def push_block(self, samples: FloatArray, low_pass: LowPass) -> int:
        """`push` of every row of `samples` (physical, INPUT_SIGNALS order) in one call of
        `low_pass` (core.features_kernel.low_pass or its compiled form); returns how many
        of them completed a window."""
        m = len(samples)
        if not m:
            return 0
        inputs = physical_to_inputs(samples)
        state = np.array(self._state, dtype=np.float64)
        filtered = low_pass(inputs, state, self._alpha, self.count == 0)
        self._state = state.tolist()
        first = len(self._rows)
        self._rows.extend(filtered.tolist())
        if self.count == 0:
            self._starts.append(first)
        w = self.spec.window
        complete = max(0, w - 1 - self.count)  # rows before the first full window
        self._ends.extend(range(first + complete, first + m))
        self.count += m
        return max(0, m - complete)

    @property
    def latest(self) -> npt.NDArray[np.float32]:
        """The newest normalised sample [F] (valid after a push), as StreamingFeatures.latest."""
        state = np.asarray(self._state, dtype=np.float64)
        return ((state - self._mean_a) * self._inv_std_a).astype(np.float32)

    def windows(self, n: int) -> npt.NDArray[np.float32]:
        """The n full windows pushed since the last call, in order: (n, window, F)."""
        if n != len(self._ends):
            raise ValueError(f"{len(self._ends)} full windows pending, {n} asked for")
        w = self.spec.window
        rows = np.array(self._rows, dtype=np.float64).reshape(-1, len(self.spec.signals))
        normed = ((rows - self._mean_a) * self._inv_std_a).astype(np.float32)
        history = np.concatenate([self._tail, normed]) if len(self._tail) else normed
        start = np.asarray(self._ends, dtype=np.int64) + len(self._tail) - (w - 1)
        if not n:
            out = np.zeros((0, w, len(self.spec.signals)), dtype=np.float32)
        else:
            out = make_windows(history, w)[start].astype(np.float32)
        self._tail = history[-(w - 1) :] if w > 1 else history[:0]
        self._clear()
        return out

    def samples(
        self,
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
        """For a streaming model: the samples pushed since the last call, normalised [T, F],
        where the window restarted before a sample (its state resets there) and which
        samples completed a window (their outputs are the ones used), both [T]."""
        rows = np.array(self._rows, dtype=np.float64).reshape(-1, len(self.spec.signals))
        normed = ((rows - self._mean_a) * self._inv_std_a).astype(np.float32)
        starts = np.zeros(len(rows), dtype=bool)
        starts[self._starts] = True
        full = np.zeros(len(rows), dtype=bool)
        full[self._ends] = True
        self._clear()
        return normed, starts, full

    def _clear(self) -> None:
        self._rows.clear()
        self._ends.clear()
        self._starts.clear()
