#!/usr/bin/env bash
# Checks deploy/can-gateway.service the way systemd would read it:
#   1. `systemd-analyze verify` must print nothing and exit 0 (it exits 0 on
#      unknown keys and bad values, so any output is a failure here);
#   2. `systemd-analyze security --offline=yes` must score exposure <= 2.0,
#      for the unit alone and with each drop-in under deploy/can-gateway.service.d/.
#
# Works without systemd as PID 1 (containers, CI): both commands run against a
# throw-away root (--root=) holding the unit in /etc/systemd/system, the
# distribution's own unit files (verify needs sysinit.target & co. to build the
# start transaction) and a stub executable at the unit's ExecStart path (verify
# refuses an ExecStart that does not exist, and /opt/can-gateway is not
# installed on a build machine).
#
# Usage: tools/check_unit.sh [--max-exposure X] [UNIT_FILE]
#   X defaults to 2.0, UNIT_FILE to deploy/can-gateway.service; drop-ins are
#   taken from UNIT_FILE.d/*.conf beside it.
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
MAX_EXPOSURE=2.0
UNIT=$ROOT/deploy/can-gateway.service
while [ $# -gt 0 ]; do
    case "$1" in
        --max-exposure) MAX_EXPOSURE=${2:?--max-exposure needs a number}; shift 2 ;;
        -h|--help) sed -n '2,20p' "$0"; exit 0 ;;
        -*) echo "usage: $0 [--max-exposure X] [UNIT_FILE]" >&2; exit 2 ;;
        *) UNIT=$1; shift ;;
    esac
done
UNIT_NAME=$(basename "$UNIT")
DROPINS=$UNIT.d

say() { echo "[check_unit] $*"; }
die() { echo "[check_unit] FAIL: $*" >&2; exit 1; }

[ -f "$UNIT" ] || die "no unit at $UNIT"

# Debian ships systemd-analyze in the `systemd` package (no separate package).
if ! command -v systemd-analyze >/dev/null; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        say "systemd-analyze missing: apt-get install systemd"
        DEBIAN_FRONTEND=noninteractive apt-get update -qq >/dev/null || die "apt-get update failed"
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends systemd >/dev/null \
            || die "apt-get install systemd failed"
    fi
    command -v systemd-analyze >/dev/null || die "systemd-analyze not found (install the systemd package)"
fi
say "$(systemd-analyze --version | head -n 1)"

# Where the distribution keeps its unit files (targets, sockets).
SYSTEM_UNITS=""
for dir in /usr/lib/systemd/system /lib/systemd/system; do
    if [ -f "$dir/sysinit.target" ]; then SYSTEM_UNITS=$dir; break; fi
done
[ -n "$SYSTEM_UNITS" ] || die "no sysinit.target under /usr/lib/systemd/system or /lib/systemd/system"

FAKE_ROOT=$(mktemp -d)
trap 'rm -rf "$FAKE_ROOT"' EXIT

make_root() {  # make_root [DROPIN...]: a fresh fake root with the unit and the given drop-ins
    rm -rf "${FAKE_ROOT:?}"/*
    mkdir -p "$FAKE_ROOT/usr/lib/systemd" "$FAKE_ROOT/etc/systemd/system"
    cp -a "$SYSTEM_UNITS" "$FAKE_ROOT/usr/lib/systemd/system"
    cp "$UNIT" "$FAKE_ROOT/etc/systemd/system/$UNIT_NAME"
    if [ $# -gt 0 ]; then
        mkdir -p "$FAKE_ROOT/etc/systemd/system/$UNIT_NAME.d"
        cp "$@" "$FAKE_ROOT/etc/systemd/system/$UNIT_NAME.d/"
    fi
    # A stub at every ExecStart*= path (the first word, without systemd's prefixes -@:+!).
    local exe
    while read -r exe; do
        case "$exe" in /*) ;; *) die "ExecStart must be an absolute path, got $exe" ;; esac
        mkdir -p "$FAKE_ROOT$(dirname "$exe")"
        printf '#!/bin/sh\nexit 0\n' >"$FAKE_ROOT$exe"
        chmod 755 "$FAKE_ROOT$exe"
    done < <(cat "$UNIT" "$@" | sed -n 's/^ExecStart[A-Za-z]*=[-@:+!]*\([^ ]*\).*/\1/p')
}

check_one() {  # check_one LABEL [DROPIN...]
    local label=$1; shift
    make_root "$@"
    local out rc=0
    out=$(systemd-analyze verify --root="$FAKE_ROOT" "$UNIT_NAME" 2>&1) || rc=$?
    if [ "$rc" -ne 0 ] || [ -n "$out" ]; then
        echo "$out" | sed "s#$FAKE_ROOT##g" >&2
        die "$label: systemd-analyze verify (exit $rc) complained"
    fi
    say "$label: verify OK"

    rc=0
    out=$(systemd-analyze security --offline=yes --root="$FAKE_ROOT" "$UNIT_NAME" 2>&1) || rc=$?
    [ "$rc" -eq 0 ] || { echo "$out" >&2; die "$label: systemd-analyze security failed (exit $rc)"; }
    local exposure
    exposure=$(echo "$out" | sed -n 's/.*Overall exposure level for [^:]*: \([0-9.]*\).*/\1/p')
    [ -n "$exposure" ] || { echo "$out" >&2; die "$label: no overall exposure in the output"; }
    # What still counts against the unit, for the log.
    echo "$out" | grep '^✗' | sed 's/^/    /' || true
    if awk -v e="$exposure" -v m="$MAX_EXPOSURE" 'BEGIN { exit !(e > m) }'; then
        die "$label: exposure $exposure > $MAX_EXPOSURE"
    fi
    say "$label: exposure $exposure <= $MAX_EXPOSURE"
}

check_one "$UNIT_NAME"
if [ -d "$DROPINS" ]; then
    for dropin in "$DROPINS"/*.conf; do
        [ -e "$dropin" ] || continue
        check_one "$UNIT_NAME + $(basename "$dropin")" "$dropin"
    done
fi
say "all checks passed"
