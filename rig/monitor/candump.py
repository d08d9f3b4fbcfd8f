"""candump's output formats, byte for byte, so ``rig dump`` output feeds candump's tools.

Matched version: **can-utils 2020.11.0** (the Debian bookworm package ``can-utils 2020.11.0-1``,
what ``apt-get install can-utils`` gives on these machines), read from its source
(``candump.c``, ``lib.c``: ``sprint_canframe``, ``sprint_long_canframe``) and checked against the
installed ``/usr/bin/candump`` binary (see ``tests/test_monitor.py``). In that version:

- default line: ``printf(" %s", "")``, the timestamp, ``printf(" %s", "")``,
  ``printf("%*s", max_devname_len, devname)`` (interface names right-aligned to the longest name
  seen or given), ``-x`` info ``"  RX - -"`` / ``"  TX B E"`` (``B`` = BRS, ``E`` = ESI), two
  spaces, then ``sprint_long_canframe``: SFF ``123`` + two spaces (indented by five spaces once any
  EFF frame has been seen), EFF ``%08X`` + two spaces, classic length `` [%d] `` (one digit),
  FD length ``[%02d] ``, each byte `` %02X``; RTR (classic) ``" remote request"``; error frames
  (id with ``CAN_ERR_FLAG``) get ``ERRORFRAME`` at a fixed column; ``-a`` ASCII only for <= 8 bytes.
  A 0-length frame keeps the space after ``]`` (e.g. ``"123   [0] "``).
- timestamps (``timeval_of``): candump prints the kernel's ``timeval``, whose ``tv_usec`` is the
  kernel's nanoseconds truncated (not rounded); the same for every ``-t`` mode and ``-L``.
  ``-ta`` ``(%010lu.%06lu) ``, ``-tA`` ``(%Y-%m-%d %H:%M:%S.%06lu) `` in local time,
  ``-td``/``-tz`` ``(%03lu.%06lu) `` (``-tz`` from the first frame, ``-td`` from the previous one;
  the reference is re-taken while its seconds are 0, a candump quirk kept here).
- ``-L``: ``(%010lu.%06lu) %*s %s%s`` with ``sprint_canframe``: ``123#11223344``,
  ``12345678#...``, FD ``123##<flags hex><data>``, RTR ``123#R`` or ``123#R<dlc>``; ``-x`` appends
  `` R``/`` T``.
- no DLC-8 (``len8_dlc``) handling. candump prints ``canfd_frame.flags`` as the kernel hands
  them, and kernels since 6.1 set ``CANFD_FDF`` (0x04) on every CAN FD frame they deliver (seen
  on vcan0 in the UML 7.2 guest: a BRS frame prints ``##5``). python-can drops that flag, so
  ``fd_flags_of`` adds it back for FD frames: the output is what candump shows on a current kernel.
  Colour (``-c``) is not implemented (candump's default is off).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from decimal import ROUND_FLOOR, Decimal
from pathlib import Path

import can

CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_SFF_MASK = 0x000007FF
CAN_EFF_MASK = 0x1FFFFFFF
CAN_ERR_MASK = 0x1FFFFFFF
CANFD_BRS = 0x01
CANFD_ESI = 0x02
CANFD_FDF = 0x04  # kernel >= 6.1: set on every CAN FD frame delivered to CAN_RAW
CAN_MAX_DLEN = 8
CANFD_MAX_DLEN = 64

# lib.h view flags
VIEW_ASCII = 0x1
VIEW_BINARY = 0x2
VIEW_SWAP = 0x4
VIEW_ERROR = 0x8
VIEW_INDENT_SFF = 0x10
SWAP_DELIMITER = "`"

TS_MODES = ("a", "A", "d", "z")
_EXTRA_M_INFO = ("- -", "B -", "- E", "B E")

Timeval = tuple[int, int]


def can_id_of(msg: can.Message) -> int:
    """The SocketCAN ``can_id`` of a message: the identifier plus EFF/RTR/ERR flags."""
    if msg.is_error_frame:  # kernel error frames never carry CAN_EFF_FLAG
        cid = (msg.arbitration_id & CAN_ERR_MASK) | CAN_ERR_FLAG
    elif msg.is_extended_id:
        cid = (msg.arbitration_id & CAN_EFF_MASK) | CAN_EFF_FLAG
    else:
        cid = msg.arbitration_id & CAN_SFF_MASK
    if msg.is_remote_frame:
        cid |= CAN_RTR_FLAG
    return cid


def fd_flags_of(msg: can.Message) -> int:
    """``canfd_frame.flags`` as a current kernel hands it to candump (FDF, BRS, ESI); 0 for
    classic frames."""
    if not msg.is_fd:
        return 0
    brs = CANFD_BRS if msg.bitrate_switch else 0
    return CANFD_FDF | brs | (CANFD_ESI if msg.error_state_indicator else 0)


def _maxdlen(msg: can.Message) -> int:
    return CANFD_MAX_DLEN if msg.is_fd else CAN_MAX_DLEN


def _frame_len(msg: can.Message) -> int:
    """``cf->len`` capped to maxdlen; a remote frame has no data but carries the requested DLC."""
    n = msg.dlc if (msg.is_remote_frame and not msg.is_fd) else len(msg.data)
    return min(n, _maxdlen(msg))


def timeval_of(timestamp: float) -> Timeval:
    """The ``(tv_sec, tv_usec)`` candump prints for a python-can timestamp: truncated to 1 µs,
    as the kernel truncates its nanoseconds to a ``timeval``.

    From vcan (``rig.bus.socketcan.KernelTime``) the kernel's integer nanoseconds are used, so
    the line is candump's byte for byte. A plain float (rigbus, a log read back) is truncated
    in the shortest decimal that gives back that float (``repr``): a timestamp read from
    ``(1700000000.123456)`` is the float nearest 1700000000.123456, slightly below it, and
    must print as ``.123456`` again, not ``.123455``.
    """
    ns = getattr(timestamp, "ns", None)
    if isinstance(ns, int):
        usec = ns // 1000
    else:
        usec = int((Decimal(repr(float(timestamp))) * 1_000_000).to_integral_value(ROUND_FLOOR))
    sec, frac = divmod(usec, 1_000_000)
    return sec, frac


def sprint_canframe(msg: can.Message, sep: bool = False) -> str:
    """lib.c ``sprint_canframe``: the compact ``<id>#<data>`` form of ``-L`` and ``cansend``."""
    cid = can_id_of(msg)
    if cid & CAN_ERR_FLAG:
        out = f"{cid & (CAN_ERR_MASK | CAN_ERR_FLAG):08X}#"
    elif cid & CAN_EFF_FLAG:
        out = f"{cid & CAN_EFF_MASK:08X}#"
    else:
        out = f"{cid & CAN_SFF_MASK:03X}#"
    maxdlen = _maxdlen(msg)
    length = _frame_len(msg)
    if maxdlen == CAN_MAX_DLEN and cid & CAN_RTR_FLAG:
        out += "R"
        if 0 < length <= CAN_MAX_DLEN:
            out += f"{length:X}"
        return out
    if maxdlen == CANFD_MAX_DLEN:
        out += f"#{fd_flags_of(msg) & 0xF:X}"
        if sep and length:
            out += "."
    data = bytes(msg.data[:length])
    return out + (data.hex(".") if sep else data.hex()).upper()


