"""`can-gateway export`: checkpoint -> NAME.onnx + NAME.pt + NAME.onnx.json."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from can_gateway.cli import add_out_argument

HELP = "export a trained checkpoint to ONNX (+ sidecar JSON) and TorchScript"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--checkpoint", type=Path, required=True, help="a .ckpt written by 'can-gateway train'"
    )
    add_out_argument(parser, "output base, e.g. models/crdnn_2lstm_w25")


def run(args: argparse.Namespace) -> int:
    from can_gateway.cli import CliError

    if not args.checkpoint.is_file():
        raise CliError(f"checkpoint {args.checkpoint} does not exist")
    from can_gateway.model import load_model_bundle
    from can_gateway.train.export import export_bundle

    try:
        paths = export_bundle(args.checkpoint, args.out)
    except (ValueError, KeyError, RuntimeError) as exc:
        raise CliError(f"cannot export {args.checkpoint}: {str(exc).splitlines()[0]}") from None
    bundle = load_model_bundle(paths["onnx"])  # the runtime's own check of what was just written
    json.dump(
        {**{k: str(v) for k, v in paths.items()}, "parameters": bundle.sidecar["parameters"]},
        sys.stdout,
    )
    print()
    return 0
