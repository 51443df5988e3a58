"""Benchmark: the RT driver's loop beside the workload a robot PC carries, for each RT timing
choice (not a test).

    python tests/benchmarks/bench_rt_workload.py [--seconds 20] [--row NAME ...]

The workload: one CPU-bound Python process per core (os.cpu_count()) at normal priority, and
a 30 Hz camera stand-in: a process publishing a 224x224x3 uint8 frame (a SensorSample on
``plem/<robot>/sensors/bench_camera``) over Zenoh, and a second session in it subscribing, so
that every frame crosses the router in plem-launch as a vision model's would.

Rows, in one run: the default stack (robot ``benchwl``, BRAKED, its own ports) without the
workload (timing auto); the bare 1 kHz loop of bench_idle.py (sleep timing, SCHED_FIFO 80,
no work) beside the workload; then the default stack beside the workload with the RT driver's
``timing`` sleep, hybrid, adaptive, auto, and auto with the loop pinned (``cpu: 1``).

Per row: the period error's p50 and p99 as the RT driver's diagnostics report them (a window
of the last 2000 cycles, published every second): the median and the worst over the windows
of the measurement; the max and the overruns (periods over 1.5x nominal) over the measured
cycles; what ``realtime`` reported (sched, cpu, timing); the RT driver's CPU; the frames a
second that reached the subscriber. The first 3 s of every row, with the workload already
running, are left out.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from array import array
from pathlib import Path

from bench_common import cpu_seconds, free_port, launch, pids
from plem_runtime.percentiles import percentile, percentiles

ROBOT = "benchwl"
SETTLE = 3.0  # s after the workload starts before measuring (the diagnostics' 2 s window)
WINDOW, STEP = 2000, 1000  # cycles: the RT driver's percentile window, and its 1 s step

#: bench_idle.py's bare loop (the same settings), measuring after ``settle`` s: every period
#: error to a file, the overruns counted by the timer.
BARE = textwrap.dedent("""
    import json, sys, time
    from array import array
    from plem_runtime.rt.loop_timer import LoopTimer, apply_realtime
    seconds, settle, out = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
    got = apply_realtime(80, True, None)
    t = LoopTimer(1000, mode="sleep", keep_all=True)
    t.start()
    end = time.monotonic() + settle
    while time.monotonic() < end:
        t.wait()
    t.overruns, t.all_errors = 0, array("f")
    c0, w0 = time.process_time(), time.monotonic()
    while time.monotonic() < w0 + seconds:
        t.wait()
    with open(out, "wb") as f:
        t.all_errors.tofile(f)
    got["timing"] = "sleep (bare loop)"
    print(json.dumps({"overruns": t.overruns, "realtime": got,
                      "cpu": (time.process_time() - c0) / (time.monotonic() - w0)}))
""")

#: The camera stand-in: 30 Hz frames on absolute deadlines, and a subscriber that counts them.
CAMERA = textwrap.dedent("""
    import signal, sys, time
    import zenoh
    from plem_runtime.bus import keys
    from plem_runtime.bus import messages as m
    from plem_runtime.bus.session import open_session
    endpoint, robot = sys.argv[1], sys.argv[2]
    key = keys.SENSOR.format(robot=robot, name="bench_camera")
    pub_session = open_session("client", connect=[endpoint])
    sub_session = open_session("client", connect=[endpoint])
    got = [0]
    sub = sub_session.declare_subscriber(key, lambda s: got.__setitem__(0, got[0] + 1))
    pub = pub_session.declare_publisher(key, encoding=zenoh.Encoding(m.MSGPACK),
                                        congestion_control=zenoh.CongestionControl.DROP)
    frame = bytearray(224 * 224 * 3)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    sent, t0 = 0, time.monotonic()
    while not stop:
        frame[sent % len(frame)] = sent % 256  # a frame that changes
        pub.put(m.encode(m.SensorSample(stamp=time.time(), data=m.Array(
            dtype="|u1", shape=[224, 224, 3], data=bytes(frame))), m.MSGPACK))
        sent += 1
        delay = t0 + sent / 30.0 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    dt = time.monotonic() - t0
    sub.undeclare()
    pub.undeclare()
    pub_session.close()
    sub_session.close()
    print(sent / dt, got[0] / dt)
