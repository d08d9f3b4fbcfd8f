"""Lockstep throughput of ``rig launch`` against its ceiling, measured in one run.

The ceiling is a prototype of the same loop with the cheapest transport there is: the plant's
``run_plant`` and the ECU's ``run_ecu`` (the same ``PlantLoop`` and ``EcuCore`` code, the same
wire model) in two processes joined by a Unix SEQPACKET socket pair, frames as raw bytes
(4-byte ID, 1 flag byte, the payload), pinned as ``rig launch --pin auto`` pins a lockstep
rig (the plant on one CPU, the ECU on a second; measured: 1.05x both on one). No server, no
python-can client, no capture, no rerun, no records on disk. The issue's ratio is against that
prototype as it was first kept; as ``rig launch``'s plant alone on its CPU busy-polls for its
answers (``rig.bus.busypoll``), the prototype is run so too and printed beside it, and the
ratio to it is printed as well. A busy-polling plant's CPU per tick includes its spinning.

``rig launch`` runs with capture and rerun on (the default), with the capture only, and with
``--no-capture --no-rerun``: the differences are the capture's and the rerun recording's
parts; and the default once more with ``--pin none`` and with everything on the plant's CPU
(``--pin N``), to show what the lockstep pinning buys.
Each repeat runs every variant once, in turn (interleaved, so a noisy neighbour hits them
alike); the figures are medians of the repeats and the ratio is rig / ceiling. Ticks/s
are the plant's own (its tick loop only, start-up excluded); CPU per tick is each process's
loop (``timing.cpu_us_per_tick``, ``ecu.json`` ``cpu_s``). The load average is printed next
to them. Usage: ``python tools/bench_lockstep.py [--duration S] [--repeats N]
[--wire timed|ideal|both]``.
"""

from __future__ import annotations

import argparse
import functools
import os
import select
import socket
import statistics
import struct
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import can

from rig.bus import busypoll
from rig.comm.codec import Codec
from rig.comm.dbc import load_dbc
from rig.model.scenario import Scenario
from rig.run.launcher import LaunchOptions, launch
from rig.run.pinning import AUTO_CPU, CpuPlan, pin, pin_cpus, release_cpu
from rig.run.sched import busy_poll_us
from rig.run.spec import WireSpec

#: Targets (issue "Speed"): the full loop with capture and rerun on, and its ratio to the ceiling.
TARGET_TICKS_S = 10_000
TARGET_RATIO = 0.8
CEILING = "ceiling (socket pair, same loop)"
CEILING_SPIN = "ceiling, plant busy-polling as the rig's"
DEFAULT = "rig launch, capture + rerun"  # what the targets are about
Runner = Callable[[], float]

#: The prototype's packet: arbitration ID, flags (bit 0 extended, 1 FD, 2 BRS), then the data.
PAIR_HEADER = struct.Struct("<IB")


class PairBus:
    """The least a loop needs of a bus: ``send`` and ``recv`` over one SEQPACKET socket."""

    def __init__(self, sock: socket.socket, busy_poll_us: float = 0.0) -> None:
        self.sock = sock
        sock.setblocking(False)
        self._poll = select.poll()
        self._poll.register(sock, select.POLLIN)
        self._buf = bytearray(80)
        self._busy_s = busy_poll_us * 1e-6
        self._readable = functools.partial(self._poll.poll, 0)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        flags = msg.is_extended_id | msg.is_fd << 1 | msg.bitrate_switch << 2
        self.sock.send(PAIR_HEADER.pack(msg.arbitration_id, flags) + msg.data)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        try:
            n = self.sock.recv_into(self._buf)
        except BlockingIOError:
            spin_s = busypoll.split(self._busy_s, timeout)
            if not (spin_s and busypoll.spin(self._readable, spin_s)):
                left = None if timeout is None else timeout - spin_s
                ms = -1 if left is None else max(0, int(left * 1000 + 0.999))
                if not timeout or not self._poll.poll(ms):
                    return None
            n = self.sock.recv_into(self._buf)
        fid, flags = PAIR_HEADER.unpack_from(self._buf)
        return can.Message(
            timestamp=time.time(), arbitration_id=fid, is_extended_id=bool(flags & 1),
            is_fd=bool(flags & 2), bitrate_switch=bool(flags & 4),
            data=bytes(self._buf[PAIR_HEADER.size : n]),
        )  # fmt: skip


