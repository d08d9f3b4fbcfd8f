"""The rigbus server's own capture: every frame it fans out, candump ``-L``, to a file a client
opened and handed over (``T_RECORD`` with ``SCM_RIGHTS``, docs/bus.md "The server's capture").

The server is the one component that sees every frame, in bus order, with its receive stamp:
recording there cannot fall behind the bus (a capture client can: its queue fills like any
slow reader's) and costs no extra process or wake-up. The server's loop only appends the
stamped packet; lines are formatted and written in batches at most ``FLUSH_S`` apart, so a
killed launcher or plant leaves the capture on disk and a killed server loses at most its last
batch. The lines are those of ``rig.monitor.candump.format_log`` byte for byte (that module
sits above the bus layer; ``tests/test_server_capture.py`` holds the two against each other).

Beside the capture, an optional stats file holds every client seen while recording (id, pid,
frames sent, frames dropped as a slow reader) and, on a timed server, the wire's counters
(frames, refusals, late deliveries, arbitration losses by ID), rewritten at each flush: the
launcher names the clients by pid and the run's health judges their drops (docs/health.md).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import math
import os
import stat
import time
from collections.abc import Callable, Iterable
from decimal import ROUND_FLOOR, Decimal
from typing import Any

from rig.bus import protocol as p

LOG = logging.getLogger(__name__)

#: Lines reach the kernel at least this often (s of wall time): what a killed server loses.
FLUSH_S = 0.25
#: ... or once this many frames wait (bounds the memory of a flood: ~0.1 s at 64k frames/s).
FLUSH_FRAMES = 8192
#: Lines formatted at a time when the server has nothing else to do (``format_some``): ~6 µs,
#: the most a frame that arrives meanwhile waits. Formatting a flush's 0.25 s of frames at
#: once held the server for 8.5 ms, and a lockstep run with it (docs/machine.md, "Timing").
FORMAT_BATCH = 4

_CAN_ERR_FLAG = 0x20000000
_CAN_ERR_MASK = 0x1FFFFFFF
_CAN_EFF_MASK = 0x1FFFFFFF
_CAN_SFF_MASK = 0x7FF
_CANFD_FDF = 0x04  # what current kernels set on every FD frame (rig.monitor.candump)

#: A client's row in the stats file.
ClientRow = dict[str, Any]


def timeval(ts: float) -> tuple[int, int]:
    """``rig.monitor.candump.timeval_of`` of a float: the shortest decimal of the float
    (``repr``) truncated to 1 µs; read off the string, which is that decimal exactly."""
    text = repr(ts)
    if ts >= 0 and "e" not in text and "n" not in text:
        whole, _, frac = text.partition(".")
        return int(whole), int((frac + "000000")[:6])
    usec = int((Decimal(text) * 1_000_000).to_integral_value(ROUND_FLOOR))
    sec, micro = divmod(usec, 1_000_000)
    return sec, micro


def frame_text(packet: bytes) -> str:
    """lib.c ``sprint_canframe`` of a T_FRAME packet (``rig.monitor.candump.sprint_canframe``)."""
    _t, flags, dlc, payload_len, arb, _ts = p.HEADER.unpack_from(packet)
    return _frame_text(packet, flags, dlc, payload_len, arb)


def _frame_text(packet: bytes, flags: int, dlc: int, payload_len: int, arb: int) -> str:
    if flags & p.F_ERROR:
        out = f"{(arb & _CAN_ERR_MASK) | _CAN_ERR_FLAG:08X}#"
    elif flags & p.F_EXTENDED:
        out = f"{arb & _CAN_EFF_MASK:08X}#"
    else:
        out = f"{arb & _CAN_SFF_MASK:03X}#"
    if flags & p.F_FD:
        fd_flags = _CANFD_FDF | (1 if flags & p.F_BRS else 0) | (2 if flags & p.F_ESI else 0)
        data = packet[p.HEADER_SIZE : p.HEADER_SIZE + min(payload_len, 64)]
        return f"{out}#{fd_flags:X}{data.hex().upper()}"
    if flags & p.F_REMOTE:
        length = min(dlc, 8)
        return out + "R" + (f"{length:X}" if length else "")
    return out + packet[p.HEADER_SIZE : p.HEADER_SIZE + min(payload_len, 8)].hex().upper()


def format_line(packet: bytes, iface: str) -> str:
    """One ``candump -L`` line of a stamped T_FRAME packet, without the newline. Formatted in
    the server's loop at every flush, so kept lean (1.4-1.6 µs a line, was 1.9-2.1): the
    header unpacked once, the usual stamp cut from its shortest decimal as text (``timeval``'s
    rule without the ints)."""
    _t, flags, dlc, payload_len, arb, ts = p.HEADER.unpack_from(packet)
    text = repr(ts)
    if ts >= 0 and "e" not in text and "n" not in text:
        whole, _, frac = text.partition(".")
        stamp = f"({whole:0>10}.{(frac + '000000')[:6]})"
    else:
        sec, usec = timeval(ts)
        stamp = f"({sec:010d}.{usec:06d})"
    return f"{stamp} {iface} {_frame_text(packet, flags, dlc, payload_len, arb)}"


def check_writable(fd: int) -> str | None:
    """Why a handed-over descriptor cannot take the capture, or None."""
    try:
        st = os.fstat(fd)
        mode = fcntl.fcntl(fd, fcntl.F_GETFL) & os.O_ACCMODE
    except OSError as exc:
        return f"bad descriptor ({exc.strerror})"
    if not (stat.S_ISREG(st.st_mode) or stat.S_ISFIFO(st.st_mode)):
        return "not a regular file or a pipe"
    if mode not in (os.O_WRONLY, os.O_RDWR):
        return "not open for writing"
    return None


class CaptureWriter:
    """One recording: the capture descriptor, its optional stats descriptor (both owned: closed
    by ``close``), and the frames not yet written."""

    def __init__(
        self,
        owner: int,
        fd: int,
        iface: str,
        stats_fd: int | None = None,
        wire: Callable[[], dict[str, Any] | None] | None = None,
    ) -> None:
        self.owner = owner  # the id of the client that asked for it; it ends with that client
        self.fd = fd
        self.stats_fd = stats_fd
        self.wire = wire  # the timed wire's counters (rig.bus.pacer.PacerStats.to_dict)
        #: ... when this recording began: a server outlives runs, the file counts this one's
        self._wire0 = wire() if wire is not None else None
        self.iface = iface
        self.frames = 0
        self.broken: str | None = None
        self._pending: list[bytes] = []  # frames not yet formatted, oldest first
        self._lines: list[str] = []  # ... formatted, not yet written (older than _pending)
        self._clients: dict[int, ClientRow] = {}
        self._last_flush = time.monotonic()
        self._stats_text = ""

    def add(self, packet: bytes) -> None:
        self._pending.append(packet)
        if len(self._pending) + len(self._lines) >= FLUSH_FRAMES:
            self.flush_lines()

    def due(self) -> float:
        """time.monotonic() by which the next flush is due."""
        return self._last_flush + FLUSH_S

    @property
    def unformatted(self) -> int:
        """Frames waiting to be formatted (none once the capture broke: nothing is written)."""
        return len(self._pending) if self.broken is None else 0

    def format_some(self, n: int) -> None:
        """Format the oldest ``n`` waiting frames now (written at the next flush)."""
        if self.broken is not None:
            return
        batch = self._pending[:n]
        del self._pending[:n]
        iface = self.iface
        self._lines.extend(format_line(pk, iface) + "\n" for pk in batch)

    def flush_lines(self) -> None:
        lines, self._lines = self._lines, []
        pending, self._pending = self._pending, []
        if (lines or pending) and self.broken is None:
            iface = self.iface
            lines.extend(format_line(pk, iface) + "\n" for pk in pending)
            self.frames += len(lines)
            self._write("".join(lines).encode("ascii"))

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self.fd, view) :]
            except InterruptedError:
                continue
            except OSError as exc:  # a full disk, a closed pipe: log once, keep serving the bus
                if exc.errno == errno.EAGAIN:
                    continue
                self.broken = exc.strerror or str(exc)
                LOG.warning("capture to descriptor %d stopped: %s", self.fd, self.broken)
                return

    def flush(self, rows: Iterable[ClientRow]) -> None:
        """Write the waiting lines, then the stats (only when they changed)."""
        self.flush_lines()
        self._last_flush = time.monotonic()
        for row in rows:
            self.note(row)
        self._write_stats(complete=False)

    def note(self, row: ClientRow) -> None:
        """A client's latest counters (also kept after it disconnects)."""
        self._clients[int(row["id"])] = row

    def _write_stats(self, *, complete: bool) -> None:
        if self.stats_fd is None:
            return
        doc = {
            "iface": self.iface,
            "frames": self.frames + len(self._lines) + len(self._pending),
            "complete": complete,
            "broken": self.broken,
            "clients": [self._clients[k] for k in sorted(self._clients)],
        }
        wire = self.wire() if self.wire is not None else None
        if wire is not None:
            doc["wire"] = counted_since(wire, self._wire0)
        text = json.dumps(doc, indent=1) + "\n"
        if text == self._stats_text:
            return
        self._stats_text = text
        data = text.encode()
        with contextlib.suppress(OSError):
            os.pwrite(self.stats_fd, data, 0)
            os.ftruncate(self.stats_fd, len(data))

    def close(self, rows: Iterable[ClientRow]) -> None:
        """Write everything, mark the stats complete, close both descriptors."""
        self.flush_lines()
        for row in rows:
            self.note(row)
        self._write_stats(complete=True)
        for fd in (self.fd, self.stats_fd):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)


