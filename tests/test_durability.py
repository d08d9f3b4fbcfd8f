"""A crash loses nothing but the last chunk: kill -9 of the bus server, the plant, the ECU or
the launcher at a tick of the run leaves a run folder whose records and capture agree up to
the last flushed chunk, and whose summary says what happened (issue 11, item 3)."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rig.bus.spec import ensure_server, open_bus
from rig.comm.recordfile import chunk_rows
from rig.model.scenario import Scenario
from rig.run.capture import read_capture
from rig.run.folder import RunFolder
from rig.run.launcher import LaunchOptions, launch
from rig.testing import wait_for_signal

CHUNK = chunk_rows(1e-3, realtime=False)  # rows per record chunk of a lockstep run at 1 kHz


def _kill_at(bus_spec: str, sim_time: float, victim: Any) -> threading.Thread:
    """SIGKILL ``victim()`` (a pid) once RIG_Status says the run reached ``sim_time``."""

    def body() -> None:
        bus = open_bus(bus_spec, fd=True)
        try:
            wait_for_signal(bus, "RIG_Status", "SimTime", lambda t: t >= sim_time, timeout=60)
        finally:
            bus.shutdown()
        os.kill(victim(), signal.SIGKILL)

    thread = threading.Thread(target=body, daemon=True)
    thread.start()
    return thread


def _agree(folder: Path) -> tuple[dict[str, Any], int]:
    """The plant record is whole ticks 0..n-1, the ECU's rows answer ticks the plant ran, and
    the capture's sensor frames are exactly those ticks' frames (a prefix of them)."""
    run = RunFolder(folder)
    plant = run.load_plant_record()
    n = int(plant["t"].size)
    assert np.array_equal(plant["t"], np.arange(n) * 1e-3)
    ecu = run.load_record(run.ecu_record, ("tick",))
    # at most one chunk lost, and the tick in flight: the plant writes a chunk after the next
    # tick's frames have gone out (rig.run.runner), so the ECU may have answered that tick
    assert ecu["tick"].size == 0 or ecu["tick"].max() <= n + CHUNK
    from rig.comm.codec import Codec
    from rig.comm.dbc import load_dbc

    sensors = Codec(load_dbc())["RIG_Sensors"]
    ticks = [sensors.decode(m.data)[1]["Tick"] for m in read_capture(run.capture)
             if m.arbitration_id == sensors.frame_id]  # fmt: skip
    assert ticks == list(range(len(ticks)))  # in order, none missing
    summary = run.read_summary()
    return summary, n


@pytest.fixture
def own_bus(tmp_path: Path) -> Any:
    handle = ensure_server(str(tmp_path / "bus.sock"))
    assert handle is not None
    yield f"rigbus:{tmp_path / 'bus.sock'}", handle
    handle.stop()


def _opts(bus: str) -> LaunchOptions:
    return LaunchOptions(bus=bus, rerun=False, progress=False, pin=None)


def test_kill_9_of_the_plant(tmp_path: Path, own_bus: Any) -> None:
    bus, _ = own_bus
    procs: dict[str, Any] = {}
    killer: list[threading.Thread] = []

    def started(p: dict[str, Any]) -> None:
        procs.update(p)
        killer.append(_kill_at(bus, 0.9, lambda: procs["plant"].pid))

    result = launch(Scenario(duration=30.0), tmp_path / "run", _opts(bus), on_started=started)
    summary, n = _agree(result.folder)
    assert result.verdict == "incomplete" and result.exit_code == 3
    kinds = {f["kind"] for f in summary["health"]["findings"]}
    assert {"exit:plant", "plant_report_missing"} <= kinds
    # whole chunks, and at most the last one lost: killed once the plant was at tick 900
    assert n % CHUNK == 0 and 900 - CHUNK <= n < 30000
    assert summary["metrics"]["ticks"] == n


def test_kill_9_of_the_ecu(tmp_path: Path, own_bus: Any) -> None:
    bus, _ = own_bus
    procs: dict[str, Any] = {}

    def started(p: dict[str, Any]) -> None:
        procs.update(p)
        _kill_at(bus, 0.5, lambda: procs["ecu"].pid)

    result = launch(Scenario(duration=1.5), tmp_path / "run", _opts(bus), on_started=started)
    summary, n = _agree(result.folder)
    assert n == 1500  # the plant ran to the end, passive after the ECU died
    kinds = {f["kind"] for f in summary["health"]["findings"]}
    assert {"exit:ecu", "failsafe"} <= kinds and result.verdict == "unhealthy"
    ecu = RunFolder(result.folder).load_record(RunFolder(result.folder).ecu_record, ("tick",))
    # killed once the plant was at tick 500: the ECU had answered ticks 0..499, all but the
    # last chunk of them are on disk
    assert ecu["tick"].size % CHUNK == 0 and 500 - CHUNK <= ecu["tick"].size < 1500


def test_kill_9_of_the_bus_server(tmp_path: Path, own_bus: Any) -> None:
    bus, handle = own_bus
    _kill_at(bus, 0.6, lambda: handle.pid)
    result = launch(Scenario(duration=30.0), tmp_path / "run", _opts(bus))
    summary, n = _agree(result.folder)
    assert result.verdict == "incomplete"
    t = summary["timing"]
    assert t["bus_error"] and t["ticks_run"] == n  # the plant saved every tick it ran
    assert summary["timing"]["exit_codes"]["plant"] == 1
    assert "bus failed" in (result.folder / "plant.log").read_text()


def _wait_gone(pids: list[int], timeout: float) -> None:
    """Wait for processes that are not our children to exit (pidfd: an event, not a poll)."""
    for pid in pids:
        try:
            fd = os.pidfd_open(pid)
        except ProcessLookupError:
            continue
        try:
            ready, _, _ = select.select([fd], [], [], timeout)
            assert ready, f"process {pid} still runs {timeout} s after its launcher died"
        finally:
            os.close(fd)


def test_kill_9_of_the_launcher_then_rig_summary(tmp_path: Path, own_bus: Any) -> None:
    bus, _ = own_bus
    dest = tmp_path / "run"
    launcher = subprocess.Popen(
        [sys.executable, "-m", "rig.cli.main", "launch", "--quiet", "--no-rerun", "--pin",
         "none", "--bus", bus, "--duration", "30", "--out", str(dest)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    watch = open_bus(bus, fd=True)
    try:
        wait_for_signal(watch, "RIG_Status", "SimTime", lambda t: t >= 0.7, timeout=60)
    finally:
        watch.shutdown()
    children = [int(c) for c in Path(f"/proc/{launcher.pid}/task/{launcher.pid}/children")
                .read_text().split()]  # fmt: skip
    assert len(children) == 2  # the plant and the ECU
    launcher.kill()
    launcher.wait()
    _wait_gone(children, 30)  # they die with the launcher (PR_SET_PDEATHSIG), no orphans
    assert not dest.exists()  # not renamed into place: the run did not end
    out = subprocess.run(
        [sys.executable, "-m", "rig.cli.main", "summary", str(dest)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode == 3, out.stdout + out.stderr
    staged = next(tmp_path.glob(".run.partial-*"))
    summary, n = _agree(staged)
    kinds = {f["kind"] for f in summary["health"]["findings"]}
    assert "launcher_died" in kinds and summary["complete"] is False
    assert summary["timing"]["interrupted"] is True  # the plant stopped on SIGTERM and saved
    assert summary["timing"]["ticks_run"] == n
