"""``hil run CONFIG --firmware pil``: the C firmware on QEMU's emulated Cortex-M7 (processor in the loop).

The image (``firmware/port/mps2-an500`` around the same node as SIL) runs on ``qemu-system-arm
-machine mps2-an500``; its UART0 is a TCP socket on loopback (``nodelay=on``: without it every
reply waits for Nagle against delayed ACK), an SLCAN device the plant reaches as
``slcan:socket://127.0.0.1:PORT``. QEMU listens on a socket this process bound and hands over
(``fd=``), so no other program can take the port in between.

With ``-icount shift=ICOUNT_SHIFT`` the board's SysTick counts instructions: the firmware
meters each controller step and its summary line (semihosting, on QEMU's stderr) carries the
minimum, median and maximum, the stack's high-water mark and UART overruns. Instructions, not
cycles: QEMU models no pipeline, cache or FPU latency, so they are a regression figure.

A UART has no end of file: the firmware ends on the SLCAN close ("C") that follows an open.
python-can writes it and closes the socket at once, and QEMU drops what it had not handed to
the UART when it sees the close; so once the plant is done this connects again and says
"\\rC\\r" (the CR ends whatever line was cut), then the firmware prints its summary and exits 0
through semihosting. QEMU is killed if it does not, and dies with this process.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import threading
from pathlib import Path
from typing import Any

from hil.errors import UserError
from hil.firmware.process import FirmwareProcess, die_with_us

QEMU = "qemu-system-arm"
MACHINE = "mps2-an500"
ICOUNT_SHIFT = 7  # 128 ns an instruction: more than twice SysTick's 40 ns, so each count is exact (docs/firmware.md)
START_TIMEOUT = 30.0  # s for the board to say its UART listens
PROG = "hil-fw-pil"
READY = f"{PROG}: slcan device on UART0"
#: QEMU's own words that say nothing about the run (the board's Ethernet has no peer).
QEMU_NOISE = ("has no peer",)

COST = re.compile(
    r"instructions per step: min (?P<min>\d+), median (?P<median>\d+), max (?P<max>\d+) over "
    r"(?P<steps>\d+) steps \(-icount shift (?P<shift>\d+).*?counts a (?P<loop>\d+)-instruction loop as "
    r"(?P<counted>\d+)\)"
)
STACK = re.compile(r"stack used (?P<used>\d+) of (?P<size>\d+) bytes; uart overruns (?P<overruns>\d+)")


def qemu_argv(image: Path, fd: int, scenario: str, lockstep: bool, shift: int | None = ICOUNT_SHIFT) -> list[str]:
    """The QEMU command line: the board, the image, UART0 on the socket ``fd``, the firmware's
    options on the semihosting command line, and the instruction counter."""
    args = [PROG, "--scenario", scenario, *(["--lockstep"] if lockstep else [])]
    args += ["--icount-shift", str(shift)] if shift is not None else []
    argv = [QEMU, "-machine", MACHINE, "-nodefaults", "-display", "none", "-monitor", "none"]
    argv += ["-kernel", str(image)]
    argv += ["-chardev", f"socket,id=uart0,fd={fd},server=on,wait=off,nodelay=on", "-serial", "chardev:uart0"]
    argv += ["-semihosting-config", "enable=on,target=native," + ",".join(f"arg={a}" for a in args)]
    argv += ["-icount", f"shift={shift}"] if shift is not None else []
    return argv


def image_size(image: Path) -> dict[str, int] | None:
    """The image's text, data and bss bytes (``arm-none-eabi-size``), flash (text + data) and RAM
    (data + bss, the painted stack and the step meter's samples included); None without the tool."""
    tool = shutil.which("arm-none-eabi-size")
    if tool is None:
        return None
    out = subprocess.run([tool, str(image)], capture_output=True, text=True, timeout=60).stdout.split()
    text, data, bss = (int(v) for v in out[6:9])
    return {"text": text, "data": data, "bss": bss, "flash": text + data, "ram": data + bss}


def parse_report(line: str | None) -> dict[str, Any]:
    """The figures of the firmware's summary line: instructions per step, the stack, overruns."""
    found: dict[str, Any] = {}
    if line is None:
        return found
    if (m := COST.search(line)) is not None:
        found["instructions"] = {k: int(m[k]) for k in ("min", "median", "max", "steps")}
        found["icount_shift"] = int(m["shift"])
        found["meter_check"] = {"loop": int(m["loop"]), "counted": int(m["counted"])}
    if (m := STACK.search(line)) is not None:
        found["stack_used"], found["stack_size"] = int(m["used"]), int(m["size"])
        found["uart_overruns"] = int(m["overruns"])
    return found


class PilFirmware(FirmwareProcess):
    """QEMU running the PIL image (``with PilFirmware(...) as fw``): its process and its bus."""

    target = "pil"
    prog = PROG

    def __init__(
        self, scenario: str, lockstep: bool, image: Path, shift: int | None = ICOUNT_SHIFT, quiet: bool = False
    ) -> None:
        if shutil.which(QEMU) is None:
            raise UserError(
                f"--firmware pil: {QEMU} is not installed: the firmware runs on QEMU's {MACHINE} "
                "(install it, e.g. apt-get install qemu-system-arm)"
            )
        self.image = image
        self.shift = shift
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.bind(("127.0.0.1", 0))  # loopback only: nobody else reaches the loop
        self._listener.listen(1)
        super().__init__(
            scenario, lockstep, qemu_argv(image, self._listener.fileno(), scenario, lockstep, shift), quiet
        )
        self.port = self._listener.getsockname()[1]
        self._ready = threading.Event()
        self._closer: socket.socket | None = None

    def start(self) -> None:
        fd = self._listener.fileno()
        try:
            self.proc = subprocess.Popen(
                self.argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                text=True, pass_fds=(fd,), preexec_fn=die_with_us,
            )  # fmt: skip
        finally:
            self._listener.close()  # QEMU has it now
        self.read_lines(self.proc.stderr)
        if not self._ready.wait(START_TIMEOUT):
            code = self.proc.poll()
            said = f"exit {code}" if code is not None else f"nothing within {START_TIMEOUT:g} s"
            raise UserError(f"--firmware pil: {QEMU} did not start the firmware ({said}; its words are above)")

    def heard(self, line: str | None) -> bool:
        """QEMU's stderr carries the firmware's semihosting output: the ready line releases
        ``start``, QEMU's noise is dropped; its end releases ``start`` too."""
        if line is None or line == READY:
            self._ready.set()
            return False
        return not any(noise in line for noise in QEMU_NOISE)

    def ask_to_end(self) -> None:
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return
        try:
            self._closer = socket.create_connection(("127.0.0.1", self.port), timeout=2.0)
            self._closer.sendall(b"\rC\r")
        except OSError:  # QEMU is gone or stuck: the signals after the grace period end it
            self._closer = None

    def reaped(self) -> None:
        if self._closer is not None:
            self._closer.close()
        super().reaped()

    def failure(self) -> str | None:
        how = super().failure()
        fault = next((s for s in self.said if s.startswith(f"{PROG}: fault")), None)
        if how is not None and fault is not None:
            return f"{how}: {fault.removeprefix(PROG + ': ')}"
        return how

    def summary_data(self) -> dict[str, Any]:
        data = super().summary_data()
        data |= {"machine": MACHINE, "image": str(self.image), "size": image_size(self.image)}
        data |= parse_report(self.report)
        return data


def cost_lines(data: dict[str, Any]) -> list[str]:
    """The summary's lines on the target's cost."""
    lines = []
    if (ins := data.get("instructions")) is not None:
        lines.append(
            f"firmware pil: {ins['median']} instructions per control step (min {ins['min']}, max {ins['max']}, "
            f"{ins['steps']} steps; -icount shift={data['icount_shift']}: instructions, not cycles; the meter "
            f"counts a {data['meter_check']['loop']}-instruction loop as {data['meter_check']['counted']})"
        )
    if "stack_used" in data:
        lines.append(
            f"firmware pil: stack {data['stack_used']} of {data['stack_size']} B used (painted), "
            f"UART overruns {data['uart_overruns']}"
        )
    if (size := data.get("size")) is not None:
        lines.append(
            f"firmware pil: image {os.path.basename(data['image'])}: flash {size['flash']} B (text {size['text']}, "
            f"data {size['data']}), RAM {size['ram']} B (data + bss, the stack included)"
        )
    return lines
