"""`can-gateway doctor --interface ... --channel ...`: what is on this bus, and does it fit the mapping?

Listens for `--seconds` with no acceptance filter and prints, for every mapped
input message, rate, jitter, gaps, sources, E2E validity and value ranges, then
the command message and every other identifier on the bus. Exit 1 when a
mapped message is missing, too slow, or has E2E failures.

Argument parsing, opening the bus and printing only; the survey is
can_gateway.analysis.bus_survey.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from can_gateway.analysis.bus_survey import BusSurvey, listen

HELP = (
    "listen to a live bus and report the mapped messages (rate, jitter, E2E, values) and the rest"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--interface", help="python-can interface (default: the config's)")
    parser.add_argument("--channel", help="channel, e.g. can0 (default: the config's)")
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to listen (5)")
    parser.add_argument("--config", type=Path, help="settings TOML with a [mapping] section")


def run(args: argparse.Namespace) -> int:
    from can_gateway.cli import CliError, settings_or_error
    from can_gateway.codec.mapped import MappedCodec, MappingError, default_mapping
    from can_gateway.live.bus import BusConfigError, open_bus

    if not args.seconds > 0:
        raise CliError("--seconds must be > 0")
    settings = settings_or_error(args.config)
    bus_settings = settings.bus.model_copy(
        update={
            k: v
            for k, v in (("interface", args.interface), ("channel", args.channel))
            if v is not None
        }
    )
    try:
        codec = MappedCodec(settings.mapping or default_mapping(), settings.gateway.dbc)
    except MappingError as exc:
        raise CliError(f"mapping: {exc}") from None
    try:
        bus = open_bus(bus_settings)
    except BusConfigError as exc:
        raise CliError(str(exc)) from None
    except Exception as exc:  # python-can: OSError, CanError, ...
        raise CliError(
            f"cannot open {bus_settings.interface} {bus_settings.channel}: {exc}"
        ) from None
    survey = BusSurvey(codec, settings.bus.source_addresses)
    print(
        f"listening on {bus_settings.interface} {bus_settings.channel} for {args.seconds:g} s ...",
        flush=True,
    )
    try:
        listened = listen(bus, survey, args.seconds)
    finally:
        bus.shutdown()
    lines, problems = survey.report(listened)
    for line in lines:
        print(line)
    for p in problems:
        print(f"PROBLEM {p}")
    print(f"{len(problems)} problem{'s' if len(problems) != 1 else ''}")
    return 1 if problems else 0
