"""The pipeline, driven by scripted frames: no bus, no clock (time is an argument)."""

from __future__ import annotations

import json
import math

import cantools
import gateway_fixtures
import numpy as np
import pytest
from gateway_fixtures import cycle_signals, frames_from_signals
from hypothesis import given, settings
from hypothesis import strategies as st

from can_gateway.codec.dbc import Codec
from can_gateway.config import Settings
from can_gateway.core import e2e
from can_gateway.core.contracts import Frame
from can_gateway.core.signals import COMMAND_MESSAGE, SAMPLE_PERIOD_S
from can_gateway.gateway.pipeline import Pipeline
from can_gateway.gateway.runtime import build_pipeline
from can_gateway.gateway.ticks import TickDriver
from can_gateway.replay import replay_frames

P = SAMPLE_PERIOD_S
# Most tests here are about decisions and commands, not the J1939 claim: their pipeline has
# no node ([j1939] enabled = false), so a command goes out from the first tick. The claim's
# own effect on the pipeline is tested with the node on (test_pipeline_j1939.py, and below).
NO_NODE = Settings.model_validate({"j1939": {"enabled": False}})
CLAIM_TICKS = 13  # ticks without a command after the Address Claimed: ceil(250 ms / 20 ms)


# gateway_fixtures' module-scoped models, under the names the tests ask for
model_path = gateway_fixtures.model_path


@pytest.fixture
def pipeline(model_path) -> Pipeline:
    return build_pipeline(NO_NODE, model_path)


@pytest.fixture(scope="module")
def signals():
    return cycle_signals(cycles=2, seed=3)


def run(
    pipeline: Pipeline,
    frames,
    batch: int = 1,
    overlap: bool = False,
    engine=None,
    network=None,
):
    """Decisions and GW_PhaseCommand frames; TSC1 frames go to `engine` when given, the J1939
    node's frames to `network` when given."""
    decisions, commands = [], []

    def sent(t, can_id, data):
        if can_id == pipeline.commands.command_id:
            commands.append((t, can_id, data))
        elif pipeline.may_send_network(can_id):
            if network is not None:
                network.append((t, can_id, data))
        elif engine is not None:
            engine.append((t, can_id, data))
        else:
            assert can_id == pipeline.commands.engine_command_id, f"unexpected frame {can_id:#x}"

    replay_frames(
        pipeline,
        frames,
        on_decision=decisions.append,
        on_command=sent,
        batch=batch,
        overlap=overlap,
    )
    return decisions, commands


def test_one_decision_per_sample_on_the_sample_clock(model_path, signals):
    sig, _ = signals
    t0 = 1000.0
    pipeline = build_pipeline(Settings(), model_path)  # with the J1939 node
    network = []
    decisions, commands = run(
        pipeline, frames_from_signals(pipeline.codec, sig, t0), network=network
    )
    assert len(decisions) == len(sig)
    ts = np.array([d["t"] for d in decisions])
    # each about the sample the supervisor's lag before its tick's (the first ones, before
    # any sample, are UNKNOWN placeholders)
    lag = pipeline.supervisor.lag_samples
    np.testing.assert_allclose(ts, t0 + (np.arange(len(sig)) - lag) * P, atol=1e-6)
    assert all(d["phase"] == "unknown" and d["fault"] == "starting" for d in decisions[:lag])
    # a command every 20 ms, also while starting, once the J1939 claim stands: Address
    # Claimed at the first tick, the first command 250 ms later (the next tick on the grid)
    assert len(commands) == len(decisions) - CLAIM_TICKS
    assert network[0][1] == 0x18EEFF80 and network[0][0] < commands[0][0]
    assert commands[0][0] - network[0][0] == pytest.approx(CLAIM_TICKS * P)
    assert pipeline.counters.commands_held == 2 * CLAIM_TICKS  # GW_PhaseCommand + TSC1
    assert set(json.loads(decisions[0].line())) == {
        "t",
        "phase",
        "raw_phase",
        "confidence",
        "regen",
        "fault",
        "recovered_kj",
    }


