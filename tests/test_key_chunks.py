"""Robot, package and controller names are one chunk of a Zenoh key (issue 28, item 3): a
name outside [A-Za-z0-9_] is a validation finding and a launch error, and the bus, the
client, the shared-memory segment and a standalone node refuse it too."""

import signal
import subprocess
import sys

import pytest

from conftest import Launch, clean_env, free_port, node_pids, run_plem, wait_for
from plem_runtime import key_chunks
from plem_runtime.bus.session import Bus
from plem_runtime.client import RobotClient
from plem_runtime.description.loader import validate
from plem_runtime.errors import IpcError, PlemError
from plem_runtime.rt.shm import SHM_DIR, Segment, segment_name


def user_error(text: str, *fragments: str) -> None:
    assert "WHAT:" in text and "WHY:" in text and "HOW:" in text, text
    assert "Traceback" not in text and "Internal error" not in text, text
    for fragment in fragments:
        assert fragment in text, (fragment, text)


@pytest.mark.parametrize("name,fragment", [
    ("*", "Zenoh wildcard"), ("**", "Zenoh wildcard"), ("a/b", "splits a key"),
    ("a$b", "reserved"), ("a b", "U+0020"), ("a-b", "collide"), ("a.b", "collide"),
    ("", "empty"), ("é", "'é'"), ("x" * 101, "more than 100"),
])
def test_a_bad_name_says_which_character_and_why(name, fragment):
    why = key_chunks.problem(name)
    assert why is not None and fragment in why, why
    with pytest.raises(PlemError) as info:
        key_chunks.check(name, "robot_name:=", how="Use letters, digits and '_'")
    assert fragment in info.value.why


@pytest.mark.parametrize("name", ["wim", "indy7_v2", "T1", "_", "0", "x" * 100])
def test_a_good_name_passes(name):
    assert key_chunks.problem(name) is None
    assert key_chunks.check(name, "robot_name:=", how="") == name


@pytest.mark.parametrize("name,fragment", [
    ("*", "'*' (at position 1)"), ("a$b", "'$' (at position 2)"), ("a/b", "'/'"),
])
def test_plem_launch_refuses_a_robot_name_that_is_no_key_chunk(tmp_path, name, fragment):
    """robot_name:=* came up, and a client of another robot name moved it; a$b was an
    internal error. Now the real plem-launch exits at once, starting nothing."""
    with Launch(tmp_path, f"robot_name:={name}", "bridge:=false", "ai_server:=false") as launch:
        wait_for(lambda: launch.proc.poll() is not None, timeout=40,
                 what=lambda: f"plem-launch to refuse robot_name:={name}:\n{launch.text}")
        assert launch.proc.returncode == 2, launch.text
        user_error(launch.text, fragment, "robot_name:=")
    assert not node_pids(str(launch.root))
    assert not (SHM_DIR / "plem__").exists() and not (SHM_DIR / "plem_a_b").exists()


def test_a_package_whose_name_is_no_key_chunk_is_a_finding_and_a_launch_error(
        tmp_path, make_pkg):
    """A package named **_description gave the robot name ** (a wildcard)."""
    pkg = make_pkg()
    xml = pkg / "package.xml"
    xml.write_text(xml.read_text().replace("<name>testbot_description</name>",
                                           "<name>**_description</name>"))
    rep = validate(str(pkg))
    f = next(f for f in rep.findings if f.code == "PLEM112")
    assert f.file == "package.xml" and "'*'" in f.why and "wildcard" in f.why
    proc = run_plem("validate-description", str(pkg))
    assert proc.returncode == 1 and "PLEM112" in proc.stdout, proc.stdout + proc.stderr
    env = clean_env(PLEM_LAUNCH_ROOT=str(tmp_path / "root"))
    proc = subprocess.run([sys.executable, "-m", "plem_runtime.cli.launch_command",
                           f"description_package:={pkg}", "--print"], capture_output=True,
                          text=True, env=env, timeout=60)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    user_error(proc.stderr, "'**_description'")


CONTROLLERS = """controller_manager:
  ros__parameters:
    update_rate: 500
{name}:
  ros__parameters:
    type: joint_trajectory_controller/JointTrajectoryController
    joints: [joint0, joint1, joint2, joint3, joint4, joint5]
"""