def ceiling(sc: Scenario, wire: WireSpec, cpus: CpuPlan, busy_poll_us: int = 0) -> float:
    """Ticks/s of the socket-pair prototype (the plant's tick loop only); ``busy_poll_us``: the
    plant spins for its answers as the rig's does (``rig.bus.busypoll``)."""
    from ecu.runtime import run_ecu
    from rig.run.loop import PlantLoop
    from rig.run.runner import run_plant
    from rig.run.sim import make_ecu_core

    db = load_dbc()
    plant_end, ecu_end = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    cpu_r, cpu_w = os.pipe()  # the ECU's CPU over its loop, as the rig's ecu.json has it
    pid = os.fork()
    if pid == 0:  # the ECU
        status = 1
        try:
            plant_end.close()
            core = make_ecu_core(sc, Codec(db))
            cpu0 = time.process_time()
            run_ecu(core, PairBus(ecu_end))  # type: ignore[arg-type]
            os.write(cpu_w, struct.pack("<d", time.process_time() - cpu0))
            status = 0
        finally:
            os._exit(status)
    ecu_end.close()
    pin(pid, cpus.of("ecu"))
    pin(os.getpid(), cpus.of("plant"))
    os.close(cpu_w)
    try:
        loop = PlantLoop(sc, Codec(db), wire=wire)
        bus = PairBus(plant_end, busy_poll_us)
        rep = run_plant(loop, bus)  # type: ignore[arg-type]
    finally:
        os.waitpid(pid, 0)
        plant_end.close()
        said = os.read(cpu_r, 8)
        os.close(cpu_r)
        ecu_cpu = struct.unpack("<d", said)[0] if len(said) == 8 else float("nan")
        os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    CPU.setdefault(f"{wire.kind} ceiling{' spin' if busy_poll_us else ''}", []).append(
        (rep.cpu_s / rep.ticks_run * 1e6, ecu_cpu / rep.ticks_run * 1e6)
    )
    return rep.ticks_run / rep.wall_s


CPU_LABELS = {
    (True, True): "capture + rerun",
    (True, False): "capture only",
    (False, False): "neither",
}
#: CPU µs per tick of the plant and the ECU process in the rig's runs, per variant.
CPU: dict[str, list[tuple[float, float]]] = {}


def rig(
    sc: Scenario, wire: WireSpec, folder: Path, *, capture: bool, rerun: bool = False,
    pin: int | None = AUTO_CPU,
) -> float:  # fmt: skip
    """Ticks/s of ``rig launch`` lockstep on rigbus (the plant's own figure); the plant's and
    the ECU's CPU per tick go to ``CPU`` (default pinning only)."""
    opts = LaunchOptions(
        bus="rigbus", capture=capture, rerun=rerun, progress=False, wire=wire, force=True,
        pin=pin,
    )  # fmt: skip
    run = launch(sc, folder, opts)
    if not run.healthy:
        sys.exit(f"bench_lockstep: the run in {run.folder} is {run.verdict}: {run.problems}")
    t = run.summary["timing"]
    ecu = t["ecu"]  # the ECU's ecu.json
    if pin != AUTO_CPU:
        return float(t["ticks_per_s"])
    CPU.setdefault(f"{wire.kind} {capture} {rerun}", []).append(
        (t["cpu_us_per_tick"], ecu["cpu_s"] / t["ticks_run"] * 1e6)
    )
    return float(t["ticks_per_s"])


