"""The camera component (issue 30, section 2): MuJoCo renders the simulated cameras onto
plem/<robot>/sensors/<camera>; the bridge serves them as sensor_msgs/msg/Image, plem record
records them, and a remote_openpi policy gets them as observation/<camera> (section 3).

The renderer is checked in process; the bring-up with real processes on loopback, one launch
(simulator:=mujoco scene:=table_cube cameras:=scene) for the tests that share it."""

from __future__ import annotations

import asyncio
import base64
import json
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from conftest import (ROSLIBPY_PRELUDE, Launch, brake, clean_env, free_port, robot_name,
                      trajectory_mode, wait_for)
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.client import RobotClient

mujoco = pytest.importorskip("mujoco", reason="the sim extra (mujoco) is not installed")

from plem_runtime.sim import render  # noqa: E402

HOME = [0.0, 0.0, -1.57, 0.0, -1.57, 0.0]
SIZE = (224, 224)


@pytest.fixture(scope="module")
def gl() -> str:
    """An OpenGL platform MuJoCo renders with here (EGL, else OSMesa), else a skip."""
    why = []
    for platform in render.PLATFORMS:
        ok, detail = render.probe(platform)
        if ok:
            return platform
        why.append(f"{platform}: {detail}")
    pytest.skip("no OpenGL platform for MuJoCo's renderer: " + "; ".join(why))


def _model(tmp_path):
    from plem_runtime.description.loader import load
    from plem_runtime.description.package_path import PackagePath
    from plem_runtime.launch.description_to_plan import joints_from
    from plem_runtime.launch.resolve import scene_file
    from plem_runtime.sim.physics_model import build

    description, _ = load("wim_description")
    model = build(description.urdf_xml, joints_from(description), PackagePath(),
                  cache_dir=tmp_path / "meshes", scene=scene_file("table_cube"))
    path = tmp_path / "sim_model.xml"
    path.write_text(model.xml)
    return path


def _changed(a: np.ndarray, b: np.ndarray, level: int = 40) -> int:
    """Pixels whose colour moved by more than ``level`` in some channel."""
    return int((np.abs(a.astype(int) - b.astype(int)).max(axis=2) > level).sum())


RENDER_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    from plem_runtime.sim.render import CameraRenderer, choose_gl
    platform, why = choose_gl()
    r = CameraRenderer(sys.argv[1], ["scene"], 224, 224)
    cube = int(r.model.joint("cube").qposadr[0])  # the free joint: x y z, then a quaternion
    joint0 = int(r.model.joint("joint0").qposadr[0])
    out = {"platform": platform, "nq": r.nq}
    r.set_state(r.data.qpos.copy())
    images = {"start": r.render("scene")}
    arm = r.data.qpos.copy(); arm[joint0] += 0.6
    r.set_state(arm)
    images["arm"] = r.render("scene")
    moved = r.data.qpos.copy(); moved[joint0] -= 0.6; moved[cube] -= 0.15
    r.set_state(moved)
    images["cube"] = r.render("scene")
    try:
        r.set_state([0.0] * (r.nq + 1))
    except ValueError as exc:
        out["mismatch"] = str(exc)
    np.savez(sys.argv[2], **images)
    r.close()
    print(json.dumps(out))
