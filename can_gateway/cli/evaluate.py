"""`can-gateway evaluate`: score a model on a recorded log with labels, or on a simulate output.

Two forms, both onnxruntime only (no torch):

- `--log LOG --labels CSV [--config F]`: the real pipeline over the log (what
  `replay` runs; can_gateway.analysis.evaluation), each decision scored against the
  label of its sample: DESIGN.md's keys `accuracy`, `raw_accuracy`,
  `confusion`, `direct_loading_unloading`, `ood_share`, and per-class
  precision/recall, boundary delays, event scores (segments, Y cycles), sample counts. A simulate DIR has
  DIR/bus.log and DIR/truth.csv, which is a labels file.
- `--data DIR` (the older form, kept as it was): DIR/truth.csv's signals as
  windows, labelled like training (the window's last sample, or the
  look-ahead's), and the same metrics after the phase supervisor.

Argument parsing and printing here; the scoring is in can_gateway.analysis.evaluation.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

HELP = (
    "score a model on a recorded log against a labels CSV (--log, --labels), "
    "or on a simulate output (--data DIR)"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--log", type=Path, help="bus log (any format replay reads)")
    parser.add_argument(
        "--labels", type=Path, help="labels CSV for --log (t,phase rows or start,end,phase)"
    )
    parser.add_argument("--config", type=Path, help="settings TOML for --log (same file as `run`)")
    parser.add_argument(
        "--data", type=Path, help="directory written by 'can-gateway simulate' (older form)"
    )
    parser.add_argument(
        "--model", default=None, help="NAME, NAME.onnx or path (default: the shipped default model)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--threads", type=int, default=1)


def read_truth(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """truth.csv -> (t, labels as class indices, physical signals (N, 5) in INPUT_SIGNALS order)."""
    from can_gateway.analysis.truth import TruthError, read_truth_csv
    from can_gateway.cli import CliError

    if not path.is_file():
        raise CliError(f"{path} does not exist (expected the truth.csv of 'can-gateway simulate')")
    try:
        t, phase, x = read_truth_csv(path)
    except TruthError as exc:
        if exc.missing:
            raise CliError(f"{path} lacks the column(s) {', '.join(exc.missing)}") from None
        raise CliError(f"{path}:{exc.line}: cannot read this row") from None
    if not len(t):
        raise CliError(f"{path} has no samples")
    return t, phase.astype(np.int64), x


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

    n = len(t)
    rows = [None] * min(window - 1, n) + list(probs[: max(n - window + 1, 0)])  # window ends at i
    try:
        decisions = PhaseSupervisor().decide_sequence(t, rows, [bool(v) for v in valid])
    except AssertionError as exc:  # an internal invariant of the supervisor broke
        from can_gateway.cli import CliError

        raise CliError(f"phase supervisor failed: {exc or 'invariant violated'}") from None
    decided = np.fromiter((int(d.phase) for d in decisions), dtype=np.int64, count=n)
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
    from can_gateway.cli import CliError

    if args.log is not None or args.labels is not None:
        if args.data is not None:
            raise CliError("give either --log and --labels, or --data, not both")
        if args.log is None or args.labels is None:
            raise CliError("--log and --labels go together")
        return run_log(args)
    if args.data is None:
        raise CliError("nothing to evaluate: give --log LOG --labels CSV, or --data DIR")
    if args.config is not None:
        raise CliError("--config applies to --log (the --data form reads truth.csv's signals)")
    return run_data(args)


def run_log(args: argparse.Namespace) -> int:
    """--log LOG --labels CSV: the pipeline's decisions scored against the labels."""
    from can_gateway.analysis.evaluation import EvaluationError, replay_decisions, score
    from can_gateway.analysis.labels import LabelsError, read_labels
    from can_gateway.cli import CliError, settings_or_error
    from can_gateway.gateway.runtime import StartupError

    settings = settings_or_error(args.config)
    try:
        labels = read_labels(args.labels)
    except LabelsError as exc:
        raise CliError(str(exc)) from None
    if not args.log.is_file():
        raise CliError(f"{args.log}: no such log file")
    try:
        decisions = replay_decisions(args.log, settings, args.model)
    except StartupError as exc:
        raise CliError(str(exc)) from None
    except EvaluationError as exc:
        raise CliError(str(exc)) from None
    try:
        labels.check_within(float(decisions.t[0]), float(decisions.t[-1]), str(args.log))
    except LabelsError as exc:
        raise CliError(str(exc)) from None
    result = score(decisions, labels)
    if result["samples"]["labelled"] == 0:
        raise CliError(
            f"{args.labels}: no decision of {args.log} falls on a label (rows at other instants?)"
        )
    result = {
        **result,
        "log": str(args.log),
        "labels": str(args.labels),
        "model": str(args.model) if args.model else "default",
    }
    if args.json:
        json.dump(_finite(result), sys.stdout)
        print()
    else:
        print_log_report(result, sys.stdout)
    return 0


