"""The operator tools (`plem list`, `monitor`, `echo`, `hz`; recordings: test_recordings) against a
robot brought up by `plem-launch`, an independent Zenoh client, and remote logs."""

import json
import subprocess
import sys
import textwrap
import time

import pytest

from plem_runtime.bus import messages as m
from plem_runtime.client import RobotClient
from conftest import Launch, brake, run_plem, trajectory_mode, wait_for

@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("monitor")
    with Launch(tmp, "robot_name:=monmon", "bridge:=false") as launch:
        launch.ready(60)
        launch.robot = "monmon"
        yield launch
    assert launch.proc.returncode == 0, launch.text


def plem(robot, *args, timeout=60):
    return run_plem(*args, "--connect", robot.endpoint, timeout=timeout)


def test_monitor_once_json_has_every_part(robot):
    r = plem(robot, "monitor", robot.robot, "--once", "--json")
    assert r.returncode == 0, r.stderr
    snap = json.loads(r.stdout)
    assert snap["connected"] and snap["robot"] == robot.robot and robot.robot in snap["robots"]
    comps = {c["name"]: c for c in snap["components"]}
    for name in ("rt_driver", "controller_manager", "planner"):
        assert comps[name]["alive"] and comps[name]["state"] == "running"
        assert comps[name]["pid"] > 0 and comps[name]["uptime"] > 0
        assert comps[name]["restarts"] == 0
    assert comps["bridge"]["state"] == "stopped" and not comps["bridge"]["alive"]
    assert comps["ai_server"]["alive"]
    assert snap["ai"] is None  # idle: shown once a policy runs
    assert snap["robot_state"]["mode"] == "BRAKED" and snap["robot_state"]["fault"] == "NONE"
    joints = snap["joints"]
    assert [j["name"] for j in joints] == [f"joint{i}" for i in range(6)]
    for j in joints:  # positions with the limits the RT driver enforces, for the bars
        assert j["min"] < j["position"] < j["max"] and j["max_velocity"] > 0
    assert snap["rt"]["rate_hz"] == 1000.0 and snap["rt"]["period_error_p99_us"] >= 0
    assert "overruns" in snap["rt"]
    assert snap["controller"]["update_rate"] > 0 and snap["controller"]["active_goal"] is None
    assert snap["controller"]["idle"]  # BRAKED, at rest: nothing to command


def test_monitor_once_text_and_list(robot):
    r = plem(robot, "monitor", "--once")
    assert r.returncode == 0, r.stderr
    assert f"robot: {robot.robot}" in r.stdout and "connected" in r.stdout
    assert "rt_driver" in r.stdout and "joint5" in r.stdout and "rt loop: 1000 Hz" in r.stdout
    r = plem(robot, "list")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith(robot.robot)
    assert any("controller_manager" in ln and "running" in ln and "alive" in ln for ln in lines)


def test_nothing_to_watch_says_so(tmp_path):
    from conftest import free_port

    r = run_plem("monitor", "--once", "--wait", "0.5", "--connect",
                 f"tcp/127.0.0.1:{free_port()}")
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "Cannot open a Zenoh client session" in r.stderr and "HOW:" in r.stderr


def test_echo_decodes_streams_and_queries(robot):
    r = plem(robot, "echo", f"plem/{robot.robot}/joint_states", "--json", "--count", "3")
    assert r.returncode == 0, r.stderr
    rows = [json.loads(ln) for ln in r.stdout.splitlines()]
    assert len(rows) == 3 and all(len(x["data"]["position"]) == 6 for x in rows)
    r = plem(robot, "echo", f"plem/{robot.robot}/controller_manager/list_controllers",
             "--json")
    assert r.returncode == 0, r.stderr
    names = [c["name"] for c in json.loads(r.stdout.splitlines()[0])["controllers"]]
    assert "arm_controller" in names
    r = plem(robot, "echo", "plem/nosuch/thing")
    assert r.returncode != 0 and "not a runtime key" in r.stderr and "Traceback" not in r.stderr


def test_hz_measures_the_joint_state_rate(robot):
    """``plem hz`` against the rate the publisher's own stamps give over the same window: a
    ratio, so a busy machine that slows the publisher slows both (joint_states_hz is 100)."""
    from plem_runtime.bus.session import open_session

    stamps: list[float] = []
    session = open_session("peer", connect=[robot.endpoint])
    try:
        sub = session.declare_subscriber(
            f"plem/{robot.robot}/joint_states",
            lambda s: stamps.append(m.decode(s.payload.to_bytes(), m.JointState).stamp))
        r = plem(robot, "hz", f"plem/{robot.robot}/joint_states", "--duration", "1.5")
        sub.undeclare()
    finally:
        session.close()
    assert r.returncode == 0, r.stderr
    rate = float(r.stdout.split("rate ")[1].split(" Hz")[0])
    published = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert 0.75 < rate / published < 1.33, (r.stdout, published)


