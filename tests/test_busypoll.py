"""Busy polling (``rig.bus.busypoll``): a bus reader spins before it blocks, and only a lockstep
plant with a CPU of its own is asked to (``rig.run.sched.busy_poll_us``).

The rigbus checks count the reader's readiness checks through a stand-in for its poll object:
non-blocking polls while it spins, then one blocking poll for what is left of the timeout.
"""

from __future__ import annotations

import functools
import select
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from rig.bus import busypoll
from rig.bus.server import BusServer, serving
from rig.run.sched import BUSY_POLL_US, busy_poll_us


class CountingPoll:
    """A ``select.poll`` that records the timeout (ms) of every ``poll`` call."""

    def __init__(self, real: select.poll) -> None:
        self.real = real
        self.calls: list[int] = []

    def register(self, fd: object, events: int) -> None:
        self.real.register(fd, events)

    def poll(self, ms: int = -1) -> list[tuple[int, int]]:
        self.calls.append(ms)
        return self.real.poll(ms)


@pytest.fixture
def server(tmp_path: Path) -> Iterator[BusServer]:
    with serving(tmp_path / "b.sock", verbose=False) as srv:
        yield srv


def _counted(bus: can.BusABC) -> CountingPoll:
    counting = CountingPoll(bus._poll)  # type: ignore[attr-defined]
    bus._poll = counting  # type: ignore[attr-defined]
    bus._readable = functools.partial(counting.poll, 0)  # type: ignore[attr-defined]
    return counting


def test_split_spins_at_most_the_timeout_and_never_for_a_non_blocking_read() -> None:
    assert busypoll.split(200e-6, None) == 200e-6
    assert busypoll.split(200e-6, 1.0) == 200e-6
    assert busypoll.split(200e-6, 50e-6) == 50e-6
    assert busypoll.split(200e-6, 0) == 0.0
    assert busypoll.split(0.0, 1.0) == 0.0


def test_spin_stops_at_the_first_ready_and_gives_up_after_its_time() -> None:
    answers = iter([[], [], [(3, 1)]])
    calls: list[str] = []

    def ready() -> list[tuple[int, int]]:
        calls.append("look")
        return next(answers)

    assert busypoll.spin(ready, 60.0, lambda: calls.append("yield")) == [(3, 1)]
    assert calls == ["look", "yield", "look", "yield", "look"]  # no yield after the hit
    assert busypoll.spin(lambda: False, 1e-4) is None


def test_a_busy_polling_server_looks_without_waiting_then_waits(tmp_path: Path) -> None:
    """``rig bus --busy-poll-us``: before the loop blocks it looks at its sockets with a zero
    timeout for a while; then it blocks as before. Frames still go round (tests/test_rigbus.py
    runs the fan-out test on such a server too)."""
    srv = BusServer(tmp_path / "b.sock", verbose=False, busy_poll_us=2000)
    srv.start()
    timeouts: list[float | None] = []
    blocked = threading.Event()
    real = srv._sel.select

    def select(timeout: float | None = None) -> list[Any]:
        timeouts.append(timeout)
        if timeout != 0:
            blocked.set()
        return real(timeout)

    srv._sel.select = select  # type: ignore[method-assign]
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    try:
        assert blocked.wait(30)
    finally:
        srv.stop()
        thread.join(10)
    first_wait = next(i for i, t in enumerate(timeouts) if t != 0)
    assert first_wait > 1  # it looked more than once before it blocked
    assert set(timeouts[:first_wait]) == {0}


def test_a_busy_polling_rigbus_spins_then_blocks_for_the_rest_of_the_timeout(
    server: BusServer,
) -> None:
    reader = can.Bus(interface="rigbus", channel=str(server.path), busy_poll_us=1000)
    try:
        counting = _counted(reader)
        assert reader.recv(timeout=0.2) is None  # nothing comes: spin 1 ms, then block
        assert counting.calls[0] == 0 and counting.calls[-1] > 0
        assert set(counting.calls[:-1]) == {0}
        assert len(counting.calls) > 2  # it did spin, not one check and block
        assert counting.calls[-1] <= 200  # the blocking part waits what is left, in ms
    finally:
        reader.shutdown()


