"""`can-gateway run` as a separate process on kernel SocketCAN (vcan0), with
can-utils as the machine and the integrator: `canplayer` plays a simulated
bus log, `candump` records what the gateway sends, `cantools decode` reads it
with the DBC, `cangen` floods the bus, `cangw` routes commands to vcan1.

One gateway process serves the whole module (starting Python in the emulated
VM takes a minute); the tests run in file order and each one checks that the
service is still alive. No timing is measured: emulation is 10-30x slower.
"""

from __future__ import annotations

import collections
import itertools
import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import can
import cantools
import pytest

from can_gateway.codec.dbc import Codec
from can_gateway.core import e2e
from can_gateway.core.contracts import Decoded

from .conftest import DBC, ROOT, SLOW, LoggedFrame, wait_until
from .prepare import Scenario

pytestmark = pytest.mark.vcan

METRICS_PORT = 9108
PHASES = {0: "travel", 1: "loading", 2: "unloading", 3: "unknown"}
SETTLE_S = 0.004  # settings.gateway.settle_s: a tick's command leaves this long after the tick


class Gateway:
    """The service process and its JSON log (one object per line on stderr)."""

    def __init__(self, model: Path, settings: Path, log_path: Path) -> None:
        self.log_path = log_path
        env = {
            **os.environ,
            "CAN_GATEWAY_LOG__FORMAT": "json",
            "CAN_GATEWAY_METRICS__ENABLED": "true",
            "CAN_GATEWAY_METRICS__PORT": str(METRICS_PORT),
            "ORT_DISABLE_TELEMETRY": "1",
        }
        self.stderr = log_path.open("w")
        command = [str(Path(sys.executable).with_name("can-gateway"))]
        self.proc = subprocess.Popen(
            [
                *command,
                "run",
                "--interface",
                "socketcan",
                "--channel",
                "vcan0",
                "--model",
                str(model),
                # the same settings as the replay it is compared with (input timeout 0.5 s)
                "--config",
                str(settings),
            ],
            stdout=subprocess.DEVNULL,
            stderr=self.stderr,
            env=env,
            cwd=ROOT,
        )

    def events(self) -> list[dict]:
        out = []
        for line in self.log_path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                out.append({"event": line})
        return out

    def named(self, name: str) -> list[dict]:
        return [e for e in self.events() if e.get("event") == name]

    def wait_ready(self) -> None:
        """Until the service logs "gateway ready" (at most 300 s, times SLOW); fails if it exited."""
        wait_until(
            lambda: bool(self.named("gateway ready")) or self.proc.poll() is not None,
            300 * SLOW,
            "the gateway to get ready",
        )
        self.assert_alive()

    def assert_alive(self) -> None:
        assert self.proc.poll() is None, f"gateway exited {self.proc.returncode}: {self.tail()}"

    def tail(self, n: int = 20) -> str:
        return "\n".join(self.log_path.read_text().splitlines()[-n:])

    def metrics(self) -> dict[str, float]:
        """Prometheus text -> {'name{labels}': value}."""
        with urllib.request.urlopen(f"http://127.0.0.1:{METRICS_PORT}/metrics", timeout=10) as r:
            text = r.read().decode()
        values = {}
        for line in text.splitlines():
            if line and not line.startswith("#"):
                name, _, value = line.rpartition(" ")
                values[name] = float(value)
        return values


@pytest.fixture(scope="module")
def gateway(scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Gateway]:
    subprocess.run(["ip", "link", "set", "up", "lo"], check=True)  # the metrics endpoint
    service = Gateway(
        scenario.model, scenario.settings, tmp_path_factory.mktemp("gateway") / "gateway.log"
    )
    try:
        service.wait_ready()
        yield service
    finally:
        if service.proc.poll() is None:
            service.proc.kill()
            service.proc.wait()
        service.stderr.close()


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


def command_id(codec: Codec) -> int:
    return codec.frame_id("GW_PhaseCommand")


def gateway_ids(codec: Codec) -> set[int]:
    """What the gateway sends: GW_PhaseCommand and TSC1 (to the engine at 0x00)."""
    return {command_id(codec), codec.frame_id("TSC1")}


