"""Honest answers across restarts: a goal whose controller manager dies ends ABORTED, in the
Python client and through the bridge (issue 18: it waited for ever, and GoalHandle.result
raised TimeoutError after its timeout); a restarted RT driver finds the simulated arm where
it was."""

import json
import os
import signal
import time
from pathlib import Path

import pytest

from conftest import Launch, free_port, node_pids, run_plem, trajectory_mode, wait_for
from plem_runtime.bus import messages as m
from plem_runtime.client import SERVER_LOST, RobotClient


def component_pid(launch: Launch, component: str) -> int:
    pids = [p for p in node_pids(str(launch.root))
            if f"nodes.{component}" in Path(f"/proc/{p}/cmdline").read_bytes().decode(
                errors="replace")]
    assert len(pids) == 1, pids
    return pids[0]


@pytest.mark.parametrize("via,sig", [("client", signal.SIGKILL), ("client", signal.SIGSTOP),
                                     ("bridge", signal.SIGKILL)])
def test_a_goal_whose_controller_manager_dies_ends_aborted(tmp_path, via, sig):
    import websockets.sync.client as wsc

    port = free_port()
    with Launch(tmp_path, f"bridge_port:={port}", "ai_server:=false", "planner:=false",
                env={"PLEM_BRIDGE_READONLY_TOKEN": ""}) as launch:
        launch.ready()
        client = RobotClient("wim", connect=[launch.endpoint])
        cm = None
        try:
            trajectory_mode(client)
            state = client.joint_state()
            target = [h + 0.3 for h in state.position]
            if via == "client":
                handle = client.follow_joint_trajectory(state.name, [(target, 30.0)])
                assert handle.accepted, handle.reason
                cm = component_pid(launch, "controller_manager")
                os.kill(cm, sig)
                # a crash: at once; a hang: once the supervisor has found and killed it
                result = handle.result(timeout=60)
                assert result.status is m.GoalStatus.ABORTED, result
                assert result.error_code == SERVER_LOST and "went away" in \
                    result.error_string, result
                return
            with wsc.connect(f"ws://127.0.0.1:{port}/") as ws:
                ws.send(json.dumps({
                    "op": "send_action_goal", "id": "g", "feedback": True,
                    "action": "/wim/arm_controller/follow_joint_trajectory",
                    "args": {"trajectory": {"joint_names": state.name, "points": [
                        {"positions": target, "time_from_start": {"sec": 30,
                                                                  "nanosec": 0}}]}}}))
                first = json.loads(ws.recv(10))  # accepted and running: its feedback
                assert first["op"] == "action_feedback", first
                cm = component_pid(launch, "controller_manager")
                os.kill(cm, sig)
                result = first
                while result["op"] == "action_feedback":
                    result = json.loads(ws.recv(60))
            assert result["op"] == "action_result" and result["id"] == "g", result
            assert result["status"] == 6 and result["result"] is False, result  # ABORTED
            assert "went away" in result["values"]["error_string"], result
            assert result["values"]["error_code"] == SERVER_LOST
        finally:
            if cm is not None and sig == signal.SIGSTOP:
                try:
                    os.kill(cm, signal.SIGCONT)
                except ProcessLookupError:
                    pass
            client.close()


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_a_restarted_rt_driver_keeps_the_simulated_arm_where_it_was(tmp_path, sig):
    """After an RT driver restart the simulated joints reset to the start pose, a 0.8-1.2 rad
    step (issue 18). A crash leaves its stale segment, a stop its state in the launch
    folder: the next driver (restarted after the crash, or by the operator after the stop)
    resumes there."""
    with Launch(tmp_path, "ai_server:=false", "planner:=false", "bridge:=false") as launch:
        launch.ready()
        client = RobotClient("wim", connect=[launch.endpoint])
        try:
            trajectory_mode(client)
            start = client.joint_state().position
            target = list(start)
            target[0] += 0.6
            target[1] -= 0.4
            assert client.move_to(target).result(timeout=20).status is \
                m.GoalStatus.SUCCEEDED
            # a goal succeeds within its tolerance (0.01 rad): the arm may still settle, so
            # "where it was" is where it rests before the kill (against the target, 8.7 mrad
            # once failed in CI)
            wait_for(lambda: max(map(abs, client.joint_state().velocity)) < 1e-4, 20,
                     what="the arm at rest")
            before = client.joint_state().position
            assert max(abs(a - b) for a, b in zip(before, target)) < 0.01
            rt = component_pid(launch, "rt_driver")
            os.kill(rt, sig)
            if sig == signal.SIGTERM:
                # a stop from outside ends it cleanly (exit 0): under its on-failure policy
                # it stays down, as systemd's clean exit, until an operator restarts it
                launch.wait_line("rt_driver: running -> exited")
                r = run_plem("restart", "wim", "rt_driver", "--connect", launch.endpoint)
                assert r.returncode == 0, r.stderr
            wait_for(lambda: [p for p in node_pids(str(launch.root)) if p != rt and
                              "nodes.rt_driver" in Path(f"/proc/{p}/cmdline").read_bytes()
                              .decode(errors="replace")], 30, what="a new RT driver")
            launch.wait_line("the simulated arm resumes where it was", 30)
            after = client.joint_state(newer_than=time.time() + 0.5).position
            assert max(abs(a - b) for a, b in zip(after, before)) < 1e-3, (after, before)
        finally:
            client.close()
