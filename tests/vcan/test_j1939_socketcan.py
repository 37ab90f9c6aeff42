"""The gateway as a J1939 node on kernel SocketCAN (vcan0), against peers nobody here wrote:
`candump` records from before the gateway starts, `cansend` asks (Requests), `canplayer`
plays the machine, the kernel's J1939 stack with can-utils' `j1939acd` claims 0x80 with a
lower NAME, and pretty-j1939 (from PyPI) decodes the DM1s.

One gateway process serves the module (Python starts slowly in the emulated VM), started
after candump so that its very first frame is seen; the tests run in file order. What is
checked are orders and counts of frames and the gateway's own tick times (the stamps its
events carry, on the frames' clock); wire latencies under emulation are printed, not
judged.
"""

from __future__ import annotations

import collections
import contextlib
import re
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from can_gateway import __version__
from can_gateway.codec.dbc import Codec
from can_gateway.core.contracts import Decoded, FaultCode
from can_gateway.core.j1939 import Name

from .conftest import ROOT, SLOW, Candump, LoggedFrame, wait_until
from .prepare import Scenario
from .test_gateway_socketcan import Gateway, finish, play, segment

pytestmark = pytest.mark.vcan

OURS = 0x80
MOVED = 0x81  # the next address of the default range (128-247) after 0x80
TESTER = 0xF9  # the address the requests come from (a service tool's)
SETTINGS = """\
[gateway]
input_timeout_s = 0.5

[j1939]
identity_number = 4242
manufacturer_code = 100
ecu_part_number = "GW-1"
ecu_serial_number = "4242"
"""
NAME = Name(identity_number=4242, manufacturer_code=100)  # the rest: the settings' defaults
# The peer's NAME: industry group 1 and not arbitrary-capable, so lower than ours (group 2).
PEER_NAME = Name(
    identity_number=7,
    manufacturer_code=5,
    function=0,
    industry_group=1,
    arbitrary_address_capable=False,
)
CLAIM_WAIT_S = 0.25  # J1939-81, written out: not the module's constant
COMMAND_PGNS = (0xFF20, 0x0000)  # GW_PhaseCommand, TSC1


def pgn_of(can_id: int) -> int:
    pgn = (can_id >> 8) & 0x3FFFF
    return pgn & 0x3FF00 if (pgn >> 8) & 0xFF < 240 else pgn


def source(frame: LoggedFrame) -> int:
    return frame.can_id & 0xFF


def is_claim(frame: LoggedFrame, address: int, name: Name) -> bool:
    return frame.can_id == 0x18EEFF00 | address and frame.data == name.to_bytes()


def is_command(frame: LoggedFrame, address: int | None = None) -> bool:
    return (
        frame.is_extended
        and pgn_of(frame.can_id) in COMMAND_PGNS
        and (address is None or source(frame) == address)
    )


def documented_dtcs() -> dict[str, tuple[int, int, str]]:
    """docs/j1939.md's fault table: label -> (SPN, FMI, lamp)."""
    table = {}
    for line in (ROOT / "docs" / "j1939.md").read_text().splitlines():
        m = re.match(r"\| \d+ `(\w+)` \| (\d+) [^|]*\| (\d+) [^|]*\| (\w+) \|", line)
        if m:
            table[m[1]] = (int(m[2]), int(m[3]), m[4])
    assert {"input_timeout", "out_of_distribution", "address_lost"} <= set(table), table
    return table


def describe(can_id: int, data: bytes) -> dict:
    from pretty_j1939 import describe as pretty

    return dict(pretty.get_describer(include_na=True)(data, can_id))


def assert_dm1_reads(description: dict, fault: str) -> None:
    """pretty-j1939's reading of one DM1 is the documented SPN, FMI and lamp of `fault`."""
    spn, fmi, lamp = documented_dtcs()[fault]
    assert description["_pgn"] == 65226, description
    assert str(description["DTC 1"]).startswith(f"SPN {spn} "), description
    assert re.search(rf"FMI {fmi}, OC [1-9]", str(description["DTC 1"])), description
    assert "DTC 2" not in description, description
    amber = "On" if lamp == "amber" else "Off"
    assert description["Amber Warning Lamp Status"] == amber, description
    assert description["Red Stop Lamp Status"] == "Off"
    assert description["Malfunction Indicator Lamp Status"] == "Off"