GATEWAY_ADDRESS = 0x80  # the J1939 address it claims: its Address Claimed and DM1 too


def from_machine(frame: LoggedFrame, codec: Codec) -> bool:
    """Not one of the gateway's frames (its commands, or its J1939 node's from 0x80)."""
    return frame.can_id not in gateway_ids(codec) and not (
        frame.is_extended and frame.can_id & 0xFF == GATEWAY_ADDRESS
    )


def segment(scenario: Scenario, start_s: float, seconds: float, out: Path) -> tuple[Path, int]:
    """Lines of the bus log in [start, start + seconds) from its first frame; (file, frames)."""
    lines = scenario.bus_log.read_text().splitlines()
    t0 = LoggedFrame.parse(lines[0]).timestamp
    kept = [
        line
        for line in lines
        if start_s <= LoggedFrame.parse(line).timestamp - t0 < start_s + seconds
    ]
    out.write_text("\n".join(kept) + "\n")
    return out, len(kept)


def play(log: Path) -> subprocess.Popen:
    """canplayer at the log's own pace; the log says can0, the machine is on vcan0."""
    return subprocess.Popen(
        ["canplayer", "-I", str(log), "vcan0=can0"], stderr=subprocess.PIPE, text=True
    )


def finish(player: subprocess.Popen, seconds: float) -> None:
    _, err = player.communicate(timeout=seconds * 3 + 60 * SLOW)
    assert player.returncode == 0, f"canplayer failed: {err}"


def commands_of(frames: list[LoggedFrame], codec: Codec) -> list[LoggedFrame]:
    return [f for f in frames if f.can_id == command_id(codec)]


def outcomes(decoded: list[Decoded]) -> collections.Counter:
    """(phase, fault code) -> ticks: what a failing assertion should show."""
    return collections.Counter(
        (PHASES[int(d.values["Phase"])], int(d.values["FaultCode"])) for d in decoded
    )


def counter_skips(frames: list[LoggedFrame]) -> int:
    """Commands the E2E counter says were decided but not sent (stale after a stall)."""
    counters = [e2e.read_counter(f.data) for f in frames]
    return sum(e2e.counter_delta(a, b) - 1 for a, b in itertools.pairwise(counters))


def assert_valid_commands(frames: list[LoggedFrame], codec: Codec) -> list[Decoded]:
    """Every command passes length, CRC and range checks and the counter steps forward.

    It steps by one, or by more where the emulated VM held the gateway up and the
    commands of the ticks it owed were stale (decided, counted, not sent); never 0.
    """
    decoded = [codec.decode(f.can_id, f.data) for f in frames]
    bad = [d for d in decoded if not isinstance(d, Decoded)]
    assert not bad, bad[:3]
    good = [d for d in decoded if isinstance(d, Decoded)]
    steps = [e2e.counter_delta(a.counter, b.counter) for a, b in itertools.pairwise(good)]
    # A step of 0 is a repeat when the two frames went out close together. Far apart, the
    # 4-bit counter wrapped over 16 (or 32...) ticks decided meanwhile: 320 ms of decisions,
    # but the first frame may have left late, at the end of a stall of the guest (CI saw a
    # wrap 255 ms apart), so the send times alone cannot tell 16 ticks; a repeat by a bug
    # (a frame sent twice, a counter not advanced) comes within a tick or two.
    gaps = [b.timestamp - a.timestamp for a, b in itertools.pairwise(frames)]
    repeats = [g for n, g in zip(steps, gaps, strict=True) if n == 0 and g < 5 * 0.02]
    assert not repeats, f"a repeated command: steps {sorted(set(steps))}"
    return good


def runs(phases: list[str], shortest: int) -> list[str]:
    """The phase sequence with runs shorter than `shortest` ticks left out, neighbours merged."""
    kept = [
        p for p, n in ((p, len(list(g))) for p, g in itertools.groupby(phases)) if n >= shortest
    ]
    return [p for p, _ in itertools.groupby(kept)]


