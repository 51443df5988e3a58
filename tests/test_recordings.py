"""`plem record` writes rosbag2 bags (MCAP) that independent readers decode: rosbags' reader
and the mcap reader with its ROS2 decoder. A killed recording is recovered with `plem
reindex`; `plem plot` and `plem play` read bags and the older JSONL recordings, and the
replay policy plays a bag."""

import json
import math
import signal
import subprocess
import sys

import pytest

from plem_runtime.client import RobotClient
from conftest import Launch, brake, free_port, run_plem, trajectory_mode, wait_for

TOPICS = {"/joint_states": "sensor_msgs/msg/JointState",
          "/arm_controller/controller_state": "control_msgs/msg/JointTrajectoryControllerState",
          "/tf": "tf2_msgs/msg/TFMessage", "/tf_static": "tf2_msgs/msg/TFMessage",
          "/robot_description": "std_msgs/msg/String",
          "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
          "/rosout": "rcl_interfaces/msg/Log"}


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("recordings")
    with Launch(tmp, "robot_name:=bagbot", "bridge:=false", "ai_server:=false") as launch:
        launch.ready(60)
        launch.robot = "bagbot"
        yield launch
    assert launch.proc.returncode == 0, launch.text


def plem(robot, *args, timeout=60):
    return run_plem(*args, "--connect", robot.endpoint, timeout=timeout)