def sprint_long_canframe(msg: can.Message, view: int = 0) -> str:
    """lib.c ``sprint_long_canframe``: the default candump column layout of id, length, data."""
    cid = can_id_of(msg)
    maxdlen = _maxdlen(msg)
    length = _frame_len(msg)
    data = bytes(msg.data[:length])

    # memset(buf, ' ', 15), the id at buf[0] (buf[5] for indented SFF), the length after it
    if cid & CAN_ERR_FLAG:
        out = f"{cid & (CAN_ERR_MASK | CAN_ERR_FLAG):08X}  "
    elif cid & CAN_EFF_FLAG:
        out = f"{cid & CAN_EFF_MASK:08X}  "
    elif view & VIEW_INDENT_SFF:
        out = f"     {cid & CAN_SFF_MASK:03X}  "
    else:
        out = f"{cid & CAN_SFF_MASK:03X}  "
    if maxdlen == CAN_MAX_DLEN:
        out += f" [{length}] "
        if cid & CAN_RTR_FLAG:
            return out + " remote request"
    else:
        out += f"[{length // 10}{length % 10}] "

    if not view & (VIEW_SWAP | VIEW_BINARY):  # the common case, in one call
        if length:
            out += " " + data.hex(" ").upper()
        if length <= CAN_MAX_DLEN and (cid & CAN_ERR_FLAG or view & VIEW_ASCII):
            out += _ascii_or_error(cid, data, view, 3)
        return out

    order = range(length - 1, -1, -1) if view & VIEW_SWAP else range(length)
    dlen = 9 if view & VIEW_BINARY else 3
    for n, i in enumerate(order):
        lead = " " if (n == 0 or not view & VIEW_SWAP) else SWAP_DELIMITER
        out += lead + (f"{data[i]:08b}" if view & VIEW_BINARY else f"{data[i]:02X}")

    if length > CAN_MAX_DLEN:
        return out
    return out + _ascii_or_error(cid, data, view, dlen)


