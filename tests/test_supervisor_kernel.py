"""The supervisor kernel (core/supervisor_kernel.py) against its specification,
PhaseSupervisor.step: the same decisions, bit for bit, on any stream of samples with
faults, gaps, clocks that step back or are not finite, missing and broken model outputs,
in runs cut anywhere, interpreted and (when numba is installed) compiled."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from kernel_fixtures import golden_results, kernels, runs_cut_at

from can_gateway.config import Settings
from can_gateway.core.contracts import FaultCode
from can_gateway.core.energy_kernel import account
from can_gateway.core.strategy_kernel import engine_request, strategy
from can_gateway.core.supervisor import PhaseSupervisor, SupervisorConfig
from can_gateway.core.supervisor_kernel import SupervisorKernel, supervise
from can_gateway.paths import default_model
from can_gateway.replay import pipeline_for

FAULTS = list(FaultCode)


KERNELS = kernels(supervise, "compiled_supervise")


@st.composite
def probabilities(draw: st.DrawFn) -> list[float] | None:
    kind = draw(
        st.sampled_from(["none", "soft", "soft", "soft", "hard", "bad", "nan", "off", "tie"])
    )
    if kind == "none":
        return None
    if kind == "tie":  # equal outputs: the grammar's tie rule decides
        return draw(st.sampled_from([[1 / 3, 1 / 3, 1 / 3], [0.5, 0.5, 0.0], [0.0, 0.5, 0.5]]))
    if kind == "nan":
        return [math.nan] * 3
    if kind == "bad":  # any three numbers: out of range, not summing to one
        return draw(st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3))
    if kind == "hard":
        hot = draw(st.integers(0, 2))
        return [1.0 if i == hot else 0.0 for i in range(3)]
    weights = draw(st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3))
    total = sum(weights)
    if total == 0.0:
        return [1 / 3] * 3
    row = [w / total for w in weights]
    if kind == "off":  # within the sum tolerance, or just outside it
        row[0] += draw(st.sampled_from([5e-4, -5e-4, 2e-3]))
    return row


@st.composite
def streams(draw: st.DrawFn) -> list[tuple[float, list[float] | None, bool, FaultCode]]:
    n = draw(st.integers(1, 160))
    t = draw(st.floats(-5.0, 5.0))
    # Runs of one model regime, so that phases are entered and held
    out = []
    while len(out) < n:
        run = draw(st.integers(1, 40))
        probs = draw(probabilities())
        jitter = draw(st.booleans())
        valid = draw(st.sampled_from([True, True, True, False]))
        fault = draw(st.sampled_from(FAULTS))
        for _ in range(run):
            step = draw(st.sampled_from([0.02, 0.02, 0.02, 0.02, 0.0, -0.04, 0.5, 15.0, math.nan]))
            t = t + step if math.isfinite(t) else 1.0
            row = probs
            if jitter and probs is not None and draw(st.booleans()):
                row = draw(probabilities())
            out.append((t, row, valid, fault))
    return out[:n]


configs = st.builds(
    SupervisorConfig,
    # equal work phases and shares: a decoder symmetric enough for exact ties
    mean_loading_s=st.sampled_from([3.5, 3.0]),
    mean_unloading_s=st.sampled_from([2.8, 3.0]),
    redig_share=st.sampled_from([0.2, 0.02]),
    lag_samples=st.sampled_from([0, 1, 2, 3, 7]),
    evidence_weight=st.sampled_from([1.0, 0.6]),
    min_confidence=st.sampled_from([0.5, 0.8, 0.0, 1.0]),
    hold_low_confidence_s=st.sampled_from([1.0, 0.0, 0.1]),
    recovery_samples=st.sampled_from([5, 1, 3]),
    forget_after_s=st.sampled_from([10.0, 0.1, 0.0]),
    class_prior=st.sampled_from([(1 / 3, 1 / 3, 1 / 3), (0.81, 0.115, 0.075)]),
    # minimum durations: none, a chain of two, and ones longer than the lag
    min_travel_s=st.sampled_from([0.02, 0.04, 0.1, 0.3]),
    min_loading_s=st.sampled_from([0.02, 0.04, 0.16, 0.5]),
    min_unloading_s=st.sampled_from([0.02, 0.06, 0.2, 0.4]),
)


def _arrays(stream):
    n = len(stream)
    t = np.array([s[0] for s in stream], dtype=np.float64)
    given_ = np.array([s[1] is not None for s in stream], dtype=np.bool_)
    probs = np.zeros((n, 3))
    for i, s in enumerate(stream):
        if s[1] is not None:
            probs[i] = s[1]
    valid = np.array([s[2] for s in stream], dtype=np.bool_)
    fault = np.array([int(s[3]) for s in stream], dtype=np.int64)
    return t, given_, probs, valid, fault


def _same(a, b) -> bool:
    """Equal decisions; NaN times equal to NaN."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if x[1:] != y[1:]:
            return False
        if not (x.t == y.t or (math.isnan(x.t) and math.isnan(y.t))):
            return False
    return True


