"""Model files: the sidecar schema, and loading a model only when its sidecar checks out.

A shipped model is `NAME.onnx` with `NAME.onnx.json` beside it (DESIGN.md
"Model files"). The sidecar says what the graph expects (signal order and
units, filter constant, normalisation statistics, window, look-ahead and the
delay it costs), what it outputs (class names, probabilities), and where it
came from (parameters, training data, test metrics). `load_model_bundle`
refuses, with one line, a model whose file is missing, whose sha256 differs
from the sidecar's, or whose inputs or classes differ from
`can_gateway.core.signals`: a model trained on other signals must never run.
The optional `input_envelope` key (can_gateway.core.ood) bounds the inputs the
model was trained on; a sidecar without it (older models) runs with the
out-of-distribution guard off, a malformed one is refused.

A streaming model (`crdnn_stream`, can_gateway/train/stream_fit.py) has a
`stream` section: the step form's file (`step_file`, one sample + state per
call) and its sha256, the state tensors and the warm-up. Its NAME.onnx is the
sequence form. Both files must match the sidecar, or neither runs.

No torch and no onnxruntime here: the scorer adapter opens the graph.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from can_gateway.core.features import ALLOWED_WINDOWS, FeatureSpec
from can_gateway.core.ood import SIDECAR_KEY as ENVELOPE_KEY
from can_gateway.core.ood import InputEnvelope
from can_gateway.core.signals import CLASS_NAMES, INPUT_SIGNALS, INPUT_UNITS, SAMPLE_PERIOD_S

SIDECAR_FORMAT = "can-gateway-model/1"
INPUT_NAME = "windows"
OUTPUT_NAME = "probabilities"
# The streaming model's graph inputs and outputs (both forms): the sample(s), then the state.
STREAM_INPUTS = ("x", "conv_state", "h", "c")
STREAM_OUTPUTS = ("p", "conv_state_out", "h_out", "c_out")
DIRECTION_ENCODING = (
    "DirectionSelector mapped to forward +1, neutral 0, reverse -1 before filtering"
)


class ModelError(Exception):
    """A model that must not be used; the message is one line for the user."""


@dataclass(frozen=True)
class ModelBundle:
    onnx_path: Path
    sidecar_path: Path
    spec: FeatureSpec
    sidecar: dict[str, Any]
    envelope: InputEnvelope | None = None  # None: the sidecar has no input_envelope
    step_path: Path | None = None  # a streaming model's one-sample graph; None: windowed

    @property
    def is_stream(self) -> bool:
        """A streaming model: state carried from sample to sample, no window recomputed."""
        return self.step_path is not None

    @property
    def name(self) -> str:
        return str(self.sidecar.get("name", self.onnx_path.stem))

    @property
    def architecture(self) -> str:
        return str(self.sidecar.get("architecture", "unknown"))

    @property
    def window(self) -> int:
        return self.spec.window

    @property
    def torchscript_path(self) -> Path:
        """The TorchScript export beside the ONNX file, as `export` named it in the sidecar."""
        name = self.sidecar.get("torchscript_file")
        if not isinstance(name, str) or not Path(name).name:
            return self.onnx_path.with_suffix(".pt")  # a sidecar written before the key
        return self.onnx_path.with_name(Path(name).name)  # never a path out of the directory


def sidecar_path_for(onnx_path: Path) -> Path:
    return onnx_path.with_name(onnx_path.name + ".json")


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def build_sidecar(
    *,
    name: str,
    onnx_path: Path,
    architecture: str,
    spec: FeatureSpec,
    parameters: int,
    architecture_detail: dict[str, Any],
    training: dict[str, Any],
    metrics: dict[str, Any],
    dynamic_time_axis: bool,
    input_envelope: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The sidecar dict for a freshly exported graph (the sha256 is taken from the file).

    `input_envelope`: `can_gateway.core.ood.fit_envelope` of the training signals.
    """
    sidecar: dict[str, Any] = {
        "format": SIDECAR_FORMAT,
        "name": name,
        "onnx_file": onnx_path.name,
        "onnx_sha256": sha256_of(onnx_path),
        "architecture": architecture,
        "parameters": parameters,
        "architecture_detail": architecture_detail,
        "inputs": {
            "name": INPUT_NAME,
            "shape": ["batch", "window" if dynamic_time_axis else spec.window, len(spec.signals)],
            "dtype": "float32",
            "signals": list(spec.signals),
            "units": {s: INPUT_UNITS[s] for s in spec.signals},
            "direction_encoding": DIRECTION_ENCODING,
            "sample_period_s": spec.sample_period_s,
        },
        "features": spec.to_dict(),
        "outputs": {
            "name": OUTPUT_NAME,
            "kind": "softmax probabilities",
            "classes": list(CLASS_NAMES),
        },
        "decision": {
            "labelled_sample": "last sample of the window"
            if spec.lookahead == 0
            else f"{spec.lookahead} samples before the last",
            "lookahead_samples": spec.lookahead,
            "delay_s": spec.delay_s,
        },
        "training": training,
        "metrics": metrics,
    }
    if input_envelope:
        sidecar[ENVELOPE_KEY] = input_envelope
    return sidecar


def write_sidecar(onnx_path: Path, sidecar: dict[str, Any]) -> Path:
    path = sidecar_path_for(onnx_path)
    path.write_text(json.dumps(sidecar, indent=2, sort_keys=False) + "\n")
    return path


