"""The user-space bus (``rig bus`` + python-can interface ``rigbus``) behaves like vcan.

Clients run in separate processes (multiprocessing, spawn) against a server in a thread of the
test process, or against a ``rig bus`` subprocess for the CLI behaviour. Every check is on
content and order, none on timing.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import random
import selectors
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from _buswait import CAN_LOGGER, wait_drained

from rig.bus import protocol as p
from rig.bus.server import BusServer, serving

CTX = mp.get_context("spawn")
END_ID = 0x7FF  # every peer ends with a frame of this id whose data is its name
Frame = tuple[
    int, bool, bytes, bool, bool, bool, bool, float
]  # id, ext, data, fd, brs, esi, rx, ts


def _frame(msg: can.Message) -> Frame:
    return (
        msg.arbitration_id,
        msg.is_extended_id,
        bytes(msg.data),
        msg.is_fd,
        msg.bitrate_switch,
        msg.error_state_indicator,
        msg.is_rx,
        msg.timestamp,
    )


def _peer(
    path: str,
    name: str,
    sends: list[dict[str, Any]],
    others: list[str],
    bus_kwargs: dict[str, Any],
    barrier: Any,
    results: Any,
    crash_after_send: bool = False,
    resume: Any = None,
    more_sends: list[dict[str, Any]] | None = None,
) -> None:
    """Open the bus, wait for everyone, send ``sends`` (+ END), receive until every peer in
    ``others`` sent its END (own END too with receive_own_messages); report what was seen."""
    bus = can.Bus(interface="rigbus", channel=path, **bus_kwargs)
    barrier.wait(30)
    for kw in sends:
        bus.send(can.Message(**kw))
    if crash_after_send:
        os._exit(0)  # no shutdown: the server must notice the vanished socket
    if resume is not None:
        resume.wait(30)
        for kw in more_sends or []:
            bus.send(can.Message(**kw))
    bus.send(can.Message(arbitration_id=END_ID, is_extended_id=False, data=name.encode()))
    waiting = set(others) | ({name} if bus_kwargs.get("receive_own_messages") else set())
    seen: list[Frame] = []
    deadline = time.monotonic() + 20
    while waiting and time.monotonic() < deadline:
        msg = bus.recv(1.0)
        if msg is None:
            continue
        seen.append(_frame(msg))
        if msg.arbitration_id == END_ID and not msg.is_extended_id:
            waiting.discard(msg.data.decode())
    bus.shutdown()
    results.put((name, seen, sorted(waiting)))


def _std(arbitration_id: int, data: bytes, **kw: Any) -> dict[str, Any]:
    return {"arbitration_id": arbitration_id, "is_extended_id": False, "data": data, **kw}


def _run_peers(
    specs: list[dict[str, Any]], parties_extra: int = 0, during: Any = None
) -> dict[str, list[Frame]]:
    """Start one process per spec (``_peer`` kwargs), collect what each saw."""
    barrier = CTX.Barrier(len(specs) + 1 + parties_extra)
    results = CTX.Queue()
    procs = [
        CTX.Process(target=_peer, kwargs={**s, "barrier": barrier, "results": results}, daemon=True)
        for s in specs
    ]
    for proc in procs:
        proc.start()
    try:
        barrier.wait(60)
        if during is not None:
            during(procs)
        reporting = [s["name"] for s in specs if not s.get("crash_after_send")]
        out: dict[str, list[Frame]] = {}
        for _ in reporting:
            name, seen, missing = results.get(timeout=60)
            assert not missing, f"{name} never saw END from {missing}"
            out[name] = seen
        return out
    finally:
        for proc in procs:
            proc.join(10)
            if proc.is_alive():
                proc.kill()


@pytest.fixture
def server(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[BusServer]:
    opts = getattr(request, "param", {})
    with serving(tmp_path / "b.sock", verbose=False, **opts) as srv:
        yield srv


def _payloads(prefix: int, n: int) -> list[dict[str, Any]]:
    return [_std(prefix + (i % 16), struct.pack(">H", i)) for i in range(n)]


@pytest.mark.parametrize("server", [{}, {"busy_poll_us": 500}], indirect=True,
                         ids=["blocking", "busy-polling"])  # fmt: skip
def test_three_processes_order_fanout_own_messages_and_timestamps(server: BusServer) -> None:
    path = str(server.path)
    a_sends, b_sends = _payloads(0x100, 300), _payloads(0x200, 300)
    seen = _run_peers(
        [
            dict(path=path, name="A", sends=a_sends, others=["B", "C"],
                 bus_kwargs={"receive_own_messages": True}),
            dict(path=path, name="B", sends=b_sends, others=["A", "C"], bus_kwargs={}),
            dict(path=path, name="C", sends=[], others=["A", "B"], bus_kwargs={}),
        ]
    )  # fmt: skip
    a_ids = [(m["arbitration_id"], m["data"]) for m in a_sends]
    b_ids = [(m["arbitration_id"], m["data"]) for m in b_sends]

    def from_(frames: list[Frame], lo: int) -> list[tuple[int, bytes]]:
        return [(f[0], f[2]) for f in frames if lo <= f[0] < lo + 0x100]

    # fan-out: everyone gets every other sender's frames, complete and in send order
    for name in "ABC":
        if name != "B":
            assert from_(seen[name], 0x200) == b_ids, name
        assert from_(seen[name], 0x100) == a_ids, name
    # no own frames without receive_own_messages
    assert from_(seen["B"], 0x200) == []
    assert not any(f[0] == END_ID and f[2] == b"B" for f in seen["B"])
    assert not any(f[0] == END_ID and f[2] == b"C" for f in seen["C"])
    # one bus order: A (own frames on) and C see the same interleaving, with the same stamps
    a_view = [f for f in seen["A"] if not (f[0] == END_ID and f[2] == b"C")]
    c_view = [f[:6] + (True, f[7]) for f in seen["C"]]
    assert [f[:6] + (True, f[7]) for f in a_view] == c_view
    # own frames come back as is_rx=False, everyone else's as is_rx=True
    assert all(f[6] is (not (0x100 <= f[0] < 0x200 or f[2] == b"A")) for f in seen["A"])
    assert all(f[6] for name in "BC" for f in seen[name])
    # server timestamps: one per frame, never decreasing, close to the wall clock
    for name in "ABC":
        stamps = [f[7] for f in seen[name]]
        assert stamps == sorted(stamps), name
        assert all(abs(s - time.time()) < 600 for s in stamps)
    assert server.stats.frames_in == 300 + 300 + 3


def test_two_processes_fd_frames_and_classic_only_client(server: BusServer) -> None:
    path = str(server.path)
    classic = can.Message(arbitration_id=0x18DAF110, is_extended_id=True, data=b"\x01\x02")
    c_bus = can.Bus(interface="rigbus", channel=path)  # no fd: sees only the classic frames
    sends = [
        _std(0x300, bytes(range(64)), is_fd=True, bitrate_switch=True),
        _std(0x301, bytes(range(12)), is_fd=True, error_state_indicator=True),
        {"arbitration_id": 0x18DAF110, "is_extended_id": True, "data": b"\x01\x02"},
        _std(0x302, b"", is_fd=True),
        _std(0x303, bytes(range(100, 148)), is_fd=True, bitrate_switch=True,
             error_state_indicator=True),
    ]  # fmt: skip
    try:
        seen = _run_peers(
            [
                dict(path=path, name="A", sends=sends, others=["B"], bus_kwargs={"fd": True}),
                dict(path=path, name="B", sends=[], others=["A"], bus_kwargs={"fd": True}),
            ]
        )
        got = [f[:6] for f in seen["B"] if f[0] != END_ID]
        want = [
            (m["arbitration_id"], m["is_extended_id"], m["data"], m.get("is_fd", False),
             m.get("bitrate_switch", False), m.get("error_state_indicator", False))
            for m in sends
        ]  # fmt: skip
        assert got == want
        classic_seen: list[can.Message] = []
        ends: set[bytes] = set()
        while ends != {b"A", b"B"} and (msg := c_bus.recv(10.0)) is not None:
            if msg.arbitration_id == END_ID:
                ends.add(bytes(msg.data))
            else:
                classic_seen.append(msg)
        assert ends == {b"A", b"B"}
        assert len(classic_seen) == 1
        assert classic_seen[0].equals(classic, timestamp_delta=None, check_channel=False)
        # a classic bus refuses FD frames; bad lengths never leave the client
        with pytest.raises(can.CanOperationError, match="fd=True"):
            c_bus.send(can.Message(arbitration_id=1, is_fd=True, data=bytes(16)))
        with pytest.raises(can.CanOperationError, match="above 8"):
            c_bus.send(can.Message(arbitration_id=1, data=bytes(9)))
        with pytest.raises(can.CanOperationError, match="CAN FD length 13"):
            with can.Bus(interface="rigbus", channel=path, fd=True) as fd_bus:
                fd_bus.send(can.Message(arbitration_id=1, is_fd=True, data=bytes(13)))
    finally:
        c_bus.shutdown()


def test_filters_in_server_and_software(server: BusServer) -> None:
    path = str(server.path)
    end = {"can_id": END_ID, "can_mask": 0x7FF, "extended": False}
    std_only = [{"can_id": 0x120, "can_mask": 0x7F0, "extended": False}, end]
    ext_only = [{"can_id": 0x18DA00F1, "can_mask": 0x1FFF00FF, "extended": True}, end]
    many = [{"can_id": 0x400 + i, "can_mask": 0x7FF} for i in range(40)] + [end]  # > server max
    sends = [_std(i, b"s") for i in (0x120, 0x12F, 0x130, 0x400, 0x427, 0x500)] + [
        {"arbitration_id": x, "is_extended_id": True, "data": b"e"}
        for x in (0x120, 0x18DA10F1, 0x18DA10F2)
    ]
    seen = _run_peers(
        [
            dict(path=path, name="A", sends=sends, others=["B", "C", "D"], bus_kwargs={}),
            dict(path=path, name="B", sends=[], others=["A", "C", "D"],
                 bus_kwargs={"can_filters": std_only}),
            dict(path=path, name="C", sends=[], others=["A", "B", "D"],
                 bus_kwargs={"can_filters": ext_only}),
            dict(path=path, name="D", sends=[], others=["A", "B", "C"],
                 bus_kwargs={"can_filters": many, "server_filter": False}),
        ]
    )  # fmt: skip

    def ids(name: str) -> list[tuple[int, bool]]:
        return [(f[0], f[1]) for f in seen[name] if f[0] != END_ID]

    assert ids("B") == [(0x120, False), (0x12F, False)]
    assert ids("C") == [(0x18DA10F1, True)]
    assert ids("D") == [(0x400, False), (0x427, False)]
    assert sorted(f[2] for f in seen["B"] if f[0] == END_ID) == [b"A", b"C", b"D"]


@contextlib.contextmanager
def _server_log_event(words: str) -> Iterator[threading.Event]:
    """An event set when the in-process server logs a line containing ``words``."""
    event = threading.Event()

    class Handler(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            if words in record.getMessage():
                event.set()

    log = logging.getLogger("rig.bus.server")
    handler, level = Handler(logging.DEBUG), log.level
    log.addHandler(handler)
    log.setLevel(logging.DEBUG)  # verbose=False servers log connections at DEBUG
    try:
        yield event
    finally:
        log.removeHandler(handler)
        log.setLevel(level)


@pytest.mark.parametrize("slow", [False, True], ids=["server-keeps-up", "server-behind"])
def test_client_vanishing_mid_stream_does_not_disturb_the_others(
    server: BusServer, slow: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A sends 200 frames with its own echoes on, never reads them, and dies. Its frames are on
    the bus only once the server has read them: a send() returning means the frame is queued
    at the server, not yet ordered against the others' frames (vcan orders it in send()). So
    B and C go on only after the server has read A to its end (it logs the disconnect then).
    Resuming as soon as A's process had exited let C's END overtake A's last frames at B when
    the server was behind (as under load: 8 of 200 missing, one 64-packet read batch)."""
    if slow:  # 0.5 ms per packet: A's frames are still queued when A's process is gone
        handle = BusServer._handle

        def slow_handle(self: BusServer, client: Any, packet: memoryview) -> None:
            time.sleep(0.0005)
            handle(self, client, packet)

        monkeypatch.setattr(BusServer, "_handle", slow_handle)
    path = str(server.path)
    resume = CTX.Event()

    def after_barrier(procs: list[Any]) -> None:
        procs[0].join(30)  # A has sent its frames and died without shutting down
        assert procs[0].exitcode == 0
        assert a_gone.wait(30), "the server never noticed that A vanished"
        resume.set()

    with _server_log_event("disconnected") as a_gone:  # only A leaves before the resume
        seen = _run_peers(
            [
                dict(path=path, name="A", sends=_payloads(0x100, 200), others=[],
                     bus_kwargs={"receive_own_messages": True}, crash_after_send=True),
                dict(path=path, name="B", sends=_payloads(0x200, 100), others=["C"],
                     bus_kwargs={}, resume=resume, more_sends=_payloads(0x200, 100)),
                dict(path=path, name="C", sends=_payloads(0x300, 100), others=["B"],
                     bus_kwargs={}, resume=resume, more_sends=_payloads(0x300, 100)),
            ],
            during=after_barrier,
        )  # fmt: skip
    a_ids = [(m["arbitration_id"], m["data"]) for m in _payloads(0x100, 200)]
    for name, other in (("B", 0x300), ("C", 0x200)):
        assert [(f[0], f[2]) for f in seen[name] if f[0] < 0x200] == a_ids
        mine = [(f[0], f[2]) for f in seen[name] if other <= f[0] < other + 0x100]
        assert mine == [(m["arbitration_id"], m["data"]) for m in _payloads(other, 100)] * 2
    assert server.stats.clients_total == 3
    assert server.stats.bad_clients == 0


