"""``ecu``: the ECU process (``ecu run``), a thin shell around ``ecu.core`` and ``ecu.runtime``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tempfile
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from ecu.calibration import ControllerParams
from ecu.controllers import make_controller
from ecu.core import EcuCore
from ecu.runtime import DEFAULT_IDLE_EXIT_S, DEFAULT_STALE_S, run_ecu
from rig.bus.interface import RigBus
from rig.bus.spec import open_bus
from rig.choices import CASES, CONTROLLERS, SPLITS
from rig.comm.dbc import dbc_path
from rig.comm.recordfile import RecordWriter, chunk_rows
from rig.comm.records import ECU_FIELDS
from rig.comm.rignames import rig_names, run_dbc
from rig.comm.roles import check_force_range, load_checked
from rig.errors import RigError
from rig.process import StopFlag, lock_memory_if_asked, settle_heap
from rig.view.entities import Limits
from rig.view.feeder import TickFeeder
from rig.view.recorder import RunRecorder


class _Parser(argparse.ArgumentParser):
    """One-line usage errors, exit 2 (the rig's CLIs do the same)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _check_number(value: float, option: str, unit: str) -> None:
    if not (math.isfinite(value) and value > 0):
        raise RigError(f"{option} {value!r}: give a finite number > 0 {unit}")


def _check_writable(path: Path | None, option: str) -> None:
    """The file can be written at the end of the run: its folder exists or can be made."""
    if path is None:
        return
    if path.is_dir():
        raise RigError(f"{option} {path} is a directory; give a file name")
    folder = path.parent
    while not folder.exists():
        folder = folder.parent
    if not folder.is_dir():
        raise RigError(f"{option} {path}: {folder} is a file, not a directory")
    try:  # the honest test: permission bits say yes to root on /sys and read-only mounts
        Path(tempfile.mkdtemp(prefix=".canrig-probe-", dir=folder)).rmdir()
    except OSError as exc:
        raise RigError(f"{option} {path}: cannot write in {folder} ({exc.strerror})") from None


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ecu", description="canrig ECU: the device under test")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    run = sub.add_parser("run", help="answer the plant's sensor frames on a bus")
    run.add_argument("--bus", default="auto", help="bus spec: auto, rigbus[:PATH], socketcan:vcan0")
    run.add_argument("--dbc", default=None, help="communication matrix (default: dbc/canrig.dbc)")
    run.add_argument(
        "--map", default=None, help="rig map naming the frames and signals (default: the "
        "built-in dbc/canrig.toml)",
    )  # fmt: skip
    run.add_argument("--controller", choices=CONTROLLERS, default="qlf")
    run.add_argument("--case", choices=CASES, default="II", help="reference case (eqs 58-59)")
    run.add_argument("--split", choices=SPLITS, default="exact")
    run.add_argument("--u-max", type=float, default=ControllerParams().u_max, help="N per actuator")
    run.add_argument(
        "--record", type=Path, default=None, help="stream the ECU record here (.arrows)"
    )
    run.add_argument("--stats", type=Path, default=None, help="write the ECU's counters (.json)")
    run.add_argument("--run-id", default=None, help="rerun recording id shared with the plant")
    run.add_argument("--rrd-dir", type=Path, default=None, help="save ecu.rrd in this folder")
    run.add_argument("--connect", default=None, metavar="URL", help="also stream to this viewer")
    run.add_argument("--no-rerun", action="store_true", help="no rerun recording")
    run.add_argument("--stale-ms", type=float, default=DEFAULT_STALE_S * 1e3)
    run.add_argument("--idle-exit", type=float, default=DEFAULT_IDLE_EXIT_S, help="s of silence")
    run.set_defaults(func=cmd_run)
    return parser


def calibration_limits(p: ControllerParams) -> Limits:
    """The lines of the ECU's panels: its own projection bounds, BLF barriers and u_max."""
    return Limits(
        u_max=p.u_max, theta1=(p.theta1_min, p.theta1_max), theta2=(p.theta2_min, p.theta2_max),
        gamma1=p.gamma1, gamma3=p.gamma3,
    )  # fmt: skip


def cmd_run(args: argparse.Namespace) -> int:
    # every input checked before the bus is opened (docs/validation.md)
    _check_number(args.u_max, "--u-max", "N")
    _check_number(args.stale_ms, "--stale-ms", "ms")
    _check_number(args.idle_exit, "--idle-exit", "s")
    _check_writable(args.record, "--record")
    _check_writable(args.stats, "--stats")
    names = rig_names(args.map)
    dbc = run_dbc(args.map, args.dbc)
    codec = load_checked(dbc, names)
    check_force_range(codec, args.u_max, dbc_path(dbc), "--u-max", names)
    params = dataclasses.replace(ControllerParams(), split=args.split, u_max=args.u_max)
    ctrl = make_controller(args.controller, args.case, params, codec.cycle_time_s(names.sensors))
    core = EcuCore(ctrl, args.controller, codec, names)
    # what the ECU consumes, and its own IDs: a frame of those from elsewhere is a second sender
    frames = (names.sensors, names.rig_status, names.actuator, names.ecu_status)
    ids = [codec[name].frame_id for name in frames]
    filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]
    stop = StopFlag()
    memory = lock_memory_if_asked()
    if memory not in (None, "locked"):
        print(f"ecu: {memory}", flush=True)
    rec = RunRecorder(
        args.run_id or str(uuid.uuid4()), "ecu", args.rrd_dir, connect=args.connect,
        limits=calibration_limits(params), enabled=not args.no_rerun,
    )  # fmt: skip
    wall: list[float] = []
    feeders: list[TickFeeder] = []

    def feeder() -> TickFeeder:
        # made at the first use: by then RIG_Status has told the plant's mode (wall_time
        # timeline in real time only)
        if not feeders:
            feeders.append(
                TickFeeder(rec, ECU_FIELDS, tick_column=0, dt=core.dt,
                           wall_time=core.plant_realtime)
            )  # fmt: skip
        return feeders[0]

    # chunks as the plant writes them, in the mode RIG_Status tells (real time until then)
    chunk_in = {realtime: chunk_rows(core.dt, realtime=realtime) for realtime in (False, True)}
    writer = None
    if args.record is not None:
        writer = RecordWriter(args.record, ECU_FIELDS, chunk_in[core.plant_realtime])

    def after_answer() -> None:
        if writer is not None:  # at most one chunk is lost if this process dies
            writer.write_due(core.rows, chunk_in[core.plant_realtime])
        # during the run only for a live viewer (else all at the end, off the answer path)
        if len(core.rows) % 100 == 0 and args.connect is not None:
            feeder().feed(core.rows, wall_time=wall)

    # before the bus is open: frames the plant sends meanwhile would queue unread (its
    # handshake repeats RIG_Status every 10 ms, and each would get an answer)
    settle_heap()
    bus = open_bus(args.bus, fd=True, can_filters=filters)
    print(
        f"ecu: {args.controller} case {args.case} on {args.bus}, waiting for the plant", flush=True
    )
    cpu0 = time.process_time()
    try:
        end = run_ecu(
            core, bus, stale_s=args.stale_ms / 1e3, idle_exit_s=args.idle_exit,
            should_stop=stop, after_answer=after_answer, wall_time=wall,
            yield_after_answer=isinstance(bus, RigBus),
        )  # fmt: skip
    finally:
        cpu_s = time.process_time() - cpu0  # the serving loop's CPU (every thread), s
        bus.shutdown()
        feeder().feed(core.rows, wall_time=wall, final=True)
        rec.close()
        if writer is not None:
            writer.close(core.rows)
    c = core.counters
    stats = {
        "exit": end.reason,
        "detail": end.detail,
        "answered": c.sensor_frames,
        "sensor_rejected": c.sensor_rejected,
        "failsafe_answers": c.failsafe_answers,
        "stale_events": c.stale_events,
        "by_status": c.by_status,
        "evidence": core.evidence.to_dict(),
        "sent": dict(core.sent),
        "refused": end.refused,  # frames the bus refused (ENOBUFS), lost
        "cpu_s": round(cpu_s, 6),
    }
    if args.stats is not None:
        args.stats.parent.mkdir(parents=True, exist_ok=True)
        args.stats.write_text(json.dumps(stats, indent=2) + "\n")
    print(f"ecu: {end.reason} {end.detail}: answered {c.sensor_frames} sensor frames", flush=True)
    if end.reason == "bus lost":
        return 1
    return stop.exit_code()


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except RigError as exc:
        print(f"ecu {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
