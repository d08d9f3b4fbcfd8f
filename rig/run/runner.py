"""The plant process's driver: the tick loop over a real bus, in lockstep or on the wall clock.

Both modes run the same code; they differ only in when a tick starts (lockstep: at once;
real time: at its absolute deadline ``t0 + k*dt``) and how long it waits for the ECU's answer
(lockstep: until it arrives, with a long wall-clock timeout; real time: a budget within the
tick). Real time here cannot be hard (the host stalls these vCPUs for up to ~230 ms, see
docs/machine.md), so lateness, overruns and stale actuator frames are counted and reported.
"""

from __future__ import annotations

import errno
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import can
import numpy as np

from rig.comm.codec import Codec, E2EStatus
from rig.comm.evidence import Evidence
from rig.errors import RigError
from rig.process import StopFlag
from rig.run.loop import Offer, PlantLoop
from rig.run.spec import REALTIME_ANSWER_BUDGET  # the actuation deadline, one place
from rig.run.wire_report import loop_wire

#: Lockstep: wall-clock wait for the answer to a tick before counting it stale. Longer than the
#: host's worst stall seen here (~230 ms) so a healthy lockstep run never times out.
LOCKSTEP_ANSWER_TIMEOUT_S = 1.0
#: Lockstep after a missed answer: poll briefly, so a dead ECU costs little wall time.
DEGRADED_WAIT_S = 0.002
#: Real time: a tick that starts this long after its deadline counts as late (10 % of 1 ms).
LATE_THRESHOLD_S = 100e-6
#: Sleep until this long before a deadline, then spin (docs/machine.md, 'Timing').
SPIN_S = 200e-6
#: Handshake: RIG_Status(init) period while waiting for an ECU.
HANDSHAKE_PERIOD_S = 0.01


@dataclass
class TimingReport:
    """The ``"timing"`` section of the run summary (µs figures, counts)."""

    mode: str
    ticks_planned: int
    ticks_run: int = 0
    wall_s: float = 0.0
    #: CPU time of the plant process over its tick loop (every thread: rerun's too), s
    cpu_s: float = 0.0
    overruns: int = 0
    interrupted: bool = False
    #: why the bus stopped working mid-run, if it did
    bus_error: str | None = None
    lateness_us: array[float] = field(default_factory=lambda: array("d"))
    #: real time: epoch seconds at each tick's start (the rerun wall_time timeline)
    wall_time: array[float] = field(default_factory=lambda: array("d"))
    latency_us: array[float] = field(default_factory=lambda: array("d"))

    def to_dict(self, loop: PlantLoop) -> dict[str, Any]:
        h = loop.health
        out: dict[str, Any] = {
            "mode": self.mode,
            "ticks_planned": self.ticks_planned,
            "ticks_run": self.ticks_run,
            "wall_s": round(self.wall_s, 6),
            "ticks_per_s": round(self.ticks_run / self.wall_s, 1) if self.wall_s > 0 else None,
            "cpu_s": round(self.cpu_s, 6),
            "cpu_us_per_tick": (
                round(self.cpu_s / self.ticks_run * 1e6, 2) if self.ticks_run else None
            ),
            "realtime_factor": (
                round(self.ticks_run * loop.dt / self.wall_s, 4) if self.wall_s > 0 else None
            ),
            "late_ticks": h.late_ticks,
            "late_fraction": h.late_ticks / self.ticks_run if self.ticks_run else 0.0,
            "late_threshold_us": LATE_THRESHOLD_S * 1e6,
            "overruns": self.overruns,
            "stale_ticks": h.stale_ticks,
            "fresh_ticks": h.fresh_ticks,
            "late_answers": h.late_answers,
            "actuator_errors": h.actuator_errors,
            "failsafe_events": h.failsafe_events,
            "failsafe_ticks": h.failsafe_ticks,
            "first_failsafe_tick": h.first_failsafe_tick,
            "first_failsafe_time_s": (
                round(h.first_failsafe_tick * loop.dt, 6) if h.first_failsafe_tick >= 0 else None
            ),
            "timeout_ticks": loop.timeout_ticks,
            "injected_faults": [f.__dict__ for f in loop.faults],
            "injected_frames": h.injected,
            "sensors_dropped": h.sensors_dropped,
            "interrupted": self.interrupted,
            "bus_error": self.bus_error,
            "evidence": loop.evidence.to_dict(),
            "sent": dict(loop.sent),
            "wire": loop_wire(loop),
        }
        out["lateness_us"] = _percentiles(self.lateness_us) if self.mode == "realtime" else None
        out["latency_us"] = _percentiles(self.latency_us)
        return out


