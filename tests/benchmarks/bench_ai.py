"""Benchmark: the AI server on the simulated arm (wim_description).

    python tests/benchmarks/bench_ai.py

Prints, for a policy in the AI server (hold), a remote Zenoh policy (this process answering
plem/wim/ai/policy/bench/infer) and a remote openpi policy (an openpi server in this
process): observation -> command sent and observation -> accepted by the controller, p50
and p99, from ai/status. Then the streamed trajectory of a replayed recording: tracking
error against the recording and the jitter of the executed motion (the RMS and max of the
change in acceleration between joint states, and any stop-and-go). Then a hostile policy
(NaN, jumps, out of range): the rejections by reason and any violation reaching the arm.

Targets: in-process observation -> command under 5 ms at p99; no violation past the filter.
"""

from __future__ import annotations

import asyncio
import math
import os
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.ai.openpi import OpenpiServer
from plem_runtime.client import RobotClient

from bench_common import free_port, launch as launch_stack

SECONDS = 8.0


def launch(root: str, port: int) -> subprocess.Popen:
    return launch_stack(root, f"zenoh_listen:=tcp/127.0.0.1:{port}", f"ai_port:={free_port()}",
                        "planner:=false", "bridge:=false")


def hold_chunk(obs: m.Observation) -> m.ActionChunk:
    return m.ActionChunk(joint_names=list(obs.joint_names), positions=[list(obs.positions)] * 10,
                         dt=1 / 30, observation_stamp=obs.stamp)


def run(client: RobotClient, statuses: list, policy: str, params: dict) -> m.AiStatus:
    ack = client.bus.request(keys.AI_START, m.AiStartRequest(policy=policy, params=params),
                             timeout=10)
    assert ack.ok, ack.reason
    time.sleep(SECONDS)
    status = statuses[-1]
    client.bus.request(keys.AI_STOP, m.EmptyRequest(), timeout=10)
    return status


def report(name: str, st: m.AiStatus) -> None:
    print(f"{name:<22} obs->command p50 {st.command_ms_p50:5.2f} ms p99 {st.command_ms_p99:5.2f}"
          f" ms | obs->accepted p50 {st.latency_ms_p50:5.2f} ms p99 {st.latency_ms_p99:5.2f} ms"
          f" | infer p50 {st.infer_ms_p50:5.2f} ms | {st.chunks} chunks, "
          f"{st.inference_hz:.1f} Hz, rejected {sum(st.rejected.values())}")


