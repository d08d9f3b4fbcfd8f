"""The health of a run: findings from every component's evidence, and the verdict they give.

Each finding has a kind, a count, the first tick and time, where the evidence came from
(plant, ECU, capture, launcher) and a severity set by the rules of docs/health.md. The verdict
is derived from the findings alone: ``incomplete`` if the run did not finish, else ``unhealthy``
if any finding is an error, else ``healthy`` (warnings allowed). ``rig launch`` exits 0, 1, 3
for these (2 is a user's mistake, before anything ran).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

from rig.comm.evidence import Evidence

ERROR, WARNING, INFO = "error", "warning", "info"
#: Real time: a tick that started this late means the plant stopped for that long (s): the
#: run is not a 1 kHz experiment over that window (docs/health.md; host stalls, docs/machine.md).
STALL_S = 0.050
#: Exit codes of ``rig launch`` by verdict.
EXIT_CODES = {"healthy": 0, "unhealthy": 1, "incomplete": 3}
#: The rig's own frames and who sends them: a capture count above the sender's is a second
#: sender, below it a capture that missed frames.


@dataclass(frozen=True)
class Finding:
    kind: str
    severity: str
    count: int
    first_tick: int
    first_time_s: float | None
    source: str
    text: str

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class Findings:
    """Collects findings; the dt turns first ticks into times."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.items: list[Finding] = []

    def add(
        self, kind: str, severity: str, count: int, first_tick: int, source: str, text: str
    ) -> None:
        if count <= 0:
            return
        t = round(first_tick * self.dt, 6) if first_tick >= 0 else None
        self.items.append(Finding(kind, severity, count, first_tick, t, source, text))


def _e2e_severity(status: str, realtime: bool) -> str:
    """A lost frame (a gap in the alive counter, data still usable) is what a loaded real-time
    bus does now and then; in lockstep nothing may be lost. Every other status is an error."""
    return WARNING if status == "LOST" and realtime else ERROR


def _component(
    f: Findings, source: str, evidence: Evidence, *, realtime: bool, lockstep_strict: bool = True
) -> None:
    """The findings of one component's evidence (kinds of rig.comm.evidence)."""
    for kind, tally in evidence.tallies.items():
        what, _, detail = kind.partition(":")
        n, k = tally.count, tally.first_tick
        if what == "e2e":
            frame, _, status = detail.partition(":")
            sev = _e2e_severity(status, realtime)
            f.add(kind, sev, n, k, source, f"{n} {frame} frames failed E2E as {status}")
        elif what == "foreign":
            f.add(kind, ERROR, n, k, source, f"{n} {detail} frames came from another sender")
        elif what == "clamp":
            f.add(kind, ERROR, n, k, source, f"{detail} left its DBC range {n} times (clamped)")
        elif what == "failsafe":
            f.add(kind, ERROR, n, k, source, f"fail-safe entered {n} times (zero force)")
        elif what == "late_answer":
            sev = WARNING if realtime or not lockstep_strict else ERROR
            f.add(kind, sev, n, k, source, f"{n} actuator frames answered an older tick")
        elif what == "barrier":
            f.add(kind, ERROR, n, k, source, f"BLF barrier reached {n} times (zero force)")
        elif what == "stale":
            f.add(kind, ERROR, n, k, source, f"the ECU went fail-safe {n} times (no sensor frame)")
        elif what == "injected":
            f.add(kind, INFO, n, k, source, f"{n} frames hit by an injected fault ({detail})")
        elif what == "wire":
            _wire(f, kind, detail, n, k, source)
        else:
            f.add(kind, ERROR, n, k, source, f"{kind}: {n}")


def _wire(f: Findings, kind: str, detail: str, n: int, k: int, source: str) -> None:
    """Findings of the timed wire (rig.run.timed_link; docs/health.md): a bus-off is an error,
    the rest warns (the stale ticks they cause are judged on their own)."""
    what, _, rest = detail.partition(":")
    if what == "state":
        node, _, state = rest.partition(":")
        if state == "bus-off":
            f.add(kind, ERROR, n, k, source, f"{node} went bus-off {n} times on the wire")
        elif state == "error-passive":
            f.add(kind, WARNING, n, k, source, f"{node} went error passive {n} times")
        else:
            f.add(kind, INFO, n, k, source, f"{node} returned to error active {n} times")
    elif what == "late":
        f.add(kind, WARNING, n, k, source,
              f"{n} {rest} frames missed the actuation deadline on the wire")  # fmt: skip
    elif what == "error_frame":
        f.add(kind, WARNING, n, k, source,
              f"{n} attempts of {rest} ended in an error frame (retransmitted)")  # fmt: skip
    elif what in ("unsent", "enobufs"):
        why = "a full transmit queue" if what == "enobufs" else "a bus-off node or lost trigger"
        f.add(kind, WARNING, n, k, source, f"{n} {rest} frames never reached the wire ({why})")
    else:
        f.add(kind, ERROR, n, k, source, f"{kind}: {n}")


