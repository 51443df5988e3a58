"""What the benchmark scripts share (they run as scripts: this folder is on sys.path)."""

from __future__ import annotations

import os
import socket


def free_port() -> int:
    """A loopback port nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    """User plus system CPU time of a process so far, in s (from /proc)."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pids(*fragments: str) -> list[int]:
    """Pids of the processes whose command line contains every fragment."""
    out = []
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                cmd = open(f"/proc/{p}/cmdline", "rb").read().decode(errors="replace")
            except OSError:
                continue
            if all(f in cmd for f in fragments):
                out.append(int(p))
    return out


def launch(root: str, *args: str, bringup: str | None = None, lines: list | None = None):
    """plem-launch ARGS as a process (its launch folder under ``root``), once all its
    components run; its output is drained in the background (into ``lines`` when given).
    ``bringup``: the arguments of a ``Bringup(...)`` for the default robot, written as a
    launch file in ``root``."""
    import subprocess
    import sys
    import threading

    if bringup is not None:
        path = os.path.join(root, "bench.launch.py")
        with open(path, "w") as f:
            f.write("from plem_runtime.launch import Bringup\n"
                    f"def generate_bringup():\n    return Bringup({bringup})\n")
        args = ("wim_description", path, *args)

    proc = subprocess.Popen(
        [sys.executable, "-m", "plem_runtime.cli.launch_command", *args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=dict(os.environ, PLEM_LAUNCH_ROOT=root))
    kept = lines if lines is not None else []
    for line in proc.stdout:
        kept.append(line.rstrip("\n"))
        if "all components running" in line:
            break

    def drain() -> None:
        for line in proc.stdout:
            if lines is not None:
                lines.append(line.rstrip("\n"))
    threading.Thread(target=drain, daemon=True).start()
    return proc
