"""Record files are written in chunks of the run's mode: 0.05 s of simulated time in real time
(each chunk is a pause the tick must absorb), 0.25 s in lockstep (where 0.05 s passes in ~6 ms
and a pause per 50 ticks cost a tenth of the throughput). The ECU learns the mode from
RIG_Status and writes as the plant does (rig.comm.recordfile.chunk_rows); until told it
assumes real time, so the lockstep case is the one that shows it learns."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from rig.comm.recordfile import RecordWriter, chunk_rows
from rig.model.scenario import Scenario
from rig.run.folder import RunFolder
from rig.run.launcher import LaunchOptions, launch


def _batch_rows(path: Path) -> list[int]:
    with pa.OSFile(str(path), "rb") as f:
        return [b.num_rows for b in pa.ipc.open_stream(f)]


def _whole_chunks(rows: list[int], chunk: int) -> None:
    """Every batch but the last is one chunk; the last is what the end of the run left."""
    assert rows, "no batch written"
    assert all(n == chunk for n in rows[:-1]), rows
    assert 0 < rows[-1] <= chunk, rows


@pytest.mark.parametrize(
    ("mode", "duration"),
    [("lockstep", 0.7), pytest.param("realtime", 0.3, marks=pytest.mark.realtime)],
)
def test_chunks_follow_the_mode(canrig_workdir: Path, mode: str, duration: float) -> None:
    sc = Scenario().replace(road="bump", duration=duration)
    opts = LaunchOptions(
        bus=f"rigbus:{canrig_workdir / 'bus.sock'}", mode=mode, capture=False, rerun=False,
        progress=False, pin=None,
    )  # fmt: skip
    run = launch(sc, canrig_workdir / "run", opts)
    assert run.summary["complete"], run.problems
    chunk = chunk_rows(sc.dt, realtime=mode == "realtime")
    folder = RunFolder(run.folder)
    plant, ecu = _batch_rows(folder.plant_record), _batch_rows(folder.ecu_record)
    assert sum(plant) == sc.n_ticks
    _whole_chunks(plant, chunk)
    _whole_chunks(ecu, chunk)
    assert len(plant) > 1 and len(ecu) > 1  # the run was long enough to show the chunk size


def test_a_writer_that_learns_its_chunk_late_keeps_every_batch_whole(tmp_path: Path) -> None:
    # The ECU writes real-time chunks until RIG_Status says lockstep; from then on its batches
    # are counted from what it wrote, not from a multiple of the new size (that left up to
    # 449 rows unwritten and batches of rows 50..299, 300..549, ...: lost on a crash).
    path = tmp_path / "r.arrows"
    w = RecordWriter(path, ("a", "b"), 50)
    rows: list[tuple[float, float]] = []
    for i in range(620):
        rows.append((float(i), -float(i)))
        w.write_due(rows, 50 if i < 60 else 250)  # one answer at a time, as the ECU calls it
    assert _batch_rows(path) == [50, 250, 250]  # 570 written, 50 waiting for the next chunk
    w.close(rows)
    assert _batch_rows(path) == [50, 250, 250, 70]
    with pa.OSFile(str(path), "rb") as f:
        table = pa.ipc.open_stream(f).read_all()
    assert np.array_equal(table.column("a").to_numpy(), np.arange(620.0))