def bam_payload(frames: list[LoggedFrame], pgn: int, sender: int) -> bytes:
    """The payload of the first complete BAM of `pgn` from `sender` in `frames`."""
    for i, cm in enumerate(frames):
        if cm.can_id != 0x1CECFF00 | sender or cm.data[0] != 0x20:
            continue
        if int.from_bytes(cm.data[5:8], "little") != pgn:
            continue
        size, packets = int.from_bytes(cm.data[1:3], "little"), cm.data[3]
        dts = [f for f in frames[i + 1 :] if f.can_id == 0x1CEBFF00 | sender][:packets]
        assert [f.data[0] for f in dts] == list(range(1, packets + 1)), "TP.DT out of order"
        return b"".join(f.data[1:] for f in dts)[:size]
    raise AssertionError(f"no BAM of PGN {pgn} from {sender:#04x}")


@dataclass
class Node:
    gateway: Gateway
    start: list[LoggedFrame]  # vcan0 from before the gateway started to its first commands
    peers: list[subprocess.Popen] = field(default_factory=list)


@contextlib.contextmanager
def started_node(scenario: Scenario, folder: Path) -> Iterator[Node]:
    """A gateway on vcan0 whose claim stands and whose first commands and two DM1s are out."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "j1939.toml").write_text(SETTINGS)
    dump = Candump("vcan0")
    service = Gateway(scenario.envelope_model, folder / "j1939.toml", folder / "gateway.log")
    started = Node(service, [])
    try:
        service.wait_ready()
        # the claim, its first commands and two DM1s (once a second)
        after, _ = dump.wait_for(is_command, 120 * SLOW, "the gateway's first command")
        dm1 = 0x18FECA00 | OURS
        after, _ = dump.wait_for(lambda f: f.can_id == dm1, 60 * SLOW, "a DM1", after)
        dump.wait_for(lambda f: f.can_id == dm1, 60 * SLOW, "a second DM1", after)
        started.start = dump.stop()
        (folder / "start.log").write_text("".join(dump._lines))
        yield started
    finally:
        stop_node(started)
        if dump.proc.poll() is None:
            dump.proc.kill()


def stop_node(node: Node) -> None:
    for peer in node.peers:
        if peer.poll() is None:
            peer.terminate()
            peer.wait(timeout=30)
    if node.gateway.proc.poll() is None:
        node.gateway.proc.kill()
        node.gateway.proc.wait()
    node.gateway.stderr.close()


@pytest.fixture(scope="module")
def node(scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Node]:
    """One gateway for the tests that read its answers, timeouts and faults in turn."""
    subprocess.run(["ip", "link", "set", "up", "lo"], check=True)  # the metrics endpoint
    with started_node(scenario, tmp_path_factory.mktemp("j1939")) as started:
        yield started


@pytest.fixture
def fresh_node(node: Node, scenario: Scenario, tmp_path: Path) -> Iterator[Node]:
    """A gateway of its own, free of what the tests before left active (an
    out_of_distribution holds for a minute after the 3x log). The module's gateway
    goes first: one node from 0x80 at a time."""
    stop_node(node)
    with started_node(scenario, tmp_path / "fresh") as started:
        yield started


# --------------------------------------------------------------------------- 1
def test_the_first_frame_is_address_claimed_and_no_command_before_the_claim_stands(
    node: Node,
) -> None:
    ours = [f for f in node.start if source(f) == OURS or f.can_id == 0x18EEFFFE]
    first = ours[0]
    assert is_claim(first, OURS, NAME), f"first frame {first}"
    commands = [f for f in node.start if is_command(f)]
    assert commands and all(source(f) == OURS for f in commands)
    waited = commands[0].timestamp - first.timestamp
    print(f"J1939: first command {waited * 1e3:.1f} ms after Address Claimed (wire, emulated)")
    assert waited >= CLAIM_WAIT_S
    before = [f for f in ours if f.timestamp < first.timestamp + CLAIM_WAIT_S]
    assert all(pgn_of(f.can_id) == 0xEE00 for f in before), before  # nothing but the claim
    stands = node.gateway.named("j1939_claim_stands")
    claiming = node.gateway.named("j1939_claiming")
    assert claiming and stands and stands[0]["t"] - claiming[0]["t"] >= CLAIM_WAIT_S - 1e-6
    node.gateway.assert_alive()


# --------------------------------------------------------------------------- 2
def test_with_nothing_active_the_dm1_is_empty_and_the_lamps_off(node: Node) -> None:
    """No machine has played yet: the gateway is `starting` (not a DTC), its DM1 empty."""
    dm1s = [f for f in node.start if f.can_id == 0x18FECA00 | OURS]
    assert len(dm1s) >= 2
    for frame in dm1s:
        description = describe(frame.can_id, frame.data)
        assert description["_pgn"] == 65226 and description["_sa"] == OURS
        assert "DTC 1" not in description, description
        assert description["Amber Warning Lamp Status"] == "Off"
        assert description["Red Stop Lamp Status"] == "Off"


# --------------------------------------------------------------------------- 3
def test_requests_are_answered_and_an_unsupported_one_to_us_is_nacked(node: Node, candump) -> None:
    dump = candump("vcan0")
    asked = [
        (0x18EA0000 | OURS << 8 | TESTER, "00EE00"),  # Address Claimed, to us
        (0x18EAFF00 | TESTER, "00EE00"),  # Address Claimed, global
        (0x18EA0000 | OURS << 8 | TESTER, "DAFE00"),  # Software Identification (65242)
        (0x18EA0000 | OURS << 8 | TESTER, "C5FD00"),  # ECU Identification (64965)
        (0x18EAFF00 | TESTER, "EEFE00"),  # unsupported (65262), global: silence
        (0x18EA0000 | OURS << 8 | TESTER, "EEFE00"),  # unsupported, to us: NACK
        (0x18EA0000 | OURS << 8 | TESTER, "00EE00"),  # a last one: everything before is in
    ]
    for can_id, data in asked:
        subprocess.run(["cansend", "vcan0", f"{can_id:08X}#{data}"], check=True)
        time.sleep(0.5)  # each answer (a BAM: 50 ms a packet) before the next request

    def answered() -> bool:
        ours = [f for f in dump.frames() if source(f) == OURS]
        claims = sum(is_claim(f, OURS, NAME) for f in ours)
        try:
            bam_payload(ours, 64965, OURS)
        except AssertionError:
            return False
        return claims >= 3  # to us, global, and the last request

    # frames are answered in order: once the last request's answer is in, every other is
    wait_until(answered, 60 * SLOW, "the answers to the requests")
    frames = dump.stop()
    node.gateway.assert_alive()
    ours = [f for f in frames if source(f) == OURS]
    software = bam_payload(ours, 65242, OURS)
    assert software == b"\x01" + f"can-gateway {__version__}".encode() + b"*"
    ecu = bam_payload(ours, 64965, OURS)
    assert ecu == b"GW-1*4242**can-gateway**", ecu
    nacks = [f for f in ours if f.can_id == 0x18E8FF00 | OURS]
    # one NACK: to the request to us (control 1, group function 0xFF, the tester, the PGN);
    # none to the same request sent globally, though it came first
    assert [f.data for f in nacks] == [bytes([1, 0xFF, 0xFF, 0xFF, TESTER, 0xEE, 0xFE, 0x00])]
    print(f"J1939: requests answered; {len(ours)} frames from 0x80 meanwhile")


# --------------------------------------------------------------------------- 4
def test_a_dm1_during_an_input_timeout_reads_as_documented(
    node: Node, scenario: Scenario, candump, tmp_path: Path
) -> None:
    """The machine plays 4 s and stops: the gateway's inputs time out, its DM1 says so."""
    log, _ = segment(scenario, 1.0, 4.0, tmp_path / "segment.log")
    dump = candump("vcan0")
    player = play(log)
    finish(player, 4.0)
    dm1 = 0x18FECA00 | OURS
    timeout_spn, timeout_fmi, _ = documented_dtcs()["input_timeout"]

    def timeout_dm1(frame: LoggedFrame) -> bool:  # input_invalid has the same SPN
        if frame.can_id != dm1:
            return False
        dtc = str(describe(frame.can_id, frame.data).get("DTC 1", ""))
        return dtc.startswith(f"SPN {timeout_spn} ") and f"FMI {timeout_fmi}," in dtc

    # The emulated guest delivers the played frames in bursts, so an input may time out
    # for a moment while the machine still plays: wait for two DM1s in a row that say
    # input_timeout after the machine stopped (periodic, once a second).
    streak: list[LoggedFrame] = []
    after = 0
    deadline = time.monotonic() + 120 * SLOW
    while len(streak) < 2:
        assert time.monotonic() < deadline, "no two DM1s of input_timeout in a row"
        after, frame = dump.wait_for(lambda f: f.can_id == dm1, 60 * SLOW, "a DM1", after)
        streak = [*streak, frame] if timeout_dm1(frame) else []
    frames = dump.stop()
    node.gateway.assert_alive()
    for frame in streak:
        assert_dm1_reads(describe(frame.can_id, frame.data), "input_timeout")
    codec = Codec()
    commands = [
        d
        for f in frames
        if f.can_id == codec.frame_id("GW_PhaseCommand")
        and streak[0].timestamp < f.timestamp < streak[1].timestamp
        and isinstance(d := codec.decode(f.can_id, f.data), Decoded)
    ]
    assert commands and all(
        d.values["FaultCode"] == int(FaultCode.INPUT_TIMEOUT) and d.values["RegenEnable"] == 0
        for d in commands
    )


