"""tools/fuzz.py --compare-logs: the two readers really replay each fuzzed log, and the
comparison fails when they differ or when a replay raises anything but a LogFormatError.

Regression: after replay_log's `engine=` became `reader=`, every comparison raised the
same TypeError in both engines and was counted as "batch == stream".
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import fuzz  # noqa: E402
from gateway_fixtures import make_tiny_model  # noqa: E402

import can_gateway.replay as replay  # noqa: E402
from can_gateway.config import Settings  # noqa: E402
from can_gateway.gateway.runtime import build_pipeline  # noqa: E402

FRAMES = 6000
LOG_FRAMES = 2000


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz-compare-model")


def _run(model_dir: Path) -> fuzz.Fuzzer:
    f = fuzz.Fuzzer(5)
    f.model_path = make_tiny_model(model_dir)
    f.attach_pipeline(build_pipeline(Settings(), f.model_path))
    f.log_every, f.log_frames = 1, LOG_FRAMES
    f.run(FRAMES, False)
    return f


def test_every_log_is_replayed_by_both_readers_and_they_agree(model_dir: Path) -> None:
    f = _run(model_dir)
    assert (f.log_mismatches, f.compare_crashes, f.crashes, f.violations) == (0, 0, 0, 0), f.reports
    assert f.logs_compared == FRAMES // LOG_FRAMES
    assert f.log_frames_compared == FRAMES
    # 2,000 frames at 10 ms are about 20 s of bus time: hundreds of 20 ms ticks per log
    assert f.log_decisions_compared > 100 * f.logs_compared
    assert f.log_commands_compared > f.log_decisions_compared
    assert f.logs_refused == 0


def test_a_replay_that_raises_is_a_crash_not_an_agreement(
    model_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def refuses(*args: Any, **kwargs: Any) -> None:
        raise TypeError("replay_log() got an unexpected keyword argument")

    monkeypatch.setattr(replay, "replay_log", refuses)
    f = _run(model_dir)
    assert f.compare_crashes == FRAMES // LOG_FRAMES
    assert f.logs_compared == 0
    assert all("replay crash" in r for r in f.reports)


def test_readers_that_differ_are_reported(model_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = replay.replay_log

    def frame_reader_drops_a_command(*args: Any, **kwargs: Any) -> Any:
        if kwargs["reader"] == "frames":
            on_command = kwargs["on_command"]
            seen = [0]

            def drop_first(t: float, can_id: int, data: bytes) -> None:
                seen[0] += 1
                if seen[0] > 1:
                    on_command(t, can_id, data)

            kwargs["on_command"] = drop_first
        return real(*args, **kwargs)

    monkeypatch.setattr(replay, "replay_log", frame_reader_drops_a_command)
    f = _run(model_dir)
    assert f.log_mismatches == f.logs_compared == FRAMES // LOG_FRAMES
    assert f.compare_crashes == 0
