#!/usr/bin/env bash
# Installs can-gateway on an edge box (Debian-like, systemd, run as root):
#   /opt/can-gateway/venv                 the package, its DBC and models (non-editable)
#   /etc/systemd/system/can-gateway.service
#   /etc/can-gateway/config.toml          kept if it exists (the new one goes to config.toml.new)
#   /etc/systemd/network/80-can0.network  can0 at 250 kbit/s, restart-ms 100
#   /etc/systemd/network/80-can0.link     name and TX queue of can0
# then enables systemd-networkd and the service when systemd is running.
#
# Usage: [PYTHON=/usr/bin/python3] deploy/install.sh [--metrics] [--native] [--no-venv] [--no-start] [--destdir DIR] [SOURCE]
#   SOURCE     checkout or wheel to install (default: this checkout)
#   --metrics  also install the metrics extra and the metrics drop-in
#   --native   compile the per-tick modules with mypyc (same answers, replay up to 2x as
#              fast, live some 10 % less CPU; needs gcc and python3-dev, some 3 min;
#              SOURCE a checkout)
#   --no-venv  only the system files (the venv is already there, or built elsewhere)
#   --no-start install the files, do not enable or start anything
#   --destdir  stage everything under DIR (packaging, tests); implies --no-start
set -euo pipefail

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
SOURCE=$(cd "$HERE/.." && pwd)
PREFIX=/opt/can-gateway
DESTDIR=""
METRICS=0
NATIVE=0
VENV=1
START=1

while [ $# -gt 0 ]; do
    case "$1" in
        --metrics) METRICS=1; shift ;;
        --native) NATIVE=1; shift ;;
        --no-venv) VENV=0; shift ;;
        --no-start) START=0; shift ;;
        --destdir) DESTDIR=${2:?--destdir needs a directory}; START=0; shift 2 ;;
        -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
        -*) echo "install.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
        *) SOURCE=$1; shift ;;
    esac
done

say() { echo "[install] $*"; }
die() { echo "[install] error: $*" >&2; exit 1; }

[ -n "$DESTDIR" ] || [ "$(id -u)" = 0 ] || die "run as root (or stage with --destdir DIR)"

if [ "$VENV" = 1 ]; then
    # The system's interpreter: ProtectHome= hides /root and /home from the
    # service, so a venv on a pyenv or conda python there could not start.
    PYTHON=${PYTHON:-/usr/bin/python3}
    [ -x "$PYTHON" ] || die "$PYTHON not found (apt-get install python3 python3-venv, or set PYTHON=)"
    case "$(readlink -f "$PYTHON")" in
        /root/*|/home/*) die "$PYTHON lives under a home directory, which the unit hides (ProtectHome=yes)" ;;
    esac
    "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' || die "python 3.11 or newer needed"
    venv=$DESTDIR$PREFIX/venv
    say "virtual environment $venv ($("$PYTHON" --version))"
    "$PYTHON" -m venv "$venv" || die "$PYTHON -m venv failed (apt-get install python3-venv)"
    "$venv/bin/pip" install -q --upgrade pip
    spec=$SOURCE
    [ "$METRICS" = 1 ] && spec="$SOURCE[metrics]"
    # Not editable: the service must not depend on a checkout; the DBC and the
    # models land in $venv/share/can-gateway, where can_gateway.paths finds them.
    "$venv/bin/pip" install -q "$spec"
    if [ "$NATIVE" = 1 ]; then
        [ -d "$SOURCE" ] || die "--native builds from a checkout, not from $SOURCE"
        command -v gcc >/dev/null || die "--native needs a C compiler (apt-get install gcc python3-dev)"
        # mypyc comes with mypy; it type-checks against the dependencies installed just
        # above, and is needed to build only, so it leaves again afterwards.
        "$venv/bin/pip" install -q mypy "setuptools>=68" wheel
        CAN_GATEWAY_NATIVE=1 "$venv/bin/pip" install -q --no-build-isolation --no-deps --force-reinstall "$SOURCE" \
            || die "the native build failed (is python3-dev installed?); without --native it installs pure Python"
        "$venv/bin/pip" uninstall -q -y mypy
        "$venv/bin/can-gateway" --version | grep -q '(native)' \
            || die "the native build installed no compiled modules"
        say "native: per-tick modules compiled with mypyc"
    fi
    # The unit sets PYTHONDONTWRITEBYTECODE (the venv is read-only to the
    # service), so compile once here, or every start pays for it.
    "$venv/bin/python" -m compileall -q "$venv/lib" >/dev/null || true
    "$venv/bin/can-gateway" --version
    # The unit's Documentation= points here.
    if [ -f "$SOURCE/README.md" ]; then install -m 0644 "$SOURCE/README.md" "$DESTDIR$PREFIX/README.md"; fi
fi

say "systemd unit, config, network files under ${DESTDIR:-/}"
install -d -m 0755 "$DESTDIR/etc/systemd/system" "$DESTDIR/etc/can-gateway" "$DESTDIR/etc/systemd/network"
install -m 0644 "$HERE/can-gateway.service" "$DESTDIR/etc/systemd/system/can-gateway.service"
if [ "$METRICS" = 1 ]; then
    install -d -m 0755 "$DESTDIR/etc/systemd/system/can-gateway.service.d"
    install -m 0644 "$HERE/can-gateway.service.d/metrics.conf" "$DESTDIR/etc/systemd/system/can-gateway.service.d/metrics.conf"
fi
# The service runs as a dynamic user: the config must be world-readable
# (it holds no secrets) and owned by root, so the service cannot change it.
if [ -e "$DESTDIR/etc/can-gateway/config.toml" ]; then
    install -m 0644 "$HERE/config.toml" "$DESTDIR/etc/can-gateway/config.toml.new"
    say "kept the existing /etc/can-gateway/config.toml; the shipped one is config.toml.new"
else
    install -m 0644 "$HERE/config.toml" "$DESTDIR/etc/can-gateway/config.toml"
fi
install -m 0644 "$HERE/80-can0.network" "$DESTDIR/etc/systemd/network/80-can0.network"
install -m 0644 "$HERE/80-can0.link" "$DESTDIR/etc/systemd/network/80-can0.link"

if [ "$START" = 1 ]; then
    if [ -d /run/systemd/system ]; then
        systemctl daemon-reload
        systemctl enable --now systemd-networkd
        networkctl reload || true
        systemctl enable can-gateway.service
        systemctl restart can-gateway.service
        say "started: systemctl status can-gateway; journalctl -u can-gateway -f"
    else
        say "systemd is not running here: enable later with"
        say "  systemctl enable --now systemd-networkd && systemctl enable --now can-gateway"
    fi
fi
say "done"
