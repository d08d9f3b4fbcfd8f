"""Which CPUs a rig pins its plant, ECU and bus server to: the least busy ones no other rig holds.

``--pin auto`` looks at the machine: the busy fraction of every allowed CPU over a short
window of /proc/stat, skipping CPUs that another running rig has claimed in a small registry
($XDG_RUNTIME_DIR/canrig/pins, one file per rig process naming its CPUs; entries of dead
processes are ignored and removed). When every CPU is claimed, the least busy one is shared.

Real time keeps the plant, the ECU and the server on one CPU: a wake-up on the same vCPU costs
~5 µs against 25-60 µs across vCPUs (docs/machine.md), and that is answer latency. Lockstep
spreads (``spread``): the plant alone on the least busy CPU, the ECU and the server on a
second one, so the server's relaying and capture and the ECU's recording overlap the plant's
work instead of queueing behind it (README, "Pinning": 1.3-1.4x the one-CPU rate measured).
A second CPU that is claimed, or busier than ``PEER_MAX_BUSY``, is no help: then one CPU.
The choices are pure functions (``choose_cpu``, ``choose_peer``) of the samples and the
claims, so they are tested without a busy machine.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
import time
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from rig.errors import RigError
from rig.process import pid_alive

#: ``LaunchOptions.pin`` value for "choose for me" (``--pin auto``).
AUTO_CPU = -1
#: Busy fraction above which a second CPU would slow a lockstep rig down, not speed it up:
#: its ECU and server would wait for another tenant's time slices there (a judgement, not
#: a measurement: the busier CPU is the one the rig did not choose for its plant).
PEER_MAX_BUSY = 0.5
#: s of /proc/stat between the two samples of ``--pin auto`` (100 jiffies at USER_HZ = 100).
SAMPLE_S = 0.1
#: /proc/stat columns that count as idle: idle, iowait (proc(5)).
_IDLE_COLUMNS = (3, 4)
#: Columns summed for the total: user .. steal (guest time is already inside user/nice).
_TOTAL_COLUMNS = 8

Sample = Mapping[int, tuple[int, int]]  # cpu -> (busy jiffies, total jiffies)


def parse_proc_stat(text: str) -> dict[int, tuple[int, int]]:
    """Per-CPU (busy, total) jiffies from the text of /proc/stat (the ``cpuN`` lines)."""
    out: dict[int, tuple[int, int]] = {}
    for line in text.splitlines():
        name, _, rest = line.partition(" ")
        if not name.startswith("cpu") or name == "cpu":
            continue
        try:
            cpu = int(name[3:])
            cols = [int(v) for v in rest.split()[:_TOTAL_COLUMNS]]
        except ValueError:
            continue
        total = sum(cols)
        idle = sum(cols[i] for i in _IDLE_COLUMNS if i < len(cols))
        out[cpu] = (total - idle, total)
    return out


def busy_fractions(before: Sample, after: Sample) -> dict[int, float]:
    """Busy fraction (0..1) of each CPU between two samples; 0 where no time passed."""
    out: dict[int, float] = {}
    for cpu, (busy1, total1) in after.items():
        if cpu not in before:
            continue
        busy0, total0 = before[cpu]
        dt = total1 - total0
        out[cpu] = min(1.0, max(0.0, (busy1 - busy0) / dt)) if dt > 0 else 0.0
    return out


def choose_cpu(
    allowed: Sequence[int], busy: Mapping[int, float], claimed: Collection[int]
) -> int | None:
    """The least busy allowed CPU that no other rig claimed (all claimed: the least busy).

    Ties go to the highest CPU number (CPU 0 takes most interrupts). None with one CPU only:
    there is nothing to choose, and pinning would only forbid the scheduler to help."""
    cpus = sorted(set(allowed))
    if len(cpus) <= 1:
        return None
    free = [c for c in cpus if c not in claimed] or cpus
    return min(free, key=lambda c: (busy.get(c, 1.0), -c))


def choose_peer(
    allowed: Sequence[int], busy: Mapping[int, float], claimed: Collection[int], plant: int
) -> int:
    """The CPU for a lockstep rig's ECU and bus server: the least busy allowed CPU other than
    the plant's that no other rig claimed and that is at most ``PEER_MAX_BUSY`` busy; else the
    plant's own (one CPU, as in real time)."""
    others = [
        c for c in sorted(set(allowed))
        if c != plant and c not in claimed and busy.get(c, 1.0) <= PEER_MAX_BUSY
    ]  # fmt: skip
    return min(others, key=lambda c: (busy.get(c, 1.0), -c)) if others else plant


@dataclass(frozen=True)
class CpuPlan:
    """Where a rig's processes run (None: not pinned): the plant on ``plant``, the ECU and a
    bus server the launch started on ``peer`` (the plant's CPU, or a second one in lockstep)."""

    plant: int | None = None
    peer: int | None = None

    def of(self, process: str) -> int | None:
        """The CPU of a process by its launch name (plant, ecu, bus)."""
        return self.plant if process == "plant" else self.peer


def read_sample(path: str = "/proc/stat") -> dict[int, tuple[int, int]]:
    """``parse_proc_stat`` of the running machine (empty where /proc is missing)."""
    try:
        return parse_proc_stat(Path(path).read_text())
    except OSError:
        return {}


