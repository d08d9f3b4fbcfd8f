"""The launch sequence every ``rig launch`` runs, the built-in plant's and an FMU plant's alike.

Look at the bus first (another rig's sensor frames: refuse), start the capture, start the
processes (each with its log, pinned, optionally SCHED_FIFO, killed with the launcher), watch
the plant with a progress line, give the ECU its grace to exit, and on every way out stop
what is left, close the logs, stop the capture and the bus server, and restore the signal
handlers. rig.run.launcher decides what to start and turns the records into a summary.
"""

from __future__ import annotations

import contextlib
import ctypes
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import can

from rig.bus.spec import BusSpec, ServerHandle, open_bus
from rig.comm.dbc import load_dbc
from rig.errors import RigError
from rig.run.capture import BusCapture, ServerCapture
from rig.run.pinning import CpuPlan, keep_off, pinned_cpu, release_cpu, set_threads
from rig.run.pinning import pin as _pin
from rig.run.progress import Progress
from rig.run.sched import Scheduling, set_fifo
from rig.run.server_wire import other_cpu

#: Wall-clock grace for the ECU to exit after the plant says done, and for SIGTERM.
EXIT_GRACE_S = 5.0
#: How long the launcher listens for another rig's sensor frames before starting its own.
BUSY_LISTEN_S = 0.1

Procs = dict[str, "subprocess.Popen[bytes]"]


@dataclass
class LaunchSequence:
    """One launch's processes and what they need; ``run`` fills ``procs`` and ``signum``."""

    starts: Sequence[tuple[str, list[str]]]  # (name, command) in start order; "plant" ends it
    log: Callable[[str], Path]  # where a process's stdout/stderr goes
    env: Mapping[str, str]
    spec: BusSpec
    db: Path
    sensors: str  # the plant's per-tick frame (a second rig on the bus sends it too)
    progress: Progress
    label: str
    capture: BusCapture | ServerCapture | None = None
    server: ServerHandle | None = None
    cpus: CpuPlan = field(default_factory=CpuPlan)
    rt_priority: int | None = None
    #: after every process started (the fault injector, a test's hook); returns a stopper
    after_start: Callable[[Procs], Callable[[], None] | None] | None = None
    #: a look at the bus before anything starts (the launcher: the server's wire kind)
    check_bus: Callable[[can.BusABC], None] | None = None
    procs: Procs = field(default_factory=dict)
    signum: int = 0
    sched: Scheduling = field(default_factory=Scheduling)

    def run(self) -> None:
        """Start, watch and stop the processes (see the module docstring)."""
        procs, old = self.procs, {}
        logs: list[IO[bytes]] = []
        stopper: Callable[[], None] | None = None

        def on_signal(signum: int, _frame: object) -> None:
            self.signum = signum
            for p in procs.values():
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)

        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                old[s] = signal.signal(s, on_signal)
        capture = self.capture
        restore: set[int] | None = None
        try:
            refuse_busy_bus(capture.bus if capture else None, self.spec, self.db, self.sensors,
                            self.check_bus)  # fmt: skip
            if capture is not None:
                capture.start()
            self._start(logs)
            restore = keep_off(self.cpus.plant)  # started: the launcher leaves the plant's CPU
            if self.sched.refused:
                print(f"rig launch: {self.sched.refused}", file=sys.stderr)
            for name, cpu in self.sched.unpinned.items():
                print(f"rig launch: the {name} could not be pinned to CPU {cpu} (the kernel "
                      "refused it): it runs unpinned", file=sys.stderr)  # fmt: skip
            if self.after_start is not None:
                stopper = self.after_start(procs)
            plant = procs["plant"]
            while plant.poll() is None:
                self.progress.show(capture.sim_time if capture else 0.0, self.label)
                time.sleep(0.1)
            reached = capture.sim_time if capture is not None else 0.0
            self.progress.show(self.progress.duration if plant.returncode == 0 else reached,
                               self.label)  # fmt: skip
            self.progress.done()
            if (ecu := procs.get("ecu")) is not None:
                stop_within_grace(ecu)
        finally:
            if restore is not None:  # first: whatever fails below, the CPUs come back
                set_threads(restore)
            if (traffic := procs.get("traffic")) is not None and traffic.poll() is None:
                traffic.send_signal(signal.SIGTERM)  # background traffic ends with the run
                with contextlib.suppress(subprocess.TimeoutExpired):
                    traffic.wait(EXIT_GRACE_S)
            if stopper is not None:
                stopper()
            for p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.wait()
            for f in logs:
                f.close()
            if capture is not None:
                capture.stop()
            for s, h in old.items():
                signal.signal(s, h)
            if self.server is not None:
                self.server.stop()
            release_cpu()

    def _took(self, name: str, pid: int, cpu: int | None) -> None:
        """Record where ``name`` runs, as the kernel has it; a refused pin is said."""
        if cpu is None:
            self.sched.cpus[name] = None
            return
        try:
            got = pinned_cpu(pid)
        except ProcessLookupError:  # it has exited already: nothing was refused
            got = None
        else:
            if got != cpu:
                self.sched.unpinned[name] = cpu
        self.sched.cpus[name] = got

    def _start(self, logs: list[IO[bytes]]) -> None:
        if self.server is not None:
            self._took("bus", self.server.pid, self.cpus.of("bus"))
        if self.rt_priority is not None and self.server is not None:
            # the bus server this launch started relays every frame between the plant and
            # the ECU: left at the ordinary policy, SCHED_FIFO clients on its CPU starve it
            # (the ECU then timed out waiting for the plant's last frames)
            set_fifo(self.sched, "bus", self.server.pid, self.rt_priority)
        for name, cmd in self.starts:
            log = open(self.log(name), "wb")
            logs.append(log)
            try:
                self.procs[name] = subprocess.Popen(
                    cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                    env=dict(self.env), preexec_fn=die_with_parent,
                )  # fmt: skip
            except OSError as exc:
                raise RigError(f"cannot start the {name} ({' '.join(cmd)}): {exc}") from None
            # background traffic is another node, not part of the rig: off the rig's CPU
            cpu = other_cpu(self.cpus.plant) if name == "traffic" else self.cpus.of(name)
            _pin(self.procs[name].pid, cpu)
            self._took(name, self.procs[name].pid, cpu)
            if self.rt_priority is not None:
                set_fifo(self.sched, name, self.procs[name].pid, self.rt_priority)


