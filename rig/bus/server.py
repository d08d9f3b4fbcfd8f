"""The user-space CAN bus server (``rig bus``): vcan semantics over a Unix SOCK_SEQPACKET socket.

One thread, one ``selectors`` loop, so every frame reaches every other client in the order the
server received it. Sends are non-blocking; a client that does not read fills its bounded queue
and loses frames (counted), like a full socket receive buffer on vcan, and never stalls the
others. A client that breaks the protocol is disconnected and counted.

Long module: the server is one event loop (accept, hello, fan-out, bounded queues, drop
counts, shutdown); split into files, its state would be shared across them.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hmac
import logging
import os
import resource
import selectors
import socket
import stat
import struct
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.bus import busypoll
from rig.bus import protocol as p
from rig.bus.capture_writer import ClientRow, Recorders
from rig.bus.pacer import WirePacer, ideal_info
from rig.errors import RigError

LOG = logging.getLogger(__name__)

#: Packets queued per client above what its socket buffer holds (vcan: the socket rcvbuf).
DEFAULT_QUEUE_LIMIT = 1000
#: Packets read from one client per wake-up, so one busy sender cannot starve the loop.
_READ_BATCH = 64
#: A ``sched_yield`` that returns this soon ran no other task: the CPU is free (s).
_ALONE_S = 2e-6
#: Before it blocks with lines left to format, the server yields this many times in a row to
#: other tasks that want its CPU (each may finish and leave it free), then gives up till later.
_YIELDS_TO_OTHERS = 4
_SUN_PATH_MAX = 107
#: A connection that sends no hello within this many seconds is closed (docs/security.md):
#: a real client sends it right after connecting (rig.bus.interface), far below 2 s.
HELLO_TIMEOUT_S = 2.0
#: Connections at once (introduced or not). A physical CAN segment carries at most some
#: dozens of nodes (ISO 11898-2 bus load); 256 leaves room for monitors and tools.
DEFAULT_MAX_CLIENTS = 256
#: Descriptors kept free below RLIMIT_NOFILE for listeners, the lock, logs and the selector.
_FD_RESERVE = 16
#: After an accept error with nobody to evict (EMFILE ...): pause accepting, doubling up to 1 s.
_BACKOFF_S = (0.05, 1.0)
#: The same kind of warning is logged at most once per this many seconds, with a count.
LOG_INTERVAL_S = 5.0
_RESOURCE_ERRORS = (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM)


@dataclass
class ServerStats:
    """Counters logged on exit (and readable by tests while running)."""

    clients_total: int = 0
    clients_max: int = 0
    frames_in: int = 0
    frames_out: int = 0
    drops: int = 0
    bad_clients: int = 0
    hello_timeouts: int = 0  # closed: no hello within HELLO_TIMEOUT_S
    evicted: int = 0  # closed before their hello to make room (client limit, EMFILE)
    refused: int = 0  # closed at once: the limit was reached by introduced clients
    bad_tokens: int = 0  # TCP clients without the right token
    accept_errors: int = 0

    def __str__(self) -> str:
        return (
            f"clients {self.clients_total} (max {self.clients_max} at once),"
            f" frames {self.frames_in} in, {self.frames_out} delivered,"
            f" {self.drops} dropped (slow readers),"
            f" {self.bad_clients} clients disconnected for bad packets,"
            f" {self.hello_timeouts} hello timeouts, {self.evicted + self.refused} turned away"
            f" at the client limit, {self.bad_tokens} bad tokens, {self.accept_errors}"
            " accept errors"
        )


class _Throttle:
    """At most one log line per kind and ``LOG_INTERVAL_S``; the next says how many were
    suppressed. A flood of bad connections must not become a flood of log lines."""

    def __init__(self, interval: float = LOG_INTERVAL_S) -> None:
        self.interval = interval
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def log(self, kind: str, level: int, fmt: str, *args: Any) -> None:
        now = time.monotonic()
        if now - self._last.get(kind, -self.interval) < self.interval:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
            return
        self._last[kind] = now
        n = self._suppressed.pop(kind, 0)
        if n:
            fmt += f" ({n} more like this in the last {self.interval:g} s)"
        LOG.log(level, fmt, *args)


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    name: str
    stream: bool
    ready: bool = False
    receive_own: bool = False
    #: OPT_TX_CONFIRM on a timed wire: its status socket, and the totals told there
    status: socket.socket | None = None
    delivered: int = 0
    refused: int = 0
    status_owed: bool = False  # the last T_TXSTATUS did not fit: sent when the socket drains
    fd: bool = False
    filters: list[p.ServerFilter] | None = None
    queue: deque[bytes] = field(default_factory=deque)
    inbuf: bytearray = field(default_factory=bytearray)
    writing: bool = False
    tx_broken: bool = False  # its socket refused a send: deliver nothing more, still read it to EOF
    hello_deadline: float = 0.0  # time.monotonic() by which its hello must have come
    drops: int = 0
    frames_in: int = 0
    drops_told: int = 0  # the total its last T_DROPS said
    pid: int | None = None  # SO_PEERCRED (Unix clients): names it in capture stats
    cid: int = 0


@dataclass(eq=False)
class _StatusOwed:
    """Selector data: this client's status socket has room again for its totals."""

    client: _Client


