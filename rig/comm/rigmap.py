"""Rig definitions: which DBC messages a plant sends and consumes, bound to plant variables.

A rig definition (a "map", TOML, docs/fmu.md) says for one DBC what the built-in code used to
hard-wire (rig/comm/frames.py): the sensor messages the plant sends (each signal bound to a
plant output, with a unit conversion), the actuator messages it consumes (each signal bound to
a plant input, with saturation, hold and fail-safe values), the status messages it sends, the
tick signal and its echo, the handshake and the E2E requirement. The DBC still decides every
layout, scaling and range, and the E2E profile and Data ID (its attributes). ``dbc/canrig.toml``
describes the built-in half-car rig this way.

Every check here runs before a run starts and fails with one line naming the map file, the
message, signal or variable, and what to do (``RigError``, exit code 2).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cantools.database.can import Database, Message

from rig.comm.dbc import load_dbc, message_attribute
from rig.comm.rigmap_model import (
    ActuatorSignal,
    Handshake,
    MessageMap,
    RigMap,
    SensorSignal,
    StatusSignal,
    Tick,
    names_of,
)
from rig.comm.rigmap_schema import (
    HOLDS,
    RIG_SOURCES,
    SCENARIO_SOURCES,
    TABLES,
    Where,
    floats_of,
    keys_of,
    limits_of,
    number,
    string,
    strings_of,
    table,
)
from rig.errors import RigError
from rig.typechecking import StringPathLike

__all__ = [
    "ActuatorSignal", "Handshake", "MessageMap", "RigMap", "SensorSignal", "StatusSignal", "Tick",
    "load_map", "parse_map",
]  # fmt: skip

E2E_SIGNALS = frozenset(("E2E_CRC", "E2E_Counter"))
#: RIG_Status-like state labels a ``rig = "state"`` signal's VAL_ table must name.
STATE_LABELS = ("init", "run", "failsafe", "done")


# ---------------------------------------------------------------------------- loading
def load_map(path: StringPathLike, *, dbc: StringPathLike | None = None) -> RigMap:
    """Read and validate a rig definition against its DBC (``dbc`` overrides the map's)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RigError(f"rig map {p} not found: check the --map path") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RigError(f"rig map {p} could not be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise RigError(f"rig map {p} is not valid TOML: {exc}") from None
    return parse_map(data, p, dbc=dbc)


def parse_map(data: Mapping[str, Any], path: Path, *, dbc: StringPathLike | None = None) -> RigMap:
    """Build a ``RigMap`` from parsed TOML ``data`` of file ``path`` and check it."""
    w = Where(f"rig map {path}")
    keys_of(data, TABLES, w)
    rig = table(data, "rig", w)
    keys_of(rig, ("name", "dbc", "plant_node", "timeout_ticks"), w / "[rig]")
    dbc_file = dbc if dbc is not None else string(rig, "dbc", w / "[rig]", required=True)
    assert dbc_file is not None
    dbc_path = Path(dbc_file)
    if not dbc_path.is_absolute() and dbc is None:
        dbc_path = path.parent / dbc_path  # relative to the map, so a rig folder can move
    db = load_dbc(dbc_path)
    node = string(rig, "plant_node", w / "[rig]")
    timeout = rig.get("timeout_ticks", 5)
    if not isinstance(timeout, int) or isinstance(timeout, bool) or timeout < 1:
        raise RigError(f"{w}: [rig] timeout_ticks must be an integer >= 1, got {timeout!r}")
    checker = _DbcCheck(db, w, node)
    sensors = tuple(
        MessageMap(name, tuple(_sensor(checker, name, sig, spec) for sig, spec in sigs.items()))
        for name, sigs in _messages(data, "sensors", checker, "plant").items()
    )
    actuators = tuple(
        MessageMap(name, tuple(_actuator(checker, name, sig, spec) for sig, spec in sigs.items()))
        for name, sigs in _messages(data, "actuators", checker, "ecu").items()
    )
    status = tuple(
        MessageMap(name, tuple(_status(checker, name, sig, spec) for sig, spec in sigs.items()))
        for name, sigs in _messages(data, "status", checker, "plant").items()
    )
    if not sensors:
        raise RigError(f"{w}: no [sensors.MESSAGE] table; name the frames the plant sends")
    tick = _tick(data, checker, sensors, actuators)
    for m in sensors:  # the codec needs a value for every signal of a frame it sends
        bound = {s.signal for s in m.signals} | (
            {tick.signal} if m.message == tick.message else set()
        )
        checker.all_bound(m.message, bound, "a plant output")
    for sm in status:
        checker.all_bound(sm.message, {s.signal for s in sm.signals}, "a source")
    handshake = _handshake(data, checker, status)
    e2e_required, e2e = _e2e(data, checker, sensors, actuators, status, handshake)
    start = floats_of(data, "start", w)
    limits = limits_of(data, w)
    rec = table(data, "record", w)
    keys_of(rec, ("signals",), w / "[record]")
    record = tuple(strings_of(rec.get("signals", []), w / "[record] signals"))
    ecu = table(data, "ecu", w)
    keys_of(ecu, ("command",), w / "[ecu]")
    command = tuple(strings_of(ecu.get("command", []), w / "[ecu] command"))
    return RigMap(
        path=path,
        name=string(rig, "name", w / "[rig]") or path.stem,
        dbc=dbc_path.resolve(),
        db=db,
        sensors=sensors,
        actuators=actuators,
        status=status,
        tick=tick,
        handshake=handshake,
        e2e_required=e2e_required,
        e2e=e2e,
        timeout_ticks=timeout,
        plant_node=node,
        start=start,
        limits=limits,
        record=record,
        ecu_command=command,
    )


class _DbcCheck:
    """Lookups in the DBC with errors that name the map."""

    def __init__(self, db: Database, where: Where, node: str | None) -> None:
        self.db, self.w, self.node = db, where, node
        if node is not None and db.nodes and node not in {n.name for n in db.nodes}:
            raise RigError(
                f"{where}: [rig] plant_node {node!r} is not a node of the DBC; "
                f"nodes: {names_of([n.name for n in db.nodes])}"
            )

    def message(self, name: str, role: str | None = None) -> Message:
        try:
            msg = self.db.get_message_by_name(name)
        except KeyError:
            raise RigError(
                f"{self.w}: message {name!r} is not in the DBC; messages: "
                f"{names_of([m.name for m in self.db.messages])}"
            ) from None
        if self.node is not None and role is not None and msg.senders:
            plant_sends = self.node in msg.senders
            if plant_sends != (role == "plant"):
                who = "the plant" if role == "plant" else "the ECU"
                raise RigError(
                    f"{self.w}: message {name} is sent by {', '.join(msg.senders)} in the DBC, "
                    f"but the map has {who} ({'' if role == 'plant' else 'not '}{self.node}) "
                    "send it; move it to the other table or fix the DBC's sender"
                )
        return msg

    def signal(self, message: str, name: str) -> None:
        msg = self.message(message)
        names = [s.name for s in msg.signals]
        if name not in names:
            raise RigError(
                f"{self.w}: signal {message}.{name} is not in the DBC; {message} has: "
                f"{names_of([n for n in names if n not in E2E_SIGNALS])}"
            )
        if name in E2E_SIGNALS:
            raise RigError(
                f"{self.w}: {message}.{name} is filled in by the E2E protection; "
                "do not bind it (remove it from the map)"
            )

    def all_bound(self, message: str, bound: set[str], what: str) -> None:
        for s in self.message(message).signals:
            if s.name not in bound and s.name not in E2E_SIGNALS:
                raise RigError(
                    f"{self.w}: {message}.{s.name} is not bound; the plant sends every signal "
                    f"of {message}: bind it to {what} (or to value = 0)"
                )


def _messages(
    data: Mapping[str, Any], key: str, checker: _DbcCheck, role: str
) -> dict[str, dict[str, Any]]:
    out = {}
    for name, sigs in table(data, key, checker.w).items():
        checker.message(name, role)
        if not isinstance(sigs, dict) or not sigs:
            raise RigError(f"{checker.w}: [{key}.{name}] must bind at least one signal")
        for sig in sigs:
            checker.signal(name, sig)
        out[name] = sigs
    return out


def _binding(spec: Any, w: Where, allowed: tuple[str, ...]) -> dict[str, Any]:
    if isinstance(spec, str):
        return {"variable": spec}
    if not isinstance(spec, dict):
        raise RigError(f"{w}: give a variable name or a table {{ variable = ... }}")
    keys_of(spec, allowed, w)
    return spec


def _sensor(c: _DbcCheck, msg: str, sig: str, spec: Any) -> SensorSignal:
    w = c.w / f"{msg}.{sig}"
    b = _binding(spec, w, ("variable", "factor", "offset"))
    factor = number(b, "factor", w, 1.0)
    if factor == 0.0:
        raise RigError(f"{w}: factor 0 sends a constant; use a non-zero factor")
    var = string(b, "variable", w, required=True)
    assert var is not None
    return SensorSignal(sig, var, factor, number(b, "offset", w, 0.0))


def _actuator(c: _DbcCheck, msg: str, sig: str, spec: Any) -> ActuatorSignal:
    w = c.w / f"{msg}.{sig}"
    b = _binding(spec, w, ("variable", "factor", "offset", "min", "max", "hold", "failsafe"))
    factor = number(b, "factor", w, 1.0)
    if factor == 0.0:
        raise RigError(f"{w}: factor 0 ignores the ECU; use a non-zero factor")
    lo, hi = number(b, "min", w, -math.inf), number(b, "max", w, math.inf)
    if not lo < hi:
        raise RigError(f"{w}: min {lo} must be below max {hi}")
    hold = string(b, "hold", w) or "last"
    if hold not in HOLDS:
        raise RigError(f"{w}: hold {hold!r} is not valid; use one of {', '.join(HOLDS)}")
    failsafe = number(b, "failsafe", w, 0.0 if lo <= 0.0 <= hi else lo)
    if not lo <= failsafe <= hi:
        raise RigError(f"{w}: failsafe {failsafe} is outside [min, max] = [{lo}, {hi}]")
    var = string(b, "variable", w, required=True)
    assert var is not None
    return ActuatorSignal(sig, var, factor, number(b, "offset", w, 0.0), lo, hi, hold, failsafe)


def _status(c: _DbcCheck, msg: str, sig: str, spec: Any) -> StatusSignal:
    w = c.w / f"{msg}.{sig}"
    if not isinstance(spec, dict) or len(spec) != 1:
        raise RigError(
            f"{w}: give exactly one source: rig = ..., scenario = ..., variable = ... or value = N"
        )
    ((kind, ref),) = spec.items()
    if kind == "value":
        return StatusSignal(sig, kind, number(spec, "value", w, 0.0))
    if kind not in ("rig", "scenario", "variable") or not isinstance(ref, str):
        raise RigError(f"{w}: source {kind} = {ref!r} is not valid; use rig, scenario, variable "
                       "(names) or value (a number)")  # fmt: skip
    message = c.message(msg)
    if kind == "rig":
        if ref not in RIG_SOURCES:
            raise RigError(f"{w}: rig = {ref!r} is not valid; use one of {', '.join(RIG_SOURCES)}")
        if ref in ("state", "mode"):
            labels = STATE_LABELS if ref == "state" else ("lockstep", "realtime")
            _labels(message, sig, labels, w)
    if kind == "scenario":
        if ref not in SCENARIO_SOURCES:
            raise RigError(
                f"{w}: scenario = {ref!r} is not valid; use one of {', '.join(SCENARIO_SOURCES)}"
            )
        if ref in ("road", "case", "controller"):
            _labels(message, sig, (), w)
    return StatusSignal(sig, kind, ref)


def _labels(message: Message, sig: str, labels: tuple[str, ...], w: Where) -> None:
    table_: Mapping[Any, Any] = message.get_signal_by_name(sig).choices or {}
    have = {str(v) for v in table_.values()}
    missing = [label for label in labels if label not in have]
    if not table_ or missing:
        raise RigError(
            f"{w}: the DBC needs a VAL_ table for {message.name}.{sig}"
            + (f" with {', '.join(missing)}" if missing else "")
            + '; add it (VAL_ <id> <signal> 0 "..." ...;)'
        )


def _tick(
    data: Mapping[str, Any],
    c: _DbcCheck,
    sensors: tuple[MessageMap[SensorSignal], ...],
    actuators: tuple[MessageMap[ActuatorSignal], ...],
) -> Tick:
    w = c.w / "[tick]"
    t = table(data, "tick", c.w)
    if not t:
        raise RigError(f"{c.w}: no [tick] table; name the tick signal and its echo")
    keys = ("message", "signal", "echo_message", "echo_signal")
    keys_of(t, keys, w)
    names = {k: string(t, k, w, required=True) or "" for k in keys}
    if names["message"] not in {m.message for m in sensors}:
        raise RigError(f"{w}: message {names['message']} must be one of the [sensors] frames")
    if names["echo_message"] not in {m.message for m in actuators}:
        raise RigError(
            f"{w}: echo_message {names['echo_message']} must be one of the [actuators] frames"
        )
    c.signal(names["message"], names["signal"])
    c.signal(names["echo_message"], names["echo_signal"])
    msg = c.message(names["message"])
    if not msg.cycle_time:
        raise RigError(
            f"{w}: {msg.name} has no GenMsgCycleTime in the DBC; it sets the plant tick: declare it"
        )
    echo = c.message(names["echo_message"]).get_signal_by_name(names["echo_signal"])
    tick_sig = msg.get_signal_by_name(names["signal"])
    if echo.length > tick_sig.length:
        raise RigError(f"{w}: echo_signal is wider than the tick signal; make it at most as wide")
    for am in actuators:
        if am.message == names["echo_message"] and names["echo_signal"] in {
            s.signal for s in am.signals
        }:
            raise RigError(f"{w}: {names['echo_message']}.{names['echo_signal']} is the tick "
                           "echo; do not also bind it to a plant input")  # fmt: skip
    for sm in sensors:
        if sm.message == names["message"] and names["signal"] in {s.signal for s in sm.signals}:
            raise RigError(f"{w}: {names['message']}.{names['signal']} is the tick; do not also "
                           "bind it to a plant output")  # fmt: skip
    return Tick(
        names["message"], names["signal"], names["echo_message"], names["echo_signal"],
        (1 << echo.length) - 1,
    )  # fmt: skip


def _handshake(
    data: Mapping[str, Any], c: _DbcCheck, status: tuple[MessageMap[StatusSignal], ...]
) -> Handshake | None:
    h = table(data, "handshake", c.w)
    if not h:
        return None
    w = c.w / "[handshake]"
    keys_of(h, ("send", "state_signal", "answer", "answer_state"), w)
    send = string(h, "send", w, required=True) or ""
    state = string(h, "state_signal", w, required=True) or ""
    answer = string(h, "answer", w, required=True) or ""
    sent = {m.message: m for m in status}
    if send not in sent:
        raise RigError(f"{w}: send = {send!r} must be one of the [status] frames")
    if not any(s.signal == state and s.ref == "state" for s in sent[send].signals):
        raise RigError(f'{w}: {send}.{state} must be bound to rig = "state" in [status.{send}]')
    c.message(answer, "ecu")
    answer_state = string(h, "answer_state", w)
    if answer_state is not None:
        c.signal(answer, answer_state)
    return Handshake(send, state, answer, answer_state)


def _e2e(
    data: Mapping[str, Any],
    c: _DbcCheck,
    *groups: Any,
) -> tuple[bool, dict[str, tuple[str, int | None]]]:
    e = table(data, "e2e", c.w)
    keys_of(e, ("required",), c.w / "[e2e]")
    required = e.get("required", False)
    if not isinstance(required, bool):
        raise RigError(f"{c.w}: [e2e] required must be true or false")
    names: list[str] = []
    for g in groups[:3]:
        names += [m.message for m in g]
    hs = groups[3]
    if hs is not None:
        names += [hs.send, hs.answer]
    out: dict[str, tuple[str, int | None]] = {}
    for name in dict.fromkeys(names):
        msg = c.message(name)
        profile = str(message_attribute(c.db, msg, "E2E_Profile") or "")
        raw = msg.dbc.attributes.get("E2E_DataID") if msg.dbc else None
        if required and not profile:
            raise RigError(
                f"{c.w}: [e2e] required = true, but {name} has no E2E_Profile in the DBC; "
                f'add BA_ "E2E_Profile" BO_ {msg.frame_id} "P11-CRC8-SAEJ1850"; or set required'
                " = false"
            )
        if profile:
            out[name] = (profile, int(raw.value) if raw is not None else None)
    return required, out