def counted_since(now: dict[str, Any], base: dict[str, Any] | None) -> dict[str, Any]:
    """The counters of ``now`` (``PacerStats.to_dict``) less those of ``base``."""
    if base is None:
        return now
    out = {k: v - base.get(k, 0) if type(v) is int else v for k, v in now.items()}
    before = base.get("arbitration_losses", {})
    losses = {k: n - before.get(k, 0) for k, n in now.get("arbitration_losses", {}).items()}
    out["arbitration_losses"] = {k: n for k, n in losses.items() if n}
    return out


class Recorders:
    """The server's recordings (usually none or one). ``rows`` gives the current clients'
    counters; the server calls ``add`` per frame and ``tick`` once per loop."""

    def __init__(
        self,
        rows: Callable[[], list[ClientRow]],
        wire: Callable[[], dict[str, Any] | None] | None = None,
    ) -> None:
        self._rows = rows
        self._wire = wire
        self.writers: list[CaptureWriter] = []
        #: time.monotonic() of the earliest flush due (inf: no recording): the server's loop
        #: compares it once per pass instead of asking every writer
        self.next_due = math.inf

    def _update_due(self) -> None:
        self.next_due = min((w.due() for w in self.writers), default=math.inf)

    def start(self, owner: int, iface: str, fds: list[int]) -> str | None:
        """Record for client ``owner`` into ``fds`` (capture, stats); why not, or None. The
        descriptors are owned from here on: closed on refusal too."""
        reason = None
        if not fds or len(fds) > p.RECORD_MAX_FDS:
            reason = f"{len(fds)} descriptors (want 1 or {p.RECORD_MAX_FDS}: capture, stats)"
        elif not iface or not iface.isprintable() or " " in iface:
            reason = f"bad interface name {iface!r}"
        elif any(w.owner == owner for w in self.writers):
            reason = "this client already records"
        else:
            reason = next((r for r in map(check_writable, fds) if r), None)
        if reason is not None:
            for fd in fds:
                with contextlib.suppress(OSError):
                    os.close(fd)
            return reason
        writer = CaptureWriter(owner, fds[0], iface, fds[1] if len(fds) > 1 else None,
                               self._wire)  # fmt: skip
        writer.flush(self._rows())
        self.writers.append(writer)
        self._update_due()
        return None

    def add(self, packet: bytes) -> None:
        for writer in self.writers:
            writer.add(packet)

    @property
    def unformatted(self) -> bool:
        """Some recording has frames waiting to be formatted."""
        return any(w.unformatted for w in self.writers)

    def format_some(self, n: int = FORMAT_BATCH) -> None:
        """Format up to ``n`` waiting frames of each recording: for the server's idle moments,
        so that a flush only writes."""
        for writer in self.writers:
            writer.format_some(n)

    def due(self) -> float | None:
        return self.next_due if self.writers else None

    def tick(self, now: float) -> None:
        if now < self.next_due:
            return
        for writer in self.writers:
            if now >= writer.due():
                writer.flush(self._rows())
        self._update_due()

    def client_left(self, row: ClientRow) -> None:
        """A client disconnected: keep its counters, end the recording it owned."""
        for writer in list(self.writers):
            writer.note(row)
            if writer.owner == row["id"]:
                self.stop(writer.owner)

    def stop(self, owner: int) -> bool:
        """End client ``owner``'s recording (flushed, closed); whether it had one."""
        for writer in list(self.writers):
            if writer.owner == owner:
                writer.close(self._rows())
                self.writers.remove(writer)  # after: the files are whole once it is gone
                self._update_due()
                return True
        return False

    def close(self) -> None:
        for writer in list(self.writers):
            self.stop(writer.owner)
