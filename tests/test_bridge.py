"""The bridge with clients no one here wrote: roslibpy (Python) and roslib (Node), plus raw
WebSocket clients for the protocol's edges and the security rules."""

import importlib
import json
import shutil
import subprocess
import sys
import textwrap
import time

import pytest

from conftest import ROOT, ROSLIBPY_PRELUDE, Launch, free_port
from plem_runtime.client import RobotClient


def _importable(module: str) -> bool:
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True


#: roslibpy (the test extra) is needed only by the tests that run it: without it the
#: protocol's edges, fragments, floods and tokens are still tested
needs_roslibpy = pytest.mark.skipif(not _importable("roslibpy"), reason="roslibpy is not "
                                    "installed (the test extra: pip install -e '.[test]')")
NAMES = [f"joint{i}" for i in range(6)]
HOME = [0.0, 0.0, -1.57, 0.0, -1.57, 0.0]


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bridge")
    zenoh = free_port()
    port = free_port()
    while port == zenoh:  # a port just freed may be handed out twice
        port = free_port()
    launch = Launch(tmp, f"bridge_port:={port}", "ai_server:=false", "planner:=false",
                    env={"PLEM_BRIDGE_READONLY_TOKEN": ""}, port=zenoh)
    try:
        launch.ready()
        launch.bridge_port = port
        yield launch
    finally:  # a launch that never got ready is stopped too (it held robot wim's segment)
        launch.stop()


ROSLIBPY_SCRIPT = ROSLIBPY_PRELUDE + textwrap.dedent("""

    port, robot = int(sys.argv[1]), sys.argv[2]
    names = [f"joint{i}" for i in range(6)]
    home = [0.0, 0.0, -1.57, 0.0, -1.57, 0.0]
    ros = roslibpy.Ros(host="127.0.0.1", port=port)
    ros.run(timeout=10)
    out = {"topics": ros.get_topics(), "time": dict(ros.get_time())}
    states = []
    roslibpy.Topic(ros, f"/{robot}/joint_states", "sensor_msgs/msg/JointState").subscribe(
        states.append)
    wait_for(lambda: len(states) > 5)
    out["state"] = states[-1]
    svc = roslibpy.Service(ros, f"/{robot}/controller_manager/list_controllers",
                           "controller_manager_msgs/srv/ListControllers")
    out["controllers"] = svc.call(roslibpy.ServiceRequest())["controller"]
    mode = roslibpy.Topic(ros, f"/{robot}/robot_mode_command", "plem_msgs/msg/ModeCommand")
    mode.publish(roslibpy.Message({"mode": "TRAJECTORY"}))
    rs = []
    roslibpy.Topic(ros, f"/{robot}/robot_state", "plem_msgs/msg/RobotState").subscribe(
        rs.append)
    wait_for(lambda: rs and rs[-1]["accepting_commands"])
    ac = roslibpy.ActionClient(ros, f"/{robot}/arm_controller/follow_joint_trajectory",
                               "control_msgs/action/FollowJointTrajectory")
    feedback, results = [], []
    target = [0.3, 0.1, -1.4, 0.0, -1.57, 0.0]
    ac.send_goal(roslibpy.Goal({"trajectory": {"joint_names": names, "points": [
        {"positions": target, "time_from_start": {"sec": 2, "nanosec": 0}}]}}),
        results.append, feedback.append, results.append)
    wait_for(lambda: results)
    out["result"] = {"status": results[0]["status"].value, "values": results[0]["values"]}
    out["feedback"] = feedback[0] if feedback else None
    wait_for(lambda: abs(states[-1]["position"][0] - 0.3) < 0.01)
    out["reached"] = states[-1]["position"]
    results.clear()
    gid = ac.send_goal(roslibpy.Goal({"trajectory": {"joint_names": names, "points": [
        {"positions": home, "time_from_start": {"sec": 4, "nanosec": 0}}]}}),
        results.append, feedback.append, results.append)
    time.sleep(0.5)
    ac.cancel_goal(gid)
    wait_for(lambda: results)
    out["cancel"] = results[0]["status"].value
    print(json.dumps(out, default=dict))
    ros.terminate()
""")

