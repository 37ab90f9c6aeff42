"""`can-gateway evaluate`: score a `simulate` output (DIR/truth.csv) with an ONNX model.

onnxruntime only (no torch): features through the shared module, windows
labelled like training (the window's last sample, or the look-ahead's), and,
when the phase supervisor is available, the same metrics after it.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

HELP = "score a simulate output (DIR/truth.csv) with an ONNX model; metrics as JSON"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data", type=Path, required=True, help="directory written by 'can-gateway simulate'"
    )
    parser.add_argument(
        "--model", default=None, help="NAME, NAME.onnx or path (default: the shipped default model)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--threads", type=int, default=1)


def read_truth(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """truth.csv -> (t, labels as class indices, physical signals (N, 5) in INPUT_SIGNALS order)."""
    from can_gateway.cli import CliError
    from can_gateway.core.signals import CLASS_NAMES, INPUT_SIGNALS

    if not path.is_file():
        raise CliError(f"{path} does not exist (expected the truth.csv of 'can-gateway simulate')")
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = [h.strip() for h in next(reader, [])]
        missing = [c for c in ("t", "phase", *INPUT_SIGNALS) if c not in header]
        if missing:
            raise CliError(f"{path} lacks the column(s) {', '.join(missing)}")
        it, ip = header.index("t"), header.index("phase")
        isig = [header.index(s) for s in INPUT_SIGNALS]
        index = {name: i for i, name in enumerate(CLASS_NAMES)}
        t, y, x = [], [], []
        for line_no, row in enumerate(reader, start=2):
            if not row:
                continue
            try:
                t.append(float(row[it]))
                y.append(index[row[ip].strip().lower()])
                x.append([float(row[i]) for i in isig])
            except (ValueError, KeyError, IndexError):
                raise CliError(f"{path}:{line_no}: cannot read this row") from None
    if not t:
        raise CliError(f"{path} has no samples")
    return np.asarray(t), np.asarray(y, dtype=np.int64), np.asarray(x, dtype=np.float64)


def supervised_metrics(
    t: np.ndarray,
    probs: np.ndarray,
    valid: np.ndarray,
    window: int,
    lookahead: int,
    truth: np.ndarray,
) -> dict[str, Any] | None:
    """Run the phase supervisor over the per-sample probabilities; None if it is not available."""
    try:
        from can_gateway.core.supervisor import PhaseSupervisor
    except ImportError:
        return None
    from can_gateway.train.metrics import confusion_matrix, summary_from_confusion

    sup = PhaseSupervisor()
    n = len(t)
    decided = np.empty(n, dtype=np.int64)
    for i in range(n):
        k = i - window + 1  # window ending at sample i
        p = probs[k] if k >= 0 else None
        try:
            decided[i] = int(sup.step(float(t[i]), p, bool(valid[i])).phase)
        except AssertionError as exc:  # an internal invariant of the supervisor broke
            from can_gateway.cli import CliError

            raise CliError(
                f"phase supervisor failed at t={t[i]:.2f} s: {exc or 'invariant violated'}"
            ) from None
    # Decision for the window ending at i is about sample i - lookahead, as the raw metrics.
    pred = decided[window - 1 :]
    cm = confusion_matrix(truth, pred)  # UNKNOWN (3) predictions fall outside the 3x3
    out = summary_from_confusion(cm)
    out["windows"] = len(truth)
    out["unknown"] = int(np.sum(pred == 3))
    out["accuracy"] = float(np.trace(cm) / len(truth)) if len(truth) else 0.0
    out["f1_micro"] = out["accuracy"]
    return out


def run(args: argparse.Namespace) -> int:
    from can_gateway.adapters.scorer import OnnxScorer, ScorerError, predict_batched
    from can_gateway.cli import CliError
    from can_gateway.core.features import physical_to_inputs, prepare, window_labels
    from can_gateway.model import ModelError, load_model_bundle
    from can_gateway.paths import default_model
    from can_gateway.train.metrics import summary

    try:
        bundle = load_model_bundle(args.model if args.model else default_model())
    except ModelError as exc:
        raise CliError(str(exc)) from None
    t, labels, signals = read_truth(args.data / "truth.csv")
    spec = bundle.spec
    if len(t) < spec.window:
        raise CliError(
            f"{args.data} has {len(t)} samples, fewer than the model's window of {spec.window}"
        )
    valid = np.all(np.isfinite(physical_to_inputs(signals)), axis=1)
    if not valid.all():
        raise CliError(
            f"{args.data}: {int((~valid).sum())} samples have invalid inputs (not available / not finite)"
        )
    windows = np.ascontiguousarray(prepare(signals, spec), dtype=np.float32)
    truth = window_labels(labels, spec.window, spec.lookahead)
    try:
        scorer = OnnxScorer(bundle.onnx_path, threads=args.threads)
    except ScorerError as exc:
        raise CliError(str(exc)) from None
    probs = predict_batched(scorer, windows)
    result = summary(truth, probs.argmax(axis=1))
    result = {
        k: result[k] for k in ("accuracy", "f1_micro", "f1_macro", "confusion", "windows")
    } | {
        "loading_unloading_confusions": result["loading_unloading_confusions"],
        "model": bundle.name,
        "supervised": supervised_metrics(t, probs, valid, spec.window, spec.lookahead, truth),
    }
    if args.json:
        json.dump(_finite(result), sys.stdout)
        print()
    else:
        print(f"model {bundle.name}: {result['windows']} windows")
        print(
            f"accuracy {100 * result['accuracy']:.2f} %  F1 macro {result['f1_macro']:.4f}  confusion {result['confusion']}"
        )
        sup = result["supervised"]
        if sup is not None:
            print(
                f"supervised: accuracy {100 * sup['accuracy']:.2f} %  F1 macro {sup['f1_macro']:.4f}  unknown {sup['unknown']}"
            )
    return 0


def _finite(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj
