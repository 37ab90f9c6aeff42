"""Command line: `can-gateway COMMAND ...` (also `python -m can_gateway`).

One module per command, imported only when that command runs, so a command
whose optional dependency is missing fails alone, with one clear line. Each
module defines `HELP`, `add_arguments(parser)` and `run(args) -> int`, and keeps
its heavy imports inside `run`.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, cast

from can_gateway import __version__, build_kind, kernel_compiler

if TYPE_CHECKING:
    from can_gateway.config import Settings

# command name -> (module, one-line help, extra that provides its optional dependencies)
COMMANDS: dict[str, tuple[str, str, str | None]] = {
    "simulate": (
        "can_gateway.cli.simulate",
        "simulate Y cycles: candump bus.log + truth.csv (+ plot)",
        None,
    ),
    "replay": ("can_gateway.cli.replay", "run the live pipeline over a bus log", None),
    "run": ("can_gateway.cli.run", "the gateway service on a CAN bus", None),
    "demo": (
        "can_gateway.cli.demo",
        "simulated machine + gateway on a virtual bus, no hardware",
        None,
    ),
    "train": (
        "can_gateway.cli.train",
        "train the CRDNN / DNN models (needs the train extra)",
        "train",
    ),
    "adapt": (
        "can_gateway.cli.adapt",
        "fine-tune a model on your labelled logs (needs the train extra)",
        "train",
    ),
    "export": ("can_gateway.cli.export", "export a trained model to ONNX and TorchScript", "train"),
    "evaluate": (
        "can_gateway.cli.evaluate",
        "score a model on a log with labels (or a simulate output)",
        None,
    ),
    "label": (
        "can_gateway.cli.label",
        "rule-based phase labels for a recorded log (labels CSV)",
        None,
    ),
    "review": (
        "can_gateway.cli.review",
        "HTML page to review a recording and its labels, edit and export them",
        None,
    ),
    "bench": ("can_gateway.cli.bench", "benchmarks: simulation, replay, latency", None),
    "plot-decisions": (
        "can_gateway.cli.plot_decisions",
        "PNG of signals, truth and decided phases",
        "plot",
    ),
    "regen-potential": (
        "can_gateway.cli.regen_potential",
        "regeneration potential over simulated Y cycles",
        None,
    ),
    "calibrate": (
        "can_gateway.cli.calibrate",
        "per-machine pressure scales from an unlabelled log (a --config fragment)",
        None,
    ),
    "fleet": (
        "can_gateway.cli.fleet",
        "many logs on Dask distributed: Parquet, summary, report.html (needs the fleet extra)",
        "fleet",
    ),
    "check": ("can_gateway.cli.check", "validate a DBC + signal mapping against the model", None),
    "doctor": ("can_gateway.cli.doctor", "listen to a live bus and report what is on it", None),
}


class CommandModule(Protocol):
    """What each command module provides (its HELP string is optional)."""

    def add_arguments(self, parser: argparse.ArgumentParser) -> None: ...

    def run(self, args: argparse.Namespace) -> int | None: ...


class CliError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


LOG_HELP = "bus log: candump -L .log or any format python-can reads"


def add_log_argument(parser: argparse.ArgumentParser) -> None:
    """The positional `log` every command that reads one recording takes."""
    parser.add_argument("log", type=Path, help=LOG_HELP)


def add_out_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """The required `--out` of a command that writes one file or directory (`what`: its help)."""
    parser.add_argument("--out", type=Path, required=True, help=what)


CONFIG_HELP = "settings TOML (DBC, signal mapping), as for `run`"


def add_config_argument(parser: argparse.ArgumentParser) -> None:
    """`--config` of a command that reads a recording as `run` reads the bus."""
    parser.add_argument("--config", type=Path, help=CONFIG_HELP)


def settings_or_error(path: Path | None, **kwargs: Any) -> Settings:
    """`load_settings(path, **kwargs)`, a bad file as CliError (its one-line message)."""
    from can_gateway.config import ConfigError, load_settings

    try:
        return load_settings(path, **kwargs)
    except ConfigError as exc:
        raise CliError(str(exc)) from None


def _top_parser() -> argparse.ArgumentParser:
    lines = [f"  {name:<16} {COMMANDS[name][1]}" for name in available_commands()]
    parser = argparse.ArgumentParser(
        prog="can-gateway",
        description="Y-cycle phase recognition and regeneration commands for a wheel loader's CAN bus.",
        epilog="commands:\n"
        + "\n".join(lines)
        + "\n\n'can-gateway COMMAND --help' for a command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--version",
        action="version",
        version=f"can-gateway {__version__} ({build_kind()}; {_kernels()})",
    )
    parser.add_argument("command", nargs="?", help="the command to run")
    parser.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return parser


def _available(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def available_commands() -> list[str]:
    """The commands `can-gateway --help` lists, in its order."""
    return [name for name, (module, _, _) in COMMANDS.items() if _available(module)]


def _kernels() -> str:
    compiler = kernel_compiler()
    return f"replay kernels compiled by {compiler}" if compiler else "replay kernels interpreted"


def command_parser(command: str) -> tuple[CommandModule, argparse.ArgumentParser]:
    """The command's module and its argument parser (what `main` parses with; the docs'
    CLI reference is generated from it). ModuleNotFoundError when the module cannot load."""
    module_name, help_, _ = COMMANDS[command]
    module = cast(CommandModule, importlib.import_module(module_name))
    parser = argparse.ArgumentParser(
        prog=f"can-gateway {command}",
        description=getattr(module, "HELP", help_),
    )
    module.add_arguments(parser)
    return module, parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = _top_parser()
    ns = parser.parse_args(argv)
    if ns.command is None:
        parser.print_help()
        return 2
    entry = COMMANDS.get(ns.command)
    if entry is None or not _available(entry[0]):
        print(
            f"can-gateway: unknown command {ns.command!r} (see 'can-gateway --help')",
            file=sys.stderr,
        )
        return 2
    _, _, extra = entry
    try:
        module, sub = command_parser(ns.command)
    except ModuleNotFoundError as exc:
        return _missing_dependency(ns.command, exc, extra)
    args = sub.parse_args(ns.args)
    try:
        return int(module.run(args) or 0)
    except ModuleNotFoundError as exc:
        return _missing_dependency(ns.command, exc, extra)
    except CliError as exc:
        print(f"can-gateway {ns.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def _missing_dependency(command: str, exc: ModuleNotFoundError, extra: str | None) -> int:
    hint = f": pip install 'can-gateway[{extra}]'" if extra else ""
    print(
        f"can-gateway {command}: needs the Python package {exc.name!r}, which is not installed{hint}",
        file=sys.stderr,
    )
    return 3
