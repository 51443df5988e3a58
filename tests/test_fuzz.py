"""Seeded mutation fuzzing of every external surface, as an attacker and a careless user
would try it (issue 18): the validator, the bridge, openpi and the Zenoh keys of a running
robot. Asserted: 0 tracebacks, 0 hangs (every request answered in time), 0 components
restarted, and 0 joint states beyond the limits while it runs.

The seeds are fixed, so a failure replays; ``PLEM_FUZZ_SEED`` picks another run. Each test
prints its counts (``pytest -s`` shows them)."""

import copy
import json
import math
import os
import random
import shutil
import signal
import threading
import time
from pathlib import Path

import msgspec
import pytest

from conftest import Launch, free_port, run_plem, wait_for, write_package
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus
from plem_runtime.description.builtin_robots import arm_spec
from plem_runtime.description.scaffold import render
from plem_runtime.description.loader import validate

SEED = int(os.environ.get("PLEM_FUZZ_SEED", "18"))
ODD = [5, -1, 0, 1e308, -1e308, "x", "", "NaN", [], {}, None, True, [1] * 50,
       {"a": {"b": [1, "2"]}}, "\x07\x1a", "é" * 10, 2 ** 70]


def mutate_value(rng: random.Random, value):
    choice = rng.random()
    if choice < 0.7:
        return copy.deepcopy(rng.choice(ODD))
    if choice < 0.8 and isinstance(value, (int, float)) and not isinstance(value, bool):
        return value * rng.choice([1e6, -1, 1e-9])
    if choice < 0.9:
        nested = value
        for _ in range(rng.randint(2, 40)):
            nested = [nested]
        return nested
    return {"unknown_field": value}


def paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from paths(v, prefix + (i,))


def mutate(rng: random.Random, obj):
    """A copy of a JSON-like ``obj`` with one to three fields changed, removed or added."""
    obj = json.loads(json.dumps(obj))
    for _ in range(rng.randint(1, 3)):
        where = rng.choice([p for p in paths(obj) if p])
        parent = obj
        for k in where[:-1]:
            parent = parent[k]
        last = where[-1]
        action = rng.random()
        if action < 0.15 and isinstance(parent, dict):
            del parent[last]
            if not parent:
                break
        elif action < 0.25 and isinstance(parent, dict):
            parent[f"bogus{rng.randint(0, 9)}"] = rng.choice(ODD)
        else:
            parent[last] = mutate_value(rng, parent[last])
    return obj


def mutate_bytes(rng: random.Random, raw: bytes) -> bytes:
    data = bytearray(raw)
    for _ in range(rng.randint(1, 4)):
        k = rng.random()
        pos = rng.randrange(len(data) + 1)
        if k < 0.3 and data:
            data[min(pos, len(data) - 1)] = rng.randrange(256)
        elif k < 0.5:
            data[pos:pos] = bytes([rng.choice([0x07, 0x1a, 0x00, 0xff, 0x0c])])
        elif k < 0.7:
            data = data[:pos]
        else:
            data[pos:pos] = rng.choice([b"{", b"]", b"\"", b"\\u0000", b"1e999", b"-"])
    return bytes(data)


def mutate_text(rng: random.Random, text: str) -> str:
    """Line-level damage a careless edit makes: a line duplicated, dropped, re-indented, a
    number replaced, a byte that is no text."""
    lines = text.splitlines()
    for _ in range(rng.randint(1, 3)):
        if not lines:
            break
        i = rng.randrange(len(lines))
        k = rng.random()
        if k < 0.2:
            lines.insert(i, lines[i])  # a duplicated key, often
        elif k < 0.35:
            del lines[i]
        elif k < 0.5:
            lines[i] = "\t" + lines[i]
        elif k < 0.7:
            lines[i] = "".join(c if not c.isdigit() else rng.choice("x-9.e")
                               for c in lines[i])
        elif k < 0.8:
            lines[i] = lines[i] + rng.choice(["\x07", "\x1a", " &a", " *a", ": :", " !!python/"
                                              "object:os.system"])
        else:
            lines[i] = lines[i][:rng.randrange(len(lines[i]) + 1)]
    return "\n".join(lines) + "\n"


class Deadline(Exception):
    pass


def with_deadline(seconds: float, fn, *args):
    """``fn(*args)``, or Deadline when it runs longer (a hang, in process)."""
    def on_alarm(signum, frame):
        raise Deadline(f"still running after {seconds} s")
    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        return fn(*args)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# --- the validator -----------------------------------------------------------------------------
MUTATED_FILES = ("config/joint_limits.yaml", "config/kinematics.yaml",
                 "urdf/fuzzbot.urdf.xacro", "urdf/fuzzbot.ros2_control.xacro",
                 "srdf/fuzzbot.srdf", "package.xml", "PLEM_COMPAT_VERSION")


def test_the_validator_never_tracebacks_or_hangs(tmp_path):
    rng = random.Random(SEED)
    files = render(arm_spec("indy7_v2", robot="fuzzbot", package="fuzzbot_description"))
    targets = [f for f in MUTATED_FILES if f in files]
    counts = {"cases": 0, "errors": 0, "warnings only": 0, "clean": 0}
    failures = []
    for case in range(120):
        pkg = tmp_path / f"case{case}" / "fuzzbot_description"
        changed = dict(files)
        for rel in rng.sample(targets, rng.randint(1, 2)):
            text = changed[rel]
            changed[rel] = mutate_text(rng, text) if rng.random() < 0.6 else \
                mutate_bytes(rng, text.encode()).decode("utf-8", errors="surrogateescape")
        for rel, text in changed.items():
            path = pkg / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(text.encode("utf-8", errors="surrogateescape"))
        try:
            report = with_deadline(20.0, validate, str(pkg))
        except Exception as exc:  # a traceback a user would see, or a hang
            failures.append((case, f"{type(exc).__name__}: {exc}"))
            continue
        counts["cases"] += 1
        errors = [f for f in report.findings if f.severity.value == "error"]
        counts["errors" if errors else "warnings only" if report.findings else "clean"] += 1
        for f in report.findings:  # every finding is the WHAT/WHY/HOW format
            assert f.render().strip() and f.code.startswith("PLEM"), f
        shutil.rmtree(pkg.parent)
    print(f"\nvalidator fuzz: {counts}")
    assert not failures, failures[:5]
    assert counts["errors"] > 30  # the mutations do break packages (not a test of nothing)
    # and through the command line, as users run it: valid JSON, exit 0 or 1, no traceback
    for case in range(6):
        pkg = tmp_path / f"cli{case}" / "fuzzbot_description"
        changed = dict(files)
        rel = targets[case % len(targets)]
        changed[rel] = mutate_text(rng, changed[rel])
        write_package(pkg, changed)
        proc = run_plem("validate-description", str(pkg), "--json", timeout=60)
        assert proc.returncode in (0, 1) and "Traceback" not in proc.stdout + proc.stderr, \
            proc.stderr
        json.loads(proc.stdout)


# --- a running robot: the bridge, openpi, the Zenoh keys ----------------------------------------
@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuzz")
    port = free_port()
    launch = Launch(tmp, f"bridge_port:={port}", env={"PLEM_BRIDGE_READONLY_TOKEN": ""})
    launch.ready(60)
    launch.bridge_port = port
    bus = Bus.open("wim", connect=[launch.endpoint])
    launch.limits = {j.name: j for j in bus.request(keys.JOINT_LIMITS,
                                                    m.EmptyRequest()).joints}
    launch.beyond = []  # joint states beyond the limits, as they came
    launch.states = 0

    def on_state(msg: m.JointState) -> None:
        launch.states += 1
        for name, x, v in zip(msg.name, msg.position, msg.velocity):
            lim = launch.limits[name]
            if not math.isfinite(x) or (lim.min_position is not None and not
                                        lim.min_position - 1e-6 <= x <= lim.max_position + 1e-6) \
                    or abs(v) > lim.max_velocity * 1.02:
                launch.beyond.append((name, x, v))
    bus.subscribe(keys.JOINT_STATES, on_state)
    assert bus.request(keys.SET_MODE, m.SetModeRequest(mode=m.RobotMode.TRAJECTORY)).accepted
    launch.bus = bus
    yield launch
    bus.close()
    launch.stop()


