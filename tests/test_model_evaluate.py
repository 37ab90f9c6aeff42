"""`can-gateway evaluate`: one JSON object whose numbers agree with each other; clear one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from onnx_fixture import write_tiny_model

from can_gateway.cli import main
from can_gateway.model import sidecar_path_for

KEYS = {"accuracy", "f1_micro", "f1_macro", "confusion", "windows"}


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from can_gateway.sim import simulate, write_truth_csv

    out = tmp_path_factory.mktemp("sim")
    write_truth_csv(simulate(2, 5), out / "truth.csv")
    return out


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(["evaluate", *argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_json_report_is_consistent(
    sim_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = write_tiny_model(tmp_path, window=15)
    code, out, _ = _run(capsys, "--data", str(sim_dir), "--model", str(model), "--json")
    assert code == 0
    lines = out.strip().splitlines()
    assert len(lines) == 1
    report = json.loads(lines[0])
    assert report.keys() >= KEYS
    samples = sum(1 for _ in (sim_dir / "truth.csv").open()) - 1
    assert report["windows"] == samples - 15 + 1
    cm = np.asarray(report["confusion"])
    assert cm.shape == (3, 3) and cm.sum() == report["windows"]
    assert report["accuracy"] == pytest.approx(np.trace(cm) / cm.sum())
    assert report["f1_micro"] == pytest.approx(report["accuracy"])
    sup = report["supervised"]
    assert sup is not None and sup.keys() >= KEYS
    assert sup["windows"] == report["windows"]
    assert np.asarray(sup["confusion"]).sum() + sup["unknown"] == sup["windows"]


def test_missing_data_and_tampered_model_are_one_line_errors(
    sim_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = write_tiny_model(tmp_path)
    code, _, err = _run(capsys, "--data", str(tmp_path / "nowhere"), "--model", str(model))
    assert code == 2 and "truth.csv" in err and len(err.strip().splitlines()) == 1
    sc = sidecar_path_for(model)
    d = json.loads(sc.read_text())
    d["onnx_sha256"] = "0" * 64
    sc.write_text(json.dumps(d))
    code, _, err = _run(capsys, "--data", str(sim_dir), "--model", str(model))
    assert code == 2 and "sha256" in err and len(err.strip().splitlines()) == 1
