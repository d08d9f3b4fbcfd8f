"""The bus: the user-space CAN bus (``rig bus`` server, python-can interface ``rigbus``) and
bus specs (``open_bus``), shared by the rig and the ECU. See docs/architecture.md, Bus API."""

from __future__ import annotations

from rig.bus.interface import RigBus
from rig.bus.spec import BusSpec, ensure_server, open_bus, parse_spec, vcan_available

__all__ = ["BusSpec", "RigBus", "ensure_server", "open_bus", "parse_spec", "vcan_available"]