SECURED_SCRIPT = textwrap.dedent("""
    import json, sys
    import roslibpy
    ros = roslibpy.Ros(host="127.0.0.1", port=int(sys.argv[1]),
                       headers={"Authorization": "Bearer " + sys.argv[2]})
    ros.run(timeout=10)
    svc = roslibpy.Service(ros, "/sec/set_mode", "plem_msgs/srv/SetMode")
    print(json.dumps(dict(svc.call(roslibpy.ServiceRequest({"mode": "TRAJECTORY"})))))
    ros.terminate()
""")


def run_script(script: str, *args) -> dict:
    import sys

    proc = subprocess.run([sys.executable, "-c", script, *map(str, args)],
                          capture_output=True, text=True, timeout=90)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@needs_roslibpy
def test_roslibpy_subscribes_calls_and_moves_the_arm(robot):
    out = run_script(ROSLIBPY_SCRIPT, robot.bridge_port, "wim")
    assert "/wim/joint_states" in out["topics"]
    assert abs(out["time"]["secs"] - time.time()) < 60
    assert out["state"]["name"] == NAMES
    assert set(out["state"]["header"]["stamp"]) == {"sec", "nanosec"}
    assert out["controllers"][0]["name"] == "arm_controller"
    assert out["controllers"][0]["state"] == "active"
    assert out["result"] == {"status": 4, "values": {"error_code": 0, "error_string": ""}}
    assert set(out["feedback"]) >= {"desired", "actual", "error", "joint_names"}
    assert abs(out["reached"][0] - 0.3) < 0.01
    assert out["cancel"] == 5


def test_wrong_type_and_unknown_topic_get_a_status_error(robot):
    import websockets.sync.client as wsc

    with wsc.connect(f"ws://127.0.0.1:{robot.bridge_port}/") as ws:
        ws.send(json.dumps({"op": "subscribe", "topic": "/wim/joint_states",
                            "type": "std_msgs/msg/String"}))
        msg = json.loads(ws.recv(5))
        assert msg["op"] == "status" and "std_msgs/msg/String" in msg["msg"]
        ws.send(json.dumps({"op": "subscribe", "topic": "/wim/nope"}))
        msg = json.loads(ws.recv(5))
        assert msg["op"] == "status" and "/wim/nope" in msg["msg"]
        ws.send(json.dumps({"op": "call_service", "id": "c1", "service": "no/such"}))
        msg = json.loads(ws.recv(5))
        assert msg == {"op": "service_response", "service": "no/such", "id": "c1",
                       "values": "unknown service 'no/such'", "result": False}
        assert "no/such" in json.loads(ws.recv(5))["msg"]  # and a status error
        ws.send(json.dumps({"op": "send_action_goal", "id": "g1",
                            "action": "/wim/arm_controller/follow_joint_trajectory",
                            "args": {"trajectory": {"joint_names": NAMES, "points": [
                                {"positions": HOME, "time_from_start": 1, "bogus": 1}]}}}))
        msgs = [json.loads(ws.recv(5)) for _ in range(2)]
        assert any(m["op"] == "status" and "bogus" in m["msg"] for m in msgs)
        assert any(m["op"] == "action_result" and m["status"] == 6 and m["result"] is False
                   for m in msgs)
        # the connection is still up
        ws.send(json.dumps({"op": "call_service", "id": "c2", "service": "rosapi/get_time"}))
        msg = json.loads(ws.recv(5))
        assert msg["result"] and set(msg["values"]["time"]) == {"sec", "nanosec", "secs",
                                                                "nsecs"}


def test_an_ambiguous_goal_through_the_bridge_is_rejected_with_a_reason(robot):
    import websockets.sync.client as wsc

    from plem_runtime.errors import PlemError

    with wsc.connect(f"ws://127.0.0.1:{robot.bridge_port}/") as ws:
        for gid, names in (("dup", [NAMES[0], NAMES[0]]), ("empty", [])):
            ws.send(json.dumps({"op": "send_action_goal", "id": gid,
                                "action": "/wim/arm_controller/follow_joint_trajectory",
                                "args": {"trajectory": {"joint_names": names, "points": [
                                    {"positions": [0.1] * len(names),
                                     "time_from_start": {"sec": 1, "nanosec": 0}}]}}}))
            result = next(m for m in (json.loads(ws.recv(5)) for _ in range(3))
                          if m["op"] == "action_result")
            assert result["id"] == gid and result["result"] is False, result
            text = json.dumps(result)
            assert "more than once" in text or "names no joints" in text, result
    # and in the Python client, before anything is sent
    client = RobotClient("wim", connect=[robot.endpoint])
    try:
        with pytest.raises(PlemError, match="more than once"):
            client.move_to([0.5, -0.5], joint_names=[NAMES[0], NAMES[0]])
        with pytest.raises(PlemError, match="names no joints"):
            client.move_to({})
    finally:
        client.close()


