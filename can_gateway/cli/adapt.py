"""`can-gateway adapt`: a model for your machine from your labelled logs (needs the train extra).

Parsing and printing only; the work is can_gateway.train.adapt.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from can_gateway.cli import add_out_argument

HELP = (
    "fine-tune a shipped model (or train a new one) on your logs, labelled or not; writes "
    "DIR/NAME.onnx + sidecar for --model (needs the train extra)"
)
ARCHS = ("crdnn_2lstm", "crdnn_1lstm", "crdnn_2bilstm", "dnn")
DEFAULT_ROUNDS = 1
NO_LABELS = "-"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--log",
        type=Path,
        action="append",
        required=True,
        help="a bus log in any format replay reads (repeat for more logs)",
    )
    parser.add_argument(
        "--labels",
        action="append",
        help="the labels CSV of the --log in the same position (t,phase rows or start,end,phase); "
        "'-' for a log without labels. No --labels at all: every log is pseudo-labelled where "
        "the rule labeller and the starting model agree confidently",
    )
    parser.add_argument(
        "--rounds",
        type=int,
        default=DEFAULT_ROUNDS,
        help="logs without labels: label and train this many times, each round judged by the "
        f"model of the round before (default {DEFAULT_ROUNDS})",
    )
    add_out_argument(parser, "directory for the model")
    start = parser.add_mutually_exclusive_group()
    start.add_argument(
        "--from",
        dest="from_model",
        help="model to fine-tune (NAME.onnx with its sidecar and .pt, or a .ckpt); "
        "default: the shipped model",
    )
    start.add_argument("--scratch", action="store_true", help="train a new model instead")
    parser.add_argument(
        "--arch", choices=ARCHS, help="with --scratch: architecture (default: the shipped model's)"
    )
    parser.add_argument(
        "--window",
        type=int,
        choices=(9, 15, 25),
        help="with --scratch: window in samples (default: the shipped model's)",
    )
    parser.add_argument(
        "--normaliser",
        choices=("model", "refit"),
        default="refit",
        help="fine-tune: refit the normalisation statistics on the training cycles (default) or "
        "keep the model's",
    )
    parser.add_argument("--config", type=Path, help="settings TOML (a signal mapping applies)")
    parser.add_argument("--epochs", type=int, default=30, help="maximum epochs")
    parser.add_argument(
        "--budget-s", type=float, default=480.0, help="CPU seconds of training at most"
    )
    parser.add_argument("--lr", type=float, default=None, help="learning rate (x0.9 per epoch)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the split, weights, order")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 or 2)")
    parser.add_argument(
        "--augment-gain",
        type=float,
        default=1.3,
        help="scale each training window's analogue signals by a random gain in [1/G, G] "
        "(1: off; default 1.3)",
    )
    parser.add_argument("--name", help="model name (default ARCH_wWINDOW_adapted)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from can_gateway.cli import CliError

    labels: list[Path | None]
    if args.labels is None:
        labels = [None] * len(args.log)
    elif len(args.log) != len(args.labels):
        raise CliError(
            f"{len(args.log)} --log but {len(args.labels)} --labels: give one labels file per "
            f"log ('{NO_LABELS}' for a log without labels), or no --labels at all"
        )
    else:
        labels = [None if lab == NO_LABELS else Path(lab) for lab in args.labels]
    if args.rounds < 1:
        raise CliError("--rounds must be >= 1")
    if args.scratch and any(lab is None for lab in labels):
        raise CliError(
            "--scratch needs labels for every log: a log without labels is labelled where the "
            "rule labeller and the model being fine-tuned agree"
        )
    if not args.scratch and (args.arch is not None or args.window is not None):
        raise CliError("--arch and --window choose a new model: use them with --scratch")
    if args.epochs < 1 or args.budget_s <= 0:
        raise CliError("--epochs must be >= 1 and --budget-s > 0")
    # Imports before any work: without the train extra (torch) this fails here, in one line.
    from can_gateway.cli import settings_or_error
    from can_gateway.paths import default_model
    from can_gateway.train.adapt import (
        AdaptError,
        AdaptOptions,
        adapt,
        load_pretrained,
        scratch_start,
    )

    settings = settings_or_error(args.config)
    say = (lambda _: None) if args.quiet else (lambda m: print(m, file=sys.stderr))
    try:
        if args.scratch:
            shipped = load_pretrained(default_model())
            start = scratch_start(
                args.arch or shipped.model_config.arch,
                args.window or shipped.model_config.window,
                shipped.spec,
            )
        else:
            start = load_pretrained(args.from_model or default_model())
        cfg = start.model_config
        name = args.name or f"{cfg.arch}_w{cfg.window}_adapted"
        options = AdaptOptions(
            out=args.out,
            name=name,
            epochs=args.epochs,
            budget_s=args.budget_s,
            seed=args.seed,
            normaliser=args.normaliser,
            lr=args.lr,
            threads=args.threads,
            augment_gain=args.augment_gain,
            progress=not args.quiet,
            rounds=args.rounds,
        )
        report = adapt(list(zip(args.log, labels, strict=True)), start, options, settings, say)
    except AdaptError as exc:
        raise CliError(str(exc)) from None
    print_report(report)
    return 0


def print_report(r: dict[str, Any]) -> None:
    start = r["started_from"]
    origin = (
        "from scratch"
        if start.get("scratch")
        else f"from {start.get('model') or start.get('checkpoint')}"
    )
    print(f"adapted model: {r['model']} ({r['architecture']} w{r['window']}, {origin})")
    for lg in r["logs"]:
        print(
            f"  log {lg['file']}: {lg['samples']} samples, {lg['cycles']} cycles, "
            f"{lg['invalid_samples']} invalid and {lg['unlabelled_samples']} unlabelled not trained on"
        )
        if lg.get("pseudo_labels"):
            print_pseudo(lg["pseudo_labels"])
    for rd in r.get("pseudo_label_rounds") or ():
        kept = sum(rd["kept"].values())
        print(
            f"pseudo-labels round {rd['round']} (judged by {rd['judged_by']}): {kept} samples "
            f"kept; validation accuracy {100 * rd['validation_accuracy']:.2f} % "
            f"(validated on {r['validation_labels']})"
        )
    c, spc = r["cycles"], r["samples_per_class"]
    print(f"cycles: {c['train']} train, {c['validation']} validation (whole cycles)")
    for part in ("train", "validation"):
        counts = ", ".join(f"{k} {v}" for k, v in spc[part].items())
        print(f"samples per class, {part}: {counts}")
    print(f"normaliser: {r['normaliser']}; class weights {r['class_weights']}")
    print(f"epochs: {r['epochs_run']} run, best {r['best_epoch']} ({r['stop_reason']})")
    v = r["validation"]
    before = r.get("validation_before")
    was = (
        f" (before: {100 * before['accuracy']:.2f} % / raw {100 * before['raw_accuracy']:.2f} %)"
        if before
        else ""
    )
    print(
        f"validation accuracy: {100 * v['accuracy']:.2f} % after the supervisor, raw arg-max "
        f"{100 * v['raw_accuracy']:.2f} % over {v['samples']} samples{was}"
    )
    print(f"time: {r['cpu_s']:.0f} CPU s, {r['wall_s']:.0f} s wall")
    print(f"report: {Path(r['model']).parent / 'adapt_report.json'}")


def print_pseudo(p: dict[str, Any]) -> None:
    """How a log's pseudo-labels were judged: kept per class, left out per reason."""
    kept = ", ".join(f"{k} {v}" for k, v in p["kept_per_class"].items())
    agree = p["rule_model_agreement"]
    print(
        f"    pseudo-labels (last round): {p['kept']} of {p['samples']} samples kept ({kept}); "
        f"rule labeller and model agree on {100 * agree:.1f} % of decided samples"
        if agree is not None
        else f"    pseudo-labels: {p['kept']} of {p['samples']} samples kept ({kept})"
    )
    for reason, per in p["left_out_per_reason"].items():
        total = sum(per.values())
        if total:
            parts = ", ".join(f"{k} {v}" for k, v in per.items() if v)
            print(f"      left out, {reason}: {total} ({parts}; by the rule labeller's phase)")
