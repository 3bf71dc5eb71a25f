#!/bin/sh
# The project's test command. First the SocketCAN tests on a real vcan0: on this host when it
# has one (run outside the private namespace below, which holds only loopback), else in a
# small QEMU guest, which also has two emulated SJA1000 CAN controllers for
# tests/test_real_can.py (which runs there on a host with vcan0 too; HIL_SKIP_VM=1 leaves the
# guest out). Then the whole suite in private
# loopback-only network namespaces (the udp bus tests need them), without the SocketCAN module,
# which ran above: a parallel part and a one-at-a-time part (see the end). HIL_REQUIRE_VM=1 (set
# by .ci/run) makes every path on which the SocketCAN tests did not run an error, whatever
# else is set.
#
# HIL_NET_SYSFS (default /sys/class/net) is where vcan0 is looked for: tests/test_run_all.py
# points it at a directory of its own to take the vcan0 path on a host that has none.
set -eu
cd "$(dirname "$0")/.."
# Byte-compile the checkout once: with PYTHONDONTWRITEBYTECODE set (as on CI machines) every
# hil process would compile its modules again (0.1-0.2 s per start here, seconds in the
# emulated guest, which sees this tree read-only and could not write them anyway).
python3 -m compileall -q -j 0 hil firmware_model tests >/dev/null
socketcan=tests/test_socketcan.py
# the outside controller in C (tests/peers/ecu) against hil plant over a raw SocketCAN socket
ecu_vcan=tests/test_outside_controller_vcan.py
real_can=tests/test_real_can.py  # two emulated SJA1000 controllers: only the guest has them
required=${HIL_REQUIRE_VM:-0}
# The SocketCAN test files given, in the QEMU guest; 125 from the guest (none could be provided
# here: packages, kernel, qemu) is a warning unless HIL_REQUIRE_VM=1.
in_guest() {
  code=0
  # The outside ECU of $ecu_vcan, built here (gcc in the emulated guest takes ~15 s); the
  # guest sees this machine's files read-only, and the test takes it when newer than its sources.
  if command -v gcc >/dev/null 2>&1; then
    ecu_dir=$(mktemp -d)
    python3 -c 'import sys; from tests.test_outside_controller import compile_ecu; compile_ecu(sys.argv[1])' \
      "$ecu_dir/ecu" && export HIL_ECU_BIN="$ecu_dir/ecu"
    # and the SIL firmware, which $socketcan runs on vcan0 (hil-fw-sil --socketcan)
    python3 -c 'from hil.firmware.program import ensure_program; ensure_program()' >/dev/null
  fi
  HIL_VM_CAN_CARDS=2 tests/vm/run-in-vm.sh --timeout 1500 \
    python3 -m pytest -q -p no:cacheprovider --durations=15 "$@" || code=$?
  if [ "$code" = 125 ] && [ "$required" != 1 ]; then
    echo "== WARNING: $* NOT run: the VM could not be provided (see above);" \
         "HIL_REQUIRE_VM=1 makes this an error"
  elif [ "$code" != 0 ]; then
    exit "$code"
  fi
}
if [ -e "${HIL_NET_SYSFS:-/sys/class/net}/vcan0" ]; then
  if [ "${HIL_SKIP_VM:-0}" = 1 ] && [ "$required" = 1 ]; then
    echo "== error: HIL_SKIP_VM=1 with HIL_REQUIRE_VM=1: $real_can would not run" \
         "(its two SJA1000 controllers exist only in the QEMU guest)" >&2
    exit 1
  fi
  echo "== vcan0 exists here: the SocketCAN tests run on this host"
  # HIL_REQUIRE_SOCKETCAN=1: a test that finds no usable vcan0 fails instead of skipping.
  HIL_REQUIRE_SOCKETCAN=1 python3 -m pytest -q -p no:cacheprovider "$socketcan" "$ecu_vcan"
  if [ "${HIL_SKIP_VM:-0}" = 1 ]; then
    echo "== HIL_SKIP_VM=1: $real_can not run (its two SJA1000 controllers exist only in the QEMU guest)"
  else
    echo "== $real_can in a QEMU guest: its two SJA1000 controllers exist only there"
    in_guest "$real_can"
  fi
elif [ "${HIL_SKIP_VM:-0}" = 1 ]; then
  if [ "$required" = 1 ]; then
    echo "== error: HIL_SKIP_VM=1 with HIL_REQUIRE_VM=1: the SocketCAN tests would not run" \
         "(no vcan0 here, and the guest is left out)" >&2
    exit 1
  fi
  echo "== HIL_SKIP_VM=1: SocketCAN tests skipped (no vcan0 here)"
else
  echo "== SocketCAN tests in a QEMU guest with a real vcan0 and two SJA1000 CAN controllers"
  in_guest "$socketcan" "$ecu_vcan" "$real_can"
fi
# The rest in two parts. First every test not marked `timing` (pyproject.toml) on two
# pytest-xdist workers, a file at a time each (module fixtures are built once), each worker in a
# private loopback-only network namespace of its own (tests/netns-python), so that their udp
# buses and MAVLink ports never meet. Then the `timing` tests, whose outcome depends on the wall
# clock, one at a time in a private namespace with nothing beside them. Both parts always run;
# the command fails if either does. Exit 5 of a part is "no test selected" (the paths given
# hold tests of the other part only).
echo "== the suite but its timing tests: two workers, each in a private network namespace"
code=0
python3 -m pytest -q --durations=25 --dist loadfile --tx "2*popen//python=tests/netns-python" \
  -m "not timing" --ignore="$socketcan" --ignore="$ecu_vcan" --ignore="$real_can" "$@" || code=$?
[ "$code" = 5 ] && code=0
echo "== the timing tests, one at a time, in a private network namespace"
timing=0
tests/netns.sh python3 -m pytest -q --durations=15 -m timing \
  --ignore="$socketcan" --ignore="$ecu_vcan" --ignore="$real_can" "$@" || timing=$?
[ "$timing" = 5 ] && timing=0
[ "$code" = 0 ] && [ "$timing" = 0 ]
