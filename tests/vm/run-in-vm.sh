#!/usr/bin/env bash
# Run a command in a throwaway QEMU guest that has a real SocketCAN vcan0.
#
#   tests/vm/run-in-vm.sh [--timeout SECS] [--] CMD [ARGS...]
#   e.g. tests/vm/run-in-vm.sh python3 -m pytest -q tests/test_socketcan.py
#
# The guest boots Debian's kernel (/boot/vmlinuz-*, package linux-image-amd64) under
# emulation, mounts this machine's / read-only over 9p with a tmpfs overlay on top (all
# writes stay in the guest), creates vcan0, and runs CMD chrooted into that root, in the
# current directory, with HIL_IN_VM=1. The guest has no network device. The exit code is
# CMD's; 124 when the time limit ran out; 125 when the VM itself failed.
# Installs qemu-system-x86, linux-image-amd64, busybox-static (apt) when missing. The
# initramfs is cached under $HIL_VM_CACHE (default /var/tmp/hil-vm), keyed on the kernel.
#
# Environment: HIL_VM_TIMEOUT (s, default 900), HIL_VM_MEM (MiB, 2048), HIL_VM_SMP (2),
# HIL_VM_CACHE, HIL_VM_KERNEL (a /boot/vmlinuz-VERSION), HIL_VM_ENV (extra variable
# names to pass into the guest), HIL_VM_ACCEL (default tcg; kvm where it works),
# HIL_VM_CAN_CARDS (N emulated SJA1000 CAN controllers, QEMU's kvaser_pci, on one emulated
# CAN bus: can0..canN-1 in the guest under the kernel's sja1000 driver, brought up at
# HIL_VM_CAN_BITRATE bit/s, default 500000; default 0 cards).
set -euo pipefail

prog=run-in-vm.sh
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
EXIT_TIMEOUT=124
EXIT_VM=125

die() {
    echo "$prog: error: $*" >&2
    exit "$EXIT_VM"
}
note() { echo "$prog: $*" >&2; }
usage() {
    sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p}' "${BASH_SOURCE[0]}" >&2
    exit "${1:-2}"
}

timeout=${HIL_VM_TIMEOUT:-900}
while [ $# -gt 0 ]; do
    case "$1" in
    -h | --help) usage 0 ;;
    --timeout)
        [ $# -ge 2 ] || die "--timeout needs a number of seconds"
        timeout=$2
        shift 2
        ;;
    --timeout=*)
        timeout=${1#--timeout=}
        shift
        ;;
    --)
        shift
        break
        ;;
    -*) die "unknown option '$1' (put -- before a command that starts with '-')" ;;
    *) break ;;
    esac
