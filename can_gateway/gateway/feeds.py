"""How a pipeline's valid samples reach the model, and its outputs come back: two feeds.

What belongs here: the model's side of a tick. A feed takes each valid sample
(`push`, which says whether the sample has an output to use and in which batch
row), and for a batch of rows gives the model's outputs (`score`) or hands the
windows to a scorer running elsewhere (`take`). Two implementations, the same
outputs to the bit:

- `TickFeed` (live, and replay frame by frame): a window per sample, built as
  the sample arrives (core.features.StreamingFeatures); a streaming model is
  stepped once per sample with its state carried.
- `ArrayFeed` (replay of a log as arrays): the same filter per sample, but
  normalisation and windows for a whole batch at once just before the model
  call (core.features.DeferredFeatures); a streaming model runs its sequence
  form over the batch, one call per stretch between restarts.

The pipeline is built with one of them and does not know which; counting,
events and the fault rules stay the pipeline's. What does not belong here:
decoding, validation, the supervisor, anything after the model.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, TypeVar

import numpy as np
import numpy.typing as npt

from can_gateway.core.features import DeferredFeatures, FeatureSpec, LowPass, StreamingFeatures

State = TypeVar("State")
FloatArray = npt.NDArray[np.float32]
# What a scoring attempt gave: probabilities [n, 3], or the exception the model raised.
ScoreOutcome = np.ndarray | BaseException


class Scorer(Protocol):
    """A windowed model: windows [n, window, F] in, probabilities [n, 3] out."""

    def predict(self, windows: np.ndarray) -> np.ndarray: ...


class StepScorer(Protocol):
    """A streaming model (adapters/stream_scorer.StreamScorer): one step per sample with
    its state carried, `reset` to start over, and the sequence form over many samples."""

    def step(self, x: np.ndarray) -> np.ndarray: ...
    def reset(self) -> None: ...
    def sequence(self, x: np.ndarray, state: object = None) -> tuple[np.ndarray, object]: ...


def score_sequence(
    model: StepScorer,
    x: np.ndarray,
    starts: np.ndarray,
    state: object,
) -> tuple[np.ndarray, object]:
    """Probabilities [T, 3] of samples x [T, F], the state reset (None) where `starts` says.

    `state` is what the previous batch left; the returned state goes to the next.
    """
    out = np.empty((len(x), 3), dtype=np.float32)
    bounds = [0, *np.flatnonzero(starts).tolist(), len(x)]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        if b <= a:
            continue
        p, state = model.sequence(x[a:b], None if starts[a] else state)
        out[a:b] = p
    return out, state


class TickFeed:
    """A window per sample as it arrives; a streaming model stepped per sample."""

    def __init__(
        self,
        spec: FeatureSpec,
        scorer: Scorer | None,
        stream_scorer: StepScorer | None,
        *,
        max_batch: int,
        on_step_error: Callable[[BaseException], None],
        perf_counter: Callable[[], float] | None = None,
        on_inference: Callable[[float], None] | None = None,
    ) -> None:
        if (scorer is None) == (stream_scorer is None):
            raise ValueError("a pipeline needs one scorer: a window scorer or a stream scorer")
        self.spec = spec
        self.scorer = scorer
        self.stream_scorer = stream_scorer
        self.max_batch = max_batch
        self.features: StreamingFeatures | DeferredFeatures = self._make_features(spec)
        # Model input rows: row 0 for live ticks, up to `max_batch` rows for replay batches.
        n_inputs = len(spec.signals)
        self._windows = np.zeros((max_batch, spec.window, n_inputs), dtype=np.float32)
        self._spare_windows = np.zeros_like(self._windows)  # scored while the other fills
        self._stream_probs = np.zeros((max_batch, 3), dtype=np.float32)
        self._stream_error: BaseException | None = None
        self._sequence_state: object = None  # ArrayFeed: a streaming model's state, batch to batch
        self._on_step_error = on_step_error
        self._perf = perf_counter
        self._on_inference = on_inference

    def _make_features(self, spec: FeatureSpec) -> StreamingFeatures | DeferredFeatures:
        return StreamingFeatures(spec)

    def reset(self) -> None:
        """The window refills before the model runs again; a streaming model starts over."""
        self.features.reset()
        if self.stream_scorer is not None:
            self.stream_scorer.reset()

    def push(self, values: list[float], row: int) -> int | None:
        """One valid sample; its output will be in batch row `row` (returned), None: no output
        to use (the window is not full yet, or the model failed on a warm-up step)."""
        window = self.features.push(values)
        if self.stream_scorer is not None:
            return self._step(row, window is not None)
        if window is None:
            return None
        self._windows[row] = window
        return row

    def _step(self, row: int, full: bool) -> int | None:
        """One step of the streaming model on the newest sample; its output goes into `row`
        once the warm-up (a window's worth of samples) is over. None: no output to use."""
        assert self.stream_scorer is not None
        start = self._perf() if self._perf is not None else 0.0
        error: Exception | None = None
        try:
            probabilities = self.stream_scorer.step(self.features.latest)
            if full:
                self._stream_probs[row] = probabilities  # a wrong shape raises here
        except Exception as exc:
            error = exc
        if self._perf is not None and self._on_inference is not None and full:
            self._on_inference(self._perf() - start)
        if error is not None:
            if not full:  # counted now; the model and its window start over
                self._on_step_error(error)
                self.features.reset()
                self.stream_scorer.reset()
                return None
            self._stream_error = error  # score() reports the model fault
        return row if full else None

    def score(self, n: int) -> ScoreOutcome:
        """The model's outputs for batch rows 0..n-1, or the exception it raised."""
        if self.stream_scorer is not None:  # already scored, sample by sample, in push()
            error, self._stream_error = self._stream_error, None
            return error if error is not None else self._stream_probs[:n]
        assert self.scorer is not None
        start = self._perf() if self._perf is not None else 0.0
        try:
            out: ScoreOutcome = self.scorer.predict(self._windows[:n])
        except Exception as exc:
            out = exc
        if self._perf is not None and self._on_inference is not None and n:
            self._on_inference((self._perf() - start) / n)
        return out

    def take(self, n: int) -> FloatArray:
        """Hand rows 0..n-1 to a scorer running elsewhere; push() goes on in the spare buffer."""
        filled = self._windows[:n]
        self._windows, self._spare_windows = self._spare_windows, self._windows
        return filled

    @property
    def scores_in_push(self) -> bool:
        """A streaming model stepped per sample: nothing is left to score in another thread."""
        return self.stream_scorer is not None


class ArrayFeed(TickFeed):
    """The same outputs, built per batch on arrays: windows just before the model call, a
    streaming model's sequence form over the batch's samples (its state carried on)."""

    def _make_features(self, spec: FeatureSpec) -> DeferredFeatures:
        return DeferredFeatures(spec)

    def push(self, values: list[float], row: int) -> int | None:
        full = self.features.push(values) is not None
        return row if full else None  # the window (or the model step) comes in score()

    def samples_before_window(self) -> int:
        """How many more samples until one completes a window (0: the next one does)."""
        return max(0, self.features.spec.window - 1 - self.features.count)

    def push_block(self, samples: npt.NDArray[np.float64], low_pass: LowPass) -> int:
        """`push` of each row of `samples` in order, filtered in one call (steady runs);
        returns how many completed a window (the last ones)."""
        return self._deferred().push_block(samples, low_pass)

    def _deferred(self) -> DeferredFeatures:
        features = self.features
        assert isinstance(features, DeferredFeatures)  # _make_features made it
        return features

    def _fill(self, n: int) -> None:
        if n:
            self._windows[:n] = self._deferred().windows(n)

    def _score_sequence(self, n: int) -> None:
        """A streaming model over the batch's samples: one sequence call per stretch."""
        assert self.stream_scorer is not None
        x, starts, full = self._deferred().samples()
        try:
            p, self._sequence_state = score_sequence(
                self.stream_scorer, x, starts, self._sequence_state
            )
            self._stream_probs[:n] = p[full]
        except Exception as exc:  # reported by score() as a model fault, as per step
            self._stream_error = exc
            self._sequence_state = None

    def score(self, n: int) -> ScoreOutcome:
        if self.stream_scorer is not None:
            self._score_sequence(n)
        else:
            self._fill(n)
        return super().score(n)

    def take(self, n: int) -> FloatArray:
        self._fill(n)
        return super().take(n)
