"""Integrator mapping: units, mapped decode/encode, and the example replaying like the default layout."""

from __future__ import annotations

import collections
from pathlib import Path

import pytest
from gateway_fixtures import claim

from can_gateway.adapters.logfile import read_frames
from can_gateway.codec.dbc import Codec
from can_gateway.codec.mapped import (
    MappedCodec,
    MappingError,
    UnitError,
    default_mapping,
    unit_factor,
)
from can_gateway.config import ConfigError, Settings, load_settings
from can_gateway.core import e2e
from can_gateway.core.contracts import Decoded, Rejected, RejectReason
from can_gateway.gateway.runtime import StartupError, build_pipeline
from can_gateway.paths import default_model
from can_gateway.replay import replay_frames
from can_gateway.sim.buslog import frames as default_frames
from can_gateway.sim.buslog import write_bus_log
from can_gateway.sim.mapped_log import mapped_frames, write_mapped_log
from can_gateway.sim.simulate import simulate

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "integrator"
EXAMPLE_TOML = EXAMPLE / "gateway.toml"


@pytest.fixture(scope="module")
def example_settings() -> Settings:
    return load_settings(EXAMPLE_TOML, environ={})


@pytest.fixture(scope="module")
def example_codec(example_settings) -> MappedCodec:
    assert example_settings.mapping is not None
    return MappedCodec(example_settings.mapping)


def test_unit_table():
    assert unit_factor("kPa", "bar") == pytest.approx(0.01)
    assert unit_factor("MPa", "bar") == pytest.approx(10.0)
    assert unit_factor("psi", "bar") == pytest.approx(0.0689476, rel=1e-6)
    assert unit_factor("m/s", "km/h") == pytest.approx(3.6)
    assert unit_factor("mph", "km/h") == pytest.approx(1.609344)
    assert unit_factor("kph", "km/h") == 1.0
    with pytest.raises(UnitError, match="cannot convert kPa"):
        unit_factor("kPa", "km/h")
    with pytest.raises(UnitError, match="unknown unit 'furlong"):
        unit_factor("furlong/fortnight", "km/h")


def test_example_decodes_to_canonical_names_and_units(example_codec):
    c = example_codec
    values = {
        "BucketCylPressureDiff": -12.3,
        "BoomCylPressureDiff": 223.4,
        "VehicleSpeed": -7.25,
        "DirectionSelector": 2.0,  # reverse
        "DriveCircuitPressureDiff": -150.0,
    }
    tcu = c.encode_inputs("TCU_DriveStatus", values, 4)
    ccvs = c.encode_inputs("CCVS1", values, 0)
    hyd = c.encode_inputs("HYD_Pressures", values, 9)
    # raw layout: lever 1 = reverse on this bus, drive pressure inverted, kPa
    raw = c.db.get_message_by_name("TCU_DriveStatus").decode(tcu, decode_choices=False)
    assert raw["DirectionLever"] == 1 and raw["TravelDirection"] == 1
    assert raw["HydrostatDeltaP"] == 15000 and raw["RollingCounter"] == 4
    assert ccvs[4:] == b"\xff" * 4  # unused CCVS1 bytes are J1939 "not available"
    got = {}
    for name, data in (("TCU_DriveStatus", tcu), ("CCVS1", ccvs), ("HYD_Pressures", hyd)):
        decoded = c.decode(c.frame_id(name), data)
        assert isinstance(decoded, Decoded) and decoded.message == name
        got.update(decoded.values)
    assert got == pytest.approx(values, abs=1 / 256)
    assert got["DirectionSelector"] == 2.0
    # the HYD_Pressures CRC is checked, CCVS1 has none (a flipped byte is just a value)
    bad = bytearray(hyd)
    bad[0] ^= 1
    assert c.decode(c.frame_id("HYD_Pressures"), bad) == Rejected(
        RejectReason.BAD_CRC, "HYD_Pressures"
    )
    assert isinstance(c.decode(c.frame_id("CCVS1"), ccvs[:1] + b"\x00" + ccvs[2:]), Decoded)


