"""A candump `-L` log as numpy arrays, chunk by chunk, without a Python loop per line.

What belongs here: turning the bytes of a candump log into `FrameArrays`
(time, identifier, flags, payload) that give exactly the frames
`adapters.logfile.read_frames` gives, in the same order. A chunk the array
parser cannot take whole (comments, blank lines, CAN FD, remote frames, a
damaged line) goes through the line reader of adapters/logfile.py instead, so
odd input gets the same frames and the same `LogFormatError` as the stream
engine. What does not: decoding payloads (replay/array_decode.py), any state.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from can_gateway.adapters.logfile import (
    CAN_EFF_MASK,
    CAN_ERR_FLAG,
    LogFormatError,
    parse_candump_lines,
)
from can_gateway.core.contracts import Frame

CHUNK_BYTES = 1 << 20  # about 20,000 lines: some 20 MB of arrays per chunk, flat memory

_HEX = np.full(256, 255, dtype=np.uint8)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEX[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    _HEX[_c] = 10 + _i
# Whitespace other than the space and the newline: the line reader (bytes.split) splits
# fields on it, the array parser would take it as part of a field.
_OTHER_SPACE = np.zeros(256, dtype=bool)
_OTHER_SPACE[[9, 11, 12, 13]] = True


def _lines(chunk: bytes) -> list[bytes]:
    """The chunk's lines as iterating the file gives them: split after each newline only
    (bytes.splitlines would also split at a lone carriage return)."""
    lines = chunk.split(b"\n")
    last = lines.pop()
    out = [line + b"\n" for line in lines]
    if last:
        out.append(last)
    return out


_POW10 = np.array([float(10**k) for k in range(17)])  # exact doubles


@dataclass(frozen=True, slots=True)
class FrameArrays:
    """Frames of one chunk, one row each; `data[i, :dlc[i]]` is frame i's payload."""

    t: npt.NDArray[np.float64]
    can_id: npt.NDArray[np.int64]  # without the error / remote flag bits
    data: npt.NDArray[np.uint8]  # (n, 8), zero padded
    dlc: npt.NDArray[np.int64]
    is_extended: npt.NDArray[np.bool_]
    is_remote: npt.NDArray[np.bool_]
    is_error: npt.NDArray[np.bool_]
    payloads: list[bytes] | None = None  # set when a payload may exceed 8 bytes (line reader)

    def __len__(self) -> int:
        return len(self.t)

    def payload(self, i: int) -> bytes:
        if self.payloads is not None:
            return self.payloads[i]
        return self.data[i, : self.dlc[i]].tobytes()

    def pgn(self) -> npt.NDArray[np.int64]:
        """The J1939 PGN of every frame's identifier (core.e2e.pgn_of on the column: PDU1
        PGNs drop the destination byte)."""
        can_id = self.can_id
        pgn = (can_id >> 8) & 0x3FFFF
        return np.where(((can_id >> 16) & 0xFF) < 0xF0, pgn & 0x3FF00, pgn)

    def frame(self, i: int) -> Frame:
        return Frame(
            float(self.t[i]),
            int(self.can_id[i]),
            self.payload(i),
            bool(self.is_extended[i]),
            bool(self.is_remote[i]),
            bool(self.is_error[i]),
        )


def _from_frames(frames: list[Frame]) -> FrameArrays:
    n = len(frames)
    data = np.zeros((n, 8), dtype=np.uint8)
    dlc = np.zeros(n, dtype=np.int64)
    for i, f in enumerate(frames):
        k = min(len(f.data), 8)
        data[i, :k] = np.frombuffer(f.data[:k], dtype=np.uint8)
        dlc[i] = len(f.data)
    return FrameArrays(
        np.array([f.t for f in frames], dtype=np.float64),
        np.array([f.can_id for f in frames], dtype=np.int64),
        data,
        dlc,
        np.array([f.is_extended for f in frames], dtype=bool),
        np.array([f.is_remote for f in frames], dtype=bool),
        np.array([f.is_error for f in frames], dtype=bool),
        [f.data for f in frames],
    )


