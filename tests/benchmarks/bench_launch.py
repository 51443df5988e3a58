"""Benchmark: plem-launch to all components ready, and shutdown to everything gone.

    python tests/benchmarks/bench_launch.py [runs]

Every row is measured once per run, interleaved run by run, so that each sees the same
machine: plem-launch's default (start:=parallel with the fork server) with the description
cache warm (a relaunch of the unchanged package: a hit) and cold (a new launch root: a miss,
xacro and the checks run), fork_server:=false (each
component a fresh interpreter), start:=ordered fork_server:=false (one after another, as
before issue 20); and two baselines: the same number of bare Python processes that each
`import zenoh`, open a client session to a router and declare a liveliness token (spawn to
the last token), and dora-rs (``pip install 'plem-runtime[bench]'``: the `dora` CLI and its
Python API) with its daemon warm, from `dora start` to 6 Python nodes that each import numpy
and construct ``dora.Node()`` (the row says so and is skipped when dora is not installed).
The plem-launch processes run with bytecode written and read (a pip install compiles it;
PYTHONDONTWRITEBYTECODE=1 with an editable install compiles every module at every start),
after one launch that writes it. PLEM_BENCH_BASE_PYTHON=<another checkout's venv python>
adds its default launch as a row (before beside after). Targets: ready within 2x the bare baseline and within 0.7x
dora-rs; shutdown under 0.5 s.

Each component's start-up is broken down with PLEM_STARTUP_TIMES=1 (bus.session.STARTUP):
from the supervisor's spawn to run_node (interpreter and imports; with the fork server,
also the wait for its imports), to the Zenoh session open, and to the liveliness token.
"""

from __future__ import annotations

import os
import re
import shutil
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


def launch_once(port: int, root: str, *extra: str, bytecode: bool = True,
                python: str = sys.executable) -> tuple[float, float, int, dict]:
    env = dict(os.environ, PLEM_LAUNCH_ROOT=root, PLEM_STARTUP_TIMES="1")
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if not bytecode:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    if python != sys.executable:  # another checkout's: its bytecode kept out of it
        env["PYTHONPYCACHEPREFIX"] = os.path.join(root, "pycache")
    os.makedirs(root, exist_ok=True)
    t0 = time.monotonic()
    proc = subprocess.Popen([python, "-m", "plem_runtime.cli.launch_command",
                             f"zenoh_listen:=tcp/127.0.0.1:{port}",
                             f"robot_name:=bench{os.getpid()}", *extra],  # not another's
                            stdout=subprocess.PIPE, cwd=root,  # not this checkout's code
                            stderr=subprocess.STDOUT, text=True, env=env)
    ready = None
    components = 0
    phases: dict[str, dict[str, float]] = {}
    for line in proc.stdout:
        if "-> starting (launch)" in line and "first_spawn" not in phases:
            phases["first_spawn"] = {"at": time.monotonic() - t0}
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


DORA_NODE = """
import os, time
import numpy  # noqa: F401  (each peer node imports numpy, as the issue measured)
from dora import Node

node = Node()
at = repr(time.monotonic())
path = os.path.join(os.environ["BENCH_READY"], os.environ["BENCH_NAME"])
with open(path + ".tmp", "w") as f:
    f.write(at)
os.rename(path + ".tmp", path)  # whole when seen
for event in node:
    if event["type"] == "STOP":
        break
"""


class Dora:
    """dora-rs with its coordinator and daemon up (``dora up``, warm), a dataflow of ``n``
    Python nodes in a folder of its own."""

    def __init__(self, folder: str, n: int) -> None:
        self.folder, self.n = folder, n
        self.ready = os.path.join(folder, "ready")
        os.makedirs(self.ready)
        with open(os.path.join(folder, "node.py"), "w") as f:
            f.write(DORA_NODE)
        with open(os.path.join(folder, "dataflow.yml"), "w") as f:
            f.write("nodes:\n" + "".join(
                f"  - id: n{i}\n    path: node.py\n    inputs:\n"
                f"      tick: dora/timer/secs/1\n    env:\n      BENCH_NAME: n{i}\n"
                f"      BENCH_READY: {self.ready}\n" for i in range(n)))
        bindir = os.path.dirname(sys.executable)  # the nodes run this interpreter
        self.env = dict(os.environ, PATH=f"{bindir}:{os.environ.get('PATH', '')}")
        self.cli = shutil.which("dora", path=self.env["PATH"])
        subprocess.run([self.cli, "up"], cwd=folder, env=self.env, check=True,
                       capture_output=True, timeout=60)

    @staticmethod
    def missing() -> str | None:
        """Why the dora-rs row cannot run, or None."""
        import importlib.util

        path = f"{os.path.dirname(sys.executable)}:{os.environ.get('PATH', '')}"
        if importlib.util.find_spec("dora") is None or shutil.which("dora", path=path) is None:
            return "dora-rs is not installed (pip install 'plem-runtime[bench]': dora-rs " \
                   "and dora-rs-cli)"
        return None

    def once(self) -> float:
        for name in os.listdir(self.ready):
            os.unlink(os.path.join(self.ready, name))
        t0 = time.monotonic()
        subprocess.run([self.cli, "start", "dataflow.yml", "--detach"], cwd=self.folder,
                       env=self.env, check=True, capture_output=True, timeout=60)
        while len([f for f in os.listdir(self.ready) if not f.endswith(".tmp")]) < self.n:
            time.sleep(0.001)
        stamps = []
        for name in os.listdir(self.ready):
            with open(os.path.join(self.ready, name)) as f:
                stamps.append(float(f.read()))
        subprocess.run([self.cli, "stop", "--all"], cwd=self.folder, env=self.env,
                       capture_output=True, timeout=60)
        while any(self.folder in open(f"/proc/{p}/cmdline", "rb").read().decode(
                errors="replace") for p in os.listdir("/proc") if p.isdigit() and
                _readable(p) and p != str(os.getpid())):
            time.sleep(0.005)
        return max(stamps) - t0

    def close(self) -> None:
        subprocess.run([self.cli, "destroy"], cwd=self.folder, env=self.env,
                       capture_output=True, timeout=60)


