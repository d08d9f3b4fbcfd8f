"""The rigbus server writes the capture itself, and every client can read its own drops.

Oracles: the capture lines against ``rig.monitor.candump.format_log`` (checked against the real
candump in tests/test_monitor.py) and python-can's log reader; drop counts against what a
reader did receive of what was sent; the DROPCOUNT text against candump.c's printf format.
"""

from __future__ import annotations

import json
import os
import random
import re
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from rig.bus import protocol as p
from rig.bus.capture_writer import format_line, timeval
from rig.bus.interface import RigBus
from rig.bus.server import BusServer, serving
from rig.bus.spec import RECEIVE_NOTHING, ensure_server, parse_spec
from rig.model.scenario import Scenario
from rig.monitor.candump import format_log
from rig.run.capture import read_capture
from rig.run.faults import parse_faults
from rig.run.health import ERROR, WARNING, assess
from rig.run.launcher import LaunchOptions, launch

#: candump.c (can-utils), the line printed when a socket's SO_RXQ_OVFL count moved
CANDUMP_DROPCOUNT = "DROPCOUNT: dropped %u CAN frame%s on '%s' socket (total drops %u)"


@pytest.fixture
def sock_dir(tmp_path: Path) -> Path:
    d = tmp_path / "b"
    d.mkdir(mode=0o700)
    return d


@pytest.fixture
def server(sock_dir: Path) -> Iterator[BusServer]:
    with serving(sock_dir / "bus.sock", queue_limit=100, verbose=False) as srv:
        yield srv


def _bus(srv: BusServer, **kw: Any) -> RigBus:
    return RigBus(str(srv.path), **kw)


def _open(path: Path, flags: int) -> int:
    return os.open(path, flags | os.O_CREAT | os.O_TRUNC, 0o600)


def _record(bus: RigBus, out: Path, iface: str = "rigbus0") -> Path:
    stats = out.with_suffix(".json")
    fds = [_open(out, os.O_WRONLY), _open(stats, os.O_RDWR)]
    try:
        bus.record(fds[0], iface, fds[1])
    finally:
        for fd in fds:
            os.close(fd)
    return stats


def _counter(i: int, arbitration_id: int = 0x123) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=i.to_bytes(4, "little"),
                       is_extended_id=False)  # fmt: skip


def _random_packet(rng: random.Random) -> bytes:
    kind = rng.choice(["classic", "ext", "fd", "remote", "error", "empty"])
    ts = rng.choice([rng.uniform(1.6e9, 1.9e9), rng.uniform(0, 10), 1700000000.0, 0.5])
    flags, dlc, data = 0, 0, b""
    arb = rng.randrange(0x800)
    if kind == "ext":
        flags, arb = p.F_EXTENDED, rng.randrange(0x20000000)
    if kind in ("classic", "ext"):
        data = rng.randbytes(rng.randrange(9))
        dlc = len(data)
    elif kind == "fd":
        flags |= p.F_FD | (p.F_BRS if rng.random() < 0.5 else 0)
        flags |= p.F_ESI if rng.random() < 0.3 else 0
        data = rng.randbytes(rng.choice(sorted(p.FD_LENGTHS)))
        dlc = len(data)
    elif kind == "remote":
        flags, dlc = p.F_REMOTE | (p.F_EXTENDED if rng.random() < 0.5 else 0), rng.randrange(9)
        arb = rng.randrange(0x20000000 if flags & p.F_EXTENDED else 0x800)
    elif kind == "error":
        flags, arb = p.F_ERROR, rng.randrange(0x20000000)
        data = rng.randbytes(8)
        dlc = 8
    return p.HEADER.pack(p.T_FRAME, flags, dlc, len(data), arb, ts) + data


def test_capture_lines_are_candumps_byte_for_byte() -> None:
    rng = random.Random(11)
    for _ in range(3000):
        packet = _random_packet(rng)
        msg = p.decode_message(packet)
        assert format_line(packet, "rigbus0") == format_log(msg, "rigbus0"), msg