def _variants(sc: Scenario, wire: WireSpec, cpus: CpuPlan, tmp: Path) -> dict[str, Runner]:
    spin = busy_poll_us("lockstep", cpus.plant, cpus.peer)  # what rig launch gives its plant
    return {
        CEILING: lambda: ceiling(sc, wire, cpus),
        CEILING_SPIN: lambda: ceiling(sc, wire, cpus, spin),
        DEFAULT: lambda: rig(sc, wire, tmp / "on", capture=True, rerun=True),
        "rig launch, capture, --no-rerun": lambda: rig(
            sc, wire, tmp / "c", capture=True, rerun=False
        ),
        "rig launch, --no-capture --no-rerun": lambda: rig(
            sc, wire, tmp / "off", capture=False, rerun=False
        ),
        # does one CPU for plant, ECU and server (--pin auto) still pay here?
        "rig launch, capture + rerun, --pin none": lambda: rig(
            sc, wire, tmp / "free", capture=True, rerun=True, pin=None
        ),
        f"rig launch, capture + rerun, --pin {cpus.plant}": lambda: rig(
            sc, wire, tmp / "one", capture=True, rerun=True, pin=cpus.plant
        ),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=2.0, help="simulated s per run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--wire", choices=("timed", "ideal", "both"), default="both")
    args = ap.parse_args()
    sc = Scenario().replace(road="random", case="II", controller="qlf", duration=args.duration)
    sc = sc.replace(impl="hil")
    kinds = ("timed", "ideal") if args.wire == "both" else (args.wire,)
    print(
        f"lockstep over rigbus vs a socket-pair ceiling: {sc.n_ticks} ticks per run, "
        f"{args.repeats} interleaved repeats, medians; {_load()}"
    )
    cpus = pin_cpus(AUTO_CPU, spread=True)  # what the rig's --pin auto chooses now
    release_cpu()
    print(
        f"ceiling pinned as --pin auto pins lockstep: plant CPU {cpus.plant}, ECU CPU {cpus.peer}"
    )
    verdicts: dict[str, tuple[float, float, float]] = {}  # wire -> rig, / ceiling, / spinning
    with tempfile.TemporaryDirectory(prefix="canrig-bench-") as tmp:
        for kind in kinds:
            variants = _variants(sc, WireSpec(kind=kind), cpus, Path(tmp))
            got: dict[str, list[float]] = {label: [] for label in variants}
            for _ in range(args.repeats):
                for label, run in variants.items():
                    got[label].append(run())
            top = statistics.median(got[CEILING])
            top_spin = statistics.median(got[CEILING_SPIN])
            rate = statistics.median(got[DEFAULT])
            verdicts[kind] = (rate, rate / top, rate / top_spin)
            print(f"{kind} wire ({_load()}):")
            for label, rates in got.items():
                med = statistics.median(rates)
                each = ", ".join(f"{r:.0f}" for r in rates)
                print(f"  {label:42} {med:8.0f} ticks/s  ({each}); / ceiling {med / top:.2f},"
                      f" / busy-polling ceiling {med / top_spin:.2f}")  # fmt: skip
            for key, what in ((f"{kind} ceiling", "ceiling"),
                              (f"{kind} ceiling spin", "ceiling busy-polling")):  # fmt: skip
                if key not in CPU:  # no busy polling here (plant and ECU share a CPU)
                    continue
                plant, ecu = (statistics.median(c[i] for c in CPU[key]) for i in (0, 1))
                print(f"  CPU per tick, {what}: plant {plant:.1f} µs, ECU {ecu:.1f} µs (medians)")
            for (capture, rerun), what in CPU_LABELS.items():
                cpu_us = CPU.get(f"{kind} {capture} {rerun}", [])
                plant = statistics.median(c[0] for c in cpu_us)
                ecu = statistics.median(c[1] for c in cpu_us)
                print(f"  CPU per tick, {what}: plant {plant:.1f} µs, ECU {ecu:.1f} µs (medians)")
    print(f"targets: >= {TARGET_TICKS_S:,} ticks/s with capture + rerun, >= {TARGET_RATIO} of the "
          f"ceiling; {_load()}")  # fmt: skip
    for kind, (rate, ratio, ratio_spin) in verdicts.items():
        print(f"  {kind} wire: {rate:.0f} ticks/s ({_met(rate >= TARGET_TICKS_S)}), "
              f"{ratio:.2f} of the ceiling ({_met(ratio >= TARGET_RATIO)}), {ratio_spin:.2f} "
              f"of the busy-polling one ({_met(ratio_spin >= TARGET_RATIO)})")  # fmt: skip


def _met(ok: bool) -> str:
    return "met" if ok else "not met"


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} CPUs"


if __name__ == "__main__":
    main()
