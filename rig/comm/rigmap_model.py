"""The typed model of a rig definition (rig.comm.rigmap loads and checks it; docs/fmu.md)."""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, TypeVar

from cantools.database.can import Database

from rig.errors import RigError


@dataclass(frozen=True)
class SensorSignal:
    """DBC value = ``factor * plant output + offset`` (e.g. factor 57.29578 for rad -> deg)."""

    signal: str
    variable: str
    factor: float = 1.0
    offset: float = 0.0

    def to_bus(self, value: float) -> float:
        return self.factor * value + self.offset


@dataclass(frozen=True)
class ActuatorSignal:
    """Plant input = ``factor * DBC value + offset``, saturated to [minimum, maximum]
    (plant units). Without a fresh frame the input keeps its last value (``hold = "last"``)
    or goes to ``failsafe`` at once (``hold = "failsafe"``); after the rig's timeout it is
    ``failsafe`` either way (the actuator's safe state)."""

    signal: str
    variable: str
    factor: float = 1.0
    offset: float = 0.0
    minimum: float = -math.inf
    maximum: float = math.inf
    hold: str = "last"
    failsafe: float = 0.0

    def to_plant(self, value: float) -> float:
        u = self.factor * value + self.offset
        return self.maximum if u > self.maximum else (self.minimum if u < self.minimum else u)


@dataclass(frozen=True)
class StatusSignal:
    """A status signal's source: ``rig`` counter/state, ``scenario`` field, plant ``variable``
    or a constant ``value``."""

    signal: str
    kind: str  # rig | scenario | variable | value
    ref: str | float


S = TypeVar("S", "SensorSignal", "ActuatorSignal", "StatusSignal")


@dataclass(frozen=True)
class MessageMap(Generic[S]):
    """One mapped DBC message and its bound signals."""

    message: str
    signals: tuple[S, ...]


@dataclass(frozen=True)
class Tick:
    """The tick number the plant sends, and the echo that marks an actuator frame as the
    answer to a tick (the low bits of the tick: the echo signal's width)."""

    message: str
    signal: str
    echo_message: str
    echo_signal: str
    echo_mask: int = 0xFFFF


@dataclass(frozen=True)
class Handshake:
    """The plant sends ``send`` (its ``state_signal`` = init) until any intact ``answer``
    frame arrives; ``done`` at the end tells the ECU it may stop."""

    send: str
    state_signal: str
    answer: str
    #: the answer's state signal, for a plant that reads it (the built-in one: a refused
    #: sensor frame, rig.comm.rignames); None: not named
    answer_state: str | None = None


@dataclass(frozen=True)
class RigMap:
    """A validated rig definition (see the module docstring and docs/fmu.md)."""

    path: Path
    name: str
    dbc: Path
    db: Database = field(repr=False, compare=False)
    sensors: tuple[MessageMap[SensorSignal], ...]
    actuators: tuple[MessageMap[ActuatorSignal], ...]
    status: tuple[MessageMap[StatusSignal], ...]
    tick: Tick
    handshake: Handshake | None
    e2e_required: bool
    #: frame -> (E2E_Profile, E2E_DataID) from the DBC attributes, for every mapped frame
    e2e: Mapping[str, tuple[str, int | None]]
    timeout_ticks: int
    plant_node: str | None = None
    start: Mapping[str, float] = field(default_factory=dict)
    limits: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    record: tuple[str, ...] = ()
    ecu_command: tuple[str, ...] = ()

    @property
    def outputs(self) -> tuple[str, ...]:
        """Plant variables the rig reads at t_k, before the step (sensor and status bindings);
        ``record`` names more, read after the step."""
        names = [s.variable for m in self.sensors for s in m.signals]
        names += [str(s.ref) for m in self.status for s in m.signals if s.kind == "variable"]
        return tuple(dict.fromkeys(names))

    @property
    def inputs(self) -> tuple[str, ...]:
        """Plant variables the rig writes (actuator bindings), in map order."""
        return tuple(dict.fromkeys(s.variable for m in self.actuators for s in m.signals))

    def messages(self) -> tuple[str, ...]:
        """Every frame the map names."""
        names = [m.message for group in (self.sensors, self.actuators, self.status) for m in group]
        if self.handshake is not None:
            names += [self.handshake.send, self.handshake.answer]
        return tuple(dict.fromkeys(names))

    def validate_plant(
        self,
        plant: str,
        *,
        inputs: Collection[str],
        outputs: Collection[str],
        parameters: Collection[str] = (),
    ) -> None:
        """Check every bound variable against the plant's own (``plant`` names it in errors)."""
        where = f"rig map {self.path}"
        for m in self.sensors:
            for s in m.signals:
                if s.variable not in outputs:
                    raise RigError(
                        f"{where}: {m.message}.{s.signal} is bound to {s.variable!r}, which "
                        f"{plant} does not output; use one of: {names_of(outputs)}"
                    )
        for v in (*self.outputs, *self.record):
            if v not in outputs:
                raise RigError(
                    f"{where}: variable {v!r} (status or record) is not an output of {plant}; "
                    f"use one of: {names_of(outputs)}"
                )
        for am in self.actuators:
            for a in am.signals:
                if a.variable not in inputs:
                    raise RigError(
                        f"{where}: {am.message}.{a.signal} drives {a.variable!r}, which is not "
                        f"an input of {plant}; use one of: {names_of(inputs)}"
                    )
        settable = set(inputs) | set(parameters)
        for v in self.start:
            if v not in settable:
                raise RigError(
                    f"{where}: [start] sets {v!r}, which is not a parameter or input of "
                    f"{plant}; settable: {names_of(settable)}"
                )
        for v in self.limits:
            if v not in outputs and v not in inputs:
                raise RigError(
                    f"{where}: [limits] names {v!r}, which {plant} does not have; "
                    f"use an input or output: {names_of([*outputs, *inputs])}"
                )


def names_of(names: Collection[str], at_most: int = 12) -> str:
    items = sorted(names)
    more = f" (+{len(items) - at_most} more)" if len(items) > at_most else ""
    return (", ".join(items[:at_most]) or "(none)") + more