def _raw(path: Path) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    sock.settimeout(10)
    sock.connect(str(path))
    return sock


def _hello(sock: socket.socket, fd: bool = False) -> None:
    sock.send(p.encode_hello(receive_own=False, fd=fd))
    welcome = sock.recv(p.MAX_PACKET)
    assert welcome[0] == p.T_HELLO


def _closed_by_server(sock: socket.socket) -> bool:
    """Read (frames of the others may arrive first) until EOF."""
    with sock:
        while True:
            try:
                if sock.recv(p.MAX_PACKET + 1) == b"":
                    return True
            except ConnectionResetError:
                return True
            except TimeoutError:
                return False


def _junk_clients(path: Path) -> list[socket.socket]:
    hdr = p.HEADER.pack
    cases: list[tuple[bool, bool, bytes]] = [  # (hello first, fd, packet)
        (False, False, b"hello world"),  # shorter than a header
        (False, False, hdr(p.T_FRAME, 0, 1, 1, 0x555, 0.0) + b"x"),  # frame before hello
        (False, False, p.encode_packet(p.T_HELLO, p.HELLO_BODY.pack(b"XXXX", 1, 0))),  # magic
        (True, False, hdr(p.T_FRAME, 0, 9, 9, 0x555, 0.0) + bytes(9)),  # classic length 9
        (True, True, hdr(p.T_FRAME, p.F_FD, 13, 13, 0x555, 0.0) + bytes(13)),  # FD length 13
        (True, True, hdr(p.T_FRAME, p.F_FD, 64, 64, 0x555, 0.0) + bytes(8)),  # short payload
        (True, False, bytes(1000)),  # oversized packet
        (True, False, hdr(99, 0, 0, 0, 0, 0.0)),  # unknown type
        (True, False, hdr(p.T_FRAME, p.F_FD, 8, 8, 0x555, 0.0) + bytes(8)),  # FD, hello w/o FD
        (True, False, hdr(p.T_FRAME, 0x80, 1, 1, 0x555, 0.0) + b"x"),  # unknown flag
        (True, False, hdr(p.T_FRAME, 0, 1, 1, 0x800, 0.0) + b"x"),  # 11-bit id above 0x7FF
        (True, False, hdr(p.T_FRAME, p.F_BRS, 1, 1, 0x555, 0.0) + b"x"),  # BRS on classic
    ]
    socks = []
    for hello, fd, packet in cases:
        sock = _raw(path)
        if hello:
            _hello(sock, fd)
        sock.send(packet)
        socks.append(sock)
    return socks