# --------------------------------------------------------------------------- 1
def test_live_phases_on_vcan0_equal_replay_of_the_same_log(
    gateway: Gateway, scenario: Scenario, codec: Codec, candump, tmp_path: Path
) -> None:
    lines = scenario.bus_log.read_text().splitlines()
    log_t0 = LoggedFrame.parse(lines[0]).timestamp
    seconds = LoggedFrame.parse(lines[-1]).timestamp - log_t0
    dump = candump("vcan0")
    player = play(scenario.bus_log)
    finish(player, seconds)
    frames = dump.stop(expect=len(lines), match=lambda f: from_machine(f, codec))
    gateway.assert_alive()
    # kept for a post-mortem (tests/vcan/run keeps the folder when the stage fails)
    (tmp_path / "vcan0.log").write_text(
        "".join(
            f"({f.timestamp:.6f}) vcan0 {f.can_id:08X}#{f.data.hex().upper()}\n" for f in frames
        )
    )

    machine = [f for f in frames if from_machine(f, codec)]
    assert len(machine) == len(lines), "candump did not see every frame canplayer sent"
    offset = machine[0].timestamp - log_t0  # wall clock of the VM minus the log's clock
    window = (machine[0].timestamp, machine[-1].timestamp)
    commands = [f for f in commands_of(frames, codec) if window[0] <= f.timestamp <= window[1]]
    good = assert_valid_commands(commands, codec)
    print(f"live outcomes (phase, fault): {dict(outcomes(good))}")
    # every counter jump is a stale command the gateway counted (its metric, since it started)
    stale = gateway.metrics().get("can_gateway_stale_commands_skipped_total", 0.0)
    # after a hold-up of the emulated guest only the newest command goes out (issue 16):
    # a tick is either sent or counted as skipped
    assert len(commands) + stale >= 0.8 * seconds / 0.02, (
        f"{len(commands)} commands sent and {stale:.0f} skipped in {seconds:.0f} s"
    )
    assert counter_skips(commands) <= stale, (
        f"counter jumps {counter_skips(commands)}, stale {stale}"
    )

    # cantools with nothing but the DBC (not the project's codec) reads the gateway's frames.
    # Its library, not the `cantools decode` CLI: one Python start less in the slow VM.
    dbc = cantools.database.load_file(str(DBC))
    live = []
    for f in commands:
        message = dbc.get_message_by_frame_id(f.can_id)
        assert message.name == "GW_PhaseCommand"
        values = message.decode(f.data, decode_choices=True)
        live.append((f.timestamp - offset - SETTLE_S, str(values["Phase"]).lower()))

    replay = [json.loads(line) for line in scenario.replay_decisions.read_text().splitlines()]
    replay_t0 = replay[0]["t"]
    by_tick = {round((d["t"] - replay_t0) / 0.02): d["phase"] for d in replay}
    paired = [
        (phase, by_tick[k]) for t, phase in live if (k := round((t - replay_t0) / 0.02)) in by_tick
    ]
    assert len(paired) >= 0.8 * len(live)
    agreement = sum(a == b for a, b in paired) / len(paired)
    replay_runs = runs([d["phase"] for d in replay], shortest=50)
    live_runs = runs([p for p, _ in paired], shortest=50)
    print(f"live vs replay: {agreement:.1%} of {len(paired)} ticks agree; runs {live_runs}")
    assert len(set(replay_runs) - {"unknown"}) >= 2, "the scenario must make the model change phase"
    assert live_runs == replay_runs, f"replay {replay_runs}"
    assert agreement >= 0.85


