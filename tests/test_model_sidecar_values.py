"""A sidecar whose sample period or outputs section has the wrong JSON type is refused with
one ModelError line, not a traceback (found by a structure-aware fuzz of the sidecar)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from onnx_fixture import write_tiny_model

from can_gateway.model import ModelError, load_model_bundle, sidecar_path_for


@pytest.fixture
def model_path(tmp_path: Path) -> Path:
    return write_tiny_model(tmp_path)


def _with(path: Path, section: str, key: str | None, value: Any) -> None:
    sc = sidecar_path_for(path)
    d = json.loads(sc.read_text())
    if key is None:
        d[section] = value
    else:
        d[section][key] = value
    sc.write_text(json.dumps(d))


@pytest.mark.parametrize(
    "period",
    ["x", "0.02", None, [0.02], {"s": 0.02}, True, float("nan"), float("inf"), 0.021],
    ids=["text", "number-as-text", "null", "list", "object", "bool", "nan", "inf", "other"],
)
def test_a_sample_period_that_is_not_the_gateways_number_is_refused(
    model_path: Path, period: Any
) -> None:
    _with(model_path, "inputs", "sample_period_s", period)
    with pytest.raises(ModelError, match="another sample rate") as info:
        load_model_bundle(model_path)
    assert "\n" not in str(info.value)


def test_a_missing_sample_period_is_refused(model_path: Path) -> None:
    sc = sidecar_path_for(model_path)
    d = json.loads(sc.read_text())
    del d["inputs"]["sample_period_s"]
    sc.write_text(json.dumps(d))
    with pytest.raises(ModelError, match="another sample rate"):
        load_model_bundle(model_path)


@pytest.mark.parametrize("outputs", [True, [1], "classes", 3], ids=["bool", "list", "text", "int"])
def test_an_outputs_section_that_is_not_an_object_is_refused(
    model_path: Path, outputs: Any
) -> None:
    _with(model_path, "outputs", None, outputs)
    with pytest.raises(ModelError, match="predicts classes None"):
        load_model_bundle(model_path)


def test_the_good_sidecar_still_loads(model_path: Path) -> None:
    assert load_model_bundle(model_path).sidecar["inputs"]["sample_period_s"] == 0.02


@pytest.mark.parametrize(
    ("key", "value"),
    [("window", float("inf")), ("lookahead", float("inf")), ("window", float("-inf"))],
)
def test_an_infinite_window_or_lookahead_is_refused(
    model_path: Path, key: str, value: float
) -> None:
    # int(inf) raises OverflowError, which is no ValueError (found by the sidecar_values target)
    _with(model_path, "features", key, value)
    with pytest.raises(ModelError, match="invalid feature settings") as info:
        load_model_bundle(model_path)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("key", "value"),
    [("window", 25.7), ("window", "25"), ("window", True), ("lookahead", 0.5), ("lookahead", None)],
)
def test_a_count_that_is_not_a_whole_number_is_refused(
    model_path: Path, key: str, value: Any
) -> None:
    """A window of 25.7 was cut to 25 (and "25" read as 25): the model would have run on
    windows it was not trained on, or on a sidecar nobody checked."""
    _with(model_path, "features", key, value)
    with pytest.raises(ModelError, match=f"invalid feature settings: {key} must be a whole"):
        load_model_bundle(model_path)


def test_a_whole_number_written_as_a_float_still_loads(model_path: Path) -> None:
    sc = sidecar_path_for(model_path)
    window = json.loads(sc.read_text())["features"]["window"]
    _with(model_path, "features", "window", float(window))
    assert load_model_bundle(model_path).spec.window == window