def test_junk_client_is_disconnected_while_two_others_keep_exchanging(server: BusServer) -> None:
    path = str(server.path)
    junk: list[socket.socket] = []

    def send_junk(_procs: list[Any]) -> None:
        junk.extend(_junk_clients(server.path))

    seen = _run_peers(
        [
            dict(path=path, name="A", sends=_payloads(0x100, 500), others=["B"], bus_kwargs={}),
            dict(path=path, name="B", sends=_payloads(0x200, 500), others=["A"], bus_kwargs={}),
        ],
        during=send_junk,
    )
    assert [(f[0], f[2]) for f in seen["A"] if f[0] != END_ID] == [
        (m["arbitration_id"], m["data"]) for m in _payloads(0x200, 500)
    ]
    assert [(f[0], f[2]) for f in seen["B"] if f[0] != END_ID] == [
        (m["arbitration_id"], m["data"]) for m in _payloads(0x100, 500)
    ]
    assert [_closed_by_server(s) for s in junk] == [True] * len(junk)
    assert server.stats.bad_clients == len(junk)


def test_version_mismatch_is_answered_then_closed(server: BusServer) -> None:
    sock = _raw(server.path)
    sock.send(p.encode_hello(receive_own=False, fd=False, version=99))
    welcome = sock.recv(p.MAX_PACKET)
    _magic, version, status, _cid = p.WELCOME_BODY.unpack_from(welcome, p.HEADER_SIZE)
    assert (version, status) == (p.PROTOCOL_VERSION, p.WELCOME_VERSION_MISMATCH)
    assert _closed_by_server(sock)


