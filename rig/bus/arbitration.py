"""A pure discrete-event model of one CAN bus: transmit queues, arbitration, frame timing.

No I/O and no clock: the caller moves time forward (``Bus.advance``) and sends frames at the
current time (``Bus.send``), so the same calls give the same result in lockstep, in a test and
in a server. Time is integer nanoseconds (``rig.bus.wire.Bitrates``): sums never drift, and two
events at the same instant are equal, not "within 1e-12 s".

Model:

- Every node has one transmit mailbox (the controller's buffer, the queue head) and behind it a
  FIFO of ``txqueuelen`` frames, as a SocketCAN netdev with a single-buffer driver. ``send`` on
  a full queue raises ``TxQueueFull`` (errno ENOBUFS, what a SocketCAN ``write`` returns).
- A node presents only its queue head to arbitration. Consequence: priority inversion inside a
  node. A high-priority frame queued behind a low-priority one of the same node waits for it,
  and for every other node's frame that beats the low one (tests/test_arbitration.py shows it).
  Controllers with several mailboxes sorted by ID avoid this, SocketCAN's FIFO does not.
- Arbitration happens when the bus becomes idle (end of the intermission, or a send on an idle
  bus). Every head that is pending at that instant (queued at or before it) takes part. The
  winner is decided from the actual arbitration-field bits (``rig.bus.wire.arbitration_field``),
  bit by bit with a wired AND (a dominant 0 overwrites a recessive 1). So a lower ID wins, a
  base frame beats an extended one with the same 11-bit base ID (its RTR/IDE bits are dominant
  where the extended frame sends SRR/IDE recessive), and a data frame beats a remote frame of the
  same ID. Two heads with identical arbitration fields would collide on a real bus after the
  arbitration field (a configuration error). Here the node added first wins.
- The winner occupies the bus for its exact wire time (``rig.bus.wire.timing``: its real stuff
  bits), or for what the ``timing`` argument gives (e.g. the worst case, to compare with the
  schedulability analysis), or for what the sender gave with the frame (``send(..., timing)``,
  the same function's answer worked out earlier). Every receiver gets the frame at the end
  of EOF (``eof_ns``); the sender's TX confirmation comes at the same instant (SocketCAN
  echoes a sent frame on TX complete). The next arbitration is 3 intermission bits later
  (``free_ns``).
- Errors: an optional ``corrupt(node, frame, start_ns)`` hook names the attempts an error
  destroys and how long they hold the bus (SOF to the end of the error frame's intermission,
  ``rig.bus.errors_model.aborted_frame_ns``). Such an attempt is a ``Transmission`` with
  ``error=True``; nothing is delivered, the frame stays at the head of its node's queue and
  contends again at the next arbitration (automatic retransmission). Counters and bus-off are
  the caller's (``rig.run.timed_link`` drives ``rig.bus.errors_model``); ``drop_queue`` empties
  a node that went bus-off.
- Not modelled: bit timing and synchronisation, the "SOF at the third intermission bit" rule,
  overload frames, the error-passive suspend-transmission time.
"""

from __future__ import annotations

import errno
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

from rig.bus import wire
from rig.bus.wire import Bitrates, Frame, FrameTiming

#: Linux's default ``txqueuelen`` for CAN netdevs (``can_setup`` in drivers/net/can/dev/dev.c).
DEFAULT_TXQUEUELEN = 10


class TxQueueFull(OSError):
    """The node's transmit queue is full: SocketCAN's ENOBUFS (No buffer space available)."""

    def __init__(self, node: str, txqueuelen: int) -> None:
        super().__init__(
            errno.ENOBUFS, f"{node}: transmit queue full ({txqueuelen} frames + 1 in the mailbox)"
        )
        self.node = node


class Transmission(NamedTuple):
    """One frame that went over the bus, with its times in ns (a named tuple: the timed link
    makes one per frame, and a tuple is made in a third of a frozen dataclass's time).

    ``latency_ns`` (queued to end of EOF) is what a receiver sees; ``response_ns`` (queued to the
    end of the intermission) is the response time of Davis et al. 2007, whose frame time includes
    the 3-bit intermission as ``rig busload`` does.
    """

    node: str
    frame: Frame
    seq: int  # per node, 0, 1, 2 ... in send order
    queued_ns: int
    start_ns: int  # SOF
    eof_ns: int  # end of EOF: receive timestamp and TX confirmation
    free_ns: int  # end of intermission: the bus is idle again
    arbitration_losses: int
    error: bool = False  # destroyed by an error frame: not delivered, retransmitted

    @property
    def latency_ns(self) -> int:
        return self.eof_ns - self.queued_ns

    @property
    def response_ns(self) -> int:
        return self.free_ns - self.queued_ns


@dataclass(slots=True)
class _Pending:
    frame: Frame
    seq: int
    queued_ns: int
    key: tuple[int, ...]
    timing: FrameTiming | None  # the frame's, if the sender knew it (else asked at the start)
    losses: int = 0


