"""``rigbus``: the python-can interface of the user-space bus (``can.Bus(interface="rigbus")``).

A thin client of ``rig bus``: one socket, one packet per frame, timestamps from the server;
on a timed server a second, out-of-band status socket with its frames delivered and refused
(docs/bus.md, "The timed wire in real time"). ``fileno()`` is readable whenever ``recv`` may
have a frame, so selectors and python-can's asyncio Notifier wait on it directly.

Long module: one ``BusABC`` class (connect and hello, owner check, the lockstep receive path
with its precompiled filters, send with the timed wire's transmit queue); every part works
on the one socket, its read-ahead queue and the status socket.
"""

from __future__ import annotations

import array
import contextlib
import errno
import functools
import os
import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import can
from can import BusABC, CanProtocol
from can.typechecking import AutoDetectedConfig, CanFilters

from rig.bus import busypoll
from rig.bus import protocol as p
from rig.bus.server import server_running
from rig.errors import RigError

#: The head of a T_FRAME packet up to the arbitration ID (``protocol.HEADER`` without the time).
_ID_HEAD = struct.Struct("<BBBBI")
#: ``_accept`` when only python-can's own filter check has the filters' meaning.
_GENERAL = "python-can"
#: What ``RigBus.recv`` lets through: None everything; a set of (ID, extended) for full-mask
#: filters; the server's filter form (``protocol.filters_match``); or ``_GENERAL``.
_Accept = None | frozenset[tuple[int, bool]] | list[p.ServerFilter] | str
_FastAccept = None | frozenset[tuple[int, bool]] | list[p.ServerFilter]  # recv's own forms


def _accept_of(filters: CanFilters | None) -> _Accept:
    """``filters`` in the form ``RigBus.recv`` checks, with ``BusABC._matches_filters``'s
    meaning (a filter's ``extended`` key, where present, must equal the frame's flag)."""
    if not filters:
        return None
    if any(not isinstance(f.get("extended", False), bool) for f in filters):
        return _GENERAL  # e.g. extended=None: python-can never matches it; keep its check
    ids: set[tuple[int, bool]] = set()
    for f in filters:
        full = (1 << 29) - 1 if f.get("extended") else 0x7FF
        can_id, mask = f["can_id"], f["can_mask"]
        if "extended" not in f or mask & full != full or can_id & mask & ~full:
            return [
                (g["can_id"], g["can_mask"], 2 if g.get("extended") else int("extended" in g))
                for g in filters
            ]
        ids.add((can_id & full, bool(f["extended"])))
    return frozenset(ids)


class RigBus(BusABC):
    """A connection to a rigbus server.

    :param channel: ``rigbus0`` (a name in the runtime directory), a socket path, or
        ``tcp:[HOST:]PORT`` for a server started with ``rig bus --tcp PORT``.
    :param receive_own_messages: also receive this bus's own frames (``is_rx=False``), stamped
        by the server in bus order, like SocketCAN's ``recv_own_msgs``.
    :param fd: send and receive CAN FD frames (without it FD frames are neither, as on SocketCAN).
    :param server_filter: also hand the filters to the server so unwanted frames never wake
        this process (software filtering in ``BusABC`` stays on either way).
    :param connect_timeout: seconds to wait for the server's answer to the hello.
    :param token: the TCP listener's token (default: $CANRIG_BUS_TOKEN, docs/security.md).
    :param token_file: a file (mode 0600) holding it (default: $CANRIG_BUS_TOKEN_FILE).
    :param busy_poll_us: before a blocking ``recv`` waits, spin on the socket for up to this
        many µs (``rig.bus.busypoll``; 0: never). For a reader with a CPU to itself.

    A Unix socket must sit in a directory only its user can write, and the server must run
    as the same user (``SO_PEERCRED``): another user's server is refused, not talked to.

    On a timed server (``rig bus --wire timed``, rig.bus.pacer) the bus counts the frames its
    node still holds (sent, not yet delivered or refused, by the totals the server writes on
    the bus's status socket): a
    ``send`` with the mailbox and all ``txqueuelen`` places taken raises
    ``can.CanOperationError`` with ``error_code`` ENOBUFS and does not send that frame, as a
    SocketCAN write does; ``refused`` counts them. ``wire_info`` is what the server said of
    its wire.

    .. attribute:: dropped

        Frames the server dropped for this bus because it read too slowly (its queue was
        full), in total since it connected: ``SO_RXQ_OVFL`` of a vcan socket. The server
        says it before the next frame it can deliver, so after a ``recv`` it counts every
        drop before that frame (``rig dump`` prints candump's DROPCOUNT line from it).
    """

    #: Frames read while waiting for a record request's answer, kept for ``recv``; beyond this
    #: the oldest are lost, like a full socket receive buffer (a client that never reads).
    READ_AHEAD_LIMIT = 1000

    def __init__(
        self,
        channel: Any = None,
        can_filters: CanFilters | None = None,
        receive_own_messages: bool = False,
        fd: bool = False,
        server_filter: bool = True,
        connect_timeout: float = 2.0,
        token: str | bytes | None = None,
        token_file: str | None = None,
        busy_poll_us: float = 0.0,
        **kwargs: Any,
    ) -> None:
        try:
            self.address = p.resolve_channel(channel, create_dir=False)
            if self.address.path is not None:
                p.check_socket_dir(self.address.path)
                self._token = b""
            else:
                self._token = p.load_token(token, token_file) or b""
        except RigError as exc:
            raise can.CanInitializationError(str(exc)) from exc
        self.channel = p.DEFAULT_CHANNEL if channel in (None, "") else str(channel)
        self.channel_info = f"rigbus {self.address}"
        self.receive_own_messages = receive_own_messages
        self.fd = fd
        self._server_filter = server_filter
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20
        self._stream = self.address.path is None
        self._buf = bytearray(p.MAX_PACKET + 1)
        self._poll_first = False  # a read found the socket empty: wait before reading
        self._inbuf = bytearray()
        self._ahead: deque[bytes] = deque(maxlen=self.READ_AHEAD_LIMIT)
        self.refused = 0  # frames refused for a full transmit queue (ENOBUFS)
        self._unreported = 0  # refusals by the server (a backstop), not yet raised by a send
        #: timed wire: paced frames sent, and of them delivered or refused (the server's
        #: totals on the status socket); the difference is what this node holds
        self._sent = 0
        self._done = 0
        self._told = (0, 0)  # the last totals the server sent (mod 2**32)
        self._capacity = 0  # mailbox + txqueuelen; 0: not counted (an ideal wire, TCP)
        self._status: socket.socket | None = None  # our end of the status socket pair
        self._status_buf = bytearray(p.HEADER_SIZE + p.TXSTATUS_BODY.size + 1)
        self.wire_info: tuple[int, int, int, int] | None = None
        self.dropped = 0
        self._replies: list[bytes] = []  # T_RECORD answers read while waiting for frames
        self._ready: select.epoll | None = None  # fileno(): made on first use
        self._ready_fd = -1  # its eventfd: signalled while frames wait in the bus itself
        #: one reader of the socket at a time (recv, a record request) and of the status socket
        #: (senders): python-can's Notifier receives in a thread of its own
        self._rx_lock = threading.Lock()
        self._status_lock = threading.Lock()
        self._count_lock = threading.Lock()  # _sent, _done, refused, _unreported
        self._sock = self._connect(connect_timeout)
        self._poll = select.poll()
        self._poll.register(self._sock, select.POLLIN)
        self._busy_s = max(0.0, float(busy_poll_us)) * 1e-6
        self._readable = functools.partial(self._poll.poll, 0)
        self._accept: _Accept = None  # set by _apply_filters (BusABC.__init__ calls it)
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    def _connect(self, timeout: float) -> socket.socket:
        addr = self.address
        option = "" if self.channel == p.DEFAULT_CHANNEL else f" --channel {self.channel}"
        hint = f"start one with `rig bus{option}`"
        if addr.path is not None:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            target: Any = str(addr.path)
        else:
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            target = (addr.host, addr.port)
            hint = f"start one with `rig bus --tcp {addr.port}`"
        sock.settimeout(timeout)
        try:
            self._connect_retrying(sock, target, timeout)
            if self._stream:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            else:
                self._check_owner(sock)
            hello = p.encode_hello(
                receive_own=self.receive_own_messages, fd=self.fd, token=self._token,
                tx_confirm=not self._stream,
            )  # fmt: skip
            if self._stream:
                sock.sendall(hello)
            else:  # with the server's end of our status socket (OPT_TX_CONFIRM)
                mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
                self._status = mine
                try:
                    rights = array.array("i", [theirs.fileno()]).tobytes()
                    sock.sendmsg([hello], [(socket.SOL_SOCKET, socket.SCM_RIGHTS, rights)])
                finally:
                    theirs.close()
            welcome = self._read_blocking(sock)
        except (FileNotFoundError, ConnectionRefusedError) as exc:
            sock.close()
            raise can.CanInitializationError(
                f"no rigbus server at {addr} ({exc.strerror}); {hint}"
            ) from exc
        except BlockingIOError as exc:
            sock.close()
            raise can.CanInitializationError(
                f"rigbus server at {addr} is busy: its connection backlog stayed full for"
                f" {timeout:g} s (a flood of connections?); try again"
            ) from exc
        except (OSError, EOFError) as exc:
            sock.close()
            raise can.CanInitializationError(
                f"rigbus server at {addr} did not answer the hello ({exc or 'closed'}); is it a"
                f" `rig bus` server? {hint}"
            ) from exc
        try:
            ptype, *_ = p.HEADER.unpack_from(welcome)
            magic, version, status, cid = p.WELCOME_BODY.unpack_from(welcome, p.HEADER_SIZE)
        except Exception as exc:
            sock.close()
            raise can.CanInitializationError(f"{addr} is not a rigbus server") from exc
        if ptype != p.T_HELLO or magic != p.MAGIC:
            sock.close()
            raise can.CanInitializationError(f"{addr} is not a rigbus server")
        if status == p.WELCOME_BAD_TOKEN:
            sock.close()
            why = "a wrong token" if self._token else "no token"
            raise can.CanInitializationError(
                f"rigbus server at {addr} refused {why}: set {p.TOKEN_ENV} (or"
                f" {p.TOKEN_FILE_ENV}) to the token its `rig bus --tcp` was started with"
            )
        if status != p.WELCOME_OK:
            sock.close()
            raise can.CanInitializationError(
                f"rigbus server at {addr} speaks protocol {version}, this client"
                f" {p.PROTOCOL_VERSION}; restart the server from this installation (`rig bus`)"
            )
        self.wire_info = p.decode_wire_info(welcome)
        if self._status is not None:
            if self.timed and self.wire_info is not None:
                self._capacity = 1 + self.wire_info[3]  # the server tells us its totals
                self._status.setblocking(False)
            else:  # an ideal wire refuses nothing
                self._status.close()
                self._status = None
        sock.setblocking(False)
        #: the server's number for this connection (its log and capture stats say ``#N``)
        self.client_id = int(cid)
        return sock

    @property
    def timed(self) -> bool:
        """Whether the server models the wire (frames paced, ENOBUFS possible)."""
        return self.wire_info is not None and self.wire_info[0] == 1

    @staticmethod
    def _connect_retrying(sock: socket.socket, target: Any, timeout: float) -> None:
        """``connect``; a Unix socket whose listen backlog is full answers EAGAIN at once
        instead of waiting (a burst of connections, or a flood of silent ones that the server
        is evicting): try again until ``timeout`` (s)."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                sock.connect(target)
                return
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise
                time.sleep(0.005)

    def _check_owner(self, sock: socket.socket) -> None:
        """Refuse a server run by another user before telling it anything (a fake relay
        could feed the rig made-up frames)."""
        uid = p.peer_uid(sock)
        if uid is not None and uid != os.getuid():
            sock.close()
            try:
                import pwd

                who = f" ({pwd.getpwuid(uid).pw_name})"
            except (ImportError, KeyError):
                who = ""
            raise can.CanInitializationError(
                f"the rigbus server at {self.address} runs as uid {uid}{who}, not as you (uid"
                f" {os.getuid()}): refusing another user's server; stop it, or use a bus in"
                " your own runtime directory"
            )

    def _read_blocking(self, sock: socket.socket) -> bytes:
        """One packet from a socket with a timeout set (used for the welcome only)."""
        if not self._stream:
            data = sock.recv(p.MAX_PACKET + 1)
            if not data:
                raise EOFError
            return data
        data = b""
        while len(data) < p.HEADER_SIZE or len(data) < p.HEADER_SIZE + data[3]:
            want = p.HEADER_SIZE + data[3] if len(data) >= p.HEADER_SIZE else p.HEADER_SIZE
            chunk = sock.recv(want - len(data))  # exactly: frames may follow the welcome
            if not chunk:
                raise EOFError
            data += chunk
        return data

    # --- receive -------------------------------------------------------------------------

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """``BusABC.recv`` on a Unix socket without python-can's per-frame layers (clock
        reads, logging, dict filters): the filters are checked in a precompiled form with
        the same meaning (``_apply_filters``). The plant's and the ECU's lockstep hot path;
        TCP and unusual filters take python-can's own ``recv``."""
        accept = self._accept
        if self._stream or isinstance(accept, str):
            return super().recv(timeout)
        with self._rx_lock:  # one reader of the socket at a time (a record request reads too)
            return self._recv_locked(accept, timeout)

    def _recv_locked(self, accept: _FastAccept, timeout: float | None) -> can.Message | None:
        deadline = None
        while True:
            packet: bytes | memoryview | None
            if self._ahead:
                packet = self._ahead.popleft()
                if not self._ahead and self._ready_fd >= 0:
                    self._sync_ready()
            else:
                packet = self._read_packet(timeout)
                if packet is None:
                    return None
            if packet[0] == p.T_FRAME:
                _t, flags, _dlc, _n, arbitration_id = _ID_HEAD.unpack_from(packet)
                if accept is None:
                    return p.decode_message(packet, self.channel)
                ext = bool(flags & p.F_EXTENDED)
                if (
                    (arbitration_id, ext) in accept
                    if isinstance(accept, frozenset)
                    else p.filters_match(accept, arbitration_id, ext)
                ):
                    return p.decode_message(packet, self.channel)
            else:  # a refusal, a drop notice, a record answer
                self._control(packet)
            if timeout is not None:  # not for us: wait again for what is left
                now = time.monotonic()
                deadline = now + timeout if deadline is None else deadline
                timeout = deadline - now
                if timeout <= 0:
                    return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        with self._rx_lock:
            if self._ahead:
                packet: bytes | memoryview | None = self._ahead.popleft()
            else:
                packet = self._read_packet(timeout)
            if self._ready_fd >= 0:
                self._sync_ready()  # TCP: whole packets may still wait in the stream buffer
            if packet is None:
                return None, False
            if packet[0] != p.T_FRAME:
                self._control(packet)
                return None, False
            return p.decode_message(packet, self.channel), False

    @property
    def _pending(self) -> int:
        """Frames this node holds on a timed wire (sent, not yet delivered or refused), as far
        as the server has told; it runs ahead of the server's own count, never behind."""
        return self._sent - self._done

    def _read_status(self) -> None:
        """Take the server's latest totals off the status socket (absolute: the last wins).
        Skipped while another thread reads it: that one takes them."""
        status = self._status
        if status is None or not self._status_lock.acquire(blocking=False):
            return
        try:
            last = 0
            while True:
                try:
                    n = status.recv_into(self._status_buf)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break  # the server is gone: the bus socket reports it
                if n == 0:
                    break
                last = n
            if last < p.HEADER_SIZE + p.TXSTATUS_BODY.size or self._status_buf[0] != p.T_TXSTATUS:
                return
            delivered, refused = p.TXSTATUS_BODY.unpack_from(self._status_buf, p.HEADER_SIZE)
            with self._count_lock:
                d_del = (delivered - self._told[0]) & 0xFFFFFFFF
                d_ref = (refused - self._told[1]) & 0xFFFFFFFF
                self._told = (delivered, refused)
                self._done += d_del + d_ref
                if d_ref:  # the server had to refuse what this count let through (a backstop)
                    self.refused += d_ref
                    self._unreported += d_ref
        finally:
            self._status_lock.release()

    def _control(self, packet: bytes | memoryview) -> None:
        """A packet from the server that is no frame: a refusal of the timed wire, a drop
        notice, or a T_RECORD answer."""
        if packet[0] == p.T_REFUSED:  # a client without a status socket (TCP)
            with self._count_lock:
                self.refused += 1
                self._unreported += 1
        elif packet[0] == p.T_DROPS and len(packet) >= p.HEADER_SIZE + p.DROPS_BODY.size:
            _since, total = p.DROPS_BODY.unpack_from(packet, p.HEADER_SIZE)
            self.dropped = int(total)
        elif packet[0] == p.T_RECORD:
            self._replies.append(bytes(packet))

    def _keep(self, packet: bytes | memoryview) -> None:
        """A frame read while looking for something else: ``recv`` returns it first, and
        ``fileno()`` stays readable until it has."""
        self._ahead.append(bytes(packet))
        if self._ready_fd >= 0:
            os.eventfd_write(self._ready_fd, 1)

    def _sync_ready(self) -> None:
        """``fileno()``'s eventfd: signalled while frames wait in the bus itself (read ahead,
        or whole packets in a TCP stream buffer), cleared when none do."""
        inbuf = self._inbuf
        if self._ahead or (len(inbuf) >= p.HEADER_SIZE and len(inbuf) >= p.HEADER_SIZE + inbuf[3]):
            os.eventfd_write(self._ready_fd, 1)
        else:
            with contextlib.suppress(BlockingIOError):
                os.eventfd_read(self._ready_fd)

    def _await_place(self, timeout: float) -> None:
        """Until the node's queue has a place (the server's totals say a frame left) or
        ``timeout`` s passed."""
        assert self._status is not None
        deadline = time.monotonic() + timeout
        poller = select.poll()
        poller.register(self._status, select.POLLIN)
        while self._pending >= self._capacity:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            poller.poll(max(1, int(left * 1000 + 0.999)))
            self._read_status()

    # --- the server's capture (docs/bus.md, "The server's capture") ---------------------

    def record(self, capture: int, iface: str, stats: int | None = None,
               timeout: float = 2.0) -> None:  # fmt: skip
        """Ask the server to write every frame it fans out, candump ``-L`` with ``iface`` as
        the interface name, to the open descriptor ``capture`` (and its client counters as
        JSON to ``stats``); the server holds duplicates until ``stop_recording`` or until this
        bus disconnects. Returns once the server records; CanOperationError if it refuses."""
        if self._stream:
            raise can.CanOperationError("recording needs a Unix socket rigbus, not TCP")
        fds = [capture] if stats is None else [capture, stats]
        packet = p.encode_packet(p.T_RECORD, iface.encode())
        rights = [(socket.SOL_SOCKET, socket.SCM_RIGHTS, array.array("i", fds).tobytes())]
        try:
            self._sock.sendmsg([packet], rights)
        except BlockingIOError:
            self._wait(timeout, select.POLLOUT)
            self._sock.sendmsg([packet], rights)
        except OSError as exc:
            raise self._lost(exc) from exc
        self._await_record(timeout)

    def stop_recording(self, timeout: float = 5.0) -> None:
        """End this bus's recording; returns once the server wrote and closed the files."""
        self._send_packet(p.encode_packet(p.T_RECORD), timeout)
        self._await_record(timeout)

    def _await_record(self, timeout: float) -> None:
        with self._rx_lock:
            self._await_record_locked(timeout)

    def _await_record_locked(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not self._replies:
            left = deadline - time.monotonic()
            packet = self._read_packet(max(0.0, left)) if left > 0 else None
            if packet is None:
                if left <= 0:
                    raise can.CanOperationError(
                        f"rigbus server at {self.address} did not answer the record request"
                        f" within {timeout:g} s"
                    )
                continue
            if packet[0] == p.T_FRAME:
                self._keep(packet)
            else:
                self._control(packet)
        reply = self._replies.pop(0)
        (status,) = p.RECORD_BODY.unpack_from(reply, p.HEADER_SIZE)
        if status != p.RECORD_OK:
            why = reply[p.HEADER_SIZE + p.RECORD_BODY.size :].decode(errors="replace")
            raise can.CanOperationError(f"rigbus server at {self.address} refused: {why}")

    def _read_packet(self, timeout: float | None) -> bytes | memoryview | None:
        if self._stream:
            return self._read_stream(timeout)
        if self._poll_first and timeout != 0:
            # once a read has found nothing, wait first (poll + read) rather than read, fail
            # and wait (three system calls and a raised BlockingIOError): in lockstep the
            # answer is never there yet when a recv starts; a frame already there costs one
            # poll more (tools/bench_rigbus.py measures the round trip)
            if not self._wait(timeout):
                return None
        try:
            n = self._sock.recv_into(self._buf)
        except (BlockingIOError, InterruptedError):
            self._poll_first = True
            if timeout is not None and timeout <= 0:
                return None
            if not self._wait(timeout):
                return None
            try:
                n = self._sock.recv_into(self._buf)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError as exc:
                raise self._lost(exc) from exc
        except OSError as exc:
            raise self._lost(exc) from exc
        if n == 0:
            raise self._lost(None)
        return memoryview(self._buf)[:n]

    def _read_stream(self, timeout: float | None) -> bytes | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        inbuf = self._inbuf
        while True:
            if len(inbuf) >= p.HEADER_SIZE:
                end = p.HEADER_SIZE + inbuf[3]
                if len(inbuf) >= end:
                    packet = bytes(inbuf[:end])
                    del inbuf[:end]
                    return packet
            try:
                data = self._sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._wait(left)
                continue
            except OSError as exc:
                raise self._lost(exc) from exc
            if not data:
                raise self._lost(None)
            inbuf += data

    def _wait(self, timeout: float | None, events: int = select.POLLIN) -> bool:
        if events == select.POLLIN and self._busy_s:
            found, timeout = busypoll.spin_first(self._busy_s, timeout, self._readable)
            if found:
                return True
        ms = -1 if timeout is None else max(0, int(timeout * 1000 + 0.999))
        if events != select.POLLIN:
            poller = select.poll()
            poller.register(self._sock, events)
            return bool(poller.poll(ms))
        return bool(self._poll.poll(ms))

    def _lost(self, exc: OSError | None) -> can.CanOperationError:
        why = f": {exc}" if exc else ""
        return can.CanOperationError(f"rigbus server at {self.address} closed the connection{why}")

    # --- send ----------------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Hand one frame to the server; blocks up to ``timeout`` only if its buffer is full.
        On a timed server with the node's transmit queue full, ``timeout`` > 0 waits up to
        that long for a place (python-can's meaning of a send timeout); without one, ENOBUFS
        is raised at once, as SocketCAN does."""
        if msg.is_fd and not self.fd:
            raise can.CanOperationError("CAN FD frame on a rigbus opened without fd=True")
        paced = bool(self._capacity) and not msg.is_error_frame
        if paced:
            self._read_status()
            if timeout and self._pending >= self._capacity:
                self._await_place(timeout)
        if self._unreported:
            n, self._unreported = self._unreported, 0
            raise can.CanOperationError(
                f"rigbus transmit queue full: {n} earlier frame(s) refused by the timed wire"
                f" at {self.address} (ENOBUFS, txqueuelen"
                f" {self.wire_info[3] if self.wire_info else '?'}); this frame was not sent",
                error_code=errno.ENOBUFS,
            )
        try:
            packet = p.encode_message(msg)
        except ValueError as exc:
            raise can.CanOperationError(f"invalid frame {msg}: {exc}") from exc
        if paced:
            with self._count_lock:  # a place in the node's queue, taken before the frame goes
                if self._pending >= self._capacity:
                    self.refused += 1
                    raise can.CanOperationError(
                        f"rigbus transmit queue full at {self.address}: the mailbox and"
                        f" txqueuelen {self._capacity - 1} frames wait for the timed wire"
                        " (ENOBUFS); this frame was not sent",
                        error_code=errno.ENOBUFS,
                    )
                self._sent += 1
        try:
            if not self._stream:  # one packet, sent whole or not at all: try it at once
                try:
                    self._sock.send(packet)
                    return
                except (BlockingIOError, InterruptedError):
                    pass  # full: wait as _send_packet does
                except OSError as exc:
                    raise self._lost(exc) from exc
            self._send_packet(packet, timeout)
        except BaseException:
            if paced:
                with self._count_lock:
                    self._sent -= 1  # not sent: its place is free again
            raise

    def _send_packet(self, packet: bytes, timeout: float | None) -> None:
        deadline = None if timeout is None else time.monotonic() + timeout
        view = memoryview(packet)
        while view:
            try:
                sent = self._sock.send(view)
            except (BlockingIOError, InterruptedError):
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise can.CanOperationError(
                        f"rigbus transmit buffer full (server at {self.address} not reading)"
                    ) from None
                self._wait(left, select.POLLOUT)
                continue
            except OSError as exc:
                raise self._lost(exc) from exc
            view = view[sent:]

    # --- filters, fileno, shutdown, discovery ---------------------------------------------

    def _apply_filters(self, filters: CanFilters | None) -> None:
        self._accept = _accept_of(filters)
        if not self._server_filter:
            return
        sock = getattr(self, "_sock", None)
        if sock is None:
            return
        self._send_packet(p.encode_filters(p.to_server_filters(filters)), timeout=1.0)

    def fileno(self) -> int:
        """A descriptor readable when ``recv`` may return a frame: an epoll set of the socket
        and an eventfd that stays signalled while frames wait in the bus itself (read ahead
        by a record request; whole packets in a TCP stream buffer). The socket alone would not
        wake a selector for those. -1 once shut down. ``socket`` is the socket itself."""
        if self._sock.fileno() < 0:
            return -1
        if self._ready is None:
            ready = select.epoll()
            try:
                evfd = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
            except OSError:
                ready.close()
                raise
            try:
                ready.register(self._sock.fileno(), select.EPOLLIN)
                ready.register(evfd, select.EPOLLIN)
            except OSError:
                ready.close()
                os.close(evfd)
                raise
            self._ready, self._ready_fd = ready, evfd
            self._sync_ready()
        return self._ready.fileno()

    @property
    def socket(self) -> socket.socket:
        """The connection to the server (its options, its peer); read frames with ``recv``."""
        return self._sock

    def shutdown(self) -> None:
        super().shutdown()
        sock = getattr(self, "_sock", None)
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.close()
        status = getattr(self, "_status", None)
        if status is not None:
            status.close()
            self._status = None
        ready = getattr(self, "_ready", None)
        if ready is not None:
            ready.close()
            os.close(self._ready_fd)
            self._ready, self._ready_fd = None, -1

    @staticmethod
    def _detect_available_configs() -> Sequence[AutoDetectedConfig]:
        """Every socket in the runtime directory whose server answers."""
        directory = p.runtime_dir(create=False)
        try:
            paths = sorted(directory.glob("*" + p.SOCKET_SUFFIX))
        except OSError:
            return []
        return [
            {"interface": "rigbus", "channel": str(path)}
            for path in paths
            if server_running(path, timeout=0.2)
        ]
