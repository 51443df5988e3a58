"""Benchmark: the RT loop's timing against a bare loop, idle and under load (not a test).

    python tests/benchmarks/bench_rt_loop.py [--seconds 30] [--timing hybrid|sleep]

Side by side, in one run: a bare Python loop that only waits for absolute deadlines (the
same LoopTimer, same real-time settings), and the RT driver process (7-DOF IndyRP2 v2, the
simulated arm, idle, publishing on Zenoh), each without and with one CPU-bound process on the
other core. For each: p50, p99, p99.9 and max period error and the overrun count. Then the
shared-memory read and write cost, and the command-to-state latency in cycles.

Targets: the driver's p99 is at most 1.5x the bare loop's; with SCHED_FIFO and hybrid timing
its p99 is at most 50 us.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time
import timeit
from array import array
from pathlib import Path

from plem_runtime.percentiles import percentile, sorted_percentile

BARE = textwrap.dedent("""
    import sys, time
    from plem_runtime.rt.loop_timer import LoopTimer, apply_realtime
    seconds, mode, cpu, out = float(sys.argv[1]), sys.argv[2], int(sys.argv[3]), sys.argv[4]
    got = apply_realtime(80, True, cpu)
    t = LoopTimer(1000, mode=mode, keep_all=True)
    t.start()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t.wait()
    with open(out, "wb") as f:
        t.all_errors.tofile(f)
    print(got)
