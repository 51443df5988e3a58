"""Benchmark: plem-launch to all components ready, and shutdown to everything gone.

    python tests/benchmarks/bench_launch.py [runs]

Three ways to start, interleaved run by run: the default (start:=parallel with the fork
server), fork_server:=false (each component a fresh interpreter) and start:=ordered
fork_server:=false (one after another, as before issue 20). Beside them, in the same run, a
baseline: the same number of bare Python processes that each `import zenoh`, open a client
session to a router and declare a liveliness token, measured from spawn to the last token.
Targets: ready within 2x the baseline; shutdown under 0.5 s.

Each component's start-up is broken down with PLEM_STARTUP_TIMES=1 (bus.session.STARTUP):
from the supervisor's spawn to run_node (interpreter and imports; with the fork server,
also the wait for its imports), to the Zenoh session open, and to the liveliness token.
"""

from __future__ import annotations

import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time

BARE = """
import sys, zenoh, json, time
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
c.insert_json5("transport/shared_memory/enabled", "false")
s = zenoh.open(c)
t = s.liveliness().declare_token(f"bench/alive/{sys.argv[2]}")
time.sleep(30)
"""


def baseline(n: int, port: int) -> float:
    from plem_runtime.bus.session import open_session

    router = f"tcp/127.0.0.1:{port}"
    session = open_session("router", listen=[router])
    seen = set()
    sub = session.liveliness().declare_subscriber("bench/alive/*",
                                                  lambda s: seen.add(str(s.key_expr)))
    t0 = time.monotonic()
    procs = [subprocess.Popen([sys.executable, "-c", BARE, router, str(i)]) for i in range(n)]
    while len(seen) < n:
        time.sleep(0.001)
    elapsed = time.monotonic() - t0
    for p in procs:
        p.kill()
        p.wait()
    sub.undeclare()
    session.close()
    return elapsed


STARTUP = re.compile(r"^\[(\w+)\] INFO: startup: (.*)$")


def launch_once(port: int, root: str, *extra: str) -> tuple[float, float, int, dict]:
    env = dict(os.environ, PLEM_LAUNCH_ROOT=root, PLEM_STARTUP_TIMES="1")
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "plem_runtime.cli.launch_command",
                             f"zenoh_listen:=tcp/127.0.0.1:{port}", *extra],
                            stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)
    ready = None
    components = 0
    phases: dict[str, dict[str, float]] = {}
    for line in proc.stdout:
        if "started, pid" in line:
            components += 1
        found = STARTUP.match(line.rstrip())
        if found:
            phases[found[1]] = {k: float(v) for k, v in
                                re.findall(r"(\w+) \+(\d+) ms", found[2])}
        if "all components running" in line:
            ready = time.monotonic() - t0
            break
    t1 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    rest, _ = proc.communicate(timeout=30)
    for line in rest.splitlines():  # a token's line may follow "all components running"
        found = STARTUP.match(line)
        if found:
            phases[found[1]] = {k: float(v) for k, v in
                                re.findall(r"(\w+) \+(\d+) ms", found[2])}
    while any(root in open(f"/proc/{p}/cmdline", "rb").read().decode(errors="replace")
              for p in os.listdir("/proc") if p.isdigit() and _readable(p)):
        time.sleep(0.001)
    return ready, time.monotonic() - t1, components, phases


def _readable(pid: str) -> bool:
    try:
        open(f"/proc/{pid}/cmdline", "rb").close()
        return True
    except OSError:
        return False


CONFIGS = {
    "default (start:=parallel, fork server)": (),
    "fork_server:=false": ("fork_server:=false",),
    "start:=ordered fork_server:=false": ("start:=ordered", "fork_server:=false"),
}


def main() -> int:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    port = 17300 + os.getpid() % 500
    results: dict[str, list] = {name: [] for name in CONFIGS}
    with tempfile.TemporaryDirectory() as root:
        for _ in range(runs):  # interleaved: every way sees the same machine
            for name, extra in CONFIGS.items():
                results[name].append(launch_once(port, root, *extra))
    n = results[next(iter(CONFIGS))][0][2]
    bases = [baseline(n, port + 1) for _ in range(runs)]
    b = statistics.median(bases)
    print(f"baseline ({n} bare processes: import zenoh, open, declare a token): median "
          f"{b * 1000:.0f} ms")
    for name, rows in results.items():
        readies, downs = [r[0] for r in rows], [r[1] for r in rows]
        r, d = statistics.median(readies), statistics.median(downs)
        print(f"plem-launch {name} (default robot, {n} components) to all ready: "
              f"median {r * 1000:.0f} ms, max {max(readies) * 1000:.0f} ms; {r / b:.1f}x the "
              f"baseline (target 2x)")
        print(f"  shutdown to every process gone: median {d * 1000:.0f} ms, max "
              f"{max(downs) * 1000:.0f} ms (target < 500 ms)")
        print("  median ms after the spawn: run_node / Zenoh open / opened / token")
        for comp in dict.fromkeys(c for row in rows for c in row[3]):
            cols = []
            for phase in ("main", "open", "opened", "token"):
                vals = [row[3][comp][phase] for row in rows
                        if phase in row[3].get(comp, {})]
                cols.append(f"{statistics.median(vals):5.0f}" if vals else "    -")
            print(f"    {comp:<22} {' / '.join(cols)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
