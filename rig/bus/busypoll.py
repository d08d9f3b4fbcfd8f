"""Busy polling: spin on a non-blocking readiness check for a while before a blocking wait.

What Linux's ``SO_BUSY_POLL`` (``net.core.busy_read``) does for a network socket, for a bus
reader that has a CPU to itself and waits for an answer due within tens of µs: a blocked reader
is woken by the scheduler (an interrupt to its CPU, a context switch), a spinning one sees the
frame at once, and its sender saves the wake-up's cost (an interprocessor interrupt, a VM exit
here). Only worth it, and only harmless, where it takes no CPU that others need: ``rig launch``
asks for it in lockstep when the plant has a CPU to itself (``rig.run.sched.busy_poll_us``),
for the plant and for the bus server it starts, which yields to the ECU beside it. Measured in
docs/machine.md, "Timing".
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

#: The python-can interfaces whose buses take ``busy_poll_us`` (RigBus, KernelBus); others
#: would ignore it silently.
INTERFACES = ("rigbus", "socketcan")


def spin(
    ready: Callable[[], T], seconds: float, between: Callable[[], object] | None = None
) -> T | None:
    """Call ``ready()`` until it returns something true (returned) or ``seconds`` have passed
    (None; then block as usual for the rest of the timeout). ``between`` runs after each
    empty check: the bus server yields its CPU there (``os.sched_yield``) to the ECU it
    shares it with, so it spins only while nothing else on that CPU wants to run."""
    perf = time.perf_counter
    end = perf() + seconds
    while not (got := ready()):
        if perf() >= end:
            return None
        if between is not None:
            between()
    return got


def spin_first(
    busy_s: float,
    timeout: float | None,
    ready: Callable[[], T],
    between: Callable[[], object] | None = None,
) -> tuple[T | None, float | None]:
    """The spinning part of a wait of ``timeout`` s (None: forever) by a reader that spins up
    to ``busy_s`` s first: what ``ready()`` found (None if nothing), and the timeout left for
    the blocking wait that follows when nothing was found (0: do not block)."""
    spin_s = split(busy_s, timeout)
    if not spin_s:
        return None, timeout
    start = time.perf_counter()
    got = spin(ready, spin_s, between)
    if timeout is None:
        return got, None
    # what is really left: a yield in ``between`` may have held the CPU away past spin_s
    return got, max(0.0, timeout - (time.perf_counter() - start))


def split(busy_s: float, timeout: float | None) -> float:
    """The spin part of a wait of ``timeout`` s (None: forever) for a bus that spins up to
    ``busy_s`` s; 0 for a non-blocking read."""
    if busy_s <= 0 or timeout == 0:
        return 0.0
    return busy_s if timeout is None else min(busy_s, timeout)
