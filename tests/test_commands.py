"""Command encoding (can_gateway.gateway.commands): what the gateway puts on the bus.

Every frame is decoded back with cantools straight from the shipped DBC (not through the
gateway's own codec), and its protection is checked against the contract: CRC-8/SAE-J1850
and a 4-bit counter for GW_PhaseCommand, the J1939-71 checksum and a 3-bit counter for
TSC1. Both codecs the pipeline can run with (the plain one and the precompiled one) are
held to the same frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import cantools
import pytest

from can_gateway.codec.dbc import Codec
from can_gateway.codec.fast import FastCodec
from can_gateway.config import Settings
from can_gateway.core import e2e
from can_gateway.core.contracts import Event, FaultCode
from can_gateway.core.signals import Phase
from can_gateway.core.strategy import OVERRIDE_OFF, EngineRequest, OverrideMode
from can_gateway.gateway.commands import CACHE_SIZE, CommandEncoder
from can_gateway.paths import default_dbc

DB = cantools.database.load_file(str(default_dbc()))
COMMAND_PGN = 0xFF20  # dbc/wheel_loader.dbc: GW_PhaseCommand
TSC1_PGN = 0x0000


@dataclass
class Counters:
    frames_out: int = 0


def make(
    codec_kind: str = "fast", settings: Settings | None = None
) -> tuple[CommandEncoder, Counters, list[Event]]:
    codec = Codec() if codec_kind == "plain" else FastCodec(Codec())
    counters, events = Counters(), []
    encoder = CommandEncoder(codec, settings or Settings(), counters, events)
    return encoder, counters, events


def decode(can_id: int, data: bytes) -> dict[str, float]:
    message = DB.get_message_by_frame_id(can_id)
    return dict(message.decode(data, decode_choices=False))


def command(encoder: CommandEncoder, **kw: object) -> tuple[int, bytes]:
    args = {
        "t": 1.0,
        "phase": Phase.TRAVEL,
        "confidence": 0.9,
        "regen": False,
        "power_kw": 0.0,
        "fault_value": 0,
        "recovered_kj": 0.0,
        **kw,
    }
    frame = encoder.phase_command(**args)  # type: ignore[arg-type]
    assert frame is not None
    return frame


CODECS = pytest.mark.parametrize("codec_kind", ["plain", "fast"])


# --------------------------------------------------------------------------- identifiers


@CODECS
def test_identifiers_carry_the_gateways_source_address_and_the_engines_destination(
    codec_kind,
) -> None:
    settings = Settings.model_validate(
        {"gateway": {"source_address": 0x42}, "engine": {"address": 0x03}}
    )
    encoder, _, _ = make(codec_kind, settings)
    assert e2e.pgn_of(encoder.command_id) == COMMAND_PGN
    assert e2e.source_address_of(encoder.command_id) == 0x42
    assert encoder.command_id >> 26 == 3  # the DBC's priority, kept
    tsc1 = encoder.engine_command_id
    assert tsc1 is not None
    # PGN 0 is destination-specific (PDU1): byte 1 of the id is the engine's address
    assert e2e.source_address_of(tsc1) == 0x42 and (tsc1 >> 8) & 0xFF == 0x03
    assert (tsc1 >> 16) & 0x3FF == TSC1_PGN and tsc1 >> 26 == 3


def test_the_engine_address_of_an_integrator_mapping_wins_over_the_engine_section() -> None:
    from test_mapping import EXAMPLE_TOML

    from can_gateway.codec.mapped import MappedCodec
    from can_gateway.config import load_settings

    settings = load_settings(EXAMPLE_TOML, environ={})
    assert settings.mapping is not None
    for engine_address, expected in ((0x07, 0x07), (None, settings.engine.address)):
        mapping = settings.mapping.model_copy(
            update={
                "command": settings.mapping.command.model_copy(
                    update={"engine_address": engine_address}
                )
            }
        )
        mapped = settings.model_copy(update={"mapping": mapping})
        codec = MappedCodec(mapped.mapping, mapped.gateway.dbc)
        encoder = CommandEncoder(codec, mapped, Counters(), [])
        assert encoder.engine_command_id is not None
        assert (encoder.engine_command_id >> 8) & 0xFF == expected


@CODECS
def test_the_gateway_may_send_only_its_own_messages_from_its_own_address(codec_kind) -> None:
    encoder, _, _ = make(codec_kind, Settings.model_validate({"gateway": {"source_address": 0x42}}))
    tsc1 = encoder.engine_command_id
    assert tsc1 is not None
    assert encoder.may_send(encoder.command_id) and encoder.may_send(tsc1)
    # the same messages from another source address, or a machine message, are not ours
    assert not encoder.may_send((encoder.command_id & ~0xFF) | 0x43)
    assert not encoder.may_send((tsc1 & ~0xFF) | 0x43)
    assert not encoder.may_send(DB.get_message_by_name("WL_Drive").frame_id)
    # TSC1 to another engine address is not what the settings allow either
    assert not encoder.may_send((tsc1 & ~0xFF00) | (0x05 << 8))


@CODECS
@pytest.mark.parametrize("tsc1", [True, False])
def test_a_new_source_address_moves_every_identifier_and_what_may_be_sent(codec_kind, tsc1) -> None:
    """The J1939 node claimed another address: the commands go out from it, and nothing
    may be sent from the old one any more (a cached frame of the old id is not reused)."""
    settings = Settings.model_validate(
        {"gateway": {"source_address": 0x80}, "engine": {"tsc1": tsc1}}
    )
    encoder, _, _ = make(codec_kind, settings)
    old_id, old_data = command(encoder)
    old_tsc1 = encoder.engine_command_id
    encoder.set_source(0x80)  # the same address: nothing moves
    assert encoder.command_id == old_id and encoder.source_address == 0x80
    encoder.set_source(0x81)
    assert encoder.source_address == 0x81
    assert encoder.command_id == (old_id & ~0xFF) | 0x81
    assert encoder.may_send(encoder.command_id) and not encoder.may_send(old_id)
    if tsc1:
        assert old_tsc1 is not None and encoder.engine_command_id == (old_tsc1 & ~0xFF) | 0x81
        assert encoder.may_send(encoder.engine_command_id) and not encoder.may_send(old_tsc1)
    else:
        assert encoder.engine_command_id is None
    # the gateway's other DBC messages follow too
    assert not any(encoder.may_send(i) and i & 0xFF == 0x80 for i in (old_id, old_tsc1 or 0))
    new_id, new_data = command(encoder)  # the same values as before: not the cached frame
    assert new_id == encoder.command_id
    # the same message (the DBC knows it under its default address): the counter went on
    assert decode(old_id, new_data)["Counter"] == (decode(old_id, old_data)["Counter"] + 1) % 16
    # a move to an address that shares no bit with the last: only the source byte changes
    encoder.set_source(0x22)
    assert encoder.command_id == (old_id & ~0xFF) | 0x22
    if tsc1:
        assert old_tsc1 is not None and encoder.engine_command_id == (old_tsc1 & ~0xFF) | 0x22


def test_without_tsc1_the_engine_request_is_not_sendable() -> None:
    encoder, _, _ = make(settings=Settings.model_validate({"engine": {"tsc1": False}}))
    on, _, _ = make()
    assert encoder.engine_command_id is None
    assert on.engine_command_id is not None
    assert not encoder.may_send(on.engine_command_id)
    assert encoder.may_send(encoder.command_id)
    assert encoder.allowed_tx_ids == {encoder.command_id}


# --------------------------------------------------------------------------- GW_PhaseCommand


@CODECS
@pytest.mark.parametrize("phase", list(Phase))
@pytest.mark.parametrize("regen", [False, True])
def test_phase_command_carries_the_decisions_values(codec_kind, phase, regen) -> None:
    encoder, _, _ = make(codec_kind)
    can_id, data = command(
        encoder,
        phase=phase,
        confidence=0.875,
        regen=regen,
        power_kw=12.34,
        fault_value=int(FaultCode.LOW_CONFIDENCE),
        recovered_kj=42.0,
    )
    assert can_id == encoder.command_id
    values = decode(can_id, data)
    assert values["Phase"] == int(phase)
    assert values["RegenEnable"] == int(regen)
    assert values["PhaseConfidence"] == 87.5
    assert values["RegenPowerLimit"] == pytest.approx(12.34)
    assert values["FaultCode"] == int(FaultCode.LOW_CONFIDENCE)
    assert values["RecoveredEnergyCycle"] == 42
    assert e2e.checksum_ok(COMMAND_PGN, data)


@CODECS
@pytest.mark.parametrize(
    ("confidence", "expected_pct"),
    [
        (0.0, 0.0),
        (1.0, 100.0),
        (0.5024, 50.0),  # the DBC's 0.5 % step, to the nearest
        (0.5026, 50.5),
        (0.99999, 100.0),
        (1.5, 100.0),  # clipped to the signal's range, never an error
        (-0.2, 0.0),
    ],
)
def test_confidence_is_sent_in_half_percent_steps_within_0_to_100(
    codec_kind, confidence, expected_pct
) -> None:
    encoder, _, events = make(codec_kind)
    values = decode(*command(encoder, confidence=confidence))
    assert values["PhaseConfidence"] == expected_pct
    assert events == []


@CODECS
@pytest.mark.parametrize(
    ("power_kw", "expected_kw"),
    [
        (0.0, 0.0),
        (12.344, 12.34),  # 0.01 kW, the DBC's step
        (12.346, 12.35),
        (0.0349, 0.03),  # the nearest step of the value asked, not of a value rounded finer
        (12.3449, 12.34),
        (299.999, 300.0),
        (300.0, 300.0),
        (450.0, 300.0),  # clipped to the signal's range
        (-5.0, 0.0),
    ],
)
def test_power_limit_is_sent_in_10_w_steps_within_0_to_300_kw(
    codec_kind, power_kw, expected_kw
) -> None:
    encoder, _, events = make(codec_kind)
    values = decode(*command(encoder, regen=True, power_kw=power_kw))
    assert values["RegenPowerLimit"] == pytest.approx(expected_kw, abs=1e-9)
    assert events == []


@CODECS
@pytest.mark.parametrize(
    ("recovered_kj", "expected"),
    [(0.0, 0), (41.6, 42), (41.4, 41), (250.0, 250), (250.6, 250), (900.0, 250), (-3.0, 0)],
)
def test_recovered_energy_is_sent_in_whole_kj_within_0_to_250(
    codec_kind, recovered_kj, expected
) -> None:
    encoder, _, events = make(codec_kind)
    assert decode(*command(encoder, recovered_kj=recovered_kj))["RecoveredEnergyCycle"] == expected
    assert events == []


@CODECS
def test_the_counter_counts_0_to_15_and_wraps_and_every_frame_is_counted(codec_kind) -> None:
    encoder, counters, _ = make(codec_kind)
    # the same values again and again (what a steady phase sends): one frame per counter
    frames = [command(encoder)[1] for _ in range(40)]
    assert [e2e.read_counter(f) for f in frames] == [k % 16 for k in range(40)]
    assert all(e2e.checksum_ok(COMMAND_PGN, f) for f in frames)
    assert frames[:16] == frames[16:32]  # same values, same counter: the same frame
    assert len(set(frames[:16])) == 16
    assert counters.frames_out == 40


@CODECS
def test_a_repeated_value_set_gives_the_frame_a_fresh_encoder_gives(codec_kind) -> None:
    """What is sent never depends on what was sent before, only on the values and the counter."""
    encoder, counters, _ = make(codec_kind)
    value_sets = [
        {"phase": Phase.LOADING, "confidence": 0.8},
        {"phase": Phase.TRAVEL, "confidence": 0.95, "regen": True, "power_kw": 20.0},
        {"phase": Phase.UNKNOWN, "confidence": 0.0, "fault_value": 1},
    ]
    sent = [command(encoder, **value_sets[k % 3]) for k in range(100)]
    for k, frame in enumerate(sent):
        fresh, _, _ = make(codec_kind)
        for _ in range(k % 16):
            command(fresh, phase=Phase.TRAVEL)  # steps the counter
        assert command(fresh, **value_sets[k % 3]) == frame
    assert counters.frames_out == 100


def test_the_frame_cache_stays_bounded_and_correct_when_full() -> None:
    encoder, counters, _ = make()
    n = CACHE_SIZE + 100  # every frame a new value set
    last = None
    for k in range(n):
        last = command(encoder, power_kw=(k % 30000) / 100.0, recovered_kj=k // 30000)
        assert len(encoder._cache) <= CACHE_SIZE  # memory: cleared when full
    assert counters.frames_out == n
    k = n - 1
    fresh, _, _ = make()
    for _ in range(k % 16):
        command(fresh, phase=Phase.TRAVEL)
    assert command(fresh, power_kw=(k % 30000) / 100.0, recovered_kj=k // 30000) == last


@CODECS
def test_safe_command_is_unknown_without_regeneration_on_the_same_counter(codec_kind) -> None:
    encoder, counters, _ = make(codec_kind)
    command(encoder, phase=Phase.TRAVEL, regen=True, power_kw=30.0, confidence=0.9)
    can_id, data = encoder.safe_command(2.0)
    assert can_id == encoder.command_id
    values = decode(can_id, data)
    assert values["Phase"] == int(Phase.UNKNOWN)
    assert values["RegenEnable"] == 0
    assert values["RegenPowerLimit"] == 0
    assert values["PhaseConfidence"] == 0
    assert values["FaultCode"] == int(FaultCode.NONE)
    assert values["RecoveredEnergyCycle"] == 0
    assert e2e.read_counter(data) == 1 and e2e.checksum_ok(COMMAND_PGN, data)
    assert counters.frames_out == 2


@CODECS
def test_a_frame_that_cannot_be_encoded_is_an_event_not_a_frame(codec_kind) -> None:
    """A value outside the DBC's range (here a fault code over 8 bits): no frame, an
    encode_error event at its time, nothing counted as sent, the counter not used up."""
    encoder, counters, events = make(codec_kind)
    command(encoder)
    assert encoder.phase_command(3.5, Phase.TRAVEL, 0.9, False, 0.0, 300) is None
    assert len(events) == 1
    assert (events[0].t, events[0].name) == (3.5, "encode_error")
    assert "FaultCode" in events[0].detail["error"]
    assert counters.frames_out == 1
    _, data = command(encoder)
    assert e2e.read_counter(data) == 1  # the failed frame took no counter value
    assert counters.frames_out == 2


# --------------------------------------------------------------------------- TSC1


@CODECS
@pytest.mark.parametrize(
    ("speed_rpm", "expected"),
    [
        (1800.0, 1800.0),
        (2050.1, 2050.125),  # 1/8 rpm, the DBC's step, to the nearest
        (2050.06, 2050.0),
        (9000.0, 8031.875),  # clipped to the signal's range
        (-10.0, 0.0),
    ],
)
def test_engine_request_sends_the_speed_in_eighth_rpm_steps(
    codec_kind, speed_rpm, expected
) -> None:
    encoder, counters, events = make(codec_kind)
    frame = encoder.engine_request(1.0, EngineRequest(OverrideMode.SPEED_CONTROL, speed_rpm))
    assert frame is not None and events == []
    can_id, data = frame
    assert can_id == encoder.engine_command_id
    values = decode(can_id, data)
    assert values["EngOverrideCtrlMode"] == int(OverrideMode.SPEED_CONTROL)
    assert values["EngRqedSpeed_SpeedLimit"] == expected
    assert e2e.j1939_71_ok(can_id, data)
    assert counters.frames_out == 1


@CODECS
def test_engine_request_constant_fields_say_low_priority_20_ms_temporary_control(
    codec_kind,
) -> None:
    encoder, _, _ = make(codec_kind)
    for request in (OVERRIDE_OFF, EngineRequest(OverrideMode.SPEED_CONTROL, 2000.0)):
        frame = encoder.engine_request(1.0, request)
        assert frame is not None
        values = decode(*frame)
        assert values["EngOverrideCtrlMode"] == int(request.mode)
        assert values["EngRqedSpeedCtrlConditions"] == 0  # transient optimized, disengaged
        assert values["OverrideCtrlModePriority"] == 3  # low: any other request wins
        assert values["TSC1TransmissionRate"] == 6  # 20 ms
        assert values["TSC1ControlPurpose"] == 31  # temporary powertrain control


@CODECS
def test_engine_counter_counts_0_to_7_apart_from_the_phase_commands(codec_kind) -> None:
    encoder, counters, _ = make(codec_kind)
    engine_counters, phase_counters = [], []
    for _ in range(20):
        phase_counters.append(e2e.read_counter(command(encoder)[1]))
        frame = encoder.engine_request(1.0, EngineRequest(OverrideMode.SPEED_CONTROL, 1900.0))
        assert frame is not None and e2e.j1939_71_ok(*frame)
        engine_counters.append(decode(*frame)["MessageCounter"])
    assert engine_counters == [k % 8 for k in range(20)]
    assert phase_counters == [k % 16 for k in range(20)]
    assert counters.frames_out == 40


@CODECS
def test_an_engine_request_that_cannot_be_encoded_is_an_event_not_a_frame(codec_kind) -> None:
    encoder, counters, events = make(codec_kind)
    assert encoder.engine_request(1.0, OVERRIDE_OFF) is not None
    bad = EngineRequest(7, 1800.0)  # type: ignore[arg-type]  # not a 2-bit mode
    assert encoder.engine_request(2.0, bad) is None
    assert [(e.t, e.name) for e in events] == [(2.0, "encode_error")]
    assert counters.frames_out == 1
    frame = encoder.engine_request(3.0, OVERRIDE_OFF)
    assert frame is not None and decode(*frame)["MessageCounter"] == 1


def test_every_codec_refuses_an_unsendable_value_with_a_value_error() -> None:
    """The codecs' contract (core.contracts.FrameCodec), which the encoder's event relies on:
    the plain and the mapped codec used to let cantools' own EncodeError out, so a value
    outside an integrator DBC's range stopped the gateway instead of giving an event."""
    from test_mapping import EXAMPLE_TOML

    from can_gateway.codec.mapped import MappedCodec
    from can_gateway.config import load_settings

    settings = load_settings(EXAMPLE_TOML, environ={})
    assert settings.mapping is not None
    mapped = MappedCodec(settings.mapping, settings.gateway.dbc)
    values = {
        "Phase": 0,
        "RegenEnable": 0,
        "PhaseConfidence": 0.0,
        "RegenPowerLimit": 0.0,
        "FaultCode": 300,  # 8 bits in every layout
        "RecoveredEnergyCycle": 0,
    }
    for codec in (Codec(), FastCodec(Codec()), mapped):
        with pytest.raises(ValueError, match="FaultCode|GwFault"):
            codec.encode("GW_PhaseCommand", values, 0)
        tsc1 = {
            "EngOverrideCtrlMode": 7,
            "EngRqedSpeedCtrlConditions": 0,
            "OverrideCtrlModePriority": 3,
            "EngRqedSpeed_SpeedLimit": 1800.0,
            "TSC1TransmissionRate": 6,
            "TSC1ControlPurpose": 31,
        }
        with pytest.raises(ValueError, match="EngOverrideCtrlMode"):
            codec.encode("TSC1", tsc1, 0)