# --------------------------------------------------------------------------- 2
def test_link_down_and_up_the_gateway_says_so_and_recovers(
    gateway: Gateway, scenario: Scenario, codec: Codec, candump, tmp_path: Path
) -> None:
    # -D: candump itself must survive the link going down
    dump = candump("vcan0", options=("-D",))
    log, _ = segment(scenario, 2.0, 8.0, tmp_path / "segment.log")
    time.sleep(2.0 * SLOW)
    lost_before = len(gateway.named("bus lost, reconnecting"))
    t_asked_down = time.time()
    subprocess.run(["ip", "link", "set", "down", "vcan0"], check=True)
    t_down = time.time()  # surely down from here (starting `ip` takes a while in the VM)
    time.sleep(3.0)
    t_up = time.time()  # surely still down until here
    subprocess.run(["ip", "link", "set", "up", "vcan0"], check=True)
    wait_until(lambda: gateway.named("bus reopened"), 30 * SLOW, "the gateway to reopen the bus")
    player = play(log)
    finish(player, 8.0)
    time.sleep(1.0)
    frames = dump.stop()
    gateway.assert_alive()

    commands = commands_of(frames, codec)
    before = [f for f in commands if f.timestamp < t_asked_down]
    during = [f for f in commands if t_down < f.timestamp < t_up]
    after = [f for f in commands if f.timestamp > t_up]
    assert before and not during
    # sent, or decided and counted as stale after a hold-up of the emulated guest (issue 16)
    stale = gateway.metrics().get("can_gateway_stale_commands_skipped_total", 0.0)
    assert len(after) + stale >= 0.8 * 8.0 / 0.02, (
        f"only {len(after)} commands (and {stale:.0f} skipped) after the link came back"
    )
    lost = gateway.named("bus lost, reconnecting")[lost_before:]
    assert lost, f"the gateway did not say it lost the bus: {gateway.tail()}"
    # after the link is back and the machine plays, commands carry phases again
    tail = assert_valid_commands(after, codec)[-150:]
    assert any(PHASES[int(d.values["Phase"])] != "unknown" for d in tail), outcomes(tail)
    print(f"link down 3 s: {len(lost)} 'bus lost' events, {len(after)} commands after")


