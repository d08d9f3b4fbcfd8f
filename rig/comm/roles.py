"""The DBC against the rig's roles: what the plant and the ECU write and read must be there.

A DBC without a message, a signal or a VAL_ table the rig uses used to start a run that ended
in "the plant recorded no tick" or a ``KeyError`` in the ECU. ``check_dbc`` says what is missing
before any process starts, in one line naming the DBC file, the frame and the signal. Both
sides (the ``rig`` CLIs and the ECU) run it, so it lives in the shared communication layer
(docs/validation.md). ``ROLES`` lists, per frame, exactly the signals its sender fills in
(``ecu/core.py``, ``rig/run/loop.py``; ``tests/test_validate.py`` checks the two agree).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from cantools.database.can import Message, Signal

from rig.choices import CASES, CONTROLLERS, MODES, ROADS
from rig.comm.codec import E2E_SIGNALS, Codec
from rig.comm.rignames import RigNames, rig_names
from rig.errors import RigError

#: The plant compares TickEcho with the low 16 bits of its tick (rig/run/loop.py).
TICK_ECHO_MAX = 0xFFFF


@dataclass(frozen=True)
class FrameRole:
    """One frame of the rig: its sender node, every signal it carries, the VAL_ labels used."""

    name: str
    sender: str  # DBC node (BU_) that sends it
    what: str
    signals: tuple[str, ...]  # exactly what the sender fills in (E2E signals aside)
    tables: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    every_tick: bool = False  # sent once per plant tick (cycle = dt), else every n ticks


#: The ECU's own diagnostics in its status frame (the device under test's knowledge).
ECU_DIAGNOSTICS = ("Controller", "SensorErrors", "Theta1Hat", "Theta2Hat", "e1", "e2", "e3", "e4")


def roles(n: RigNames) -> tuple[FrameRole, ...]:
    """The four frames of the built-in rig under the names of one rig map (``n``)."""
    st = n.status
    return (
        FrameRole(n.sensors, "RIG", "the plant's measured state, every tick", (*n.states, n.tick),
                  every_tick=True),
        FrameRole(n.actuator, "ECU", "the ECU's force commands, one per sensor frame",
                  (n.echo, *n.forces), every_tick=True),
        FrameRole(n.ecu_status, "ECU", "the ECU's state and estimates",
                  (ECU_DIAGNOSTICS[0], n.ecu_state, *ECU_DIAGNOSTICS[1:]),
                  {"Controller": CONTROLLERS,
                   n.ecu_state: ("init", "run", "failsafe_stale", "failsafe_e2e", "failsafe_law")}),
        FrameRole(n.rig_status, "RIG", "the plant's run state",
                  tuple(st[k] for k in ("road", "case", "mode", "state", "time", "failsafe_events",
                                        "late_ticks", "stale_ticks", "actuator_errors")),
                  {st["road"]: ROADS, st["case"]: CASES, st["mode"]: MODES,
                   st["state"]: ("init", "run", "failsafe", "done")}),
    )  # fmt: skip


#: The built-in rig's roles under the names of dbc/canrig.toml.
ROLES: tuple[FrameRole, ...] = roles(rig_names())
BY_NAME: dict[str, FrameRole] = {r.name: r for r in ROLES}


def signal_range(sig: Signal) -> tuple[float, float]:
    """The physical [lo, hi] a signal carries: its DBC [min|max] within what its bits hold
    (the codec saturates to this range, rig/comm/codec.py)."""
    bits = sig.length
    lo_raw, hi_raw = (
        (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if sig.is_signed else (0, (1 << bits) - 1)
    )
    a, b = lo_raw * sig.scale + sig.offset, hi_raw * sig.scale + sig.offset
    lo, hi = min(a, b), max(a, b)
    if sig.minimum is not None:
        lo = max(lo, float(sig.minimum))
    if sig.maximum is not None:
        hi = min(hi, float(sig.maximum))
    return lo, hi


def _is_counter(sig: Signal) -> bool:
    return not sig.is_signed and not sig.is_float and sig.scale == 1 and sig.offset == 0


def _frame_problems(
    codec: Codec, role: FrameRole, msg: Message, ticks: tuple[str, str]
) -> list[str]:
    out: list[str] = []
    where = f"frame {role.name} ({role.what})"
    if msg.is_extended_frame:
        out.append(f"{where} has an extended ID; the rig uses 11-bit IDs: give it one <= 0x7FF")
    if role.sender not in (msg.senders or []):
        out.append(f"{where} is sent by {', '.join(msg.senders or []) or 'no node'}; "
                   f"declare {role.sender} as its sender (BO_ ... {role.sender})")  # fmt: skip
    fc = codec[role.name]
    if msg.length > 8 and not fc.is_fd:
        out.append(f"{where} has {msg.length} bytes: a CAN FD frame; set its VFrameFormat to "
                   "StandardCAN_FD")  # fmt: skip
    if not fc.e2e:
        out.append(f'{where} has no E2E protection; add BA_ "E2E_Profile" BO_ {msg.frame_id} '
                   f'"P11-CRC8-SAEJ1850"; and an E2E_DataID, like dbc/canrig.dbc')  # fmt: skip
    have = {s.name for s in msg.signals} - E2E_SIGNALS
    missing = [s for s in role.signals if s not in have]
    extra = sorted(have - set(role.signals))
    if missing:
        out.append(f"{where} has no signal {', '.join(missing)}; "
                   f"the {role.sender} side writes it: add it (see docs/dbc.md)")  # fmt: skip
    if extra:
        out.append(f"{where} has signal {', '.join(extra)} that the {role.sender} side does not"
                   " write (it cannot fill it in); remove it")  # fmt: skip
    for name, labels in role.tables.items():
        if name not in have:
            continue
        sig = msg.get_signal_by_name(name)
        table = {str(v): int(k) for k, v in (sig.choices or {}).items()}
        if not table:
            out.append(f"{where}: signal {name} has no VAL_ table; declare VAL_ {msg.frame_id} "
                       f"{name} with {', '.join(labels)}")  # fmt: skip
            continue
        absent = [label for label in labels if label not in table]
        if absent:
            out.append(f"{where}: the VAL_ table of {name} has no {', '.join(absent)}; add them")
        lo, hi = signal_range(sig)
        outside = [lab for lab in labels if lab in table and not lo <= table[lab] <= hi]
        if outside or not _is_counter(sig):
            out.append(
                f"{where}: signal {name} must carry its VAL_ values unscaled (factor 1, "
                f"offset 0) within its [min|max]; fix {', '.join(outside) or 'its scaling'}"
            )
    for name, need in ((ticks[0], 1), (ticks[1], TICK_ECHO_MAX)):
        if name in have and msg.get_signal_by_name(name) is not None:
            sig = msg.get_signal_by_name(name)
            lo, hi = signal_range(sig)
            if not _is_counter(sig) or lo > 0 or hi < need:
                out.append(f"{where}: signal {name} counts ticks: make it unsigned, factor 1, "
                           f"offset 0, range [0|{need}] at least")  # fmt: skip
    return out


def _cycle_problems(codec: Codec, rs: tuple[FrameRole, ...]) -> list[str]:
    sensors = rs[0].name
    tick_ms = codec[sensors].message.cycle_time
    if not tick_ms:
        return [f"frame {sensors} has no GenMsgCycleTime: declare the plant tick in ms "
                f'(BA_ "GenMsgCycleTime" BO_ {codec[sensors].frame_id} 1;)']  # fmt: skip
    out = []
    for role in rs[1:]:
        fc = codec[role.name]
        cycle = fc.message.cycle_time
        if role.every_tick:
            if cycle and cycle != tick_ms:
                out.append(f"frame {role.name} answers every {sensors} frame ({tick_ms} ms) but "
                           f"declares GenMsgCycleTime {cycle} ms; make it {tick_ms}")  # fmt: skip
            continue
        ratio = (cycle or 0) / tick_ms
        if not cycle or ratio < 1 or not math.isclose(ratio, round(ratio)):
            has = f"GenMsgCycleTime {cycle} ms" if cycle else "no GenMsgCycleTime"
            out.append(
                f"frame {role.name} has {has}; it is sent "
                f"every n plant ticks: give it a whole multiple of {tick_ms} ms"
            )
    return out


def dbc_problems(codec: Codec, names: RigNames | None = None) -> list[str]:
    """Everything the rig's roles (under ``names``, default the built-in map's) need that
    ``codec``'s DBC lacks (empty when it is fine)."""
    n = names if names is not None else rig_names()
    rs = roles(n)
    out: list[str] = []
    for role in rs:
        if role.name not in codec.frames:
            out.append(f"no frame {role.name} ({role.what}, sent by {role.sender}); add it "
                       "(dbc/canrig.dbc has the rig's layout)")  # fmt: skip
    if out:
        return out
    ids = [codec[r.name].frame_id for r in rs]
    if len(set(ids)) != len(ids):
        out.append("the rig's frames " + ", ".join(r.name for r in rs) + " need distinct IDs")
    for role in rs:
        out += _frame_problems(codec, role, codec[role.name].message, (n.tick, n.echo))
    out += _cycle_problems(codec, rs)
    return out


