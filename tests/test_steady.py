"""Steady runs (replay/steady.py) take exactly the path the objects take for the same frames.

The array reader with the steady-run kernel, interpreted and compiled, against the
frame reader (the code live runs) on the damaged logs of test_engines and on
damage drawn by Hypothesis with chunk boundaries anywhere: the same decisions and
tx bytes, every counter and event the same, and the runs must have carried most
of the frames (or the comparison tests nothing of theirs).
"""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from can_gateway.adapters.logfile import CandumpWriter, candump_line, read_frames
from can_gateway.config import Settings
from can_gateway.core.contracts import Decision
from can_gateway.paths import default_model
from can_gateway.replay import ReplayStats, ResultSink, pipeline_for, replay_log
from can_gateway.replay import steady as steady_module
from can_gateway.replay.arrays import replay_arrays
from can_gateway.replay.candump_arrays import read_candump_arrays
from can_gateway.replay.jit import compiled_steady_kernels
from can_gateway.replay.steady import INTERPRETED, SteadyKernels, SteadyRuns
from tests.test_engines import damage

pytestmark = pytest.mark.skipif(not default_model().exists(), reason="no shipped model")

KERNELS = {"interpreted": INTERPRETED, "compiled": compiled_steady_kernels()}
# A monitor whose timeout outlasts the forward jump and the grid's gap, and a longer recovery:
# each of the run's stop rules is then the one that stops it somewhere.
LONG_TIMEOUT = {"gateway": {"input_timeout_s": 2.0, "max_gap_s": 0.5, "recovery_samples": 6}}
# A calibrated machine whose boom reads 3x after it: the run's block of samples calibrated,
# and the input guard entering out_of_distribution inside a run.
CALIBRATED = {
    "calibration": {
        "BucketCylPressureDiff": {"gain": 1.3, "offset": -2.5},
        "BoomCylPressureDiff": {"gain": 3.0, "offset": 0.0},
    }
}


def silences(clean: Path, out: Path, seed: int) -> Path:
    """The clean log with one message silent for a while (the other goes on), and the clock
    stepping forward by 0.05-3 s with every counter in sequence."""
    rng = random.Random(seed)
    lines: list[str] = []
    shift = 0.0
    silent_id, silent_until = -1, -1.0
    for t, can_id, data, ext, _rem, _err in read_frames(clean):
        r = rng.random()
        if r < 0.003:
            silent_id, silent_until = can_id, t + rng.uniform(0.02, 3.0)
        elif r < 0.005:
            shift += rng.uniform(0.05, 3.0)
        if can_id == silent_id and t < silent_until:
            continue  # its sender's counter goes on: the next frame jumps
        lines.append(candump_line(t + shift, can_id, data, is_extended=ext))
    out.write_text("".join(lines))
    return out


@pytest.fixture(scope="module")
def clean_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from can_gateway.sim.buslog import write_bus_log
    from can_gateway.sim.simulate import simulate

    path = tmp_path_factory.mktemp("steady") / "clean.log"
    write_bus_log(simulate(2, 77), path)
    return path


def _frames_reader(
    log: Path, config: dict | None = None
) -> tuple[bytes, bytes, object, ReplayStats]:
    pipeline = pipeline_for(Settings.model_validate(config or {}), None, "frames")
    decisions: list[str] = []
    tx = log.with_suffix(".frames.tx")
    with CandumpWriter(tx) as writer:
        stats = replay_log(
            pipeline,
            log,
            reader="frames",
            on_decision=lambda d: decisions.append(d.line()),
            on_command=writer.write,
        )
    return "".join(decisions).encode(), tx.read_bytes(), pipeline, stats


def _steady_reader(
    log: Path, kernel: SteadyKernels, chunk_bytes: int | None = None, config: dict | None = None
) -> tuple[bytes, bytes, object, ReplayStats, SteadyRuns]:
    pipeline = pipeline_for(Settings.model_validate(config or {}), None, "arrays")
    decisions: list[str] = []
    tx = log.with_suffix(f".steady{chunk_bytes}.tx")
    made: list[SteadyRuns] = []
    original = SteadyRuns.for_pipeline

    def keep(*args: object, **kwargs: object) -> SteadyRuns | None:
        runs = original(*args, **kwargs)  # type: ignore[arg-type]
        if runs is not None:
            made.append(runs)
        return runs

    stats = ReplayStats()
    with CandumpWriter(tx) as writer, pytest.MonkeyPatch.context() as patch:
        patch.setattr(steady_module.SteadyRuns, "for_pipeline", keep)

        def on_decision(d: Decision) -> None:
            decisions.append(d.line())

        emit = ResultSink(pipeline, stats, on_decision, writer.write)
        chunks = (
            read_candump_arrays(log)
            if chunk_bytes is None
            else read_candump_arrays(log, chunk_bytes=chunk_bytes)
        )
        replay_arrays(pipeline, chunks, emit, steady=kernel)
        stats.events = pipeline.drain_events()
    assert len(made) == 1, "the reader made no steady runs"
    return "".join(decisions).encode(), tx.read_bytes(), pipeline, stats, made[0]


