"""`can-gateway run`: the gateway service on a CAN bus."""

from __future__ import annotations

import argparse
import os
import sys
import threading
from pathlib import Path

HELP = "the gateway service: frames in, phase and regeneration commands out, at 50 Hz"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        help="settings TOML (default: $CAN_GATEWAY_CONFIG, else built-in defaults)",
    )
    parser.add_argument(
        "--interface",
        help="python-can interface (overrides bus.interface), e.g. socketcan, virtual",
    )
    parser.add_argument("--channel", help="bus channel (overrides bus.channel), e.g. can0")
    parser.add_argument(
        "--bitrate", type=int, help="bit rate for interfaces that set it (overrides bus.bitrate)"
    )
    parser.add_argument("--model", help="ONNX model (overrides model.path)")


def run(args: argparse.Namespace) -> int:
    import asyncio

    from can_gateway.cli import CliError, settings_or_error
    from can_gateway.gateway.runtime import StartupError
    from can_gateway.live.bus import BusConfigError
    from can_gateway.live.service import build_service
    from can_gateway.logs import configure_logging

    bus_overrides = {
        k: v
        for k, v in (
            ("interface", args.interface),
            ("channel", args.channel),
            ("bitrate", args.bitrate),
        )
        if v is not None
    }
    overrides = {"bus": bus_overrides} if bus_overrides else {}
    if args.model:
        overrides["model"] = {"path": args.model}
    settings = settings_or_error(args.config, overrides=overrides)
    log = configure_logging(settings.log.level, settings.log.format)
    try:
        service = build_service(settings, log=log)
        status = asyncio.run(service.run())
    except (StartupError, BusConfigError) as exc:
        log.error("cannot start", error=str(exc))
        raise CliError(str(exc)) from None
    except KeyboardInterrupt:
        status = 0
    if _started_as_the_command():
        # The safe command is out, the bus closed, STOPPING=1 sent: nothing is left to do.
        # Interpreter finalisation (onnxruntime, numpy, cantools) can take over a second on
        # a loaded edge box, and the contract is an exit within 1 s of SIGTERM.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


def _started_as_the_command() -> bool:
    """True in the `can-gateway` / `python -m can_gateway` process, not when main() is called in-process."""
    argv0 = os.path.normpath(sys.argv[0]) if sys.argv else ""
    command = os.path.basename(argv0) == "can-gateway" or argv0.endswith(
        os.path.join("can_gateway", "__main__.py")
    )
    return command and threading.current_thread() is threading.main_thread()
