"""`can-gateway train` / `export` end to end on tiny data: checkpoint, export, continue, refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from can_gateway.cli import main  # noqa: E402
from can_gateway.model import load_model_bundle  # noqa: E402

pytestmark = pytest.mark.torch


def test_train_exports_a_loadable_model_and_can_continue(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    common = [
        "--smoke",
        "--arch",
        "dnn",
        "--window",
        "9",
        "--quiet",
        "--cache-dir",
        str(tmp_path / "cache"),
    ]
    assert main(["train", *common, "--out", str(tmp_path / "a")]) == 0
    first = json.loads(capsys.readouterr().out)
    bundle = load_model_bundle(first["onnx"])
    assert bundle.window == 9 and bundle.architecture == "dnn"
    assert set(first["metrics"]) == {"test_seeds", "heldout_driver", "combined"}
    ckpt = Path(first["checkpoint"])

    assert (
        main(
            [
                "train",
                *common,
                "--out",
                str(tmp_path / "b"),
                "--init-from",
                str(ckpt),
                "--no-export",
            ]
        )
        == 0
    )
    second = json.loads(capsys.readouterr().out)
    assert "onnx" not in second
    cont = torch.load(second["checkpoint"], weights_only=False)["training"]["continued_from"]
    assert cont["checkpoint"] == ckpt.name and cont["epochs_run"] == 2

    assert (
        main(["export", "--checkpoint", second["checkpoint"], "--out", str(tmp_path / "c" / "m")])
        == 0
    )
    assert load_model_bundle(tmp_path / "c" / "m.onnx").sidecar["name"] == "m"


def test_bad_arguments_are_one_line_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        main(["export", "--checkpoint", str(tmp_path / "none.ckpt"), "--out", str(tmp_path / "x")])
        == 2
    )
    assert "does not exist" in capsys.readouterr().err
    assert main(["train", "--cycles", "1"]) == 2
    assert "--cycles" in capsys.readouterr().err
    assert main(["train", "--window", "9", "--lookahead", "9"]) == 2
    assert "--lookahead" in capsys.readouterr().err
