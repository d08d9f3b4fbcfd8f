"""The built-in half-car rig's frame and signal names, read from its rig map once at setup.

The built-in plant (rig.run.loop.PlantLoop), its checks (rig.comm.roles) and the ECU under
test (ecu/) name no frame or signal in code: they take them from a ``RigNames``, resolved
here from a rig map (``dbc/canrig.toml`` + ``dbc/canrig.dbc`` by default; any copy with
renamed messages and signals works the same way, docs/fmu.md). What stays in code is the
half-car plant's own vocabulary: its variables x1..x8 of eq 5 and its inputs uf, ur
(docs/model.md), and the run's status sources. Names are resolved once; the tick loops use
the resolved strings and codec frames, never the map.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from rig.comm.codec import Codec
from rig.comm.dbc import packaged_dbc
from rig.comm.rigmap import RigMap, load_map
from rig.errors import RigError
from rig.typechecking import StringPathLike

#: The half-car's measured state x1..x8 of eq 5 (docs/model.md), as the plant names it:
#: m, m/s, rad, rad/s, m, m/s, m, m/s.
HALF_CAR_STATES: tuple[str, ...] = (
    "zc", "zc_dot", "phi", "phi_dot", "zuf", "zuf_dot", "zur", "zur_dot",
)  # fmt: skip
#: The half-car's inputs: front and rear actuator force (N).
HALF_CAR_INPUTS: tuple[str, str] = ("uf", "ur")
#: What the built-in plant's status frame carries: source -> (kind, name in the map).
STATUS_SOURCES: Mapping[str, str] = {
    "road": "scenario", "case": "scenario", "mode": "rig", "state": "rig", "time": "rig",
    "failsafe_events": "rig", "late_ticks": "rig", "stale_ticks": "rig",
    "actuator_errors": "rig",
}  # fmt: skip
#: The ECU status signal the plant reads when the map does not name it ([handshake]).
DEFAULT_ANSWER_STATE = "State"


@dataclass(frozen=True)
class RigNames:
    """Which message and signal carries what in the built-in rig (one rig map's choice)."""

    sensors: str  # plant -> ECU every tick: x1..x8 and the tick
    tick: str
    states: tuple[str, ...]  # the signals of x1..x8, in that order
    actuator: str  # ECU -> plant every tick: the forces and the tick echo
    echo: str
    echo_mask: int  # the echo carries the tick's low bits (its width)
    forces: tuple[str, str]  # the signals of uf, ur
    rig_status: str  # plant -> ECU: run state and counters
    status: Mapping[str, str]  # STATUS_SOURCES key -> signal
    ecu_status: str  # ECU -> plant: the handshake answer; its state says when it refused
    ecu_state: str
    timeout_ticks: int
    e2e_required: bool
    source: str = "(built in)"  # the map file, for error messages
    dbc: str | None = None  # the map's DBC (a run's --dbc may override it)


def default_map_path() -> Path:
    """The built-in rig's map: ``canrig.toml``, package data beside the packaged DBC."""
    return packaged_dbc("canrig.toml")


def halfcar_names(rigmap: RigMap) -> RigNames:
    """The built-in rig's names from ``rigmap``; one-line RigError naming the map and what to
    bind when it does not describe the half-car's frames (checked before any run starts)."""
    where = f"rig map {rigmap.path}"
    tick = rigmap.tick
    sensors = [m for m in rigmap.sensors if m.message == tick.message]
    if len(rigmap.sensors) != 1 or not sensors:
        raise RigError(
            f"{where}: the built-in plant sends one sensor frame, the [tick] message; "
            f"map x1..x8 ({', '.join(HALF_CAR_STATES)}) in [sensors.{tick.message}]"
        )
    by_var = {s.variable: s for s in sensors[0].signals}
    states = []
    for v in HALF_CAR_STATES:
        s = by_var.get(v)
        if s is None or (s.factor, s.offset) != (1.0, 0.0):
            raise RigError(f"{where}: [sensors.{tick.message}] must bind {v!r} with factor 1, "
                           "offset 0 (the built-in plant sends SI units)")  # fmt: skip
        states.append(s.signal)
    if len(rigmap.actuators) != 1 or rigmap.actuators[0].message != tick.echo_message:
        raise RigError(f"{where}: the built-in plant consumes one actuator frame, the [tick] "
                       f"echo_message; bind {', '.join(HALF_CAR_INPUTS)} in "
                       f"[actuators.{tick.echo_message}]")  # fmt: skip
    by_input = {a.variable: a for a in rigmap.actuators[0].signals}
    forces = []
    for v in HALF_CAR_INPUTS:
        a = by_input.get(v)
        if a is None or (a.factor, a.offset, a.hold, a.failsafe) != (1.0, 0.0, "last", 0.0):
            raise RigError(
                f"{where}: [actuators.{tick.echo_message}] must bind {v!r} with factor 1, "
                'offset 0, hold = "last", failsafe = 0 (the built-in actuator model)'
            )
        forces.append(a.signal)
    hs = rigmap.handshake
    if hs is None:
        raise RigError(f"{where}: the built-in plant needs a [handshake] (send, state_signal, "
                       "answer)")  # fmt: skip
    status_maps = [m for m in rigmap.status if m.message == hs.send]
    refs = {str(s.ref): s.signal for m in status_maps for s in m.signals if s.kind != "value"}
    kinds = {str(s.ref): s.kind for m in status_maps for s in m.signals}
    for ref, kind in STATUS_SOURCES.items():
        if kinds.get(ref) != kind:
            raise RigError(f'{where}: [status.{hs.send}] must bind a signal to {kind} = "{ref}" '
                           "(the built-in plant's status frame)")  # fmt: skip
    return RigNames(
        sensors=tick.message, tick=tick.signal, states=tuple(states),
        actuator=tick.echo_message, echo=tick.echo_signal, echo_mask=tick.echo_mask,
        forces=(forces[0], forces[1]), rig_status=hs.send,
        status={ref: refs[ref] for ref in STATUS_SOURCES}, ecu_status=hs.answer,
        ecu_state=hs.answer_state or DEFAULT_ANSWER_STATE, timeout_ticks=rigmap.timeout_ticks,
        e2e_required=rigmap.e2e_required, source=str(rigmap.path), dbc=str(rigmap.dbc),
    )  # fmt: skip


@lru_cache(maxsize=8)
def _names(path: Path, dbc: Path | None) -> RigNames:
    return halfcar_names(load_map(path, dbc=dbc))


def rig_names(map_path: StringPathLike | None = None) -> RigNames:
    """The names of the rig map at ``map_path`` (default: the built-in ``canrig.toml``, read
    against the packaged DBC wherever the map was installed), loaded and checked once per
    process and file."""
    if map_path is None:
        return _names(default_map_path().resolve(), packaged_dbc().resolve())
    return _names(Path(map_path).resolve(), None)


def run_dbc(map_path: StringPathLike | None, dbc: StringPathLike | None) -> str | None:
    """The DBC of a built-in run: ``--dbc``, else the ``--map``'s own, else None (the default
    rules of rig.comm.dbc.dbc_path)."""
    if dbc is not None or map_path is None:
        return None if dbc is None else str(dbc)
    return rig_names(map_path).dbc


def check_names(names: RigNames, codec: Codec) -> None:
    """RigError when a frame the map names is not in ``codec``'s DBC (a --dbc that does not
    fit the map) or lacks the E2E protection the map requires; rig.comm.roles checks the
    signals."""
    for frame in (names.sensors, names.actuator, names.rig_status, names.ecu_status):
        if frame not in codec.frames:
            raise RigError(f"the run's DBC has no frame {frame} (rig map {names.source} names "
                           "it); add it, or pass the map that fits this DBC (--map)")  # fmt: skip
        if names.e2e_required and not codec[frame].e2e:
            raise RigError(f"rig map {names.source}: [e2e] required = true, but {frame} has no "
                           "E2E_Profile in the run's DBC; add it (docs/dbc.md)")  # fmt: skip
