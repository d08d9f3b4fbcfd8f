"""The kernel bus busy-polls as the rigbus bus does (``rig.bus.busypoll``): frames that come
while it spins and after it blocks both arrive, and a receive with nothing to read still ends
with its timeout. Run with ``make test-socketcan`` (UML guest) or natively with a vcan0."""

from __future__ import annotations

import can
import pytest

from rig.bus.spec import open_bus

pytestmark = pytest.mark.socketcan

PROBE_ID = 0x5A7  # no rig frame's ID (the DBC's are 0x100..0x2FF)


def test_a_busy_polling_kernel_bus_receives_and_times_out(vcan0: str) -> None:
    rx = open_bus(f"socketcan:{vcan0}", busy_poll_us=2000, can_filters=[
        {"can_id": PROBE_ID, "can_mask": 0x7FF, "extended": False}])  # fmt: skip
    tx = can.Bus(interface="socketcan", channel=vcan0)
    try:
        assert rx.recv(timeout=0.05) is None  # spins 2 ms, blocks the rest, then gives up
        for i in range(3):
            tx.send(can.Message(arbitration_id=PROBE_ID, data=bytes([i]), is_extended_id=False))
        got = [rx.recv(timeout=2.0) for _ in range(3)]
        assert [bytes(m.data) for m in got if m is not None] == [b"\x00", b"\x01", b"\x02"]
    finally:
        rx.shutdown()
        tx.shutdown()
