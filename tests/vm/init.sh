#!/bin/sh
# /init of the busybox initramfs built by tests/vm/run-in-vm.sh (runs as PID 1 in the guest).
#
# Loads the modules listed in /modules.load, mounts the host root (9p tag "hostroot",
# read-only) under a tmpfs overlay so that everything is writable in the guest, mounts
# /proc, /sys, /dev inside it (and a tmpfs /tmp without overlay), then runs the host-generated job script given on the
# kernel command line (hil.job=DIR: DIR/job.sh, read through the share) chrooted into the
# host root. Prints HIL_VM_EXIT=<code> on the console and powers off.
export PATH=/bin
say() { echo "hil-vm: $*"; }
finish() {
    echo "HIL_VM_EXIT=$1"
    sync
    poweroff -f
    reboot -f # -no-reboot turns this into a qemu exit too
    sleep 5
    exit "$1" # PID 1 exiting panics; panic=-1 and -no-reboot end qemu
}

mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
echo 3 >/proc/sys/kernel/printk

while read -r mod; do
    [ -n "$mod" ] || continue
    # "File exists": already loaded or built in; anything else shows up as a mount/vcan error below
    insmod "/lib/modules/$mod" 2>/dev/null || true
done </modules.load

job=
read -r cmdline </proc/cmdline
for arg in $cmdline; do
    case "$arg" in hil.job=*) job=${arg#hil.job=} ;; esac
done
[ -n "$job" ] || { say "error: no hil.job=DIR on the kernel command line"; finish 125; }

mkdir -p /lower /rw /newroot
if ! mount -t 9p -o trans=virtio,version=9p2000.L,msize=524288,cache=loose,ro hostroot /lower; then
    say "error: cannot mount the host root over 9p (tag hostroot)"
    finish 125
fi
mount -t tmpfs -o mode=0755 tmpfs /rw
mkdir -p /rw/upper /rw/work
if mount -t overlay overlay -o lowerdir=/lower,upperdir=/rw/upper,workdir=/rw/work /newroot 2>/dev/null; then
    echo overlay >/rw/mode
else
    # No overlayfs: the host root read-only, writable tmpfs only where mounted below.
    say "warning: overlayfs unavailable, host root is read-only in the guest (tmpfs on /tmp, /run)"
    mount --bind /lower /newroot
    echo readonly >/rw/mode
fi
mount -t proc proc /newroot/proc
mount -t sysfs sysfs /newroot/sys
mount -t devtmpfs devtmpfs /newroot/dev
mkdir -p /newroot/dev/pts /newroot/dev/shm 2>/dev/null
mount -t devpts devpts /newroot/dev/pts 2>/dev/null
mount -t tmpfs tmpfs /newroot/dev/shm 2>/dev/null
# With the overlay, the host's /tmp stays visible (a checkout may live there) and writes
# land in the tmpfs upper layer; without it, /tmp needs a writable tmpfs of its own.
if [ "$(cat /rw/mode)" = readonly ]; then
    mount -t tmpfs -o mode=1777 tmpfs /newroot/tmp
fi
mount -t tmpfs -o mode=0755 tmpfs /newroot/run 2>/dev/null
mkdir -p /newroot/run/hil-vm
cp /rw/mode /newroot/run/hil-vm/rootfs

if [ ! -r "/newroot$job/job.sh" ]; then
    say "error: job script $job/job.sh not found in the shared host root"
    finish 125
fi
read -r up _ </proc/uptime
echo "HIL_VM_READY uptime=$up"
chroot /newroot /bin/bash "$job/job.sh"
finish $?
