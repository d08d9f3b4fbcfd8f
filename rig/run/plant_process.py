"""The plant process (``rig plant``): owns simulated time and talks to the ECU only by frames.

A thin shell around ``PlantLoop`` (the physics and the frames) and ``run_plant`` (the timing):
it opens the bus, waits for an ECU, runs, and saves its record and timing report in the run
folder. SIGTERM/SIGINT stop it between ticks; it still saves, and exits 128 + the signal.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import can

from rig.bus.pacer import bus_wire
from rig.comm.codec import Codec
from rig.comm.dbc import load_dbc
from rig.comm.recordfile import RecordWriter, chunk_rows
from rig.comm.records import PLANT_FIELDS
from rig.comm.rignames import RigNames
from rig.process import StopFlag, lock_memory_if_asked, settle_heap
from rig.run.folder import RunFolder
from rig.run.loop import PlantLoop
from rig.run.runner import TimingReport, handshake, plant_exit_status, run_plant
from rig.run.spec import PlantSpec, check_wire
from rig.run.wire_report import WireSeries, bus_interface, write_wire_log
from rig.typechecking import StringPathLike
from rig.view.entities import Limits
from rig.view.feeder import TickFeeder
from rig.view.recorder import RunRecorder


@dataclass(frozen=True)
class RerunOptions:
    """Where the process's rerun recording goes (``rig launch`` sets them for both processes)."""

    run_id: str
    rrd_dir: StringPathLike | None = None
    connect: str | None = None
    enabled: bool = True


class LiveLog:
    """A plant process's rerun recording, used by the built-in and the FMU plant.

    ``live``: the rows and the bus counters go out every 100 ticks during the run (a live
    viewer; its cost shows in the tick rate and late-tick counts, honestly). ``defer``
    (lockstep without a viewer): the tick loop only keeps a snapshot of the counters every
    100 ticks (one small dict); the rows and those snapshots are logged at ``close``, after
    the last tick, in the recorder's batches: the same recording, none of its cost on the
    plant's hot path. Neither: the rows at ``close``, no counter timeline (real time)."""

    def __init__(
        self, rec: RunRecorder, feeder: Any, loop: Any, wall: Any, *, live: bool,
        defer: bool = False,
    ) -> None:  # fmt: skip
        self.rec, self.feeder, self.loop, self.wall, self.live = rec, feeder, loop, wall, live
        self.defer = defer and not live
        self._logged = 0
        self._wire = WireSeries()  # the timed wire's timeline, if the loop has one
        self._counters: list[tuple[int, int, dict[str, float]]] = []  # not live: for close

    def _events(self) -> None:
        for tick, text, level in self.loop.events[self._logged :]:
            self.rec.event(tick, text, level=level)
        self._logged = len(self.loop.events)

    def on_tick(self, k: int) -> None:
        if (k + 1) % 100 or not (self.live or self.defer) or not self.rec.enabled:
            return
        h = self.loop.health
        counters = {
            "stale_ticks": h.stale_ticks, "failsafe_ticks": h.failsafe_ticks,
            "actuator_errors": h.actuator_errors, "late_answers": h.late_answers,
            **(self._wire(link) if (link := getattr(self.loop, "link", None)) else {}),
        }  # fmt: skip
        if not self.live:
            self._counters.append((k, h.late_ticks, counters))
            return
        self.feeder.feed(self.loop.rows, wall_time=self.wall)
        self.rec.bus(k, late_ticks=h.late_ticks, counters=counters)
        self._events()

    def close(self) -> None:
        """The rest of the record, the counters and the events, then the recording's footer."""
        self.feeder.feed(self.loop.rows, wall_time=self.wall, final=True)
        for k, late_ticks, counters in self._counters:
            self.rec.bus(k, late_ticks=late_ticks, counters=counters)
        self._counters.clear()
        self._events()
        self.rec.close()


def scenario_limits(spec: PlantSpec) -> Limits:
    """The constraint lines of the plant's panels: the scenario's limits and u_max."""
    sc = spec.scenario
    return Limits(travel=sc.limits.travel, load_ratio=sc.limits.load_ratio, u_max=sc.actuator.u_max)


