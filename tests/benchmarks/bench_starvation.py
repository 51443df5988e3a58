"""Benchmark: how long commands take to be answered while a flood of IK calls with a huge
timeout on an unreachable pose runs (issue 27.4), quiet beside flooded.

    python tests/benchmarks/bench_starvation.py [samples] [flooders]

The default robot under its own name (plem-launch with the bridge), then, each quiet and
under the flood:

- over Zenoh (``flooders`` threads each keep one IK call with ``timeout: 1e6`` in flight):
  set_mode, a plan, a FollowJointTrajectory goal and its cancel (to the Ack and to the
  CANCELED result), and an execute's goal start (the planner plans and sends it);
- through the bridge (``flooders`` WebSocket connections each keep one ``planner/ik`` service
  call in flight): an operator's ``send_action_goal``, then ``cancel_action_goal``, to its
  ``action_result``;
- an operator's restart of the flooded planner: the time to its exit, and its exit code.

A call that gets no answer within ``LIMIT`` s counts as ``LIMIT`` (printed ``>=``). No
targets: the figures go beside the quiet ones, before and after a change.
"""

from __future__ import annotations

import json
import os
import re
import statistics
import sys
import tempfile
import threading
import time

import msgspec
from bench_common import free_port, launch

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus
from plem_runtime.client import RobotClient
from plem_runtime.errors import ZenohError

LIMIT = 30.0  # s: the longest wait for one answer
ROBOT = f"starve{os.getpid()}"
NAMES = [f"joint{i}" for i in range(6)]
IK_FLOOD = {"pose": {"position": [4.0, 0.0, 0.0]}, "timeout": 1e6}


def timed(call) -> float:
    """Seconds ``call()`` took to be answered; LIMIT when it failed to be (no answer)."""
    t0 = time.monotonic()
    try:
        call()
    except (ZenohError, TimeoutError):
        return LIMIT
    return min(LIMIT, time.monotonic() - t0)


class Flood:
    """Threads each keeping one call in flight until stopped; counts how the calls end."""

    def __init__(self, n: int, call) -> None:
        self.ended: dict[str, int] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._run, args=(call,), daemon=True)
                         for _ in range(n)]
        for t in self._threads:
            t.start()

    def _run(self, call) -> None:
        while not self._stop.is_set():
            outcome = call()
            with self._lock:
                self.ended[outcome] = self.ended.get(outcome, 0) + 1

    def stop(self) -> dict[str, int]:
        self._stop.set()
        for t in self._threads:
            t.join(LIMIT + 5)
        return dict(self.ended)


def zenoh_ik(bus: Bus):
    def call() -> str:
        try:
            reply = bus.request(keys.IK, msgspec.convert(IK_FLOOD, m.IkRequest), timeout=LIMIT)
        except ZenohError as exc:
            return "busy" if "busy" in exc.why else f"error: {exc.why[:40]}"
        return "capped" if "capped" in reply.reason else reply.error_code or "ok"
    return call


def bridge_ik(port: int):
    import websockets.sync.client as wsc

    def call() -> str:
        with wsc.connect(f"ws://127.0.0.1:{port}/") as ws:
            ws.send(json.dumps({"op": "call_service", "id": "ik",
                                "service": f"/{ROBOT}/planner/ik", "args": IK_FLOOD}))
            try:
                while True:
                    msg = json.loads(ws.recv(LIMIT + 5))
                    if msg.get("op") == "service_response":
                        break
            except TimeoutError:
                return "no answer"
        values = msg.get("values")
        if not msg.get("result"):
            return "busy" if "busy" in str(values) else f"error: {str(values)[:40]}"
        return "capped" if "capped" in values.get("reason", "") else values.get("error_code")
    return call


def zenoh_commands(client: RobotClient) -> dict[str, float]:
    """One sample of each command over Zenoh."""
    out = {"set_mode": timed(lambda: client.set_mode("TRAJECTORY")),
           "plan": timed(lambda: client.plan(joint_positions={"joint0": 0.3}))}
    state = client.joint_state()
    target = [state.position[0] + 0.3] + list(state.position[1:])
    goal = []
    out["goal accepted"] = timed(lambda: goal.append(client.follow_joint_trajectory(
        NAMES, [(target, 20.0)])))
    if goal and goal[0].accepted:
        out["cancel acked"] = timed(goal[0].cancel)
        t0 = time.monotonic()
        try:
            goal[0].result(timeout=LIMIT)
            out["cancel to result"] = time.monotonic() - t0
        except TimeoutError:
            out["cancel to result"] = LIMIT
        settle(client)
    out["execute's goal started"] = execute_start(client)
    return out


def execute_start(client: RobotClient) -> float:
    """From an execute request to its goal's first feedback; the goal is then cancelled."""
    started = threading.Event()
    sub = client.bus.session.declare_subscriber(
        client.bus.key(keys.FJT_FEEDBACK, controller="arm_controller", goal_id="*"),
        lambda sample: started.set())
    state = client.joint_state()
    runner = threading.Thread(target=lambda: timed(lambda: client.execute(
        joint_positions={"joint0": state.position[0] - 0.3}, velocity_scaling=0.1,
        timeout=LIMIT + 30)), daemon=True)
    t0 = time.monotonic()
    runner.start()
    took = time.monotonic() - t0 if started.wait(LIMIT) else LIMIT
    sub.undeclare()
    try:
        client.bus.request(keys.FJT_CANCEL, m.CancelRequest(), controller="arm_controller")
    except ZenohError:
        pass
    runner.join(LIMIT + 30)
    settle(client)
    return took


