"""PID 1 of the canrig UML guest (started by guest-init.sh; see uml.py).

Mounts the pseudo file systems and the read-write host paths, loads the CAN modules with
``finit_module`` (there is no kmod in the guest), brings up ``lo`` and ``vcan0`` (CAN FD MTU),
runs the command of the spec with its cwd and environment, reports its exit status on the
console and in the spec's status file, and powers the guest off. Standard library only.
"""

from __future__ import annotations

import ctypes
import json
import os
import subprocess
import sys
import time

SYS_FINIT_MODULE = 313  # x86-64
MODULE_INIT_COMPRESSED_FILE = 4
LINUX_REBOOT_CMD_POWER_OFF = 0x4321FEDC
MS_NOSUID, MS_NODEV, MS_NOEXEC = 2, 4, 8

libc = ctypes.CDLL(None, use_errno=True)
libc.mount.argtypes = [
    ctypes.c_char_p,
    ctypes.c_char_p,
    ctypes.c_char_p,
    ctypes.c_ulong,
    ctypes.c_char_p,
]
libc.syscall.restype = ctypes.c_long


def say(msg: str) -> None:
    os.write(1, f"canrig-uml: {msg}\n".encode())


def mount(src: str, target: str, fstype: str, flags: int = 0, data: str = "") -> None:
    os.makedirs(target, exist_ok=True)
    if libc.mount(src.encode(), target.encode(), fstype.encode(), flags, data.encode()) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"mount -t {fstype} {src} {target} ({data}): {os.strerror(err)}")


def load_module(path: str) -> None:
    flags = MODULE_INIT_COMPRESSED_FILE if not path.endswith(".ko") else 0
    fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    try:
        if libc.syscall(SYS_FINIT_MODULE, fd, b"", flags) != 0:
            err = ctypes.get_errno()
            if err != 17:  # EEXIST: already loaded / built in
                raise OSError(err, f"finit_module {path}: {os.strerror(err)}")
    finally:
        os.close(fd)


def ip(*args: str, env: dict[str, str]) -> None:
    p = subprocess.run(
        ["ip", *args], env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True
    )
    if p.returncode != 0:
        raise RuntimeError(
            f"ip {' '.join(args)} failed ({p.returncode}): {(p.stdout + p.stderr).strip()}"
        )


def power_off() -> None:
    os.sync()
    libc.reboot(LINUX_REBOOT_CMD_POWER_OFF)
    try:  # fallback
        with open("/proc/sysrq-trigger", "w") as f:
            f.write("o")
    except OSError:
        pass
    time.sleep(60)
    os._exit(1)


def uptime() -> float:
    try:
        with open("/proc/uptime") as f:
            return float(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return -1.0


def setup(spec: dict) -> None:
    mount("sysfs", "/sys", "sysfs", MS_NOSUID | MS_NODEV | MS_NOEXEC)
    try:
        mount("devtmpfs", "/dev", "devtmpfs", MS_NOSUID, "mode=0755")
    except OSError:
        pass  # keep the host's /dev nodes seen through hostfs
    mount("tmpfs", "/dev/shm", "tmpfs", MS_NOSUID | MS_NODEV, "mode=1777")
    mount("devpts", "/dev/pts", "devpts", MS_NOSUID | MS_NOEXEC, "gid=5,mode=620,ptmxmode=666")
    mount("tmpfs", "/run", "tmpfs", MS_NOSUID | MS_NODEV, "mode=0755")
    mount("tmpfs", "/tmp", "tmpfs", MS_NOSUID | MS_NODEV, "mode=1777")
    for path in spec["rw"]:
        mount("none", path, "hostfs", 0, path)
    for mod in spec["modules"]:
        load_module(mod)
    env = {"PATH": "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin", "LC_ALL": "C"}
    ip("link", "set", "lo", "up", env=env)
    ip("link", "add", "dev", "vcan0", "type", "vcan", env=env)
    ip("link", "set", "vcan0", "mtu", "72", env=env)
    ip("link", "set", "up", "vcan0", env=env)


def main() -> None:
    status = 125
    spec: dict = {}
    t_init = -1.0
    try:
        with open(os.environ["CANRIG_UML_SPEC"]) as f:
            spec = json.load(f)
        mount("proc", "/proc", "proc", MS_NOSUID | MS_NODEV | MS_NOEXEC)
        t_init = uptime()
        setup(spec)
        say(
            f"guest up at {uptime():.2f} s guest uptime (PID 1 at {t_init:.2f} s; "
            f"kernel {os.uname().release}; vcan0 mtu 72)"
        )
        pipe = not spec.get("console_is_tty", False)
        proc = subprocess.Popen(
            spec["cmd"],
            cwd=spec["cwd"],
            env=spec["env"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE if pipe else None,
            stderr=subprocess.STDOUT if pipe else None,
        )
        if pipe:
            assert proc.stdout is not None
            while True:
                chunk = proc.stdout.read1(65536)  # type: ignore[attr-defined]
                if not chunk:
                    break
                os.write(1, chunk)
        rc = proc.wait()
        status = rc if rc >= 0 else 128 - rc
    except BaseException as exc:  # noqa: BLE001 - PID 1 must never die
        say(f"guest error: {type(exc).__name__}: {exc}")
        status = 125
    try:
        if spec.get("status_file"):
            with open(spec["status_file"], "w") as f:
                f.write(f"{status}\n")
    except OSError as exc:
        say(f"cannot write status file: {exc}")
    say(f"exit status {status}")
    power_off()


if __name__ == "__main__":
    try:
        main()
    finally:
        power_off()
        sys.exit(1)