#: The plem-launch rows: (arguments, the launch root's kind, bytecode).
CONFIGS = {
    "default, description cache warm (hit)": ((), "warm", True),
    "default, description cache cold (miss)": ((), "cold", True),
    "fork_server:=false": (("fork_server:=false",), "warm", True),
    "start:=ordered fork_server:=false": (("start:=ordered", "fork_server:=false"), "warm",
                                          True),
}
DORA_ROW = "dora-rs 1.1.0, daemon warm, dora start to 6 Python nodes"
#: PLEM_BENCH_BASE_PYTHON=<another checkout's venv python>: its default launch as a row too
#: (before beside after, interleaved).
BASE_PYTHON = os.environ.get("PLEM_BENCH_BASE_PYTHON")
if BASE_PYTHON:
    CONFIGS["default, the base checkout (PLEM_BENCH_BASE_PYTHON)"] = ((), "base", True)
BARE_ROW = "bare Zenoh processes"


def _load() -> str:
    try:
        a, b = os.getloadavg()[:2]
        return f"load average {a:.2f} (1 min), {b:.2f} (5 min), {os.cpu_count()} cores"
    except OSError:
        return "load unknown"


def _run_all(runs: int, port: int, work: str) -> tuple[dict, int]:
    warm = os.path.join(work, "warm")
    os.makedirs(warm)
    first = launch_once(port, warm)  # writes the bytecode, warms the cache
    n = first[2]
    base = os.path.join(work, "base")
    if BASE_PYTHON:
        os.makedirs(base)
        launch_once(port, base, python=BASE_PYTHON)
    results: dict[str, list] = {name: [] for name in (*CONFIGS, BARE_ROW, DORA_ROW)}
    why = Dora.missing()
    dora = None if why else Dora(os.path.join(work, "dora"), n)
    try:
        if dora is not None:
            dora.once()  # its own first start: its bytecode, its daemon's caches
        for run in range(runs):
            for name, (extra, kind, bytecode) in CONFIGS.items():
                root = {"warm": warm, "base": base}.get(kind, os.path.join(work, f"cold{run}"))
                results[name].append(launch_once(
                    port, root, *extra, bytecode=bytecode,
                    python=BASE_PYTHON if kind == "base" else sys.executable))
            results[BARE_ROW].append(baseline(n, port + 1))
            if dora is not None:
                results[DORA_ROW].append(dora.once())
    finally:
        if dora is not None:
            dora.close()
    if why:
        results[DORA_ROW] = why
    return results, n


def _figures(values: list[float]) -> str:
    return (f"median {statistics.median(values) * 1000:.0f} ms, range "
            f"{min(values) * 1000:.0f}-{max(values) * 1000:.0f} ms, n={len(values)}")


def main() -> int:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    port = 17300 + os.getpid() % 500
    print(f"before: {_load()}")
    with tempfile.TemporaryDirectory() as work:
        results, n = _run_all(runs, port, work)
    print(f"after: {_load()}")
    b = statistics.median(results[BARE_ROW])
    print(f"baseline, {n} {BARE_ROW} (import zenoh, open, declare a token): "
          f"{_figures(results[BARE_ROW])}")
    dora = results[DORA_ROW]
    if isinstance(dora, str):
        print(f"{DORA_ROW}: skipped: {dora}")
        d = None
    else:
        d = statistics.median(dora)
        print(f"{DORA_ROW}: {_figures(dora)}")
    for name in CONFIGS:
        rows = results[name]
        readies, downs = [r[0] for r in rows], [r[1] for r in rows]
        r = statistics.median(readies)
        peer = f"; {r / d:.2f}x dora-rs (target 0.7x)" if d else ""
        print(f"plem-launch {name} (default robot, {n} components) to all ready: "
              f"{_figures(readies)}; {r / b:.1f}x the bare baseline (target 2x){peer}")
        pre = [row[3]["first_spawn"]["at"] for row in rows if "first_spawn" in row[3]]
        if pre:
            print(f"  plem-launch itself before the first spawn (imports, resolve, router): "
                  f"{_figures(pre)}")
        own = [row[3]["plem_launch"] for row in rows if "plem_launch" in row[3]]
        if own:  # from its start: the fork servers started, imports, resolve, router
            print("  plem-launch's phases, median ms from its start: " + ", ".join(
                f"{k} {statistics.median(p.get(k, 0) for p in own):.0f}" for k in own[0]))
        print(f"  shutdown to every process gone: {_figures(downs)} (target < 500 ms)")
        print("  median ms after the spawn: run_node / Zenoh open / opened / token")
        for comp in dict.fromkeys(c for row in rows for c in row[3]
                                  if c not in ("first_spawn", "plem_launch")):
            cols = []
            for phase in ("main", "open", "opened", "token"):
                vals = [row[3][comp][phase] for row in rows
                        if phase in row[3].get(comp, {})]
                cols.append(f"{statistics.median(vals):5.0f}" if vals else "    -")
            print(f"    {comp:<22} {' / '.join(cols)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