# --------------------------------------------------------------------------- 3
def test_flood_of_foreign_ids_loses_no_machine_frame(
    gateway: Gateway, scenario: Scenario, codec: Codec, candump, tmp_path: Path
) -> None:
    rx_packets = Path("/sys/class/net/vcan0/statistics/rx_packets")
    log, n_machine = segment(scenario, 5.0, 10.0, tmp_path / "segment.log")
    before = gateway.metrics()
    rx_before = int(rx_packets.read_text())
    dump = candump("vcan0", f"{command_id(codec):08X}:1FFFFFFF")
    # engine EEC1 (PGN 0xF004) as fast as the kernel takes it; -i: ignore ENOBUFS
    flood = subprocess.Popen(
        ["cangen", "vcan0", "-g", "0", "-i", "-e", "-I", "0CF00400", "-L", "8", "-D", "i"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(1.0)
        player = play(log)
        finish(player, 10.0)
    finally:
        flood.send_signal(signal.SIGINT)
        flood.wait(timeout=20 * SLOW)
    # metrics are synced every 25 ticks; a gateway the emulated guest holds up reads the
    # frames waiting in its socket later: wait for them (a lost frame still fails below)
    deadline = time.monotonic() + 30 * SLOW
    while True:
        time.sleep(1.0)
        after = gateway.metrics()
        seen = after.get("can_gateway_frames_in_total", 0.0)
        if seen - before.get("can_gateway_frames_in_total", 0.0) >= n_machine:
            break
        if time.monotonic() > deadline:
            break
    rx_delta = int(rx_packets.read_text()) - rx_before
    frames = dump.stop()
    gateway.assert_alive()

    def delta(name: str, now: dict[str, float] | None = None) -> float:
        return (after if now is None else now).get(name, 0.0) - before.get(name, 0.0)

    rejected = {
        k: delta(k) for k in after if k.startswith("can_gateway_frames_rejected_total") and delta(k)
    }
    print(
        f"flood: {rx_delta - n_machine} foreign frames on vcan0 beside {n_machine} machine frames"
    )
    assert rx_delta - n_machine >= 10 * n_machine, "the flood was no flood"
    assert delta("can_gateway_frames_in_total") == n_machine
    print(f"flood: rejected during the segment {rejected}")
    # the kernel kept the foreign ids away: not even counted as unknown or 11-bit
    assert not any("unknown_id" in k or "not_extended" in k for k in rejected), rejected
    assert delta("can_gateway_queue_drops_total") == 0
    commands = commands_of(frames, codec)
    good = assert_valid_commands(commands, codec)
    # Every tick is decided; after a hold-up of the emulated guest only the newest command
    # goes out (issue 16): the counter counts decided ticks, its jumps are the skipped ones.
    # (mod 16, so a jump undercounts a long hold-up: the metric is the count)
    steps = [e2e.counter_delta(a.counter, b.counter) for a, b in itertools.pairwise(good)]
    jumped = sum(n - 1 for n in steps)
    # read again now that candump has stopped: `after` was read while commands still went out
    # (CI: 93 jumps against 92 counted); a command dropped on a full TX queue is counted apart
    final = gateway.metrics()
    skipped = delta("can_gateway_stale_commands_skipped_total", final)
    dropped = sum(delta(k, final) for k in final if k.startswith("can_gateway_tx_drops_total"))
    print(
        f"flood: {len(good)} commands sent, {skipped:.0f} stale ones skipped, {dropped:.0f} dropped"
    )
    assert jumped <= skipped + dropped, "the counter jumped over commands that were not counted"
    assert len(good) + skipped >= 0.8 * 10.0 / 0.02, "ticks missing: neither sent nor skipped"
    # the guest falls behind under the flood (241 of 500 sent in one run): fresh commands
    # must still flow, at least one every fourth tick
    assert len(good) >= 0.25 * 10.0 / 0.02, f"only {len(good)} commands sent in 10 s"


# --------------------------------------------------------------------------- 4
def test_cangw_routes_the_commands_to_vcan1_for_an_integrator(
    gateway: Gateway, scenario: Scenario, codec: Codec, cangw, tmp_path: Path
) -> None:
    log, _ = segment(scenario, 10.0, 5.0, tmp_path / "segment.log")
    subprocess.run(
        [
            "cangw",
            "-A",
            "-s",
            "vcan0",
            "-d",
            "vcan1",
            "-e",
            "-f",
            f"{command_id(codec):08X}:1FFFFFFF",
        ],
        check=True,
    )
    received: list[can.Message] = []
    with can.Bus(interface="socketcan", channel="vcan1") as listener:
        player = play(log)
        deadline = time.monotonic() + 5.0 + 60 * SLOW
        while player.poll() is None and time.monotonic() < deadline:
            if (m := listener.recv(timeout=0.5)) is not None:
                received.append(m)
        finish(player, 5.0)
    gateway.assert_alive()
    gateway.assert_alive()

    assert {m.arbitration_id for m in received} == {command_id(codec)}, "cangw routed other frames"
    assert len(received) >= 0.8 * 5.0 / 0.02
    frames = [
        LoggedFrame(m.timestamp, "vcan1", m.arbitration_id, m.is_extended_id, bytes(m.data))
        for m in received
    ]
    good = assert_valid_commands(frames, codec)
    assert {PHASES[int(d.values["Phase"])] for d in good} - {"unknown"}, outcomes(good)
    rules = subprocess.run(["cangw", "-L"], capture_output=True, text=True).stdout
    handled = re.search(r"# (\d+) handled (\d+) dropped", rules)
    assert handled, rules
    assert int(handled[1]) >= len(received) and int(handled[2]) == 0


# --------------------------------------------------------------------------- last
def test_sigterm_ends_with_the_safe_command(gateway: Gateway, codec: Codec, candump) -> None:
    dump = candump("vcan0", f"{command_id(codec):08X}:1FFFFFFF")
    engine = candump("vcan0", f"{codec.frame_id('TSC1'):08X}:1FFFFFFF")
    time.sleep(1.0)
    gateway.proc.send_signal(signal.SIGTERM)
    assert gateway.proc.wait(timeout=30 * SLOW) == 0
    frames = dump.stop()
    last = codec.decode(frames[-1].can_id, frames[-1].data)
    assert isinstance(last, Decoded)
    assert last.values["Phase"] == 3 and last.values["RegenEnable"] == 0
    assert gateway.named("safe command sent")
    # ... then TSC1 with the override off, the engine's own governor again
    tsc1 = engine.stop()
    last_engine = codec.decode(tsc1[-1].can_id, tsc1[-1].data)
    assert isinstance(last_engine, Decoded)
    assert last_engine.values["EngOverrideCtrlMode"] == 0
    assert tsc1[-1].timestamp >= frames[-1].timestamp
    assert gateway.named("engine override off sent")
