"""The ECU process loop: react to frames from the bus, answer through ``EcuCore``.

The ECU owns no clock of its own: it answers each sensor frame at once. It only watches the
wall clock to notice a silent plant: in real-time mode, after ``stale_s`` it commands zero force
(fail-safe); in any mode, after ``idle_exit_s`` it ends, so stopping the plant ends the ECU.
"""

from __future__ import annotations

import errno
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import can

from ecu.core import EcuCore

#: Wall-clock silence of the sensor stream before the ECU commands zero force.
DEFAULT_STALE_S = 0.02
#: Wall-clock silence after which the ECU decides the plant has gone and exits.
DEFAULT_IDLE_EXIT_S = 3.0


@dataclass
class EcuExit:
    """Why the ECU loop ended."""

    reason: str  # "done" | "plant silent" | "stopped" | "bus lost"
    detail: str = ""
    #: frames the bus refused with ENOBUFS (a full transmit queue on a timed bus): lost, as on
    #: SocketCAN, and the loop goes on
    refused: int = 0


def run_ecu(
    core: EcuCore,
    bus: can.BusABC,
    *,
    stale_s: float = DEFAULT_STALE_S,
    idle_exit_s: float = DEFAULT_IDLE_EXIT_S,
    should_stop: Callable[[], bool] = lambda: False,
    after_answer: Callable[[], None] | None = None,
    wall_time: list[float] | None = None,
    yield_after_answer: bool = False,
) -> EcuExit:
    """Serve until the plant says done, goes silent, the bus fails, or ``should_stop()``.
    ``wall_time`` collects the epoch time of every answered sensor frame (one per record row).
    ``yield_after_answer``: in lockstep, give up the CPU once the answer is sent, so that a bus
    server beside the ECU relays it before the ECU's bookkeeping (rigbus: ``rig launch`` pins
    the two to one CPU; the relay came 3 µs sooner, docs/machine.md "Timing")."""
    sensor_id = core.sensor_id
    recv, on_message = bus.recv, core.on_message
    yield_cpu = os.sched_yield if yield_after_answer else lambda: None
    refused = [0]

    def send(msg: can.Message) -> None:
        try:
            bus.send(msg)
        except can.CanOperationError as exc:
            if exc.error_code != errno.ENOBUFS:
                raise
            refused[0] += 1  # a full transmit queue: this frame is lost, the ECU goes on
            core.unsent(msg)

    # Times are the frames' receive timestamps (epoch s); the clock is read only on a timeout:
    # inside the UML guest every clock read is a ~30 µs syscall.
    last_sensor: float | None = None
    try:
        while True:
            if should_stop():
                return EcuExit("stopped", refused=refused[0])
            msg = recv(timeout=stale_s)
            if msg is None:
                if last_sensor is not None:
                    silent = time.time() - last_sensor
                    if silent >= idle_exit_s:
                        for out in core.stale():
                            send(out)
                        return EcuExit(
                            "plant silent", f"no sensor frame for {silent:.1f} s", refused[0]
                        )
                    if silent >= stale_s and core.plant_realtime:
                        for out in core.stale():
                            send(out)
                continue
            if not core.plant_realtime:  # lockstep: the hot path, one frame at a time
                rows = len(core.rows)
                for out in on_message(msg):
                    send(out)
                if msg.arbitration_id == sensor_id:
                    yield_cpu()
                    if wall_time is not None and len(core.rows) > rows:
                        wall_time.append(msg.timestamp)
                    last_sensor = msg.timestamp
                    if after_answer is not None:
                        after_answer()
                if core.done:
                    return EcuExit("done")
                continue
            batch = [msg]
            if msg.arbitration_id == sensor_id:
                # Real time: take what is already queued and answer only the newest sensor
                # frame (a mailbox, as a CAN controller has). In lockstep the plant sends the
                # next frame only after this answer, so there is never a backlog to skip.
                while (more := recv(timeout=0.0)) is not None:
                    batch.append(more)
            sensors_at = [i for i, m in enumerate(batch) if m.arbitration_id == sensor_id]
            newest = sensors_at[-1] if sensors_at else 0
            for i, m in enumerate(batch):
                rows = len(core.rows)
                for out in on_message(m, reply=i >= newest):
                    send(out)
                if wall_time is not None and len(core.rows) > rows:
                    wall_time.append(m.timestamp)
                if m.arbitration_id == sensor_id:
                    last_sensor = m.timestamp
                    if after_answer is not None:
                        after_answer()
            if core.done:
                return EcuExit("done", refused=refused[0])
    except can.CanError as exc:
        return EcuExit("bus lost", str(exc), refused[0])
