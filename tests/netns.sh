#!/bin/sh
# Run a command inside a private network namespace that has only loopback (sysfs is
# remounted in a private mount namespace so /sys/class/net shows it), with
# multicast routed to lo, so that udp_multicast bus traffic can never leave it.
# Needs root, or unprivileged user namespaces (then it maps you to root with -r).
set -eu
[ "$#" -gt 0 ] || { echo "usage: tests/netns.sh COMMAND [ARGS...]" >&2; exit 2; }
if [ "$(id -u)" = 0 ]; then flags="--net --mount"; else flags="--net --mount --map-root-user"; fi
# shellcheck disable=SC2086
exec unshare $flags sh -c 'mount -t sysfs sysfs /sys && ip link set lo up && ip link set lo multicast on &&
  ip route add 239.0.0.0/8 dev lo && exec "$@"' netns "$@"
