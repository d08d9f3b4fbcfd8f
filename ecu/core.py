"""The ECU's frame logic: sensor frame in, actuator (and status) frames out, no I/O.

The same object runs inside the ``ecu run`` process (fed by the bus) and in-process in
``rig sim --impl hil`` (fed directly by the plant loop), so both compute bit-identical forces.
The ECU's clock is the plant's: ``t = Tick * dt`` of the sensor frame it answers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import can
import numpy as np

from ecu.controllers import BarrierViolation, Command, Controller, Diagnostics, Measurement
from rig.comm.codec import Codec, E2EStatus
from rig.comm.dbc import choice, choices
from rig.comm.evidence import Evidence
from rig.comm.records import (
    DIAGNOSTIC_FIELDS,
    ECU_FIELDS,
    EcuRow,
    EcuStatus,
    ecu_row,
    record_from_rows,
)
from rig.comm.rignames import HALF_CAR_STATES, RigNames, check_names, rig_names

# The controller's inputs are the half-car's states x1..x8 (the rig map binds each to a sensor
# signal, rig.comm.rignames), and its diagnostics are the record's fields.
if Measurement._fields != HALF_CAR_STATES or Diagnostics._fields != DIAGNOSTIC_FIELDS:
    raise ImportError("ecu.controllers Measurement/Diagnostics differ from rig.comm's contract")


@dataclass
class EcuCounters:
    """What the ECU saw: frames by E2E status, fail-safe answers, timeouts."""

    sensor_frames: int = 0
    sensor_rejected: int = 0
    failsafe_answers: int = 0
    stale_events: int = 0
    by_status: dict[str, int] = field(default_factory=dict)


#: Diagnostics of a rejected frame: the controller did not run and no force was sent (NaN).
_REJECTED_DIAG = (math.nan,) * len(DIAGNOSTIC_FIELDS)
_STATUS_NAME = {s: s.name for s in E2EStatus}


class EcuCore:
    """Answers every sensor frame: E2E check, controller step, actuator frame (+ status)."""

    def __init__(
        self, controller: Controller, kind: str, codec: Codec, names: RigNames | None = None
    ) -> None:
        self.controller = controller
        self.kind = kind
        self.codec = codec
        #: the frames and signals it consumes and sends, named by the rig map (default
        #: dbc/canrig.toml); its own diagnostics keep the ECU's names
        self.names = n = names if names is not None else rig_names()
        check_names(n, codec)
        self.dt = codec.cycle_time_s(n.sensors)
        self.status_every = max(1, round(codec.cycle_time_s(n.ecu_status) / self.dt))
        self._sensors = codec[n.sensors]
        self._actuator = codec[n.actuator]
        self._status = codec[n.ecu_status]
        self._rig_status = codec[n.rig_status]
        self.sensor_id = self._sensors.frame_id
        self._tick, self._state_signals, self._echo = n.tick, n.states, n.echo
        self._forces = n.forces
        self._rig_state, self._rig_mode = n.status["state"], n.status["mode"]
        # enum values from the DBC's VAL_ tables (ECU_Status.State/Controller, RIG_Status.*)
        self._states = choices(self._status.message, n.ecu_state)
        self._controller_code = choice(self._status.message, "Controller", kind)
        rig_status = self._rig_status.message
        self._rig_init = choice(rig_status, self._rig_state, "init")
        self._rig_done = choice(rig_status, self._rig_state, "done")
        self._rig_realtime = choice(rig_status, self._rig_mode, "realtime")
        self.state = self._states["init"]
        self.done = False
        #: RIG_Status.Mode: 0 lockstep, 1 real time. In lockstep the plant owns all timing, so
        #: wall-clock silence means a busy plant, not a stale stream (no fail-safe from it).
        self.plant_realtime = True
        self.counters = EcuCounters()
        #: Every anomaly the ECU saw, counted with its first tick (rig.comm.evidence).
        self.evidence = Evidence()
        #: Frames the ECU put on the bus, by name (the capture checks nobody else sent any).
        self.sent: dict[str, int] = {n.actuator: 0, n.ecu_status: 0}
        self._own_ids = {self._actuator.frame_id: n.actuator, self._status.frame_id: n.ecu_status}
        self._last_tick = -1
        #: One row per sensor frame with a trustworthy Tick (rig.comm.records.EcuRow).
        self.rows: list[EcuRow] = []

    def on_message(self, msg: can.Message, *, reply: bool = True) -> list[can.Message]:
        """The frames to send in reply to ``msg`` (empty for frames the ECU ignores).

        ``reply=False``: a sensor frame already overtaken by a newer one in the receive queue
        is checked and stepped through the controller (its estimates integrate every tick) but
        not answered: the plant has moved on, and answering the backlog would keep the ECU one
        frame behind for good. Nothing is encoded for it either, so the E2E alive counter
        advances only for frames that go on the bus (the plant checks the sequence)."""
        fid = msg.arbitration_id
        if msg.is_extended_id:
            return []
        if fid == self._sensors.frame_id:
            return self._on_sensors(msg, reply)
        if fid == self._rig_status.frame_id:
            status, values = self._rig_status.decode(msg.data)
            if status is not E2EStatus.OK:
                self.evidence.add(f"e2e:{self.names.rig_status}:{status.name}", self._last_tick)
            if status.accepted:
                self.plant_realtime = int(values[self._rig_mode]) == self._rig_realtime
                state = int(values[self._rig_state])
                if state == self._rig_done:
                    self.done = True
                elif state == self._rig_init:
                    return [self.status_message()]  # handshake: "an ECU is listening"
        elif (own := self._own_ids.get(fid)) is not None:
            # a frame with one of the ECU's own IDs: another node sends as the ECU
            self.evidence.add(f"foreign:{own}", self._last_tick)
        return []

    def _on_sensors(self, msg: can.Message, reply: bool) -> list[can.Message]:
        status, values = self._sensors.decode(msg.data)
        c = self.counters
        name = _STATUS_NAME[status]  # not ``status.name``: an enum property, once a frame
        c.by_status[name] = c.by_status.get(name, 0) + 1
        trusted = status not in (E2EStatus.WRONG_LENGTH, E2EStatus.CRC_ERROR)
        if status is not E2EStatus.OK:
            at = int(values[self._tick]) if trusted else self._last_tick
            self.evidence.add(f"e2e:{self.names.sensors}:{status.name}", at)
        if not status.accepted:
            # Not acted on (docs/health.md, "E2E reactions"): no actuator frame, so the plant
            # holds its last command and counts the tick toward its fail-safe timeout; and
            # ECU_Status State=failsafe_e2e at once, so the plant knows no answer will come.
            c.sensor_rejected += 1
            self.state = self._states["failsafe_e2e"]
            if trusted:
                tick = int(values[self._tick])
                self.rows.append(ecu_row(tick, tick * self.dt, _REJECTED_DIAG, EcuStatus.REJECTED))
            return [self.status_message()] if reply else []
        c.sensor_frames += 1
        self.state = self._states["run"]
        tick = self._last_tick = int(values[self._tick])
        y = Measurement(*(values[name] for name in self._state_signals))
        t = tick * self.dt
        row_status = EcuStatus.ANSWERED if reply else EcuStatus.SKIPPED
        try:
            cmd = self.controller.step(y, t)
        except BarrierViolation:
            # BLF is undefined on/over its barrier: the ECU's safe state is zero force
            cmd = Command(0.0, 0.0)
            c.failsafe_answers += 1
            self.state = self._states["failsafe_law"]
            row_status = EcuStatus.BARRIER
            self.evidence.add("barrier", tick)
        self.rows.append(ecu_row(tick, t, self.controller.diag, row_status))
        if not reply:
            return []
        out = [self.actuator_message(tick, cmd.uf, cmd.ur)]
        if tick % self.status_every == 0:
            out.append(self.status_message())
        return out

    def actuator_message(self, tick: int, uf: float, ur: float) -> can.Message:
        """ECU_Actuator answering ``tick`` (counted as sent; a force beyond the DBC range is
        clamped by the codec and counted as evidence)."""
        clamps, (front, rear), n = self._actuator.clamps, self._forces, self.names
        before = clamps[front], clamps[rear]
        msg = self._actuator.message_for({self._echo: tick & n.echo_mask, front: uf, rear: ur})
        for name, was in zip(self._forces, before, strict=True):
            if clamps[name] != was:
                self.evidence.add(f"clamp:{n.actuator}.{name}", tick, clamps[name] - was)
        self.sent[n.actuator] += 1
        return msg

    def unsent(self, msg: can.Message) -> None:
        """One of the frames it returned never reached the bus (ENOBUFS): not counted as sent,
        so the capture check expects no copy of it; ``wire:enobufs:FRAME`` evidence."""
        name = self._own_ids.get(msg.arbitration_id)
        if name is not None and self.sent[name] > 0:
            self.sent[name] -= 1
        self.evidence.add(f"wire:enobufs:{name or hex(msg.arbitration_id)}", self._last_tick)

    def stale(self) -> list[can.Message]:
        """No sensor frame for too long: go to fail-safe and command zero force once."""
        if self.state == self._states["failsafe_stale"]:
            return []
        self.state = self._states["failsafe_stale"]
        self.counters.stale_events += 1
        self.evidence.add("stale", self._last_tick)
        # Echo the last answered tick, never a future one: in lockstep a stalled plant takes
        # this as a late answer (zero held) and the real answer to its next tick still wins.
        last = int(self.rows[-1].tick) if self.rows else 0
        return [self.actuator_message(last, 0.0, 0.0), self.status_message()]

    def record(self) -> dict[str, np.ndarray]:
        """The ECU record, one row per handled sensor frame (``rig.comm.records.align_by_tick``
        makes it one row per tick)."""
        return record_from_rows(ECU_FIELDS, self.rows)

    def status_message(self) -> can.Message:
        """ECU_Status (counted as sent: every caller puts it on the bus)."""
        d = self.controller.diag
        self.sent[self.names.ecu_status] += 1
        return self._status.message_for(
            {
                "Controller": self._controller_code,
                self.names.ecu_state: self.state,
                "SensorErrors": self.counters.sensor_rejected,
                "Theta1Hat": d.theta1_hat,
                "Theta2Hat": d.theta2_hat,
                "e1": d.e1,
                "e2": d.e2,
                "e3": d.e3,
                "e4": d.e4,
            }
        )
