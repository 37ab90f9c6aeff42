"""The label review page: one self-contained HTML file to look at a recording and fix its labels.

What belongs here: gathering what the page shows and writing it. The log becomes the
50 Hz samples the model sees through can_gateway.analysis.samples (the gateway's own input
path, no second decoder); labels are read and checked by can_gateway.analysis.labels (a file
that does not lie on the log's clock is the same LabelsError `evaluate` gives); with a
model, its raw and supervised phases and the faults come from can_gateway.replay
(`pipeline_for` + `replay_log`, what `replay` runs; onnxruntime, never torch). Then the
disagreements (labelled phase != supervised phase, longest first) and the page itself.
What the page does in the browser (zoom, editing, export) is review_assets/review.js;
cli/review.py parses arguments and prints around this module.

The page embeds its data compactly: sample times as float64 and signals as float32
(little-endian, base64), phases and faults as runs (first sample index, code), labels
as JSON numbers (Python's shortest round-trip repr, so the page holds and exports the
very float64 times it read). One machine hour (180,000 samples) is about 7 MB. The
signals are decimated in the page (min/max per pixel column of the visible range);
the labels never are. uPlot (review_assets/uplot-VERSION/, MIT) and the page's script
are inlined: the file works opened from disk, nothing is fetched.

Labels on the page: segments [start, end) as the labels file has them, except that
touching segments of one phase are one segment (a rows file becomes its runs; a file
`label` writes has none to join), so the export holds the same label at every instant.
"""

from __future__ import annotations

import base64
import html
import json
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from can_gateway.analysis.labels import UNLABELLED, Labels, read_labels
from can_gateway.analysis.samples import LogSamples, read_machine_samples
from can_gateway.config import Settings
from can_gateway.core.contracts import Decision
from can_gateway.core.signals import CLASS_NAMES, INPUT_SIGNALS, INPUT_UNITS, SAMPLE_PERIOD_S

UPLOT_VERSION = "1.6.32"
ASSETS = "review_assets"
PHASE_NAMES = (*CLASS_NAMES, "unknown")  # supervised and raw phase codes on the page
UNKNOWN = len(CLASS_NAMES)
NO_PHASE = -1  # a sample no decision is about (and, for faults, no fault)
TOUCHING_S = 1e-6  # segments whose end and next start are this close touch
PAGE_FORMAT = 1

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

_PHASE_INDEX = {name: i for i, name in enumerate(PHASE_NAMES)}


class ReviewError(ValueError):
    """The page cannot be made (unreadable log, no valid sample, bad model); one line."""


@dataclass(frozen=True)
class ModelPhases:
    """The model's phases per sample (PHASE_NAMES codes, NO_PHASE where no decision) and
    faults (indices into `fault_names`, NO_PHASE where none)."""

    name: str
    supervised: IntArray
    raw: IntArray
    fault: IntArray
    fault_names: tuple[str, ...]


@dataclass(frozen=True)
class Disagreement:
    """A stretch [start, end) where the label says `label` and the supervisor `phase`."""

    start: float
    end: float
    label: int  # CLASS_NAMES index
    phase: int  # PHASE_NAMES index (unknown disagrees with every label)

    @property
    def duration(self) -> float:
        return self.end - self.start


@dataclass(frozen=True)
class Review:
    """Everything the page shows."""

    log: Path
    samples: LogSamples
    labels: Labels | None = None
    model: ModelPhases | None = None
    disagreements: list[Disagreement] = field(default_factory=list)


def build_review(
    log: str | Path,
    settings: Settings | None = None,
    *,
    labels: str | Path | None = None,
    model: str | Path | None = None,
) -> Review:
    """Read the log (and the labels, and replay the model) into a Review.

    LabelsError (can_gateway.analysis.labels) for a bad labels file or one that does not fit the
    log; StartupError (can_gateway.gateway.runtime) for a model that cannot be loaded;
    ReviewError for a log that cannot be read or has no valid sample.
    """
    from can_gateway.analysis.samples import LogSamplesError

    path = Path(log)
    cfg = settings or Settings()
    read = read_labels(labels) if labels is not None else None  # a bad file fails first, fast
    try:
        samples = read_machine_samples(path, cfg)
    except LogSamplesError as exc:
        raise ReviewError(str(exc)) from None
    if read is not None:
        read.check_within(float(samples.t[0]), float(samples.t[-1]), str(path))
        read = join_touching(read)
    phases = model_phases(path, cfg, model, samples.t) if model is not None else None
    found = (
        disagreements(samples.t, read, phases.supervised)
        if read is not None and phases is not None
        else []
    )
    return Review(path, samples, read, phases, found)


