"""Adapt: a phase model for the integrator's own machine, trained on their labelled logs.

What belongs here: `can-gateway adapt`'s work. Reading each log through the
gateway's own input path (`log_samples`, with the integrator's settings, so a
signal mapping applies) and its labels CSV; cutting the samples into Y cycles;
splitting train/validation by whole cycles; windows prepared exactly as the
gateway prepares them; fine-tuning a shipped model (or training a new one);
the validation figures (raw arg-max and after the phase supervisor); the
export and the report. The CLI module only parses and prints.

Decisions (measured; see README "Adapting to your machine"):
- Samples the gateway would not decide about (invalid inputs, a clock gap)
  break the signal into runs; the low-pass filter restarts at each run's first
  sample and no window spans two runs, as in `StreamingFeatures` after a reset.
  Unlabelled samples stay in the filter and in windows (the gateway sees them)
  but are never a window's target.
- A cycle starts at the first loading sample after an unloading (a re-dig, a
  second loading before any unloading, stays in its cycle); samples before the
  first loading belong to the first cycle. A window is used only if all its
  samples lie in one cycle, so no window is shared between train and
  validation.
- Fine-tuning keeps the model's architecture, window, filter and look-ahead.
  The normaliser is refitted on the training cycles by default
  (`normaliser="refit"`): on a heavier machine the model's own statistics put
  the inputs far from where the pretrained weights were trained (18 t machine,
  development logs: the shipped model 80.5 %, the refit alone before any epoch
  92 % on validation; after fine-tuning 95.6 % refit against 93.5 % kept).
  Keeping them (`"model"`) is an option. From scratch it is always fitted.
- Training windows get a random gain per window and analogue signal (1/1.3 ..
  1.3, `augment_gain`): twenty cycles cover few payloads, materials and grounds,
  and a scale change is what those do to the pressures (development logs:
  96.3 % against 95.6 % without).
- Class weights are the paper's (1, 4, 7), as for the shipped models.
- A fine-tune never ends worse on validation than where it started: when no
  epoch beats the pretrained weights' validation cost, those are kept (best
  epoch 0).
- A log without labels (`UnlabelledLog`) is trained on pseudo-labels
  (train/pseudo.py): the rule labeller's phases where the starting model,
  with its own normaliser, after the phase supervisor, agrees (the refitted
  normaliser made the starting model a worse judge: 95.0 % against 97.1 % on
  a development log). Its cycles and its validation labels are the rule
  labeller's (validating on the kept samples, the easy ones, reads 100 %).
  One round by default: a second, judged by the adapted model, was worse on
  both development machines (docs/design.md).
"""

from __future__ import annotations

import hashlib
import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from can_gateway.analysis.labels import UNLABELLED, LabelsError, read_labels
from can_gateway.analysis.samples import LogSamples, LogSamplesError, read_log_samples
from can_gateway.config import Settings
from can_gateway.core.features import FeatureSpec, Normaliser, filtered_inputs, make_windows
from can_gateway.core.signals import CLASS_NAMES, INPUT_SIGNALS, SAMPLE_PERIOD_S, Phase
from can_gateway.core.supervisor import PhaseSupervisor
from can_gateway.train.dataset import WindowSet, split_cycles
from can_gateway.train.fit import (
    CLASS_WEIGHTS,
    TrainConfig,
    TrainResult,
    predict_proba,
    train_model,
    validation_cost,
)
from can_gateway.train.models import ModelConfig, build_model
from can_gateway.train.pseudo import SelectionRules, select_pseudo_labels

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
LOADING, UNLOADING = CLASS_NAMES.index("loading"), CLASS_NAMES.index("unloading")
GAP_S = 1.5 * SAMPLE_PERIOD_S  # a larger step between samples is a gap in the log
NORMALISER_CHOICES = ("model", "refit")
REPORT_NAME = "adapt_report.json"


class AdaptError(ValueError):
    """Bad input for adapt; the message is one line for the user."""


# ----------------------------------------------------------------- the data


