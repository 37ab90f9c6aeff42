"""Model files: a good sidecar loads; every mismatch is refused with one clear line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from onnx_fixture import write_tiny_model

from can_gateway.core.signals import INPUT_SIGNALS, INPUT_UNITS
from can_gateway.model import ModelError, load_model_bundle, resolve_model_path, sidecar_path_for


@pytest.fixture
def model_path(tmp_path: Path) -> Path:
    return write_tiny_model(tmp_path)


def _edit_sidecar(path: Path, edit) -> None:  # type: ignore[no-untyped-def]
    sc = sidecar_path_for(path)
    d = json.loads(sc.read_text())
    edit(d)
    sc.write_text(json.dumps(d))


def _refused(path: Path, *words: str) -> str:
    with pytest.raises(ModelError) as info:
        load_model_bundle(path)
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg
    return msg


def test_good_model_loads_with_its_spec(model_path: Path) -> None:
    bundle = load_model_bundle(model_path)
    assert bundle.window == 25
    assert bundle.spec.signals == INPUT_SIGNALS
    assert bundle.sidecar["inputs"]["units"] == INPUT_UNITS
    assert bundle.sidecar["outputs"]["classes"] == ["travel", "loading", "unloading"]
    # the sidecar path and a bare base path resolve to the same model
    assert load_model_bundle(sidecar_path_for(model_path)).onnx_path == model_path
    assert resolve_model_path(model_path.with_suffix("")) == model_path


def test_changed_onnx_bytes_are_refused(model_path: Path) -> None:
    model_path.write_bytes(model_path.read_bytes() + b"\0")
    _refused(model_path, "sha256", model_path.name)


def test_missing_files_are_refused(model_path: Path, tmp_path: Path) -> None:
    _refused(tmp_path / "absent.onnx", "missing")
    sidecar_path_for(model_path).unlink()
    _refused(model_path, "sidecar", "missing")


def test_broken_sidecar_json_is_refused(model_path: Path) -> None:
    sidecar_path_for(model_path).write_text("{not json")
    _refused(model_path, "not valid JSON")


def test_other_signal_order_is_refused(model_path: Path) -> None:
    _edit_sidecar(
        model_path, lambda d: d["inputs"].__setitem__("signals", list(reversed(INPUT_SIGNALS)))
    )
    _refused(model_path, "signals")


def test_other_units_are_refused(model_path: Path) -> None:
    _edit_sidecar(model_path, lambda d: d["inputs"]["units"].__setitem__("VehicleSpeed", "m/s"))
    _refused(model_path, "units", "VehicleSpeed")


def test_other_classes_and_bad_statistics_are_refused(model_path: Path) -> None:
    _edit_sidecar(model_path, lambda d: d["outputs"].__setitem__("classes", ["a", "b", "c"]))
    _refused(model_path, "classes")
    write_tiny_model(model_path.parent)
    _edit_sidecar(model_path, lambda d: d["features"]["normaliser"]["std"].__setitem__(0, 0.0))
    _refused(model_path, "normalisation")
    write_tiny_model(model_path.parent)
    _edit_sidecar(model_path, lambda d: d["features"].__setitem__("window", 7))
    _refused(model_path, "window")


def test_wrong_format_is_refused(model_path: Path) -> None:
    _edit_sidecar(model_path, lambda d: d.__setitem__("format", "other/2"))
    _refused(model_path, "format")