def resolve_model_path(path: str | Path) -> Path:
    """Accept NAME.onnx, NAME.onnx.json or NAME (a bare name is looked up in the models directory)."""
    p = Path(path)
    if p.name.endswith(".onnx.json"):
        return p.with_name(p.name[: -len(".json")])
    if p.suffix == ".onnx":
        return p
    if p.parent == Path(".") and not p.exists():
        from can_gateway.paths import models_dir

        return models_dir() / f"{p.name}.onnx"
    return p.with_name(p.name + ".onnx")


def load_model_bundle(path: str | Path) -> ModelBundle:
    """Check the model and its sidecar; raise ModelError (one line) if it must not be used."""
    onnx_path = resolve_model_path(path)
    sidecar_path = sidecar_path_for(onnx_path)
    if not onnx_path.is_file():
        raise ModelError(f"model file {onnx_path} is missing")
    if not sidecar_path.is_file():
        raise ModelError(
            f"model sidecar {sidecar_path} is missing (every model needs its .onnx.json)"
        )
    try:
        sidecar = json.loads(sidecar_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"model sidecar {sidecar_path} is not valid JSON: {exc}") from None
    if not isinstance(sidecar, dict):
        raise ModelError(f"model sidecar {sidecar_path} is not a JSON object")
    if sidecar.get("format") != SIDECAR_FORMAT:
        raise ModelError(
            f"model sidecar {sidecar_path} has format {sidecar.get('format')!r}, expected {SIDECAR_FORMAT!r}"
        )
    expected_sha = sidecar.get("onnx_sha256")
    actual_sha = sha256_of(onnx_path)
    if expected_sha != actual_sha:
        raise ModelError(
            f"model {onnx_path.name} does not match its sidecar: sha256 {actual_sha[:12]}... != {str(expected_sha)[:12]}..."
        )
    inputs = sidecar.get("inputs")
    if not isinstance(inputs, dict):
        raise ModelError(f"model sidecar {sidecar_path} has no 'inputs' section")
    signals = inputs.get("signals")
    if signals != list(INPUT_SIGNALS):
        raise ModelError(
            f"model {onnx_path.name} reads signals {signals}, the gateway provides {list(INPUT_SIGNALS)}"
        )
    units = inputs.get("units")
    if units != dict(INPUT_UNITS):
        diff = sorted(
            k
            for k in INPUT_SIGNALS
            if not isinstance(units, dict) or units.get(k) != INPUT_UNITS[k]
        )
        raise ModelError(
            f"model {onnx_path.name} expects other units for {', '.join(diff) or 'its inputs'}"
        )
    # a JSON number (not a bool, not a string), within 1 ns of the gateway's; NaN is not
    period = inputs.get("sample_period_s")
    if (
        isinstance(period, bool)
        or not isinstance(period, int | float)
        or not abs(period - SAMPLE_PERIOD_S) <= 1e-9
    ):
        raise ModelError(f"model {onnx_path.name} was trained at another sample rate")
    outputs = sidecar.get("outputs")
    classes = outputs.get("classes") if isinstance(outputs, dict) else None
    if classes != list(CLASS_NAMES):
        raise ModelError(
            f"model {onnx_path.name} predicts classes {classes}, expected {list(CLASS_NAMES)}"
        )
    try:
        spec = FeatureSpec.from_dict(sidecar["features"])
    except (KeyError, TypeError, ValueError, OverflowError) as exc:  # int(inf): OverflowError
        raise ModelError(
            f"model sidecar {sidecar_path} has invalid feature settings: {exc}"
        ) from None
    if list(spec.signals) != list(INPUT_SIGNALS):
        raise ModelError(
            f"model {onnx_path.name} feature signals {list(spec.signals)} differ from its inputs"
        )
    if spec.window not in ALLOWED_WINDOWS:
        raise ModelError(
            f"model {onnx_path.name} has window {spec.window}, allowed: {ALLOWED_WINDOWS}"
        )
    stats = (*spec.normaliser.mean, *spec.normaliser.std)
    if not all(math.isfinite(v) for v in stats) or not all(s > 0 for s in spec.normaliser.std):
        raise ModelError(
            f"model {onnx_path.name} has non-finite or non-positive normalisation statistics"
        )
    envelope = None
    if sidecar.get(ENVELOPE_KEY) is not None:
        try:
            envelope = InputEnvelope.from_dict(sidecar[ENVELOPE_KEY])
        except ValueError as exc:
            raise ModelError(f"model sidecar {sidecar_path}: {exc}") from None
    return ModelBundle(
        onnx_path=onnx_path,
        sidecar_path=sidecar_path,
        spec=spec,
        sidecar=sidecar,
        envelope=envelope,
        step_path=_stream_step_path(onnx_path, sidecar),
    )


def _stream_step_path(onnx_path: Path, sidecar: dict[str, Any]) -> Path | None:
    """The step form of a streaming model, checked against the sidecar; None for a windowed model."""
    stream = sidecar.get("stream")
    if stream is None:
        return None
    name = stream.get("step_file") if isinstance(stream, dict) else None
    if not isinstance(name, str) or not Path(name).name:
        raise ModelError(f"model sidecar of {onnx_path.name}: 'stream' names no step_file")
    step = onnx_path.with_name(Path(name).name)  # never a path out of the directory
    if not step.is_file():
        raise ModelError(f"model file {step} (the step form of {onnx_path.name}) is missing")
    actual = sha256_of(step)
    expected = stream.get("step_sha256")
    if actual != expected:
        raise ModelError(
            f"model {step.name} does not match its sidecar: sha256 {actual[:12]}... != {str(expected)[:12]}..."
        )
    return step
