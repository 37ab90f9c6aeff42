"""The gateway's own J1939 node: address claim, requests, acknowledgements, DM1/DM2.

What belongs here: the 64-bit NAME (J1939-81), the 29-bit identifier arithmetic, the
address-claim state machine (its states and its transition table), the answers to
Requests (J1939-21: Address Claimed, Software and ECU Identification, DM1, DM2, and a
NACK for what is not supported), BAM transport of payloads over 8 bytes, and the
diagnostic messages (J1939-73): the one table that maps each gateway `FaultCode` to its
SPN, FMI and lamp, the occurrence counts and the DM1/DM2 encoding. What does not: I/O of
any kind, python-can, a clock (time is the `t` argument of every call, in seconds, the
same clock as the frames), logging and metrics (the caller drains `events()` and reads
`counters()`), and the decision of what the gateway's faults are (the caller hands them
over with `set_faults`; only ADDRESS_LOST is the node's own).

How a caller drives it (the service and replay alike, one frame and one tick at a time):

    node = J1939Node(NodeConfig(name=Name(identity_number=42), preferred_address=0x80,
                                software_version="can-gateway 0.1.0"))
    send(node.start(t))                      # Address Claimed for the preferred address
    for each received 29-bit frame: send(node.on_frame(t, can_id, data))
    every tick (20 ms; at least every 50 ms): send(node.poll(t))
    when the gateway's faults change (or every tick): send(node.set_faults(t, faults))
    commands (GW_PhaseCommand, TSC1) only while node.may_send_commands, from node.address

Every call returns the frames to send now, in order, as `TxFrame(can_id, data)`.

The claim (J1939-81), as the transition table `CLAIM_TRANSITIONS` says:

- `start` sends Address Claimed for the preferred address (CLAIMING). Nothing but network
  management leaves the node until the claim stands: `CLAIM_WAIT_S` (250 ms) after the
  Address Claimed that opened the claim, without a contender that won (CLAIMED). Only then
  `may_send_commands` is true. Re-sending the claim (to a Request, or to a contender the
  node beat) does not open a new claim and does not restart the wait.
- A contending Address Claimed for the node's address: the lower NAME (as a 64-bit
  integer) wins. The node wins: it re-sends its claim and keeps the address. It loses:
  an arbitrary-address-capable node claims the next address of its range that no other
  node was seen claiming (CLAIMING again, a new 250 ms wait); otherwise, or with no free
  address left, it sends Cannot Claim Address (Address Claimed from the null address 254
  with its NAME) and is CANNOT_CLAIM: no commands, no answers, no DM1; to a global Request
  for Address Claimed it answers Cannot Claim after a pseudo-random delay of 0-153 ms
  (derived from the NAME, so the node stays deterministic). `start` again re-claims.
- Losing the address is recorded as an event (`ADDRESS_LOST`, then `ADDRESS_CHANGED` or
  `CANNOT_CLAIM`) and as the fault `FaultCode.ADDRESS_LOST`, active while the node is
  CANNOT_CLAIM or sits at an address other than its preferred one.
- An Address Claimed carrying the node's own NAME is its own frame echoed back (SocketCAN
  loopback) and is ignored.

Requests (J1939-21), global or to the node's address: Address Claimed is answered while
CLAIMING or CLAIMED (and from the null source too); Software Identification, ECU
Identification, DM1 and DM2 are answered once the claim stands; any other PGN gets a NACK
(Acknowledgment, control byte 1) when the request was destination-specific and silence
when it was global. Requests to other addresses, requests from the null address for
anything but Address Claimed, and everything while the claim is still pending (except
Address Claimed) get no answer. Answers over 8 bytes go out as BAM to global (TP.CM BAM,
then TP.DT packets `BAM_PACKET_GAP_S` apart, one session at a time, the rest queued);
a destination-specific request is answered by BAM too (connection-mode RTS/CTS to the
requester is not implemented).

DM1 (J1939-73), while the claim stands and `NodeConfig.dm1` is on: once a second, and at
once when a DTC becomes active or inactive, except that a DTC whose change already sent
a DM1 less than a second ago waits for the next periodic one (J1939-73's one state change
per DTC per second). An empty DM1 (lamps off, SPN 0, FMI 0, OC 0) when nothing is active.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from types import MappingProxyType
from typing import Final, NamedTuple

from can_gateway.core.contracts import FaultCode


def _check_range(what: str, value: int, low: int, high: int) -> None:
    if not low <= value <= high:
        raise ValueError(f"{what} {value} is outside {low}..{high}")


def _check_text(what: str, text: str) -> None:
    if not text.isascii() or "*" in text:
        raise ValueError(f"{what} {text!r} must be ASCII without '*' (the field delimiter)")


# --- addresses, PGNs, timing -------------------------------------------------------------

NULL_ADDRESS: Final = 254  # "no address": the source of Cannot Claim and of unclaimed nodes
GLOBAL_ADDRESS: Final = 255  # destination "all nodes"
MAX_CLAIMABLE_ADDRESS: Final = 253
DEFAULT_ADDRESS_RANGE: Final = (128, 247)  # J1939 self-configurable addresses

CLAIM_WAIT_S: Final = 0.25  # a claim stands after this long without a winning contender
DM1_PERIOD_S: Final = 1.0
BAM_PACKET_GAP_S: Final = 0.05  # J1939-21 allows 50-200 ms between BAM packets
CANNOT_CLAIM_MAX_DELAY_MS: Final = 153  # J1939-81 pseudo-random delay of a Cannot Claim

DEFAULT_PRIORITY: Final = 6  # Address Claimed, Request, Acknowledgment, DM1, identification
TRANSPORT_PRIORITY: Final = 7  # TP.CM, TP.DT

NACK: Final = 1  # Acknowledgment control byte: negative acknowledgement
BAM_CONTROL: Final = 32  # TP.CM control byte: Broadcast Announce Message
BAM_MAX_SIZE: Final = 1785  # 255 packets of 7 bytes
PAD: Final = 0xFF
# Deadlines are met within this much (s): 1.1 + 0.05 is a hair above 1.15 in binary floats,
# and a poll exactly on the 50 ms grid must not wait a whole tick for it.
TIME_TOLERANCE_S: Final = 1e-9


class Pgn(IntEnum):
    """Parameter group numbers the node sends or answers."""

    ACKNOWLEDGMENT = 59392  # 0xE800, J1939-21
    REQUEST = 59904  # 0xEA00, J1939-21
    TP_DT = 60160  # 0xEB00, transport data transfer
    TP_CM = 60416  # 0xEC00, transport connection management
    ADDRESS_CLAIMED = 60928  # 0xEE00, J1939-81 (also Cannot Claim, from address 254)
    ECU_ID = 64965  # 0xFDC5, ECU Identification Information
    DM1 = 65226  # 0xFECA, active diagnostic trouble codes
    DM2 = 65227  # 0xFECB, previously active diagnostic trouble codes
    SOFTWARE_ID = 65242  # 0xFEDA, Software Identification


# Requests the node answers once its claim stands (Address Claimed is answered earlier).
ANSWERED_PGNS: Final = frozenset({Pgn.SOFTWARE_ID, Pgn.ECU_ID, Pgn.DM1, Pgn.DM2})

# --- 29-bit identifiers ------------------------------------------------------------------


class J1939Id(NamedTuple):
    """A 29-bit identifier taken apart. `pgn` of a PDU1 message has its low byte 0 and the
    destination apart; a PDU2 message's destination is GLOBAL_ADDRESS."""

    priority: int
    pgn: int
    destination: int
    source: int