def _assert_same(reference: tuple, steady: tuple, least_share: float) -> None:
    ref_decisions, ref_tx, ref_pipe, ref_stats = reference
    decisions, tx, pipe, stats, runs = steady
    assert ref_decisions.count(b"\n") > 1000
    assert decisions == ref_decisions
    assert tx == ref_tx
    assert pipe.counters.frames_in == ref_pipe.counters.frames_in
    assert pipe.counters.frames_accepted == ref_pipe.counters.frames_accepted
    assert pipe.counters.rejected == ref_pipe.counters.rejected
    assert pipe.counters.clock_events == ref_pipe.counters.clock_events
    assert pipe.counters.fault_ticks == ref_pipe.counters.fault_ticks
    assert pipe.counters.ticks == ref_pipe.counters.ticks
    assert pipe.monitor.counters() == ref_pipe.monitor.counters()
    for name in ref_pipe.monitor.watched_messages:
        assert pipe.monitor.status(name) == ref_pipe.monitor.status(name)
    assert [(e.t, e.name, e.detail) for e in stats.events] == [
        (e.t, e.name, e.detail) for e in ref_stats.events
    ]
    # the runs carried the log, so the comparison is about them
    assert runs.frames >= least_share * pipe.counters.frames_in
    assert runs.runs >= 1


@pytest.mark.parametrize("kernel", list(KERNELS))
def test_steady_runs_replay_a_clean_log_as_the_objects_do(
    clean_log: Path, kernel: str, tmp_path: Path
) -> None:
    if KERNELS[kernel] is None:
        pytest.skip("numba not installed")
    reference = _frames_reader(clean_log)
    steady = _steady_reader(clean_log, KERNELS[kernel])
    _assert_same(reference, steady, 0.99)


@pytest.mark.parametrize("kernel", list(KERNELS))
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_steady_runs_replay_damaged_logs_as_the_objects_do(
    clean_log: Path, tmp_path: Path, seed: int, kernel: str
) -> None:
    if KERNELS[kernel] is None:
        pytest.skip("numba not installed")
    log = damage(clean_log, tmp_path / f"damaged{seed}.log", seed)
    reference = _frames_reader(log)
    # the damage is there to be met
    assert {"bad_crc", "wrong_length", "unknown_id"} <= set(reference[2].counters.rejected)
    assert reference[2].counters.clock_events.get("clock_jump", 0) > 0
    _assert_same(reference, _steady_reader(log, KERNELS[kernel]), 0.5)
    _assert_same(reference, _steady_reader(log, KERNELS[kernel], chunk_bytes=3000), 0.5)


@settings(
    max_examples=12,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(seed=st.integers(10, 10**6), chunk_bytes=st.integers(600, 40_000))
def test_steady_runs_hold_under_drawn_damage_and_chunks(
    clean_log: Path, tmp_path: Path, seed: int, chunk_bytes: int
) -> None:
    kernel = KERNELS["compiled"] or KERNELS["interpreted"]
    log = damage(clean_log, tmp_path / f"drawn{seed}.log", seed)
    _assert_same(_frames_reader(log), _steady_reader(log, kernel, chunk_bytes), 0.3)


@pytest.mark.parametrize("kernel", list(KERNELS))
@pytest.mark.parametrize(
    "config", [None, LONG_TIMEOUT, CALIBRATED], ids=["default", "long_timeout", "calibrated"]
)
@pytest.mark.parametrize("seed", [1, 2])
def test_steady_runs_stop_where_one_message_falls_silent_or_the_clock_steps(
    clean_log: Path, tmp_path: Path, seed: int, kernel: str, config: dict | None
) -> None:
    if KERNELS[kernel] is None:
        pytest.skip("numba not installed")
    log = silences(clean_log, tmp_path / f"silent{seed}.log", seed)
    reference = _frames_reader(log, config)
    faults = reference[2].counters.fault_ticks
    assert faults.get("input_timeout", 0) > 0 or faults.get("input_invalid", 0) > 0
    if config is CALIBRATED:  # the guard's events come out of runs too
        assert any(e.name == "out_of_distribution" for e in reference[3].events)
    _assert_same(reference, _steady_reader(log, KERNELS[kernel], None, config), 0.5)
    both = damage(log, tmp_path / f"silent_damaged{seed}.log", seed)
    _assert_same(
        _frames_reader(both, config), _steady_reader(both, KERNELS[kernel], 5000, config), 0.25
    )
