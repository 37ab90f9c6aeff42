"""train/study.py: recordings kept apart, loading<->unloading counted across UNKNOWN."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from can_gateway.core.features import FeatureSpec, Normaliser
from can_gateway.sim.simulate import simulate
from can_gateway.train.dataset import Recording
from can_gateway.train.study import (
    NamedRecording,
    direct_loading_unloading,
    fit_normaliser,
    windows_of,
)


def test_direct_loading_unloading_ignores_unknown_between() -> None:
    assert direct_loading_unloading([0, 1, 1, 0, 2, 2, 0]) == 0
    assert direct_loading_unloading([0, 1, 1, 2, 2, 0]) == 1
    assert direct_loading_unloading([1, 3, 3, 2]) == 1
    assert direct_loading_unloading([1, 3, 0, 3, 2, 3, 0]) == 0
    assert direct_loading_unloading([2, 3, 1, 3, 2]) == 2


@given(st.lists(st.integers(0, 3), max_size=60))
def test_direct_count_matches_a_plain_loop(phases: list[int]) -> None:
    known = [p for p in phases if p != 3]
    runs = [p for i, p in enumerate(known) if i == 0 or known[i - 1] != p]
    expected = sum(1 for a, b in zip(runs, runs[1:], strict=False) if {a, b} == {1, 2})
    assert direct_loading_unloading(phases) == expected


def test_windows_never_span_two_recordings() -> None:
    a = Recording.from_simulation(simulate(1, seed=1))
    b = Recording.from_simulation(simulate(1, seed=2))
    recs = [NamedRecording("a", a), NamedRecording("b", b)]
    spec = FeatureSpec(Normaliser((0.0,) * 5, (1.0,) * 5), window=9)
    ws = windows_of(recs, spec)
    assert len(ws) == (len(a) - 8) + (len(b) - 8)
    # b's first window starts at b's first sample, filtered from b's own start (no carry from a).
    first_b = ws.x[len(a) - 8]
    pressures = [0, 3, 4]
    assert np.allclose(first_b[0, pressures], b.signals[0, pressures], atol=1e-3)
    assert ws.t[len(a) - 8] == b.t[8]


def test_the_normaliser_sees_training_recordings_only() -> None:
    a = NamedRecording("a", Recording.from_simulation(simulate(1, seed=1)))
    scaled = Recording.from_simulation(simulate(1, seed=1))
    big = NamedRecording("big", Recording(**{**scaled.__dict__, "signals": scaled.signals * 10}))
    assert fit_normaliser([a], 0.1) != fit_normaliser([a, big], 0.1)
    assert fit_normaliser([a], 0.1) == fit_normaliser([a], 0.1)


@pytest.mark.torch
def test_leave_out_smoke_writes_the_report_and_a_model_with_its_envelope(tmp_path) -> None:
    pytest.importorskip("torch")
    import json

    from can_gateway.model import load_model_bundle
    from can_gateway.train.leave_out import main

    rc = main(
        [
            "--smoke",
            "--ship",
            "--quiet",
            "--export",
            "smoke",
            "--out",
            str(tmp_path / "reports"),
            "--runs-dir",
            str(tmp_path / "runs"),
            "--models-dir",
            str(tmp_path / "models"),
        ]
    )
    assert rc == 0
    report = json.loads((tmp_path / "reports" / "domains.json").read_text())
    held = {a: set(v) for a, v in report["plan"]["held_out"].items()}
    # No training or validation run of the study holds a held-out value on any axis.
    for run in report["study"]["train_runs"] + report["study"]["validation_runs"]:
        for axis, values in held.items():
            have = set(run[axis]) if isinstance(run[axis], list) else {run[axis]}
            assert not have & values, (axis, run)
    # Every out-of-domain run holds at least one out.
    assert all(r["domain"]["held_out"] for r in report["study"]["out_of_domain"]["runs"])
    bundle = load_model_bundle(tmp_path / "models" / "smoke.onnx")
    assert bundle.envelope is not None
    assert "| out of domain (all) |" in (tmp_path / "reports" / "domains.md").read_text()
