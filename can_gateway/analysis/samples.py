"""A recorded bus log as the 50 Hz samples the gateway's model would see.

What belongs here: turning a log file (any format `replay` reads) into arrays
`t` (sample instants, log clock), `signals` (N, 5) in INPUT_SIGNALS order and
physical units, and `valid`, by driving the very same Pipeline and TickDriver
as `replay` (codec, E2E, timeouts, plausibility, the tick grid), with a scorer
that is never asked for anything that matters. So `label`, `adapt` and
`calibrate` see exactly the samples that `run` and `replay` decide about; no
second decoder to drift. No model, no torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from can_gateway.config import Settings
from can_gateway.core.signals import INPUT_SIGNALS

FloatArray = npt.NDArray[np.float64]


class LogSamplesError(ValueError):
    """The log cannot be turned into samples; the message is one line for the user."""


@dataclass(frozen=True)
class LogSamples:
    """One row per 50 Hz sample of the log; invalid samples have NaN signals and valid False."""

    t: FloatArray
    signals: FloatArray
    valid: npt.NDArray[np.bool_]
    frames: int  # frames read from the log
    rejected: dict[str, int]  # frames the gateway refused, by reason

    def __len__(self) -> int:
        return len(self.t)

    def signal(self, name: str) -> FloatArray:
        return self.signals[:, INPUT_SIGNALS.index(name)]


class _UniformScorer:
    """Stands in for the model: the samples, not its answers, are what is collected."""

    window = None

    def predict(self, windows: np.ndarray) -> np.ndarray:
        return np.full((len(windows), 3), 1.0 / 3.0, dtype=np.float32)


def read_log_samples(log: str | Path, settings: Settings | None = None) -> LogSamples:
    """Decode `log` through the gateway's input path; LogSamplesError on an unreadable log."""
    from can_gateway.adapters.logfile import LogFormatError, read_frames
    from can_gateway.codec.dbc import Codec
    from can_gateway.core.features import FeatureSpec, Normaliser
    from can_gateway.gateway.pipeline import Pipeline
    from can_gateway.replay import replay_frames

    path = Path(log)
    if not path.is_file():
        raise LogSamplesError(f"{path}: no such log file")
    cfg = settings or Settings()
    if cfg.mapping is not None:
        from can_gateway.codec.mapped import MappedCodec

        codec: object = MappedCodec(cfg.mapping, cfg.gateway.dbc)
    else:
        codec = Codec(cfg.gateway.dbc)
    n = len(INPUT_SIGNALS)
    spec = FeatureSpec(Normaliser((0.0,) * n, (1.0,) * n), window=1)
    times: list[float] = []
    rows: list[list[float] | None] = []

    def on_sample(t: float, values: list[float] | None) -> None:
        times.append(t)
        rows.append(values)

    pipeline = Pipeline(cfg, codec, _UniformScorer(), spec=spec, on_sample=on_sample)  # type: ignore[arg-type]
    try:
        stats = replay_frames(pipeline, read_frames(path))
    except LogFormatError as exc:
        raise LogSamplesError(str(exc)) from None
    except OSError as exc:
        raise LogSamplesError(f"{path}: cannot read the log: {exc.strerror or exc}") from None
    if stats.first_t is None:
        raise LogSamplesError(f"{path}: the log holds no frames")
    signals = np.full((len(rows), n), np.nan)
    valid = np.zeros(len(rows), dtype=bool)
    for i, row in enumerate(rows):
        if row is not None:
            signals[i] = row
            valid[i] = True
    counters = pipeline.counters
    return LogSamples(
        t=np.asarray(times, dtype=np.float64),
        signals=signals,
        valid=valid,
        frames=counters.frames_in,
        rejected=dict(counters.rejected),
    )


def read_machine_samples(log: str | Path, settings: Settings | None = None) -> LogSamples:
    """`read_log_samples`, and LogSamplesError unless at least one sample is valid (what a
    page or a labeller needs before it can show or label anything)."""
    samples = read_log_samples(log, settings)
    if len(samples) == 0 or not samples.valid.any():
        raise LogSamplesError(
            f"{log}: {samples.frames} frames but no valid sample of the machine's signals "
            "(another bus, or a DBC / signal mapping that needs --config?)"
        )
    return samples