# --------------------------------------------------------------------------- 5
def test_a_dm1_during_out_of_distribution_reads_as_documented(
    node: Node, scenario: Scenario, candump
) -> None:
    dump = candump("vcan0")
    player = play(scenario.ood_log)
    dm1 = 0x18FECA00 | OURS

    def ood_dm1(frame: LoggedFrame) -> bool:
        if frame.can_id != dm1:
            return False
        spn, fmi, _ = documented_dtcs()["out_of_distribution"]
        text = str(describe(frame.can_id, frame.data).get("DTC 1", ""))
        return text.startswith(f"SPN {spn} ") and f"FMI {fmi}," in text

    after, first = dump.wait_for(ood_dm1, 120 * SLOW, "a DM1 of out_of_distribution")
    dump.wait_for(lambda f: f.can_id == dm1, 60 * SLOW, "the next DM1", after)
    finish(player, 10.0)
    frames = dump.stop()
    node.gateway.assert_alive()
    assert_dm1_reads(describe(first.can_id, first.data), "out_of_distribution")
    assert node.gateway.named("out_of_distribution"), node.gateway.tail()
    # the commands of the same time say so too: FaultCode 7, phase unknown, no regeneration
    codec = Codec()
    commands = [f for f in frames if f.can_id == codec.frame_id("GW_PhaseCommand")]
    during = [
        d
        for f in commands
        if f.timestamp >= first.timestamp
        and isinstance(d := codec.decode(f.can_id, f.data), Decoded)
    ]
    # phase unknown and no regeneration from then on (FaultCode 7, or an input fault of the
    # emulated guest's bursty delivery, or the timeout after the log ends)
    faults = collections.Counter(int(d.values["FaultCode"]) for d in during)
    print(f"J1939: FaultCode of the commands after the first OOD DM1: {dict(faults)}")
    assert during and all(d.values["Phase"] == 3 and d.values["RegenEnable"] == 0 for d in during)