def assert_robot_unharmed(robot, since_line: int) -> None:
    out = robot.output[since_line:]
    text = "\n".join(out)
    assert "Traceback" not in text, text[-3000:]
    assert not [ln for ln in out if "restarting" in ln or "not ready" in ln], text[-3000:]
    assert not robot.beyond, robot.beyond[:5]
    assert robot.proc.poll() is None


VALID_BRIDGE = [
    {"op": "subscribe", "topic": "/wim/joint_states", "type": "sensor_msgs/msg/JointState",
     "throttle_rate": 100, "queue_length": 1},
    {"op": "call_service", "service": "/rosapi/topic_type", "args": {"topic": "/wim/joint_states"}},
    {"op": "call_service", "service": "/wim/controller_manager/switch_controller",
     "args": {"activate_controllers": [], "deactivate_controllers": [], "strictness": 2}},
    {"op": "publish", "topic": "/wim/arm_controller/joint_trajectory",
     "msg": {"joint_names": [f"joint{i}" for i in range(6)], "points": [
         {"positions": [0.0, 0.0, -1.57, 0.0, -1.57, 0.0],
          "time_from_start": {"sec": 2, "nanosec": 0}}]}},
    {"op": "send_action_goal", "action": "/wim/arm_controller/follow_joint_trajectory",
     "feedback": False,
     "args": {"trajectory": {"joint_names": [f"joint{i}" for i in range(6)],
                             "points": [{"positions": [0.1, 0.0, -1.57, 0.0, -1.57, 0.0],
                                         "time_from_start": {"sec": 2, "nanosec": 0}}]},
              "goal_time_tolerance": {"sec": 1, "nanosec": 0},
              "path_tolerance": [{"name": "joint0", "position": 0.5}]}},
    {"op": "cancel_action_goal", "action": "/wim/arm_controller/follow_joint_trajectory"},
    {"op": "call_service", "service": "/wim/planner/fk",
     "args": {"joint_positions": {"joint0": 0.1}}},
    {"op": "fragment", "id": "f", "num": 0, "total": 2, "data": "{\"op\":"},
    {"op": "set_level", "level": "warning"},
]


def test_the_bridge_answers_every_hostile_message_and_lives(robot):
    import websockets.sync.client as wsc
    from websockets.exceptions import ConnectionClosed

    rng = random.Random(SEED + 1)
    since = len(robot.output)
    counts = {"sent": 0, "status": 0, "closed by policy": 0}
    uri = f"ws://127.0.0.1:{robot.bridge_port}/"
    cases = iter(range(150))
    more = True
    while more:
        with wsc.connect(uri, max_size=None) as ws:
            for case in cases:
                base = rng.choice(VALID_BRIDGE)
                msg = dict(mutate(rng, base), id=f"c{case}")
                if not isinstance(msg.get("op"), str) or msg.get("op") == "set_level":
                    msg["op"] = base["op"]
                raw = json.dumps(msg)
                if rng.random() < 0.15:
                    raw = mutate_bytes(rng, raw.encode()).decode("utf-8", errors="replace")
                try:
                    ws.send(raw)
                    counts["sent"] += 1
                    # every message is answered or ignored; the connection must still serve
                    ws.send(json.dumps({"op": "call_service", "id": f"alive{case}",
                                        "service": "/rosapi/get_time"}))
                    while True:
                        reply = json.loads(ws.recv(10))
                        counts["status"] += reply.get("op") == "status"
                        if reply.get("id") == f"alive{case}":
                            assert reply["result"] is True
                            break
                except ConnectionClosed as exc:
                    # closing is the documented answer to malformed JSON, an oversized or
                    # fragmented-too-large message and a rate beyond the limit: never 1011
                    code = exc.rcvd.code if exc.rcvd else None
                    assert code in (1007, 1008, 1009), (code, raw[:300])
                    counts["closed by policy"] += 1
                    break
            else:
                more = False
    print(f"\nbridge fuzz: {counts}")
    assert counts["status"] > 20
    assert_robot_unharmed(robot, since)


HOSTILE_HEADER_VALUES = ["", "null", "http://evil.example.com", "http://127.0.0.1:1",
                         "x" * 5000, "http://[::1", "http://a:b:c", "\u00e9", "Bearer",
                         "Bearer " + "x" * 3000, "plem_bridge_1=%zz; a", "=;=;=", "[::1]:x",
                         "127.0.0.1:99999", "localhost", "evil.example.com:80"]


def test_handshakes_with_hostile_headers_are_answered_and_the_servers_live(robot):
    """Origin, Host, Cookie and Authorization are a stranger's text too: the bridge and the
    openpi server answer every handshake with a status (never 500, never silence), and go
    on serving."""
    import http.client
    import urllib.parse

    rng = random.Random(SEED + 6)
    since = len(robot.output)
    statuses = {}
    for case in range(120):
        port = rng.choice([robot.bridge_port, robot.ai_port])
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        headers = {"Upgrade": "websocket", "Connection": "Upgrade", "Sec-WebSocket-Version": "13",
                   "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="} if rng.random() < 0.7 else {}
        for name in rng.sample(["Origin", "Host", "Cookie", "Authorization"], rng.randint(1, 4)):
            headers[name] = rng.choice(HOSTILE_HEADER_VALUES)
        try:
            conn.putrequest("GET", rng.choice(["/", "/?token=" + urllib.parse.quote(
                rng.choice(HOSTILE_HEADER_VALUES)), "/web/view.js", "/healthz", "/mesh/x"]),
                            skip_host="Host" in headers)
            for name, value in headers.items():
                conn.putheader(name, value.encode("utf-8"))
            if rng.random() < 0.3:  # a second one
                conn.putheader(rng.choice(["Origin", "Host", "Cookie", "Authorization",
                                           "Upgrade"]), "http://evil.example.com")
            conn.endheaders()
            status = conn.getresponse().status
        finally:
            conn.close()
        statuses[status] = statuses.get(status, 0) + 1
        assert status != 500, (port, headers)
    print(f"\nhandshake fuzz: {statuses}")
    import websockets.sync.client as wsc

    with wsc.connect(f"ws://127.0.0.1:{robot.bridge_port}/") as ws:
        ws.send(json.dumps({"op": "call_service", "id": "t", "service": "/rosapi/get_time"}))
        assert json.loads(ws.recv(10))["result"] is True
    assert_robot_unharmed(robot, since)


