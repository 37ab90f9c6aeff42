"""The gateway's J1939 node (core/j1939.py): scripted exchanges, frames in and frames out.

No bus and no clock: every call gets its time, every answer is checked byte for byte.
"""

from __future__ import annotations

import re

import pytest

from can_gateway.config import ConfigError, Settings, j1939_node_config, load_settings
from can_gateway.core.contracts import FaultCode
from can_gateway.core.j1939 import (
    CLAIM_TRANSITIONS,
    FAULT_DTCS,
    NULL_ADDRESS,
    PROPRIETARY_SPN_RANGE,
    ClaimInput,
    ClaimState,
    Dtc,
    EcuIdentification,
    J1939Node,
    Lamp,
    Name,
    NodeConfig,
    NodeEvent,
    NodeEventKind,
    Pgn,
    TxFrame,
    encode_diagnostic,
    encode_dtc,
    is_pdu1,
    make_id,
    parse_id,
    software_id_payload,
)

OURS = Name(identity_number=1000, manufacturer_code=100)
LOWER = Name(identity_number=5, manufacturer_code=100)  # wins against OURS
HIGHER = Name(identity_number=2000, manufacturer_code=100)  # loses against OURS
VERSION = "can-gateway 0.1.0"
CLAIM_ID_80 = 0x18EEFF80
CANNOT_CLAIM_ID = 0x18EEFFFE
EMPTY_DM1 = bytes.fromhex("00ff000000 00ffff".replace(" ", ""))


def make_node(
    name: Name = OURS,
    preferred: int = 0x80,
    address_range: tuple[int, int] = (128, 247),
    version: str = VERSION,
    ecu: EcuIdentification | None = None,
    dm1: bool = True,
) -> J1939Node:
    return J1939Node(
        NodeConfig(
            name=name,
            preferred_address=preferred,
            software_version=version,
            address_range=address_range,
            dm1=dm1,
            ecu=ecu or EcuIdentification(),
        )
    )


def claimed_node(**kwargs: object) -> J1939Node:
    """A node whose claim for 0x80 stood at t = 0.25 (its first DM1 already sent)."""
    node = make_node(**kwargs)  # type: ignore[arg-type]
    node.start(0.0)
    node.poll(0.25)
    assert node.may_send_commands
    node.events()
    return node


def claim_from(source: int, name: Name) -> tuple[int, bytes]:
    return make_id(Pgn.ADDRESS_CLAIMED, source, 0xFF), name.to_bytes()


def request(source: int, destination: int, pgn: int) -> tuple[int, bytes]:
    return make_id(Pgn.REQUEST, source, destination), pgn.to_bytes(3, "little")


def kinds(node: J1939Node) -> list[NodeEventKind]:
    return [e.kind for e in node.events()]


# --- NAME and identifiers --------------------------------------------------------------


def test_name_packs_each_field_where_j1939_81_puts_it() -> None:
    name = Name(
        identity_number=0x12345,
        manufacturer_code=0x2AB,
        ecu_instance=5,
        function_instance=0x11,
        function=0x1E,
        vehicle_system=0x55,
        vehicle_system_instance=0xA,
        industry_group=2,
        arbitrary_address_capable=True,
    )
    expected = (
        0x12345
        | 0x2AB << 21
        | 5 << 32
        | 0x11 << 35
        | 0x1E << 40
        | 0x55 << 49
        | 0xA << 56
        | 2 << 60
        | 1 << 63
    )
    assert name.to_int() == expected
    assert name.to_bytes() == expected.to_bytes(8, "little")
    assert Name.from_int(expected) == name
    assert Name.from_bytes(name.to_bytes()) == name


def test_name_defaults_are_construction_and_self_configurable() -> None:
    value = Name().to_int()
    assert (value >> 60) & 0x7 == 2
    assert value >> 63 == 1


@pytest.mark.parametrize(
    ("field", "top"),
    [
        ("identity_number", (1 << 21) - 1),
        ("manufacturer_code", 2047),
        ("ecu_instance", 7),
        ("function_instance", 31),
        ("function", 255),
        ("reserved", 1),
        ("vehicle_system", 127),
        ("vehicle_system_instance", 15),
        ("industry_group", 7),
    ],
)
def test_name_fields_are_range_checked(field: str, top: int) -> None:
    assert getattr(Name(**{field: top}), field) == top
    with pytest.raises(ValueError, match=f"Name.{field} {top + 1} is outside 0..{top}"):
        Name(**{field: top + 1})
    with pytest.raises(ValueError, match=f"Name.{field}"):
        Name(**{field: -1})


def test_name_rejects_wrong_types_and_sizes() -> None:
    with pytest.raises(ValueError, match="bool"):
        Name(arbitrary_address_capable=1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="int"):
        Name(function=True)
    with pytest.raises(ValueError, match="8 bytes"):
        Name.from_bytes(b"\x00" * 7)
    with pytest.raises(ValueError, match="NAME"):
        Name.from_int(1 << 64)


def test_identifiers_build_and_parse() -> None:
    assert make_id(Pgn.ADDRESS_CLAIMED, 0x80) == CLAIM_ID_80
    assert make_id(Pgn.REQUEST, 0x21, 0x80) == 0x18EA8021
    assert make_id(Pgn.DM1, 0x80) == 0x18FECA80
    assert make_id(Pgn.TP_CM, 0x80, priority=7) == 0x1CECFF80
    assert make_id(0, 0x80, 0x00, priority=3) == 0x0C000080  # TSC1 to the engine
    assert parse_id(0x18EA8021) == (6, Pgn.REQUEST, 0x80, 0x21)
    assert parse_id(0x18FECA80) == (6, Pgn.DM1, 0xFF, 0x80)
    with pytest.raises(ValueError, match="PDU2"):
        make_id(Pgn.DM1, 0x80, 0x21)
    with pytest.raises(ValueError, match="low byte"):
        make_id(0xEA21, 0x80)
    with pytest.raises(ValueError, match="can_id"):
        parse_id(1 << 29)


# --- the claim ---------------------------------------------------------------------------


def test_first_frame_is_address_claimed_and_nothing_else_until_it_stands() -> None:
    node = make_node()
    assert node.state is ClaimState.UNCLAIMED
    assert node.poll(0.0) == []
    assert node.start(0.0) == [TxFrame(CLAIM_ID_80, OURS.to_bytes())]
    node.set_faults(0.01, frozenset({FaultCode.INPUT_TIMEOUT}))
    for t in (0.05, 0.1, 0.2, 0.249):
        assert node.poll(t) == []
        assert not node.may_send_commands
        assert node.address == 0x80
    out = node.poll(0.25)
    assert node.may_send_commands
    assert node.state is ClaimState.CLAIMED
    assert [f.can_id for f in out] == [0x18FECA80]  # the first DM1 at once
    assert kinds(node) == [NodeEventKind.CLAIMING, NodeEventKind.CLAIM_STANDS]