@dataclass(frozen=True)
class LabelledLog:
    """One log as the gateway's samples, with a label and a cycle index per sample."""

    log: Path
    labels_path: Path | None  # None: pseudo-labels (train/pseudo.py), no labels file
    samples: LogSamples
    labels: IntArray  # class index per sample, UNLABELLED where no label covers it
    cycle: IntArray  # cycle index per sample, from 0 within this log
    log_sha256: str
    log_bytes: int
    labels_sha256: str | None
    pseudo: dict[str, Any] | None = None  # how the pseudo-labels were judged (summary)
    rule_labels: IntArray | None = None  # pseudo-labels: the rule labeller's, every sample

    @property
    def usable(self) -> npt.NDArray[np.bool_]:
        """Samples that can be a training target: valid inputs and a label."""
        return self.samples.valid & (self.labels != UNLABELLED)

    @property
    def cycles(self) -> int:
        return int(self.cycle.max()) + 1 if len(self.cycle) else 0


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def cycle_index(labels: npt.ArrayLike) -> IntArray:
    """Per sample, the Y cycle it belongs to (0, 1, ...): a cycle starts where loading begins
    after an unloading; a re-dig stays in its cycle; samples before the first loading belong
    to the first cycle. Unlabelled samples neither start nor end a cycle."""
    y = np.asarray(labels, dtype=np.int64)
    if len(y) == 0:
        return np.zeros(0, dtype=np.int64)
    loading = y == LOADING
    onsets = np.flatnonzero(loading & ~np.r_[False, loading[:-1]])
    unloaded = np.cumsum(y == UNLOADING)  # unloading samples up to and including each sample
    starts: list[int] = []
    for k in onsets.tolist():
        if not starts or unloaded[k] > unloaded[starts[-1]]:
            starts.append(k)
    if not starts:
        return np.zeros(len(y), dtype=np.int64)
    idx = np.searchsorted(np.asarray(starts), np.arange(len(y)), side="right") - 1
    return np.clip(idx, 0, None).astype(np.int64)


def sample_runs(t: npt.ArrayLike, valid: npt.ArrayLike) -> list[tuple[int, int]]:
    """[start, stop) of each stretch of consecutive valid samples with no clock gap."""
    times = np.asarray(t, dtype=np.float64)
    idx = np.flatnonzero(np.asarray(valid, dtype=bool))
    if len(idx) == 0:
        return []
    breaks = np.flatnonzero((np.diff(idx) != 1) | (np.diff(times[idx]) > GAP_S)) + 1
    firsts = np.r_[0, breaks]
    lasts = np.r_[breaks, len(idx)] - 1
    return [(int(idx[a]), int(idx[b]) + 1) for a, b in zip(firsts, lasts, strict=True)]


def read_labelled_log(
    log: str | Path, labels_path: str | Path, settings: Settings | None = None
) -> LabelledLog:
    """The log's samples and their labels; AdaptError (one line) on anything unusable."""
    log_p, labels_p = Path(log), Path(labels_path)
    try:
        samples = read_log_samples(log_p, settings)
        labels = read_labels(labels_p)
    except (LogSamplesError, LabelsError) as exc:
        raise AdaptError(str(exc)) from None
    if len(samples) == 0:
        raise AdaptError(f"{log_p}: the log gives no 50 Hz samples")
    try:
        labels.check_within(float(samples.t[0]), float(samples.t[-1]), str(log_p))
    except LabelsError as exc:
        raise AdaptError(str(exc)) from None
    per_sample = labels.at(samples.t)
    usable = samples.valid & (per_sample != UNLABELLED)
    if not usable.any():
        raise AdaptError(
            f"{labels_p}: no sample of {log_p} is both labelled and valid "
            f"({int(samples.valid.sum())} valid, {int((per_sample != UNLABELLED).sum())} labelled)"
        )
    return LabelledLog(
        log=log_p,
        labels_path=labels_p,
        samples=samples,
        labels=per_sample,
        cycle=cycle_index(per_sample),
        log_sha256=_sha256(log_p),
        log_bytes=log_p.stat().st_size,
        labels_sha256=_sha256(labels_p),
    )


@dataclass(frozen=True)
class UnlabelledLog:
    """A log given without labels: its samples and the rule labeller's phases (pseudo-labels
    are these where the model agrees, train/pseudo.py)."""

    log: Path
    samples: LogSamples
    rule: IntArray  # the rule labeller's class per sample (core/labeller.py)
    log_sha256: str
    log_bytes: int

    def pseudo_labelled(
        self, model: nn.Module, spec: FeatureSpec, rules: SelectionRules
    ) -> LabelledLog:
        """The log with the samples `model` (after the supervisor) and the rules agree on."""
        phase, confidence = model_decisions(model, self.samples, spec)
        chosen = select_pseudo_labels(self.rule, phase, confidence, self.samples.valid, rules)
        summary = chosen.summary()
        if summary["kept"] == 0:
            raise AdaptError(
                f"{self.log}: no sample kept as a pseudo-label (the rule labeller and the model "
                f"agree on {_share(summary['rule_model_agreement'])} of the decided samples, "
                "none confidently): label this log by hand (--labels)"
            )
        return LabelledLog(
            log=self.log,
            labels_path=None,
            samples=self.samples,
            labels=chosen.labels,
            cycle=cycle_index(self.rule),  # the cycles of the whole log, doubtful spans too
            log_sha256=self.log_sha256,
            log_bytes=self.log_bytes,
            labels_sha256=None,
            pseudo=summary,
            rule_labels=self.rule,
        )