def test_every_message_the_dbc_says_the_gateway_sends_is_sendable_from_its_address(
    tmp_path,
) -> None:
    """A DBC with a third gateway message (GW_Status): sendable with the gateway's address,
    not with the DBC's own source byte."""
    text = default_dbc().read_text()
    status = (
        "BO_ 2365530496 GW_Status: 8 Gateway\n"
        ' SG_ Alive : 0|8@1+ (1,0) [0|255] "" DriveECU\n'
        ' SG_ Counter : 48|4@1+ (1,0) [0|15] "" DriveECU\n'
        ' SG_ Checksum : 56|8@1+ (1,0) [0|255] "" DriveECU\n\n'
    )
    anchor = "BO_ 2348810368 TSC1"
    dbc = tmp_path / "with_status.dbc"
    dbc.write_text(text.replace(anchor, status + anchor, 1))
    codec = Codec(dbc)
    assert "GW_Status" in codec.gateway_messages()
    settings = Settings.model_validate({"gateway": {"source_address": 0x42}})
    encoder = CommandEncoder(codec, settings, Counters(), [])
    status_id = codec.frame_id("GW_Status", 0x42)
    assert encoder.may_send(status_id)
    assert not encoder.may_send(codec.frame_id("GW_Status"))  # the DBC's own 0x80
    tsc1 = encoder.engine_command_id
    assert tsc1 is not None
    assert encoder.allowed_tx_ids == {encoder.command_id, status_id, tsc1}