def _ascii_or_error(cid: int, data: bytes, view: int, dlen: int) -> str:
    """The ERRORFRAME marker or the ``-a`` column, at a fixed column behind <= 8 data bytes."""
    length = len(data)
    if cid & CAN_ERR_FLAG:
        return "ERRORFRAME".rjust(dlen * (8 - length) + 13)
    if not view & VIEW_ASCII:
        return ""
    quote = "`" if view & VIEW_SWAP else "'"
    order = range(length - 1, -1, -1) if view & VIEW_SWAP else range(length)
    text = "".join(chr(data[i]) if 0x1F < data[i] < 0x7F else "." for i in order)
    return quote.rjust(dlen * (8 - length) + 4) + text + quote


def format_timestamp(ts_mode: str | None, tv: Timeval, ref: Timeval | None = None) -> str:
    """candump's ``-t`` prefix (with its trailing space); ``ref`` is the d/z reference timeval."""
    sec, usec = tv
    if ts_mode is None:
        return ""
    if ts_mode == "a":
        return f"({sec:010d}.{usec:06d}) "
    if ts_mode == "A":
        stamp = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(sec))
        return f"({stamp}.{usec:06d}) "
    if ts_mode in ("d", "z"):
        rsec, rusec = ref if ref is not None and ref[0] != 0 else tv
        dsec, dusec = sec - rsec, usec - rusec
        if dusec < 0:
            dsec, dusec = dsec - 1, dusec + 1_000_000
        if dsec < 0:
            dsec = dusec = 0
        return f"({dsec:03d}.{dusec:06d}) "
    raise ValueError(f"unknown timestamp mode {ts_mode!r}")


def format_default(
    msg: can.Message,
    iface: str,
    width: int = 0,
    ts_mode: str | None = None,
    *,
    view: int = 0,
    extra: bool = False,
    ref: Timeval | None = None,
) -> str:
    """One line of plain ``candump [-t X] [-a] [-x] IFACE`` output, without the newline.

    ``view`` must already hold ``VIEW_INDENT_SFF`` once an EFF frame was seen (use `Candump`
    for that state); ``ref`` is the timeval ``-td``/``-tz`` count from.
    """
    line = " " + format_timestamp(ts_mode, timeval_of(msg.timestamp), ref) + " "
    line += iface.rjust(width)
    if extra:
        line += ("  RX " if msg.is_rx else "  TX ") + _EXTRA_M_INFO[fd_flags_of(msg) & 3]
    return line + "  " + sprint_long_canframe(msg, view)


