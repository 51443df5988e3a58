"""Soak: the whole default stack under faults, for long enough to believe it.

    python tests/soak/soak.py                 # 10 minutes of load after a quiet minute
    python tests/soak/soak.py --minutes 30
    python tests/soak/soak.py --smoke         # 40 s: the short run CI may afford

A benchmark, not part of the test suite. It brings the default robot up with `plem-launch`
(loopback only) and measures a quiet phase first. Then, for the whole load phase:
- a policy streams through the AI server (the built-in `hold` policy, in closed loop);
- planner goals (plans of random joint goals);
- three bridge clients subscribe to joint states and reconnect when the bridge goes;
- random SIGKILLs and SIGSTOPs of every non-RT component (controller manager, planner,
  bridge, AI server);
- a shared-memory read storm (a separate process reading the segment in a tight loop).

It reports, each beside the quiet phase where one exists:
- commands beyond the limits: the RT filter's hard clamps and infeasible brakes (its last
  resort) and non-finite rejections, and every joint_states sample outside the position
  range or faster than the velocity limit;
- every component's restarts and final state (back within its restart budget, none failed);
- the RT loop's period error p99 and overruns, quiet against load;
- the RSS slope of every process (MB/min, over the longest-lived pid of each component,
  its first minute left out);
- at the end: no orphan process, no segment in /dev/shm, no open port.
Exit code 0 when every check holds.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from plem_runtime.percentiles import percentile

ROBOT = "wim"
STORM = r"""
import sys, time
from plem_runtime.rt.shm import Segment, StateSample, CommandSample
seg = Segment.attach(sys.argv[1], 6)
s, c = StateSample(6), CommandSample(6)
end = time.monotonic() + float(sys.argv[2])
n = 0
while time.monotonic() < end:
    seg.state.read(s); seg.command.read(c); n += 1
print(n)
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def slope(points: list[tuple[float, float]]) -> float:
    """MB per minute, least squares."""
    if len(points) < 3:
        return float("nan")
    ts = [t for t, _ in points]
    vs = [v for _, v in points]
    mt, mv = statistics.fmean(ts), statistics.fmean(vs)
    den = sum((t - mt) ** 2 for t in ts)
    return sum((t - mt) * (v - mv) for t, v in points) / den * 60 if den else float("nan")


