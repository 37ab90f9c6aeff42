"""cantools adapter: encode and decode the DBC's messages with E2E protection.

Decoding never raises: every frame comes back either with its values or with
the reason it was rejected, so the caller can count rejections by reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from can_gateway.core import e2e
from can_gateway.core.contracts import (
    Decoded,
    MessageLayout,
    Rejected,
    RejectReason,
)
from can_gateway.core.plausibility import MessageSpec, default_message_specs
from can_gateway.core.signals import MACHINE_MESSAGES, SIGNAL_MESSAGE
from can_gateway.paths import default_dbc

E2E_SIGNALS = ("Counter", "Checksum", "MessageCounter", "MessageChecksum")
# A message with these signals is a J1939-71 one (TSC1): its counter and checksum sit in
# byte 8 and cover the whole 29-bit identifier (core.e2e.protect_j1939_71), not the contract's.
J1939_71_SIGNALS = frozenset({"MessageCounter", "MessageChecksum"})


def is_j1939_71(message: Message) -> bool:
    return {s.name for s in message.signals} >= J1939_71_SIGNALS


GATEWAY_NODE = "Gateway"  # the gateway's node name in a DBC


def gateway_messages(db: Database) -> tuple[str, ...]:
    """The messages `db` says the gateway node sends."""
    return tuple(m.name for m in db.messages if GATEWAY_NODE in (m.senders or []))


def encode_strict(message: Message, data: dict[str, float]) -> bytes:
    """cantools' strict encoding of one message; a value it cannot send is a ValueError.

    cantools says so with its own EncodeError, which is no ValueError; the codecs'
    contract (core.contracts.FrameCodec) and the command encoder that relies on it say
    ValueError or KeyError.
    """
    try:
        return bytes(message.encode(data, scaling=True, padding=True, strict=True))
    except cantools.database.errors.EncodeError as exc:
        raise ValueError(str(exc)) from exc


class Codec:
    """Encodes and decodes the messages of one DBC, matched by J1939 PGN."""

    def __init__(self, dbc_path: str | Path | None = None) -> None:
        path = Path(dbc_path) if dbc_path is not None else default_dbc()
        db = cantools.database.load_file(str(path))
        if not isinstance(db, Database):
            raise ValueError(f"{path} is not a CAN database")
        self.path = path
        self.db: Database = db
        self._by_name: dict[str, Message] = {m.name: m for m in db.messages}
        self._by_pgn: dict[int, Message] = {}
        for message in db.messages:
            if message.is_extended_frame:
                self._by_pgn[e2e.pgn_of(message.frame_id)] = message

    # -- FrameCodec (core/contracts.py) -------------------------------------
    machine_messages: tuple[str, ...] = MACHINE_MESSAGES

    def message_specs(self) -> dict[str, MessageSpec]:
        return default_message_specs()

    def gateway_messages(self) -> tuple[str, ...]:
        return gateway_messages(self.db)

    def check_inputs(self, signals: Sequence[str]) -> None:
        for name in signals:  # the model's inputs must be where the DBC contract says
            message = SIGNAL_MESSAGE[name]
            try:
                signal_names = {sig.name for sig in self.message(message).signals}
            except KeyError:
                raise ValueError(f"the DBC {self.path} has no message {message}") from None
            if name not in signal_names:
                raise ValueError(f"the DBC {self.path} has no signal {name} in {message}")

    def layout(self, name: str) -> MessageLayout | None:
        return None  # cantools decodes every message frame by frame (FastCodec has layouts)

    # -- the database ---------------------------------------------------------
    def message(self, name: str) -> Message:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"message {name!r} is not in {self.path}") from None

    def pgn(self, name: str) -> int:
        return e2e.pgn_of(self.message(name).frame_id)

    def frame_id(self, name: str, source_address: int | None = None) -> int:
        frame_id = self.message(name).frame_id
        if source_address is not None:
            frame_id = (frame_id & ~0xFF) | (source_address & 0xFF)
        return frame_id

    def encode(
        self, name: str, values: dict[str, float], counter: int, frame_id: int | None = None
    ) -> bytes:
        """Encode physical values (strictly inside the DBC ranges) plus counter and CRC.

        A J1939-71 message gets its own counter and checksum, computed over the
        identifier it is sent with (`frame_id`, default the DBC's).
        """
        message = self.message(name)
        if is_j1939_71(message):
            return self.encode_message(message, values, counter, frame_id)
        data = dict(values)
        data["Counter"] = counter
        data["Checksum"] = 0
        payload = encode_strict(message, data)
        return e2e.protect(self.pgn(name), bytearray(payload), counter)

    @staticmethod
    def encode_message(
        message: Message, values: dict[str, float], counter: int, frame_id: int | None = None
    ) -> bytes:
        """A J1939-71 message (TSC1): values, then its counter and checksum over `frame_id`."""
        if not is_j1939_71(message):
            raise ValueError(f"{message.name} has no MessageCounter and MessageChecksum")
        data = dict(values)
        data["MessageCounter"] = counter
        data["MessageChecksum"] = 0
        payload = encode_strict(message, data)
        can_id = frame_id if frame_id is not None else message.frame_id
        return e2e.protect_j1939_71(can_id, bytearray(payload), counter)

    def message_for_id(self, can_id: int) -> Message | None:
        return self._by_pgn.get(e2e.pgn_of(can_id))

    def decode(
        self,
        can_id: int,
        data: bytes | bytearray,
        *,
        is_extended: bool = True,
        is_remote: bool = False,
        is_error: bool = False,
    ) -> Decoded | Rejected:
        if is_error:
            return Rejected(RejectReason.ERROR_FRAME)
        if not is_extended:
            return Rejected(RejectReason.NOT_EXTENDED)
        message = self.message_for_id(can_id)
        if message is None:
            return Rejected(RejectReason.UNKNOWN_ID, detail=f"{can_id:#x}")
        if is_remote:
            return Rejected(RejectReason.REMOTE_FRAME, message.name)
        if len(data) != message.length:
            return Rejected(RejectReason.WRONG_LENGTH, message.name, f"{len(data)} bytes")
        j1939_71 = is_j1939_71(message)
        if not (
            e2e.j1939_71_ok(can_id, data) if j1939_71 else e2e.checksum_ok(e2e.pgn_of(can_id), data)
        ):
            return Rejected(RejectReason.BAD_CRC, message.name)
        try:
            raw = message.decode(
                bytes(data),
                decode_choices=False,
                scaling=True,
                allow_truncated=False,
                allow_excess=False,
            )
        except Exception as exc:  # cantools raises several types; all mean "undecodable"
            return Rejected(RejectReason.DECODE_ERROR, message.name, str(exc))
        if not isinstance(raw, dict):  # multiplexed containers are not part of this contract
            return Rejected(RejectReason.DECODE_ERROR, message.name, "container message")
        values: dict[str, float] = {}
        for signal in message.signals:
            if signal.name in E2E_SIGNALS:
                continue
            value = float(raw[signal.name])  # type: ignore[arg-type]  # decode_choices=False: numbers only
            if not math.isfinite(value):
                return Rejected(RejectReason.NOT_FINITE, message.name, signal.name)
            if (signal.minimum is not None and value < signal.minimum) or (
                signal.maximum is not None and value > signal.maximum
            ):
                return Rejected(RejectReason.OUT_OF_RANGE, message.name, f"{signal.name}={value}")
            values[signal.name] = value
        counter = data[e2e.J1939_71_BYTE] & 0x0F if j1939_71 else e2e.read_counter(data)
        return Decoded(message.name, values, counter, e2e.source_address_of(can_id))