done
[ $# -gt 0 ] || usage 2
[[ "$timeout" =~ ^[1-9][0-9]*$ ]] || die "time limit '$timeout' is not a whole number of seconds > 0"
mem=${HIL_VM_MEM:-2048}
can_cards=${HIL_VM_CAN_CARDS:-0}
can_bitrate=${HIL_VM_CAN_BITRATE:-500000}
[[ "$can_cards" =~ ^[0-9]$ ]] || die "HIL_VM_CAN_CARDS='$can_cards' is not a number of cards 0..9"
[[ "$can_bitrate" =~ ^[1-9][0-9]*$ ]] || die "HIL_VM_CAN_BITRATE='$can_bitrate' is not a bit rate > 0"
smp=${HIL_VM_SMP:-2}
cache=${HIL_VM_CACHE:-/var/tmp/hil-vm}
[[ "$cache" =~ ^/[A-Za-z0-9._/-]+$ ]] || die "HIL_VM_CACHE='$cache' must be an absolute path without spaces"
[ -f "$here/init.sh" ] || die "missing $here/init.sh (the guest's init)"
t_start=$EPOCHREALTIME

# ------------------------------------------------------------------ packages

pkg_installed() { [ "$(dpkg-query -W -f='${db:Status-Status}' "$1" 2>/dev/null)" = installed ]; }

# Kernel versions (newest first) that have both /boot/vmlinuz-V and vcan in /lib/modules/V.
usable_kernels() {
    local k v
    compgen -G "/boot/vmlinuz-*" >/dev/null || return 0
    for k in $(printf '%s\n' /boot/vmlinuz-* | sort -rV); do
        v=${k#/boot/vmlinuz-}
        compgen -G "/lib/modules/$v/kernel/drivers/net/can/vcan.ko*" >/dev/null && echo "$v"
    done
    return 0
}

missing=()
command -v qemu-system-x86_64 >/dev/null || missing+=(qemu-system-x86)
if [ -z "${HIL_VM_KERNEL:-}" ] && [ -z "$(usable_kernels)" ]; then missing+=(linux-image-amd64); fi
[ -n "${HIL_VM_BUSYBOX:-}" ] || pkg_installed busybox-static || missing+=(busybox-static)
command -v modprobe >/dev/null || missing+=(kmod)
command -v ip >/dev/null || missing+=(iproute2)
if [ ${#missing[@]} -gt 0 ]; then
    [ "$(id -u)" = 0 ] || die "missing ${missing[*]}; install them as root: apt-get install ${missing[*]}"
    command -v apt-get >/dev/null || die "missing ${missing[*]} and no apt-get to install them"
    note "installing ${missing[*]} (apt-get, once) ..."
    mkdir -p "$cache"
    aptlog=$cache/apt.log
    export DEBIAN_FRONTEND=noninteractive
    if ! { apt-get update -q && apt-get install -y -q --no-install-recommends "${missing[@]}"; } >"$aptlog" 2>&1; then
        tail -n 20 "$aptlog" >&2
        die "apt-get install ${missing[*]} failed (log: $aptlog)"
    fi
fi

# ------------------------------------------------------------------ kernel

if [ -n "${HIL_VM_KERNEL:-}" ]; then
    vmlinuz=$HIL_VM_KERNEL
    [ -f "$vmlinuz" ] || die "HIL_VM_KERNEL=$vmlinuz does not exist"
    kver=${vmlinuz##*/vmlinuz-}
    [ "$kver" != "$vmlinuz" ] || die "HIL_VM_KERNEL must be named vmlinuz-VERSION (to find /lib/modules/VERSION)"
else
    kernels=$(usable_kernels)
    kver=${kernels%%$'\n'*}
    if [ -z "$kver" ]; then
        if compgen -G "/boot/vmlinuz-*" >/dev/null; then
            die "no /boot/vmlinuz-VERSION has the vcan module in /lib/modules/VERSION (apt-get install linux-image-amd64)"
        fi
        die "no kernel in /boot (/boot/vmlinuz-* missing): apt-get install linux-image-amd64"
    fi
    vmlinuz=/boot/vmlinuz-$kver
fi
[ -r "$vmlinuz" ] || die "cannot read $vmlinuz"
[ -d "/lib/modules/$kver" ] || die "no modules for kernel $kver (/lib/modules/$kver missing)"

# ------------------------------------------------------------------ initramfs (cached)

busybox=${HIL_VM_BUSYBOX:-/bin/busybox}
[ -x "$busybox" ] || die "no static busybox at $busybox (apt-get install busybox-static)"
if ldd "$busybox" >/dev/null 2>&1; then die "$busybox is dynamically linked; need busybox-static"; fi

# Loaded (with their dependencies, unless built in) by the guest's init before anything else.
REQUIRED_MODULES="virtio_pci 9pnet_virtio 9p can can_raw vcan"
OPTIONAL_MODULES="overlay virtio_rng can_bcm"
# The real CAN controllers' driver (HIL_VM_CAN_CARDS): SJA1000 on a Kvaser PCI card.
CAN_CARD_MODULES="can_dev sja1000 kvaser_pci"
BUILD_FORMAT=1
key=$(
    {
        echo "$BUILD_FORMAT $REQUIRED_MODULES $OPTIONAL_MODULES $CAN_CARD_MODULES"
        cat "$here/init.sh" "$busybox"
    } | sha256sum | cut -c1-12
)
initrd=$cache/$kver/initramfs-$key.cpio

build_initramfs() {
    local root m line path name kind dst
    root=$(mktemp -d "$cache/$kver/build.XXXXXX")
    mkdir -p "$root"/{bin,dev,proc,sys,lib/modules}
    cp "$busybox" "$root/bin/busybox"
    for applet in $("$busybox" --list); do
        [ "$applet" = busybox ] || ln -sf busybox "$root/bin/$applet"
    done
    cp "$here/init.sh" "$root/init"
    chmod 755 "$root/init"
    : >"$root/modules.load"
    for m in $REQUIRED_MODULES $OPTIONAL_MODULES $CAN_CARD_MODULES; do
        kind=optional
        case " $REQUIRED_MODULES " in *" $m "*) kind=required ;; esac
        if ! deps=$(modprobe -S "$kver" --show-depends "$m" 2>&1); then
            [ "$kind" = optional ] || die "kernel $kver has no module $m: $deps"
            note "kernel $kver has no module $m (optional, skipped)"
            continue
        fi
        while read -r line; do
            case "$line" in
            insmod\ *)
                path=${line#insmod }
                path=${path%% *}
                name=$(basename "$path")
                name=${name%%.ko*}.ko
                dst=$root/lib/modules/$name
                [ -e "$dst" ] && continue
                case "$path" in
                *.ko) cp "$path" "$dst" ;;
                *.ko.xz) xz -dc "$path" >"$dst" ;;
                *.ko.zst) zstd -qdc "$path" >"$dst" ;;
                *.ko.gz) gzip -dc "$path" >"$dst" ;;
                *) die "unexpected module file $path" ;;
                esac
                echo "$name" >>"$root/modules.load"
                ;;
            builtin\ *) ;;
            *) [ -z "$line" ] || die "unexpected modprobe output for $m: $line" ;;
            esac
        done <<<"$deps"
    done
    (cd "$root" && find . -mindepth 1 | LC_ALL=C sort | "$busybox" cpio -o -H newc 2>/dev/null) >"$initrd.tmp.$$" ||
        die "cannot write the initramfs (busybox cpio)"
    mv -f "$initrd.tmp.$$" "$initrd"
    rm -rf "$root"
    # initramfs images of older recipes for this kernel
    find "$cache/$kver" -maxdepth 1 -name 'initramfs-*.cpio' ! -name "${initrd##*/}" -delete
}