def test_a_rejected_published_trajectory_gets_a_status_error(robot):
    """A trajectory_msgs/JointTrajectory published and rejected was silent: the reason was
    only in the controller's log (issue 18)."""
    import websockets.sync.client as wsc

    topic = "/wim/arm_controller/joint_trajectory"
    cases = [("huge", NAMES, [1e9] * 6, "outside"),
             ("seven", NAMES + ["joint6"], [0.0] * 7, "joint6"),
             ("names", [f"nope{i}" for i in range(6)], [0.0] * 6, "nope0")]
    client = RobotClient("wim", connect=[robot.endpoint])
    try:
        assert client.set_mode("TRAJECTORY").accepted
        with wsc.connect(f"ws://127.0.0.1:{robot.bridge_port}/") as ws:
            for id_, names, positions, fragment in cases:
                ws.send(json.dumps({"op": "publish", "topic": topic, "id": id_, "msg": {
                    "joint_names": names, "points": [{
                        "positions": positions,
                        "time_from_start": {"sec": 2, "nanosec": 0}}]}}))
                msg = json.loads(ws.recv(5))
                assert msg["op"] == "status" and msg["level"] == "error", msg
                assert msg["id"] == id_ and fragment in msg["msg"] and "rejected" in msg["msg"]
            # an accepted one is silent, as rosbridge is
            ws.send(json.dumps({"op": "publish", "topic": topic, "id": "ok", "msg": {
                "joint_names": NAMES, "points": [{
                    "positions": client.joint_state().position,
                    "time_from_start": {"sec": 1, "nanosec": 0}}]}}))
            with pytest.raises(TimeoutError):
                ws.recv(1.5)
    finally:
        client.set_mode("BRAKED")
        client.close()


GOAL = "/wim/arm_controller/follow_joint_trajectory"


def action(args: dict, id_: str = "bad") -> dict:
    return {"op": "send_action_goal", "id": id_, "action": GOAL, "args": args}


def traj(**point) -> dict:
    return {"trajectory": {"joint_names": NAMES, "points": [
        {"positions": HOME, "time_from_start": {"sec": 1, "nanosec": 0}, **point}]}}


WRONG_TYPES = [
    ("nested", '{"op": "publish", "topic": "/wim/robot_mode_command", "msg": ' +
     "[" * 50000 + "]" * 50000 + "}"),
    ("type 5", {"op": "subscribe", "topic": "/wim/joint_states", "type": 5}),
    ("topic_type str", {"op": "call_service", "service": "/rosapi/topic_type", "args": "x"}),
    ("topic_type num", {"op": "call_service", "service": "/rosapi/topic_type", "args": 5}),
    ("service_type", {"op": "call_service", "service": "/rosapi/service_type",
                      "args": {"service": 5}}),
    ("joint_names 5", action({"trajectory": {"joint_names": 5, "points": []}})),
    ("time str", action(traj(time_from_start="1"))),
    ("time list", action(traj(time_from_start=[1, 0]))),
    ("stamp str", action({"trajectory": {"header": {"stamp": "now"}, "joint_names": NAMES,
                                         "points": []}})),
    ("tolerance str", action({**traj(), "path_tolerance": [{"name": "joint0",
                                                            "position": "0.1"}]})),
    ("goal_time list", action({**traj(), "goal_time_tolerance": [1]})),
    ("publish msg list", {"op": "publish", "topic": "/wim/arm_controller/joint_trajectory",
                          "msg": [1, 2]}),
    ("switch str", {"op": "call_service", "service":
                    "/wim/controller_manager/switch_controller",
                    "args": {"activate_controllers": "arm_controller"}}),
    ("throttle str", {"op": "subscribe", "topic": "/wim/joint_states", "throttle_rate": "x"}),
]