""")


def load_errors(path: Path) -> array:
    a = array("f")
    with open(path, "rb") as f:
        a.frombytes(f.read())
    return a[1:]  # the first period includes start-up


def stats(samples) -> dict:
    if isinstance(samples, Path):
        samples = load_errors(samples)
    v = sorted(samples)
    return {"n": len(v), "p50": sorted_percentile(v, 50), "p99": sorted_percentile(v, 99),
            "p999": sorted_percentile(v, 99.9), "max": sorted_percentile(v, 100),
            "overruns": sum(1 for x in v if x > 500.0)}


def burner(cpu: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c",
                             f"import os; os.sched_setaffinity(0, {{{cpu}}})\nwhile True: pass"])


def bare(seconds: float, mode: str, tmp: Path, tag: str) -> array:
    out = tmp / f"bare-{tag}.bin"
    subprocess.run([sys.executable, "-c", BARE, str(seconds), mode, "0", str(out)], check=True,
                   capture_output=True)
    return load_errors(out)


def driver(seconds: float, mode: str, tmp: Path, tag: str, router: str) -> tuple[array, str]:
    out = tmp / f"driver-{tag}.bin"
    robot = f"bench{os.getpid()}{tag}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "nodes.rt_driver", "--package",
         "indyrp2_v2_description", "--robot", robot, "--connect", router,
         "--param", f"timing={mode}", "--param", "cpu=0", "--param", f"period_log={out}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    time.sleep(seconds + 1.0)  # a benchmark measures for a fixed time; tests never do this
    proc.terminate()
    text = proc.communicate(timeout=20)[0]
    realtime = next((ln.split("timing; ", 1)[1] for ln in text.splitlines()
                     if "timing; " in ln), "?")
    # drop the first 0.5 s: start-up (imports finishing, page faults before mlockall)
    return load_errors(out)[500:], realtime


def latency(router: str, samples: int = 200) -> list[int]:
    """Cycles from a command write to the first state sample that moved in response."""
    from plem_runtime.bus import keys
    from plem_runtime.bus import messages as m
    from plem_runtime.bus.session import Bus
    from plem_runtime.rt.shm import IF_POSITION, Segment, StateSample

    robot = f"benchlat{os.getpid()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "nodes.rt_driver", "--package",
         "indy7_v2_description", "--robot", robot, "--connect", router],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for line in proc.stdout:
            if "RT driver running" in line:
                break
        with Bus.open(robot, connect=[router]) as bus:
            bus.request(keys.SET_MODE, m.SetModeRequest(mode=m.RobotMode.TRAJECTORY))
        seg = Segment.attach(robot, 6)
        s = StateSample(6)
        home = [0.0, 0.0, -1.57, 0.0, -1.57, 0.0]
        seq = 0
        out = []
        target = home[0]
        for k in range(samples):
            # hold for a while (fresh commands), then step joint0 by 1e-5 rad
            for _ in range(30):
                seq += 1
                now = time.monotonic_ns()
                seg.command.write(now, seq, IF_POSITION, [target] + home[1:], [0.0] * 6,
                                  [0.0] * 6, [0.0] * 6)
                seg.beat_controller(now)
                time.sleep(0.001)
            seg.state.read(s)
            before, start_cycle = s.position[0], s.cycle
            target += 1e-5
            seq += 1
            now = time.monotonic_ns()
            seg.command.write(now, seq, IF_POSITION, [target] + home[1:], [0.0] * 6,
                              [0.0] * 6, [0.0] * 6)
            seg.beat_controller(now)
            while True:
                seg.state.read(s)
                if abs(s.position[0] - before) > 1e-9:
                    out.append(s.cycle - start_cycle)
                    break
                if s.cycle - start_cycle > 100:
                    out.append(100)
                    break
        seg.close()
    finally:
        proc.terminate()
        proc.wait(20)
    return out


def shm_cost() -> tuple[float, float]:
    from plem_runtime.rt.shm import Segment, StateSample

    with Segment.create(f"benchshm{os.getpid()}", 7, 1000.0) as seg:
        v = [0.1] * 7
        s = StateSample(7)
        n = 200_000
        w = timeit.timeit(lambda: seg.state.write(1, 2.0, 3, 1, 0, 1, v, v, v), number=n) / n
        r = timeit.timeit(lambda: seg.state.read(s), number=n) / n
    return w * 1e9, r * 1e9


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--timing", default="hybrid")
    ap.add_argument("--chunk", type=float, default=5.0, help="seconds per alternating run")
    args = ap.parse_args()
    from plem_runtime.bus.session import open_session

    port = 17000 + os.getpid() % 1000
    router = f"tcp/127.0.0.1:{port}"
    session = open_session("router", listen=[router])
    rows = []
    chunk = min(args.chunk, args.seconds)
    rounds = max(1, round(args.seconds / chunk))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for loaded in (False, True):
            load = burner(1) if loaded else None
            tag = "load" if loaded else "idle"
            b_all, d_all, realtime = array("f"), array("f"), ""
            try:
                # alternate short runs, so the VM's slow drifts hit both alike
                for r in range(rounds):
                    b_all.extend(bare(chunk, args.timing, tmp, f"{tag}{r}"))
                    d, realtime = driver(chunk, args.timing, tmp, f"{tag}{r}", router)
                    d_all.extend(d)
            finally:
                if load:
                    load.kill()
                    load.wait()
            rows.append((f"bare loop, {tag}", stats(b_all), ""))
            rows.append((f"RT driver 7-DOF, {tag}", stats(d_all), realtime))
        lat = latency(router)
    session.close()
    print(f"{args.seconds:g} s per row ({rounds} alternating runs of {chunk:g} s), 1000 Hz, "
          f"{args.timing} timing, loop pinned to CPU 0 (load on CPU 1)")
    print(f"{'':26} {'p50 us':>8} {'p99 us':>8} {'p99.9 us':>9} {'max us':>9} "
          f"{'overruns':>9} {'cycles':>7}")
    for name, s, _ in rows:
        print(f"{name:26} {s['p50']:8.1f} {s['p99']:8.1f} {s['p999']:9.1f} {s['max']:9.1f} "
              f"{s['overruns']:9d} {s['n']:7d}")
    print("driver real-time settings:", rows[1][2])
    for tag, (b, d) in (("idle", (rows[0][1], rows[1][1])), ("load", (rows[2][1], rows[3][1]))):
        ratio = d["p99"] / b["p99"] if b["p99"] else float("inf")
        print(f"{tag}: driver p99 / bare p99 = {ratio:.2f} (target <= 1.5); driver p99 "
              f"{d['p99']:.1f} us (target <= 50 with SCHED_FIFO + hybrid)")
    w, r = shm_cost()
    print(f"shared memory (7 DOF state block): write {w:.0f} ns, read {r:.0f} ns")
    lat.sort()
    print(f"command -> state latency: median {percentile(lat, 50):.0f} cycles, "
          f"max {lat[-1]} cycles ({len(lat)} steps)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