def test_only_the_claim_answers_requests_while_claiming() -> None:
    node = make_node()
    node.start(0.0)
    assert node.on_frame(0.1, *request(0x21, 0x80, Pgn.SOFTWARE_ID)) == []
    assert node.on_frame(0.1, *request(0x21, 0x80, 0xFEEE)) == []  # no NACK yet either
    assert node.on_frame(0.1, *request(0x21, 0xFF, Pgn.ADDRESS_CLAIMED)) == [
        TxFrame(CLAIM_ID_80, OURS.to_bytes())
    ]
    assert node.poll(0.2) == []
    assert not node.may_send_commands  # re-sending did not make it stand earlier ...
    node.poll(0.25)
    assert node.may_send_commands  # ... nor later: the wait counts from the claim's start


def test_a_contender_with_a_higher_name_is_answered_and_the_address_kept() -> None:
    node = claimed_node()
    out = node.on_frame(1.0, *claim_from(0x80, HIGHER))
    assert out == [TxFrame(CLAIM_ID_80, OURS.to_bytes())]
    assert node.may_send_commands and node.address == 0x80
    events = node.events()
    assert [e.kind for e in events] == [NodeEventKind.CONTENTION_WON]
    assert events[0].contender == HIGHER


def test_losing_moves_a_self_configurable_node_to_the_next_free_address() -> None:
    node = claimed_node()
    node.on_frame(0.5, *claim_from(0x81, HIGHER))  # 0x81 is taken by someone else
    out = node.on_frame(1.0, *claim_from(0x80, LOWER))
    assert out == [TxFrame(0x18EEFF82, OURS.to_bytes())]
    assert node.state is ClaimState.CLAIMING
    assert not node.may_send_commands
    assert node.address == 0x82
    events = node.events()
    assert [(e.kind, e.address) for e in events] == [
        (NodeEventKind.ADDRESS_LOST, 0x80),
        (NodeEventKind.CLAIMING, 0x82),
        (NodeEventKind.ADDRESS_CHANGED, 0x82),
    ]
    assert events[0].contender == LOWER
    assert node.poll(1.2) == []
    out = node.poll(1.25)
    assert node.may_send_commands
    # The DM1 from the new address reports the lost address (amber lamp, SPN 520196 FMI 31).
    assert out == [TxFrame(0x18FECA82, bytes.fromhex("04ff04f0ff01ffff"))]
    assert node.active_faults == {FaultCode.ADDRESS_LOST}


def test_the_move_wraps_around_the_range_and_gives_up_when_it_is_full() -> None:
    node = claimed_node(preferred=130, address_range=(128, 131))
    node.on_frame(0.3, *claim_from(131, HIGHER))
    node.on_frame(0.4, *claim_from(130, LOWER))
    assert node.address == 128  # 131 taken, wrapped to the range's start
    node.on_frame(0.5, *claim_from(129, Name(identity_number=3000)))
    out = node.on_frame(0.6, *claim_from(128, Name(identity_number=6)))
    assert out == [TxFrame(CANNOT_CLAIM_ID, OURS.to_bytes())]
    assert node.state is ClaimState.CANNOT_CLAIM
    assert node.address is None


def test_a_node_that_is_not_self_configurable_sends_cannot_claim_and_goes_quiet() -> None:
    node = claimed_node(name=Name(identity_number=1000, arbitrary_address_capable=False))
    ours = node.config.name
    lower = Name(identity_number=1, arbitrary_address_capable=False)
    out = node.on_frame(1.0, *claim_from(0x80, lower))
    assert out == [TxFrame(CANNOT_CLAIM_ID, ours.to_bytes())]
    assert node.state is ClaimState.CANNOT_CLAIM
    assert node.address is None and not node.may_send_commands
    assert kinds(node) == [NodeEventKind.ADDRESS_LOST, NodeEventKind.CANNOT_CLAIM]
    assert node.active_faults == {FaultCode.ADDRESS_LOST}
    # Nothing else: no DM1, no answers, no NACK (it has no address to send them from).
    node.set_faults(1.1, frozenset({FaultCode.INPUT_TIMEOUT}))
    for pgn in (Pgn.SOFTWARE_ID, Pgn.DM1, 0xFEEE):
        assert node.on_frame(1.2, *request(0x21, 0xFF, pgn)) == []
        assert node.on_frame(1.2, *request(0x21, 0x80, pgn)) == []
    assert node.on_frame(1.2, *request(0x21, 0x80, Pgn.ADDRESS_CLAIMED)) == []
    assert all(node.poll(1.2 + i * 0.1) == [] for i in range(30))
    # A global Request for Address Claimed: Cannot Claim, after the NAME's 0-153 ms delay.
    delay = (ours.to_int() % 154) / 1000
    assert node.on_frame(5.0, *request(0x21, 0xFF, Pgn.ADDRESS_CLAIMED)) == []
    assert node.poll(5.0 + delay - 0.001) == []
    assert node.poll(5.0 + delay) == [TxFrame(CANNOT_CLAIM_ID, ours.to_bytes())]
    assert node.poll(6.0) == []
    assert node.occurrences()[FaultCode.INPUT_TIMEOUT] == 1  # still counted while quiet


def test_a_restart_claims_the_preferred_address_again() -> None:
    node = claimed_node()
    node.on_frame(1.0, *claim_from(0x80, LOWER))
    assert node.address == 0x81
    node.poll(1.25)
    node.events()
    assert node.start(2.0) == [TxFrame(CLAIM_ID_80, OURS.to_bytes())]
    assert node.address == 0x80 and not node.may_send_commands
    assert kinds(node) == [NodeEventKind.CLAIMING, NodeEventKind.ADDRESS_CHANGED]
    assert FaultCode.ADDRESS_LOST not in node.active_faults
    node.poll(2.25)
    assert node.may_send_commands
    # and from CANNOT_CLAIM too
    quiet = claimed_node(name=Name(identity_number=9, arbitrary_address_capable=False))
    quiet.on_frame(1.0, *claim_from(0x80, Name(identity_number=1, arbitrary_address_capable=False)))
    assert quiet.state is ClaimState.CANNOT_CLAIM
    assert quiet.start(3.0)[0].can_id == CLAIM_ID_80
    assert quiet.state is ClaimState.CLAIMING


def test_a_node_that_moves_frees_its_old_address() -> None:
    node = claimed_node(preferred=130, address_range=(128, 131))
    node.on_frame(0.3, *claim_from(131, HIGHER))
    node.on_frame(0.35, *claim_from(131, LOWER))  # HIGHER gave 131 up to LOWER ...
    node.on_frame(0.4, *claim_from(128, LOWER))  # ... and LOWER moved on to 128
    node.on_frame(0.5, *claim_from(129, Name(identity_number=7)))
    node.on_frame(0.6, *claim_from(130, Name(identity_number=6)))
    assert node.address == 131  # LOWER left 131; HIGHER's claim there was overruled


def test_our_own_claim_echoed_back_is_not_a_contender() -> None:
    node = claimed_node()
    assert node.on_frame(1.0, *claim_from(0x80, OURS)) == []
    assert node.may_send_commands and node.events() == []


