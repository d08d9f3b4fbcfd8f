"""canrig's pytest plugin (entry point ``pytest11``): HIL fixtures, options and markers."""

from __future__ import annotations

import pytest


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "socketcan: needs a real SocketCAN vcan0")
    config.addinivalue_line("markers", "realtime: runs on the wall clock at 1 kHz")
    config.addinivalue_line("markers", "slow: takes more than a few seconds")