def test_phases_follow_the_inputs(pipeline, signals):
    sig, labels = signals
    decisions, _ = run(pipeline, frames_from_signals(pipeline.codec, sig))
    phases = [d["phase"] for d in decisions]
    agree = np.mean([p == truth for p, truth in zip(phases, labels, strict=True)])
    assert agree > 0.8
    assert {"travel", "loading", "unloading"} <= set(phases)
    assert decisions[0]["phase"] == "unknown" and decisions[0]["fault"] == "starting"


def test_every_command_is_the_gateways_own_message_with_counter_and_crc(pipeline, signals):
    sig, _ = signals
    _, commands = run(pipeline, frames_from_signals(pipeline.codec, sig[:300]))
    db = cantools.database.load_file(str(pipeline.codec.path))
    message = db.get_message_by_name(COMMAND_MESSAGE)
    pgn = e2e.pgn_of(message.frame_id)
    previous = None
    for _, can_id, data in commands:
        assert can_id == (message.frame_id & ~0xFF) | 0x80
        assert pipeline.may_send(can_id)
        assert e2e.checksum_ok(pgn, data)
        decoded = message.decode(data, decode_choices=False)
        assert decoded["Phase"] in (0, 1, 2, 3)
        counter = e2e.read_counter(data)
        if previous is not None:
            assert e2e.counter_delta(previous, counter) == 1
        previous = counter


def test_the_gateway_may_send_only_its_own_messages(pipeline):
    own = {pipeline.codec.frame_id(COMMAND_MESSAGE, 0x80), 0x0C000080}  # + TSC1 to 0x00
    assert pipeline.commands.allowed_tx_ids == own
    refused = [i for i in range(0, 0x800) if pipeline.may_send(i)]  # every standard id
    assert refused == []
    for message in Codec().db.messages:
        for sa in range(256):
            can_id = (message.frame_id & ~0xFF) | sa
            assert pipeline.may_send(can_id) == (can_id in own)
    for da in range(256):  # TSC1 only to the engine's address
        assert pipeline.may_send(0x0C000080 | da << 8) == (da == 0)
    rng = np.random.default_rng(0)
    for can_id in rng.integers(0, 1 << 29, 20000):
        assert pipeline.may_send(int(can_id)) == (int(can_id) in own)


def test_command_values_round_trip_through_cantools(pipeline, signals):
    sig, _ = signals
    decisions, commands = run(pipeline, frames_from_signals(pipeline.codec, sig[:400]))
    message = cantools.database.load_file(str(pipeline.codec.path)).get_message_by_name(
        COMMAND_MESSAGE
    )
    names = ["travel", "loading", "unloading", "unknown"]
    for d, (_, _, data) in zip(decisions, commands, strict=True):
        v = message.decode(data, decode_choices=False)
        assert names[v["Phase"]] == d["phase"]
        assert v["RegenEnable"] == int(d["regen"])
        assert abs(v["PhaseConfidence"] - 100 * d["confidence"]) <= 0.25 + 1e-9
        assert (v["FaultCode"] == 0) == (d["fault"] is None)


def test_a_missing_message_ends_in_unknown_within_100_ms_and_commands_continue(pipeline, signals):
    sig, _ = signals
    stop = 250
    skip = {(k, "WL_Drive") for k in range(stop, len(sig))}
    frames = frames_from_signals(pipeline.codec, sig[:400], skip=skip)
    decisions, commands = run(pipeline, frames)
    assert len(commands) == len(decisions) == 400
    last_valid_frame_t = 1000.0 + (stop - 1) * P + 0.004
    for d in decisions:
        if (
            d["t"] + pipeline.decision_lag_s > last_valid_frame_t + 0.1
        ):  # the tick deciding it ran 100 ms after the last frame
            assert d["phase"] == "unknown" and not d["regen"] and d["fault"] == "input_timeout"
    assert decisions[stop - 5]["phase"] != "unknown"


