"""The built-in half-car rig is one rig-map definition: a copy of dbc/canrig.dbc and
dbc/canrig.toml with every message and the plant's signals renamed runs the same rig and
gives the same records, offline (compiled and frame by frame) and over the bus in lockstep;
a DBC that does not fit its map is refused in one line before anything runs."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.comm.dbc import DEFAULT_DBC
from rig.comm.rignames import rig_names
from rig.comm.roles import load_checked
from rig.errors import RigError
from rig.model.scenario import Scenario
from rig.run.sim import run_offline_hil, simulate_offline_hil
from rig.typechecking import Record

MAP = DEFAULT_DBC.with_name("canrig.toml")
#: old -> new message names
MESSAGES = {"RIG_Sensors": "PlantOut", "ECU_Actuator": "CtrlCmd", "ECU_Status": "CtrlState",
            "RIG_Status": "PlantState"}  # fmt: skip
#: (message, old signal) -> new signal: every signal the plant writes or reads
SIGNALS = {
    ("RIG_Sensors", "Tick"): "Clock", ("RIG_Sensors", "zc"): "BodyZ",
    ("RIG_Sensors", "zc_dot"): "BodyVz", ("RIG_Sensors", "phi"): "Pitch",
    ("RIG_Sensors", "phi_dot"): "PitchRate", ("RIG_Sensors", "zuf"): "WheelZF",
    ("RIG_Sensors", "zuf_dot"): "WheelVzF", ("RIG_Sensors", "zur"): "WheelZR",
    ("RIG_Sensors", "zur_dot"): "WheelVzR", ("ECU_Actuator", "TickEcho"): "ClockEcho",
    ("ECU_Actuator", "ForceFront"): "FzFront", ("ECU_Actuator", "ForceRear"): "FzRear",
    ("ECU_Status", "State"): "CtrlMode", ("RIG_Status", "Road"): "RoadKind",
    ("RIG_Status", "Case"): "RefCase", ("RIG_Status", "Mode"): "RunMode",
    ("RIG_Status", "State"): "RunState", ("RIG_Status", "SimTime"): "Clock_s",
    ("RIG_Status", "FailsafeEvents"): "NFailsafe", ("RIG_Status", "LateTicks"): "NLate",
    ("RIG_Status", "StaleActuator"): "NStale", ("RIG_Status", "ActuatorErrors"): "NBadCmd",
}  # fmt: skip


def renamed_dbc(text: str) -> str:
    """``text`` (dbc/canrig.dbc) with MESSAGES and SIGNALS renamed, line by line."""
    ids = {m.group(2): m.group(1) for m in re.finditer(r"^BO_ (\d+) (\w+):", text, re.M)}
    out, current = [], ""
    for line in text.splitlines():
        if m := re.match(r"BO_ (\d+) (\w+):", line):
            current = m.group(2)
            line = line.replace(f" {current}:", f" {MESSAGES[current]}:")
        elif not line.startswith(" SG_"):
            current = ""
        for (msg, old), new in SIGNALS.items():
            fid = ids[msg]
            if current == msg and line.startswith(f" SG_ {old} :"):
                line = line.replace(f" SG_ {old} :", f" SG_ {new} :")
            for kind in ("CM_ SG_", "VAL_"):
                if line.startswith(f"{kind} {fid} {old} "):
                    line = line.replace(f"{kind} {fid} {old} ", f"{kind} {fid} {new} ", 1)
        out.append(line)
    return "\n".join(out) + "\n"


def renamed_map(text: str) -> str:
    """The built-in map with the same renames (TOML keys are signals, values variables)."""
    for old, new in MESSAGES.items():
        text = text.replace(f'"{old}"', f'"{new}"').replace(f".{old}]", f".{new}]")
    section = ""
    out = []
    for line in text.splitlines():
        if m := re.match(r"\[(\w+)\.(\w+)\]", line):
            section = {v: k for k, v in MESSAGES.items()}[m.group(2)]
        elif line.startswith("["):
            section = ""
        if m := re.match(r"(\w+) = ", line):
            key = m.group(1)
            if section and (section, key) in SIGNALS:
                line = SIGNALS[section, key] + line[len(key) :]
            tick = {"signal": ("RIG_Sensors", "Tick"), "echo_signal": ("ECU_Actuator", "TickEcho"),
                    "state_signal": ("RIG_Status", "State"),
                    "answer_state": ("ECU_Status", "State")}  # fmt: skip
            if not section and key in tick:
                old = tick[key][1]
                line = line.replace(f'"{old}"', f'"{SIGNALS[tick[key]]}"')
        out.append(line)
    return "\n".join(out) + "\n"


@pytest.fixture(scope="module")
def renamed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A rig folder: renamed.dbc and renamed.toml (its map)."""
    folder = tmp_path_factory.mktemp("renamed")
    (folder / "renamed.dbc").write_text(renamed_dbc(DEFAULT_DBC.read_text()))
    text = renamed_map(MAP.read_text()).replace('dbc = "canrig.dbc"', 'dbc = "renamed.dbc"')
    (folder / "renamed.toml").write_text(text)
    return folder / "renamed.toml"


def same(a: Record, b: Record) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=True), k


