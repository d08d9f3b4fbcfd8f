"""``rig plant``: the plant emulator process; owns simulated time, talks only through frames.

The built-in half-car by default; ``--fmu MODEL.fmu --map MAP.toml`` runs your own plant
(docs/fmu.md).
"""

from __future__ import annotations

import argparse
import sys
import uuid
from pathlib import Path
from typing import Any, NoReturn

from rig.choices import MODES
from rig.cli._args import (
    add_rerun_arguments,
    add_scenario_arguments,
    check_number,
    duration_origin,
    int_at_least,
    scenario_from_args,
)
from rig.cli._wire import add_wire_arguments, wire_from_args
from rig.errors import RigError
from rig.process import exit_at_once
from rig.run.spec import DEFAULT_TIMEOUT_TICKS


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "plant",
        help="run the plant emulator process on a bus (lockstep or real time)",
        description=__doc__,
    )
    add_scenario_arguments(p, impl=False)
    p.add_argument(
        "--spec", type=Path, help="a run spec (run.json of a run folder): scenario, mode, faults"
    )
    p.add_argument("--scenario-json", type=Path, help="a run summary's scenario (exact rerun)")
    p.add_argument("--bus", default="auto", help="bus spec: auto, rigbus[:PATH], socketcan:vcan0")
    p.add_argument("--dbc", default=None, help="communication matrix (default dbc/canrig.dbc)")
    p.add_argument("--mode", choices=MODES, default="lockstep")
    p.add_argument(
        "--timeout-ticks", type=int_at_least(1), default=None,
        help="ticks without a fresh actuator frame before fail-safe zero force (default "
        f"{DEFAULT_TIMEOUT_TICKS}; with --map, the map's)",
    )  # fmt: skip
    p.add_argument(
        "--fault", action="append", default=[], metavar="KIND:FRAME:START-END",
        help="inject a fault, e.g. drop:ECU_Actuator:2.0-2.5 or corrupt:RIG_Sensors:1-1.01",
    )  # fmt: skip
    p.add_argument("--wait-ecu", type=float, default=10.0, help="s to wait for an ECU (0: none)")
    p.add_argument("--out", type=Path, default=None, help="folder for the record, plant.json")
    p.add_argument(
        "--busy-poll-us", type=int_at_least(0), default=0, metavar="US",
        help="spin up to US µs on the bus for each answer before blocking: for a plant with a"
        " CPU to itself (rig launch sets it for lockstep with --pin auto; default 0)",
    )  # fmt: skip
    add_fmu_arguments(p)
    add_wire_arguments(p)
    add_rerun_arguments(p)
    p.set_defaults(func=run)


def add_fmu_arguments(p: argparse.ArgumentParser) -> None:
    """Your own plant: an FMU behind a rig map (docs/fmu.md); ``rig launch`` takes them too."""
    g = p.add_argument_group("FMU plant (docs/fmu.md)")
    g.add_argument("--fmu", type=Path, default=None, help="run this FMU as the plant")
    g.add_argument("--map", type=Path, default=None,
                   help="rig map TOML: names the built-in rig's frames (default "
                   "dbc/canrig.toml); with --fmu, binds DBC and FMU")  # fmt: skip
    g.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="FMU start value or parameter (overrides the map's [start])")  # fmt: skip


def load_scenario(args: argparse.Namespace) -> Any:
    """The scenario: ``--scenario-json`` (a run spec or summary), else the options."""
    from rig.run.spec import PlantSpec

    if args.scenario_json is not None:
        return PlantSpec.load(args.scenario_json).scenario
    return scenario_from_args(args, impl="hil")


