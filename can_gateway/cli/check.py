"""`can-gateway check --config FILE`: does this DBC + mapping fit the model? One line per finding.

Argument parsing and printing only; what is checked is can_gateway.analysis.mapping_check.
Exit 0 only when there is no problem.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from can_gateway.analysis.mapping_check import check_mapping

HELP = "validate a DBC + signal mapping against the model's sidecar; one line per problem"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, help="settings TOML with a [mapping] section")
    parser.add_argument(
        "--model", help="ONNX model (sidecar beside it); default: the configured or shipped model"
    )
    parser.add_argument("--quiet", action="store_true", help="print the problems only")


def run(args: argparse.Namespace) -> int:
    from can_gateway.cli import settings_or_error

    settings = settings_or_error(args.config)
    findings = check_mapping(settings, args.model)
    problems = [f for f in findings if not f.ok]
    source = args.config if args.config is not None else "default layout (no --config)"
    if not args.quiet:
        print(f"check {source}")
    for f in findings:
        if not f.ok or not args.quiet:
            print(f"  {'ok     ' if f.ok else 'PROBLEM'} {f.text}")
    if not args.quiet or problems:
        print(f"{len(problems)} problem{'s' if len(problems) != 1 else ''}")
    sys.stdout.flush()
    return 1 if problems else 0
