"""The launcher's bus capture: every frame on the bus, kept raw during the run, written as a
candump ``-L`` log, summarised per ID for the run summary and drawn into ``bus.rrd``."""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
from pathlib import Path
from typing import Any

import can

from rig.bus.spec import BusSpec, open_bus
from rig.comm.dbc import load_dbc
from rig.comm.frames import RIG_STATUS, SENSORS


def iface_name(spec: BusSpec) -> str:
    """The interface name in candump lines: ``vcan0``, or the rigbus channel's name."""
    channel = spec.channel or spec.interface
    return Path(channel).stem if "/" in channel else channel


#: Receive buffer asked for the capture socket: a whole run's frames if the capture falls
#: behind (the kernel drops silently on a full vcan socket; on the one-CPU UML guest it did).
CAPTURE_RCVBUF = 64 << 20
#: At most this long reading what the capture socket still holds after the run.
CAPTURE_DRAIN_S = 3.0
SO_RCVBUFFORCE = 33  # Linux: like SO_RCVBUF, past rmem_max (needs CAP_NET_ADMIN)


def enlarge_receive_buffer(bus: can.BusABC, size: int = CAPTURE_RCVBUF) -> int:
    """Grow the bus socket's receive buffer (forced when allowed); returns what it got."""
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError):
        return 0
    if fd < 0:
        return 0
    with socket.socket(fileno=os.dup(fd)) as s:
        try:
            s.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, size)
        except OSError:
            with contextlib.suppress(OSError):
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        return int(s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))


#: The capture hands its lines to the kernel at least this often (s of wall time), so a killed
#: launcher loses at most this much of the capture.
CAPTURE_FLUSH_S = 0.25


