"""robot_state_publisher's place (issue 19): the URDF latched, tf from joint_states, tf_static
for fixed joints, over Zenoh and through the bridge in ROS2 shapes."""

import json
import math
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest

from conftest import (ROSLIBPY_PRELUDE, Launch, free_port, robot_name, trajectory_mode,
                      wait_for)
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.client import RobotClient
from plem_runtime.description.urdf_model import parse_urdf
from plem_runtime.motion.kinematics import quaternion_matrix, rpy_matrix
from plem_runtime.motion.robot_state import RobotStateModel, rpy_quaternion

URDF = """<robot name="rs">
  <link name="world"/><link name="base_link"/><link name="a"/><link name="b"/>
  <link name="c"/><link name="tool0"/>
  <joint name="world_joint" type="fixed"><parent link="world"/><child link="base_link"/>
    <origin xyz="0.1 0.2 0.3" rpy="0.1 -0.2 0.3"/></joint>
  <joint name="j1" type="revolute"><parent link="base_link"/><child link="a"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" velocity="1" effort="1"/></joint>
  <joint name="slide" type="prismatic"><parent link="a"/><child link="b"/>
    <origin xyz="0.2 0 0" rpy="0 1.5707963 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.5" velocity="1" effort="1"/></joint>
  <joint name="twin" type="revolute"><parent link="b"/><child link="c"/>
    <mimic joint="j1" multiplier="-2" offset="0.1"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" velocity="1" effort="1"/></joint>
  <joint name="flange" type="fixed"><parent link="c"/><child link="tool0"/>
    <origin xyz="0 0 0.1"/></joint>
</robot>"""


def matrix(t: m.Transform) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = quaternion_matrix(t.rotation)
    out[:3, 3] = t.translation
    return out


def test_an_unchanged_joint_state_costs_no_transform_maths(monkeypatch):
    from plem_runtime.motion import robot_state

    model, _ = parse_urdf(URDF)
    rs = RobotStateModel(model)
    calls = []
    real = robot_state.multiply
    monkeypatch.setattr(robot_state, "multiply", lambda a, b: calls.append(1) or real(a, b))
    at_rest = {"j1": 0.3, "slide": 0.1}
    first = rs.transforms(at_rest)
    made = len(calls)
    assert made > 0
    assert rs.transforms(dict(at_rest)) == first and len(calls) == made  # the arm at rest
    moved = rs.transforms({"j1": 0.31, "slide": 0.1})
    assert len(calls) > made and moved != first


def test_transforms_are_robot_state_publishers():
    model, _ = parse_urdf(URDF)
    rs = RobotStateModel(model)
    assert {(t.parent, t.child) for t in rs.static} == {("world", "base_link"), ("c", "tool0")}
    assert rs.moving_joints == ["j1", "slide", "twin"]
    # rpy as the URDF (and kinematics) reads it
    rng = random.Random(19)
    for _ in range(20):
        rpy = [rng.uniform(-3, 3) for _ in range(3)]
        assert np.allclose(quaternion_matrix(rpy_quaternion(*rpy)), rpy_matrix(*rpy),
                           atol=1e-12)
    out = {t.child: t for t in rs.transforms({"j1": math.pi / 2, "slide": 0.25})}
    # a revolute joint about z by 90 degrees turns the child's x into the parent's y
    assert np.allclose(matrix(out["a"])[:3, 0], [0, 1, 0], atol=1e-12)
    assert np.allclose(out["a"].translation, [0, 0, 0.5])
    # prismatic: the origin, then 0.25 along the axis in the origin's frame (x -> -z)
    assert np.allclose(out["b"].translation, [0.2, 0, -0.25], atol=1e-6)
    # mimic: -2 * q + 0.1 about y
    twin = matrix(out["c"])[:3, :3]
    angle = -2 * math.pi / 2 + 0.1
    assert np.allclose(twin, [[math.cos(angle), 0, math.sin(angle)], [0, 1, 0],
                              [-math.sin(angle), 0, math.cos(angle)]], atol=1e-12)
    # a joint missing from the state is left out, as robot_state_publisher does
    assert {t.child for t in rs.transforms({"slide": 0.1})} == {"b"}


def test_the_tree_composes_to_the_planners_forward_kinematics():
    from plem_runtime.description.loader import validate
    from plem_runtime.motion.kinematics import Chain

    description = validate("wim_description").description
    model, limits = description.model, description.limits
    rs = RobotStateModel(model)
    parents = {j.parent for j in model.joints.values()}
    leaves = [link for link in model.links if link not in parents]
    rng = random.Random(7)
    for tip in leaves:
        chain = Chain(model, model.root_link, tip, limits)
        for _ in range(5):
            q = {n: rng.uniform(lim.min_position, lim.max_position) for n, lim in limits.items()}
            by_child = {t.child: t for t in rs.static + rs.transforms(q)}
            frame, link = np.eye(4), tip
            while link != model.root_link:
                t = by_child[link]
                frame = matrix(t) @ frame
                link = t.parent
            expected = chain.frames([q[n] for n in chain.names])[tip]
            assert np.allclose(frame, expected, atol=1e-9), tip


