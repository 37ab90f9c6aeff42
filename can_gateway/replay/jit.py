"""The core's array kernels compiled by numba, when it is installed and not switched off.

Replay and fleet decide thousands of samples a call, where a compiled kernel pays for
its import and load (about 1 s and 70 MB, docs/design.md "Per-sample kernels"); the live
service never imports this module. Without numba, or with CAN_GATEWAY_KERNELS=python,
the same kernels run interpreted with the same answers, only slower.
`can-gateway --version` says which.
"""

from __future__ import annotations

import functools
import os
from typing import Any

from can_gateway.core.supervisor_kernel import SuperviseKernel, supervise

ENV = "CAN_GATEWAY_KERNELS"


def numba_version() -> str | None:
    """numba's version when the compiled kernels are in use, else None."""
    if os.environ.get(ENV, "").strip().lower() == "python":
        return None
    try:
        import numba
    except ImportError:
        return None
    return str(numba.__version__)


def kernels_description() -> str:
    """One line for --version: which kernels replay runs."""
    version = numba_version()
    if version is None:
        return "replay kernels: interpreted (numba not installed or CAN_GATEWAY_KERNELS=python)"
    return f"replay kernels: compiled (numba {version})"


@functools.cache
def compiled_supervise() -> SuperviseKernel:
    """core.supervisor_kernel.supervise compiled (cached on disk), or itself without numba."""
    if numba_version() is None:
        return supervise
    import numba

    compiled: Any = numba.njit(cache=True, nogil=True)(supervise)
    return compiled  # type: ignore[no-any-return]