@pytest.mark.parametrize("case,message", WRONG_TYPES, ids=[c for c, _ in WRONG_TYPES])
def test_wrong_types_get_a_status_and_the_connection_lives(robot, case, message):
    """Each of these closed the connection with 1011 and logged a traceback (issue 18)."""
    import websockets.sync.client as wsc

    with wsc.connect(f"ws://127.0.0.1:{robot.bridge_port}/", max_size=None) as ws:
        ws.send(message if isinstance(message, str) else json.dumps(message))
        replies = []
        while not any(r["op"] == "status" for r in replies):
            replies.append(json.loads(ws.recv(5)))
        status = next(r for r in replies if r["op"] == "status")
        assert status["level"] == "error" and "Traceback" not in status["msg"], status
        # answered by the typed path (naming the field), not by the last net
        assert " failed: " not in status["msg"], status
        ws.send(json.dumps({"op": "call_service", "id": "alive",
                            "service": "/rosapi/get_time"}))
        reply = next(r for r in (json.loads(ws.recv(5)) for _ in range(4))
                     if r.get("id") == "alive")
        assert reply["result"] is True
    assert "connection handler failed" not in robot.text
    assert "Traceback" not in robot.text and "' failed: " not in robot.text


def test_fragments_are_capped_across_ids(robot):
    import websockets.sync.client as wsc
    from websockets.exceptions import ConnectionClosed

    part = "x" * (1024 * 1024)
    with wsc.connect(f"ws://127.0.0.1:{robot.bridge_port}/", max_size=None) as ws:
        with pytest.raises(ConnectionClosed) as info:
            for n in range(40):  # never completed: each id holds its first part
                ws.send(json.dumps({"op": "fragment", "id": f"f{n}", "num": 0, "total": 2,
                                    "data": part}))
            ws.recv(5)
        assert info.value.rcvd.code == 1009, info.value


def test_status_level_and_names_echoed_as_written(robot):
    import websockets.sync.client as wsc

    with wsc.connect(f"ws://127.0.0.1:{robot.bridge_port}/") as ws:
        ws.send(json.dumps({"op": "set_level", "level": "none"}))
        ws.send(json.dumps({"op": "subscribe", "topic": "/wim/nope"}))  # no status now
        ws.send(json.dumps({"op": "subscribe", "topic": "wim/joint_states",
                            "throttle_rate": 200, "queue_length": 1}))
        first = json.loads(ws.recv(5))
        assert first["op"] == "publish" and first["topic"] == "wim/joint_states"
        t0 = time.monotonic()
        for _ in range(5):
            json.loads(ws.recv(5))
        rate = 5 / (time.monotonic() - t0)
        assert rate < 7  # throttled to one per 200 ms (100 Hz underneath)


def test_fragments_are_reassembled(robot):
    import websockets.sync.client as wsc

    call = json.dumps({"op": "call_service", "id": "frag", "service": "/rosapi/topics"})
    parts = [call[i:i + 10] for i in range(0, len(call), 10)]
    with wsc.connect(f"ws://127.0.0.1:{robot.bridge_port}/") as ws:
        for n, part in enumerate(parts):
            ws.send(json.dumps({"op": "fragment", "id": "f1", "num": n, "total": len(parts),
                                "data": part}))
        msg = json.loads(ws.recv(5))
        assert msg["id"] == "frag" and "/wim/joint_states" in msg["values"]["topics"]


@pytest.mark.parametrize("payload,code", [("{not json", 1007), ("x" * (5 * 1024 * 1024), 1009)])
def test_a_bad_client_is_closed_and_others_are_not(robot, payload, code):
    import websockets.sync.client as wsc
    from websockets.exceptions import ConnectionClosed

    with wsc.connect(f"ws://127.0.0.1:{robot.bridge_port}/") as good, \
            wsc.connect(f"ws://127.0.0.1:{robot.bridge_port}/", max_size=None) as bad:
        good.send(json.dumps({"op": "subscribe", "topic": "/wim/joint_states"}))
        json.loads(good.recv(5))
        bad.send(payload)
        with pytest.raises(ConnectionClosed) as info:
            bad.recv(5)
        assert info.value.rcvd.code == code and info.value.rcvd.reason
        assert json.loads(good.recv(5))["op"] == "publish"


