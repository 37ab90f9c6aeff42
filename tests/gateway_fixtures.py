"""Helpers for the gateway tests: a tiny real ONNX model and frames from signal arrays.

The model is a genuine ONNX graph run by onnxruntime (built with the onnx
helper API, no torch): softmax of a linear map of the window mean. Its weights
make a high bucket pressure "loading", a negative one "unloading", anything
else "travel", so the pipeline's phases follow the signals we feed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from can_gateway.codec.dbc import Codec
from can_gateway.core.contracts import Frame
from can_gateway.core.features import FeatureSpec, Normaliser
from can_gateway.core.signals import INPUT_SIGNALS, SAMPLE_PERIOD_S

HYDRAULICS_OFFSET_S = 0.001
DRIVE_OFFSET_S = 0.004

# Segments of (phase label, bucket dp, speed, direction, drive dp, boom dp, seconds)
CYCLE = (
    ("travel", 30.0, 7.0, 1, 60.0, 80.0, 3.0),
    ("loading", 160.0, 1.5, 1, 220.0, 90.0, 2.5),
    ("travel", 50.0, -6.0, 2, 80.0, 70.0, 3.0),
    ("unloading", -60.0, 0.2, 0, 10.0, 120.0, 2.0),
)


def tiny_spec(window: int = 9) -> FeatureSpec:
    return FeatureSpec(Normaliser((0.0,) * 5, (1.0,) * 5), window=window, filter_tau_s=0.05)


def make_tiny_model(directory: Path, window: int = 9, name: str = "tiny") -> Path:
    import onnx
    from onnx import TensorProto, helper

    from can_gateway.model import build_sidecar, write_sidecar

    weights = np.zeros((5, 3), dtype=np.float32)
    # bucket dp -> loading up, unloading down; scaled x3 so confident phases clear the
    # supervisor's entry threshold
    weights[0] = [0.0, 0.15, -0.45]
    bias = np.array([12.0, 0.0, 0.0], dtype=np.float32)
    graph = helper.make_graph(
        [
            helper.make_node("ReduceMean", ["windows"], ["mean"], axes=[1], keepdims=0),
            helper.make_node("MatMul", ["mean", "W"], ["logits0"]),
            helper.make_node("Add", ["logits0", "b"], ["logits"]),
            helper.make_node("Softmax", ["logits"], ["probabilities"], axis=-1),
        ],
        "tiny",
        [helper.make_tensor_value_info("windows", TensorProto.FLOAT, ["batch", window, 5])],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, ["batch", 3])],
        [
            helper.make_tensor("W", TensorProto.FLOAT, weights.shape, weights.flatten().tolist()),
            helper.make_tensor("b", TensorProto.FLOAT, bias.shape, bias.tolist()),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}.onnx"
    onnx.save(model, str(path))
    sidecar = build_sidecar(
        name=name,
        onnx_path=path,
        architecture="linear-test",
        spec=tiny_spec(window),
        parameters=18,
        architecture_detail={},
        training={"data": "none: hand-set weights for tests"},
        metrics={},
        dynamic_time_axis=False,
    )
    write_sidecar(path, sidecar)
    return path


def make_tiny_model_with_envelope(directory: Path) -> Path:
    """The tiny model with an input envelope in its sidecar, fitted on 8 simulated cycles
    (the out-of-distribution guard then runs)."""
    import json

    from can_gateway.core.ood import fit_envelope

    path = make_tiny_model(directory)
    train, _ = cycle_signals(cycles=8, seed=11)
    sidecar_path = path.with_name(path.name + ".json")
    sidecar = json.loads(sidecar_path.read_text())
    sidecar["input_envelope"] = fit_envelope(train, source="cycle_signals(8, seed 11)")
    sidecar_path.write_text(json.dumps(sidecar))
    return path


def cycle_signals(cycles: int = 2, seed: int = 0) -> tuple[np.ndarray, list[str]]:
    """(N, 5) physical signals (INPUT_SIGNALS order) and the phase label of each sample."""
    rng = np.random.default_rng(seed)
    rows, labels = [], []
    for _ in range(cycles):
        for label, bucket, speed, direction, drive, boom, secs in CYCLE:
            n = int(secs / SAMPLE_PERIOD_S)
            seg = np.tile([bucket, speed, direction, drive, boom], (n, 1)).astype(np.float64)
            seg[:, [0, 3, 4]] += rng.normal(0, 3.0, (n, 3))
            seg[:, 1] += rng.normal(0, 0.1, n)
            rows.append(seg)
            labels += [label] * n
    assert INPUT_SIGNALS == (
        "BucketCylPressureDiff",
        "VehicleSpeed",
        "DirectionSelector",
        "DriveCircuitPressureDiff",
        "BoomCylPressureDiff",
    )
    return np.concatenate(rows), labels


def frames_from_signals(
    codec: Codec,
    signals: np.ndarray,
    t0: float = 1000.0,
    *,
    skip: set[tuple[int, str]] | None = None,
    source_addresses: tuple[int, int] = (0x21, 0x03),
) -> list[Frame]:
    """Both machine messages per sample k, stamped t0 + k * 20 ms + a small offset, counters running."""
    frames = []
    hyd_id = codec.frame_id("WL_Hydraulics", source_addresses[0])
    drv_id = codec.frame_id("WL_Drive", source_addresses[1])
    for k, row in enumerate(signals):
        bucket, speed, direction, drive, boom = (float(v) for v in row)
        t = t0 + k * SAMPLE_PERIOD_S
        counter = k % 16
        if not skip or (k, "WL_Hydraulics") not in skip:
            data = codec.encode(
                "WL_Hydraulics",
                {"BucketCylPressureDiff": round(bucket, 1), "BoomCylPressureDiff": round(boom, 1)},
                counter,
            )
            frames.append(
                Frame(round(t + HYDRAULICS_OFFSET_S, 6), hyd_id, data, True, False, False)
            )
        if not skip or (k, "WL_Drive") not in skip:
            values = {
                "VehicleSpeed": round(speed, 2),
                "DriveCircuitPressureDiff": round(drive, 1),
                "DirectionSelector": int(direction),
            }
            data = codec.encode("WL_Drive", values, counter)
            frames.append(Frame(round(t + DRIVE_OFFSET_S, 6), drv_id, data, True, False, False))
    return frames


def claim(pipeline, t0: float = 0.0) -> float:
    """Tick a pipeline with its J1939 node (no frames) until the claim stands: Address
    Claimed at the first tick, commands may go out 250 ms later. Returns the next tick time."""
    t = t0
    while True:
        pipeline.tick(t)
        t = round(t + SAMPLE_PERIOD_S, 6)
        if pipeline.node is None or pipeline.node.may_send_commands:
            return t


# The two models as module-scoped fixtures; a test module takes one with
# `model_path = gateway_fixtures.model_path` (pytest finds a fixture by the module's
# name for it; an import by name would read as unused to the linter).
@pytest.fixture(scope="module")
def model_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny model (make_tiny_model's defaults, no input envelope)."""
    return make_tiny_model(tmp_path_factory.mktemp("model"))


@pytest.fixture(scope="module")
def model_with_envelope(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_tiny_model_with_envelope(tmp_path_factory.mktemp("envelope"))