def _flow_sender(path: str, n: int, window: int, barrier: Any) -> None:
    """Send n frames, at most ``window`` ahead of the receiver's acks (id 0x7F0)."""
    with can.Bus(interface="rigbus", channel=path) as bus:
        barrier.wait(30)
        acked = 0
        for i in range(n):
            bus.send(
                can.Message(arbitration_id=0x10, is_extended_id=False, data=struct.pack(">I", i))
            )
            while i + 1 - acked >= window:
                msg = bus.recv(10)
                assert msg is not None
                acked = struct.unpack(">I", msg.data)[0]


@pytest.mark.parametrize("server", [{"queue_limit": 50}], indirect=True)
def test_slow_client_loses_frames_but_never_blocks_the_bus(server: BusServer) -> None:
    path = str(server.path)
    n, window = 4000, 20
    slow = can.Bus(interface="rigbus", channel=path)  # connected, never reads until the end
    fast = can.Bus(interface="rigbus", channel=path)
    barrier = CTX.Barrier(2)
    sender = CTX.Process(target=_flow_sender, args=(path, n, window, barrier), daemon=True)
    sender.start()
    try:
        barrier.wait(60)
        got: list[int] = []
        while len(got) < n:
            msg = fast.recv(10)
            assert msg is not None, f"fast reader stalled after {len(got)} frames"
            if msg.arbitration_id == 0x10:
                got.append(struct.unpack(">I", msg.data)[0])
                if len(got) % (window // 2) == 0 or len(got) == n:
                    fast.send(can.Message(arbitration_id=0x20, is_extended_id=False,
                                          data=struct.pack(">I", len(got))))  # fmt: skip
        assert got == list(range(n))
        sender.join(30)
        assert sender.exitcode == 0
        late: list[int] = []
        while (msg := slow.recv(0.5)) is not None:
            if msg.arbitration_id == 0x10:
                late.append(struct.unpack(">I", msg.data)[0])
        assert 0 < len(late) < n
        assert late == sorted(set(late))  # what the slow reader got is still in bus order
        assert server.stats.drops >= n - len(late)
    finally:
        slow.shutdown()
        fast.shutdown()
        if sender.is_alive():
            sender.kill()


def test_fileno_works_with_selectors_and_notifier(server: BusServer) -> None:
    path = str(server.path)
    with (
        can.Bus(interface="rigbus", channel=path) as a,
        can.Bus(interface="rigbus", channel=path) as b,
    ):
        sel = selectors.DefaultSelector()
        sel.register(b.fileno(), selectors.EVENT_READ)
        assert sel.select(0) == []
        a.send(can.Message(arbitration_id=0x42, is_extended_id=False, data=b"1"))
        assert sel.select(10)
        msg = b.recv(0)
        assert msg is not None and msg.data == b"1"
        sel.close()
        reader = can.BufferedReader()
        notifier = can.Notifier(b, [reader], timeout=0.1)
        try:
            a.send(can.Message(arbitration_id=0x43, is_extended_id=False, data=b"2"))
            msg = reader.get_message(10)
            assert msg is not None and msg.arbitration_id == 0x43
        finally:
            notifier.stop()


TCP_TOKEN = b"0123456789abcdef-test-token"


@pytest.mark.parametrize("server", [{"tcp_port": 0, "token": TCP_TOKEN}], indirect=True)
def test_tcp_listener_is_loopback_and_speaks_the_same_protocol(server: BusServer) -> None:
    assert server.tcp_address is not None
    host, port = server.tcp_address
    assert host == "127.0.0.1"
    with (
        can.Bus(interface="rigbus", channel=f"tcp:{host}:{port}", fd=True, token=TCP_TOKEN) as t,
        can.Bus(interface="rigbus", channel=str(server.path), fd=True) as u,
    ):
        for i in range(300):
            t.send(
                can.Message(
                    arbitration_id=i, is_extended_id=False, is_fd=True, data=bytes([i % 256]) * 64
                )
            )
            u.send(can.Message(arbitration_id=i, is_extended_id=False, data=bytes([i % 7])))
        from_t = [u.recv(10) for _ in range(300)]
        from_u = [t.recv(10) for _ in range(300)]
        assert all(m is not None for m in from_t + from_u)
        assert [(m.arbitration_id, bytes(m.data)) for m in from_t if m] == [
            (i, bytes([i % 256]) * 64) for i in range(300)
        ]
        assert [(m.arbitration_id, bytes(m.data)) for m in from_u if m] == [
            (i, bytes([i % 7])) for i in range(300)
        ]


@pytest.mark.parametrize("server", [{"tcp_port": 0, "token": TCP_TOKEN}], indirect=True)
def test_tcp_fileno_wakes_for_every_frame_of_one_read(server: BusServer) -> None:
    """Over TCP one read can bring several frames; ``recv`` returns one and keeps the rest in
    its stream buffer, out of the socket. ``fileno()`` still wakes a selector for each (the
    asyncio Notifier calls ``recv(0)`` once per wake-up), and is quiet once all are read."""
    assert server.tcp_address is not None
    host, port = server.tcp_address
    with (
        can.Bus(interface="rigbus", channel=f"tcp:{host}:{port}", token=TCP_TOKEN) as t,
        can.Bus(interface="rigbus", channel=str(server.path)) as u,
    ):
        sel = selectors.DefaultSelector()
        sel.register(t.fileno(), selectors.EVENT_READ)
        for i in range(5):
            u.send(can.Message(arbitration_id=0x10 + i, is_extended_id=False))
        wait_drained(server, 5)  # all five in t's socket, one TCP read away
        got = []
        while len(got) < 5 and sel.select(2):
            msg = t.recv(0)
            if msg is not None:
                got.append(msg.arbitration_id)
        assert got == [0x10, 0x11, 0x12, 0x13, 0x14]
        assert sel.select(0) == []
        sel.close()


def test_server_shutdown_is_seen_by_clients(tmp_path: Path) -> None:
    srv = BusServer(tmp_path / "s.sock", verbose=False)
    srv.start()
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    bus = can.Bus(interface="rigbus", channel=str(srv.path))
    try:
        srv.stop()
        thread.join(10)
        assert not srv.path.exists()
        with pytest.raises(can.CanOperationError, match="closed the connection"):
            bus.recv(5)
    finally:
        bus.shutdown()


def test_no_server_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "none.sock"
    with pytest.raises(can.CanInitializationError, match="start one with `rig bus") as info:
        can.Bus(interface="rigbus", channel=str(path))
    assert str(path) in str(info.value)


def test_can_logger_records_frames_of_another_client(server: BusServer, tmp_path: Path) -> None:
    out = tmp_path / "out.log"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    args = ["-i", "rigbus", "-c", str(server.path), "--fd", "-f", str(out)]
    cmd = [sys.executable, "-c", CAN_LOGGER, *args]
    logger = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    try:
        assert logger.stdout is not None and logger.stderr is not None
        line = logger.stdout.readline().decode()
        assert "Connected to RigBus" in line, line + logger.stderr.read().decode()
        with can.Bus(interface="rigbus", channel=str(server.path), fd=True) as bus:
            for i in range(10):
                bus.send(
                    can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=bytes([i]))
                )
            bus.send(can.Message(arbitration_id=0x1ABCDEF, data=bytes(range(64)), is_fd=True,
                                 bitrate_switch=True))  # fmt: skip
            # can.logger is one loop, recv then write: once it has read this last frame, it has
            # handed every frame before it to the writer
            bus.send(can.Message(arbitration_id=END_ID, is_extended_id=False))
        # the sender is gone first: on a timed server its unread TX confirmations would stay
        # queued for it (it never reads), and wait_drained waits for every client
        wait_drained(server, 12)
        logger.send_signal(signal.SIGINT)
        assert logger.wait(20) == 0, logger.stderr.read().decode() if logger.stderr else ""
    finally:
        if logger.poll() is None:
            logger.kill()
            logger.wait()
    lines = out.read_text().split("\n")
    records = [ln.split()[2] for ln in lines if ln.strip()]
    assert records[:11] == [f"{0x100 + i:03X}#{i:02X}" for i in range(10)] + [
        "01ABCDEF##1" + bytes(range(64)).hex().upper()
    ]
    assert records[11:] in ([], [f"{END_ID:03X}#"])  # the interrupt may come before its write


