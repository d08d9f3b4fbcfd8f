"""The timed wire in lockstep: the plant's frames and the ECU's answers on simulated time.

``PlantLoop`` owns one ``TimedLink`` when the run's wire is ``timed`` (docs/bus.md, "The timed
link"); the plant process in lockstep and ``rig sim --impl hil`` run this same code, so they
stay bit-identical. The link drives the pure bus model (``rig.bus.arbitration.Bus``, integer
ns) and fault confinement (``rig.bus.errors_model``):

- the plant's frames of tick k are queued at ``t_k = k * dt``; the ECU's answer to the sensor
  frame of tick k is queued ``ecu_exec_s`` after that frame's end of EOF (ECU_Status after the
  actuator frame of the same answer); background sources (``rig.run.traffic``) at their times;
- the actuator frame of tick k counts for tick k only if its end of EOF is at or before the
  actuation deadline ``t_k + REALTIME_ANSWER_BUDGET * dt``, the budget real time uses; a later
  one reaches the plant in the tick its EOF falls in (as a late answer: held, as real time
  would); a frame lost on the wire (its node bus-off, its queue full) never does;
- wire faults (``biterror``, ``busoff``) destroy attempts with an error frame; TEC/REC, error
  passive, bus-off, the 128 x 11 recessive-bit recovery follow ISO 11898-1 (errors_model).

The model only advances as far as the plant needs to know (to an actuator frame's EOF or to
the deadline), and never past a time whose sends are not all known: the ECU's frames of a tick
are known once its actuator frame is, so the order in which a lockstep run and the offline run
hand them over does not change the result.

Long module: the event loop, the fault confinement it drives and the bus-off recovery share
the link's state (queues, tags, counters, the log); split, they would hand all of it around.
"""

from __future__ import annotations

import heapq
from array import array
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import can
from cantools.database.can import Database

from rig.bus import errors_model as em
from rig.bus.arbitration import Bus, Transmission, TxQueueFull
from rig.bus.wire import (
    Bitrates,
    Frame,
    FrameTiming,
    bits_timing,
    cached_exact_bits,
    encode,
    exact_bits,
    worst_case_timing,
)
from rig.comm.dbc import bus_attribute
from rig.comm.evidence import Evidence
from rig.comm.rignames import RigNames, rig_names
from rig.errors import RigError
from rig.run.faults import Fault
from rig.run.spec import REALTIME_ANSWER_BUDGET, WireSpec
from rig.run.traffic import label, parse_all, to_frame, to_message

NS_PER_S = 1_000_000_000
#: Recessive bits a frame gives a bus-off node's recovery count: ACK delimiter + EOF (its
#: intermission is counted as idle time); an error frame: delimiter + intermission.
FRAME_RECOVERY_BITS = 8
ERROR_RECOVERY_BITS = 11


@dataclass(slots=True)
class Sent:
    """One frame handed to the wire: who sent it and when (``sent_ns``: the true send time)."""

    kind: str  # plant | ecu | traffic
    name: str
    sent_ns: int = -1
    msg: can.Message | None = None
    tick: int = -1
    done_ns: int = -1  # end of EOF once delivered
    lost: bool = False
    hit: bool = False  # a biterror fault destroyed an attempt of it already
    timing: FrameTiming | None = None  # known before it is queued (None: the bus asks)


@dataclass
class _Stats:
    latency_ns: dict[str, array[int]] = field(default_factory=dict)
    losses: dict[str, int] = field(default_factory=dict)
    busy_ns: int = 0
    frames: int = 0
    error_frames: int = 0
    lost: dict[str, int] = field(default_factory=dict)  # frames that never made it, by reason
    answer_ns: array[int] = field(default_factory=lambda: array("q"))


