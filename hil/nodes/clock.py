"""Time for the real-time loops: a monotonic clock with precise waits, and opt-in RT settings."""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import sys
import threading
import time
from collections.abc import Iterator

_MCL_CURRENT, _MCL_FUTURE = 1, 2


class MonotonicClock:
    """``time.monotonic`` with ``sleep_until``: a coarse sleep, then a short spin.

    The OS wakes a sleeper late by tens to hundreds of microseconds; sleeping until
    ``spin`` before the deadline and busy-waiting the rest trades a little CPU for a
    wake-up within a few microseconds of the deadline.
    """

    def __init__(self, spin: float = 0.0005):
        self.spin = spin

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline: float) -> float:
        """Return the wake time (>= deadline unless the deadline was already past)."""
        remaining = deadline - time.monotonic() - self.spin
        if remaining > 0:
            time.sleep(remaining)
        now = time.monotonic()
        while now < deadline:
            now = time.monotonic()
        return now


def enable_realtime(cpu: int | None = None, priority: int = 50, lock_memory: bool = True) -> list[str]:
    """Ask for SCHED_FIFO, mlockall and a CPU; return a warning per request refused."""
    warnings = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        warnings.append(f"SCHED_FIFO priority {priority} not permitted ({exc}); running SCHED_OTHER")
    libc_name = ctypes.util.find_library("c")
    try:
        if not lock_memory:
            raise AttributeError("not requested")
        libc = ctypes.CDLL(libc_name, use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            warnings.append(f"mlockall refused ({os.strerror(err)}); pages may be swapped out")
    except (OSError, AttributeError) as exc:
        warnings.append(f"mlockall unavailable ({exc})")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except (OSError, ValueError) as exc:
            warnings.append(f"cannot pin to CPU {cpu} ({exc})")
    return warnings


@contextlib.contextmanager
def realtime_section(cpu: int | None = None) -> Iterator[list[str]]:
    """``enable_realtime`` for the duration of a ``with`` block, then the scheduling policy, the
    CPU set and the memory locking as they were: a run started from a longer-lived process
    (the Python API, a pytest session) must not leave it SCHED_FIFO, where every process it
    starts afterwards inherits the policy and a busy one starves the others."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    warnings = enable_realtime(cpu)
    try:
        yield warnings
    finally:
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(0, policy, param)
        if cpus is not None:
            with contextlib.suppress(OSError, ValueError):
                os.sched_setaffinity(0, cpus)
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True).munlockall()


@contextlib.contextmanager
def collection_paused() -> Iterator[None]:
    """No garbage collection inside a ``with`` block: a loop's cycle must not pay for one.

    A full collection of a process holding numpy, python-can and cantools takes milliseconds,
    longer than a 1 kHz period; the loops allocate no reference cycles to collect. What is
    garbage when the first block starts is collected first. The collector is one per process
    and the controller and an in-process plant are two threads: it is on again, if it was,
    only when the last of the blocks open in any thread ends.
    """
    global _paused, _was_enabled
    with _paused_lock:
        if _paused == 0:
            _was_enabled = gc.isenabled()
            gc.collect()
            gc.disable()
        _paused += 1
    try:
        yield
    finally:
        with _paused_lock:
            _paused -= 1
            if _paused == 0 and _was_enabled:
                gc.enable()


_paused_lock = threading.Lock()
_paused = 0  # blocks of collection_paused open in this process
_was_enabled = True


def collection_paused_blocks() -> int:
    """How many ``collection_paused`` blocks are open in this process, in any thread: 0 once
    every loop has ended (a loop left waiting keeps the collector off for the whole process)."""
    return _paused


def die_with_parent() -> None:
    """Linux: have the kernel send SIGTERM to this process when its parent dies."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        pr_set_pdeathsig, sigterm = 1, 15
        libc.prctl(pr_set_pdeathsig, sigterm, 0, 0, 0)
    except (OSError, AttributeError):
        pass  # the parent-pid poll in the node loops still catches it
