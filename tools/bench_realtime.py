"""How well a real-time run keeps 1 kHz here, against an empty paced loop, in one run.

Each repeat runs, in turn (interleaved, so a noisy neighbour hits both alike): ``rig launch
--mode realtime`` and an empty paced loop (the plant runner's own ``wait_until`` with absolute
1 ms deadlines, nothing else per tick) in its own process with the same scheduling: the same
CPU, and SCHED_FIFO + mlockall with ``--rt`` where the system permits it (said when not). A
tick is late when it starts more than ``LATE_THRESHOLD_S`` after its deadline. Printed: the
late fractions (medians of the repeats) and their ratio rig / empty loop, the rig's own CPU per
tick, and the load average. The plant's tick loop spins the last 200 µs before each deadline
as the empty loop does, so the rig's own CPU is the plant's beyond the empty loop's (pacing)
plus the ECU's (which blocks on the bus between frames). Lockstep
metrics of the same scenario are the reference for the metric ratios.

Usage: ``python tools/bench_realtime.py [--bus SPEC] [--runs N] [--duration S] [--no-rt]
[--capture]``; inside the UML guest: ``python tools/uml/uml.py run -- .venv/bin/python
tools/bench_realtime.py --bus socketcan:vcan0``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rig.model.scenario import Scenario
from rig.run.launcher import LaunchOptions, launch
from rig.run.pinning import AUTO_CPU, pin_cpu, release_cpu
from rig.run.runner import LATE_THRESHOLD_S, wait_until
from rig.run.sched import DEFAULT_RT_PRIORITY
from rig.run.spec import WireSpec

#: Targets (issue "Speed"): late fraction <= 1.2 x the empty loop's; rig CPU <= 50 µs per tick.
TARGET_LATE_RATIO = 1.2
TARGET_CPU_US = 50.0


def paced(ticks: int, dt: float) -> dict[str, float]:
    """The empty paced loop: ``ticks`` absolute deadlines ``dt`` apart, lateness counted."""
    perf = time.perf_counter
    late = 0
    cpu0 = time.process_time()
    t0 = perf() + 0.002
    for k in range(ticks):
        deadline = t0 + k * dt
        if wait_until(deadline) - deadline > LATE_THRESHOLD_S:
            late += 1
    cpu = time.process_time() - cpu0
    return {"late_fraction": late / ticks, "cpu_us_per_tick": cpu / ticks * 1e6}


def run_paced(ticks: int, dt: float, cpu: int | None, priority: int | None) -> dict[str, float]:
    """``paced`` in a process of its own, pinned to ``cpu``, SCHED_FIFO at ``priority``."""
    cmd = [sys.executable, __file__, "--paced", str(ticks), "--dt", repr(dt)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    if cpu is not None:
        os.sched_setaffinity(proc.pid, {cpu})
    if priority is not None:
        os.sched_setscheduler(proc.pid, os.SCHED_FIFO, os.sched_param(priority))
    out, _ = proc.communicate()
    if proc.returncode:
        sys.exit(f"bench_realtime: the paced loop failed ({proc.returncode})")
    return dict(json.loads(out))


def fifo_permitted() -> str | None:
    """None where SCHED_FIFO can be set here, else why not."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError as exc:
        return f"SCHED_FIFO not permitted ({exc.strerror})"
    return None


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} CPUs"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--bus", default="rigbus")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--capture", action="store_true", help="also capture the bus (costs CPU)")
    ap.add_argument(
        "--wire", choices=("ideal", "timed", "auto"), default="ideal",
        help="the bus's wire (default ideal: the timed wire's ~340 µs of frames on the wire are"
        " the modelled bus's time, not the rig's overhead; docs/bus.md)",
    )  # fmt: skip
    ap.add_argument("--no-rt", action="store_true", help="ordinary scheduling for both")
    ap.add_argument("--paced", type=int, help=argparse.SUPPRESS)  # the empty loop's process
    ap.add_argument("--dt", type=float, default=1e-3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.paced is not None:
        print(json.dumps(paced(args.paced, args.dt)))
        return
    sc = Scenario().replace(road="bump", case="II", controller="qlf", duration=args.duration)
    refused = None if args.no_rt else fifo_permitted()
    priority = None if args.no_rt or refused else DEFAULT_RT_PRIORITY
    sched = f"SCHED_FIFO {priority} + mlockall" if priority else "ordinary scheduling"
    if refused:
        sched += f" ({refused}: --rt asked, run without)"
    cpu = pin_cpu(AUTO_CPU)
    release_cpu()
    print(f"real time, {sc.n_ticks} ticks per run, {args.runs} interleaved repeats, {sched}, "
          f"{args.wire} wire, "
          f"CPU {cpu}; {_load()}", flush=True)  # fmt: skip
    rig_late, empty_late, rig_cpu, ecu_cpu = [], [], [], []
    counts = [0, 0, 0]  # late ticks of the rig, of the empty loop, ticks of each (all runs)
    with tempfile.TemporaryDirectory(prefix="canrig-rt-") as tmp:
        ref = launch(
            sc, Path(tmp) / "lockstep",
            LaunchOptions(bus=args.bus, capture=False, rerun=False, progress=False, pin=cpu),
        )  # fmt: skip
        rm = ref.summary["metrics"]
        for i in range(args.runs):
            opts = LaunchOptions(
                bus=args.bus, mode="realtime", capture=args.capture, rerun=False, progress=False,
                pin=cpu, rt_priority=priority, wire=WireSpec(args.wire),
            )  # fmt: skip
            run = launch(sc, Path(tmp) / f"rt{i}", opts)
            t, m = run.summary["timing"], run.summary["metrics"]
            empty = run_paced(sc.n_ticks, sc.dt, cpu, priority)
            ecu = t["ecu"]  # the ECU's ecu.json
            if "late_fraction" not in t:  # the run did not finish: say why, measure the rest
                print(f"run {i}: incomplete ({run.verdict}: {'; '.join(run.problems)})")
                continue
            rig_late.append(t["late_fraction"])
            empty_late.append(empty["late_fraction"])
            counts[0] += t["late_ticks"]
            counts[1] += round(empty["late_fraction"] * t["ticks_run"])
            counts[2] += t["ticks_run"]
            rig_cpu.append(t["cpu_us_per_tick"] - empty["cpu_us_per_tick"])
            ecu_cpu.append(ecu["cpu_s"] / t["ticks_run"] * 1e6)
            late, lat = t["lateness_us"], t["latency_us"] or {}
            print(
                f"run {i}: late {t['late_fraction']:.4f} (> {t['late_threshold_us']:.0f} µs; "
                f"empty loop {empty['late_fraction']:.4f}), overruns {t['overruns']}, lateness "
                f"p50/p99/max {late['p50']}/{late['p99']}/{late['max']} µs; CPU per tick: "
                f"plant {t['cpu_us_per_tick']} µs (empty loop {empty['cpu_us_per_tick']:.1f}), "
                f"ECU {ecu_cpu[-1]:.1f} µs; fresh "
                f"{t['fresh_ticks']}/{t['ticks_run']}, fail-safe events {t['failsafe_events']}; "
                f"latency p50/p99 {lat.get('p50')}/{lat.get('p99')} µs; "
                f"rms_zc_acc / lockstep {m['rms_zc_acc'] / rm['rms_zc_acc']:.4f}, "
                f"peak_travel_front / lockstep "
                f"{m['peak_travel_front'] / rm['peak_travel_front']:.4f}; {_load()}",
                flush=True,
            )
    r, e = statistics.median(rig_late), statistics.median(empty_late)
    ratio = r / e if e > 0 else (1.0 if r == 0 else float("inf"))
    plant, ecu_us = statistics.median(rig_cpu), statistics.median(ecu_cpu)
    print(
        f"medians: late fraction rig {r:.4f}, empty paced loop {e:.4f}, ratio {ratio:.2f} "
        f"(target <= {TARGET_LATE_RATIO}); the rig's own CPU per tick {plant + ecu_us:.1f} µs "
        f"(plant beyond pacing {plant:.1f} + ECU {ecu_us:.1f}; target <= {TARGET_CPU_US:.0f}); "
        f"{sched}; {_load()}"
    )
    # late ticks are rare events: the totals of every run say more than medians of fractions
    rig_n, empty_n, ticks = counts
    print(f"late ticks in all runs: rig {rig_n}, empty paced loop {empty_n}, of {ticks} each")


if __name__ == "__main__":
    main()
