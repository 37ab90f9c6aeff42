"""The service as systemd runs it: sd_notify READY/WATCHDOG/STOPPING, the watchdog
only while the pipeline makes progress, the safe command on SIGTERM/SIGINT.

Most tests run `python -m can_gateway run --config FILE` as a real subprocess,
with a NOTIFY_SOCKET bound here (systemd's side) and the machine played here on
python-can's `udp_multicast` bus over loopback (the `virtual` bus reaches only
its own process). The stalled-pipeline tests run the service in this process,
where the scorer and the clock can be held on cue.
"""

from __future__ import annotations

import asyncio
import io
import itertools
import os
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import gateway_fixtures
import pytest
from deploy_harness import (
    MDWE_EXEC,
    ROOT,
    BusRecorder,
    MachinePlayer,
    NotifyListener,
    free_udp_port,
    mdwe_supported,
    open_bus,
    start_service,
    stop_service,
    write_config,
)

from can_gateway.codec.dbc import Codec
from can_gateway.config import Settings
from can_gateway.gateway.runtime import build_pipeline
from can_gateway.live.service import GatewayService
from can_gateway.logs import configure_logging

WATCHDOG_USEC = 400_000  # WatchdogSec=0.4s: pings every 0.2 s
PING_S = WATCHDOG_USEC / 2e6
STALL_S = 0.3  # gateway.stall_s for the in-process tests
SAFE = {"Phase": 3.0, "RegenEnable": 0.0}


# gateway_fixtures' module-scoped models, under the names the tests ask for
model_path = gateway_fixtures.model_path


class Machine:
    """The multicast bus with a machine sending on it and a recorder of the gateway's commands."""

    def __init__(self) -> None:
        self.port = free_udp_port()
        self.codec = Codec()
        self._buses = [open_bus(self.port), open_bus(self.port)]
        self.player = MachinePlayer(self._buses[0], self.codec).start()
        self.recorder = BusRecorder(self._buses[1], self.codec).start()

    def close(self) -> None:
        self.player.stop()
        self.recorder.stop()
        for bus in self._buses:
            bus.shutdown()


@pytest.fixture
def machine() -> Iterator[Machine]:
    m = Machine()
    yield m
    m.close()


@pytest.fixture
def notify_socket() -> Iterator[NotifyListener]:
    listener = NotifyListener()
    yield listener
    listener.close()


def _is_safe(values: dict[str, float]) -> bool:
    return all(values.get(k) == v for k, v in SAFE.items())


@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_ready_watchdog_stopping_and_the_safe_command_last(
    tmp_path: Path,
    model_path: Path,
    machine: Machine,
    notify_socket: NotifyListener,
    stop_signal: int,
) -> None:
    config = write_config(tmp_path / "config.toml", machine.port, model_path)
    proc = start_service(config, notify_socket.path, WATCHDOG_USEC)
    try:
        ready = notify_socket.wait_for("READY=1", timeout=30.0)
        assert ready is not None, "no READY=1"
        # Pings for a while, at the interval systemd asked for.
        time.sleep(8 * PING_S + 0.1)
    finally:
        signalled = time.monotonic()
        rc, stop_s, _, err = stop_service(proc, stop_signal)

    assert rc == 0, err
    assert stop_s < 1.0, f"exit took {stop_s:.2f} s after {signal.Signals(stop_signal).name}"
    assert "Traceback" not in err

    # READY=1 once: the bus is open and the model loaded before any command goes out.
    assert notify_socket.lines().count("READY=1") == 1
    commands = machine.recorder.snapshot()
    assert commands, "the gateway sent nothing"
    assert commands[0].t >= ready - 0.05

    pings = [t for t in notify_socket.times_of("WATCHDOG=1") if ready <= t < signalled]
    assert len(pings) >= 6
    gaps = [b - a for a, b in zip(pings, pings[1:], strict=False)]
    assert statistics.median(gaps) == pytest.approx(PING_S, abs=0.05)
    assert max(gaps) < 2 * PING_S  # systemd would have killed it at 2 x the interval

    stopping = notify_socket.wait_for("STOPPING=1", timeout=0.0, after=signalled - 0.01)
    assert stopping is not None, "no STOPPING=1"
    assert not [t for t in notify_socket.times_of("WATCHDOG=1") if t > stopping]

    # The last word on the bus: Phase unknown, RegenEnable 0, after the signal.
    time.sleep(0.1)  # the recorder thread picks up the last frame
    commands = machine.recorder.snapshot()
    assert _is_safe(commands[-1].values), commands[-1].values
    assert commands[-1].t > signalled
    # Once stopping, no tick runs: after STOPPING=1 only the safe command. Between the signal
    # and STOPPING=1 a host stall can leave ticks owed, sent back to back when the service
    # runs again (11 in 214 ms once, under 4 busy loops); a service that went on ticking
    # would send them 20 ms apart.
    assert all(_is_safe(c.values) for c in commands if c.t >= stopping)
    after_signal = [c.t for c in commands if signalled < c.t < stopping]
    paced = [b - a for a, b in itertools.pairwise([signalled, *after_signal]) if b - a >= 0.015]
    assert len(paced) <= 2, f"{len(after_signal)} commands after the signal, {len(paced)} paced"
    assert machine.recorder.bad_frames == 0
    # TSC1 every tick beside it, and the very last frame before exit: override off (mode 0),
    # after the safe command, so the engine is back on its own governor.
    engine, kinds = machine.recorder.engine_snapshot()
    assert len(engine) >= len(commands) - 1
    assert kinds[-2:] == ["command", "engine"], kinds[-4:]
    assert engine[-1].values["EngOverrideCtrlMode"] == 0
    assert engine[-1].t > signalled