def test_sign_source_and_synthetic_alive_counter():
    settings = load_settings(EXAMPLE_TOML, environ={})
    assert settings.mapping is not None
    c = MappedCodec(settings.mapping)  # fresh: no sign seen yet
    ccvs = c.encode_inputs("CCVS1", {"VehicleSpeed": 5.0}, 0)
    first = c.decode(c.frame_id("CCVS1"), ccvs)
    assert isinstance(first, Rejected) and "no sign yet" in first.detail
    counters = [c.decode(c.frame_id("CCVS1"), ccvs) for _ in range(2)]
    c.decode(
        c.frame_id("TCU_DriveStatus"),
        c.encode_inputs(
            "TCU_DriveStatus",
            {"VehicleSpeed": -5.0, "DirectionSelector": 2.0, "DriveCircuitPressureDiff": 0.0},
            0,
        ),
    )
    after = c.decode(c.frame_id("CCVS1"), ccvs)
    assert isinstance(after, Decoded) and after.values["VehicleSpeed"] == pytest.approx(-5.0)
    # no counter on the wire: a running frame count stands in, so repeats are not "stale"
    assert [getattr(x, "counter", None) for x in counters] == [None, None]
    again = c.decode(c.frame_id("CCVS1"), ccvs)
    assert (after.counter, getattr(again, "counter", None)) == (0, 1)


def test_command_goes_out_in_the_integrators_layout(example_settings, example_codec):
    c = example_codec
    canonical = {
        "Phase": 1,
        "RegenEnable": 1,
        "PhaseConfidence": 87.5,
        "RegenPowerLimit": 12.34,
        "FaultCode": 0,
        "RecoveredEnergyCycle": 0,
    }
    data = c.encode("GW_PhaseCommand", canonical, 3)
    frame_id = c.frame_id("GW_PhaseCommand", 0x80)
    assert frame_id & 0xFF == 0x4A  # mapping.command.source_address wins
    assert e2e.checksum_ok(e2e.pgn_of(frame_id), data) and e2e.read_counter(data) == 3
    raw = c.command.decode(data, decode_choices=False)
    assert raw["CyclePhase"] == 2  # loading is 2 on this bus
    assert raw["RegenRequest"] == 1
    assert raw["CycleConfidence"] == 88  # 1 % per bit
    assert raw["RegenLimit"] == pytest.approx(12.3)


def test_default_mapping_frames_equal_the_plain_codec():
    plain = Codec()
    mapped = MappedCodec(default_mapping())
    result = simulate(1, 3)
    for _t, can_id, data in list(default_frames(result, seed=1))[:400]:
        a, b = plain.decode(can_id, data), mapped.decode(can_id, data)
        assert type(a) is type(b) is Decoded
        assert a.message == b.message and a.counter == b.counter
        assert a.values == pytest.approx({k: v for k, v in b.values.items()})
    # and the default mapping re-encodes the simulator's frames byte for byte
    ours = list(
        mapped_frames(result, mapped, seed=1, offsets_ms={"WL_Hydraulics": 1.0, "WL_Drive": 6.0})
    )
    theirs = list(default_frames(result, seed=1))
    assert [f[1:] for f in ours[:400]] == [f[1:] for f in theirs[:400]]


def test_bad_mappings_are_one_line(tmp_path):
    text = EXAMPLE_TOML.read_text().replace('signal = "LiftCylDeltaP"', 'signal = "LiftPressure"')
    broken = tmp_path / "gateway.toml"
    broken.write_text(text)
    (tmp_path / "integrator.dbc").write_text((EXAMPLE / "integrator.dbc").read_text())
    settings = load_settings(broken, environ={})
    with pytest.raises(
        StartupError,
        match="^mapping: inputs.BoomCylPressureDiff: message "
        "HYD_Pressures has no signal LiftPressure$",
    ):
        build_pipeline(settings)
    broken.write_text(text.replace("[mapping.inputs.BoomCylPressureDiff]", "[mapping.inputs.Boom]"))
    with pytest.raises(ConfigError, match="mapping: .*unknown input Boom "):
        load_settings(broken, environ={})
    with pytest.raises(MappingError, match="not mapped"):
        MappedCodec(default_mapping().model_copy(update={"inputs": {}}))


