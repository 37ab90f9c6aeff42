"""TSC1, the engine speed request: J1939-71 protection, the request's rule, the settings."""

from __future__ import annotations

import math

import cantools
import gateway_fixtures
import pytest
from gateway_fixtures import claim, cycle_signals, frames_from_signals

from can_gateway.codec.dbc import Codec
from can_gateway.config import Settings
from can_gateway.core import e2e, energy
from can_gateway.core.contracts import Decoded, Rejected, RejectReason
from can_gateway.core.strategy import OVERRIDE_OFF, EngineSpeedRequest, OverrideMode
from can_gateway.gateway.runtime import build_pipeline
from can_gateway.paths import default_dbc
from can_gateway.replay import replay_frames

TSC1_ID = 0x0C000080  # priority 3, PGN 0, to the engine at 0x00, from the gateway at 0x80


# --------------------------------------------------------------------------- J1939-71


def test_checksum_by_hand() -> None:
    # Override off, speed 0, rate 6, purpose 31, unused bytes 0xFF, counter 0:
    # S = 0xF0 + 0 + 0 + 0xFF + 0xFE + 0xFF + 0xFF + 0 + (0x80 + 0x00 + 0x00 + 0x0C) = 1399
    # (((1399 >> 6) & 3) + (1399 >> 3) + 1399) & 7 = (1 + 174 + 1399) & 7 = 6
    payload = bytes([0xF0, 0x00, 0x00, 0xFF, 0xFE, 0xFF, 0xFF, 0x00])
    assert e2e.j1939_71_checksum(TSC1_ID, payload, 0) == 6
    frame = e2e.protect_j1939_71(TSC1_ID, payload, 0)
    assert frame[7] == 0x60 and frame[:7] == payload[:7]
    assert e2e.j1939_71_ok(TSC1_ID, frame)
    # The identifier is covered: the same bytes sent from 0x81 fail (S + 1 -> checksum 7).
    assert not e2e.j1939_71_ok(TSC1_ID | 0x01, frame)
    with pytest.raises(ValueError):
        e2e.protect_j1939_71(TSC1_ID, payload, 8)  # the counter counts 0..7


def test_codec_encodes_and_decodes_tsc1_with_its_own_protection() -> None:
    codec = Codec()
    values = {
        "EngOverrideCtrlMode": 1,
        "EngRqedSpeedCtrlConditions": 0,
        "OverrideCtrlModePriority": 3,
        "EngRqedSpeed_SpeedLimit": 2050.125,
        "TSC1TransmissionRate": 6,
        "TSC1ControlPurpose": 31,
    }
    to_engine_3 = e2e.with_destination(TSC1_ID, 0x03)
    data = codec.encode("TSC1", values, 5, frame_id=to_engine_3)
    assert data[7] & 0x0F == 5 and e2e.j1939_71_ok(to_engine_3, data)
    assert int.from_bytes(data[1:3], "little") == round(2050.125 * 8)
    decoded = codec.decode(to_engine_3, data)
    assert isinstance(decoded, Decoded) and decoded.counter == 5
    assert decoded.values["EngRqedSpeed_SpeedLimit"] == 2050.125
    bad = bytearray(data)
    bad[1] ^= 0x01
    rejected = codec.decode(to_engine_3, bytes(bad))
    assert isinstance(rejected, Rejected) and rejected.reason == RejectReason.BAD_CRC


# --------------------------------------------------------------------------- the request


def test_request_rises_with_the_surplus_within_the_range_and_is_off_without_regen() -> None:
    shaft = energy.LOADER_SHAFT
    request = EngineSpeedRequest(shaft)
    assert request.step(0.0, False, 50.0) == OVERRIDE_OFF
    speeds = [request.step(0.02 * k, True, 60.0).speed_rpm for k in range(1, 400)]
    assert speeds[0] == pytest.approx(shaft.working_speed_rpm)
    assert all(b >= a for a, b in zip(speeds, speeds[1:], strict=False))
    assert speeds[-1] == pytest.approx(shaft.max_speed_rpm)  # 60 kW fills the store in seconds
    # The first steps: the surplus over auxiliaries + drag goes into J w dw/dt.
    omega0 = shaft.working_omega
    surplus = 60e3 - shaft.sink_power_w(omega0)
    expected = math.sqrt(omega0**2 + 2 * surplus * 0.02 / shaft.inertia_kgm2)
    assert speeds[1] * energy.RAD_PER_RPM == pytest.approx(expected, rel=1e-9)
    # Regeneration weaker than the sinks: no speed-up, the request stays at working speed.
    weak = EngineSpeedRequest(shaft)
    assert {weak.step(0.02 * k, True, 5.0).speed_rpm for k in range(50)} == {
        shaft.working_speed_rpm
    }
    # Off resets: the next regeneration starts from the working speed again.
    assert request.step(9.0, False, 60.0).mode == OverrideMode.DISABLED
    assert request.step(9.02, True, 60.0).speed_rpm == pytest.approx(shaft.working_speed_rpm)
    assert request.step(9.04, True, math.nan) == OVERRIDE_OFF


