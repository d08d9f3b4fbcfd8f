"""Busy polling: spin on a non-blocking readiness check for a while before a blocking wait.

What Linux's ``SO_BUSY_POLL`` (``net.core.busy_read``) does for a network socket, for a bus
reader that has a CPU to itself and waits for an answer due within tens of µs: a blocked reader
is woken by the scheduler (an interrupt to its CPU, a context switch), a spinning one sees the
frame at once. Only worth it, and only harmless, on a CPU nothing else needs: ``rig launch``
asks for it for the lockstep plant alone on its CPU (``rig.run.sched.busy_poll_us``). Measured
in docs/machine.md, "Timing".
"""

from __future__ import annotations

import time
from collections.abc import Callable


def spin(ready: Callable[[], object], seconds: float) -> bool:
    """Call ``ready()`` until it returns something true (True) or ``seconds`` have passed
    (False; then block as usual for the rest of the timeout)."""
    perf = time.perf_counter
    end = perf() + seconds
    while not ready():
        if perf() >= end:
            return False
    return True


def split(busy_s: float, timeout: float | None) -> float:
    """The spin part of a wait of ``timeout`` s (None: forever) for a bus that spins up to
    ``busy_s`` s; 0 for a non-blocking read."""
    if busy_s <= 0 or timeout == 0:
        return 0.0
    return busy_s if timeout is None else min(busy_s, timeout)
