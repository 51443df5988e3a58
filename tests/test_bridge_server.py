"""The bridge's server in this process, on a router of the test's, with the services it calls
served here too (a set_mode, a controller, a slow IK): who may use it (browser origins,
tokens for the dashboard and its files) and its bounds (connections, subscriptions, calls in
flight, the pools that keep a command from waiting behind reads, timeouts, files read off
the event loop). Issue 27."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import threading
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from conftest import free_port, wait_for
from plem_runtime.bridge.server import IK_TIMEOUT_MAX, Bridge, BridgeConfig, serve
from plem_runtime.bridge.web_files import WebFiles
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus
from plem_runtime.plan import JointPlan

JOINTS = [JointPlan(name=f"j{i}", type="revolute", min_position=-2.0, max_position=2.0,
                    max_velocity=2.0, max_acceleration=5.0, max_jerk=50.0) for i in range(2)]
TOKENS = {"op-secret": "operator", "mon-secret": "monitor"}


class LocalBridge:
    """``serve()`` in a thread with its own event loop, for robot ``robot``."""

    def __init__(self, router: str, robot: str, web: WebFiles | None = None, **config) -> None:
        self.robot = robot
        self.bus = Bus.open(robot, connect=[router])
        self.loop = asyncio.new_event_loop()
        self.port = free_port()
        self.config = BridgeConfig(port=self.port, **config)
        self.bridge = Bridge(self.bus, robot, ["arm_controller"], JOINTS, self.loop, self.config)
        self.bridge.web = web
        self.stop = asyncio.Event()
        self.error: list[BaseException] = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        wait_for(lambda: self.bridge.listening.is_set() or self.error, what="the bridge")
        assert not self.error, self.error

    def _run(self) -> None:
        try:
            self.loop.run_until_complete(serve(self.bridge, self.stop))
        except BaseException as exc:  # reported by the test
            self.error.append(exc)

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/"

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.stop.set)
        self.thread.join(20)
        self.bridge.close()
        self.loop.close()
        self.bus.close()


@contextlib.contextmanager
def closing_all(make):
    """A factory whose products are closed at the end (a fixture's body)."""
    made = []

    def made_one(*args, **kw):
        made.append(make(len(made), *args, **kw))
        return made[-1]
    try:
        yield made_one
    finally:
        for thing in made:
            thing.close()


@pytest.fixture
def local(router, request):
    with closing_all(lambda n, **config: LocalBridge(
            router, f"lb{n}{request.node.name[-20:]}".replace("[", "").replace("]", ""),
            **config)) as make:
        yield make


def connect(url, **kw):
    import websockets.sync.client as wsc

    return wsc.connect(url, **kw)


def refused(url, **kw) -> tuple[int, str]:
    from websockets.exceptions import InvalidStatus

    with pytest.raises(InvalidStatus) as info:
        connect(url, **kw).close()
    return info.value.response.status_code, info.value.response.body.decode()


def recv_id(ws, id_, timeout=10.0):
    """The next message with this id (others that come first are skipped)."""
    while True:
        msg = json.loads(ws.recv(timeout))
        if msg.get("id") == id_:
            return msg


def recv_ids(ws, ids, timeout=10.0) -> dict:
    """The messages with these ids, in whatever order they come (calls run concurrently)."""
    got = {}
    while set(ids) - set(got):
        msg = json.loads(ws.recv(timeout))
        if msg.get("id") in ids and msg.get("op") != "status":
            got[msg["id"]] = msg
    return got


def http(url, headers=None):
    """(status, headers, body) of a GET."""
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as reply:
            return reply.status, reply.headers, reply.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.headers, exc.read()


# --- origins ---------------------------------------------------------------------------------
def test_a_foreign_origin_is_refused_at_the_handshake_unless_listed(local):
    b = local()
    status, body = refused(b.url, origin="http://evil.example.com")
    assert status == 403 and "not allowed" in body and "origins" in body
    status, _, body = http(f"http://127.0.0.1:{b.port}/", {"Origin": "http://evil.example.com"})
    assert status == 403
    for origin in (None, f"http://127.0.0.1:{b.port}", f"http://localhost:{b.port}"):
        with connect(b.url, origin=origin) as ws:
            ws.send(json.dumps({"op": "call_service", "id": "t", "service": "/rosapi/get_time"}))
            assert recv_id(ws, "t")["result"] is True
    listed = local(origins=["http://robot-pc.example:9090"])
    with connect(listed.url, origin="http://robot-pc.example:9090") as ws:
        ws.send(json.dumps({"op": "call_service", "id": "t", "service": "/rosapi/get_time"}))
        assert recv_id(ws, "t")["result"] is True
    assert refused(listed.url, origin="http://evil.example.com")[0] == 403


# --- tokens for the dashboard and its files ------------------------------------------------------
def mesh_files(tmp_path: Path) -> WebFiles:
    mesh = tmp_path / "box.stl"
    mesh.write_bytes(b"solid box\nendsolid box\n")
    urdf = f'<robot name="r"><link name="a"><visual><geometry><mesh filename="file://{mesh}"/>' \
           "</geometry></visual></link></robot>"
    return WebFiles(urdf)


def test_with_tokens_the_dashboard_and_its_files_need_one(local, tmp_path):
    b = local(tokens=TOKENS, web=mesh_files(tmp_path))
    base = f"http://127.0.0.1:{b.port}"
    mesh = f"/mesh/file{tmp_path}/box.stl"
    for path in ("/", "/web/view.js", mesh, "/?token=wrong"):
        status, _, body = http(base + path)
        assert status == 401 and b"?token=" in body, path
    assert http(base + "/healthz")[0] == 200  # health checks need none
    status, headers, body = http(base + "/?token=mon-secret")
    assert status == 200 and b"PLEM dashboard" in body
    cookie = headers["Set-Cookie"]
    assert cookie.startswith(f"plem_bridge_{b.port}=") and "HttpOnly" in cookie and \
        "SameSite=Strict" in cookie
    jar = {"Cookie": cookie.split(";")[0]}
    assert http(base + "/web/view.js", jar)[0] == 200
    assert http(base + mesh, jar)[2] == b"solid box\nendsolid box\n"
    assert http(base + mesh, {"Authorization": "Bearer op-secret"})[0] == 200
    assert http(base + "/web/view.js?token=op-secret")[0] == 200
    # the page's WebSocket carries the cookie: authenticated as the token's role
    with connect(b.url, additional_headers=jar) as ws:
        ws.send(json.dumps({"op": "call_service", "id": "m", "service": f"/{b.robot}/set_mode",
                            "args": {"mode": "TRAJECTORY"}}))
        reply = recv_id(ws, "m")
        assert reply["result"] is False and "read-only" in reply["values"]
    with connect(b.url + "?token=mon-secret") as ws:
        ws.send(json.dumps({"op": "call_service", "id": "t", "service": "/rosapi/get_time"}))
        assert recv_id(ws, "t")["result"] is True
    # a wrong token in a header or the URL is refused at the handshake
    assert refused(b.url, additional_headers={"Authorization": "Bearer nope"})[0] == 401
    assert refused(b.url + "?token=nope")[0] == 401


# --- bounds ---------------------------------------------------------------------------------
def test_connections_and_subscriptions_are_capped(local):
    b = local(max_connections=3, max_subscriptions=4)
    with contextlib.ExitStack() as stack:
        open_ = [stack.enter_context(connect(b.url)) for _ in range(3)]
        status, body = refused(b.url)
        assert status == 503 and "at most 3" in body
        ws = open_[0]
        for n in range(4):
            ws.send(json.dumps({"op": "subscribe", "id": f"s{n}",
                                "topic": f"/{b.robot}/joint_states"}))
        ws.send(json.dumps({"op": "subscribe", "id": "s4", "topic": f"/{b.robot}/robot_state"}))
        status = recv_id(ws, "s4")
        assert status["op"] == "status" and status["level"] == "error"
        assert "at most 4 subscriptions" in status["msg"]
        ws.send(json.dumps({"op": "unsubscribe", "id": "s0", "topic": f"/{b.robot}/joint_states"}))
        ws.send(json.dumps({"op": "subscribe", "id": "s5", "topic": f"/{b.robot}/robot_state"}))
        ws.send(json.dumps({"op": "call_service", "id": "t", "service": "/rosapi/get_time"}))
        assert recv_id(ws, "t")["result"] is True  # no status for s5 came first
        open_.pop().close()
        wait_for(lambda: _opens(b.url), what="a slot given back")


def _opens(url) -> bool:
    from websockets.exceptions import InvalidStatus

    try:
        with connect(url):
            return True
    except InvalidStatus:
        return False


class Robotside:
    """What the bridge calls, served in this process: set_mode, a controller (goals and
    cancels, recorded) and an IK that holds every call until ``release``."""

    def __init__(self, router: str, robot: str) -> None:
        self.bus = Bus.open(robot, connect=[router])
        self.ik_bus = Bus.open(robot, connect=[router])  # its workers are held
        self.gate = threading.Event()
        self.accept = threading.Event()  # goals are accepted once it is set
        self.accept.set()
        self.answer_cancels = threading.Event()  # cancels are answered once it is set
        self.answer_cancels.set()
        self.ik_calls: list[m.IkRequest] = []
        self.cancels: list[str] = []
        self.goals: list[str] = []
        self.modes: list[str] = []
        self.bus.serve(keys.SET_MODE, self._set_mode)
        self.ids = itertools.count()
        self.bus.serve(keys.FJT_GOAL, self._goal, controller="arm_controller", threaded=True)
        self.bus.serve(keys.FJT_CANCEL, self._cancel, controller="arm_controller",
                       threaded=True)
        self.ik_bus.serve(keys.IK, self._ik, threaded=True)

    def _set_mode(self, req: m.SetModeRequest) -> m.SetModeReply:
        self.modes.append(req.mode.value)
        return m.SetModeReply(accepted=True, mode=req.mode)

    def _goal(self, req: m.FollowJointTrajectoryGoal) -> m.GoalReply:
        assert self.accept.wait(30)
        self.goals.append(f"g{next(self.ids)}")
        return m.GoalReply(accepted=True, goal_id=self.goals[-1])

    def _cancel(self, req: m.CancelRequest) -> m.Ack:
        self.cancels.append(req.goal_id)
        assert self.answer_cancels.wait(30)
        return m.Ack(ok=True)

    def _ik(self, req: m.IkRequest) -> m.IkReply:
        self.ik_calls.append(req)
        self.gate.wait(30)
        return m.IkReply(ok=False, reason="released")

    def close(self) -> None:
        self.gate.set()
        self.accept.set()
        self.answer_cancels.set()
        self.ik_bus.close()
        self.bus.close()


@pytest.fixture
def robotside(router):
    with closing_all(lambda n, robot: Robotside(router, robot)) as make:
        yield make


def ik_call(id_: str, timeout=None) -> str:
    args = {"pose": {"position": [9.0, 9.0, 9.0]}}
    if timeout is not None:
        args["timeout"] = timeout
    return json.dumps({"op": "call_service", "id": id_, "service": "/{robot}/planner/ik",
                       "args": args})


def test_slow_queries_never_hold_up_an_operators_commands(local, robotside):
    """Six monitor connections asking for IK on an unreachable pose blocked an operator's
    cancel for 18 s, and kept a goal from starting (issue 27). Reads and slow queries run in
    pools of their own, per role; commands (set_mode, cancel) and goals in theirs; and a
    connection waiting for a query still sends commands."""
    b = local(tokens=TOKENS, query_timeout=30.0)
    side = robotside(b.robot)
    with contextlib.ExitStack() as stack:
        monitors = [stack.enter_context(connect(b.url, additional_headers={
            "Authorization": "Bearer mon-secret"})) for _ in range(8)]
        for n, ws in enumerate(monitors):
            for k in range(4):
                ws.send(ik_call(f"ik{n}.{k}").replace("{robot}", b.robot))
        op = stack.enter_context(connect(b.url, additional_headers={
            "Authorization": "Bearer op-secret"}))
        op.send(ik_call("op-ik").replace("{robot}", b.robot))  # the operator's own slow query
        wait_for(lambda: len(side.ik_calls) >= 3, what="the IK calls held")
        op.send(json.dumps({"op": "call_service", "id": "mode", "service": f"/{b.robot}/set_mode",
                            "args": {"mode": "ESTOP"}}))
        assert recv_id(op, "mode")["values"]["accepted"] is True
        op.send(json.dumps({"op": "send_action_goal", "id": "goal", "feedback": False,
                            "action": f"/{b.robot}/arm_controller/follow_joint_trajectory",
                            "args": {"trajectory": {"joint_names": ["j0", "j1"], "points": [
                                {"positions": [0.1, 0.1], "time_from_start": 1.0}]}}}))
        op.send(json.dumps({"op": "cancel_action_goal", "id": "goal",
                            "action": f"/{b.robot}/arm_controller/follow_joint_trajectory"}))
        wait_for(lambda: side.cancels == ["g0"], what="the cancel at the controller")
        assert side.modes == ["ESTOP"] and not side.gate.is_set()  # every IK still held
        side.gate.set()
        assert recv_id(op, "op-ik")["values"]["reason"] == "released"


def test_calls_in_flight_per_connection_are_capped_and_timeouts_too(local, robotside):
    b = local(max_inflight=2, query_timeout=30.0)
    side = robotside(b.robot)
    with connect(b.url) as ws:
        for k in range(4):
            ws.send(ik_call(f"ik{k}", timeout=1e6).replace("{robot}", b.robot))
        for reply in recv_ids(ws, ["ik2", "ik3"]).values():  # refused while two are held
            assert reply["result"] is False and "at most 2" in reply["values"]
        wait_for(lambda: len(side.ik_calls) == 2, what="two IK calls held")
        assert all(0 < c.timeout <= IK_TIMEOUT_MAX for c in side.ik_calls), side.ik_calls
        side.gate.set()
        for reply in recv_ids(ws, ["ik0", "ik1"]).values():
            assert reply["values"]["reason"] == "released"
        for k, timeout in (("text", "NaN"), ("negative", -1)):  # JSON has no NaN or inf
            ws.send(ik_call(k, timeout=timeout).replace("{robot}", b.robot))
            reply = recv_id(ws, k)
            assert reply["result"] is False and "timeout" in reply["values"], reply


def test_mesh_files_are_read_off_the_event_loop_and_bounded(local, tmp_path):
    """A mesh was read in the event loop: a slow disk held every client. Files are read in a
    pool of their own, at most MAX_FILE_BYTES each."""
    from plem_runtime.bridge import web_files

    gate = threading.Event()
    reading = threading.Event()

    class SlowPath(type(Path())):
        def read_bytes(self):
            reading.set()
            gate.wait(30)
            return super().read_bytes()

    class SlowFiles(WebFiles):
        def lookup(self, request_path):
            found = super().lookup(request_path)
            return SlowPath(found) if found is not None else None

    files = mesh_files(tmp_path)
    slow = SlowFiles("<robot/>")
    slow.meshes = files.meshes
    b = local(web=slow)
    got = []
    url = f"http://127.0.0.1:{b.port}/mesh/file{tmp_path}/box.stl"
    getter = threading.Thread(target=lambda: got.append(http(url)))
    getter.start()
    try:
        assert reading.wait(10)
        with connect(b.url, open_timeout=10) as ws:  # the loop answers while a file is read
            ws.send(json.dumps({"op": "call_service", "id": "t", "service": "/rosapi/get_time"}))
            assert recv_id(ws, "t")["result"] is True
    finally:
        gate.set()
        getter.join(20)
    assert got[0][0] == 200
    big = tmp_path / "big.stl"
    with open(big, "wb") as f:
        f.truncate(web_files.MAX_FILE_BYTES + 1)
    urdf = f'<robot name="r"><link name="a"><visual><geometry><mesh filename="file://{big}"/>' \
           "</geometry></visual></link></robot>"
    c = local(web=WebFiles(urdf))
    status, _, body = http(f"http://127.0.0.1:{c.port}/mesh/file{big}")
    assert status == 413 and b"MiB" in body


def test_a_cancel_sent_before_its_goal_was_accepted_is_not_lost(local, robotside):
    """Calls run concurrently: a cancel can overtake the acceptance of its goal. It is kept
    and sent as soon as the goal has an id."""
    b = local()
    side = robotside(b.robot)
    side.accept.clear()
    action = f"/{b.robot}/arm_controller/follow_joint_trajectory"
    with connect(b.url) as ws:
        ws.send(json.dumps({"op": "send_action_goal", "id": "goal", "action": action,
                            "args": {"trajectory": {"joint_names": ["j0", "j1"], "points": [
                                {"positions": [0.1, 0.1], "time_from_start": 1.0}]}}}))
        ws.send(json.dumps({"op": "cancel_action_goal", "id": "goal", "action": action}))
        ws.send(json.dumps({"op": "call_service", "id": "t", "service": "/rosapi/get_time"}))
        assert recv_id(ws, "t")["result"] is True  # the bridge read on past the cancel
        assert side.cancels == []
        side.accept.set()
        wait_for(lambda: side.cancels == ["g0"], what="the cancel sent after the acceptance")


def test_a_hung_controller_manager_holds_up_no_mode_change(local, robotside):
    """Cancels wait for the controller manager, mode changes for the RT driver: cancels to a
    controller manager that does not answer do not take the pool an e-stop needs."""
    b = local()
    side = robotside(b.robot)
    side.answer_cancels.clear()
    action = f"/{b.robot}/arm_controller/follow_joint_trajectory"
    with connect(b.url) as ws:
        for n in range(3):
            ws.send(json.dumps({"op": "send_action_goal", "id": f"goal{n}", "action": action,
                                "feedback": False, "args": {"trajectory": {
                                    "joint_names": ["j0", "j1"], "points": [
                                        {"positions": [0.1, 0.1], "time_from_start": 1.0}]}}}))
        wait_for(lambda: len(side.goals) == 3, what="three goals accepted")
        for n in range(3):
            ws.send(json.dumps({"op": "cancel_action_goal", "id": f"goal{n}", "action": action}))
        wait_for(lambda: len(side.cancels) >= 2, what="cancels held by the controller manager")
        ws.send(json.dumps({"op": "call_service", "id": "mode", "service": f"/{b.robot}/set_mode",
                            "args": {"mode": "ESTOP"}}))
        before = []  # what came before the answer: no cancel had given up (5 s) yet
        while (msg := json.loads(ws.recv(10))).get("id") != "mode":
            before.append(msg)
        assert msg["values"]["accepted"] is True and side.modes == ["ESTOP"]
        assert not [x for x in before if "cancel" in x.get("msg", "")], before
        side.answer_cancels.set()


def test_a_slow_clients_subscription_holds_a_bounded_number_of_bytes():
    """queue_length is the client's (up to 1000 messages): camera frames would hold 1000 x
    200 KB per subscription; the queue keeps at most QUEUE_MAX_BYTES, the newest always."""
    import collections

    from plem_runtime.bridge import server

    sub = server.Subscription("s", "/r/scene/image_raw", 0.0, collections.deque(maxlen=1000))
    frame = b"x" * (1024 * 1024)
    for i in range(200):
        sub.put(frame[:-1] + bytes([i % 256]))
    assert sub.queued <= server.QUEUE_MAX_BYTES
    assert sub.queued == sum(len(d) for d in sub.queue)
    assert sub.queue[-1][-1] == 199 % 256  # the newest kept
    sub.put(b"y" * (server.QUEUE_MAX_BYTES + 1))  # one larger than the bound: it alone
    assert list(sub.queue) == [b"y" * (server.QUEUE_MAX_BYTES + 1)]
    assert sub.take()[:1] == b"y" and sub.queued == 0


def test_a_strangers_huge_frame_is_no_image_served():
    import numpy as np

    from plem_runtime.ai.policies import to_array
    from plem_runtime.bus import messages as m
    from plem_runtime.ros2 import conversions as conv

    big = np.zeros((3000, 3000, 3), dtype=np.uint8)  # 27 MB
    with pytest.raises(conv.ConversionError):
        conv.image(m.SensorSample(stamp=0.0, data=to_array(big)))
    ok = conv.image(m.SensorSample(stamp=0.0, data=to_array(big[:224, :224])))
    assert ok["height"] == 224 and len(ok["data"]) == 224 * 224 * 3
