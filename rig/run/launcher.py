"""``rig launch``: bus, ECU and plant as separate processes, one run folder per run.

The launcher only starts, watches and stops processes, captures the bus (``rig.run.capture``),
and turns the processes' records into the run summary (``rig.run.health`` judges it); it
never touches the loop itself. The plant gets its experiment as one run spec file
(``rig.run.spec``); the ECU, a device of its own, gets its ordinary command line. Both get
the rig map (``--map``) when one names the built-in rig's frames. Starting, watching and
stopping is ``rig.run.processes``' one launch sequence, the FMU launch's too.
"""

from __future__ import annotations

import os
import subprocess
import sys
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.bus import busypoll
from rig.bus.spec import (
    IDEAL_SERVER,
    BusSpec,
    ServerHandle,
    ensure_server,
    parse_spec,
    vcan_available,
)
from rig.comm.dbc import dbc_path, load_dbc
from rig.comm.rignames import rig_names, run_dbc
from rig.comm.roles import load_checked
from rig.model.scenario import Scenario
from rig.process import RT_ENV
from rig.run.assemble import assemble
from rig.run.capture import log_cycle_times, open_capture, read_capture
from rig.run.faults import Fault
from rig.run.folder import RunFolder, check_destination, commit, discard, stage
from rig.run.health import EXIT_CODES
from rig.run.injector import Injector
from rig.run.pinning import AUTO_CPU as AUTO_CPU  # the CLI's --pin auto
from rig.run.pinning import pin as _pin
from rig.run.pinning import pin_cpus
from rig.run.processes import LaunchSequence
from rig.run.progress import Progress
from rig.run.sched import busy_poll_us
from rig.run.server_wire import check_server_wire, server_wire_args
from rig.run.spec import DEFAULT_TIMEOUT_TICKS, PlantSpec, WireSpec
from rig.run.timed_link import check_inputs
from rig.run.validate import check_output_dir, check_run

#: A server a launch starts exits after this long without clients. The launch stops it itself
#: when the run ends; this only cleans up after a launcher killed with SIGKILL. It must outlast
#: the processes' start-up: with 10 s, a loaded 2-CPU host had the server exit between the
#: launcher's bus check and the plant's and the ECU's first connection (they import numba,
#: pyarrow, rerun), and the run ended before its first tick.
SERVER_IDLE_EXIT_S = 120.0


@dataclass
class LaunchOptions:
    """What ``rig launch`` was asked for (besides the scenario)."""

    bus: str = "auto"
    mode: str = "lockstep"
    dbc: str | None = None
    timeout_ticks: int = DEFAULT_TIMEOUT_TICKS
    faults: tuple[Fault, ...] = ()
    #: replace a run folder that already holds a run (else it is refused)
    force: bool = False
    capture: bool = True
    rerun: bool = True
    connect: str | None = None
    spawn: bool = False
    progress: bool = True
    extra_ecu_args: Sequence[str] = ()
    #: the modelled wire (lockstep) and background traffic (lockstep: modelled; real time: a
    #: ``rig traffic`` process on the bus)
    wire: WireSpec = field(default_factory=WireSpec)
    #: CPU to pin the plant, the ECU and a bus server started here to (None: no pinning;
    #: ``AUTO_CPU``: the least busy CPUs no other rig holds, the plant apart from the ECU and
    #: the server in lockstep, all on one in real time; rig.run.pinning, README "Pinning").
    pin: int | None = -1
    #: SCHED_FIFO priority of the plant and the ECU, and mlockall (None: ordinary scheduling)
    rt_priority: int | None = None
    #: the rig map naming the built-in rig's frames and signals (None: dbc/canrig.toml)
    map: str | Path | None = None


@dataclass
class RunResult:
    """A finished run: its folder, summary, its verdict and the error findings' text."""

    folder: Path
    summary: dict[str, Any]
    healthy: bool
    problems: list[str] = field(default_factory=list)
    verdict: str = "healthy"  # healthy | unhealthy | incomplete (rig.run.health)

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self.verdict]


def resolve_bus(
    spec: str, wire_args: tuple[str, ...] = IDEAL_SERVER
) -> tuple[BusSpec, ServerHandle | None]:
    """The concrete bus of ``spec``; starts a user-space server (with ``wire_args``) when one
    is needed."""
    parsed = parse_spec(spec)
    if parsed.interface == "auto":
        parsed = BusSpec("socketcan", "vcan0") if vcan_available("vcan0") else BusSpec("rigbus")
        parsed = parse_spec(str(parsed))
    handle = None
    if parsed.interface == "rigbus":
        handle = ensure_server(parsed.channel, idle_exit=SERVER_IDLE_EXIT_S, wire_args=wire_args)
    return parsed, handle