def test_a_claim_with_a_wrong_length_is_ignored() -> None:
    node = claimed_node()
    can_id, data = claim_from(0x80, LOWER)
    assert node.on_frame(1.0, can_id, data[:7]) == []
    assert node.may_send_commands


def test_the_transition_table_is_explicit() -> None:
    for state in ClaimState:
        assert CLAIM_TRANSITIONS[(state, ClaimInput.START)] is ClaimState.CLAIMING
    assert not any(
        s is ClaimState.UNCLAIMED for (s, i) in CLAIM_TRANSITIONS if i is not ClaimInput.START
    )
    assert not any(
        s is ClaimState.CANNOT_CLAIM for (s, i) in CLAIM_TRANSITIONS if i is not ClaimInput.START
    )
    assert all(new is not ClaimState.UNCLAIMED for new in CLAIM_TRANSITIONS.values())


# --- requests and acknowledgements -------------------------------------------------------


@pytest.mark.parametrize(
    ("source", "destination"),
    [(0x21, 0xFF), (0x21, 0x80), (0xFE, 0xFF)],
    ids=["global", "to us", "from null"],
)
def test_request_for_address_claimed_is_answered(source: int, destination: int) -> None:
    node = claimed_node()
    assert node.on_frame(1.0, *request(source, destination, Pgn.ADDRESS_CLAIMED)) == [
        TxFrame(CLAIM_ID_80, OURS.to_bytes())
    ]


def test_requests_to_other_addresses_get_silence() -> None:
    node = claimed_node()
    for pgn in (Pgn.ADDRESS_CLAIMED, Pgn.SOFTWARE_ID, Pgn.DM1, 0xFEEE):
        assert node.on_frame(1.0, *request(0x21, 0x90, pgn)) == []


def test_an_unsupported_request_to_us_gets_a_nack_and_a_global_one_silence() -> None:
    node = claimed_node()
    out = node.on_frame(1.0, *request(0x21, 0x80, 0xFEEE))
    assert out == [TxFrame(0x18E8FF80, bytes((1, 0xFF, 0xFF, 0xFF, 0x21, 0xEE, 0xFE, 0x00)))]
    assert node.on_frame(1.0, *request(0x21, 0xFF, 0xFEEE)) == []
    assert node.on_frame(1.0, *request(0xFE, 0x80, 0xFEEE)) == []  # no NACK to the null address
    assert node.on_frame(1.0, make_id(Pgn.REQUEST, 0x21, 0x80), b"\xee\xfe") == []  # too short
    assert node.counters()["nacks_sent"] == 1


def test_software_id_fits_one_frame_when_short() -> None:
    node = claimed_node(version="1.0")
    out = node.on_frame(1.0, *request(0x21, 0x80, Pgn.SOFTWARE_ID))
    assert out == [TxFrame(0x18FEDA80, b"\x011.0*\xff\xff\xff")]


def test_software_id_over_eight_bytes_goes_out_as_bam_paced_50_ms() -> None:
    node = claimed_node()
    node.poll(0.3)
    payload = b"\x01" + VERSION.encode() + b"*"  # 19 bytes: 3 packets
    out = node.on_frame(1.0, *request(0x21, 0xFF, Pgn.SOFTWARE_ID))
    assert out == [TxFrame(0x1CECFF80, bytes((32, 19, 0, 3, 0xFF, 0xDA, 0xFE, 0x00)))]
    sent: list[tuple[float, TxFrame]] = []
    for i in range(1, 40):
        t = round(1.0 + i * 0.01, 3)
        sent += [(t, f) for f in node.poll(t) if f.can_id == 0x1CEBFF80]
    assert [t for t, _ in sent] == [1.05, 1.1, 1.15]
    assert [f.data for _, f in sent] == [
        b"\x01" + payload[0:7],
        b"\x02" + payload[7:14],
        b"\x03" + payload[14:19] + b"\xff\xff",
    ]


def test_ecu_identification_is_the_five_fields_with_stars() -> None:
    ecu = EcuIdentification("P-1", "S-2", "cab", "gateway", "ACME")
    assert ecu.payload() == b"P-1*S-2*cab*gateway*ACME*"
    node = claimed_node(ecu=ecu)
    out = node.on_frame(1.0, *request(0x21, 0x80, Pgn.ECU_ID))
    assert out == [TxFrame(0x1CECFF80, bytes((32, 25, 0, 4, 0xFF, 0xC5, 0xFD, 0x00)))]
    data = b"".join(f.data[1:] for t in range(1, 30) for f in node.poll(1.0 + t * 0.05))
    assert data[:25] == ecu.payload()
    with pytest.raises(ValueError, match="ASCII without"):
        EcuIdentification(part_number="a*b")


def test_one_bam_session_at_a_time_the_next_waits_its_turn() -> None:
    node = claimed_node(ecu=EcuIdentification("P-1", "S-2", "cab", "gateway", "ACME"))
    node.poll(0.3)
    first = node.on_frame(1.0, *request(0x21, 0xFF, Pgn.SOFTWARE_ID))
    assert len(first) == 1
    assert node.on_frame(1.0, *request(0x21, 0xFF, Pgn.ECU_ID)) == []  # queued
    assert node.on_frame(1.0, *request(0x21, 0xFF, Pgn.ECU_ID)) == []  # not twice
    frames = [
        (round(1.0 + i * 0.01, 3), f) for i in range(1, 60) for f in node.poll(1.0 + i * 0.01)
    ]
    cms = [(t, f.data[5:8]) for t, f in frames if f.can_id == 0x1CECFF80]
    last_dt_of_first = max(t for t, f in frames if f.can_id == 0x1CEBFF80 and t <= 1.15)
    assert cms == [(pytest.approx(last_dt_of_first + 0.05), bytes((0xC5, 0xFD, 0)))]


def test_losing_the_address_ends_a_transfer_in_progress() -> None:
    node = claimed_node()
    node.poll(0.3)
    node.on_frame(1.0, *request(0x21, 0xFF, Pgn.SOFTWARE_ID))
    node.poll(1.05)
    node.on_frame(1.06, *claim_from(0x80, LOWER))
    later = [f for i in range(1, 10) for f in node.poll(1.06 + i * 0.05)]
    assert all(
        parse_id(f.can_id).pgn == Pgn.ADDRESS_CLAIMED or (f.can_id & 0xFF) == 0x81 for f in later
    )
    assert not any(parse_id(f.can_id).pgn == Pgn.TP_DT for f in later)


# --- DM1 and DM2 -------------------------------------------------------------------------

# Each DTC fault's DM1 with it alone active, written out by hand from the docs' table.
DM1_OF: dict[FaultCode, str] = {
    FaultCode.INPUT_TIMEOUT: "04ff 00f0e901 ffff",  # SPN 520192 FMI 9, amber
    FaultCode.INPUT_INVALID: "04ff 00f0e201 ffff",  # SPN 520192 FMI 2, amber
    FaultCode.MODEL_FAULT: "04ff 01f0ec01 ffff",  # SPN 520193 FMI 12, amber
    FaultCode.BUS_FAULT: "04ff 02f0f301 ffff",  # SPN 520194 FMI 19, amber
    FaultCode.OUT_OF_DISTRIBUTION: "00ff 03f0ff01 ffff",  # SPN 520195 FMI 31, no lamp
}


@pytest.mark.parametrize("fault", list(DM1_OF))
def test_dm1_of_each_fault(fault: FaultCode) -> None:
    node = claimed_node()
    out = node.set_faults(0.5, frozenset({fault}))
    assert out == [TxFrame(0x18FECA80, bytes.fromhex(DM1_OF[fault].replace(" ", "")))]


@pytest.mark.parametrize("fault", [FaultCode.NONE, FaultCode.STARTING, FaultCode.LOW_CONFIDENCE])
def test_faults_that_are_not_dtcs_leave_dm1_empty(fault: FaultCode) -> None:
    node = claimed_node()
    assert node.set_faults(0.5, frozenset({fault})) == []  # no change, no extra DM1
    assert node.dm1_payload() == EMPTY_DM1
    assert node.poll(1.25) == [TxFrame(0x18FECA80, EMPTY_DM1)]


def test_empty_dm1_is_lamps_off_and_one_zero_dtc() -> None:
    assert encode_diagnostic((), ()) == EMPTY_DM1
    node = make_node()
    node.start(0.0)
    assert node.poll(0.25) == [TxFrame(0x18FECA80, EMPTY_DM1)]


def test_dm1_once_a_second_and_at_once_on_a_change() -> None:
    node = make_node()
    node.start(0.0)
    times = []
    for i in range(0, 176):
        t = round(i * 0.02, 3)
        out = node.poll(t)
        if t == 1.0:
            out += node.set_faults(t, frozenset({FaultCode.INPUT_INVALID}))
        times += [(t, f.data[2:6].hex()) for f in out if f.can_id == 0x18FECA80]
    assert times == [
        (0.26, "00000000"),  # the claim stands at the first poll after 250 ms
        (1.0, "00f0e201"),  # the change, at once
        (2.0, "00f0e201"),
        (3.0, "00f0e201"),
    ]


def test_a_dtc_that_flaps_sends_one_extra_dm1_per_second() -> None:
    node = claimed_node()
    assert node.set_faults(0.5, frozenset({FaultCode.INPUT_TIMEOUT})) != []
    assert node.set_faults(0.6, frozenset()) == []  # same DTC again within a second
    assert node.set_faults(0.7, frozenset({FaultCode.BUS_FAULT})) != []  # another DTC
    assert node.poll(1.69) == []
    assert node.poll(1.7)[0].data[2:6] == bytes.fromhex("02f0f301")  # the next periodic
    # The timeout's last change sent a DM1 at 0.5: over a second ago, so at once again.
    both = frozenset({FaultCode.INPUT_TIMEOUT, FaultCode.BUS_FAULT})
    assert node.set_faults(1.75, both)[0].can_id == 0x1CECFF80


def test_occurrence_count_counts_activations_and_stops_at_126() -> None:
    node = claimed_node()
    for i in range(3):
        node.set_faults(1.0 + 2 * i, frozenset({FaultCode.MODEL_FAULT}))
        node.set_faults(2.0 + 2 * i, frozenset())
    node.set_faults(10.0, frozenset({FaultCode.MODEL_FAULT}))
    assert node.dm1_payload()[5] == 4
    for i in range(200):
        node.set_faults(20.0 + i, frozenset())
        node.set_faults(20.5 + i, frozenset({FaultCode.MODEL_FAULT}))
    assert node.dm1_payload()[5] == 126
    assert node.occurrences()[FaultCode.MODEL_FAULT] == 126


def test_several_dtcs_go_out_as_one_bam_dm1() -> None:
    node = claimed_node()
    faults = frozenset(
        {FaultCode.INPUT_TIMEOUT, FaultCode.OUT_OF_DISTRIBUTION, FaultCode.MODEL_FAULT}
    )
    out = node.set_faults(0.5, faults)
    assert out == [TxFrame(0x1CECFF80, bytes((32, 14, 0, 2, 0xFF, 0xCA, 0xFE, 0x00)))]
    payload = bytes.fromhex("04ff00f0e90101f0ec0103f0ff01")
    assert node.poll(0.54) == []
    assert node.poll(0.55) == [TxFrame(0x1CEBFF80, b"\x01" + payload[:7])]
    assert node.poll(0.58) == []
    assert node.poll(0.6) == [TxFrame(0x1CEBFF80, b"\x02" + payload[7:])]


def test_dm2_holds_the_previously_active_dtcs() -> None:
    node = claimed_node()
    assert node.on_frame(0.3, *request(0x21, 0x80, Pgn.DM2)) == [TxFrame(0x18FECB80, EMPTY_DM1)]
    node.set_faults(0.5, frozenset({FaultCode.BUS_FAULT, FaultCode.INPUT_TIMEOUT}))
    node.set_faults(2.0, frozenset({FaultCode.INPUT_TIMEOUT}))
    out = node.on_frame(2.1, *request(0x21, 0xFF, Pgn.DM2))
    # Present lamps (the timeout is still active: amber), then the bus fault, no longer active.
    assert out == [TxFrame(0x18FECB80, bytes.fromhex("04ff02f0f301ffff"))]
    dm1 = node.on_frame(2.1, *request(0x21, 0x80, Pgn.DM1))
    assert dm1 == [TxFrame(0x18FECA80, bytes.fromhex("04ff00f0e901ffff"))]


def test_dm1_off_sends_no_broadcast_but_answers_requests() -> None:
    node = make_node(dm1=False)
    node.start(0.0)
    assert all(node.poll(i * 0.1) == [] for i in range(40))
    assert node.set_faults(4.0, frozenset({FaultCode.BUS_FAULT})) == []
    assert node.on_frame(4.1, *request(0x21, 0x80, Pgn.DM1))[0].can_id == 0x18FECA80


def test_address_lost_is_the_nodes_own() -> None:
    node = claimed_node()
    with pytest.raises(ValueError, match="ADDRESS_LOST"):
        node.set_faults(1.0, frozenset({FaultCode.ADDRESS_LOST}))


def test_every_fault_code_has_a_decision_in_the_one_table() -> None:
    assert set(FAULT_DTCS) == set(FaultCode)
    assert FaultCode.ADDRESS_LOST == 8
    specs = [s for s in FAULT_DTCS.values() if s is not None]
    assert len({(s.spn, s.fmi) for s in specs}) == len(specs)  # one DTC per fault
    low, high = PROPRIETARY_SPN_RANGE
    assert all(low <= s.spn <= high and 0 <= s.fmi <= 31 for s in specs)
    assert all(s.lamp not in (Lamp.MALFUNCTION, Lamp.RED_STOP) for s in specs)
    assert FAULT_DTCS[FaultCode.STARTING] is None and FAULT_DTCS[FaultCode.LOW_CONFIDENCE] is None


def test_encode_diagnostic_checks_ranges() -> None:
    with pytest.raises(ValueError, match="SPN"):
        encode_diagnostic((), [Dtc(1 << 19, 0, 1)])
    with pytest.raises(ValueError, match="FMI"):
        encode_diagnostic((), [Dtc(1, 32, 1)])


