"""Checkpoints, and export to ONNX (legacy exporter) + TorchScript + the sidecar JSON.

The exported graphs include the softmax, so they output class probabilities;
input `windows` [batch, window, 5] float32 with a dynamic batch axis (and a
dynamic time axis for the CRDNNs, whose conv + LSTM accept any length >= the
kernel; the DNN's flatten fixes its window).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from can_gateway.core.features import FeatureSpec
from can_gateway.model import INPUT_NAME, OUTPUT_NAME, build_sidecar, write_sidecar
from can_gateway.train.models import (
    COMPACT_LSTM_UNITS,
    PAPER_LSTM_UNITS,
    PAPER_PARAMS_2LSTM,
    ModelConfig,
    WithSoftmax,
    build_model,
    count_parameters,
)

CHECKPOINT_FORMAT = "can-gateway-checkpoint/1"
ONNX_OPSET = 17


def save_checkpoint(
    path: Path,
    model: nn.Module,
    model_cfg: ModelConfig,
    spec: FeatureSpec,
    training: dict[str, Any],
    metrics: dict[str, Any],
    input_envelope: dict[str, Any] | None = None,
) -> Path:
    """`input_envelope`: SplitData.input_envelope (dataset.training_envelope); export copies it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "format": CHECKPOINT_FORMAT,
            "model_config": model_cfg.to_dict(),
            "state_dict": model.state_dict(),
            "feature_spec": spec.to_dict(),
            "training": training,
            "metrics": metrics,
            "input_envelope": input_envelope,
        },
        path,
    )
    return path


def load_checkpoint(path: Path) -> tuple[nn.Module, ModelConfig, FeatureSpec, dict[str, Any]]:
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a can-gateway checkpoint")
    cfg = ModelConfig.from_dict(ckpt["model_config"])
    model = build_model(cfg)
    model.load_state_dict(ckpt["state_dict"])
    model.eval()
    return model, cfg, FeatureSpec.from_dict(ckpt["feature_spec"]), ckpt


def architecture_detail(cfg: ModelConfig) -> dict[str, Any]:
    detail: dict[str, Any] = {"config": cfg.to_dict()}
    if cfg.arch == "dnn":
        detail["layers"] = (
            f"flatten({cfg.window}x5) -> dense({cfg.dnn_units}) -> dense({cfg.dnn_units}) -> softmax(3)"
        )
        detail["deviation_from_paper"] = "none"
        return detail
    rec = {"crdnn_1lstm": "LSTM", "crdnn_2lstm": "LSTM x2", "crdnn_2bilstm": "BiLSTM x2"}[cfg.arch]
    detail["layers"] = (
        f"conv1d({cfg.conv_filters}, k{cfg.conv_kernel}, valid) -> dense({cfg.dense_units}) x2 per step"
        f" -> {rec}({cfg.lstm_units}) -> dense({cfg.dense_units}) x2 -> softmax(3)"
    )
    literal = count_parameters(
        build_model(ModelConfig(**{**cfg.to_dict(), "lstm_units": PAPER_LSTM_UNITS}))
    )
    if cfg.lstm_units == PAPER_LSTM_UNITS:
        detail["deviation_from_paper"] = "none (literal layer sizes)"
    else:
        detail["deviation_from_paper"] = (
            f"recurrent layers narrowed from {PAPER_LSTM_UNITS} to {cfg.lstm_units} units to stay within the paper's "
            f"{PAPER_PARAMS_2LSTM} parameters for the 2-LSTM CRDNN (literal reading: {literal} in PyTorch, "
            "which keeps two LSTM bias vectors); all other layers as the paper"
        )
    detail["parameters_literal_reading"] = literal
    detail["compact_lstm_units"] = COMPACT_LSTM_UNITS
    return detail


def export_onnx(model: nn.Module, cfg: ModelConfig, path: Path) -> Path:
    wrapped = WithSoftmax(model).eval()
    dummy = torch.zeros(2, cfg.window, 5)
    axes = {0: "batch", 1: "window"} if cfg.arch != "dnn" else {0: "batch"}
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the LSTM batch-size warning of the legacy exporter
        torch.onnx.export(
            wrapped,
            (dummy,),
            str(path),
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_axes={INPUT_NAME: axes, OUTPUT_NAME: {0: "batch"}},
            opset_version=ONNX_OPSET,
            do_constant_folding=True,
            dynamo=False,
        )
    flush_denormal_weights(path)
    return path


def flush_denormal_weights(path: Path) -> int:
    """Set float32 weights below the smallest normal number to 0; returns how many.

    Weight decay leaves dead weights around 1e-40. They change no output (the
    products are far below float32 resolution), but denormal arithmetic is
    slow on x86: a trained CRDNN ran 3x slower in ONNX Runtime than the same
    graph without them. Measured on the first shipped model: outputs
    bit-identical, 42 -> 14 us per window in batches.
    """
    import numpy as np
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(path))
    tiny = np.finfo(np.float32).tiny
    flushed = 0
    for init in model.graph.initializer:
        w = numpy_helper.to_array(init)
        if w.dtype != np.float32:
            continue
        small = (np.abs(w) < tiny) & (w != 0)
        n = int(np.count_nonzero(small))
        if n:
            init.CopyFrom(
                numpy_helper.from_array(
                    np.where(small, np.float32(0), w).astype(np.float32), init.name
                )
            )
            flushed += n
    if flushed:
        onnx.save(model, str(path))
    return flushed


def export_torchscript(model: nn.Module, cfg: ModelConfig, path: Path) -> Path:
    wrapped = WithSoftmax(model).eval()
    with warnings.catch_warnings():
        warnings.simplefilter(
            "ignore", DeprecationWarning
        )  # TorchScript is deprecated upstream, still asked for
        scripted = torch.jit.script(wrapped)
    path.parent.mkdir(parents=True, exist_ok=True)
    scripted.save(str(path))
    return path


def export_bundle(
    checkpoint: Path,
    out: Path,
    name: str | None = None,
    sidecar_extra: Mapping[str, Any] | None = None,
) -> dict[str, Path]:
    """checkpoint -> OUT.onnx, OUT.pt and OUT.onnx.json (OUT may be a directory, then NAME is used).

    `sidecar_extra`: keys added to the sidecar beside the standard ones (adapt's
    input envelope of the machine's data, for one); a standard key is not replaced.
    """
    model, cfg, spec, ckpt = load_checkpoint(checkpoint)
    if out.is_dir() or str(out).endswith("/"):
        out = out / (name or checkpoint.stem)
    base = out.with_suffix("") if out.suffix in (".onnx", ".pt") else out
    onnx_path = base.with_name(base.name + ".onnx")
    pt_path = base.with_name(base.name + ".pt")
    export_onnx(model, cfg, onnx_path)
    export_torchscript(model, cfg, pt_path)
    sidecar = build_sidecar(
        name=base.name,
        onnx_path=onnx_path,
        architecture=cfg.arch,
        spec=spec,
        parameters=count_parameters(model),
        architecture_detail=architecture_detail(cfg),
        training=ckpt.get("training", {}),
        metrics=ckpt.get("metrics", {}),
        dynamic_time_axis=cfg.arch != "dnn",
        input_envelope=ckpt.get("input_envelope"),
    )
    sidecar["torchscript_file"] = pt_path.name
    for key, value in (sidecar_extra or {}).items():
        if key in sidecar:
            raise ValueError(f"sidecar key {key!r} is the exporter's own")
        sidecar[key] = value
    sidecar_path = write_sidecar(onnx_path, sidecar)
    return {"onnx": onnx_path, "torchscript": pt_path, "sidecar": sidecar_path}
