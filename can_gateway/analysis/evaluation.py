"""Scoring the gateway's decisions on a recorded log against a labels file.

What belongs here: running the real pipeline over a log (build_pipeline +
replay_frames, exactly what `replay` does, so the decisions are those of
`replay --out`) and scoring those decisions against labels (can_gateway.analysis.labels)
into the metrics of DESIGN.md's `evaluate` contract. `can-gateway evaluate
--log` (cli/evaluate.py) parses arguments and prints around it. No torch.

How decisions meet labels: each decision's `t` is the sample it is about; its
label is `Labels.at(t)` (a rows file labels each sample's own 20 ms, a
segments file [start, end)). Decisions that no label covers are UNLABELLED:
left out of every score and counted (`samples.unlabelled`), so a labels file
that covers part of a log scores that part. A supervised `unknown` (and a raw
phase missing while the model's window fills) counts as wrong.

Metrics (fractions 0-1, counts as integers):
- accuracy: supervised phase == label, over the labelled decisions;
- raw_accuracy: the model's arg-max `raw_phase` == label, over the same;
- confusion: rows truth travel/loading/unloading, columns predicted
  travel/loading/unloading/unknown (supervised);
- precision / recall per class (supervised; recall's denominator includes the
  decisions that were unknown), None where nothing was predicted / labelled;
- direct_loading_unloading: loading followed by unloading or the reverse in
  the supervised output over the whole log, unknown between them ignored;
- ood_share: share of all decisions whose fault is out_of_distribution;
- boundary_delay_s per kind (e.g. travel->loading): each label change is
  matched with the nearest supervised entry into the same new phase whose
  previous known phase is the same old one, within BOUNDARY_SEARCH_S; delay =
  supervised time - label time (negative: early); count, matched, median,
  p95 of the delays;
- events: segment and Y-cycle scores of the labelled decisions (analysis/segments.py:
  spurious work segments per hour, fragmentation, F1@10/25/50, edit score, Y cycles
  counted on the labels and on the output, cycle time error);
- samples: decisions, labelled, unlabelled, and labelled per class.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from can_gateway.analysis.labels import UNLABELLED, Labels
from can_gateway.analysis.segments import event_scores
from can_gateway.config import Settings
from can_gateway.core.contracts import Decision
from can_gateway.core.signals import CLASS_NAMES, SAMPLE_PERIOD_S

PREDICTED_NAMES = (*CLASS_NAMES, "unknown")
UNKNOWN_INDEX = len(CLASS_NAMES)
LOADING, UNLOADING = CLASS_NAMES.index("loading"), CLASS_NAMES.index("unloading")
BOUNDARY_SEARCH_S = 3.0  # a supervised switch further than this from a label change: missed
OOD_FAULT = "out_of_distribution"

_INDEX = {name: i for i, name in enumerate(PREDICTED_NAMES)}


@dataclass(frozen=True)
class Decisions:
    """The decisions of one replay as arrays (phase indices in PREDICTED_NAMES order)."""

    t: npt.NDArray[np.float64]
    phase: npt.NDArray[np.int64]
    raw_phase: npt.NDArray[np.int64]
    ood: npt.NDArray[np.bool_]
    regen: npt.NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def of(cls, decisions: Iterable[Decision | Mapping[str, Any]]) -> Decisions:
        """From decisions (the pipeline's, or `replay --out` lines parsed: their JSON keys)."""
        t: list[float] = []
        phase: list[int] = []
        raw: list[int] = []
        ood: list[bool] = []
        regen: list[bool] = []
        for d in decisions:
            if isinstance(d, Decision):
                t.append(d.t)
                phase.append(_INDEX.get(d.phase, UNKNOWN_INDEX))
                raw.append(_INDEX.get(str(d.raw_phase), UNKNOWN_INDEX))
                ood.append(d.fault == OOD_FAULT)
                regen.append(d.regen)
                continue
            t.append(float(d["t"]))
            phase.append(_INDEX.get(str(d["phase"]), UNKNOWN_INDEX))
            raw.append(_INDEX.get(str(d.get("raw_phase")), UNKNOWN_INDEX))
            ood.append(d.get("fault") == OOD_FAULT)
            regen.append(bool(d.get("regen")))
        return cls(
            np.asarray(t, dtype=np.float64),
            np.asarray(phase, dtype=np.int64),
            np.asarray(raw, dtype=np.int64),
            np.asarray(ood, dtype=bool),
            np.asarray(regen, dtype=bool),
        )


class EvaluationError(ValueError):
    """The log cannot be evaluated (unreadable, no decisions); one line for the user."""


def replay_decisions(log: str | Path, settings: Settings, model: str | Path | None) -> Decisions:
    """The decisions `replay LOG --out` would write, as arrays (StartupError: bad model)."""
    from can_gateway.adapters.logfile import LogFormatError, read_frames
    from can_gateway.gateway.runtime import build_pipeline
    from can_gateway.replay import REPLAY_BATCH, replay_frames

    path = Path(log)
    if not path.is_file():
        raise EvaluationError(f"{path}: no such log file")
    pipeline = build_pipeline(settings, model)
    collected: list[Decision] = []
    try:
        replay_frames(
            pipeline,
            read_frames(path),
            on_decision=collected.append,
            batch=REPLAY_BATCH,
            overlap=True,
        )
    except LogFormatError as exc:
        raise EvaluationError(str(exc)) from None
    except OSError as exc:
        raise EvaluationError(f"{path}: cannot read the log: {exc.strerror or exc}") from None
    if not collected:
        raise EvaluationError(f"{path}: no decisions (the log holds no frames)")
    return Decisions.of(collected)


def score(decisions: Decisions, labels: Labels) -> dict[str, Any]:
    """The evaluate metrics (module docs) of `decisions` against `labels`."""
    truth = labels.at(decisions.t)
    labelled = truth != UNLABELLED
    y = truth[labelled]
    pred = decisions.phase[labelled]
    raw = decisions.raw_phase[labelled]
    n = int(labelled.sum())
    confusion = np.zeros((len(CLASS_NAMES), len(PREDICTED_NAMES)), dtype=np.int64)
    np.add.at(confusion, (y, pred), 1)
    correct = int(np.trace(confusion[:, : len(CLASS_NAMES)]))
    precision: dict[str, float | None] = {}
    recall: dict[str, float | None] = {}
    for k, name in enumerate(CLASS_NAMES):
        predicted_k = int(confusion[:, k].sum())
        truth_k = int(confusion[k].sum())
        precision[name] = confusion[k, k] / predicted_k if predicted_k else None
        recall[name] = confusion[k, k] / truth_k if truth_k else None
    return {
        "accuracy": correct / n if n else None,
        "raw_accuracy": int(np.sum(raw == y)) / n if n else None,
        "confusion": confusion.tolist(),
        "direct_loading_unloading": direct_loading_unloading(decisions.phase),
        "ood_share": float(decisions.ood.mean()) if len(decisions) else 0.0,
        "precision": {k: _float(v) for k, v in precision.items()},
        "recall": {k: _float(v) for k, v in recall.items()},
        "boundary_delay_s": boundary_delays(decisions.t, truth, decisions.phase),
        # segments and Y cycles on the labelled decisions (analysis/segments.py)
        "events": event_scores(decisions.t[labelled], y, pred, SAMPLE_PERIOD_S),
        "samples": {
            "decisions": len(decisions),
            "labelled": n,
            "unlabelled": len(decisions) - n,
            "per_class": {name: int(confusion[k].sum()) for k, name in enumerate(CLASS_NAMES)},
        },
    }


def _float(value: float | None) -> float | None:
    return None if value is None else float(value)


def direct_loading_unloading(phase: npt.ArrayLike) -> int:
    """Loading<->unloading sequences in a supervised phase sequence, unknown ignored."""
    phases = np.asarray(phase, dtype=np.int64)
    known = phases[phases != UNKNOWN_INDEX]
    if len(known) < 2:
        return 0
    change = known[1:] != known[:-1]
    a, b = known[:-1][change], known[1:][change]
    return int(np.sum(((a == LOADING) & (b == UNLOADING)) | ((a == UNLOADING) & (b == LOADING))))


def _entries(
    t: npt.NDArray[np.float64], phase: npt.NDArray[np.int64]
) -> dict[tuple[int, int], list[float]]:
    """(previous known phase, new phase) -> times the sequence entered the new phase."""
    out: dict[tuple[int, int], list[float]] = {}
    previous: int | None = None
    for ti, p in zip(t.tolist(), phase.tolist(), strict=True):
        if p in (UNKNOWN_INDEX, UNLABELLED):
            continue
        if previous is not None and p != previous:
            out.setdefault((previous, p), []).append(ti)
        previous = p
    return out


def boundary_delays(
    t: npt.NDArray[np.float64], truth: npt.NDArray[np.int64], phase: npt.NDArray[np.int64]
) -> dict[str, dict[str, Any]]:
    """Per boundary kind: count, matched, median and p95 of supervised - labelled time [s]."""
    labelled_changes = _entries(t, truth)
    supervised = _entries(t, phase)
    out: dict[str, dict[str, Any]] = {}
    for (a, b), times in sorted(labelled_changes.items()):
        candidates = np.asarray(supervised.get((a, b), []), dtype=np.float64)
        used = np.zeros(len(candidates), dtype=bool)
        delays: list[float] = []
        for tl in times:
            if not len(candidates):
                break
            gap = np.where(used, np.inf, np.abs(candidates - tl))
            k = int(np.argmin(gap))
            if gap[k] <= BOUNDARY_SEARCH_S:
                used[k] = True
                delays.append(float(candidates[k] - tl))
        kind = f"{CLASS_NAMES[a]}->{CLASS_NAMES[b]}"
        out[kind] = {
            "count": len(times),
            "matched": len(delays),
            # to the ms: the clock's float noise is not a result
            "median": round(float(np.median(delays)), 3) if delays else None,
            "p95": round(float(np.quantile(delays, 0.95)), 3) if delays else None,
        }
    return out