class _BadPacket(Exception):
    """A client broke the protocol; it is disconnected."""


def server_running(path: Path, timeout: float = 0.5) -> bool:
    """Whether a server accepts connections at the Unix socket ``path``."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET) as s:
        s.settimeout(timeout)
        try:
            s.connect(str(path))
        except OSError:
            return False
        return True


def server_pid(path: Path) -> int | None:
    """The pid written in the lock file of the server at ``path`` (None when unknown)."""
    try:
        return int(Path(str(path) + ".lock").read_text().strip() or "x")
    except (OSError, ValueError):
        return None


class BusServer:
    """A rigbus server; ``start()`` binds (RigError when it cannot), ``serve_forever()`` runs
    until ``stop()`` (thread- and signal-safe) or ``idle_exit`` seconds without clients."""

    def __init__(
        self,
        path: Path | str,
        *,
        tcp_port: int | None = None,
        queue_limit: int = DEFAULT_QUEUE_LIMIT,
        idle_exit: float | None = None,
        verbose: bool = True,
        token: bytes | None = None,
        max_clients: int = DEFAULT_MAX_CLIENTS,
        hello_timeout: float = HELLO_TIMEOUT_S,
        pacer: WirePacer | None = None,
        busy_poll_us: float = 0.0,
    ) -> None:
        self.path = Path(path)
        #: s to spin on the sockets, yielding the CPU between looks, before the loop blocks
        #: (rig.bus.busypoll; ``rig bus --busy-poll-us``); 0: block at once
        self.busy_s = max(0.0, busy_poll_us) * 1e-6
        self.tcp_port = tcp_port
        self.queue_limit = queue_limit
        self.idle_exit = idle_exit
        self.verbose = verbose
        #: TCP clients must send this in their hello (docs/security.md); Unix clients are
        #: vouched for by the socket's directory and mode instead.
        self.token = token
        soft, _hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        room = soft - _FD_RESERVE if soft != resource.RLIM_INFINITY else max_clients
        self.max_clients = max(1, min(max_clients, room))
        self.hello_timeout = hello_timeout
        self._pending: deque[_Client] = deque()  # connected, no hello yet, oldest first
        self._throttle = _Throttle()
        self._accept_paused_until: float | None = None
        self._backoff = _BACKOFF_S[0]
        self.stats = ServerStats()
        self.tcp_address: tuple[str, int] | None = None
        #: the timed wire (rig.bus.pacer): frames go out at their end of EOF; None: at once
        self.pacer = pacer
        if pacer is not None:
            pacer.attach(self._fanout, self._refuse)
        # select() sleeps to the µs; epoll's timeout is whole ms, too coarse for EOF timers
        self._sel = selectors.SelectSelector() if pacer else selectors.DefaultSelector()
        self._clients: list[_Client] = []  # ready clients, in connection order
        self._all: set[_Client] = set()
        self._dead: list[_Client] = []
        self._listeners: list[socket.socket] = []
        self._lock_fd: int | None = None
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._stopping = False
        self._last_ts = 0.0
        self._next_id = 1
        self._buf = bytearray(p.MAX_PACKET + 1)
        #: recordings asked for with T_RECORD (rig.bus.capture_writer)
        self.recorders = Recorders(self._client_rows, self._wire_stats)
        self._fds: list[int] = []  # descriptors that came with the packet being handled
        self._ancsize = socket.CMSG_SPACE(p.RECORD_MAX_FDS * 4)

    # --- setup ---------------------------------------------------------------------------

    def start(self) -> None:
        """Take the path's lock, replace a stale socket, bind and listen."""
        path = self.path
        if len(os.fsencode(path)) > _SUN_PATH_MAX:
            raise RigError(
                f"socket path {path} is longer than {_SUN_PATH_MAX} bytes; use a shorter one"
            )
        if not path.parent.is_dir():
            raise RigError(f"directory {path.parent} of socket {path} does not exist; create it")
        if self.tcp_port is not None and not self.token:
            raise RigError(
                "a TCP listener needs a token, or any local user could put frames on the bus:"
                f" set {p.TOKEN_ENV} (at least {p.MIN_TOKEN} characters) or {p.TOKEN_FILE_ENV}"
                " (a file of mode 0600); clients need the same"
            )
        p.check_socket_dir(path)
        lock_path = str(path) + ".lock"
        fd = p.open_private(lock_path, os.O_RDWR | os.O_CREAT, "lock file")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            pid = server_pid(path)
            who = f" (pid {pid})" if pid else ""
            raise RigError(
                f"a rig bus server already runs at {path}{who}; use it, stop it, or pick another"
                " path with --channel"
            ) from None
        self._lock_fd = fd
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        try:
            self._bind_unix(path)
            if self.tcp_port is not None:
                self._bind_tcp(self.tcp_port)
        except BaseException:
            self.close()
            raise
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)

    def _bind_unix(self, path: Path) -> None:
        with contextlib.suppress(FileNotFoundError):
            st = path.lstat()
            if not stat.S_ISSOCK(st.st_mode):
                raise RigError(f"{path} exists and is not a socket; remove it or pick another path")
            if server_running(path):  # lock free but someone answers: a foreign server
                raise RigError(f"a server not started by `rig bus` answers at {path}; stop it")
            LOG.info("replacing stale socket %s (its server is gone)", path)
            path.unlink()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        old_umask = os.umask(0o177)
        try:
            sock.bind(str(path))
        except OSError as exc:
            sock.close()
            raise RigError(f"cannot bind {path}: {exc.strerror}") from exc
        finally:
            os.umask(old_umask)
        os.chmod(path, 0o600)
        sock.listen(64)
        sock.setblocking(False)
        self._listeners.append(sock)
        self._sel.register(sock, selectors.EVENT_READ, sock)

    def _bind_tcp(self, port: int) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(("127.0.0.1", port))  # loopback only, never another interface
        except OSError as exc:
            sock.close()
            raise RigError(f"cannot listen on 127.0.0.1:{port}: {exc.strerror}") from exc
        sock.listen(64)
        sock.setblocking(False)
        self.tcp_address = sock.getsockname()
        self._listeners.append(sock)
        self._sel.register(sock, selectors.EVENT_READ, sock)

    # --- loop ----------------------------------------------------------------------------

    def stop(self) -> None:
        """Ask the loop to end (safe from other threads and signal handlers)."""
        self._stopping = True
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    def serve_forever(self) -> ServerStats:
        # The relay's hot loop: one clock read per pass, the timers and the housekeeping only
        # when something needs them (a pending hello, an accept pause, the pacer, a recording);
        # measured with tools/bench_rigbus.py (server CPU per relayed frame).
        monotonic, select, recorders = time.monotonic, self._sel.select, self.recorders
        busy_s, yield_cpu, perf = self.busy_s, os.sched_yield, time.perf_counter

        def idle() -> bool:
            """The CPU to whoever else wants it (the ECU beside the server); if nobody ran,
            a few of the capture's lines are formatted (True)."""
            t = perf()
            yield_cpu()
            if perf() - t >= _ALONE_S or not (recorders.writers and recorders.unformatted):
                return False
            recorders.format_some()
            return True

        now = monotonic()
        idle_since: float | None = now
        try:
            while not self._stopping:
                timeout = None
                if self.idle_exit is not None and idle_since is not None:
                    timeout = idle_since + self.idle_exit - now
                    if timeout <= 0:
                        LOG.info("no clients for %.1f s, exiting", self.idle_exit)
                        break
                if self._timed():
                    for due in self._timers(now):
                        timeout = due if timeout is None else min(timeout, due)
                elif recorders.writers:  # the only deadline then: the capture's next flush
                    due = max(0.0, recorders.next_due - now)
                    timeout = due if timeout is None else min(timeout, due)
                ready = None
                if busy_s:
                    ready, timeout = busypoll.spin_first(busy_s, timeout, lambda: select(0), idle)
                if not ready and timeout != 0 and recorders.writers and recorders.unformatted:
                    # nothing to relay: format the capture's lines a few at a time while
                    # nothing else wants the CPU, no frame comes and no timer is due, so that
                    # a flush only writes (capture_writer.FORMAT_BATCH)
                    began, others = perf(), 0
                    while recorders.unformatted and others < _YIELDS_TO_OTHERS:
                        if ready := select(0):
                            break
                        others = 0 if idle() else others + 1
                        if timeout is not None and perf() - began >= timeout:
                            break
                    if not ready and timeout is not None:
                        timeout = max(0.0, timeout - (perf() - began))
                for key, events in ready or select(timeout):
                    data = key.data
                    if type(data) is _Client:
                        if events & selectors.EVENT_WRITE:
                            self._flush(data)
                        if events & selectors.EVENT_READ and data in self._all:
                            self._on_readable(data)
                    elif isinstance(data, _StatusOwed):
                        if data.client.status is not None:
                            self._tell_status(data.client)
                    elif data is None:
                        with contextlib.suppress(OSError):
                            self._wake_r.recv(4096)
                    else:
                        self._accept(data)
                    if self._dead:
                        self._reap()
                now = monotonic()
                if self._timed():  # asked again: the pass may have started a pause
                    self._expire(now)
                if now >= recorders.next_due:  # inf without a recording
                    recorders.tick(now)
                if self._all:
                    idle_since = None
                elif idle_since is None:
                    idle_since = now
        finally:
            self.close()
            LOG.info("%s closed: %s", self.path, self.stats)
        return self.stats

    def close(self) -> None:
        """Disconnect everyone, remove the socket file, release the lock (idempotent)."""
        self.recorders.close()
        for client in list(self._all):
            self._drop(client)
        for sock in self._listeners:
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(sock)
            if sock.family == socket.AF_UNIX:
                with contextlib.suppress(OSError):
                    self.path.unlink()
            sock.close()
        self._listeners.clear()
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # unlocks; the file stays (unlinking it would race a new lock)
            self._lock_fd = None

    # --- clients -------------------------------------------------------------------------

    def _timers(self, now: float) -> Iterator[float]:
        """Seconds to the next hello deadline and to the end of an accept pause."""
        while self._pending and (self._pending[0].ready or self._pending[0] not in self._all):
            self._pending.popleft()  # introduced or gone since: no deadline any more
        if self._pending:
            yield max(0.0, self._pending[0].hello_deadline - now)
        if self._accept_paused_until is not None:
            yield max(0.0, self._accept_paused_until - now)
        if self.pacer is not None and (due := self.pacer.due_s()) is not None:
            yield due
        if (flush := self.recorders.due()) is not None:
            yield max(0.0, flush - now)

    def _timed(self) -> bool:
        """Something has a deadline: a hello to wait for, an accept pause, the timed wire."""
        return (
            bool(self._pending) or self._accept_paused_until is not None or (self.pacer is not None)
        )

    def _expire(self, now: float) -> None:
        """Close connections whose hello is overdue; resume accepting after a pause; deliver
        the frames whose end of EOF has come (timed wire)."""
        if self.pacer is not None:
            self.pacer.run()
        expired = 0
        while self._pending:
            client = self._pending[0]
            if client.ready or client not in self._all:
                self._pending.popleft()
            elif client.hello_deadline <= now:
                self._pending.popleft()
                self.stats.hello_timeouts += 1  # counted before the peer can see the close
                self._drop(client)
                expired += 1
            else:
                break
        if expired:
            self._throttle.log("timeout", logging.WARNING,
                               "closed %d connection(s) that sent no hello within %.1f s",
                               expired, self.hello_timeout)  # fmt: skip
        if self._accept_paused_until is not None and now >= self._accept_paused_until:
            self._accept_paused_until = None
            for sock in self._listeners:
                self._sel.register(sock, selectors.EVENT_READ, sock)

    def _evict_oldest_pending(self) -> bool:
        """Close the oldest connection that has not said hello (it frees a descriptor)."""
        while self._pending:
            client = self._pending.popleft()
            if not client.ready and client in self._all:
                self.stats.evicted += 1
                self._drop(client)
                return True
        return False

    def _pause_accepting(self, exc: OSError) -> None:
        """Nothing to evict and no descriptor: stop polling the listeners for a while (a
        readable listener that cannot be accepted would spin the loop at 100 % CPU)."""
        self._accept_paused_until = time.monotonic() + self._backoff
        for sock in self._listeners:
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(sock)
        self._throttle.log("accept", logging.WARNING,
                           "accept failed (%s); not accepting for %.2f s", exc.strerror,
                           self._backoff)  # fmt: skip
        self._backoff = min(self._backoff * 2, _BACKOFF_S[1])

    def _accept(self, listener: socket.socket) -> None:
        for _ in range(_READ_BATCH):
            try:
                sock, addr = listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # EMFILE and friends: make room, or back off
                self.stats.accept_errors += 1
                if exc.errno in _RESOURCE_ERRORS and self._evict_oldest_pending():
                    continue
                self._pause_accepting(exc)
                return
            self._backoff = _BACKOFF_S[0]
            if len(self._all) >= self.max_clients and not self._evict_oldest_pending():
                self.stats.refused += 1  # counted before the peer can see the close
                sock.close()  # the limit, all introduced: turn the newcomer away
                self._throttle.log("limit", logging.WARNING,
                                   "refused a connection: %d clients is the limit",
                                   self.max_clients)  # fmt: skip
                continue
            sock.setblocking(False)
            stream = sock.type == socket.SOCK_STREAM
            if stream:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            name = f"#{self._next_id}" + (f" tcp {addr[0]}:{addr[1]}" if stream else "")
            self._next_id += 1
            client = _Client(sock=sock, name=name, stream=stream, cid=self._next_id - 1)
            if not stream:
                with contextlib.suppress(OSError):
                    client.pid = p.peer_pid(sock)
            client.hello_deadline = time.monotonic() + self.hello_timeout
            self._all.add(client)
            self._pending.append(client)
            self._sel.register(sock, selectors.EVENT_READ, client)
            # a real client sent its hello right after connecting: take it now, so that it
            # is introduced before a flood of silent connections could evict it
            self._on_readable(client)

    def _on_readable(self, client: _Client) -> None:
        try:
            if client.stream:
                self._read_stream(client)
            else:
                self._read_packets(client)
        except _BadPacket as exc:
            self.stats.bad_clients += 1
            self._throttle.log("bad", logging.WARNING,
                               "client %s sent a bad packet (%s); disconnecting it",
                               client.name, exc)  # fmt: skip
            self._dead.append(client)
        except (ConnectionError, EOFError):
            self._dead.append(client)
        except OSError as exc:
            LOG.warning("client %s: %s; disconnecting it", client.name, exc)
            self._dead.append(client)

    def _read_packets(self, client: _Client) -> None:
        buf = self._buf
        reset = False
        for _ in range(_READ_BATCH):
            try:
                n, anc, _flags, _addr = client.sock.recvmsg_into([buf], self._ancsize)
            except (BlockingIOError, InterruptedError):
                if reset:
                    raise EOFError from None
                return
            except ConnectionResetError:
                # the peer closed with unread frames of its own; the error is reported once,
                # and what it sent before closing is still queued: read it, it is on the bus
                reset = True
                continue
            if anc:  # descriptors (SCM_RIGHTS): a T_RECORD takes them, anything else closes them
                self._fds = _received_fds(anc)
            if n == 0:
                self._close_fds()
                raise EOFError
            try:
                self._handle(client, memoryview(buf)[:n])
            finally:
                self._close_fds()
            if client in self._dead:
                return

    def _read_stream(self, client: _Client) -> None:
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        if not data:
            raise EOFError
        inbuf = client.inbuf
        inbuf += data
        start = 0
        while len(inbuf) - start >= p.HEADER_SIZE:
            end = start + p.HEADER_SIZE + inbuf[start + 3]
            if len(inbuf) < end:
                break
            self._handle(client, memoryview(inbuf)[start:end])
            start = end
        del inbuf[:start]

    def _handle(self, client: _Client, packet: memoryview) -> None:
        n = len(packet)
        if n < p.HEADER_SIZE:
            raise _BadPacket(f"{n}-byte packet shorter than the {p.HEADER_SIZE}-byte header")
        ptype, flags, dlc, payload_len, arbitration_id, _ts = p.HEADER.unpack_from(packet)
        if n != p.HEADER_SIZE + payload_len:
            raise _BadPacket(f"{n}-byte packet, header says {p.HEADER_SIZE + payload_len}")
        payload = packet[p.HEADER_SIZE :]
        if not client.ready:
            if ptype != p.T_HELLO:
                raise _BadPacket(f"packet type {ptype} before the hello")
            self._hello(client, payload)
        elif ptype == p.T_FRAME:
            reason = p.frame_error(flags, dlc, arbitration_id, payload_len)
            if reason is None and flags & p.F_FD and not client.fd:
                reason = "CAN FD frame from a client that did not ask for FD"
            if reason is not None:
                raise _BadPacket(reason)
            client.frames_in += 1
            if self.pacer is not None and not flags & p.F_ERROR:
                self.pacer.submit(client, bytes(packet), flags, dlc, arbitration_id)
            else:
                self._fanout(client, packet, flags, arbitration_id)
        elif ptype == p.T_RECORD:
            self._record(client, payload)
        elif ptype == p.T_FILTERS:
            try:
                client.filters = p.decode_filters(payload)
            except ValueError as exc:
                raise _BadPacket(str(exc)) from None
        else:
            raise _BadPacket(f"unknown packet type {ptype}")

    def _hello(self, client: _Client, payload: memoryview) -> None:
        if not p.HELLO_BODY.size <= len(payload) <= p.HELLO_BODY.size + p.MAX_TOKEN:
            raise _BadPacket(f"hello of {len(payload)} bytes")
        magic, version, options = p.HELLO_BODY.unpack_from(payload)
        if magic != p.MAGIC:
            raise _BadPacket(f"bad magic {bytes(magic)!r}")
        cid = client.cid  # its number since accept (the capture stats name it so too)
        if client.stream and not hmac.compare_digest(
            bytes(payload[p.HELLO_BODY.size :]), self.token or b"\0"
        ):
            self.stats.bad_tokens += 1
            self._throttle.log("token", logging.WARNING,
                               "client %s sent no or a wrong token; disconnecting it",
                               client.name)  # fmt: skip
            with contextlib.suppress(OSError):
                client.sock.send(p.encode_welcome(p.WELCOME_BAD_TOKEN, cid))
            self._dead.append(client)
            return
        if version != p.PROTOCOL_VERSION:
            LOG.warning(
                "client %s speaks protocol %d, this server %d; disconnecting it",
                client.name,
                version,
                p.PROTOCOL_VERSION,
            )
            with contextlib.suppress(OSError):
                client.sock.send(p.encode_welcome(p.WELCOME_VERSION_MISMATCH, cid))
            self._dead.append(client)
            return
        client.receive_own = bool(options & p.OPT_RECEIVE_OWN)
        if options & p.OPT_TX_CONFIRM and self._fds:
            fd = self._fds.pop(0)  # the client's status socket (SCM_RIGHTS with the hello)
            if self.pacer is None:
                os.close(fd)  # an ideal wire refuses nothing: no totals to tell
            else:
                try:
                    client.status = socket.socket(fileno=fd)
                except OSError:
                    os.close(fd)
                    raise _BadPacket("OPT_TX_CONFIRM with a descriptor that is no socket") from None
                client.status.setblocking(False)
        client.fd = bool(options & p.OPT_FD)
        client.ready = True
        wire = self.pacer.info() if self.pacer is not None else ideal_info()
        self._clients.append(client)  # first: a client that has its welcome is on the bus
        self._send_now(client, p.encode_welcome(p.WELCOME_OK, cid, wire))
        self.stats.clients_total += 1
        self.stats.clients_max = max(self.stats.clients_max, len(self._clients))
        LOG.log(
            logging.INFO if self.verbose else logging.DEBUG,
            "client %s connected (fd=%s, receive_own_messages=%s), %d on the bus",
            client.name,
            client.fd,
            client.receive_own,
            len(self._clients),
        )

    def _fanout(
        self,
        sender: _Client,
        packet: memoryview | bytes,
        flags: int,
        arbitration_id: int,
        ts: float | None = None,  # the timed wire's EOF time; None: now
    ) -> None:
        ts = time.time() if ts is None else ts
        if ts < self._last_ts:  # the wall clock stepped back: keep receive stamps monotonic
            ts = self._last_ts
        self._last_ts = ts
        out = bytearray(packet)
        struct.pack_into("<d", out, p.TIMESTAMP_OFFSET, ts)
        data = bytes(out)
        self.stats.frames_in += 1
        if self.recorders.writers:
            self.recorders.add(data)
        fd = bool(flags & p.F_FD)
        extended = bool(flags & p.F_EXTENDED)
        for client in self._clients:
            if client is sender:
                if client.status is not None and not flags & p.F_ERROR:  # paced: confirmed
                    client.delivered += 1
                    self._tell_status(client)
                if client.receive_own:
                    out[1] |= p.F_ECHO
                    self._deliver(client, bytes(out))
                continue
            if fd and not client.fd:
                continue  # like a CAN_RAW socket without CAN_RAW_FD_FRAMES
            if client.filters is not None and not p.filters_match(
                client.filters, arbitration_id, extended
            ):
                continue
            self._deliver(client, data)

    def _deliver(self, client: _Client, data: bytes) -> None:
        if client.tx_broken:
            return
        if client.drops != client.drops_told:
            self._tell_drops(client)
        if client.queue:
            if len(client.queue) >= self.queue_limit:
                client.drops += 1
                self.stats.drops += 1
                return
            client.queue.append(data)
            self.stats.frames_out += 1
            return
        self._send_now(client, data)
        self.stats.frames_out += 1

    def _refuse(self, client: _Client, packet: bytes) -> None:
        """The timed wire refused a frame of ``client`` (its queue was full): counted on its
        status socket, or a T_REFUSED packet for a client without one."""
        if client.status is not None:
            client.refused += 1
            self._tell_status(client)
        elif client in self._all:
            self._send_control(client, packet)

    def _tell_status(self, client: _Client) -> None:
        """The client's running totals on its status socket; if it is full (the client has not
        read for a while), they go once it drains: the totals are absolute, the last wins."""
        status = client.status
        assert status is not None
        try:
            status.send(p.encode_txstatus(client.delivered, client.refused))
        except BlockingIOError:
            if not client.status_owed:
                client.status_owed = True
                self._sel.register(status, selectors.EVENT_WRITE, _StatusOwed(client))
            return
        except OSError:  # the client closed it: it counts nothing any more
            self._close_status(client)
            return
        if client.status_owed:
            client.status_owed = False
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(status)

    def _close_status(self, client: _Client) -> None:
        if client.status is None:
            return
        if client.status_owed:
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(client.status)
        client.status.close()
        client.status, client.status_owed = None, False

    def _send_control(self, client: _Client, packet: bytes) -> None:
        """A packet for one client that is no frame (a refusal of the timed wire): never
        dropped for the queue limit (the client must learn of it), not counted as a frame."""
        if client.tx_broken:
            return
        if client.queue:
            if len(client.queue) >= self.queue_limit + p.MAX_TXQUEUELEN + 1:
                # more than any counting client can be owed (its queue's frames, each with a
                # confirmation): one that sends and never reads; it would grow without end
                self._throttle.log("unread", logging.WARNING,
                                   "client %s never reads (%d packets queued for it);"
                                   " disconnecting it", client.name,
                                   len(client.queue))  # fmt: skip
                if client not in self._dead:
                    self._dead.append(client)
                return
            client.queue.append(packet)
        else:
            self._send_now(client, packet)

    def _tell_drops(self, client: _Client) -> None:
        """The client can take frames again after drops: its drop total (T_DROPS) first, so
        it knows what it missed before the next frame, like SO_RXQ_OVFL on vcan."""
        if len(client.queue) >= self.queue_limit:
            return  # still full: the frame is dropped too; told with the next one that fits
        notice = p.encode_drops(client.drops - client.drops_told, client.drops)
        client.drops_told = client.drops
        if client.queue:
            client.queue.append(notice)
        else:
            self._send_now(client, notice)

    # --- the server's capture (rig.bus.capture_writer) -------------------------------------

    def _record(self, client: _Client, payload: memoryview) -> None:
        """T_RECORD: start (with descriptors) or stop (empty) this client's recording."""
        fds, self._fds = self._fds, []
        iface = bytes(payload).decode("utf-8", "replace")
        if not fds and not iface:
            self.recorders.stop(client.cid)
            reason = None
        elif client.stream:
            for fd in fds:
                os.close(fd)
            reason = "recording needs a Unix socket (descriptors cannot cross TCP)"
        else:
            reason = self.recorders.start(client.cid, iface, fds)
        if reason is None:
            LOG.info("client %s %s recording", client.name, "started" if fds else "stopped")
            reply = p.encode_record_reply(p.RECORD_OK)
        else:
            LOG.warning("client %s: recording refused: %s", client.name, reason)
            reply = p.encode_record_reply(p.RECORD_REFUSED, reason)
        self._send_now(client, reply)

    def _close_fds(self) -> None:
        fds, self._fds = self._fds, []
        for fd in fds:
            with contextlib.suppress(OSError):
                os.close(fd)

    @staticmethod
    def _row(client: _Client, connected: bool = True) -> ClientRow:
        return {"id": client.cid, "name": client.name, "pid": client.pid,
                "sent": client.frames_in, "dropped": client.drops,
                "connected": connected}  # fmt: skip

    def _wire_stats(self) -> dict[str, Any] | None:
        return self.pacer.stats.to_dict() if self.pacer is not None else None

    def _client_rows(self) -> list[ClientRow]:
        return [self._row(c) for c in self._clients]

    def _send_now(self, client: _Client, data: bytes) -> None:
        try:
            sent = client.sock.send(data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:  # peer gone; what it sent before is still in our receive queue
            self._tx_failed(client)
            return
        if sent < len(data):  # SEQPACKET: 0 (full); TCP: maybe partial
            client.queue.append(data[sent:])
            if not client.writing:
                client.writing = True
                self._sel.modify(client.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, client)

    def _flush(self, client: _Client) -> None:
        queue = client.queue
        while queue:
            data = queue[0]
            try:
                sent = client.sock.send(data)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._tx_failed(client)
                return
            if sent < len(data):
                queue[0] = data[sent:]
                return
            queue.popleft()
        if client.drops != client.drops_told:  # drained after drops: say so now
            self._tell_drops(client)
            if queue:
                return
        client.writing = False
        self._sel.modify(client.sock, selectors.EVENT_READ, client)

    def _tx_failed(self, client: _Client) -> None:
        client.tx_broken = True
        client.queue.clear()
        if client.writing:
            client.writing = False
            self._sel.modify(client.sock, selectors.EVENT_READ, client)

    def _reap(self) -> None:
        dead, self._dead = self._dead, []
        for client in dead:
            self._drop(client)

    def _drop(self, client: _Client) -> None:
        if client not in self._all:
            return
        self._all.discard(client)
        if self.pacer is not None:
            self.pacer.forget(client)
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(client.sock)
        client.sock.close()
        self._close_status(client)
        if client.ready:
            self._clients.remove(client)
            self.recorders.client_left(self._row(client, connected=False))
            LOG.log(
                logging.INFO if self.verbose else logging.DEBUG,
                "client %s disconnected (%d frames sent, %d dropped), %d on the bus",
                client.name,
                client.frames_in,
                client.drops,
                len(self._clients),
            )


def _received_fds(ancillary: list[tuple[int, int, bytes]]) -> list[int]:
    """The descriptors of SCM_RIGHTS control messages."""
    fds: list[int] = []
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
            usable = len(data) - len(data) % 4
            fds.extend(struct.unpack(f"{usable // 4}i", data[:usable]))
    return fds


@contextlib.contextmanager
def serving(path: Path, **options: Any) -> Iterator[BusServer]:
    """A ``BusServer`` at ``path`` serving in a daemon thread for the body of the ``with``
    (tests, or embedding the bus in another program); stopped and joined on exit."""
    import threading

    server = BusServer(path, **options)
    server.start()
    thread = threading.Thread(target=server.serve_forever, name="rigbus", daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.stop()
        thread.join(10)
        if thread.is_alive():
            raise RuntimeError(f"rig bus server at {path} did not stop within 10 s")