mkdir -p "$cache/$kver" "$cache/runs"
if [ ! -s "$initrd" ]; then
    note "building the guest initramfs for kernel $kver ..."
    build_initramfs
fi

# ------------------------------------------------------------------ job

# A pyenv shim finds its interpreter through a dozen bash subprocesses, ~5 s under
# emulation: resolve it here, in the same directory and environment, as it would.
cmd0=$(command -v -- "$1" 2>/dev/null || true)
if [[ "$cmd0" == */shims/* ]] && command -v pyenv >/dev/null &&
    [ "${cmd0%/*}" = "$(pyenv root 2>/dev/null)/shims" ] && real=$(pyenv which "$1" 2>/dev/null); then
    set -- "$real" "${@:2}"
fi

jobdir=$(mktemp -d "$cache/runs/job.XXXXXX")
chmod 755 "$jobdir"
log=$jobdir/console.log
# shellcheck disable=SC2317 # called by the EXIT trap
cleanup() {
    [ ! -f "$log" ] || cp -f "$log" "$cache/last-console.log" 2>/dev/null || true
    rm -rf "$jobdir"
}
trap cleanup EXIT
trap 'note "interrupted"; exit 130' INT TERM

{
    echo "# generated by $prog; runs chrooted in the guest"
    # Pass a fixed set of variables (and those named in HIL_VM_ENV), never the whole environment.
    for var in $(compgen -e); do
        case "$var" in
        PATH | HOME | USER | LOGNAME | LANG | LANGUAGE | LC_* | TERM | TZ | COLUMNS | CI | NO_COLOR | FORCE_COLOR) ;;
        PY_COLORS | PYENV_* | VIRTUAL_ENV | CONDA_PREFIX | PYTHONPATH | PYTHONHASHSEED | PYTHONWARNINGS) ;;
        PYTHONUNBUFFERED | PYTEST_ADDOPTS | HYPOTHESIS_* | OPENBLAS_* | OMP_NUM_THREADS | HIL_*) ;;
        *) case " ${HIL_VM_ENV:-} " in *" $var "*) ;; *) continue ;; esac ;;
        esac
        printf 'export %s=%q\n' "$var" "${!var}"
    done
    if [ -t 1 ]; then
        [ -n "${COLUMNS:-}" ] || printf 'export COLUMNS=%q\n' "$(tput cols 2>/dev/null || echo 80)"
    elif [ -z "${PY_COLORS:-}${FORCE_COLOR:-}" ]; then
        echo "export PY_COLORS=0" # the guest console is a tty; this side is not
    fi
    [ -n "${TERM:-}" ] || echo "export TERM=dumb"
    cat <<'EOF'
export HIL_IN_VM=1 PYTHONDONTWRITEBYTECODE=1
if [ "$(cat /run/hil-vm/rootfs 2>/dev/null)" != overlay ]; then
    export HOME=/tmp/home PYTEST_ADDOPTS="${PYTEST_ADDOPTS:+$PYTEST_ADDOPTS }-p no:cacheprovider"
    mkdir -p "$HOME"
fi
ip link set lo up 2>/dev/null
if ! { modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0; }; then
    echo "hil-vm: error: could not create vcan0 in the guest" >&2
    exit 125
fi
EOF
    # Real controllers need their bit timing set before they go up (vcan has none); restart-ms:
    # the driver restarts a controller that went bus-off by itself.
    for ((i = 0; i < can_cards; i++)); do
        printf 'if ! { ip link set can%d type can bitrate %d restart-ms 100 && ip link set can%d up; }; then\n' "$i" "$can_bitrate" "$i"
        printf '    echo "hil-vm: error: could not bring up can%d (SJA1000, kvaser_pci) in the guest" >&2; exit 125\nfi\n' "$i"
    done
    [ "$can_cards" = 0 ] || printf 'export HIL_VM_CAN_CARDS=%d\n' "$can_cards"
    printf 'cd -- %q || exit 125\n' "$PWD"
    printf 'exec'
    printf ' %q' "$@"
    printf '\n'
} >"$jobdir/job.sh"

# ------------------------------------------------------------------ boot

# TCG by default: a /dev/kvm that opens is no proof that KVM works (nested, it can hang).
accel=${HIL_VM_ACCEL:-tcg}
# shellcheck disable=SC2054 # the commas belong to -virtfs
qemu=(
    qemu-system-x86_64 -accel "$accel" -cpu max -m "$mem" -smp "$smp"
    -nographic -no-reboot -nic none
    -kernel "$vmlinuz" -initrd "$initrd"
    -append "console=ttyS0 panic=-1 quiet loglevel=3 hil.job=$jobdir"
    -virtfs local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap
    -device virtio-rng-pci
)
if [ "$can_cards" -gt 0 ]; then
    qemu+=(-object can-bus,id=hilcan0)
    for ((i = 0; i < can_cards; i++)); do qemu+=(-device kvaser_pci,canbus=hilcan0); done
fi

# Guest console -> our stdout (boot noise only into the log); markers are parsed, not shown.
# Before HIL_VM_READY only "hil-vm:" lines are shown; after HIL_VM_EXIT nothing is.
show_console() {
    local line state=boot
    while IFS= read -r line || [ -n "$line" ]; do
        line=${line//$'\r'/}
        printf '%s\n' "$line" >>"$log"
        case "$state:$line" in
        boot:*HIL_VM_READY*)
            echo "$EPOCHREALTIME" >"$jobdir/ready"
            state=run
            ;;
        boot:hil-vm:*) printf '%s\n' "$line" ;;
        *:*HIL_VM_EXIT=*)
            # the command's last output may lack a newline: show what precedes the marker
            [ -z "${line%%HIL_VM_EXIT=*}" ] || printf '%s\n' "${line%%HIL_VM_EXIT=*}"
            state=end
            ;;
        run:*) printf '%s\n' "$line" ;;
        esac
    done
}

note "booting kernel $kver ($accel, ${mem} MiB, $smp CPUs, time limit ${timeout} s): $*"
t_boot=$EPOCHREALTIME
set +e
timeout --foreground -k 10 "$timeout" "${qemu[@]}" </dev/null 2>&1 | show_console
rc=${PIPESTATUS[0]}
set -e
t_end=$EPOCHREALTIME

code=$(grep -aoE 'HIL_VM_EXIT=[0-9]+$' "$log" 2>/dev/null | tail -n 1 | cut -d= -f2 || true)
elapsed() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }
if [ -f "$jobdir/ready" ]; then
    t_ready=$(cat "$jobdir/ready")
    note "guest booted in $(elapsed "$t_boot" "$t_ready") s, command ran $(elapsed "$t_ready" "$t_end") s, total $(elapsed "$t_start" "$t_end") s"
fi
if [ "$rc" = 124 ] || [ "$rc" = 137 ]; then
    note "error: time limit of ${timeout} s ran out; qemu killed (set HIL_VM_TIMEOUT or --timeout)"
    exit "$EXIT_TIMEOUT"
fi
if [ -z "$code" ]; then
    [ -f "$jobdir/ready" ] || tail -n 40 "$log" >&2
    note "error: the guest ended without reporting an exit code (qemu exit $rc); console log: $cache/last-console.log"
    exit "$EXIT_VM"
fi
[ "$rc" = 0 ] || note "warning: qemu exited with $rc"
exit "$code"
