"""Screenshot of a run's recording in the real rerun viewer, headless.

    .venv/bin/python tools/screenshot.py RUN_FOLDER OUT.png [--time SECONDS] [--size 1600x900]

Starts the viewer binary shipped in the rerun-sdk wheel (``site-packages/rerun_cli/rerun``) with
``--headless`` on a free loopback port, opens every ``.rrd`` of the run folder, drives it with
``rerun.experimental.ViewerClient`` until the recording has loaded (its timelines stop growing),
optionally moves the time cursor, and saves the screenshot. Needs software Vulkan (Debian
``mesa-vulkan-drivers``, installed by ``tools/setup-system.sh``); the OpenGL backend does not work.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

PROG = "screenshot"


class ScreenshotError(Exception):
    """Something the user can fix; printed without a traceback."""


def viewer_binary() -> Path:
    """The native viewer (the ``rerun`` on PATH is a Python wrapper around it)."""
    try:
        import rerun_cli
    except ImportError as exc:
        raise ScreenshotError(
            "rerun-sdk is not installed in this Python (pip install rerun-sdk)"
        ) from exc
    path = Path(rerun_cli.__file__).resolve().parent / "rerun"
    if not path.is_file() or not os.access(path, os.X_OK):
        raise ScreenshotError(f"the rerun viewer binary {path} is missing or not executable")
    return path


def check_vulkan() -> None:
    """Fail early and clearly when there is no Vulkan driver (the viewer would just hang)."""
    icd_dirs = [Path("/usr/share/vulkan/icd.d"), Path("/etc/vulkan/icd.d")]
    if os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES"):
        return
    if any(d.is_dir() and any(d.glob("*.json")) for d in icd_dirs):
        return
    raise ScreenshotError(
        "no Vulkan driver found (no ICD in /usr/share/vulkan/icd.d): install the software "
        "driver with `sudo apt-get install -y mesa-vulkan-drivers` (tools/setup-system.sh)"
    )


def run_files(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise ScreenshotError(f"{folder} is not a directory")
    files = sorted(folder.glob("*.rrd"))
    if not files:
        raise ScreenshotError(f"{folder} holds no .rrd files (was the run recorded with rerun?)")
    return files


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def headless_viewer(size: str, log_path: Path) -> Iterator[tuple[subprocess.Popen[bytes], int]]:
    """Start the headless viewer on a free port; stop it (only it) on exit."""
    port = free_port()
    cache = Path(tempfile.mkdtemp(prefix="canrig-mesa-"))
    env = dict(os.environ)
    env.update(RUST_LOG="error", MESA_SHADER_CACHE_DIR=str(cache), WGPU_BACKEND="vulkan")
    cmd = [
        str(viewer_binary()),
        "--headless",
        "--hide-welcome-screen",
        "--bind",
        "127.0.0.1",
        "--port",
        str(port),
        "--window-size",
        size,
    ]
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        yield proc, port
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        shutil.rmtree(cache, ignore_errors=True)


def connect(port: int, proc: subprocess.Popen[bytes], timeout: float) -> object:
    from rerun.experimental import ViewerClient

    url = f"rerun+http://127.0.0.1:{port}/proxy"
    deadline = time.monotonic() + timeout
    last: Exception | None = None
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ScreenshotError(f"the viewer exited with status {proc.returncode} at start")
        try:
            client = ViewerClient.connect(url)
            client.get_state()
            return client
        except Exception as exc:  # not listening yet
            last = exc
            time.sleep(0.2)
    raise ScreenshotError(f"the viewer did not answer on {url} within {timeout:.0f} s: {last}")


def wait_loaded(client: object, timeout: float) -> tuple[str | None, int | None]:
    """Poll until a recording is active, nothing is loading, and its timelines stop changing.

    Returns the sim_time range end (ns) if the recording has that timeline."""
    from rerun.experimental import ViewerClient

    assert isinstance(client, ViewerClient)
    deadline = time.monotonic() + timeout
    previous: object = None
    stable = 0
    while time.monotonic() < deadline:
        state = client.get_state()
        rec = next((r for r in state.recordings if r.store_id == state.active_recording), None)
        if rec is not None and not state.loading and rec.timelines and state.views:
            key = [(t.name, t.start, t.end) for t in rec.timelines]
            stable = stable + 1 if key == previous else 0
            previous = key
            if stable >= 3:
                for view in state.views:
                    for report in view.reports:
                        print(
                            f"{PROG}: view {view.name!r}: {report.severity}: {report.summary}",
                            file=sys.stderr,
                        )
                sim = next((t for t in rec.timelines if t.name == "sim_time"), None)
                return (sim.name, sim.end) if sim is not None else (None, None)
        time.sleep(0.3)
    raise ScreenshotError(f"the recording did not finish loading within {timeout:.0f} s")


def screenshot(
    folder: Path,
    out: Path,
    *,
    at_time: float | None = None,
    size: str = "1600x900",
    timeout: float = 60.0,
    settle: float = 1.0,
) -> Path:
    """Open the run's .rrd files in a headless viewer and save a PNG of the whole window."""
    from rerun.experimental import ViewerClient

    files = run_files(folder)
    check_vulkan()
    out = out.resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists():
        out.unlink()
    log_path = out.with_suffix(".viewer.log")
    with headless_viewer(size, log_path) as (proc, port):
        client = connect(port, proc, timeout)
        assert isinstance(client, ViewerClient)
        client.open([str(f.resolve()) for f in files])
        timeline, end = wait_loaded(client, timeout)
        if timeline is not None:
            if at_time is not None:
                client.set_time(timeline, duration=at_time, play_state="paused")
            elif end is not None:
                client.set_time(timeline, duration=end * 1e-9, play_state="paused")
        time.sleep(settle)  # let a few frames paint with the cursor in place
        client.save_screenshot(str(out))
        for _ in range(50):
            if out.is_file() and out.stat().st_size > 0:
                break
            time.sleep(0.1)
    if not out.is_file():
        raise ScreenshotError(f"the viewer did not write {out}; see {log_path}")
    if log_path.is_file() and log_path.stat().st_size == 0:
        log_path.unlink()
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("run_folder", type=Path, help="run folder holding plant.rrd / ecu.rrd")
    parser.add_argument("out", type=Path, help="PNG to write")
    parser.add_argument(
        "--time", type=float, default=None, help="sim_time cursor, s (default: end)"
    )
    parser.add_argument("--size", default="1600x900", help="window size WxH")
    parser.add_argument(
        "--timeout", type=float, default=60.0, help="seconds to wait for the viewer"
    )
    args = parser.parse_args(argv)
    try:
        path = screenshot(
            args.run_folder, args.out, at_time=args.time, size=args.size, timeout=args.timeout
        )
    except ScreenshotError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
