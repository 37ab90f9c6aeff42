"""Runs COMMAND under the system-call and address-family filters of a systemd unit.

systemd cannot run in the test machines, so this rebuilds with libseccomp what
the unit's `SystemCallFilter=`, `SystemCallErrorNumber=`,
`SystemCallArchitectures=native` and `RestrictAddressFamilies=` would install,
then execs COMMAND (the filter stays across execve). Syscall groups are
expanded by `systemd-analyze syscall-filter`, so they are systemd's own lists.

Run by the distribution's python3 (Debian: python3-seccomp), not the venv's:

    /usr/bin/python3 tests/deploy_seccomp.py UNIT [--allow-family AF_INET] -- COMMAND...

--allow-family adds families the test needs and the unit does not grant
(the tests' bus is UDP multicast; on the edge box it is AF_CAN).
Differences from systemd: a denied address family fails with EPERM rather than
EAFNOSUPPORT.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import functools
import os
import socket
import subprocess
import sys

import seccomp


@functools.cache
def expand(group: str) -> frozenset[str]:
    """A syscall group (e.g. @system-service) as the syscall names systemd puts in it."""
    out = subprocess.run(
        ["systemd-analyze", "syscall-filter", group], capture_output=True, text=True, check=True
    ).stdout
    names: set[str] = set()
    for line in out.splitlines()[1:]:
        item = line.strip()
        if not item or item.startswith("#"):
            continue
        names |= expand(item) if item.startswith("@") else {item}
    return frozenset(names)


def _names(value: str) -> set[str]:
    names: set[str] = set()
    for item in value.split():
        names |= set(expand(item)) if item.startswith("@") else {item}
    return names


def unit_settings(unit: str) -> tuple[set[str], int, set[str]]:
    """(allowed syscalls, errno for the others, allowed address families) of a unit file."""
    allowed: set[str] | None = None
    error = errno.EPERM
    families: set[str] = set()
    with open(unit, encoding="utf-8") as file:
        lines = file.read().splitlines()
    for line in lines:
        key, _, value = line.partition("=")
        if key == "SystemCallFilter":
            if value.startswith("~"):
                assert allowed is not None, (
                    "a deny list before any allow list is not supported here"
                )
                allowed -= _names(value[1:])
            else:
                allowed = (allowed or set()) | _names(value)
        elif key == "SystemCallErrorNumber":
            error = getattr(errno, value)
        elif key == "RestrictAddressFamilies":
            families |= set(value.split())
    assert allowed is not None, f"{unit} has no SystemCallFilter="
    return allowed, error, families


def main() -> int:
    if "--" not in sys.argv:
        sys.exit("usage: deploy_seccomp.py UNIT [--allow-family AF_X]... -- COMMAND...")
    split = sys.argv.index("--")
    parser = argparse.ArgumentParser()
    parser.add_argument("unit")
    parser.add_argument("--allow-family", action="append", default=[])
    args = parser.parse_args(sys.argv[1:split])
    command = sys.argv[split + 1 :]
    allowed, error, families = unit_settings(args.unit)
    families |= set(args.allow_family)

    flt = seccomp.SyscallFilter(defaction=seccomp.ERRNO(error))
    for name in sorted(allowed - {"socket"}):
        with contextlib.suppress(RuntimeError, ValueError, OSError):
            flt.add_rule(seccomp.ALLOW, name)  # fails for names that are no syscall on this arch
    for family in sorted(families):
        flt.add_rule(seccomp.ALLOW, "socket", seccomp.Arg(0, seccomp.EQ, getattr(socket, family)))
    flt.load()  # sets no_new_privs first, as systemd does
    os.execvp(command[0], command)
    return 127


if __name__ == "__main__":
    sys.exit(main())
