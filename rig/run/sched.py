"""Real-time scheduling of the rig's processes (``rig launch --rt``).

SCHED_FIFO for the plant, the ECU and the bus server the launch started (it relays their
frames: left at the ordinary policy, FIFO clients on its CPU starve it), set by the launcher, and
``mlockall`` inside each process (``rig.process.lock_memory_if_asked``). Where the system does
not permit it (no CAP_SYS_NICE, an RLIMIT_RTPRIO of 0), the launcher says so once and the run
goes on with the ordinary scheduler; the summary records what was in effect. Measured on these
machines (docs/machine.md, "Timing"): under ``chrt -f 50`` the late fraction of a 1 kHz paced
loop fell about 13 times at the same load. The host still stalls the vCPUs: real time stays a
measurement here, not a promise.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from typing import Any

#: SCHED_FIFO priority of the plant and the ECU (1..99; chrt -f 50 as measured).
DEFAULT_RT_PRIORITY = 50
#: How long a lockstep plant alone on its CPU spins for the ECU's answer before it blocks, and
#: the bus server it starts for the next frame (µs): the answer takes 60-120 µs here; 100 to
#: 1000 µs all gave the same gains (docs/machine.md, "Timing").
BUSY_POLL_US = 200


@dataclass
class Scheduling:
    """What scheduling the run's processes got."""

    policy: str = "other"  # "fifo" where SCHED_FIFO was set
    priority: int = 0
    refused: str | None = None  # why SCHED_FIFO was not set, if it was asked for
    processes: dict[str, str] = field(default_factory=dict)
    #: the one CPU each process runs on, read back from the kernel after pinning (None: not
    #: pinned, or the pin did not take; rig.run.pinning)
    cpus: dict[str, int | None] = field(default_factory=dict)
    #: processes whose pin the kernel refused: the CPU that was asked (they run unpinned)
    unpinned: dict[str, int] = field(default_factory=dict)
    #: µs the plant, and the bus server the launch started, spin on their sockets before they
    #: block (rig.bus.busypoll); 0: they block at once
    busy_poll_us: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def busy_poll_us(
    mode: str, plant_cpu: int | None, peer_cpu: int | None, rt_priority: int | None = None
) -> int:
    """The busy polling of the plant and of the bus server a launch starts
    (``rig.bus.busypoll``): in lockstep, when the plant has a CPU to itself (the ECU and the
    server pinned to another), the plant's spinning costs nobody anything, and the server's,
    which yields between looks, only the time its CPU would idle; both save the wake-ups of
    the frames between the two CPUs. Anywhere else it would take the CPU they answer on:
    real time keeps everything on one CPU, and under SCHED_FIFO (``--rt``, in either mode) a
    spinner never blocks and a yield helps no lower priority."""
    alone = plant_cpu is not None and peer_cpu is not None and plant_cpu != peer_cpu
    return BUSY_POLL_US if mode == "lockstep" and alone and rt_priority is None else 0


def set_fifo(sched: Scheduling, name: str, pid: int, priority: int) -> None:
    """SCHED_FIFO at ``priority`` for ``pid`` (once refused, not tried again: said once)."""
    if sched.refused is not None:
        sched.processes[name] = "other"
        return
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        sched.refused = f"SCHED_FIFO not permitted ({exc.strerror}): running without it"
        sched.processes[name] = "other"
        return
    sched.policy, sched.priority = "fifo", priority
    sched.processes[name] = f"fifo {priority}"
