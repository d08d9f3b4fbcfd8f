"""SocketCAN tests: they need a real kernel ``vcan0``.

Outside the UML guest, tests marked ``socketcan`` are skipped when there is no usable vcan0,
with a message saying how to run them. Inside the guest (``CANRIG_IN_UML=1``, set by
tools/uml/uml.py) a missing vcan0 is a failure, never a skip.
"""

from __future__ import annotations

import os

import pytest
from _canutils import CHANNEL, fd_problem, vcan_problem

IN_GUEST = os.environ.get("CANRIG_IN_UML") == "1"
HOW_TO_RUN = (
    "needs a SocketCAN vcan0: run `make test-socketcan` (UML guest with vcan0), or natively on "
    "Linux: sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0"
)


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