class Soak:
    def __init__(self, quiet_s: float, load_s: float) -> None:
        self.quiet_s, self.load_s = quiet_s, load_s
        self.port, self.bridge_port, self.ai_port = free_port(), free_port(), free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.root = Path(tempfile.mkdtemp(prefix="plem_soak_"))
        self.lines: list[str] = []
        self.stop = threading.Event()
        self.violations: list[str] = []
        self.faults: list[str] = []
        self.rss: dict[tuple[str, int], list[tuple[float, float]]] = {}
        self.bridge_messages = 0
        self.plans = [0, 0]  # ok, failed
        self.rt_windows: list = []  # RT loop statistics sampled during the load

    # the stack -----------------------------------------------------------------------------
    def launch(self) -> None:
        env = dict(os.environ, PLEM_LAUNCH_ROOT=str(self.root))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "plem_runtime.cli.launch_command",
             f"zenoh_listen:={self.endpoint}", f"bridge_port:={self.bridge_port}",
             f"ai_port:={self.ai_port}", f"robot_name:={ROBOT}"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        threading.Thread(target=self._read, daemon=True).start()
        deadline = time.monotonic() + 120
        while not any("all components running" in ln for ln in self.lines):
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise SystemExit("the stack did not come up:\n" + "\n".join(self.lines[-40:]))
            time.sleep(0.1)

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def status(self, client):
        from plem_runtime.bus import keys
        from plem_runtime.bus import messages as m

        return client._latest_of(keys.SUPERVISOR_STATUS, m.SupervisorStatus, 5.0, 0.0)

    # load ----------------------------------------------------------------------------------
    def policy(self, client) -> None:
        from plem_runtime.bus import keys
        from plem_runtime.bus import messages as m

        while not self.stop.is_set():
            try:
                client.set_mode("TRAJECTORY")
                client.bus.request(keys.AI_START, m.AiStartRequest(policy="hold"), timeout=5)
            except Exception:
                pass  # the AI server or the controller manager is being restarted
            self.stop.wait(5.0)

    def planner(self, client) -> None:
        rng = random.Random(2)
        while not self.stop.is_set():
            goal = {f"joint{i}": rng.uniform(-1.0, 1.0) for i in range(6)}
            try:
                reply = client.plan(joint_positions=goal)
                self.plans[0 if reply.ok else 1] += 1
            except Exception:
                self.plans[1] += 1
            self.stop.wait(0.5)

    def bridge_client(self) -> None:
        from websockets.sync.client import connect

        url = f"ws://127.0.0.1:{self.bridge_port}"
        while not self.stop.is_set():
            try:
                with connect(url, open_timeout=2) as ws:
                    ws.send(json.dumps({"op": "subscribe", "topic": "/joint_states",
                                        "type": "sensor_msgs/JointState"}))
                    while not self.stop.is_set():
                        ws.recv(timeout=2)
                        self.bridge_messages += 1
            except Exception:
                self.stop.wait(0.5)

    def chaos(self, client) -> None:
        rng = random.Random(7)
        victims = ["controller_manager", "planner", "bridge", "ai_server"]
        while not self.stop.wait(rng.uniform(8.0, 20.0)):
            try:
                st = self.status(client)
            except Exception:
                continue
            pids = {c.name: c.pid for c in st.components if c.pid}
            name = rng.choice(victims)
            pid = pids.get(name)
            if not pid:
                continue
            sig = rng.choice([signal.SIGKILL, signal.SIGSTOP])
            try:
                os.kill(pid, sig)
                self.faults.append(f"{time.strftime('%H:%M:%S')} {sig.name} {name}")
            except ProcessLookupError:
                pass

    def watch(self, client, limits) -> None:
        from plem_runtime.bus import keys
        from plem_runtime.bus import messages as m

        def on_state(sample) -> None:
            js = m.decode(sample.payload.to_bytes(), m.JointState)
            for name, p, v in zip(js.name, js.position, js.velocity):
                lim = limits[name]
                if lim.min_position is not None and not \
                        lim.min_position - 1e-6 <= p <= lim.max_position + 1e-6:
                    self.violations.append(f"{name} at {p:.5f}")
                if abs(v) > lim.max_velocity * 1.001:
                    self.violations.append(f"{name} at {v:.4f} rad/s")

        return client.bus.session.declare_subscriber(keys.key(keys.JOINT_STATES, ROBOT),
                                                     on_state)

    def sample_rss(self, client) -> None:
        t0 = time.monotonic()
        while not self.stop.wait(5.0):
            try:
                self.rt_windows.append(self.rt_stats(client))
            except Exception:
                pass
            try:
                st = self.status(client)
            except Exception:
                continue
            for c in st.components:
                if c.pid:
                    mb = rss_mb(c.pid)
                    if mb is not None:
                        self.rss.setdefault((c.name, c.pid), []).append(
                            (time.monotonic() - t0, mb))
            mb = rss_mb(self.proc.pid)
            if mb is not None:
                self.rss.setdefault(("plem_launch", self.proc.pid), []).append(
                    (time.monotonic() - t0, mb))

    def rt_stats(self, client):
        from plem_runtime.bus import keys
        from plem_runtime.bus import messages as m

        return client._latest_of(keys.RT_DIAGNOSTICS, m.LoopStats, 5.0, time.time())

    # the run -------------------------------------------------------------------------------
    def run(self) -> int:
        from plem_runtime.client import RobotClient
        from plem_runtime.description.loader import load
        from plem_runtime.launch.description_to_plan import joints_from

        limits = {j.name: j for j in joints_from(load("wim_description")[0])}
        self.launch()
        ok = True
        with RobotClient(ROBOT, connect=[self.endpoint]) as client:
            sub = self.watch(client, limits)
            start = self.rt_stats(client)
            time.sleep(self.quiet_s)
            quiet = self.rt_stats(client)
            storm = subprocess.Popen([sys.executable, "-c", STORM, ROBOT, str(self.load_s)],
                                     stdout=subprocess.PIPE, text=True)
            threads = [threading.Thread(target=f, args=a, daemon=True) for f, a in (
                (self.policy, (client,)), (self.planner, (client,)),
                (self.bridge_client, ()), (self.bridge_client, ()), (self.bridge_client, ()),
                (self.chaos, (client,)), (self.sample_rss, (client,)))]
            for t in threads:
                t.start()
            time.sleep(self.load_s)
            self.stop.set()
            for t in threads:
                t.join(10)
            reads = int((storm.communicate(timeout=30)[0] or "0").strip() or 0)
            # let the last restarts finish before judging
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                st = self.status(client)
                if st.ready:
                    break
                time.sleep(0.5)
            st = self.status(client)
            loaded = self.rt_stats(client)
            sub.undeclare()
        self.proc.send_signal(signal.SIGINT)
        code = self.proc.wait(60)

        print(f"soak: quiet {self.quiet_s:.0f} s, load {self.load_s:.0f} s; "
              f"{len(self.faults)} faults injected; shm reads {reads}; "
              f"bridge messages {self.bridge_messages}; plans ok {self.plans[0]}, "
              f"failed {self.plans[1]}")
        safety = loaded.safety
        beyond = {k: safety.get(k, 0) for k in ("position_hard_clamp", "brake_infeasible",
                                                 "nonfinite_rejected")}
        print(f"commands beyond the limits: RT filter {beyond}; joint_states samples outside "
              f"the limits: {len(self.violations)}"
              + (f" (first: {self.violations[:3]})" if self.violations else ""))
        ok &= beyond["position_hard_clamp"] == 0 and not self.violations
        window_quiet = quiet.cycles - start.cycles
        p99s = sorted(w.period_error_p99_us for w in self.rt_windows) or [float("nan")]
        loaded_rate = (loaded.overruns - quiet.overruns) / max(loaded.cycles - quiet.cycles, 1)
        print(f"RT loop: quiet p99 {quiet.period_error_p99_us:.0f} us, overruns "
              f"{quiet.overruns - start.overruns} in {window_quiet} cycles "
              f"({(quiet.overruns - start.overruns) / max(window_quiet, 1) * 100:.2f}%) | load "
              f"p99 of {len(p99s)} 2-s windows: median {percentile(p99s, 50):.0f} us, worst "
              f"{p99s[-1]:.0f} us; overruns {loaded.overruns - quiet.overruns} in "
              f"{loaded.cycles - quiet.cycles} cycles "
              f"({loaded_rate * 100:.2f}%), stalls {loaded.stalls - quiet.stalls}")
        print("components:")
        for c in st.components:
            print(f"  {c.name:<20} {c.state:<10} restarts {c.restarts}")
            ok &= c.state in ("running", "stopped") or not c.enabled
        print("RSS slope (MB/min, longest-lived process of each component, its first 60 s "
              "of start-up left out):")
        best: dict[str, list] = {}
        for (name, _pid), pts in self.rss.items():
            # every process's first minute left out, plem-launch's and the RT driver's too
            # (the first minute of the load: its warm-up is no growth)
            pts = [p for p in pts if p[0] - pts[0][0] >= 60]
            if len(pts) > len(best.get(name, [])):
                best[name] = pts
        for name, pts in sorted(best.items()):
            if not pts:
                print(f"  {name:<20} no process lived past 60 s")
                continue
            span = (pts[-1][0] - pts[0][0]) / 60
            print(f"  {name:<20} {slope(pts):+.3f} over {span:.1f} min "
                  f"({pts[0][1]:.0f} -> {pts[-1][1]:.0f} MB)")
        leftovers = []
        if Path(f"/dev/shm/plem_{ROBOT}").exists():
            leftovers.append(f"/dev/shm/plem_{ROBOT}")
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit():
                try:
                    cmd = (entry / "cmdline").read_bytes().decode(errors="replace")
                except OSError:
                    continue
                if str(self.root) in cmd:
                    leftovers.append(f"pid {entry.name}")
        with socket.socket() as s:
            # a socket in TIME_WAIT is no open port: nobody listens; SO_REUSEADDR binds
            # past it, never past a listener
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", self.port))
                s.listen()
            except OSError:
                leftovers.append(f"port {self.port}")
        print(f"plem-launch exit code {code}; left behind: {leftovers or 'nothing'}")
        ok &= not leftovers
        print("faults:", "; ".join(self.faults) or "none")
        print("RESULT:", "PASS" if ok else "FAIL")
        return 0 if ok else 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--quiet", type=float, default=60.0, help="s of quiet baseline")
    parser.add_argument("--smoke", action="store_true", help="10 s quiet, 30 s load")
    parser.add_argument("--robot", default=ROBOT,
                        help="its robot name (two soaks at once need two: each its segment)")
    args = parser.parse_args()
    globals()["ROBOT"] = args.robot
    if args.smoke:
        return Soak(10.0, 30.0).run()
    return Soak(args.quiet, args.minutes * 60).run()


if __name__ == "__main__":
    sys.exit(main())