def test_a_flood_closes_only_that_client(robot):
    import websockets.sync.client as wsc
    from websockets.exceptions import ConnectionClosed

    with wsc.connect(f"ws://127.0.0.1:{robot.bridge_port}/") as good, \
            wsc.connect(f"ws://127.0.0.1:{robot.bridge_port}/") as flood:
        good.send(json.dumps({"op": "subscribe", "topic": "/wim/joint_states"}))
        json.loads(good.recv(5))
        with pytest.raises(ConnectionClosed) as info:
            for _ in range(5000):
                flood.send(json.dumps({"op": "set_level", "level": "error"}))
            flood.recv(5)
        assert info.value.rcvd is None or info.value.rcvd.code == 1008
        assert json.loads(good.recv(5))["op"] == "publish"


def test_a_page_from_another_site_cannot_command_the_arm(robot):
    """A WebSocket with Origin: http://evil.example.com switched the mode to TRAJECTORY:
    any page in a browser on the robot PC could command the arm (issue 27)."""
    import urllib.error
    import urllib.request

    import websockets.sync.client as wsc
    from websockets.exceptions import InvalidStatus

    url = f"ws://127.0.0.1:{robot.bridge_port}/"

    def mode_lines():
        return [ln for ln in robot.output if "[rt_driver]" in ln and "mode" in ln]
    before = mode_lines()
    with pytest.raises(InvalidStatus) as info:
        with wsc.connect(url, origin="http://evil.example.com") as ws:
            ws.send(json.dumps({"op": "publish", "topic": "/wim/robot_mode_command",
                                "msg": {"mode": "TRAJECTORY"}}))
            ws.recv(2)
    assert info.value.response.status_code == 403
    assert b"origins" in info.value.response.body
    req = urllib.request.Request(f"http://127.0.0.1:{robot.bridge_port}/",
                                 headers={"Origin": "http://evil.example.com"})
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(req, timeout=10)
    assert err.value.code == 403
    assert mode_lines() == before
    # the bridge's own page, and clients that send no Origin, are served
    with wsc.connect(url, origin=f"http://127.0.0.1:{robot.bridge_port}") as ws:
        ws.send(json.dumps({"op": "call_service", "id": "t", "service": "/rosapi/get_time"}))
        assert json.loads(ws.recv(5))["result"] is True


def test_dashboard_page_is_served(robot):
    import urllib.request

    body = urllib.request.urlopen(f"http://127.0.0.1:{robot.bridge_port}/").read().decode()
    assert "<title>PLEM dashboard: wim</title>" in body and "https://" not in body
    health = urllib.request.urlopen(f"http://127.0.0.1:{robot.bridge_port}/healthz").read()
    assert health == b"ok\n"


ROSLIB_SCRIPT = textwrap.dedent("""
    import * as ROSLIB from "roslib";
    const ros = new ROSLIB.Ros({url: process.argv[2]});
    const out = {};
    const done = () => { if (out.position && out.controllers) {
        console.log(JSON.stringify(out)); process.exit(0); } };
    ros.on("error", (e) => { console.error("error", e); process.exit(2); });
    const topic = new ROSLIB.Topic({ros, name: "/wim/joint_states",
                                    messageType: "sensor_msgs/msg/JointState"});
    topic.subscribe((m) => { out.position = m.position; done(); });
    const svc = new ROSLIB.Service({ros, name: "/wim/controller_manager/list_controllers",
                                    serviceType: "controller_manager_msgs/srv/ListControllers"});
    svc.callService({}, (r) => { out.controllers = r.controller.map((c) => c.name); done(); },
                    (e) => { console.error("service failed", e); process.exit(3); });
    setTimeout(() => { console.error("timeout", JSON.stringify(out)); process.exit(4); }, 15000);
""")


