"""The launcher's progress line: a bar on a terminal, a line per quarter in a log."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import IO

import can

from rig.comm.dbc import load_dbc


class Progress:
    """Simulated time reached, from RIG_Status frames the capture sees."""

    def __init__(self, duration: float, enabled: bool, stream: IO[str] = sys.stderr) -> None:
        self.duration = duration
        self.enabled = enabled
        self.stream = stream
        self.tty = stream.isatty()
        self._last = -1

    def show(self, sim_time: float, label: str) -> None:
        if not self.enabled:
            return
        frac = min(1.0, sim_time / self.duration) if self.duration > 0 else 1.0
        if self.tty:
            width = 30
            bar = "#" * round(frac * width)
            self.stream.write(f"\r{label} [{bar:<{width}}] {sim_time:6.2f}/{self.duration:g} s")
            self.stream.flush()
        else:
            step = int(frac * 4)  # 0 %, 25 %, ... lines in logs
            if step != self._last:
                self._last = step
                self.stream.write(f"{label}: {sim_time:.2f}/{self.duration:g} s\n")

    def done(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")


class SimTime:
    """The plant's simulated time off its status frame (``status``: the frame and its time
    signal; None: none), from a frame on the bus or from candump lines of a capture."""

    def __init__(self, db_path: Path, status: tuple[str, str] | None) -> None:
        db = load_dbc(db_path)
        self.sim_time = 0.0
        self._rig_status = db.get_message_by_name(status[0]) if status else None
        self._time_signal = status[1] if status else ""
        self.status_id = self._rig_status.frame_id if self._rig_status is not None else -1

    def see(self, msg: can.Message) -> None:
        status = self._rig_status
        if status is not None and msg.arbitration_id == self.status_id:
            self._take(bytes(msg.data))

    def _take(self, data: bytes) -> bool:
        """The simulated time of a status frame's payload; False if it is none (its length)."""
        status = self._rig_status
        if status is None or len(data) != status.length:
            return False
        values = status.decode(data, decode_choices=False)
        self.sim_time = float(values[self._time_signal])  # type: ignore[call-overload, arg-type]
        return True

    def see_log_tail(self, text: bytes) -> None:
        """The newest status frame among candump ``-L`` lines (``ID#DATA``, ``ID##FDATA``);
        an unfinished last line is skipped."""
        if self._rig_status is None:
            return
        ext = bool(self._rig_status.is_extended_frame)
        key = (f" {self.status_id:08X}#" if ext else f" {self.status_id:03X}#").encode()
        lines = text.split(b"\n")[:-1]  # the part after the last newline may be cut short
        for line in reversed(lines):
            at = line.find(key)
            if at < 0:
                continue
            data = line[at + len(key) :]
            if data.startswith(b"#"):
                data = data[2:]  # CAN FD: "##" and the flags nibble
            try:
                payload = bytes.fromhex(data.decode("ascii"))
            except ValueError:
                continue  # not a data frame's payload (a remote frame's "R"): an older one
            if self._take(payload):
                return
