"""SocketCAN tests: they need a real kernel ``vcan0``.

Outside the UML guest, tests marked ``socketcan`` are skipped when there is no usable vcan0,
with a message saying how to run them. Inside the guest (``CANRIG_IN_UML=1``, set by
tools/uml/uml.py) a missing vcan0 is a failure, never a skip.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

CHANNEL = "vcan0"
IN_GUEST = os.environ.get("CANRIG_IN_UML") == "1"
HOW_TO_RUN = (
    "needs a SocketCAN vcan0: run `make test-socketcan` (UML guest with vcan0), or natively on "
    "Linux: sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0"
)


def vcan_problem(channel: str = CHANNEL) -> str | None:
    """None if ``channel`` is a usable, up CAN interface, else why not."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN (not Linux?)"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"the kernel has no CAN_RAW sockets ({exc})"
    try:
        s.bind((channel,))
    except OSError as exc:
        return f"cannot bind a CAN_RAW socket to {channel} ({exc})"
    finally:
        s.close()
    flags = Path(f"/sys/class/net/{channel}/flags")
    try:
        if not int(flags.read_text(), 16) & 0x1:  # IFF_UP
            return f"{channel} is down (sudo ip link set up {channel})"
    except (OSError, ValueError):
        pass
    return None


def fd_problem(channel: str = CHANNEL) -> str | None:
    """None if ``channel`` takes CAN FD frames (MTU 72), else why not."""
    try:
        mtu = int(Path(f"/sys/class/net/{channel}/mtu").read_text())
    except (OSError, ValueError) as exc:
        return f"cannot read the MTU of {channel} ({exc})"
    if mtu < 72:
        return f"{channel} has MTU {mtu}, not CAN FD (sudo ip link set {channel} mtu 72)"
    return None


_PROBLEM: str | None = None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # Session-wide hook: also covers socketcan-marked tests outside this folder (examples/).
    global _PROBLEM
    marked = [it for it in items if it.get_closest_marker("socketcan") is not None]
    if not marked:
        return
    _PROBLEM = vcan_problem()
    if _PROBLEM is None or IN_GUEST:
        return  # in the guest, _require_vcan fails the tests instead
    skip = pytest.mark.skip(reason=f"{_PROBLEM}; {HOW_TO_RUN}")
    for it in marked:
        it.add_marker(skip)


class _GuestGuard:
    """Registered as a plugin so it applies to every socketcan test of the session."""

    @pytest.hookimpl(tryfirst=True)
    def pytest_runtest_setup(self, item: pytest.Item) -> None:
        if IN_GUEST and _PROBLEM is not None and item.get_closest_marker("socketcan"):
            pytest.fail(f"inside the UML guest (CANRIG_IN_UML=1) but {_PROBLEM}", pytrace=False)


def pytest_configure(config: pytest.Config) -> None:
    if not config.pluginmanager.has_plugin("canrig-socketcan-guest-guard"):
        config.pluginmanager.register(_GuestGuard(), "canrig-socketcan-guest-guard")


@pytest.fixture
def vcan0() -> str:
    """The channel name; fails (guest) or skips (host) when it is unusable."""
    problem = vcan_problem()
    if problem:
        if IN_GUEST:
            pytest.fail(f"inside the UML guest but {problem}", pytrace=False)
        pytest.skip(f"{problem}; {HOW_TO_RUN}")
    return CHANNEL


@pytest.fixture
def vcan0_fd(vcan0: str) -> str:
    """Like ``vcan0``, and the channel takes CAN FD frames."""
    problem = fd_problem(vcan0)
    if problem:
        if IN_GUEST:
            pytest.fail(f"inside the UML guest but {problem}", pytrace=False)
        pytest.skip(f"{problem}; {HOW_TO_RUN}")
    return vcan0
