"""The values and protocols that cross the gateway's seams, in one place.

What belongs here (as python-can's `can/typechecking.py`): the typed values that
travel from bus or log to codec to pipeline to output (`Frame`, `FaultCode`),
and the protocols the pipeline asks of its collaborators. Nothing that decides
anything: no rules, no state, no I/O. Every other module imports these names
from here, so each fact (a fault's name and DBC value, a frame's fields) is
written once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

if TYPE_CHECKING:
    from can_gateway.core.plausibility import MessageSpec


class FaultCode(IntEnum):
    """Why a decision is not a plain phase: the DBC's `FaultCode` values of `GW_PhaseCommand`
    (dbc/wheel_loader.dbc) and, lower-case, the `fault` names of the decisions contract.

    What each is as a J1939 DTC (SPN, FMI, lamp), or that it is none, is
    `core.j1939.FAULT_DTCS`: a new value needs its entry there.
    """

    NONE = 0
    INPUT_TIMEOUT = 1
    INPUT_INVALID = 2
    MODEL_FAULT = 3
    BUS_FAULT = 4
    LOW_CONFIDENCE = 5
    STARTING = 6
    OUT_OF_DISTRIBUTION = 7
    # The gateway lost its J1939 address to a node with a lower NAME (core/j1939.py):
    # it sends no command until it holds an address again.
    ADDRESS_LOST = 8

    @property
    def label(self) -> str:
        """The decisions-JSONL name: `input_timeout`, `out_of_distribution`, ..."""
        return _LABELS[self]

    @classmethod
    def from_label(cls, label: str) -> FaultCode:
        """The code of a decisions-JSONL name; KeyError for a name that is none."""
        return _BY_LABEL[label]


_LABELS = {code: code.name.lower() for code in FaultCode}
_BY_LABEL = {label: code for code, label in _LABELS.items()}


@dataclass(frozen=True, slots=True)
class Event:
    """Something worth telling the operator (a bus fault, a clock step, a model error), at
    `t` on the frames' clock: the pipeline queues them, the service logs them, replay prints
    them."""

    t: float
    name: str
    detail: dict[str, Any]


_DECISION_KEYS = frozenset(
    {"t", "phase", "raw_phase", "confidence", "regen", "fault", "recovered_kj"}
)


class Decision(NamedTuple):
    """One 50 Hz decision: the decisions contract (DESIGN.md), one JSON Lines object each.

    `t` is the sample decided (seconds, the log's clock), `phase` after the supervisor,
    `raw_phase` the model's arg-max, `fault` a FaultCode label or None. The product's code
    reads the fields; `d["phase"]` reads the same field by its JSON key, for code that
    handles decisions and their parsed lines alike.
    """

    t: float
    phase: str
    raw_phase: str | None
    confidence: float
    regen: bool
    fault: str | None
    recovered_kj: float = 0.0

    def line(self) -> str:
        """The decisions-JSONL line, formatted without json.dumps (once per sample)."""
        raw = self.raw_phase
        fault = self.fault
        return (
            f'{{"t": {self.t:.6f}, "phase": "{self.phase}", '
            f'"raw_phase": {"null" if raw is None else chr(34) + raw + chr(34)}, '
            f'"confidence": {self.confidence:.4f}, "regen": {"true" if self.regen else "false"}, '
            f'"fault": {"null" if fault is None else chr(34) + fault + chr(34)}, '
            f'"recovered_kj": {self.recovered_kj:.2f}}}\n'
        )

    def __getitem__(self, key: Any) -> Any:
        """A field by its JSON key (`d["phase"]`), or by position as any tuple."""
        if isinstance(key, str):
            if key not in _DECISION_KEYS:
                raise KeyError(key)
            return getattr(self, key)
        return tuple.__getitem__(self, key)


class Frame(NamedTuple):
    """One CAN frame as received (bus or log): the stamp in seconds on the source's clock."""

    t: float
    can_id: int
    data: bytes
    is_extended: bool = True
    is_remote: bool = False
    is_error: bool = False


class CheckedFrame(NamedTuple):
    """What a reader of arrays found a frame to be: an intact, plausible machine message,
    the next of its message after the last one the pipeline took (replay/arrays.py).
    The pipeline books it without decoding it again while its message is steady."""

    t: float
    message: str
    counter: int
    values: dict[str, float]
    previous_t: float  # the stamp of that message's previous frame


# --------------------------------------------------------------------------- codec results
class RejectReason(StrEnum):
    UNKNOWN_ID = "unknown_id"
    NOT_EXTENDED = "not_extended"
    REMOTE_FRAME = "remote_frame"
    ERROR_FRAME = "error_frame"
    WRONG_LENGTH = "wrong_length"
    BAD_CRC = "bad_crc"
    DECODE_ERROR = "decode_error"
    OUT_OF_RANGE = "out_of_range"
    NOT_FINITE = "not_finite"
    SOURCE_ADDRESS = "source_address"


class _DecodedFields(NamedTuple):
    message: str
    values: dict[str, float]
    counter: int
    source_address: int


class Decoded(_DecodedFields):
    """A frame that passed length, CRC and range checks.

    A NamedTuple (immutable, built without a setattr per field): one per received frame.
    """

    __slots__ = ()


@dataclass(frozen=True, slots=True)
class Rejected:
    reason: RejectReason
    message: str | None = None
    detail: str = ""


# --------------------------------------------------------------------------- message layouts
@dataclass(frozen=True, slots=True)
class SignalLayout:
    name: str
    start: int
    mask: int
    sign_bit: int  # 0 when unsigned
    scale: float
    offset: float
    minimum: float
    maximum: float


@dataclass(frozen=True, slots=True)
class MessageLayout:
    name: str
    length: int
    pgn: int
    signals: tuple[SignalLayout, ...]  # without Counter and Checksum
    raw_signals: tuple[SignalLayout, ...]  # all signals, for encoding
    padding: int  # bits no signal uses; cantools (padding=True) sends them as 1
    crc_start: int  # CRC register after the two PGN bytes (they never change per message)


# --------------------------------------------------------------------------- codecs
class FrameCodec(Protocol):
    """What the pipeline asks of a codec (codec/dbc.Codec, its precompiled codec/fast.FastCodec,
    an integrator's codec/mapped.MappedCodec).

    `decode` never raises: a frame comes back with its values or with the reason it
    was rejected. `encode` raises ValueError or KeyError for values it cannot send.
    """

    @property
    def path(self) -> Path:
        """The database file, for messages to the user."""
        ...

    @property
    def machine_messages(self) -> tuple[str, ...]:
        """The messages that carry the model's inputs."""
        ...

    def decode(
        self,
        can_id: int,
        data: bytes | bytearray,
        *,
        is_extended: bool = True,
        is_remote: bool = False,
        is_error: bool = False,
    ) -> Decoded | Rejected: ...

    def encode(
        self, name: str, values: dict[str, float], counter: int, frame_id: int | None = None
    ) -> bytes: ...

    def frame_id(self, name: str, source_address: int | None = None) -> int: ...

    def message_specs(self) -> dict[str, MessageSpec]:
        """The input monitor's table: each machine message's signals, limits, cycle, timeout."""
        ...

    def gateway_messages(self) -> tuple[str, ...]:
        """The messages the database says the gateway sends."""
        ...

    def check_inputs(self, signals: Sequence[str]) -> None:
        """ValueError unless every one of the model's input `signals` is in a machine message."""
        ...

    def layout(self, name: str) -> MessageLayout | None:
        """A message's precompiled layout for array decoding; None: decoded frame by frame."""
        ...
