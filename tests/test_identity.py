"""A machine's own J1939 identity (core/identity.py) and the fleet rows it names."""

from __future__ import annotations

from pathlib import Path

import pytest

from can_gateway.core.identity import (
    COMPONENT_ID,
    VEHICLE_ID,
    BamAssembler,
    IdentityCounter,
    Payload,
    machine_name,
)
from can_gateway.core.j1939 import Pgn


def bam_frames(pgn: int, payload: bytes, source: int) -> list[tuple[int, bytes]]:
    """(29-bit id, data) of a BAM session as J1939-21 puts it on the bus, written here from
    the standard, not from the code under test: TP.CM BAM then TP.DT packets, 0xFF filled."""
    packets = -(-len(payload) // 7)
    cm = bytes(
        [32, len(payload) & 0xFF, len(payload) >> 8, packets, 0xFF]
        + [pgn & 0xFF, (pgn >> 8) & 0xFF, (pgn >> 16) & 0xFF]
    )
    out = [((7 << 26) | (Pgn.TP_CM << 8) | (0xFF << 8) | source, cm)]
    for k in range(packets):
        chunk = payload[7 * k : 7 * k + 7].ljust(7, b"\xff")
        out.append(((7 << 26) | (Pgn.TP_DT << 8) | (0xFF << 8) | source, bytes([k + 1]) + chunk))
    return out


VIN = b"WLD0123456789ABCD*"


def test_a_vin_over_bam_is_put_together() -> None:
    asm = BamAssembler()
    results = [asm.on_frame(i, d) for i, d in bam_frames(VEHICLE_ID, VIN, 0x21)]
    assert results[:-1] == [None] * (len(results) - 1)
    assert results[-1] == Payload(VEHICLE_ID, 0x21, VIN)
    assert machine_name(results[-1]) == "WLD0123456789ABCD"


def test_a_broken_session_is_dropped_not_guessed() -> None:
    asm = BamAssembler()
    frames = bam_frames(VEHICLE_ID, VIN, 0x21)
    del frames[2]  # a packet lost
    assert all(asm.on_frame(i, d) is None for i, d in frames)
    assert asm.broken == 1
    # a new announcement mid-session starts again; the later session completes
    asm = BamAssembler()
    first = bam_frames(VEHICLE_ID, VIN, 0x21)
    for i, d in first[:2]:
        asm.on_frame(i, d)
    done = [asm.on_frame(i, d) for i, d in bam_frames(VEHICLE_ID, b"OTHERVIN000000001*", 0x21)]
    assert done[-1] is not None and done[-1].data.startswith(b"OTHERVIN")
    assert asm.broken == 1


def test_sessions_of_two_sources_interleave() -> None:
    asm = BamAssembler()
    a = bam_frames(VEHICLE_ID, VIN, 0x21)
    b = bam_frames(COMPONENT_ID, b"ACME*L550*SN4711*1*", 0x03)
    out = []
    for x, y in zip(a, b, strict=False):
        out += [asm.on_frame(*x), asm.on_frame(*y)]
    out += [asm.on_frame(*f) for f in a[len(b) :]]
    got = {p.source: p for p in out if p is not None}
    assert got[0x21].data == VIN
    assert machine_name(got[0x03]) == "ACME-L550-SN4711"


def test_another_pgn_over_bam_and_a_single_frame_identity() -> None:
    asm = BamAssembler()
    assert all(asm.on_frame(i, d) is None for i, d in bam_frames(0xFECA, b"x" * 20, 0x21))  # DM1
    single = asm.on_frame((6 << 26) | (VEHICLE_ID << 8) | 0x21, b"ABC*")
    assert single == Payload(VEHICLE_ID, 0x21, b"ABC*")


@pytest.mark.parametrize(
    ("payload", "name"),
    [
        (b"WLD/0123 45*", "WLD012345"),  # only letters, digits, - and _: a folder name
        (b"\x00\x01*", None),
        (b"*", None),
        (b"A" * 80 + b"*", "A" * 40),
    ],
)
def test_machine_names_are_safe(payload: bytes, name: str | None) -> None:
    assert machine_name(Payload(VEHICLE_ID, 0, payload)) == name


def test_most_frequent_vin_wins_with_a_note() -> None:
    ids = IdentityCounter()
    for vin, n in ((VIN, 3), (b"SECOND00000000001*", 1)):
        for _ in range(n):
            for i, d in bam_frames(VEHICLE_ID, vin, 0x21):
                ids.on_frame(i, d)
    name, note = ids.name()
    assert name == "WLD0123456789ABCD"
    assert note is not None and "2 different vehicle identifications" in note


# ---------------------------------------------------------------- fleet rows
def _with_vin(log: Path, vin: bytes, source: int, every_s: float = 10.0) -> None:
    """Add a BAM VI session every `every_s` to a candump log, merged in time order."""
    lines = log.read_text().splitlines()
    t0 = float(lines[0][1:18])
    t1 = float(lines[-1][1:18])
    extra = []
    t = t0 + 0.5
    while t < t1:
        for k, (can_id, data) in enumerate(bam_frames(VEHICLE_ID, vin, source)):
            extra.append(f"({t + 0.05 * k:.6f}) can0 {can_id:08X}#{data.hex().upper()}")
        t += every_s
    merged = sorted(lines + extra, key=lambda line: float(line[1 : line.index(")")]))
    log.write_text("\n".join(merged) + "\n")


@pytest.fixture(scope="module")
def three_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    from can_gateway.sim import simulate, write_bus_log

    root = tmp_path_factory.mktemp("identity")
    logs = []
    for i, vin in enumerate((b"WLD00000000000001*", b"WLD00000000000002*", None)):
        log = root / f"day{i}.log"
        write_bus_log(simulate(cycles=1, seed=70 + i), log, seed=i)
        if vin is not None:
            _with_vin(log, vin, source=0x03)  # the machine's own address: same in all three
        logs.append(log)
    return logs


@pytest.mark.parametrize("reader", ["arrays", "frames"])
def test_fleet_names_machines_by_their_vin(three_logs: list[Path], reader: str) -> None:
    from can_gateway.config import Settings
    from can_gateway.fleet.inputs import LogInput
    from can_gateway.fleet.task import analyse_log, make_job

    job = make_job(Settings(), None, reader)
    rows = [analyse_log(LogInput(str(p), p.name, None, None), job).row for p in three_logs]
    assert [r["status"] for r in rows] == ["ok"] * 3
    assert rows[0]["machine"] == "WLD00000000000001"
    assert rows[1]["machine"] == "WLD00000000000002"
    assert rows[0]["warning"] is None or "source addresses" not in rows[0]["warning"]
    # no identity: the source-address fallback, said in the row
    assert rows[2]["machine"].startswith("sa-")
    assert "no Vehicle or Component Identification" in rows[2]["warning"]
    # --machine-from wins over the log's own identity
    named = analyse_log(LogInput(str(three_logs[0]), "day0.log", "m7", None), job).row
    assert named["machine"] == "m7"
