"""Helpers for the tests that run on real kernel SocketCAN (vcan0/vcan1).

`tests/vcan/run` boots a VM, brings the links up and sets VCAN_IN_VM=1;
there a missing link is a failure. Anywhere else (a developer's `pytest -m
vcan` on a kernel without CAN) the vcan tests skip with a pointer to the harness.

can-utils are the peers: `candump` records what is on a link, `cansend`,
`canplayer` and `cangen` put frames on it, `cangw` routes between links.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from .prepare import Scenario, prepare

IN_VM = os.environ.get("VCAN_IN_VM") == "1"
ROOT = Path(__file__).resolve().parents[2]
DBC = ROOT / "dbc" / "wheel_loader.dbc"
# The emulated VM is 10-30x slower than the host: generous waits, no timings.
SLOW = 1.0
TEST_TIMEOUT_S = 240


def link_exists(name: str) -> bool:
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((name,))
    except OSError:
        return False
    return True


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if IN_VM:
        return
    reason = "needs kernel SocketCAN vcan0/vcan1: run `bash tests/vcan/run`"
    have_links = link_exists("vcan0") and link_exists("vcan1")
    for item in items:
        if item.get_closest_marker("vcan") and not have_links:
            item.add_marker(pytest.mark.skip(reason=reason))


@pytest.fixture(autouse=True)
def _deadline(request: pytest.FixtureRequest) -> Iterator[None]:
    """A hung vcan test fails alone instead of eating the VM's whole time budget."""
    if not request.node.get_closest_marker("vcan"):
        yield
        return

    def expire(signum: int, frame: object) -> None:
        raise TimeoutError(f"{request.node.name} ran longer than {TEST_TIMEOUT_S} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(TEST_TIMEOUT_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.fixture(autouse=True)
def _links_up(request: pytest.FixtureRequest) -> None:
    if request.node.get_closest_marker("vcan"):
        for name in ("vcan0", "vcan1"):
            assert link_exists(name), f"{name} is not up"
            # a test that took a link down and failed must not break the next one
            subprocess.run(["ip", "link", "set", "up", name], check=True)


@dataclass(frozen=True)
class LoggedFrame:
    """One line of `candump -L`: (timestamp) channel id#data."""

    timestamp: float
    channel: str
    can_id: int
    is_extended: bool
    data: bytes

    @classmethod
    def parse(cls, line: str) -> LoggedFrame:
        stamp, channel, frame = line.split()
        ident, _, data = frame.partition("#")
        return cls(
            timestamp=float(stamp.strip("()")),
            channel=channel,
            can_id=int(ident, 16),
            is_extended=len(ident) == 8,
            data=bytes.fromhex(data),
        )


def receivers_on(link: str) -> int:
    """How many CAN sockets the kernel delivers `link`'s frames to (see /proc/net/can)."""
    count = 0
    for table in Path("/proc/net/can").glob("rcvlist_*"):
        count += sum(1 for line in table.read_text().splitlines() if line.split()[:1] == [link])
    return count


def wait_until(condition: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.05)


class Candump:
    """`candump -L [options] LINK[,filters]` in the background, read line by line.

    Ready once the kernel lists its socket as a receiver, so nothing sent
    afterwards is missed. `stop(expect=N)` waits for N frames before it stops
    candump (the gateway never goes quiet: it sends every 20 ms).
    """

    def __init__(self, link: str, *filters: str, options: tuple[str, ...] = ()) -> None:
        self.link = link
        before = receivers_on(link)
        spec = ",".join((link, *filters))
        # stdbuf: candump's stdout is a pipe, make it flush every line
        self.proc = subprocess.Popen(
            ["stdbuf", "-oL", "candump", "-L", *options, spec],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self._lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        wait_until(lambda: receivers_on(link) > before, 20 * SLOW, f"candump on {link}")

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.strip():
                self._lines.append(line)

    @property
    def count(self) -> int:
        return len(self._lines)

    def frames(self) -> list[LoggedFrame]:
        return [LoggedFrame.parse(line) for line in list(self._lines)]

    def wait_for(
        self, match: Callable[[LoggedFrame], bool], timeout: float, what: str, after: int = 0
    ) -> tuple[int, LoggedFrame]:
        """The first frame from line `after` on that `match` accepts, and the line after it;
        reads each line once (a capture of minutes stays cheap to poll)."""
        i = after
        deadline = time.monotonic() + timeout
        while True:
            lines = self._lines
            while i < len(lines):
                frame = LoggedFrame.parse(lines[i])
                i += 1
                if match(frame):
                    return i, frame
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
            time.sleep(0.05)

    def stop(
        self,
        expect: int | None = None,
        match: Callable[[LoggedFrame], bool] | None = None,
        linger: float = 1.0,
    ) -> list[LoggedFrame]:
        """Stop once `expect` frames (those `match` accepts) arrived, at most 60 s; else after `linger` s."""
        if expect is not None:

            def arrived() -> bool:
                return sum(1 for f in self.frames() if match is None or match(f)) >= expect

            with contextlib.suppress(
                AssertionError
            ):  # the caller's comparison says what is missing
                wait_until(arrived, 60 * SLOW, f"{expect} frames")
        else:
            time.sleep(linger)
        self.proc.send_signal(signal.SIGINT)
        _, err = self.proc.communicate(timeout=20 * SLOW)
        self._reader.join(timeout=5)
        assert self.proc.returncode == 0, f"candump failed: {err}"
        return self.frames()


@pytest.fixture
def candump() -> Iterator[type[Candump]]:
    started: list[Candump] = []

    class Tracked(Candump):
        def __init__(self, link: str, *filters: str, options: tuple[str, ...] = ()) -> None:
            super().__init__(link, *filters, options=options)
            started.append(self)

    yield Tracked
    for dump in started:
        if dump.proc.poll() is None:
            dump.proc.kill()
            dump.proc.wait()


@pytest.fixture(scope="session")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> Scenario:
    """Simulated log, model and replay results; made on the host by tests/vcan/run."""
    prepared = os.environ.get("VCAN_DATA")
    if prepared:
        return Scenario.load(Path(prepared))
    return prepare(tmp_path_factory.mktemp("vcan-data"))


@pytest.fixture
def cangw() -> Iterator[None]:
    """Clears the kernel's gateway rules before and after a test."""
    assert shutil.which("cangw"), "can-utils is not installed"
    subprocess.run(["cangw", "-F"], check=True)
    yield
    subprocess.run(["cangw", "-F"], check=True)


def cansend(link: str, can_id: int, data: bytes) -> None:
    ident = f"{can_id:08X}" if can_id > 0x7FF else f"{can_id:03X}"
    subprocess.run(["cansend", link, f"{ident}#{data.hex().upper()}"], check=True)