class TimedLink:
    """The wire of one lockstep run; see the module docstring."""

    def __init__(
        self,
        spec: WireSpec,
        db: Database,
        dt: float,
        evidence: Evidence,
        faults: tuple[Fault, ...] = (),
        names: RigNames | None = None,
    ) -> None:
        n = names if names is not None else rig_names()  # the rig map's frame names
        self.sensors_name, self.actuator_name = n.sensors, n.actuator
        nominal = spec.nominal_bitrate or int(bus_attribute(db, "Baudrate") or 500_000)
        data = spec.data_bitrate or int(bus_attribute(db, "BaudrateCANFD") or 2_000_000)
        try:
            self.rates = Bitrates(nominal, data)
        except ValueError as exc:
            raise RigError(f"the DBC's bus attributes: {exc}") from None
        self.spec = spec
        self.dt_ns = round(dt * NS_PER_S)
        self.budget_ns = round(REALTIME_ANSWER_BUDGET * dt * NS_PER_S)
        self.exec_ns = round(spec.ecu_exec_s * NS_PER_S)
        self.evidence = evidence
        by_name = {m.name: m for m in db.messages}
        self.plant_node = (by_name[n.sensors].senders or ["RIG"])[0]
        self.ecu_node = (by_name[n.actuator].senders or ["ECU"])[0]
        self._by_id = {m.frame_id: m.name for m in db.messages}
        # The status frames' E2E counters (and so their bits) depend on how many handshake
        # frames went before tick 0, which a lockstep run does not fix: they take their worst
        # case, so lockstep and offline runs agree bit for bit (docs/bus.md, limits).
        worst = {by_name[f].frame_id for f in (n.rig_status, n.ecu_status) if f in by_name}
        rates = self.rates
        # a frame's timing by its bit counts (a few lengths per bus), the status frames' by
        # their format: asked of every frame, so looked up in plain dicts
        by_bits: dict[tuple[int, int], FrameTiming] = {}
        by_format: dict[tuple[int, int, bool, bool, bool], FrameTiming] = {}

        def frame_timing(
            f: Frame, bits_of: Callable[[Frame], tuple[int, int]] = exact_bits
        ) -> FrameTiming:
            if f.can_id in worst and not f.extended:
                key = (f.can_id, len(f.data), f.fd, f.brs, f.remote)
                if (t := by_format.get(key)) is None:
                    t = by_format[key] = worst_case_timing(f, rates)
                return t
            bits = bits_of(f)
            if (t := by_bits.get(bits)) is None:
                t = by_bits[bits] = bits_timing(*bits, rates)
            return t

        self.faults = tuple(f for f in faults if f.on_wire)
        # no wire faults: the model need not ask of every attempt whether one destroys it
        corrupt = self._corrupt if self.faults else None
        self.bus = Bus(self.rates, timing=frame_timing, corrupt=corrupt)
        self._timing = frame_timing
        self.fc: dict[str, em.FaultConfinement] = {}
        self.sources = parse_all(spec.traffic, db, self.rates)
        for node in (self.plant_node, self.ecu_node, *(s.node for s in self.sources)):
            self.bus.add_node(node, spec.txqueuelen)
            self.fc[node] = em.FaultConfinement()
        for f in self.faults:
            if f.kind == "busoff" and f.frame not in self.fc:
                raise RigError(
                    f"fault busoff:{f.frame}: no such node on the wire (nodes: {sorted(self.fc)})"
                )
        #: (fault, the frame ID a biterror hits or -1 for a node's busoff)
        self._fault_targets = [
            (f, db.get_message_by_name(f.frame).frame_id if f.kind == "biterror" else -1)
            for f in self.faults
        ]
        self._future: list[tuple[int, int, str, Frame, Sent]] = []
        self._seq = 0
        self._tags: dict[tuple[str, int], Sent] = {}
        self._node_sent = dict.fromkeys(self.fc, 0)
        self._head = dict.fromkeys(self.fc, 0)  # per node: the seq of its queue head
        self._traffic: dict[str, Iterator[tuple[int, str, Frame]]] = {}
        for s in self.sources:
            self._traffic[s.node] = s.releases()
            self._next_traffic(s.node)
        self._sensor: dict[int, Sent] = {}  # tick -> its sensor frame
        self._waiting: dict[int, list[tuple[str, Frame, Sent]]] = {}
        self._last_trigger = -1
        self._delivered: list[Sent] = []
        self._recovery: dict[str, int] = {}  # bus-off node -> recovery credit (ns of recessive)
        self.stats = _Stats()
        #: (time ns, interface, message) of the modelled wire: frames at their end of EOF,
        #: SocketCAN error frames of the node that reports them (``wire.log``).
        self.log: list[tuple[int, str, can.Message]] = []
        #: (tick, text, level) of state changes, for the loop's events.
        self.events: list[tuple[int, str, str]] = []
        self.changes: list[dict[str, Any]] = []
        self.max_counters: dict[str, tuple[int, int]] = {n: (0, 0) for n in self.fc}
        #: an error has raised a node's TEC or REC: successes must count them down
        self._counted = False

    @classmethod
    def of(
        cls, wire: WireSpec | None, db: Database, dt: float, evidence: Evidence,
        faults: tuple[Fault, ...] = (), names: RigNames | None = None,
    ) -> TimedLink | None:  # fmt: skip
        """The link of a run's wire: None for an ideal one (no model: frames arrive at once)."""
        if wire is None or wire.kind != "timed":
            return None
        return cls(wire, db, dt, evidence, faults, names)

    # ------------------------------------------------------------------ the plant's hooks
    def plant_frames(self, k: int, frames: list[can.Message]) -> None:
        """Tick k's frames, queued at t_k (the plant's frames go out at the tick start), timed
        now: in lockstep this runs while the ECU answers, ``deliver`` after."""
        t = k * self.dt_ns
        for msg in frames:
            name = self._by_id.get(msg.arbitration_id, "")
            frame = to_frame(msg)
            tag = Sent("plant", name, t, msg, k, timing=self._timing(frame))
            if name == self.sensors_name:
                self._sensor[k] = tag
            self._push(t, self.plant_node, frame, tag)

    def ecu_frame(self, msg: can.Message, k: int, answers: int | None) -> Sent:
        """A frame the ECU sent, received during tick k: queued ``ecu_exec_s`` after the end of
        EOF of the sensor frame of tick ``answers`` (None: the frame goes with the ECU's last
        answer, as ECU_Status follows the actuator frame of the same sensor frame)."""
        frame = to_frame(msg)
        name = self._by_id.get(msg.arbitration_id) or label(frame)
        if answers is not None or self._last_trigger < 0:
            self._last_trigger = k if answers is None else answers
        trigger = self._sensor.get(self._last_trigger)
        tag = Sent("ecu", name, -1, msg, k)
        if trigger is None or trigger.lost:
            self._lose(tag, "no sensor frame reached the ECU")
        elif trigger.done_ns >= 0:
            tag.sent_ns = trigger.done_ns + self.exec_ns
            self._push(tag.sent_ns, self.ecu_node, frame, tag)
        else:
            self._waiting.setdefault(self._last_trigger, []).append((self.ecu_node, frame, tag))
        return tag

    def deliver(
        self, k: int, take: Callable[[can.Message], object], msg: can.Message | None = None
    ) -> bool:
        """Run the wire for tick k: to the deadline, or until ``msg`` (an actuator frame the
        ECU sent, queued now as the answer to tick k) is in. Actuator frames of earlier ticks
        that came in meanwhile go to ``take`` in wire order; True if ``msg`` is in."""
        stop = self.ecu_frame(msg, k, answers=k) if msg is not None else None
        arrived = False
        for t in self.run(k, stop):
            if t is stop:
                arrived = True
            elif t.name == self.actuator_name and t.msg is not None:
                take(t.msg)
        return arrived

    def take_events(self) -> list[tuple[int, str, str]]:
        """The state-change events since the last call (for the loop's events)."""
        out, self.events = self.events, []
        return out

    def deadline_ns(self, k: int) -> int:
        return k * self.dt_ns + self.budget_ns

    def run(self, k: int, stop: Sent | None = None) -> list[Sent]:
        """Let the wire run to tick k's actuation deadline, or until ``stop`` is delivered;
        the ECU frames delivered since the last call, in order."""
        self._run_to(self.deadline_ns(k), stop)
        out, self._delivered = self._delivered, []
        return out

    # ------------------------------------------------------------------ the event loop
    def _push(self, at: int, node: str, frame: Frame, tag: Sent) -> None:
        self._seq += 1
        heapq.heappush(self._future, (at, self._seq, node, frame, tag))

    def _next_traffic(self, node: str) -> None:
        nxt = next(self._traffic[node], None)
        if nxt is not None:
            at, name, frame = nxt  # a source's frames come again: their bits from a cache
            self._push(
                at,
                node,
                frame,
                Sent("traffic", name, at, timing=self._timing(frame, cached_exact_bits)),
            )

    def _run_to(self, until: int, stop: Sent | None) -> None:
        bus, fut = self.bus, self._future
        while True:
            now = bus.now_ns
            while fut and fut[0][0] <= now:
                _, _, node, frame, tag = heapq.heappop(fut)
                self._inject(node, frame, tag)
            if now >= until or (stop is not None and (stop.done_ns >= 0 or stop.lost)):
                return
            t = until
            if fut and fut[0][0] < t:
                t = fut[0][0]
            if self._recovery:
                self._recovering_step(t)
                continue
            tx = bus.step(t)  # a frame at a time: completing one may queue others
            if tx is not None:
                self._complete(tx)

    def _recovering_step(self, t: int) -> None:
        """One step while a node is bus-off: an idle stretch credits its recovery, so the step
        also ends where the recovery would be complete and where a frame starts."""
        bus = self.bus
        nxt = bus.next_step_ns()
        if nxt is not None and nxt < t:
            t = nxt
        idle = not bus.busy
        if idle:
            t = min(t, bus.now_ns + self._recovery_left())
        before = bus.now_ns
        done = bus.advance(t)
        if idle:
            # a frame that started in this step started at t - 1 (the +1 ns above)
            end = t - 1 if bus.busy else t
            self._credit(end - before, end)
        for tx in done:
            self._complete(tx)

    def _inject(self, node: str, frame: Frame, tag: Sent) -> None:
        if tag.kind == "traffic":
            self._next_traffic(node)
        if node in self._recovery:
            self._lose(tag, f"{node} is bus-off")
            return
        try:
            self.bus.send(node, frame, tag.timing)
        except TxQueueFull:
            self._lose(tag, f"{node}'s transmit queue is full (ENOBUFS)", kind="enobufs")
            return
        self._tags[(node, self._node_sent[node])] = tag
        self._node_sent[node] += 1

    def _lose(self, tag: Sent, why: str, kind: str = "unsent") -> None:
        tag.lost = True
        self.stats.lost[why] = self.stats.lost.get(why, 0) + 1
        if tag.kind != "traffic":
            self.evidence.add(f"wire:{kind}:{tag.name}", max(tag.tick, 0))
        if tag.kind == "plant" and tag.name == self.sensors_name:
            for _, _, waiting in self._waiting.pop(tag.tick, []):
                self._lose(waiting, why)

    def _complete(self, tx: Transmission) -> None:
        st = self.stats
        sender, frame, seq, _, start, eof, free, losses, error = tx
        st.busy_ns += free - start
        if error:
            self._error(tx)
            return
        tag = self._tags.pop((sender, seq))
        tag.done_ns = eof
        self._head[sender] = seq + 1
        st.frames += 1
        name = tag.name
        lat = st.latency_ns.get(name)
        if lat is None:
            lat = st.latency_ns[name] = array("q")
        lat.append(eof - tag.sent_ns)
        if losses:
            st.losses[name] = st.losses.get(name, 0) + losses
        self.log.append((eof, sender, tag.msg if tag.msg is not None else to_message(frame)))
        if self._counted:  # a success cannot lower zero counters: skipped until an error
            for node, fc in self.fc.items():
                if not (fc.tec or fc.rec):
                    continue
                change = fc.transmit_success() if node == sender else fc.receive_success()
                if change:
                    self._changed(node, change, eof)
        for node in list(self._recovery):  # a credit may end a recovery: not the dict itself
            self._credit_node(node, FRAME_RECOVERY_BITS * self.rates.nominal_bit_ns, eof)
        kind = tag.kind
        if kind == "plant" and name == self.sensors_name:
            for node, queued, waiting in self._waiting.pop(tag.tick, ()):
                waiting.sent_ns = eof + self.exec_ns
                self._push(waiting.sent_ns, node, queued, waiting)
        elif kind == "ecu":
            self._delivered.append(tag)
            if name == self.actuator_name:  # tick start -> actuator in: the deadline's
                st.answer_ns.append(eof - tag.tick * self.dt_ns)

    # ------------------------------------------------------------------ errors
    def _corrupt(self, node: str, frame: Frame, start_ns: int) -> int | None:
        """The bus time an attempt takes when a wire fault destroys it, else None."""
        if not self.faults:
            return None
        t = start_ns / NS_PER_S
        head = self._tags.get((node, self._head[node]))
        for f, can_id in self._fault_targets:
            if f.kind == "biterror":  # once per frame sent in the window: a transient error
                hit = False
                if head is not None and frame.can_id == can_id and not frame.extended:
                    hit = not head.hit and f.active(head.sent_ns / NS_PER_S)
                    head.hit = head.hit or hit
            else:  # every attempt of the node while the window lasts: a persistent fault
                hit = f.frame == node and f.active(t)
            if hit:
                self.evidence.add(f"injected:{f.kind}:{f.frame}", int(start_ns // self.dt_ns))
                active = self.fc[node].state is em.State.ERROR_ACTIVE
                return em.aborted_frame_ns(frame, _error_bit(frame), self.rates, active=active)
        return None

    def _error(self, tx: Transmission) -> None:
        """An attempt destroyed by a bit error: error frames, counters, maybe bus-off."""
        self._counted = True
        st = self.stats
        st.error_frames += 1
        tag = self._tags[(tx.node, tx.seq)]
        tick = int(tx.start_ns // self.dt_ns)
        self.evidence.add(f"wire:error_frame:{tag.name}", tick)
        for node, fc in self.fc.items():
            if node in self._recovery:
                continue
            change = fc.transmit_error() if node == tx.node else fc.receive_error()
            if node == tx.node:
                report = em.bus_error_frame(fc, em.CAN_ERR_PROT_BIT, tx.frame,
                                            _error_bit(tx.frame), transmitter=True)  # fmt: skip
                self.log.append((tx.eof_ns, node, _error_message(report)))
            tec, rec = self.max_counters[node]
            self.max_counters[node] = (max(tec, fc.tec), max(rec, fc.rec))
            if change:
                self._changed(node, change, tx.eof_ns)
        for node in list(self._recovery):  # a credit may end a recovery: not the dict itself
            self._credit_node(node, ERROR_RECOVERY_BITS * self.rates.nominal_bit_ns, tx.eof_ns)

    def _changed(self, node: str, change: em.Change, at_ns: int) -> None:
        fc = self.fc[node]
        before, after = change
        tick = int(at_ns // self.dt_ns)
        self.log.append((at_ns, node, _error_message(em.state_error_frame(fc, change))))
        self.changes.append({"time_s": at_ns / NS_PER_S, "tick": tick, "node": node,
                             "from": before.value, "to": after.value})  # fmt: skip
        self.evidence.add(f"wire:state:{node}:{after.value}", tick)
        level = "INFO" if after is em.State.ERROR_ACTIVE else "WARN"
        self.events.append((tick, f"wire: {node} {before.value} -> {after.value} "
                                  f"(TEC {fc.tec}, REC {fc.rec})", level))  # fmt: skip
        if after is em.State.BUS_OFF:
            self._recovery[node] = 0
            for seq in sorted(s for (n, s) in self._tags if n == node):
                self._lose(self._tags.pop((node, seq)), f"{node} went bus-off")
            self.bus.drop_queue(node)
            self._head[node] = self._node_sent[node]

    def _recovery_left(self) -> int:
        need = em.RECOVERY_SEQUENCES * em.RECOVERY_RUN_BITS * self.rates.nominal_bit_ns
        return max(1, min(need - c for c in self._recovery.values()))

    def _credit(self, idle_ns: int, at: int) -> None:
        for node in list(self._recovery):
            self._credit_node(node, max(0, idle_ns), at)

    def _credit_node(self, node: str, ns: int, at: int) -> None:
        if node not in self._recovery:
            return
        self._recovery[node] += ns
        need = em.RECOVERY_SEQUENCES * em.RECOVERY_RUN_BITS * self.rates.nominal_bit_ns
        if self._recovery[node] >= need:
            del self._recovery[node]
            fc = self.fc[node]
            fc.bus_off, fc.tec, fc.rec = False, 0, 0
            self._changed(node, (em.State.BUS_OFF, em.State.ERROR_ACTIVE), at)


def _error_bit(frame: Frame) -> int:
    """Where an injected bit error strikes: the first DLC bit (after arbitration, so it is a
    bit error of the transmitter, CAN_ERR_PROT_BIT, location DLC)."""
    return encode(frame).fields.index("DLC")


def _error_message(err: em.ErrorFrame) -> can.Message:
    return can.Message(
        arbitration_id=err.arbitration_id, is_extended_id=False, is_error_frame=True,
        data=err.data, dlc=em.CAN_ERR_DLC,
    )  # fmt: skip


def check_inputs(
    wire: WireSpec, faults: tuple[Fault, ...], db: Database, dt: float,
    names: RigNames | None = None,
) -> None:  # fmt: skip
    """Fail before any process starts: bit rates, traffic specs and wire-fault targets (the
    plant builds the same link; real-time traffic parses the same specs)."""
    if wire.kind == "timed":
        TimedLink(wire, db, dt, Evidence(), faults, names)
    elif wire.traffic:
        rates = Bitrates(
            wire.nominal_bitrate or int(bus_attribute(db, "Baudrate") or 500_000),
            wire.data_bitrate or int(bus_attribute(db, "BaudrateCANFD") or 2_000_000),
        )
        parse_all(wire.traffic, db, rates)
