"""Benchmark: the bridge. Joint-state latency from the RT driver to a roslibpy subscriber,
the message rate one client sustains, and the bridge's CPU with 10 clients at 100 Hz.

    python tests/benchmarks/bench_bridge.py

Latency is receive wall time minus the sample's stamp (taken by the RT driver in its cycle).
Targets: p99 under 5 ms on loopback; 10 clients at 100 Hz under 25% of one core.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import textwrap
import threading
import time

from bench_common import cpu_seconds, free_port, launch, pids
from plem_runtime.percentiles import percentiles

LATENCY = textwrap.dedent("""
    import json, sys, time
    import roslibpy
    ros = roslibpy.Ros(host="127.0.0.1", port=int(sys.argv[1])); ros.run(timeout=10)
    lat = []
    def on(m):
        st = m["header"]["stamp"]
        lat.append(time.time() - (st["sec"] + st["nanosec"] / 1e9))
    roslibpy.Topic(ros, "/wim/joint_states", "sensor_msgs/msg/JointState").subscribe(on)
    time.sleep(float(sys.argv[2]))
    print(json.dumps(lat[50:]))
    ros.terminate()
""")




def bridge_pid(root: str) -> int:
    found = pids("nodes.bridge", root)
    if not found:
        raise RuntimeError("no bridge process")
    return found[0]


def clients(port: int, n: int, seconds: float, counts: list[int]) -> None:
    import websockets.sync.client as wsc

    def one(i: int) -> None:
        with wsc.connect(f"ws://127.0.0.1:{port}/") as ws:
            ws.send(json.dumps({"op": "subscribe", "topic": "/wim/joint_states"}))
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                try:
                    ws.recv(1)
                    counts[i] += 1
                except TimeoutError:
                    pass
    threads = [threading.Thread(target=one, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def main() -> int:
    with tempfile.TemporaryDirectory() as root:
        bport = free_port()
        proc = launch(root, f"zenoh_listen:=tcp/127.0.0.1:{free_port()}",
                      f"bridge_port:={bport}", "planner:=false", "ai_server:=false")
        try:
            out = subprocess.run([sys.executable, "-c", LATENCY, str(bport), "10"],
                                 capture_output=True, text=True, timeout=60)
            lat = json.loads(out.stdout.strip().splitlines()[-1])
            p50, p99 = (p * 1e3 for p in percentiles(lat, (50, 99)))
            print(f"joint_states latency RT driver -> roslibpy: p50 {p50:.2f} ms, p99 "
                  f"{p99:.2f} ms over {len(lat)} samples (target p99 < 5 ms)")
            pid = bridge_pid(root)
            counts = [0] * 10
            c0, t0 = cpu_seconds(pid), time.monotonic()
            clients(bport, 10, 10.0, counts)
            cpu = (cpu_seconds(pid) - c0) / (time.monotonic() - t0)
            print(f"10 clients x 100 Hz joint_states: bridge CPU {cpu * 100:.1f}% of one core "
                  f"(target < 25%); {statistics.mean(counts) / 10:.0f} msgs/s per client")
        finally:
            proc.terminate()
            proc.wait(30)
        # the rate one client sustains: the driver publishing joint_states at 1000 Hz
        bport = free_port()
        proc = launch(root, f"zenoh_listen:=tcp/127.0.0.1:{free_port()}",
                      f"bridge_port:={bport}",
                      bringup="planner=False, ai_server=False, "
                              "parameters={'rt_driver': {'joint_states_hz': 1000}}")
        try:
            counts = [0]
            clients(bport, 1, 5.0, counts)
            print(f"one client, joint_states published at 1000 Hz: {counts[0] / 5.0:.0f} "
                  "msgs/s received")
            import websockets.sync.client as wsc
            with wsc.connect(f"ws://127.0.0.1:{bport}/") as ws:
                rtt = []
                for _ in range(150):  # paced under the per-client rate limit (200/s)
                    t0 = time.perf_counter()
                    ws.send('{"op":"call_service","id":"t","service":"rosapi/get_time"}')
                    ws.recv(5)
                    rtt.append(time.perf_counter() - t0)
                    time.sleep(0.01)
            r50, r99 = percentiles(rtt, (50, 99))
            print(f"service round trip (rosapi/get_time): p50 {r50 * 1e3:.2f} ms, p99 "
                  f"{r99 * 1e3:.2f} ms (requests per client are rate-limited to 200/s)")
        finally:
            proc.terminate()
            proc.wait(30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