def test_the_request_integrates_gaps_up_to_max_step_and_uses_its_own_shaft() -> None:
    """Each tick steps core.energy.requested_omega_step over the time since the last tick,
    if that is at most MAX_STEP_S (0.5 s), with the request's shaft (here a lighter one)."""
    shaft = energy.ShaftParams(inertia_kgm2=0.8, aux_power_w=3_000.0, max_speed_rpm=2600.0)
    request = EngineSpeedRequest(shaft)
    omega = shaft.working_omega
    for t, dt in ((1.0, 0.0), (1.5, 0.5), (2.0001, 0.0), (2.0201, 2.0201 - 2.0001)):
        omega = energy.requested_omega_step(omega, 40e3, dt, shaft)
        got = request.step(t, True, 40.0)
        assert got.mode == OverrideMode.SPEED_CONTROL
        assert got.speed_rpm == pytest.approx(omega / energy.RAD_PER_RPM, rel=1e-12)
    assert omega > shaft.working_omega  # it did integrate something


# --------------------------------------------------------------------------- the pipeline


# gateway_fixtures' module-scoped models, under the names the tests ask for
model_path = gateway_fixtures.model_path


def _sent(settings: Settings, model_path) -> tuple[object, list[tuple[float, int, bytes]]]:
    pipeline = build_pipeline(settings, model_path)
    sent: list[tuple[float, int, bytes]] = []
    frames = frames_from_signals(pipeline.codec, cycle_signals(cycles=1, seed=3)[0], 1000.0)
    replay_frames(pipeline, frames, on_command=lambda t, i, d: sent.append((t, i, d)))
    return pipeline, sent


def test_settings_turn_tsc1_off_then_only_the_phase_command_is_sent(model_path) -> None:
    on_pipeline, on = _sent(Settings(), model_path)
    off_pipeline, off = _sent(Settings.model_validate({"engine": {"tsc1": False}}), model_path)
    # the J1939 node's frames (Address Claimed, DM1) apart: the same either way
    on_network = [x for x in on if on_pipeline.may_send_network(x[1])]
    off_network = [x for x in off if off_pipeline.may_send_network(x[1])]
    assert on_network == off_network and on_network[0][1] == 0x18EEFF80
    on = [x for x in on if x not in on_network]
    off = [x for x in off if x not in off_network]
    assert {i for _, i, _ in on} == {on_pipeline.commands.command_id, TSC1_ID}
    assert {i for _, i, _ in off} == {off_pipeline.commands.command_id}
    assert not off_pipeline.may_send(TSC1_ID)
    assert off_pipeline.safe_engine_command() is None
    # The phase commands themselves are the same frames either way.
    assert [x for x in on if x[1] != TSC1_ID] == off


def test_engine_address_from_the_settings(model_path) -> None:
    settings = Settings.model_validate({"engine": {"address": 0x01}})
    pipeline = build_pipeline(settings, model_path)
    assert pipeline.commands.engine_command_id == 0x0C000180
    assert not pipeline.may_send(0x0C000180)  # not before the J1939 claim stands
    claim(pipeline)
    assert pipeline.may_send(0x0C000180) and not pipeline.may_send(TSC1_ID)
    with pytest.raises(ValueError, match="max_speed_rpm"):
        Settings.model_validate({"engine": {"working_speed_rpm": 2000, "max_speed_rpm": 1900}})


def test_safe_engine_command_decodes_with_cantools_from_the_shipped_dbc(model_path) -> None:
    pipeline = build_pipeline(Settings(), model_path)
    assert pipeline.safe_engine_command() is None  # no TSC1 from an address not claimed
    claim(pipeline)
    frame = pipeline.safe_engine_command()
    assert frame is not None and frame[0] == TSC1_ID
    db = cantools.database.load_file(str(default_dbc()))
    message = db.get_message_by_frame_id(frame[0])
    assert message.name == "TSC1"
    decoded = message.decode(frame[1], decode_choices=False)
    assert decoded["EngOverrideCtrlMode"] == 0
    assert decoded["OverrideCtrlModePriority"] == 3
    assert frame[1][3] == 0xFF and frame[1][5] == 0xFF  # torque and reserved: not available


def test_the_integrator_mapping_sets_the_engine_address_and_the_source(model_path) -> None:
    from test_mapping import EXAMPLE_TOML

    from can_gateway.config import load_settings

    settings = load_settings(EXAMPLE_TOML, environ={})
    assert settings.mapping is not None
    mapped = settings.model_copy(
        update={
            "mapping": settings.mapping.model_copy(
                update={
                    "command": settings.mapping.command.model_copy(update={"engine_address": 0x07})
                }
            )
        }
    )
    pipeline = build_pipeline(mapped, model_path)
    # PGN 0 to the engine at 0x07, from the mapping's command source address (0x4A)
    assert pipeline.commands.engine_command_id == 0x0C00074A
    claim(pipeline)  # the node claims the mapping's command source address, 0x4A
    assert pipeline.node is not None and pipeline.node.address == 0x4A
    can_id, data = pipeline.safe_engine_command()
    assert can_id == 0x0C00074A and e2e.j1939_71_ok(can_id, data)
    assert pipeline.may_send(0x0C00074A) and not pipeline.may_send(0x0C00004A)
