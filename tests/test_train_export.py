"""Models and export: parameter counts, torch vs onnxruntime parity, TorchScript, sidecar."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from can_gateway.adapters.scorer import OnnxScorer, TorchScriptScorer  # noqa: E402
from can_gateway.core.features import FeatureSpec, Normaliser  # noqa: E402
from can_gateway.model import load_model_bundle  # noqa: E402
from can_gateway.train.export import export_bundle, save_checkpoint  # noqa: E402
from can_gateway.train.models import (  # noqa: E402
    PAPER_PARAMS_2LSTM,
    ModelConfig,
    WithSoftmax,
    build_model,
    count_parameters,
)

pytestmark = pytest.mark.torch


def _lstm(n_in: int, h: int) -> int:
    return 4 * (n_in * h + h * h + 2 * h)  # PyTorch: W_ih, W_hh, b_ih, b_hh per gate


def _dense(n_in: int, n_out: int) -> int:
    return n_in * n_out + n_out


def _crdnn(h: int, layers: int, bi: bool) -> int:
    conv = 5 * 5 * 10 + 10
    pre = _dense(10, 32) + _dense(32, 32)
    d = 2 if bi else 1
    rec = d * _lstm(32, h) + (layers - 1) * d * _lstm(d * h, h)
    post = _dense(d * h, 32) + _dense(32, 32) + _dense(32, 3)
    return conv + pre + rec + post


def test_parameter_counts() -> None:
    count = {
        a: count_parameters(build_model(ModelConfig(arch=a, window=25)))
        for a in ("crdnn_1lstm", "crdnn_2lstm", "crdnn_2bilstm", "dnn")
    }
    assert count["crdnn_2lstm"] == _crdnn(26, 2, False) <= PAPER_PARAMS_2LSTM
    assert count["crdnn_1lstm"] == _crdnn(26, 1, False)
    assert count["crdnn_2bilstm"] == _crdnn(26, 2, True)
    assert count["dnn"] == _dense(125, 128) + _dense(128, 128) + _dense(128, 3) > 30_000
    literal = count_parameters(build_model(ModelConfig(arch="crdnn_2lstm", lstm_units=32)))
    assert literal == _crdnn(32, 2, False) == 20_775  # "about 20,800"


def _spec(window: int) -> FeatureSpec:
    return FeatureSpec(normaliser=Normaliser((1.0,) * 5, (2.0,) * 5), window=window)


@pytest.mark.parametrize(
    ("arch", "window"),
    [("crdnn_2lstm", 25), ("crdnn_2bilstm", 15), ("crdnn_1lstm", 9), ("dnn", 25)],
)
def test_onnx_and_torchscript_match_torch(arch: str, window: int, tmp_path: Path) -> None:
    torch.manual_seed(0)
    cfg = ModelConfig(arch=arch, window=window)
    model = build_model(cfg).eval()
    ckpt = save_checkpoint(
        tmp_path / "m.ckpt",
        model,
        cfg,
        _spec(window),
        {"note": "test"},
        {"test": {"accuracy": 0.5}},
    )
    paths = export_bundle(ckpt, tmp_path / "m")
    x = np.random.default_rng(0).normal(size=(1000, window, 5)).astype(np.float32)
    with torch.no_grad():
        ref = WithSoftmax(model)(torch.from_numpy(x)).numpy()
    onnx_out = OnnxScorer(paths["onnx"]).predict(x)
    assert onnx_out.shape == (1000, 3)
    assert np.abs(onnx_out - ref).max() <= 1e-5
    np.testing.assert_allclose(onnx_out.sum(axis=1), 1.0, atol=1e-5)
    assert np.abs(TorchScriptScorer(paths["torchscript"]).predict(x) - ref).max() <= 1e-5
    # B=1 through the hot path agrees with the batch
    assert np.abs(OnnxScorer(paths["onnx"]).predict(x[7]) - ref[7:8]).max() <= 1e-5
    bundle = load_model_bundle(paths["onnx"])
    assert bundle.spec == _spec(window)
    assert bundle.sidecar["parameters"] == count_parameters(model)
    assert bundle.sidecar["architecture"] == arch
    assert bundle.sidecar["metrics"] == {"test": {"accuracy": 0.5}}
    assert json.loads(paths["sidecar"].read_text())["torchscript_file"] == "m.pt"


def test_crdnn_onnx_accepts_other_batch_sizes_and_window_lengths(tmp_path: Path) -> None:
    cfg = ModelConfig(arch="crdnn_2lstm", window=25)
    model = build_model(cfg).eval()
    paths = export_bundle(
        save_checkpoint(tmp_path / "m.ckpt", model, cfg, _spec(25), {}, {}), tmp_path / "m"
    )
    scorer = OnnxScorer(paths["onnx"])
    assert scorer.window is None  # time axis is dynamic
    for b, w in ((1, 25), (3, 25), (2, 9)):
        x = np.random.default_rng(b).normal(size=(b, w, 5)).astype(np.float32)
        with torch.no_grad():
            ref = WithSoftmax(model)(torch.from_numpy(x)).numpy()
        assert np.abs(scorer.predict(x) - ref).max() <= 1e-5


def test_export_writes_the_training_envelope_into_the_sidecar(tmp_path: Path) -> None:
    from can_gateway.core.ood import fit_envelope
    from can_gateway.sim import simulate

    cfg = ModelConfig(arch="dnn", window=25)
    model = build_model(cfg).eval()
    train = simulate(3, 17)
    envelope = fit_envelope(train.signals, t=train.t, source="test pool")
    ckpt = save_checkpoint(
        tmp_path / "m.ckpt", model, cfg, _spec(25), {}, {}, input_envelope=envelope
    )
    paths = export_bundle(ckpt, tmp_path / "m")
    assert json.loads(paths["sidecar"].read_text())["input_envelope"] == envelope
    bundle = load_model_bundle(paths["onnx"])
    assert bundle.envelope is not None
    assert bundle.envelope.level_limits == envelope["levels"]["limit"]
