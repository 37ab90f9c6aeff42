"""tools/fuzz.py's pipeline checks hold on a short run, and its stale-input oracle can fail.

The 10^6..10^7-frame figures are docs/safety.md's; here a few thousand frames of one
seed go through a whole Pipeline with every per-tick invariant checked, and the same
run with an oracle stricter than the gateway (5 ms instead of the 60 ms input
timeout) must report every regenerating tick, so the oracle is not vacuous.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import fuzz  # noqa: E402
from gateway_fixtures import make_tiny_model  # noqa: E402

from can_gateway.config import Settings  # noqa: E402
from can_gateway.gateway.runtime import build_pipeline  # noqa: E402


def _run(tmp_path: Path, frames: int, timeout_s: float | None = None) -> fuzz.Fuzzer:
    f = fuzz.Fuzzer(3)
    f.model_path = make_tiny_model(tmp_path)
    f.attach_pipeline(build_pipeline(Settings(), f.model_path))
    if timeout_s is not None:
        f.timeout_s = timeout_s
    f.run(frames, False)
    return f


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz-model")


def test_a_short_pipeline_run_holds_every_invariant(model_dir: Path) -> None:
    f = _run(model_dir, 4000)
    assert (f.crashes, f.pipeline_crashes, f.violations, f.mismatches) == (0, 0, 0, 0), f.reports
    # a command every tick once the J1939 claim stands (13 ticks after the first)
    assert f.ticks > 2000 and f.held_ticks >= 13 and f.engine_commands == f.ticks - f.held_ticks
    assert f.regen_ticks > 0 and f.override_ticks == f.regen_ticks  # the checks were exercised


def test_the_stale_input_oracle_reports_regeneration_it_would_not_allow(model_dir: Path) -> None:
    f = _run(model_dir, 4000, timeout_s=0.005)
    assert f.regen_ticks > 0
    assert f.violations == f.regen_ticks
    assert all("regeneration from stale inputs" in r for r in f.reports)


def test_with_j1939_frames_the_claim_is_contested_and_every_invariant_holds(
    model_dir: Path,
) -> None:
    """--j1939: other nodes claim our address (NAMEs above and below ours), ask and send
    transport frames; the node loses its address and moves, and the claim checks still find
    nothing."""
    f = fuzz.Fuzzer(31)
    f.weights[f.kinds.index("j1939")] = 10
    f.model_path = make_tiny_model(model_dir)
    f.attach_pipeline(build_pipeline(Settings(), f.model_path))
    f.run(30_000, False)
    assert (f.crashes, f.pipeline_crashes, f.violations, f.mismatches) == (0, 0, 0, 0), f.reports
    events = f.pipeline.counters.network_events
    assert events.get("address_lost", 0) >= 1 and events.get("address_changed", 0) >= 1, events
    assert f.held_ticks > 13  # a move holds the commands again for 250 ms
