"""canrig: the rig side of a software-only HIL CAN rig (plant emulator, bus, launcher, monitor)."""

from __future__ import annotations

__version__ = "0.1.0"
