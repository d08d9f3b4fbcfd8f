"""``rig launch --fmu MODEL.fmu --map MAP.toml``: bus, FMU plant and your ECU, one run folder.

The same launch sequence as the built-in plant's (rig.run.processes: bus check, capture,
processes pinned and watched, progress, grace and clean-up; rig.run.launcher: the bus and the
CPU), with the rig map deciding which frames are the plant's: the ECU
is the map's ``[ecu] command`` (or ``--ecu``), started with ``{python}``, ``{bus}``, ``{dbc}``,
``{out}``, ``{controller}``, ``{case}``, ``{split}`` filled in; ``--ecu none`` starts no
ECU (a real one on a real adapter answers; docs/fmu.md). The summary has the built-in
schema with generic metrics (rig.model.generic_metrics) in place of the half-car's.
"""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import rig
from rig.comm.recordfile import read_record
from rig.comm.records import first_missing, status_counts
from rig.comm.rigmap import RigMap
from rig.errors import RigError
from rig.model.generic_metrics import generic_metrics
from rig.model.scenario import Scenario
from rig.process import RT_ENV
from rig.run.capture import bus_section, clients_section, open_capture, read_capture
from rig.run.fmu_plant import FmuRun, prepare
from rig.run.folder import RunFolder, check_destination, commit, discard, stage
from rig.run.health import ERROR, Finding, assess, problems
from rig.run.launcher import RunResult, _pin, resolve_bus
from rig.run.pinning import pin_cpus
from rig.run.processes import LaunchSequence
from rig.run.progress import Progress
from rig.run.server_wire import check_server_wire
from rig.run.spec import PlantSpec, WireSpec
from rig.run.summary import SCHEMA, write_summary
from rig.run.validate import check_output_dir
from rig.run.wire_report import format_wire, merge_server_wire


@dataclass
class FmuLaunch:
    """What ``rig launch --fmu`` was asked for."""

    fmu: Path
    map: Path
    scenario: Scenario = field(default_factory=Scenario)
    bus: str = "auto"
    mode: str = "lockstep"
    dbc: str | None = None
    timeout_ticks: int | None = None
    faults: Sequence[str] = ()
    sets: Sequence[str] = ()
    ecu: str | None = None  # a command line, "none", or None: the map's [ecu] command
    capture: bool = True
    rerun: bool = True
    progress: bool = True
    pin: int | None = -1
    wait_ecu: float = 10.0
    #: SCHED_FIFO priority of the processes it starts, and mlockall (None: ordinary)
    rt_priority: int | None = None
    force: bool = False  # replace a run already in the destination (once this one is done)


def ecu_command(rigmap: RigMap, opts: FmuLaunch, bus: str, folder: Path) -> list[str] | None:
    """The ECU's command line with its placeholders filled in (None: no ECU to start)."""
    if opts.ecu == "none":
        return None
    words = shlex.split(opts.ecu) if opts.ecu else list(rigmap.ecu_command)
    if not words:
        raise RigError(f"rig map {rigmap.path} has no [ecu] command: pass --ecu CMD, or "
                       "--ecu none for an ECU already on the bus")  # fmt: skip
    sc = opts.scenario
    values = {"python": sys.executable, "bus": bus, "dbc": str(rigmap.dbc), "out": str(folder),
              "controller": sc.controller, "case": sc.case, "split": sc.split,
              "map_dir": str(rigmap.path.parent)}  # fmt: skip
    try:
        return [w.format(**values) for w in words]
    except (KeyError, IndexError, ValueError) as exc:
        raise RigError(f"ECU command {words}: unknown placeholder {exc}; use "
                       f"{', '.join('{' + k + '}' for k in values)}") from None  # fmt: skip


def _time_status(rigmap: RigMap) -> tuple[str, str] | None:
    for m in rigmap.status:
        for s in m.signals:
            if s.kind == "rig" and s.ref == "time":
                return m.message, s.signal
    return None