def launch(
    scenario: Scenario,
    folder: Path,
    opts: LaunchOptions,
    *,
    on_started: Callable[[dict[str, subprocess.Popen[bytes]]], None] | None = None,
) -> RunResult:
    """Run one scenario as separate processes; writes and returns its run summary."""
    interface = parse_spec(opts.bus).interface
    if interface == "auto":
        interface = "socketcan" if vcan_available("vcan0") else "rigbus"
    spec_doc = PlantSpec(
        scenario.replace(impl="hil"), opts.mode, opts.timeout_ticks, tuple(opts.faults),
        opts.wire.resolved(interface=interface),
    )  # fmt: skip
    scenario = spec_doc.scenario
    names = rig_names(opts.map)  # the frames' names: --map's, default dbc/canrig.toml
    db = dbc_path(run_dbc(opts.map, opts.dbc)).resolve()
    # fail early, naming the file, before any process starts or any folder exists
    check_run(scenario, load_checked(db, names), db, names=names)
    check_inputs(spec_doc.wire, spec_doc.faults, load_dbc(db), scenario.dt, names)
    check_output_dir(folder)
    check_destination(folder, force=opts.force)  # a used --out is refused before anything runs
    cpus = pin_cpus(opts.pin, spread=opts.mode == "lockstep")
    # only the buses that take it (rig.bus.busypoll): elsewhere the summary would claim it
    busy_poll = busy_poll_us(opts.mode, cpus.plant, cpus.peer, opts.rt_priority)
    busy_poll = busy_poll if interface in busypoll.INTERFACES else 0
    spin = ("--busy-poll-us", str(busy_poll)) if busy_poll else ()
    spec, server = resolve_bus(opts.bus, server_wire_args(spec_doc.wire, opts.mode, db) + spin)
    if server is not None:
        _pin(server.pid, cpus.of("bus"))
    run = stage(folder, force=opts.force)
    spec_doc.save(run.spec)
    state: dict[str, Any] = {
        "complete": False, "reason": "running", "launcher_pid": os.getpid(), "dbc": str(db),
        "bus": str(spec), "sensors": names.sensors,
    }  # fmt: skip
    run.write_json(run.state, state)
    env = dict(os.environ, CANRIG_DBC=str(db), PYTHONUNBUFFERED="1")
    if opts.rt_priority is not None:
        env[RT_ENV] = "1"  # the processes lock their memory themselves (rig.process)
    common = ["--bus", str(spec), "--dbc", str(db)]
    if opts.map is not None:
        common += ["--map", str(Path(opts.map).resolve())]
    run_id = f"{folder.name}-{uuid.uuid4().hex[:8]}"
    viewer = _viewer_url(opts)
    rerun_args = ["--run-id", run_id]
    if not opts.rerun:
        rerun_args.append("--no-rerun")
    elif viewer is not None:
        rerun_args += ["--connect", viewer]
    ecu_cmd = [
        sys.executable, "-m", "ecu", "run", *common,
        "--controller", scenario.controller, "--case", scenario.case, "--split", scenario.split,
        "--u-max", repr(scenario.actuator.u_max),
        "--record", str(run.ecu_record), "--stats", str(run.ecu_report),
        "--rrd-dir", str(run.path), *rerun_args, *opts.extra_ecu_args,
    ]  # fmt: skip
    plant_cmd = [
        sys.executable, "-m", "rig.cli.main", "plant", *common,
        "--spec", str(run.spec), "--out", str(run.path), *rerun_args,
        *spin,
    ]  # fmt: skip
    starts = [("ecu", ecu_cmd), ("plant", plant_cmd)]
    if opts.mode == "realtime" and opts.wire.traffic:
        traffic_cmd = [
            sys.executable, "-m", "rig.cli.main", "traffic", *common[:4],
            # no --duration: it runs until the plant is done and is stopped then (the
            # processes' start-up can take seconds on a loaded host; a fixed length could
            # end before the plant's first tick)
            *(f"--bitrate={r}" for r in [spec_doc.wire.nominal_bitrate] if r),
            *opts.wire.traffic,
        ]  # fmt: skip
        starts.insert(0, ("traffic", traffic_cmd))
    injector: Injector | None = None

    def after_start(procs: dict[str, subprocess.Popen[bytes]]) -> Callable[[], None]:
        nonlocal injector
        # who is who on the bus: the capture's client stats name clients by pid
        state["pids"] = {"launcher": os.getpid(), **{n: p.pid for n, p in procs.items()}}
        run.write_json(run.state, state)
        injector = Injector(
            opts.faults, str(spec), db, procs, lambda: _server_pid(spec, server), names
        )
        injector.start()
        if on_started is not None:
            on_started(procs)
        return injector.stop

    seq = LaunchSequence(
        starts, run.log, env, spec, db, names.sensors,
        Progress(scenario.duration, opts.progress),
        f"{scenario.road}/{scenario.case}/{scenario.controller}",
        server=server, cpus=cpus, rt_priority=opts.rt_priority, after_start=after_start,
        check_bus=lambda bus: check_server_wire(
            bus, spec_doc.wire, opts.mode, spec, explicit=opts.wire.kind != "auto"
        ),
    )  # fmt: skip
    seq.sched.busy_poll_us = {"plant": busy_poll} | ({"bus": busy_poll} if server else {})
    try:
        if opts.capture:
            seq.capture = open_capture(spec, db, run.capture, status=(names.rig_status,
                                     names.status["time"]))  # fmt: skip
        seq.run()
    except BaseException:
        if not seq.procs:  # refused before anything ran (a busy bus...): leave nothing behind
            discard(run)
        raise
    procs, sched = seq.procs, seq.sched
    interrupted = {"sig": seq.signum}
    exit_codes = {name: p.returncode for name, p in procs.items()}
    summary = assemble(
        run, destination=folder, db=db, bus_spec=str(spec), exit_codes=exit_codes,
        signum=interrupted["sig"], injected=injector.applied if injector is not None else [],
        sensors_name=names.sensors,
    )  # fmt: skip
    summary["run"]["scheduling"] = sched.to_dict()
    health = summary["health"]
    run.write_summary(summary)
    if opts.rerun:
        _record_bus(run, summary, run_id, viewer, db, (names.sensors, names.tick))
    run.write_json(run.state, {
        "complete": summary["complete"], "reason": health["verdict"], "exit_codes": exit_codes,
        "signal": interrupted["sig"], "dbc": str(db), "bus": str(spec), "sensors": names.sensors,
        "pids": state.get("pids", {}),
    })  # fmt: skip
    final = commit(run, folder)
    return RunResult(
        final.path, summary, health["verdict"] == "healthy", health["problems"], health["verdict"]
    )


