"""Simulator files: candump log (python-can, cantools, independent counter/CRC check), truth CSV."""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from can_gateway.core.signals import INPUT_SIGNALS, SIGNAL_MESSAGE, Phase
from can_gateway.paths import default_dbc
from can_gateway.sim import (
    SimulationResult,
    read_truth_csv,
    simulate,
    write_bus_log,
    write_truth_csv,
)


def crc8_j1850(data: bytes) -> int:
    """Bitwise CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF), written independently of core.e2e."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_independent_crc_known_answer() -> None:
    assert crc8_j1850(b"123456789") == 0x4B


@pytest.fixture(scope="module")
def short() -> SimulationResult:
    return simulate(2, seed=3, label_noise=0.02)


@pytest.fixture(scope="module")
def files(
    short: SimulationResult, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, Path, int]:
    out = tmp_path_factory.mktemp("sim")
    frames = write_bus_log(short, out / "bus.log", seed=3)
    write_truth_csv(short, out / "truth.csv")
    return out / "bus.log", out / "truth.csv", frames


def read_log(path: Path) -> list[can.Message]:
    with can.CanutilsLogReader(str(path)) as reader:
        return list(reader)


def test_same_seed_same_bytes(
    short: SimulationResult, files: tuple[Path, Path, int], tmp_path: Path
) -> None:
    log, _, _ = files
    again = simulate(2, seed=3, label_noise=0.02)
    write_bus_log(again, tmp_path / "bus.log", seed=3)
    assert (tmp_path / "bus.log").read_bytes() == log.read_bytes()
    write_bus_log(again, tmp_path / "other.log", seed=4)
    assert (tmp_path / "other.log").read_bytes() != log.read_bytes()


def test_log_format_and_timing(short: SimulationResult, files: tuple[Path, Path, int]) -> None:
    log, _, frames = files
    lines = log.read_text().splitlines()
    assert len(lines) == frames == 2 * len(short.t)
    assert lines[0].startswith("(1700000000.00") and " can0 0CFF1021#" in lines[0]
    messages = read_log(log)
    assert len(messages) == frames
    stamps = np.array([m.timestamp for m in messages])
    assert np.all(np.diff(stamps) > 0)  # strictly monotonic
    ids = np.array([m.arbitration_id for m in messages])
    assert np.all(ids[0::2] == 0x0CFF1021) and np.all(ids[1::2] == 0x0CFF1103)
    assert all(m.is_extended_id and m.dlc == 8 for m in messages)
    # each sample's two frames inside [t_k, t_k + 20 ms), with jitter around their offsets
    hyd = stamps[0::2] - short.t
    drv = stamps[1::2] - short.t
    assert hyd.min() >= 0 and drv.max() < 0.02
    assert abs(np.mean(hyd) - 0.001) < 1e-4 and abs(np.mean(drv) - 0.006) < 1e-4
    assert 0.0002 < np.std(drv) < 0.0004  # realistic jitter, not a perfect clock


def test_independent_counter_and_crc_check(files: tuple[Path, Path, int]) -> None:
    log, _, _ = files
    last_counter: dict[int, int] = {}
    faults = 0
    for msg in read_log(log):
        data = bytes(msg.data)
        pgn = (msg.arbitration_id >> 8) & 0x3FFFF  # PDU2 (PF >= 0xF0): the whole PGN
        assert (pgn >> 8) & 0xFF >= 0xF0
        if crc8_j1850(bytes((pgn & 0xFF, (pgn >> 8) & 0xFF)) + data[:7]) != data[7]:
            faults += 1
        counter = data[6] & 0x0F
        previous = last_counter.get(msg.arbitration_id)
        if previous is None:
            assert counter == 0
        elif counter != (previous + 1) % 16:
            faults += 1
        last_counter[msg.arbitration_id] = counter
    assert faults == 0
    assert set(last_counter) == {0x0CFF1021, 0x0CFF1103}


def test_every_frame_decodes_with_cantools_and_matches_the_truth(
    short: SimulationResult, files: tuple[Path, Path, int]
) -> None:
    log, truth, _ = files
    db = cantools.database.load_file(str(default_dbc()))
    t, phase, signals = read_truth_csv(truth)
    decoded = np.full_like(signals, np.nan)
    sample = -1
    for msg in read_log(log):
        message = db.get_message_by_frame_id(msg.arbitration_id)
        values = message.decode(bytes(msg.data), decode_choices=False, allow_excess=False)
        if message.name == "WL_Hydraulics":
            sample += 1
        for name in INPUT_SIGNALS:
            if SIGNAL_MESSAGE[name] == message.name:
                decoded[sample, INPUT_SIGNALS.index(name)] = float(values[name])
    assert sample == len(t) - 1
    np.testing.assert_allclose(decoded, signals, atol=1e-6)  # the bus carries exactly the truth
    np.testing.assert_allclose(signals, short.signals, atol=1e-6)
    np.testing.assert_array_equal(phase, short.phase)
    np.testing.assert_allclose(t, short.t, atol=1e-6)


def test_truth_csv_header_and_labels(files: tuple[Path, Path, int]) -> None:
    _, truth, _ = files
    lines = truth.read_text().splitlines()
    assert lines[0] == "t,phase," + ",".join(INPUT_SIGNALS)
    labels = {line.split(",")[1] for line in lines[1:]}
    assert labels == {Phase.TRAVEL.label, Phase.LOADING.label, Phase.UNLOADING.label}


def test_read_truth_csv_rejects_bad_input_with_the_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text(
        "t,phase," + ",".join(INPUT_SIGNALS) + "\n1.0,travel,1,2,1,3,4\n1.02,digging,1,2,1,3,4\n"
    )
    with pytest.raises(ValueError, match=":3:"):
        read_truth_csv(bad)
    bad.write_text("time,label\n")
    with pytest.raises(ValueError, match="header"):
        read_truth_csv(bad)
