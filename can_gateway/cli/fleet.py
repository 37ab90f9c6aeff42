"""`can-gateway fleet LOGS... --out DIR`: many logs through the gateway on Dask distributed.

Argument parsing and printing only; the work is can_gateway.fleet (imported in
`run`, so without the fleet extra the command fails alone, with one line).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from can_gateway.cli import add_out_argument

HELP = (
    "replay many logs on Dask distributed (a LocalCluster, or --scheduler): "
    "Parquet decisions, a summary per log, report.html"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "logs",
        nargs="+",
        metavar="LOGS",
        help="log files, directories (searched recursively) or glob patterns; candump logs may be .gz/.xz/.zst",
    )
    add_out_argument(parser, "output directory")
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask scheduler, e.g. tcp://host:8786 (default: a LocalCluster)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes of the LocalCluster (default: one per core)",
    )
    parser.add_argument("--model", help="ONNX model (its .onnx.json beside it); default: shipped")
    parser.add_argument(
        "--reader",
        choices=("arrays", "frames"),  # replay.READERS, without importing the library here
        default="arrays",
        help="as `replay --reader`: arrays reads plain candump logs as arrays (fastest); frames"
        " is the per-tick code live runs, and reads compressed logs either way (same decisions)",
    )
    # The first names of the two readers (batch = arrays, stream = frames) still work.
    parser.add_argument(
        "--engine",
        dest="reader",
        choices=("batch", "stream", "arrays", "frames"),
        default=argparse.SUPPRESS,
        help=argparse.SUPPRESS,
    )
    parser.add_argument("--config", type=Path, help="settings TOML (same file as `run`)")
    parser.add_argument(
        "--labels-dir",
        type=Path,
        metavar="D",
        help="labels CSVs named like the logs (same stem): adds accuracy to the summary",
    )
    parser.add_argument(
        "--machine-from",
        metavar="RULE",
        help="the machine of a log: 'dir' (parent directory's name) or a regular expression "
        "over the path (group 'machine', else group 1, else the match); "
        "default: the source addresses in the log",
    )


def run(args: argparse.Namespace) -> int:
    from can_gateway.cli import CliError
    from can_gateway.config import ConfigError, load_settings
    from can_gateway.fleet.inputs import InputError, log_inputs
    from can_gateway.fleet.report import write_report
    from can_gateway.fleet.run import ClusterError, run_fleet
    from can_gateway.fleet.task import make_job
    from can_gateway.model import ModelError

    if args.workers is not None and args.scheduler is not None:
        raise CliError("--workers sizes the LocalCluster: not with --scheduler")
    if args.workers is not None and args.workers < 1:
        raise CliError("--workers must be >= 1")
    try:
        settings = load_settings(args.config)
        logs = log_inputs(args.logs, args.machine_from, args.labels_dir)
        job = make_job(settings, args.model, args.reader)
    except (ConfigError, InputError, ModelError) as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"cannot read the model or DBC: {exc}") from None

    progress = _Progress(len(logs))
    where = args.scheduler or "a LocalCluster"
    try:
        result = run_fleet(
            logs,
            job,
            args.out,
            scheduler=args.scheduler,
            workers=args.workers,
            on_start=lambda n: progress.start(n, where),
            on_done=progress.done,
        )
    except ClusterError as exc:
        raise CliError(str(exc)) from None
    except KeyboardInterrupt:
        progress.close()
        print("fleet: interrupted, the cluster's work cancelled", file=sys.stderr)
        return 130
    finally:
        progress.close()
    write_report(
        args.out / "report.html",
        result.summary,
        result.cycles,
        result.fault_bins,
        period_s=settings.gateway.tick_period_s,
    )
    for row in result.summary:
        if row.get("status") != "ok":
            print(f"failed: {row['log']}: {row['status']}", file=sys.stderr)
        elif row.get("warning"):
            print(f"warning: {row['log']}: {row['warning']}", file=sys.stderr)
    print(
        f"{len(result.summary)} logs, {len(result.summary) - result.failed} ok, "
        f"{result.failed} failed; outputs in {args.out} (decisions/, summary.parquet, "
        "summary.csv, cycles.parquet, report.html)"
    )
    return 1 if result.failed else 0


class _Progress:
    """A bar on a terminal (tqdm), plain lines when stderr is piped."""

    def __init__(self, total: int) -> None:
        self.total = total
        self.bar: Any = None

    def start(self, workers: int, where: str) -> None:
        print(f"fleet: {self.total} logs on {workers} workers ({where})", file=sys.stderr)
        if sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, unit="log", file=sys.stderr)

    def done(self, row: dict[str, Any], done: int, total: int) -> None:
        status = row.get("status", "?")
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix_str(f"{row.get('log')}: {status}"[:50])
        else:
            took = f" ({row['wall_s']:.1f} s)" if row.get("wall_s") is not None else ""
            print(f"fleet: {done}/{total} {row.get('log')}: {status}{took}", file=sys.stderr)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