def _viewer_url(opts: LaunchOptions) -> str | None:
    """The live viewer to stream to: --connect URL, or one spawned now (--spawn)."""
    if opts.connect:
        return opts.connect
    if not opts.spawn:
        return None
    import rerun as rr

    from rig.view.recorder import _viewer_binary

    port = 9876
    rr.spawn(port=port, connect=False, hide_welcome_screen=True, executable_path=_viewer_binary())
    return f"rerun+http://127.0.0.1:{port}/proxy"


def _record_bus(
    run: RunFolder,
    summary: dict[str, Any],
    run_id: str,
    viewer: str | None,
    db: Path,
    sensors_tick: tuple[str, str],
) -> None:
    """``bus.rrd``: per-ID cycle times over simulated time from the capture, and the summary."""
    from rig.view.recorder import RunRecorder

    dt = float(summary["scenario"]["dt"])
    with RunRecorder(run_id, "bus", run.path, connect=viewer, dt=dt) as rec:
        frames = read_capture(run.capture)
        if frames:
            log_cycle_times(rec, frames, dt, db, sensors_tick)
        rec.summary(summary)
        for problem in summary["health"]["problems"]:
            rec.event(int(summary["metrics"].get("ticks", 0)), problem, level="ERROR")


def _server_pid(spec: BusSpec, server: ServerHandle | None) -> int | None:
    """The pid of the run's rigbus server (started here, or found by its lock file)."""
    if server is not None:
        return server.pid
    if spec.interface == "rigbus" and spec.channel:
        from rig.bus import protocol
        from rig.bus.server import server_pid

        path = protocol.resolve_channel(spec.channel).path
        return server_pid(path) if path is not None else None
    return None
