"""The launcher's bus capture: every frame on the bus, kept raw during the run, written as a
candump ``-L`` log, summarised per ID for the run summary and drawn into ``bus.rrd``.

On rigbus the server writes it (``ServerCapture``: the launcher opens the files and hands them
over, rig.bus.capture_writer), so it cannot fall behind the bus; elsewhere (vcan0, any other
python-can bus) a client of the launcher reads every frame (``BusCapture``) and counts what its
socket dropped (``SO_RXQ_OVFL`` on vcan). Either writes ``capture.clients.json`` beside the
capture: the bus clients and their drops, for the summary (``clients_section``).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import can

from rig.bus.spec import RECEIVE_NOTHING, BusSpec, open_bus
from rig.comm.dbc import load_dbc
from rig.comm.frames import RIG_STATUS, SENSORS
from rig.run.folder import CAPTURE_CLIENTS
from rig.run.progress import SimTime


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
    own = getattr(bus, "socket", None)  # rigbus: its fileno() is an epoll set, not the socket
    if isinstance(own, socket.socket):
        return _grow(own, size)
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError):
        return 0
    if fd < 0:
        return 0
    dup = os.dup(fd)
    try:
        sock = socket.socket(fileno=dup)
    except OSError:  # not a socket itself (rigbus's fileno is an epoll set)
        os.close(dup)
        return 0
    with sock as s:
        return _grow(s, size)


def _grow(s: socket.socket, size: int) -> int:
    try:
        s.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, size)
    except OSError:
        with contextlib.suppress(OSError):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    return int(s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))


#: The capture hands its lines to the kernel at least this often (s of wall time), so a killed
#: launcher loses at most this much of the capture.
CAPTURE_FLUSH_S = 0.25


def clients_path(capture: Path) -> Path:
    """The client stats file beside a capture."""
    return capture.with_name(CAPTURE_CLIENTS)


def _open_out(path: Path, flags: int) -> int:
    """A file of the run folder, opened for the capture (never through a symlink)."""
    return os.open(path, flags | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)


class _Capture:
    """What both captures share: the bus they listen on and the plant's simulated time off
    its status frame (for the progress bar)."""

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
        self.spec = spec
        self.path = path
        self.bus = open_bus(str(spec), fd=True)
        self._time = SimTime(db_path, status)

    @property
    def sim_time(self) -> float:
        return self._time.sim_time


class ServerCapture(_Capture):
    """rigbus: the server writes every frame it fans out to ``path`` (and the clients' drops
    beside it); this bus only asks for it and receives nothing. The progress bar's simulated
    time comes from the newest status frame the server has written to the capture, read on
    from where the bar last looked when it asks (ten times a second): taking every status
    frame off the bus woke the launcher on a rig CPU 700 times a second in lockstep and cost
    the run 8 % of its ticks (docs/machine.md, "Timing").
    The server ends the recording when this bus disconnects, so a killed launcher leaves a
    closed capture behind."""

    #: The progress bar reads what the server wrote since it last looked, at most this much
    #: (more, after a flood: only the last ``TAIL_BYTES``, where the newest status frame is).
    MAX_READ = 1 << 20
    TAIL_BYTES = 1 << 16

    def __init__(
        self,
        spec: BusSpec,
        db_path: Path,
        path: Path,
        *,
        status: tuple[str, str] | None = (RIG_STATUS, "SimTime"),
    ) -> None:
        super().__init__(spec, db_path, path, status=status)
        self._recording = False
        self._read_to = 0  # bytes of the capture the progress bar has looked at
        self._partial = b""  # ... and the unfinished line at their end

    def start(self) -> None:
        """Recording from now on (returns once the server records); no frame reaches this
        bus after that."""
        fds = [_open_out(self.path, os.O_WRONLY), _open_out(clients_path(self.path), os.O_RDWR)]
        try:
            self.bus.record(fds[0], iface_name(self.spec), fds[1])  # type: ignore[attr-defined]
        finally:
            for fd in fds:
                os.close(fd)  # the server holds its own copies
        self._recording = True
        self.bus.set_filters(RECEIVE_NOTHING)

    @property
    def sim_time(self) -> float:
        """The newest status frame's simulated time the server has written to the capture."""
        try:
            with open(self.path, "rb") as f:
                end = f.seek(0, os.SEEK_END)
                start = self._read_to
                if end - start > self.MAX_READ:  # a flood: its tail is enough
                    start, self._partial = end - self.TAIL_BYTES, b""
                f.seek(start)
                text = self._partial + f.read(end - start)
        except OSError:
            return self._time.sim_time
        self._read_to = end
        cut = text.rfind(b"\n") + 1
        self._partial = text[cut:]
        self._time.see_log_tail(text[:cut])
        return self._time.sim_time

    def stop(self) -> None:
        """End the recording: returns once the server wrote and closed the files."""
        if self._recording:
            with contextlib.suppress(can.CanError):  # a killed server: what it flushed stays
                self.bus.stop_recording()  # type: ignore[attr-defined]
        self.bus.shutdown()


