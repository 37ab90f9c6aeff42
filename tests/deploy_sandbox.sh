#!/bin/sh
# Runs COMMAND roughly as deploy/can-gateway.service confines the gateway, for
# the tests (systemd cannot run here, so its sandbox is rebuilt by hand):
#   DynamicUser + empty CapabilityBoundingSet + NoNewPrivileges:
#       uid/gid 65534, no groups, every capability set empty, no_new_privs
#   ProtectSystem=strict: every mount remounted read-only, except /proc /sys /dev
#   PrivateTmp: fresh tmpfs on /tmp and /var/tmp
#   ProtectHome: empty tmpfs on /home and /root
# DATA_DIR (model, config) is bound read-only at /mnt, since /tmp is replaced.
# KEEP (colon-separated directories under /root or /home) stays visible, read
# only: on a build machine the interpreter may live in /root/.pyenv, which an
# edge box's /usr/bin/python3 does not.
# MemoryDenyWriteExecute is applied by the caller (prctl PR_SET_MDWE); the
# seccomp and address-family filters are not reproduced.
# Needs root and unshare(CLONE_NEWNS). Usage: [KEEP=dirs] deploy_sandbox.sh DATA_DIR COMMAND...
set -eu
data=$1
shift
KEEP=${KEEP:-} exec unshare --mount --propagation private sh -eu -c '
    data=$1
    shift
    mount --bind "$data" /mnt
    mount -t tmpfs -o mode=1777,nosuid,nodev tmpfs /tmp
    mount -t tmpfs -o mode=1777,nosuid,nodev tmpfs /var/tmp
    i=0
    for dir in $(echo "$KEEP" | tr ":" " "); do
        mkdir -p "/tmp/.keep$i" && mount --bind "$dir" "/tmp/.keep$i"
        i=$((i + 1))
    done
    mount -t tmpfs -o mode=0755,nosuid,nodev tmpfs /home
    mount -t tmpfs -o mode=0755,nosuid,nodev tmpfs /root
    i=0
    for dir in $(echo "$KEEP" | tr ":" " "); do
        mkdir -p "$dir" && mount --move "/tmp/.keep$i" "$dir" && rmdir "/tmp/.keep$i"
        i=$((i + 1))
    done
    for mp in $(awk "{print \$2}" /proc/self/mounts | sort -u); do
        case "$mp" in /proc|/proc/*|/sys|/sys/*|/dev|/dev/*|/tmp|/var/tmp) continue ;; esac
        mount -o remount,bind,ro "$mp" 2>/dev/null || true
    done
    exec setpriv --reuid=65534 --regid=65534 --clear-groups --no-new-privs \
        --inh-caps=-all --ambient-caps=-all --bounding-set=-all -- "$@"
' sh "$data" "$@"
