"""What plem-launch keeps per component restart: its RSS and its Python heap across restarts.

    python tests/soak/restart_growth.py                  # 300 restarts of a crasher
    python tests/soak/restart_growth.py --restarts 600 --top 20

A diagnostic, not part of the test suite (the soak's 1.5 MB/min under 44 restarts, issue 31,
in a form that takes a few minutes and does not depend on the machine's speed). It launches
one component of its own, ``crasher``: it opens its Zenoh session, declares its liveliness
token, prints a few lines, and SIGKILLs itself 0.2 s later; its policy restarts it always,
after 0.05 s. plem-launch runs with PLEM_TRACEMALLOC (plem_runtime.cli.launch_command), and
this script asks it for a heap snapshot (SIGUSR2) after the first ``--warmup`` restarts and
at the end. It prints plem-launch's RSS and thread count against the restart count, and the
heap's growth between the two snapshots by allocation site, per 100 restarts.

Measured (issue 31): restarts alone keep nothing: 300 restarts, RSS flat after the first
snapshot (74.0 MB from restart 60 to 300), threads 15, fds 25, the heap -52 KiB per 100
restarts. The soak's growth was the policy's goals (tests/test_bus_per_goal_keys.py).
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

CRASHER = '''
import os
import signal
import sys

from plem_runtime.bus import keys
from plem_runtime.bus.session import Bus
from plem_runtime.launch.node_runtime import run_node


def work(ctx):
    with Bus.for_plan(ctx.plan, "crasher") as bus:
        bus.token(keys.ALIVE, component="crasher")
        for i in range(5):
            print(f"crasher line {i}", flush=True)
        ctx.stop.wait(0.2)
        os.kill(os.getpid(), signal.SIGKILL)
    return 0


sys.exit(run_node("crasher", None, work))
'''

LAUNCH = '''
from plem_runtime.launch import Bringup, Component


def generate_bringup():
    crasher = Component("crasher", node="restart_growth_crasher", summary="crashes",
                        restart={"mode": "always", "max_restarts": 1000000, "window": 1.0,
                                 "backoff_initial": 0.05, "backoff_max": 0.05})
    return Bringup(description_package="wim_description", components=(crasher,))
'''


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def proc_status(pid: int) -> dict[str, int]:
    found = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "Threads"):
            found[key] = int(value.split()[0])
    return found


def fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--restarts", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=30)
    parser.add_argument("--top", type=int, default=12)
    parser.add_argument("--no-trace", action="store_true",
                        help="RSS only, without tracemalloc (its own cost left out)")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="plem_restart_growth_"))
    (work / "site").mkdir()
    (work / "site" / "restart_growth_crasher.py").write_text(CRASHER)
    (work / "crasher.launch.py").write_text(LAUNCH)
    env = dict(os.environ, PLEM_LAUNCH_ROOT=str(work / "launches"),
               PYTHONPATH=os.pathsep.join([str(work / "site"),
                                           *filter(None, [os.environ.get("PYTHONPATH")])]))
    if not args.no_trace:
        env["PLEM_TRACEMALLOC"] = str(work / "heap")
    proc = subprocess.Popen(
        [sys.executable, "-m", "plem_runtime.cli.launch_command", str(work / "crasher.launch.py"),
         f"zenoh_listen:=tcp/127.0.0.1:{free_port()}", f"robot_name:=growth{os.getpid()}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    started = 0
    rows: list[tuple[int, dict, int]] = []
    snapshots: list[tuple[int, Path]] = []
    try:
        for line in proc.stdout:
            if "crasher: started, pid" not in line:
                if "Traceback" in line or "ERROR" in line:
                    print(line.rstrip())
                continue
            started += 1
            restarts = started - 1
            if restarts % 10 == 0:
                rows.append((restarts, proc_status(proc.pid), fds(proc.pid)))
            if not args.no_trace and restarts in (args.warmup, args.restarts):
                n = len(snapshots) + 1
                proc.send_signal(signal.SIGUSR2)
                path = Path(f"{work / 'heap'}.{n}")
                deadline = time.monotonic() + 60
                while not path.exists() and time.monotonic() < deadline:
                    time.sleep(0.1)
                time.sleep(1.0)  # the dump is written whole
                snapshots.append((restarts, path))
            if restarts >= args.restarts:
                break
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
    print("restarts  RSS (MB)  threads  fds")
    for restarts, st, n in rows:
        print(f"{restarts:8d}  {st.get('VmRSS', 0) / 1024:8.1f}  {st.get('Threads', 0):7d}"
              f"  {n:3d}")
    after = [(r, st) for r, st, _ in rows if r >= args.warmup]
    if len(after) >= 2:
        (r0, s0), (r1, s1) = after[0], after[-1]
        print(f"RSS growth after {r0} restarts: "
              f"{(s1['VmRSS'] - s0['VmRSS']) / 1024 / (r1 - r0) * 100:+.2f} MB per 100 "
              f"restarts ({r0} -> {r1})")
    if len(snapshots) == 2:
        (r0, p0), (r1, p1) = snapshots
        a, b = tracemalloc.Snapshot.load(str(p0)), tracemalloc.Snapshot.load(str(p1))
        total = sum(s.size_diff for s in b.compare_to(a, "filename"))
        print(f"Python heap growth {r0} -> {r1} restarts: {total / 1024:+.1f} KiB "
              f"({total / 1024 / (r1 - r0) * 100:+.1f} KiB per 100 restarts); by site:")
        for stat in b.compare_to(a, "traceback")[:args.top]:
            print(f"  {stat.size_diff / 1024:+8.1f} KiB {stat.count_diff:+6d} blocks")
            for frame in stat.traceback.format()[-6:]:
                print("      " + frame.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
