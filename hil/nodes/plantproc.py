"""The plant emulator as ``hil run``'s child process: spawned early, held, then released.

The parent's side is ``PlantProcess``; the child's (``hil plant --ready-fd R --go-fd G``) is
``signal_ready`` and ``wait_go``. Two pipes: the child writes ``READY`` on R once its bus is
open; it then waits on G for ``GO`` before its first frame, and leaves without a frame when
G closes empty (the parent stopped before the run began). This module imports nothing heavy,
so that ``hil run`` can start the child before its own imports of the bus and the log.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Final

from hil.errors import UserError

if TYPE_CHECKING:
    from hil.links.open import LinkSpec
    from hil.scenario.config import Scenario


def plant_cpu(cpu: int | None) -> int | None:
    """With --realtime the plant child gets the loop's treatment, on the CPU after the loop's."""
    return (cpu + 1) % (os.cpu_count() or 1) if cpu is not None else None


READY = b"ready\n"  # what the plant child writes on its ready pipe
GO = b"g"  # what the parent writes on the go pipe to release it


def signal_ready(fd: int | None) -> None:
    """Tell the parent ``hil run`` that the bus is open and the first state is about to go out."""
    if fd is None:
        return
    try:
        os.write(fd, READY)
    except OSError:
        pass  # the parent is gone; the parent-pid check ends the run
    finally:
        os.close(fd)


def wait_go(fd: int | None, stop: threading.Event) -> bool:
    """The child's wait for its release: True on ``GO``, False when the pipe closes empty or
    ``stop`` is set (a signal) first."""
    if fd is None:
        return True
    try:
        while not stop.is_set():
            readable, _, _ = select.select([fd], [], [], 0.2)
            if readable:
                return os.read(fd, 1) == GO
        return False
    finally:
        os.close(fd)


class PlantProcess:
    """The plant emulator as a child process (a thread for the in-process virtual bus).

    ``spawn()`` starts the child at once, held: it imports, opens its bus, says it is ready
    and waits for ``start()`` before it sends anything, so its start-up overlaps the
    controller's own (``hil run`` spawns it as soon as the scenario is read). ``start()``
    spawns it first if nobody did; ``wait_ready()`` then waits for its ready line.
    """

    def __init__(
        self,
        scenario: Scenario,
        spec: LinkSpec,
        lockstep: bool,
        duration: float | None,
        realtime: bool = False,
        cpu: int | None = None,
        make_node: Callable[[threading.Event], tuple[Any, Any]] | None = None,
        entry: Callable[[list[str]], int] | None = None,
    ):
        """``make_node(stop)`` -> (node, link): the plant node of an in-process bus, run in a
        thread (``hil.nodes.runner.plant_thread_node`` makes it; this module stays light).
        ``entry``: the command line's ``main``, given by ``hil run``, so that the child can be a
        fork that runs ``main(["plant", ...])`` (the nodes do not import the commands);
        without it the child is spawned."""
        self._entry = entry
        self.spec = spec
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._proc: subprocess.Popen | ForkedChild | None = None
        self._ready_r: int | None = None
        self._ready_timeout = scenario.hil.ready_timeout
        self._go_w: int | None = None
        if spec.in_process:
            if make_node is None:
                raise ValueError(f"bus '{spec}' is in-process: the plant runs in a thread, make_node builds it")
            node, link = make_node(self._stop)

            def target() -> None:
                try:
                    node.run()
                except BaseException as exc:  # reported by the parent after the run
                    self.error = exc
                finally:
                    link.shutdown()

            self._thread = threading.Thread(target=target, name="hil-plant", daemon=True)
        else:
            cmd = [
                *HIL,
                "plant",
                str(scenario.path),
                *spec.cli_args(),  # the same bus, options included
                "--parent-pid",
                str(os.getpid()),
            ]
            if lockstep:
                cmd.append("--lockstep")
            if duration is not None:
                cmd += ["--duration", repr(duration)]
            if realtime:
                cmd.append("--realtime")
                if cpu is not None:
                    cmd += ["--cpu", str(cpu)]
            if scenario.hil.plant_clock_ppm:
                cmd += ["--clock-ppm", repr(scenario.hil.plant_clock_ppm)]
            self._cmd = cmd

    def spawn(self) -> None:
        """Start the child process, held before its first frame (a thread: nothing yet)."""
        if self._thread is not None or self._proc is not None:
            return
        # Own session: a terminal's Ctrl-C reaches only the parent, which stops the loop
        # with a safe command first and then ends the plant.
        ready_r, ready_w = os.pipe()
        go_r, go_w = os.pipe()
        cmd = [*self._cmd, "--ready-fd", str(ready_w), "--go-fd", str(go_r)]
        try:
            # A wrapped command (tests: a slow start) runs as given.
            if self._entry is not None and _may_fork() and cmd[:3] == HIL:
                self._proc = _fork_plant(self._entry, cmd[3:], close=(ready_r, go_w))
            else:
                self._proc = subprocess.Popen(
                    cmd, start_new_session=True, stdin=subprocess.DEVNULL, pass_fds=(ready_w, go_r)
                )
        except BaseException:
            os.close(ready_r)
            os.close(go_w)
            raise
        finally:
            os.close(ready_w)
            os.close(go_r)
        self._ready_r, self._go_w = ready_r, go_w

    def start(self) -> None:
        """Let the plant run: spawned now if it was not, then released."""
        if self._thread is not None:
            self._thread.start()
            return
        self.spawn()
        w, self._go_w = self._go_w, None
        if w is not None:
            with contextlib.suppress(OSError):  # a child already gone: wait_ready says so
                os.write(w, GO)
            os.close(w)

    def wait_ready(self, stop: threading.Event | None = None) -> None:
        """Block until the plant child has opened its bus (a thread is ready at once).

        The controller's start timeout counts from here: on a loaded machine, or under
        emulation, starting the interpreter and importing can take longer than the
        timeout itself. Raises ``UserError`` when the child exits or never gets ready.
        """
        r = self._ready_r
        if r is None:
            return
        self._ready_r = None
        end = time.monotonic() + self._ready_timeout
        got = b""
        try:
            while READY not in got:
                if stop is not None and stop.is_set():
                    return
                remaining = end - time.monotonic()
                if remaining <= 0:
                    raise UserError(
                        f"the plant emulator did not get ready within {self._ready_timeout:g} s "
                        "([hil] ready_timeout)"
                    )
                readable, _, _ = select.select([r], [], [], min(remaining, 0.2))
                if readable:
                    chunk = os.read(r, 64)
                    if not chunk:  # the child closed the pipe without saying it is ready
                        code = self._proc.wait(5.0) if self._proc is not None else None
                        raise UserError(f"the plant emulator exited with code {code} before it was ready")
                    got += chunk
        finally:
            os.close(r)

    def exited_early(self) -> int | None:
        if self._proc is not None:
            return self._proc.poll()
        return None

    def stop(self, timeout: float = 5.0) -> int:
        """Stop (or wait for) the plant; return its exit code."""
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                self._stop.set()
                self._thread.join(timeout)
            return 1 if self.error is not None else 0
        assert self._proc is not None
        try:
            _wait_exit(self._proc, timeout)
            return self._proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self._proc.send_signal(signal.SIGTERM)
            try:
                return self._proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                return self._proc.wait()

    def terminate(self) -> None:
        if self._go_w is not None:  # held and never released: its pipe's end tells it to leave
            os.close(self._go_w)
            self._go_w = None
        if self._thread is not None:
            self._stop.set()
        elif self._proc is not None and self._proc.poll() is None:
            # The child leads its own session: end whatever it started too.
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self._proc.pid, signal.SIGTERM)


HIL: Final = [sys.executable, "-m", "hil"]
PLANT_NAME: Final = b"hil plant"  # the forked child's name (/proc/PID/comm, what top and ps -o comm show)


def _may_fork() -> bool:
    """A fork is a copy of this process with only the calling thread: safe while no other
    Python thread may hold a lock the child would need (``hil run`` spawns before any; an
    in-process caller with threads of its own, such as a pytest-xdist worker, gets a fresh
    interpreter instead)."""
    return hasattr(os, "fork") and threading.active_count() == 1


def _fork_plant(entry: Callable[[list[str]], int], argv: list[str], close: tuple[int, ...]) -> ForkedChild:
    """``entry(ARGV)`` (the command line's ``main``, ARGV ``plant ...``) in a fork of this
    process: no interpreter start and none of the imports done so far (0.07 s and more here,
    seconds in an emulated guest), as ``subprocess.Popen(start_new_session=True,
    stdin=DEVNULL)`` would run ``python -m hil ARGV`` otherwise."""
    for stream in (sys.stdout, sys.stderr):  # else their buffers would be written twice
        with contextlib.suppress(Exception):
            stream.flush()
    pid = os.fork()
    if pid:
        return ForkedChild(pid)
    code = 1
    try:
        os.setsid()  # its own session: a terminal's Ctrl-C reaches only the parent
        for fd in close:
            os.close(fd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        signal.signal(signal.SIGINT, signal.default_int_handler)  # as a fresh interpreter has them
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        # Its output to the file descriptors, as a spawned child's: the parent's sys.stdout may
        # be a stand-in (a test's capture), whose copy here would keep what is written.
        sys.stdout = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115 - for the process's life
        sys.stderr = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115
        _set_name(PLANT_NAME)
        sys.argv = ["hil", *argv]
        code = entry(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:
        import traceback

        traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(code)  # never back into the parent's code, its atexit or its finally blocks


def _set_name(name: bytes) -> None:
    with contextlib.suppress(Exception):  # Linux: prctl(PR_SET_NAME); elsewhere the name stays
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(15, ctypes.c_char_p(name), 0, 0, 0)


class ForkedChild:
    """What ``PlantProcess`` uses of ``subprocess.Popen``, for a forked child."""

    def __init__(self, pid: int):
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped by someone else: its code is lost
                self.returncode = 255
                return self.returncode
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            left = 0.05 if end is None else end - time.monotonic()
            if left <= 0:
                raise subprocess.TimeoutExpired(["hil", "plant"], timeout or 0.0)
            _wait_exit(self, min(left, 0.05))
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _wait_exit(proc: subprocess.Popen | ForkedChild, timeout: float) -> None:
    """Block until ``proc`` exits or ``timeout`` s pass, woken by the kernel at its exit.

    ``Popen.wait(timeout)`` polls with sleeps growing to 50 ms, which a 5-cycle run paid
    whole; a pidfd (Linux >= 5.3) becomes readable when the process exits. Elsewhere,
    ``Popen.wait`` alone does it.
    """
    open_pidfd = getattr(os, "pidfd_open", None)
    if open_pidfd is None or proc.returncode is not None:
        return
    try:
        fd = open_pidfd(proc.pid)
    except OSError:  # already reaped, or a kernel without pidfds
        return
    try:
        select.select([fd], [], [], timeout)
    finally:
        os.close(fd)