def test_openpi_answers_every_hostile_frame_and_lives(robot):
    import numpy as np
    import websockets.sync.client as wsc
    from websockets.exceptions import ConnectionClosed

    from plem_runtime.ai.openpi import OpenpiClient, packb

    rng = random.Random(SEED + 2)
    since = len(robot.output)
    uri = f"ws://127.0.0.1:{robot.ai_port}"
    state = np.zeros(6, dtype=np.float32)
    counts = {"frames": 0, "answered": 0, "refused": 0}
    for case in range(60):
        frame_kind = rng.random()
        if frame_kind < 0.25:
            frame = bytes(rng.randrange(256) for _ in range(rng.randint(0, 64)))
        elif frame_kind < 0.35:
            frame = "a text frame"
        else:
            obs = {"observation/state": rng.choice([
                state, state[:3], np.full(6, np.nan, dtype=np.float32), "x", 5, [1, 2],
                np.zeros((6, 6)), np.zeros(6, dtype=np.complex64).real]),
                   "prompt": rng.choice(["wave", 5, None, "é" * 100])}
            if rng.random() < 0.3:
                obs = rng.choice([[1, 2], "x", {b"\x00": 1}, {"observation/state": {}}])
            frame = packb(obs)
            if rng.random() < 0.3:
                frame = mutate_bytes(rng, frame)
        with wsc.connect(uri, max_size=None) as ws:
            ws.recv(5)  # the metadata
            ws.send(frame)
            counts["frames"] += 1
            try:
                reply = ws.recv(10)
                if isinstance(reply, str):
                    assert "Traceback" not in reply, reply
                    counts["refused"] += 1
                else:
                    counts["answered"] += 1
            except ConnectionClosed:
                counts["refused"] += 1
    client = OpenpiClient(uri)  # and it still serves
    try:
        assert client.infer({"observation/state": state})["actions"].shape[1] == 6
    finally:
        client.close()
    print(f"\nopenpi fuzz: {counts}")
    assert counts["refused"] > 10 and counts["answered"] > 0
    assert_robot_unharmed(robot, since)


def test_openpi_hostile_arrays_never_crash_the_ai_server(robot):
    """dtype |O in one frame made object pointers of the client's bytes and killed the AI
    server with SIGSEGV; five such frames used up its restarts (issue 27). Every hostile
    array gets the openpi error frame naming what was wrong, and the server lives."""
    import numpy as np
    import websockets.sync.client as wsc
    from websockets.exceptions import ConnectionClosed

    from plem_runtime.ai.openpi import OpenpiClient
    from test_ai import HOSTILE_ARRAYS, ndarray_frame

    since = len(robot.output)
    uri = f"ws://127.0.0.1:{robot.ai_port}"
    for _ in range(2):  # twice over: more frames than the server has restarts
        for case, frame, why in HOSTILE_ARRAYS:
            with wsc.connect(uri, max_size=None) as ws:
                ws.recv(5)  # the metadata
                ws.send(ndarray_frame(**frame))
                reply = ws.recv(10)
                assert isinstance(reply, str) and why in reply, (case, reply)
                with pytest.raises(ConnectionClosed):
                    ws.recv(10)
    client = OpenpiClient(uri)
    try:
        assert client.infer({"observation/state": np.zeros(6, dtype=np.float32)})[
            "actions"].shape[1] == 6
    finally:
        client.close()
    assert_robot_unharmed(robot, since)


def test_the_openpi_decoder_never_builds_a_non_numeric_array():
    """Mutated msgpack-numpy frames, in process: a frame decodes to numeric arrays only, or
    it is refused with a ValueError; nothing else."""
    import msgpack
    import numpy as np

    from plem_runtime.ai.openpi import unpackb

    rng = random.Random(SEED + 4)
    counts = {"decoded": 0, "refused": 0}
    base = {"__ndarray__": True, "data": "", "dtype": "<f4", "shape": [2, 3]}

    def arrays(obj):
        if isinstance(obj, np.ndarray):
            yield obj
        elif isinstance(obj, dict):
            for v in obj.values():
                yield from arrays(v)
        elif isinstance(obj, list):
            for v in obj:
                yield from arrays(v)

    for case in range(3000):
        fields = mutate(rng, base) if rng.random() < 0.8 else dict(base)
        fields = {k.encode() if k in base else k: v for k, v in fields.items()
                  if isinstance(k, str)}
        fields[b"data"] = bytes(rng.randrange(256) for _ in range(rng.choice([0, 8, 24, 48])))
        if rng.random() < 0.3:
            fields[b"dtype"] = rng.choice(["|O", "O", "|V8", "<U2", "<c16", "f4,f4", "M8",
                                           "(3,)f8", "<f8", "|u1", ">i4", "?"])
        try:
            raw = msgpack.packb({"observation/state": fields, "n": [fields]})
        except (TypeError, ValueError, OverflowError):
            continue  # msgpack itself cannot say it
        if rng.random() < 0.2:
            raw = mutate_bytes(rng, raw)
        try:
            out = unpackb(raw)
        except ValueError:
            counts["refused"] += 1
            continue
        counts["decoded"] += 1
        for arr in arrays(out):
            assert arr.dtype.kind in "biuf" and not arr.dtype.hasobject, arr.dtype
    print(f"\nopenpi decoder fuzz: {counts}")
    assert counts["refused"] > 500 and counts["decoded"] > 50


def valid_requests(robot) -> list[tuple[keys.KeySpec, dict, dict]]:
    names = list(robot.limits)
    home = [0.0, 0.0, -1.57, 0.0, -1.57, 0.0]
    obs = {"stamp": time.time(), "joint_names": names, "positions": home,
           "velocities": [0.0] * 6, "efforts": [0.0] * 6}
    c = {"controller": "arm_controller"}
    return [
        (keys.SET_MODE, {"mode": "TRAJECTORY", "reset": False}, {}),
        (keys.MOVE_TO, {"joint_names": names[:2], "positions": [0.1, 0.0],
                        "velocity_scaling": 0.5, "acceleration_scaling": 0.5}, c),
        (keys.FJT_GOAL, {"joint_names": names, "points": [
            {"positions": home, "velocities": [0.0] * 6, "time_from_start": 2.0}],
            "goal_time_tolerance": 1.0, "stamp": 0.0}, c),
        (keys.FJT_GOAL_PART, {"upload": "fuzz", "index": 0, "joint_names": names, "points": [
            {"positions": home, "velocities": [0.0] * 6, "time_from_start": 1.0}]}, c),
        (keys.FJT_GOAL, {"joint_names": names, "upload": "fuzz", "points": [
            {"positions": home, "velocities": [0.0] * 6, "time_from_start": 2.0}]}, c),
        (keys.FJT_CANCEL, {"goal_id": "nope"}, c),
        (keys.FJT_RESULT_QUERY, {}, {**c, "goal_id": "nope"}),
        (keys.SWITCH_CONTROLLER, {"activate": [], "deactivate": [], "strictness": "strict"},
         {}),
        (keys.LIST_CONTROLLERS, {}, {}),
        (keys.FK, {"joint_positions": {"joint0": 0.1}}, {}),
        (keys.IK, {"group": "arm", "pose": {"position": [0.3, 0.0, 0.5],
                                            "orientation": [0, 0, 0, 1]}}, {}),
        (keys.PLAN, {"group": "arm", "joint_positions": {"joint0": 0.2}}, {}),
        (keys.AI_INFER, {"observation": obs}, {}),
        (keys.AI_START, {"policy": "replay", "params": {"file": "/dev/zero"}}, {}),
        (keys.AI_STOP, {}, {}),
        (keys.JOINT_LIMITS, {}, {}),
    ]


def test_the_zenoh_keys_answer_every_hostile_request(robot):
    rng = random.Random(SEED + 3)
    since = len(robot.output)
    session = robot.bus.session
    requests = valid_requests(robot)
    counts = {"queries": 0, "ok replies": 0, "error replies": 0, "puts": 0}
    unanswered = []
    for case in range(200):
        spec, body, fields = rng.choice(requests)
        payload = json.dumps(mutate(rng, body) if body and rng.random() < 0.85 else body)
        raw = payload.encode()
        if rng.random() < 0.2:
            raw = mutate_bytes(rng, raw)
        key = robot.bus.key(spec, **fields)
        replies = list(session.get(key, payload=raw, timeout=5.0))
        counts["queries"] += 1
        if not replies:
            unanswered.append((key, raw[:200]))
        for reply in replies:
            counts["ok replies" if reply.ok is not None else "error replies"] += 1
    # puts, where anyone may put: the state keys others read, and the query keys themselves
    for case in range(120):
        spec = rng.choice([keys.JOINT_STATES, keys.ROBOT_STATE, keys.AI_STATUS,
                           keys.SUPERVISOR_STATUS, keys.SET_MODE, keys.FJT_GOAL])
        key = robot.bus.key(spec, controller="arm_controller")
        body = msgspec.json.encode({"stamp": time.time(), "name": ["joint0"],
                                    "position": [1e308], "mode": "TRAJECTORY"})
        session.put(key, mutate_bytes(rng, body) if rng.random() < 0.5 else body)
        counts["puts"] += 1
    robot.bus.request(keys.AI_STOP, m.EmptyRequest(), timeout=10)
    # still serving, and every state seen in the meantime within the limits
    seen = robot.states
    wait_for(lambda: robot.states > seen + 10, 10, what="joint states after the fuzz")
    print(f"\nzenoh fuzz: {counts}")
    assert not unanswered, unanswered[:5]
    assert counts["error replies"] > 50
    assert_robot_unharmed(robot, since)


