"""The J1939 node inside the pipeline: claim before commands, answers, contention, DM1.

Driven through replay_frames (the same TickDriver and Pipeline as live), on frames made
from signal arrays with another node's frames merged in. What is checked is what goes on
the bus: the TX frames in order, stamped with the tick that sent them.
"""

from __future__ import annotations

import re

import gateway_fixtures
import numpy as np
import pytest
from gateway_fixtures import cycle_signals, frames_from_signals

from can_gateway.config import Settings
from can_gateway.core import e2e
from can_gateway.core.contracts import FaultCode, Frame
from can_gateway.core.j1939 import CLAIM_WAIT_S, FAULT_DTCS, Name
from can_gateway.core.ood import PRESSURE_SIGNALS
from can_gateway.core.signals import INPUT_SIGNALS, SAMPLE_PERIOD_S
from can_gateway.gateway.runtime import build_pipeline
from can_gateway.replay import replay_frames

P = SAMPLE_PERIOD_S
T0 = 1000.0
CLAIMED = 0x18EEFF80
PEER = 0x21
# lower than any NAME of the gateway's defaults (function 30, industry group 2)
LOWER = Name(identity_number=7, function=0, industry_group=0, arbitrary_address_capable=False)
HIGHER = Name(identity_number=9, manufacturer_code=2047)  # higher than the default


# gateway_fixtures' module-scoped models, under the names the tests ask for
model_path = gateway_fixtures.model_path
model_with_envelope = gateway_fixtures.model_with_envelope


@pytest.fixture(scope="module")
def signals():
    return cycle_signals(cycles=1, seed=3)[0]


def _run(pipeline, frames, batch=1):
    """(decisions, sent) with sent = [(t, can_id, data)] in the order they leave."""
    decisions, sent = [], []
    stats = replay_frames(
        pipeline,
        sorted(frames, key=lambda f: f.t),
        on_decision=decisions.append,
        on_command=lambda t, i, d: sent.append((t, i, d)),
        batch=batch,
    )
    pipeline.events = list(stats.events)  # replay drained them; keep them for the test
    return decisions, sent


def _peer(t: float, can_id: int, data: bytes) -> Frame:
    return Frame(t, can_id, data)


def _claim_of(name: Name, address: int) -> int:
    return 0x18EEFF00 | address


def _source(can_id: int) -> int:
    return can_id & 0xFF


def _commands(pipeline, sent):
    return [s for s in sent if e2e.pgn_of(s[1]) in (0xFF20, 0)]


def test_address_claimed_first_and_no_command_until_the_claim_stands(model_path, signals):
    pipeline = build_pipeline(Settings(), model_path)
    decisions, sent = _run(pipeline, frames_from_signals(pipeline.codec, signals, T0))
    assert sent[0][1] == CLAIMED and sent[0][2] == Name().to_bytes()
    commands = _commands(pipeline, sent)
    assert commands[0][0] - sent[0][0] >= CLAIM_WAIT_S - 1e-9  # not one before 250 ms
    assert commands[0][0] - sent[0][0] < CLAIM_WAIT_S + P
    # every tick decided, the held ones counted (GW_PhaseCommand + TSC1 a tick)
    assert len(commands) == 2 * len(decisions) - pipeline.counters.commands_held
    assert pipeline.counters.network_out == len([s for s in sent if s not in commands])


def test_without_the_node_commands_go_out_from_the_first_tick(model_path, signals):
    pipeline = build_pipeline(Settings.model_validate({"j1939": {"enabled": False}}), model_path)
    assert pipeline.node is None
    request = _peer(T0 + 1.0, 0x18EA8021, bytes.fromhex("DAFE00"))
    frames = frames_from_signals(pipeline.codec, signals, T0) + [request]
    decisions, sent = _run(pipeline, frames)
    assert len(sent) == 2 * len(decisions)  # commands only: no claim, no answer, no DM1
    assert pipeline.counters.rejected["unknown_id"] == 1  # the request is not read


def _requests(t: float) -> list[Frame]:
    return [
        _peer(t, 0x18EAFF21, bytes.fromhex("00EE00")),  # global: Address Claimed
        _peer(t + 0.5, 0x18EA8021, bytes.fromhex("DAFE00")),  # to 0x80: Software ID
        _peer(t + 1.0, 0x18EA8021, bytes.fromhex("C5FD00")),  # to 0x80: ECU ID
        _peer(t + 1.5, 0x18EA8021, bytes.fromhex("EEFE00")),  # to 0x80: unsupported
        _peer(t + 2.0, 0x18EAFF21, bytes.fromhex("EEFE00")),  # global: unsupported
        _peer(t + 2.5, 0x18EA7021, bytes.fromhex("DAFE00")),  # to another node
    ]


