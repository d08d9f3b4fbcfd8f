"""The plant tick loop of any rig map and any plant (an FMU), for ``rig.run.runner.run_plant``.

The same shape and the same tick semantics as ``rig.run.loop.PlantLoop`` (docs/architecture.md,
"Plant tick semantics"; docs/fmu.md): ``begin_tick(k)`` reads the plant's outputs at t_k and
returns the sensor (and, on their cycles, status) frames; ``offer(msg, k)`` takes actuator
frames and says when the one echoing tick k has come; ``finish_tick(k, fresh)`` applies the
inputs (held over ticks without a fresh frame, the map's fail-safe values after
``timeout_ticks``), does one plant step and records the tick. The runner drives it unchanged,
in lockstep or real time. Which frames and signals play which role is the map's business.

Record of tick k (one float per field, named as in the plant): ``t``; every sensor and
status variable at t_k; ``cmd.<input>``, the last command received (converted, before
saturation); every input as applied over the tick; every ``record`` variable, read after the
step (for the half-car FMU: the derived signals of the step at (t_k, x_k, u_k)); ``fresh``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import can

from rig.choices import MODES
from rig.comm.codec import Codec, E2EStatus, FrameCodec
from rig.comm.dbc import choice, choices
from rig.comm.evidence import Evidence
from rig.comm.records import record_from_rows
from rig.comm.rigmap import RigMap
from rig.errors import RigError
from rig.run.faults import Fault
from rig.run.loop import FailsafeTimer, HealthCounters, Offer, TickPlan, _corrupted
from rig.run.runner import send_or_lose
from rig.run.spec import DEFAULT_TIMEOUT_TICKS
from rig.typechecking import FloatArray

#: Handshake: status frame period while waiting for an ECU (as rig.run.runner).
HANDSHAKE_PERIOD_S = 0.01


class SteppedPlant(Protocol):
    """What the loop needs of a plant (``rig.model.fmu.FmuPlant`` is one)."""

    def read(self) -> list[float]: ...
    def step(self, inputs: Sequence[float]) -> None: ...
    def get(self, names: Sequence[str]) -> list[float]: ...


def parse_fault(text: str, rigmap: RigMap) -> Fault:
    """``KIND:FRAME:START-END`` with FRAME one of the map's sensor or actuator frames."""
    frames = tuple(m.message for m in rigmap.sensors) + tuple(m.message for m in rigmap.actuators)
    fault = Fault.parse(text, frames)
    if fault.on_wire:
        raise RigError(
            f"fault {text!r}: the timed wire (biterror, busoff) is not modelled for FMU plants"
        )
    return fault