def _parse_chunk(chunk: bytes) -> FrameArrays | None:
    """The array parser; None when the chunk has anything it does not take whole.

    It works on the chunk's bytes where they lie: the positions of the newlines,
    spaces and '#' give every field's bounds, so no Python object is made per line.
    It takes only lines of exactly `(stamp) iface id#data` (one space each, hex id of
    1-8 digits, 0-8 data bytes, a newline at the end); anything else is the line reader's.
    """
    buf = np.frombuffer(chunk, dtype=np.uint8)
    newlines = np.flatnonzero(buf == 10)
    n = len(newlines)
    if not n or newlines[-1] != len(buf) - 1:
        return None  # a cut last line: the line reader says so
    starts = np.empty(n, dtype=np.int64)
    starts[0] = 0
    starts[1:] = newlines[:-1] + 1
    if _OTHER_SPACE[buf].any():
        return None  # tabs, carriage returns...: fields as the line reader splits them
    spaces = np.flatnonzero(buf == 32)
    hashes = np.flatnonzero(buf == 35)
    if len(spaces) != 2 * n or len(hashes) != n:
        return None  # blank lines, comments, extra fields or blanks, CAN FD '##'
    s1, s2 = spaces[0::2], spaces[1::2]
    # positions are sorted: each line holds its own two spaces and '#' in this order
    if not np.all((starts + 2 < s1) & (s1 + 1 < s2) & (s2 + 1 < hashes) & (hashes < newlines)):
        return None
    if not (np.all(buf[starts] == ord("(")) and np.all(buf[s1 - 1] == ord(")"))):
        return None
    id_len = hashes - s2 - 1
    digits = newlines - hashes - 1  # hex digits of payload
    if np.any((id_len > 8) | (digits % 2 != 0) | (digits > 16)):
        return None  # odd payload, FD length, remote 'R' (odd), bad id
    nib = _HEX[buf]
    # every id and data character must be a hex digit: count the others in each stretch
    bad = np.zeros(len(buf) + 1, dtype=np.int32)
    np.cumsum(nib == 255, out=bad[1:])  # bad[i]: non-hex characters before position i
    if np.any(bad[hashes] != bad[s2 + 1]) or np.any(bad[newlines] != bad[hashes + 1]):
        return None
    t = _stamps(buf, starts + 1, s1 - 1)
    if t is None:
        return None
    raw_id = np.zeros(n, dtype=np.int64)
    for k in range(8):  # the k-th hex digit from the right of the id
        digit = nib[np.maximum(hashes - 1 - k, 0)].astype(np.int64)
        raw_id |= np.where(k < id_len, digit << (4 * k), 0)
    dlc = digits // 2
    data = np.zeros((n, 8), dtype=np.uint8)
    last = len(buf) - 1
    for b in range(8):
        hi = nib[np.minimum(hashes + 1 + 2 * b, last)]
        lo = nib[np.minimum(hashes + 2 + 2 * b, last)]
        data[:, b] = np.where(b < dlc, (hi << 4) | lo, 0)
    return FrameArrays(
        t,
        raw_id & CAN_EFF_MASK,
        data,
        dlc,
        id_len > 3,
        np.zeros(n, dtype=bool),
        (raw_id & CAN_ERR_FLAG) != 0,
    )


def _stamps(
    buf: npt.NDArray[np.uint8], first: npt.NDArray[np.int64], end: npt.NDArray[np.int64]
) -> npt.NDArray[np.float64] | None:
    """The stamps buf[first:end] of every line as float64, exactly the line reader's float().

    A stamp of digits with at most one '.' is its digits as an integer N over 10**d
    (d digits after the point): with N < 2**53 both are exact doubles, and IEEE
    division rounds their quotient correctly, which is what float() of the text
    gives. Any other stamp goes through Python's float() of the text. Lines are
    grouped by stamp length. None: not a number.
    """
    lengths = end - first
    t = np.empty(len(first), dtype=np.float64)
    for width in np.unique(lengths).tolist():
        rows = np.flatnonzero(lengths == width)
        text = buf[first[rows, None] + np.arange(width)]
        is_digit = (text >= ord("0")) & (text <= ord("9"))
        is_dot = text == ord(".")
        dots = is_dot.sum(axis=1)
        digits = width - dots  # at most 16: N stays far inside int64 while it is built
        simple = np.all(is_digit | is_dot, axis=1) & (dots <= 1) & (digits >= 1) & (digits <= 16)
        if np.all(simple):
            whole = np.zeros(len(rows), dtype=np.int64)
            for c in range(width):
                whole = np.where(is_digit[:, c], whole * 10 + (text[:, c] - ord("0")), whole)
            if np.all(whole < 2**53):
                point = np.where(dots == 1, np.argmax(is_dot, axis=1), width - 1)
                t[rows] = whole / _POW10[width - 1 - point]
                continue
        try:  # Python's float, as the line reader (numpy's parse drops trailing NULs)
            t[rows] = [float(bytes(row)) for row in text]
        except ValueError:
            return None
    return t


def read_candump_arrays(
    path: str | Path,
    chunk_bytes: int = CHUNK_BYTES,
    progress: list[int] | None = None,
    notes: list[str] | None = None,
) -> Iterator[FrameArrays]:
    """Frames of a candump -L log in file order, as arrays of up to about `chunk_bytes` of log.

    `notes`: as adapters.logfile.read_frames (a cut last line is read up to, and said).
    """
    p = Path(path)
    if not p.is_file():
        raise LogFormatError(f"{p}: no such log file")
    lineno = 1
    tail = b""
    with p.open("rb") as f:
        while True:
            block = f.read(chunk_bytes)
            if progress is not None:
                progress[0] += len(block)
            if not block:
                chunk, tail = tail, b""
            else:
                data = tail + block
                cut = data.rfind(b"\n") + 1
                if cut == 0:
                    tail = data
                    continue
                chunk, tail = data[:cut], data[cut:]
            if chunk:
                arrays = _parse_chunk(chunk)
                if arrays is None:
                    frames = list(parse_candump_lines(p, _lines(chunk), lineno, notes))
                    arrays = _from_frames(frames)
                if len(arrays):
                    yield arrays
                lineno += chunk.count(b"\n")
            if not block:
                return
