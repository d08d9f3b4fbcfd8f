"""Bus specs (``--bus``): one string picks vcan, the user-space bus, or any python-can bus.

``auto`` prefers a real vcan0 and otherwise falls back to ``rigbus``, starting a detached
``rig bus`` when none runs, so every rig process can be started the same way on any machine.
A server started that way exits by itself after ``AUTO_IDLE_EXIT_S`` without clients (as
``rig bus --help`` promises), so no command leaves one behind. SocketCAN buses are opened as
``rig.bus.socketcan.KernelBus``: python-can's, with the kernel's integer timestamps kept.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from rig.bus import protocol as p
from rig.bus.server import server_pid, server_running
from rig.errors import RigError

ACCEPTED_FORMS = (
    "auto (vcan0 if present, else rigbus, starting `rig bus` if none runs), "
    "rigbus, rigbus:NAME_OR_PATH (e.g. rigbus:rigbus0, or rigbus:./x.sock in a directory only"
    " you can write), rigbus:tcp:PORT (with a token in $CANRIG_BUS_TOKEN), "
    "socketcan[:IFACE] (e.g. socketcan:vcan0), "
    "INTERFACE:CHANNEL for any python-can interface (e.g. virtual:foo)"
)


#: ``can_filters`` of a bus that only sends: no data frame has CAN_ERR_FLAG (bit 29) in its
#: identifier, so neither the rigbus server, nor the kernel (vcan), nor python-can passes any;
#: the bus never wakes up its process nor fills (and drops) a receive queue.
RECEIVE_NOTHING: list[can.typechecking.CanFilter] = [{"can_id": 1 << 29, "can_mask": 1 << 29}]

#: Seconds without clients after which a server started implicitly (``auto``) exits: long
#: enough for the processes of one command to connect one after the other.
AUTO_IDLE_EXIT_S = 10.0


@dataclass(frozen=True)
class BusSpec:
    """A parsed bus spec; ``interface == "auto"`` is resolved by ``open_bus``."""

    interface: str
    channel: str | None = None

    def __str__(self) -> str:
        return self.interface if self.channel is None else f"{self.interface}:{self.channel}"


def parse_spec(spec: str | BusSpec) -> BusSpec:
    """``spec`` as a BusSpec; RigError listing the accepted forms when it is none of them."""
    if isinstance(spec, BusSpec):
        return spec
    text = spec.strip()
    if text == "auto":
        return BusSpec("auto")
    interface, sep, channel = text.partition(":")
    interface = interface.lower()
    if not interface or (sep and not channel):
        raise RigError(f"bad bus spec {spec!r}; accepted: {ACCEPTED_FORMS}")
    if interface == "rigbus":
        return BusSpec("rigbus", channel or p.DEFAULT_CHANNEL)
    if interface == "socketcan":
        return BusSpec("socketcan", channel or "vcan0")
    if interface not in can.VALID_INTERFACES:
        raise RigError(
            f"bad bus spec {spec!r}: {interface!r} is not a python-can interface;"
            f" accepted: {ACCEPTED_FORMS}"
        )
    return BusSpec(interface, channel or None)


def vcan_available(name: str = "vcan0") -> bool:
    """Whether the kernel has the interface ``name``, it is up, and AF_CAN sockets work."""
    sys_dir = Path("/sys/class/net") / name
    if not sys_dir.exists() or not hasattr(socket, "AF_CAN"):
        return False
    with contextlib.suppress(OSError, ValueError):
        if not int((sys_dir / "flags").read_text().strip(), 16) & 0x1:  # IFF_UP
            return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((name,))
    except OSError:
        return False
    return True


@dataclass
class ServerHandle:
    """A ``rig bus`` started by ``ensure_server``; it outlives its starter unless stopped."""

    path: Path
    process: subprocess.Popen[bytes]
    log_path: Path

    @property
    def pid(self) -> int:
        return self.process.pid

    def stop(self, timeout: float = 5.0) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


#: The wire of a server started here unless asked otherwise: ideal. Lockstep models the wire in
#: the plant (pacing it twice would only slow the run), tools need no time; ``rig launch`` in real
#: time asks for ``--wire timed`` (docs/bus.md, "The timed wire in real time").
IDEAL_SERVER = ("--wire", "ideal")


def ensure_server(
    channel: str | None = None,
    *,
    idle_exit: float | None = None,
    timeout: float = 10.0,
    wire_args: tuple[str, ...] = IDEAL_SERVER,
) -> ServerHandle | None:
    """Make sure a rigbus server answers at ``channel``: None if one already does, else the
    handle of a detached ``rig bus`` started now (returns once it accepts connections).
    ``idle_exit``: the new server exits after that many seconds without clients; ``wire_args``:
    its wire options (``rig bus --wire ...``)."""
    addr = p.resolve_channel(channel)
    if addr.path is None:
        raise RigError(
            f"cannot start a server for {addr}; run `rig bus --tcp {addr.port}` yourself"
        )
    path = addr.path
    p.check_socket_dir(path)  # before anything is created beside it (docs/security.md)
    if server_running(path):
        return None
    log_path = Path(str(path) + ".log")
    cmd = [sys.executable, "-m", "rig.cli.main", "bus", "--channel", str(path), "--quiet",
           *wire_args]  # fmt: skip
    if idle_exit is not None:
        cmd += ["--exit-when-idle", str(idle_exit)]
    log_fd = p.open_private(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, "bus log")
    with os.fdopen(log_fd, "ab") as log:
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=log,
            start_new_session=True,  # detached: no SIGINT from the starter's terminal
            close_fds=True,
        )
    handle = ServerHandle(path=path, process=proc, log_path=log_path)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if server_running(path, timeout=0.2):
            # lost a start race against another starter: its server answers, ours has exited
            return handle if proc.poll() is None else None
        if proc.poll() is not None:
            if server_running(path, timeout=0.2):
                return None
            raise RigError(
                f"`rig bus --channel {path}` exited with status {proc.returncode}:"
                f" {_tail(log_path)} (log: {log_path})"
            )
        time.sleep(0.01)
    handle.stop()
    raise RigError(
        f"`rig bus --channel {path}` did not accept connections in {timeout:.0f} s"
        f" (log: {log_path})"
    )


def _tail(path: Path, lines: int = 3) -> str:
    try:
        return " / ".join(path.read_text(errors="replace").strip().splitlines()[-lines:])
    except OSError:
        return "(no log)"


def open_bus(spec: str | BusSpec = "auto", **kwargs: Any) -> can.BusABC:
    """Open the bus named by ``spec`` (see ``ACCEPTED_FORMS``); ``kwargs`` go to ``can.Bus``
    (``fd``, ``receive_own_messages``, ``can_filters`` ...). RigError when it cannot be opened."""
    parsed = parse_spec(spec)
    if parsed.interface == "auto":
        if vcan_available("vcan0"):
            parsed = BusSpec("socketcan", "vcan0")
        else:
            ensure_server(None, idle_exit=AUTO_IDLE_EXIT_S)
            parsed = BusSpec("rigbus", p.DEFAULT_CHANNEL)
    try:
        if parsed.interface == "socketcan":
            from rig.bus.socketcan import KernelBus

            return KernelBus(channel=parsed.channel or "vcan0", **kwargs)
        return can.Bus(interface=parsed.interface, channel=parsed.channel, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        hint = ""
        if parsed.interface == "socketcan" and not vcan_available(parsed.channel or "vcan0"):
            hint = (
                f"; no usable SocketCAN {parsed.channel} here (`sudo modprobe vcan && sudo ip link"
                f" add dev {parsed.channel} type vcan && sudo ip link set up {parsed.channel}`,"
                " or use --bus rigbus)"
            )
        raise RigError(f"cannot open bus {spec!s} ({parsed}): {exc}{hint}") from exc


def pid_of_server(channel: str | None = None) -> int | None:
    """The pid of the server at ``channel`` (from its lock file), if one runs."""
    addr = p.resolve_channel(channel, create_dir=False)
    if addr.path is None or not server_running(addr.path):
        return None
    pid = server_pid(addr.path)
    if pid is not None:
        with contextlib.suppress(OSError):
            os.kill(pid, 0)
            return pid
    return None
