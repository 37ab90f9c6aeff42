"""A property of the J1939 claim as the gateway runs it (the node inside the Pipeline, driven
by replay_frames as live drives it): under any sequence of other nodes' claims, requests
and gateway restarts, merged with the machine's frames, what the gateway puts on the bus

- holds no GW_PhaseCommand, TSC1, DM1 or answer while it does not hold an address whose
  claim stands: from the address of its latest Address Claimed, 250 ms or more after the
  one that opened that claim, never after a Cannot Claim;
- and never sends from an address that another node with a lower NAME claimed, once a
  tick has taken that claim: nothing from it stamped more than one period (20 ms) after
  the claim's frame (a tick may run early, when its sample is complete, before a frame
  stamped ahead of its time arrives; the next one takes it). Until a restart claims
  anew: the other node must then contend again. A claim received before the gateway's
  first tick is taken at that tick, after the gateway's own Address Claimed: the node
  then claims its preferred address and yields it in the same tick.

What is checked is read off the TX frames alone (tests/test_j1939_properties.py holds the
node's own state machine to the same under any sequence of calls).
"""

from __future__ import annotations

import gateway_fixtures
import pytest
from gateway_fixtures import cycle_signals, frames_from_signals
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from can_gateway.config import Settings
from can_gateway.core.contracts import Frame
from can_gateway.core.j1939 import Name
from can_gateway.core.signals import SAMPLE_PERIOD_S
from can_gateway.gateway.runtime import build_pipeline
from can_gateway.replay import replay_frames

P = SAMPLE_PERIOD_S
T0 = 500.0
SECONDS = 2.5
CLAIM_WAIT = 0.25  # J1939-81, written out
NULL = 254
OUR_ADDRESSES = (0x80, 0x81, 0x82, 0x83)  # the preferred one and where the gateway moves


# gateway_fixtures' module-scoped models, under the names the tests ask for
model_path = gateway_fixtures.model_path


@pytest.fixture(scope="module")
def machine():
    signals, _ = cycle_signals(cycles=1, seed=3)
    return signals[: int(SECONDS / P)]


names = st.integers(0, (1 << 64) - 1)
times = st.floats(0.0, SECONDS - 0.1)
events = st.one_of(
    st.tuples(st.just("claim"), times, st.sampled_from(OUR_ADDRESSES + (0x21, 0x90)), names),
    st.tuples(
        st.just("request"),
        times,
        st.sampled_from([0x21, 0x03, NULL]),
        st.sampled_from([0xFF, *OUR_ADDRESSES]),
        st.sampled_from([0xEE00, 0xFEDA, 0xFDC5, 0xFECA, 0xFECB, 0xFEEE, 0xFF20]),
    ),
    st.tuples(st.just("restart"), times),
)


def _script_frames(script) -> tuple[list[Frame], list[float]]:
    """The other nodes' frames, and the times the gateway restarts."""
    frames, restarts = [], []
    for event in script:
        kind, offset = event[0], event[1]
        t = round(T0 + offset, 6) + 0.0007  # between the machine's frames
        if kind == "claim":
            address, name = event[2], event[3]
            frames.append(Frame(t, 0x18EEFF00 | address, name.to_bytes(8, "little")))
        elif kind == "request":
            source, destination, pgn = event[2], event[3], event[4]
            frames.append(
                Frame(t, 0x18EA0000 | destination << 8 | source, pgn.to_bytes(3, "little"))
            )
        else:
            restarts.append(t)
    return frames, sorted(restarts)


def _pgn(can_id: int) -> int:
    pgn = (can_id >> 8) & 0x3FFFF
    return pgn & 0x3FF00 if (pgn >> 8) & 0xFF < 240 else pgn


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    capable=st.booleans(),
    batch=st.sampled_from([1, 16]),
    our_identity=st.integers(0, (1 << 21) - 1),
    script=st.lists(events, min_size=1, max_size=25),
)
def test_no_frame_without_a_standing_claim_and_none_from_an_address_lost(
    model_path, machine, capable, batch, our_identity, script
) -> None:
    settings_ = Settings.model_validate(
        {"j1939": {"arbitrary_address_capable": capable, "identity_number": our_identity}}
    )
    ours = Name(identity_number=our_identity, arbitrary_address_capable=capable).to_int()
    codec = build_pipeline(settings_, model_path).codec
    peers, restarts = _script_frames(script)
    everything = sorted(frames_from_signals(codec, machine, T0) + peers, key=lambda f: f.t)
    bounds = [T0 - 1.0, *restarts, T0 + SECONDS + 1.0]
    sent: list[tuple[float, int, bytes]] = []
    segments = []
    for start, end in zip(bounds, bounds[1:], strict=False):
        part = [f for f in everything if start <= f.t < end]
        if not part:
            continue
        out: list[tuple[float, int, bytes]] = []
        replay_frames(
            build_pipeline(settings_, model_path),  # a restart: a new process, a new node
            part,
            on_command=lambda t, i, d, out=out: out.append((t, i, d)),
            batch=batch,
        )
        segments.append((part, out))
        sent += out
    assert sent, "the gateway sent nothing at all"

    for part, out in segments:
        lost: dict[int, float] = {}  # address -> when a lower NAME claimed it
        for f in part:
            if _pgn(f.can_id) == 0xEE00 and int.from_bytes(f.data, "little") < ours:
                address = f.can_id & 0xFF
                lost.setdefault(address, f.t)
        claim_source: int | None = None
        opened = None
        first_tick = out[0][0] if out else 0.0
        for t, can_id, data in out:
            source = can_id & 0xFF
            assert source in (*range(0x80, 0xF8), NULL), hex(can_id)
            if source in lost:
                taken = max(lost[source] + P, first_tick)
                assert t <= taken + 1e-9, (
                    f"{can_id:08X} at {t:.3f}: {source:#04x} was lost at {lost[source]:.3f}"
                )
            if _pgn(can_id) == 0xEE00:  # Address Claimed (or Cannot Claim from 254)
                assert int.from_bytes(data, "little") == ours
                if source != claim_source:
                    claim_source, opened = source, t
                continue
            # anything else: from the held address, its claim standing
            assert claim_source is not None and claim_source != NULL, f"{can_id:08X} at {t:.3f}"
            assert source == claim_source, f"{can_id:08X} at {t:.3f}, claimed {claim_source:#04x}"
            assert opened is not None and t - opened >= CLAIM_WAIT - 1e-6, (
                f"{can_id:08X} {t - opened:.3f} s after the claim"
            )
        if out:  # the claim first (a segment of a frame or two may not tick)
            assert _pgn(out[0][1]) == 0xEE00 and out[0][1] & 0xFF == 0x80
