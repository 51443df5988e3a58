"""No request without an answer: a goal whose controller manager dies ends ABORTED, in the
Python client and through the bridge (issue 18: it waited for ever, and GoalHandle.result
raised TimeoutError after its timeout)."""

import json
import os
import signal
from pathlib import Path

import pytest

from conftest import Launch, free_port, node_pids, trajectory_mode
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