def _raise(path: object, problems: list[str]) -> None:
    if problems:
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        raise RigError(f"DBC file {path}: " + "; ".join(problems[:3]) + more)


def load_checked(path: Path | str | None = None, names: RigNames | None = None) -> Codec:
    """The codec of the DBC at ``path`` (``rig.comm.dbc.dbc_path`` rules), checked against
    the rig's roles (``names``: a rig map's, default the built-in one): RigError naming the
    file and what to fix when anything is missing."""
    from rig.comm.dbc import dbc_path, load_dbc

    p = dbc_path(path)
    db = load_dbc(p)
    try:
        codec = Codec(db)
    except RigError as exc:
        raise RigError(f"DBC file {p}: {exc}") from None
    check_dbc(codec, p, names)
    return codec


def check_dbc(codec: Codec, path: object = "(in memory)", names: RigNames | None = None) -> None:
    """RigError naming ``path`` when ``codec``'s DBC does not fit the rig's roles."""
    _raise(path, dbc_problems(codec, names))


def check_range(codec: Codec, frame: str, signals: tuple[str, ...], lo: float, hi: float,
                what: str, path: object) -> None:  # fmt: skip
    """RigError unless every ``frame.signal`` carries [lo, hi] (``what`` says whose value)."""
    msg = codec[frame].message
    for name in signals:
        sig = msg.get_signal_by_name(name)
        s_lo, s_hi = signal_range(sig)
        if lo < s_lo or hi > s_hi:
            unit = f" {sig.unit}" if sig.unit else ""
            raise RigError(
                f"DBC file {path}: {frame}.{name} carries [{s_lo:g}, {s_hi:g}]{unit} but {what}"
                f" needs [{lo:g}, {hi:g}]{unit}: widen the signal or lower the value"
            )


def check_force_range(
    codec: Codec, u_max: float, path: object, what: str = "u_max", names: RigNames | None = None
) -> None:
    """The ECU's commands reach ±u_max (N) without a silent clamp in the codec."""
    n = names if names is not None else rig_names()
    check_range(codec, n.actuator, n.forces, -u_max, u_max, f"{what} = {u_max:g} N", path)


def tick_capacity(codec: Codec, names: RigNames | None = None) -> int:
    """The last tick the sensor frame's tick signal can carry (RIG_Sensors.Tick: 24 bits in
    dbc/canrig.dbc, 16777215)."""
    n = names if names is not None else rig_names()
    return int(signal_range(codec[n.sensors].message.get_signal_by_name(n.tick))[1])