def _share(x: float | None) -> str:
    return "no" if x is None else f"{100 * x:.1f} %"


def read_unlabelled_log(log: str | Path, settings: Settings | None = None) -> UnlabelledLog:
    """The log's samples and its rule labels; AdaptError (one line) on anything unusable.

    Reads the log only: whatever lies beside it (a truth.csv, labels) is never opened."""
    from can_gateway.core.labeller import label_samples

    log_p = Path(log)
    try:
        samples = read_log_samples(log_p, settings)
    except LogSamplesError as exc:
        raise AdaptError(str(exc)) from None
    if len(samples) == 0 or not samples.valid.any():
        raise AdaptError(
            f"{log_p}: {samples.frames} frames but no valid 50 Hz sample of the machine's "
            "signals (another bus, or a signal mapping that needs --config?)"
        )
    rule = label_samples(samples.signals, samples.valid).phase
    cycles = int(cycle_index(rule).max()) + 1
    dumps = int(
        np.sum((rule[1:] == UNLOADING) & (rule[:-1] != UNLOADING)) + (rule[:1] == UNLOADING).sum()
    )
    if dumps == 0 or not np.any(rule == LOADING):
        raise AdaptError(
            f"{log_p}: the rule labeller finds no Y cycle in it ({cycles} cycle(s), {dumps} "
            "dumps): adapt without labels needs a log of the machine loading and unloading"
        )
    return UnlabelledLog(log_p, samples, rule, _sha256(log_p), log_p.stat().st_size)


def model_decisions(
    model: nn.Module, samples: LogSamples, spec: FeatureSpec
) -> tuple[IntArray, FloatArray]:
    """Per sample: `model`'s phase after the phase supervisor (Phase.UNKNOWN's value where it
    decides nothing: invalid inputs, the window filling, the look-ahead's last samples of a run)
    and the supervisor's belief in it. Each run is decided from a fresh start, as the gateway
    after a reset."""
    w, la = spec.window, spec.lookahead
    filtered, runs = _filtered_runs(samples, spec.filter_tau_s)
    phase = np.full(len(samples), int(Phase.UNKNOWN), dtype=np.int64)
    confidence = np.zeros(len(samples))
    for a, b in runs:
        if b - a < w:
            continue
        x = make_windows(spec.normaliser.apply(filtered[a:b]), w)
        probs = predict_proba(model, np.asarray(x, dtype=np.float32))
        target = np.arange(a + w - 1, b) - la
        decided = PhaseSupervisor().decide_sequence(samples.t[target], probs.tolist())
        phase[target] = [int(d.phase) for d in decided]
        confidence[target] = [d.confidence for d in decided]
    return phase, confidence


@dataclass(frozen=True)
class _Prepared:
    """A log's filtered inputs (before normalisation), runs and global cycle ids."""

    source: LabelledLog
    filtered: FloatArray  # (N, 5), NaN outside runs
    runs: list[tuple[int, int]]
    cycle: IntArray  # global cycle id (unique across logs)


def _prepare(logs: Sequence[LabelledLog], filter_tau_s: float) -> list[_Prepared]:
    out = []
    offset = 0
    for lg in logs:
        filtered, runs = _filtered_runs(lg.samples, filter_tau_s)
        out.append(_Prepared(lg, filtered, runs, lg.cycle + offset))
        offset += lg.cycles
    return out


def _filtered_runs(s: LogSamples, filter_tau_s: float) -> tuple[FloatArray, list[tuple[int, int]]]:
    """The filtered inputs (NaN outside runs) and the runs of one log's samples."""
    filtered = np.full(s.signals.shape, np.nan)
    runs = sample_runs(s.t, s.valid)
    for a, b in runs:  # the filter restarts with each run, as the gateway's after a reset
        filtered[a:b] = filtered_inputs(s.signals[a:b], filter_tau_s)
    return filtered, runs


@dataclass(frozen=True)
class CycleSplit:
    train: frozenset[int]
    validation: frozenset[int]


