"""The rigbus server with the timed wire (``rig.bus.pacer``): time, arbitration and ENOBUFS on
the wall clock, and the vcan-like behaviour of ``tests/test_rigbus.py`` kept with timing on.

The vcan-like tests are imported from ``test_rigbus`` and run here against this module's
``server`` fixture, a timed server (txqueuelen 1000: those tests send bursts of hundreds of
frames, which a 10-frame queue would refuse, as a real SocketCAN device would). The timing
checks compare receive stamps (model times, exact to the ns modulo float rounding) with frame
lengths worked out by hand, never wall-clock durations.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import select
import selectors
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from test_rigbus import (  # noqa: F401  (collected here, run on the timed server)
    test_can_logger_records_frames_of_another_client,
    test_client_vanishing_mid_stream_does_not_disturb_the_others,
    test_fileno_works_with_selectors_and_notifier,
    test_filters_in_server_and_software,
    test_junk_client_is_disconnected_while_two_others_keep_exchanging,
    test_slow_client_loses_frames_but_never_blocks_the_bus,
    test_three_processes_order_fanout_own_messages_and_timestamps,
    test_two_processes_fd_frames_and_classic_only_client,
)

from rig.bus import protocol as p
from rig.bus.pacer import WirePacer
from rig.bus.server import BusServer, serving
from rig.bus.wire import Bitrates, Frame, timing


@pytest.fixture
def server(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[BusServer]:
    opts = getattr(request, "param", {})
    pacer = WirePacer(Bitrates(500_000, 2_000_000), txqueuelen=1000)
    with serving(tmp_path / "b.sock", verbose=False, pacer=pacer, **opts) as srv:
        yield srv


TOKEN = b"0123456789abcdef-timed-token"
#: Slow enough that a frame outlasts a host stall (see ``slow_server``).
SLOW_BITRATE = 250


@contextlib.contextmanager
def _slow(tmp_path: Path, rate: int, txqueuelen: int = 10) -> Iterator[BusServer]:
    with serving(
        tmp_path / "s.sock", verbose=False, pacer=WirePacer(Bitrates(rate, rate), txqueuelen)
    ) as srv:
        yield srv


@pytest.fixture
def slow_server(tmp_path: Path) -> Iterator[BusServer]:
    """250 bit/s: a classic 8-byte frame holds the bus for ~0.5 s, so frames sent one after the
    other by the test are all pending before the first one ends (the host stalls these vCPUs
    for up to 230 ms, docs/machine.md; at 1 kbit/s a stall let the first frame end)."""
    with _slow(tmp_path, SLOW_BITRATE) as srv:
        yield srv


def _msg(can_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=can_id, is_extended_id=False, data=data)


def _recv_all(bus: can.BusABC, n: int, timeout: float = 20.0) -> list[can.Message]:
    out: list[can.Message] = []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        msg = bus.recv(0.5)
        if msg is not None:
            out.append(msg)
    return out


def test_back_to_back_frames_are_stamped_one_frame_time_apart(tmp_path: Path) -> None:
    """Classic ID 0x000, DLC 0 is 53 bits SOF..intermission (docs/bus.md, worked out by hand:
    34 zero bits SOF..CRC, 6 stuff bits, 13 tail bits). Sent as a burst, the frames leave back
    to back: consecutive receive stamps (ends of EOF) are 53 bit times apart, 5.3 ms at
    10 kbit/s. A frame queues when the server reads it, so the burst must be read faster than a
    frame leaves: at 500 kbit/s (106 µs) a loaded host's server read slower than that in CI and
    stretched every gap; 5.3 ms leaves a margin of 50× its per-frame cost. The server runs in a
    process of its own: one in this process's thread would take turns with the sender for the
    GIL, and read the burst one frame per loop turn."""
    path = tmp_path / "b2b.sock"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli.main", "bus", "--channel", str(path), "--quiet",
         "--bitrate", "10000", "--data-bitrate", "10000"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=dict(os.environ),
    )  # fmt: skip
    try:
        assert proc.stdout is not None and "listening" in proc.stdout.readline().decode()
        with (
            can.Bus(interface="rigbus", channel=str(path)) as tx,
            can.Bus(interface="rigbus", channel=str(path)) as rx,
        ):
            assert tx.wire_info == (1, 10_000, 10_000, 10)  # type: ignore[attr-defined]
            for _ in range(8):
                tx.send(_msg(0x000))
            got = _recv_all(rx, 8)
    finally:
        proc.terminate()
        proc.wait(10)
    assert len(got) == 8
    gaps = [b.timestamp - a.timestamp for a, b in zip(got, got[1:], strict=False)]
    # back to back as long as the next was queued before the previous one's intermission ended:
    # the test's sends and the server's reads take µs, a frame 5.3 ms; a gap can only be longer
    # (a stalled host). Tolerance 0.5 bit (50 µs): 52 or 54 bits fail.
    assert min(gaps) == pytest.approx(5.3e-3, abs=50e-6)
    assert sorted(gaps)[len(gaps) // 2] == pytest.approx(5.3e-3, abs=50e-6)


def test_pending_frames_arbitrate_lowest_id_first(slow_server: BusServer) -> None:
    """A's 0x300 takes the idle bus; B's 0x200 and C's 0x100 wait behind it and then go by
    priority, not by send order: 0x300, 0x100, 0x200 (tests/test_arbitration.py has the model
    alone). A node's own FIFO still holds: C's second frame 0x050 goes after its 0x100."""
    path = str(slow_server.path)
    with (
        can.Bus(interface="rigbus", channel=path) as a,
        can.Bus(interface="rigbus", channel=path) as b,
        can.Bus(interface="rigbus", channel=path) as c,
        can.Bus(interface="rigbus", channel=path) as listener,
    ):
        a.send(_msg(0x300))
        # the server reads ready sockets in any order: let it take A's frame first (no event
        # says so; its model is polled, 1 ms)
        pacer = slow_server.pacer
        assert pacer is not None
        deadline = time.monotonic() + 10
        while not pacer.bus.busy and time.monotonic() < deadline:
            time.sleep(0.001)
        b.send(_msg(0x200))
        c.send(_msg(0x100))
        c.send(_msg(0x050))
        got = _recv_all(listener, 4)
    assert [m.arbitration_id for m in got] == [0x300, 0x100, 0x050, 0x200]
    stamps = [m.timestamp for m in got]
    assert stamps == sorted(stamps)
    # 0x200 lost twice (to 0x100, then to C's next, 0x050): what the capture's stats file and
    # a real-time run's timing.wire.arbitration_losses report (rig.run.wire_report)
    wire = pacer.stats.to_dict()
    assert wire["arbitration_losses"] == {"200": 2} and wire["frames"] == 4
    # a recording counts from its own start: the server outlives runs (a hand-started rig bus,
    # the launcher's idle server), and the next run's file must not hold this run's losses
    tmp = slow_server.path.parent
    cap_fd = os.open(tmp / "capture.log", os.O_WRONLY | os.O_CREAT, 0o644)
    stats_fd = os.open(tmp / "stats.json", os.O_WRONLY | os.O_CREAT, 0o644)
    with (
        can.Bus(interface="rigbus", channel=path) as rec,
        can.Bus(interface="rigbus", channel=path) as d,
        can.Bus(interface="rigbus", channel=path) as listener,
    ):
        rec.record(cap_fd, "s", stats_fd)
        d.send(_msg(0x123))
        assert [m.arbitration_id for m in _recv_all(listener, 1)] == [0x123]
        rec.stop_recording()
    os.close(cap_fd)
    os.close(stats_fd)
    stats = json.loads((tmp / "stats.json").read_text())
    assert stats["complete"] and stats["frames"] == 1
    w = stats["wire"]
    assert (w["kind"], w["frames"], w["refused"], w["arbitration_losses"]) == ("timed", 1, 0, {})
    one = timing(Frame(0x123, b""), Bitrates(SLOW_BITRATE, SLOW_BITRATE))
    assert w["busy_ns"] == one.total_ns  # SOF .. end of intermission of that frame alone
    assert pacer.stats.to_dict()["frames"] == 5  # the server's own total goes on


def test_full_transmit_queue_refuses_the_frame_that_does_not_fit(tmp_path: Path) -> None:
    """txqueuelen 3: the mailbox and 3 queued frames are taken at once (the first frame holds
    the 250 bit/s bus ~0.5 s), so of a burst of 7 the first 4 go out and each of the other 3
    sends raises at once (can.CanOperationError, errno ENOBUFS), as a SocketCAN write does: no
    other frame is lost and the server never has to refuse one. Once the 4 are on the wire
    (their echoes free the places), the next send goes through."""
    with (
        _slow(tmp_path, SLOW_BITRATE, txqueuelen=3) as srv,
        can.Bus(interface="rigbus", channel=str(srv.path)) as tx,
        can.Bus(interface="rigbus", channel=str(srv.path)) as rx,
    ):
        raised = []
        for i in range(7):
            try:
                tx.send(_msg(0x100 + i))
            except can.CanOperationError as exc:
                assert exc.error_code == errno.ENOBUFS
                raised.append(i)
        assert raised == [4, 5, 6] and tx.refused == 3  # type: ignore[attr-defined]
        first = _recv_all(rx, 4)
        tx.send(_msg(0x7FF))  # the server echoed the 4 to tx as it delivered them to rx
        got = first + _recv_all(rx, 1)
    assert [m.arbitration_id for m in got] == [0x100, 0x101, 0x102, 0x103, 0x7FF]
    assert srv.pacer is not None and srv.pacer.stats.refused == 0


def test_a_client_that_counts_nothing_is_refused_by_the_server(tmp_path: Path) -> None:
    """The server's backstop, for a client without a status socket (TCP cannot pass one): its
    extra frames are refused after the fact, a T_REFUSED packet that its next send raises as
    ENOBUFS; the refused frames never reach the other node."""
    pacer = WirePacer(Bitrates(SLOW_BITRATE, SLOW_BITRATE), txqueuelen=1)
    with serving(tmp_path / "s.sock", verbose=False, pacer=pacer, tcp_port=0,
                 token=TOKEN) as srv:  # fmt: skip
        assert srv.tcp_address is not None
        host, port = srv.tcp_address
        with (
            can.Bus(interface="rigbus", channel=f"tcp:{host}:{port}", token=TOKEN) as tx,
            can.Bus(interface="rigbus", channel=str(srv.path)) as rx,
        ):
            for i in range(4):
                tx.send(_msg(0x100 + i))  # the server takes 2 and refuses 2, later
            deadline = time.monotonic() + 20
            while tx.refused < 2 and time.monotonic() < deadline:  # type: ignore[attr-defined]
                tx.recv(0.5)  # reads the T_REFUSED packets as they come
            with pytest.raises(can.CanOperationError) as info:
                tx.send(_msg(0x7FF))
            got = _recv_all(rx, 2)
    assert info.value.error_code == errno.ENOBUFS and tx.refused == 2  # type: ignore[attr-defined]
    assert [m.arbitration_id for m in got] == [0x100, 0x101]
    assert pacer.stats.refused == 2


def test_own_echo_is_the_tx_confirmation_with_the_receivers_stamp(slow_server: BusServer) -> None:
    path = str(slow_server.path)
    with (
        can.Bus(interface="rigbus", channel=path, receive_own_messages=True) as tx,
        can.Bus(interface="rigbus", channel=path) as rx,
    ):
        before = time.time()
        tx.send(_msg(0x123, b"\x01\x02"))
        echo = _recv_all(tx, 1)[0]
        seen = _recv_all(rx, 1)[0]
    assert not echo.is_rx and seen.is_rx
    assert echo.timestamp == seen.timestamp
    # 0x123 with 2 bytes is at least 44 + 16 bits before its end of EOF: >= 60 ms at 1 kbit/s
    assert echo.timestamp - before >= 0.060


def test_rig_bus_cli_announces_its_wire_and_ideal_keeps_instant_delivery(tmp_path: Path) -> None:
    path = tmp_path / "c.sock"
    for args, want in (
        (["--bitrate", "250000", "--data-bitrate", "1000000", "--txqueuelen", "4"],
         (1, 250_000, 1_000_000, 4)),
        (["--wire", "ideal"], (0, 0, 0, 0)),
    ):  # fmt: skip
        proc = subprocess.Popen(
            [sys.executable, "-m", "rig.cli.main", "bus", "--channel", str(path), "--quiet",
             *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=dict(os.environ),
        )  # fmt: skip
        try:
            assert proc.stdout is not None
            line = proc.stdout.readline().decode()
            assert "listening" in line, line
            with can.Bus(interface="rigbus", channel=str(path)) as bus:
                assert bus.wire_info == want  # type: ignore[attr-defined]
        finally:
            proc.terminate()
            proc.wait(10)


def test_bad_bitrate_is_one_clear_line(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "rig.cli.main", "bus", "--channel", str(tmp_path / "d.sock"),
         "--bitrate", "333333"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2
    assert "--bitrate" in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "d.sock").exists()


@pytest.mark.parametrize("n", ["-1", "70000"])
def test_a_txqueuelen_the_welcome_cannot_carry_is_one_clear_line(tmp_path: Path, n: str) -> None:
    """The welcome carries txqueuelen in 16 bits: 70000 used to kill the server at the first
    client's hello (struct.error); it is refused before the server binds."""
    out = subprocess.run(
        [sys.executable, "-m", "rig.cli.main", "bus", "--channel", str(tmp_path / "q.sock"),
         "--txqueuelen", n],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert f"--txqueuelen {n}" in out.stderr and "65535" in out.stderr
    assert "Traceback" not in out.stderr and not (tmp_path / "q.sock").exists()


def test_a_refusal_reaches_a_client_whose_queue_is_full(tmp_path: Path) -> None:
    """A refusal is a control packet for one client: queued even past the server's queue
    limit (a client that reads slowly must still learn that its frame was lost) and not
    counted as a delivered frame or a drop."""
    pacer = WirePacer(Bitrates(SLOW_BITRATE, SLOW_BITRATE), txqueuelen=0)
    with serving(tmp_path / "r.sock", verbose=False, pacer=pacer, queue_limit=1) as srv:
        tx = can.Bus(interface="rigbus", channel=str(srv.path))
        try:
            clients = list(srv._clients)  # noqa: SLF001 - the server's own view of tx
            (client,) = clients
            client.queue.extend([b"x"] * 3)  # as if tx had not read: above queue_limit
            out_before, drops_before = srv.stats.frames_out, srv.stats.drops
            srv._send_control(client, b"refusal")  # noqa: SLF001
            assert client.queue[-1] == b"refusal"
            assert (srv.stats.frames_out, srv.stats.drops) == (out_before, drops_before)
            assert client.drops == 0
            client.queue.clear()
        finally:
            tx.shutdown()


def test_a_launch_takes_a_running_servers_wire_only_when_not_told_otherwise(
    server: BusServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Real time: the server is the wire. With ``--wire auto`` a running server is used as it
    is; an explicit ``--wire`` that differs from it is refused with one clear line, as is
    ``--wire timed`` on a bus without a paced server (vcan0). Lockstep on a timed server runs
    (the plant models the wire) and says once that the server's pacing only slows it."""
    from rig.bus.spec import BusSpec
    from rig.errors import RigError
    from rig.run.server_wire import check_server_wire, server_wire_args
    from rig.run.spec import WireSpec

    spec = BusSpec("rigbus", str(server.path))
    with can.Bus(interface="rigbus", channel=str(server.path)) as bus:  # a timed server
        check_server_wire(bus, WireSpec("timed"), "realtime", spec)
        check_server_wire(bus, WireSpec("ideal"), "realtime", spec, explicit=False)
        assert capsys.readouterr().err == ""
        check_server_wire(bus, WireSpec("ideal"), "lockstep", spec)  # the plant models it
        note = capsys.readouterr().err.splitlines()
        assert len(note) == 1 and "`rig bus --wire ideal` for speed" in note[0], note
        with pytest.raises(RigError, match="has the timed wire, this run asks for the ideal one"):
            check_server_wire(bus, WireSpec("ideal"), "realtime", spec)
        with pytest.raises(RigError, match="--bus rigbus"):
            check_server_wire(bus, WireSpec("timed"), "realtime", BusSpec("socketcan", "vcan0"))
    db = tmp_path / "x.dbc"
    assert server_wire_args(WireSpec("timed"), "lockstep", db) == ("--wire", "ideal")
    args = server_wire_args(WireSpec("timed", nominal_bitrate=250_000), "realtime", db)
    assert args[:2] == ("--wire", "timed") and "--bitrate=250000" in args


def test_fileno_wakes_for_each_frame_after_a_refused_send(tmp_path: Path) -> None:
    """A send on a timed server reads only its status socket, never the bus socket, so frames
    waiting for ``recv`` stay where a selector on ``fileno()`` sees them: here b's send is
    refused (its 3 places hold frames behind a's three on a 250 bit/s wire, ~0.2 s each), and
    the selector still wakes for each of a's three at once (python-can's asyncio Notifier
    calls ``recv(0)`` once per wake-up). b sends only once a's first frame has reached it, so
    the server cannot take b's first onto the idle wire ahead of a's (it read the sockets in
    either order, and CI under load once put b first); and b's carry 8 bytes (~0.5 s each),
    so the refused send comes well before b's first is confirmed."""
    with (
        _slow(tmp_path, SLOW_BITRATE, txqueuelen=2) as srv,
        can.Bus(interface="rigbus", channel=str(srv.path)) as a,
        can.Bus(interface="rigbus", channel=str(srv.path)) as b,
    ):
        sel = selectors.DefaultSelector()
        sel.register(b.fileno(), selectors.EVENT_READ)
        watch = select.poll()  # b's socket itself
        watch.register(b._sock, select.POLLIN)  # type: ignore[attr-defined]  # noqa: SLF001
        for i in range(3):
            a.send(_msg(0x200 + i))  # the first takes the idle wire, the rest win after it
        assert watch.poll(20_000)  # a's first reached b: a's others are queued at the server
        for i in range(3):
            b.send(_msg(0x7FF - i, bytes(8)))  # behind a's: b's mailbox and queue stay taken
        deadline = time.monotonic() + 20
        while srv.stats.frames_out < 3 and time.monotonic() < deadline:
            watch.poll(20)  # a's three delivered to b (the only reader)
        with pytest.raises(can.CanOperationError):
            b.send(_msg(0x7F0))  # refused, after reading the three ahead
        got = []
        while len(got) < 3 and sel.select(0.1):  # b's first confirmation is ~0.5 s away
            msg = b.recv(0)
            if msg is not None:
                got.append(msg.arbitration_id)
        assert got == [0x200, 0x201, 0x202]
        sel.close()


def test_a_client_that_sends_and_never_reads_is_disconnected(tmp_path: Path) -> None:
    """Refusals are never dropped for a slow reader (the client must learn of them), so a
    client without a status socket (here a raw one, hello without OPT_TX_CONFIRM) that sends
    and never reads would grow its server queue without end. Past what any client can be owed
    (the queue limit plus the largest transmit queue), the server disconnects it."""
    pacer = WirePacer(Bitrates(SLOW_BITRATE, SLOW_BITRATE), txqueuelen=0)
    with (
        serving(tmp_path / "s.sock", verbose=False, queue_limit=10, pacer=pacer) as srv,
        socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET) as sock,
    ):
        sock.settimeout(20)  # blocking sends: paced by how fast the server reads
        sock.connect(str(srv.path))
        sock.sendall(p.encode_hello(receive_own=False, fd=False))
        assert sock.recv(p.MAX_PACKET + 1)[0] == p.T_HELLO  # the welcome
        packet = p.encode_message(_msg(0x100))
        lost = None
        for _ in range(200_000):  # each refused: a T_REFUSED for it, and it never reads
            try:
                sock.send(packet)
            except OSError as exc:
                lost = exc
                break
    assert isinstance(lost, ConnectionError), lost
    assert pacer.stats.refused > 10 + 0xFFFF


def test_a_notifier_thread_receiving_beside_a_sending_thread_keeps_the_count(
    tmp_path: Path,
) -> None:
    """python-can's threaded Notifier receives while the program sends from another thread.
    However the frames interleave, the sender's count of its transmit queue stays exact: once
    the wire is quiet all three places (txqueuelen 2) are free again, and the server never had
    to refuse a frame the bus let through."""
    pacer = WirePacer(Bitrates(1_000_000, 1_000_000), txqueuelen=2)
    with (
        serving(tmp_path / "n.sock", verbose=False, pacer=pacer) as srv,
        can.Bus(interface="rigbus", channel=str(srv.path)) as a,
        can.Bus(interface="rigbus", channel=str(srv.path)) as b,
    ):
        reader = can.BufferedReader()
        notifier = can.Notifier(a, [reader], timeout=0.05)
        sent = 0
        try:
            for i in range(3000):
                for bus, can_id in ((b, 0x300), (a, 0x100 + i % 16)):
                    try:
                        bus.send(_msg(can_id, bytes(8)))
                        sent += 1
                    except can.CanOperationError as exc:
                        assert exc.error_code == errno.ENOBUFS
            deadline = time.monotonic() + 30
            while srv.stats.frames_in < sent and time.monotonic() < deadline:
                time.sleep(0.01)  # no event for "all delivered": poll the server's count
            assert srv.stats.frames_in == sent
            for i in range(3):  # the node is empty: mailbox and both queue places are free
                a.send(_msg(0x7F0 + i))
        finally:
            notifier.stop()
        assert pacer.stats.refused == 0


def test_a_send_timeout_waits_for_a_place_in_the_transmit_queue(tmp_path: Path) -> None:
    """python-can's send timeout: with the node's one place (txqueuelen 0) taken, a send with
    a timeout waits for the frame on the wire to be confirmed and then goes; a send without
    one, or with a timeout shorter than the frame (~0.2 s at 250 bit/s), raises ENOBUFS."""
    with (
        _slow(tmp_path, SLOW_BITRATE, txqueuelen=0) as srv,
        can.Bus(interface="rigbus", channel=str(srv.path)) as tx,
        can.Bus(interface="rigbus", channel=str(srv.path)) as rx,
    ):
        tx.send(_msg(0x100))
        with pytest.raises(can.CanOperationError) as now:
            tx.send(_msg(0x101))
        with pytest.raises(can.CanOperationError) as soon:
            tx.send(_msg(0x101), timeout=0.001)
        tx.send(_msg(0x102), timeout=20)  # once 0x100 is confirmed
        got = _recv_all(rx, 2)
    assert now.value.error_code == soon.value.error_code == errno.ENOBUFS
    assert [m.arbitration_id for m in got] == [0x100, 0x102]
    assert tx.refused == 2 and srv.pacer is not None and srv.pacer.stats.refused == 0  # type: ignore[attr-defined]