def test_a_gap_in_the_log_shows_every_tick_and_recovers(pipeline, signals):
    sig, _ = signals
    frames = frames_from_signals(pipeline.codec, sig[:300])
    gap = [f for f in frames if not 1000.0 + 100 * P <= f.t < 1000.0 + 150 * P]
    decisions, _ = run(pipeline, gap)
    assert len(decisions) == 300  # the silent second still ticks, as it would live
    in_gap = decisions[110:150]
    assert all(d["phase"] == "unknown" for d in in_gap)
    assert decisions[-1]["phase"] != "unknown"


def test_a_clock_jump_is_reported_and_does_not_tick_through_hours(pipeline, signals):
    sig, _ = signals
    first = frames_from_signals(pipeline.codec, sig[:100], t0=1000.0)
    second = frames_from_signals(pipeline.codec, sig[100:200], t0=1000.0 + 3600.0)
    decisions, _ = run(pipeline, first + second)
    assert len(decisions) < 200 + 5.0 / P + 5
    assert pipeline.counters.clock_events == {"clock_jump": 1}
    assert decisions[-1]["phase"] != "unknown"


@pytest.mark.parametrize(
    ("frame", "reason"),
    [
        (dict(can_id=0x18FF1021, data=bytes(8)), "bad_crc"),
        (dict(can_id=0x18FF1021, data=bytes(7)), "wrong_length"),
        (dict(can_id=0x18FF1021, data=bytes(9)), "wrong_length"),
        (dict(can_id=0x18FEF100, data=bytes(8)), "unknown_id"),
        (dict(can_id=0x123, data=bytes(8), is_extended=False), "not_extended"),
        (dict(can_id=0x18FF1021, data=b"", is_remote=True), "remote_frame"),
        (dict(can_id=0x40, data=bytes(8), is_error=True), "error_frame"),
    ],
)
def test_every_rejected_frame_is_counted_by_reason(pipeline, frame, reason):
    frame = dict(frame)
    accepted = pipeline.on_frame(Frame(1.0, **frame))
    assert accepted is False
    assert pipeline.counters.rejected == {reason: 1}
    assert pipeline.counters.frames_in == 1


def test_the_gateways_own_command_on_the_bus_is_not_read_as_input(pipeline):
    data = pipeline.safe_command()
    assert pipeline.on_frame(Frame(1.0, data[0], data[1])) is False
    assert pipeline.counters.rejected == {"unknown_id": 1}


def test_any_source_address_passes_unless_filtered(model_path, signals):
    sig, _ = signals
    frames = frames_from_signals(Codec(), sig[:100], source_addresses=(0x55, 0x66))
    open_pipeline = build_pipeline(Settings(), model_path)
    run(open_pipeline, frames)
    assert open_pipeline.counters.frames_accepted == len(frames)
    filtered = build_pipeline(
        Settings.model_validate({"bus": {"source_addresses": [0x21, 0x03]}}), model_path
    )
    decisions, _ = run(filtered, frames)
    assert filtered.counters.rejected == {"source_address": len(frames)}
    assert all(d["phase"] == "unknown" for d in decisions)


def test_error_frames_switch_regen_off_and_are_reported_once_per_change(pipeline, signals):
    sig, _ = signals
    frames = frames_from_signals(pipeline.codec, sig[:300])
    driver = TickDriver(pipeline)
    results = []
    for f in frames:
        results += driver.frame(f)
        if 1000.0 + 150 * P <= f.t < 1000.0 + 160 * P:
            results += driver.frame(Frame(f.t, 0x40, bytes(8), is_error=True))  # bus-off, repeated
    events = [e.name for e in pipeline.drain_events()]
    assert events.count("bus_fault") == 1
    assert pipeline.counters.error_frames == 20
    # the commands of the ticks within the hold (a decision's tick: its t + the decision lag)
    lag_s = pipeline.decision_lag_s
    during = [r for r in results if 1000.0 + 151 * P <= r.decision["t"] + lag_s < 1000.0 + 200 * P]
    assert during and all(not r.decision["regen"] and r.decision["fault"] for r in during)
    assert all(e2e.read_counter(r.command[1]) is not None for r in during)