def split_by_cycle(cycles: npt.ArrayLike, val_fraction: float, seed: int) -> CycleSplit:
    """Whole cycles to train or validation (at least one each; AdaptError with fewer than 2)."""
    ids = np.unique(np.asarray(cycles))
    if len(ids) < 2:
        raise AdaptError(
            f"the labels give {len(ids)} Y cycle(s); adapt needs at least 2 (one to train on, "
            "one to validate on): label more of the log, including loading and unloading"
        )
    train, val = split_cycles(ids, val_fraction, seed)
    return CycleSplit(frozenset(train), frozenset(val))


@dataclass(frozen=True)
class _Windows:
    """Windows of one split, with where each one's target sample is."""

    set: WindowSet
    log: IntArray
    sample: IntArray


def _windows(prepared: Sequence[_Prepared], spec: FeatureSpec, cycles: frozenset[int]) -> _Windows:
    """Windows lying wholly inside one cycle of `cycles` whose target sample is labelled."""
    w, la = spec.window, spec.lookahead
    xs, ys, ts, cs, logs, idxs = [], [], [], [], [], []
    wanted = np.asarray(sorted(cycles), dtype=np.int64)
    for n, p in enumerate(prepared):
        labels, t = p.source.labels, p.source.samples.t
        for a, b in p.runs:
            if b - a < w:
                continue
            first = np.arange(a, b - w + 1)
            last = first + w - 1
            target = last - la
            keep = (
                (p.cycle[first] == p.cycle[last])
                & np.isin(p.cycle[last], wanted)
                & (labels[target] != UNLABELLED)
            )
            if not keep.any():
                continue
            feats = make_windows(spec.normaliser.apply(p.filtered[a:b]), w)
            sel = np.flatnonzero(keep)
            xs.append(np.asarray(feats[sel], dtype=np.float32))
            ys.append(labels[target[sel]])
            ts.append(t[target[sel]])
            cs.append(p.cycle[target[sel]])
            logs.append(np.full(len(sel), n, dtype=np.int64))
            idxs.append(target[sel])
    if not xs:
        empty = WindowSet(
            np.zeros((0, w, len(INPUT_SIGNALS)), np.float32),
            np.zeros(0, np.int64),
            np.zeros(0),
            np.zeros(0, np.int64),
        )
        return _Windows(empty, np.zeros(0, np.int64), np.zeros(0, np.int64))
    ws = WindowSet(
        np.ascontiguousarray(np.concatenate(xs)),
        np.concatenate(ys).astype(np.int64),
        np.concatenate(ts),
        np.concatenate(cs).astype(np.int64),
    )
    return _Windows(ws, np.concatenate(logs), np.concatenate(idxs).astype(np.int64))


def _class_counts(y: npt.ArrayLike) -> dict[str, int]:
    counts = np.bincount(np.asarray(y, dtype=np.int64), minlength=len(CLASS_NAMES))
    return {name: int(c) for name, c in zip(CLASS_NAMES, counts, strict=True)}


# ---------------------------------------------------------------- the model


@dataclass
class StartingPoint:
    """What training starts from: a pretrained model (fine-tune) or nothing (scratch)."""

    model_config: ModelConfig
    spec: FeatureSpec  # the model's features; the normaliser may be refitted
    state: dict[str, Any] | None  # pretrained weights, None from scratch
    description: dict[str, Any] = field(default_factory=dict)


