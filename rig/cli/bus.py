"""``rig bus``: run the user-space CAN bus server in the foreground (for machines without vcan)."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from types import FrameType
from typing import Any

from rig.bus import protocol
from rig.bus.arbitration import DEFAULT_TXQUEUELEN
from rig.bus.pacer import WirePacer, sharpen_timers
from rig.bus.server import DEFAULT_MAX_CLIENTS, DEFAULT_QUEUE_LIMIT, BusServer
from rig.cli._args import check_number, int_at_least
from rig.errors import RigError


def add_subparser(subparsers: argparse._SubParsersAction[Any]) -> None:
    parser = subparsers.add_parser(
        "bus",
        help="run the user-space CAN bus server (rigbus) until Ctrl-C",
        description=(
            "Run the user-space CAN bus: every frame goes to every other client in order, with"
            " server timestamps, like vcan. With --wire timed (the default) the bus has time:"
            " each client is a node with a transmit queue, frames arbitrate and reach the"
            " readers at their end of frame on the wall clock (docs/bus.md). Clients:"
            " can.Bus(interface='rigbus', channel=NAME)."
        ),
    )
    parser.add_argument(
        "--channel",
        default=protocol.DEFAULT_CHANNEL,
        metavar="NAME|PATH",
        help=f"socket name in {protocol.runtime_dir(create=False)} or a path"
        f" (default {protocol.DEFAULT_CHANNEL})",
    )
    parser.add_argument(
        "--tcp", type=int, metavar="PORT", help="also listen on 127.0.0.1:PORT (loopback only)"
    )
    parser.add_argument(
        "--queue",
        type=int,
        default=DEFAULT_QUEUE_LIMIT,
        metavar="N",
        help=f"frames queued per slow client before drops (default {DEFAULT_QUEUE_LIMIT})",
    )
    parser.add_argument(
        "--exit-when-idle",
        type=float,
        metavar="SECONDS",
        help="exit after this long without clients (servers started by `auto` use it)",
    )
    parser.add_argument(
        "--token-file",
        metavar="FILE",
        help=f"TCP token file, mode 0600 (default: ${protocol.TOKEN_ENV} or its file)",
    )
    parser.add_argument(
        "--max-clients",
        type=int,
        default=DEFAULT_MAX_CLIENTS,
        metavar="N",
        help=f"connections at once (default {DEFAULT_MAX_CLIENTS}, fewer under a low ulimit -n)",
    )
    parser.add_argument("--quiet", action="store_true", help="no per-client messages")
    parser.add_argument(
        "--busy-poll-us", type=int_at_least(0), default=0, metavar="US",
        help="before each wait, look at the sockets for up to US µs, yielding the CPU between"
        " looks (rig launch sets it for a lockstep rig whose plant has a CPU to itself;"
        " default 0)",
    )  # fmt: skip
    g = parser.add_argument_group("wire (docs/bus.md, 'The timed wire in real time')")
    g.add_argument("--wire", choices=("timed", "ideal"), default="timed",
                   help="timed: frames take their wire time and arbitrate; ideal: every frame"
                        " reaches the readers at once, like vcan (default timed)")  # fmt: skip
    g.add_argument("--dbc", default=None, help="DBC whose Baudrate / BaudrateCANFD set the rates")
    g.add_argument(
        "--bitrate",
        type=int,
        default=None,
        metavar="BIT/S",
        help="nominal bit rate (default: the DBC's Baudrate, else 500000)",
    )
    g.add_argument(
        "--data-bitrate",
        type=int,
        default=None,
        metavar="BIT/S",
        help="CAN FD data bit rate (default: the DBC's BaudrateCANFD, else 2000000)",
    )
    g.add_argument(
        "--txqueuelen",
        type=int,
        default=DEFAULT_TXQUEUELEN,
        metavar="N",
        help=f"frames per client's transmit queue behind its mailbox (default"
        f" {DEFAULT_TXQUEUELEN}, as Linux); a full one refuses with ENOBUFS",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # every number checked before anything is bound or written (docs/validation.md)
    if args.tcp is not None and not 1 <= args.tcp <= 65535:
        raise RigError(f"--tcp {args.tcp}: a TCP port is 1..65535")
    if args.queue < 1:
        raise RigError(f"--queue {args.queue}: must be at least 1")
    if args.exit_when_idle is not None:
        check_number(args.exit_when_idle, "--exit-when-idle", strict=True)
    if args.max_clients < 1:
        raise RigError(f"--max-clients {args.max_clients}: must be at least 1")
    token = None
    if args.tcp is not None:
        token = protocol.load_token(token_file=args.token_file)
        if token is None:
            raise RigError(
                "--tcp needs a token, or any local user could put frames on the bus: set"
                f" {protocol.TOKEN_ENV} (at least {protocol.MIN_TOKEN} characters) or pass"
                " --token-file FILE (mode 0600); clients need the same token"
            )
    addr = protocol.resolve_channel(args.channel)
    if addr.path is None:
        raise RigError(f"--channel {args.channel}: give a name or a socket path; TCP is --tcp PORT")
    log = logging.getLogger("rig.bus")
    if not log.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("rig bus: %(message)s"))
        log.addHandler(handler)
    log.setLevel(logging.INFO)
    pacer = make_pacer(args)
    server = BusServer(
        addr.path,
        tcp_port=args.tcp,
        queue_limit=args.queue,
        idle_exit=args.exit_when_idle,
        verbose=not args.quiet,
        token=token,
        max_clients=args.max_clients,
        pacer=pacer,
        busy_poll_us=args.busy_poll_us,
    )
    server.start()
    if pacer is not None:
        sharpen_timers()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        server.stop()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        where = str(addr.path)
        if server.tcp_address is not None:
            where += f" and tcp:{server.tcp_address[0]}:{server.tcp_address[1]}"
        wire = "ideal wire" if pacer is None else (
            f"timed wire {pacer.rates.nominal} / {pacer.rates.data} bit/s,"
            f" txqueuelen {pacer.txqueuelen}"
        )  # fmt: skip
        print(f"rig bus: listening on {where}", flush=True)
        print(f"rig bus: {wire}", flush=True)
        server.serve_forever()
        if pacer is not None:
            log.info("%s", pacer.stats)
    finally:
        for sig, handler_ in previous.items():
            signal.signal(sig, handler_)
    return 0


def make_pacer(args: argparse.Namespace) -> WirePacer | None:
    """The timed wire the options ask for (None: ideal); rates from the options, else the DBC."""
    if args.wire == "ideal":
        return None
    from rig.bus.protocol import MAX_TXQUEUELEN
    from rig.bus.wire import Bitrates
    from rig.comm.dbc import bus_attribute, load_dbc

    if not 0 <= args.txqueuelen <= MAX_TXQUEUELEN:
        raise RigError(f"--txqueuelen {args.txqueuelen}: give 0 to {MAX_TXQUEUELEN} frames")
    nominal, data = args.bitrate, args.data_bitrate
    if nominal is None or data is None:
        db = load_dbc(args.dbc)
        nominal = nominal or int(bus_attribute(db, "Baudrate") or 500_000)
        data = data or int(bus_attribute(db, "BaudrateCANFD") or 2_000_000)
    try:
        rates = Bitrates(nominal, data)
    except ValueError as exc:
        raise RigError(f"--bitrate / --data-bitrate: {exc}") from None
    return WirePacer(rates, args.txqueuelen)
