"""rig launch --rt: SCHED_FIFO for the plant and the ECU where permitted, said once where not;
mlockall inside the processes; the summary records what was in effect."""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Any

import pytest

from rig.process import RT_ENV, lock_memory_if_asked
from rig.run.sched import Scheduling, set_fifo


def test_fifo_is_set_where_permitted_and_said_once_where_not(monkeypatch: Any) -> None:
    child = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"],
                             stdin=subprocess.PIPE)  # fmt: skip
    try:
        sched = Scheduling()
        set_fifo(sched, "ecu", child.pid, 10)
        # what the record says is what the kernel has (CI runs as root: SCHED_FIFO)
        got = os.sched_getscheduler(child.pid)
        assert got == (os.SCHED_FIFO if sched.refused is None else os.SCHED_OTHER)
        assert sched.processes == {"ecu": "fifo 10" if sched.refused is None else "other"}
        calls: list[int] = []

        def refuse(pid: int, policy: int, param: Any) -> None:
            calls.append(pid)
            raise PermissionError(1, "Operation not permitted")

        monkeypatch.setattr(os, "sched_setscheduler", refuse)
        denied = Scheduling()
        set_fifo(denied, "ecu", child.pid, 10)
        set_fifo(denied, "plant", child.pid, 10)
        assert len(calls) == 1  # refused once: not tried again for the next process
        assert denied.refused and "not permitted" in denied.refused
        assert denied.processes == {"ecu": "other", "plant": "other"}
        assert denied.policy == "other"
    finally:
        child.stdin.close()  # type: ignore[union-attr]
        child.wait()


def test_memory_is_locked_only_when_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(RT_ENV, raising=False)
    assert lock_memory_if_asked() is None
    out = subprocess.run(
        [sys.executable, "-c", "from rig.process import lock_memory_if_asked as f; print(f())"],
        env=dict(os.environ, **{RT_ENV: "1"}), capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert out.stdout.strip() == "locked" or "mlockall refused" in out.stdout


#: A child that maps 16 MiB it never touches, locks memory, maps 64 MiB and reports its
#: resident locked memory (kB, the "Locked" of /proc/self/smaps_rollup) before the lock, after
#: it, after the second map, and after touching 8 MiB of that.
LOCK_THEN_MAP = """
import mmap
from rig.process import lock_memory_if_asked
def locked_kb():
    for line in open("/proc/self/smaps_rollup"):
        if line.startswith("Locked:"):
            return int(line.split()[1])
early = mmap.mmap(-1, 16 << 20)
unlocked = locked_kb()
print(lock_memory_if_asked())
before = locked_kb()
m = mmap.mmap(-1, 64 << 20)
mapped = locked_kb()
for i in range(0, 8 << 20, mmap.PAGESIZE):
    m[i] = 1
print(unlocked, before, mapped, locked_kb())
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mlockall and /proc are Linux's")
def test_locked_memory_is_locked_on_first_touch_not_at_map() -> None:
    """A new mapping must not be faulted in whole inside mmap (MCL_FUTURE alone does that: a
    1.6-2.8 ms stall per arena in the real-time loop, docs/machine.md "Timing"), yet what the
    process touches is locked; and what it had mapped before the lock is locked at once (with
    MCL_ONFAULT on MCL_CURRENT too, its untouched pages would fault in the loop)."""
    import resource

    if os.getuid() != 0 and resource.getrlimit(resource.RLIMIT_MEMLOCK)[0] < 128 << 20:
        pytest.skip("needs root or a memlock limit of 128 MiB to lock a 64 MiB mapping")
    out = subprocess.run(
        [sys.executable, "-c", LOCK_THEN_MAP], env=dict(os.environ, **{RT_ENV: "1"}),
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    said, counts = out.stdout.splitlines()
    assert said == "locked"
    unlocked, before, mapped, touched = map(int, counts.split())
    assert before - unlocked >= 16 << 10  # kB: what was mapped before the lock is locked whole
    assert mapped - before < 4 << 10  # the 64 MiB map after it made (almost) nothing resident
    assert touched - mapped >= 8 << 10  # the 8 MiB touched are resident and locked