def load_pretrained(path: str | Path) -> StartingPoint:
    """A shipped model (NAME.onnx with its sidecar and TorchScript .pt) or a train checkpoint."""
    p = Path(path)
    if p.suffix == ".ckpt":
        from can_gateway.train.export import load_checkpoint

        if not p.is_file():
            raise AdaptError(f"checkpoint {p} does not exist")
        try:
            model, cfg, spec, _ = load_checkpoint(p)
        except (ValueError, KeyError, RuntimeError, OSError) as exc:
            raise AdaptError(f"{p}: {str(exc).splitlines()[0]}") from None
        return StartingPoint(
            cfg, spec, model.state_dict(), {"checkpoint": p.name, "sha256": _sha256(p)}
        )
    from can_gateway.model import ModelError, load_model_bundle

    try:
        bundle = load_model_bundle(p)
    except ModelError as exc:
        raise AdaptError(str(exc)) from None
    try:
        cfg = ModelConfig.from_dict(bundle.sidecar["architecture_detail"]["config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise AdaptError(
            f"{bundle.sidecar_path}: no usable architecture_detail.config ({exc})"
        ) from None
    if cfg.window != bundle.spec.window:
        raise AdaptError(f"{bundle.sidecar_path}: architecture window differs from features")
    ts_path = bundle.torchscript_path
    if not ts_path.is_file():
        raise AdaptError(
            f"{ts_path} is missing: fine-tuning needs the model's weights (the .pt beside the "
            ".onnx); use --scratch to train a new model"
        )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter(
                "ignore", DeprecationWarning
            )  # jit.load: still what export writes
            scripted = torch.jit.load(str(ts_path), map_location="cpu")
        # The TorchScript export wraps the model in WithSoftmax: its weights sit under `model.`.
        state = {k.removeprefix("model."): v for k, v in scripted.state_dict().items()}
        model = build_model(cfg)
        model.load_state_dict(state)
    except (RuntimeError, ValueError, OSError) as exc:
        raise AdaptError(
            f"{ts_path}: cannot load its weights: {str(exc).splitlines()[0]}"
        ) from None
    _check_against_onnx(model, bundle.onnx_path, cfg.window, ts_path)
    return StartingPoint(
        cfg,
        bundle.spec,
        model.state_dict(),
        {"model": bundle.name, "onnx_sha256": bundle.sidecar.get("onnx_sha256")},
    )


def _check_against_onnx(model: nn.Module, onnx_path: Path, window: int, ts_path: Path) -> None:
    """The .pt has no checksum of its own: its weights must give the (checked) ONNX graph's output."""
    import onnxruntime as ort

    from can_gateway.model import INPUT_NAME

    x = np.random.default_rng(0).normal(size=(16, window, len(INPUT_SIGNALS))).astype(np.float32)
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    expected = session.run(None, {INPUT_NAME: x})[0]
    model.eval()
    with torch.no_grad():
        got = torch.softmax(model(torch.from_numpy(x)), dim=-1).numpy()
    if not np.allclose(got, expected, atol=1e-4):
        raise AdaptError(f"{ts_path} does not hold the weights of {onnx_path.name}")


def scratch_start(arch: str, window: int, template: FeatureSpec) -> StartingPoint:
    """A new model; the filter and look-ahead of `template` (the shipped model's), no weights."""
    try:
        cfg = ModelConfig(arch=arch, window=window)
        spec = replace(template, window=window, lookahead=min(template.lookahead, window - 1))
    except ValueError as exc:
        raise AdaptError(str(exc)) from None
    return StartingPoint(cfg, spec, None, {"scratch": True, "arch": arch, "window": window})


# --------------------------------------------------------------- the run

GAIN_SIGNALS = tuple(s for s in INPUT_SIGNALS if s != "DirectionSelector")


def gain_augment(
    spec: FeatureSpec, max_gain: float
) -> Callable[[torch.Tensor, torch.Generator], torch.Tensor]:
    """Each training window's analogue signals scaled by its own gain in [1/g, g] (log-uniform).

    A scale change of a physical signal (another payload, material, ground) seen through the
    normaliser: x_norm' = gain * x_norm + (gain - 1) * mean / std.
    """
    cols = [INPUT_SIGNALS.index(name) for name in GAIN_SIGNALS]
    offset = torch.tensor(
        [spec.normaliser.mean[c] / spec.normaliser.std[c] for c in cols], dtype=torch.float32
    )
    log_g = math.log(max_gain)

    def augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        gain = torch.exp((torch.rand(len(x), 1, len(cols), generator=gen) * 2 - 1) * log_g)
        out = x.clone()
        out[:, :, cols] = gain * x[:, :, cols] + (gain - 1) * offset
        return out

    return augment


@dataclass(frozen=True)
class AdaptOptions:
    out: Path
    name: str
    epochs: int = 30
    budget_s: float = 480.0  # CPU seconds of training
    seed: int = 0
    val_fraction: float = 0.2
    normaliser: str = "refit"  # fine-tune: keep the model's ("model") or fit on the logs ("refit")
    lr: float | None = None  # default 3e-4 fine-tune, 1e-3 from scratch
    patience: int = 5
    threads: int = 1
    augment_gain: float = 1.3  # > 1: scale each training window's analogue signals by up to this
    progress: bool = True
    # Logs without labels: pseudo-labels (train/pseudo.py) from the starting model, then
    # `rounds - 1` times again from the model adapted in the round before.
    rounds: int = 1
    selection: SelectionRules = field(default_factory=SelectionRules)
    validate_on_rule: bool = True  # pseudo-labels: validate on the rule labeller's labels


def validation_scores(
    model: nn.Module, prepared: Sequence[_Prepared], spec: FeatureSpec, val: frozenset[int]
) -> dict[str, Any]:
    """Accuracy on the validation cycles: raw arg-max per sample, and after the phase supervisor.

    Each stretch of consecutive validation samples (within a run) is decided as the gateway
    would from a fresh start: windows from its own samples, a new supervisor; scored on the
    labelled samples from its first full window on. The supervisor's UNKNOWN counts as wrong.
    """
    w, la = spec.window, spec.lookahead
    raw_ok = sup_ok = total = 0
    confusion = np.zeros((len(CLASS_NAMES), len(CLASS_NAMES) + 1), dtype=np.int64)
    wanted = np.asarray(sorted(val), dtype=np.int64)
    for p in prepared:
        labels, t = p.source.labels, p.source.samples.t
        in_val = np.isin(p.cycle, wanted)
        for a, b in p.runs:
            for s0, s1 in sample_runs(t[a:b], in_val[a:b]):
                lo, hi = a + s0, a + s1
                if hi - lo < w:
                    continue
                x = make_windows(spec.normaliser.apply(p.filtered[lo:hi]), w)
                probs = predict_proba(model, np.asarray(x, dtype=np.float32))
                target = np.arange(lo + w - 1, hi) - la
                decisions = PhaseSupervisor().decide_sequence(t[target], probs.tolist())
                for k, i in enumerate(target.tolist()):
                    decided = decisions[k]  # about sample i, whatever the supervisor's lag
                    truth = int(labels[i])
                    if truth == UNLABELLED:
                        continue
                    total += 1
                    raw = int(probs[k].argmax())
                    raw_ok += raw == truth
                    sup_ok += int(decided.phase) == truth
                    confusion[truth, int(decided.phase)] += 1
    return {
        "samples": total,
        "raw_accuracy": raw_ok / total if total else math.nan,
        "accuracy": sup_ok / total if total else math.nan,
        "confusion_supervised": confusion.tolist(),
    }


def _sidecar_extra(logs: Sequence[LabelledLog]) -> dict[str, Any]:
    """Keys adapt adds to the exported model's sidecar, from the machine's own data.

    The input envelope (core/ood.py) of all valid samples of the logs, labelled or
    not (the envelope is about inputs), joined end to end: the adapted model is
    for this machine, so the guard bounds what this machine showed.
    """
    from can_gateway.core.ood import fit_envelope

    signals = np.concatenate([lg.samples.signals for lg in logs])
    valid = np.concatenate([lg.samples.valid for lg in logs])
    names = ", ".join(lg.log.name for lg in logs)
    return {"input_envelope": fit_envelope(signals, valid, source=f"adapt logs: {names}")}


def _log_record(p: _Prepared, val: frozenset[int]) -> dict[str, Any]:
    lg = p.source
    s = lg.samples
    ids = np.unique(p.cycle)
    return {
        "file": lg.log.name,
        "sha256": lg.log_sha256,
        "bytes": lg.log_bytes,
        "labels_file": lg.labels_path.name if lg.labels_path is not None else None,
        "labels_sha256": lg.labels_sha256,
        "pseudo_labels": lg.pseudo,
        "span_s": [round(float(s.t[0]), 6), round(float(s.t[-1]), 6)],
        "samples": len(s),
        "invalid_samples": int((~s.valid).sum()),
        "unlabelled_samples": int((s.valid & (lg.labels == UNLABELLED)).sum()),
        "cycles": len(ids),
        "validation_cycles": int(sum(int(c) in val for c in ids)),
        "samples_per_class": _class_counts(lg.labels[lg.usable]),
        "rejected_frames": dict(s.rejected),
    }


@dataclass
class _Fit:
    """One training run's model and what the report says about it."""

    model: nn.Module
    spec: FeatureSpec
    prepared: list[_Prepared]
    split: CycleSplit
    refit: bool
    train: _Windows
    val: _Windows
    tcfg: TrainConfig
    result: TrainResult
    best_epoch: int
    initial: dict[str, Any]
    scores: dict[str, Any]


def _fit(
    labelled: Sequence[LabelledLog],
    start: StartingPoint,
    options: AdaptOptions,
    say: Callable[[str], None],
) -> _Fit:
    """Split, windows, training from `start` and the validation figures of one run."""
    spec = start.spec
    prepared = _prepare(labelled, spec.filter_tau_s)
    all_cycles = np.concatenate([p.cycle[p.source.usable] for p in prepared])
    split = split_by_cycle(all_cycles, options.val_fraction, options.seed)
    refit = start.state is None or options.normaliser == "refit"
    if refit:
        train_ids = np.asarray(sorted(split.train), dtype=np.int64)
        fit_rows = np.concatenate(
            [p.filtered[np.isin(p.cycle, train_ids) & p.source.samples.valid] for p in prepared]
        )
        spec = replace(spec, normaliser=Normaliser.fit(fit_rows))
    train = _windows(prepared, spec, split.train)
    val_prepared = [
        replace(p, source=replace(p.source, labels=p.source.rule_labels))
        if options.validate_on_rule and p.source.rule_labels is not None
        else p
        for p in prepared
    ]
    val = _windows(val_prepared, spec, split.validation)
    if len(train.set) == 0 or len(val.set) == 0:
        raise AdaptError(
            f"too few windows of {spec.window} samples inside labelled cycles "
            f"(train {len(train.set)}, validation {len(val.set)}): the labelled stretches are "
            "too short or broken by invalid samples"
        )
    fine_tune = start.state is not None
    tcfg = TrainConfig(
        lr=options.lr if options.lr is not None else (3e-4 if fine_tune else 1e-3),
        max_epochs=options.epochs,
        patience=options.patience,
        time_budget_s=options.budget_s,
        seed=options.seed,
        threads=options.threads,
        class_weights=CLASS_WEIGHTS,
    )
    say(
        f"{len(split.train)} training and {len(split.validation)} validation cycles; "
        f"{len(train.set)} / {len(val.set)} windows"
    )
    initial: dict[str, Any] = {}
    if fine_tune:
        torch.set_num_threads(max(1, min(tcfg.threads, 2)))
        before = build_model(start.model_config)
        assert start.state is not None
        before.load_state_dict(start.state)
        initial = {
            "val_cost": validation_cost(before, val.set, tcfg.class_weights, tcfg.val_stride),
            **validation_scores(before, val_prepared, spec, split.validation),
        }
        say(
            f"before training: validation accuracy {100 * initial['accuracy']:.2f} % "
            f"(raw {100 * initial['raw_accuracy']:.2f} %)"
        )
    result = train_model(
        start.model_config,
        train.set,
        val.set,
        tcfg,
        progress=options.progress,
        label=f"adapt {options.name}",
        init_state=start.state,
        augment=gain_augment(spec, options.augment_gain) if options.augment_gain > 1 else None,
    )
    best_epoch = result.best_epoch
    best_cost = min((h["val_cost"] for h in result.history), default=math.inf)
    model = result.model
    if fine_tune and not best_cost < initial["val_cost"]:
        model = before  # no epoch beat the starting point on validation
        best_epoch = 0
    scores = validation_scores(model, val_prepared, spec, split.validation)
    return _Fit(
        model, spec, prepared, split, refit, train, val, tcfg, result, best_epoch, initial, scores
    )


def _validation_labels(pseudo: bool, on_rule: bool) -> str:
    if not pseudo:
        return "the labels files"
    where = "the rule labeller's" if on_rule else "the pseudo-labels"
    return f"the labels files; for a log without, {where}"


def adapt(
    logs: Sequence[tuple[str | Path, str | Path | None]],
    start: StartingPoint,
    options: AdaptOptions,
    settings: Settings | None = None,
    say: Callable[[str], None] = lambda _: None,
) -> dict[str, Any]:
    """Train a model on `logs` ((log, labels) pairs; labels None: pseudo-labels) from `start`;
    export it; return the report."""
    from can_gateway.model import load_model_bundle
    from can_gateway.train.export import export_bundle, save_checkpoint

    if not logs:
        raise AdaptError("no logs given")
    if options.normaliser not in NORMALISER_CHOICES:
        raise AdaptError(f"normaliser must be one of {', '.join(NORMALISER_CHOICES)}")
    if options.rounds < 1:
        raise AdaptError("rounds must be >= 1")
    wall0, cpu0 = time.perf_counter(), time.process_time()
    given: list[LabelledLog | UnlabelledLog] = []
    for log, labels in logs:
        if labels is None:
            say(f"reading {log} (no labels: pseudo-labels)")
            given.append(read_unlabelled_log(log, settings))
        else:
            say(f"reading {log} with labels {labels}")
            given.append(read_labelled_log(log, labels, settings))
    pseudo = any(isinstance(g, UnlabelledLog) for g in given)
    if pseudo and start.state is None:
        raise AdaptError(
            "a log without labels is labelled where the rule labeller and a model agree: "
            "fine-tune a model (no --scratch), or give --labels for every log"
        )
    judge = build_model(start.model_config)
    if start.state is not None:
        judge.load_state_dict(start.state)
    judge_spec = start.spec
    rounds: list[dict[str, Any]] = []
    for k in range(options.rounds if pseudo else 1):
        labelled = [
            g.pseudo_labelled(judge, judge_spec, options.selection)
            if isinstance(g, UnlabelledLog)
            else g
            for g in given
        ]
        if pseudo:
            kept = sum(lg.pseudo["kept"] for lg in labelled if lg.pseudo is not None)
            say(f"round {k + 1}: {kept} samples kept as pseudo-labels")
        fit = _fit(labelled, start, options, say)
        if pseudo:
            rounds.append(
                {
                    "round": k + 1,
                    "judged_by": "the starting model" if k == 0 else f"round {k}'s model",
                    "kept": {
                        lg.log.name: lg.pseudo["kept"] for lg in labelled if lg.pseudo is not None
                    },
                    "validation_accuracy": fit.scores["accuracy"],
                }
            )
        judge, judge_spec = fit.model, fit.spec
    prepared, split, spec, tcfg, result = fit.prepared, fit.split, fit.spec, fit.tcfg, fit.result
    model, best_epoch, initial, scores = fit.model, fit.best_epoch, fit.initial, fit.scores
    refit, fine_tune = fit.refit, start.state is not None
    train, val = fit.train, fit.val
    records = [_log_record(p, split.validation) for p in prepared]
    usable_train = np.concatenate(
        [p.source.labels[p.source.usable & np.isin(p.cycle, list(split.train))] for p in prepared]
    )
    usable_val = np.concatenate(
        [
            p.source.labels[p.source.usable & np.isin(p.cycle, list(split.validation))]
            for p in prepared
        ]
    )
    data = {
        "source": (
            "can-gateway adapt: the integrator's logs (read as replay reads them), "
            + ("labels files and pseudo-labels" if pseudo else "labels files")
        ),
        "logs": records,
        "cycles": {"train": len(split.train), "validation": len(split.validation)},
        "split": f"by whole cycle, {options.val_fraction:.0%} validation, seed {options.seed}",
        "samples_per_class": {
            "train": _class_counts(usable_train),
            "validation": _class_counts(usable_val),
        },
        "excluded_samples": {
            "invalid": sum(r["invalid_samples"] for r in records),
            "unlabelled": sum(r["unlabelled_samples"] for r in records),
        },
        "windows": {"train": len(train.set), "validation": len(val.set)},
        "normaliser": "fitted on the training cycles" if refit else "the starting model's",
        "class_weights": list(tcfg.class_weights),
        "augment_gain": options.augment_gain,
        "started_from": start.description,
    }
    training = result.record(data)
    training["best_epoch"] = best_epoch
    if fine_tune:
        training["starting_validation"] = initial
    metrics = {"validation": scores}
    options.out.mkdir(parents=True, exist_ok=True)
    ckpt = save_checkpoint(
        options.out / f"{options.name}.ckpt", model, start.model_config, spec, training, metrics
    )
    # The one place the adapted model's sidecar gets keys of its own (see _sidecar_extra).
    paths = export_bundle(ckpt, options.out / options.name, sidecar_extra=_sidecar_extra(labelled))
    bundle = load_model_bundle(paths["onnx"])  # the runtime's own check of what was written
    report = {
        "model": str(bundle.onnx_path),
        "files": {k: str(v) for k, v in paths.items()} | {"checkpoint": str(ckpt)},
        "started_from": start.description,
        "architecture": start.model_config.arch,
        "window": spec.window,
        "normaliser": data["normaliser"],
        "class_weights": data["class_weights"],
        "augment_gain": options.augment_gain,
        "logs": records,
        "cycles": data["cycles"],
        "samples_per_class": data["samples_per_class"],
        "excluded_samples": data["excluded_samples"],
        "windows": data["windows"],
        "epochs_run": len(result.history),
        "best_epoch": best_epoch,
        "stop_reason": result.stop_reason,
        "learning_rate": tcfg.lr,
        "validation": scores,
        "validation_before": initial or None,
        "validation_labels": _validation_labels(pseudo, options.validate_on_rule),
        "pseudo_label_rounds": rounds or None,
        "pseudo_label_rules": asdict(options.selection) if pseudo else None,
        "history": result.history,
        "training_cpu_s": round(result.cpu_seconds, 1),
        "cpu_s": round(time.process_time() - cpu0, 1),
        "wall_s": round(time.perf_counter() - wall0, 1),
    }
    import json

    (options.out / REPORT_NAME).write_text(json.dumps(report, indent=2) + "\n")
    return report