@pytest.mark.parametrize("codec_kind", ["plain", "fast"])
def test_tsc1_is_protected_over_the_identifier_it_is_sent_with(codec_kind) -> None:
    """The J1939-71 checksum covers the id: from address 0x42 to the engine at 0x03."""
    settings = Settings.model_validate(
        {"gateway": {"source_address": 0x42}, "engine": {"address": 0x03}}
    )
    encoder, _, _ = make(codec_kind, settings)
    for request in (OVERRIDE_OFF, EngineRequest(OverrideMode.SPEED_CONTROL, 2100.0)):
        frame = encoder.engine_request(1.0, request)
        assert frame is not None and frame[0] == encoder.engine_command_id
        assert e2e.j1939_71_ok(*frame)


class CountingCodec:
    """The pipeline's codec, counting what it is asked to encode."""

    def __init__(self) -> None:
        self.inner = FastCodec(Codec())
        self.encoded = 0

    def encode(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        self.encoded += 1
        return self.inner.encode(*args, **kwargs)

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        return getattr(self.inner, name)


def test_a_value_set_sent_before_is_not_encoded_again() -> None:
    """Commands repeat a handful of value sets: the frame of a value set and counter is
    encoded once, then sent from the cache (and still counted as sent)."""
    codec = CountingCodec()
    counters = Counters()
    encoder = CommandEncoder(codec, Settings(), counters, [])  # type: ignore[arg-type]
    for _ in range(3):
        for _ in range(16):
            command(encoder, phase=Phase.TRAVEL, confidence=0.9)
            encoder.engine_request(1.0, OVERRIDE_OFF)
    assert codec.encoded == 16 + 8  # one per counter value of each message
    assert counters.frames_out == 3 * 32
    encoder.safe_command(2.0)
    assert codec.encoded == 16 + 8 + 1  # a new value set