ROSLIBPY = ROSLIBPY_PRELUDE + textwrap.dedent("""

    ros = roslibpy.Ros(host="127.0.0.1", port=int(sys.argv[1]))
    ros.run(timeout=10)
    got = {"robot_description": [], "tf": [], "tf_static": []}
    types = {"robot_description": "std_msgs/msg/String", "tf": "tf2_msgs/msg/TFMessage",
             "tf_static": "tf2_msgs/msg/TFMessage"}
    for name, kind in types.items():
        roslibpy.Topic(ros, "/" + name, kind).subscribe(got[name].append)
    wait_for(lambda: got["robot_description"] and got["tf_static"] and len(got["tf"]) > 3)
    out = {k: v[0] for k, v in got.items()}
    out["types"] = {t: ros.get_topic_type("/" + t) for t in types}
    print(json.dumps(out))
    ros.terminate()
""")


def shape_of_transform(t: dict) -> None:
    """geometry_msgs/msg/TransformStamped, as ROS2 defines it."""
    assert set(t) == {"header", "child_frame_id", "transform"}
    assert set(t["header"]) == {"stamp", "frame_id"}
    assert set(t["header"]["stamp"]) == {"sec", "nanosec"}
    assert set(t["transform"]) == {"translation", "rotation"}
    assert set(t["transform"]["translation"]) == {"x", "y", "z"}
    assert set(t["transform"]["rotation"]) == {"x", "y", "z", "w"}
    q = t["transform"]["rotation"]
    assert math.isclose(sum(v * v for v in q.values()), 1.0, rel_tol=1e-9)


def test_description_and_transforms_reach_ros_tools(tmp_path, request):
    pytest.importorskip("roslibpy")
    port = free_port()
    robot = robot_name(request)  # its own segment: another checkout's suite may run "wim"
    with Launch(tmp_path, f"bridge_port:={port}", "ai_server:=false", "planner:=false",
                f"robot_name:={robot}", env={"PLEM_BRIDGE_READONLY_TOKEN": ""}) as launch:
        launch.ready()
        urdf = launch.launch_dir() / "robot.urdf"
        client = RobotClient(robot, connect=[launch.endpoint])
        try:
            # over Zenoh: latched, for a subscriber that came after it was published
            desc = client.bus.request(keys.ROBOT_DESCRIPTION_QUERY, m.EmptyRequest())
            assert desc.urdf == urdf.read_text()
            static = client.bus.request(keys.TF_STATIC_QUERY, m.EmptyRequest())
            model, _ = parse_urdf(desc.urdf)
            fixed = {(j.parent, j.child) for j in model.joints.values() if j.type == "fixed"}
            assert {(t.parent, t.child) for t in static.transforms} == fixed
            # with nobody on tf, robot_state_publisher takes no joint_states (issue 31)
            wait_for(lambda: not client.bus.listened(keys.JOINT_STATES), 10,
                     what="joint_states unheard while tf is")
            tfs = []
            client.bus.subscribe(keys.TF, tfs.append)
            wait_for(lambda: len(tfs) > 5, 10, what="tf")
            assert client.bus.listened(keys.JOINT_STATES)
            moving = {(j.parent, j.child) for j in model.joints.values() if j.type != "fixed"}
            assert {(t.parent, t.child) for t in tfs[-1].transforms} == moving
            # tf follows the arm
            trajectory_mode(client)
            target = list(client.joint_state().position)
            target[0] += 0.3
            assert client.move_to(target).result(timeout=20).status is \
                m.GoalStatus.SUCCEEDED
            wait_for(lambda: tfs[-1].stamp > time.time() - 0.5, 5, what="a fresh tf")
            first = next(t for t in tfs[-1].transforms if t.child ==
                         model.joints[model.actuated[0]].child)
            expected = RobotStateModel(model).transforms(
                dict(zip(client.joint_state().name, client.joint_state().position)))
            want = next(t for t in expected if t.child == first.child)
            assert np.allclose(first.rotation, want.rotation, atol=1e-3)
            # through the bridge, to roslibpy, in ROS2 shapes
            proc = subprocess.run([sys.executable, "-c", ROSLIBPY, str(port)],
                                  capture_output=True, text=True, timeout=90)
            assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
            out = json.loads(proc.stdout.strip().splitlines()[-1])
        finally:
            client.close()
    assert out["types"] == {"robot_description": "std_msgs/msg/String",
                            "tf": "tf2_msgs/msg/TFMessage",
                            "tf_static": "tf2_msgs/msg/TFMessage"}
    assert set(out["robot_description"]) == {"data"}
    assert out["robot_description"]["data"].lstrip().startswith("<")
    for name in ("tf", "tf_static"):
        assert set(out[name]) == {"transforms"} and out[name]["transforms"]
        for t in out[name]["transforms"]:
            shape_of_transform(t)
    assert {t["child_frame_id"] for t in out["tf_static"]["transforms"]} == \
        {c for _, c in fixed}