@pytest.mark.parametrize(("name", "kernel"), KERNELS, ids=[k[0] for k in KERNELS])
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(config=configs, stream=streams(), cuts=st.lists(st.integers(0, 160), max_size=4))
def test_the_kernel_decides_as_the_specification(name, kernel, config, stream, cuts) -> None:
    spec = PhaseSupervisor(config)
    expected = [spec.step(t, probs, valid, fault) for t, probs, valid, fault in stream]
    state = SupervisorKernel(config, kernel=kernel)
    t, given_, probs, valid, fault = _arrays(stream)
    got = []
    for lo, hi in runs_cut_at(len(stream), cuts):  # the state carries across calls
        got += state.run(t[lo:hi], given_[lo:hi], probs[lo:hi], valid[lo:hi], fault[lo:hi])
    assert _same(got, expected), (got, expected)


@pytest.mark.parametrize(("name", "kernel"), KERNELS, ids=[k[0] for k in KERNELS])
def test_a_long_run_of_a_model_that_follows_a_y_cycle(name, kernel) -> None:
    """10^5 samples (CI's share of the property's count): a cycle of soft outputs with
    noise, faults now and then, a clock step back; every decision equal."""
    rng = np.random.default_rng(7)
    n = 100_000
    phase = (np.arange(n) // 150) % 4  # travel, loading, travel, unloading
    hot = np.array([0, 1, 0, 2])[phase]
    probs = rng.dirichlet([0.7, 0.7, 0.7], size=n) * 0.5
    probs[np.arange(n), hot] += 0.5
    t = np.round(np.arange(n) * 0.02, 6)
    t[60_000:] -= 3.0  # the clock steps back
    valid = rng.random(n) > 0.002
    given_ = rng.random(n) > 0.001
    fault = rng.choice([int(f) for f in FaultCode], size=n)
    config = SupervisorConfig()
    spec = PhaseSupervisor(config)
    expected = [
        spec.step(
            float(t[i]),
            probs[i].tolist() if given_[i] else None,
            bool(valid[i]),
            FaultCode(int(fault[i])),
        )
        for i in range(n)
    ]
    got = SupervisorKernel(config, kernel=kernel).run(t, given_, probs, valid, fault)
    assert _same(got, expected)
    assert {d.phase for d in got} >= {0, 1, 2, 3}  # it did walk the cycle


@pytest.mark.skipif(not default_model().exists(), reason="no shipped model")
@pytest.mark.parametrize(("name", "kernel"), KERNELS, ids=[k[0] for k in KERNELS])
@pytest.mark.parametrize("batch", [1, 7, 256])
def test_a_pipeline_on_the_kernel_decides_as_on_the_supervisor(name, kernel, batch) -> None:
    """The damaged golden log through TickDriver, tick by tick (decide) and in batches
    (decide_batch), with the kernel and with PhaseSupervisor: the same results."""
    expected = golden_results("damaged.log", batch)
    got = golden_results("damaged.log", batch, lambda p: p.use_supervisor_kernel(kernel))
    assert len(got) == len(expected) > 1000
    assert got == expected
    assert {r.decision.phase for r in got} >= {"travel", "loading", "unloading", "unknown"}


@pytest.mark.parametrize(
    ("use", "kernel"),
    [
        ("use_supervisor_kernel", supervise),
        ("use_strategy_kernel", strategy),
        ("use_engine_request_kernel", engine_request),
        ("use_account_kernel", account),
    ],
)
def test_a_kernel_is_chosen_before_the_first_tick(use, kernel) -> None:
    """Its state would start where the object's left off: refused once the pipeline ticked."""
    pipeline = pipeline_for(Settings(), None, "frames")
    pipeline.tick(1.0)
    with pytest.raises(RuntimeError, match="already ticked"):
        getattr(pipeline, use)(kernel)
