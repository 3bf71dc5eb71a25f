#!/bin/sh
# The project's test command. First the SocketCAN tests on a real vcan0 (in a small QEMU
# guest where this kernel has no SocketCAN; HIL_SKIP_VM=1 leaves them out), then the whole
# suite in a private loopback-only network namespace (the udp bus tests need it).
set -eu
cd "$(dirname "$0")/.."
if [ -e /sys/class/net/vcan0 ]; then
  echo "== vcan0 exists here: the SocketCAN tests run with the suite"
elif [ "${HIL_SKIP_VM:-0}" = 1 ]; then
  echo "== HIL_SKIP_VM=1: SocketCAN tests skipped (no vcan0 here)"
else
  echo "== SocketCAN tests in a QEMU guest with a real vcan0"
  code=0
  tests/vm/run-in-vm.sh --timeout 1200 python3 -m pytest -q -p no:cacheprovider tests/test_socketcan.py || code=$?
  if [ "$code" = 125 ] && [ "${HIL_REQUIRE_VM:-0}" != 1 ]; then
    # 125: no guest could be provided here (packages, kernel, qemu); the tests did not run.
    echo "== WARNING: SocketCAN tests NOT run: the VM could not be provided (see above);" \
         "HIL_REQUIRE_VM=1 makes this an error"
  elif [ "$code" != 0 ]; then
    exit "$code"
  fi
fi
echo "== full suite in a private network namespace"
exec tests/netns.sh python3 -m pytest -q "$@"