class BusCapture:
    """Every frame on the bus, written candump ``-L`` to ``path`` as it arrives (in batches of
    at most ``CAPTURE_FLUSH_S``), so the capture survives a launcher that dies."""

    def __init__(
        self,
        spec: BusSpec,
        db_path: Path,
        path: Path,
        *,
        status: tuple[str, str] | None = (RIG_STATUS, "SimTime"),
    ) -> None:
        """``status``: the (frame, signal) that carries the plant's simulated time, for the
        progress bar (a rig map names its own: rig.run.fmu_launch)."""
        from rig.monitor.candump import format_log

        self.spec = spec
        self.path = path
        self.bus = open_bus(str(spec), fd=True)
        enlarge_receive_buffer(self.bus)
        self.sim_time = 0.0
        self.count = 0
        self._format = format_log
        self._iface = iface_name(spec)
        self._out = open(path, "w", encoding="ascii")
        self._pending: list[str] = []
        self._flushed = time.monotonic()
        self._stop = threading.Event()
        db = load_dbc(db_path)
        self._rig_status = db.get_message_by_name(status[0]) if status else None
        self._time_signal = status[1] if status else ""
        self._thread = threading.Thread(target=self._run, name="capture", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _take(self, msg: can.Message) -> None:
        self._pending.append(self._format(msg, self._iface))
        self.count += 1
        now = time.monotonic()
        if now - self._flushed >= CAPTURE_FLUSH_S:
            self._flush(now)

    def _flush(self, now: float) -> None:
        if self._pending:
            self._out.write("\n".join(self._pending) + "\n")
            self._out.flush()
            self._pending.clear()
        self._flushed = now

    def _run(self) -> None:
        recv, take = self.bus.recv, self._take
        status = self._rig_status
        status_id = status.frame_id if status is not None else -1
        while not self._stop.is_set():
            try:
                msg = recv(timeout=0.1)
            except can.CanError:
                return
            if msg is None:
                self._flush(time.monotonic())
                continue
            take(msg)
            if status is not None and msg.arbitration_id == status_id:
                if len(msg.data) == status.length:
                    # the simulated time for the progress bar (100 Hz: cantools is cheap enough)
                    values = status.decode(bytes(msg.data), decode_choices=False)
                    self.sim_time = float(values[self._time_signal])  # type: ignore[call-overload, arg-type]

    def stop(self) -> None:
        """Read what is still queued (the processes have ended), then close. Bounded: other
        senders may keep the bus busy (a shared vcan0)."""
        self._stop.set()
        if self._thread.ident is not None:  # it ran: read what is still queued
            self._thread.join(2.0)
            until = time.monotonic() + CAPTURE_DRAIN_S
            try:
                while time.monotonic() < until and (msg := self.bus.recv(timeout=0.2)):
                    self._take(msg)
            except can.CanError:
                pass
        self._flush(time.monotonic())
        self._out.close()
        self.bus.shutdown()


def read_capture(path: Path) -> list[can.Message]:
    """The frames of a candump ``-L`` capture (python-can's reader of that format); a line cut
    short by a killed writer ends the list."""
    if not path.is_file():
        return []
    frames: list[can.Message] = []
    try:
        for msg in can.io.CanutilsLogReader(str(path)):
            frames.append(msg)
    except (ValueError, IndexError):
        pass
    return frames


def bus_section(
    frames: list[can.Message], spec: str, db_path: Path, *, sensors_name: str = SENSORS
) -> dict[str, Any]:
    """The summary's ``bus`` section of a capture: per-ID rates, cycle times and E2E."""
    from rig.monitor.stats import BusStats

    stats = BusStats(load_dbc(db_path))
    for msg in frames:
        stats.add(msg)
    ids = {}
    for row in stats.rows():
        ids[row.label] = {
            "name": row.name,
            "count": row.count,
            "rate_hz": round(row.rate_hz, 2),
            "mean_cycle_ms": round(row.mean_cycle * 1e3, 4),
            "worst_cycle_ms": round(row.worst_cycle * 1e3, 4),
            "e2e_errors": {k.name: n for k, n in row.e2e.items()},
        }
    sensors = load_dbc(db_path).get_message_by_name(sensors_name)
    return {
        "spec": spec,
        "frames": stats.frames,
        "sensor_frames": sum(1 for m in frames if m.arbitration_id == sensors.frame_id),
        "load_percent_wall": round(stats.load_percent(), 3),
        "ids": ids,
        "e2e_errors": sum(r.e2e_errors for r in stats.rows()),
        # by DBC name, for the health rules (rig.run.health): who sent how many, E2E seen
        "frames_by_name": {r.name: r.count for r in stats.rows() if r.name},
        "unknown_ids": {r.label: r.count for r in stats.rows() if not r.name},
        "e2e_by_name": {
            r.name: {k.name: n for k, n in r.e2e.items()} for r in stats.rows() if r.e2e
        },
    }


def log_cycle_times(
    rec: Any, frames: list[can.Message], dt: float, db_path: Path,
    sensors_tick: tuple[str, str] = (SENSORS, "Tick"),
) -> None:  # fmt: skip
    """Mean wall-clock period of every frame ID per 100 ms of simulated time (bus panel);
    simulated time from ``sensors_tick``, the sensor frame and its tick signal."""
    db = load_dbc(db_path)
    names = {m.frame_id: m.name for m in db.messages}
    sensors = db.get_message_by_name(sensors_tick[0])
    tick = 0
    last_seen: dict[int, float] = {}
    periods: dict[str, list[float]] = {}
    window = round(0.1 / dt)
    next_flush = window
    for msg in frames:
        if msg.arbitration_id == sensors.frame_id and len(msg.data) == sensors.length:
            tick = int(sensors.decode(bytes(msg.data), decode_choices=False)[sensors_tick[1]])  # type: ignore[call-overload, arg-type]
        prev = last_seen.get(msg.arbitration_id)
        last_seen[msg.arbitration_id] = msg.timestamp
        if prev is not None:
            name = names.get(msg.arbitration_id, f"0x{msg.arbitration_id:X}")
            periods.setdefault(name, []).append((msg.timestamp - prev) * 1e3)
        if tick >= next_flush:
            rec.bus(tick, cycle_ms={k: sum(v) / len(v) for k, v in periods.items() if v})
            periods = {}
            next_flush = tick + window
