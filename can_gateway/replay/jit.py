"""The core's array kernels compiled by numba, when it is installed and not switched off.

Replay and fleet decide thousands of samples a call, where a compiled kernel pays for
its import and load (about 1 s and 70 MB, docs/design.md "Per-sample kernels"); the live
service never imports this module. Without numba, or with CAN_GATEWAY_KERNELS=python,
replay runs the core's objects (the kernels' specification, the same answers); the
kernels run interpreted only in the tests that hold them to it.
`can-gateway --version` says which.
"""

from __future__ import annotations

import functools
from typing import cast

import numpy as np

from can_gateway import kernel_compiler
from can_gateway.core.energy import RegenAccount
from can_gateway.core.energy_kernel import AccountKernel, AccountKernelFunction, account
from can_gateway.core.strategy import EngineSpeedRequest, RegenStrategy
from can_gateway.core.strategy_kernel import (
    EngineRequestKernel,
    EngineRequestKernelFunction,
    StrategyKernel,
    StrategyKernelFunction,
    engine_request,
    strategy,
)
from can_gateway.core.supervisor_kernel import SuperviseKernel, SupervisorKernel, supervise


@functools.cache
def compiled_supervise() -> SuperviseKernel | None:
    """core.supervisor_kernel.supervise compiled (cached on disk) and loaded, or None
    without numba: interpreted, the kernel is slower than the object it restates
    (measured: docs/design.md), so replay then runs PhaseSupervisor itself."""
    if kernel_compiler() is None:
        return None
    import numba

    kernel = cast(SuperviseKernel, numba.njit(cache=True, nogil=True)(supervise))
    # Compile or load it now, at start-up, with the argument types of every later call.
    SupervisorKernel(kernel=kernel).run(
        np.empty(0),
        np.empty(0, np.bool_),
        np.empty((0, 3)),
        np.empty(0, np.bool_),
        np.empty(0, np.int64),
    )
    return kernel


@functools.cache
def compiled_account() -> AccountKernelFunction | None:
    """core.energy_kernel.account compiled (cached on disk) and loaded, or None without
    numba (replay then runs RegenAccount itself)."""
    if kernel_compiler() is None:
        return None
    import numba

    kernel = cast(AccountKernelFunction, numba.njit(cache=True, nogil=True)(account))
    empty, flags = np.empty(0), np.empty(0, np.bool_)
    AccountKernel(RegenAccount(), kernel=kernel).run(
        empty, np.empty(0, np.int64), flags, empty, flags, empty, flags, empty, flags
    )
    return kernel


@functools.cache
def compiled_strategy() -> StrategyKernelFunction | None:
    """core.strategy_kernel.strategy compiled (cached on disk) and loaded, or None without
    numba (replay then runs RegenStrategy itself)."""
    if kernel_compiler() is None:
        return None
    import numba

    kernel = cast(StrategyKernelFunction, numba.njit(cache=True, nogil=True)(strategy))
    state = StrategyKernel.for_strategy(RegenStrategy(), kernel=kernel)
    assert state is not None
    empty, flags, ints = np.empty(0), np.empty(0, np.bool_), np.empty(0, np.int64)
    state.run(empty, ints, empty, flags, flags, empty, empty, empty, ints, flags)
    return kernel


@functools.cache
def compiled_engine_request() -> EngineRequestKernelFunction | None:
    """core.strategy_kernel.engine_request compiled (cached on disk) and loaded, or None
    without numba (replay then runs EngineSpeedRequest itself)."""
    if kernel_compiler() is None:
        return None
    import numba

    kernel = cast(EngineRequestKernelFunction, numba.njit(cache=True, nogil=True)(engine_request))
    EngineRequestKernel(EngineSpeedRequest(), kernel=kernel).run(
        np.empty(0), np.empty(0, np.bool_), np.empty(0)
    )
    return kernel
