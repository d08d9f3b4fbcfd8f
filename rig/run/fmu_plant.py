"""``rig plant --fmu MODEL.fmu --map MAP.toml``: an FMU plant behind a rig map, over a bus.

Everything is checked before the bus is opened (the map against its DBC, the map against the
FMU's variables, start values against their FMI types), then the tick loop is
``rig.run.generic_loop.MapLoop`` driven by the built-in plant's own runner
(``rig.run.runner.run_plant``): lockstep or real time, fail-safe, the same timing report.
The run folder gets ``plant_record.arrows`` (every mapped signal, named as in the FMU),
``plant.json`` (scenario, timing, generic metrics) and ``plant.rrd``.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.comm.codec import Codec
from rig.comm.recordfile import write_record
from rig.comm.rigmap import RigMap, load_map
from rig.errors import RigError
from rig.model.fmu import FmuInfo, FmuPlant, StartValue, describe
from rig.model.generic_metrics import generic_metrics
from rig.model.scenario import Scenario
from rig.process import StopFlag
from rig.run.folder import RunFolder
from rig.run.generic_loop import MapLoop, handshake, parse_fault
from rig.run.plant_process import LiveLog

#: An FMU String parameter of this name gets the run's Scenario as JSON (canrig's convention,
#: docs/fmu.md): the half-car FMU builds its road and initial state from it.
SCENARIO_PARAMETER = "scenario"


@dataclass
class FmuRun:
    """Options of one FMU plant run."""

    fmu: Path
    map: Path
    bus: str = "auto"
    mode: str = "lockstep"
    dbc: str | None = None
    duration: float = 5.0
    timeout_ticks: int | None = None
    faults: Sequence[str] = ()
    sets: Sequence[str] = ()
    wait_ecu: float = 10.0
    out: Path | None = None
    run_id: str | None = None
    connect: str | None = None
    rerun: bool = True
    scenario: Scenario | None = None


def parse_sets(items: Sequence[str]) -> dict[str, StartValue]:
    """``NAME=VALUE`` start values: numbers, true/false, else strings."""
    out: dict[str, StartValue] = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise RigError(f"--set {item!r}: use NAME=VALUE, e.g. --set R=1.2")
        value: StartValue = text
        if text in ("true", "false"):
            value = text == "true"
        else:
            for kind in (int, float):
                try:
                    value = kind(text)
                    break
                except ValueError:
                    continue
        out[name] = value
    return out


def prepare(opts: FmuRun) -> tuple[RigMap, FmuInfo, dict[str, StartValue]]:
    """Load and cross-check map and FMU; the start values the FMU will get."""
    rigmap = load_map(opts.map, dbc=opts.dbc)
    info = describe(opts.fmu)
    rigmap.validate_plant(f"FMU {info.path.name}", inputs=info.inputs, outputs=info.outputs,
                          parameters=info.parameters)  # fmt: skip
    start: dict[str, StartValue] = {**rigmap.start, **parse_sets(opts.sets)}
    sv = info.variables.get(SCENARIO_PARAMETER)
    if sv is not None and sv.type == "String" and SCENARIO_PARAMETER not in start:
        sc = opts.scenario or Scenario()
        start[SCENARIO_PARAMETER] = json.dumps(sc.replace(duration=opts.duration).to_dict())
    for name in start:
        if name not in info.variables:
            raise RigError(f"--set {name}: FMU {info.path.name} has no variable {name!r}")
    return rigmap, info, start


def scenario_values(scenario: Scenario | None, duration: float) -> Mapping[str, Any]:
    sc = scenario or Scenario()
    return {"road": sc.road, "case": sc.case, "controller": sc.controller,
            "duration": duration, "seed": sc.seed}  # fmt: skip


def run(opts: FmuRun) -> int:
    """The plant process; returns the exit status."""
    import can

    from rig.bus.pacer import bus_wire
    from rig.bus.spec import open_bus
    from rig.run.runner import TimingReport, plant_exit_status, run_plant
    from rig.view.recorder import RunRecorder
    from rig.view.signals import SignalFeeder

    rigmap, info, start = prepare(opts)
    faults = tuple(parse_fault(f, rigmap) for f in opts.faults)
    codec = Codec(rigmap.db)
    dt = codec.cycle_time_s(rigmap.tick.message)
    plant = FmuPlant(info.path, dt, inputs=rigmap.inputs, outputs=rigmap.outputs, start=start,
                     info=info)  # fmt: skip
    try:
        loop = MapLoop(rigmap, plant, codec, duration=opts.duration, mode=opts.mode,
                       timeout_ticks=opts.timeout_ticks, faults=faults,
                       scenario=scenario_values(opts.scenario, opts.duration))  # fmt: skip
        stop = StopFlag()
        realtime = opts.mode == "realtime"
        rec = RunRecorder(opts.run_id or str(uuid.uuid4()), "plant", opts.out,
                          connect=opts.connect, dt=dt, send_blueprint=False,
                          enabled=opts.rerun)  # fmt: skip
        feeder = SignalFeeder(rec, loop.fields, dt=dt)
        report = TimingReport(mode=opts.mode, ticks_planned=loop.n_ticks)
        wall = report.wall_time if realtime else None
        log = LiveLog(rec, feeder, loop, wall, live=not realtime or opts.connect is not None)

        try:  # from here plant.rrd is open: closed on every way out (the process ends with
            # os._exit, docs/fmu.md "Process exit", so rerun's own atexit flush never runs)
            bus = open_bus(opts.bus, fd=True)
        except BaseException:
            log.close()
            raise
        print(f"plant: FMU {info.path.name} (FMI {info.fmi_version}), map {rigmap.name}, "
              f"{opts.duration:g} s, {opts.mode} on {opts.bus}", flush=True)  # fmt: skip
        try:
            try:
                if opts.wait_ecu > 0:
                    handshake(loop, bus, opts.wait_ecu)
            except can.CanError as exc:  # as the built-in plant: saved, and said (exit 1)
                report.bus_error = f"bus failed during the handshake: {exc}"
            else:
                run_plant(loop, bus, should_stop=stop,  # type: ignore[arg-type]
                          on_tick=log.on_tick, report=report)  # fmt: skip
        finally:
            bus.shutdown()
            log.close()
    finally:
        plant.close()
    t = report.to_dict(loop)  # type: ignore[arg-type]
    if opts.mode == "realtime":  # the bus's own wire, as its server announced it
        t["wire"] = bus_wire(bus)
    record = loop.record()
    if opts.out is not None:
        opts.out.mkdir(parents=True, exist_ok=True)
        write_record(RunFolder(opts.out).plant_record, record)
        doc = {
            "plant": {"fmu": str(info.path), "model": info.name, "fmi": info.fmi_version,
                      "map": str(rigmap.path), "dbc": str(rigmap.dbc), "start": start},
            "scenario": dict(scenario_values(opts.scenario, opts.duration)),
            "fields": list(loop.fields),
            "timing": t,
            "metrics": generic_metrics(record, rigmap.limits),
        }  # fmt: skip
        RunFolder(opts.out).plant_report.write_text(json.dumps(doc, indent=2, default=str) + "\n")
    print(f"plant: {t['ticks_run']}/{t['ticks_planned']} ticks in {t['wall_s']:.2f} s, "
          f"stale {t['stale_ticks']}, fail-safe events {t['failsafe_events']}, "
          f"late {t['late_ticks']}", flush=True)  # fmt: skip
    return plant_exit_status(report, stop)