def join_touching(labels: Labels) -> Labels:
    """Labels with touching segments of one phase joined (the same label at every instant)."""
    if len(labels) < 2:
        return labels
    start, end, phase = labels.start, labels.end, labels.phase
    joins = (phase[1:] == phase[:-1]) & (np.abs(start[1:] - end[:-1]) <= TOUCHING_S)
    first = np.concatenate(([True], ~joins))  # a segment that starts a joined run
    last = np.concatenate((~joins, [True]))
    return Labels(start[first], end[last], phase[first], labels.source)


def model_phases(log: Path, settings: Settings, model: str | Path, t: FloatArray) -> ModelPhases:
    """Replay the log with `model` (the array reader where it applies, as `replay` does) and
    put each decision on its sample (decisions are about the samples' instants)."""
    from can_gateway.adapters.logfile import LogFormatError
    from can_gateway.replay import pipeline_for, replay_log

    pipeline = pipeline_for(settings, model)  # StartupError: one line about the model
    dt: list[float] = []
    supervised: list[int] = []
    raw: list[int] = []
    faults: list[str | None] = []

    def on_decision(d: Decision) -> None:
        dt.append(float(d.t))
        supervised.append(_PHASE_INDEX.get(str(d.phase), UNKNOWN))
        raw.append(_PHASE_INDEX.get(str(d.raw_phase), UNKNOWN))
        faults.append(d.fault)

    try:
        replay_log(pipeline, log, on_decision=on_decision)
    except LogFormatError as exc:
        raise ReviewError(str(exc)) from None
    except OSError as exc:
        raise ReviewError(f"{log}: cannot read the log: {exc.strerror or exc}") from None
    names = tuple(sorted({f for f in faults if f is not None}))
    index = {name: i for i, name in enumerate(names)}
    on = sample_index(t, np.asarray(dt, dtype=np.float64))
    ok = on >= 0
    out = {}
    for key, values in (
        ("supervised", supervised),
        ("raw", raw),
        ("fault", [NO_PHASE if f is None else index[f] for f in faults]),
    ):
        per_sample = np.full(len(t), NO_PHASE, dtype=np.int64)
        per_sample[on[ok]] = np.asarray(values, dtype=np.int64)[ok]
        out[key] = per_sample
    return ModelPhases(Path(model).name, out["supervised"], out["raw"], out["fault"], names)


def sample_index(t: FloatArray, instants: FloatArray) -> IntArray:
    """For each instant the index of the sample at it (within half a period), else -1."""
    if len(t) == 0:
        return np.full(len(instants), -1, dtype=np.int64)
    k = np.clip(np.searchsorted(t, instants), 1, max(len(t) - 1, 1))
    left = np.clip(k - 1, 0, len(t) - 1)
    right = np.clip(k, 0, len(t) - 1)
    nearest = np.where(np.abs(t[left] - instants) <= np.abs(t[right] - instants), left, right)
    return np.where(np.abs(t[nearest] - instants) < SAMPLE_PERIOD_S / 2, nearest, -1)


def runs(t: FloatArray, codes: IntArray) -> tuple[IntArray, IntArray]:
    """Run-length form of a per-sample code: (first sample index, code) of each run; a run
    also ends where the samples have a gap (more than 1.5 periods apart)."""
    if len(codes) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    change = (codes[1:] != codes[:-1]) | (np.diff(t) > 1.5 * SAMPLE_PERIOD_S)
    first = np.concatenate(([0], np.flatnonzero(change) + 1)).astype(np.int64)
    return first, codes[first].astype(np.int64)


