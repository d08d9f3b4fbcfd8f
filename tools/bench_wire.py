"""Benchmark: what the timed wire costs. µs per frame for ``exact_bits`` against the bit-by-bit
``encode`` (caches cleared), and offline ``--impl hil`` on the ideal and the timed wire: ticks/s
and the wire's own CPU per tick (timed minus ideal), medians of interleaved repeats.

Absolute figures drift on a shared VM; read the ratios of one run.
Run: ``.venv/bin/python tools/bench_wire.py [--duration S] [--repeats N]``.
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import time

from rig.bus.wire import Frame, encode, exact_bits
from rig.model.scenario import Scenario
from rig.run.sim import run_offline_hil
from rig.run.spec import WireSpec


def per_frame_us(func: object, frames: list[Frame]) -> float:
    clear = getattr(func, "cache_clear", None)
    best = float("inf")
    for _ in range(3):
        if clear is not None:
            clear()
        t = time.perf_counter()
        for f in frames:
            func(f)  # type: ignore[operator]
        best = min(best, (time.perf_counter() - t) / len(frames) * 1e6)
    return best


def cpu_us_per_tick(sc: Scenario, wire: WireSpec | None) -> float:
    t = time.process_time()
    run_offline_hil(sc, wire=wire)
    return (time.process_time() - t) / sc.n_ticks * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rnd = random.Random(1)
    frames = [Frame(0x100, bytes(rnd.randrange(256) for _ in range(32)), fd=True, brs=True)
              for _ in range(2000)]  # fmt: skip
    slow, fast = per_frame_us(encode, frames), per_frame_us(exact_bits, frames)
    print(f"32-byte FD frame: encode {slow:.1f} µs, exact_bits {fast:.1f} µs ({slow / fast:.1f}x)")
    sc = Scenario(duration=args.duration).replace(impl="hil")
    wires = {
        "ideal": None,
        "timed": WireSpec("timed"),
        "+ 60 % load": WireSpec("timed", traffic=("load:60:0x050,0x051",)),
    }
    run_offline_hil(sc, wire=WireSpec("timed"))  # warm: imports, compiled kernels, caches
    cpu: dict[str, list[float]] = {name: [] for name in wires}
    for _ in range(args.repeats):  # interleaved, so drifting load hits all alike
        for name, wire in wires.items():
            cpu[name].append(cpu_us_per_tick(sc, wire))
    us = {name: statistics.median(v) for name, v in cpu.items()}
    ideal = us["ideal"]
    print(f"offline hil, {args.duration:g} s, median of {args.repeats} (CPU µs per tick; ticks/s):")
    for name, value in us.items():
        wire_us = f", the wire {value - ideal:.1f} µs" if name != "ideal" else ""
        print(f"  {name:12s} {value:6.1f} µs ({1e6 / value:6.0f} ticks/s, "
              f"{ideal / value:.2f}x ideal){wire_us}")  # fmt: skip
    print("load average: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