def test_a_frame_that_comes_while_the_reader_spins_is_taken_without_blocking(
    server: BusServer,
) -> None:
    reader = can.Bus(interface="rigbus", channel=str(server.path), busy_poll_us=10_000_000)
    sender = can.Bus(interface="rigbus", channel=str(server.path))
    try:
        counting = _counted(reader)
        assert reader.recv(timeout=0) is None  # the socket is empty: the next recv polls first
        counting.calls.clear()
        sender.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        got = reader.recv(timeout=60)
        assert got is not None and got.arbitration_id == 0x123 and bytes(got.data) == b"\x01\x02"
        assert counting.calls and set(counting.calls) == {0}  # spun; never blocked
    finally:
        reader.shutdown()
        sender.shutdown()


def test_a_plain_rigbus_blocks_at_once(server: BusServer) -> None:
    reader = can.Bus(interface="rigbus", channel=str(server.path))
    try:
        counting = _counted(reader)
        assert reader.recv(timeout=0.2) is None
        assert counting.calls == [200]  # one blocking poll for the whole timeout
    finally:
        reader.shutdown()


@pytest.mark.parametrize(
    ("mode", "plant", "peer", "want"),
    [
        ("lockstep", 1, 0, BUSY_POLL_US),  # --pin auto spread: the plant has a CPU to itself
        ("lockstep", 1, 1, 0),  # --pin N: everyone on one CPU, the spinner would starve them
        ("lockstep", None, None, 0),  # not pinned: it may share a CPU with anyone
        ("realtime", 1, 1, 0),
        ("realtime", 1, 0, 0),  # real time blocks between ticks (the plant paces itself)
    ],
)
def test_only_a_lockstep_plant_alone_on_its_cpu_busy_polls(
    mode: str, plant: int | None, peer: int | None, want: int
) -> None:
    assert busy_poll_us(mode, plant, peer) == want


def test_no_busy_polling_under_sched_fifo_even_in_lockstep() -> None:
    """``rig launch --mode lockstep --rt``: a FIFO spinner would never block, and the server's
    yield would help no lower priority on its CPU."""
    assert busy_poll_us("lockstep", 1, 0, rt_priority=50) == 0


def test_the_time_left_after_a_spin_is_measured_not_assumed() -> None:
    """A spin whose ``between`` holds the CPU away (the server's yield) leaves the blocking
    wait only what is really left of the timeout."""
    import time

    def slow_yield() -> None:
        time.sleep(0.02)

    found, left = busypoll.spin_first(1e-3, 0.05, lambda: False, slow_yield)
    assert found is None
    assert left is not None and left <= 0.05 - 0.02
    assert busypoll.spin_first(1e-3, None, lambda: False) == (None, None)
    assert busypoll.spin_first(0.0, 0.05, lambda: True) == (None, 0.05)  # no spin at all


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["--bus", "virtual:x"], "bus virtual:x does not busy-poll"),
        (["--fmu", "x.fmu", "--map", "dbc/canrig.toml"], "an FMU plant blocks for its answers"),
    ],
    ids=["other-bus", "fmu"],
)
def test_busy_polling_where_nothing_would_spin_is_refused_in_one_line(
    args: list[str], said: str, tmp_path: Path
) -> None:
    """``rig plant --busy-poll-us`` on a bus that would ignore it, or for an FMU plant: a
    one-line error and exit 2 before anything runs, not a log that claims a spin."""
    import os
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "rig.cli.main", "plant", *args, "--busy-poll-us", "200",
         "--duration", "0.1", "--out", str(tmp_path / "run")],
        capture_output=True, text=True, timeout=120,
        env=dict(os.environ, XDG_RUNTIME_DIR=str(tmp_path)),
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert out.stderr.count("\n") == 1 and said in out.stderr
    assert not (tmp_path / "run").exists()
