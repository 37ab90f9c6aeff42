"""E2E protection: CRC-8/SAE-J1850 known answers, counters, and bit-flip detection."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from can_gateway.core import e2e


def _reference_crc8_j1850(data: bytes) -> int:
    """Bitwise textbook implementation, independent of the table in e2e."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_crc8_sae_j1850_known_answer() -> None:
    assert e2e.crc8_sae_j1850(b"123456789") == 0x4B


# Test vectors of the AUTOSAR CRC library specification for CRC8 (SAE J1850).
@pytest.mark.parametrize(
    ("hex_data", "expected"),
    [
        ("00000000", 0x59),
        ("F20183", 0x37),
        ("0FAA0055", 0x79),
        ("00FF5511", 0xB8),
        ("332255AABBCCDDEEFF", 0xCB),
        ("926B55", 0x8C),
        ("FFFFFFFF", 0x74),
    ],
)
def test_crc8_autosar_vectors(hex_data: str, expected: int) -> None:
    assert e2e.crc8_sae_j1850(bytes.fromhex(hex_data)) == expected


@given(st.binary(max_size=64))
def test_crc8_matches_bitwise_reference(data: bytes) -> None:
    assert e2e.crc8_sae_j1850(data) == _reference_crc8_j1850(data)


def test_checksum_covers_pgn_bytes_then_payload() -> None:
    payload = bytes(range(8))
    expected = _reference_crc8_j1850(bytes((0x10, 0xFF)) + payload[:7])
    assert e2e.frame_checksum(0xFF10, payload) == expected
    # The same payload under another PGN has another checksum (no cross-message masquerade).
    assert e2e.frame_checksum(0xFF11, payload) != expected


def test_counter_wraps_after_15() -> None:
    seq = [0]
    for _ in range(20):
        seq.append(e2e.next_counter(seq[-1]))
    assert seq[:17] == [*range(16), 0]
    assert e2e.counter_delta(15, 0) == 1
    assert e2e.counter_delta(3, 3) == 0
    assert e2e.counter_delta(14, 2) == 4


@given(st.binary(min_size=8, max_size=8), st.integers(0, 15), st.integers(0, 63))
def test_any_single_bit_flip_is_detected(payload: bytes, counter: int, bit: int) -> None:
    frame = bytearray(e2e.protect(0xFF10, bytearray(payload), counter))
    assert e2e.checksum_ok(0xFF10, frame)
    assert e2e.read_counter(frame) == counter
    frame[bit // 8] ^= 1 << (bit % 8)
    assert not e2e.checksum_ok(0xFF10, frame)


def test_protect_keeps_high_nibble_of_counter_byte() -> None:
    frame = e2e.protect(0xFF20, bytearray(b"\x00" * 6 + b"\xf0\x00"), 9)
    assert frame[6] == 0xF9


def test_protect_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError):
        e2e.protect(0xFF10, bytearray(7), 0)
    with pytest.raises(ValueError):
        e2e.protect(0xFF10, bytearray(8), 16)


@pytest.mark.parametrize(
    ("can_id", "pgn", "sa"),
    [
        (0x0CFF1021, 0xFF10, 0x21),
        (0x18FEF100, 0xFEF1, 0x00),  # CCVS1, PDU2
        (0x18EA0080, 0xEA00, 0x80),  # request, PDU1: destination byte is not part of the PGN
        (0x0CFF1103 | 0x02000000, 0x2FF11, 0x03),  # data page bit kept
    ],
)
def test_pgn_and_source_address(can_id: int, pgn: int, sa: int) -> None:
    assert e2e.pgn_of(can_id) == pgn
    assert e2e.source_address_of(can_id) == sa
