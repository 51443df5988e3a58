"""Benchmark: `plem record` at 1 kHz joint states. Its CPU and the bag's size per minute,
beside a bare Zenoh subscriber to the same keys (the cost of receiving alone), and the RT
loop's period error p99 before and while it records.

    python tests/benchmarks/bench_record.py [--seconds 20]

The default robot, simulated, with joint_states_hz 1000 (the RT rate) and
robot_state_publisher at its default 20 Hz; the planner, bridge and AI server are off.
"""

from __future__ import annotations

import argparse
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

from bench_common import cpu_seconds, free_port, launch

ROBOT = "benchrec"

BARE = textwrap.dedent("""
    import sys, time, zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{sys.argv[1]}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(conf)
    n = [0]
    def on(sample):
        sample.payload.to_bytes()
        n[0] += 1
    subs = [s.declare_subscriber(f"plem/{sys.argv[2]}/" + k, on)
            for k in ("joint_states", "robot_state", "tf", "tf_static", "robot_description",
                      "diagnostics/*", "log/*", "*/follow_joint_trajectory/feedback/*")]
    time.sleep(float(sys.argv[3]))
    print(n[0], flush=True)
    s.close()
""")




def rt_p99(endpoint: str, seconds: float) -> float:
    """The worst period_error_p99_us the RT driver reported over ``seconds``."""
    from plem_runtime.bus import keys
    from plem_runtime.bus import messages as m
    from plem_runtime.bus.session import open_session

    session = open_session("client", connect=[endpoint])
    worst = []
    session.declare_subscriber(keys.RT_DIAGNOSTICS.format(robot=ROBOT), lambda s: worst.append(
        m.decode(s.payload.to_bytes(), m.LoopStats).period_error_p99_us))
    time.sleep(seconds)
    session.close()
    return max(worst[1:] or worst or [float("nan")])


def measure(cmd: list[str], seconds: float) -> tuple[float, str]:
    """CPU (fraction of one core) of a process over its run, and its stdout."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.0)  # past its imports and session open: the steady state only
    c0, t0 = cpu_seconds(proc.pid), time.monotonic()
    time.sleep(seconds)
    cpu = (cpu_seconds(proc.pid) - c0) / (time.monotonic() - t0)
    if "record" in cmd:
        proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    if proc.returncode != 0:
        raise SystemExit(f"{cmd[:4]} failed:\n{err}")
    return cpu, out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    root = tempfile.mkdtemp()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = launch(root, f"robot_name:={ROBOT}", f"zenoh_listen:={endpoint}",
                  bringup="planner=False, ai_server=False, bridge=False, "
                          "parameters={'rt_driver': {'joint_states_hz': 1000}}")
    try:
        quiet = rt_p99(endpoint, 5.0)
        bare_cpu, bare_out = measure([sys.executable, "-c", BARE, endpoint, ROBOT,
                                      str(args.seconds + 1.0)], args.seconds)
        bag = Path(root) / "bag"
        during = {}
        probe = threading.Thread(target=lambda: during.update(p99=rt_p99(endpoint, 5.0)))
        threading.Timer(2.0, probe.start).start()
        rec_cpu, rec_out = measure([sys.executable, "-m", "plem_runtime", "record", ROBOT,
                                    "--connect", endpoint, "--out", str(bag)], args.seconds)
        probe.join()
        size = sum(f.stat().st_size for f in bag.iterdir())
        per_min = size / (args.seconds + 1.0) * 60 / 1e6
        print(f"bare Zenoh subscriber, the same keys: {bare_cpu * 100:.1f}% of one core "
              f"({int(bare_out.split()[0]) / (args.seconds + 1.0):.0f} samples/s)")
        print(f"plem record, joint_states at 1 kHz:   {rec_cpu * 100:.1f}% of one core")
        print(f"  {rec_out.strip()}")
        print(f"bag size: {size / 1e6:.2f} MB in {args.seconds + 1.0:.0f} s = {per_min:.1f} "
              "MB/min (MCAP, zstd chunks)")
        print(f"RT loop period error p99: {quiet:.0f} us quiet, {during['p99']:.0f} us while "
              "recording (worst 1-s window)")
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(60)
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