# --- time --------------------------------------------------------------------------------


def test_a_clock_step_back_shifts_the_wait_instead_of_skipping_or_freezing_it() -> None:
    node = make_node()
    node.start(10.0)
    node.poll(10.2)
    node.poll(5.0)  # the clock jumped back: 0.2 s of the wait are done
    assert node.poll(5.04) == [] and not node.may_send_commands
    node.poll(5.05)
    assert node.may_send_commands
    with pytest.raises(ValueError, match="finite"):
        node.poll(float("nan"))


def test_garbage_frames_change_nothing() -> None:
    node = claimed_node()
    assert node.on_frame(1.0, 1 << 29, b"\x00" * 8) == []
    assert node.on_frame(1.0, 0x123, b"") == []
    assert node.on_frame(1.0, make_id(Pgn.ADDRESS_CLAIMED, 0xFF), LOWER.to_bytes()) == []
    assert node.may_send_commands and node.address == 0x80


# --- settings ----------------------------------------------------------------------------


def test_node_config_refuses_bad_values() -> None:
    with pytest.raises(ValueError, match="preferred_address 254"):
        NodeConfig(name=OURS, preferred_address=254, software_version="1")
    with pytest.raises(ValueError, match="above its maximum"):
        NodeConfig(name=OURS, preferred_address=1, software_version="1", address_range=(200, 150))
    with pytest.raises(ValueError, match="software version"):
        NodeConfig(name=OURS, preferred_address=1, software_version="1*2")


def test_settings_default_to_the_gateway_source_address() -> None:
    s = Settings()
    assert s.j1939.preferred_address is None
    assert s.j1939_address() == s.gateway.source_address == 0x80
    moved = load_settings(environ={}, overrides={"gateway": {"source_address": 0x90}})
    assert moved.j1939_address() == 0x90
    own = load_settings(environ={}, overrides={"j1939": {"preferred_address": 0xA0}})
    assert own.j1939_address() == 0xA0
    config = j1939_node_config(s, VERSION)
    assert config.preferred_address == 0x80
    assert config.address_range == (128, 247)
    assert config.dm1 and config.name.arbitrary_address_capable
    assert config.name.industry_group == 2
    assert config.ecu.ecu_type == "can-gateway"


def test_settings_build_the_name() -> None:
    s = load_settings(
        environ={
            "CAN_GATEWAY_J1939__IDENTITY_NUMBER": "4711",
            "CAN_GATEWAY_J1939__ADDRESS_RANGE": "130,140",
        },
        overrides={
            "j1939": {"manufacturer_code": 123, "function": 25, "arbitrary_address_capable": False}
        },
    )
    name = s.j1939.to_name()
    assert name == Name(
        identity_number=4711, manufacturer_code=123, function=25, arbitrary_address_capable=False
    )
    assert s.j1939.address_range == (130, 140)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {"j1939": {"identity_number": 1 << 21}},
            "j1939.identity_number: Input should be less than",
        ),
        ({"j1939": {"manufacturer_code": 2048}}, "j1939.manufacturer_code"),
        ({"j1939": {"industry_group": 8}}, "j1939.industry_group"),
        ({"j1939": {"preferred_address": 254}}, "j1939.preferred_address"),
        (
            {"j1939": {"address_range": [200, 150]}},
            "j1939.address_range: Value error, minimum 200 is above",
        ),
        ({"j1939": {"address_range": [128, 254]}}, "address 254 is outside the claimable 0..253"),
        (
            {"j1939": {"ecu_serial_number": "12*3"}},
            "j1939.ecu_serial_number: Value error, must be ASCII",
        ),
        ({"j1939": {"no_such_key": 1}}, "j1939.no_such_key: unknown setting"),
        ({"gateway": {"source_address": 255}}, "gateway.source_address 255 cannot be claimed"),
    ],
)
def test_bad_j1939_settings_are_one_clear_line(overrides: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace("*", r"\*")):
        load_settings(environ={}, overrides=overrides)


def test_a_claimable_source_address_needs_no_preferred_address() -> None:
    ok = load_settings(
        environ={},
        overrides={"gateway": {"source_address": 255}, "j1939": {"preferred_address": 0x80}},
    )
    assert ok.j1939_address() == 0x80


# -- Tests added for coverage and mutation testing of the safety core.


def _dm1_frames(frames: list[TxFrame]) -> list[TxFrame]:
    return [f for f in frames if parse_id(f.can_id)[1] == Pgn.DM1]


def test_a_clock_step_back_after_the_claim_shifts_the_dm1_schedule_with_it() -> None:
    node = claimed_node()  # first DM1 at 0.25, the next due at 1.25
    assert _dm1_frames(node.poll(0.5)) == []
    assert _dm1_frames(node.poll(0.3)) == []  # 0.2 s back: the next DM1 is due at 1.05 now
    assert _dm1_frames(node.poll(1.0)) == []
    assert len(_dm1_frames(node.poll(1.06))) == 1


def test_undrained_events_are_capped_and_counted() -> None:
    from can_gateway.core.j1939 import MAX_EVENTS

    node = make_node()
    node.start(0.0)
    t = 0.0
    for _ in range(MAX_EVENTS + 50):  # a contender that loses, again and again: one event each
        t += 0.001
        node.on_frame(t, *claim_from(0x80, HIGHER))
    events = node.events()
    assert len(events) == MAX_EVENTS
    assert node.counters()["events_dropped"] >= 50
    assert events[-1].t == t  # the newest are kept


def test_dtc_of_is_the_table() -> None:
    from can_gateway.core.j1939 import dtc_of

    for fault in FaultCode:
        assert dtc_of(fault) is FAULT_DTCS[fault]
    assert dtc_of(FaultCode.ADDRESS_LOST) is not None


def test_each_request_answered_is_counted_once() -> None:
    node = claimed_node()
    before = node.counters().get("requests_answered", 0)
    for source in (0x21, 0x22, 0x23):
        assert node.on_frame(1.0, *request(source, 0x80, Pgn.ADDRESS_CLAIMED))
    assert node.counters()["requests_answered"] == before + 3
    node.on_frame(1.1, *request(0x24, 0x80, Pgn.SOFTWARE_ID))
    assert node.counters()["requests_answered"] == before + 4


# --- rules held at their edges (each a behaviour a wrong version of the node would break) --

TP_CM_80 = 0x1CECFF80
TP_DT_80 = 0x1CEBFF80
DM1_80 = 0x18FECA80
# identity number 69: NAME % 154 == 153, the longest Cannot Claim delay (153 ms)
SLOW = Name(identity_number=69)


