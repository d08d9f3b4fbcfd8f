"""The capture under a flood: the rigbus server's own capture against a capture client.

Starts a ``rig bus`` (its own socket in a temporary directory), floods it with N frames from
one sender as fast as it takes them, and counts what each capture holds afterwards:

- ``server``: the server records (``RigBus.record``), as ``rig launch`` does on rigbus;
- ``client``: another process reads every frame and writes it, as the launcher did before
  (``rig dump -L``, a python-can client like the old ``BusCapture``).

Prints frames captured of those sent, the client's drop count at the server, and the wall
time. Usage: ``.venv/bin/python tools/bench_capture.py [N]`` (default 50000).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can

from rig.bus.interface import RigBus
from rig.bus.spec import RECEIVE_NOTHING
from rig.run.capture import read_capture


def _wait_socket(path: Path, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 20
    while not path.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit("rig bus did not start")
        time.sleep(0.01)


def main() -> int:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 50000
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        os.chmod(root, 0o700)
        sock = root / "bench.sock"
        server = subprocess.Popen(
            [sys.executable, "-m", "rig.cli.main", "bus", "--channel", str(sock), "--quiet"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            _wait_socket(sock, server)
            recorder = RigBus(str(sock), can_filters=RECEIVE_NOTHING)
            out = root / "server.log"
            fd = os.open(out, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            recorder.record(fd, "bench")
            os.close(fd)
            client_log = root / "client.log"
            dump = subprocess.Popen(
                [sys.executable, "-m", "rig.cli.main", "dump", "-L", "--bus", f"rigbus:{sock}"],
                stdout=open(client_log, "wb"), stderr=subprocess.DEVNULL,
            )  # fmt: skip
            tx = RigBus(str(sock), can_filters=RECEIVE_NOTHING)
            probe = can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False)
            while client_log.stat().st_size == 0:  # until rig dump listens
                tx.send(probe)
                time.sleep(0.05)
            t0 = time.perf_counter()
            for i in range(n):
                tx.send(can.Message(arbitration_id=0x123, data=i.to_bytes(4, "little"),
                                    is_extended_id=False), timeout=5.0)  # fmt: skip
            sent_s = time.perf_counter() - t0
            time.sleep(1.0)  # let the client read what it still can
            recorder.stop_recording()
            dump.terminate()
            dump.wait(10)
            server_frames = [m for m in read_capture(out) if m.arbitration_id == 0x123]
            client_frames = client_log.read_text().count(" 123#")
            drops = [ln for ln in client_log.read_text().splitlines() if ln.startswith("DROP")]
            print(f"sent {n} frames in {sent_s:.2f} s ({n / sent_s:.0f} frames/s)")
            print(f"server capture: {len(server_frames)} of {n}")
            print(f"client capture (rig dump -L): {client_frames} of {n};"
                  f" last drop line: {drops[-1] if drops else 'none'}")  # fmt: skip
            recorder.shutdown()
            tx.shutdown()
        finally:
            server.terminate()
            server.wait(10)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
