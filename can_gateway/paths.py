"""Where the shipped DBC and models are, in a checkout and in an installed prefix."""

from __future__ import annotations

import sys
from pathlib import Path

_CHECKOUT = Path(__file__).resolve().parents[1]
_SHARE = Path(sys.prefix) / "share" / "can-gateway"

DEFAULT_DBC_NAME = "wheel_loader.dbc"
DEFAULT_MODEL_NAME = "crdnn_2bilstm_w25_domains"


def _first_existing(*candidates: Path) -> Path:
    for path in candidates:
        if path.exists():
            return path
    return candidates[0]


def default_dbc() -> Path:
    return _first_existing(_CHECKOUT / "dbc" / DEFAULT_DBC_NAME, _SHARE / "dbc" / DEFAULT_DBC_NAME)


def models_dir() -> Path:
    return _first_existing(_CHECKOUT / "models", _SHARE / "models")


def default_model() -> Path:
    return models_dir() / f"{DEFAULT_MODEL_NAME}.onnx"