def test_the_copy_renames_every_frame_and_plant_signal(renamed: Path) -> None:
    text = renamed.with_suffix(".dbc").read_text()
    for old in MESSAGES:
        assert old not in text
    names = rig_names(renamed)
    assert (names.sensors, names.actuator, names.ecu_status, names.rig_status) == tuple(
        MESSAGES.values()
    )
    assert names.states[0] == "BodyZ" and names.tick == "Clock" and names.ecu_state == "CtrlMode"
    assert names.forces == ("FzFront", "FzRear") and names.status["time"] == "Clock_s"
    load_checked(names.dbc, names)  # the rig's roles hold under the new names


@pytest.mark.parametrize("compiled", [True, False])
def test_the_renamed_rig_gives_the_built_in_records(renamed: Path, compiled: bool) -> None:
    sc = Scenario(road="bump", case="II", controller="qlf", impl="hil", duration=0.6)
    names = rig_names(renamed)
    if compiled:
        want = simulate_offline_hil(sc)
        got = simulate_offline_hil(sc, dbc=names.dbc, names=names)
    else:
        want = run_offline_hil(sc)[:2]
        from rig.comm.dbc import load_dbc

        got = run_offline_hil(sc, db=load_dbc(names.dbc), names=names)[:2]
    same(want[0], got[0])
    same(want[1], got[1])
    assert np.any(want[1]["uf"] != 0.0)  # the ECU answered: forces went through the frames


def test_faults_name_the_maps_frames_and_hit_the_same_ticks(renamed: Path) -> None:
    """Frame and wire faults under the renamed map name its frames; the loop and the timed
    wire apply them as the built-in rig applies the same faults to its own frames."""
    from rig.comm.dbc import load_dbc
    from rig.run.faults import parse_faults

    sc = Scenario(road="bump", case="II", controller="qlf", impl="hil", duration=0.5)
    names = rig_names(renamed)
    spec = ["drop:{}:0.1-0.12", "corrupt:{}:0.2-0.201", "biterror:{}:0.3-0.302"]
    builtin = ("RIG_Sensors", "ECU_Actuator", "RIG_Sensors")
    mine = ("PlantOut", "CtrlCmd", "PlantOut")
    want = run_offline_hil(
        sc, faults=parse_faults(s.format(f) for s, f in zip(spec, builtin, strict=True))
    )
    faults = parse_faults([s.format(f) for s, f in zip(spec, mine, strict=True)], names=names)
    assert [f.frame for f in faults] == list(mine)
    got = run_offline_hil(sc, faults=faults, db=load_dbc(names.dbc), names=names)
    same(want[0], got[0])
    same(want[1], got[1])
    assert want[2].health.stale_ticks > 0 and got[2].health.injected == want[2].health.injected


def test_the_renamed_dbc_with_the_built_in_names_is_one_line(renamed: Path) -> None:
    with pytest.raises(RigError) as info:
        load_checked(renamed.with_suffix(".dbc"))
    msg = str(info.value)
    assert "\n" not in msg and "RIG_Sensors" in msg and "renamed.dbc" in msg


def test_a_map_that_does_not_bind_a_half_car_state_is_one_line(renamed: Path) -> None:
    bad = renamed.with_name("bad.toml")
    bad.write_text(renamed.read_text().replace('BodyVz = "zc_dot"', 'BodyVz = "zuf_dot"'))
    with pytest.raises(RigError) as info:
        rig_names(bad)
    msg = str(info.value)
    assert "\n" not in msg and str(bad) in msg and "'zc_dot'" in msg


def test_rig_launch_with_the_renamed_map_runs_the_rig_bit_for_bit(
    renamed: Path, canrig_bus: str, canrig_workdir: Path
) -> None:
    """``rig launch --map`` (no --fmu): the plant and ECU processes over the bus in lockstep
    name every frame by the renamed map and reproduce the built-in offline records."""
    from rig.run.folder import RunFolder

    out = canrig_workdir / "run"
    p = subprocess.run(
        [sys.executable, "-m", "rig.cli.main", "launch", "--map", str(renamed), "--bus",
         canrig_bus, "--road", "bump", "--case", "II", "--controller", "qlf", "--duration",
         "0.5", "--out", str(out), "--no-rerun", "--quiet", "--json"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr + p.stdout
    run = RunFolder.at(out)
    sc = Scenario(road="bump", case="II", controller="qlf", impl="hil", duration=0.5)
    plant, ecu = simulate_offline_hil(sc)
    got_plant = run.load_plant_record()
    same(plant, {k: got_plant[k] for k in plant})
    got_ecu = run.load_ecu_record(int(got_plant["t"].size), sc.dt)
    same(ecu, {k: got_ecu[k] for k in ecu})
    bus = json.loads(p.stdout)["bus"]
    assert bus["frames_by_name"]["PlantOut"] == 500 and "RIG_Sensors" not in bus["frames_by_name"]


@pytest.mark.parametrize("command", ["plant", "launch"])
def test_a_bad_map_of_the_built_in_rig_is_exit_2_in_one_line(renamed: Path, command: str) -> None:
    """Checked before any bus, process or folder: ``rig plant/launch --map`` of a map whose
    status frame lacks a source the built-in plant sends."""
    bad = renamed.with_name(f"bad-{command}.toml")
    bad.write_text(
        renamed.read_text().replace('NStale = { rig = "stale_ticks" }', "NStale = { value = 0 }")
    )
    p = subprocess.run(
        [sys.executable, "-m", "rig.cli.main", command, "--map", str(bad), "--bus",
         "rigbus:/nonexistent/x.sock", "--duration", "0.1"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert str(bad) in lines[0] and 'rig = "stale_ticks"' in lines[0]