# --- recordings from elsewhere ----------------------------------------------------------------
def write_bag(path: Path, topic: str = "/joint_states", msgtype: str = "sensor_msgs/msg/JointState",
              value=None, finalise: bool = True) -> Path:
    from plem_runtime.recordings.bag_files import BagWriter

    writer = BagWriter(path, robot="fuzzbot")
    for k in range(40):
        writer.write(topic, msgtype, value or {
            "header": {"stamp": {"sec": 100 + k, "nanosec": 0}}, "name": ["j0", "j1"],
            "position": [0.01 * k, 0.0], "velocity": [0.1, 0.0]}, (100 + k) * 10 ** 9)
    if finalise:
        writer.close()
    else:
        writer.flush()
    return path


def test_recordings_from_elsewhere_are_user_errors_never_internal_ones(tmp_path):
    """A bag is a peer's bytes too (someone else's recording, a damaged disk): plot, play and
    reindex read it with mcap and rosbags. Damaged bytes, a topic of another type, fields that
    do not agree and deeply nested JSON lines each gave an internal error (ZstdError,
    struct.error, OverflowError, AttributeError, RecursionError); each is a finding now."""
    from plem_runtime.recordings.bag_files import reindex
    from plem_runtime.recordings.recording import load_recording
    from plem_runtime.errors import PlemError

    rng = random.Random(SEED + 5)
    good = write_bag(tmp_path / "good")
    assert len(load_recording(good)["joint_states"]) == 40
    counts = {"read": 0, "refused": 0, "recovered": 0, "reindex refused": 0}
    failures = []
    for case in range(120):
        bag = tmp_path / f"case{case}"
        shutil.copytree(good, bag)
        if case % 2:
            (bag / "metadata.yaml").unlink()  # a killed recording: reindex reads it
        mcap = next(bag.glob("*.mcap"))
        mcap.write_bytes(mutate_bytes(rng, mcap.read_bytes()))
        try:
            if case % 2:
                reindex(bag)
                counts["recovered"] += 1
            else:
                load_recording(bag)
                counts["read"] += 1
        except PlemError:
            counts["reindex refused" if case % 2 else "refused"] += 1
        except Exception as exc:  # what a user would see as an internal error
            failures.append((case, f"{type(exc).__name__}: {exc}"))
    print(f"\nrecording fuzz: {counts}")
    assert not failures, failures[:5]
    for name, kw, why in (
            ("wrong type", {"msgtype": "std_msgs/msg/String", "value": {"data": "x"}},
             "std_msgs/msg/String"),
            ("names and positions disagree", {"value": {"name": ["j0", "j1"],
                                                        "position": [0.0]}}, "2 names")):
        with pytest.raises(PlemError, match=why):
            load_recording(write_bag(tmp_path / name.replace(" ", "_"), **kw))
    deep = tmp_path / "deep.jsonl"
    deep.write_text('{"kind": "header"}\n' + "[" * 100000 + "]" * 100000 + "\n")
    with pytest.raises(PlemError, match="line 2"):
        load_recording(deep)


def test_a_request_nested_too_deep_gets_an_error_reply(router):
    """msgspec raises RecursionError, not DecodeError, for JSON nested 200000 deep in a
    field of any type (ai/start's params): the queryable's decoder let it out, and the
    request got no answer at all."""
    bus = Bus.open("deepbot", connect=[router])
    try:
        bus.serve(keys.AI_START, lambda req: m.Ack(ok=True))
        raw = b'{"policy": "hold", "params": {"a": ' + b"[" * 200000 + b"]" * 200000 + b"}}"
        replies = list(bus.session.get(bus.key(keys.AI_START), payload=raw, timeout=5.0))
        assert len(replies) == 1 and replies[0].err is not None
        assert b"nest" in replies[0].err.payload.to_bytes()
        assert bus.request(keys.AI_START, m.AiStartRequest(policy="hold")).ok  # still serves
    finally:
        bus.close()


def test_a_sensor_array_is_numeric_at_the_edge():
    """An Array's dtype and shape are typed where the message is decoded: an object dtype
    never reaches a policy, whatever the policy does with it."""
    good = m.encode(m.SensorSample(stamp=1.0, data=m.Array(dtype="<f4", shape=[2],
                                                          data=b"\x00" * 8)), m.MSGPACK)
    assert m.decode(good, m.SensorSample, m.MSGPACK).data.dtype == "<f4"
    for dtype, shape in (("|O", [1]), ("object", [1]), ("<U2", [1]), ("f4,i4", [1]),
                         ("<f4", [-1]), ("<f4", [1] * 40)):
        raw = msgspec.msgpack.encode({"stamp": 1.0, "data": {"dtype": dtype, "shape": shape,
                                                             "data": b"\x00" * 8}})
        with pytest.raises(msgspec.ValidationError):
            m.decode(raw, m.SensorSample, m.MSGPACK)


# --- issue 28, items 10-13 and 17: the machine around the runtime ------------------------------
# Hostile environment values (PLEM_LAUNCH_ROOT, PLEM_LAUNCH_KEEP) and hostile files where the
# robot's segment goes (planted by another user, a link, a FIFO, garbage, a truncated or
# foreign header): each is a user error (PlemError), never an internal one, never a hang,
# and nothing half-made is left behind.
KEEP_VALUES = ["", "abc", "-1", "0", "1.5", " 3", "3 ", "٣", "1e3", "0x10", "+2", "9" * 400,
               "\x07", "é", "10\n", "None"]


def test_hostile_keep_counts_are_user_errors():
    from plem_runtime.errors import PlemError
    from plem_runtime.launch import launch_folder

    rng = random.Random(SEED)
    values = KEEP_VALUES + ["".join(rng.choice("0123456789-+. xé\t") for _ in range(
        rng.randint(1, 8))) for _ in range(200)]
    counts = {"count": 0, "refused": 0}
    old = os.environ.get("PLEM_LAUNCH_KEEP")
    try:
        for value in values:
            os.environ["PLEM_LAUNCH_KEEP"] = value
            try:
                keep = launch_folder.keep_count()
            except PlemError as err:
                assert "PLEM_LAUNCH_KEEP" in err.render()
                counts["refused"] += 1
                continue
            assert isinstance(keep, int) and keep >= 1, value
            counts["count"] += 1
    finally:
        if old is None:
            os.environ.pop("PLEM_LAUNCH_KEEP", None)
        else:
            os.environ["PLEM_LAUNCH_KEEP"] = old
    print(f"keep counts: {counts}")
    assert counts["refused"] and counts["count"]