# --------------------------------------------------------------------------- 6
def test_a_lower_name_from_the_kernel_j1939_stack_takes_0x80_and_the_gateway_moves(
    fresh_node: Node, scenario: Scenario, candump, tmp_path: Path
) -> None:
    node = fresh_node
    dump = candump("vcan0")
    log, _ = segment(scenario, 2.0, 20.0, tmp_path / "segment.log")
    player = play(log)  # the machine plays on while the gateway moves
    time.sleep(1.0)
    # j1939acd asks for the claims (global, from 254), hears ours for 0x80 and, with its
    # lower NAME, claims 0x80 (its range: that one address) 1250 ms after its request.
    peer_log = (tmp_path / "j1939acd.log").open("w")
    peer = subprocess.Popen(
        ["j1939acd", "-v", "-r", f"{OURS:#x}", f"{PEER_NAME.to_int():016x}", "vcan0"],
        stdout=peer_log,
        stderr=subprocess.STDOUT,
    )
    node.peers.append(peer)
    request_at, request = dump.wait_for(
        lambda f: f.can_id == 0x18EAFFFE and f.data[:3] == bytes.fromhex("00EE00"),
        120 * SLOW,
        "j1939acd's request for Address Claimed",
    )
    dump.wait_for(lambda f: is_claim(f, OURS, NAME), 60 * SLOW, "our answer", request_at)
    at, contender = dump.wait_for(
        lambda f: is_claim(f, OURS, PEER_NAME), 120 * SLOW, "j1939acd's claim of 0x80"
    )
    moved_at, moved = dump.wait_for(
        lambda f: is_claim(f, MOVED, NAME), 60 * SLOW, "the gateway's claim of 0x81", at
    )
    dump.wait_for(lambda f: is_command(f, MOVED), 60 * SLOW, "commands from 0x81", moved_at)
    dump.wait_for(
        lambda f: (
            f.can_id == 0x18FECA00 | MOVED  # one DTC, or several by BAM
            or (f.can_id == 0x1CECFF00 | MOVED and f.data[5:8] == bytes.fromhex("CAFE00"))
        ),
        60 * SLOW,
        "a DM1 from 0x81",
        moved_at,
    )
    finish(player, 20.0)
    frames = dump.stop()
    node.gateway.assert_alive()
    assert peer.poll() is None, (tmp_path / "j1939acd.log").read_text()

    # The gateway yields at the tick that takes the contender's claim: it loses 0x80 and
    # claims 0x81 in that one tick (its events, stamped with its tick time).
    lost = node.gateway.named("j1939_address_lost")
    assert lost and lost[-1]["address"] == "0x80"
    assert lost[-1]["contender_name"] == f"{PEER_NAME.to_int():#018x}"
    changed = node.gateway.named("j1939_address_changed")
    assert changed and changed[-1]["address"] == "0x81" and changed[-1]["t"] == lost[-1]["t"]
    # Counted in the order candump received the frames, which is the order the kernel
    # delivered them (an emulated guest may deliver a frame hundreds of ms after its
    # timestamp, so the stamps do not say when the gateway could read it): after the
    # contender's claim at most the commands of a tick or two that the gateway had decided
    # before it read that claim (GW_PhaseCommand + TSC1 each), and after its own claim of
    # 0x81 not one frame from 0x80 but the peer's.
    i_contender = frames.index(contender)
    i_moved = frames.index(moved)
    between = [f for f in frames[i_contender + 1 : i_moved] if is_command(f, OURS)]
    late = [f for f in frames[i_moved:] if source(f) == OURS and not is_claim(f, OURS, PEER_NAME)]
    print(
        f"J1939: the gateway yielded {(lost[-1]['t'] - contender.timestamp) * 1e3:.0f} ms after "
        f"the contender's claim's kernel timestamp on its tick clock, its claim of 0x81 "
        f"{(moved.timestamp - contender.timestamp) * 1e3:.0f} ms after it on the wire "
        f"(emulated); {len(between)} commands from 0x80 between the two claims"
    )
    assert len(between) <= 4, between
    # J1939-81: the loser stops using the address within 250 ms of the winning claim; on
    # the gateway's tick clock (the tick that read the claim) and on the wire (its last
    # command from 0x80, stamped by the kernel as it was sent)
    assert lost[-1]["t"] - contender.timestamp <= CLAIM_WAIT_S, lost[-1]
    assert all(f.timestamp - contender.timestamp <= CLAIM_WAIT_S for f in between), between
    assert not late, late[:5]
    # from 0x81: nothing but the claim for 250 ms, then commands, never regenerating,
    # FaultCode 8 (address_lost) unless an input fault of their own names the tick
    from_moved = [f for f in frames if source(f) == MOVED]
    assert from_moved[0] == moved
    early = [f for f in from_moved if f.timestamp < moved.timestamp + CLAIM_WAIT_S]
    assert all(pgn_of(f.can_id) == 0xEE00 for f in early), early
    commands = [f for f in from_moved if is_command(f)]
    assert commands[0].timestamp - moved.timestamp >= CLAIM_WAIT_S
    codec = Codec()
    phase = [
        d
        for f in commands
        if pgn_of(f.can_id) == 0xFF20
        and isinstance(d := codec.decode(f.can_id & ~0xFF | OURS, f.data), Decoded)
    ]
    faults = collections.Counter(int(d.values["FaultCode"]) for d in phase)
    print(f"J1939: FaultCode of the commands from 0x81: {dict(faults)}")
    assert phase and all(d.values["RegenEnable"] == 0 for d in phase)
    # address_lost, unless an input fault of their own names the tick (it comes first: the
    # timeout after the segment ends, or a burst of the emulated guest's late delivery)
    input_faults = {FaultCode.INPUT_TIMEOUT, FaultCode.INPUT_INVALID}
    assert faults[FaultCode.ADDRESS_LOST] > 0, faults
    assert set(faults) <= {FaultCode.ADDRESS_LOST, *input_faults}, faults
    # its DM1 from the new address holds the address_lost DTC (BAM reassembled by pretty-j1939)
    from pretty_j1939 import describe as pretty

    describer = pretty.get_describer(include_na=True)
    dm1s = [
        d for f in from_moved if (d := dict(describer(f.data, f.can_id))) and d.get("_pgn") == 65226
    ]
    spn, fmi, _ = documented_dtcs()["address_lost"]
    dtcs = [str(v) for d in dm1s for k, v in d.items() if k.startswith("DTC ")]
    assert any(v.startswith(f"SPN {spn} ") and f"FMI {fmi}," in v for v in dtcs), dm1s