@pytest.mark.parametrize("overlap", [False, True])
def test_batched_replay_gives_the_decisions_of_one_call_per_tick(model_path, signals, overlap):
    sig, _ = signals
    # with a gap, so batches also end in stretches without windows
    frames = [
        f
        for f in frames_from_signals(Codec(), sig)
        if not 1000.0 + 300 * P <= f.t < 1000.0 + 340 * P
    ]
    n1, n2 = [], []  # with the J1939 node: its frames are the same too
    single, c1 = run(build_pipeline(Settings(), model_path), frames, batch=1, network=n1)
    batched, c2 = run(
        build_pipeline(Settings(), model_path), frames, batch=16, overlap=overlap, network=n2
    )
    assert c1 == c2  # the same commands, bytes and times
    assert n1 == n2 and n1[0][1] == 0x18EEFF80
    assert [(d["t"], d["phase"], d["raw_phase"], d["regen"], d["fault"]) for d in single] == [
        (d["t"], d["phase"], d["raw_phase"], d["regen"], d["fault"]) for d in batched
    ]
    np.testing.assert_allclose(
        [d["confidence"] for d in single], [d["confidence"] for d in batched], atol=1e-4
    )


def test_a_model_that_returns_nan_gives_unknown_not_a_crash(model_path, signals):
    sig, _ = signals
    pipeline = build_pipeline(NO_NODE, model_path)  # about the model, a command every tick

    class NanScorer:
        def predict(self, windows):
            return np.full((len(windows), 3), np.nan, dtype=np.float32)

    pipeline.feed.scorer = NanScorer()
    decisions, commands = run(pipeline, frames_from_signals(pipeline.codec, sig[:200]))
    assert all(d["phase"] == "unknown" and not d["regen"] for d in decisions)
    assert decisions[-1]["fault"] == "model_fault"
    assert len(commands) == 200


frame_strategy = st.tuples(
    st.sampled_from(
        # machine, own, foreign and error identifiers; J1939 Address Claimed and Requests
        [0x18FF1021, 0x18FF1103, 0x18FF2080, 0x18FF10AA, 0x0CFF1021, 0x18FEF100, 0x123, 0x40]
        + [0x18EEFF21, 0x18EEFF80, 0x18EAFF21, 0x18EA8021, 0x18EA8080, 0x1CEC8021]
    ),
    st.binary(min_size=0, max_size=12),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.one_of(
        st.floats(0.0, 0.1),
        st.just(-2.0),
        st.just(-0.005),
        st.just(7.0),
        st.just(math.nan),
        st.just(math.inf),
    ),
)


@pytest.fixture(scope="module")
def parts(model_path):
    template = build_pipeline(Settings(), model_path)
    return template.codec, template.feed.scorer, template.spec


@settings(max_examples=150, deadline=None)
@given(st.lists(frame_strategy, max_size=40))
def test_random_frames_never_raise_and_are_all_counted(parts, frames):
    codec, scorer, spec = parts
    pipeline = Pipeline(Settings(), codec, scorer, spec=spec)
    driver = TickDriver(pipeline)
    t = 0.0
    for can_id, data, ext, rtr, err, dt in frames:
        t += dt if math.isfinite(dt) else 0.0
        stamp = t if math.isfinite(dt) else dt
        driver.frame(Frame(stamp, can_id, data, ext, rtr, err))
    driver.finish()
    c = pipeline.counters
    assert c.frames_in == len(frames)
    # every frame accepted, rejected or (J1939 network management) handed to the node
    assert c.frames_accepted + sum(c.rejected.values()) + c.network_in == c.frames_in