@pytest.mark.skipif(not default_model().exists(), reason="no shipped model")
def test_example_log_replays_with_the_default_layouts_decisions(tmp_path, example_settings):
    """Acceptance: the same simulated machine in both layouts, the same decisions."""
    result = simulate(2, 11)
    write_bus_log(result, tmp_path / "default.log", seed=5)
    assert example_settings.mapping is not None
    write_mapped_log(result, MappedCodec(example_settings.mapping), tmp_path / "mapped.log", seed=5)
    runs = {}
    for name, settings in (("default", Settings()), ("mapped", example_settings)):
        pipeline = build_pipeline(settings)
        decisions: list[dict] = []
        sent: set[int] = set()
        replay_frames(
            pipeline,
            read_frames(tmp_path / f"{name}.log"),
            on_decision=decisions.append,
            on_command=lambda t, can_id, data, sent=sent: sent.add(can_id),
            batch=64,
        )
        assert not pipeline.counters.rejected, pipeline.counters.rejected
        runs[name] = (decisions, sent)
    default, mapped = runs["default"][0], runs["mapped"][0]
    assert len(default) == len(mapped) == len(result.t)
    assert [d["t"] for d in default] == [d["t"] for d in mapped]
    for key in ("phase", "raw_phase", "regen", "fault"):
        assert [d[key] for d in default] == [d[key] for d in mapped], key
    # up to unit rounding: CCVS1 resolves 1/256 km/h where WL_Drive resolves 0.01
    assert (
        max(abs(a["confidence"] - b["confidence"]) for a, b in zip(default, mapped, strict=True))
        < 0.01
    )
    assert {d["phase"] for d in mapped} >= {"travel", "loading", "unloading"}
    # GW_PhaseCommand and TSC1 (PGN 0, to the engine at 0x00), from the gateway's address
    # GW_PhaseCommand and TSC1 (PGN 0, to the engine at 0x00), from the gateway's address,
    # which its J1939 node claims first (Address Claimed) and reports DM1 from
    assert runs["default"][1] == {0x0CFF2080, 0x0C000080, 0x18EEFF80, 0x18FECA80}
    assert runs["mapped"][1] == {0x0CFF504A, 0x0C00004A, 0x18EEFF4A, 0x18FECA4A}


def test_shipped_example_log_is_what_simulate_writes(tmp_path, capsys):
    """examples/integrator/bus.log is `simulate --cycles 2 --seed 7 --config gateway.toml`."""
    from can_gateway.cli import main

    args = ["simulate", "--out", str(tmp_path), "--cycles", "2", "--seed", "7"]
    assert main([*args, "--config", str(EXAMPLE_TOML)]) == 0
    assert (tmp_path / "bus.log").read_bytes() == (EXAMPLE / "bus.log").read_bytes()
    assert (tmp_path / "truth.csv").read_bytes() == (EXAMPLE / "truth.csv").read_bytes()
    capsys.readouterr()
    bad = tmp_path / "nomap.toml"
    bad.write_text("[gateway]\nsource_address = 0x80\n")
    assert main([*args, "--config", str(bad)]) == 2
    assert "no [mapping] section" in capsys.readouterr().err


