"""The plant's tick loop, shared by ``rig sim --impl hil`` and the ``rig plant`` process.

One tick k (docs/architecture.md, "Plant tick semantics"):
``begin_tick(k)`` samples x_k and returns a ``TickPlan``: the frames to send (RIG_Sensors,
RIG_Status every 10 ms) and whether an answer can come; the caller delivers them, says so
(``after_send()``: what need not delay the frames is done then) and hands every frame it
receives to ``offer(msg, k)``, which says what the frame was (an ``Offer``);
the caller decides how long to wait (the wait policy lives only in ``rig.run.runner``);
``finish_tick(k, fresh)`` applies the latest valid command (zero-order hold, fail-safe zero
after ``timeout_ticks`` without a fresh one), runs the actuator model, integrates and records.
Every counter of the plant's health is updated here, nowhere else. The offline ``hil`` run
wires an in-process ``ecu.core.EcuCore`` to the same loop, so a lockstep run over any bus
reproduces it bit for bit. A timed wire (``rig.run.timed_link``) says when frames arrive.

Long module: ``PlantLoop`` is the tick and every health counter, kept in one place as said
above; split, the parts would hand all of its state around.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import can

from rig.choices import MODES
from rig.comm.codec import Codec, E2EStatus
from rig.comm.dbc import choice, choices
from rig.comm.evidence import Evidence
from rig.comm.records import PLANT_FIELDS, PlantRow, plant_row, record_from_rows
from rig.comm.rignames import RigNames, check_names, rig_names
from rig.errors import RigError
from rig.model.actuators import ActuatorModel
from rig.model.plant import Plant
from rig.model.roads import make_road
from rig.model.scenario import Scenario
from rig.run.faults import Fault
from rig.run.spec import DEFAULT_TIMEOUT_TICKS, WireSpec
from rig.run.timed_link import TimedLink
from rig.typechecking import FloatArray


def _corrupted(msg: can.Message) -> can.Message:
    data = bytearray(msg.data)
    data[-1] ^= 0x01
    return can.Message(
        timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id, is_fd=msg.is_fd,
        bitrate_switch=msg.bitrate_switch, data=bytes(data),
    )  # fmt: skip


@dataclass
class HealthCounters:
    """The plant's view of the actuator stream, like a HIL target's fault counters."""

    fresh_ticks: int = 0
    stale_ticks: int = 0  # ticks applied without a fresh answer (ZOH or fail-safe)
    failsafe_events: int = 0  # entries into fail-safe (zero force)
    failsafe_ticks: int = 0
    first_failsafe_tick: int = -1
    actuator_errors: int = 0  # actuator frames rejected by E2E / length checks
    late_answers: int = 0  # valid actuator frames answering an older tick
    late_ticks: int = 0  # real time: ticks started late (counted by the runner)
    injected: int = 0  # frames dropped or corrupted by injected faults
    sensors_dropped: int = 0  # of which sensor frames never sent


#: The oldest frame a replay fault may send again, in ticks.
MAX_REPLAY_TICKS = 1000


class Offer(enum.Enum):
    """What a received frame was to the plant in tick k."""

    FRESH = "fresh"  # a valid actuator frame answering tick k: apply it
    LATE = "late"  # a valid actuator frame answering an older tick (held as the command)
    INVALID = "invalid"  # an actuator frame that failed E2E or length checks
    DROPPED = "dropped"  # an actuator frame removed by an injected fault
    REFUSED = "refused"  # ECU_Status failsafe_e2e: the ECU rejected the tick's sensor frame
    IGNORED = "ignored"  # not an actuator frame: other traffic does not concern the plant
    LATE_ON_WIRE = "late_on_wire"  # timed wire: not in by the deadline (held; taken when in)

    @property
    def ends_wait(self) -> bool:
        """Nothing better will come for this tick (the answer came, usable or not)."""
        return self is not Offer.LATE and self is not Offer.IGNORED


@dataclass(frozen=True)
class TickPlan:
    """What tick k sends, and whether an answer to it can come at all."""

    frames: list[can.Message]
    expect_answer: bool  # False when a fault dropped the tick's sensor frame


class FailsafeTimer:
    """The plant's fail-safe: after ``timeout_ticks`` ticks in a row without a fresh answer it
    goes passive; the next fresh answer ends it. One rule for every plant loop (the built-in
    half-car, a rig map's), counted in the loop's health and evidence and logged as events."""

    def __init__(
        self,
        timeout_ticks: int,
        health: HealthCounters,
        evidence: Evidence,
        events: list[tuple[int, str, str]],
        what: str = "zero force",
    ) -> None:
        self.timeout_ticks = timeout_ticks
        self.health, self.evidence, self.events, self.what = health, evidence, events, what
        self.active = False
        self._since_fresh = 0

    def tick(self, k: int, fresh: bool) -> bool:
        """Account tick k; True while fail-safe (passive) holds for it."""
        h = self.health
        if fresh:
            h.fresh_ticks += 1
            self._since_fresh = 0
            if self.active:
                self.events.append((k, "fail-safe left: fresh actuator frames are back", "INFO"))
            self.active = False  # valid frames are back: resume
        else:
            h.stale_ticks += 1
            self._since_fresh += 1
            if self._since_fresh >= self.timeout_ticks and not self.active:
                self.active = True
                h.failsafe_events += 1
                self.evidence.add("failsafe", k)
                if h.first_failsafe_tick < 0:
                    h.first_failsafe_tick = k
                text = f"fail-safe: no fresh actuator frame for {self._since_fresh} ticks"
                self.events.append((k, f"{text}, {self.what}", "WARN"))
        if self.active:
            h.failsafe_ticks += 1
        return self.active


class PlantLoop:
    """Plant + actuator model + frame handling of one run; pure apart from the codec state."""

    def __init__(
        self,
        scenario: Scenario,
        codec: Codec,
        *,
        mode: str = "lockstep",
        timeout_ticks: int = DEFAULT_TIMEOUT_TICKS,
        faults: tuple[Fault, ...] = (),
        wire: WireSpec | None = None,
        names: RigNames | None = None,
    ) -> None:
        #: the rig map's frame/signal names (rig.comm.rignames), resolved once, here
        self.names = n = names if names is not None else rig_names()
        check_names(n, codec)
        if mode not in MODES:
            raise RigError(f"mode {mode!r} is not valid: use lockstep or realtime")
        if timeout_ticks < 1:
            raise RigError(f"timeout_ticks must be >= 1, got {timeout_ticks}")
        dbc_dt = codec.cycle_time_s(n.sensors)
        if abs(dbc_dt - scenario.dt) > 1e-12:
            raise RigError(
                f"scenario dt {scenario.dt} s differs from the DBC's {n.sensors} cycle time "
                f"{dbc_dt} s: the plant tick is the sensor frame period"
            )
        self.scenario = scenario
        self.codec = codec
        self.mode = mode
        self.timeout_ticks = timeout_ticks
        self.faults = tuple(f for f in faults if f.in_loop)  # the launcher applies the rest
        #: ECU_Status refusals the plant caused itself with an extra frame it injected
        #: (duplicate, reorder, replay): not about the current tick, so not a REFUSED answer.
        self._refusals_expected = 0
        self._sent_frames: list[can.Message] = []  # recent sensor frames (reorder, replay)
        self._held: list[tuple[int, can.Message]] = []  # delayed actuator frames: (due, frame)
        self.n_ticks = scenario.n_ticks
        self.dt = scenario.dt
        self.plant = Plant(
            scenario.vehicle, make_road(scenario), scenario.dt, scenario.substeps,
            scenario.initial_state(),
        )  # fmt: skip
        self.actuator = ActuatorModel(scenario.actuator, scenario.dt, scenario.delay_ticks)
        self._sensors = codec[n.sensors]
        self._actuator_rx = codec[n.actuator]
        self._status = codec[n.rig_status]
        self._ecu_status = codec[n.ecu_status]
        self._state_signals, self._tick_signal = n.states, n.tick
        self._echo, self._echo_mask, (self._force_f, self._force_r) = n.echo, n.echo_mask, n.forces
        self._ecu_state = n.ecu_state
        self._ecu_refused = choice(self._ecu_status.message, n.ecu_state, "failsafe_e2e")
        self._ecu_init = choice(self._ecu_status.message, n.ecu_state, "init")
        self._handshake_answer = False  # the last ECU_Status was in state init
        self.status_every = max(1, round(codec.cycle_time_s(n.rig_status) / self.dt))
        self.health = HealthCounters()
        #: Every anomaly the plant saw, counted with its first tick (rig.comm.evidence).
        self.evidence = Evidence()
        #: Frames the plant put on the bus, by name (the capture checks nobody else sent any).
        self.sent: dict[str, int] = {n.sensors: 0, n.rig_status: 0}
        self._own_ids = {self._sensors.frame_id: n.sensors, self._status.frame_id: n.rig_status}
        self._clamps_seen = 0
        self.command = (0.0, 0.0)  # latest valid actuator command (N), held between frames
        self.failsafe = False
        self.rows: list[PlantRow] = []
        #: (tick, text, level) of fail-safe entries/exits, for logs and the rerun recording.
        self.events: list[tuple[int, str, str]] = []
        self._failsafe = FailsafeTimer(timeout_ticks, self.health, self.evidence, self.events)
        # enum values from the DBC's VAL_ tables of RIG_Status
        status, st = self._status.message, n.status
        self._road_code = choice(status, st["road"], scenario.road)
        self._case_code = choice(status, st["case"], scenario.case)
        self._mode_code = choice(status, st["mode"], mode)
        #: the status frame's state values (RIG_Status.State): init, run, failsafe, done
        self.states = choices(status, st["state"])
        self._status_names = tuple(st.values())  # in rig.comm.rignames.STATUS_SOURCES order
        self.link = TimedLink.of(wire, codec.db, self.dt, self.evidence, faults, n)  # None: ideal
        self._ecu_ids = {codec[n.actuator].frame_id, codec[n.ecu_status].frame_id}
        self._wire_offered = False  # an actuator frame went to the link in this tick
        #: the tick's frames, for the link once they are sent (``after_send``)
        self._unlinked: tuple[int, list[can.Message]] | None = None

    # ------------------------------------------------------------------ frames
    def begin_tick(self, k: int, *, late: bool = False) -> TickPlan:
        """Tick k's plan: the sampled state (and the status every 10 ms). ``late``: the tick
        started after its real-time deadline (counted, and reported in RIG_Status)."""
        if late:
            self.health.late_ticks += 1
        if self._held:
            self._release_held(k)
        x = self.plant.state
        values = dict(zip(self._state_signals, x, strict=True))
        values[self._tick_signal] = k
        fault = self._fault(self.names.sensors, k)
        if fault is not None and fault.kind == "stuck":
            self._sensors.tx_counter = self._sensors.tx_counter - 1  # the same counter again
        sensors = self._sensors.message_for(values)
        if (clamped := sum(self._sensors.clamps.values())) != self._clamps_seen:
            self._note_clamps(k)
            self._clamps_seen = clamped
        expect_answer = True
        out = self._sensor_frames(sensors, fault)
        if fault is not None and fault.kind == "drop":
            expect_answer = False
            self.health.sensors_dropped += 1
        if k % self.status_every == 0:
            state = self.states["failsafe" if self.failsafe else "run"]
            out.append(self.status_message(k, state))
        if expect_answer:
            self.sent[self.names.sensors] += 1
        if self.link is not None:
            self._unlinked = (k, out)
        return TickPlan(out, expect_answer)

    def after_send(self) -> None:
        """The tick's frames are on the bus: queue them on the timed wire now, while the ECU
        works (the link runs only when an answer is offered, so it sees them the same)."""
        if self._unlinked is not None:
            assert self.link is not None
            self.link.plant_frames(*self._unlinked)
            self._unlinked = None

    def _release_held(self, k: int) -> None:
        """Delayed actuator frames due now reach the plant (as late answers: held commands)."""
        due = [m for t, m in self._held if t <= k]
        self._held = [(t, m) for t, m in self._held if t > k]
        for msg in due:
            self._take(msg, k)

    def _note_clamps(self, k: int) -> None:
        """A sensor value beyond its DBC range was clamped: the ECU got a wrong measurement."""
        ev = self.evidence
        for signal, n in self._sensors.clamps.items():
            kind = f"clamp:{self.names.sensors}.{signal}"
            if n > ev.count(kind):
                ev.add(kind, k, n - ev.count(kind))

    def _sensor_frames(self, sensors: can.Message, fault: Fault | None) -> list[can.Message]:
        """Tick k's sensor frame(s) as a frame fault leaves them (docs/faults.md)."""
        history = self._sent_frames
        if self.faults:  # kept only where a fault may need an old frame
            history.append(sensors)
            del history[: max(0, len(history) - MAX_REPLAY_TICKS - 1)]
        if fault is None:
            return [sensors]
        kind = fault.kind
        if kind == "drop":
            return []
        if kind == "corrupt":
            return [_corrupted(sensors)]
        extra = None
        if kind == "duplicate":
            extra = sensors
        elif kind == "reorder" and len(history) >= 2:
            extra = history[-2]
        elif kind == "replay" and len(history) > fault.ticks:
            extra = history[-1 - fault.ticks]
        if extra is None:
            return [sensors]  # stuck, or nothing old enough to send yet
        self._refusals_expected += 1  # the ECU refuses the extra frame: not this tick's answer
        return [sensors, extra]

    def _fault(self, frame: str, k: int) -> Fault | None:
        if not self.faults:
            return None
        t = k * self.dt
        for f in self.faults:
            if f.frame == frame and f.active(t):
                self.health.injected += 1
                self.evidence.add(f"injected:{f.kind}:{frame}", k)
                return f
        return None

    def status_message(self, k: int, state: int) -> can.Message:
        """RIG_Status of tick k (counted as sent: every caller puts it on the bus)."""
        h = self.health
        self.sent[self.names.rig_status] += 1
        values = (
            self._road_code, self._case_code, self._mode_code, state, k * self.dt,
            h.failsafe_events, h.late_ticks, h.stale_ticks, h.actuator_errors,
        )  # fmt: skip
        return self._status.message_for(dict(zip(self._status_names, values, strict=True)))

    def end_messages(self) -> list[can.Message]:
        """Sent once after the last tick: RIG_Status with State = done (the ECU may stop)."""
        return [self.status_message(self.n_ticks, self.states["done"])]

    def offer(self, msg: can.Message, k: int) -> Offer:
        """Take a received frame during tick k and say what it was."""
        if self.link is not None and msg.arbitration_id in self._ecu_ids and not msg.is_extended_id:
            self.after_send()  # for a caller that calls none (rig sim): the same link state
            return self._offer_timed(msg, k)
        return self._receive(msg, k)

    def _offer_timed(self, msg: can.Message, k: int) -> Offer:
        """An ECU frame onto the timed wire; an actuator frame counts if in by the deadline."""
        assert self.link is not None
        if msg.arbitration_id != self._actuator_rx.frame_id:  # ECU_Status
            outcome = self._on_ecu_status(msg, k)  # a refusal answers tick k's sensor frame
            # state init: a spare answer to the handshake, which the model does not carry
            # either (docs/bus.md, limits); lockstep only, never the offline run
            if not self._handshake_answer:
                self.link.ecu_frame(msg, k, answers=k if outcome is Offer.REFUSED else None)
            return outcome
        self._wire_offered = True
        if self.link.deliver(k, lambda late: self._receive(late, k), msg):
            return self._receive(msg, k)
        self.evidence.add(f"wire:late:{self.names.actuator}", k)
        return Offer.LATE_ON_WIRE

    def _receive(self, msg: can.Message, k: int) -> Offer:
        """A frame that reached the plant in tick k (on the timed wire: when the link says)."""
        rx = self._actuator_rx
        if msg.arbitration_id == self._ecu_status.frame_id and not msg.is_extended_id:
            return self._on_ecu_status(msg, k)
        if msg.arbitration_id != rx.frame_id or msg.is_extended_id:
            if not msg.is_extended_id and (own := self._own_ids.get(msg.arbitration_id)):
                # a frame with one of the plant's own IDs: another node sends as the plant
                self.evidence.add(f"foreign:{own}", k)
            return Offer.IGNORED
        fault = self._fault(self.names.actuator, k)
        kind = fault.kind if fault is not None else None
        if kind == "drop":
            return Offer.DROPPED
        if kind == "delay" and fault is not None:
            self._held.append((k + fault.ticks, msg))
            return Offer.DROPPED  # it comes back later (late): nothing more for this tick
        outcome = self._take(_corrupted(msg) if kind == "corrupt" else msg, k)
        if kind == "duplicate":
            self._take(msg, k)  # the copy: E2E REPEATED, counted, not applied
        return outcome

    def _take(self, msg: can.Message, k: int) -> Offer:
        """Decode an actuator frame that reached the plant in tick k."""
        rx = self._actuator_rx
        status, values = rx.decode(msg.data)
        if status is not E2EStatus.OK:
            self.evidence.add(f"e2e:{self.names.actuator}:{status.name}", k)
        if not status.accepted:
            self.health.actuator_errors += 1
            return Offer.INVALID
        self.command = (values[self._force_f], values[self._force_r])
        if int(values[self._echo]) == k & self._echo_mask:
            return Offer.FRESH
        self.health.late_answers += 1
        self.evidence.add("late_answer", k)
        return Offer.LATE

    def _on_ecu_status(self, msg: can.Message, k: int) -> Offer:
        """ECU_Status: the ECU says at once when it rejected a sensor frame (no answer comes)."""
        status, values = self._ecu_status.decode(msg.data)
        if status is not E2EStatus.OK:
            self.evidence.add(f"e2e:{self.names.ecu_status}:{status.name}", k)
        self._handshake_answer = status.accepted and int(values[self._ecu_state]) == self._ecu_init
        if status.accepted and int(values[self._ecu_state]) == self._ecu_refused:
            if self._refusals_expected:  # the ECU refused an extra frame the plant injected
                self._refusals_expected -= 1
                return Offer.IGNORED
            return Offer.REFUSED
        return Offer.IGNORED

    # ------------------------------------------------------------------ physics
    def finish_tick(self, k: int, fresh: bool) -> None:
        """Apply the held command (or fail-safe zero), integrate tick k, record it."""
        if self.link is not None:  # no answer this tick: late frames may still come in
            self.after_send()
            if not self._wire_offered:
                self.link.deliver(k, lambda late: self._receive(late, k))
            self._wire_offered = False
            self.events += self.link.take_events()
        self.failsafe = self._failsafe.tick(k, fresh)
        cmd_f, cmd_r = self.command
        uf, ur, _ = self.actuator.step(cmd_f, cmd_r)
        if self.failsafe:
            uf = ur = 0.0  # passive: the actuator's own safe state, no transport delay
        x = self.plant.state
        d = self.plant.step(uf, ur)
        self.rows.append(plant_row(k * self.dt, x, d, (cmd_f, cmd_r), (uf, ur), fresh))

    def record(self) -> dict[str, FloatArray]:
        """The plant record (architecture.md) of the ticks run so far."""
        return record_from_rows(PLANT_FIELDS, self.rows)
