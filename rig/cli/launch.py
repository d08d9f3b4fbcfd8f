"""``rig launch``: bus, plant and ECU as separate processes; one run folder per scenario.

A matrix mode (``--all``, or several ``--scenario`` files) runs each scenario in turn and
writes a comparison table. The exit status is 0 only if every run was healthy.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from rig.choices import CASES, CONTROLLERS, MODES, PAPER_ROADS
from rig.cli._args import (
    add_scenario_arguments,
    duration_origin,
    int_at_least,
    scenario_from_args,
)
from rig.cli._wire import add_wire_arguments, wire_from_args
from rig.cli.plant import add_fmu_arguments
from rig.errors import RigError
from rig.model.scenario import Scenario
from rig.run.sched import DEFAULT_RT_PRIORITY
from rig.run.spec import DEFAULT_TIMEOUT_TICKS

#: The paper's matrix (sec 4): roads x cases x controllers.
#: Columns of the comparison table: metric, header, format.
TABLE = (
    ("rms_zc_acc", "RMS z̈c m/s²", "{:.5f}"),
    ("rms_phi_acc", "RMS φ̈ rad/s²", "{:.5f}"),
    ("peak_travel_front", "travel f m", "{:.4f}"),
    ("peak_travel_rear", "travel r m", "{:.4f}"),
    ("peak_load_ratio_front", "load f", "{:.3f}"),
    ("peak_load_ratio_rear", "load r", "{:.3f}"),
    ("peak_force_front", "|uf| N", "{:.0f}"),
    ("peak_force_rear", "|ur| N", "{:.0f}"),
    ("constraints_ok", "constraints", "{}"),
)


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "launch", help="run a HIL scenario: bus, plant and ECU processes", description=__doc__
    )
    add_scenario_arguments(p, impl=False)
    p.add_argument(
        "--mode", choices=MODES, default="lockstep", help="lockstep (default) | realtime"
    )
    p.add_argument("--bus", default="auto", help="auto (default), rigbus[:PATH], socketcan:vcan0")
    p.add_argument("--dbc", default=None, help="communication matrix (default dbc/canrig.dbc)")
    p.add_argument("--timeout-ticks", type=int_at_least(1), default=None,
                   help=f"plant fail-safe timeout in ticks (default {DEFAULT_TIMEOUT_TICKS}; "
                        "with --map, the map's)")  # fmt: skip
    p.add_argument("--fault", action="append", default=[], metavar="KIND:FRAME:START-END",
                   help="plant-side fault injection, e.g. drop:ECU_Actuator:2.0-2.5")  # fmt: skip
    add_wire_arguments(p)
    p.add_argument("--pin", default="auto", metavar="CPU|auto|none",
                   help="pin plant, ECU and a bus server started here to CPU N, or none "
                        "(default auto: the least busy CPUs no other rig holds; lockstep puts "
                        "the plant on one and the ECU and the server on a second, real time "
                        "all on one; README 'Pinning')")  # fmt: skip
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/<time>-<name>)")
    p.add_argument("--force", action="store_true", help="replace --out if it holds a run")
    p.add_argument("--rt", action="store_true",
                   help="SCHED_FIFO and mlockall for the plant and the ECU (said once and run "
                        "without where not permitted; the summary records it)")  # fmt: skip
    p.add_argument("--rt-priority", type=int_at_least(1), default=None, metavar="1..99",
                   help=f"SCHED_FIFO priority with --rt (default {DEFAULT_RT_PRIORITY})",
                   )  # fmt: skip
    p.add_argument("--no-capture", action="store_true", help="no candump capture.log")
    p.add_argument("--all", action="store_true", help="the paper's roads x cases x controllers")
    p.add_argument("--matrix", nargs="+", metavar="FILE.toml", help="run these scenario files")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    g = p.add_argument_group("rerun (plant.rrd, ecu.rrd and bus.rrd are saved in the run folder)")
    g.add_argument("--rerun", action="store_true", help="also stream live (spawns a viewer)")
    g.add_argument("--spawn", action="store_true", help="spawn a viewer and stream to it")
    g.add_argument("--connect", metavar="URL", help="stream to a running viewer at URL")
    g.add_argument("--no-rerun", action="store_true", help="no rerun recordings at all")
    p.add_argument("--json", action="store_true", help="print the summary JSON")
    add_fmu_arguments(p)
    p.add_argument("--ecu", default=None, metavar="CMD|none",
                   help="with --fmu: the ECU command (default: the map's [ecu] command); none: "
                        "start no ECU (a real one answers on --bus)")  # fmt: skip
    p.add_argument("--wait-ecu", type=float, default=10.0,
                   help="with --fmu: s the plant waits for the ECU's handshake")  # fmt: skip
    p.set_defaults(func=run)


def _pin_option(text: str) -> int | None:
    from rig.run.launcher import AUTO_CPU

    if text == "auto":
        return AUTO_CPU
    if text == "none":
        return None
    try:
        cpu = int(text)
    except ValueError:
        cpu = -1
    if cpu < 0:  # -1 is AUTO_CPU inside: only "auto" may mean it
        raise RigError(f"--pin {text!r}: give a CPU number, auto or none")
    return cpu


def _default_folder(name: str) -> Path:
    return Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{name}"


def _name(s: Scenario) -> str:
    return f"{s.road}-{s.case}-{s.controller}"


def format_run(summary: dict[str, Any]) -> str:
    """The human summary of one run: metrics, timing, bus, health."""
    from rig.cli.sim import format_table

    lines = [format_table(summary).replace("rig sim:", "rig launch:", 1)]
    t = summary.get("timing") or {}
    lat = t.get("latency_us") or {}
    lines.append(
        f"  timing: {t.get('mode')} {t.get('ticks_run')}/{t.get('ticks_planned')} ticks in "
        f"{t.get('wall_s', 0):.2f} s wall ({t.get('ticks_per_s')} ticks/s); stale "
        f"{t.get('stale_ticks')}, fail-safe events {t.get('failsafe_events')}, late "
        f"{t.get('late_ticks')}, overruns {t.get('overruns')}; sensor->actuator latency "
        f"p50 {lat.get('p50', '-')} µs, p99 {lat.get('p99', '-')} µs"
    )
    late = t.get("lateness_us")
    if late:
        lines.append(
            f"  lateness: p50 {late['p50']} µs, p99 {late['p99']} µs, max {late['max']} µs, "
            f"late fraction {t.get('late_fraction', 0):.4f}"
        )
    from rig.run.wire_report import format_wire

    lines += format_wire(t.get("wire"))
    b = summary.get("bus")
    if b:
        lines.append(
            f"  bus {b['spec']}: {b['frames']} frames captured in {b['capture']}, "
            f"E2E errors {b['e2e_errors']}"
        )
    h = summary.get("health", {})
    findings = h.get("findings", [])
    for x in findings:
        if x["severity"] != "info" or h.get("verdict") != "healthy":
            at = f" (first at {x['first_time_s']:g} s)" if x.get("first_time_s") is not None else ""
            lines.append(f"  {x['severity']}: {x['text']}{at} [{x['source']}]")
    verdict = h.get("verdict", "healthy" if h.get("healthy") else "unhealthy")
    lines.append("  healthy: yes" if verdict == "healthy" else f"  healthy: NO ({verdict})")
    lines.append(f"  run folder: {summary['run']['folder']}")
    return "\n".join(lines)


def matrix_table(rows: list[dict[str, Any]]) -> str:
    head = "| road | case | controller | " + " | ".join(h for _, h, _ in TABLE) + " | healthy |"
    sep = "|" + "---|" * (4 + len(TABLE))
    lines = [head, sep]
    for s in rows:
        sc, m = s["scenario"], s["metrics"]
        cells = [fmt.format(m[k]) for k, _, fmt in TABLE]
        healthy = "yes" if s["health"]["healthy"] else "NO"
        lines.append(
            f"| {sc['road']} | {sc['case']} | {sc['controller']} | "
            + " | ".join(cells)
            + f" | {healthy} |"
        )
    return "\n".join(lines)


def run_fmu(args: argparse.Namespace) -> int:
    """``rig launch --fmu F --map M``: your plant, your DBC, your ECU (docs/fmu.md)."""
    from rig.run.fmu_launch import FmuLaunch, format_fmu_run, launch_fmu

    if args.map is None:
        raise RigError("--fmu and --map go together: give the FMU and the rig map binding it")
    if args.all or args.matrix:
        raise RigError(
            "--all/--matrix run the paper's matrix of the built-in plant; not with --fmu"
        )
    scenario = scenario_from_args(args, impl="hil")
    opts = FmuLaunch(
        fmu=args.fmu, map=args.map, scenario=scenario, bus=args.bus, mode=args.mode,
        dbc=args.dbc, timeout_ticks=args.timeout_ticks, faults=args.fault, sets=args.set,
        ecu=args.ecu, capture=not args.no_capture, rerun=not args.no_rerun,
        progress=not args.quiet, pin=_pin_option(args.pin), wait_ecu=args.wait_ecu,
        rt_priority=_rt_priority(args), force=args.force,
    )  # fmt: skip
    result = launch_fmu(opts, args.out or _default_folder(args.fmu.stem))
    if args.json:
        from rig.run.summary import summary_json

        print(summary_json(result.summary))
    else:
        print(format_fmu_run(result.summary))
    return result.exit_code  # 0 healthy, 1 unhealthy, 3 incomplete (docs/health.md)


def _validated(args: argparse.Namespace) -> tuple[list[Scenario], Path]:
    """Every input checked before any process or folder exists (docs/validation.md): the
    options, the scenario(s), the DBC against the rig's roles and the run folder."""
    from rig.bus.spec import parse_spec
    from rig.comm.dbc import dbc_path
    from rig.comm.rignames import rig_names, run_dbc
    from rig.comm.roles import load_checked
    from rig.run.faults import parse_faults
    from rig.run.pinning import pin_cpu
    from rig.run.validate import check_output_dir, check_run

    if args.no_rerun and (args.rerun or args.spawn or args.connect):
        raise RigError("--no-rerun contradicts --rerun/--spawn/--connect: pick one")
    pin_cpu(_pin_option(args.pin))
    parse_spec(args.bus)
    # a bad --fault is the user's mistake: say so before any process
    parse_faults(args.fault, names=rig_names(args.map))
    base = scenario_from_args(args, impl="hil")
    origin = duration_origin(args)
    if args.matrix:
        scenarios = [Scenario.from_toml(f, base=base) for f in args.matrix]
        origins = [f"scenario file {f}: duration" for f in args.matrix]
    elif args.all:
        scenarios = [
            base.replace(road=r, case=c, controller=k)
            for r in PAPER_ROADS for c in CASES for k in CONTROLLERS
        ]  # fmt: skip
        origins = [origin] * len(scenarios)
    else:
        scenarios, origins = [base], [origin]
    names = rig_names(args.map)  # --map without --fmu: the built-in plant under its names
    dbc = run_dbc(args.map, args.dbc)
    codec = load_checked(dbc, names)
    for sc, where in zip(scenarios, origins, strict=True):
        check_run(sc, codec, dbc_path(dbc), duration_option=where, names=names)
    matrix = bool(args.all or args.matrix)
    folder = args.out or _default_folder("matrix" if matrix else _name(base))
    check_output_dir(folder)
    return scenarios, folder


