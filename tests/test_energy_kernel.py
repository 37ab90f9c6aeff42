"""The energy account kernel (core/energy_kernel.py) against its specification,
RegenAccount.update: the same energies after every decision, bit for bit, and the same
books of completed cycles, on any stream (gaps, clocks back or NaN, missing speeds,
limits and engine speeds, phases in any order), in runs cut anywhere; interpreted and
(with numba) compiled."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from kernel_fixtures import golden_results, kernels, runs_cut_at

from can_gateway.core.energy import RegenAccount, ShaftParams
from can_gateway.core.energy_kernel import AccountKernel, account
from can_gateway.paths import default_model

LABELS = ("travel", "loading", "unloading", "unknown")


KERNELS = kernels(account, "compiled_account")

optional = st.one_of(
    st.none(),
    st.floats(-5.0, 12.0),
    st.sampled_from([math.nan, math.inf, 0.0]),
)


@st.composite
def streams(draw: st.DrawFn) -> list[tuple]:
    n = draw(st.integers(1, 200))
    t = draw(st.floats(0.0, 100.0))
    speed = draw(st.floats(0.0, 10.0))
    out = []
    phase = draw(st.integers(0, 3))
    for _ in range(n):
        t += draw(st.sampled_from([0.02, 0.02, 0.02, 0.02, 0.0, -0.1, 0.6, math.nan]))
        if not math.isfinite(t):
            out.append((t, phase, False, None, None, None))
            t = draw(st.floats(0.0, 100.0))
            continue
        if draw(st.integers(0, 20)) == 0:
            phase = draw(st.integers(0, 3))
        speed = max(0.0, speed + draw(st.floats(-0.3, 0.2)))  # braking more than not
        regen = draw(st.booleans())
        given_speed = draw(st.sampled_from([speed, speed, speed, None, math.nan, -speed]))
        limit = draw(st.one_of(st.floats(-1e3, 6e4), st.none(), st.just(math.nan)))
        rpm = draw(st.one_of(st.floats(1500.0, 2500.0), optional))
        out.append((t, phase, regen, given_speed, limit, rpm))
    return out


def _arrays(stream):
    def opt(values):
        given_ = np.array([v is not None for v in values], dtype=np.bool_)
        return np.array([0.0 if v is None else v for v in values]), given_

    t = np.array([s[0] for s in stream], dtype=np.float64)
    phase = np.array([s[1] for s in stream], dtype=np.int64)
    regen = np.array([s[2] for s in stream], dtype=np.bool_)
    speed, speed_given = opt([s[3] for s in stream])
    limit, limit_given = opt([s[4] for s in stream])
    rpm, rpm_given = opt([s[5] for s in stream])
    return t, phase, regen, speed, speed_given, limit, limit_given, rpm, rpm_given


def _equal(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


shafts = st.sampled_from([ShaftParams(), ShaftParams(inertia_kgm2=0.4, aux_power_w=2_000.0)])


@pytest.mark.parametrize(("name", "kernel"), KERNELS, ids=[k[0] for k in KERNELS])
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stream=streams(), cuts=st.lists(st.integers(0, 200), max_size=3), shaft=shafts)
def test_the_kernel_accounts_as_the_specification(name, kernel, stream, cuts, shaft) -> None:
    spec = RegenAccount(shaft=shaft)
    expected = []
    for t, phase, regen, speed, limit, rpm in stream:
        spec.update(t, LABELS[phase], regen, speed, limit, rpm)
        expected.append((spec.cycle_energy_j, spec.total_energy_j))
    target = RegenAccount(shaft=shaft)
    state = AccountKernel(target, kernel=kernel)
    arrays = _arrays(stream)
    got: list[tuple[float, float]] = []
    for lo, hi in runs_cut_at(len(stream), cuts):
        cycles, totals = state.run(*(a[lo:hi] for a in arrays))
        got += list(zip(cycles, totals, strict=True))
    assert got == expected
    assert target.cycle_energy_j == spec.cycle_energy_j
    assert target.total_energy_j == spec.total_energy_j
    assert target.completed_cycles == spec.completed_cycles
    assert list(target.completed_cycles_j) == list(spec.completed_cycles_j)
    assert len(target.completed_cycles_t) == len(spec.completed_cycles_t)
    for (s0, e0), (s1, e1) in zip(target.completed_cycles_t, spec.completed_cycles_t, strict=True):
        assert (s0 is None and s1 is None) or _equal(s0, s1)
        assert _equal(e0, e1)


@pytest.mark.parametrize(("name", "kernel"), KERNELS, ids=[k[0] for k in KERNELS])
def test_a_machine_hour_of_braking_and_cycles(name, kernel) -> None:
    """180,000 decisions (CI's share of the property's count) of 38 s cycles with braking
    in bursts: every energy equal, and energy was in fact recovered."""
    rng = np.random.default_rng(3)
    n = 180_000
    t = np.round(np.arange(n) * 0.02, 6)
    t[rng.random(n) < 0.001] += 0.7
    t = np.maximum.accumulate(t)
    cycle = (np.arange(n) * 0.02) % 38.0
    phase = np.select([cycle < 12, cycle < 20, cycle < 30], [1, 0, 2], 0).astype(np.int64)
    speed = np.abs(np.sin(np.arange(n) * 0.02 / 3.0)) * 4.0 + rng.normal(0, 0.05, n)
    speed_given = rng.random(n) > 0.02
    regen = (np.sin(np.arange(n) * 0.02 / 1.3) > 0.3) & speed_given
    limit = np.full(n, 40_000.0)
    rpm = np.where(regen, 1900.0 + 200 * np.sin(np.arange(n) * 0.01), math.nan)
    spec = RegenAccount()
    expected = []
    for i in range(n):
        spec.update(
            float(t[i]),
            LABELS[phase[i]],
            bool(regen[i]),
            float(speed[i]) if speed_given[i] else None,
            40_000.0,
            float(rpm[i]) if regen[i] else None,
        )
        expected.append(spec.cycle_energy_j)
    cycles, _ = AccountKernel(RegenAccount(), kernel=kernel).run(
        t, phase, regen, speed, speed_given, limit, np.ones(n, np.bool_), rpm, regen.copy()
    )
    assert cycles == expected
    assert spec.total_energy_j > 1e5 and spec.completed_cycles > 80


@pytest.mark.skipif(not default_model().exists(), reason="no shipped model")
@pytest.mark.parametrize(("name", "kernel"), KERNELS, ids=[k[0] for k in KERNELS])
@pytest.mark.parametrize("batch", [1, 256])
@pytest.mark.parametrize("log", ["clean.log", "damaged.log"])
def test_a_pipeline_on_the_kernel_accounts_as_on_the_account(name, kernel, batch, log) -> None:
    """A golden log through TickDriver with the account kernel and with RegenAccount: the
    same results (RecoveredEnergyCycle in every command), the same figures at the end."""
    kept: list = []
    spec: list = []
    expected = golden_results(log, batch, lambda p: spec.append(p.regen_account))
    got = golden_results(
        log, batch, lambda p: (p.use_account_kernel(kernel), kept.append(p.regen_account))
    )
    assert got == expected
    (a, b) = (kept[0], spec[0])
    assert (a.total_energy_j, a.cycle_energy_j) == (b.total_energy_j, b.cycle_energy_j)
    assert list(a.completed_cycles_j) == list(b.completed_cycles_j)
    assert a.completed_cycles == b.completed_cycles
    if log == "clean.log":
        assert b.total_energy_j > 0  # regeneration happened: the account had work