@pytest.fixture(scope="module")
def roslib_dir(tmp_path_factory):
    if not shutil.which("npm") or not shutil.which("node"):
        pytest.skip("node and npm are not installed")
    where = tmp_path_factory.mktemp("roslib")
    proc = subprocess.run(["npm", "install", "--silent", "--no-audit", "--no-fund",
                           "roslib@2.1.0", "ws@8"], cwd=where, capture_output=True, text=True,
                          timeout=300)
    if proc.returncode != 0:
        pytest.skip(f"npm could not install roslib: {proc.stderr[-300:]}")
    (where / "client.mjs").write_text(ROSLIB_SCRIPT)
    return where


def test_roslib_under_node_subscribes_and_calls(robot, roslib_dir):
    proc = subprocess.run(["node", "client.mjs", f"ws://127.0.0.1:{robot.bridge_port}"],
                          cwd=roslib_dir, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(out["position"]) == 6 and out["controllers"] == ["arm_controller"]


# --- security -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("secured")
    port = free_port()
    launch = Launch(tmp, f"bridge_port:={port}", "ai_server:=false", "planner:=false",
                    "robot_name:=sec",
                    env={"PLEM_BRIDGE_TOKEN": "op-secret", "PLEM_BRIDGE_READONLY_TOKEN": "ro"})
    launch.ready()
    launch.bridge_port = port
    yield launch
    launch.stop()


def test_tokens_auth_and_read_only(secured):
    import websockets.sync.client as wsc
    from websockets.exceptions import ConnectionClosed

    url = f"ws://127.0.0.1:{secured.bridge_port}/"
    with wsc.connect(url) as ws:  # no auth: refused
        ws.send(json.dumps({"op": "subscribe", "topic": "/sec/joint_states"}))
        with pytest.raises(ConnectionClosed):
            while True:
                ws.recv(5)
    with wsc.connect(url) as ws:  # read-only via the auth op: reads yes, commands no
        ws.send(json.dumps({"op": "auth", "mac": "ro"}))
        ws.send(json.dumps({"op": "subscribe", "topic": "/sec/joint_states"}))
        assert json.loads(ws.recv(5))["op"] == "publish"
        ws.send(json.dumps({"op": "call_service", "id": "m", "service": "/sec/set_mode",
                            "args": {"mode": "TRAJECTORY"}}))
        reply = next(m for m in (json.loads(ws.recv(5)) for _ in range(50))
                     if m.get("id") == "m")
        assert reply["result"] is False and "read-only" in reply["values"]


@needs_roslibpy
def test_an_operator_token_in_a_header_may_command(secured):
    assert run_script(SECURED_SCRIPT, secured.bridge_port, "op-secret")["accepted"] is True


def test_without_roslibpy_only_the_tests_that_run_it_are_skipped():
    """The module was skipped whole without roslibpy, the tests of fragments, floods and
    tokens with it, though they speak raw WebSocket."""
    block = "import sys; sys.modules['roslibpy'] = None; import pytest; " \
            "sys.exit(pytest.main(sys.argv[1:]))"
    proc = subprocess.run([sys.executable, "-c", block, __file__, "--collect-only", "-q",
                           "-p", "no:cacheprovider"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    collected = {line.split("::")[1].split("[")[0] for line in proc.stdout.splitlines()
                 if "::" in line}
    for name in ("test_fragments_are_reassembled", "test_a_flood_closes_only_that_client",
                 "test_tokens_auth_and_read_only",
                 "test_roslibpy_subscribes_calls_and_moves_the_arm"):
        assert name in collected, proc.stdout[-2000:]
    proc = subprocess.run([sys.executable, "-c", block, __file__, "-q", "-rs", "-p",
                           "no:cacheprovider", "-k", "roslibpy_subscribes or operator_token"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "2 skipped" in proc.stdout, proc.stdout[-2000:]
    assert "roslibpy is not installed" in proc.stdout


def test_binding_beyond_loopback_needs_a_token(tmp_path):
    port = free_port()
    with Launch(tmp_path, f"bridge_port:={port}", "bridge_host:=0.0.0.0",
                "ai_server:=false", "planner:=false", "robot_name:=open",
                env={"PLEM_BRIDGE_TOKEN": ""}) as launch:
        launch.wait_line("refuses to listen on 0.0.0.0 without authentication", timeout=30)