def _lose_to_cannot_claim(name: Name = SLOW) -> J1939Node:
    """A capable node whose one-address range is taken at t = 1.0: Cannot Claim."""
    node = claimed_node(name=name, preferred=128, address_range=(128, 128))
    assert node.on_frame(1.0, *claim_from(128, Name(identity_number=1))) == [
        TxFrame(CANNOT_CLAIM_ID, name.to_bytes())
    ]
    assert node.state is ClaimState.CANNOT_CLAIM
    return node


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"priority": 8}, "priority 8 is outside 0..7"),
        ({"priority": -1}, "priority -1 is outside 0..7"),
        ({"pgn": 0x40000}, "pgn 262144 is outside 0..262143"),
        ({"source": 256}, "source 256 is outside 0..255"),
        ({"destination": 256}, "destination 256 is outside 0..255"),
    ],
)
def test_make_id_names_the_field_that_is_out_of_range(
    changes: dict[str, int], message: str
) -> None:
    args = {"pgn": int(Pgn.REQUEST), "source": 0x80, "destination": 0xFF, "priority": 6}
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        make_id(**(args | changes))


def test_make_id_takes_every_field_up_to_its_limits() -> None:
    assert make_id(Pgn.REQUEST, 0, 0, priority=0) == 0x00EA0000
    assert make_id(Pgn.REQUEST, 0xFF, 0xFF, priority=7) == 0x1CEAFFFF
    assert make_id(0x3FFFF, 0x80) == (6 << 26) | (0x3FFFF << 8) | 0x80
    with pytest.raises(ValueError, match=r"^can_id 536870912 is outside 0\.\.536870911$"):
        parse_id(1 << 29)


def test_pdu_format_240_is_the_first_pdu2_one() -> None:
    assert is_pdu1(0xEF00) and not is_pdu1(0xF000)
    # a PDU2 PGN's low byte is its group extension, not a destination
    assert make_id(0xF004, 0x80) == 0x18F00480
    assert parse_id(0x18F00480) == (6, 0xF004, 0xFF, 0x80)
    assert parse_id(0x18EF2180) == (6, 0xEF00, 0x21, 0x80)


def test_dtc_fields_are_checked_by_name_up_to_their_limits() -> None:
    # SPN 2^19 - 1, FMI 31, occurrence count 127: every bit set, the CM bit 0
    assert encode_dtc(Dtc((1 << 19) - 1, 31, 127)) == bytes((0xFF, 0xFF, 0xFF, 0x7F))
    for dtc, message in [
        (Dtc(1 << 19, 0, 0), "SPN 524288 is outside 0..524287"),
        (Dtc(0, 32, 0), "FMI 32 is outside 0..31"),
        (Dtc(0, 0, 128), "occurrence count 128 is outside 0..127"),
    ]:
        with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
            encode_dtc(dtc)


def test_each_lamp_has_its_own_two_bits() -> None:
    assert encode_diagnostic([Lamp.AMBER_WARNING, Lamp.PROTECT], [])[0] == 0b0000_0101
    assert encode_diagnostic(list(Lamp), [])[0] == 0b0101_0101


def test_text_fields_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match=r"^software version 'a\*b' must be ASCII"):
        software_id_payload("a*b")
    with pytest.raises(ValueError, match=r"^EcuIdentification\.serial_number 'é' must be ASCII"):
        EcuIdentification(serial_number="é")
    with pytest.raises(ValueError, match=r"^NAME 18446744073709551616 is outside"):
        Name.from_int(1 << 64)


def test_a_name_without_the_self_configurable_bit_reads_back_as_not_capable() -> None:
    name = Name.from_int(5)
    assert name.arbitrary_address_capable is False
    assert name == Name(
        identity_number=5, function=0, industry_group=0, arbitrary_address_capable=False
    )
    assert Name.from_int(5 | 1 << 63).arbitrary_address_capable is True


def test_node_config_takes_address_0_and_names_the_bound_it_refuses() -> None:
    config = NodeConfig(
        name=OURS, preferred_address=0, software_version="1", address_range=(0, 253)
    )
    assert config.preferred_address == 0 and config.address_range == (0, 253)
    for bounds, message in [
        ((254, 254), "address_range minimum 254 is outside 0..253"),
        ((128, 254), "address_range maximum 254 is outside 0..253"),
    ]:
        with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
            NodeConfig(name=OURS, preferred_address=1, software_version="1", address_range=bounds)


def test_an_identification_of_1785_bytes_fits_bam_and_one_more_does_not() -> None:
    fits = NodeConfig(name=OURS, preferred_address=1, software_version="x" * 1783)
    assert len(software_id_payload(fits.software_version)) == 1785
    with pytest.raises(ValueError, match="^identification of 1786 bytes exceeds 1785$"):
        NodeConfig(name=OURS, preferred_address=1, software_version="x" * 1784)


def test_address_lost_handed_over_is_refused_in_so_many_words() -> None:
    node = claimed_node()
    with pytest.raises(
        ValueError, match="^ADDRESS_LOST is the node's own fault; do not hand it over$"
    ):
        node.set_faults(1.0, frozenset({FaultCode.ADDRESS_LOST}))


def test_a_transition_the_table_does_not_have_is_an_error_naming_it() -> None:
    node = make_node()
    with pytest.raises(
        RuntimeError, match="^no claim transition from ClaimState.UNCLAIMED on ClaimInput.WON$"
    ):
        node._transition(ClaimInput.WON)


def test_the_events_say_when_and_which_address() -> None:
    node = make_node()
    node.start(0.0)
    node.poll(0.25)
    node.on_frame(0.5, *claim_from(0x80, HIGHER))
    node.on_frame(1.0, *claim_from(0x80, LOWER))
    node.start(2.0)
    assert node.events() == [
        NodeEvent(0.0, NodeEventKind.CLAIMING, 0x80),
        NodeEvent(0.25, NodeEventKind.CLAIM_STANDS, 0x80),
        NodeEvent(0.5, NodeEventKind.CONTENTION_WON, 0x80, HIGHER),
        NodeEvent(1.0, NodeEventKind.ADDRESS_LOST, 0x80, LOWER),
        NodeEvent(1.0, NodeEventKind.CLAIMING, 0x81),
        NodeEvent(1.0, NodeEventKind.ADDRESS_CHANGED, 0x81),
        NodeEvent(2.0, NodeEventKind.CLAIM_STANDS, 0x81),  # the node learns the time first
        NodeEvent(2.0, NodeEventKind.CLAIMING, 0x80),
        NodeEvent(2.0, NodeEventKind.ADDRESS_CHANGED, 0x80),
    ]
    _lose_to_cannot_claim().events()  # (drained: the claim's own)
    quiet = claimed_node(name=SLOW, preferred=128, address_range=(128, 128))
    quiet.on_frame(1.0, *claim_from(128, Name(identity_number=1)))
    assert [e for e in quiet.events() if e.kind is NodeEventKind.CANNOT_CLAIM] == [
        NodeEvent(1.0, NodeEventKind.CANNOT_CLAIM, None)
    ]


