"""`can-gateway replay`: log readers, decisions JSONL, tx log, summary."""

from __future__ import annotations

import json

import can
import gateway_fixtures
import numpy as np
import pytest
from gateway_fixtures import cycle_signals, frames_from_signals

from can_gateway.adapters.logfile import CandumpWriter, LogFormatError, read_frames
from can_gateway.cli import main
from can_gateway.codec.dbc import Codec
from can_gateway.core import e2e
from can_gateway.core.supervisor import SupervisorConfig

# gateway_fixtures' module-scoped models, under the names the tests ask for
model_path = gateway_fixtures.model_path


@pytest.fixture(scope="module")
def bus_log(tmp_path_factory):
    sig, labels = cycle_signals(cycles=2, seed=5)
    frames = frames_from_signals(Codec(), sig, t0=1700000000.0)
    path = tmp_path_factory.mktemp("log") / "bus.log"
    with CandumpWriter(path) as w:
        for f in frames:
            w.write(f.t, f.can_id, f.data)
        # odd lines a real candump may hold: a standard frame, a remote frame, an error frame
        w._f.write("(1700000020.990100) can0 123#0102\n")
        w._f.write("(1700000020.990200) can0 18FF1021#R\n")
        w._f.write("(1700000020.990300) can0 20000040#0000000000000000\n")
    return path, len(sig), labels


def test_fast_candump_reader_agrees_with_python_can(bus_log):
    path, _, _ = bus_log
    ours = list(read_frames(path))
    theirs = list(can.LogReader(str(path)))
    assert len(ours) == len(theirs)
    for f, m in zip(ours, theirs, strict=True):
        assert f.t == pytest.approx(m.timestamp, abs=1e-6)
        assert f.is_remote == m.is_remote_frame
        if not f.is_error:  # python-can only flags error frames with the bus-error class
            assert f.can_id == m.arbitration_id
            assert f.is_extended == m.is_extended_id
            assert f.data == bytes(m.data or b"")
    assert sum(f.is_error for f in ours) == 1


def test_other_python_can_formats_are_read(tmp_path, bus_log):
    path, _, _ = bus_log
    asc = tmp_path / "bus.asc"
    with can.Logger(str(asc)) as writer:
        for m in can.LogReader(str(path)):
            if not m.is_error_frame:
                writer.on_message_received(m)
    frames = list(read_frames(asc))
    original = [m for m in can.LogReader(str(path)) if not m.is_error_frame]
    assert len(frames) == len(original)
    assert [f.data for f in frames] == [bytes(m.data) for m in original]
    assert [f.can_id for f in frames] == [m.arbitration_id for m in original]