def stop_within_grace(proc: subprocess.Popen[bytes]) -> None:
    """Wait for ``proc`` to exit by itself, then SIGTERM, then SIGKILL (EXIT_GRACE_S each)."""
    try:
        proc.wait(EXIT_GRACE_S)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(EXIT_GRACE_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def refuse_busy_bus(
    bus: can.BusABC | None,
    spec: BusSpec,
    db: Path,
    sensors_name: str,
    check: Callable[[can.BusABC], None] | None = None,
) -> None:
    """Two plants on one bus send the same IDs; the ECUs would see each other's frames (E2E
    errors everywhere). Like a CAN node checking its bus before joining, look first."""
    own = bus is None
    if own:
        bus = open_bus(str(spec), fd=True)
    assert bus is not None
    sensors = load_dbc(db).get_message_by_name(sensors_name).frame_id
    try:
        if check is not None:
            check(bus)
        until = time.monotonic() + BUSY_LISTEN_S
        while (left := until - time.monotonic()) > 0:
            msg = bus.recv(timeout=left)
            if msg is not None and msg.arbitration_id == sensors:
                raise RigError(
                    f"another rig is running on bus {spec}: its {sensors_name} frames "
                    f"(0x{sensors:X}) are on the bus. Stop it, or give this run its own bus "
                    "(--bus rigbus:NAME)"
                )
    finally:
        if own:
            bus.shutdown()


def die_with_parent() -> None:
    """In a child before exec: SIGTERM when the launcher dies (Linux PR_SET_PDEATHSIG), so a
    killed launcher leaves no orphaned plant or ECU; they save what they ran and exit."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


PR_SET_PDEATHSIG = 1  # linux/prctl.h
