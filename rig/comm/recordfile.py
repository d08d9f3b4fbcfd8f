"""Records streamed to disk during a run, in chunks: an Arrow IPC stream (``.arrows``).

Why Arrow IPC streams: a stream is written batch by batch and read back batch by batch, so a
process killed mid-run (kill -9) loses at most the chunk it had not written yet, and a reader
gets every complete batch of a truncated file; pyarrow is already installed with rerun-sdk;
the columns are typed float64, exactly the record's arrays (rig.comm.records). Each batch is
handed to the kernel when written, so it survives the process (not a power cut: no fsync).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa

from rig.comm.records import empty_record
from rig.typechecking import FloatArray, StringPathLike

#: Simulated time per chunk (s) in real time, the most a crash may lose. Small because each
#: chunk costs the loop one pause: 0.25 s chunks (250 rows) took 0.3-0.5 ms in the tick they
#: were written, and the plant's and the ECU's fell in the same tick of a real-time run on one
#: CPU and made it late; 0.05 s chunks take 0.1-0.3 ms and made none (docs/machine.md, "Timing").
CHUNK_S = 0.05
#: The same in lockstep, where no tick can be late but every pause holds up the next frames:
#: 0.05 s of simulated time passes there in ~6 ms, and with a pause per 50 ticks four
#: interleaved launches ran a median 7.7k ticks/s against 8.5k with 0.25 s chunks (~30 ms
#: at 8k ticks/s, what a crash may lose then).
LOCKSTEP_CHUNK_S = 0.25


def chunk_rows(dt: float, *, realtime: bool) -> int:
    """Rows per record chunk of a run that ticks every ``dt`` s, in real time or lockstep."""
    return max(1, round((CHUNK_S if realtime else LOCKSTEP_CHUNK_S) / dt))


_F64 = pa.float64()


class RecordWriter:
    """Append rows (tuples in ``fields`` order) to an ``.arrows`` file, a batch per chunk."""

    def __init__(self, path: StringPathLike, fields: tuple[str, ...], chunk_rows: int) -> None:
        self.path = Path(path)
        self.fields = fields
        self.chunk_rows = max(1, chunk_rows)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._schema = pa.schema([(name, pa.float64()) for name in fields])
        # one write(2) per chunk at flush, not one per column buffer
        self._sink = pa.BufferedOutputStream(pa.OSFile(str(self.path), "wb"), 1 << 16)
        self._writer = pa.ipc.new_stream(self._sink, self._schema)
        self._done = 0  # rows of the caller's list already written
        self.closed = False

    def write_due(self, rows: Sequence[Sequence[float]], chunk_rows: int) -> None:
        """Chunks of ``chunk_rows`` from now on, written once a whole one waits: for a writer
        that learns the run's mode after it started (the ECU, from RIG_Status). Counted from
        the rows written, so a change of size keeps every batch whole."""
        if len(rows) - self._done >= chunk_rows:
            self.chunk_rows = chunk_rows
            self.write_new(rows)

    def write_new(self, rows: Sequence[Sequence[float]], *, final: bool = False) -> None:
        """Write ``rows[done:]`` in whole chunks (with ``final``, the remainder too)."""
        if self.closed:
            return
        while len(rows) - self._done >= self.chunk_rows or (final and len(rows) > self._done):
            stop = min(len(rows), self._done + self.chunk_rows)
            n = stop - self._done
            table = np.asarray(rows[self._done : stop], dtype=np.float64)
            # one contiguous column each, wrapped without a copy: pa.array of a strided column
            # took 4.5 µs a column, the whole batch 150 µs in the tick that wrote it (now 70)
            columns = np.ascontiguousarray(table.reshape(n, len(self.fields)).T)
            arrays = [pa.Array.from_buffers(_F64, n, [None, pa.py_buffer(c)]) for c in columns]
            self._writer.write_batch(pa.record_batch(arrays, schema=self._schema))
            self._sink.flush()
            self._done = stop

    def close(self, rows: Sequence[Sequence[float]]) -> None:
        """Write what is left and end the stream."""
        if self.closed:
            return
        self.write_new(rows, final=True)
        self._writer.close()
        self._sink.close()  # flushes, and closes the file under it
        self.closed = True


def read_record(path: StringPathLike, fields: tuple[str, ...]) -> dict[str, FloatArray]:
    """Every complete batch of an ``.arrows`` record (a truncated file reads up to its last
    whole batch); an empty record if the file does not exist or holds no batch."""
    p = Path(path)
    if not p.is_file() or p.stat().st_size == 0:
        return empty_record(fields)
    batches: list[pa.RecordBatch] = []
    try:
        with pa.OSFile(str(p), "rb") as source:
            reader = pa.ipc.open_stream(source)
            while True:
                try:
                    batches.append(reader.read_next_batch())
                except StopIteration:
                    break
    except (pa.ArrowInvalid, OSError):
        pass  # the writer was killed mid-batch: keep what was whole
    if not batches:
        return empty_record(fields)
    table = pa.Table.from_batches(batches)
    return {
        name: np.ascontiguousarray(table.column(name).to_numpy()) for name in table.schema.names
    }


def write_record(path: StringPathLike, record: Mapping[str, FloatArray]) -> None:
    """A whole record (arrays by field) as an ``.arrows`` file, in chunks of 250 rows."""
    fields = tuple(record)
    columns = [np.asarray(record[f], dtype=np.float64) for f in fields]
    rows: list[list[float]] = np.column_stack(columns).tolist() if columns else []
    RecordWriter(path, fields, chunk_rows=250).close(rows)