@pytest.mark.skipif(not default_model().exists(), reason="no shipped model")
def test_a_message_without_e2e_still_times_out(example_settings):
    """CCVS1 has no counter and no CRC: silence it for 0.4 s and the gateway goes safe."""
    pipeline = build_pipeline(example_settings)
    assert not pipeline.may_send(0x0CFF504A)  # not before the J1939 claim stands
    claim(pipeline)
    assert pipeline.may_send(0x0CFF504A) and not pipeline.may_send(0x0CFF2080)
    pipeline = build_pipeline(example_settings)
    frames = list(read_frames(EXAMPLE / "bus.log"))
    t0 = frames[0][0]
    gap = (t0 + 20.0, t0 + 20.4)
    kept = [f for f in frames if not (f[1] >> 8 & 0xFFFF == 0xFEF1 and gap[0] <= f[0] < gap[1])]
    decisions: list[dict] = []
    replay_frames(pipeline, kept[: len(kept) // 3], on_decision=decisions.append)
    inside = [d for d in decisions if gap[0] + 0.08 <= d["t"] < gap[1]]
    # a fault acts at once: the decisions still owed for the samples just before it (the
    # supervisor's lag) are given up to it
    lag_s = pipeline.decision_lag_s - pipeline.period
    before = [d for d in decisions if gap[0] - 2.0 <= d["t"] < gap[0] - lag_s]
    assert inside and all(d["fault"] == "input_timeout" for d in inside)
    assert all(d["phase"] == "unknown" and not d["regen"] for d in inside)
    assert all(d["fault"] is None for d in before)
    assert pipeline.monitor.counters()["event.CCVS1.timeout"] == 1


@pytest.mark.skipif(not default_model().exists(), reason="no shipped model")
def test_service_runs_the_example_mapping_on_the_virtual_bus(example_settings):
    """Live path: acceptance filters on the mapped messages, commands in GW_CycleState from 0x4A."""
    import asyncio
    import io
    import threading
    import time
    import uuid

    import can

    from can_gateway.live.service import GatewayService
    from can_gateway.logs import configure_logging

    channel = f"map-{uuid.uuid4().hex[:8]}"
    settings = example_settings.model_copy(
        update={
            "bus": example_settings.bus.model_copy(
                update={"interface": "virtual", "channel": channel}
            )
        }
    )
    decisions: list[dict] = []
    service = GatewayService(
        settings,
        build_pipeline(settings),
        log=configure_logging("warning", "json", io.StringIO()),
        handle_signals=False,
        on_tick=lambda r: decisions.append(r.decision),
    )
    assert settings.mapping is not None
    codec = MappedCodec(settings.mapping)
    machine = can.Bus(interface="virtual", channel=channel)
    listener = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()

    # Simulated before the clock starts: under a loaded CI box the simulation itself can
    # take seconds, and the player would then burst or miss the service's run.
    result = simulate(1, 3)
    offset = [0.0]

    def play() -> None:
        offset[0] = time.time() + 0.05 - float(result.t[0])
        for stamp, can_id, data in mapped_frames(result, codec, seed=1):
            delay = stamp + offset[0] - time.time()
            if (delay > 0 and stop.wait(delay)) or stop.is_set():
                return
            machine.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=True))

    def valid_decisions() -> list[dict]:
        return [d for d in decisions if d["fault"] is None and d["raw_phase"] != "unknown"]

    async def run() -> int:
        async def stop_when_seen() -> None:
            # at least 3 s; longer (up to 20 s) while a starved host has not yet let the
            # inputs through: the check is that they reach the model, not how fast
            loop = asyncio.get_running_loop()
            started = loop.time()
            while loop.time() - started < 20.0:
                await asyncio.sleep(0.1)
                if loop.time() - started >= 3.0 and len(valid_decisions()) > 10:
                    break
            service.stop()

        watcher = asyncio.ensure_future(stop_when_seen())
        try:
            return await service.run()
        finally:
            watcher.cancel()

    player = threading.Thread(target=play, daemon=True)
    player.start()
    try:
        assert asyncio.run(run()) == 0
    finally:
        stop.set()
        player.join(2.0)
    commands = []
    while (msg := listener.recv(timeout=0)) is not None:
        if msg.arbitration_id & 0xFFFF00 == 0xFF5000:
            commands.append(msg)
    machine.shutdown()
    listener.shutdown()
    assert len(commands) > 100
    assert {m.arbitration_id for m in commands} == {0x0CFF504A}
    assert all(e2e.checksum_ok(0xFF50, bytes(m.data)) for m in commands)
    # the mapped inputs reach the model (a starved build machine may add a timeout or two)
    valid = valid_decisions()
    mc = service.pipeline.monitor.counters()
    faults = collections.Counter((d["fault"], d["raw_phase"]) for d in decisions)
    assert len(valid) > 10, (faults, {k: v for k, v in mc.items() if "sample" in k})
    assert not service.pipeline.counters.rejected


def test_any_database_cantools_loads_kcd(tmp_path):
    """The same bus described as KCD instead of DBC: same mapping, same decoded values."""
    import cantools

    db = cantools.database.load_file(str(EXAMPLE / "integrator.dbc"))
    (tmp_path / "integrator.kcd").write_text(db.as_kcd_string())
    text = EXAMPLE_TOML.read_text().replace('dbc = "integrator.dbc"', 'dbc = "integrator.kcd"')
    (tmp_path / "gateway.toml").write_text(text)
    kcd = load_settings(tmp_path / "gateway.toml", environ={}).mapping
    dbc = load_settings(EXAMPLE_TOML, environ={}).mapping
    assert kcd is not None and dbc is not None
    a, b = MappedCodec(dbc), MappedCodec(kcd)
    assert b.path.suffix == ".kcd"
    frames = list(read_frames(EXAMPLE / "bus.log"))[:600]
    for f in frames:
        assert a.decode(f[1], f[2]) == b.decode(f[1], f[2])


def test_bit_field_decode_equals_cantools_on_random_payloads(example_codec):
    """The straight bit-field read gives cantools' values for every mapped message."""
    import random

    rng = random.Random(5)
    for rx in example_codec._rx.values():
        assert rx.fields is not None
        for _ in range(300):
            data = bytes(rng.randrange(256) for _ in range(8))
            reference = rx.message.decode(data, decode_choices=False, scaling=True)
            for name, value in rx.read(data).items():
                assert value == reference[name], (rx.name, name, data.hex())