def test_a_bad_publish_frequency_is_a_config_error():
    from nodes.robot_state_publisher import NAME, Params
    from plem_runtime.errors import ConfigError
    from plem_runtime.plan import load_config

    assert load_config(Params, {}, where=NAME).publish_frequency == 20.0
    for bad in ({"publish_frequency": -1}, {"publish_frequency": float("nan")},
                {"publish_frequency": "fast"}, {"rate": 5}):
        with pytest.raises(ConfigError) as info:
            load_config(Params, bad, where=NAME)
        assert NAME in info.value.title


# mimic joints and bad values (issue 28, item 8) ----------------------------------------------
MIMICS = URDF.replace("</robot>", """
  <link name="d"/><link name="e"/>
  <joint name="twin_of_twin" type="revolute"><parent link="c"/><child link="d"/>
    <mimic joint="twin" multiplier="0.5" offset="0.2"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" velocity="1" effort="1"/></joint>
  <joint name="huge" type="revolute"><parent link="c"/><child link="e"/>
    <mimic joint="j1" multiplier="1e308"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" velocity="1" effort="1"/></joint>
</robot>""")


def test_a_mimic_of_a_mimic_is_on_tf():
    """Its frame vanished from /tf: its source, a mimic joint, is in no joint state."""
    rs = RobotStateModel(parse_urdf(MIMICS)[0])
    out = {t.child: t for t in rs.transforms({"j1": 0.3, "slide": 0.1})}
    angle = 0.5 * (-2 * 0.3 + 0.1) + 0.2
    assert np.allclose(quaternion_matrix(out["d"].rotation)[:2, :2],
                       [[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]],
                       atol=1e-12)


def test_a_joint_whose_position_is_not_finite_is_left_out_alone():
    """A multiplier of 1e308 made sin() raise a math domain error for the whole message."""
    rs = RobotStateModel(parse_urdf(MIMICS)[0])
    out = {t.child for t in rs.transforms({"j1": 2.0, "slide": 0.1})}
    assert out == {"a", "b", "c", "d"}
    assert rs.left_out == {"huge": "its position 1e+308 x j1 + 0 is not finite"}
    out = {t.child for t in rs.transforms({"j1": 2.0, "slide": float("nan")})}
    assert out == {"a", "c", "d"} and "slide" in rs.left_out


def test_the_publisher_keeps_tf_going_when_one_joint_fails(tmp_path, router, request):
    """Once joint0 >= 1, a 1e308 mimic made robot_state_publisher log a traceback 20 times a
    second, /tf stopped for every joint, and the component still reported running."""
    from plem_runtime.bus.session import Bus
    from plem_runtime.launch.standalone import plan_for

    robot = robot_name(request)
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(MIMICS)
    plan = plan_for("wim_description", robot_name=robot, connect=[router],
                    component="robot_state_publisher", params={"publish_frequency": 0})
    plan = msgspec.structs.replace(plan, urdf_file=str(urdf))
    (tmp_path / "plan.json").write_bytes(msgspec.json.encode(plan))
    log = open(tmp_path / "node.log", "w+")
    proc = subprocess.Popen([sys.executable, "-m", "nodes.robot_state_publisher", "--plan",
                             str(tmp_path / "plan.json")], stdout=log, stderr=subprocess.STDOUT)
    got: list[m.TfMessage] = []
    try:
        with Bus.open(robot, connect=[router]) as bus:
            bus.subscribe(keys.TF, got.append)
            state = m.JointState(stamp=time.time(), name=["j1", "slide"], position=[2.0, 0.1],
                                 velocity=[0.0, 0.0], effort=[0.0, 0.0])

            def arrived():
                bus.publish(keys.JOINT_STATES, state)
                return got

            wait_for(arrived, timeout=30, what="tf from a joint state with a bad mimic")
            assert {t.child for t in got[-1].transforms} == {"a", "b", "c", "d"}
            wait_for(lambda: "huge" in (tmp_path / "node.log").read_text(), timeout=10)
            assert proc.poll() is None
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
        log.close()
    text = (tmp_path / "node.log").read_text()
    assert "Traceback" not in text and "math domain error" not in text, text
    # said once, with why, not 20 times a second
    assert text.count("'huge'") == 1, text


def test_a_late_matching_report_leaves_the_status_as_it_is_now():
    """Two matching reports on two Zenoh threads may run in either order: a subscriber gone
    (False), then a new one (True), reported True first and False last, left Bus.listened
    False with a subscriber there, and it would get nothing. Each report reads the status
    as it is when it runs."""
    from types import SimpleNamespace

    from plem_runtime.bus.session import _Matching

    class Publisher:
        matching = False

        @property
        def matching_status(self):
            return SimpleNamespace(matching=Publisher.matching)

        def declare_matching_listener(self, callback):
            self.report = callback
            return object()

    pub = Publisher()
    status = _Matching(pub)
    woken = []
    status.subscribe(lambda: woken.append(status.now))
    Publisher.matching = True  # the new subscriber: both changes happened
    pub.report(SimpleNamespace(matching=True))
    pub.report(SimpleNamespace(matching=False))  # the older report, run last
    assert status.now is True and woken == [False, True, True]
