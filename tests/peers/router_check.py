#!/usr/bin/env python3
"""MAVProxy as a headless router between fake_plant.py and fake_controller.py: one JSON line.

Starts, in a fresh temporary directory as cwd (so whatever MAVProxy writes is listed and then
removed) and with HOME pointed there too (MAVProxy reads ~/.mavinit.scr and ~/.mavproxy/):

  fake_controller.py --bind 127.0.0.1:CTRL
  mavproxy.py --master=udpin:127.0.0.1:MASTER --out=udpout:127.0.0.1:CTRL  ROUTER_ARGS...
  fake_plant.py --to 127.0.0.1:MASTER          (right after MAVProxy, so its start-up shows)

then stops MAVProxy (SIGTERM to its process group, SIGKILL after 3 s) and prints the three
results, MAVProxy's exit and stdout tail and the files it left.  ``--direct`` runs the plant
straight to the controller instead (the baseline latency without a router).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))

# The router command line this directory documents (README.md): no state/logs, no modules
# that talk to the vehicle, no own HEARTBEAT/stream requests, no waiting for a HEARTBEAT.
ROUTER_ARGS = [
    "--daemon", "--non-interactive", "--no-state", "--nowait",
    "--default-modules=", "--heartbeat-rate=0", "--streamrate=-1",
    "--source-system=254", "--source-component=190",
]


def _files(root: str) -> list[str]:
    found = []
    for dirpath, _dirs, files in os.walk(root):
        for f in files:
            found.append(os.path.relpath(os.path.join(dirpath, f), root))
    return sorted(found)


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM, then SIGKILL after 3 s; MAVProxy gets it on its own process group (its threads)."""
    kill = (lambda sig: os.killpg(proc.pid, sig)) if proc.args[0] == "mavproxy.py" else proc.send_signal
    try:
        kill(signal.SIGTERM)
        proc.wait(timeout=3)
    except subprocess.TimeoutExpired:
        kill(signal.SIGKILL)
        proc.wait()
    except ProcessLookupError:
        pass  # it had already exited


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--master-port", type=int, default=14560)
    ap.add_argument("--ctrl-port", type=int, default=14561)
    ap.add_argument("--duration", type=float, default=10.0, help="plant run time in s")
    ap.add_argument("--sign", metavar="KEYHEX", help="plant and controller sign with this key")
    ap.add_argument("--heartbeat", action="store_true", help="plant sends HEARTBEAT 1 Hz too")
    ap.add_argument("--direct", action="store_true", help="no router: plant -> controller (baseline)")
    ap.add_argument("--router-args", default=None,
                    help="replace ROUTER_ARGS (one shell-quoted string); master/out are always given")
    args = ap.parse_args()

    extra = ROUTER_ARGS if args.router_args is None else shlex.split(args.router_args)
    sign = ["--sign", args.sign] if args.sign else []
    py = sys.executable
    out: dict = {"role": "router_check"}
    with tempfile.TemporaryDirectory(prefix="mavproxy-cwd-") as cwd:
        env = dict(os.environ, HOME=cwd)
        ctrl = subprocess.Popen([py, os.path.join(HERE, "fake_controller.py"), "--bind",
                                 f"127.0.0.1:{args.ctrl_port}", "--duration", str(args.duration + 2.5), *sign],
                                stdout=subprocess.PIPE, text=True)
        router = None
        try:
            time.sleep(0.3)
            if not args.direct:
                cmd = ["mavproxy.py", f"--master=udpin:127.0.0.1:{args.master_port}",
                       f"--out=udpout:127.0.0.1:{args.ctrl_port}", *extra]
                out["router_cmd"] = shlex.join(cmd)
                router = subprocess.Popen(cmd, cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                          start_new_session=True)
            to = args.ctrl_port if args.direct else args.master_port
            t_start = time.monotonic()
            plant = subprocess.run([py, os.path.join(HERE, "fake_plant.py"), "--to", f"127.0.0.1:{to}",
                                    "--duration", str(args.duration), *sign,
                                    *(["--heartbeat"] if args.heartbeat else [])],
                                   stdout=subprocess.PIPE, text=True, check=False)
            out["plant_wall_s"] = round(time.monotonic() - t_start, 3)
            if router is not None:
                out["router_alive_at_end"] = router.poll() is None
                _stop(router)
                text, _ = router.communicate()
                out["router_rc"] = router.returncode
                out["router_output_tail"] = text.strip().splitlines()[-8:]
                out["files_left"] = _files(cwd)
            ctrl_out, _ = ctrl.communicate(timeout=args.duration + 10)
        finally:
            for proc in (router, ctrl):
                if proc is not None and proc.poll() is None:
                    _stop(proc)
        out["plant"] = json.loads(plant.stdout.strip().splitlines()[-1]) if plant.stdout.strip() else None
        out["controller"] = json.loads(ctrl_out.strip().splitlines()[-1]) if ctrl_out.strip() else None
    print(json.dumps(out), flush=True)
    p = out["plant"] or {}
    return 0 if p.get("answered") and not p.get("altered") else 1


if __name__ == "__main__":
    sys.exit(main())