def test_can_viewer_command_line_opens_the_bus(server: BusServer) -> None:
    """What `python -m can.viewer -i rigbus -c PATH --fd` does before it draws: parse its
    arguments and open the bus through python-can's interface registry."""
    from can.cli import create_bus_from_namespace
    from can.viewer import _parse_viewer_args

    from rig.bus.interface import RigBus

    args, _ = _parse_viewer_args(["-i", "rigbus", "-c", str(server.path), "--fd"])
    with (
        create_bus_from_namespace(args) as viewer,
        can.Bus(interface="rigbus", channel=str(server.path), fd=True) as sender,
    ):
        assert isinstance(viewer, RigBus)
        sender.send(can.Message(arbitration_id=0x123, is_fd=True, data=bytes(range(12))))
        msg = viewer.recv(10)
        assert msg is not None and msg.is_fd and (msg.arbitration_id, bytes(msg.data)) == (
            0x123, bytes(range(12)),
        )  # fmt: skip


def _rig_bus(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "rig.cli.main", "bus", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_cli_replaces_stale_socket_refuses_second_server_and_cleans_up(tmp_path: Path) -> None:
    path = tmp_path / "cli.sock"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    stale.bind(str(path))  # a socket file whose server is gone
    stale.close()
    first = _rig_bus("--channel", str(path))
    try:
        assert first.stdout is not None
        assert first.stdout.readline().strip() == f"rig bus: listening on {path}"
        assert (path.stat().st_mode & 0o777) == 0o600
        second = _rig_bus("--channel", str(path))
        _out, err = second.communicate(timeout=30)
        assert second.returncode == 2
        assert f"already runs at {path} (pid {first.pid})" in err
        with can.Bus(interface="rigbus", channel=str(path)) as bus:
            bus.send(can.Message(arbitration_id=1, is_extended_id=False))
        first.send_signal(signal.SIGINT)
        _out, err = first.communicate(timeout=30)
        assert first.returncode == 0
        assert "clients 1 (max 1 at once), frames 1 in" in err
        assert not path.exists()
    finally:
        if first.poll() is None:
            first.kill()
            first.communicate()


def test_cli_refuses_a_path_that_is_not_a_socket(tmp_path: Path) -> None:
    path = tmp_path / "plain.sock"
    path.write_text("not a socket")
    proc = _rig_bus("--channel", str(path))
    _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    assert f"{path} exists and is not a socket" in err
    assert "Traceback" not in err


_FILTER_SETS: list[list[dict[str, Any]]] = [
    [{"can_id": 0x120, "can_mask": 0x7FF, "extended": False}],  # full mask: a set of IDs
    [{"can_id": 0x18DA10F1, "can_mask": 0x1FFFFFFF, "extended": True}],
    [{"can_id": 0x120, "can_mask": 0x7F0, "extended": False}],  # a mask: the filter list
    [{"can_id": 0x121, "can_mask": 0x7FF}],  # no "extended": either kind of frame
    [{"can_id": 0x920, "can_mask": 0xFFF, "extended": False}],  # ID bits beyond 11: never
    [{"can_id": 0x120, "can_mask": 0x7FF, "extended": None}],  # python-can: never matches
]


@pytest.mark.parametrize("filters", _FILTER_SETS)
def test_recv_filters_like_python_can(server: BusServer, filters: list[dict[str, Any]]) -> None:
    """``RigBus.recv`` checks filters itself (the server does not, here): it lets through
    exactly what python-can's own ``BusABC._matches_filters`` accepts."""
    end = {"can_id": END_ID, "can_mask": 0x7FF, "extended": False}
    rng = random.Random(13)
    ids = [0x120, 0x121, 0x12F, 0x130, 0x18DA10F1, 0x18DA10F2, 0x7FE]
    ids += [rng.randrange(END_ID) for _ in range(40)]
    frames = [
        can.Message(arbitration_id=i & (0x1FFFFFFF if ext else 0x7FF), is_extended_id=ext,
                    data=bytes([n & 0xFF]))
        for n, (i, ext) in enumerate((i, e) for i in ids for e in (False, True))
    ]  # fmt: skip
    rx = can.Bus(interface="rigbus", channel=str(server.path), server_filter=False,
                 can_filters=[*filters, end])  # fmt: skip
    tx = can.Bus(interface="rigbus", channel=str(server.path))
    try:
        for msg in frames:
            tx.send(msg)
        tx.send(can.Message(arbitration_id=END_ID, is_extended_id=False, data=b"end"))
        got = []
        while (msg := rx.recv(timeout=5.0)) is not None and msg.data != b"end":
            got.append((msg.arbitration_id, msg.is_extended_id, bytes(msg.data)))
        assert msg is not None, "the end frame never came"
        want = [
            (m.arbitration_id, m.is_extended_id, bytes(m.data))
            for m in frames
            if can.BusABC._matches_filters(rx, m)
        ]
        assert got == want
    finally:
        rx.shutdown()
        tx.shutdown()