def disagreements(t: FloatArray, labels: Labels, supervised: IntArray) -> list[Disagreement]:
    """Stretches where a label and the supervised phase differ, longest first (then by time).

    Samples that no label covers or no decision is about are not disagreements; a
    supervised `unknown` disagrees with every label (evaluate counts it wrong too).
    """
    label = labels.at(t)
    differs = (label != UNLABELLED) & (supervised != NO_PHASE) & (supervised != label)
    # one code per (label, phase) pair, -1 where they agree
    pair = np.where(differs, label * len(PHASE_NAMES) + supervised, -1)
    first, code = runs(t, pair)
    last = np.concatenate((first[1:], [len(t)])) - 1
    half = SAMPLE_PERIOD_S / 2
    found = [
        Disagreement(
            float(t[a] - half),
            float(t[b] + half),
            int(c) // len(PHASE_NAMES),
            int(c) % len(PHASE_NAMES),
        )
        for a, b, c in zip(first.tolist(), last.tolist(), code.tolist(), strict=True)
        if c >= 0
    ]
    found.sort(key=lambda d: (-d.duration, d.start))
    return found


def _b64(values: npt.NDArray[Any], dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(values, dtype=dtype).tobytes()).decode("ascii")


def page_data(review: Review) -> dict[str, Any]:
    """The page's data (module docs: what is embedded how)."""
    s = review.samples
    t = s.t
    data: dict[str, Any] = {
        "format": PAGE_FORMAT,
        "log": review.log.name,
        "samples": len(t),
        "half": SAMPLE_PERIOD_S / 2,
        "classes": list(CLASS_NAMES),
        "phases": list(PHASE_NAMES),
        "t": _b64(t, "<f8"),
        "signals": [
            {"name": name, "unit": INPUT_UNITS[name], "data": _b64(s.signal(name), "<f4")}
            for name in INPUT_SIGNALS
        ],
        "labels": None,
        "model": None,
        "disagreements": [[d.start, d.end, d.label, d.phase] for d in review.disagreements],
    }
    if review.labels is not None:
        lab = review.labels
        data["labels"] = {
            "source": Path(lab.source).name,
            "start": lab.start.tolist(),
            "end": lab.end.tolist(),
            "phase": lab.phase.tolist(),
        }
    if review.model is not None:
        m = review.model
        bands = {}
        for key, codes in (("supervised", m.supervised), ("raw", m.raw), ("fault", m.fault)):
            first, code = runs(t, codes)
            bands[key] = {"first": first.tolist(), "code": code.tolist()}
        data["model"] = {"name": m.name, "faults": list(m.fault_names), **bands}
    return data


def _asset(name: str) -> str:
    return (resources.files("can_gateway.analysis") / ASSETS / name).read_text(encoding="utf-8")


def _inline(text: str) -> str:
    """Text safe inside a <script> or <style> element."""
    return text.replace("</", "<\\/")


def page_html(review: Review) -> str:
    """The whole page: one HTML string, nothing to fetch."""
    uplot = f"uplot-{UPLOT_VERSION}"
    data = json.dumps(page_data(review), separators=(",", ":"), allow_nan=False)
    parts = {
        "{{TITLE}}": html.escape(f"review: {review.log.name}"),
        "{{UPLOT_CSS}}": _inline(_asset(f"{uplot}/uPlot.min.css")),
        "{{REVIEW_CSS}}": _inline(_asset("review.css")),
        "{{UPLOT_JS}}": _inline(_asset(f"{uplot}/uPlot.iife.min.js")),
        "{{REVIEW_JS}}": _inline(_asset("review.js")),
        "{{DATA}}": _inline(data),
        "{{UPLOT_VERSION}}": UPLOT_VERSION,
    }
    # one pass over the template: a placeholder inside an inlined asset stays as it is
    return re.sub(
        r"\{\{[A-Z_]+\}\}", lambda m: parts.get(m.group(0), m.group(0)), _asset("review.html")
    )


def write_review_page(path: str | Path, review: Review) -> int:
    """Write the page; returns its size in bytes (OSError as the file system raises it)."""
    encoded = page_html(review).encode("utf-8")
    Path(path).write_bytes(encoded)
    return len(encoded)
