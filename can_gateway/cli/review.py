"""`can-gateway review LOG [--labels CSV] [--model M] [--config F] --out review.html`.

Argument parsing and printing only: the page is can_gateway.analysis.review (the log's
50 Hz samples, the labels, the model's phases through replay, the disagreements, the
self-contained HTML). Writing the page needs neither torch nor a browser; `--model`
replays with onnxruntime.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from can_gateway.cli import add_config_argument, add_log_argument, add_out_argument

HELP = (
    "a self-contained HTML page to review a recording: the model's inputs on one zoomable "
    "time axis, labels and the model's phases below, disagreements; edit the labels and "
    "export them as a labels CSV"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_log_argument(parser)
    add_out_argument(parser, "HTML page to write")
    parser.add_argument(
        "--labels", type=Path, help="labels CSV to review (t,phase rows or start,end,phase)"
    )
    parser.add_argument(
        "--model",
        default=None,
        help="NAME, NAME.onnx or path: show its raw and supervised phases and faults "
        "(default: no model)",
    )
    add_config_argument(parser)


def run(args: argparse.Namespace) -> int:
    from can_gateway.analysis.labels import LabelsError
    from can_gateway.analysis.review import ReviewError, build_review, write_review_page
    from can_gateway.cli import CliError, settings_or_error
    from can_gateway.core.signals import SAMPLE_PERIOD_S
    from can_gateway.gateway.runtime import StartupError

    settings = settings_or_error(args.config)
    try:
        review = build_review(args.log, settings, labels=args.labels, model=args.model)
    except (LabelsError, ReviewError, StartupError) as exc:
        raise CliError(str(exc)) from None
    try:
        size = write_review_page(args.out, review)
    except OSError as exc:
        raise CliError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    s = review.samples
    parts = [f"{len(s)} samples ({len(s) * SAMPLE_PERIOD_S / 60:.1f} min)"]
    if review.labels is not None:
        parts.append(f"{len(review.labels)} label segments")
    if review.model is not None:
        parts.append(f"model {review.model.name}: {len(review.disagreements)} disagreements")
    print(f"wrote {args.out} ({size / 1e6:.1f} MB): " + ", ".join(parts), file=sys.stdout)
    return 0