def _percentiles(values: array[float]) -> dict[str, float] | None:
    if not values:
        return None
    a = np.frombuffer(values, dtype=float)
    p50, p99, p999 = np.percentile(a, [50, 99, 99.9])
    return {
        "n": int(a.size),
        "p50": round(float(p50), 2),
        "p99": round(float(p99), 2),
        "p99.9": round(float(p999), 2),
        "max": round(float(a.max()), 2),
        "mean": round(float(a.mean()), 2),
    }


def wait_until(deadline: float) -> float:
    """Sleep until ~200 µs before ``deadline`` (perf_counter), then spin; returns the time
    seen on leaving (a clock read is a real syscall, ~30 µs, inside the UML guest)."""
    perf = time.perf_counter
    now = perf()
    rest = deadline - now - SPIN_S
    if rest > 0:
        time.sleep(rest)
        now = perf()
    while now < deadline:
        now = perf()
    return now


def plant_exit_status(report: TimingReport, stop: StopFlag) -> int:
    """A plant process's exit status once its files are written: a bus that failed is said in
    one line and exits 1 (the ticks run so far are saved); else the stop signal's, or 0.
    The built-in and the FMU plant end the same way."""
    if report.bus_error:
        print(f"plant: error: {report.bus_error}; the ticks run so far are saved", flush=True)
        return stop.exit_code(otherwise=1)
    return stop.exit_code()


class SendCounts(Protocol):
    """What ``send_or_lose`` books a lost frame in: PlantLoop's and MapLoop's counters."""

    codec: Codec
    sent: dict[str, int]
    evidence: Evidence


def send_or_lose(bus: can.BusABC, loop: SendCounts, msg: can.Message, k: int) -> None:
    """``bus.send``; a full transmit queue on a timed bus (ENOBUFS) loses the frame, as on
    SocketCAN: it is not counted as sent, it is evidence, and the loop goes on. ``loop`` is a
    PlantLoop or the map-driven MapLoop (both have ``codec``, ``sent`` and ``evidence``)."""
    try:
        bus.send(msg)
    except can.CanOperationError as exc:
        if exc.error_code != errno.ENOBUFS:
            raise
        name = loop.codec.db.get_message_by_frame_id(msg.arbitration_id).name
        if loop.sent.get(name, 0) > 0:  # counted when made: the capture expects no copy now
            loop.sent[name] -= 1
        loop.evidence.add(f"wire:enobufs:{name}", k)


def handshake(loop: PlantLoop, bus: can.BusABC, timeout_s: float) -> None:
    """Send RIG_Status(init) until an ECU answers with a valid ECU_Status (or time out)."""
    ecu_status = loop.codec[loop.names.ecu_status]
    deadline = time.monotonic() + timeout_s
    while True:
        send_or_lose(bus, loop, loop.status_message(0, loop.states["init"]), 0)
        until = time.monotonic() + HANDSHAKE_PERIOD_S
        while (remaining := until - time.monotonic()) > 0:
            msg = bus.recv(timeout=remaining)
            if msg is None:
                break
            if msg.arbitration_id == ecu_status.frame_id and not msg.is_extended_id:
                status, _ = ecu_status.decode(msg.data)
                if status not in (E2EStatus.CRC_ERROR, E2EStatus.WRONG_LENGTH):
                    ecu_status.reset_rx()  # any intact ECU_Status: an ECU is listening
                    return
        if time.monotonic() > deadline:
            raise RigError(
                f"no ECU answered on the bus within {timeout_s:.0f} s: start `ecu run` with the"
                " same --bus, or pass --wait-ecu 0 to run without waiting"
            )


def _nothing(_k: int) -> None:
    pass