def test_hostile_launch_roots_make_a_whole_folder_or_a_user_error(tmp_path, monkeypatch):
    from plem_runtime.errors import PlemError
    from plem_runtime.launch import launch_folder

    (tmp_path / "file").write_text("x")
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    (tmp_path / "open").mkdir(mode=0o777)
    os.chmod(tmp_path / "open", 0o777)  # others may write, not sticky: refused
    monkeypatch.chdir(tmp_path)
    roots = ["", ".", "rel", "rel/../rel2", str(tmp_path / "file" / "sub"),
             str(tmp_path / "fifo"), str(tmp_path / "fifo" / "x"), str(tmp_path / "loop"),
             str(tmp_path / "loop" / "x"), str(tmp_path / "open"), "a" * 300,
             str(tmp_path / ("b" * 255) / "c"), "é/ü", "new\nline", "/proc/self", "/dev/null"]
    counts = {"made": 0, "refused": 0}
    for value in roots:
        monkeypatch.setenv("PLEM_LAUNCH_ROOT", value)
        if value == "":
            assert launch_folder.root() == Path("/tmp")  # the default: not made here
            continue
        try:
            folder = launch_folder.create()
        except PlemError as err:
            assert err.what and err.why and err.how, value
            counts["refused"] += 1
            try:
                made = [p for p in launch_folder.root().iterdir()
                        if p.name.startswith("wim_launch_") and not p.is_symlink()]
            except OSError:  # no such folder, not one, a name too long: nothing made in it
                made = []
            assert not made, value
            continue
        assert folder.is_absolute() and (folder / "supervisor.pid").is_file(), value
        launch_folder.discard(folder)
        counts["made"] += 1
    print(f"launch roots: {counts}")
    assert counts["refused"] >= 8 and counts["made"] >= 2


def _segment_plants(rng: random.Random, robot: str):
    """(name, a function that plants it at path) for hostile segment files."""
    from plem_runtime.rt.shm import MAGIC, LAYOUT_VERSION

    def raw(data: bytes, uid: int = -1):
        def plant(path: Path):
            path.write_bytes(data)
            if uid >= 0:
                os.chown(path, uid, uid)
        return plant

    def header(dof: int, pid: int, size: int = 4096, ticks: int = 0) -> bytes:
        head = MAGIC.to_bytes(8, "little") + LAYOUT_VERSION.to_bytes(4, "little") + \
            (dof & 0xFFFFFFFF).to_bytes(4, "little") + (pid & (2 ** 64 - 1)).to_bytes(8, "little")
        body = head + b"\0" * 48 + ticks.to_bytes(8, "little")
        return body + bytes(rng.randrange(256) for _ in range(max(0, size - len(body))))

    plants = [("empty", raw(b"")), ("garbage", raw(bytes(rng.randrange(256) for _ in range(
        rng.randint(1, 9000))))), ("short header", raw(MAGIC.to_bytes(8, "little") + b"\1")),
        ("dof 2**32-1", raw(header(2 ** 32 - 1, 0))), ("dof 0", raw(header(0, 0))),
        ("a dead owner", raw(header(6, 2 ** 22 + 12345))),
        ("pid 2**64-1", raw(header(6, 2 ** 64 - 1)))]
    if os.geteuid() == 0:
        plants += [("another user's garbage", raw(b"x" * 100, 65534)),
                   ("another user's live-looking header", raw(header(6, 1), 65534))]

    def fifo(path: Path):
        os.mkfifo(path)

    def link(path: Path):
        path.symlink_to("/etc/hostname")

    def folder(path: Path):
        path.mkdir()
    return plants + [("a FIFO", fifo), ("a link", link), ("a folder", folder)]


def test_hostile_segment_files_are_user_errors_never_hangs(request):
    import hashlib
    import shutil

    from plem_runtime.errors import IpcError
    from plem_runtime.rt.shm import SHM_DIR, Segment, segment_name

    rng = random.Random(SEED)
    salt = os.environ.get("PLEM_TEST_SALT", "")
    robot = "fz" + hashlib.sha1((salt + request.node.nodeid).encode()).hexdigest()[:10]
    path = SHM_DIR / segment_name(robot)
    counts = {"reclaimed": 0, "refused": 0}
    for name, plant in _segment_plants(rng, robot):
        plant(path)
        try:
            done = threading.Event()
            outcome: list = []

            def attempt():
                try:
                    with Segment.create(robot, 6, 1000.0):
                        outcome.append("created")
                except IpcError as err:
                    outcome.append(err)
                except BaseException as exc:  # noqa: BLE001 - what the test is about
                    outcome.append(exc)
                done.set()
            threading.Thread(target=attempt, daemon=True).start()
            assert done.wait(10), f"{name}: Segment.create hung"
            result = outcome[0]
            assert result == "created" or isinstance(result, IpcError), f"{name}: {result!r}"
            counts["reclaimed" if result == "created" else "refused"] += 1
            if isinstance(result, IpcError):
                assert result.what and result.why and result.how
            leftovers = [p.name for p in SHM_DIR.iterdir()
                         if p.name.startswith(f".{segment_name(robot)}.tmp-")]
            assert not leftovers, f"{name}: left {leftovers}"
        finally:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            elif path.exists() or path.is_symlink():
                path.unlink()
    print(f"planted segments: {counts}")
    assert counts["refused"] >= 4 and counts["reclaimed"] >= 3

# --- issue 28, items 2 and 7: collision caches and collision meshes from elsewhere -----------
def _stl_points(path: Path, scale: float) -> "list":
    """Every vertex of one of tests/meshes.py's binary STLs, scaled (no trimesh)."""
    import numpy as np

    data = path.read_bytes()
    count = int.from_bytes(data[80:84], "little")
    record = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    return np.frombuffer(data, record, count, 84)["v"].reshape(-1, 3).astype(float) * scale


def _encloses_all(cap, points, slack=1e-9) -> bool:
    import numpy as np

    a, b = np.array(cap.a), np.array(cap.b)
    ab = b - a
    t = np.zeros(len(points)) if not ab.any() else \
        np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
    return bool((np.linalg.norm(points - (a + t[:, None] * ab), axis=1)
                 <= cap.radius + slack).all())


def test_hostile_collision_caches_are_used_only_when_they_fit_every_mesh(make_pkg, tmp_path,
                                                                        monkeypatch):
    """A collision cache of this user's, damaged every way the mutators know (fields
    changed, removed, nested, bytes broken): the planner never raises, never hangs, and
    every capsule it uses, cached or fitted, encloses every vertex of its mesh."""
    from meshes import mesh_collisions
    from plem_runtime.description.loader import load
    from plem_runtime.description.package_path import PackagePath
    from plem_runtime.motion.mesh_capsules import mesh_capsules

    pkg = make_pkg(name="fuzzcache")
    links = mesh_collisions(pkg)
    monkeypatch.setenv("PLEM_PACKAGE_PATH", str(pkg.parent))
    d, _ = load(str(pkg))
    points = {name: _stl_points(pkg / "meshes" / "collision" / f"{name}.stl", 0.001)
              for name in links}
    launch_dir = tmp_path / "launches" / "wim_launch_1"
    launch_dir.mkdir(parents=True, mode=0o700)
    mesh_capsules(d.model, d.urdf_xml, PackagePath(), launch_dir)
    cache = next(launch_dir.glob("collision_*.json"))
    good = json.loads(cache.read_text())
    rng = random.Random(SEED)
    counts = {"cases": 0, "used": 0, "fitted again": 0}
    failures = []
    for case in range(150):
        if case % 3 == 2:
            raw = mutate_bytes(rng, json.dumps(good).encode())
        else:
            raw = json.dumps(mutate(rng, good)).encode()
        cache.write_bytes(raw)
        try:
            caps, problems, source = with_deadline(
                20.0, mesh_capsules, d.model, d.urdf_xml, PackagePath(), launch_dir)
        except Exception as exc:  # a traceback, or a hang
            failures.append((case, f"{type(exc).__name__}: {exc}"))
            continue
        counts["cases"] += 1
        counts["used" if source == "cache" else "fitted again"] += 1
        assert not problems and {k[0] for k in caps} == set(links), (case, problems)
        for (link, _), cap in caps.items():
            assert math.isfinite(cap.radius) and cap.radius > 0, (case, raw[:300])
            assert _encloses_all(cap, points[link]), (case, source, raw[:300])
    print(f"\ncollision cache fuzz: {counts}")
    assert not failures, failures[:5]
    assert counts["fitted again"] > 100  # the mutations do damage it (not a test of nothing)