def assess(
    *,
    mode: str,
    dt: float,
    plant_report: Mapping[str, Any] | None,
    ecu_report: Mapping[str, Any] | None,
    ecu_status: Mapping[str, int],
    ecu_first_missing: int,
    bus: Mapping[str, Any] | None,
    exit_codes: Mapping[str, int | None],
    signum: int,
    launcher_died: bool = False,
    injected: Iterable[str] = (),
) -> tuple[str, list[Finding]]:
    """The verdict and the findings of a run over a bus."""
    realtime = mode == "realtime"
    f = Findings(dt)
    incomplete = False
    timing: Mapping[str, Any] = (plant_report or {}).get("timing", {}) or {}
    # -- did it finish --------------------------------------------------------------------
    if plant_report is None:
        incomplete = True
        f.add("plant_report_missing", ERROR, 1, -1, "launcher", "the plant wrote no report")
    for name, code in exit_codes.items():
        if code not in (0, None):
            f.add(f"exit:{name}", ERROR, 1, -1, "launcher", f"{name} exited with status {code}")
            incomplete = incomplete or name == "plant"
    if signum:
        incomplete = True
        f.add("interrupted", ERROR, 1, -1, "launcher", f"interrupted by signal {signum}")
    for what in injected:  # process and bus faults the launcher applied (rig.run.injector)
        kind, _, at = what.partition(" at ")
        f.add(f"injected:{kind}", INFO, 1, -1, "launcher", f"injected fault {kind} at {at}")
    if launcher_died:
        incomplete = True
        f.add("launcher_died", ERROR, 1, -1, "launcher",
              "the launcher died before the run ended (rebuilt by rig summary)")  # fmt: skip
    run, planned = timing.get("ticks_run", 0), timing.get("ticks_planned", 0)
    if plant_report is not None and run != planned or plant_report is not None and not run:
        incomplete = True
        f.add("ticks_short", ERROR, planned - run, run, "plant", f"ran {run} of {planned} ticks")
    # -- what the components saw ----------------------------------------------------------
    _component(f, "plant", Evidence.from_dict(timing.get("evidence", {})), realtime=realtime)
    if ecu_report is not None:
        _component(f, "ecu", Evidence.from_dict(ecu_report.get("evidence", {})), realtime=realtime)
    stale = int(timing.get("stale_ticks", 0))
    if stale:
        sev = WARNING if realtime else ERROR
        f.add("stale_ticks", sev, stale, -1, "plant", f"{stale} ticks without a fresh answer")
    dropped = int(timing.get("sensors_dropped", 0))
    missing = int(ecu_status.get("MISSING", 0)) - dropped
    if ecu_report is not None and missing > 0:
        sev = WARNING if realtime else ERROR
        f.add("ecu_missed", sev, missing, ecu_first_missing, "ecu",
              f"the ECU never saw the sensor frame of {missing} ticks")  # fmt: skip
    # -- real time ------------------------------------------------------------------------
    if realtime:
        overruns = int(timing.get("overruns", 0))
        f.add("overrun", WARNING, overruns, -1, "plant",
              f"{overruns} ticks started a whole tick late or more")  # fmt: skip
        late = timing.get("lateness_us") or {}
        worst = float(late.get("max", 0.0)) * 1e-6
        if worst >= STALL_S:
            f.add("stall", ERROR, 1, -1, "plant",
                  f"the plant stalled: a tick started {worst * 1e3:.0f} ms late "
                  f"(limit {STALL_S * 1e3:.0f} ms)")  # fmt: skip
    # -- the capture: a third receiver that sees every frame ------------------------------
    if bus is not None:
        _capture(f, bus, timing, ecu_report)
        _drops(f, bus, realtime=realtime)
    if incomplete:
        return "incomplete", f.items
    if any(x.severity == ERROR for x in f.items):
        return "unhealthy", f.items
    return "healthy", f.items


def _capture(
    f: Findings,
    bus: Mapping[str, Any],
    timing: Mapping[str, Any],
    ecu_report: Mapping[str, Any] | None,
) -> None:
    sent: dict[str, int] = dict(timing.get("sent", {}))
    if ecu_report is not None:
        sent.update(ecu_report.get("sent", {}))
    seen: Mapping[str, int] = bus.get("frames_by_name", {})
    # who sends what: the frames each process counted (their names are the rig map's)
    senders = dict.fromkeys(timing.get("sent", {}), "plant")
    senders.update(dict.fromkeys((ecu_report or {}).get("sent", {}), "ecu"))
    for frame, sender in senders.items():
        got, want = int(seen.get(frame, 0)), int(sent[frame])
        if got > want:
            extra = got - want
            f.add(f"foreign:{frame}", ERROR, extra, -1, "capture",
                  f"{extra} more {frame} frames on the bus than the {sender} sent")  # fmt: skip
        elif got < want:
            f.add(f"capture_missed:{frame}", ERROR, want - got, -1, "capture",
                  f"the capture missed {want - got} of {want} {frame} frames")  # fmt: skip
    for label, n in bus.get("unknown_ids", {}).items():
        f.add(f"foreign_id:{label}", WARNING, int(n), -1, "capture",
              f"{n} frames of ID {label}, which the DBC does not define")  # fmt: skip
    for frame, statuses in bus.get("e2e_by_name", {}).items():
        for status, n in statuses.items():
            f.add(f"bus_e2e:{frame}:{status}", ERROR, int(n), -1, "capture",
                  f"the capture saw {n} {frame} frames fail E2E as {status}")  # fmt: skip


def _drops(f: Findings, bus: Mapping[str, Any], *, realtime: bool) -> None:
    """Frames a bus client lost because it read too slowly (its queue was full; SO_RXQ_OVFL
    on vcan): the plant or ECU missed inputs (an error in lockstep, where nothing may be lost),
    the capture's evidence is incomplete, any other client warns (docs/health.md)."""
    for row in bus.get("clients", []):
        n, client = int(row.get("dropped", 0)), str(row.get("client", "?"))
        role = client.partition("#")[0]
        if role in ("plant", "ecu"):
            sev = WARNING if realtime else ERROR
        else:
            sev = ERROR if role == "capture" else WARNING
        text = f"the bus dropped {n} frames for {client}: it read too slowly (its queue was full)"
        f.add(f"bus_drops:{client}", sev, n, -1, "capture", text)


def problems(findings: Iterable[Finding]) -> list[str]:
    """The text of every error finding (the summary's ``problems`` list)."""
    return [x.text for x in findings if x.severity == ERROR]
