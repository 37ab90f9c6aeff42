"""Who a machine is, from its own J1939 messages: what names it in fleet analysis.

- Vehicle Identification (VI, PGN 65260): the VIN, ASCII, ended by `*`;
- Component Identification (CI, PGN 65259): make `*` model `*` serial number `*` unit `*`.

Both are longer than 8 bytes in practice, so they arrive as a BAM transport session
(J1939-21: TP.CM BAM on PGN 60416 announcing size, packets and the PGN, then TP.DT
packets on PGN 60160, sequence number and 7 bytes each); a short one may come as a
single frame. `BamAssembler` puts sessions together per source address; a session
that is broken (a packet missing, out of order, a new announcement) is dropped, not
guessed. Pure: frames in, payloads out, no clock.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Final, NamedTuple

from can_gateway.core.e2e import pgn_of
from can_gateway.core.j1939 import BAM_CONTROL, BAM_MAX_SIZE, Pgn

VEHICLE_ID: Final = 65260  # 0xFEEC
COMPONENT_ID: Final = 65259  # 0xFEEB
_IDENTITY_PGNS: Final = frozenset({VEHICLE_ID, COMPONENT_ID})
# What an identity reader needs to see: the identities and the transport that carries them.
WATCHED_PGNS: Final = _IDENTITY_PGNS | {Pgn.TP_CM, Pgn.TP_DT}
MAX_NAME_CHARS: Final = 40


class Payload(NamedTuple):
    pgn: int
    source: int
    data: bytes


@dataclass
class _Session:
    pgn: int
    size: int
    packets: int
    received: bytearray = field(default_factory=bytearray)
    next_seq: int = 1


class BamAssembler:
    """Broadcast transport sessions put together, one per source address."""

    def __init__(self, pgns: frozenset[int] = _IDENTITY_PGNS) -> None:
        self.pgns = pgns
        self._sessions: dict[int, _Session] = {}
        self.broken = 0  # sessions dropped half way

    def on_frame(self, can_id: int, data: bytes) -> Payload | None:
        """The payload a frame completes (or is, when it is a single-frame identity)."""
        pgn = pgn_of(can_id)
        source = can_id & 0xFF
        if pgn in self.pgns:
            return Payload(pgn, source, bytes(data))
        if pgn == Pgn.TP_CM and len(data) >= 8 and data[0] == BAM_CONTROL:
            announced = data[5] | data[6] << 8 | data[7] << 16
            if source in self._sessions:
                self.broken += 1
            size, packets = data[1] | data[2] << 8, data[3]
            if announced in self.pgns and 9 <= size <= BAM_MAX_SIZE and packets == -(-size // 7):
                self._sessions[source] = _Session(announced, size, packets)
            else:
                self._sessions.pop(source, None)
            return None
        if pgn == Pgn.TP_DT and len(data) >= 2:
            session = self._sessions.get(source)
            if session is None:
                return None
            if data[0] != session.next_seq:
                self.broken += 1
                del self._sessions[source]
                return None
            session.received += bytes(data[1:8])
            session.next_seq += 1
            if session.next_seq > session.packets:
                del self._sessions[source]
                return Payload(session.pgn, source, bytes(session.received[: session.size]))
        return None


def _fields(data: bytes) -> list[str]:
    """The `*`-separated ASCII fields of an identity payload (non-printables dropped)."""
    text = "".join(chr(b) for b in data if 32 <= b < 127)
    return [f.strip() for f in text.split("*")]


def machine_name(payload: Payload) -> str | None:
    """A name for the machine that sent `payload`: its VIN, or make-model-serial; None
    when the payload holds nothing usable. Only letters, digits, `-` and `_` are kept
    (the name is a folder of the fleet's Parquet output)."""
    parts = _fields(payload.data)
    if payload.pgn == VEHICLE_ID:
        words = parts[:1]
    elif payload.pgn == COMPONENT_ID:
        words = [p for p in parts[:3] if p]
    else:
        return None
    name = "-".join("".join(c for c in w if c.isalnum() or c in "-_") for w in words if w)
    name = name.strip("-")[:MAX_NAME_CHARS]
    return name or None


class IdentityCounter:
    """The identities seen in a log, counted, VIN before component identification."""

    def __init__(self) -> None:
        self.assembler = BamAssembler()
        self.vins: Counter[str] = Counter()
        self.components: Counter[str] = Counter()

    def on_frame(self, can_id: int, data: bytes) -> None:
        payload = self.assembler.on_frame(can_id, data)
        if payload is None:
            return
        name = machine_name(payload)
        if name is not None:
            (self.vins if payload.pgn == VEHICLE_ID else self.components)[name] += 1

    def name(self) -> tuple[str | None, str | None]:
        """(the machine's name or None, a note when the log names more than one)."""
        for found, what in (
            (self.vins, "vehicle identifications"),
            (self.components, "component identifications"),
        ):
            if found:
                (best, _), *others = found.most_common()
                note = (
                    f"{len(found)} different {what} in the log ({', '.join(sorted(found))}); named by the most frequent"
                    if others
                    else None
                )
                return best, note
        return None, None
