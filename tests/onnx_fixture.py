"""A tiny hand-built ONNX phase model (no torch) for the model-file and scorer tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from can_gateway.core.features import FeatureSpec, Normaliser
from can_gateway.model import INPUT_NAME, OUTPUT_NAME, build_sidecar, write_sidecar

WEIGHTS = np.array(
    [[0.5, -1.0, 2.0], [1.0, 0.2, -0.3], [-0.4, 0.8, 0.1], [0.3, 0.3, -1.2], [-0.7, 1.5, 0.4]],
    dtype=np.float32,
)
BIAS = np.array([0.1, -0.2, 0.05], dtype=np.float32)


def reference(windows: np.ndarray) -> np.ndarray:
    """What the graph computes: softmax(mean over time @ W + b)."""
    z = windows.mean(axis=1) @ WEIGHTS + BIAS
    e = np.exp(z - z.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def write_tiny_model(directory: Path, window: int = 25, name: str = "tiny") -> Path:
    x = helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["batch", window, 5])
    y = helper.make_tensor_value_info(OUTPUT_NAME, TensorProto.FLOAT, ["batch", 3])
    nodes = [
        helper.make_node("ReduceMean", [INPUT_NAME], ["m"], axes=[1], keepdims=0),
        helper.make_node("MatMul", ["m", "W"], ["z0"]),
        helper.make_node("Add", ["z0", "b"], ["z"]),
        helper.make_node("Softmax", ["z"], [OUTPUT_NAME], axis=-1),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny",
        [x],
        [y],
        [numpy_helper.from_array(WEIGHTS, "W"), numpy_helper.from_array(BIAS, "b")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path = directory / f"{name}.onnx"
    onnx.save(model, str(path))
    spec = FeatureSpec(normaliser=Normaliser((0.0,) * 5, (1.0,) * 5), window=window)
    sidecar = build_sidecar(
        name=name,
        onnx_path=path,
        architecture="test",
        spec=spec,
        parameters=int(WEIGHTS.size + BIAS.size),
        architecture_detail={},
        training={},
        metrics={},
        dynamic_time_axis=False,
    )
    write_sidecar(path, sidecar)
    return path