class PinRegistry:
    """The CPUs claimed by running rigs: ``<dir>/<pid>`` files holding CPU numbers."""

    def __init__(self, folder: Path | None = None) -> None:
        if folder is None:
            runtime = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
            folder = Path(runtime) / "canrig" / "pins"
        self.folder = folder

    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        """Choose-and-claim under one lock, so two rigs starting together do not collide."""
        self.folder.mkdir(parents=True, exist_ok=True)
        with open(self.folder / ".lock", "w") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    def claims(self, *, exclude_pid: int | None = None) -> dict[int, tuple[int, ...]]:
        """pid -> CPUs of live claims; files of dead processes are removed."""
        out: dict[int, tuple[int, ...]] = {}
        if not self.folder.is_dir():
            return out
        for entry in self.folder.iterdir():
            if not entry.name.isdigit():
                continue
            pid = int(entry.name)
            try:
                cpus = tuple(int(c) for c in entry.read_text().split())
            except (OSError, ValueError):
                continue
            if not pid_alive(pid):
                with contextlib.suppress(OSError):
                    entry.unlink()
                continue
            if pid != exclude_pid:
                out[pid] = cpus
        return out

    def claimed(self, *, exclude_pid: int | None = None) -> set[int]:
        """Every CPU some live rig other than ``exclude_pid`` holds."""
        return {c for cpus in self.claims(exclude_pid=exclude_pid).values() for c in cpus}

    def claim(self, cpus: int | Sequence[int], pid: int) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        tmp = self.folder / f".{pid}.tmp"
        held = [cpus] if isinstance(cpus, int) else list(dict.fromkeys(cpus))
        tmp.write_text(" ".join(map(str, held)) + "\n")
        tmp.replace(self.folder / str(pid))

    def release(self, pid: int) -> None:
        with contextlib.suppress(OSError):
            (self.folder / str(pid)).unlink()


def allowed_cpus() -> list[int]:
    """The CPUs this process may run on."""
    return sorted(os.sched_getaffinity(0))


def pin_cpus(
    choice: int | None,
    *,
    spread: bool = False,
    registry: PinRegistry | None = None,
    sample_s: float = SAMPLE_S,
) -> CpuPlan:
    """The CPUs ``LaunchOptions.pin`` names (see the module docstring for ``spread``).

    ``AUTO_CPU`` looks at the machine (``choose_cpu``, ``choose_peer``) and claims the CPUs for
    this process until ``release_cpu`` or its exit; an explicit CPU takes every process and is
    claimed as well, so auto rigs avoid it. None, or one CPU only: nothing pinned.
    """
    if choice is None or not hasattr(os, "sched_setaffinity"):
        return CpuPlan()
    allowed = allowed_cpus()
    reg = registry or PinRegistry()
    pid = os.getpid()
    if choice != AUTO_CPU:
        if choice not in allowed:
            raise RigError(f"--pin {choice}: this process may only use CPUs {allowed}")
        with contextlib.suppress(OSError), reg.locked():
            reg.claim(choice, pid)
        return CpuPlan(choice, choice)
    before = read_sample()
    time.sleep(sample_s)  # a window of the machine's own activity: nothing to wait on instead
    busy = busy_fractions(before, read_sample())

    def plan(claimed: set[int]) -> CpuPlan:
        cpu = choose_cpu(allowed, busy, claimed)
        if cpu is None:
            return CpuPlan()
        return CpuPlan(cpu, choose_peer(allowed, busy, claimed, cpu) if spread else cpu)

    try:
        with reg.locked():
            got = plan(reg.claimed(exclude_pid=pid))
            if got.plant is not None and got.peer is not None:
                reg.claim((got.plant, got.peer), pid)
    except OSError:  # no writable runtime dir: choose without the registry
        got = plan(set())
    return got


def pin_cpu(
    choice: int | None,
    *,
    registry: PinRegistry | None = None,
    sample_s: float = SAMPLE_S,
) -> int | None:
    """The one CPU of ``pin_cpus`` without spreading (real time, benchmarks), or None."""
    return pin_cpus(choice, registry=registry, sample_s=sample_s).plant


def release_cpu(registry: PinRegistry | None = None) -> None:
    """Drop this process's claim (the run is over)."""
    (registry or PinRegistry()).release(os.getpid())


def pin(pid: int, cpu: int | None) -> None:
    """Pin process ``pid`` to ``cpu`` (None: leave it alone); a gone process is no error."""
    if cpu is not None:
        with contextlib.suppress(OSError):  # the process may have exited already
            os.sched_setaffinity(pid, {cpu})


def pinned_cpu(pid: int) -> int | None:
    """The one CPU process ``pid`` may run on, as the kernel has it (None: several): what the
    summary records, not what was asked. ProcessLookupError if the process is gone."""
    try:
        cpus = os.sched_getaffinity(pid)
    except ProcessLookupError:
        raise
    except (OSError, AttributeError):
        return None
    return next(iter(cpus)) if len(cpus) == 1 else None


def keep_off(cpu: int | None) -> set[int] | None:
    """Move this process (the launcher: every thread of it, a capture reader too) off
    ``cpu``, the plant's, if another CPU is allowed: a lockstep plant spins there, and a
    real-time rig has it to itself. Returns the CPUs to give back with ``set_threads``
    (None: nothing changed)."""
    if cpu is None or not hasattr(os, "sched_getaffinity"):
        return None
    before = os.sched_getaffinity(0)
    rest = before - {cpu}
    if not rest or rest == before:
        return None
    set_threads(rest)
    return before


def set_threads(cpus: set[int]) -> None:
    """``sched_setaffinity`` for every thread of this process (it sets one thread only; new
    threads take their creator's)."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        with contextlib.suppress(OSError):  # a thread that ended meanwhile
            os.sched_setaffinity(tid, cpus)