def launch_fmu(opts: FmuLaunch, folder: Path) -> RunResult:
    """Run the FMU plant and the ECU as processes; writes and returns the run summary."""
    run = FmuRun(fmu=opts.fmu, map=opts.map, dbc=opts.dbc, duration=opts.scenario.duration,
                 sets=opts.sets, scenario=opts.scenario)  # fmt: skip
    rigmap, info, _start = prepare(run)  # every check before any process starts
    from rig.run.generic_loop import parse_fault

    for f in opts.faults:
        parse_fault(f, rigmap)
    check_output_dir(folder)
    check_destination(folder, force=opts.force)  # a used --out is refused before anything runs
    cpus = pin_cpus(opts.pin, spread=opts.mode == "lockstep")
    spec, server = resolve_bus(opts.bus)
    if server is not None:
        _pin(server.pid, cpus.of("bus"))
    run_dir = stage(folder, force=opts.force)  # .NAME.partial-PID until the run is whole
    staging = run_dir.path
    spec_file = PlantSpec(opts.scenario.replace(impl="hil")).save(run_dir.spec)
    plant_cmd = [
        sys.executable, "-m", "rig.cli.main", "plant", "--fmu", str(info.path),
        "--map", str(rigmap.path), "--dbc", str(rigmap.dbc), "--bus", str(spec),
        "--mode", opts.mode, "--duration", repr(opts.scenario.duration), "--out", str(staging),
        "--scenario-json", str(spec_file), "--wait-ecu", repr(opts.wait_ecu),
        *(["--timeout-ticks", str(opts.timeout_ticks)] if opts.timeout_ticks else []),
        *[a for f in opts.faults for a in ("--fault", f)],
        *[a for s in opts.sets for a in ("--set", s)],
        *([] if opts.rerun else ["--no-rerun"]),
    ]  # fmt: skip
    cmds = {"plant": plant_cmd}
    ecu = ecu_command(rigmap, opts, str(spec), staging)
    if ecu is not None:
        cmds = {"ecu": ecu, **cmds}
    env = dict(os.environ, CANRIG_DBC=str(rigmap.dbc), PYTHONUNBUFFERED="1")
    if opts.rt_priority is not None:
        env[RT_ENV] = "1"  # canrig's own processes lock their memory (rig.process)
    state: dict[str, Any] = {"complete": False, "reason": "running", "launcher_pid": os.getpid(),
                             "dbc": str(rigmap.dbc), "bus": str(spec)}  # fmt: skip
    run_dir.write_json(run_dir.state, state)

    def after_start(procs: dict[str, subprocess.Popen[bytes]]) -> None:
        # who is who on the bus: the capture's client stats name clients by pid
        state["pids"] = {"launcher": os.getpid(), **{n: p.pid for n, p in procs.items()}}
        run_dir.write_json(run_dir.state, state)

    seq = LaunchSequence(
        list(cmds.items()), run_dir.log, env, spec, rigmap.dbc,
        rigmap.tick.message, Progress(opts.scenario.duration, opts.progress), rigmap.name,
        server=server, cpus=cpus, rt_priority=opts.rt_priority, after_start=after_start,
        check_bus=lambda bus: check_server_wire(bus, WireSpec(), opts.mode, spec,
                                                explicit=False),
    )  # fmt: skip
    try:
        if opts.capture:
            seq.capture = open_capture(spec, rigmap.dbc, run_dir.capture,
                                       status=_time_status(rigmap))  # fmt: skip
        seq.run()
    except BaseException:
        if not seq.procs:  # refused before anything ran (a busy bus...): leave nothing behind
            discard(run_dir)
        raise
    state["exit_codes"] = {n: p.returncode for n, p in seq.procs.items()}
    try:
        result = _finish(opts, rigmap, run_dir, folder, seq, str(spec) if opts.capture else None)
    except RigError as exc:  # an unreadable record or capture: kept, incomplete, with its logs
        state.update(complete=False, reason=f"incomplete: {exc}")
        run_dir.write_json(run_dir.state, state)
        commit(run_dir, folder)
        raise RigError(str(exc).replace(str(staging), str(folder))) from None
    state.update(complete=result.verdict != "incomplete", reason=result.verdict)
    run_dir.write_json(run_dir.state, state)
    commit(run_dir, folder)
    return result


