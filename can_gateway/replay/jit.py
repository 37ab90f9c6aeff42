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
import types
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numpy as np

from can_gateway import kernel_compiler
from can_gateway.core.energy import RegenAccount
from can_gateway.core.energy_kernel import AccountKernel, AccountKernelFunction, account
from can_gateway.core.features_kernel import low_pass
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
from can_gateway.gateway.pipeline import Pipeline
from can_gateway.replay.steady import (
    FLOAT_SLOTS,
    INT_SLOTS,
    SteadyKernel,
    SteadyKernels,
    sample_is_clean,
    steady_run,
)

K = TypeVar("K", bound=Callable[..., object])

_EMPTY, _FLAGS, _INTS = np.empty(0), np.empty(0, np.bool_), np.empty(0, np.int64)


def _compiled(
    function: K, warm_up: Callable[[Any], object], helpers: tuple[Callable[..., Any], ...] = ()
) -> K | None:
    """`function` compiled with numba's disk cache and loaded now, at start-up, by
    `warm_up` (a call with the argument types of every later one); None without numba.
    `helpers`: plain functions of its module that it calls, compiled too (a compiled
    function calls only compiled ones; the module itself never imports numba)."""
    if kernel_compiler() is None:
        return None
    import numba

    njit = numba.njit(cache=True, nogil=True)
    if helpers:
        namespace = dict(function.__globals__)
        namespace.update({helper.__name__: njit(helper) for helper in helpers})
        clone = types.FunctionType(function.__code__, namespace, function.__name__)
        clone.__qualname__ = function.__qualname__
        clone.__module__ = function.__module__
        function = cast(K, clone)
    kernel = cast(K, njit(function))
    warm_up(kernel)
    return kernel


@functools.cache
def compiled_supervise() -> SuperviseKernel | None:
    """core.supervisor_kernel.supervise compiled, or None (replay runs PhaseSupervisor)."""
    return _compiled(
        supervise,
        lambda k: SupervisorKernel(kernel=k).run(_EMPTY, _FLAGS, np.empty((0, 3)), _FLAGS, _INTS),
    )


@functools.cache
def compiled_strategy() -> StrategyKernelFunction | None:
    """core.strategy_kernel.strategy compiled, or None (replay runs RegenStrategy)."""
    return _compiled(
        strategy,
        lambda k: StrategyKernel(RegenStrategy(), k).run(
            _EMPTY, _INTS, _EMPTY, _FLAGS, _FLAGS, _EMPTY, _EMPTY, _EMPTY, _INTS, _FLAGS
        ),
    )


@functools.cache
def compiled_engine_request() -> EngineRequestKernelFunction | None:
    """core.strategy_kernel.engine_request compiled, or None (EngineSpeedRequest)."""
    return _compiled(
        engine_request,
        lambda k: EngineRequestKernel(EngineSpeedRequest(), k).run(_EMPTY, _FLAGS, _EMPTY),
    )


@functools.cache
def compiled_account() -> AccountKernelFunction | None:
    """core.energy_kernel.account compiled, or None (replay runs RegenAccount)."""
    return _compiled(
        account,
        lambda k: AccountKernel(RegenAccount(), k).run(
            _EMPTY, _INTS, _FLAGS, _EMPTY, _FLAGS, _EMPTY, _FLAGS, _EMPTY, _FLAGS
        ),
    )


def use_compiled_kernels(pipeline: Pipeline) -> None:
    """Give a pipeline that has not ticked yet every compiled kernel there is (nothing
    without numba): the supervisor, the strategy (when its kind has one), TSC1's request
    and the energy account."""
    uses: tuple[tuple[Callable[[Any], object], Callable[[], object]], ...] = (
        (pipeline.use_supervisor_kernel, compiled_supervise),
        (pipeline.use_strategy_kernel, compiled_strategy),
        (pipeline.use_engine_request_kernel, compiled_engine_request),
        (pipeline.use_account_kernel, compiled_account),
    )
    for use, compiled in uses:
        kernel = compiled()
        if kernel is not None:
            use(kernel)


@functools.cache
def compiled_steady_kernels() -> SteadyKernels | None:
    """replay.steady.steady_run and core.features_kernel.low_pass compiled, or None (the
    array reader books frame by frame)."""
    run = _compiled(steady_run, _warm_up_steady_run, (sample_is_clean,))
    if run is None:
        return None
    filtered = _compiled(low_pass, lambda k: k(np.zeros((1, 5)), np.zeros(5), 0.5, True))
    assert filtered is not None  # numba is there: run was compiled
    return SteadyKernels(run, filtered)


def _warm_up_steady_run(kernel: SteadyKernel) -> None:
    f, i = np.zeros(1), np.zeros(1, np.int64)
    kernel(
        _EMPTY,
        _INTS,
        _INTS,
        _EMPTY,
        _INTS,
        np.empty((0, 1)),
        0,
        0,
        f,
        0,
        np.zeros(FLOAT_SLOTS),
        np.zeros(INT_SLOTS, np.int64),
        i,
        f,
        f,
        i.copy(),
        i.copy(),
        i.copy(),
        np.zeros((1, 1), np.int64),
        f.copy(),
        np.empty(1),
        np.empty((1, 1)),
    )