""")

BURNER = "while True: pass"

ROWS = {  # name: (workload, RT driver parameters or None for the bare loop)
    "stack, no workload": (False, {"timing": "auto"}),
    "bare loop": (True, None),
    "sleep": (True, {"timing": "sleep"}),
    "hybrid": (True, {"timing": "hybrid"}),
    "adaptive": (True, {"timing": "adaptive"}),
    "auto": (True, {"timing": "auto"}),
    "auto, cpu: 1": (True, {"timing": "auto", "cpu": 1}),
}


class Workload:
    """A CPU-bound process per core and the camera stand-in, started and stopped."""

    def __init__(self, endpoint: str | None) -> None:
        self.endpoint = endpoint
        self.burners: list[subprocess.Popen] = []
        self.camera: subprocess.Popen | None = None
        self.rates = (0.0, 0.0)

    def start(self) -> None:
        for _ in range(os.cpu_count() or 1):
            self.burners.append(subprocess.Popen([sys.executable, "-c", BURNER]))
        self.camera = subprocess.Popen(
            [sys.executable, "-c", CAMERA, self.endpoint, ROBOT],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def stop(self) -> None:
        for p in self.burners:
            p.kill()
            p.wait()
        if self.camera is not None:
            self.camera.terminate()
            try:
                out, err = self.camera.communicate(timeout=20)
                sent, got = map(float, out.split())
                self.rates = (sent, got)
            except subprocess.TimeoutExpired:
                self.camera.kill()
                self.camera.communicate()
            except ValueError:
                print(f"  the camera stand-in said: {err.strip()[-500:]}", file=sys.stderr)


def run_bare(seconds: float, tmp: Path) -> dict:
    """bench_idle's bare loop beside the workload (the camera publishing to a router of
    its own, as it would to the stack's)."""
    from plem_runtime.bus.session import open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session("router", listen=[endpoint])
    work = Workload(endpoint)
    try:
        work.start()
        out = tmp / "bare.bin"
        proc = subprocess.run([sys.executable, "-c", BARE, str(seconds), str(SETTLE), str(out)],
                              capture_output=True, text=True, timeout=seconds + SETTLE + 60)
        if proc.returncode != 0:
            raise RuntimeError(f"the bare loop failed: {proc.stderr.strip()[-1000:]}")
        got = json.loads(proc.stdout)
    finally:
        work.stop()
        router.close()
    errors = load_errors(out)
    p50s, p99s = windows(errors)
    return {"p50s": p50s, "p99s": p99s, "max": max(errors, default=0.0),
            "overruns": got["overruns"], "realtime": got["realtime"], "cpu": got["cpu"],
            "frames": work.rates}


def load_errors(path: Path) -> array:
    a = array("f")
    if path.is_file():
        with open(path, "rb") as f:
            a.frombytes(f.read())
    return a


def windows(errors) -> tuple[list[float], list[float]]:
    """p50 and p99 of each window of WINDOW cycles, one every STEP cycles (the RT driver's
    diagnostics' windows)."""
    p50s, p99s = [], []
    for end in range(WINDOW, len(errors) + 1, STEP):
        p50, p99 = percentiles(errors[end - WINDOW:end], (50, 99))
        p50s.append(p50)
        p99s.append(p99)
    return p50s, p99s


