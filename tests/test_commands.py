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
from can_gateway.core.contracts import Event
from can_gateway.core.signals import Phase
from can_gateway.core.strategy import OVERRIDE_OFF, EngineRequest
from can_gateway.gateway.commands import CommandEncoder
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