""")


def test_the_renderer_shows_the_arm_and_the_scenes_objects(tmp_path, gl):
    """In a process of its own (the OpenGL platform is chosen before mujoco is imported):
    the scene camera's 224x224 image changes with the arm's joints and with the cube's free
    joint, and a state of another length is refused."""
    path = _model(tmp_path)
    out = tmp_path / "images.npz"
    done = subprocess.run([sys.executable, "-c", RENDER_SCRIPT, str(path), str(out)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path,
                          env=clean_env())
    assert done.returncode == 0, done.stderr
    said = json.loads(done.stdout.strip().splitlines()[-1])
    assert said["platform"] in render.PLATFORMS
    assert f"nq {said['nq']}" in said["mismatch"]
    images = np.load(out)
    start, arm, cube = images["start"], images["arm"], images["cube"]
    assert start.shape == (224, 224, 3) and start.dtype == np.uint8
    assert start.std() > 10  # a picture, not a blank
    assert _changed(start, arm) > 300, "the arm moved"
    # the arm back where it was, the cube 15 cm along -x: only the cube's pixels change
    assert 5 < _changed(start, cube) < 2000, _changed(start, cube)


def test_an_unknown_camera_names_the_models_cameras(tmp_path):
    path = _model(tmp_path)
    from plem_runtime.errors import PlemError

    with pytest.raises(PlemError) as caught:
        render.CameraRenderer(str(path), ["scene", "nope"], 8, 8)
    err = caught.value
    assert "'nope'" in err.title and "scene" in err.what and err.how


def _launch_print(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "plem_runtime.cli.launch_command", "--print",
                           *args], capture_output=True, text=True, timeout=120,
                          env=clean_env())


def test_plem_launch_refuses_an_unknown_camera_and_a_camera_without_physics():
    result = _launch_print("simulator:=mujoco", "scene:=table_cube", "cameras:=scene,wrist")
    assert result.returncode != 0, result.stdout
    assert "no camera 'wrist'" in result.stderr and "model's cameras: scene" in result.stderr
    assert "Traceback" not in result.stderr
    result = _launch_print("cameras:=scene")  # the kinematic servo: nothing to render
    assert result.returncode != 0, result.stdout
    assert "the camera needs simulator:=mujoco" in result.stderr, result.stderr
    assert "HOW: Add simulator:=mujoco" in result.stderr and "Traceback" not in result.stderr
    # cameras:= turns the camera on; camera:=false still wins; camera:=true alone: scene
    on = _launch_print("simulator:=mujoco", "cameras:=scene", "camera_size:=64x48")
    assert on.returncode == 0, on.stderr
    line = next(ln for ln in on.stdout.splitlines() if ln.strip().startswith("camera "))
    assert "start" in line and "cameras:= given" in line and "'size': '64x48'" in line
    off = _launch_print("simulator:=mujoco", "cameras:=scene", "camera:=false")
    line = next(ln for ln in off.stdout.splitlines() if ln.strip().startswith("camera "))
    assert " off " in line, line


def test_an_image_converts_to_sensor_msgs_image_and_another_reading_does_not():
    from plem_runtime.ros2 import conversions as conv

    img = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    msg = conv.image(m.SensorSample(stamp=12.5, data=m.Array(
        dtype="|u1", shape=[2, 3, 3], data=img.tobytes())))
    assert msg["encoding"] == "rgb8" and (msg["height"], msg["width"], msg["step"]) == (2, 3, 9)
    assert msg["data"] == img.tobytes() and msg["header"]["stamp"] == {"sec": 12,
                                                                       "nanosec": 500000000}
    wrench = m.SensorSample(stamp=1.0, data=m.Array(dtype="<f4", shape=[6],
                                                      data=bytes(24)))
    with pytest.raises(conv.ConversionError):
        conv.image(wrench)


# --- the bring-up ---------------------------------------------------------------------------

class Frames:
    """Every frame of a camera, decoded: (stamp, HxWx3 array)."""

    def __init__(self, bus, camera: str = "scene") -> None:
        self.items: list[tuple[float, np.ndarray]] = []
        self.sub = bus.subscribe(keys.SENSOR, self._on, name=camera)

    def _on(self, msg: m.SensorSample) -> None:
        a = msg.data
        self.items.append((msg.stamp, np.frombuffer(a.data, dtype=a.dtype).reshape(a.shape)))

    def after(self, t: float, timeout: float = 30.0) -> np.ndarray:
        """The first frame showing a simulated moment after ``t`` (a time.time())."""
        return wait_for(lambda: next(([img] for stamp, img in self.items if stamp > t), None),
                        timeout, what=f"a frame stamped after {t}")[0]


@pytest.fixture(scope="module")
def sim(tmp_path_factory, request, gl):
    robot = robot_name(request)
    tmp = tmp_path_factory.mktemp("camera")
    port = free_port()
    with Launch(tmp, f"robot_name:={robot}", "simulator:=mujoco", "scene:=table_cube",
                "cameras:=scene", f"bridge_port:={port}", "planner:=false") as launch:
        launch.ready(120)
        launch.robot, launch.bridge_port = robot, port
        yield launch


def _move(client, target, what: str) -> float:
    trajectory_mode(client)
    assert client.move_to(target).result(timeout=60).error_code == 0, what
    return time.time()


def test_frames_follow_the_arm_and_the_cube(sim):
    """Frames of 224x224x3 uint8, stamped with the simulated moment, that change when the arm
    moves and when the arm pushes the cube along the table (the camera renders the
    simulation, not joint_states); the simulator's reset puts the picture back."""
    assert "rendered with MUJOCO_GL=" in sim.wait_line("rendered with MUJOCO_GL=", 30)
    with RobotClient(sim.robot, connect=[sim.endpoint]) as client:
        frames = Frames(client.bus)
        states: list[m.SimState] = []
        client.bus.subscribe(keys.SIM_STATE, states.append)
        start = frames.after(time.time())
        assert start.shape == (224, 224, 3) and start.dtype == np.uint8
        stamp = frames.items[-1][0]
        assert abs(time.time() - stamp) < 5  # a wall time: the simulated moment's
        # beside the cube, above the table (joint 0 turned, the arm lowered), then a sweep of
        # joint 0 through the cube, and back beside where it was
        beside = [0.3457, 0.0, -1.57, 0.0, -1.57, 0.0]
        low = [0.3457, -0.5, -1.4, 0.0, -1.57, 0.0]
        swept = [-0.4397, -0.5, -1.4, 0.0, -1.57, 0.0]
        turned = frames.after(_move(client, beside, "joint 0 turned"))
        assert _changed(start, turned) > 300, "the arm moved"
        before = frames.after(_move(client, low, "lowered beside the cube"))
        cube = states[-1].objects["cube"]
        _move(client, swept, "the sweep")
        after_push = frames.after(_move(client, low, "back beside where the cube was"))
        moved = states[-1].objects["cube"]
        assert np.hypot(moved[0] - cube[0], moved[1] - cube[1]) > 0.05, (cube, moved)
        # the arm where it was before the sweep: what changed is the cube
        assert _changed(before, after_push) > 50, "the cube moved"
        brake(client, "braked for the reset")
        replies: list[m.Ack] = []  # taken once the brakes are on, a moment after BRAKED
        wait_for(lambda: replies.append(client.bus.request(
            keys.SIM_RESET, m.EmptyRequest(), timeout=10)) or replies[-1].ok, 10,
            interval=0.1, what=lambda: f"the reset taken: {replies[-1]}")
        back = frames.after(time.time() + 0.5)
        assert _changed(start, back) < _changed(start, turned) / 10