@dataclass
class _Node:
    name: str
    txqueuelen: int
    queue: deque[_Pending] = field(default_factory=deque)
    sent: int = 0


def arbitrate(fields: Sequence[Sequence[int]]) -> int:
    """Index of the winner among arbitration fields, bit by bit with a wired AND.

    At each bit the bus carries the AND of what the remaining contenders send; one that sends
    recessive (1) and reads dominant (0) has lost and stops. Equal fields: the first one wins.
    """
    if not fields:
        raise ValueError("no contenders")
    alive = list(range(len(fields)))
    for i in range(max(len(f) for f in fields)):
        sending = [k for k in alive if i < len(fields[k])]
        if not sending:
            break
        bus = min(fields[k][i] for k in sending)
        alive = [k for k in alive if i >= len(fields[k]) or fields[k][i] == bus]
        if len(alive) == 1:
            break
    return alive[0]


class Bus:
    """The bus and its nodes. Drive it with ``send`` (at ``now_ns``) and ``advance``."""

    def __init__(
        self,
        rates: Bitrates | None = None,
        *,
        timing: Callable[[Frame], FrameTiming] | None = None,
        corrupt: Callable[[str, Frame, int], int | None] | None = None,
    ) -> None:
        self.rates = rates or Bitrates()
        self._timing = timing or (lambda f: wire.timing(f, self.rates))
        self._corrupt = corrupt
        self._nodes: dict[str, _Node] = {}
        self.now_ns = 0
        self._free_ns = 0  # the bus can start a SOF from here on
        self._current: tuple[_Node, Transmission] | None = None

    def add_node(self, name: str, txqueuelen: int = DEFAULT_TXQUEUELEN) -> str:
        if name in self._nodes:
            raise ValueError(f"node {name!r} exists")
        if txqueuelen < 0:
            raise ValueError("txqueuelen must be >= 0")
        self._nodes[name] = _Node(name, txqueuelen)
        return name

    def remove_node(self, name: str) -> None:
        """Take a node off the bus (a client that left); only once its queue is empty."""
        if self._nodes[name].queue:
            raise ValueError(f"node {name!r} still has frames queued")
        del self._nodes[name]

    def backlog(self, node: str) -> int:
        """Frames of ``node`` not yet confirmed (mailbox included)."""
        return len(self._nodes[node].queue)

    def send(self, node: str, frame: Frame, timing: FrameTiming | None = None) -> None:
        """Queue ``frame`` at ``now_ns``; ``TxQueueFull`` when mailbox and queue are taken.
        ``timing``: what the bus's ``timing`` would say of ``frame``, if the caller has it
        already (the timed link works it out for the plant's frames while the ECU answers)."""
        n = self._nodes[node]
        if len(n.queue) >= n.txqueuelen + 1:
            raise TxQueueFull(node, n.txqueuelen)
        n.queue.append(_Pending(frame, n.sent, self.now_ns, wire.arbitration_field(frame), timing))
        n.sent += 1

    def drop_queue(self, node: str) -> int:
        """Empty ``node``'s queue (a bus-off controller loses its frames); the count dropped.
        A frame of it on the wire right now stays there."""
        n = self._nodes[node]
        keep = 1 if self._current is not None and self._current[0] is n else 0
        dropped = len(n.queue) - keep
        while len(n.queue) > keep:
            n.queue.pop()
        return dropped

    def next_event_ns(self) -> int | None:
        """When the bus changes by itself next: the end of EOF of the frame on the wire, else
        the next arbitration if frames wait; None when idle with nothing queued."""
        if self._current is not None:
            return self._current[1].eof_ns
        first = self._first_queued()
        if first is None:
            return None
        return first if first > self._free_ns else self._free_ns

    def next_step_ns(self) -> int | None:
        """Where to ``advance`` to for the bus's next change of its own: the end of EOF of the
        frame on the wire, else 1 ns past the next arbitration (``advance`` leaves one due
        exactly at its end for later sends to join), None when idle with nothing queued.
        ``next_event_ns`` and ``busy`` in one call, for the timed link's event loop."""
        if self._current is not None:
            return self._current[1].eof_ns
        first = self._first_queued()
        if first is None:
            return None
        return (first if first > self._free_ns else self._free_ns) + 1

    def _first_queued(self) -> int | None:
        """The earliest queue time of the nodes' heads (None: every queue is empty); a plain
        loop, as this runs for every event of a timed lockstep run (rig.run.timed_link)."""
        first = None
        for n in self._nodes.values():
            q = n.queue
            if q:
                t = q[0].queued_ns
                if first is None or t < first:
                    first = t
        return first

    @property
    def busy(self) -> bool:
        """A frame is on the wire (SOF .. end of EOF) at ``now_ns``."""
        return self._current is not None

    def advance(self, to_ns: int) -> list[Transmission]:
        """Let time run to ``to_ns`` with no sends before it; the frames completed (end of EOF
        at or before ``to_ns``) in order. An arbitration due exactly at ``to_ns`` waits, so that
        frames sent at ``to_ns`` still take part in it."""
        if to_ns < self.now_ns:
            raise ValueError(f"time goes forward: {to_ns} < {self.now_ns}")
        done: list[Transmission] = []
        while True:
            if self._current is not None:
                node, tx = self._current
                if tx.eof_ns > to_ns:
                    break
                if not tx.error:
                    node.queue.popleft()
                done.append(tx)
                self._current = None
            first = self._first_queued()
            if first is None:
                break
            start = first if first > self._free_ns else self._free_ns
            if start >= to_ns:
                break
            self._start(start)
        self.now_ns = to_ns
        return done

    def step(self, to_ns: int) -> Transmission | None:
        """``advance`` to the bus's next completion or to ``to_ns``, whichever is first: the
        frame on the wire, or the one whose arbitration is due before ``to_ns``, completes if
        its end of EOF is at or before ``to_ns`` and is returned (``now_ns`` is then its end of
        EOF); else None and ``now_ns`` is ``to_ns``. The same instants and the same result as
        ``advance`` to each of them, in one call per frame: the timed link's event loop
        (rig.run.timed_link) takes frames one at a time, as each may queue others."""
        if to_ns < self.now_ns:
            raise ValueError(f"time goes forward: {to_ns} < {self.now_ns}")
        current = self._current
        if current is None:
            first = self._first_queued()
            if first is None:
                self.now_ns = to_ns
                return None
            start = first if first > self._free_ns else self._free_ns
            if start >= to_ns:
                self.now_ns = to_ns
                return None
            current = self._start(start)
        node, tx = current
        if tx.eof_ns > to_ns:
            self.now_ns = to_ns
            return None
        if not tx.error:
            node.queue.popleft()
        self._current = None
        self.now_ns = tx.eof_ns
        return tx

    def _start(self, start: int) -> tuple[_Node, Transmission]:
        """Arbitrate among the heads pending at ``start`` and put the winner on the wire."""
        contenders = [n for n in self._nodes.values() if n.queue and n.queue[0].queued_ns <= start]
        if len(contenders) == 1:
            winner = contenders[0]
        else:
            won = arbitrate([n.queue[0].key for n in contenders])
            for k, n in enumerate(contenders):
                if k != won:
                    n.queue[0].losses += 1
            winner = contenders[won]
        head = winner.queue[0]
        aborted = self._corrupt(winner.name, head.frame, start) if self._corrupt else None
        if aborted is None:
            if (t := head.timing) is None:
                t = self._timing(head.frame)
            eof, free = start + t.eof_ns, start + t.total_ns
        else:
            eof = free = start + aborted
        tx = Transmission(winner.name, head.frame, head.seq, head.queued_ns, start, eof, free,
                          head.losses, aborted is not None)  # fmt: skip
        self._current = current = (winner, tx)
        self._free_ns = free
        return current