def is_pdu1(pgn: int) -> bool:
    """PDU1 (PF < 240): the low byte of the identifier's PGN field is a destination."""
    return ((pgn >> 8) & 0xFF) < 240


def make_id(
    pgn: int, source: int, destination: int = GLOBAL_ADDRESS, priority: int = DEFAULT_PRIORITY
) -> int:
    """The 29-bit identifier of `pgn` from `source` to `destination` (PDU1 only; a PDU2
    message goes to all, so its destination must be GLOBAL_ADDRESS)."""
    _check_range("priority", priority, 0, 7)
    _check_range("pgn", pgn, 0, 0x3FFFF)
    _check_range("source", source, 0, 0xFF)
    _check_range("destination", destination, 0, 0xFF)
    if is_pdu1(pgn):
        if pgn & 0xFF:
            raise ValueError(f"PDU1 PGN {pgn:#x} must have a low byte of 0 (the destination)")
        pgn |= destination
    elif destination != GLOBAL_ADDRESS:
        raise ValueError(f"PDU2 PGN {pgn:#x} cannot go to destination {destination:#x}")
    return (priority << 26) | (pgn << 8) | source


def parse_id(can_id: int) -> J1939Id:
    """Take a 29-bit identifier apart (ValueError outside 0..2**29-1)."""
    _check_range("can_id", can_id, 0, (1 << 29) - 1)
    pgn = (can_id >> 8) & 0x3FFFF
    destination = GLOBAL_ADDRESS
    if is_pdu1(pgn):
        destination = pgn & 0xFF
        pgn &= 0x3FF00
    return J1939Id((can_id >> 26) & 0x7, pgn, destination, can_id & 0xFF)


class TxFrame(NamedTuple):
    """One frame for the caller to send: 29-bit identifier, 8 data bytes."""

    can_id: int
    data: bytes


# --- NAME (J1939-81) ---------------------------------------------------------------------

# (field, first bit, width) of the 64-bit NAME, least significant first: the one layout
# that to_int, from_int and the range checks share.
NAME_LAYOUT: Final = (
    ("identity_number", 0, 21),
    ("manufacturer_code", 21, 11),
    ("ecu_instance", 32, 3),
    ("function_instance", 35, 5),
    ("function", 40, 8),
    ("reserved", 48, 1),
    ("vehicle_system", 49, 7),
    ("vehicle_system_instance", 56, 4),
    ("industry_group", 60, 3),
    ("arbitrary_address_capable", 63, 1),
)

INDUSTRY_GROUP_CONSTRUCTION: Final = 2
FUNCTION_MANAGEMENT_COMPUTER: Final = 30  # industry-group independent function code