ROSLIBPY_IMAGE = ROSLIBPY_PRELUDE + textwrap.dedent("""
    port, topic = int(sys.argv[1]), sys.argv[2]
    ros = roslibpy.Ros(host="127.0.0.1", port=port)
    ros.run(timeout=10)
    out = {"type": ros.get_topic_type(topic)}
    got = []
    roslibpy.Topic(ros, topic, "sensor_msgs/msg/Image").subscribe(got.append)
    wait_for(lambda: got, 30)
    msg = got[0]
    out.update({k: msg[k] for k in ("height", "width", "encoding", "step")})
    out["bytes"] = len(__import__("base64").b64decode(msg["data"]))
    out["stamp"] = msg["header"]["stamp"]
    ros.close()
    print(json.dumps(out))
""")


def test_the_bridge_serves_the_frames_as_images(sim):
    topic = f"/{sim.robot}/scene/image_raw"
    done = subprocess.run([sys.executable, "-c", ROSLIBPY_IMAGE, str(sim.bridge_port), topic],
                          capture_output=True, text=True, timeout=90, env=clean_env())
    assert done.returncode == 0, done.stderr + done.stdout
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["type"] == "sensor_msgs/msg/Image"
    assert (out["height"], out["width"], out["encoding"], out["step"]) == (224, 224, "rgb8",
                                                                           672)
    assert out["bytes"] == 224 * 224 * 3 and out["stamp"]["sec"] > 0


