#!/bin/sh
# PID 1 of the user-mode Linux guest booted by `tests/vcan/run.sh --systemd` (do not run on the
# host): prepares a writable root and hands over to systemd.
#
# The host's root is the guest's root, read-only (hostfs). This script loads the CAN and overlay
# modules, mounts an overlay (tmpfs upper over that read-only root), copies
# "$ITIRE_UML_RESULTS/overlay" (staged by tests/vcan/systemd/stage.sh: units, drop-ins, networkd
# files, /etc/itire, /opt/itire/venv) over it, mounts the host paths listed in
# "$ITIRE_UML_RESULTS/mounts" read-only and the results directory writable, pivots into the
# overlay and execs systemd with systemd.unit=itire-chain.target. The check service there writes
# "$ITIRE_UML_RESULTS/status" and powers off. A failure before the exec leaves no status file and
# "$ITIRE_UML_RESULTS/init-error", which run.sh reports as a failed boot.
export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
BB=/bin/busybox
R=${ITIRE_UML_RESULTS:?ITIRE_UML_RESULTS not set on the kernel command line}
M=${ITIRE_UML_MODULES:?ITIRE_UML_MODULES not set on the kernel command line}
N=/run/itire-overlay/root

say() { echo "uml-systemd-init: $*"; }
fail() {
    say "ERROR: $*"
    # the results dir may be writable already (in the new root) or not yet
    echo "$*" >"$N$R/init-error" 2>/dev/null || echo "$*" >"$R/init-error" 2>/dev/null
    sync
    $BB poweroff -f
    while :; do $BB sleep 1; done
}

$BB mount -t proc proc /proc || fail "mount /proc"
$BB mount -t tmpfs -o mode=0755 tmpfs /run || fail "mount tmpfs /run"
# No vcan0 here: systemd-networkd creates can0 and vcan0 from the .netdev files.
for ko in net/can/can.ko net/can/can-raw.ko net/can/can-bcm.ko drivers/net/can/dev/can-dev.ko \
    drivers/net/can/vcan.ko fs/overlayfs/overlay.ko; do
    $BB insmod "$M/kernel/$ko" || fail "insmod $ko"
done

$BB mkdir -p /run/itire-overlay/upper /run/itire-overlay/work $N || fail "mkdir /run/itire-overlay"
mount -t overlay overlay -o lowerdir=/,upperdir=/run/itire-overlay/upper,workdir=/run/itire-overlay/work $N ||
    fail "mount overlay (lowerdir=/ on hostfs, upper on tmpfs)"
# A fresh /tmp: the host's /tmp as overlay lower would make systemd-tmpfiles' boot-time cleanup of
# /tmp ("D /tmp") whiteout every file in it, ~20 s over hostfs. The results dir comes back below.
mount -t tmpfs -o mode=1777 tmpfs $N/tmp || fail "mount tmpfs /tmp"
$BB mkdir -p "$N$R" || fail "mkdir $R"
mount -t hostfs -o "$R" none "$N$R" || fail "mount hostfs $R (writable results directory)"
echo booted >"$N$R/booted" || fail "results directory $R is not writable"
cp -a "$N$R/overlay/." "$N/" || fail "copy $R/overlay into the overlay root"
while read -r src dst; do
    [ -n "$src" ] || continue
    mkdir -p "$N$dst" || fail "mkdir $dst"
    mount -r -t hostfs -o "$src" none "$N$dst" || fail "mount hostfs $src on $dst"
done <"$N$R/mounts"
# systemd mounts /proc, /sys, /dev, /run (tmpfs) and cgroup2 itself.
$BB umount /proc || fail "umount /proc"
$BB mkdir -p $N/oldroot || fail "mkdir oldroot"
cd $N || fail "cd $N"
pivot_root . oldroot || fail "pivot_root into the overlay"
# Detach the old root (the overlay keeps its tmpfs upper referenced).
$BB umount -l /oldroot || fail "umount -l /oldroot"
say "overlay root ready, exec systemd"
# shellcheck disable=SC2093 # exec returns only when it fails
exec /usr/sbin/chroot . /lib/systemd/systemd systemd.unit=itire-chain.target systemd.firstboot=off
fail "exec /lib/systemd/systemd"