@pytest.mark.parametrize("name,fragment", [("arm$x", "'$'"), ('"*"', "'*'")])
def test_a_controller_name_that_is_no_key_chunk_is_a_finding(make_pkg, name, fragment):
    """arm$x validated clean, then crash-looped the controller manager; * was accepted."""
    pkg = make_pkg(files={"config/controllers.yaml": CONTROLLERS.format(name=name)})
    rep = validate(str(pkg))
    f = next((f for f in rep.findings if f.code == "PLEM406"), None)
    assert f is not None, [x.code for x in rep.findings]
    assert f.file == "config/controllers.yaml" and f.line == 4 and fragment in f.why
    assert not rep.ok


def test_segment_names_of_distinct_robots_never_collide():
    """a/b, a*b and a_b shared the segment plem_a_b."""
    assert segment_name("a_b") == "plem_a_b"
    for bad in ("a/b", "a*b", "a.b", "a-b", "", "../x"):
        with pytest.raises(IpcError):
            segment_name(bad)
        with pytest.raises(IpcError):
            Segment.create(bad, 6, 1000.0)
        with pytest.raises(IpcError):
            Segment.attach(bad, 6)
    assert not (SHM_DIR / "plem_a_b").exists()


@pytest.mark.parametrize("name", ["*", "a$b", "a/b", "robot/**"])
def test_a_client_with_a_bad_robot_name_gets_a_user_error(router, name):
    """A client named * would have subscribed to and commanded every robot on the router."""
    with pytest.raises(PlemError) as info:
        RobotClient(name, connect=[router])
    assert "is not a valid name" in info.value.title and info.value.how
    with pytest.raises(PlemError):
        Bus.open(name, connect=[router])


def test_a_standalone_node_refuses_a_bad_robot_name(tmp_path):
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "nodes.rt_driver", "--robot", "*",
                             "--connect", f"tcp/127.0.0.1:{port}"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=clean_env())
    try:
        out, _ = proc.communicate(timeout=40)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=20)
    assert proc.returncode != 0, out
    user_error(out, "'*'", "--robot")


@pytest.mark.parametrize("argv", [["monitor", "*", "--once"], ["record", "a/b"],
                                  ["restart", "a$b", "rt_driver"]])
def test_the_cli_tools_refuse_a_bad_robot_name(argv):
    port = free_port()
    proc = run_plem(*argv, "--connect", f"tcp/127.0.0.1:{port}", timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    user_error(proc.stderr, "is not a valid name")


def test_a_wildcard_controller_name_moves_nothing(tmp_path, request):
    """review23: the controller name of a goal (RobotClient's controller=, PlanRequest's
    and AiStartRequest's controller field, sent by any client) was formatted into the goal
    key unchecked: controller '*' or '**' reached every controller of the robot (the first
    reply won, so a dual-arm robot could move one arm while the caller was told the goal
    was refused). A name that is no key chunk is refused before anything is sent."""
    import time

    from plem_runtime.bus import keys, messages as m
    from conftest import robot_name as unique_name, trajectory_mode

    robot_name = unique_name(request)
    with Launch(tmp_path, f"robot_name:={robot_name}", "bridge:=false") as launch:
        launch.ready(timeout=90)
        with RobotClient(robot_name, connect=[launch.endpoint]) as client:
            trajectory_mode(client)
            before = client.joint_state(newer_than=time.time()).position
            for bad in ("*", "**", "arm_controller/x", "a$b"):
                with pytest.raises(PlemError) as info:
                    client.move_to({"joint0": 0.3}, controller=bad)
                assert "is not a valid name" in info.value.title, info.value
            # the planner takes its controller from the request: a raw request, as any
            # client may send it
            reply = client.bus.request(keys.EXECUTE, m.PlanRequest(
                joint_positions={"joint0": 0.3}, controller="*"), timeout=60)
            assert not reply.ok and reply.error_code == "INVALID_CONTROLLER", reply
            assert "'*'" in reply.reason, reply.reason
            ack = client.bus.request(keys.AI_START, m.AiStartRequest(
                policy="hold", controller="**"), timeout=30)
            assert not ack.ok and "'**'" in ack.reason, ack
            time.sleep(1.0)
            after = client.joint_state(newer_than=time.time()).position
            assert after == pytest.approx(before, abs=1e-3), (before, after)
    assert launch.proc.returncode == 0, launch.text