def test_the_counters_count_each_frame_once() -> None:
    node = make_node()
    node.start(0.0)  # claim 1
    node.poll(0.25)  # DM1 1
    node.on_frame(0.3, *claim_from(0x80, HIGHER))  # contention won 1, claim 2
    node.on_frame(0.31, *claim_from(0x80, HIGHER))  # contention won 2, claim 3
    node.on_frame(0.4, *request(0x21, 0x80, 0xFEEE))  # NACK 1
    node.on_frame(0.4, *request(0x21, 0x80, 0xFEEE))  # NACK 2
    node.on_frame(0.5, *request(0x21, 0x80, Pgn.SOFTWARE_ID))  # answered 1, BAM 1
    for i in range(1, 20):
        node.poll(0.5 + i * 0.05)  # its 3 packets; the periodic DM1 at 1.25: DM1 2
    node.on_frame(1.5, *request(0x21, 0xFF, Pgn.SOFTWARE_ID))  # answered 2, BAM 2
    node.on_frame(1.6, *claim_from(0x80, LOWER))  # lost 1, claim 4 (0x81)
    node.on_frame(1.7, *claim_from(0x81, Name(identity_number=6)))  # lost 2, claim 5 (0x82)
    assert node.counters() == {
        "claims_sent": 5,
        "cannot_claim_sent": 0,
        "contentions_won": 2,
        "addresses_lost": 2,
        "requests_answered": 2,
        "nacks_sent": 2,
        "dm1_sent": 2,
        "bam_sessions": 2,
        "transfers_dropped": 0,
        "events_dropped": 0,
    }
    quiet = _lose_to_cannot_claim()  # Cannot Claim 1
    quiet.on_frame(5.0, *request(0x21, 0xFF, Pgn.ADDRESS_CLAIMED))  # answered 1
    quiet.poll(5.2)  # Cannot Claim 2
    quiet.on_frame(6.0, *request(0x21, 0xFF, Pgn.ADDRESS_CLAIMED))  # answered 2
    quiet.poll(6.2)  # Cannot Claim 3
    counts = quiet.counters()
    assert (counts["cannot_claim_sent"], counts["requests_answered"]) == (3, 2)


def test_undrained_events_beyond_the_cap_are_counted_exactly() -> None:
    from can_gateway.core.j1939 import MAX_EVENTS

    node = make_node()
    node.start(0.0)  # 1 event
    for i in range(MAX_EVENTS + 49):  # one event each, all before the claim stands
        node.on_frame(0.0005 * (i + 1), *claim_from(0x80, HIGHER))
    assert len(node.events()) == MAX_EVENTS
    assert node.counters()["events_dropped"] == 50


def test_a_request_padded_to_eight_bytes_is_read_from_its_first_three() -> None:
    node = claimed_node(version="1.0")
    data = Pgn.SOFTWARE_ID.to_bytes(3, "little") + b"\xff" * 5
    assert node.on_frame(1.0, make_id(Pgn.REQUEST, 0x21, 0x80), data) == [
        TxFrame(0x18FEDA80, b"\x011.0*\xff\xff\xff")
    ]


def test_address_253_is_a_node_like_any_other() -> None:
    node = claimed_node(version="1.0")
    assert node.on_frame(1.0, *request(253, 0x80, Pgn.SOFTWARE_ID)) != []  # answered
    assert node.on_frame(1.0, *request(253, 0x80, 0xFEEE))[0].data[4] == 253  # NACK to it
    # its claim is seen: with 253 taken, losing 252 leaves no address
    edge = claimed_node(preferred=252, address_range=(252, 253))
    edge.on_frame(1.0, *claim_from(253, HIGHER))
    assert edge.on_frame(1.1, *claim_from(252, LOWER)) == [
        TxFrame(CANNOT_CLAIM_ID, OURS.to_bytes())
    ]


def test_a_software_id_of_nine_bytes_goes_out_as_bam() -> None:
    node = claimed_node(version="1234567")  # 1 + 7 + 1 bytes
    assert node.on_frame(1.0, *request(0x21, 0x80, Pgn.SOFTWARE_ID)) == [
        TxFrame(TP_CM_80, bytes((32, 9, 0, 2, 0xFF, 0xDA, 0xFE, 0x00)))
    ]


def test_the_move_starts_after_the_lost_address_or_at_the_range_start() -> None:
    node = claimed_node(preferred=130, address_range=(128, 131))
    node.on_frame(1.0, *claim_from(130, LOWER))
    assert node.address == 131  # the next after the lost one, though 128 and 129 are free
    outside = claimed_node(preferred=0x20, address_range=(128, 131))
    outside.on_frame(1.0, *claim_from(0x20, LOWER))
    assert outside.address == 128  # lost outside the range: its first address


def test_an_address_the_winner_left_is_free_again() -> None:
    node = claimed_node(preferred=128, address_range=(128, 129))
    node.on_frame(1.0, *claim_from(128, LOWER))  # we move to 129
    node.poll(1.25)
    node.on_frame(2.0, *claim_from(0x90, LOWER))  # the winner moved on: 128 is free
    out = node.on_frame(3.0, *claim_from(129, Name(identity_number=3)))
    assert out == [TxFrame(0x18EEFF80, OURS.to_bytes())]
    assert node.address == 128


def test_a_request_before_start_is_not_answered_or_counted() -> None:
    node = make_node()
    assert node.on_frame(0.0, *request(0x21, 0xFF, Pgn.ADDRESS_CLAIMED)) == []
    assert node.counters()["requests_answered"] == 0
    node.start(1.0)
    assert all(parse_id(f.can_id).source != NULL_ADDRESS for f in node.poll(1.2))


def test_a_second_request_does_not_push_a_pending_cannot_claim_back() -> None:
    node = _lose_to_cannot_claim()
    node.on_frame(5.0, *request(0x21, 0xFF, Pgn.ADDRESS_CLAIMED))
    node.on_frame(5.1, *request(0x22, 0xFF, Pgn.ADDRESS_CLAIMED))
    assert node.poll(5.1529) == []  # the delay is 153 ms (not 152.8)
    assert node.poll(5.153) == [TxFrame(CANNOT_CLAIM_ID, SLOW.to_bytes())]
    assert node.counters()["requests_answered"] == 1


# Every deadline is met within TIME_TOLERANCE_S (1 ns): a poll that far before it counts.


def test_the_claim_stands_within_a_nanosecond_of_250_ms() -> None:
    node = make_node()
    node.start(0.0)
    node.poll(0.25 - 1e-9)
    assert node.may_send_commands


def test_the_periodic_dm1_and_bam_packets_are_due_within_a_nanosecond() -> None:
    node = claimed_node()  # first DM1 at 0.25
    assert _dm1_frames(node.poll(0.25 + 1.0 - 1e-9)) != []
    node.on_frame(2.0, *request(0x21, 0xFF, Pgn.SOFTWARE_ID))
    assert node.poll(2.0 + 0.05 - 1e-9) == [TxFrame(TP_DT_80, b"\x01" + b"\x01can-ga")]


