"""The whole rig on a real vcan0, checked against can-utils (candump, canplayer, cangen).

Inside the UML guest the plugin's ``canrig_bus`` is ``socketcan:vcan0``.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from _canutils import Capture, need_tool, parse_log_line

from rig.comm.dbc import load_dbc
from rig.model.scenario import Scenario
from rig.run.launcher import LaunchOptions, launch
from rig.testing import compare_summaries

pytestmark = pytest.mark.socketcan


@pytest.fixture
def vcan_bus(canrig_bus: str, vcan0: str) -> str:
    assert canrig_bus == f"socketcan:{vcan0}", "inside the guest the HIL fixtures use vcan0"
    return canrig_bus


def test_lockstep_run_on_vcan0_equals_the_user_space_bus(
    vcan_bus: str, hil_run: Any, canrig_workdir: Path
) -> None:
    scenario = dict(road="random", case="II", controller="qlf", duration=1.0)
    on_vcan = hil_run(**scenario)
    assert on_vcan.healthy, on_vcan.problems
    assert on_vcan.summary["bus"]["spec"] == "socketcan:vcan0"
    sock = canrig_workdir / "user.sock"
    on_rigbus = launch(
        Scenario().replace(**scenario), canrig_workdir / "rigbus-run",
        LaunchOptions(bus=f"rigbus:{sock}", progress=False, rerun=False),
    )  # fmt: skip
    assert on_rigbus.healthy, on_rigbus.problems
    compare_summaries(on_vcan.summary, on_rigbus.summary)  # exactly the same metrics
    assert on_vcan.timing["ticks_run"] == on_rigbus.summary["timing"]["ticks_run"] == 1000


def test_short_realtime_run_on_vcan0_is_paced_and_accounted(vcan_bus: str, hil_run: Any) -> None:
    """Real time on vcan0, without capture and recording (the guest has one CPU). How well it
    keeps 1 kHz is a measurement, not an assertion: tools/bench_realtime.py prints it."""
    run = hil_run(duration=2.0, mode="realtime", capture=False, rerun=False)
    t = run.timing
    print(
        f"real time on vcan0: {t['ticks_per_s']} ticks/s, late {t['late_ticks']}/2000, "
        f"overruns {t['overruns']}, lateness {t['lateness_us']}, fresh {t['fresh_ticks']}"
    )
    assert t["ticks_run"] == 2000
    assert t["wall_s"] >= 1.999  # paced by the wall clock: never faster than 1 kHz
    assert t["lateness_us"]["n"] == 2000  # every tick waited for its deadline
    # the counters agree with the record: one fresh flag per tick that applied its own answer,
    # and one sensor-to-actuator latency for each of them
    assert int(run.plant_record()["fresh"].sum()) == t["fresh_ticks"] > 0
    assert t["latency_us"]["n"] == t["fresh_ticks"]


def test_candump_captures_the_rig_and_the_dbc_decodes_it(vcan_bus: str, hil_run: Any) -> None:
    cap = Capture([need_tool("candump"), "-L", "vcan0"])
    sync = can.Bus(interface="socketcan", channel="vcan0", fd=True)
    try:
        cap.wait_ready(sync)  # candump has bound its socket (it printed a sync frame)
    finally:
        sync.shutdown()
    run = hil_run(duration=0.4)
    frames_on_bus = len(run.capture.read_text().splitlines())
    assert cap.wait_for(lambda lines: len([x for x in lines if x.strip()]) >= frames_on_bus, 20)
    lines = cap.stop()
    db = load_dbc()
    sensors = db.get_message_by_name("RIG_Sensors")
    frames = [parse_log_line(x) for x in lines if x.strip()]
    ticks = [
        sensors.decode(f.data, decode_choices=False)["Tick"]
        for f in frames
        if f.arbitration_id == sensors.frame_id
    ]
    assert ticks == list(range(400))
    actuator = db.get_message_by_name("ECU_Actuator")
    forces = [
        actuator.decode(f.data, decode_choices=False)["ForceFront"]
        for f in frames
        if f.arbitration_id == actuator.frame_id
    ]
    np.testing.assert_allclose(forces, run.plant_record()["u_cmd_f"], atol=0)
    # candump's own capture and the launcher's capture.log hold the same frames
    ours = [x.split(" ", 1)[1] for x in run.capture.read_text().splitlines()]
    theirs = [x.split(" ", 1)[1] for x in lines if x.strip()]
    assert theirs == ours


def test_canplayer_replays_a_capture_that_rig_dump_sees(
    vcan_bus: str, hil_run: Any, tmp_path: Path
) -> None:
    run = hil_run(duration=0.2)
    log = run.capture.read_text().splitlines()
    dump = Capture([sys.executable, "-m", "rig.cli.main", "dump", "--bus", vcan_bus, "-L"])
    sync = can.Bus(interface="socketcan", channel="vcan0", fd=True)
    try:
        dump.wait_ready(sync, timeout=30)  # rig dump has bound its socket
    finally:
        sync.shutdown()
    # one frame a millisecond: `-t` sends the whole file in one burst, and a lockstep capture's
    # own stamps are nearly one too (443 frames of a fast run in a few tens of ms once left a
    # Python reader 49 short on the one-CPU guest: the kernel drops, silently). The frames are
    # the capture's, only their stamps are respaced; the check below compares without stamps.
    paced = tmp_path / "paced.log"
    paced.write_text("".join(
        f"({i // 1000:010d}.{i % 1000 * 1000:06d}) {line.split(' ', 1)[1]}\n"
        for i, line in enumerate(log)
    ))  # fmt: skip
    subprocess.run([need_tool("canplayer"), "-I", str(paced)], check=True, timeout=60)
    assert dump.wait_for(lambda lines: len(lines) >= len(log), timeout=20), (
        f"rig dump saw {len(dump.lines)} of {len(log)} replayed frames"
    )
    seen = dump.stop()
    assert [x.split(" ", 1)[1] for x in seen] == [x.split(" ", 1)[1] for x in log]


def test_cangen_traffic_on_other_ids_does_not_disturb_the_loop(vcan_bus: str, hil_run: Any) -> None:
    from rig.run.sim import simulate
    from rig.run.summary import make_summary

    noise = subprocess.Popen(
        [need_tool("cangen"), "vcan0", "-g", "0.2", "-I", "555", "-L", "8", "-D", "r"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        run = hil_run(road="bump", case="II", controller="blf", duration=1.0)
    finally:
        noise.terminate()
        noise.wait(5)
    assert run.healthy, run.problems
    assert run.summary["bus"]["ids"]["555"]["count"] > 100  # the noise was really on the bus
    sc = Scenario().replace(impl="hil", road="bump", case="II", controller="blf", duration=1.0)
    compare_summaries(run.summary, make_summary("sim", sc, *simulate(sc)))


def _big_receive_buffer(bus: can.BusABC, size: int = 8 << 20) -> None:
    """A receiver that reads only after the run must hold all of it: the kernel drops what does
    not fit its socket buffer (88 of 100 sensor frames were left with the default one)."""
    with socket.socket(fileno=os.dup(bus.fileno())) as sock:
        try:
            sock.setsockopt(socket.SOL_SOCKET, 33, size)  # SO_RCVBUFFORCE (root in the guest)
        except OSError:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)  # up to rmem_max


def test_python_can_sees_rig_frames_with_dbc_flags(vcan_bus: str, hil_run: Any) -> None:
    rx = can.Bus(interface="socketcan", channel="vcan0", fd=True)
    _big_receive_buffer(rx)
    try:
        hil_run(duration=0.1, capture=False)
        got = []
        while (m := rx.recv(timeout=0.5)) is not None:
            got.append(m)
    finally:
        rx.shutdown()
    frame = load_dbc().get_message_by_name("RIG_Sensors")
    sensors = [m for m in got if m.arbitration_id == frame.frame_id]
    assert len(sensors) == 100
    assert all(m.is_fd and m.bitrate_switch and len(m.data) == frame.length for m in sensors)
