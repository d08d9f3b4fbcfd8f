"""A run checked as a whole before any process or folder exists (docs/validation.md).

``rig.model.validate`` checks the scenario alone, ``rig.comm.roles`` the DBC alone; here they
meet: the DBC's RIG_Sensors.Tick must count every tick of the duration, its cycle time must be
the scenario's dt, its sensor ranges must hold the travel limits, the road and the initial
state, its force ranges ±u_max. Also the run folder: ``--out`` must be a directory that can be
created, found out before anything is written.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from rig.comm.codec import Codec
from rig.comm.rignames import HALF_CAR_STATES, RigNames, rig_names
from rig.comm.roles import check_force_range, check_range, signal_range, tick_capacity
from rig.errors import RigError
from rig.model.scenario import Scenario

#: Sensor signals that are displacements in m (x1, x5, x7 of eq 5) and the pitch in rad.
DISPLACEMENTS = ("zc", "zuf", "zur")


def _road_peak(s: Scenario) -> float:
    """The largest |zr| of the scenario's road in m (eqs 60, 62); 0 for a road without a
    closed-form bound (random: its level follows ISO 8608 class, centimetres for class B)."""
    r = s.road_params
    if s.road == "bump":
        return abs(r.bump_height)
    if s.road == "periodic":
        return sum(abs(a) for a in r.periodic_amplitudes)
    return 0.0


def check_run(
    s: Scenario,
    codec: Codec,
    path: object,
    *,
    duration_option: str = "duration",
    names: RigNames | None = None,
) -> None:
    """RigError (one line) when the DBC at ``path`` cannot carry the scenario ``s`` (its
    frames and signals named by ``names``, default the built-in rig map's)."""
    n = names if names is not None else rig_names()
    sensors, state_signal = n.sensors, dict(zip(HALF_CAR_STATES, n.states, strict=True))
    dbc_dt = codec.cycle_time_s(sensors)
    if abs(dbc_dt - s.dt) > 1e-12:
        raise RigError(
            f"DBC file {path}: {sensors} has GenMsgCycleTime {dbc_dt * 1e3:g} ms but the "
            f"scenario's dt is {s.dt * 1e3:g} ms: the plant tick is the sensor frame period; "
            "make them equal"
        )
    last = tick_capacity(codec, n)
    if s.n_ticks - 1 > last:
        raise RigError(
            f"{duration_option} {s.duration:g} s is {s.duration / s.dt:.6g} ticks of {s.dt:g} s, "
            f"but {sensors}.{n.tick} in DBC file {path} counts ticks 0..{last} only "
            f"({(last + 1) * s.dt:.10g} s); give a duration of at most {(last + 1) * s.dt:.10g} s"
        )
    status, sim_time = n.rig_status, n.status["time"]
    _, sim_hi = signal_range(codec[status].message.get_signal_by_name(sim_time))
    if s.n_ticks * s.dt > sim_hi:
        raise RigError(
            f"{duration_option} {s.duration:g} s is beyond {status}.{sim_time} in DBC file "
            f"{path} (at most {sim_hi:g} s); shorten the run or widen {sim_time}"
        )
    travel = s.limits.travel
    check_range(codec, sensors, tuple(state_signal[v] for v in DISPLACEMENTS), -travel, travel,
                f"limits.travel = {travel:g} m", path)  # fmt: skip
    peak = _road_peak(s)
    check_range(codec, sensors, (state_signal["zuf"], state_signal["zur"]), -peak, peak,
                f"the {s.road} road (peak {peak:g} m, the wheels follow it)", path)  # fmt: skip
    for name, value in zip(n.states, s.initial_state(), strict=True):
        check_range(codec, sensors, (name,), value, value,
                    f"the initial state of case {s.case} ({name} = {value:g})", path)  # fmt: skip
    check_force_range(codec, s.actuator.u_max, path, "actuator.u_max", n)


def check_output_dir(path: Path, option: str = "--out") -> None:
    """``path`` can be a run folder: a directory, or creatable (nothing is left behind)."""
    _check_output(path, option, want_dir=True)


def check_output_file(path: Path, option: str = "--out") -> None:
    """``path`` can be written as a file: not a directory, its folder creatable."""
    _check_output(path, option, want_dir=False)


def _check_output(path: Path, option: str, *, want_dir: bool) -> None:
    p = Path(path)
    if str(p) == "":
        raise RigError(f"{option}: give a path")
    for part in p.parts:
        if len(os.fsencode(part)) > 255:  # NAME_MAX of Linux file systems
            raise RigError(f"{option} {p}: the name {part[:20]}... is longer than 255 bytes")
    if p.exists() or p.is_symlink():
        if want_dir and not p.is_dir():
            raise RigError(f"{option} {p} exists and is not a directory; pick another path")
        if not want_dir and p.is_dir():
            raise RigError(f"{option} {p} is a directory; give a file name")
        if want_dir:
            _probe(p, option, p)
            return
    ancestor = p.parent if not p.exists() else p
    while not ancestor.exists():
        if ancestor.is_symlink():
            raise RigError(f"{option} {p}: {ancestor} is a dangling symlink; remove it")
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise RigError(f"{option} {p}: {ancestor} is a file, not a directory; pick another path")
    _probe(ancestor, option, p)


def _probe(directory: Path, option: str, target: Path) -> None:
    """Create and remove a folder in ``directory``: the one honest test of "can write here"
    (permission bits say yes to root on /sys, /proc and read-only mounts)."""
    try:
        probe = tempfile.mkdtemp(prefix=".canrig-probe-", dir=directory)
    except OSError as exc:
        raise RigError(
            f"{option} {target}: cannot create anything in {directory} "
            f"({exc.strerror or exc}); pick a writable place"
        ) from None
    os.rmdir(probe)