@dataclass(frozen=True)
class Release:
    """A frame that ``node`` sends at ``at_ns`` (a simulation input)."""

    at_ns: int
    node: str
    frame: Frame


@dataclass
class SimResult:
    transmissions: list[Transmission]
    dropped: list[Release]  # refused with ENOBUFS


def simulate(bus: Bus, releases: Iterable[Release], until_ns: int) -> SimResult:
    """Send every release at its time (stable order for equal times) and run to ``until_ns``."""
    out = SimResult([], [])
    for r in sorted(releases, key=lambda r: r.at_ns):
        if r.at_ns >= until_ns:
            break
        out.transmissions += bus.advance(r.at_ns)
        try:
            bus.send(r.node, r.frame)
        except TxQueueFull:
            out.dropped.append(r)
    out.transmissions += bus.advance(until_ns)
    return out


def periodic(
    node: str, frame: Frame, period_ns: int, offset_ns: int, until_ns: int
) -> list[Release]:
    """``frame`` from ``node`` every ``period_ns`` from ``offset_ns`` on, before ``until_ns``."""
    return [Release(t, node, frame) for t in range(offset_ns, until_ns, period_ns)]


def busy_ns(transmissions: Iterable[Transmission], t0_ns: int, t1_ns: int) -> int:
    """Time in [t0, t1) during which the bus carried a frame (SOF .. end of intermission, as
    ``rig busload`` counts a frame)."""
    total = 0
    for tx in transmissions:
        total += max(0, min(tx.free_ns, t1_ns) - max(tx.start_ns, t0_ns))
    return total


def load(transmissions: Iterable[Transmission], t0_ns: int, t1_ns: int) -> float:
    """Measured bus load over [t0, t1), a fraction of 1."""
    if t1_ns <= t0_ns:
        raise ValueError("empty window")
    return busy_ns(transmissions, t0_ns, t1_ns) / (t1_ns - t0_ns)