def test_an_independent_zenoh_client_decodes_joint_states(robot):
    """A client that knows only zenoh and JSON: the declared encoding is all it needs."""
    script = textwrap.dedent(f"""
        import json, sys, threading, zenoh
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", '["{robot.endpoint}"]')
        conf.insert_json5("scouting/multicast/enabled", "false")
        got = threading.Event()
        out = {{}}
        def on(sample):
            out["encoding"] = str(sample.encoding)
            out["msg"] = json.loads(sample.payload.to_bytes())
            got.set()
        with zenoh.open(conf) as s:
            sub = s.declare_subscriber("plem/{robot.robot}/joint_states", on)
            ok = got.wait(10)
            sub.undeclare()
        assert not any(k.startswith("plem_runtime") for k in sys.modules)
        print(json.dumps(out))
        sys.exit(0 if ok else 1)
    """)
    r = subprocess.run([sys.executable, "-I", "-c", script], capture_output=True, text=True,
                       timeout=60, cwd="/")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["encoding"].startswith("application/json")
    assert out["msg"]["name"] == [f"joint{i}" for i in range(6)]
    assert len(out["msg"]["position"]) == 6 and out["msg"]["stamp"] > 0


def test_component_logs_are_published_and_shown(robot):
    from conftest import Collector
    from plem_runtime.bus.session import open_session
    from plem_runtime.cli.monitor import Watch, render_text

    session = open_session("client", connect=[robot.endpoint])
    logs = Collector(session, f"plem/{robot.robot}/log/**")
    watch = Watch(session, robot.robot)
    try:
        with RobotClient(robot.robot, connect=[robot.endpoint]) as client:
            assert client.set_mode("FREEDRIVE").accepted
            brake(client, "BRAKED again once the arm is still", timeout=5)
        key = f"plem/{robot.robot}/log/rt_driver"
        msgs = wait_for(lambda: [m.decode(s[2], m.LogMessage) for s in logs.of(key)],
                        what="rt_driver log records")
        assert any("mode BRAKED -> FREEDRIVE" in x.message for x in msgs), msgs
        assert all(x.component == "rt_driver" and x.level == "INFO" for x in msgs)
        shown = wait_for(lambda: [r for r in watch.snapshot()["logs"]
                                  if "FREEDRIVE -> BRAKED" in r["message"]],
                         what="the log line in the monitor's snapshot")
        assert shown[0]["component"] == "rt_driver"
        assert "FREEDRIVE -> BRAKED" in render_text(watch.snapshot())
    finally:
        watch.close()
        logs.close()
        session.close()


def test_echo_refuses_a_key_that_is_not_one(robot):
    r = plem(robot, "echo", "plem/w*m/joint_states", "--count", "1")
    assert r.returncode == 2 and "is not a valid key" in r.stderr


def test_the_monitor_shows_a_running_policy_and_a_goal(robot):
    from plem_runtime.bus import keys
    from plem_runtime.bus.session import open_session
    from plem_runtime.cli.monitor import Watch, render_text

    session = open_session("client", connect=[robot.endpoint])
    watch = Watch(session, robot.robot)
    try:
        with RobotClient(robot.robot, connect=[robot.endpoint]) as client:
            trajectory_mode(client)
            start = client.joint_state().position
            goal = client.move_to([p + 0.3 for p in start], velocity_scaling=0.1)
            ctrl = wait_for(lambda: (watch.snapshot()["controller"] or {}).get("goal"),
                            what="the goal's feedback in the snapshot")
            assert ctrl["goal_id"] == goal.goal_id and ctrl["duration"] > 1.0
            assert 0.0 <= ctrl["progress"] <= 1.0
            wait_for(lambda: (watch.snapshot()["controller"] or {}).get("active_goal") ==
                     goal.goal_id,
                     what="the active goal in the controller's diagnostics")
            assert f"controller: goal {goal.goal_id}" in render_text(watch.snapshot())
            assert goal.result(timeout=30).error_code == 0
            ack = client.bus.request(keys.AI_START, m.AiStartRequest(policy="hold"),
                                     timeout=10)
            assert ack.ok, ack
            ai = wait_for(lambda: (watch.snapshot()["ai"] or {}).get("state") == "running"
                          and watch.snapshot()["ai"], what="the running policy")
            assert ai["policy"] == "hold" and isinstance(ai["rejected"], dict)
            assert "ai: running policy hold" in render_text(watch.snapshot())
            assert client.bus.request(keys.AI_STOP, m.EmptyRequest(), timeout=10).ok
            brake(client, "BRAKED after the policy stopped")
    finally:
        watch.close()
        session.close()


