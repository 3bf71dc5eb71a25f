#!/usr/bin/env bash
set -euo pipefail
# MAVLink peers for tests/peers: pymavlink, MAVProxy without its GUI stack, MAVSDK's native binding.
python3 -c 'import pymavlink' 2>/dev/null || python3 -m pip install -q 'pymavlink==2.4.50'
python3 -c 'import serial' 2>/dev/null || python3 -m pip install -q 'pyserial>=3.5'
python3 -c 'import importlib.metadata as m; m.version("mavproxy")' 2>/dev/null || python3 -m pip install -q --no-deps 'mavproxy==1.8.75'
python3 -c 'import sys, mavsdk; sys.exit(int(mavsdk.__version__.split(".")[0]) < 4)' 2>/dev/null || python3 -m pip install -q 'mavsdk>=4.1,<5'
