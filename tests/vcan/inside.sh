#!/bin/sh
# Runs inside the VM started by tests/vcan/run, as root, with the host's files
# visible read-only. Usage: inside.sh OUTDIR KERNEL_DIR [pytest args... | --bench]
# Brings up vcan0/vcan1 and runs the vcan-marked tests (--bench: the live bench
# planned in OUTDIR/bench instead). Nothing may write into
# the checkout: bytecode and pytest's cache are off, temp files go to OUTDIR.
set -u
OUT=$1
KERNEL_DIR=$2
shift 2
ROOT=$(cd "$(dirname "$0")/../.." && pwd)

# guest clock readings only say where the minutes go; they are no benchmark
stamp() { echo "[guest +$(( $(date +%s) - T0 )) s] $*"; }
T0=$(date +%s)
stamp "kernel $(uname -r) up"
# Debian's package has no modules.dep; the harness ran depmod under KERNEL_DIR.
# can-j1939: the kernel's J1939 stack, for can-utils' j1939acd (test_j1939_socketcan.py)
for module in can can-raw vcan can-gw can-j1939; do
    modprobe -d "$KERNEL_DIR" "$module" || { echo "modprobe $module failed"; exit 90; }
done
for link in vcan0 vcan1; do
    ip link add dev "$link" type vcan || { echo "ip link add $link failed"; exit 91; }
    ip link set up "$link" || exit 91
done
ip link set up lo  # for the gateway's metrics endpoint listens on 127.0.0.1
ip -brief link show type vcan
stamp "vcan0/vcan1 up"

mkdir -p "$OUT/tmp"
# (not CAN_GATEWAY_*: the gateway refuses settings it does not know)
# tests/vcan/run made the simulated log, model and replay results on the host
[ -f "$OUT/data/scenario.json" ] && export VCAN_DATA="$OUT/data"
# Temporary files on a guest tmpfs: pytest's capture writes to unlinked temporary
# files, and over the 9p rwdir those can vanish (ENOENT on truncate).
GUEST_TMP=/run/can-gateway-tmp
if ! { mkdir -p "$GUEST_TMP" && mount -t tmpfs -o size=512m tmpfs "$GUEST_TMP"; }; then
    GUEST_TMP="$OUT/tmp"
fi
export VCAN_IN_VM=1 TMPDIR="$GUEST_TMP" HOME="$OUT/tmp" PYTHONDONTWRITEBYTECODE=1
export PATH="$ROOT/.venv/bin:$PATH"
# this checkout's package, also in processes started by console scripts
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
# No entry-point scan of the whole venv for plugins: over 9p it costs minutes.
export PYTEST_DISABLE_PLUGIN_AUTOLOAD=1
cd "$ROOT" || exit 92
if [ "${1:-}" = "--bench" ]; then
    stamp "clocksource $(cat /sys/devices/system/clocksource/clocksource0/current_clocksource 2>/dev/null)"
    "$ROOT/.venv/bin/python" -m can_gateway.bench.vcan measure "$OUT/bench"
    rc=$?
    stamp "bench exit $rc"
    exit $rc
fi
# -m vcan overrides the addopts deselection; exit 5 (nothing collected) fails the stage.
"$ROOT/.venv/bin/python" -m pytest -m vcan tests/vcan -p no:cacheprovider \
    --basetemp="$OUT/tmp/pytest" --junitxml="$OUT/junit.xml" \
    -o faulthandler_timeout=200 -rA "$@"
rc=$?
stamp "pytest exit $rc"
exit $rc
