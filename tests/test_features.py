"""Shared features: the batch path (training) and the streaming path (gateway) give the same numbers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_gateway.core.features import (
    FeatureSpec,
    Normaliser,
    StreamingFeatures,
    filtered_inputs,
    lowpass,
    lowpass_alpha,
    make_windows,
    physical_to_inputs,
    prepare,
    window_labels,
)
from can_gateway.core.signals import Direction


def _signals(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 5)) * np.array([50.0, 5.0, 0.0, 80.0, 40.0]) + np.array(
        [60, 2, 0, 100, 70]
    )
    x[:, 2] = rng.choice([Direction.NEUTRAL, Direction.FORWARD, Direction.REVERSE], size=n)
    return x


def _spec(window: int = 9, lookahead: int = 0) -> FeatureSpec:
    return FeatureSpec(
        normaliser=Normaliser((60.0, 2.0, 0.0, 100.0, 70.0), (50.0, 5.0, 1.0, 80.0, 40.0)),
        window=window,
        filter_tau_s=0.1,
        lookahead=lookahead,
    )


def test_direction_is_mapped_to_plus_minus_one_and_unavailable_to_nan() -> None:
    x = np.zeros((4, 5))
    x[:, 2] = [Direction.NEUTRAL, Direction.FORWARD, Direction.REVERSE, Direction.NOT_AVAILABLE]
    d = physical_to_inputs(x)[:, 2]
    assert d[:3].tolist() == [0.0, 1.0, -1.0]
    assert np.isnan(d[3])


def test_lowpass_step_response_is_first_order_and_causal() -> None:
    alpha = lowpass_alpha(0.1, 0.02)
    x = np.zeros((200, 1))
    x[100:] = 1.0
    y = lowpass(x, alpha)[:, 0]
    assert np.all(y[:100] == 0.0)  # nothing before the step: causal
    k = np.arange(1, 100)
    np.testing.assert_allclose(y[100 + k - 1], 1 - (1 - alpha) ** k, rtol=1e-12)
    # after one time constant (5 samples) a first-order filter has reached about 1 - 1/e
    assert 0.55 < y[104] < 0.70


def test_lowpass_starts_at_the_first_sample() -> None:
    y = lowpass(np.full((10, 2), 7.0), 0.3)
    np.testing.assert_allclose(y, 7.0)


@pytest.mark.parametrize("window", [9, 15, 25])
def test_batch_equals_streaming(window: int) -> None:
    spec = _spec(window)
    x = _signals(300, seed=window)
    batch = prepare(x, spec)
    stream = StreamingFeatures(spec)
    outs = []
    for row in x:
        o = stream.push(row)
        outs.append(None if o is None else o.copy())  # push returns a view of its ring buffer
    assert all(o is None for o in outs[: window - 1])
    got = np.stack([o for o in outs[window - 1 :] if o is not None])
    assert got.shape == batch.shape == (300 - window + 1, window, 5)
    np.testing.assert_allclose(got, batch, rtol=1e-6, atol=1e-5)  # streaming keeps float32


@settings(max_examples=25, deadline=None)
@given(n=st.integers(min_value=9, max_value=60), seed=st.integers(0, 1000))
def test_batch_equals_streaming_property(n: int, seed: int) -> None:
    spec = _spec(9)
    x = _signals(n, seed)
    stream = StreamingFeatures(spec)
    last = None
    for row in x:
        last = stream.push(row)
    assert last is not None
    np.testing.assert_allclose(last, prepare(x, spec)[-1], rtol=1e-6, atol=1e-5)


def test_streaming_reset_refills_the_window() -> None:
    spec = _spec(9)
    x = _signals(40)
    stream = StreamingFeatures(spec)
    for row in x[:20]:
        stream.push(row)
    stream.reset()
    outs = [stream.push(row) for row in x[20:]]
    assert all(o is None for o in outs[:8])
    np.testing.assert_allclose(outs[-1], prepare(x[20:], spec)[-1], rtol=1e-6, atol=1e-5)


def test_windows_and_labels_line_up() -> None:
    feats = np.arange(20, dtype=float).reshape(10, 2)
    w = make_windows(feats, 4)
    assert w.shape == (7, 4, 2)
    np.testing.assert_array_equal(w[2, :, 0], [4, 6, 8, 10])  # window k ends at sample k + 3
    labels = np.arange(10)
    np.testing.assert_array_equal(window_labels(labels, 4), np.arange(3, 10))
    np.testing.assert_array_equal(window_labels(labels, 4, lookahead=2), np.arange(1, 8))
    assert make_windows(feats[:3], 4).shape == (0, 4, 2)


def test_normaliser_uses_given_data_only_and_survives_constants() -> None:
    data = np.column_stack([np.arange(10.0), np.full(10, 3.0)])
    n = Normaliser.fit(data)
    assert n.mean == (4.5, 3.0)
    assert n.std[1] == 1.0  # constant column: no division by zero
    np.testing.assert_allclose(n.apply(data).mean(axis=0), 0.0, atol=1e-12)


def test_spec_round_trips_and_states_the_delay() -> None:
    spec = _spec(25, lookahead=5)
    assert spec.delay_s == pytest.approx(0.1)
    again = FeatureSpec.from_dict(spec.to_dict())
    assert again == spec
    with pytest.raises(ValueError):
        _spec(9, lookahead=9)


def test_lowpass_filters_each_column_independently() -> None:
    x = _signals(100)
    both = lowpass(x[:, [0, 3]], 0.2)
    np.testing.assert_allclose(both[:, 0], lowpass(x[:, [0]], 0.2)[:, 0])
    np.testing.assert_allclose(both[:, 1], lowpass(x[:, [3]], 0.2)[:, 0])
    np.testing.assert_allclose(
        filtered_inputs(x, 0.1)[:, 0], lowpass(x[:, [0]], lowpass_alpha(0.1))[:, 0]
    )