@pytest.mark.parametrize("batch", [1, 64])
def test_requests_get_their_answers_at_their_tick(model_path, signals, batch):
    pipeline = build_pipeline(Settings(), model_path)
    frames = frames_from_signals(pipeline.codec, signals, T0) + _requests(T0 + 1.0)
    _, sent = _run(pipeline, frames, batch=batch)
    network = [s for s in sent if s not in _commands(pipeline, sent)]
    after = [s for s in network if s[0] >= T0 + 1.0 and e2e.pgn_of(s[1]) != 0xFECA]

    def at(t):
        return [(i, d) for tt, i, d in after if t <= tt < t + 0.5]

    assert at(T0 + 1.0)[0] == (CLAIMED, Name().to_bytes())
    bam = at(T0 + 1.5)
    assert bam[0][0] == 0x1CECFF80 and bam[0][1][5:8] == bytes.fromhex("DAFE00")
    payload = b"".join(d[1:] for i, d in bam[1:] if i == 0x1CEBFF80)
    assert payload.startswith(b"\x01can-gateway ")
    ecu = at(T0 + 2.0)
    assert ecu[0][0] == 0x1CECFF80 and ecu[0][1][5:8] == bytes.fromhex("C5FD00")
    assert at(T0 + 2.5) == [(0x18E8FF80, bytes.fromhex("01FFFFFF21EEFE00"))]  # NACK
    assert at(T0 + 3.0) == [] and at(T0 + 3.5) == []  # global unsupported, other node
    assert pipeline.counters.network_in == 6 and "unknown_id" not in pipeline.counters.rejected


@pytest.mark.parametrize("capable", [True, False])
def test_a_lower_name_takes_0x80_and_not_one_command_leaves_from_it(model_path, signals, capable):
    settings = Settings.model_validate({"j1939": {"arbitrary_address_capable": capable}})
    pipeline = build_pipeline(settings, model_path)
    t_lost = T0 + 3.003
    contender = [
        _peer(T0 + 2.0, _claim_of(HIGHER, 0x80), HIGHER.to_bytes()),  # we win this one
        _peer(t_lost, _claim_of(LOWER, 0x80), LOWER.to_bytes()),
    ]
    decisions, sent = _run(pipeline, frames_from_signals(pipeline.codec, signals, T0) + contender)
    # the higher NAME: our claim again at once, commands go on
    won = [s for s in sent if T0 + 2.0 <= s[0] < T0 + 2.02 + 1e-9]
    assert (CLAIMED, Name(**_default_name_fields(capable)).to_bytes()) in [
        (i, d) for _, i, d in won
    ]
    lost_tick = round(t_lost + P - (t_lost - T0) % P, 6)  # the tick after the claim
    after = [s for s in sent if s[0] >= lost_tick - 1e-9]
    assert after and not any(_source(i) == 0x80 for _, i, _ in after)
    before = [s for s in _commands(pipeline, sent) if s[0] < lost_tick - 1e-9]
    assert before and all(_source(i) == 0x80 for _, i, _ in before)
    late = [d for d in decisions if d["t"] + pipeline.decision_lag_s > lost_tick + 1e-9]
    assert late and not any(d["regen"] for d in late)
    # address_lost, unless an input, model or bus fault (a DTC of its own) names the tick
    assert all(
        d["fault"] == "address_lost" or FAULT_DTCS[FaultCode.from_label(d["fault"])] is not None
        for d in late
    )
    assert sum(d["fault"] == "address_lost" for d in late) > 0.8 * len(late)
    events = [e.name for e in pipeline.drain_events()]
    assert "j1939_contention_won" in events and "j1939_address_lost" in events
    if capable:  # moved: Address Claimed from 0x81, commands from there 250 ms later
        assert after[0][1] == 0x18EEFF81
        commands = _commands(pipeline, after)
        assert commands and all(_source(i) == 0x81 for _, i, _ in commands)
        assert commands[0][0] - after[0][0] >= CLAIM_WAIT_S - 1e-9
        from can_gateway.codec.dbc import Codec

        message = Codec().message("GW_PhaseCommand")
        values = [
            message.decode(d, decode_choices=False)
            for _, i, d in commands
            if e2e.pgn_of(i) == 0xFF20
        ]
        assert values and all(v["RegenEnable"] == 0 for v in values)
        lost = sum(v["FaultCode"] == int(FaultCode.ADDRESS_LOST) for v in values)
        assert lost > 0.8 * len(values)  # the rest: an input fault of their own
        assert "j1939_address_changed" in events and pipeline.node.address == 0x81
    else:  # Cannot Claim from the null address, then silence (no DM1, no command)
        assert after[0][1] == 0x18EEFFFE
        assert all(i == 0x18EEFFFE for _, i, _ in after)
        assert "j1939_cannot_claim" in events
        assert pipeline.safe_command() is None and pipeline.safe_engine_command() is None