def _finish(
    opts: FmuLaunch,
    rigmap: RigMap,
    run: RunFolder,
    destination: Path,
    seq: LaunchSequence,
    captured_on: str | None,
) -> RunResult:
    """The summary, with the built-in rig's health rules (rig.run.health.assess: every
    component's evidence, the capture, exit codes) and the map's limits."""
    procs, signum = seq.procs, seq.signum
    doc = run.read_json(run.plant_report)
    exit_codes = {name: p.returncode for name, p in procs.items()}
    reason = None if doc is not None else _no_report(run, procs, destination)
    timing: dict[str, Any] = doc["timing"] if doc is not None else {"mode": opts.mode}
    timing["exit_codes"] = exit_codes
    # no report, no record: the plant failed before its end (the summary says how, exit 3)
    record = read_record(run.plant_record, ()) if doc is not None else {}
    dt = float(opts.scenario.dt)
    # an ECU that reports as `ecu run` does (ecu.json, and its record): judged as the built-in's
    ecu_report = run.read_json(run.ecu_report)
    ecu_status: dict[str, int] = {}
    missing_from = -1
    if ecu_report is not None:
        timing["ecu"] = ecu_report
        if doc is not None and run.ecu_record.is_file():
            ecu_rec = run.load_ecu_record(int(record["t"].size), dt)
            ecu_status = status_counts(ecu_rec)
            missing_from = first_missing(ecu_rec)
    bus: dict[str, Any] | None = None
    if captured_on is not None:
        bus = bus_section(
            read_capture(run.capture), captured_on, rigmap.dbc, sensors_name=rigmap.tick.message
        )
        bus["capture"] = run.capture.name
        clients = run.read_json(run.capture_clients)
        if clients is not None:  # every client's frames and drops, named by the pids started
            bus["clients"] = clients_section(clients, run.read_state().get("pids", {}))
            merge_server_wire(timing, clients, rigmap.dbc)  # real time: the server's counters
    verdict, findings = assess(
        mode=opts.mode, dt=dt, plant_report=doc, ecu_report=ecu_report, ecu_status=ecu_status,
        ecu_first_missing=missing_from, bus=bus, exit_codes=exit_codes, signum=signum,
    )  # fmt: skip
    if reason is not None:  # the launcher's finding, with the plant's (and ECU's) last words
        findings = [replace(x, text=reason) if x.kind == "plant_report_missing" else x
                    for x in findings]  # fmt: skip
    metrics = generic_metrics(record, rigmap.limits) if doc is not None else _no_metrics()
    for name, c in metrics["limits"].items():
        if not c["ok"]:
            at = c.get("first_time_s")
            findings.append(Finding(
                f"limit:{name}", ERROR, int(c["ticks_outside"]),
                round(at / dt) if at is not None else -1, at, "plant",
                f"{name} left its limits [{c['low']:g}, {c['high']:g}] in {c['ticks_outside']}"
                " ticks",
            ))  # fmt: skip
    if verdict == "healthy" and any(x.severity == ERROR for x in findings):
        verdict = "unhealthy"
    summary: dict[str, Any] = {
        "schema": SCHEMA, "kind": "hil", "impl": "fmu",
        "plant": doc["plant"] if doc is not None else {
            "fmu": str(opts.fmu), "map": str(rigmap.path), "dbc": str(rigmap.dbc)},
        "scenario": opts.scenario.to_dict(), "metrics": metrics, "rms_windows": {},
        "timing": timing, "bus": bus, "software": {"canrig": rig.__version__},
        "run": {"folder": str(destination), "mode": opts.mode,
                "bus": bus["spec"] if bus else opts.bus, "scheduling": seq.sched.to_dict()},
        "health": {"verdict": verdict, "healthy": verdict == "healthy",
                   "findings": [x.to_dict() for x in findings],
                   "problems": problems(findings)},
        "complete": verdict != "incomplete",
    }  # fmt: skip
    write_summary(run.path / "summary.json", summary)
    return RunResult(destination, summary, verdict == "healthy", problems(findings), verdict)


def _no_report(run: RunFolder, procs: dict[str, Any], destination: Path) -> str:
    """Why a plant wrote no plant.json: the last line of its log (and of the ECU's)."""
    log = run.log("plant")
    lines = log.read_text(errors="replace").strip().splitlines() if log.is_file() else []
    last = f"; it ended with: {lines[-1]}" if lines else ""
    ecu = procs.get("ecu")
    if ecu is not None:
        ecu_log = run.log("ecu")
        tail = ecu_log.read_text(errors="replace").strip().splitlines()[-1:] or ["(no output)"]
        last += f"; the ECU exited with status {ecu.returncode}: {tail[0]}"
    # the staging folder is gone once the run is kept: every path in the text names the kept one
    text = f"the plant wrote no plant.json (see {log}){last}"
    return text.replace(str(run.path), str(destination))


def _no_metrics() -> dict[str, Any]:
    return {"ticks": 0, "signals": {}, "limits": {}, "limits_ok": None, "stale_ticks": 0}


def format_fmu_run(summary: dict[str, Any]) -> str:
    """The human summary: per-signal RMS/peak, limit checks, timing, health."""
    m, t = summary["metrics"], summary.get("timing") or {}
    lines = [f"rig launch: FMU {Path(summary['plant']['fmu']).name} with map "
             f"{Path(summary['plant']['map']).name}, {m['ticks']} ticks"]  # fmt: skip
    for name, s in m["signals"].items():
        lines.append(f"  {name:<16} rms {s['rms']:<12.6g} peak {s['peak']:<12.6g} "
                     f"final {s['final']:.6g}")  # fmt: skip
    for name, c in m["limits"].items():
        state = "ok" if c["ok"] else f"EXCEEDED at t = {c['first_time_s']:.3f} s"
        lines.append(f"  limit {name} in [{c['low']:g}, {c['high']:g}]: {state}")
    lat = t.get("latency_us") or {}
    if "ticks_run" in t:
        lines.append(f"  timing: {t.get('mode')} {t.get('ticks_run')}/{t.get('ticks_planned')} "
                     f"ticks in {t.get('wall_s', 0):.2f} s; stale {t.get('stale_ticks')}, "
                     f"fail-safe events {t.get('failsafe_events')}, late {t.get('late_ticks')};"
                     f" latency p50 {lat.get('p50', '-')} µs")  # fmt: skip
    else:
        lines.append(f"  timing: {t.get('mode')}, no report from the plant")
    if (t.get("wire") or {}).get("where"):  # real time: the bus's own wire (its server's)
        lines += format_wire(t["wire"])
    h = summary["health"]
    verdict = h.get("verdict", "healthy" if h["healthy"] else "unhealthy")
    lines.append("  healthy: yes" if verdict == "healthy"
                 else f"  healthy: NO ({verdict}): {'; '.join(h['problems'])}")  # fmt: skip
    lines.append(f"  run folder: {summary['run']['folder']}")
    return "\n".join(lines)
