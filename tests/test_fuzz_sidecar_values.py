"""tools/fuzz_parsers.py's sidecar_values target: the input's bytes pick which JSON values
of the shipped sidecar are replaced, and by what, so the fuzzer reaches the checks after
the JSON syntax (the sample period and outputs checks were found so, tests/
test_model_sidecar_values.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import fuzz_parsers  # noqa: E402


@pytest.fixture(scope="module")
def checker(tmp_path_factory: pytest.TempPathFactory) -> fuzz_parsers.Checker:
    return fuzz_parsers.Checker(tmp_path_factory.mktemp("fuzz"))


def _edit(checker: fuzz_parsers.Checker, path: tuple[object, ...], choice: int) -> bytes:
    return checker.sidecar_paths.index(path).to_bytes(2, "little") + bytes((choice,))


def test_no_edit_is_the_shipped_sidecar(checker: fuzz_parsers.Checker) -> None:
    assert checker.edited_sidecar(b"") == checker.sidecar_doc
    assert checker.check("sidecar_values", b"\x00\x00") == "ok"  # under 3 bytes: no edit


def test_the_bytes_pick_the_value_and_its_replacement(checker: fuzz_parsers.Checker) -> None:
    data = _edit(checker, ("inputs", "sample_period_s"), fuzz_parsers.SIDECAR_VALUES.index("x"))
    assert checker.edited_sidecar(data)["inputs"]["sample_period_s"] == "x"
    assert checker.check("sidecar_values", data) == "ModelError"
    removed = _edit(checker, ("outputs",), len(fuzz_parsers.SIDECAR_VALUES))
    assert "outputs" not in checker.edited_sidecar(removed)
    assert checker.check("sidecar_values", removed) == "ModelError"


def test_an_edit_below_a_replaced_value_is_skipped(checker: fuzz_parsers.Checker) -> None:
    first = _edit(checker, ("inputs",), fuzz_parsers.SIDECAR_VALUES.index(None))
    second = _edit(checker, ("inputs", "sample_period_s"), 0)
    assert checker.edited_sidecar(first + second)["inputs"] is None


@pytest.mark.parametrize("value", range(len(fuzz_parsers.SIDECAR_VALUES) + 1))
def test_every_replacement_of_the_period_and_outputs_is_a_model_error_or_loads(
    checker: fuzz_parsers.Checker, value: int
) -> None:
    for path in (("inputs", "sample_period_s"), ("outputs",), ("inputs",), ("features",)):
        assert checker.check("sidecar_values", _edit(checker, path, value)) in {"ok", "ModelError"}