HOSTILE_MESH_FILES = {
    "a link to /dev/zero": lambda p: p.symlink_to("/dev/zero"),
    "a link to /dev/urandom": lambda p: p.symlink_to("/dev/urandom"),
    "a FIFO": lambda p: os.mkfifo(p),
    "a folder": lambda p: p.mkdir(),
    "sparse, 64 MiB + 1": lambda p: os.truncate(p.write_bytes(b"") or p, 64 * 2 ** 20 + 1),
    "a dangling link": lambda p: p.symlink_to(p.parent / "nowhere.stl"),
    "a link loop": lambda p: p.symlink_to(p),
    "empty": lambda p: p.write_bytes(b""),
    "random bytes": lambda p: p.write_bytes(random.Random(SEED).randbytes(5000)),
    "a binary STL with too many triangles": lambda p: p.write_bytes(
        b"x" * 80 + (10 ** 9).to_bytes(4, "little") + b"\0" * 500),
    "an STL of NaN and inf": lambda p: p.write_bytes(  # one triangle of each
        b"x" * 80 + (2).to_bytes(4, "little") +
        b"\0" * 12 + b"\x00\x00\xc0\x7f" * 9 + b"\0\0" +
        b"\0" * 12 + b"\x00\x00\x80\x7f" * 9 + b"\0\0"),
    "an ASCII STL of junk": lambda p: p.write_bytes(b"solid x\n vertex 1e999 nan .\n" * 100),
    "a zip archive": lambda p: p.write_bytes(b"PK\x03\x04" + b"\0" * 200),
}


def test_hostile_mesh_files_never_crash_or_hang_the_validator_or_the_planner(make_pkg,
                                                                            tmp_path):
    """Each hostile kind of collision mesh, and mutated STLs, and a mesh of a format that
    is not read (an archive): the validator answers in time (PLEM220 for what the planner
    refuses), and the planner, apart with its memory capped, names the link and checks the
    others; never a traceback, a hang or a MemoryError."""
    from meshes import mesh_collisions
    from plem_runtime.description.package_path import PackagePath

    pkg = make_pkg(name="fuzzmesh")
    links = mesh_collisions(pkg)
    mesh = pkg / "meshes" / "collision" / f"{links[0]}.stl"
    good = mesh.read_bytes()
    rng = random.Random(SEED)
    cases = dict(HOSTILE_MESH_FILES)
    for n in range(12):
        damaged = mutate_bytes(rng, good)
        cases[f"mutated STL {n}"] = lambda p, data=damaged: p.write_bytes(data)
    urdf = next((pkg / "urdf").glob("*.urdf.xacro"))
    plain = urdf.read_text()
    failures, counts = [], {"cases": 0, "PLEM220": 0, "link named by the planner": 0}
    for case, make in [*cases.items(), ("a .3mf archive (not a format read)", None)]:
        launch_dir = tmp_path / "launches" / f"wim_launch_{counts['cases']}"
        launch_dir.mkdir(parents=True, mode=0o700)
        if mesh.is_dir() and not mesh.is_symlink():
            mesh.rmdir()
        elif mesh.exists() or mesh.is_symlink():
            mesh.unlink()
        if make is None:  # the same bytes as the good mesh, named as a format not read
            urdf.write_text(plain.replace(f"{links[0]}.stl", f"{links[0]}.3mf"))
            (mesh.parent / f"{links[0]}.3mf").write_bytes(good)
        else:
            make(mesh)
        try:
            report = with_deadline(20.0, validate, str(pkg))
        except Exception as exc:
            failures.append((case, f"validator: {type(exc).__name__}: {exc}"))
            continue
        counts["cases"] += 1
        counts["PLEM220"] += any(f.code == "PLEM220" for f in report.findings)
        code = (
            "import json, resource, sys\n"
            "resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))\n"
            "from pathlib import Path\n"
            "from plem_runtime.description.loader import validate\n"
            "from plem_runtime.description.package_path import PackagePath\n"
            "from plem_runtime.motion.mesh_capsules import mesh_capsules\n"
            "d = validate(sys.argv[1]).description\n"
            "caps, problems, _ = mesh_capsules(d.model, d.urdf_xml, PackagePath(),\n"
            "                                  Path(sys.argv[2]))\n"
            "print(json.dumps({'links': sorted({k[0] for k in caps}),\n"
            "                  'problems': problems}))\n")
        import subprocess
        import sys

        try:
            proc = subprocess.run([sys.executable, "-c", code, str(pkg), str(launch_dir)],
                                  capture_output=True, text=True, timeout=120,
                                  env={**os.environ, "PLEM_PACKAGE_PATH": str(pkg.parent)})
        except subprocess.TimeoutExpired:
            failures.append((case, "planner: hung"))
            continue
        if proc.returncode != 0 or "Traceback" in proc.stderr:
            failures.append((case, f"planner: {proc.stderr[-500:]}"))
            continue
        out = json.loads(proc.stdout.splitlines()[-1])
        assert set(links[1:]) <= set(out["links"]), (case, out)  # the others are checked
        if links[0] not in out["links"]:
            assert links[0] in out["problems"], (case, out)
            counts["link named by the planner"] += 1
    urdf.write_text(plain)
    print(f"\nmesh file fuzz: {counts}")
    assert not failures, failures[:5]
    assert counts["PLEM220"] >= 5 and counts["link named by the planner"] >= 10

# --- issue 28, items 3, 5, 8, 9: names as key chunks, kinematic loops, mimic joints, ---------
# --- thousands of findings -------------------------------------------------------------------
NAME_CHARS = "aZ09_" * 4 + "*$/?#-. é\x00\t:@{}~"


def random_name(rng: random.Random) -> str:
    if rng.random() < 0.1:
        return rng.choice(["*", "**", "a/**", "$*", "", "x" * 101, "a" * 100])
    return "".join(rng.choice(NAME_CHARS) for _ in range(rng.randint(0, 12)))


def test_names_that_are_no_key_chunks_are_refused_everywhere(tmp_path):
    """Item 3: robot, package and controller names: accepted exactly when they are one key
    chunk ([A-Za-z0-9_], 1-100), else a user error naming why, from every entry point."""
    import re
    import subprocess
    import sys

    import yaml

    from conftest import clean_env
    from plem_runtime import key_chunks
    from plem_runtime.description.controllers_config import parse_controllers
    from plem_runtime.description.yamlio import loads
    from plem_runtime.errors import IpcError, PlemError
    from plem_runtime.launch.arguments import LaunchArgs, parse
    from plem_runtime.rt.shm import segment_name

    rng = random.Random(SEED + 28)
    counts = {"good": 0, "bad": 0}
    for _ in range(400):
        name = random_name(rng)
        good = bool(re.fullmatch(r"[A-Za-z0-9_]{1,100}", name))
        counts["good" if good else "bad"] += 1
        assert (key_chunks.problem(name) is None) == good, name
        if good:
            assert segment_name(name) == f"plem_{name}"
        else:
            with pytest.raises(IpcError):
                segment_name(name)
        try:
            args = parse([f"robot_name:={name}"], LaunchArgs(components=()))
            assert good or name == "", name  # robot_name:= (empty) keeps the default
            assert args.robot_name == (name or None)
        except PlemError as exc:
            assert not good and exc.why and exc.how, name
        doc = yaml.safe_dump({"controller_manager": {"ros__parameters": {"update_rate": 100}},
                              name: {"ros__parameters": {
                                  "type": "joint_trajectory_controller/JointTrajectoryController",
                                  "joints": ["j1"]}}})
        _, found = parse_controllers(*loads(doc), "config/controllers.yaml")
        assert any(f.code == "PLEM406" for f in found) == (not good), (name, found)
    print(f"\nname fuzz: {counts}")
    assert counts["bad"] > 100 and counts["good"] > 20
    for case in range(3):  # through plem-launch, as users run it
        name = rng.choice(["*", "a$b", "a/b", "x y", "**"]) + \
            random_name(rng)[:3].replace("\x00", "")  # argv holds no NUL
        proc = subprocess.run([sys.executable, "-m", "plem_runtime.cli.launch_command",
                               f"robot_name:={name}", "--print"], capture_output=True,
                              text=True, timeout=60,
                              env=clean_env(PLEM_LAUNCH_ROOT=str(tmp_path / "root")))
        assert proc.returncode == 2 and "WHY:" in proc.stderr, (name, proc.stderr)
        assert "Traceback" not in proc.stderr and "Internal error" not in proc.stderr