def test_the_next_bam_session_opens_within_a_nanosecond_of_the_gap() -> None:
    node = claimed_node(ecu=EcuIdentification("P-1", "S-2", "cab", "gateway", "ACME"))
    node.poll(2.0)  # the periodic DM1: the next one is due at 3.0
    node.on_frame(2.0, *request(0x21, 0xFF, Pgn.SOFTWARE_ID))
    node.on_frame(2.0, *request(0x21, 0xFF, Pgn.ECU_ID))  # queued
    last = 2.0
    for _ in range(3):  # the three packets, each on its due time
        last = last + 0.05
        assert [f.can_id for f in node.poll(last)] == [TP_DT_80]
    out = node.poll(last + 0.05 - 1e-9)
    assert [(f.can_id, f.data[5:8]) for f in out] == [(TP_CM_80, bytes((0xC5, 0xFD, 0)))]


def test_a_pending_cannot_claim_goes_out_within_a_nanosecond_of_its_delay() -> None:
    node = _lose_to_cannot_claim()
    node.on_frame(5.0, *request(0x21, 0xFF, Pgn.ADDRESS_CLAIMED))
    assert node.poll(5.0 + 0.153 - 1e-9) == [TxFrame(CANNOT_CLAIM_ID, SLOW.to_bytes())]


def test_a_dtc_may_change_the_dm1_again_a_second_after_its_last_within_a_nanosecond() -> None:
    # claimed from t = -0.75, so that the change at 0.0 makes 1 s - 1 ns exact in floats
    node = make_node()
    node.start(-1.0)
    node.poll(-0.75)
    assert node.set_faults(0.0, frozenset({FaultCode.BUS_FAULT})) != []
    assert node.set_faults(0.1, frozenset()) == []  # within the second: waits
    assert 0.999999999 - 0.0 == 1.0 - 1e-9
    assert node.set_faults(0.999999999, frozenset({FaultCode.BUS_FAULT})) != []
    # and exactly a second on, with another DM1 between (the periodic is not due then)
    other = claimed_node()
    assert other.set_faults(0.5, frozenset({FaultCode.BUS_FAULT})) != []
    assert other.set_faults(0.6, frozenset()) == []
    assert other.set_faults(0.8, frozenset({FaultCode.BUS_FAULT, FaultCode.MODEL_FAULT})) != []
    out = other.set_faults(1.5, frozenset({FaultCode.MODEL_FAULT}))
    assert out != [] and out[0].can_id == DM1_80


def test_set_faults_sends_dm1_only_on_a_change_even_when_the_claim_just_stood() -> None:
    node = make_node()
    node.start(0.0)
    assert node.set_faults(0.1, frozenset({FaultCode.INPUT_TIMEOUT})) == []  # not claimed yet
    assert node.set_faults(0.25, frozenset({FaultCode.INPUT_TIMEOUT})) == []  # no change
    assert node.poll(0.25) == [TxFrame(DM1_80, bytes.fromhex("04ff00f0e901ffff"))]


def test_a_single_frame_dm1_does_not_wait_for_a_bam_in_progress() -> None:
    node = claimed_node()
    node.on_frame(1.0, *request(0x21, 0xFF, Pgn.SOFTWARE_ID))
    node.poll(1.05)  # packet 1 of 3
    assert node.set_faults(1.06, frozenset({FaultCode.INPUT_TIMEOUT})) == [
        TxFrame(DM1_80, bytes.fromhex("04ff00f0e901ffff"))
    ]


def test_a_multi_packet_dm1_waits_for_the_session_and_its_period_counts_from_then() -> None:
    node = claimed_node()  # periodic DM1 due at 1.25
    node.on_frame(1.0, *request(0x21, 0xFF, Pgn.SOFTWARE_ID))  # packets 1.05, 1.1, 1.15
    node.poll(1.05)
    assert node.set_faults(1.06, frozenset({FaultCode.INPUT_TIMEOUT, FaultCode.MODEL_FAULT})) == []
    cms = []
    for i in range(7, 250):
        t = round(1.0 + i * 0.01, 3)
        cms += [t for f in node.poll(t) if f.can_id == TP_CM_80 and f.data[5:8] == b"\xca\xfe\x00"]
    assert cms == [1.2, 2.2, 3.2]  # 50 ms after the last packet, then once a second from it


# A clock step back shifts every pending deadline with it (the time that passed counts as none).


def test_a_clock_step_back_before_start_is_harmless() -> None:
    node = make_node()
    node.poll(1.0)
    node.poll(0.5)
    node.start(0.5)
    node.poll(0.75)
    assert node.may_send_commands


def test_a_clock_step_back_during_a_bam_keeps_the_packet_spacing() -> None:
    node = claimed_node()
    node.on_frame(1.0, *request(0x21, 0xFF, Pgn.SOFTWARE_ID))
    assert [f.can_id for f in node.poll(1.05)] == [TP_DT_80]  # packet 1; packet 2 due 1.1
    assert node.poll(0.55) == []  # 0.5 s back: packet 2 due at 0.6
    assert node.poll(0.59) == []
    assert [f.data[0] for f in node.poll(0.6)] == [2]
    assert [f.data[0] for f in node.poll(0.65)] == [3]


def test_a_clock_step_back_in_the_gap_after_a_bam_shifts_the_next_session() -> None:
    node = claimed_node(ecu=EcuIdentification("P-1", "S-2", "cab", "gateway", "ACME"))
    node.on_frame(1.0, *request(0x21, 0xFF, Pgn.SOFTWARE_ID))
    node.on_frame(1.0, *request(0x21, 0xFF, Pgn.ECU_ID))  # queued
    for t in (1.05, 1.1, 1.15):
        node.poll(t)  # the last packet at 1.15: the next session from 1.2
    assert node.poll(0.65) == []  # 0.5 s back: from 0.7
    assert node.poll(0.69) == []
    assert [(f.can_id, f.data[5:8]) for f in node.poll(0.7)] == [(TP_CM_80, b"\xc5\xfd\x00")]


def test_a_clock_step_back_shifts_a_pending_cannot_claim() -> None:
    node = _lose_to_cannot_claim()
    node.on_frame(5.0, *request(0x21, 0xFF, Pgn.ADDRESS_CLAIMED))  # due 5.153
    assert node.poll(4.0) == []  # 1 s back: due 4.153
    assert node.poll(4.15) == []
    assert node.poll(4.153) == [TxFrame(CANNOT_CLAIM_ID, SLOW.to_bytes())]


def test_a_clock_step_back_shifts_the_dm1_change_limit() -> None:
    node = claimed_node()
    assert node.set_faults(0.5, frozenset({FaultCode.BUS_FAULT})) != []
    node.poll(0.3)  # 0.2 s back: that change was at 0.3
    assert node.set_faults(0.35, frozenset()) == []
    assert node.set_faults(1.0, frozenset({FaultCode.BUS_FAULT})) == []  # 0.7 s after it
    assert node.set_faults(1.31, frozenset()) != []  # over a second after it


def test_a_clock_step_back_after_a_move_shifts_the_new_claims_wait() -> None:
    node = claimed_node()
    node.on_frame(1.0, *claim_from(0x80, LOWER))  # claiming 0x81 from 1.0
    node.poll(0.8)  # 0.2 s back: from 0.8
    node.poll(1.04)
    assert not node.may_send_commands
    node.poll(1.05)
    assert node.may_send_commands and node.address == 0x81
