"""The unit's claim that raw CAN needs no capability, on a real kernel.

deploy/can-gateway.service runs the gateway as a dynamic user with an empty
CapabilityBoundingSet and NoNewPrivileges. Here a process in that state (uid
nobody, no groups, every capability set empty, no_new_privs) opens python-can's
socketcan bus the way the gateway does, sends a frame and receives one, with
candump and cansend as the peers.
"""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

from .conftest import SLOW, cansend, receivers_on, wait_until

pytestmark = pytest.mark.vcan

# Runs as nobody with no capabilities: reports its capability sets, sends one
# frame and prints the first frame it receives.
_CHILD = r"""
import sys
status = dict(line.split(":\t", 1) for line in open("/proc/self/status").read().splitlines() if ":\t" in line)
print("caps", *(status[k].strip() for k in ("CapInh", "CapPrm", "CapEff", "CapBnd", "CapAmb")), flush=True)
print("nnp", status["NoNewPrivs"].strip(), flush=True)
import can
bus = can.Bus(interface="socketcan", channel="vcan0", receive_own_messages=False)
print("open", flush=True)
bus.send(can.Message(arbitration_id=0x0CFF2080, data=bytes(range(8)), is_extended_id=True))
print("sent", flush=True)
msg = bus.recv(timeout=float(sys.argv[1]))
print("got", None if msg is None else f"{msg.arbitration_id:08X}#{bytes(msg.data).hex()}", flush=True)
bus.shutdown()
"""


def test_nobody_without_capabilities_sends_and_receives_raw_can(candump) -> None:  # type: ignore[no-untyped-def]
    setpriv = shutil.which("setpriv")
    assert setpriv, "setpriv (util-linux) is missing"
    dump = candump("vcan0")
    before = receivers_on("vcan0")
    child = subprocess.Popen(
        [
            setpriv,
            "--reuid=65534",
            "--regid=65534",
            "--clear-groups",
            "--no-new-privs",
            "--inh-caps=-all",
            "--ambient-caps=-all",
            "--bounding-set=-all",
            sys.executable,
            "-c",
            _CHILD,
            str(60 * SLOW),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # Once the child's bus is a receiver on vcan0, feed it a machine frame.
        wait_until(
            lambda: receivers_on("vcan0") > before, 120 * SLOW, "the unprivileged bus on vcan0"
        )
        cansend("vcan0", 0x0CFF1021, bytes.fromhex("0102030405060708"))
        out, err = child.communicate(timeout=120 * SLOW)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == 0, err
    lines = {key: value for key, _, value in (line.partition(" ") for line in out.splitlines())}
    assert "open" in lines and "sent" in lines, out
    assert lines["caps"].split() == ["0000000000000000"] * 5
    assert lines["nnp"] == "1"
    assert lines["got"] == "0CFF1021#0102030405060708"
    sent = [f for f in dump.stop() if f.can_id == 0x0CFF2080]
    assert [f.data for f in sent] == [bytes(range(8))]