def settle(client: RobotClient) -> None:
    end = time.monotonic() + 10
    while time.monotonic() < end and max(map(abs, client.joint_state().velocity)) > 1e-3:
        time.sleep(0.05)


def bridge_cancel(port: int) -> float:
    """An operator's goal through the bridge, cancelled once it runs: cancel_action_goal to
    its action_result."""
    import websockets.sync.client as wsc

    with wsc.connect(f"ws://127.0.0.1:{port}/") as ws:
        ws.send(json.dumps({"op": "subscribe", "topic": f"/{ROBOT}/joint_states"}))
        state = json.loads(ws.recv(10))["msg"]["position"]
        ws.send(json.dumps({"op": "unsubscribe", "topic": f"/{ROBOT}/joint_states"}))
        target = [state[0] + 0.3] + state[1:]
        ws.send(json.dumps({
            "op": "send_action_goal", "id": "g", "feedback": True,
            "action": f"/{ROBOT}/arm_controller/follow_joint_trajectory",
            "args": {"trajectory": {"joint_names": NAMES, "points": [
                {"positions": target, "time_from_start": {"sec": 20, "nanosec": 0}}]}}}))
        deadline = time.monotonic() + LIMIT
        try:
            while json.loads(ws.recv(max(0.1, deadline - time.monotonic()))).get("op") != \
                    "action_feedback":
                pass
        except TimeoutError:
            return LIMIT  # the goal never started: nothing to cancel
        ws.send(json.dumps({"op": "cancel_action_goal", "id": "g",
                            "action": f"/{ROBOT}/arm_controller/follow_joint_trajectory"}))
        t0 = time.monotonic()
        try:
            while json.loads(ws.recv(max(0.1, t0 + LIMIT - time.monotonic()))).get("op") != \
                    "action_result":
                pass
        except TimeoutError:
            return LIMIT
        return time.monotonic() - t0


def show(title: str, quiet: list[dict], flooded: list[dict], ended: dict[str, int]) -> None:
    print(f"\n{title} (median and worst of {len(quiet)}, in s; flood calls ended: {ended})")
    print(f"  {'':26} {'quiet':>16} {'flooded':>16}")
    for name in quiet[0]:
        cols = []
        for rows in (quiet, flooded):
            values = [r[name] for r in rows]
            worst = max(values)
            cols.append(f"{statistics.median(values):7.3f} {'>=' if worst >= LIMIT else '  '}"
                        f"{worst:6.2f}")
        print(f"  {name:26} {cols[0]:>16} {cols[1]:>16}")


def main() -> int:
    samples = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    flooders = int(sys.argv[2]) if len(sys.argv) > 2 else 8
    with tempfile.TemporaryDirectory() as root:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        bport = free_port()
        lines: list[str] = []
        proc = launch(root, f"robot_name:={ROBOT}", f"zenoh_listen:={endpoint}",
                      f"bridge_port:={bport}", "ai_server:=false", lines=lines)
        client = RobotClient(ROBOT, connect=[endpoint])
        flood_bus = Bus.open(ROBOT, connect=[endpoint])
        try:
            client.set_mode("TRAJECTORY")
            quiet = [zenoh_commands(client) for _ in range(samples)]
            flood = Flood(flooders, zenoh_ik(flood_bus))
            flooded = [zenoh_commands(client) for _ in range(samples)]
            show("over Zenoh, beside a Zenoh IK flood", quiet, flooded, flood.stop())

            quiet = [{"bridge cancel to result": bridge_cancel(bport)} for _ in range(samples)]
            flood = Flood(flooders, bridge_ik(bport))
            flooded = [{"bridge cancel to result": bridge_cancel(bport)}
                       for _ in range(samples)]
            show("through the bridge, beside a bridge IK flood", quiet, flooded, flood.stop())

            flood = Flood(flooders, zenoh_ik(flood_bus))
            t0 = time.monotonic()
            client.bus.request(keys.SUPERVISOR_RESTART, m.RestartRequest(component="planner"))
            stopped = None
            while stopped is None and time.monotonic() < t0 + LIMIT:
                stopped = next((ln for ln in lines if "planner: stopping -> stopped" in ln),
                               None)
                time.sleep(0.01)
            took = time.monotonic() - t0
            flood.stop()
            code = re.search(r"exit code (-?\d+)", stopped or "")
            print(f"\nplanner restart under the flood: stopped after {took:.2f} s, exit code "
                  f"{code.group(1) if code else 'none'}"
                  + ("; forced out" if any("forcing it out" in ln or "did not stop" in ln
                                           for ln in lines) else ""))
        finally:
            client.close()
            flood_bus.close()
            proc.send_signal(2)
            proc.wait(60)
    return 0


if __name__ == "__main__":
    sys.exit(main())
