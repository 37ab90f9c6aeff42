"""OnnxScorer: probabilities that match the graph's maths, B=1 and batched alike, clear shape errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from onnx_fixture import reference, write_tiny_model

from can_gateway.adapters.scorer import (
    OnnxScorer,
    ScorerError,
    latency_per_window_s,
    predict_batched,
)
from can_gateway.model import load_model_bundle
from can_gateway.paths import models_dir


@pytest.fixture
def scorer(tmp_path: Path) -> OnnxScorer:
    return OnnxScorer(write_tiny_model(tmp_path))


def test_batch_probabilities_match_reference(scorer: OnnxScorer) -> None:
    x = np.random.default_rng(1).normal(size=(64, 25, 5)).astype(np.float32)
    p = scorer.predict(x)
    assert p.shape == (64, 3)
    np.testing.assert_allclose(p, reference(x), atol=1e-6)
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-6)


def test_single_window_reuses_buffer_and_equals_batch(scorer: OnnxScorer) -> None:
    x = np.random.default_rng(2).normal(size=(5, 25, 5)).astype(np.float32)
    batch = scorer.predict(x)
    singles = np.concatenate([scorer.predict(w) for w in x])
    np.testing.assert_allclose(singles, batch, atol=1e-6)
    # the caller's window is not aliased: changing it later does not change a past result
    w = x[0].copy()
    first = scorer.predict(w).copy()
    w[:] = 0
    np.testing.assert_allclose(first, batch[:1], atol=1e-6)


def test_non_contiguous_and_float64_inputs_are_accepted(scorer: OnnxScorer) -> None:
    x = np.random.default_rng(3).normal(size=(8, 25, 10))
    view = x[:, :, ::2]  # float64, not contiguous
    np.testing.assert_allclose(scorer.predict(view), reference(view.astype(np.float32)), atol=1e-6)
    np.testing.assert_allclose(
        predict_batched(scorer, view.astype(np.float32), batch=3), reference(view), atol=1e-5
    )


def test_wrong_shapes_are_refused(scorer: OnnxScorer) -> None:
    with pytest.raises(ValueError, match="windows must be"):
        scorer.predict(np.zeros((2, 24, 5), dtype=np.float32))
    with pytest.raises(ValueError, match="windows must be"):
        scorer.predict(np.zeros((2, 25, 4), dtype=np.float32))


def test_unreadable_model_is_a_scorer_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx graph")
    with pytest.raises(ScorerError, match="cannot open"):
        OnnxScorer(bad)


def test_latency_is_measured(scorer: OnnxScorer) -> None:
    median = latency_per_window_s(scorer, np.zeros((25, 5), dtype=np.float32), calls=50)
    print(f"tiny graph: median {median * 1e6:.1f} us per window")
    assert 0 < median < 0.1


@pytest.mark.parametrize("name", ["crdnn_2lstm_w25", "crdnn_2bilstm_w25", "dnn_w25"])
def test_shipped_models_load_and_output_probabilities(name: str) -> None:
    path = models_dir() / f"{name}.onnx"
    if not path.exists():
        pytest.skip(f"{name} is not shipped yet")
    bundle = load_model_bundle(path)
    scorer = OnnxScorer(bundle.onnx_path)
    x = np.random.default_rng(4).normal(size=(16, bundle.window, 5)).astype(np.float32)
    p = scorer.predict(x)
    assert p.shape == (16, 3)
    assert np.all(p >= 0)
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(scorer.predict(x[3]), p[3:4], atol=1e-5)
