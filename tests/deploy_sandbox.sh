#!/bin/sh
# Runs COMMAND roughly as deploy/can-gateway.service confines the gateway, for
# the tests (systemd cannot run here, so its sandbox is rebuilt by hand):
#   DynamicUser + empty CapabilityBoundingSet + NoNewPrivileges:
#       uid/gid 65534, no groups, every capability set empty, no_new_privs
#   ProtectSystem=strict: every mount remounted read-only, except /proc /sys /dev
#   PrivateTmp: fresh tmpfs on /tmp and /var/tmp
#   ProtectHome: empty tmpfs on /home and /root
# DATA_DIR (model, config) is bound read-only at /mnt, since /tmp is replaced.
# KEEP (colon-separated directories under /tmp, /var/tmp, /home or /root) stays
# visible, read-only, at its path: on a build machine the interpreter may live
# in /root/.pyenv and a CI checkout with its venv under /tmp, which an edge
# box's /usr/bin/python3 and /opt/can-gateway are not.
# MemoryDenyWriteExecute and the seccomp filters are applied by the caller.
# Needs root, unshare(CLONE_NEWNS) and an empty /srv (or /media) for staging.
# Usage: [KEEP=dirs] deploy_sandbox.sh DATA_DIR COMMAND...
set -eu
data=$1
shift
KEEP=${KEEP:-} exec unshare --mount --propagation private sh -eu -c '
    data=$1
    shift
    stage=/srv
    [ -d "$stage" ] || stage=/media
    mount --bind "$data" /mnt
    # Stash what must stay visible before tmpfs covers it.
    mount -t tmpfs -o mode=0700 tmpfs "$stage"
    i=0
    for dir in $(echo "$KEEP" | tr ":" " "); do
        mkdir "$stage/$i" && mount --bind "$dir" "$stage/$i"
        i=$((i + 1))
    done
    mount -t tmpfs -o mode=1777,nosuid,nodev tmpfs /tmp
    mount -t tmpfs -o mode=1777,nosuid,nodev tmpfs /var/tmp
    mount -t tmpfs -o mode=0755,nosuid,nodev tmpfs /home
    mount -t tmpfs -o mode=0755,nosuid,nodev tmpfs /root
    i=0
    for dir in $(echo "$KEEP" | tr ":" " "); do
        mkdir -p "$dir" && mount --move "$stage/$i" "$dir"
        i=$((i + 1))
    done
    umount "$stage"
    for mp in $(awk "{print \$2}" /proc/self/mounts | sort -u); do
        case "$mp" in /proc|/proc/*|/sys|/sys/*|/dev|/dev/*|/tmp|/var/tmp) continue ;; esac
        mount -o remount,bind,ro "$mp" 2>/dev/null || true
    done
    exec setpriv --reuid=65534 --regid=65534 --clear-groups --no-new-privs \
        --inh-caps=-all --ambient-caps=-all --bounding-set=-all -- "$@"
' sh "$data" "$@"
