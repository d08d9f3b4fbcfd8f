"""SocketCAN with the kernel's integer timestamp kept, so candump-style output is byte-exact.

python-can 4.6.1 (``can/interfaces/socketcan/socketcan.py``, ``capture_message``) reads the
kernel's ``SO_TIMESTAMPNS`` timespec and hands it on as ``seconds + nanoseconds * 1e-9``. Near
1.7e9 s a float64 resolves only 2**-22 s (238 ns), so the microsecond candump prints (the kernel
truncates the same nanoseconds to a ``timeval``) can no longer be told from the float whenever
it lies within ~120 ns of a microsecond boundary. ``KernelBus`` is python-can's bus with one
change: each message's ``timestamp`` is a ``KernelTime``, the same float that also carries the
kernel's integer nanoseconds (``.ns``), which ``rig.monitor.candump.timeval_of`` uses.

``busy_poll_us`` spins on the socket before a blocking receive waits, as the rigbus bus does
(``rig.bus.busypoll``).

It also counts the socket's drops: ``SO_RXQ_OVFL`` is switched on, and ``dropped`` is the
kernel's drop total of this socket (frames lost on its full receive queue) as the last
received frame carried it, like the rigbus bus's ``dropped`` and candump's DROPCOUNT.
"""

from __future__ import annotations

import select
import socket
import struct
from typing import Any

import can
from can.interfaces.socketcan import SocketcanBus
from can.interfaces.socketcan.constants import SO_TIMESTAMPNS
from can.interfaces.socketcan.socketcan import capture_message

from rig.bus import busypoll

#: ``struct timespec`` as the kernel hands it in the control message (python-can's layout).
_TIMESPEC = struct.Struct("@ll")
#: asm-generic/socket.h (x86, arm...): a u32 drop count in the ancillary data of each frame
#: received after drops. The socket module has no name for it.
SO_RXQ_OVFL = 40
_U32 = struct.Struct("=I")


class KernelTime(float):
    """A python-can timestamp (float seconds) that also holds the kernel's integer ``ns``."""

    ns: int

    def __new__(cls, seconds: float, ns: int) -> KernelTime:
        obj = super().__new__(cls, seconds)
        obj.ns = ns
        return obj

    def __reduce__(self) -> tuple[Any, ...]:
        return (KernelTime, (float(self), self.ns))


class _StampTap:
    """The bus socket as ``capture_message`` sees it: ``recvmsg`` also keeps the timespec."""

    __slots__ = ("sock", "ns", "drops")

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.ns: int | None = None
        self.drops: int | None = None

    def recvmsg(self, bufsize: int, ancbufsize: int = 0) -> Any:
        # room for the drop count too; python-can is handed the timestamp alone (it wants one)
        data, ancillary, flags, addr = self.sock.recvmsg(
            bufsize, ancbufsize + socket.CMSG_SPACE(_U32.size)
        )
        self.ns = None
        kept = []
        for level, kind, item in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                sec, nsec = _TIMESPEC.unpack_from(item)
                self.ns = sec * 1_000_000_000 + nsec
                kept.append((level, kind, item))
            elif level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(item) >= _U32.size:
                self.drops = _U32.unpack_from(item)[0]
            else:
                kept.append((level, kind, item))
        return data, kept, flags, addr


class KernelBus(SocketcanBus):
    """python-can's ``socketcan`` bus whose received timestamps are ``KernelTime``; the body of
    ``_recv_internal`` is python-can 4.6.1's, reading the socket through a ``_StampTap``.
    ``dropped``: the kernel's drop total of this socket (``SO_RXQ_OVFL``)."""

    _busy_s = 0.0  # s to spin before a blocking receive (busy_poll_us), 0: none

    def __init__(self, *args: Any, busy_poll_us: float = 0.0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._busy_s = max(0.0, float(busy_poll_us)) * 1e-6
        self.dropped = 0
        try:
            self.socket.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            self.counts_drops = True
        except OSError:
            self.counts_drops = False

    def _readable(self) -> bool:
        return bool(select.select([self.socket], [], [], 0)[0])

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._busy_s:
            found, timeout = busypoll.spin_first(self._busy_s, timeout, self._readable)
            timeout = 0 if found else timeout
        try:
            ready, _, _ = select.select([self.socket], [], [], timeout)
        except OSError as error:
            raise can.CanOperationError(
                f"Failed to receive: {error.strerror}", error.errno
            ) from error
        if not ready:
            return None, self._is_filtered
        tap = _StampTap(self.socket)
        msg = capture_message(tap, self.channel == "")  # type: ignore[arg-type]
        if msg is not None:
            if not msg.channel and self.channel:
                msg.channel = self.channel
            if tap.ns is not None:
                msg.timestamp = KernelTime(msg.timestamp, tap.ns)
        if tap.drops is not None:
            self.dropped = tap.drops
        return msg, self._is_filtered
