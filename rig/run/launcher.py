"""``rig launch``: bus, ECU and plant as separate processes, one run folder per run.

The launcher only starts, watches and stops processes, captures the bus (``rig.run.capture``),
and turns the processes' records into the run summary (``rig.run.health`` judges it); it
never touches the loop itself. The plant gets its experiment as one run spec file
(``rig.run.spec``); the ECU, a device of its own, gets its ordinary command line.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import can

from rig.bus.spec import (
    BusSpec,
    ServerHandle,
    ensure_server,
    open_bus,
    parse_spec,
    vcan_available,
)
from rig.comm.dbc import dbc_path, load_dbc
from rig.comm.frames import SENSORS
from rig.comm.roles import load_checked
from rig.errors import RigError
from rig.model.scenario import Scenario
from rig.process import RT_ENV
from rig.run.assemble import assemble
from rig.run.capture import BusCapture, ServerCapture, log_cycle_times, open_capture, read_capture
from rig.run.faults import Fault
from rig.run.folder import RunFolder, check_destination, commit, discard, stage
from rig.run.health import EXIT_CODES
from rig.run.injector import Injector
from rig.run.pinning import AUTO_CPU as AUTO_CPU  # the CLI's --pin auto
from rig.run.pinning import pin as _pin
from rig.run.pinning import pin_cpu, release_cpu
from rig.run.progress import Progress
from rig.run.sched import Scheduling, set_fifo
from rig.run.spec import DEFAULT_TIMEOUT_TICKS, PlantSpec, WireSpec
from rig.run.timed_link import check_inputs
from rig.run.validate import check_output_dir, check_run

#: Wall-clock grace for the ECU to exit after the plant says done, and for SIGTERM.
EXIT_GRACE_S = 5.0
#: Real time: the traffic process runs this much longer than the scenario (s), then stops.
TRAFFIC_MARGIN_S = 5.0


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
    #: ``AUTO_CPU``: the least busy CPU no other rig holds, rig.run.pinning). One vCPU
    #: ping-pong is ~5 µs against 25-60 µs across vCPUs (docs/machine.md); measured here:
    #: lockstep 3300 -> 6200 ticks/s.
    pin: int | None = -1
    #: SCHED_FIFO priority of the plant and the ECU, and mlockall (None: ordinary scheduling)
    rt_priority: int | None = None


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


def resolve_bus(spec: str) -> tuple[BusSpec, ServerHandle | None]:
    """The concrete bus of ``spec``; starts a user-space server when one is needed."""
    parsed = parse_spec(spec)
    if parsed.interface == "auto":
        parsed = BusSpec("socketcan", "vcan0") if vcan_available("vcan0") else BusSpec("rigbus")
        parsed = parse_spec(str(parsed))
    handle = None
    if parsed.interface == "rigbus":
        handle = ensure_server(parsed.channel, idle_exit=10.0)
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
        opts.wire.resolved(interface=interface, mode=opts.mode),
    )  # fmt: skip
    scenario = spec_doc.scenario
    db = dbc_path(opts.dbc).resolve()
    # fail early, naming the file, before any process starts or any folder exists
    check_run(scenario, load_checked(db), db)
    check_inputs(spec_doc.wire, spec_doc.faults, load_dbc(db), scenario.dt)
    check_output_dir(folder)
    check_destination(folder, force=opts.force)  # a used --out is refused before anything runs
    cpu = pin_cpu(opts.pin)
    spec, server = resolve_bus(opts.bus)
    if server is not None:
        _pin(server.pid, cpu)
    run = stage(folder, force=opts.force)
    spec_doc.save(run.spec)
    state: dict[str, Any] = {
        "complete": False, "reason": "running", "launcher_pid": os.getpid(),
        "dbc": str(db), "bus": str(spec),
    }  # fmt: skip
    run.write_json(run.state, state)
    capture: ServerCapture | BusCapture | None = None
    injector: Injector | None = None
    procs: dict[str, subprocess.Popen[bytes]] = {}
    logs: list[IO[bytes]] = []
    interrupted = {"sig": 0}
    old_handlers = {}

    def on_signal(signum: int, _frame: object) -> None:
        interrupted["sig"] = signum
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)

    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            old_handlers[s] = signal.signal(s, on_signal)
    env = dict(os.environ, CANRIG_DBC=str(db), PYTHONUNBUFFERED="1")
    sched = Scheduling()
    if opts.rt_priority is not None:
        env[RT_ENV] = "1"  # the processes lock their memory themselves (rig.process)
    common = ["--bus", str(spec), "--dbc", str(db)]
    run_id = f"{folder.name}-{uuid.uuid4().hex[:8]}"
    viewer = _viewer_url(opts)
    rerun_args = ["--run-id", run_id]
    if not opts.rerun:
        rerun_args.append("--no-rerun")
    elif viewer is not None:
        rerun_args += ["--connect", viewer]
    ecu_cmd = [
        sys.executable, "-m", "ecu.cli", "run", *common,
        "--controller", scenario.controller, "--case", scenario.case, "--split", scenario.split,
        "--u-max", repr(scenario.actuator.u_max),
        "--record", str(run.ecu_record), "--stats", str(run.ecu_report),
        "--rrd-dir", str(run.path), *rerun_args, *opts.extra_ecu_args,
    ]  # fmt: skip
    plant_cmd = [
        sys.executable, "-m", "rig.cli.main", "plant", *common,
        "--spec", str(run.spec), "--out", str(run.path), *rerun_args,
    ]  # fmt: skip
    progress = Progress(scenario.duration, opts.progress)
    label = f"{scenario.road}/{scenario.case}/{scenario.controller}"
    try:
        if opts.capture:
            capture = open_capture(spec, db, run.capture)
        _refuse_busy_bus(capture.bus if capture is not None else None, spec, db)
        if capture is not None:
            capture.start()
        starts = [("ecu", ecu_cmd), ("plant", plant_cmd)]
        if opts.mode == "realtime" and opts.wire.traffic:
            traffic_cmd = [
                sys.executable, "-m", "rig.cli.main", "traffic", *common,
                "--duration", repr(scenario.duration + TRAFFIC_MARGIN_S),
                *(f"--bitrate={r}" for r in [spec_doc.wire.nominal_bitrate] if r),
                *opts.wire.traffic,
            ]  # fmt: skip
            starts.insert(0, ("traffic", traffic_cmd))
        for name, cmd in starts:
            log = open(run.log(name), "wb")
            logs.append(log)
            procs[name] = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env,
                preexec_fn=die_with_parent,
            )  # fmt: skip
            _pin(procs[name].pid, cpu)
            if opts.rt_priority is not None:
                set_fifo(sched, name, procs[name].pid, opts.rt_priority)
        if sched.refused:
            print(f"rig launch: {sched.refused}", file=sys.stderr)
        # who is who on the bus: the capture's client stats name clients by pid
        state["pids"] = {"launcher": os.getpid(), **{n: p.pid for n, p in procs.items()}}
        run.write_json(run.state, state)
        injector = Injector(opts.faults, str(spec), db, procs, lambda: _server_pid(spec, server))
        injector.start()
        if on_started is not None:
            on_started(procs)
        plant, ecu = procs["plant"], procs["ecu"]
        while plant.poll() is None:
            progress.show(capture.sim_time if capture else 0.0, label)
            time.sleep(0.1)
        reached = capture.sim_time if capture is not None else 0.0
        progress.show(scenario.duration if plant.returncode == 0 else reached, label)
        progress.done()
        try:
            ecu.wait(EXIT_GRACE_S)
        except subprocess.TimeoutExpired:
            ecu.send_signal(signal.SIGTERM)
            try:
                ecu.wait(EXIT_GRACE_S)
            except subprocess.TimeoutExpired:
                ecu.kill()
                ecu.wait()
    except BaseException:
        if not procs:  # refused before anything ran (a busy bus...): leave nothing behind
            discard(run)
        raise
    finally:
        if (traffic := procs.get("traffic")) is not None and traffic.poll() is None:
            traffic.send_signal(signal.SIGTERM)  # background traffic ends with the run
            with contextlib.suppress(subprocess.TimeoutExpired):
                traffic.wait(EXIT_GRACE_S)
        if injector is not None:
            injector.stop()
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in logs:
            f.close()
        if capture is not None:
            capture.stop()
        for s, h in old_handlers.items():
            signal.signal(s, h)
        if server is not None:
            server.stop()
        release_cpu()
    exit_codes = {name: p.returncode for name, p in procs.items()}
    summary = assemble(
        run, destination=folder, db=db, bus_spec=str(spec), exit_codes=exit_codes,
        signum=interrupted["sig"], injected=injector.applied if injector is not None else [],
    )  # fmt: skip
    summary["run"]["scheduling"] = sched.to_dict()
    health = summary["health"]
    run.write_summary(summary)
    if opts.rerun:
        _record_bus(run, summary, run_id, viewer, db)
    run.write_json(run.state, {
        "complete": summary["complete"], "reason": health["verdict"], "exit_codes": exit_codes,
        "signal": interrupted["sig"], "dbc": str(db), "bus": str(spec),
        "pids": state.get("pids", {}),
    })  # fmt: skip
    final = commit(run, folder)
    return RunResult(
        final.path, summary, health["verdict"] == "healthy", health["problems"], health["verdict"]
    )


#: How long the launcher listens for another rig's sensor frames before starting its own.
BUSY_LISTEN_S = 0.1


def _refuse_busy_bus(
    bus: can.BusABC | None, spec: BusSpec, db: Path, sensors_name: str = SENSORS
) -> None:
    """Two plants on one bus send the same IDs; the ECUs would see each other's frames (E2E
    errors everywhere). Like a CAN node checking its bus before joining, look first."""
    own = bus is None
    if own:
        bus = open_bus(str(spec), fd=True)
    assert bus is not None
    sensors = load_dbc(db).get_message_by_name(sensors_name).frame_id
    try:
        until = time.monotonic() + BUSY_LISTEN_S
        while (left := until - time.monotonic()) > 0:
            msg = bus.recv(timeout=left)
            if msg is not None and msg.arbitration_id == sensors:
                raise RigError(
                    f"another rig is running on bus {spec}: its RIG_Sensors frames (0x{sensors:X})"
                    " are on the bus. Stop it, or give this run its own bus (--bus rigbus:NAME)"
                )
    finally:
        if own:
            bus.shutdown()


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
    run: RunFolder, summary: dict[str, Any], run_id: str, viewer: str | None, db: Path
) -> None:
    """``bus.rrd``: per-ID cycle times over simulated time from the capture, and the summary."""
    from rig.view.recorder import RunRecorder

    dt = float(summary["scenario"]["dt"])
    with RunRecorder(run_id, "bus", run.path, connect=viewer, dt=dt) as rec:
        frames = read_capture(run.capture)
        if frames:
            log_cycle_times(rec, frames, dt, db)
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


def die_with_parent() -> None:
    """In a child before exec: SIGTERM when the launcher dies (Linux PR_SET_PDEATHSIG), so a
    killed launcher leaves no orphaned plant or ECU; they save what they ran and exit."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


PR_SET_PDEATHSIG = 1  # linux/prctl.h
