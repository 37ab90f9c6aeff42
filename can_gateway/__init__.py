"""can-gateway: Y-cycle phase recognition and regeneration commands on a wheel loader's CAN bus."""

import importlib.metadata
import os
from importlib.machinery import EXTENSION_SUFFIXES
from importlib.util import find_spec

__version__ = "0.1.0"


def build_kind() -> str:
    """ "native" when the per-tick modules are the mypyc-compiled ones (setup.py's
    CAN_GATEWAY_NATIVE=1 build), else "pure Python"; found without importing them."""
    spec = find_spec("can_gateway.gateway.pipeline")
    origin = spec.origin if spec is not None else None
    compiled = origin is not None and origin.endswith(tuple(EXTENSION_SUFFIXES))
    return "native" if compiled else "pure Python"


KERNELS_ENV = "CAN_GATEWAY_KERNELS"


def kernel_compiler() -> str | None:
    """ "numba X.Y" when replay compiles its kernels (replay/jit.py): numba is installed and
    CAN_GATEWAY_KERNELS is not "python"; else None (interpreted, the same answers). Found
    without importing numba, which takes a second."""
    if os.environ.get(KERNELS_ENV, "").strip().lower() == "python":
        return None
    if find_spec("numba") is None:
        return None
    try:
        return f"numba {importlib.metadata.version('numba')}"
    except importlib.metadata.PackageNotFoundError:
        return None
