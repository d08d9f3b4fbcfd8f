"""``rig traffic`` in real time: the background sources (``rig.run.traffic``) sent on a real bus
on the wall clock, each frame at its absolute time from the start (no drift); in lockstep the
timed wire models the same sources instead (``rig.run.timed_link``). Given one connection per
source, each source is a node of its own on a timed rigbus server (rig.bus.pacer), with its own
transmit queue, as in lockstep."""

from __future__ import annotations

import heapq
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass

import can

from rig.bus.wire import Frame
from rig.run.traffic import Source, to_message

NS_PER_S = 1_000_000_000


@dataclass
class TrafficReport:
    sent: int = 0
    refused: int = 0  # the bus refused a frame (a full queue): counted, the source goes on
    behind_s: float = 0.0  # worst lateness of a send (the host stalls these vCPUs: docs/machine.md)


def _tagged(s: Source, until_ns: int | None) -> Iterator[tuple[int, str, Frame, str]]:
    for at, name, frame in s.releases(until_ns):
        yield at, name, frame, s.node


def send_traffic(
    bus: can.BusABC | Mapping[str, can.BusABC],
    sources: list[Source],
    *,
    duration_s: float | None,
    should_stop: Callable[[], bool] = lambda: False,
) -> TrafficReport:
    rep = TrafficReport()
    until = None if duration_s is None else round(duration_s * NS_PER_S)
    t0 = time.perf_counter()
    buses = bus if isinstance(bus, Mapping) else {s.node: bus for s in sources}
    releases = heapq.merge(*(_tagged(s, until) for s in sources), key=lambda r: r[0])
    for at_ns, _name, frame, node in releases:
        if should_stop():
            break
        deadline = t0 + at_ns / NS_PER_S
        # plain sleep, no spin: a spinning sender would take the CPU the rig needs (docs/bus.md);
        # background releases may be a timer slack late (~50 µs)
        now = time.perf_counter()
        if deadline > now:
            time.sleep(deadline - now)
            now = time.perf_counter()
        rep.behind_s = max(rep.behind_s, now - deadline)
        try:
            buses[node].send(to_message(frame))
            rep.sent += 1
        except can.CanError:
            rep.refused += 1
    return rep