def main() -> int:
    with tempfile.TemporaryDirectory() as root:
        port = free_port()
        proc = launch(root, port)
        client = RobotClient("wim", connect=[f"tcp/127.0.0.1:{port}"])
        statuses: list[m.AiStatus] = []
        states: list[m.JointState] = []
        client.bus.subscribe(keys.AI_STATUS, statuses.append)
        client.bus.subscribe(keys.JOINT_STATES, states.append)
        try:
            assert client.set_mode("TRAJECTORY").accepted
            client.joint_state()
            report("in-process (hold)", run(client, statuses, "hold", {}))
            client.bus.serve(keys.AI_POLICY_INFER, lambda req: hold_chunk(req.observation),
                             threaded=True, name="bench")
            report("remote Zenoh", run(client, statuses, "remote_zenoh", {"name": "bench"}))
            oport = free_port()

            def openpi_infer(obs):
                state = np.asarray(obs["observation/state"], dtype=np.float32)
                return {"actions": np.tile(state, (10, 1))}

            server = OpenpiServer(openpi_infer, {"name": "bench"}, port=oport)
            loop, stop, up = asyncio.new_event_loop(), asyncio.Event(), threading.Event()
            th = threading.Thread(target=lambda: loop.run_until_complete(
                server.serve(stop, up.set)), daemon=True)
            th.start()
            up.wait(10)
            report("remote openpi", run(client, statuses, "remote_openpi", {"port": oport}))
            loop.call_soon_threadsafe(stop.set)
            th.join(10)

            # the streamed trajectory: a 4 s recording, joint 0 through 0.6 rad and back
            home = list(client.joint_state().position)
            rec = os.path.join(root, "wave.csv")
            ref = lambda t: home[0] + 0.3 * (1 - math.cos(2 * math.pi * t / 4.0))  # noqa: E731
            with open(rec, "w") as f:
                f.write("time," + ",".join(states[-1].name) + "\n")
                for k in range(201):
                    q = list(home)
                    q[0] = ref(0.02 * k)
                    f.write(f"{0.02 * k}," + ",".join(f"{x:.6f}" for x in q) + "\n")
            since = len(states)
            st = run(client, statuses, "replay", {"file": rec})
            seq = [s for s in states[since:]]
            t0 = seq[0].stamp
            # the replay starts at the first observation: align on the best offset
            best = min(((sum((s.position[0] - ref(min(max(s.stamp - t0 - d, 0), 4.0))) ** 2
                             for s in seq), d) for d in np.arange(0.0, 1.0, 0.002)),
                       key=lambda x: x[0])[1]
            t0 += best
            moving = [s for s in seq if 0.0 <= s.stamp - t0 <= 4.0]
            err = [abs(s.position[0] - ref(s.stamp - t0)) for s in moving]
            if os.environ.get("BENCH_DEBUG"):
                for s_ in moving[::20]:
                    print(f"  t {s_.stamp - t0:5.2f} q {s_.position[0]:.4f} ref "
                          f"{ref(s_.stamp - t0):.4f} v {s_.velocity[0]:.3f}")
            acc = [(b.velocity[0] - a.velocity[0]) / (b.stamp - a.stamp)
                   for a, b in zip(seq, seq[1:]) if b.stamp > a.stamp]
            dacc = [b - a for a, b in zip(acc, acc[1:])]
            mid = [s for s in moving if 0.3 < (s.stamp - t0) < 1.7 or 2.3 < (s.stamp - t0) < 3.7]
            dips = sum(1 for s in mid if abs(s.velocity[0]) < 0.02)
            print(f"replay (4 s, 0.6 rad): tracking error max {max(err) * 1e3:.2f} mrad, "
                  f"rms {math.sqrt(sum(e * e for e in err) / len(err)) * 1e3:.2f} mrad | "
                  f"acceleration jitter (change between 100 Hz joint states) rms "
                  f"{math.sqrt(sum(x * x for x in dacc) / len(dacc)):.3f} rad/s^2, max "
                  f"{max(map(abs, dacc)):.3f} | stop-and-go samples {dips} | "
                  f"{st.chunks} chunks, {st.starvations} starvations, rejected {st.rejected} "
                  f"{st.last_error}")

            # a hostile policy
            calls = [0]

            def hostile(req):
                obs = req.observation
                calls[0] += 1
                k = calls[0] % 4
                rows = [list(obs.positions)] * 10
                if k == 1:
                    rows = [[math.nan] * len(rows[0])] * 10
                elif k == 2:
                    rows = [[x + 0.8 for x in obs.positions]] * 10
                elif k == 3:
                    rows = [[x + 50.0 for x in obs.positions]] * 10
                return m.ActionChunk(joint_names=list(obs.joint_names), positions=rows,
                                     dt=1 / 30, observation_stamp=obs.stamp)

            client.bus.serve(keys.AI_POLICY_INFER, hostile, threaded=True, name="hostile")
            since = len(states)
            home = list(states[-1].position)
            st = run(client, statuses, "remote_zenoh", {"name": "hostile"})
            worst = max(abs(a - b) for s in states[since:] for a, b in zip(s.position, home))
            nan = any(not math.isfinite(x) for s in states[since:] for x in s.position)
            print(f"hostile policy ({calls[0]} chunks, 3 of 4 hostile): rejected "
                  f"{dict(sorted(st.rejected.items()))}; arm moved at most {worst * 1e3:.3f} "
                  f"mrad, NaN reached the arm: {nan}")
        finally:
            client.close()
            proc.terminate()
            proc.wait(30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