@dataclass(frozen=True)
class Name:
    """The 64-bit J1939 NAME. Of two nodes claiming one address the lower `to_int()` wins.

    The defaults are placeholders except the industry group (2, construction): an
    integrator sets the manufacturer code SAE assigned and a unique identity number.
    """

    identity_number: int = 0
    manufacturer_code: int = 0
    ecu_instance: int = 0
    function_instance: int = 0
    function: int = FUNCTION_MANAGEMENT_COMPUTER
    reserved: int = 0
    vehicle_system: int = 0
    vehicle_system_instance: int = 0
    industry_group: int = INDUSTRY_GROUP_CONSTRUCTION
    arbitrary_address_capable: bool = True

    def __post_init__(self) -> None:
        for key, _, width in NAME_LAYOUT:
            value = getattr(self, key)
            if key == "arbitrary_address_capable":
                if not isinstance(value, bool):
                    raise ValueError(f"Name.{key} must be a bool, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"Name.{key} must be an int, got {value!r}")
            _check_range(f"Name.{key}", value, 0, (1 << width) - 1)

    def to_int(self) -> int:
        value = 0
        for key, shift, _ in NAME_LAYOUT:
            value |= int(getattr(self, key)) << shift
        return value

    @classmethod
    def from_int(cls, value: int) -> Name:
        _check_range("NAME", value, 0, (1 << 64) - 1)
        fields = {f: (value >> shift) & ((1 << width) - 1) for f, shift, width in NAME_LAYOUT}
        capable = bool(fields.pop("arbitrary_address_capable"))
        return cls(**fields, arbitrary_address_capable=capable)

    def to_bytes(self) -> bytes:
        """The 8 data bytes of Address Claimed: the NAME little-endian."""
        return self.to_int().to_bytes(8, "little")

    @classmethod
    def from_bytes(cls, data: bytes | bytearray | memoryview) -> Name:
        if len(data) != 8:
            raise ValueError(f"a NAME is 8 bytes, got {len(data)}")
        return cls.from_int(int.from_bytes(bytes(data), "little"))


# --- diagnostics (J1939-73) --------------------------------------------------------------


class Lamp(Enum):
    """DM1/DM2 lamps; the value is the bit position of the lamp's 2 bits in byte 1."""

    MALFUNCTION = 6  # MIL: emissions related; the gateway never lights it
    RED_STOP = 4  # stop the machine now; never for the gateway (its faults only stop regen)
    AMBER_WARNING = 2  # a fault the machine can keep working with
    PROTECT = 0  # a non-electronic subsystem


class DtcSpec(NamedTuple):
    """What a gateway fault is on the bus: SPN, FMI and the lamp it lights (None: none)."""

    spn: int
    fmi: int
    lamp: Lamp | None
    meaning: str


# Manufacturer-assigned SPNs (J1939 leaves 520192-524287 to the manufacturer): one SPN per
# part of the gateway that fails, the FMI says how it failed.
SPN_MACHINE_INPUTS: Final = 520192  # the machine messages the model reads (WL_*)
SPN_PHASE_MODEL: Final = 520193  # the phase model and its runtime
SPN_CAN_INTERFACE: Final = 520194  # the gateway's CAN controller and the frames it receives
SPN_INPUT_ENVELOPE: Final = 520195  # the inputs against the envelope the model was trained on
SPN_SOURCE_ADDRESS: Final = 520196  # the gateway's own J1939 address
PROPRIETARY_SPN_RANGE: Final = (520192, 524287)

# The one table from gateway fault to DTC. Every FaultCode has an entry (None: not a
# DTC), so a new FaultCode needs a decision here; the docs' table is this one.
# Lamps: amber where the gateway cannot do its job (no regeneration, no commands), none for
# out of distribution: the machine is doing something the model was not trained on, which
# is worth a DTC for service and telematics, not a light for the operator.
FAULT_DTCS: Final[Mapping[FaultCode, DtcSpec | None]] = MappingProxyType(
    {
        FaultCode.NONE: None,
        # FMI 9 abnormal update rate: an input message stopped arriving in time.
        FaultCode.INPUT_TIMEOUT: DtcSpec(
            SPN_MACHINE_INPUTS, 9, Lamp.AMBER_WARNING, "machine input message timed out"
        ),
        # FMI 2 data erratic, intermittent or incorrect: bad counter, CRC or implausible value.
        FaultCode.INPUT_INVALID: DtcSpec(
            SPN_MACHINE_INPUTS, 2, Lamp.AMBER_WARNING, "machine input invalid (E2E, range)"
        ),
        # FMI 12 bad intelligent device or component: the model gave unusable output.
        FaultCode.MODEL_FAULT: DtcSpec(
            SPN_PHASE_MODEL, 12, Lamp.AMBER_WARNING, "phase model output unusable"
        ),
        # FMI 19 received network data in error: error frames, controller error states.
        FaultCode.BUS_FAULT: DtcSpec(
            SPN_CAN_INTERFACE, 19, Lamp.AMBER_WARNING, "CAN bus errors on received data"
        ),
        # Normal operation, not faults: the model unsure at a phase boundary, the window
        # filling after start. They stay in FaultCode (GW_PhaseCommand) and out of DM1.
        FaultCode.LOW_CONFIDENCE: None,
        FaultCode.STARTING: None,
        # FMI 31 condition exists: the SPN names the condition (inputs outside the envelope).
        FaultCode.OUT_OF_DISTRIBUTION: DtcSpec(
            SPN_INPUT_ENVELOPE, 31, None, "inputs outside the model's training envelope"
        ),
        # FMI 31 condition exists: the preferred address was lost to a lower NAME.
        FaultCode.ADDRESS_LOST: DtcSpec(
            SPN_SOURCE_ADDRESS, 31, Lamp.AMBER_WARNING, "J1939 address lost to another node"
        ),
    }
)

MAX_OCCURRENCE_COUNT: Final = 126  # 127 means "not available"


class Dtc(NamedTuple):
    """One diagnostic trouble code as DM1/DM2 carry it."""

    spn: int
    fmi: int
    occurrences: int


def encode_dtc(dtc: Dtc) -> bytes:
    """4 bytes: SPN low 16 bits, then SPN bits 18-16 in bits 8-6 of byte 3 with the FMI in
    bits 5-1, then the conversion method bit (0) and the occurrence count (7 bits)."""
    _check_range("SPN", dtc.spn, 0, (1 << 19) - 1)
    _check_range("FMI", dtc.fmi, 0, 31)
    _check_range("occurrence count", dtc.occurrences, 0, 127)
    return bytes(
        (
            dtc.spn & 0xFF,
            (dtc.spn >> 8) & 0xFF,
            ((dtc.spn >> 16) & 0x7) << 5 | dtc.fmi,
            dtc.occurrences & 0x7F,  # CM bit 8 = 0
        )
    )


def encode_diagnostic(lamps: Iterable[Lamp], dtcs: Sequence[Dtc]) -> bytes:
    """A DM1 or DM2 payload: lamp status, flash byte (0xFF: do not flash), the DTCs, or one
    all-zero DTC when there are none; padded with 0xFF to 8 bytes when shorter."""
    status = 0
    for lamp in lamps:
        status |= 0b01 << lamp.value
    body = b"".join(encode_dtc(d) for d in dtcs) if dtcs else encode_dtc(Dtc(0, 0, 0))
    payload = bytes((status, 0xFF)) + body
    return payload.ljust(8, bytes((PAD,)))


# --- identification ----------------------------------------------------------------------


@dataclass(frozen=True)
class EcuIdentification:
    """The fields of ECU Identification Information (PGN 64965), in the order sent."""

    part_number: str = ""
    serial_number: str = ""
    location: str = ""
    ecu_type: str = ""
    manufacturer: str = ""

    def __post_init__(self) -> None:
        for key in ("part_number", "serial_number", "location", "ecu_type", "manufacturer"):
            _check_text(f"EcuIdentification.{key}", getattr(self, key))

    def payload(self) -> bytes:
        """part number*serial*location*type*manufacturer* (ASCII)."""
        fields = (self.part_number, self.serial_number, self.location, self.ecu_type)
        return b"".join(f.encode("ascii") + b"*" for f in (*fields, self.manufacturer))


def software_id_payload(version: str) -> bytes:
    """Software Identification (PGN 65242): the number of fields (1), then `version*`."""
    _check_text("software version", version)
    return bytes((1,)) + version.encode("ascii") + b"*"


# --- the claim state machine -------------------------------------------------------------


class ClaimState(Enum):
    UNCLAIMED = "unclaimed"  # not started: sends nothing
    CLAIMING = "claiming"  # Address Claimed sent, waiting CLAIM_WAIT_S for contenders
    CLAIMED = "claimed"  # the claim stands: commands, answers and DM1 may go out
    CANNOT_CLAIM = "cannot_claim"  # no address: only Cannot Claim, to a Request for it


class ClaimInput(Enum):
    START = "start"  # start(): claim the preferred address
    WAIT_OVER = "wait_over"  # CLAIM_WAIT_S passed since the claim opened
    WON = "won"  # a contender for our address had a higher NAME: claim re-sent
    LOST_MOVED = "lost_moved"  # a lower NAME took our address; claiming a free one
    LOST_NO_ADDRESS = "lost_no_address"  # ... and no address to move to (or not capable)


CLAIM_TRANSITIONS: Final[Mapping[tuple[ClaimState, ClaimInput], ClaimState]] = MappingProxyType(
    {
        (ClaimState.UNCLAIMED, ClaimInput.START): ClaimState.CLAIMING,
        (ClaimState.CLAIMING, ClaimInput.START): ClaimState.CLAIMING,
        (ClaimState.CLAIMED, ClaimInput.START): ClaimState.CLAIMING,
        (ClaimState.CANNOT_CLAIM, ClaimInput.START): ClaimState.CLAIMING,
        (ClaimState.CLAIMING, ClaimInput.WAIT_OVER): ClaimState.CLAIMED,
        (ClaimState.CLAIMING, ClaimInput.WON): ClaimState.CLAIMING,
        (ClaimState.CLAIMED, ClaimInput.WON): ClaimState.CLAIMED,
        (ClaimState.CLAIMING, ClaimInput.LOST_MOVED): ClaimState.CLAIMING,
        (ClaimState.CLAIMED, ClaimInput.LOST_MOVED): ClaimState.CLAIMING,
        (ClaimState.CLAIMING, ClaimInput.LOST_NO_ADDRESS): ClaimState.CANNOT_CLAIM,
        (ClaimState.CLAIMED, ClaimInput.LOST_NO_ADDRESS): ClaimState.CANNOT_CLAIM,
    }
)

HOLDING_STATES: Final = frozenset({ClaimState.CLAIMING, ClaimState.CLAIMED})


class NodeEventKind(Enum):
    CLAIMING = "claiming"  # Address Claimed sent for a new address (start or move)
    CLAIM_STANDS = "claim_stands"  # CLAIM_WAIT_S without a winner: commands may go out
    CONTENTION_WON = "contention_won"  # a higher NAME claimed our address; we kept it
    ADDRESS_LOST = "address_lost"  # a lower NAME claimed our address
    ADDRESS_CHANGED = "address_changed"  # now claiming another address (after a loss)
    CANNOT_CLAIM = "cannot_claim"  # no address: Cannot Claim sent, commands stop


class NodeEvent(NamedTuple):
    """What happened to the claim, for the caller's log and metrics. `address`: the address
    the event is about (the lost one for ADDRESS_LOST, the new one for ADDRESS_CHANGED);
    `contender`: the other node's NAME in a contention."""

    t: float
    kind: NodeEventKind
    address: int | None
    contender: Name | None = None


MAX_EVENTS: Final = 256  # undrained events beyond this are dropped and counted
MAX_QUEUED_TRANSFERS: Final = 8  # BAM answers waiting for the session before them


@dataclass(frozen=True)
class NodeConfig:
    """Everything the node needs, fixed at construction (config.j1939_node_config builds it
    from the settings)."""

    name: Name
    preferred_address: int
    software_version: str
    address_range: tuple[int, int] = DEFAULT_ADDRESS_RANGE
    dm1: bool = True  # broadcast DM1 once a second and on change (requests are answered anyway)
    ecu: EcuIdentification = field(default_factory=EcuIdentification)

    def __post_init__(self) -> None:
        _check_range("preferred_address", self.preferred_address, 0, MAX_CLAIMABLE_ADDRESS)
        low, high = self.address_range
        _check_range("address_range minimum", low, 0, MAX_CLAIMABLE_ADDRESS)
        _check_range("address_range maximum", high, 0, MAX_CLAIMABLE_ADDRESS)
        if low > high:
            raise ValueError(f"address_range minimum {low} is above its maximum {high}")
        software_id_payload(self.software_version)  # checks the text
        for payload in (software_id_payload(self.software_version), self.ecu.payload()):
            if len(payload) > BAM_MAX_SIZE:
                raise ValueError(f"identification of {len(payload)} bytes exceeds {BAM_MAX_SIZE}")


class _Transfer:
    """One BAM session in progress: what is sent and when the next packet is due."""

    __slots__ = ("pgn", "payload", "packets", "next_sequence", "due")

    def __init__(self, pgn: int, payload: bytes, due: float) -> None:
        self.pgn = pgn
        self.payload = payload
        self.packets = (len(payload) + 6) // 7
        self.next_sequence = 1
        self.due = due


class J1939Node:
    """The gateway's J1939 node (see the module header for the rules)."""

    def __init__(self, config: NodeConfig) -> None:
        self.config = config
        self._name_int = config.name.to_int()
        self._claim_frame_data = config.name.to_bytes()
        self._cannot_claim_delay_s = (self._name_int % (CANNOT_CLAIM_MAX_DELAY_MS + 1)) / 1000
        self._state = ClaimState.UNCLAIMED
        self._address: int | None = None
        self._claim_opened_t = 0.0
        self._now: float | None = None
        self._others: dict[int, int] = {}  # address -> NAME of other nodes' claims seen
        self._given_faults: frozenset[FaultCode] = frozenset()
        self._active: frozenset[FaultCode] = frozenset()  # DTC faults active now
        self._occurrences: dict[FaultCode, int] = {}
        self._change_dm1_t: dict[FaultCode, float] = {}  # when a change of it last sent DM1
        self._dm1_next: float | None = None
        self._dm1_now = False
        self._transfer: _Transfer | None = None
        self._transfer_free_at = -math.inf
        self._queue: deque[tuple[int, bytes]] = deque()
        self._cannot_claim_due: float | None = None
        self._events: deque[NodeEvent] = deque()
        self._counters: dict[str, int] = dict.fromkeys(
            (
                "claims_sent",
                "cannot_claim_sent",
                "contentions_won",
                "addresses_lost",
                "requests_answered",
                "nacks_sent",
                "dm1_sent",
                "bam_sessions",
                "transfers_dropped",
                "events_dropped",
            ),
            0,
        )

    # -- what the caller reads ---------------------------------------------------------

    @property
    def state(self) -> ClaimState:
        return self._state

    @property
    def address(self) -> int | None:
        """The address claimed (CLAIMING) or held (CLAIMED); None without one."""
        return self._address if self._state in HOLDING_STATES else None

    @property
    def may_send_commands(self) -> bool:
        """True only while the claim stands (CLAIMED: CLAIM_WAIT_S after it opened, as of
        the latest call; call `poll` first each tick)."""
        return self._state is ClaimState.CLAIMED

    @property
    def active_faults(self) -> frozenset[FaultCode]:
        """The faults active as DTCs now (the caller's, less the non-DTCs, plus ADDRESS_LOST)."""
        return self._active

    def occurrences(self) -> Mapping[FaultCode, int]:
        """How often each fault became active (capped at MAX_OCCURRENCE_COUNT)."""
        return MappingProxyType(dict(self._occurrences))

    def counters(self) -> dict[str, int]:
        return dict(self._counters)

    def events(self) -> list[NodeEvent]:
        """The events since the last call, oldest first (drains them)."""
        out = list(self._events)
        self._events.clear()
        return out

    def dm1_payload(self) -> bytes:
        return encode_diagnostic(self._lamps(self._active), self._dtcs(self._active))

    def dm2_payload(self) -> bytes:
        previous = frozenset(f for f in self._occurrences if f not in self._active)
        return encode_diagnostic(self._lamps(self._active), self._dtcs(previous))

    # -- what the caller calls ---------------------------------------------------------

    def start(self, t: float) -> list[TxFrame]:
        """(Re)start: claim the preferred address; any transfer in progress is dropped."""
        self._advance(t)
        previous = self.address
        self._transition(ClaimInput.START)
        self._drop_transfers()
        self._cannot_claim_due = None
        self._open_claim(t, self.config.preferred_address)
        if previous is not None and previous != self.config.preferred_address:
            self._event(t, NodeEventKind.ADDRESS_CHANGED, self.config.preferred_address)
        self._refresh_faults(t)
        return [self._claim_frame()]

    def on_frame(
        self, t: float, can_id: int, data: bytes | bytearray | memoryview
    ) -> list[TxFrame]:
        """A received frame (29-bit identifier; anything not J1939 is ignored)."""
        self._advance(t)
        if not 0 <= can_id < (1 << 29):
            return []
        ident = parse_id(can_id)
        if ident.pgn == Pgn.ADDRESS_CLAIMED:
            if len(data) != 8:
                return []
            return self._on_claim(t, ident.source, int.from_bytes(bytes(data), "little"))
        if ident.pgn == Pgn.REQUEST:
            if len(data) < 3:
                return []
            requested = int.from_bytes(bytes(data[:3]), "little")
            return self._on_request(t, ident.source, ident.destination, requested)
        return []

    def poll(self, t: float) -> list[TxFrame]:
        """Timers: the claim standing, a delayed Cannot Claim, BAM packets, DM1."""
        self._advance(t)
        out: list[TxFrame] = []
        if self._cannot_claim_due is not None and t >= self._cannot_claim_due - TIME_TOLERANCE_S:
            self._cannot_claim_due = None
            if self._state is ClaimState.CANNOT_CLAIM:
                out.append(self._cannot_claim_frame())
        if self._state is ClaimState.CLAIMED:
            out += self._transfer_step(t)
            out += self._dm1_step(t)
            out += self._queue_step(t)
        return out

    def set_faults(self, t: float, active: frozenset[FaultCode]) -> list[TxFrame]:
        """The gateway's faults now (as many as are active; non-DTC faults are ignored);
        a change sends DM1 at once while the claim stands."""
        if FaultCode.ADDRESS_LOST in active:
            raise ValueError("ADDRESS_LOST is the node's own fault; do not hand it over")
        self._advance(t)
        self._given_faults = frozenset(active)
        self._refresh_faults(t)
        if self._state is ClaimState.CLAIMED and self._dm1_now:
            return self._dm1_step(t)
        return []

    # -- claims --------------------------------------------------------------------------

    def _on_claim(self, t: float, source: int, name: int) -> list[TxFrame]:
        if name == self._name_int:
            return []  # our own frame, echoed
        for address, other in list(self._others.items()):
            if other == name:
                del self._others[address]  # that node moved (or cannot claim now)
        if source > MAX_CLAIMABLE_ADDRESS:
            return []  # Cannot Claim from another node (254), or nonsense (255)
        ours = self.address
        if ours != source:
            self._others[source] = name
            return []
        contender = Name.from_int(name)
        if self._name_int < name:
            self._transition(ClaimInput.WON)
            self._counters["contentions_won"] += 1
            self._event(t, NodeEventKind.CONTENTION_WON, source, contender)
            return [self._claim_frame()]
        self._others[source] = name
        self._counters["addresses_lost"] += 1
        self._event(t, NodeEventKind.ADDRESS_LOST, source, contender)
        self._drop_transfers()
        new = self._free_address(source) if self.config.name.arbitrary_address_capable else None
        if new is None:
            self._transition(ClaimInput.LOST_NO_ADDRESS)
            self._address = None
            self._event(t, NodeEventKind.CANNOT_CLAIM, None)
            self._refresh_faults(t)
            return [self._cannot_claim_frame()]
        self._transition(ClaimInput.LOST_MOVED)
        self._open_claim(t, new)
        self._event(t, NodeEventKind.ADDRESS_CHANGED, new)
        self._refresh_faults(t)
        return [self._claim_frame()]

    def _free_address(self, lost: int) -> int | None:
        """The next address of the range after `lost` (wrapping) no other node was seen
        claiming."""
        low, high = self.config.address_range
        size = high - low + 1
        start = (lost + 1 - low) % size if low <= lost <= high else 0
        for i in range(size):
            candidate = low + (start + i) % size
            if candidate != lost and candidate not in self._others:
                return candidate
        return None

    def _open_claim(self, t: float, address: int) -> None:
        self._address = address
        self._claim_opened_t = t
        self._event(t, NodeEventKind.CLAIMING, address)

    def _claim_frame(self) -> TxFrame:
        assert self._address is not None
        self._counters["claims_sent"] += 1
        can_id = make_id(Pgn.ADDRESS_CLAIMED, self._address, GLOBAL_ADDRESS)
        return TxFrame(can_id, self._claim_frame_data)

    def _cannot_claim_frame(self) -> TxFrame:
        self._counters["cannot_claim_sent"] += 1
        can_id = make_id(Pgn.ADDRESS_CLAIMED, NULL_ADDRESS, GLOBAL_ADDRESS)
        return TxFrame(can_id, self._claim_frame_data)

    # -- requests ------------------------------------------------------------------------

    def _on_request(self, t: float, source: int, destination: int, pgn: int) -> list[TxFrame]:
        ours = self.address
        if destination != GLOBAL_ADDRESS and (ours is None or destination != ours):
            return []
        if pgn == Pgn.ADDRESS_CLAIMED:
            if ours is not None:
                self._counters["requests_answered"] += 1
                return [self._claim_frame()]
            if self._state is ClaimState.CANNOT_CLAIM and self._cannot_claim_due is None:
                self._counters["requests_answered"] += 1
                self._cannot_claim_due = t + self._cannot_claim_delay_s
            return []
        if source > MAX_CLAIMABLE_ADDRESS or not self.may_send_commands:
            return []
        assert ours is not None
        if pgn in ANSWERED_PGNS:
            self._counters["requests_answered"] += 1
            return self._send(t, pgn, self._answer(pgn))
        if destination == GLOBAL_ADDRESS:
            return []
        self._counters["nacks_sent"] += 1
        data = bytes((NACK, 0xFF, 0xFF, 0xFF, source)) + pgn.to_bytes(3, "little")
        return [TxFrame(make_id(Pgn.ACKNOWLEDGMENT, ours, GLOBAL_ADDRESS), data)]

    def _answer(self, pgn: int) -> bytes:
        if pgn == Pgn.SOFTWARE_ID:
            return software_id_payload(self.config.software_version)
        if pgn == Pgn.ECU_ID:
            return self.config.ecu.payload()
        if pgn == Pgn.DM1:
            return self.dm1_payload()
        return self.dm2_payload()

    # -- sending: single frames and BAM --------------------------------------------------

    def _send(self, t: float, pgn: int, payload: bytes) -> list[TxFrame]:
        """One frame when it fits, else a BAM session now or queued behind the current one."""
        assert self._address is not None
        if len(payload) <= 8:
            data = payload.ljust(8, bytes((PAD,)))
            return [TxFrame(make_id(pgn, self._address), data)]
        if self._transfer is None and self._transfer_free(t):
            return [self._open_transfer(t, pgn, payload)]
        if any(queued == pgn for queued, _ in self._queue):
            return []  # the same answer is already waiting
        if len(self._queue) >= MAX_QUEUED_TRANSFERS:
            self._counters["transfers_dropped"] += 1
            return []
        self._queue.append((pgn, payload))
        return []

    def _open_transfer(self, t: float, pgn: int, payload: bytes) -> TxFrame:
        assert self._address is not None
        transfer = _Transfer(pgn, payload, t + BAM_PACKET_GAP_S)
        self._transfer = transfer
        self._counters["bam_sessions"] += 1
        data = (
            bytes((BAM_CONTROL,))
            + len(payload).to_bytes(2, "little")
            + bytes((transfer.packets, 0xFF))
            + pgn.to_bytes(3, "little")
        )
        can_id = make_id(Pgn.TP_CM, self._address, GLOBAL_ADDRESS, TRANSPORT_PRIORITY)
        return TxFrame(can_id, data)

    def _transfer_step(self, t: float) -> list[TxFrame]:
        transfer = self._transfer
        if transfer is None or t < transfer.due - TIME_TOLERANCE_S:
            return []
        assert self._address is not None
        sequence = transfer.next_sequence
        chunk = transfer.payload[(sequence - 1) * 7 : sequence * 7]
        data = bytes((sequence,)) + chunk.ljust(7, bytes((PAD,)))
        transfer.next_sequence += 1
        transfer.due = t + BAM_PACKET_GAP_S
        if transfer.next_sequence > transfer.packets:
            self._transfer = None
            self._transfer_free_at = t + BAM_PACKET_GAP_S
        can_id = make_id(Pgn.TP_DT, self._address, GLOBAL_ADDRESS, TRANSPORT_PRIORITY)
        return [TxFrame(can_id, data)]

    def _queue_step(self, t: float) -> list[TxFrame]:
        if not self._queue or self._transfer is not None or not self._transfer_free(t):
            return []
        pgn, payload = self._queue.popleft()
        return [self._open_transfer(t, pgn, payload)]

    def _transfer_free(self, t: float) -> bool:
        return t >= self._transfer_free_at - TIME_TOLERANCE_S

    def _drop_transfers(self) -> None:
        self._transfer = None
        self._transfer_free_at = -math.inf
        self._queue.clear()

    # -- DM1 -----------------------------------------------------------------------------

    def _dm1_step(self, t: float) -> list[TxFrame]:
        if not self.config.dm1:
            return []
        due = self._dm1_now or (
            self._dm1_next is not None and t >= self._dm1_next - TIME_TOLERANCE_S
        )
        if not due:
            return []
        payload = self.dm1_payload()
        if len(payload) > 8 and (self._transfer is not None or not self._transfer_free(t)):
            return []  # a multi-packet DM1 waits for the session before it
        self._dm1_now = False
        self._dm1_next = t + DM1_PERIOD_S
        self._counters["dm1_sent"] += 1
        return self._send(t, Pgn.DM1, payload)

    def _refresh_faults(self, t: float) -> None:
        """Work out the DTC faults active now; count activations; a change wants DM1."""
        active = {f for f in self._given_faults if FAULT_DTCS.get(f) is not None}
        if self._address_lost():
            active.add(FaultCode.ADDRESS_LOST)
        now = frozenset(active)
        for fault in now ^ self._active:
            if fault in now:
                count = self._occurrences.get(fault, 0)
                self._occurrences[fault] = min(count + 1, MAX_OCCURRENCE_COUNT)
            last = self._change_dm1_t.get(fault)
            if last is None or t - last >= DM1_PERIOD_S - TIME_TOLERANCE_S:
                self._change_dm1_t[fault] = t
                self._dm1_now = True
        self._active = now

    def _address_lost(self) -> bool:
        if self._state is ClaimState.CANNOT_CLAIM:
            return True
        held = self.address
        return held is not None and held != self.config.preferred_address

    def _dtcs(self, faults: frozenset[FaultCode]) -> list[Dtc]:
        """The DTCs of `faults`, in FaultCode order, with their occurrence counts."""
        out = []
        for fault in sorted(faults):
            spec = FAULT_DTCS[fault]
            if spec is not None:
                out.append(Dtc(spec.spn, spec.fmi, self._occurrences.get(fault, 0)))
        return out

    @staticmethod
    def _lamps(faults: frozenset[FaultCode]) -> frozenset[Lamp]:
        lamps = set()
        for fault in faults:
            spec = FAULT_DTCS[fault]
            if spec is not None and spec.lamp is not None:
                lamps.add(spec.lamp)
        return frozenset(lamps)

    # -- time and the table ----------------------------------------------------------------

    def _advance(self, t: float) -> None:
        """Take the time of a call: a step back shifts every deadline with it (the time
        that passed counts as none), then the claim stands when its wait is over."""
        if not math.isfinite(t):
            raise ValueError(f"time must be finite, got {t!r}")
        if self._now is not None and t < self._now:
            self._shift(t - self._now)
        self._now = t
        waited = t - self._claim_opened_t
        if self._state is ClaimState.CLAIMING and waited >= CLAIM_WAIT_S - TIME_TOLERANCE_S:
            self._transition(ClaimInput.WAIT_OVER)
            self._event(t, NodeEventKind.CLAIM_STANDS, self._address)
            self._dm1_now = False
            self._dm1_next = t  # the first DM1 at once
            self._transfer_free_at = -math.inf

    def _shift(self, delta: float) -> None:
        self._claim_opened_t += delta
        if self._dm1_next is not None:
            self._dm1_next += delta
        if self._transfer is not None:
            self._transfer.due += delta
        self._transfer_free_at += delta
        if self._cannot_claim_due is not None:
            self._cannot_claim_due += delta
        for fault in self._change_dm1_t:
            self._change_dm1_t[fault] += delta

    def _transition(self, what: ClaimInput) -> None:
        new = CLAIM_TRANSITIONS.get((self._state, what))
        if new is None:
            raise RuntimeError(f"no claim transition from {self._state} on {what}")
        self._state = new

    def _event(
        self, t: float, kind: NodeEventKind, address: int | None, contender: Name | None = None
    ) -> None:
        if len(self._events) >= MAX_EVENTS:
            self._events.popleft()
            self._counters["events_dropped"] += 1
        self._events.append(NodeEvent(t, kind, address, contender))


def dtc_of(fault: FaultCode) -> DtcSpec | None:
    """The DTC a gateway fault is reported as (None: not a DTC)."""
    return FAULT_DTCS[fault]
