"""Rebuild the summary of a run folder from what is on disk (``rig summary``).

A run whose launcher was killed stays in its staging folder (``.NAME.partial-PID``) with every
record chunk, report and capture line its processes wrote; this module finds it, judges it
(the launcher's death is itself a finding) and writes its summary, marked incomplete.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rig.comm.dbc import dbc_path
from rig.errors import RigError
from rig.process import pid_alive
from rig.run.assemble import assemble
from rig.run.folder import RunFolder


def find_run(path: Path) -> RunFolder:
    """``path`` itself, or the staging folder a killed launcher left for it."""
    if (path / "run.json").is_file():
        return RunFolder(path)
    staged = sorted(path.parent.glob(f".{path.name}.partial-*"), key=lambda p: p.stat().st_mtime)
    if staged:
        return RunFolder(staged[-1])
    raise RigError(f"{path} is not a run folder (no run.json) and no staged run for it exists")


def rebuild(run: RunFolder) -> dict[str, Any]:
    """The summary of ``run`` assembled anew from its files, and written into it."""
    state = run.read_state()
    if state.get("reason") == "running" and pid_alive(int(state.get("launcher_pid", -1))):
        raise RigError(
            f"the run in {run.path} is still running (launcher pid {state['launcher_pid']}): "
            "wait for it to end"
        )
    died = state.get("reason") == "running"
    db = Path(state.get("dbc") or dbc_path())
    summary = assemble(
        run, destination=run.path, db=db, bus_spec=str(state.get("bus", "?")),
        exit_codes=dict(state.get("exit_codes", {})), signum=int(state.get("signal", 0)),
        launcher_died=died, sensors_name=state.get("sensors"),
    )  # fmt: skip
    summary["rebuilt"] = True
    run.write_summary(summary)
    if died:
        run.write_json(run.state, {**state, "complete": False, "reason": "launcher died"})
    return summary
