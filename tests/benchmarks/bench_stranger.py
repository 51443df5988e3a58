"""Benchmark: the RT driver's loop while a stranger on the network does what it may on
loopback (not a test; the hazard log's rows 84 and the residual risk of queries).

    python tests/benchmarks/bench_stranger.py [--seconds 10] [--rounds 2]

One default stack (robot ``benchstr``, no bridge, no AI server, its own ports). In each
phase a client runs goals back and forth in TRAJECTORY while a stranger's two threads, in a
process of their own, do one of:

- nothing (the baseline);
- declare and undeclare subscribers to the RT driver's keys (joint_states, robot_state, its
  diagnostics) as fast as they can;
- the same on another robot's keys (the same CPU and router load, no report due);
- query ``joint_limits`` as fast as they can.

The phases are interleaved, ``--rounds`` times. Per phase: what the stranger did, the RT
diagnostics' period-error p99 (a window of 2000 cycles, published every second: the median
and the worst of the windows wholly inside the phase), the overruns and watchdog trips in it,
and the goals that succeeded.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time

from bench_common import free_port, launch
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import open_session
from plem_runtime.client import RobotClient

ROBOT = "benchstr"

#: The stranger: two threads doing one thing as fast as they can, until stdin closes; prints
#: how many times they did it.
STRANGER = textwrap.dedent("""
    import sys, threading
    from plem_runtime.bus.session import open_session
    endpoint, what, keys_ = sys.argv[1], sys.argv[2], sys.argv[3:]
    session = open_session("client", connect=[endpoint])
    stop, done = threading.Event(), [0, 0]

    def run(i):
        while not stop.is_set():
            for key in keys_:
                if what == "subscribe":
                    session.declare_subscriber(key, lambda s: None).undeclare()
                else:
                    for _ in session.get(key, timeout=1.0):
                        pass
                done[i] += 1
    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    print("ready", flush=True)
    sys.stdin.read()
    stop.set()
    for t in threads:
        t.join()
    session.close()
    print(sum(done), flush=True)
""")


def phases(robot: str) -> dict[str, tuple[str, list[str]] | None]:
    own = [s.format(robot=robot) for s in (keys.JOINT_STATES, keys.ROBOT_STATE,
                                           keys.RT_DIAGNOSTICS)]
    other = [s.format(robot="nobody") for s in (keys.JOINT_STATES, keys.ROBOT_STATE,
                                                keys.RT_DIAGNOSTICS)]
    return {"no stranger": None,
            "subscribers on its keys": ("subscribe", own),
            "subscribers on another robot's keys": ("subscribe", other),
            "queries to joint_limits": ("query", [keys.JOINT_LIMITS.format(robot=robot)])}


class Diagnostics:
    """The RT driver's diagnostics as they arrive, with the time each came."""

    def __init__(self, session, robot: str) -> None:
        self.got: list[tuple[float, m.LoopStats]] = []
        self._sub = session.declare_subscriber(
            keys.RT_DIAGNOSTICS.format(robot=robot),
            lambda s: self.got.append((time.monotonic(),
                                       m.decode(s.payload.to_bytes(), m.LoopStats))))

    def between(self, t0: float, t1: float) -> list[m.LoopStats]:
        return [d for t, d in self.got if t0 <= t <= t1]


def goals(client: RobotClient, stop: threading.Event, results: list) -> None:
    """Goals back and forth on the first joint until ``stop``."""
    names = client.joint_state().name
    start = list(client.joint_state().position)
    k = 0
    while not stop.is_set():
        target = [start[0] + (0.3 if k % 2 == 0 else 0.0)] + start[1:]
        handle = client.move_to(dict(zip(names, target)))
        results.append(handle.accepted and handle.result(timeout=30).error_code == 0)
        k += 1


def phase(name, what, endpoint, client, diag, seconds) -> dict:
    stranger = None
    if what is not None:
        stranger = subprocess.Popen([sys.executable, "-c", STRANGER, endpoint, what[0],
                                     *what[1]], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, text=True)
        stranger.stdout.readline()  # (ready)
    stop, results = threading.Event(), []
    runner = threading.Thread(target=goals, args=(client, stop, results))
    t0 = time.monotonic()
    runner.start()
    time.sleep(seconds)
    stop.set()
    runner.join(60)
    t1 = time.monotonic()
    done = 0
    if stranger is not None:
        out, _ = stranger.communicate(timeout=30)
        done = int(out.split()[-1])
    # windows wholly inside the phase: those published from 2 s after its start
    windows = diag.between(t0 + 2.0, t1)
    p99 = sorted(d.period_error_p99_us for d in windows)
    return {"name": name, "done": done, "rate": done / (t1 - t0),
            "p99_median": p99[len(p99) // 2] if p99 else float("nan"),
            "p99_worst": p99[-1] if p99 else float("nan"),
            "overruns": windows[-1].overruns - windows[0].overruns if windows else 0,
            "trips": windows[-1].watchdog_trips - windows[0].watchdog_trips if windows else 0,
            "goals": f"{sum(results)}/{len(results)}"}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    root = tempfile.mkdtemp(prefix="bench_stranger_")
    proc = launch(root, f"robot_name:={ROBOT}", f"zenoh_listen:={endpoint}",
                  f"bridge_port:={free_port()}", f"ai_port:={free_port()}", "bridge:=false",
                  "ai_server:=false")
    rows = []
    try:
        session = open_session("client", connect=[endpoint])
        diag = Diagnostics(session, ROBOT)
        with RobotClient(ROBOT, connect=[endpoint]) as client:
            assert client.set_mode("TRAJECTORY").accepted
            for r in range(args.rounds):
                for name, what in phases(ROBOT).items():
                    rows.append(phase(name, what, endpoint, client, diag, args.seconds))
                    print_row(r + 1, rows[-1])
            client.set_mode("BRAKED")
        session.close()
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(60)
        shutil.rmtree(root, ignore_errors=True)
    return 0


def print_row(round_: int, row: dict) -> None:
    print(f"round {round_}  {row['name']:<36} {row['done']:>6} done ({row['rate']:6.0f}/s)  "
          f"p99 median {row['p99_median']:6.1f} us, worst {row['p99_worst']:6.1f} us; "
          f"overruns {row['overruns']}, watchdog trips {row['trips']}; goals {row['goals']}",
          flush=True)


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
