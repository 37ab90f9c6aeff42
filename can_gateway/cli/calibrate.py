"""`can-gateway calibrate LOG --out machine.toml`: a machine's own signal scales, no labels.

Parses and prints only; the work is can_gateway.analysis.calibration. Nothing is
written unless the whole calibration succeeded.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from can_gateway.cli import add_out_argument

HELP = (
    "learn this machine's pressure scales from an unlabelled log: a [calibration] settings"
    " fragment for --config"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "log", type=Path, help="bus log of the machine at work (any format replay reads)"
    )
    add_out_argument(parser, "TOML fragment to write")
    parser.add_argument(
        "--model",
        help="the model to calibrate for (its sidecar's input_envelope); default: the shipped model",
    )
    parser.add_argument(
        "--config", type=Path, help="settings TOML: DBC and signal mapping of this machine's bus"
    )


def run(args: argparse.Namespace) -> int:
    from can_gateway.analysis.calibration import CalibrationError, calibrate_log
    from can_gateway.cli import CliError, settings_or_error
    from can_gateway.model import ModelError, load_model_bundle
    from can_gateway.paths import default_model

    settings = settings_or_error(args.config)
    model = args.model if args.model is not None else settings.model.path or default_model()
    try:
        bundle = load_model_bundle(model)
    except ModelError as exc:
        raise CliError(str(exc)) from None
    if bundle.envelope is None:
        raise CliError(
            f"model {bundle.name} has no input_envelope in its sidecar: nothing to calibrate onto"
            " (tools/add_envelope.py adds it)"
        )
    try:
        calibration = calibrate_log(args.log, bundle.envelope, bundle.name, settings)
    except CalibrationError as exc:
        raise CliError(str(exc)) from None
    text = calibration.to_toml()
    tmp = args.out.with_name(args.out.name + ".tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, args.out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise CliError(f"cannot write {args.out}: {exc.strerror}") from None
    for fit in calibration.fits:
        print(f"{fit.name}: gain {fit.gain:.4g}, offset {fit.offset:.3g}")
    print(
        f"wrote {args.out}: {calibration.working_samples} working samples of {calibration.valid_samples},"
        f" for model {bundle.name}",
        file=sys.stdout,
    )
    return 0