def measure(seconds: float, endpoint: str, driver_pid: int | None, work: Workload) -> dict:
    """The RT driver's diagnostics over ``seconds``, after the workload has run SETTLE s."""
    from plem_runtime.bus import keys
    from plem_runtime.bus import messages as m
    from plem_runtime.bus.session import open_session

    stats: list = []
    session = open_session("client", connect=[endpoint])
    try:
        session.declare_subscriber(
            keys.RT_DIAGNOSTICS.format(robot=ROBOT),
            lambda s: stats.append(m.decode(s.payload.to_bytes(), m.LoopStats)))
        if work.endpoint:
            work.start()
        time.sleep(SETTLE)
        del stats[:]
        c0 = cpu_seconds(driver_pid) if driver_pid else 0.0
        t0 = time.monotonic()
        time.sleep(seconds)
        dt = time.monotonic() - t0
        cpu = (cpu_seconds(driver_pid) - c0) / dt if driver_pid else 0.0
    finally:
        session.close()
        work.stop()
    got = [s for s in stats if s.window_cycles]
    if len(got) < 2:
        raise RuntimeError(f"{len(got)} diagnostics from the RT driver in {seconds:g} s")
    return {"p50s": [s.period_error_p50_us for s in got],
            "p99s": [s.period_error_p99_us for s in got],
            "overruns": got[-1].overruns - got[0].overruns, "realtime": got[-1].realtime,
            "cycles": (got[0].cycles, got[-1].cycles), "cpu": cpu, "frames": work.rates,
            "window_max": max(s.period_error_max_us for s in got)}


def run_stack(seconds: float, params: dict, loaded: bool, tmp: Path) -> dict:
    """The default stack with the RT driver's ``params``, beside the workload when
    ``loaded``."""
    root = tempfile.mkdtemp(dir=tmp)
    log = Path(root) / "periods.bin"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rt = {**params, "period_log": str(log)}
    proc = launch(root, f"robot_name:={ROBOT}", f"zenoh_listen:={endpoint}",
                  f"bridge_port:={free_port()}", f"ai_port:={free_port()}",
                  bringup=f"parameters={{'rt_driver': {rt!r}}}")
    try:
        time.sleep(3.0)  # past the start-up work (the planner's model, first plans)
        driver = pids("nodes.rt_driver", root)
        row = measure(seconds, endpoint, driver[0] if driver else None,
                      Workload(endpoint if loaded else None))
    finally:
        stop_stack(proc, root)
    c0, c1 = row["cycles"]
    errors = load_errors(log)[c0:c1]  # every period error of the measured cycles
    row["max"] = max(errors) if len(errors) else row.pop("window_max")
    return row


def stop_stack(proc: subprocess.Popen, root: str) -> None:
    """plem-launch's ordered shutdown; what is left of it after 60 s is killed."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(60)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    for pid in pids(root):  # a component that outlived its supervisor
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def report(name: str, row: dict) -> None:
    rt = row["realtime"]
    p50s, p99s = sorted(row["p50s"]), sorted(row["p99s"])
    sent, got = row["frames"]
    frames = f"{sent:4.1f}/{got:4.1f}" if sent else "-"
    print(f"{name:20} {percentile(p50s, 50):6.0f} {percentile(p50s, 100):6.0f} "
          f"{percentile(p99s, 50):7.0f} {percentile(p99s, 100):7.0f} {row['max']:8.0f} "
          f"{row['overruns']:8d} {row['cpu'] * 100:5.1f}% {frames:>9}  "
          f"{rt.get('sched', '?')}; cpu {rt.get('cpu', '?')}; {rt.get('timing', '?')}"
          f"{'; spin ' + rt['spin'] if 'spin' in rt else ''}", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="measured seconds per row")
    ap.add_argument("--row", action="append", choices=list(ROWS),
                    help="run only these rows (default: all)")
    args = ap.parse_args()
    print(f"{args.seconds:g} s per row; workload: {os.cpu_count()} CPU-bound processes at "
          f"normal priority, 224x224x3 uint8 frames at 30 Hz over Zenoh; "
          f"load average {os.getloadavg()[0]:.2f} before")
    print(f"{'':20} {'p50 us':>13} {'p99 us':>15} {'max us':>8} {'overruns':>8} "
          f"{'CPU':>6} {'frames/s':>9}  realtime")
    print(f"{'':20} {'median':>6} {'worst':>6} {'median':>7} {'worst':>7} {'':8} {'':8} "
          f"{'':>6} {'sent/got':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.row or ROWS:
            loaded, params = ROWS[name]
            if params is None:
                row = run_bare(args.seconds, Path(tmp))
            else:
                row = run_stack(args.seconds, params, loaded, Path(tmp))
            report(name, row)
    left = [f for f in os.listdir("/dev/shm") if ROBOT in f]
    if left:
        print(f"left in /dev/shm: {left}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
