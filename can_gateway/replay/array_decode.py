"""Machine messages decoded and checked on arrays: CRC, length, identifier, source address, ranges.

What belongs here: for one chunk of `FrameArrays`, which frames are intact
machine messages whose values the input monitor would take (the DBC layout
of codec/fast.py, the CRC table it uses, the monitor's own limits
from `InputMonitor.message_spec`), with their counters and values. Every
other frame is no candidate and goes through the frame reader's code one by
one, so what is rejected and why is decided in one place only. The rate check
compares each candidate with the previous candidate of its message (carried
from chunk to chunk); the array reader uses it only when that frame was in
fact the last one accepted. What does not: state machines, ticks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from can_gateway.codec.fast import CRC_TABLE
from can_gateway.core import e2e
from can_gateway.core.contracts import MessageLayout
from can_gateway.core.plausibility import MessageSpec, check_arrays
from can_gateway.replay.candump_arrays import FrameArrays

_CRC = np.array(CRC_TABLE, dtype=np.uint8)


@dataclass
class MessageDecoder:
    """One machine message's array decoder; `previous` carries the last candidate across chunks."""

    index: int  # position in the engine's message list
    layout: MessageLayout
    spec: MessageSpec
    previous: tuple[int, float, list[float]] | None = None  # (frame number, t, values)
    names: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        self.names = tuple(self.spec.signals)
        by_name = {s.name: s for s in self.layout.signals}
        missing = [n for n in self.names if n not in by_name]
        if missing:
            raise ValueError(f"{self.layout.name}: no layout for {missing}")


@dataclass(frozen=True, slots=True)
class Candidates:
    """Per frame of a chunk: message index (-1: no candidate), counter, values, rate-checked prev."""

    message: npt.NDArray[np.int64]
    counter: npt.NDArray[np.int64]
    values: npt.NDArray[np.float64]  # [i, s]: signal s of the frame's message (NaN: none)
    previous: npt.NDArray[np.int64]  # frame number of its message's previous candidate, -1: none
    previous_t: npt.NDArray[np.float64]


def decode_candidates(
    frames: FrameArrays,
    decoders: Sequence[MessageDecoder],
    source_addresses: frozenset[int],
    first_frame: int,
) -> Candidates:
    n = len(frames)
    message = np.full(n, -1, dtype=np.int64)
    counters = np.zeros(n, dtype=np.int64)
    width = max((len(dec.names) for dec in decoders), default=0)
    values = np.full((n, width), np.nan)
    previous = np.full(n, -1, dtype=np.int64)
    previous_t = np.full(n, np.nan)
    can_id = frames.can_id
    plain = frames.is_extended & ~frames.is_remote & ~frames.is_error & (frames.dlc == 8)
    pgn = frames.pgn()
    if source_addresses:
        plain &= np.isin(can_id & 0xFF, np.fromiter(source_addresses, dtype=np.int64))
    data = frames.data
    raw = np.zeros(n, dtype=np.uint64)
    for b in range(8):
        raw |= data[:, b].astype(np.uint64) << np.uint64(8 * b)
    for dec in decoders:
        layout = dec.layout
        rows = np.flatnonzero(plain & (pgn == layout.pgn))
        if not len(rows):
            continue
        d = data[rows]
        crc = np.full(len(rows), layout.crc_start, dtype=np.uint8)
        for b in range(e2e.CHECKSUM_BYTE):
            crc = _CRC[crc ^ d[:, b]]
        ok = (crc ^ e2e.CRC8_SAE_J1850_XOROUT) == d[:, e2e.CHECKSUM_BYTE]
        r = raw[rows]
        t = frames.t[rows]
        columns = []
        for s in layout.signals:  # the codec's own range check (out_of_range when outside)
            v = ((r >> np.uint64(s.start)) & np.uint64(s.mask)).astype(np.int64)
            if s.sign_bit:
                v = np.where(v & s.sign_bit, v - (s.sign_bit << 1), v)
            x = v.astype(np.float64) * s.scale + s.offset
            ok &= ~((x < s.minimum) | (x > s.maximum))
            columns.append((s.name, x))
        physical = dict(columns)
        prev_rows = np.empty(len(rows), dtype=np.int64)
        prev_rows[1:] = rows[:-1] + first_frame
        prev_rows[0] = dec.previous[0] if dec.previous is not None else -1
        prev_t = np.empty(len(rows))
        prev_t[1:] = t[:-1]
        prev_t[0] = dec.previous[1] if dec.previous is not None else math.nan
        dt = np.maximum(t - prev_t, dec.spec.cycle_s)
        for k, name in enumerate(dec.names):  # the monitor's plausibility table, on arrays
            x = physical[name]
            before = np.empty(len(rows))
            before[1:] = x[:-1]
            before[0] = dec.previous[2][k] if dec.previous is not None else 0.0
            ok &= check_arrays(dec.spec.signals[name], x, before, dt)
        table = np.stack([physical[name] for name in dec.names], axis=1)
        dec.previous = (int(rows[-1]) + first_frame, float(t[-1]), table[-1].tolist())
        good = rows[ok]
        message[good] = dec.index
        counters[good] = (d[ok, e2e.COUNTER_BYTE] & 0x0F).astype(np.int64)
        values[good, : table.shape[1]] = table[ok]
        previous[good] = prev_rows[ok]
        previous_t[good] = prev_t[ok]
    return Candidates(message, counters, values, previous, previous_t)