def print_log_report(result: dict[str, Any], stream: Any) -> None:
    from can_gateway.analysis.evaluation import PREDICTED_NAMES

    s = result["samples"]
    print(
        f"{result['log']} against {result['labels']} (model {result['model']}): "
        f"{s['labelled']} of {s['decisions']} decisions labelled ({s['unlabelled']} without a "
        "label, left out)",
        file=stream,
    )
    print(
        f"accuracy {100 * result['accuracy']:.2f} % after the supervisor (unknown counts as "
        f"wrong), raw model {100 * result['raw_accuracy']:.2f} %",
        file=stream,
    )
    print(
        f"loading<->unloading in the output: {result['direct_loading_unloading']}, "
        f"out_of_distribution: {100 * result['ood_share']:.2f} % of decisions",
        file=stream,
    )
    print("confusion (rows truth, columns " + "/".join(PREDICTED_NAMES) + "):", file=stream)
    for name, row in zip(("travel", "loading", "unloading"), result["confusion"], strict=True):
        p, r = result["precision"][name], result["recall"][name]
        pr = f"precision {100 * p:.1f} %" if p is not None else "precision -"
        rc = f"recall {100 * r:.1f} %" if r is not None else "recall -"
        print(f"  {name:<10}" + "".join(f"{v:>9}" for v in row) + f"   {pr}, {rc}", file=stream)
    for kind, d in result["boundary_delay_s"].items():
        if d["matched"]:
            print(
                f"boundary {kind}: {d['matched']} of {d['count']} found, delay median "
                f"{d['median']:+.2f} s, p95 {d['p95']:+.2f} s",
                file=stream,
            )
        else:
            print(f"boundary {kind}: none of {d['count']} found", file=stream)
    e = result["events"]
    y = e["y_cycles"]
    err = y["cycle_time_error_s"]["median"]
    f1 = ", ".join(f"F1@{k} {e[f'f1@{k}']:.3f}" for k in (10, 25, 50) if e[f"f1@{k}"] is not None)
    print(
        f"events: Y cycles {y['predicted']} in the output, {y['true']} in the labels"
        + (f", cycle time error median {err:+.2f} s" if err is not None else "")
        + f"; spurious loading/unloading segments {e['spurious_work_segments']}"
        + (
            f" ({e['spurious_work_segments_per_hour']:.1f} an hour)"
            if e["spurious_work_segments_per_hour"] is not None
            else ""
        )
        + (f"; {f1}" if f1 else "")
        + (f"; edit {e['edit_score']:.1f}" if e["edit_score"] is not None else ""),
        file=stream,
    )


def run_data(args: argparse.Namespace) -> int:
    """--data DIR: the older form, windows of DIR/truth.csv's signals."""
    from can_gateway.adapters.scorer import OnnxScorer, ScorerError, predict_batched
    from can_gateway.cli import CliError
    from can_gateway.core.features import (
        filtered_inputs,
        physical_to_inputs,
        prepare,
        window_labels,
    )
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
    truth = window_labels(labels, spec.window, spec.lookahead)
    try:
        if bundle.step_path is not None:  # a streaming model: the whole run, state carried
            from can_gateway.adapters.stream_scorer import OnnxStreamScorer

            stream = OnnxStreamScorer(
                bundle.onnx_path, bundle.step_path, spec.window, threads=args.threads
            )
            x = spec.normaliser.apply(
                filtered_inputs(signals, spec.filter_tau_s, spec.sample_period_s)
            )
            probs = stream.sequence(np.asarray(x, dtype=np.float32))[0][spec.window - 1 :]
        else:
            windows = np.ascontiguousarray(prepare(signals, spec), dtype=np.float32)
            probs = predict_batched(OnnxScorer(bundle.onnx_path, threads=args.threads), windows)
    except ScorerError as exc:
        raise CliError(str(exc)) from None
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
