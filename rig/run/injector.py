"""Process and bus faults of a run, applied by the launcher on the run's simulated time.

The launcher's injector listens to the bus like any node; it reads the plant's simulated time
from RIG_Status (every 10 ms of simulated time) and acts when a fault's window opens and
closes (docs/faults.md): ``spoof`` sends a third node's copy of a rig frame after each genuine
one (valid CRC, wrong values), ``flood`` sends frames of an ID at a rate, ``stall`` stops a
process (SIGSTOP, then SIGCONT), ``kill`` kills it (SIGKILL). In lockstep simulated time runs
faster than the wall clock, so a window is as long as the plant takes to run it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can

from rig.bus.spec import RECEIVE_NOTHING, open_bus
from rig.comm.codec import Codec
from rig.comm.dbc import load_dbc
from rig.comm.rignames import RigNames, rig_names
from rig.run.faults import Fault


class Injector:
    """Applies ``faults`` (the launcher's kinds) to ``procs`` and the bus ``bus_spec``."""

    def __init__(
        self,
        faults: tuple[Fault, ...],
        bus_spec: str,
        db: Path,
        procs: dict[str, subprocess.Popen[bytes]],
        server_pid: Callable[[], int | None],
        names: RigNames | None = None,
    ) -> None:
        self.names = names if names is not None else rig_names()  # the rig map's frames
        self.faults = tuple(f for f in faults if not f.in_loop and not f.on_wire)
        self.bus_spec = bus_spec
        self.codec = Codec(load_dbc(db))
        self.procs = procs
        self.server_pid = server_pid
        self.applied: list[str] = []  # what was done, for the log and the tests
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._stopped: set[int] = set()
        self._flooding = threading.Event()  # set while a flood window is open

    def start(self) -> None:
        if not self.faults:
            return
        t = threading.Thread(target=self._watch, name="injector", daemon=True)
        t.start()
        self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        for pid in self._stopped:  # never leave a process stopped
            _signal(pid, signal.SIGCONT)

    # -- the watch loop --------------------------------------------------------------------
    def _watch(self) -> None:
        n = self.names
        status = self.codec[n.rig_status]
        sensors = self.codec[n.sensors]
        spoofer = Codec(self.codec.db)[n.sensors]  # a third node's own E2E counter
        # only the two frames it acts on: behind on a busy one-CPU host, a spoofer that also
        # read the ECU's frames fell so far back that its copies came after the run had ended
        watched = [
            {"can_id": m.frame_id, "can_mask": 0x7FF, "extended": False} for m in (status, sensors)
        ]
        bus = open_bus(self.bus_spec, fd=True, can_filters=watched)
        opened: set[int] = set()
        closed: set[int] = set()
        try:
            while not self._stop.is_set():
                try:
                    msg = bus.recv(timeout=0.05)
                except can.CanError:
                    return
                if msg is None or msg.is_extended_id:
                    continue
                if msg.arbitration_id == status.frame_id:
                    ok, values = status.decode(msg.data)
                    if ok.accepted:
                        self._at(float(values[n.status["time"]]), opened, closed)
                elif msg.arbitration_id == sensors.frame_id and self._spoofing(opened, closed):
                    ok, values = sensors.decode(msg.data)
                    if ok.accepted:
                        fake = dict.fromkeys(n.states, 0.0)
                        fake[n.states[0]] = 0.3  # m: a wrong heave x1, far from the real one
                        fake[n.tick] = int(values[n.tick]) + 1
                        bus.send(spoofer.message_for(fake))
        finally:
            bus.shutdown()

    def _spoofing(self, opened: set[int], closed: set[int]) -> bool:
        return any(
            f.kind == "spoof" and i in opened and i not in closed for i, f in enumerate(self.faults)
        )

    def _at(self, t: float, opened: set[int], closed: set[int]) -> None:
        for i, f in enumerate(self.faults):
            if i not in opened and t >= f.start_s:
                opened.add(i)
                self._open(f)
            if i in opened and i not in closed and t >= f.end_s:
                closed.add(i)
                self._close(f)

    def _pid(self, target: str) -> int | None:
        if target == "bus":
            return self.server_pid()
        p = self.procs.get(target)
        return p.pid if p is not None and p.poll() is None else None

    def _open(self, f: Fault) -> None:
        self.applied.append(f"{f.kind}:{f.frame} at {f.start_s:g} s")
        if f.kind in ("stall", "kill"):
            pid = self._pid(f.frame)
            if pid is None:
                return
            if f.kind == "stall":
                self._stopped.add(pid)
                _signal(pid, signal.SIGSTOP)
            else:
                _signal(pid, signal.SIGKILL)
        elif f.kind == "flood":
            self._flooding.set()
            t = threading.Thread(target=self._flood, args=(f,), name="flood", daemon=True)
            t.start()
            self._threads.append(t)

    def _close(self, f: Fault) -> None:
        if f.kind == "stall" and (pid := self._pid(f.frame)) is not None:
            self._stopped.discard(pid)
            _signal(pid, signal.SIGCONT)
        if f.kind == "flood":
            self._flooding.clear()

    def _flood(self, f: Fault) -> None:
        """A babbling node: frames of ``f.frame`` (an ID) at ``f.param`` per second of wall
        time, until the window closes or the run ends."""
        frame_id = int(f.frame, 16)
        period = 1.0 / max(f.param, 1.0)
        bus = open_bus(self.bus_spec, fd=True, can_filters=RECEIVE_NOTHING)  # it only sends
        msg = can.Message(arbitration_id=frame_id, is_extended_id=False, data=bytes(8))
        try:
            next_t = time.monotonic()
            while not self._stop.is_set() and self._flooding.is_set():
                try:
                    bus.send(msg)
                except can.CanError:
                    pass  # a full transmit queue: a babbling node does not care
                next_t += period
                if (pause := next_t - time.monotonic()) > 0:
                    time.sleep(pause)
        finally:
            bus.shutdown()


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass
