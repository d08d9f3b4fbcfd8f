"""``rigbus``: the python-can interface of the user-space bus (``can.Bus(interface="rigbus")``).

A thin client of ``rig bus``: one socket, one packet per frame, timestamps from the server.
``fileno()`` is the socket, so selectors and python-can's asyncio Notifier wait on it directly.
"""

from __future__ import annotations

import array
import contextlib
import os
import select
import socket
import time
from collections.abc import Sequence
from typing import Any

import can
from can import BusABC, CanProtocol
from can.typechecking import AutoDetectedConfig, CanFilters

from rig.bus import protocol as p
from rig.bus.server import server_running
from rig.errors import RigError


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

    A Unix socket must sit in a directory only its user can write, and the server must run
    as the same user (``SO_PEERCRED``): another user's server is refused, not talked to.

    .. attribute:: dropped

        Frames the server dropped for this bus because it read too slowly (its queue was
        full), in total since it connected: ``SO_RXQ_OVFL`` of a vcan socket. The server
        says it before the next frame it can deliver, so after a ``recv`` it counts every
        drop before that frame (``rig dump`` prints candump's DROPCOUNT line from it).
    """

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
        self._inbuf = bytearray()
        self.dropped = 0
        self._replies: list[bytes] = []  # T_RECORD answers read while waiting for frames
        self._held: list[bytes] = []  # frames read while waiting for a T_RECORD answer
        self._sock = self._connect(connect_timeout)
        self._poll = select.poll()
        self._poll.register(self._sock, select.POLLIN)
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
                receive_own=self.receive_own_messages, fd=self.fd, token=self._token
            )
            sock.sendall(hello)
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
        sock.setblocking(False)
        #: the server's number for this connection (its log and capture stats say ``#N``)
        self.client_id = int(cid)
        return sock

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

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        packet = self._held.pop(0) if self._held else self._read_packet(timeout)
        if packet is None:
            return None, False
        if packet[0] != p.T_FRAME:
            self._control(packet)
            return None, False
        return p.decode_message(packet, self.channel), False

    def _control(self, packet: bytes | memoryview) -> None:
        """A packet from the server that is no frame: a drop notice or a T_RECORD answer."""
        if packet[0] == p.T_DROPS and len(packet) >= p.HEADER_SIZE + p.DROPS_BODY.size:
            _since, total = p.DROPS_BODY.unpack_from(packet, p.HEADER_SIZE)
            self.dropped = int(total)
        elif packet[0] == p.T_RECORD:
            self._replies.append(bytes(packet))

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
                self._held.append(bytes(packet))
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
        try:
            n = self._sock.recv_into(self._buf)
        except (BlockingIOError, InterruptedError):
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
        """Hand one frame to the server; blocks up to ``timeout`` only if its buffer is full."""
        if msg.is_fd and not self.fd:
            raise can.CanOperationError("CAN FD frame on a rigbus opened without fd=True")
        try:
            packet = p.encode_message(msg)
        except ValueError as exc:
            raise can.CanOperationError(f"invalid frame {msg}: {exc}") from exc
        self._send_packet(packet, timeout)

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
        if not self._server_filter:
            return
        sock = getattr(self, "_sock", None)
        if sock is None:
            return
        self._send_packet(p.encode_filters(p.to_server_filters(filters)), timeout=1.0)

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        sock = getattr(self, "_sock", None)
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.close()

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
