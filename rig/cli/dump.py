"""``rig dump``: candump for any bus (vcan0, the user-space rigbus, any python-can bus).

Output is byte-for-byte candump's (can-utils 2020.11.0, see `rig.monitor.candump`), so
``rig dump -L`` captures replay with ``canplayer`` and decode with ``cantools decode``; on top
of candump it decodes frames with the DBC (``--decode``), writes logs (``--log``: ``.log`` holds
the very lines ``-L`` prints; ``.asc``, ``.blf``, ``.mf4`` (ASAM MDF4) ... through python-can)
and shows per-ID timing, E2E and bus-load statistics (``--stats``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

import can
from cantools.database.can import Database

from rig.errors import RigError
from rig.monitor.candump import TS_MODES, Candump, CandumpLogWriter, display_name, dropcount_line
from rig.monitor.filters import SYNTAX, FilterSet, parse_dump_args

#: candump-style bare names that are not bus specs of their own (``rig dump vcan0``).
_BARE_SPECS = ("auto", "rigbus", "socketcan")


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "dump",
        help="candump-style monitor of a bus (filters, -L log format, DBC decoding, statistics)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=(
            "FILTERS are candump's: [IFNAME][,filter]* with filter = " + SYNTAX + ". "
            "e.g. `rig dump vcan0,100:7FF,110:7FF` or `rig dump --bus rigbus 300~7F0`."
        ),
    )
    p.add_argument("--bus", help="bus spec: auto, socketcan:vcan0, rigbus[:PATH], virtual:NAME")
    p.add_argument("-L", dest="log_format", action="store_true", help="candump -L log format")
    p.add_argument("-t", dest="ts_mode", choices=TS_MODES, help="timestamps: a, A, d, z")
    p.add_argument("-a", dest="ascii", action="store_true", help="add ASCII (candump -a)")
    p.add_argument("-x", dest="extra", action="store_true", help="RX/TX, BRS, ESI (candump -x)")
    p.add_argument("--decode", action="store_true", help="decode each frame with the DBC")
    p.add_argument("--dbc", help="DBC file (default: $CANRIG_DBC or the project's)")
    p.add_argument("--stats", action="store_true", help="per-ID statistics instead of frames")
    p.add_argument("--interval", type=float, default=1.0, help="--stats refresh period, s")
    p.add_argument("-n", dest="count", type=int, help="stop after COUNT frames")
    p.add_argument("--duration", type=float, help="stop after S seconds")
    p.add_argument("--log", help="also write every frame to FILE (.log, .asc, .blf, .mf4 ...)")
    p.add_argument("--filter", action="append", default=[], help="comma-separated candump filters")
    p.add_argument("filters", nargs="*", metavar="FILTERS", help="[IFNAME][,filter]*")
    p.set_defaults(func=run)


def _spec_for(bus: str | None, name: str | None) -> str:
    """The bus spec: --bus, else a candump-style interface name (``vcan0`` -> socketcan)."""
    if bus:
        return bus
    if name is None or name == "any":
        return "auto"
    if ":" in name or name in _BARE_SPECS:
        return name
    return f"socketcan:{name}"


def _open(spec: str) -> can.BusABC:
    from rig.bus.spec import open_bus

    try:
        return open_bus(spec, fd=True)
    except RigError:
        raise
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise RigError(f"cannot open bus {spec!r}: {exc}") from exc


def _open_logger(path: str, channel: str, *, extra: bool) -> Any:
    """``.log``: candump's own log lines (as ``-L``); anything else: python-can's writer."""
    suffix = Path(path).suffix.lower()
    try:
        if suffix == ".log":
            return CandumpLogWriter(path, [channel], extra=extra)
        return can.Logger(path)
    except (ValueError, NotImplementedError) as exc:
        raise RigError(f"--log {path}: {exc} (use .log, .asc, .blf or .mf4)") from exc
    except OSError as exc:
        raise RigError(f"--log {path}: cannot write: {exc}") from exc


def format_decoded(db: Database, msg: can.Message, status: str | None) -> str | None:
    """``cantools decode``-style text of a frame: name, then ``signal=value unit`` pairs."""
    try:
        message = db.get_message_by_frame_id(msg.arbitration_id)
    except KeyError:
        return None
    if bool(message.is_extended_frame) != bool(msg.is_extended_id):
        return None
    try:
        values = message.decode_simple(
            bytes(msg.data), decode_choices=True, scaling=True, allow_truncated=True
        )
    except Exception as exc:  # cantools raises several kinds; the frame is at fault
        return f"    {message.name}: cannot decode: {exc}"
    parts = []
    for sig in message.signals:
        if sig.name in values:
            unit = f" {sig.unit}" if sig.unit else ""
            parts.append(f"{sig.name}={values[sig.name]}{unit}")
    e2e = f" [E2E {status}]" if status else ""
    return f"    {message.name}{e2e}: " + ", ".join(parts)


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[list[bool]]:
    """SIGINT/SIGTERM/SIGHUP end the loop between frames (as candump's ``running = 0``)."""
    flag = [False]

    def handler(signum: int, frame: FrameType | None) -> None:
        flag[0] = True

    previous: dict[int, Any] = {}
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        with contextlib.suppress(ValueError, OSError):  # not the main thread: keep defaults
            previous[sig] = signal.signal(sig, handler)
    try:
        yield flag
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


def run(args: argparse.Namespace) -> int:
    name, filters = parse_dump_args(args.filters, args.filter)
    if args.count is not None and args.count < 1:
        raise RigError(f"-n {args.count}: COUNT must be at least 1")
    if args.interval <= 0:
        raise RigError(f"--interval {args.interval}: must be > 0")
    if args.log_format and args.ascii:
        raise RigError("-L with -a: the log format has no ASCII column (as candump)")
    db: Database | None = None
    if args.decode or args.stats or args.dbc:
        from rig.comm.dbc import load_dbc

        db = load_dbc(args.dbc)
    spec = _spec_for(args.bus, name)
    fallback = name if name and ":" not in name else spec.rpartition(":")[2] or spec
    fallback = display_name(fallback, "can")
    dumper = Candump(
        ts_mode=args.ts_mode,
        log_format=args.log_format,
        ascii=args.ascii,
        extra=args.extra,
        names=[fallback],
    )
    # from here on a Ctrl-C only ends the loop: the log is flushed, the final table shown
    with _stop_on_signals() as stop:
        bus = _open(spec)
        logger = None
        try:
            logger = _open_logger(args.log, fallback, extra=args.extra) if args.log else None
            return _loop(args, bus, dumper, filters, db, logger, fallback, sys.stdout, stop)
        finally:
            if logger is not None:
                logger.stop()
            bus.shutdown()


def _loop(
    args: argparse.Namespace,
    bus: can.BusABC,
    dumper: Candump,
    filters: FilterSet,
    db: Database | None,
    logger: can.Listener | CandumpLogWriter | None,
    fallback: str,
    out: TextIO,
    stop: list[bool],
) -> int:
    from rig.comm.codec import Codec

    stats = None
    if args.stats:
        from rig.monitor.stats import BusStats  # needs rig.bus.load; only --stats pays for it

        stats = BusStats(db)
    codec = Codec(db) if (args.decode and db is not None) else None
    start = time.monotonic()
    deadline = start + args.duration if args.duration is not None else None
    next_table = start + args.interval
    seen = 0
    # the bus's drop total (rigbus: told by the server; vcan: SO_RXQ_OVFL), as candump checks it
    last_drops = int(getattr(bus, "dropped", 0) or 0)
    try:
        while not stop[0]:
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            if stats is not None and now >= next_table:
                _show_table(out, stats, now - start, final=False)
                next_table = now + args.interval
            timeout = 0.1 if deadline is None else max(0.0, min(0.1, deadline - now))
            msg = bus.recv(timeout)
            if msg is None or not filters.matches(msg):
                continue
            seen += 1
            msg.channel = display_name(msg.channel, fallback)  # one name in -L and --log
            drops = int(getattr(bus, "dropped", 0) or 0)
            if drops != last_drops and stats is None:
                out.write(dropcount_line(drops - last_drops, msg.channel, drops) + "\n")
            last_drops = drops
            if logger is not None:
                logger.on_message_received(msg)
            if stats is not None:
                stats.add(msg)
            else:
                line = dumper.format(msg, msg.channel)
                if db is not None and args.decode:
                    status = None
                    if codec is not None and not msg.is_error_frame:
                        status = codec.decode_message(msg)[0].value
                    decoded = format_decoded(db, msg, status)
                    if decoded:
                        line += "\n" + decoded
                out.write(line + "\n")
                out.flush()
            if args.count is not None and seen >= args.count:
                break
        if stats is not None:
            _show_table(out, stats, time.monotonic() - start, final=True)
    except BrokenPipeError:
        # `rig dump | head`: the reader is gone; stop quietly, and keep the interpreter's
        # final flush of stdout from raising again.
        with contextlib.suppress(OSError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, out.fileno())
        return 0
    return 0


def _show_table(out: TextIO, stats: Any, elapsed: float, *, final: bool) -> None:
    redraw = not final and out.isatty()
    out.write(("\x1b[H\x1b[2J" if redraw else "") + stats.table(elapsed) + "\n")
    if not redraw:
        out.write("\n")
    out.flush()