MULTIPLIERS = ["1", "-2", "0", "1e308", "-1e308", "100", "1e3", "0.5", "nan", "x"]


def random_graph_urdf(rng: random.Random) -> str:
    """A tree of links and joints, then wired at random: loops, second parents,
    self-parents, missing links, and mimics of anything (a missing joint, a mimic, a fixed
    joint, a cycle), with odd multipliers and offsets."""
    links = [f"l{i}" for i in range(rng.randint(2, 9))]
    wiring = [(rng.randrange(i), i) for i in range(1, len(links))]
    wired = [(links[p], links[c]) for p, c in wiring]
    for _ in range(rng.choice([0, 0, 0, 1, 2])):  # a loop, a second parent, a self-parent
        wired.append((rng.choice(links), rng.choice(links + ["nowhere"])))
    names = [f"j{i}" for i in range(len(wired))]
    out = ['<robot name="g">'] + [f'<link name="{lk}"/>' for lk in links]
    for name, (parent, child) in zip(names, wired):
        jtype = rng.choice(["revolute", "prismatic", "continuous", "fixed", "revolute"])
        mimic = ""
        if rng.random() < 0.4:
            mimic = (f'<mimic joint="{rng.choice(names + ["ghost"])}" '
                     f'multiplier="{rng.choice(MULTIPLIERS)}" '
                     f'offset="{rng.choice(MULTIPLIERS[:8])}"/>')
        out.append(f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/>'
                   f'<child link="{child}"/><axis xyz="0 0 1"/>{mimic}'
                   '<limit lower="-1" upper="1" velocity="1" effort="1"/></joint>')
    return "\n".join(out + ["</robot>"])


def test_random_joint_graphs_never_hang_or_crash_a_part(tmp_path):
    """Items 5 and 8: every walk of a URDF's graph ends (a loop hung the validator, growing
    50 MB/s), mimic joints are findings, and robot_state_publisher's transforms never raise
    (a 1e308 multiplier raised a math domain error for the whole message)."""
    from plem_runtime.description import loader
    from plem_runtime.description.srdf import group_chain, parse_srdf
    from plem_runtime.description.urdf_model import UrdfError, parse_urdf
    from plem_runtime.motion.collision import TreeFK
    from plem_runtime.motion.robot_state import RobotStateModel

    class Files:
        def display(self, path):
            return str(path)

    rng = random.Random(SEED + 29)
    counts = {"cases": 0, "refused": 0, "models": 0, "mimic findings": 0, "left out": 0}
    odd = [0.0, 1.0, -3.0, 1e308, -1e308, float("nan"), float("inf"), 2.5]

    def walk(text: str) -> None:
        try:
            model, _ = parse_urdf(text, file="robot.urdf")
        except UrdfError as exc:
            assert exc.findings and all(f.code.startswith("PLEM") for f in exc.findings)
            counts["refused"] += 1
            return
        counts["models"] += 1
        for a in model.links:
            for b in model.links:
                model.chain(a, b)
        findings: list = []
        checker = loader._Checker(None, None, Files(), findings)
        checker._mimics(model, "robot.urdf")
        counts["mimic findings"] += len(findings)
        for name in model.joints:
            model.mimic_source(name)
        links = sorted(model.links)
        srdf, _ = parse_srdf(f'<robot name="g"><group name="arm"><chain base_link="{links[0]}" '
                             f'tip_link="{links[-1]}"/></group><group name="js">'
                             + "".join(f'<joint name="{j}"/>' for j in model.joints)
                             + "</group></robot>")
        loader._check_srdf(srdf, model, {}, "robot.srdf", None, lambda *a, **k: None)
        group_chain(srdf, model, "js")
        TreeFK(model)
        rs = RobotStateModel(model)
        for _ in range(5):
            positions = {j: rng.choice(odd) for j in model.joints}
            for t in rs.transforms(positions):
                assert all(math.isfinite(v) for v in (*t.translation, *t.rotation)), t
            counts["left out"] += len(rs.left_out)

    failures = []
    for case in range(300):
        text = random_graph_urdf(rng)
        try:
            with_deadline(5.0, walk, text)
        except Exception as exc:  # a traceback or a hang
            failures.append((case, f"{type(exc).__name__}: {exc}", text))
        counts["cases"] += 1
    print(f"\ngraph fuzz: {counts}")
    assert not failures, failures[:2]
    assert counts["refused"] > 30 and counts["models"] > 30 and counts["mimic findings"] > 10


def test_thousands_of_findings_print_capped_and_counted():
    """Item 9: the text report shows at most --max-findings, the first of each code among
    them, and says how many it left out."""
    from plem_runtime.cli.validate_description import render_human
    from plem_runtime.description.findings import finding
    from plem_runtime.description.loader import Report

    rng = random.Random(SEED + 30)
    codes = ["PLEM208", "PLEM302", "PLEM211", "PLEM104", "PLEM405"]
    for _ in range(60):
        n = rng.choice([0, 1, 5, 49, 50, 51, 300, 2000])
        limit = rng.choice([0, 1, 3, 50, 100])
        found = [finding(rng.choice(codes), f"t{i}", what="w", why="y", how="h")
                 for i in range(n)]
        text = render_human(Report(package="p", findings=found), limit)
        shown = text.count("  CODE: ")
        assert shown == (n if limit == 0 else min(n, max(limit, len({f.code for f in found})))), \
            (n, limit, shown)
        if shown < n:
            assert f"... and {n - shown} more finding" in text
        else:
            assert "not shown" not in text
        assert {c for c in codes if f"CODE: {c}" in text} == {f.code for f in found}

# --- issue 28, items 6 and 16 (xbounds): hostile files in a xacro expansion ----------------------
# Every class of file a package can name to hang, bloat or mislead the expansion: a FIFO, a
# device, a folder, a file over its cap (sparse: no disk is used), a YAML alias bomb, a YAML
# alias inside itself, an include cycle, and PLEM_COMPAT_VERSION as any of the first four.
# Each must come back, in time, as an error finding that names the file and the cause.
HOSTILE = ("fifo", "dev_zero", "folder", "oversize", "alias_bomb", "self_alias", "cycle",
           "compat")
EXPECTED = {"fifo": "is not a regular file", "dev_zero": "is not a regular file",
            "folder": "is not a regular file", "oversize": "is too large",
            "alias_bomb": "expands past the node limit", "self_alias": "refers to itself"}