def plant_spec(args: argparse.Namespace) -> Any:
    """The run spec: ``--spec FILE``, else ``--scenario-json``/options with --mode, --fault
    and the wire options."""
    from rig.comm.rignames import rig_names
    from rig.run.faults import parse_faults
    from rig.run.spec import PlantSpec

    if args.spec is not None:
        return _load(PlantSpec, args.spec)
    if args.scenario_json is not None:
        scenario = _load(PlantSpec, args.scenario_json).scenario
    else:
        scenario = scenario_from_args(args, impl="hil")
    timeout = args.timeout_ticks or DEFAULT_TIMEOUT_TICKS
    faults = parse_faults(args.fault, names=rig_names(args.map))  # the map's frame names
    return PlantSpec(scenario, args.mode, timeout, faults, wire_from_args(args))


def run_fmu(args: argparse.Namespace) -> NoReturn:
    from rig.run.fmu_plant import FmuRun
    from rig.run.fmu_plant import run as run_fmu_plant

    if args.map is None:
        raise RigError("--fmu and --map go together: give the FMU and the rig map binding it")
    if args.busy_poll_us:
        raise RigError("--busy-poll-us is for the built-in plant; an FMU plant blocks for its"
                       " answers: drop the option")  # fmt: skip
    scenario = load_scenario(args)
    try:
        rc = run_fmu_plant(FmuRun(
            fmu=args.fmu, map=args.map, bus=args.bus, mode=args.mode, dbc=args.dbc,
            duration=scenario.duration, timeout_ticks=args.timeout_ticks, faults=args.fault,
            sets=args.set, wait_ecu=args.wait_ecu, out=args.out, run_id=args.run_id,
            connect=args.connect, rerun=not args.no_rerun, scenario=scenario,
        ))  # fmt: skip
    except RigError as exc:  # said as rig.cli.main says it, then the same exit
        print(f"rig plant: error: {exc}", file=sys.stderr)
        rc = exc.exit_code
    # every file is closed: skip the teardown that can abort (docs/fmu.md "Process exit")
    exit_at_once(rc)


def _load(cls: Any, path: Path) -> Any:
    """``cls.load(path)``, its errors naming the file (a bad value is the file's fault)."""
    try:
        return cls.load(path)
    except RigError as exc:
        if str(path) in str(exc):
            raise
        raise RigError(f"scenario {path}: {exc}") from None


def run(args: argparse.Namespace) -> int:
    from rig.bus.busypoll import INTERFACES
    from rig.bus.spec import parse_spec
    from rig.comm.dbc import dbc_path
    from rig.comm.rignames import rig_names, run_dbc
    from rig.comm.roles import load_checked
    from rig.run.folder import RunFolder
    from rig.run.plant_process import RerunOptions, run_plant_process
    from rig.run.validate import check_output_dir, check_run
    from rig.run.wire_report import bus_interface

    if args.fmu is not None:
        return run_fmu(args)
    # every input checked before the bus is opened or a file written (docs/validation.md);
    # the built-in plant's frames are named by --map (default dbc/canrig.toml)
    check_number(args.wait_ecu, "--wait-ecu")
    parse_spec(args.bus)
    if args.busy_poll_us and bus_interface(args.bus) not in INTERFACES:
        raise RigError(f"--busy-poll-us: bus {args.bus} does not busy-poll (only"
                       f" {' and '.join(INTERFACES)} buses do); drop the option")  # fmt: skip
    names = rig_names(args.map)
    dbc = run_dbc(args.map, args.dbc)
    spec = plant_spec(args)
    source = args.spec or args.scenario_json
    where = f"scenario {source}: duration" if source else duration_origin(args)
    check_run(spec.scenario, load_checked(dbc, names), dbc_path(dbc), duration_option=where,
              names=names)  # fmt: skip
    if args.out is not None:
        check_output_dir(args.out)
    rerun = RerunOptions(
        run_id=args.run_id or str(uuid.uuid4()), rrd_dir=args.rrd_dir or args.out,
        connect=args.connect, enabled=not args.no_rerun,
    )  # fmt: skip
    out = RunFolder.at(args.out) if args.out is not None else None
    return run_plant_process(
        spec, bus_spec=args.bus, dbc=dbc, out=out, rerun=rerun, wait_ecu_s=args.wait_ecu,
        names=names, busy_poll_us=args.busy_poll_us,
    )  # fmt: skip
