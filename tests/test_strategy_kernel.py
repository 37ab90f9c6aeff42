"""The strategy kernel (core/strategy_kernel.py) against its specification,
RegenStrategy.step with its own power estimate: the same RegenEnable and power limit
on every tick, bit for bit, on any stream (both scopes, clocks back or NaN, invalid and
non-finite inputs, faults, phase changes, runs cut anywhere), interpreted and compiled."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from kernel_fixtures import golden_results, kernels, runs_cut_at

from can_gateway.config import Settings
from can_gateway.core.contracts import FaultCode
from can_gateway.core.energy import ShaftParams
from can_gateway.core.signals import Phase
from can_gateway.core.strategy import EngineSpeedRequest, RegenStrategy, StrategyConfig
from can_gateway.core.strategy_kernel import (
    EngineRequestKernel,
    StrategyKernel,
    engine_request,
    strategy,
)
from can_gateway.core.supervisor import SupervisedPhase
from can_gateway.paths import default_model

KERNELS = kernels(strategy, "compiled_strategy")
odd = st.sampled_from([math.nan, math.inf, -math.inf])


@st.composite
def streams(draw: st.DrawFn) -> list[tuple]:
    n = draw(st.integers(1, 200))
    t = draw(st.floats(0.0, 50.0))
    phase = draw(st.sampled_from(list(Phase)))
    speed = draw(st.floats(-15.0, 25.0))
    out = []
    for _ in range(n):
        t += draw(st.sampled_from([0.02, 0.02, 0.02, 0.02, 0.3, 0.0, -0.5, math.nan]))
        if not math.isfinite(t) and draw(st.booleans()):
            t = draw(st.floats(0.0, 50.0))
        changed = False
        if draw(st.integers(0, 15)) == 0:
            new = draw(st.sampled_from(list(Phase)))
            changed = new != phase
            phase = new
        speed += draw(st.floats(-0.5, 0.5))
        accel = (
            draw(st.one_of(st.floats(-3.0, 1.0), odd))
            if draw(st.integers(0, 30)) == 0
            else (draw(st.floats(-2.0, 0.5)))
        )
        boom = draw(st.sampled_from([20.0, 79.9, 80.0, 150.0, math.nan]))
        confidence = draw(st.sampled_from([0.9, 0.95, 0.7, 0.69, 1.0, math.nan]))
        fault = draw(st.sampled_from([None, None, None, FaultCode.LOW_CONFIDENCE]))
        direction = draw(st.sampled_from([1, 1, 1, 2, 0, 3]))
        valid = draw(st.sampled_from([True, True, True, False]))
        sp = speed if draw(st.integers(0, 40)) else draw(odd)
        supervised = SupervisedPhase(t, phase, phase, confidence, fault, changed)
        out.append((t, supervised, sp, accel, boom, direction, valid))
    return out


def _arrays(stream):
    return (
        np.array([s[0] for s in stream], dtype=np.float64),
        np.array([int(s[1].phase) for s in stream], dtype=np.int64),
        np.array([s[1].confidence for s in stream]),
        np.array([s[1].fault is not None for s in stream], dtype=np.bool_),
        np.array([s[1].changed for s in stream], dtype=np.bool_),
        np.array([s[2] for s in stream]),
        np.array([s[3] for s in stream]),
        np.array([s[4] for s in stream]),
        np.array([s[5] for s in stream], dtype=np.int64),
        np.array([s[6] for s in stream], dtype=np.bool_),
    )


configs = st.builds(
    StrategyConfig,
    scope=st.sampled_from(["travel_braking", "loaded_forward"]),
    min_toggle_interval_s=st.sampled_from([0.5, 0.0, 0.1]),
    min_work_phase_s=st.sampled_from([1.0, 0.0, 0.1]),
)


@pytest.mark.parametrize(("name", "kernel"), KERNELS, ids=[k[0] for k in KERNELS])
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(config=configs, stream=streams(), cuts=st.lists(st.integers(0, 200), max_size=3))
def test_the_kernel_decides_as_the_strategy(name, kernel, config, stream, cuts) -> None:
    spec = RegenStrategy(config)
    expected = []
    for t, supervised, speed, accel, boom, direction, valid in stream:
        command = spec.step(t, supervised, speed, accel, boom, direction, valid)
        expected.append((bool(command.enable), float(command.power_limit_kw)))
    state = StrategyKernel.for_strategy(RegenStrategy(config), kernel=kernel)
    assert state is not None
    arrays = _arrays(stream)
    got: list[tuple[bool, float]] = []
    for lo, hi in runs_cut_at(len(stream), cuts):
        enable, power = state.run(*(a[lo:hi] for a in arrays))
        got += list(zip(enable, power, strict=True))
    assert got == expected
    assert any(e for e, _ in expected) or not any(e for e, _ in got)


def test_a_strategy_with_its_own_estimate_has_no_kernel() -> None:
    assert StrategyKernel.for_strategy(RegenStrategy(power_estimator=lambda v, a: 1.0)) is None
    assert StrategyKernel.for_strategy(object()) is None
    assert StrategyKernel.for_strategy(RegenStrategy()) is not None


@pytest.mark.parametrize(("name", "kernel"), KERNELS, ids=[k[0] for k in KERNELS])
def test_an_hour_of_braking_in_travel(name, kernel) -> None:
    """180,000 ticks of travel with braking and a loading now and then: the same commands,
    and regeneration does happen (the kernel is not trivially off)."""
    rng = np.random.default_rng(5)
    n = 180_000
    t = np.round(np.arange(n) * 0.02, 6)
    cycle = (np.arange(n) * 0.02) % 38.0
    phase = np.where(cycle < 6, 1, 0).astype(np.int64)
    changed = np.r_[False, phase[1:] != phase[:-1]]
    speed = 10.0 * np.abs(np.sin(np.arange(n) * 0.02 / 4.0)) * np.where(cycle < 20, 1, -1)
    accel = np.r_[0.0, np.diff(speed)] / 3.6 / 0.02 + rng.normal(0, 0.1, n)
    boom = np.where(cycle < 20, 120.0, 30.0)
    confidence = np.full(n, 0.9)
    fault = rng.random(n) < 0.01
    direction = np.where(speed >= 0, 1, 2).astype(np.int64)
    valid = rng.random(n) > 0.002
    spec = RegenStrategy()
    expected = []
    for i in range(n):
        s = SupervisedPhase(
            float(t[i]),
            Phase(int(phase[i])),
            Phase(int(phase[i])),
            0.9,
            FaultCode.LOW_CONFIDENCE if fault[i] else None,
            bool(changed[i]),
        )
        c = spec.step(
            float(t[i]),
            s,
            float(speed[i]),
            float(accel[i]),
            float(boom[i]),
            int(direction[i]),
            bool(valid[i]),
        )
        expected.append((bool(c.enable), float(c.power_limit_kw)))
    state = StrategyKernel.for_strategy(RegenStrategy(), kernel=kernel)
    assert state is not None
    enable, power = state.run(
        t, phase, confidence, fault, changed, speed, accel, boom, direction, valid
    )
    assert list(zip(enable, power, strict=True)) == expected
    assert sum(e for e, _ in expected) > 1000


@pytest.mark.skipif(not default_model().exists(), reason="no shipped model")
@pytest.mark.parametrize(("name", "kernel"), KERNELS, ids=[k[0] for k in KERNELS])
@pytest.mark.parametrize("batch", [1, 256])
@pytest.mark.parametrize("scope", ["travel_braking", "loaded_forward"])
@pytest.mark.parametrize("log", ["clean.log", "damaged.log"])
def test_a_pipeline_on_the_kernel_commands_as_on_the_strategy(name, kernel, batch, scope, log):
    """The golden logs through TickDriver with the strategy kernel and with RegenStrategy:
    the same results, and RegenEnable 1 in some of them."""
    settings = Settings.model_validate({"strategy": {"scope": scope}})
    expected = golden_results(log, batch, settings=settings)
    chosen: list[bool] = []
    got = golden_results(
        log, batch, lambda p: chosen.append(p.use_strategy_kernel(kernel)), settings
    )
    assert chosen == [True]
    assert got == expected
    if log == "clean.log":
        assert any(r.decision.regen for r in expected)


ENGINE_KERNELS = kernels(engine_request, "compiled_engine_request")


@st.composite
def engine_streams(draw: st.DrawFn) -> list[tuple[float, bool, float]]:
    n = draw(st.integers(1, 200))
    t = draw(st.one_of(st.just(0.0), st.floats(0.0, 50.0)))
    out = []
    regen = draw(st.booleans())
    for _ in range(n):
        # 0.5: the longest step TSC1's request integrates over (exact from 0.0)
        t += draw(st.sampled_from([0.02, 0.02, 0.02, 0.0, -0.1, 0.5, 0.6, math.nan]))
        if not math.isfinite(t) and draw(st.booleans()):
            t = draw(st.floats(0.0, 50.0))
        if draw(st.integers(0, 10)) == 0:
            regen = not regen
        power = draw(st.one_of(st.floats(-10.0, 120.0), odd, st.just(80.0)))
        out.append((t, regen, power))
    return out


@pytest.mark.parametrize(("name", "kernel"), ENGINE_KERNELS, ids=[k[0] for k in ENGINE_KERNELS])
@settings(max_examples=300, deadline=None)
@given(stream=engine_streams(), cuts=st.lists(st.integers(0, 200), max_size=3), light=st.booleans())
def test_the_tsc1_kernel_requests_as_the_engine_speed_request(name, kernel, stream, cuts, light):
    shaft = ShaftParams(inertia_kgm2=0.4) if light else ShaftParams()
    spec = EngineSpeedRequest(shaft)
    expected = [spec.step(t, regen, power) for t, regen, power in stream]
    state = EngineRequestKernel(EngineSpeedRequest(shaft), kernel=kernel)
    t = np.array([s[0] for s in stream])
    regen = np.array([s[1] for s in stream], dtype=np.bool_)
    power = np.array([s[2] for s in stream])
    got = []
    for lo, hi in runs_cut_at(len(stream), cuts):
        got += state.run(t[lo:hi], regen[lo:hi], power[lo:hi])
    assert got == expected


@pytest.mark.skipif(not default_model().exists(), reason="no shipped model")
@pytest.mark.parametrize(("name", "kernel"), ENGINE_KERNELS, ids=[k[0] for k in ENGINE_KERNELS])
@pytest.mark.parametrize("batch", [1, 256])
def test_a_pipeline_on_the_tsc1_kernel_sends_as_on_the_request(name, kernel, batch) -> None:
    """The clean golden log with the TSC1 kernel and with EngineSpeedRequest: the same
    results (the TSC1 frames among them), and the override on in some ticks."""
    expected = golden_results("clean.log", batch)
    got = golden_results("clean.log", batch, lambda p: p.use_engine_request_kernel(kernel))
    assert got == expected
    assert any(r.decision.regen for r in expected)
