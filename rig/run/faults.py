"""The fault catalogue, typed once: parsed from ``KIND:TARGET:WINDOW[:PARAM]`` by the CLIs and
the pytest plugin, carried to the plant process inside its run spec (JSON).

Frame faults are applied by the plant loop on the rig's own frames, so ``rig sim --impl hil``
applies them exactly as a lockstep run does; process and bus faults are applied by the
launcher (``rig.run.injector``) on the simulated time it reads from RIG_Status; wire faults
by the timed wire (``rig.run.timed_link``, lockstep and offline hil). What each fault does,
how it is detected, the rig's reaction and the test that shows it: docs/faults.md (wire
faults: docs/bus.md, "Errors on the wire").
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, replace
from typing import Any

from rig.comm.frames import ACTUATOR, ECU_STATUS, RIG_STATUS, SENSORS
from rig.comm.rignames import RigNames
from rig.errors import RigError

#: Frame faults (the plant loop) and the frames each may hit; PARAM is their count of ticks.
FRAME_KINDS: dict[str, tuple[str, ...]] = {
    "drop": (SENSORS, ACTUATOR),  # the frame is removed (before sending / on reception)
    "corrupt": (SENSORS, ACTUATOR),  # one payload bit flipped: E2E sees a CRC error
    "duplicate": (SENSORS, ACTUATOR),  # the frame arrives twice (the copy: E2E REPEATED)
    "stuck": (SENSORS,),  # the alive counter does not advance (E2E REPEATED)
    "reorder": (SENSORS,),  # the previous tick's frame arrives after this one
    "replay": (SENSORS,),  # a frame from PARAM ticks ago (default 100) is sent again
    "delay": (ACTUATOR,),  # the frame is held PARAM ticks (default 1) before the plant sees it
}
#: Process and bus faults (the launcher): TARGET is a process, or a frame / an ID.
PROCESS_KINDS: dict[str, tuple[str, ...]] = {
    "spoof": (SENSORS, ACTUATOR),  # a third node sends the frame (valid CRC, wrong values)
    "flood": (),  # a babbling node: TARGET is an ID (0x001), PARAM frames per second
    "stall": ("ecu", "plant"),  # SIGSTOP for the window, then SIGCONT
    "kill": ("ecu", "plant", "bus"),  # SIGKILL at the window's start
}
#: Wire faults (the timed wire): biterror: the first attempt of every FRAME sent in the window
#: ends in an error frame (a transient bit error: TEC + 8, automatic retransmission); busoff:
#: every attempt of node NODE (the DBC's BU_, or a traffic node) in the window does (a
#: persistent fault): error passive, bus-off, recovery (128 x 11 recessive bits) after it.
WIRE_KINDS: dict[str, tuple[str, ...]] = {
    "biterror": (SENSORS, ACTUATOR, ECU_STATUS, RIG_STATUS),
    "busoff": (),  # any node name
}
KINDS: tuple[str, ...] = (*FRAME_KINDS, *PROCESS_KINDS, *WIRE_KINDS)
FRAMES: tuple[str, ...] = (SENSORS, ACTUATOR)
DEFAULT_PARAM = {"replay": 100.0, "delay": 1.0, "flood": 2000.0}


@dataclass(frozen=True)
class Fault:
    """A fault for ``start_s <= t < end_s`` of simulated time; ``param`` as the kind says."""

    kind: str
    frame: str  # the target: a DBC frame name, a process (ecu, plant, bus) or an ID (flood)
    start_s: float
    end_s: float
    param: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise RigError(f"bad fault kind {self.kind!r}: use one of {', '.join(KINDS)}")
        if not self.end_s > self.start_s >= 0:
            raise RigError(
                f"bad fault window {self.start_s}-{self.end_s} s: it needs 0 <= START < END"
            )
        if self.param < 0:
            raise RigError(f"bad fault parameter {self.param}: it must be >= 0")

    @property
    def in_loop(self) -> bool:
        """Applied by the plant loop (a frame fault), else by the launcher or the wire."""
        return self.kind in FRAME_KINDS

    @property
    def on_wire(self) -> bool:
        """Applied by the timed wire (rig.run.timed_link), not by the loop or the launcher."""
        return self.kind in WIRE_KINDS

    @property
    def ticks(self) -> int:
        """PARAM as a count of ticks (replay, delay)."""
        return max(1, round(self.param or DEFAULT_PARAM.get(self.kind, 1.0)))

    @classmethod
    def parse(cls, text: str, frames: tuple[str, ...] = FRAMES) -> Fault:
        """``KIND:TARGET:START-END[:PARAM]`` (simulated seconds), e.g.
        ``drop:ECU_Actuator:2-2.5``, ``delay:ECU_Actuator:1-2:3``, ``kill:ecu:1.5``,
        ``flood:0x001:1-2:4000``; ``frames``: the frames a frame fault may hit (the built-in
        rig's, or a rig map's)."""
        parts = text.split(":")
        try:
            kind, target, window = parts[:3]
            lo, _, hi = window.partition("-")
            start = float(lo)
            end = float(hi) if hi else start + 1e-3  # an instant: one tick (kill)
            param = float(parts[3]) if len(parts) == 4 else DEFAULT_PARAM.get(kind, 0.0)
            if len(parts) > 4:
                raise ValueError
        except ValueError:
            raise RigError(
                f"bad fault {text!r}: use KIND:TARGET:START-END[:PARAM], e.g. "
                f"drop:{frames[-1]}:2.0-2.5 (docs/faults.md)"
            ) from None
        if kind not in KINDS:
            raise RigError(f"bad fault {text!r}: KIND is one of {', '.join(KINDS)}")
        allowed = _targets(kind, frames)
        if allowed is not None and target not in allowed:
            raise RigError(f"bad fault {text!r}: {kind} hits one of {', '.join(allowed)}")
        if kind == "busoff" and not target.isidentifier():
            raise RigError(f"bad fault {text!r}: busoff names a node, e.g. busoff:ECU:2.0-2.1")
        if kind == "flood":
            try:
                int(target, 16)
            except ValueError:
                raise RigError(f"bad fault {text!r}: flood needs an ID, e.g. 0x001") from None
        try:
            return cls(kind, target, start, end, param)
        except RigError as exc:
            raise RigError(f"bad fault {text!r}: {exc}") from None

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.end_s

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Fault:
        try:
            return cls(
                str(data["kind"]), str(data["frame"]), float(data["start_s"]),
                float(data["end_s"]), float(data.get("param", 0.0)),
            )  # fmt: skip
        except (KeyError, TypeError, ValueError) as exc:
            raise RigError(f"bad fault {dict(data)!r} in a run spec: {exc}") from None


def _targets(kind: str, frames: tuple[str, ...]) -> tuple[str, ...] | None:
    """The targets ``kind`` may hit (None: any ID); frame faults of a rig map: its frames."""
    if kind in FRAME_KINDS:
        builtin = FRAME_KINDS[kind]
        return builtin if frames == FRAMES else frames
    if kind in WIRE_KINDS:
        hit = WIRE_KINDS[kind]
        return tuple(dict.fromkeys(hit + frames)) if hit else None
    if kind in PROCESS_KINDS:
        targets = PROCESS_KINDS[kind]
        if kind == "spoof" and frames != FRAMES:
            return frames
        return targets or None
    return ()


def parse_faults(
    items: Iterable[str | Fault], frames: tuple[str, ...] = FRAMES, names: RigNames | None = None
) -> tuple[Fault, ...]:
    """Faults from the command line or a test: text is parsed, typed faults pass through.
    ``names``: the built-in rig under a rig map's names: its faults name the map's frames
    (checked as the built-in ones they stand for, kept under the map's names, which the
    plant loop, the wire and the injector use)."""
    if names is None:
        return tuple(f if isinstance(f, Fault) else Fault.parse(f, frames) for f in items)
    mine = (names.sensors, names.actuator, names.ecu_status, names.rig_status)
    to_builtin = dict(zip(mine, (SENSORS, ACTUATOR, ECU_STATUS, RIG_STATUS), strict=True))
    to_mine = {v: k for k, v in to_builtin.items()}
    out = []
    for f in items:
        if not isinstance(f, Fault):
            kind, sep, rest = f.partition(":")
            target, sep2, window = rest.partition(":")
            if sep and sep2 and target in to_builtin:
                f = f"{kind}:{to_builtin[target]}:{window}"
            f = Fault.parse(f, frames)
        out.append(replace(f, frame=to_mine.get(f.frame, f.frame)))
    return tuple(out)
