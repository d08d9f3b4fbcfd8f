"""Process-lifetime helpers shared by the plant and the ECU processes (no rig imports).

Both processes stop the same way: SIGTERM or SIGINT sets a flag that their loops poll between
frames, so they leave the loop, save their records and exit with 128 + the signal number.
"""

from __future__ import annotations

import ctypes
import errno
import gc
import os
import signal
import sys
from types import FrameType
from typing import NoReturn


class StopFlag:
    """Set by SIGTERM/SIGINT (installed on creation); ``flag()`` is True once one arrived."""

    def __init__(self, signals: tuple[int, ...] = (signal.SIGTERM, signal.SIGINT)) -> None:
        self.signum = 0
        for s in signals:
            signal.signal(s, self._on_signal)

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self.signum = signum

    def __call__(self) -> bool:
        return self.signum != 0

    def exit_code(self, otherwise: int = 0) -> int:
        """128 + the signal number after a stop by signal (the shell's convention)."""
        return 128 + self.signum if self.signum else otherwise


def skip_mf4() -> None:
    """Mark asammdf absent for this process, before its first ``import can``.

    python-can's ``import can`` imports asammdf (and with it pandas) for its MF4 reader and
    writer: 0.8 of the 0.9 s ``import can`` takes here, in every process (docs/machine.md). The
    bus server, the plant, the traffic sender and the ECU write candump logs and rerun, never
    MF4, so their entry points call this: a None in ``sys.modules`` makes ``import asammdf``
    raise ImportError, which python-can catches (MF4 then reports itself unavailable in that
    process only). ``rig export`` and ``rig dump --log x.mf4`` run in processes of their own
    and keep it. No effect once python-can is loaded (it holds asammdf already)."""
    if "can" not in sys.modules:
        sys.modules.setdefault("asammdf", None)  # type: ignore[arg-type]  # the documented "absent"


#: Set by ``rig launch --rt`` in the environment of the plant and the ECU: lock memory.
RT_ENV = "CANRIG_RT"
MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4  # linux/mman.h; MCL_ONFAULT since Linux 4.4


def lock_memory_if_asked() -> str | None:
    """With ``CANRIG_RT=1``: ``mlockall`` (no page is swapped out under the 1 kHz loop). Returns
    None when not asked, "locked", or why it was refused (the process runs on, and says so once).

    What is mapped now is faulted in and locked at once (``MCL_CURRENT``, a call of its own).
    What is mapped later is locked page by page as it is first touched (``MCL_FUTURE |
    MCL_ONFAULT``): plain ``MCL_FUTURE`` faults in and locks a whole new mapping inside the
    ``mmap`` call, and every 1 MiB arena Python's allocator or pyarrow mapped mid-run stalled
    the loop 1.6-2.8 ms here (docs/machine.md, "Timing"). ``MCL_ONFAULT`` is not asked with
    ``MCL_CURRENT``, where it would leave today's untouched pages to fault in the loop. Kernels
    before 4.4 refuse the flag (EINVAL): then plain ``MCL_FUTURE``."""
    if os.environ.get(RT_ENV) != "1":
        return None
    if not sys.platform.startswith("linux"):
        return "mlockall is Linux only"
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(MCL_CURRENT) != 0:
        return _refused(ctypes.get_errno())
    if libc.mlockall(MCL_FUTURE | MCL_ONFAULT) == 0:
        return "locked"
    err = ctypes.get_errno()
    if err == errno.EINVAL and libc.mlockall(MCL_FUTURE) == 0:
        return "locked"
    return _refused(ctypes.get_errno() if err == errno.EINVAL else err)


def _refused(err: int) -> str:
    return f"mlockall refused: {os.strerror(err)} (needs CAP_IPC_LOCK or a higher memlock limit)"


def settle_heap() -> None:
    """Collect, then move every object made so far (imports, the DBC, compiled kernels: most
    of the heap) out of the collector's sight, just before the tick loop: the full collections
    the loop still triggers then scan only what the run made. Measured: the one full
    collection of a 3 s real-time run took 0.55-0.9 ms of one tick (docs/machine.md, "Timing")."""
    gc.collect()
    gc.freeze()


def pid_alive(pid: int) -> bool:
    """Whether a process with ``pid`` exists (ours or not: EPERM means it does)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def exit_at_once(code: int) -> NoReturn:
    """Exit with ``code`` once every output is written, without the process's teardown.

    For the FMU plant (docs/fmu.md, "Process exit"): its processes hold a pythonfmu library,
    FMPy's ctypes, rerun's threads and scipy's Fortran runtime. About 1 exit in 50 under load,
    glibc aborted (SIGABRT, "corrupted double-linked list") in a shared library's exit handler,
    after the plant had written its report and record: the launcher then judged a whole run
    incomplete. ``os._exit`` skips the exit handlers; the caller has closed its files first.
    """
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken pipe: nothing more to say
            pass
    os._exit(code)