def test_watchdog_armed_for_another_pid_sends_no_pings(
    tmp_path: Path, model_path: Path, machine: Machine, notify_socket: NotifyListener
) -> None:
    config = write_config(tmp_path / "config.toml", machine.port, model_path)
    # WATCHDOG_PID names another process: sd_watchdog_enabled(3) says not ours.
    proc = start_service(
        config, notify_socket.path, WATCHDOG_USEC, {"WATCHDOG_PID": str(os.getpid())}
    )
    try:
        assert notify_socket.wait_for("READY=1", timeout=30.0) is not None
        assert machine.recorder.wait_for(lambda c: True, timeout=5.0) is not None
        time.sleep(0.6)
    finally:
        rc, _, _, err = stop_service(proc)
    assert rc == 0, err
    # The default on_progress still runs (every 0.5 s without an interval) but
    # WATCHDOG=1 must follow systemd's watchdog: here there is none for us.
    assert "WATCHDOG=1" not in notify_socket.lines()


def test_no_ready_when_the_model_cannot_be_loaded(
    tmp_path: Path, machine: Machine, notify_socket: NotifyListener
) -> None:
    config = write_config(tmp_path / "config.toml", machine.port, tmp_path / "missing.onnx")
    proc = start_service(config, notify_socket.path, WATCHDOG_USEC)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("can-gateway run: error: ")
    assert "missing.onnx" in err
    assert "READY=1" not in notify_socket.lines()
    assert not machine.recorder.snapshot()


def test_no_notify_socket_runs_the_same(tmp_path: Path, model_path: Path, machine: Machine) -> None:
    config = write_config(tmp_path / "config.toml", machine.port, model_path)
    proc = start_service(config, None, None)
    try:
        first = machine.recorder.wait_for(lambda c: True, timeout=30.0)
        assert first is not None
    finally:
        rc, _, _, err = stop_service(proc)
    assert rc == 0, err
    assert _is_safe(machine.recorder.snapshot()[-1].values)


SYSTEM_PYTHON = "/usr/bin/python3"  # the distribution's, with python3-seccomp


def _sandbox_missing() -> str | None:
    """Why the confined run cannot be built here, or None."""
    if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("setpriv"):
        return "needs root, unshare and setpriv"
    if subprocess.run(["unshare", "--mount", "true"], capture_output=True).returncode != 0:
        return "unshare(CLONE_NEWNS) is not permitted here"
    if not mdwe_supported():
        return "the kernel has no PR_SET_MDWE (Linux >= 6.3)"
    if not shutil.which("systemd-analyze"):
        return "systemd-analyze is missing (package systemd)"
    probe = [SYSTEM_PYTHON, "-c", "import seccomp"]
    if not os.path.exists(SYSTEM_PYTHON) or subprocess.run(probe, capture_output=True).returncode:
        return "python3-seccomp is missing (apt-get install python3-seccomp)"
    return None