def open_capture(
    spec: BusSpec,
    db_path: Path,
    path: Path,
    *,
    status: tuple[str, str] | None = (RIG_STATUS, "SimTime"),
) -> ServerCapture | BusCapture:
    """The capture of a run on ``spec``: written by the rigbus server where it can (a Unix
    socket), else by a bus client of the launcher."""
    if spec.interface == "rigbus" and not (spec.channel or "").startswith("tcp:"):
        return ServerCapture(spec, db_path, path, status=status)
    return BusCapture(spec, db_path, path, status=status)


class BusCapture(_Capture):
    """Every frame on the bus, written candump ``-L`` to ``path`` as it arrives (in batches of
    at most ``CAPTURE_FLUSH_S``), so the capture survives a launcher that dies. Its socket's
    drops (``SO_RXQ_OVFL`` on vcan: ``KernelBus.dropped``) go to ``capture.clients.json``. A
    thread of the launcher reads the bus (``_run``)."""

    def __init__(
        self,
        spec: BusSpec,
        db_path: Path,
        path: Path,
        *,
        status: tuple[str, str] | None = (RIG_STATUS, "SimTime"),
    ) -> None:
        from rig.monitor.candump import format_log

        super().__init__(spec, db_path, path, status=status)
        enlarge_receive_buffer(self.bus)
        self.count = 0
        self._dropped_written: int | None = None
        self._format = format_log
        self._iface = iface_name(spec)
        self._out = open(path, "w", encoding="ascii")
        self._pending: list[str] = []
        self._flushed = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="capture", daemon=True)

    def start(self) -> None:
        self._write_clients()
        self._thread.start()

    def _write_clients(self, complete: bool = False) -> None:
        """The capture's own row, when its bus counts drops (rig.bus.socketcan)."""
        dropped = getattr(self.bus, "dropped", None)
        if dropped is None or (dropped == self._dropped_written and not complete):
            return
        self._dropped_written = dropped
        row = {"id": 0, "name": "capture", "role": "capture", "pid": os.getpid(),
               "sent": 0, "dropped": int(dropped), "connected": not complete}  # fmt: skip
        doc = {"iface": self._iface, "frames": self.count, "complete": complete,
               "clients": [row]}  # fmt: skip
        with contextlib.suppress(OSError):
            clients_path(self.path).write_text(json.dumps(doc, indent=1) + "\n")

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
            self._write_clients()
        self._flushed = now

    def _run(self) -> None:
        recv, take, see = self.bus.recv, self._take, self._time.see
        while not self._stop.is_set():
            try:
                msg = recv(timeout=0.1)
            except can.CanError:
                return
            if msg is None:
                self._flush(time.monotonic())
                continue
            take(msg)
            see(msg)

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
        self._write_clients(complete=True)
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


def clients_section(doc: Mapping[str, Any], pids: Mapping[str, int]) -> list[dict[str, Any]]:
    """The summary's ``bus.clients``: every bus client of the capture's stats, named by its
    role (the launcher's ``pids``: plant, ecu, traffic, launcher) where the pid tells it; a
    second client of the same process gets its server name too (``launcher#4``)."""
    roles = {int(pid): role for role, pid in pids.items()}
    rows = [r for r in doc.get("clients", []) if isinstance(r, dict)]
    named: list[str] = []
    for row in rows:
        role = row.get("role") or roles.get(row.get("pid") or -1) or "client"
        named.append(str(role))
    out = []
    for row, role in zip(rows, named, strict=True):
        client = role if named.count(role) == 1 else f"{role}{row.get('name', '')}"
        out.append({"client": client, "name": row.get("name"), "pid": row.get("pid"),
                    "sent": int(row.get("sent", 0)),
                    "dropped": int(row.get("dropped", 0))})  # fmt: skip
    return out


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