def _default_name_fields(capable: bool) -> dict:
    return {"arbitrary_address_capable": capable}


def test_may_send_follows_the_claim(model_path):
    pipeline = build_pipeline(Settings(), model_path)
    command = pipeline.commands.command_id
    assert not pipeline.may_send(command) and not pipeline.may_send(CLAIMED)  # not started
    pipeline.tick(T0)  # the first tick: Address Claimed, the claim pending
    assert not pipeline.may_send(command) and pipeline.may_send(CLAIMED)
    assert pipeline.may_send(0x18EEFFFE)  # Cannot Claim
    assert not pipeline.may_send(0x18EEFF81) and not pipeline.may_send(0x18FECAFE)
    assert not pipeline.may_send(0x18EA0080)  # a Request: the node never sends one
    t = T0
    while not pipeline.node.may_send_commands:
        pipeline.tick(t)
        t += P
    assert pipeline.may_send(command) and pipeline.may_send(0x18FECA80)


def _dm1s(sent, source=0x80):
    return [(t, i, d) for t, i, d in sent if i == 0x18FECA00 | source]


def _describe(can_id: int, data: bytes) -> dict:
    try:
        from pretty_j1939 import describe
    except Exception as exc:  # not installed, or failing at import
        pytest.skip(f"pretty-j1939 not usable: {exc}")
    return dict(describe.get_describer(include_na=True)(data, can_id))


def _assert_dm1(description: dict, fault: FaultCode, amber: str) -> None:
    spec = FAULT_DTCS[fault]
    assert spec is not None
    assert str(description["DTC 1"]).startswith(f"SPN {spec.spn} ")
    assert re.search(rf"FMI {spec.fmi}, OC [1-9]", str(description["DTC 1"]))
    assert "DTC 2" not in description
    assert description["Amber Warning Lamp Status"] == amber
    assert description["Red Stop Lamp Status"] == "Off"
    assert description["Malfunction Indicator Lamp Status"] == "Off"


def test_a_dm1_sent_during_an_input_timeout_decodes_as_documented(model_path, signals):
    """pretty-j1939, an independent decoder, reads the gateway's own DM1 off its TX."""
    pipeline = build_pipeline(Settings(), model_path)
    gap = (T0 + 3.0, T0 + 6.0)
    frames = [
        f for f in frames_from_signals(pipeline.codec, signals, T0) if not gap[0] <= f.t < gap[1]
    ]
    decisions, sent = _run(pipeline, frames)
    assert any(d["fault"] == "input_timeout" for d in decisions)
    during = [s for s in _dm1s(sent) if gap[0] + 0.1 <= s[0] < gap[1]]
    assert len(during) >= 2  # at once on the change, then once a second
    for _, can_id, data in during:
        description = _describe(can_id, data)
        assert description["_pgn"] == 65226 and description["_sa"] == 0x80
        _assert_dm1(description, FaultCode.INPUT_TIMEOUT, "On")
    # cleared afterwards: lamps off, no DTC
    clear = _describe(*_dm1s(sent)[-1][1:])
    assert "DTC 1" not in clear and clear["Amber Warning Lamp Status"] == "Off"


def test_a_dm1_sent_during_out_of_distribution_decodes_as_documented(model_with_envelope):
    pipeline = build_pipeline(Settings(), model_with_envelope)
    sig, _ = cycle_signals(cycles=2, seed=5)
    foreign = sig.copy()
    pressures = [INPUT_SIGNALS.index(n) for n in PRESSURE_SIGNALS]
    foreign[:, pressures] *= 3.0
    limits = np.array([400.0, 50.0, 3.0, 500.0, 400.0])
    foreign = np.clip(foreign, -limits, limits)
    decisions, sent = _run(pipeline, frames_from_signals(pipeline.codec, foreign, T0))
    ood_ticks = {
        round(d["t"] + pipeline.decision_lag_s, 6)
        for d in decisions
        if d["fault"] == "out_of_distribution"
    }
    during = [s for s in _dm1s(sent) if round(s[0], 6) in ood_ticks]
    assert len(during) >= 2
    for _, can_id, data in during[1:]:  # the first may still carry the start's fault
        _assert_dm1(_describe(can_id, data), FaultCode.OUT_OF_DISTRIBUTION, "Off")