def start_record(robot, out, *extra):
    return subprocess.Popen([sys.executable, "-m", "plem_runtime", "record", robot.robot,
                             "--connect", robot.endpoint, "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_recording(proc):
    wait_for(lambda: proc.poll() is not None or
             "Ctrl-C to stop" in (proc.stdout.readline() or ""), what="the recording to start")
    assert proc.poll() is None


def move_and_back(robot, delta=0.25):
    with RobotClient(robot.robot, connect=[robot.endpoint]) as client:
        trajectory_mode(client)
        start = client.joint_state().position
        assert client.move_to([p + delta for p in start]).result(timeout=20).error_code == 0
        assert client.move_to(start).result(timeout=20).error_code == 0
        brake(client, "the arm braked after the move")
        return start


def read_with_rosbags(bag):
    """Every message through rosbags' own reader: topic -> [(log time, message)]."""
    from rosbags.highlevel import AnyReader

    out = {}
    with AnyReader([bag]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return types, out


def read_with_mcap(mcap_file):
    """Every message through mcap's reader and its ROS2 decoder (the schemas in the file)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = {}
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(
                log_time_order=False):
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


def assert_monotonic(by_topic):
    for topic, items in by_topic.items():
        times = [t for t, _ in items]
        assert times == sorted(times), f"{topic}: log times go backwards"


def test_a_recorded_move_decodes_with_both_readers_and_plots(robot, tmp_path):
    from PIL import Image, ImageStat

    bag = tmp_path / "run"
    rec = start_record(robot, bag)
    wait_recording(rec)
    start = move_and_back(robot)
    rec.send_signal(signal.SIGINT)  # Ctrl-C: the bag is finalised
    stdout, stderr = rec.communicate(timeout=30)
    assert rec.returncode == 0, stderr
    assert "recorded" in stdout and "/joint_states" in stdout
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "run.mcap"]
    meta = (bag / "metadata.yaml").read_text()
    assert "storage_identifier: mcap" in meta and "version: 9" in meta

    types, by_rosbags = read_with_rosbags(bag)
    for topic, msgtype in TOPICS.items():
        assert types.get(topic) == msgtype, (topic, types)
    by_mcap = read_with_mcap(bag / "run.mcap")
    assert {t: len(v) for t, v in by_mcap.items()} == {t: len(v) for t, v in
                                                        by_rosbags.items()}
    assert_monotonic(by_rosbags)
    assert_monotonic(by_mcap)

    js = [msg for _, msg in by_mcap["/joint_states"]]
    assert list(js[0].name) == [f"joint{i}" for i in range(6)]
    assert len(js[0].position) == 6 and js[0].header.stamp.sec > 0
    moved = max(abs(m.position[0] - start[0]) for m in js)
    assert 0.2 < moved < 0.3  # the move is in the bag
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in js]
    assert stamps == sorted(stamps)
    state = by_rosbags["/arm_controller/controller_state"][0][1]
    assert list(state.joint_names) == list(js[0].name)
    assert len(state.reference.positions) == len(state.feedback.positions) == 6
    assert "<robot" in by_mcap["/robot_description"][0][1].data
    static = by_mcap["/tf_static"][0][1].transforms
    assert static and all(t.header.frame_id and t.child_frame_id for t in static)
    frames = {t.child_frame_id for _, msg in by_mcap["/tf"] for t in msg.transforms}
    assert frames >= {"link1", "link6"} or len(frames) >= 6, frames
    names = {s.name for _, msg in by_mcap["/diagnostics"] for s in msg.status}
    assert {"rt_driver: loop", "rt_driver: robot state"} <= names
    assert all(s.hardware_id == robot.robot for _, msg in by_mcap["/diagnostics"]
               for s in msg.status)
    logs = [msg for _, msg in by_mcap["/rosout"]]
    assert logs and all(lg.level in (10, 20, 30, 40, 50) and lg.name for lg in logs)

    png = tmp_path / "run.png"
    r = run_plem("plot", str(bag), "--out", str(png))
    assert r.returncode == 0, r.stderr
    for title in ("joint0: commanded vs actual", "tracking error", "RT period jitter"):
        assert title in r.stdout
    with Image.open(png) as img:
        assert ImageStat.Stat(img.convert("L")).stddev[0] > 5  # not blank


def test_sigterm_finalises_and_sigkill_is_recovered_by_reindex(robot, tmp_path):
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    term = start_record(robot, tmp_path / "term")
    wait_recording(term)
    kill = start_record(robot, tmp_path / "kill")
    wait_recording(kill)
    mcap_file = tmp_path / "kill" / "kill.mcap"
    size0 = mcap_file.stat().st_size
    # two flushes after the first: joint states on disk before the kill
    wait_for(lambda: mcap_file.stat().st_size > size0 + 4000, timeout=30,
             what="the recording's chunks on disk")
    term.send_signal(signal.SIGTERM)
    kill.send_signal(signal.SIGKILL)
    assert term.wait(30) == 0 and kill.wait(30) == -signal.SIGKILL
    assert (tmp_path / "term" / "metadata.yaml").exists()
    assert read_with_rosbags(tmp_path / "term")[1]["/joint_states"]

    assert not (tmp_path / "kill" / "metadata.yaml").exists()
    r = run_plem("plot", str(tmp_path / "kill"), "--out", str(tmp_path / "k.png"))
    assert r.returncode == 1 and "plem reindex" in r.stderr and "Traceback" not in r.stderr
    # what the killed file holds, read independently before the recovery
    readable = 0
    with open(mcap_file, "rb") as f:
        try:
            for schema, channel, message in NonSeekingReader(f).iter_messages(
                    log_time_order=False):
                readable += channel.topic == "/joint_states"
        except (McapError, EOFError):
            pass
    assert readable > 0
    r = run_plem("reindex", str(tmp_path / "kill"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "kill.crashed" / "kill.mcap").exists()  # the original, untouched
    types, by_rosbags = read_with_rosbags(tmp_path / "kill")
    by_mcap = read_with_mcap(tmp_path / "kill" / "kill.mcap")
    assert len(by_rosbags["/joint_states"]) == len(by_mcap["/joint_states"]) == readable
    assert_monotonic(by_rosbags)
    r = run_plem("reindex", str(tmp_path / "kill"))  # finalised now: nothing to do
    assert r.returncode == 1 and "needs no reindex" in r.stderr


def test_play_a_bag_and_a_jsonl_recording(robot, tmp_path):
    bag = tmp_path / "wave"
    rec = start_record(robot, bag)
    wait_recording(rec)
    start = move_and_back(robot, delta=-0.3)
    rec.send_signal(signal.SIGINT)
    assert rec.wait(30) == 0
    _, by_topic = read_with_rosbags(bag)
    lowest = min(msg.position[1] for _, msg in by_topic["/joint_states"])

    # BRAKED: refused, with what to do
    r = plem(robot, "play", str(bag))
    assert r.returncode == 1 and "TRAJECTORY" in r.stderr and "Traceback" not in r.stderr

    with RobotClient(robot.robot, connect=[robot.endpoint]) as client:
        trajectory_mode(client)
        seen = []
        sub = client.bus.session.declare_subscriber(
            f"plem/{robot.robot}/joint_states",
            lambda s: seen.append(json.loads(s.payload.to_bytes())["position"][1]))
        r = plem(robot, "play", str(bag), timeout=120)
        sub.undeclare()
        assert r.returncode == 0, r.stdout + r.stderr
        assert "SUCCESSFUL" in r.stdout
        # the arm went where the recording went (through the controller), and is back:
        # within 0.02 rad of its extreme (a 0.3 rad move; the tracking error at the played
        # speed was 0.009 rad on a quiet machine, 0.0106 in a slow full run)
        assert min(seen) == pytest.approx(lowest, abs=0.02)
        end = client.joint_state().position
        assert end == pytest.approx(start, abs=1e-3)

        # a JSONL recording (the format before 0.1) plays the same way
        jsonl = tmp_path / "old.jsonl"
        lines = [json.dumps({"kind": "header", "robot": robot.robot, "version": 1})]
        for t, msg in by_topic["/joint_states"]:
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            lines.append(json.dumps({"kind": "joint_states", "t": t / 1e9, "msg": {
                "stamp": stamp, "name": list(msg.name), "position": msg.position.tolist(),
                "velocity": msg.velocity.tolist(), "effort": msg.effort.tolist()}}))
        jsonl.write_text("\n".join(lines) + "\n")
        r = plem(robot, "play", str(jsonl), timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr
        brake(client, "the arm braked after the replay")


def test_a_recorded_bag_replays_as_a_policy(robot, tmp_path):
    """The replay policy reads the bag `plem record` wrote (one recording format): its
    actions are the recorded joint states at the times they are for."""
    import numpy as np

    from plem_runtime.ai.policies import PolicyContext, ReplayPolicy
    from plem_runtime.bus import messages as m
    from plem_runtime.plan import JointPlan

    bag = tmp_path / "wave"
    rec = start_record(robot, bag)
    wait_recording(rec)
    start = move_and_back(robot, delta=0.2)
    rec.send_signal(signal.SIGINT)
    assert rec.wait(30) == 0
    _, by_topic = read_with_rosbags(bag)
    msgs = [msg for _, msg in by_topic["/joint_states"]]
    stamps = np.array([s.header.stamp.sec + s.header.stamp.nanosec * 1e-9 for s in msgs])
    positions = np.array([s.position for s in msgs])
    names = list(msgs[0].name)

    joints = [JointPlan(name=n, type="revolute", min_position=None, max_position=None,
                        max_velocity=1.0, max_acceleration=1.0, max_jerk=1.0)
              for n in reversed(names)]  # in another order than the bag's
    policy = ReplayPolicy({"file": str(bag), "chunk_size": len(msgs)},
                          PolicyContext(robot.robot, joints))
    assert policy.metadata["duration"] == pytest.approx(stamps[-1] - stamps[0])
    chunk = policy.infer(m.Observation(stamp=100.0, joint_names=names[::-1],
                                       positions=list(start[::-1]), velocities=[0.0] * 6,
                                       efforts=[0.0] * 6))
    assert chunk.joint_names == names[::-1]
    t = np.minimum(policy.dt * np.arange(1, len(msgs) + 1), stamps[-1] - stamps[0])
    once = np.concatenate([[True], np.diff(stamps) > 0])  # a state published twice: once
    stamps, positions = stamps[once], positions[once]
    want = np.stack([np.interp(t, stamps - stamps[0], positions[:, j])
                     for j in range(len(names))], axis=1)[:, ::-1]
    assert np.allclose(chunk.positions, want, atol=1e-9)
    moved = max(abs(row[-1] - start[0]) for row in chunk.positions)
    assert 0.15 < moved < 0.25  # the recorded move is in the replay


def test_recording_errors_say_what_to_fix(robot, tmp_path):
    out = tmp_path / "none"
    r = plem(robot, "record", "nosuchrobot", "--out", str(out), "--duration", "0.5")
    assert r.returncode == 1 and "Nothing recorded" in r.stderr and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == []  # nothing half-written left behind
    r = plem(robot, "record", "a*b", "--out", str(out), "--duration", "0.5")
    assert r.returncode == 2 and "is not a valid name" in r.stderr  # a wildcard names no robot
    r = plem(robot, "record", robot.robot, "--out", str(tmp_path / "x.jsonl"))
    assert r.returncode == 2 and "rosbag2 folder" in r.stderr
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("mine")
    r = plem(robot, "record", robot.robot, "--out", str(taken), "--duration", "0.5")
    assert r.returncode == 1 and "exists already" in r.stderr and "Traceback" not in r.stderr
    assert (taken / "keep.txt").read_text() == "mine"  # never overwritten

    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "metadata.yaml").write_text("rosbag2_bagfile_information: [not, a, bag]\n")
    r = run_plem("plot", str(bad), "--out", str(tmp_path / "x.png"))
    assert r.returncode == 1 and "Cannot read the recording" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "x.png").exists()
    r = run_plem("reindex", str(tmp_path / "nothing"))
    assert r.returncode == 1 and "No MCAP file" in r.stderr
    from mcap_ros2.writer import Writer as McapWriter  # someone else's MCAP, no metadata.yaml

    foreign = tmp_path / "foreign"
    foreign.mkdir()
    with open(foreign / "foreign.mcap", "wb") as f:
        w = McapWriter(f)
        w.write_message("/bar", w.register_msgdef("foo_msgs/msg/Bar", "int32 a"), {"a": 1},
                        log_time=1, publish_time=1)
        w.finish()
    r = run_plem("reindex", str(foreign))
    assert r.returncode == 1 and "not a plem record bag" in r.stderr
    assert "foo_msgs/msg/Bar" in r.stderr and "Internal error" not in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
    assert (foreign / "foreign.mcap").exists()  # untouched
    jsonl = tmp_path / "bad.jsonl"
    jsonl.write_text("not json\n")
    r = run_plem("plot", str(jsonl), "--out", str(tmp_path / "x.png"))
    assert r.returncode == 1 and "not a plem recording" in r.stderr
    # JSON, but not what `plem record` wrote: named, never an internal error
    jsonl.write_text('{"kind": "header"}\n{"kind": "joint_states", "msg": {"name": []}}\n')
    r = run_plem("plot", str(jsonl), "--out", str(tmp_path / "x.png"))
    assert r.returncode == 1 and "line 2" in r.stderr and "stamp" in r.stderr
    assert "Internal error" not in r.stderr
    r = plem(robot, "play", str(jsonl))
    assert r.returncode == 1 and "Internal error" not in r.stderr


def test_a_record_that_cannot_start_leaves_no_bag_folder(tmp_path, router):
    """The session is opened before the bag folder is made, and a record that ends with
    nothing recorded removes what it made: no rosbag2_<date> folders in the current
    directory (two, each with a 43-byte .mcap, were once left in the checkout)."""
    unreachable = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    r = run_plem("record", "topicsbot", "--connect", unreachable, cwd=tmp_path)
    assert r.returncode == 1 and "Cannot open a Zenoh client session" in r.stderr
    assert "WHAT:" in r.stderr and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == []
    # a router, but no robot: nothing arrives before the end
    r = run_plem("record", "topicsbot", "--connect", router, "--duration", "0.3",
                 cwd=tmp_path)
    assert r.returncode == 1 and "Nothing recorded" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_play_fits_a_recording_into_the_limits_by_speed():
    """plem play's fitting (control.trajectory.fit_speed): speed s scales velocities by s and
    accelerations by s^2, so a recording that rides a limit plays at the speed that leaves
    PLAY_MARGIN of it, and says why; one within the limits plays as asked."""
    from plem_runtime.bus import messages as m
    from plem_runtime.control.trajectory import PLAY_MARGIN, fit_speed, peaks
    from plem_runtime.errors import PlemError
    from plem_runtime.plan import JointPlan

    def limits(v, a):
        return {"j": JointPlan(name="j", type="revolute", min_position=None,
                               max_position=None, max_velocity=v, max_acceleration=a,
                               max_jerk=1e3)}
    points = [m.TrajectoryPoint(positions=[0.5 * (1 - math.cos(math.pi * k / 20)) / 2],
                                time_from_start=0.05 * k) for k in range(1, 21)]
    v, a = peaks(points)
    assert v[0] > 0 and a[0] > 0
    fit, note = fit_speed(points, ["j"], limits(v[0], 100 * a[0]), 1.0)
    assert fit == pytest.approx(PLAY_MARGIN) and "velocity" in note
    fit, note = fit_speed(points, ["j"], limits(100 * v[0], a[0]), 1.0)
    assert fit == pytest.approx(math.sqrt(PLAY_MARGIN)) and "acceleration" in note
    assert fit_speed(points, ["j"], limits(10 * v[0], 100 * a[0]), 0.5) == (0.5, "")
    with pytest.raises(PlemError, match="too fast"):
        fit_speed(points, ["j"], limits(v[0] / 1000, a[0]), 1.0)


def test_a_bag_says_which_robot_it_recorded(tmp_path):
    """plem play finds the robot in the bag's custom data (rosbags keeps it with the
    storage's metadata: the robot's name was read from where it never is, so play asked for
    --robot)."""
    from plem_runtime.recordings.bag_files import BagWriter
    from plem_runtime.recordings.recording import load_recording

    writer = BagWriter(tmp_path / "bag", robot="topicsbot")
    for k in range(3):
        writer.write("/joint_states", "sensor_msgs/msg/JointState", {
            "header": {"stamp": {"sec": 100 + k, "nanosec": 0}}, "name": ["j0"],
            "position": [0.1 * k]}, (100 + k) * 10 ** 9)
    writer.close()
    rec = load_recording(tmp_path / "bag")
    assert rec["header"]["robot"] == "topicsbot"
    assert [r["msg"]["position"] for r in rec["joint_states"]] == [[0.0], [0.1], [0.2]]
