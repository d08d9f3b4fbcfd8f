"""``RunFolder``: the one owner of a run folder's file names and of their save/load.

Every process and tool that reads or writes a run folder goes through it, so a file is named
in one place (docs/architecture.md, "Run folder"). A run is written into a staging folder
beside its destination (``.NAME.partial-PID``) whose ``state.json`` says ``"complete": false``
until the end; then it is renamed into place. A run whose launcher died stays in its staging
folder, with every record chunk its processes wrote: ``rig summary`` rebuilds its summary.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.comm.recordfile import read_record
from rig.comm.records import ECU_FIELDS, PLANT_FIELDS, align_by_tick
from rig.errors import RigError
from rig.run.summary import summary_json
from rig.typechecking import FloatArray, StringPathLike

#: The file names of a run folder, by role.
SPEC = "run.json"  # the plant's run spec: scenario, mode, faults, timeout (rig.run.spec)
SUMMARY = "summary.json"
CAPTURE = "capture.log"
CAPTURE_CLIENTS = "capture.clients.json"  # every bus client's frames sent and dropped
PLANT_RECORD = "plant_record.arrows"  # Arrow IPC stream, written in chunks (rig.comm.recordfile)
ECU_RECORD = "ecu_record.arrows"
STATE = "state.json"  # {"complete": bool, "reason": str, "launcher_pid": int}
PLANT_REPORT = "plant.json"  # the plant's timing report and counters
ECU_REPORT = "ecu.json"  # the ECU's counters and exit reason
WIRE_LOG = "wire.log"  # the timed wire as modelled (candump -L, simulated time, error frames)


@dataclass(frozen=True)
class RunFolder:
    """A run folder on disk (it need not exist yet)."""

    path: Path

    @classmethod
    def at(cls, path: StringPathLike) -> RunFolder:
        return cls(Path(path))

    # -- paths ----------------------------------------------------------------------------
    @property
    def spec(self) -> Path:
        return self.path / SPEC

    @property
    def summary(self) -> Path:
        return self.path / SUMMARY

    @property
    def capture(self) -> Path:
        return self.path / CAPTURE

    @property
    def capture_clients(self) -> Path:
        return self.path / CAPTURE_CLIENTS

    @property
    def wire_log(self) -> Path:
        return self.path / WIRE_LOG

    @property
    def plant_record(self) -> Path:
        return self.path / PLANT_RECORD

    @property
    def ecu_record(self) -> Path:
        return self.path / ECU_RECORD

    @property
    def state(self) -> Path:
        return self.path / STATE

    @property
    def plant_report(self) -> Path:
        return self.path / PLANT_REPORT

    @property
    def ecu_report(self) -> Path:
        return self.path / ECU_REPORT

    def log(self, role: str) -> Path:
        """The stdout/stderr log of a process (``plant``, ``ecu``)."""
        return self.path / f"{role}.log"

    def rrd(self, role: str) -> Path:
        """The rerun recording of a role (``plant``, ``ecu``, ``bus``, ``sim``)."""
        return self.path / f"{role}.rrd"

    # -- save -----------------------------------------------------------------------------
    def create(self) -> None:
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RigError(f"cannot create run folder {self.path}: {exc.strerror}") from None

    def write_json(self, path: Path, doc: Mapping[str, Any]) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        return path

    def write_state(self, complete: bool, reason: str) -> None:
        self.write_json(
            self.state, {"complete": complete, "reason": reason, "launcher_pid": os.getpid()}
        )

    def read_state(self) -> dict[str, Any]:
        return self.read_json(self.state) or {"complete": False, "reason": "no state.json"}

    def write_summary(self, summary: Mapping[str, Any]) -> Path:
        self.path.mkdir(parents=True, exist_ok=True)
        self.summary.write_text(summary_json(summary) + "\n", encoding="utf-8")
        return self.summary

    # -- load -----------------------------------------------------------------------------
    def read_json(self, path: Path) -> dict[str, Any] | None:
        """The JSON document at ``path``, or None if the process never wrote it."""
        if not path.is_file():
            return None
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except ValueError as exc:
            raise RigError(f"{path} is not valid JSON: {exc}") from None
        if not isinstance(doc, dict):
            raise RigError(f"{path} does not hold a JSON object")
        return doc

    def load_record(self, path: Path, fields: tuple[str, ...]) -> dict[str, FloatArray]:
        """A record as far as it was written (every complete chunk), or an empty one."""
        return read_record(path, fields)

    def load_plant_record(self) -> dict[str, FloatArray]:
        return self.load_record(self.plant_record, PLANT_FIELDS)

    def load_ecu_record(self, n_ticks: int, dt: float) -> dict[str, FloatArray]:
        """The ECU record aligned to the plant's ticks: one row per tick (rig.comm.records)."""
        return align_by_tick(self.load_record(self.ecu_record, ECU_FIELDS), n_ticks, dt)

    def read_summary(self) -> dict[str, Any]:
        doc = self.read_json(self.summary)
        if doc is None:
            raise RigError(f"no run summary in {self.path}: is it a run folder?")
        return doc


def is_empty_dir(path: Path) -> bool:
    return path.is_dir() and not any(path.iterdir())


def check_destination(path: Path, *, force: bool) -> None:
    """Refuse to mix two runs in one folder: an existing non-empty ``--out`` needs ``--force``
    (which replaces it whole, once the new run is complete)."""
    if path.exists() and not path.is_dir():
        raise RigError(f"--out {path} is a file, not a folder: choose another --out")
    if path.is_dir() and not is_empty_dir(path) and not force:
        raise RigError(
            f"--out {path} already holds a run: choose another --out, or pass --force to replace it"
        )


def stage(destination: Path, *, force: bool) -> RunFolder:
    """The staging folder of a run bound for ``destination`` (checked first), created."""
    check_destination(destination, force=force)
    parent = destination.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RigError(f"cannot create {parent} for --out: {exc.strerror}") from None
    staging = RunFolder(parent / f".{destination.name}.partial-{os.getpid()}")
    if staging.path.exists():
        shutil.rmtree(staging.path)
    staging.create()
    staging.write_state(False, "running")
    return staging


def commit(staging: RunFolder, destination: Path) -> RunFolder:
    """Move a finished run into place (replacing what ``--force`` allowed to replace)."""
    old = None
    if destination.exists():
        old = destination.parent / f".{destination.name}.replaced-{os.getpid()}"
        destination.rename(old)
    staging.path.rename(destination)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return RunFolder(destination)


def discard(staging: RunFolder) -> None:
    """Remove a staging folder of a run that never started."""
    shutil.rmtree(staging.path, ignore_errors=True)