def test_a_damaged_log_is_one_line_not_a_traceback(tmp_path, capsys, model_path):
    bad = tmp_path / "bad.log"
    bad.write_text("(1.0) can0 18FF1021#0011\nthis is not candump\n")
    with pytest.raises(LogFormatError, match="bad.log:2"):
        list(read_frames(bad))
    assert main(["replay", str(bad), "--model", str(model_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.log:2" in err[0]


def test_replay_writes_decisions_tx_log_and_summary(tmp_path, capsys, bus_log, model_path):
    path, n_samples, labels = bus_log
    out, tx = tmp_path / "decisions.jsonl", tmp_path / "tx.log"
    assert (
        main(
            [
                "replay",
                str(path),
                "--out",
                str(out),
                "--tx-log",
                str(tx),
                "--model",
                str(model_path),
            ]
        )
        == 0
    )
    summary = capsys.readouterr().out
    decisions = [json.loads(line) for line in out.read_text().splitlines()]
    # one decision per 20 ms sample, plus the few ticks after the last machine frame
    assert n_samples <= len(decisions) <= n_samples + 3
    ts = np.array([d["t"] for d in decisions])
    np.testing.assert_allclose(np.diff(ts), 0.02, atol=1e-6)
    # the first decisions are about the samples the supervisor's lag before the first tick's
    lag_s = SupervisorConfig().lag_samples * 0.02
    assert ts[0] == pytest.approx(1700000000.0 - lag_s, abs=1e-6)
    assert {d["phase"] for d in decisions} >= {"travel", "loading", "unloading"}
    frames = list(read_frames(tx))
    # The J1939 node's frames: Address Claimed first, at the first tick; DM1 from the tick
    # the claim stands (250 ms later), at least once a second (and at once on a change).
    network = [f for f in frames if e2e.pgn_of(f.can_id) in (0xEE00, 0xFECA)]
    assert frames[0] == network[0] and network[0].can_id == 0x18EEFF80
    dm1 = [f for f in network if f.can_id == 0x18FECA80]
    assert dm1[0].t == pytest.approx(network[0].t + 0.26, abs=1e-6)
    assert max(np.diff([f.t for f in dm1])) == pytest.approx(1.0, abs=1e-6)
    # Each tick once the claim stands sends GW_PhaseCommand, then TSC1 to the engine (PGN 0,
    # J1939-71 checksum); the 13 ticks before send neither.
    sent = [f for f in frames if f not in network and e2e.pgn_of(f.can_id) != 0]
    tsc1 = [f for f in frames if e2e.pgn_of(f.can_id) == 0]
    assert len(sent) == len(tsc1) == len(decisions) - 13
    assert sent[0].t == dm1[0].t
    assert [f.t for f in tsc1] == [f.t for f in sent]
    for f, d in zip(sent, decisions[13:], strict=True):
        # stamped with the log clock: the tick that decided it
        assert f.t == pytest.approx(d["t"] + 0.02 + lag_s, abs=1e-6)
        assert e2e.checksum_ok(e2e.pgn_of(f.can_id), f.data)
    assert all(e2e.j1939_71_ok(f.can_id, f.data) for f in tsc1)
    assert "rejected not_extended: 1" in summary
    assert "rejected remote_frame: 1" in summary
    assert "rejected error_frame: 1" in summary
    assert "time per phase:" in summary and "real time" in summary
    assert "26 commands held back, address 0x80 (claimed)" in summary


def test_replay_scores_against_truth(tmp_path, capsys, bus_log, model_path):
    path, _, labels = bus_log
    truth = tmp_path / "truth.csv"
    with truth.open("w") as f:
        f.write("t,phase\n")
        for k, label in enumerate(labels):
            f.write(f"{1700000000.0 + k * 0.02:.6f},{label}\n")
    assert main(["replay", str(path), "--truth", str(truth), "--model", str(model_path)]) == 0
    line = [x for x in capsys.readouterr().out.splitlines() if x.startswith("against truth")][0]
    accuracy = float(line.split("accuracy")[1].split("%")[0])
    assert 80.0 < accuracy <= 100.0


def test_replay_refuses_a_model_without_its_sidecar(tmp_path, capsys, bus_log, model_path):
    path, _, _ = bus_log
    lonely = tmp_path / "lonely.onnx"
    lonely.write_bytes(model_path.read_bytes())
    assert main(["replay", str(path), "--model", str(lonely)]) == 2
    assert "sidecar" in capsys.readouterr().err


def test_realtime_replay_keeps_the_logs_pace(bus_log, model_path):
    from can_gateway.config import Settings
    from can_gateway.gateway.runtime import build_pipeline
    from can_gateway.replay import replay_frames

    path, n_samples, _ = bus_log
    frames = [f for f in read_frames(path) if f.t < 1700000002.0]  # two seconds of log
    now = [0.0]
    slept: list[float] = []

    def sleep(seconds: float) -> None:
        slept.append(seconds)
        now[0] += seconds

    stats = replay_frames(
        build_pipeline(Settings(), model_path),
        frames,
        realtime=True,
        sleep=sleep,
        clock=lambda: now[0],
    )
    assert sum(slept) == pytest.approx(frames[-1].t - frames[0].t, abs=1e-6)
    assert stats.decisions == pytest.approx(100, abs=2)


def test_overlapped_replay_gives_the_same_decisions_and_restores_the_gil_switch_interval(
    bus_log, model_path
):
    """The overlap (scorer thread, shorter GIL switch interval) changes speed, nothing else."""
    import sys

    from can_gateway.config import Settings
    from can_gateway.gateway.runtime import build_pipeline
    from can_gateway.replay import OVERLAP_SWITCH_INTERVAL_S, replay_frames

    path, _, _ = bus_log
    before = sys.getswitchinterval()
    assert before > OVERLAP_SWITCH_INTERVAL_S  # else the test shows nothing
    seen: list[float] = []
    decisions: dict[bool, list[dict]] = {}
    for overlap in (False, True):
        out: list[dict] = []

        def on_decision(d: dict, out: list[dict] = out) -> None:
            seen.append(sys.getswitchinterval())
            out.append(d)

        replay_frames(
            build_pipeline(Settings(), model_path),
            read_frames(path),
            on_decision=on_decision,
            batch=64,
            overlap=overlap,
        )
        decisions[overlap] = out
    assert decisions[True] == decisions[False] and len(decisions[True]) > 1000
    assert OVERLAP_SWITCH_INTERVAL_S in seen  # it was in force while overlapped
    assert sys.getswitchinterval() == before


@pytest.mark.parametrize("engine", ["batch", "stream"])
def test_unpaced_replay_pauses_the_cyclic_gc_and_switches_it_back_on(
    bus_log, model_path, engine, monkeypatch
):
    """Speed only: the collector is off while a log replays unpaced, on again afterwards
    (also after an error), and the decisions are those of a replay with it on."""
    import gc

    from can_gateway.config import Settings
    from can_gateway.replay import cyclic_gc_paused, pipeline_for, replay_log

    path, _, _ = bus_log
    assert gc.isenabled()
    real = cyclic_gc_paused
    runs: dict[bool, list[dict]] = {}
    for paused in (True, False):
        out: list[dict] = []
        states: list[bool] = []

        def on_decision(d: dict, out: list[dict] = out, states: list[bool] = states) -> None:
            states.append(gc.isenabled())
            out.append(d)

        pipeline = pipeline_for(Settings(), model_path, engine)
        if not paused:  # the reference: the same replay with the collector on
            import can_gateway.replay.api as replay_module

            monkeypatch.setattr(replay_module, "cyclic_gc_paused", lambda paused=True: real(False))
        replay_log(pipeline, path, reader=engine, on_decision=on_decision)
        assert len(out) > 1000
        # off throughout the replay; on throughout the reference
        assert not any(states) if paused else all(states)
        runs[paused] = out
        assert gc.isenabled()
    assert runs[True] == runs[False]
    with pytest.raises(RuntimeError), cyclic_gc_paused():
        assert not gc.isenabled()
        raise RuntimeError("boom")
    assert gc.isenabled()
