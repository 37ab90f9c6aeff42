"""The unit's claim that raw CAN needs no capability, on a real kernel.

deploy/can-gateway.service runs the gateway as a dynamic user with an empty
CapabilityBoundingSet and NoNewPrivileges. Here a process in that state (uid
nobody, no groups, every capability set empty, no_new_privs) opens python-can's
socketcan bus the way the gateway does, sends a frame and receives one, with
candump and cansend as the peers.
"""

from __future__ import annotations

import os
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
import os
print("userns", os.readlink("/proc/self/ns/user"), flush=True)
if sys.argv[2] == "python-can":  # as the gateway opens it
    import can
    bus = can.Bus(interface="socketcan", channel="vcan0", receive_own_messages=False)
    print("open", flush=True)
    bus.send(can.Message(arbitration_id=0x0CFF2080, data=bytes(range(8)), is_extended_id=True))
    print("sent", flush=True)
    msg = bus.recv(timeout=float(sys.argv[1]))
    print("got", None if msg is None else f"{msg.arbitration_id:08X}#{bytes(msg.data).hex()}", flush=True)
    bus.shutdown()
else:  # the same socket calls with the standard library only
    import socket, struct
    sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    sock.bind(("vcan0",))
    print("open", flush=True)
    sock.send(struct.pack("=IB3x8s", 0x0CFF2080 | socket.CAN_EFF_FLAG, 8, bytes(range(8))))
    print("sent", flush=True)
    sock.settimeout(float(sys.argv[1]))
    can_id, dlc, data = struct.unpack("=IB3x8s", sock.recv(16))
    print("got", f"{can_id & socket.CAN_EFF_MASK:08X}#{data[:dlc].hex()}", flush=True)
"""


@pytest.mark.parametrize("private_users", [False, True], ids=["host-userns", "PrivateUsers"])
def test_nobody_without_capabilities_sends_and_receives_raw_can(
    candump, private_users: bool
) -> None:  # type: ignore[no-untyped-def]
    """With PrivateUsers=yes the unit runs the gateway in a user namespace of its
    own (the network namespace stays the host's, where can0 is)."""
    setpriv = shutil.which("setpriv")
    assert setpriv, "setpriv (util-linux) is missing"
    # unshare as nobody: a new user namespace mapping only nobody to itself.
    # The VM's root file system (the host's, shared in) refuses to execute the
    # venv's interpreter from a nested user namespace, so that variant runs the
    # distribution's python3 with the same socket calls from the standard library.
    userns = ["unshare", "--user", "--map-current-user"] if private_users else []
    python, mode = (
        ("/usr/bin/python3", "stdlib") if private_users else (sys.executable, "python-can")
    )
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
            *userns,
            python,
            "-c",
            _CHILD,
            str(60 * SLOW),
            mode,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # Once the child's bus is a receiver on vcan0, feed it a machine frame.
        wait_until(
            lambda: receivers_on("vcan0") > before or child.poll() is not None,
            180 * SLOW,
            "the unprivileged bus on vcan0",
        )
        if child.poll() is not None:
            out, err = child.communicate()
            raise AssertionError(
                f"the child exited with {child.returncode} before opening the bus: {out} {err}"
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
    inh, prm, eff, bnd, amb = lines["caps"].split()
    assert (inh, prm, eff, amb) == ("0000000000000000",) * 4
    # In a user namespace of its own the bounding set is full again, but only
    # over that namespace; uid nobody with no_new_privs cannot raise its sets.
    assert bnd == "0000000000000000" or private_users
    host_userns = os.readlink("/proc/self/ns/user")
    assert (lines["userns"] != host_userns) is private_users
    assert lines["nnp"] == "1"
    assert lines["got"] == "0CFF1021#0102030405060708"
    sent = [f for f in dump.stop() if f.can_id == 0x0CFF2080]
    assert [f.data for f in sent] == [bytes(range(8))]
