"""``--pin auto``: the least busy CPUs from /proc/stat deltas, never ones another live rig holds;
lockstep puts the plant apart from the ECU and the bus server, real time keeps them together."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from rig.errors import RigError
from rig.run import pinning
from rig.run.pinning import (
    AUTO_CPU,
    PEER_MAX_BUSY,
    CpuPlan,
    PinRegistry,
    busy_fractions,
    choose_cpu,
    choose_peer,
    parse_proc_stat,
    pin_cpu,
    pin_cpus,
    release_cpu,
)
from rig.run.sched import BUSY_POLL_US

#: Two /proc/stat samples (proc(5) columns: user nice system idle iowait irq softirq steal ...).
STAT_1 = """cpu  400 0 200 4000 0 0 0 0 0 0
cpu0 100 0 50 1000 0 0 0 0 0 0
cpu1 100 0 50 1000 0 0 0 0 0 0
cpu2 100 0 50 1000 0 0 0 0 0 0
cpu3 100 0 50 1000 0 0 0 0 0 0
intr 12345
ctxt 999
"""
#: 100 jiffies later: cpu0 80 % busy, cpu1 10 %, cpu2 25 % (its iowait counts as idle), cpu3 30 %.
STAT_2 = """cpu  0 0 0 0 0 0 0 0 0 0
cpu0 160 0 70 1020 0 0 0 0 0 0
cpu1 105 0 55 1090 0 0 0 0 0 0
cpu2 125 0 50 1050 25 0 0 0 0 0
cpu3 120 0 50 1070 0 0 0 10 0 0
"""


def test_proc_stat_deltas_give_each_cpus_busy_fraction() -> None:
    a, b = parse_proc_stat(STAT_1), parse_proc_stat(STAT_2)
    assert sorted(a) == [0, 1, 2, 3]  # the aggregate "cpu" line and the rest are skipped
    busy = busy_fractions(a, b)
    assert busy == pytest.approx({0: 0.8, 1: 0.1, 2: 0.25, 3: 0.3})  # steal counts as busy
    assert busy_fractions(a, a) == {0: 0.0, 1: 0.0, 2: 0.0, 3: 0.0}


def test_choice_is_the_least_busy_unclaimed_cpu() -> None:
    busy = {0: 0.8, 1: 0.1, 2: 0.25, 3: 0.3}
    assert choose_cpu([0, 1, 2, 3], busy, claimed=()) == 1
    assert choose_cpu([0, 1, 2, 3], busy, claimed={1}) == 2
    assert choose_cpu([0, 2, 3], busy, claimed=()) == 2  # only allowed CPUs
    assert choose_cpu([0, 1], busy, claimed={0, 1}) == 1  # all claimed: share the least busy
    assert choose_cpu([0, 1], {0: 0.2, 1: 0.2}, claimed=()) == 1  # a tie: not CPU 0
    assert choose_cpu([5], busy, claimed=()) is None  # one CPU: nothing to choose


@pytest.fixture
def other_rig() -> Iterator[int]:
    """A live process standing for another rig (it waits on its stdin until closed)."""
    child = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"],
                             stdin=subprocess.PIPE)  # fmt: skip
    yield child.pid
    assert child.stdin is not None
    child.stdin.close()
    child.wait(timeout=30)


def dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait(timeout=30)
    return child.pid


def test_registry_ignores_and_removes_stale_claims(tmp_path: Path, other_rig: int) -> None:
    reg = PinRegistry(tmp_path / "pins")
    gone = dead_pid()
    reg.claim(3, other_rig)
    reg.claim(2, gone)
    reg.claim(1, os.getpid())
    assert reg.claims() == {other_rig: (3,), os.getpid(): (1,)}
    assert not (tmp_path / "pins" / str(gone)).exists()
    assert reg.claims(exclude_pid=os.getpid()) == {other_rig: (3,)}
    reg.claim((1, 0), os.getpid())  # a lockstep rig holds two
    assert reg.claimed(exclude_pid=other_rig) == {0, 1}
    reg.release(os.getpid())
    assert reg.claims() == {other_rig: (3,)}


@pytest.fixture
def four_cpus(monkeypatch: pytest.MonkeyPatch) -> None:
    """The machine of STAT_1 and STAT_2: CPUs 0-3, each auto choice sampling those two."""
    samples = iter([parse_proc_stat(STAT_1), parse_proc_stat(STAT_2)] * 3)
    monkeypatch.setattr(pinning, "read_sample", lambda path="/proc/stat": next(samples))
    monkeypatch.setattr(pinning, "allowed_cpus", lambda: [0, 1, 2, 3])


@pytest.mark.usefixtures("four_cpus")
def test_auto_pin_looks_at_the_machine_and_avoids_other_rigs(
    tmp_path: Path, other_rig: int
) -> None:
    reg = PinRegistry(tmp_path / "pins")
    assert pin_cpu(AUTO_CPU, registry=reg, sample_s=0.0) == 1  # least busy
    assert reg.claims() == {os.getpid(): (1,)}
    reg.claim(1, other_rig)  # another rig took CPU 1 meanwhile
    assert pin_cpu(AUTO_CPU, registry=reg, sample_s=0.0) == 2  # our own old claim is replaced
    assert reg.claims() == {other_rig: (1,), os.getpid(): (2,)}
    release_cpu(reg)
    assert reg.claims() == {other_rig: (1,)}
    assert pin_cpu(3, registry=reg) == 3  # explicit: claimed too, so auto rigs avoid it
    assert reg.claims()[os.getpid()] == (3,)
    with pytest.raises(RigError, match="--pin 7"):
        pin_cpu(7, registry=reg)
    assert pin_cpu(None, registry=reg) is None


def test_default_registry_lives_in_the_runtime_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    assert PinRegistry().folder == tmp_path / "canrig" / "pins"


def test_lockstep_peer_is_the_next_least_busy_unclaimed_cpu_if_it_is_free_enough() -> None:
    busy = {0: 0.8, 1: 0.1, 2: 0.25, 3: 0.3}
    assert choose_peer([0, 1, 2, 3], busy, claimed=(), plant=1) == 2
    assert choose_peer([0, 1, 2, 3], busy, claimed={2}, plant=1) == 3
    assert choose_peer([0, 1], busy, claimed=(), plant=1) == 1  # CPU 0 is too busy to help
    assert busy[0] > PEER_MAX_BUSY >= busy[3]
    assert choose_peer([0, 1], {0: 0.1, 1: 0.1}, claimed={0}, plant=1) == 1  # held: share


@pytest.mark.usefixtures("four_cpus")
def test_auto_pin_spreads_a_lockstep_rig_and_claims_both_cpus(
    tmp_path: Path, other_rig: int
) -> None:
    reg = PinRegistry(tmp_path / "pins")
    assert pin_cpus(AUTO_CPU, spread=True, registry=reg, sample_s=0.0) == CpuPlan(1, 2)
    assert reg.claims() == {os.getpid(): (1, 2)}
    reg.claim((1, 2), other_rig)  # a second lockstep rig finds 1 and 2 held
    assert pin_cpus(AUTO_CPU, spread=True, registry=reg, sample_s=0.0) == CpuPlan(3, 3)
    assert pin_cpus(AUTO_CPU, registry=reg, sample_s=0.0) == CpuPlan(3, 3)  # real time
    assert pin_cpus(0, spread=True, registry=reg) == CpuPlan(0, 0)  # --pin N: all on N
    assert pin_cpus(None, spread=True, registry=reg) == CpuPlan()


#: /proc/stat of a two-CPU machine 100 jiffies apart: cpu0 10 % busy, cpu1 5 %.
STAT_TWO = (
    "cpu0 100 0 50 1000 0 0 0 0 0 0\ncpu1 100 0 50 1000 0 0 0 0 0 0\n",
    "cpu0 110 0 50 1090 0 0 0 0 0 0\ncpu1 105 0 50 1095 0 0 0 0 0 0\n",
)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_launch_pins_its_processes_as_planned_and_says_so_in_the_summary(
    canrig_workdir: Path, monkeypatch: pytest.MonkeyPatch, mode: str
) -> None:
    """The plan reaches the processes (their affinity while they run) and the summary."""
    from rig.model.scenario import Scenario
    from rig.run.launcher import LaunchOptions, launch

    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("spreading needs two CPUs this process may use")
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(canrig_workdir))
    samples = iter([parse_proc_stat(STAT_TWO[0]), parse_proc_stat(STAT_TWO[1])])
    monkeypatch.setattr(pinning, "read_sample", lambda path="/proc/stat": next(samples))
    monkeypatch.setattr(pinning, "allowed_cpus", lambda: [0, 1])
    seen: dict[str, set[int]] = {}
    launcher_cpus = os.sched_getaffinity(0)

    def look(procs: dict[str, subprocess.Popen[bytes]]) -> None:
        seen.update({name: os.sched_getaffinity(p.pid) for name, p in procs.items()})
        seen["launcher"] = os.sched_getaffinity(0)  # off the plant's CPU while the rig runs

    sc = Scenario().replace(road="bump", case="II", controller="qlf", duration=0.2)
    opts = LaunchOptions(
        bus=f"rigbus:{canrig_workdir / 'pin.sock'}", mode=mode, capture=False, rerun=False,
        progress=False,
    )  # fmt: skip
    run = launch(sc, canrig_workdir / "run", opts, on_started=look)
    assert run.summary["complete"], run.problems
    want = (
        {"plant": 1, "ecu": 0, "bus": 0}
        if mode == "lockstep"
        else dict.fromkeys(("plant", "ecu", "bus"), 1)
    )
    assert run.summary["run"]["scheduling"]["cpus"] == want
    assert seen == {
        "plant": {want["plant"]},
        "ecu": {want["ecu"]},
        "launcher": launcher_cpus - {want["plant"]},
    }
    assert os.sched_getaffinity(0) == launcher_cpus  # given back after the run
    # the lockstep plant alone on its CPU spins for its answers, and the server this launch
    # started for the next frame; the plant says so (rig.bus.busypoll)
    spin = BUSY_POLL_US if mode == "lockstep" else 0
    assert run.summary["run"]["scheduling"]["busy_poll_us"] == {"plant": spin, "bus": spin}
    said = (run.folder / "plant.log").read_text()
    assert (f"busy poll {spin} µs" in said) is (spin > 0)


def test_a_pin_the_kernel_refuses_is_said_and_the_summary_says_unpinned(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The summary's CPUs are read back from the kernel: a CPU this machine does not have is
    refused (EINVAL), so the process runs unpinned, and the launch says so once."""
    import sys

    from rig.bus.spec import parse_spec
    from rig.comm.dbc import DEFAULT_DBC
    from rig.run.pinning import CpuPlan
    from rig.run.processes import LaunchSequence
    from rig.run.progress import Progress

    missing = max(os.sched_getaffinity(0)) + 64
    seq = LaunchSequence(
        starts=[("plant", [sys.executable, "-c", "pass"])], log=lambda name: tmp_path / name,
        env=dict(os.environ), spec=parse_spec(f"virtual:pin-{os.getpid()}"), db=DEFAULT_DBC,
        sensors="RIG_Sensors", progress=Progress(0.0, enabled=False), label="pin",
        cpus=CpuPlan(plant=missing, peer=missing),
    )  # fmt: skip
    before = os.sched_getaffinity(0)
    seq.run()
    # as the kernel has it: several CPUs (None), or the only one this machine lets it use
    assert seq.sched.cpus == {"plant": next(iter(before)) if len(before) == 1 else None}
    assert seq.sched.unpinned == {"plant": missing}
    assert f"could not be pinned to CPU {missing}" in capsys.readouterr().err
    assert os.sched_getaffinity(0) == before


def test_the_launcher_leaves_the_plants_cpu_while_the_rig_runs_and_comes_back() -> None:
    import threading

    from rig.run.pinning import keep_off, set_threads

    before = os.sched_getaffinity(0)
    plant = min(before)
    look, seen = threading.Event(), threading.Event()
    reader: dict[str, set[int]] = {}

    def capture_reader() -> None:  # a thread started before, as the vcan capture's is
        look.wait(10)
        reader["cpus"] = os.sched_getaffinity(0)
        seen.set()

    thread = threading.Thread(target=capture_reader, daemon=True)
    thread.start()
    restore = keep_off(plant)
    try:
        look.set()
        assert seen.wait(10)
        if len(before) == 1:  # nowhere else to go: it stays, and says there is nothing to undo
            assert restore is None and os.sched_getaffinity(0) == before
            assert reader["cpus"] == before
        else:
            assert restore == before
            assert os.sched_getaffinity(0) == reader["cpus"] == before - {plant}
        assert keep_off(max(before) + 64) is None  # not one of ours: nothing to leave
    finally:
        if restore is not None:
            set_threads(restore)
        thread.join(10)
    assert os.sched_getaffinity(0) == before