def test_lines_formatted_ahead_of_a_flush_keep_their_order_and_count(tmp_path: Path) -> None:
    from rig.bus.capture_writer import CaptureWriter

    rng = random.Random(12)
    packets = [_random_packet(rng) for _ in range(50)]
    out, stats = tmp_path / "capture.log", tmp_path / "capture.clients.json"
    writer = CaptureWriter(1, _open(out, os.O_WRONLY), "rigbus0", _open(stats, os.O_RDWR))
    for i, packet in enumerate(packets):
        writer.add(packet)
        if i % 3 == 0:
            writer.format_some(2)  # idle moments: some frames formatted, never written yet
        if i == 30:
            writer.flush([])  # a flush on its timer: the stats count every frame seen so far
            assert json.loads(stats.read_text())["frames"] == 31
            assert out.read_text().count("\n") == 31
    assert writer.unformatted > 0
    writer.close([])
    expected = "".join(format_line(pk, "rigbus0") + "\n" for pk in packets)
    assert out.read_text() == expected
    assert json.loads(stats.read_text())["frames"] == len(packets)


@pytest.mark.parametrize("busy_poll_us", [0, 200])
def test_the_server_formats_the_capture_while_idle_and_a_flush_only_writes(
    sock_dir: Path, tmp_path: Path, busy_poll_us: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    import rig.bus.capture_writer as cw

    monkeypatch.setattr(cw, "FLUSH_S", 60.0)  # no flush on its timer during the test
    with serving(sock_dir / "bus.sock", verbose=False, busy_poll_us=busy_poll_us) as srv:
        recorder, tx = RigBus(str(srv.path)), RigBus(str(srv.path))
        try:
            out = tmp_path / "capture.log"
            _record(recorder, out)
            for i in range(40):
                tx.send(_counter(i))
            writer = srv.recorders.writers[0]
            deadline = time.monotonic() + 20
            while writer.unformatted or writer.frames + len(writer._lines) < 40:
                assert time.monotonic() < deadline, "the server never formatted the lines"
                time.sleep(0.01)
            assert out.read_bytes() == b""  # formatted ahead, written only by a flush
            recorder.stop_recording()
            frames = [int.from_bytes(m.data, "little") for m in read_capture(out)]
            assert frames == list(range(40))
        finally:
            recorder.shutdown()
            tx.shutdown()


def test_the_server_records_every_frame_of_a_flood_in_order_despite_a_slow_reader(
    server: BusServer, tmp_path: Path
) -> None:
    recorder, slow, tx = _bus(server), _bus(server), _bus(server)
    try:
        recorder.set_filters(RECEIVE_NOTHING)
        stats_path = _record(recorder, tmp_path / "capture.log")
        n = 20000
        for i in range(n):
            tx.send(_counter(i))
        wait_taken(server, n)
        got = 0
        while slow.recv(0.5) is not None:  # what the slow reader still finds queued for it
            got += 1
        recorder.stop_recording()
        frames = read_capture(tmp_path / "capture.log")
        assert [int.from_bytes(m.data, "little") for m in frames] == list(range(n))
        stamps = [m.timestamp for m in frames]
        assert stamps == sorted(stamps)  # the server's receive stamps, in bus order
        assert 0 < slow.dropped == n - got  # it learnt its own total from the server
        doc = json.loads(stats_path.read_text())
        assert doc["complete"] is True and doc["frames"] == n
        rows = {r["id"]: r for r in doc["clients"]}
        assert len(rows) == 3 and sum(r["sent"] for r in rows.values()) == n
        assert sorted(r["dropped"] for r in rows.values()) == [0, 0, n - got]
        assert all(r["pid"] == os.getpid() for r in rows.values())
    finally:
        for b in (recorder, slow, tx):
            b.shutdown()


def wait_taken(srv: BusServer, frames_in: int) -> None:
    """Until the server took ``frames_in`` frames (no event tells it: a 10 ms poll)."""
    deadline = time.monotonic() + 30
    while srv.stats.frames_in < frames_in:
        assert time.monotonic() < deadline, "the server did not take the frames"
        time.sleep(0.01)


def test_a_drop_notice_comes_before_the_next_frame_a_slow_reader_gets(server: BusServer) -> None:
    slow, tx = _bus(server), _bus(server)
    try:
        sent = 3000
        for i in range(sent):
            tx.send(_counter(i))
        got = []
        while (m := slow.recv(0.5)) is not None:
            got.append(int.from_bytes(m.data, "little"))
        assert slow.dropped == sent - len(got) > 0
        assert got == sorted(set(got))  # in bus order, none twice: the rest was dropped
        before = slow.dropped
        tx.send(_counter(sent))
        m = slow.recv(2.0)
        assert m is not None and int.from_bytes(m.data, "little") == sent
        assert slow.dropped == before  # nothing new was lost
    finally:
        slow.shutdown()
        tx.shutdown()


def test_the_capture_is_flushed_while_recording_and_survives_a_kill_9_of_the_server(
    sock_dir: Path, tmp_path: Path
) -> None:
    path = sock_dir / "bus.sock"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # an ideal wire: a burst of 500 on the timed one would meet its txqueuelen (ENOBUFS)
    cmd = [sys.executable, "-m", "rig.cli.main", "bus", "--channel", str(path), "--wire", "ideal"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        deadline = time.monotonic() + 20
        while not path.exists():
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        recorder, tx = RigBus(str(path), connect_timeout=10), RigBus(str(path))
        out = tmp_path / "capture.log"
        _record(recorder, out)
        for i in range(500):
            tx.send(_counter(i))
        # no stop, no close: the server's flush timer (0.25 s) alone puts the lines on disk
        deadline = time.monotonic() + 20
        while out.read_bytes().count(b"\n") < 500:
            assert time.monotonic() < deadline, "the capture was not flushed"
            time.sleep(0.05)
        proc.kill()
        proc.wait()
        assert [int.from_bytes(m.data, "little") for m in read_capture(out)] == list(range(500))
        recorder.shutdown()
        tx.shutdown()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_recording_ends_and_is_kept_when_its_client_is_killed(
    server: BusServer, tmp_path: Path
) -> None:
    out = tmp_path / "capture.log"
    child = subprocess.Popen(
        [sys.executable, "-c",
         "import os, sys, time\n"
         "from rig.bus.interface import RigBus\n"
         f"b = RigBus({str(server.path)!r})\n"
         f"fd = os.open({str(out)!r}, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)\n"
         f"st = os.open({str(out.with_suffix('.json'))!r}, os.O_RDWR | os.O_CREAT, 0o600)\n"
         "b.record(fd, 'rigbus0', st)\n"
         "print('recording', flush=True)\n"
         "time.sleep(600)\n"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    tx = _bus(server)
    try:
        assert child.stdout is not None and child.stdout.readline() == "recording\n"
        for i in range(300):
            tx.send(_counter(i))
        wait_taken(server, 300)  # the recorder itself reads nothing
        child.send_signal(signal.SIGKILL)
        child.wait()
        deadline = time.monotonic() + 20
        while server.recorders.writers:  # the server ends it when the connection closes
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert [int.from_bytes(m.data, "little") for m in read_capture(out)] == list(range(300))
        assert json.loads(out.with_suffix(".json").read_text())["complete"] is True
    finally:
        tx.shutdown()
        if child.poll() is None:
            child.kill()
            child.wait()


def test_recording_is_refused_without_a_writable_descriptor(
    server: BusServer, tmp_path: Path
) -> None:
    target = tmp_path / "ro.log"
    target.write_text("")
    fd = os.open(target, os.O_RDONLY)
    bus = _bus(server)
    try:
        with pytest.raises(can.CanOperationError, match="not open for writing"):
            bus.record(fd, "rigbus0")
        assert not server.recorders.writers
        bus.send(_counter(1))  # the connection is still good
    finally:
        os.close(fd)
        bus.shutdown()


class _Lines:
    """A child's stdout, line by line, with a deadline (select on the raw pipe: no hang)."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        self.fd = proc.stdout.fileno()
        self.buf = b""

    def until(self, text: str, timeout: float = 30) -> list[str]:
        lines: list[str] = []
        deadline = time.monotonic() + timeout
        while True:
            while b"\n" in self.buf:
                line, self.buf = self.buf.split(b"\n", 1)
                lines.append(line.decode())
                if text in lines[-1]:
                    return lines
            left = deadline - time.monotonic()
            ready, _, _ = select.select([self.fd], [], [], max(0.0, left))
            assert ready, f"no {text!r} from rig dump within {timeout} s; it printed {lines[-3:]}"
            chunk = os.read(self.fd, 65536)
            assert chunk, f"rig dump ended; it printed {lines[-3:]}"
            self.buf += chunk


def test_rig_dump_prints_candumps_dropcount_line(server: BusServer) -> None:
    dump = subprocess.Popen(
        [sys.executable, "-m", "rig.cli.main", "dump", "-L", "--bus", f"rigbus:{server.path}"],
        stdout=subprocess.PIPE,
    )  # fmt: skip
    out = _Lines(dump)
    tx = _bus(server)
    try:
        # it is connected once it prints a frame sent now (a sync frame, as often as needed)
        deadline = time.monotonic() + 30
        while server.stats.clients_max < 2:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        tx.send(_counter(0, 0x7F0))
        out.until("7F0#")
        dump.send_signal(signal.SIGSTOP)  # a reader that stalls: its queue at the server fills
        n = 4000
        for i in range(n):
            tx.send(_counter(i))
        wait_taken(server, n + 1)
        dump.send_signal(signal.SIGCONT)
        deadline = time.monotonic() + 30
        while any(c.queue for c in server._clients):  # until it read what was kept for it
            assert time.monotonic() < deadline
            time.sleep(0.01)
        tx.send(_counter(1, 0x7F1))
        lines = out.until("7F1#")
        drops = [x for x in lines if x.startswith("DROPCOUNT")]
        assert len(drops) == 1
        m = re.fullmatch(r"DROPCOUNT: dropped (\d+) CAN frames? on '(\w+)' socket "
                         r"\(total drops (\d+)\)", drops[0])  # fmt: skip
        assert m is not None, drops[0]
        dropped, total = int(m.group(1)), int(m.group(3))
        assert drops[0] == CANDUMP_DROPCOUNT % (dropped, "s" if dropped > 1 else "", "bus", total)
        frames = [x for x in lines if " bus 123#" in x]
        assert dropped == total == n - len(frames) > 0
        assert lines.index(drops[0]) > lines.index(frames[-1])  # told before the next frame
    finally:
        tx.shutdown()
        dump.send_signal(signal.SIGCONT)
        dump.terminate()
        dump.wait(10)


def test_every_client_that_dropped_frames_is_a_finding() -> None:
    bus = {"clients": [
        {"client": "plant", "dropped": 3}, {"client": "ecu", "dropped": 0},
        {"client": "capture", "dropped": 2}, {"client": "client#7", "dropped": 5},
    ]}  # fmt: skip
    for mode, plant_severity in (("lockstep", ERROR), ("realtime", WARNING)):
        _verdict, findings = assess(
            mode=mode, dt=1e-3, plant_report=None, ecu_report=None, ecu_status={},
            ecu_first_missing=-1, bus=bus, exit_codes={}, signum=0,
        )  # fmt: skip
        found = {f.kind: f for f in findings if f.kind.startswith("bus_drops:")}
        assert set(found) == {"bus_drops:plant", "bus_drops:capture", "bus_drops:client#7"}
        assert found["bus_drops:plant"].severity == plant_severity
        assert found["bus_drops:capture"].severity == ERROR  # the evidence is incomplete
        assert found["bus_drops:client#7"].severity == WARNING
        assert found["bus_drops:client#7"].count == 5


def test_a_flood_during_a_run_reports_drops_per_client_and_the_capture_is_complete(
    sock_dir: Path, tmp_path: Path
) -> None:
    handle = ensure_server(str(sock_dir / "run.sock"))  # a rigbus of its own (also in the guest)
    assert handle is not None
    spec = f"rigbus:{sock_dir / 'run.sock'}"
    slow: list[RigBus] = []

    def started(_procs: dict[str, Any]) -> None:
        slow.append(RigBus(str(sock_dir / "run.sock"), fd=True))  # never reads during the run

    sc = Scenario().replace(impl="hil", road="bump", case="II", controller="qlf", duration=1.2)
    opts = LaunchOptions(bus=spec, rerun=False, progress=False, pin=None,
                         faults=tuple(parse_faults(["flood:0x001:0.2-1.0:4000"])))  # fmt: skip
    try:
        run = launch(sc, tmp_path / "run", opts, on_started=started)
        first = slow[0].recv(2.0)
        assert first is not None
        got = 1
        while slow[0].recv(0.5) is not None:
            got += 1
        bus = run.summary["bus"]
        mine = [c for c in bus["clients"] if c["name"] == f"#{slow[0].client_id}"]
        # the run was launched from this process: its clients are the launcher's
        assert len(mine) == 1 and mine[0]["client"] == f"launcher#{slow[0].client_id}"
        frames = read_capture(run.folder / "capture.log")
        # every frame fanned out after it connected was either read by it or dropped for it
        # (compared in the capture's whole microseconds: its lines truncate the stamps)
        later = sum(1 for m in frames if timeval(m.timestamp) >= timeval(first.timestamp))
        assert mine[0]["dropped"] == slow[0].dropped == later - got > 0
        kinds = {f["kind"]: f for f in run.summary["health"]["findings"]}
        assert kinds[f"bus_drops:{mine[0]['client']}"]["count"] == mine[0]["dropped"]
        assert [k for k in kinds if k.startswith("bus_drops:")] == [
            f"bus_drops:{mine[0]['client']}"
        ]
        roles = {c["client"] for c in bus["clients"]}
        assert {"plant", "ecu", "launcher"} <= {r.partition("#")[0] for r in roles}
        # the capture missed nothing under the flood: the senders' counts match it
        assert not [k for k in kinds if k.startswith("capture_missed")], kinds
        assert bus["frames_by_name"]["RIG_Sensors"] == 1200
        assert all(c["dropped"] == 0 for c in bus["clients"] if c["client"] in ("plant", "ecu"))
    finally:
        for b in slow:
            b.shutdown()
        handle.stop()


def test_the_progress_time_comes_from_the_capture_file_not_off_the_bus(
    server: BusServer, tmp_path: Path
) -> None:
    # The launcher's capture client asks the server to record and receives nothing; the
    # progress bar's simulated time is the newest RIG_Status in the file the server writes.
    from rig.comm.codec import Codec
    from rig.comm.dbc import DEFAULT_DBC
    from rig.run.capture import ServerCapture

    codec = Codec()
    status = codec["RIG_Status"]
    values = {s: 0 for s in status.signal_names if s not in ("E2E_Counter", "E2E_CRC")}
    out = tmp_path / "capture.log"
    capture = ServerCapture(parse_spec(f"rigbus:{server.path}"), DEFAULT_DBC, out)
    capture.start()
    tx = _bus(server, fd=True)
    try:
        for t in (0.5, 1.25, 2.75):
            tx.send(status.message_for({**values, "SimTime": t}))
            for i in range(400):  # other traffic after it: 24 KB of lines, read as they come
                tx.send(_counter(i))
            deadline = time.monotonic() + 20
            while capture.sim_time != t:  # the server's flush timer puts the line on disk
                assert time.monotonic() < deadline, f"SimTime {t} never read from {out}"
                time.sleep(0.02)
        assert server.stats.frames_out == 0  # none of the frames went to the launcher
        assert sum(1 for _ in read_capture(out)) == 3 * 401
    finally:
        tx.shutdown()
        capture.stop()


def test_the_progress_time_skips_an_unfinished_last_line() -> None:
    from rig.comm.codec import Codec
    from rig.comm.dbc import DEFAULT_DBC
    from rig.run.progress import SimTime

    status = Codec()["RIG_Status"]
    values = {s: 0 for s in status.signal_names if s not in ("E2E_Counter", "E2E_CRC")}
    lines = [format_log(status.message_for({**values, "SimTime": t}), "rigbus0") for t in (1, 2)]
    sim = SimTime(DEFAULT_DBC, ("RIG_Status", "SimTime"))
    sim.see_log_tail(("\n".join(lines) + "\n").encode())
    assert sim.sim_time == 2.0
    cut = lines[0] + "\n" + lines[1][:-4]  # the server was writing the second line
    sim.see_log_tail(cut.encode())
    assert sim.sim_time == 1.0