def run_plant_process(
    spec: PlantSpec,
    *,
    bus_spec: str,
    dbc: StringPathLike | None,
    out: RunFolder | None,
    rerun: RerunOptions,
    wait_ecu_s: float,
    names: RigNames | None = None,
    busy_poll_us: int = 0,
) -> int:
    """Run the plant on ``bus_spec`` (frames named by ``names``: a rig map's, default the
    built-in one); returns the process exit status. ``busy_poll_us``: the bus spins that long
    for each answer before it blocks (``rig.bus.busypoll``)."""
    from rig.bus.spec import open_bus

    scenario = spec.scenario
    codec = Codec(load_dbc(dbc))
    wire = spec.wire.resolved(interface=bus_interface(bus_spec))
    check_wire(wire, spec.faults, spec.mode)
    # in real time the bus server is the wire (rig.bus.pacer): the plant models none itself
    loop = PlantLoop(
        scenario, codec, mode=spec.mode, timeout_ticks=spec.timeout_ticks, faults=spec.faults,
        wire=wire if spec.mode == "lockstep" else None, names=names,
    )  # fmt: skip
    stop = StopFlag()
    memory = lock_memory_if_asked()
    if memory not in (None, "locked"):
        print(f"plant: {memory}", flush=True)
    rec = RunRecorder(
        rerun.run_id, "plant", rerun.rrd_dir, connect=rerun.connect,
        limits=scenario_limits(spec), enabled=rerun.enabled,
    )  # fmt: skip
    realtime = spec.mode == "realtime"
    feeder = TickFeeder(rec, PLANT_FIELDS, dt=scenario.dt, wall_time=realtime)
    report = TimingReport(mode=spec.mode, ticks_planned=loop.n_ticks)
    wall = report.wall_time if realtime else None
    # logged during the run only for a live viewer (then its cost shows, honestly)
    live = rerun.connect is not None
    log = LiveLog(rec, feeder, loop, wall, live=live, defer=spec.mode == "lockstep")
    chunk = chunk_rows(scenario.dt, realtime=realtime)
    writer = RecordWriter(out.plant_record, PLANT_FIELDS, chunk) if out is not None else None

    def write_chunk(k: int) -> None:
        if writer is not None and (k + 1) % chunk == 0:
            writer.write_new(loop.rows)  # at most one chunk is lost if this process dies

    # what the plant consumes, and its own IDs: a frame of those from elsewhere is a second
    # sender; nothing else reaches its receive queue (a flood of other IDs cannot fill it)
    n = loop.names
    ids = [codec[name].frame_id for name in (n.actuator, n.ecu_status, n.sensors, n.rig_status)]
    filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]
    spin = {"busy_poll_us": busy_poll_us} if busy_poll_us else {}
    settle_heap()  # before the bus is open, as the ECU does (nothing queues unread meanwhile)
    bus = open_bus(bus_spec, fd=True, can_filters=filters, **spin)
    print(f"plant: {scenario.road} case {scenario.case}, {scenario.duration:g} s, "
          f"{spec.mode} on {bus_spec}, {wire.kind} wire"
          + (f", busy poll {busy_poll_us} µs" if busy_poll_us else ""), flush=True)  # fmt: skip
    try:
        try:
            if wait_ecu_s > 0:
                handshake(loop, bus, wait_ecu_s)
        except can.CanError as exc:
            report.bus_error = f"bus failed during the handshake: {exc}"
        else:
            run_plant(loop, bus, should_stop=stop, on_tick=log.on_tick, off_path=write_chunk,
                      report=report)  # fmt: skip
    finally:
        if writer is not None:
            writer.close(loop.rows)
        bus.shutdown()
        log.close()
    t = report.to_dict(loop)
    if spec.mode == "realtime":  # the bus's own wire, as its server announced it
        t["wire"] = bus_wire(bus)
    if out is not None:
        if loop.link is not None:
            write_wire_log(loop.link, out.wire_log)
        doc = {"scenario": scenario.to_dict(), "timing": t, "memory_lock": memory}
        out.write_json(out.plant_report, doc)
    print(f"plant: {t['ticks_run']}/{t['ticks_planned']} ticks in {t['wall_s']:.2f} s, "
          f"stale {t['stale_ticks']}, fail-safe events {t['failsafe_events']}, "
          f"late {t['late_ticks']}, wire {t['wire']['kind']}", flush=True)  # fmt: skip
    return plant_exit_status(report, stop)