def _rt_priority(args: argparse.Namespace) -> int | None:
    if args.rt_priority is not None and not args.rt:
        raise RigError("--rt-priority goes with --rt: add --rt")
    if args.rt_priority is not None and args.rt_priority > 99:
        raise RigError(f"--rt-priority {args.rt_priority}: SCHED_FIFO priorities are 1..99")
    if not args.rt:
        return None
    return args.rt_priority or DEFAULT_RT_PRIORITY


def run(args: argparse.Namespace) -> int:
    from rig.comm.rignames import rig_names
    from rig.run.faults import parse_faults
    from rig.run.health import EXIT_CODES
    from rig.run.launcher import LaunchOptions, launch

    if args.fmu is not None:
        return run_fmu(args)
    scenarios, folder = _validated(args)
    opts = LaunchOptions(
        bus=args.bus, mode=args.mode, dbc=args.dbc, map=args.map,
        timeout_ticks=args.timeout_ticks or DEFAULT_TIMEOUT_TICKS,
        capture=not args.no_capture, progress=not args.quiet,
        faults=parse_faults(args.fault, names=rig_names(args.map)), force=args.force,
        rt_priority=_rt_priority(args),
        rerun=not args.no_rerun, connect=args.connect, pin=_pin_option(args.pin),
        spawn=(args.spawn or args.rerun) and not args.connect,
        wire=wire_from_args(args),
    )  # fmt: skip
    if args.all or args.matrix:
        root = folder
        summaries = []
        for i, sc in enumerate(scenarios):
            result = launch(sc, root / f"{i:02d}-{_name(sc)}", opts)
            summaries.append(result.summary)
        table = matrix_table(summaries)
        (root / "matrix.md").write_text(f"# rig launch matrix ({args.mode})\n\n{table}\n")
        (root / "matrix.json").write_text(json.dumps([s for s in summaries], indent=2) + "\n")
        print(table)
        print(f"matrix: {len(summaries)} runs in {root}")
        return max(EXIT_CODES[s["health"]["verdict"]] for s in summaries)
    result = launch(scenarios[0], folder, opts)
    if args.json:
        from rig.run.summary import summary_json

        print(summary_json(result.summary))
    else:
        print(format_run(result.summary))
    return result.exit_code
