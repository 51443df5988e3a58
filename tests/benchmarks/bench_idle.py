"""Benchmark: the idle default stack's CPU, per component, beside the RT loop's period error in
the same run, and a baseline: a bare 1 kHz loop that sleeps to its deadlines (LoopTimer in
sleep mode, the same real-time settings, no work).

    python tests/benchmarks/bench_idle.py [--seconds 10] [--timing T] [--rt NAME=VALUE]
                                          [--watched-only] [-- name:=value ...]

The robot is BRAKED and nothing talks to it (the AI server, the bridge and the planner run, as
in the default bringup). Arguments after ``--`` go to plem-launch. Each stack runs twice:
unwatched (nobody subscribes: what is published only for a subscriber is not built), and
watched (a subscriber to every key of the robot, as `plem monitor` or a dashboard's would
be, takes joint_states and tf); ``--fork`` adds fork_server:=false beside the default.
Beside the CPU, each process's proportional set size (PSS: shared pages split among the
processes sharing them), summed, is the stack's memory. Targets (issue 31): the whole stack
at most 12 % of one core; each 1 kHz process (rt_driver, controller_manager) at most 5 %,
plem-launch at most 1 %, robot_state_publisher at most 1 %.
"""

from __future__ import annotations

import argparse
import ast
import signal
import subprocess
import sys
import tempfile
import textwrap
import time

from bench_common import cpu_seconds, free_port, launch, pids
from plem_runtime.percentiles import percentile

ROBOT = "benchidle"
COMPONENTS = ("nodes.rt_driver", "nodes.controller_manager", "nodes.planner", "nodes.bridge",
              "nodes.ai_server", "nodes.robot_state_publisher", "plem_runtime.cli.launch",
              "plem_runtime.launch.fork_server")


def pss_mb(pid: int) -> float:
    for line in open(f"/proc/{pid}/smaps_rollup"):
        if line.startswith("Pss:"):
            return int(line.split()[1]) / 1024
    return 0.0

BARE = textwrap.dedent("""
    import sys, time
    from plem_runtime.rt.loop_timer import LoopTimer, apply_realtime
    apply_realtime(80, True, None)
    t = LoopTimer(1000, mode="sleep")
    t.start()
    c0, w0 = time.process_time(), time.monotonic()
    end = w0 + float(sys.argv[1])
    while time.monotonic() < end:
        t.wait()
    print(*t.percentiles(), (time.process_time() - c0) / (time.monotonic() - w0))
""")


def run_stack(seconds: float, timing: str, fork: str, launch_args: list[str],
              watched: bool = False, rt: dict | None = None) -> tuple[dict, list, dict]:
    """One default stack with the RT driver's ``timing``: CPU and PSS per component, loop
    stats."""
    root = tempfile.mkdtemp()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = launch(root, f"robot_name:={ROBOT}", f"zenoh_listen:={endpoint}",
                  f"bridge_port:={free_port()}", f"ai_port:={free_port()}",
                  f"fork_server:={fork}", *launch_args,
                  bringup=f"parameters={{'rt_driver': {{'timing': {timing!r}, **{rt or {}!r}}}}}")
    try:
        from plem_runtime.bus import keys
        from plem_runtime.bus import messages as m
        from plem_runtime.bus.session import open_session

        time.sleep(3.0)  # past the start-up work (the planner's model, first plans)
        found = {c: pids(c, root) for c in COMPONENTS}
        found = {c: p[0] for c, p in found.items() if p}
        found["plem_runtime.cli.launch"] = proc.pid
        def parent(p: int) -> str:
            return open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()[1]
        servers = [p for p in pids("plem_runtime.launch.fork_server")
                   if parent(p) == str(proc.pid)]
        servers += [p for p in pids("plem_runtime.launch.fork_server")  # (forked by it)
                    if parent(p) in {str(s) for s in servers}]
        for i, p in enumerate(servers):  # the RT loop's own, and the others'
            found[f"plem_runtime.launch.fork_server_{i + 1}"] = p
        stats = []
        session = open_session("client", connect=[endpoint])
        session.declare_subscriber(keys.RT_DIAGNOSTICS.format(robot=ROBOT), lambda s: stats.append(
            m.decode(s.payload.to_bytes(), m.LoopStats)))
        if watched:
            session.declare_subscriber(f"plem/{ROBOT}/**", lambda s: None)
        c0 = {c: cpu_seconds(p) for c, p in found.items()}
        t0 = time.monotonic()
        time.sleep(seconds)
        dt = time.monotonic() - t0
        cpu = {c: (cpu_seconds(p) - c0[c]) / dt for c, p in found.items()}
        pss = {c: pss_mb(p) for c, p in found.items()}
        session.close()
        return cpu, [s for s in stats if s.window_cycles], pss
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(60)


def report(label: str, cpu: dict, windows: list, pss: dict) -> None:
    total = sum(cpu.values())
    print(f"{label}: the idle stack {total * 100:.1f}% of one core (target at most 12%), "
          f"{sum(pss.values()):.0f} MB PSS")
    for c, v in sorted(cpu.items(), key=lambda kv: -kv[1]):
        print(f"  {c.split('.')[-1]:<22} {v * 100:5.1f}%  {pss.get(c, 0):5.1f} MB")
    p99s = sorted(s.period_error_p99_us for s in windows)
    print(f"  RT period error over {len(windows)} 1-s windows: p99 median "
          f"{percentile(p99s, 50):.0f} us, worst {percentile(p99s, 100):.0f} us; max "
          f"{max(s.period_error_max_us for s in windows):.0f} us; "
          f"{windows[-1].realtime.get('timing', '')} {windows[-1].realtime.get('spin', '')}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--timing", action="append",
                    help="RT driver timings to compare (default: auto)")
    ap.add_argument("--rounds", type=int, default=1,
                    help="how many times to run each, alternating")
    ap.add_argument("--fork", action="store_true",
                    help="also fork_server:=false beside the default")
    ap.add_argument("--rt", action="append", default=[], metavar="NAME=VALUE",
                    help="an RT driver parameter (a Python literal), e.g. switch_interval_us=50")
    ap.add_argument("--watched-only", action="store_true", help="only the watched rows")
    ap.add_argument("launch_args", nargs="*")
    args = ap.parse_args()
    rt = {k: ast.literal_eval(v) for k, v in (a.split("=", 1) for a in args.rt)}
    rows = [("true", False), ("true", True)] + ([("false", False)] if args.fork else [])
    rows = [r for r in rows if r[1]] if args.watched_only else rows
    for timing in args.timing or ["auto"]:
        for fork, watched in rows * args.rounds:
            report(f"timing {timing}{''.join(f', {a}' for a in args.rt)}, fork_server:={fork}, "
                   f"{'watched (a subscriber to every key)' if watched else 'unwatched'}",
                   *run_stack(args.seconds, timing, fork, args.launch_args, watched, rt))
    bare = subprocess.run([sys.executable, "-c", BARE, str(args.seconds)],
                          capture_output=True, text=True, timeout=args.seconds + 30)
    bare_p50, bare_p99, bare_max, bare_cpu = map(float, bare.stdout.split())
    print(f"baseline, a bare 1 kHz loop sleeping to its deadlines (SCHED_FIFO): "
          f"{bare_cpu * 100:.1f}% of one core; p50 {bare_p50:.0f} us, p99 {bare_p99:.0f} us, "
          f"max {bare_max:.0f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