class MapLoop:
    """One run of ``plant`` behind the frames of ``rigmap`` (see the module docstring)."""

    def __init__(
        self,
        rigmap: RigMap,
        plant: SteppedPlant,
        codec: Codec,
        *,
        duration: float,
        mode: str = "lockstep",
        timeout_ticks: int | None = None,
        faults: tuple[Fault, ...] = (),
        scenario: Mapping[str, Any] | None = None,
    ) -> None:
        if mode not in MODES:
            raise RigError(f"mode {mode!r} is not valid: use lockstep or realtime")
        self.map, self.plant, self.codec, self.mode = rigmap, plant, codec, mode
        self.timeout_ticks = timeout_ticks or rigmap.timeout_ticks or DEFAULT_TIMEOUT_TICKS
        self.faults = faults
        self.scenario = dict(scenario or {})
        self.dt = codec.cycle_time_s(rigmap.tick.message)
        self.n_ticks = round(duration / self.dt)
        if self.n_ticks < 1:
            raise RigError(f"duration {duration} s is shorter than one tick of {self.dt} s")
        self.health = HealthCounters()
        #: every anomaly seen, and the frames sent by name (as PlantLoop: rig.comm.evidence)
        self.evidence = Evidence()
        self.sent: dict[str, int] = {}
        self.failsafe = False
        self.rows: list[tuple[float, ...]] = []
        self.events: list[tuple[int, str, str]] = []
        self._failsafe = FailsafeTimer(
            self.timeout_ticks, self.health, self.evidence, self.events, "the map's safe values"
        )
        self.states: dict[str, int] = {}  # the state signal's VAL_ table, if the map has one
        self._outputs = list(rigmap.outputs)  # order of plant.read()
        self._index = {name: i for i, name in enumerate(self._outputs)}
        self._x: list[float] = []
        self._sensors = [(codec[m.message], self._every(m.message), m.signals)
                         for m in rigmap.sensors]  # fmt: skip
        self._status = [(codec[m.message], self._every(m.message), m.signals)
                        for m in rigmap.status]  # fmt: skip
        self._status_values = [self._status_constants(fc, sigs) for fc, _, sigs in self._status]
        self._tick_fc = codec[rigmap.tick.message]
        # actuators: frame id -> (codec, [(signal, input index, binding)])
        inputs = list(rigmap.inputs)
        self.input_names = tuple(inputs)
        self._rx: dict[int, tuple[FrameCodec, list[tuple[int, Any]]]] = {}
        self._bindings: list[Any] = [None] * len(inputs)
        for m in rigmap.actuators:
            fc = codec[m.message]
            pairs = []
            for a in m.signals:
                i = inputs.index(a.variable)
                self._bindings[i] = a
                pairs.append((i, a))
            self._rx[fc.frame_id] = (fc, pairs)
        self._echo_id = codec[rigmap.tick.echo_message].frame_id
        self._echo_signal, self._echo_mask = rigmap.tick.echo_signal, rigmap.tick.echo_mask
        #: last command per input (plant units, before saturation): the initial = fail-safe
        self.command = [b.failsafe for b in self._bindings]
        self.applied = list(self.command)
        self.fields = ("t", *self._outputs, *(f"cmd.{n}" for n in inputs), *inputs,
                       *(n for n in rigmap.record if n not in self._outputs), "fresh")  # fmt: skip
        if len(set(self.fields)) != len(self.fields):
            raise RigError(f"rig map {rigmap.path}: record names clash: {self.fields}")
        self._after = [n for n in rigmap.record if n not in self._outputs]
        self._handshake_fc = codec[rigmap.handshake.send] if rigmap.handshake else None

    def _every(self, message: str) -> int:
        cycle = self.codec[message].message.cycle_time
        return max(1, round(float(cycle) / 1000.0 / self.dt)) if cycle else 1

    def _status_constants(self, fc: FrameCodec, sigs: Sequence[Any]) -> dict[str, float]:
        out: dict[str, float] = {}
        for s in sigs:
            if s.kind == "value":
                out[s.signal] = float(s.ref)
            elif s.kind == "rig" and s.ref == "mode":
                out[s.signal] = choice(fc.message, s.signal, self.mode)
            elif s.kind == "scenario":
                if s.ref not in self.scenario:
                    raise RigError(f"rig map {self.map.path}: {fc.name}.{s.signal} sends the "
                                   f"scenario's {s.ref}, which this plant has none of; bind it "
                                   "to value = N instead")  # fmt: skip
                v = self.scenario[s.ref]
                out[s.signal] = choice(fc.message, s.signal, v) if isinstance(v, str) else v
            elif s.kind == "rig" and s.ref == "state":
                self.states = choices(fc.message, s.signal)
        return out

    # ------------------------------------------------------------------ frames
    def begin_tick(self, k: int, *, late: bool = False) -> TickPlan:
        if late:
            self.health.late_ticks += 1
        self._x = x = self.plant.read()
        expect_answer = True
        out: list[can.Message] = []
        index = self._index
        for fc, every, sigs in self._sensors:
            if k % every:
                continue
            values = {s.signal: s.to_bus(x[index[s.variable]]) for s in sigs}
            if fc is self._tick_fc:
                values[self.map.tick.signal] = k
            fault = self._fault(fc.name, k)
            msg = fc.message_for(values)
            if fault == "drop":
                self.health.sensors_dropped += 1
                if fc is self._tick_fc:
                    expect_answer = False
                continue
            out.append(_corrupted(msg) if fault == "corrupt" else msg)
            self.sent[fc.name] = self.sent.get(fc.name, 0) + 1
        state = "failsafe" if self.failsafe else "run"
        for j, (_fc, every, _sigs) in enumerate(self._status):
            if k % every == 0:
                out.append(self._status_message(j, k, state))
        return TickPlan(out, expect_answer)

    def _status_message(self, j: int, k: int, state: str) -> can.Message:
        fc, _, sigs = self._status[j]
        self.sent[fc.name] = self.sent.get(fc.name, 0) + 1
        values = dict(self._status_values[j])
        for s in sigs:
            if s.kind == "rig" and s.ref != "mode":
                values[s.signal] = self._rig_value(str(s.ref), k, state)
            elif s.kind == "variable":
                values[s.signal] = self._x[self._index[str(s.ref)]] if self._x else 0.0
        return fc.message_for(values)

    def _rig_value(self, ref: str, k: int, state: str) -> float:
        if ref == "state":
            return self.states[state]
        if ref == "time":
            return k * self.dt
        if ref == "tick":
            return k
        return float(getattr(self.health, ref))  # the HealthCounters of the same name

    def _fault(self, frame: str, k: int) -> str | None:
        for f in self.faults:
            if f.frame == frame and f.active(k * self.dt):
                self.health.injected += 1
                self.evidence.add(f"injected:{f.kind}:{frame}", k)
                return f.kind
        return None

    def status_message(self, k: int, state: str) -> can.Message:
        """The handshake frame (the map's ``[handshake] send``) in ``state``."""
        j = next(i for i, (fc, _, _) in enumerate(self._status) if fc is self._handshake_fc)
        return self._status_message(j, k, state)

    def end_messages(self) -> list[can.Message]:
        if self._handshake_fc is None:
            return []
        return [self.status_message(self.n_ticks, "done")]

    def offer(self, msg: can.Message, k: int) -> Offer:
        """What a received frame was in tick k; only the echo frame can end the wait."""
        entry = self._rx.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id != entry[0].is_extended:
            return Offer.IGNORED
        fc, pairs = entry
        echo = msg.arbitration_id == self._echo_id
        fault = self._fault(fc.name, k)
        if fault == "drop":
            return Offer.DROPPED if echo else Offer.IGNORED
        status, values = fc.decode(_corrupted(msg).data if fault == "corrupt" else msg.data)
        if status is not E2EStatus.OK:
            self.evidence.add(f"e2e:{fc.name}:{status.name}", k)
        if not status.accepted:
            self.health.actuator_errors += 1
            return Offer.INVALID if echo else Offer.IGNORED
        for i, a in pairs:
            self.command[i] = a.factor * values[a.signal] + a.offset
        if not echo:
            return Offer.IGNORED
        if int(values[self._echo_signal]) == k & self._echo_mask:
            return Offer.FRESH
        self.health.late_answers += 1
        self.evidence.add("late_answer", k)
        return Offer.LATE

    def after_send(self) -> None:
        """Nothing to do once the tick's frames are sent: a rig map's loop models no wire."""

    # ------------------------------------------------------------------ plant
    def finish_tick(self, k: int, fresh: bool) -> None:
        self.failsafe = self._failsafe.tick(k, fresh)
        if self.failsafe:
            applied = [b.failsafe for b in self._bindings]
        else:
            applied = [
                b.failsafe if (not fresh and b.hold == "failsafe") else b.to_plant(c)
                for b, c in zip(self._bindings, self.command, strict=True)
            ]
        self.applied = applied
        self.plant.step(applied)
        after = self.plant.get(self._after) if self._after else []
        self.rows.append(
            (k * self.dt, *self._x, *self.command, *applied, *after, 1.0 if fresh else 0.0)
        )

    def record(self) -> dict[str, FloatArray]:
        return record_from_rows(self.fields, self.rows)


def handshake(loop: MapLoop, bus: can.BusABC, timeout_s: float) -> None:
    """Send the map's handshake frame (state init) until any intact answer frame arrives."""
    hs = loop.map.handshake
    if hs is None:
        return
    answer = loop.codec[hs.answer]
    deadline = time.monotonic() + timeout_s
    while True:
        send_or_lose(bus, loop, loop.status_message(0, "init"), 0)
        until = time.monotonic() + HANDSHAKE_PERIOD_S
        while (remaining := until - time.monotonic()) > 0:
            msg = bus.recv(timeout=remaining)
            if msg is None:
                break
            if msg.arbitration_id == answer.frame_id and msg.is_extended_id == answer.is_extended:
                status, _ = answer.decode(msg.data)
                if status not in (E2EStatus.CRC_ERROR, E2EStatus.WRONG_LENGTH):
                    answer.reset_rx()
                    return
        if time.monotonic() > deadline:
            raise RigError(
                f"no ECU answered with {hs.answer} within {timeout_s:.0f} s: start the ECU on "
                "the same --bus, or pass --wait-ecu 0 to run without waiting"
            )


OnTick = Callable[[int], None]