def test_a_log_storm_is_rate_limited_and_counted():
    import logging

    from plem_runtime.bus.session import ZenohLogHandler

    class FakeBus:
        def __init__(self):
            self.sent = []

        def publish(self, spec, msg, **fields):
            self.sent.append((fields["component"], msg))

    bus = FakeBus()
    handler = ZenohLogHandler(bus, "rt_driver")
    logger = logging.getLogger("plem.test.storm")
    logger.propagate = False
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    try:
        start = time.monotonic()
        for i in range(2000):
            logger.info("storm %d", i)
        elapsed = time.monotonic() - start
        logger.debug("below INFO: never sent")
        handler.flush()
        sent = len(bus.sent)
        assert sent <= ZenohLogHandler.BURST + ZenohLogHandler.RATE * elapsed + 1
        assert sent >= ZenohLogHandler.BURST  # the burst goes out whole
        # after a pause the next record goes out, with what was dropped
        handler.last -= 1.0  # as if a second had passed
        logger.warning("after the storm")
        handler.flush()
        last = bus.sent[-1][1]
        assert last.message == "after the storm" and last.level == "WARNING"
        # every dropped record is counted once, in the next record that went out (under
        # load the bucket refills during the storm, and records go out in between)
        assert sum(msg.dropped for _, msg in bus.sent) == 2000 - sent
        assert last.dropped > 0
        assert all(c == "rt_driver" for c, _ in bus.sent)
    finally:
        logger.removeHandler(handler)
        handler.close()


def test_the_live_view_survives_a_robot_restart(tmp_path):
    """On a terminal (a pty here) the live view says when the router is gone, and picks the
    robot up again when it comes back on the same endpoint."""
    import os
    import pty
    import re
    import threading

    from conftest import free_port

    port = free_port()
    args = ("robot_name:=livebot", "bridge:=false", "ai_server:=false", "planner:=false")
    first = Launch(tmp_path, *args, port=port)
    first.ready(60)
    pid = re.search(r"rt_driver: started, pid (\d+)", first.text).group(1)
    master, slave = pty.openpty()
    view = subprocess.Popen([sys.executable, "-m", "plem_runtime", "monitor", "livebot",
                             "--connect", first.endpoint, "--rate", "4"],
                            stdin=slave, stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    screen: list[str] = []

    def read() -> None:
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:
                return
            if not data:
                return
            screen.append(re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", data.decode(errors="replace")))

    threading.Thread(target=read, daemon=True).start()
    second = None
    try:
        wait_for(lambda: pid in "".join(screen), what="the robot in the live view")
        first.stop()
        mark = len(screen)
        wait_for(lambda: "DISCONNECTED" in "".join(screen[mark:]), what="DISCONNECTED")
        second = Launch(tmp_path, *args, port=port)
        second.ready(60)
        new_pid = re.search(r"rt_driver: started, pid (\d+)", second.text).group(1)
        mark = len(screen)
        wait_for(lambda: new_pid in "".join(screen[mark:]) and
                 "connected" in "".join(screen[mark:]), timeout=30,
                 what="the restarted robot in the live view")
        assert view.poll() is None  # it kept running throughout
    finally:
        view.terminate()
        view.wait(15)
        os.close(master)
        if second is not None:
            second.stop()
        first.stop()


def test_an_operator_restarts_one_component(robot):
    import re

    before = robot.text.count("planner: starting -> running")
    old = re.findall(r"planner: started, pid (\d+)", robot.text)[-1]
    r = plem(robot, "restart", robot.robot, "planner")
    assert r.returncode == 0, r.stderr
    assert "planner was running" in r.stdout
    wait_for(lambda: robot.text.count("planner: starting -> running") > before,
             timeout=30, what="the planner running again")
    assert "planner: running -> stopping (restart requested)" in robot.text
    new = re.findall(r"planner: started, pid (\d+)", robot.text)[-1]
    assert new != old
    snap = json.loads(plem(robot, "monitor", "--once", "--json").stdout)
    planner = next(c for c in snap["components"] if c["name"] == "planner")
    assert planner["restarts"] >= 1
    r = plem(robot, "restart", robot.robot, "bridge")  # off in this launch
    assert r.returncode != 0 and "not part of this launch" in r.stderr
    r = plem(robot, "restart", robot.robot, "nosuch")
    assert r.returncode != 0 and "no component 'nosuch'" in r.stderr