def format_log(msg: can.Message, iface: str, width: int = 0, *, extra: bool = False) -> str:
    """One line of ``candump -L`` (the ``-l`` log file format), without the newline."""
    sec, usec = timeval_of(msg.timestamp)
    tail = (" R" if msg.is_rx else " T") if extra else ""
    return f"({sec:010d}.{usec:06d}) {iface.rjust(width)} {sprint_canframe(msg)}{tail}"


@dataclass
class Candump:
    """candump's per-run state: name width, SFF indent after the first EFF frame, d/z reference."""

    ts_mode: str | None = None
    log_format: bool = False
    ascii: bool = False
    binary: bool = False
    swap: bool = False
    extra: bool = False
    names: Iterable[str] = ()
    width: int = field(init=False, default=0)
    view: int = field(init=False, default=0)
    last_tv: Timeval = field(init=False, default=(0, 0))

    def __post_init__(self) -> None:
        if self.ts_mode is not None and self.ts_mode not in TS_MODES:
            raise ValueError(f"unknown timestamp mode {self.ts_mode!r}")
        self.width = max((len(n) for n in self.names), default=0)
        self.view = (
            (VIEW_ASCII if self.ascii else 0)
            | (VIEW_BINARY if self.binary else 0)
            | (VIEW_SWAP if self.swap else 0)
        )

    def format(self, msg: can.Message, iface: str) -> str:
        """The line candump prints for ``msg`` received on ``iface`` (no newline)."""
        self.width = max(self.width, len(iface))
        if can_id_of(msg) & CAN_EFF_FLAG:
            self.view |= VIEW_INDENT_SFF
        if self.log_format:
            return format_log(msg, iface, self.width, extra=self.extra)
        tv = timeval_of(msg.timestamp)
        if self.ts_mode in ("d", "z") and self.last_tv[0] == 0:
            self.last_tv = tv
        line = format_default(
            msg, iface, self.width, self.ts_mode, view=self.view, extra=self.extra, ref=self.last_tv
        )
        if self.ts_mode == "d":
            self.last_tv = tv
        return line


def dropcount_line(dropped: int, iface: str, total: int) -> str:
    """candump.c's line when a socket's drop count (``SO_RXQ_OVFL``) moved since the last frame:
    ``"DROPCOUNT: dropped %u CAN frame%s on '%s' socket (total drops %u)"`` (u32 counts)."""
    dropped &= 0xFFFFFFFF
    plural = "s" if dropped > 1 else ""
    return (
        f"DROPCOUNT: dropped {dropped} CAN frame{plural} on '{iface}' socket"
        f" (total drops {total & 0xFFFFFFFF})"
    )


def display_name(channel: object, fallback: str) -> str:
    """The interface name candump would print: kernel names as they are, a rigbus socket path
    as its stem (``/run/.../rigbus0.sock`` is ``rigbus0``, as ``-L`` lines and the run's
    ``capture.log`` name it); ``fallback`` when the message has no string channel."""
    if isinstance(channel, str) and channel:
        return Path(channel).stem if "/" in channel else channel
    return fallback


class CandumpLogWriter:
    """A python-can listener writing ``candump -l`` log lines: the very lines ``-L`` prints
    (same names, name width and truncated timestamps), so a ``--log x.log`` and the terminal
    agree byte for byte. (python-can's own ``.log`` writer rounds timestamps with ``%f``.)"""

    def __init__(self, path: str | Path, names: Iterable[str] = (), *, extra: bool = False):
        self.file = open(path, "w", encoding="ascii")  # noqa: SIM115 (closed by stop())
        self.width = max((len(n) for n in names), default=0)
        self.extra = extra

    def on_message_received(self, msg: can.Message) -> None:
        iface = display_name(msg.channel, "can")
        self.width = max(self.width, len(iface))
        self.file.write(format_log(msg, iface, self.width, extra=self.extra) + "\n")

    def stop(self) -> None:
        self.file.close()
