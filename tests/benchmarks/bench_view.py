"""Benchmark: the dashboard's 3D view while the arm moves. The bridge's CPU with the dashboard
open against the bridge with no client (the baseline), the browser's CPU (headless Chromium,
WebGL on SwiftShader: software rendering, the worst case; a GPU does the drawing elsewhere),
the frames per second the view drew, and the RT loop's period error p99 in both phases.

    python tests/benchmarks/bench_view.py [--seconds 15]

Needs chromium (apt install chromium) and the test extra (the browser driver of the tests).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # tests/: the browser driver

from bench_common import cpu_seconds, free_port, launch, pids  # noqa: E402

ROBOT = "benchview"


def cpu_of(fragment: str) -> float:
    total = 0.0
    for pid in pids(fragment):
        try:
            total += cpu_seconds(pid)
        except OSError:
            pass
    return total


def rt_p99(client) -> tuple[float, float]:
    from plem_runtime.bus import keys
    from plem_runtime.bus import messages as m

    seen = []
    sub = client.bus.session.declare_subscriber(
        keys.RT_DIAGNOSTICS.format(robot=ROBOT),
        lambda s: seen.append(m.decode(s.payload.to_bytes(), m.LoopStats)))
    while len(seen) < 3:
        time.sleep(0.1)
    sub.undeclare()
    return (max(x.period_error_p99_us for x in seen),
            max(x.period_error_max_us for x in seen))


def wave(client, stop: threading.Event) -> None:
    """The arm moving back and forth, so that every frame has something new to draw."""
    k = 0
    while not stop.is_set():
        target = 0.6 * math.sin(k)
        client.move_to({"joint0": target, "joint1": -0.4 + 0.3 * math.cos(k)},
                       velocity_scaling=0.5).result(timeout=30)
        k += 1


def measure(fragment: str, seconds: float) -> float:
    c0, t0 = cpu_of(fragment), time.monotonic()
    time.sleep(seconds)
    return (cpu_of(fragment) - c0) / (time.monotonic() - t0)


def main() -> int:
    from browser import CHROMIUM, chromium
    from plem_runtime.client import RobotClient

    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=15.0)
    args = ap.parse_args()
    if CHROMIUM is None:
        raise SystemExit("chromium is not installed (apt install chromium)")
    root = tempfile.mkdtemp()
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    proc = launch(root, f"robot_name:={ROBOT}", f"zenoh_listen:={endpoint}",
                  f"bridge_port:={port}", "ai_server:=false", "planner:=false")
    stop = threading.Event()
    try:
        with RobotClient(ROBOT, connect=[endpoint]) as client:
            client.set_mode("TRAJECTORY")
            time.sleep(0.5)
            mover = threading.Thread(target=wave, args=(client, stop), daemon=True)
            mover.start()
            bridge_alone = measure("nodes.bridge", args.seconds)
            p99_alone = rt_p99(client)
            profile = str(Path(root) / "profile")  # on every Chromium process's line
            with chromium(f"http://127.0.0.1:{port}/?view=0", Path(root) / "profile",
                          "1000,1300") as page:  # the dashboard without the 3D view
                while not page.js("document.getElementById('conn').textContent"
                                  " === 'connected'"):
                    time.sleep(0.1)
                time.sleep(1.0)
                c0, t0 = cpu_of(profile), time.monotonic()
                time.sleep(args.seconds)
                browser_plain = (cpu_of(profile) - c0) / (time.monotonic() - t0)
            with chromium(f"http://127.0.0.1:{port}/", Path(root) / "profile",
                          "1000,1300") as page:
                while not page.js("window.plemView && plemView.loaded"):
                    time.sleep(0.1)
                f0, t0 = page.js("plemView.frames"), time.monotonic()
                c_browser, c_bridge = cpu_of(profile), cpu_of("nodes.bridge")
                time.sleep(args.seconds)
                dt = time.monotonic() - t0
                fps = (page.js("plemView.frames") - f0) / dt
                renderer, cap = page.js("plemView.renderer"), page.js("plemView.fps")
                browser = (cpu_of(profile) - c_browser) / dt
                bridge_view = (cpu_of("nodes.bridge") - c_bridge) / dt
                p99_view = rt_p99(client)
            stop.set()
            mover.join(30)
            client.set_mode("BRAKED")
        print(f"bridge, no client (baseline): {bridge_alone * 100:.1f}% of one core")
        print(f"bridge, the dashboard open:   {bridge_view * 100:.1f}% of one core")
        print(f"browser, the dashboard without the view (?view=0): {browser_plain * 100:.1f}% "
              "of one core")
        print(f"browser ({renderer}): {browser * 100:.1f}% of one core, {fps:.1f} frames/s "
              f"drawn (the arm moving all the time; at most {cap})")
        print("RT loop period error p99 / max: {:.0f} / {:.0f} us without the view, "
              "{:.0f} / {:.0f} us with it (worst 1-s window of three)".format(
                  *p99_alone, *p99_view))
    finally:
        stop.set()
        proc.send_signal(signal.SIGINT)
        proc.wait(60)
    return 0


if __name__ == "__main__":
    sys.exit(main())
