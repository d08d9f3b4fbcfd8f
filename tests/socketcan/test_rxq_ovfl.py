"""Drops on a real vcan0 socket are counted (``SO_RXQ_OVFL``) and reported.

A socket whose receive buffer is shrunk to the kernel's minimum holds a few frames; the rest
of a burst is dropped by the kernel. The oracle is what the reader did receive of what was
sent: the drop count the kernel hands over must be the difference. Run with
``make test-socketcan`` (UML guest) or natively with a vcan0; skipped elsewhere.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path

import can
import pytest

from rig.bus.spec import open_bus, parse_spec
from rig.comm.dbc import dbc_path
from rig.run.capture import BusCapture, clients_path, clients_section, read_capture
from rig.run.health import ERROR, assess

pytestmark = pytest.mark.socketcan

#: IDs of no rig frame (the DBC's are 0x100..0x2FF), so a kernel filter sees only ours
BURST_ID, CAPTURE_ID = 0x5A5, 0x5A6


def _frame(arbitration_id: int, i: int) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=i.to_bytes(4, "little"),
                       is_extended_id=False)  # fmt: skip


def _shrink(bus: can.BusABC) -> None:
    """The kernel's minimum receive buffer: a handful of CAN frames."""
    bus.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 0)  # type: ignore[attr-defined]


def _send(bus: can.BusABC, arbitration_id: int, n: int) -> None:
    for i in range(n):
        bus.send(_frame(arbitration_id, i), timeout=1.0)


def test_the_kernel_bus_reads_its_sockets_drop_count(vcan0: str) -> None:
    rx = open_bus(f"socketcan:{vcan0}", can_filters=[
        {"can_id": BURST_ID, "can_mask": 0x7FF, "extended": False}])  # fmt: skip
    tx = can.Bus(interface="socketcan", channel=vcan0)
    try:
        assert rx.counts_drops  # type: ignore[attr-defined]
        _shrink(rx)
        n = 500
        _send(tx, BURST_ID, n)  # nobody reads: the kernel drops what does not fit
        got = 0
        while rx.recv(0.2) is not None:
            got += 1
        assert 0 < got < n
        # the count rides on the next frame queued after the drops
        tx.send(_frame(BURST_ID, n))
        marker = rx.recv(2.0)
        assert marker is not None and int.from_bytes(marker.data, "little") == n
        assert rx.dropped == n - got  # type: ignore[attr-defined]
    finally:
        rx.shutdown()
        tx.shutdown()


def test_the_vcan_captures_drops_are_a_finding(vcan0: str, tmp_path: Path) -> None:
    out = tmp_path / "capture.log"
    capture = BusCapture(parse_spec(f"socketcan:{vcan0}"), dbc_path(), out)
    tx = can.Bus(interface="socketcan", channel=vcan0)
    try:
        _shrink(capture.bus)  # a capture that fell behind: its buffer overflows
        n = 500
        _send(tx, CAPTURE_ID, n)
        capture.start()
        tx.send(_frame(CAPTURE_ID, n))
    finally:
        capture.stop()
        tx.shutdown()
    got = [m for m in read_capture(out) if m.arbitration_id == CAPTURE_ID]
    assert int.from_bytes(got[-1].data, "little") == n  # the marker, after the drops
    doc = json.loads(clients_path(out).read_text())
    (row,) = doc["clients"]
    assert row["role"] == "capture" and row["dropped"] == n + 1 - len(got) > 0
    bus = {"clients": clients_section(doc, {})}  # the summary's bus.clients
    _verdict, findings = assess(
        mode="lockstep", dt=1e-3, plant_report=None, ecu_report=None, ecu_status={},
        ecu_first_missing=-1, bus=bus, exit_codes={}, signum=0,
    )  # fmt: skip
    (drops,) = [f for f in findings if f.kind == "bus_drops:capture"]
    assert drops.severity == ERROR and drops.count == n + 1 - len(got)