def test_plem_record_records_the_frames(sim, tmp_path):
    from plem_runtime.recordings.bag_files import typestore

    bag = tmp_path / "bag"
    done = subprocess.run([sys.executable, "-m", "plem_runtime.cli.main", "record", sim.robot,
                           "--connect", sim.endpoint, "--out", str(bag), "--duration", "3"],
                          capture_output=True, text=True, timeout=90, env=clean_env())
    assert done.returncode == 0, done.stderr
    assert "/scene/image_raw" in done.stdout, done.stdout
    from rosbags.rosbag2 import Reader

    store = typestore()
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == "/scene/image_raw"]
        assert conns and conns[0].msgtype == "sensor_msgs/msg/Image"
        _, _, raw = next(reader.messages(connections=conns))
        msg = store.deserialize_cdr(raw, "sensor_msgs/msg/Image")
    assert (msg.height, msg.width, msg.encoding) == (224, 224, "rgb8")
    assert np.asarray(msg.data).reshape(224, 224, 3).std() > 10


def test_a_remote_openpi_policy_receives_the_scene_camera(sim):
    """Section 3: ai/start with sensors=["scene"] puts the frame into every observation as
    observation/scene, and an openpi server of this test's own receives it with the joint
    state; its actions (hold where you are) go to the arm."""
    from plem_runtime.ai.openpi import OpenpiServer

    seen = []

    def infer(obs):
        seen.append(obs)
        state = np.asarray(obs["observation/state"], dtype=np.float32)
        return {"actions": np.tile(state, (8, 1))}

    port = free_port()
    server = OpenpiServer(infer, {"name": "camera-test"}, port=port)
    loop = asyncio.new_event_loop()
    stop = asyncio.Event()
    started = threading.Event()
    thread = threading.Thread(target=lambda: loop.run_until_complete(
        server.serve(stop, started.set)), daemon=True)
    thread.start()
    assert started.wait(10)
    try:
        with RobotClient(sim.robot, connect=[sim.endpoint]) as client:
            trajectory_mode(client)
            statuses: list[m.AiStatus] = []
            client.bus.subscribe(keys.AI_STATUS, statuses.append)
            ack = client.bus.request(keys.AI_START, m.AiStartRequest(
                policy="remote_openpi", params={"port": port}, sensors=["scene"]), timeout=10)
            assert ack.ok, ack.reason
            wait_for(lambda: len(seen) >= 2, 60,
                     what=lambda: f"two observations; last status "
                                  f"{statuses[-1] if statuses else None}")
            obs = seen[-1]
            image = obs["observation/scene"]
            assert image.shape == (224, 224, 3) and image.dtype == np.uint8
            assert image.std() > 10
            state = obs["observation/state"]
            assert state.dtype == np.float32 and state.shape == (6,)
            joints = client.joint_state().position
            assert np.allclose(state, joints, atol=0.05), (state, joints)
            assert client.bus.request(keys.AI_STOP, m.EmptyRequest(), timeout=10).ok
    finally:
        loop.call_soon_threadsafe(stop.set)
        thread.join(10)
        loop.close()


def test_the_dashboard_shows_the_frames_beside_the_3d_view(sim, tmp_path):
    from browser import CHROMIUM, chromium

    if CHROMIUM is None:
        pytest.skip("chromium is not installed (apt install chromium)")
    # ?view=0: the 3D view off (its WebGL in SwiftShader costs a core); the camera's canvas
    # is beside it either way
    with chromium(f"http://127.0.0.1:{sim.bridge_port}/?view=0", tmp_path / "profile") as page:
        frames = 'Number(document.querySelector(\'canvas[data-camera="scene"]\')' \
                 '?.dataset.frames || 0)'
        wait_for(lambda: (page.js(frames) or 0) >= 2, 60, what="two frames drawn")
        size = page.js('(() => { const c = document.querySelector(\'canvas[data-camera="scene"]'
                       '\'); return [c.width, c.height, c.closest(".views") !== null]; })()')
        assert size == [224, 224, True]
        # the drawn pixels are the frame's, not a blank canvas
        spread = page.js('(() => { const c = document.querySelector(\'canvas[data-camera='
                         '"scene"]\'); const d = c.getContext("2d").getImageData(0, 0, 224, '
                         '224).data; let lo = 255, hi = 0; for (let i = 0; i < d.length; i += '
                         '4) { lo = Math.min(lo, d[i]); hi = Math.max(hi, d[i]); } return hi - '
                         'lo; })()')
        assert spread > 50, spread