def _hidden_by_the_sandbox(*paths: Path) -> list[str]:
    """Of the checkout, the venv and the interpreter, those under /tmp, /var/tmp,
    /home or /root (outermost only): the sandbox must keep them visible."""
    masked = ("/tmp", "/var/tmp", "/home", "/root")
    dirs = sorted(
        {
            str(p.resolve())
            for p in paths
            if str(p.resolve()).startswith(tuple(m + "/" for m in masked))
        }
    )
    return [d for d in dirs if not any(d.startswith(other + "/") for other in dirs if other != d)]


@pytest.mark.skipif(_sandbox_missing() is not None, reason=str(_sandbox_missing()))
def test_runs_confined_like_the_unit(tmp_path: Path, model_path: Path, machine: Machine) -> None:
    """As deploy/can-gateway.service confines it: nobody, no capabilities,
    no_new_privs, read-only file system, private /tmp, no home,
    MemoryDenyWriteExecute, the unit's SystemCallFilter= (EPERM) and
    RestrictAddressFamilies= (plus AF_INET for the tests' multicast bus);
    NOTIFY_SOCKET an abstract socket ('@'), as it reaches into the sandbox."""
    data = tmp_path / "data"
    data.mkdir()
    for name in (model_path.name, model_path.name + ".json"):
        shutil.copy(model_path.parent / name, data / name)
    write_config(data / "config.toml", machine.port, Path("/mnt") / model_path.name)
    for path in (data, *data.iterdir()):
        path.chmod(0o755 if path.is_dir() else 0o644)
    notify_socket = NotifyListener(abstract=True)
    keep = _hidden_by_the_sandbox(ROOT, Path(sys.prefix), Path(sys.base_prefix))
    sandbox = (
        "env",
        f"KEEP={':'.join(keep)}",
        "sh",
        str(ROOT / "tests/deploy_sandbox.sh"),
        str(data),
    )
    mdwe = (sys.executable, "-c", MDWE_EXEC)
    unit = ROOT / "deploy" / "can-gateway.service"
    syscalls = (
        SYSTEM_PYTHON,
        str(ROOT / "tests/deploy_seccomp.py"),
        str(unit),
        "--allow-family",
        "AF_INET",
        "--",
    )
    try:
        proc = start_service(
            Path("/mnt/config.toml"),
            notify_socket.path,
            WATCHDOG_USEC,
            prefix=(*sandbox, *mdwe, *syscalls),
        )
        try:
            ready = notify_socket.wait_for("READY=1", timeout=30.0)
            if ready is not None:
                time.sleep(5 * PING_S)
        finally:
            rc, _, _, err = stop_service(proc)
        assert ready is not None, f"no READY=1 (exit {rc}): {err[-2000:]}"
        assert rc == 0, err
        assert "Traceback" not in err
        assert "telemetry" not in err.lower()  # ORT_DISABLE_TELEMETRY from the unit
        assert notify_socket.lines().count("WATCHDOG=1") >= 3
        assert "STOPPING=1" in notify_socket.lines()
        commands = machine.recorder.snapshot()
        assert len(commands) > 20
        assert _is_safe(commands[-1].values)
    finally:
        notify_socket.close()


