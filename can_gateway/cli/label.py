"""`can-gateway label LOG --out labels.csv`: rule-based phase labels for a recorded log.

Argument parsing and printing only: the log becomes the gateway's 50 Hz
samples through can_gateway.analysis.samples (the same input path as `replay`),
the rules are can_gateway.core.labeller, the file is can_gateway.analysis.labels'
contract. No model, no torch.
"""

from __future__ import annotations

import argparse
import sys
from typing import IO, TYPE_CHECKING

from can_gateway.cli import add_config_argument, add_log_argument, add_out_argument

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

HELP = (
    "label a recorded bus log with the rule-based labeller (offline, looks ahead): "
    "writes a labels CSV for evaluate, adapt and plot-decisions"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_log_argument(parser)
    add_out_argument(parser, "labels CSV to write")
    add_config_argument(parser)
    parser.add_argument(
        "--form",
        choices=("segments", "rows"),
        default="segments",
        help="segments: start,end,phase (default); rows: t,phase, one per sample",
    )
    parser.add_argument("--quiet", action="store_true", help="no summary")


def run(args: argparse.Namespace) -> int:
    from can_gateway.analysis.labels import write_labels
    from can_gateway.analysis.samples import LogSamplesError, read_machine_samples
    from can_gateway.cli import CliError, settings_or_error
    from can_gateway.core.labeller import label_samples

    settings = settings_or_error(args.config)
    try:
        samples = read_machine_samples(args.log, settings)
    except LogSamplesError as exc:
        raise CliError(str(exc)) from None
    labelled = label_samples(samples.signals, samples.valid)
    try:
        rows = write_labels(args.out, samples.t, labelled.phase, form=args.form)
    except OSError as exc:
        raise CliError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    if not args.quiet:
        print_summary(args, labelled.phase, labelled.invalid, rows, sys.stdout)
    return 0


def print_summary(
    args: argparse.Namespace,
    phase: npt.NDArray[np.int64],
    invalid: int,
    rows: int,
    stream: IO[str],
) -> None:
    """Cycles found (dumps), time per phase, samples left as travel because invalid."""
    import numpy as np

    from can_gateway.core.signals import CLASS_NAMES, SAMPLE_PERIOD_S

    ph = np.asarray(phase)
    n = max(len(ph), 1)
    loading_starts = int(np.sum((ph[1:] == 1) & (ph[:-1] != 1)) + (ph[:1] == 1).sum())
    unloading_starts = int(np.sum((ph[1:] == 2) & (ph[:-1] != 2)) + (ph[:1] == 2).sum())
    print(
        f"{args.log}: {len(ph)} samples ({len(ph) * SAMPLE_PERIOD_S:.1f} s); "
        f"{unloading_starts} cycles (dumps) found, {loading_starts} loading intervals "
        "(a re-dig makes two)",
        file=stream,
    )
    parts = []
    for k, name in enumerate(CLASS_NAMES):
        count = int(np.sum(ph == k))
        parts.append(f"{name} {count * SAMPLE_PERIOD_S:.1f} s ({100 * count / n:.1f} %)")
    print("time per phase: " + ", ".join(parts), file=stream)
    if invalid:
        print(
            f"{invalid} samples ({invalid * SAMPLE_PERIOD_S:.1f} s) left as travel: inputs invalid",
            file=stream,
        )
    print(f"wrote {args.out} ({rows} {args.form})", file=stream)