def run_plant(
    loop: PlantLoop,
    bus: can.BusABC,
    *,
    should_stop: Callable[[], bool] = lambda: False,
    on_tick: Callable[[int], None] | None = None,
    off_path: Callable[[int], None] | None = None,
    report: TimingReport | None = None,
) -> TimingReport:
    """Run every tick of ``loop`` over ``bus``; returns the timing report (``report``, if
    given, is filled in as the run goes, e.g. for ``on_tick`` to read). ``on_tick(k)`` runs
    right after tick k; ``off_path(k)`` is tick k's work that must not delay the frames (a
    record chunk): in lockstep it runs once tick k+1's frames are sent, while the ECU answers
    them (the last one after the loop); in real time right after ``on_tick``, as the tick's
    answer window is the budget's."""
    n, dt = loop.n_ticks, loop.dt
    realtime = loop.mode == "realtime"
    rep = report if report is not None else TimingReport(mode=loop.mode, ticks_planned=n)
    lateness, latency, wall_time = rep.lateness_us, rep.latency_us, rep.wall_time
    recv, offer, perf = bus.recv, loop.offer, time.perf_counter
    after_send = loop.after_send
    tick_done = on_tick if on_tick is not None else _nothing
    deferred = off_path if off_path is not None else _nothing
    done = -1  # lockstep: the tick whose ``off_path`` is due after the next tick's sends
    budget = REALTIME_ANSWER_BUDGET * dt
    cpu0 = time.process_time()
    start = perf()
    # Epoch time from perf_counter without another clock read per tick (receive timestamps of
    # python-can messages are epoch seconds: kernel SO_TIMESTAMP on vcan, the server's on rigbus).
    epoch0 = time.time() - perf()
    t0 = start + 0.002  # first deadline: a little ahead, so tick 0 is not late by set-up
    k = 0
    # True after a tick that saw no actuator frame at all (an ECU that may be gone): the next
    # ticks wait only briefly, so a dead ECU costs little wall time. A late answer means the
    # ECU is alive but behind: then the plant waits for it again.
    degraded = False
    try:
        for k in range(n):
            if should_stop():
                rep.interrupted = True
                break
            late = False
            if realtime:
                deadline = t0 + k * dt
                now = wait_until(deadline)
                lag = now - deadline
                lateness.append(lag * 1e6)
                wall_time.append(epoch0 + now)
                late = lag > LATE_THRESHOLD_S
                if lag >= dt:
                    rep.overruns += 1
                # a late (catching-up) tick still gives the ECU its budget to answer
                answer_by = max(deadline, now) + budget
            else:
                now = perf()
                answer_by = now + (DEGRADED_WAIT_S if degraded else LOCKSTEP_ANSWER_TIMEOUT_S)
            plan = loop.begin_tick(k, late=late)
            for msg in plan.frames:
                send_or_lose(bus, loop, msg, k)
            # what need not delay the frames, done while the ECU answers them: the timed
            # wire's bookkeeping, and the last tick's record chunk (every 250 ticks)
            after_send()
            if done >= 0:
                deferred(done)
                done = -1
            if not plan.expect_answer:
                answer_by = min(answer_by, now + (budget if realtime else DEGRADED_WAIT_S))
            fresh = seen = False
            remaining = answer_by - perf()
            while remaining > 0:
                got = recv(timeout=remaining)
                if got is None:
                    break
                outcome = offer(got, k)
                seen = seen or outcome is not Offer.IGNORED
                if outcome is Offer.FRESH:
                    fresh = True
                    # answer's receive timestamp - tick start: sensor-to-actuator latency
                    latency.append((got.timestamp - epoch0 - now) * 1e6)
                    break
                if outcome.ends_wait:
                    break  # the answer came but is unusable: hold the last command
                remaining = answer_by - perf()
            # only a tick that saw no actuator frame at all makes the next ones wait briefly
            degraded = plan.expect_answer and not seen
            loop.finish_tick(k, fresh)
            tick_done(k)
            if realtime:
                deferred(k)
            else:
                done = k
        else:
            k = n
        for msg in loop.end_messages():
            send_or_lose(bus, loop, msg, k)
    except can.CanError as exc:
        # the bus went away (a crashed server, a dead adapter): stop here and report it; the
        # plant process still saves what it ran (docs/health.md: the run is incomplete)
        rep.bus_error = f"bus failed at tick {k}: {exc}"
    if done >= 0:
        deferred(done)
    rep.ticks_run = len(loop.rows)
    rep.wall_s = perf() - start
    rep.cpu_s = time.process_time() - cpu0
    return rep