def plant(rng: random.Random, pkg: Path, kind: str) -> tuple[str, str]:
    """Make ``pkg`` name a hostile file of ``kind``: (the file, as findings name it; the
    text a finding must hold)."""
    if kind == "compat":
        target = pkg / "PLEM_COMPAT_VERSION"
        target.unlink()
        how = rng.choice(["fifo", "dev_zero", "folder", "oversize"])
        {"fifo": lambda: os.mkfifo(target), "dev_zero": lambda: target.symlink_to("/dev/zero"),
         "folder": target.mkdir,
         "oversize": lambda: target.write_text("1.0.0" + " " * rng.randint(252, 5000))}[how]()
        return "PLEM_COMPAT_VERSION", "too large" if how == "oversize" else \
            "not a regular file"
    host = rng.choice(["urdf/fuzzbot.urdf.xacro", "urdf/fuzzbot.ros2_control.xacro"])
    host_path = pkg / host
    as_yaml = kind in ("alias_bomb", "self_alias") or (
        kind in ("fifo", "dev_zero", "oversize") and rng.random() < 0.5)
    name = f"hostile{rng.randint(0, 999)}" + (".yaml" if as_yaml else ".xacro")
    target = pkg / "urdf" / name
    if kind == "cycle":
        chain = [f"cycle{i}.xacro" for i in range(rng.randint(1, 4))]
        for here, there in zip(chain, chain[1:] + chain[:1]):
            (pkg / "urdf" / here).write_text(
                '<robot xmlns:xacro="http://www.ros.org/wiki/xacro">'
                f'<xacro:include filename="{there}"/></robot>')
        name = chain[0]
    elif kind == "fifo":
        os.mkfifo(target)
    elif kind == "dev_zero":
        target.symlink_to("/dev/zero")
    elif kind == "folder":
        target.mkdir()
    elif kind == "oversize":
        with open(target, "wb") as f:
            f.truncate((1 if as_yaml else 8) * 1024 * 1024 + rng.randint(1, 10 ** 6))
    elif kind == "alias_bomb":
        width = rng.randint(3, 9)
        depth = math.ceil(math.log(2e5) / math.log(width)) + rng.randint(0, 2)
        lines = [f"a0: &a0 [{', '.join(['x'] * width)}]"] + [
            f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]" for i in range(1, depth)]
        target.write_text("\n".join(lines) + "\n")
    elif kind == "self_alias":
        target.write_text(rng.choice(["a: &a [1, *a]\n", "a: &a {b: *a}\n",
                                      "- &a [x, [y, *a]]\n"]))
    text = host_path.read_text()
    use = (f'<xacro:property name="hostile" value="${{xacro.load_yaml(\'{name}\')}}"/>'
           '<link name="h${len(hostile)}"/>' if as_yaml
           else f'<xacro:include filename="{name}"/>')
    at = text.rindex("</robot>")
    host_path.write_text(text[:at] + use + "\n" + text[at:])
    if kind == "cycle":
        return "urdf/" + name, "cycle: " + " -> ".join(
            ["urdf/fuzzbot.urdf.xacro"] + (["urdf/fuzzbot.ros2_control.xacro"]
                                           if host.endswith("ros2_control.xacro") else [])
            + [f"urdf/{c}" for c in chain + chain[:1]])
    return "urdf/" + name, EXPECTED[kind]


def test_hostile_files_in_a_xacro_expansion_are_named_never_hang(tmp_path):
    rng = random.Random(SEED)
    files = render(arm_spec("indy7_v2", robot="fuzzbot", package="fuzzbot_description"))
    counts = {kind: 0 for kind in HOSTILE}
    failures = []
    for case in range(48):
        kind = HOSTILE[case % len(HOSTILE)] if case < len(HOSTILE) else rng.choice(HOSTILE)
        pkg = tmp_path / f"case{case}" / "fuzzbot_description"
        write_package(pkg, files)
        shown, expected = plant(rng, pkg, kind)
        try:
            report = with_deadline(20.0, validate, str(pkg))
        except Exception as exc:  # a traceback a user would see, or a hang
            failures.append((case, kind, f"{type(exc).__name__}: {exc}"))
            continue
        named = [f for f in report.findings if f.severity.value == "error"
                 and (f.file == shown or shown in f.title) and expected in f.title]
        if not named:
            failures.append((case, kind, expected, [f.title for f in report.findings]))
        counts[kind] += 1
        shutil.rmtree(pkg.parent)
    print(f"\nhostile xacro files: {counts}")
    assert not failures, failures[:5]


# --- issue 28, items 4 and 16 (large goals, NaN) ---------------------------------------------
def test_a_large_goal_decodes_stepwise_as_it_decodes_whole_or_says_why():
    """Mutated goals above the stepwise threshold: the stepwise decoder gives the plain
    decoder's message, or a DecodeError / ValidationError when either refuses (never another
    exception, never a different message it accepted)."""
    from plem_runtime.bus import stepwise

    rng = random.Random(SEED)
    names = [f"joint{i}" for i in range(6)]
    base = {"joint_names": names, "goal_time_tolerance": 0.5, "points": [
        {"positions": [0.1 * k] * 6, "velocities": [0.0] * 6, "time_from_start": 1.0 + k}
        for k in range(2000)]}
    counts = {"same": 0, "refused": 0}
    for case in range(60):
        goal = json.loads(json.dumps(base))
        k = rng.randrange(len(goal["points"]))
        goal["points"][k] = mutate(rng, goal["points"][k])
        raw = json.dumps(goal, allow_nan=True).encode()
        if rng.random() < 0.3:  # bytes damaged around the point
            at = raw.find(b'"time_from_start": %d.0' % (k + 1))
            raw = raw[:at] + mutate_bytes(rng, raw[at:at + 40]) + raw[at + 40:]
        assert len(raw) >= stepwise.STEPWISE_FROM
        try:
            whole = msgspec.json.decode(raw, type=m.FollowJointTrajectoryGoal)
        except (msgspec.DecodeError, msgspec.ValidationError, RecursionError):
            whole = None
        try:
            steps = stepwise.decode_stepwise(raw, m.FollowJointTrajectoryGoal, "points")
        except (msgspec.DecodeError, msgspec.ValidationError):
            steps = None
        if steps is None:
            assert whole is None, (case, raw[:200])  # never stricter on such a goal
            counts["refused"] += 1
        else:
            assert steps == whole, case
            counts["same"] += 1
    print(f"\nstepwise goals: {counts}")
    assert counts["same"] and counts["refused"]


def test_hostile_part_sequences_never_raise_and_never_mix_uploads():
    """Random goal_part / goal sequences on one controller's uploads: every call answers
    (an Ack or a TrajectoryError), and a goal only ever gets its own upload's points."""
    from plem_runtime.control import goal_uploads as gu

    rng = random.Random(SEED)
    uploads = gu.Uploads()
    names = ["joint0", "joint1"]
    ids = ["a", "b", "c", "", "x" * 80]
    counts = {"kept": 0, "refused": 0, "taken": 0}
    for step in range(400):
        upload = rng.choice(ids)
        mark = float(ids.index(upload))  # every position of an upload's points says whose
        if rng.random() < 0.7:
            open_ = uploads._open.get(upload)
            nxt = len(open_.parts) if open_ is not None else 0  # the part it expects
            index = rng.choice([nxt, nxt, nxt, 0, 1, 2, -1, 10 ** 9])
            times = [rng.choice([1.0, 2.0, 3.0, math.nan, -1.0, 1e308]) for _ in range(3)]
            part = m.GoalPart(upload=upload, index=index, joint_names=rng.choice(
                [names, names[::-1], ["joint0"]]), points=[
                m.TrajectoryPoint(positions=[mark] * rng.choice([2, 2, 2, 1]), time_from_start=t)
                for t in times])
            ack = uploads.add(part)
            assert isinstance(ack, m.Ack)
            counts["kept" if ack.ok else "refused"] += 1
        else:
            try:
                parts = uploads.take(upload, names)
            except gu.TrajectoryError:
                continue
            counts["taken"] += 1
            assert all(p.positions.shape[1] == 2 and (p.positions == mark).all()
                       for p in parts), upload
        assert len(uploads._open) <= gu.MAX_UPLOADS
    print(f"\nhostile part sequences: {counts}")
    assert counts["taken"] and counts["refused"]
