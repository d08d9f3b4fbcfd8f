"""``rig traffic``: background traffic on a bus (a rest-bus of DBC nodes, a replayed capture, a
load at a given percentage), so a run shows what other nodes do to the actuator frame.

In lockstep pass the same SPECs to ``rig launch --traffic`` (or ``rig sim --impl hil``) instead:
the timed wire models them on simulated time, deterministically (docs/bus.md).
"""

from __future__ import annotations

import argparse
from typing import Any


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "traffic", help="send background traffic on a bus (rest-bus, replay, load)",
        description=__doc__,
    )  # fmt: skip
    p.add_argument(
        "spec",
        nargs="+",
        metavar="SPEC",
        help="restbus:NODE[,NODE][@FILE.dbc] | replay:FILE.log | load:PCT:ID[,ID]",
    )
    p.add_argument("--bus", default="auto", help="auto (default), rigbus[:PATH], socketcan:vcan0")
    p.add_argument("--dbc", default=None, help="the rig's DBC (its IDs are never sent)")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds (default: until Ctrl-C / SIGTERM)",
    )
    p.add_argument(
        "--bitrate",
        type=int,
        default=None,
        metavar="BIT/S",
        help="nominal bit rate a load:PCT is computed for (default: the DBC's)",
    )
    p.add_argument("--list", action="store_true", help="print the sources and exit")
    p.set_defaults(func=run)  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from rig.bus.spec import RECEIVE_NOTHING, open_bus
    from rig.bus.wire import Bitrates
    from rig.comm.dbc import bus_attribute, load_dbc
    from rig.errors import RigError
    from rig.process import StopFlag
    from rig.run.traffic import parse_all
    from rig.run.traffic_process import send_traffic

    if args.duration is not None and args.duration <= 0:
        raise RigError(f"--duration {args.duration}: give a positive number of seconds")
    db = load_dbc(args.dbc)
    nominal = args.bitrate or int(bus_attribute(db, "Baudrate") or 500_000)
    try:
        rates = Bitrates(nominal, int(bus_attribute(db, "BaudrateCANFD") or 2_000_000))
    except ValueError as exc:
        raise RigError(f"--bitrate: {exc}") from None
    sources = parse_all(args.spec, db, rates)
    for s in sources:
        what = ", ".join(f"{p.name} every {p.period_ns / 1e3:g} µs" for p in s.periodic)
        print(f"traffic: node {s.node}: {what or f'{len(s.replay)} replayed frames'}", flush=True)
    if args.list:
        return 0
    stop = StopFlag()
    # one connection per source: on a timed rigbus each is a node with its own queue, as in
    # lockstep; they only send (RECEIVE_NOTHING keeps their receive queues empty)
    buses: dict[str, Any] = {}
    try:
        for s in sources:
            buses[s.node] = open_bus(args.bus, fd=True, can_filters=RECEIVE_NOTHING)
        rep = send_traffic(buses, sources, duration_s=args.duration, should_stop=stop)
    finally:
        for b in buses.values():
            b.shutdown()
    print(f"traffic: sent {rep.sent} frames, refused {rep.refused}, worst lateness "
          f"{rep.behind_s * 1e3:.1f} ms", flush=True)  # fmt: skip
    return 0  # a stop by signal is how a traffic run normally ends