# ---------------------------------------------------------------- a stalled pipeline, in process
class HoldableScorer:
    """Wraps the real scorer; while `hold` is set, predict() blocks like a hung inference."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.hold = threading.Event()
        self.release = threading.Event()
        self.held = threading.Event()

    def predict(self, windows: Any) -> Any:
        if self.hold.is_set():
            self.held.set()
            self.release.wait(10.0)
        return self.inner.predict(windows)


class InProcessGateway:
    """GatewayService on the virtual bus in a thread, a machine on the same channel."""

    def __init__(
        self, model: Path, clock: Callable[[], float] = time.time, stall_s: float = STALL_S
    ) -> None:
        channel = f"deploy-{uuid.uuid4().hex}"
        self.settings = Settings.model_validate(
            {"bus": {"interface": "virtual", "channel": channel}, "gateway": {"stall_s": stall_s}}
        )
        pipeline = build_pipeline(self.settings, model)
        self.scorer = HoldableScorer(pipeline.feed.scorer)
        pipeline.feed.scorer = self.scorer
        log = configure_logging("warning", "json", io.StringIO())
        self.service = GatewayService(
            self.settings, pipeline, log=log, handle_signals=False, clock=clock
        )
        self.machine_bus = can.Bus(interface="virtual", channel=channel)
        self.player = MachinePlayer(self.machine_bus, Codec())
        self.result: list[int] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        async def main() -> int:
            self._loop = asyncio.get_running_loop()
            return await self.service.run()

        self.result.append(asyncio.run(main()))

    def start(self) -> InProcessGateway:
        self.player.start()
        self._thread.start()
        return self

    def stop(self) -> None:
        self.scorer.release.set()
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self.service.stop)
        self._thread.join(5.0)
        self.player.stop()
        self.machine_bus.shutdown()


@pytest.fixture
def systemd_env(monkeypatch: pytest.MonkeyPatch, notify_socket: NotifyListener) -> NotifyListener:
    monkeypatch.setenv("NOTIFY_SOCKET", notify_socket.path)
    monkeypatch.setenv("WATCHDOG_USEC", str(WATCHDOG_USEC))
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    return notify_socket


def _pings_between(listener: NotifyListener, start: float, end: float) -> list[float]:
    return [t for t in listener.times_of("WATCHDOG=1") if start <= t <= end]


def test_no_watchdog_while_inference_hangs_and_pings_again_after(
    model_path: Path, systemd_env: NotifyListener
) -> None:
    gateway = InProcessGateway(model_path).start()
    try:
        ready = systemd_env.wait_for("READY=1", timeout=20.0)
        assert ready is not None
        time.sleep(4 * PING_S)
        assert len(_pings_between(systemd_env, ready, time.monotonic())) >= 2

        gateway.scorer.hold.set()
        assert gateway.scorer.held.wait(5.0), "the scorer was never called"
        held_at = time.monotonic()
        time.sleep(6 * PING_S)  # systemd would kill it after 2 x PING_S
        released_at = time.monotonic()
        gateway.scorer.hold.clear()
        gateway.scorer.release.set()
        assert _pings_between(systemd_env, held_at + 0.01, released_at) == []

        # Progress again: pings come back.
        assert (
            systemd_env.wait_for("WATCHDOG=1", timeout=3 * PING_S + 0.5, after=released_at)
            is not None
        )
    finally:
        gateway.stop()
    assert gateway.result == [0]


def test_no_watchdog_while_ticks_stop_although_the_loop_runs(
    model_path: Path, systemd_env: NotifyListener
) -> None:
    """The event loop stays alive, but no tick is due: the clock stands still and
    no frame arrives to carry time forward. No progress, so no WATCHDOG=1."""
    frozen: list[float] = []

    def clock() -> float:
        return frozen[0] if frozen else time.time()

    gateway = InProcessGateway(model_path, clock=clock).start()
    try:
        ready = systemd_env.wait_for("READY=1", timeout=20.0)
        assert ready is not None
        time.sleep(4 * PING_S)
        gateway.player.paused.set()
        frozen.append(time.time())
        # A gateway thread that the host held up still owes the ticks due by the frozen
        # clock (4 ran after the freeze once, under 4 busy loops): that is progress made
        # before the freeze, so the frozen time counts from when they have run.
        service = gateway.service
        settle = service.settings.gateway.settle_s
        catch_up = time.monotonic() + 1.0
        while (due := service.driver.next_tick_t) is not None and due <= frozen[0] - settle:
            assert time.monotonic() < catch_up, "the gateway did not catch up"
            time.sleep(0.005)
        frozen_at = time.monotonic()
        ticks_before = service.pipeline.counters.ticks
        time.sleep(STALL_S + 6 * PING_S)
        # The loop is alive: it runs a callback handed to it now.
        alive = threading.Event()
        assert gateway._loop is not None
        gateway._loop.call_soon_threadsafe(alive.set)
        assert alive.wait(1.0)
        thawed_at = time.monotonic()
        ticks_during = gateway.service.pipeline.counters.ticks - ticks_before
        frozen.clear()
        gateway.player.paused.clear()
        # Allowed: pings while the last progress is younger than stall_s.
        late = _pings_between(systemd_env, frozen_at + STALL_S + PING_S, thawed_at)
        assert ticks_during <= 2
        assert late == [], f"{len(late)} pings while no tick ran"
        assert (
            systemd_env.wait_for("WATCHDOG=1", timeout=3 * PING_S + 1.5, after=thawed_at)
            is not None
        )
    finally:
        gateway.stop()
    assert gateway.result == [0]
