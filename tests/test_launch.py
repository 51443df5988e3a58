"""`plem-launch` end to end: the real supervisor and nodes as processes on loopback."""

import hashlib
import math
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus
from plem_runtime.client import RobotClient
from plem_runtime.rt.shm import SHM_DIR, segment_name
from conftest import (Collector, Launch, clean_env, component_node, free_port, node_pids,
                      robot_name, run_plem, trajectory_mode, user_component, wait_for,
                      with_plugin)


def gone(launch: Launch, robot: str) -> None:
    """Nothing of the launch is left: no process, no segment."""
    wait_for(lambda: not node_pids(str(launch.root)), timeout=15,
             what=f"the processes of {launch.root} to exit")
    assert not (SHM_DIR / segment_name(robot)).exists()


def states(launch: Launch, robot: str) -> dict[str, str]:
    with Bus.open(robot, connect=[launch.endpoint]) as bus:
        col = Collector(bus.session, keys.key(keys.SUPERVISOR_STATUS, robot))
        wait_for(lambda: col.of(keys.key(keys.SUPERVISOR_STATUS, robot)), timeout=5,
                 what="supervisor status")
        status = col.latest(keys.key(keys.SUPERVISOR_STATUS, robot), m.SupervisorStatus)
        col.close()
    return {c.name: c.state for c in status.components}


def test_default_robot_comes_up_and_goes_away(tmp_path):
    with Launch(tmp_path) as launch:
        launch.ready()
        st = states(launch, "wim")
        assert st["rt_driver"] == st["controller_manager"] == "running"
        assert st["bridge"] in ("running", "unavailable")
        folder = launch.launch_dir()
        for name in ("robot.urdf", "robot.srdf", "controllers.yaml", "plan.json"):
            assert (folder / name).is_file(), name
        plan = json.loads((folder / "plan.json").read_text())
        assert plan["robot_name"] == "wim" and plan["dof"] == 6
        assert "[rt_driver] INFO: RT driver running" in launch.text
        assert (folder / "logs" / "rt_driver.log").read_text().count("RT driver running") == 1
        assert launch.stop(signal.SIGTERM) == 0
    gone(launch, "wim")
    text = launch.text
    # the arm first: the RT driver's category-1 stop begins before anything else stops
    assert text.index("rt_driver: running -> stopping") < \
        text.index("controller_manager: running -> stopping")


@pytest.mark.parametrize("robot_type,dof", [("indy7_v2", 6), ("indy12_v2", 6),
                                            ("indyrp2", 7), ("indyrp2_v2", 7)])
def test_each_builtin_robot(tmp_path, robot_type, dof):
    with Launch(tmp_path, f"robot_type:={robot_type}") as launch:
        launch.ready()
        with RobotClient(robot_type, connect=[launch.endpoint]) as client:
            assert len(client.joint_state().position) == dof
    gone(launch, robot_type)


def tree_digest(path: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(path)).encode() + p.read_bytes())
    return h.hexdigest()


def test_without_srdf_the_planner_is_gated_off(tmp_path, make_pkg):
    pkg = make_pkg(srdf=False)
    with Launch(tmp_path, f"description_package:={pkg}") as launch:
        launch.ready()
        assert "[plem_launch] INFO: SRDF not found - MoveIt will not be started" in launch.text
        assert states(launch, "testbot")["planner"] == "stopped"
    gone(launch, "testbot")
    # with planner:=false nobody asked for MoveIt: nothing to say about it
    quiet = run_plem_launch("--print", f"description_package:={pkg}", "planner:=false",
                            env=clean_env(PLEM_LAUNCH_ROOT=str(tmp_path / "q")))
    assert quiet.returncode == 0, quiet.stderr
    assert "MoveIt will not be started" not in quiet.stdout + quiet.stderr


def test_missing_controllers_yaml_is_generated_and_the_package_untouched(tmp_path, make_pkg):
    pkg = make_pkg()
    before = tree_digest(pkg)
    with Launch(tmp_path, f"description_package:={pkg}") as launch:
        launch.ready()
        generated = launch.launch_dir() / "controllers.yaml"
        assert "arm_controller" in generated.read_text()
        assert "[plem_launch] INFO: Auto-generating controllers.yaml" in launch.text
    assert tree_digest(pkg) == before
    assert not (pkg / "config" / "controllers.yaml").exists()


def test_a_kinematics_solver_that_is_not_installed_stops_the_launch(tmp_path, make_pkg):
    """KDL needs no entry-point scan; any other solver is looked up, and one that is not
    installed is a WHAT/WHY/HOW before anything starts."""
    pkg = make_pkg(files={"config/kinematics.yaml": (
        "arm:\n  kinematics_solver: my_ik/NoSuchPlugin\n  kinematics_solver_timeout: 0.05\n")})
    proc = run_plem_launch("--print", f"description_package:={pkg}",
                           env=clean_env(PLEM_LAUNCH_ROOT=str(tmp_path / "root")))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "Kinematics solver 'my_ik/NoSuchPlugin' (group 'arm') is not installed" in \
        proc.stderr
    assert "kdl_kinematics_plugin/KDLKinematicsPlugin" in proc.stderr  # the installed one
    assert "Traceback" not in proc.stderr


def test_print_starts_nothing(tmp_path):
    env = clean_env(PLEM_LAUNCH_ROOT=str(tmp_path / "root"))
    proc = run_plem_launch("--print", "robot_type:=indyrp2", env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for fragment in ("robot:        indyrp2 (7 DOF", "components:", "rt_driver", "launch dir:",
                     "zenoh:        router listening on tcp/127.0.0.1:7447"):
        assert fragment in proc.stdout
    assert not node_pids("indyrp2")
    assert not (SHM_DIR / segment_name("indyrp2")).exists()


def run_plem_launch(*args, env=None, timeout=60):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "plem_runtime.cli.launch_command", *args],
                          capture_output=True, text=True, env=env or clean_env(),
                          timeout=timeout)


@pytest.mark.parametrize("args,fragment", [
    (["nonsense:=1"], "unknown argument 'nonsense'"),
    (["rate_hz:=5"], "Did you mean 'rate:='"),
    (["rt_driver:=maybe"], "is not auto, true or false"),
    (["bridge:=maybe"], "is not true or false"),
    (["planner:=sometimes"], "is not auto, true or false"),
    (["rate:=0"], "is not a rate"),
    (["only_one_positional"], "No bringup profile named 'only_one_positional'"),
    (["a", "b", "c"], "too many positional arguments"),
    (["policy_host"], "needs zenoh_connect:="),
    (["--frobnicate"], "unknown option"),
    (["description_package:=no_such_description"], "Package 'no_such_description' not found"),
    (["rt_driver:=false"], "needs the RT driver on this host"),
])
def test_bad_arguments_start_nothing(tmp_path, args, fragment):
    env = clean_env(PLEM_LAUNCH_ROOT=str(tmp_path / "root"))
    proc = run_plem_launch(*args, env=env)
    assert proc.returncode in (1, 2), proc.stdout
    assert fragment in proc.stderr + proc.stdout
    assert "WHAT:" in proc.stderr and "HOW:" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not node_pids(str(tmp_path))


def test_a_broken_package_starts_nothing(tmp_path, make_pkg):
    pkg = make_pkg(drop=("config/joint_limits.yaml",))
    env = clean_env(PLEM_LAUNCH_ROOT=str(tmp_path / "root"))
    proc = run_plem_launch(f"description_package:={pkg}", env=env)
    assert proc.returncode == 1 and "No config/joint_limits.yaml" in proc.stderr
    assert not (tmp_path / "root").exists() or not list((tmp_path / "root").iterdir())


def test_planner_true_without_srdf_is_an_error(tmp_path, make_pkg):
    pkg = make_pkg(srdf=False)
    proc = run_plem_launch(f"description_package:={pkg}", "planner:=true",
                           env=clean_env(PLEM_LAUNCH_ROOT=str(tmp_path)))
    assert proc.returncode == 1 and "planner:=true but the package has no SRDF" in proc.stderr


def test_switches(tmp_path):
    with Launch(tmp_path, "controller_manager:=false", "planner:=false", "bridge:=false",
                "ai_server:=false", "robot_state_publisher:=false") as launch:
        launch.ready()
        st = states(launch, "wim")
        assert st == {"rt_driver": "running", "controller_manager": "stopped",
                      "planner": "stopped", "robot_state_publisher": "stopped",
                      "bridge": "stopped", "ai_server": "stopped", "camera": "stopped"}
        assert "controller_manager:=false" in launch.text


def test_sigkill_of_a_component_restarts_it(tmp_path):
    with Launch(tmp_path) as launch:
        launch.ready()
        with Bus.open("wim", connect=[launch.endpoint]) as bus:
            pid = next(p for p in node_pids(str(launch.root)) if "controller_manager" in
                       Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace"))
            os.kill(pid, signal.SIGKILL)
            launch.wait_line("controller_manager: running -> backoff (killed by SIGKILL")
            launch.wait_line("controller_manager: starting -> running", timeout=30)
            wait_for(lambda: any(r.ok for r in bus.session.liveliness().get(
                "plem/wim/alive/controller_manager/*", timeout=1)), what="the token back")
        st = states(launch, "wim")
        assert st["controller_manager"] == "running"


def test_sigstop_hang_is_detected_and_restarted(tmp_path):
    with Launch(tmp_path) as launch:
        launch.ready()
        pid = next(p for p in node_pids(str(launch.root)) if "controller_manager" in
                   Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace"))
        running = "controller_manager: starting -> running"
        assert launch.text.count(running) == 1, launch.text  # its first start
        os.kill(pid, signal.SIGSTOP)
        launch.wait_line("vanished while the process lives", timeout=20)
        # running again: a second start, not the first start's line
        wait_for(lambda: launch.text.count(running) >= 2, timeout=30,
                 what=lambda: f"the controller manager running again:\n{launch.text}")
        assert launch.proc.poll() is None, launch.text


#: A component of a user's own that crashes as it starts (an exception, not a user error: a
#: restart may clear it, as a vendor SDK's lost connection).
CRASHER = component_node("crasher", before="raise RuntimeError('the vendor SDK lost its link')")

CRASH_LOOP = '''
from plem_runtime.launch import Bringup, Component
from plem_runtime.launch.bringups import registry

def generate_bringup():
    crasher = Component("crasher", node="my_crasher", summary="crashes as it starts",
                        restart={"max_restarts": 2, "backoff_initial": 0.1})
    return Bringup(description_package="wim_description", rt_driver=False,
                   controller_manager=False, planner=False, robot_state_publisher=False,
                   bridge=False, ai_server=False, components=(*registry(), crasher))
'''


def test_a_crash_loop_backs_off_and_ends_failed(tmp_path):
    launch_file, env = user_component(tmp_path, "my_crasher", CRASHER, CRASH_LOOP)
    with Launch(tmp_path, str(launch_file), env=env) as launch:
        launch.wait_line("crasher: backoff -> starting")
        launch.wait_line("restart 2 in 0.2 s")
        launch.wait_line("2 restarts within 60 s, giving up")
        assert launch.proc.wait(30) == 1
        assert "RuntimeError: the vendor SDK lost its link" in launch.text


NO_BACKEND = '''
from plem_runtime.launch import Bringup

def generate_bringup():
    return Bringup(description_package="wim_description", controller_manager=False,
                   bridge=False, ai_server=False,
                   parameters={"rt_driver": {"backend": "no_such_backend"}},
                   restart={"rt_driver": {"max_restarts": 2, "backoff_initial": 0.1}})
'''


def test_a_configuration_error_fails_at_once_and_is_said_once(tmp_path, make_pkg):
    """A backend plugin that is not installed is not restarted into (issue 28, item 14)."""
    pkg = make_pkg(files={"launch/crash.launch.py": NO_BACKEND})
    with Launch(tmp_path, str(pkg), "crash.launch.py") as launch:
        assert launch.proc.wait(30) == 78, launch.text
        launch._reader.join(5)
        assert launch.text.count("robot backend plugin 'no_such_backend' is not installed") \
            == 1, launch.text
        assert "rt_driver: starting -> failed (exited with code 78" in launch.text
        assert "backoff" not in launch.text


HOOKED = '''
from plem_runtime.launch import Bringup

def on_ready(robot):
    robot.set_mode("TRAJECTORY")

def generate_bringup():
    return Bringup(description_package="testbot_description", bridge=False, ai_server=False,
                   parameters={"rt_driver": {"joint_states_hz": 50}}, on_ready=on_ready)
'''


def test_a_launch_file_with_its_hook_and_command_line_overrides(tmp_path, make_pkg):
    pkg = make_pkg(files={"launch/bringup.launch.py": HOOKED})
    env = {"PLEM_PACKAGE_PATH": str(pkg.parent)}
    with Launch(tmp_path, "testbot_description", "bringup.launch.py", "rate:=500",
                env=env) as launch:
        launch.ready()
        launch.wait_line("on_ready hook finished")
        plan = json.loads((launch.launch_dir() / "plan.json").read_text())
        assert plan["components"]["rt_driver"]["params"] == {"joint_states_hz": 50,
                                                             "rate": 500.0}
        with RobotClient("testbot", connect=[launch.endpoint]) as client:
            assert client.robot_state().mode is m.RobotMode.TRAJECTORY


def test_the_scaffolds_launch_file_runs(tmp_path):
    proc = run_plem("create-description", "--name", "scaffbot", "--dof", "7", "--output",
                    str(tmp_path / "ws"))
    assert proc.returncode == 0
    env = {"PLEM_PACKAGE_PATH": str(tmp_path / "ws")}
    with Launch(tmp_path, "scaffbot_description", "bringup.launch.py", env=env) as launch:
        launch.ready()
        assert "ai_server:=false" in launch.text


def test_sigkill_of_the_supervisor_takes_the_children(tmp_path):
    launch = Launch(tmp_path)
    launch.ready()
    assert node_pids(str(launch.root))
    launch.stop(signal.SIGKILL)
    gone(launch, "wim")


def test_two_robots_on_one_host(tmp_path, make_pkg):
    # each its own bridge port: the second bridge cannot listen on the first one's (it used
    # to count itself ready by connecting to it)
    with Launch(tmp_path, "robot_name:=left", f"bridge_port:={free_port()}") as a, \
            Launch(tmp_path, "robot_name:=right", "robot_type:=indyrp2",
                   f"bridge_port:={free_port()}") as b:
        a.ready()
        b.ready()
        assert (SHM_DIR / segment_name("left")).exists()
        assert (SHM_DIR / segment_name("right")).exists()
        with RobotClient("right", connect=[b.endpoint]) as client:
            assert len(client.joint_state().position) == 7
    gone(a, "left")
    gone(b, "right")


def test_second_host_joins_the_robots_router(tmp_path):
    with Launch(tmp_path) as robot_pc:
        robot_pc.ready()
        with Launch(tmp_path, "rt_driver:=false", "controller_manager:=false",
                    "planner:=false", "bridge:=false",
                    f"zenoh_connect:={robot_pc.endpoint}") as gpu_box:
            gpu_box.ready()
            # a client of the second host's router sees the robot on the first
            with RobotClient("wim", connect=[gpu_box.endpoint]) as client:
                assert len(client.joint_state().position) == 6
                assert client.list_controllers()[0].name == "arm_controller"


class NotifySocket:
    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[tuple[float, str]] = []

    def drain(self) -> list[tuple[float, str]]:
        try:
            while True:
                self.messages.append((time.monotonic(), self.sock.recv(4096).decode()))
        except socket.timeout:
            pass
        return self.messages


def test_sd_notify_ready_status_and_watchdog(tmp_path):
    notify = NotifySocket(tmp_path / "notify.sock")
    env = {"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "1000000"}
    with Launch(tmp_path, env=env) as launch:
        launch.ready()
        wait_for(lambda: any("READY=1" in msg for _, msg in notify.drain()), timeout=10,
                 what="READY=1")
        wait_for(lambda: sum("WATCHDOG=1" in msg for _, msg in notify.drain()) >= 7,
                 timeout=20, what="watchdog pings")
    pings = [t for t, msg in notify.drain() if msg == "WATCHDOG=1"]
    # every half WATCHDOG_USEC (0.5 s): the mean of six gaps as a ratio of it (one late
    # wake-up of a busy machine moves it little; pinging at the watchdog's own interval
    # or at every loop pass would not pass)
    mean = (pings[6] - pings[0]) / 6
    assert 0.6 < mean / 0.5 < 1.5, [b - a for a, b in zip(pings, pings[1:])]
    ready = next(msg for _, msg in notify.messages if "READY=1" in msg)
    assert "STATUS=" in ready


#: The stall a test gives the RT driver (SIGSTOP, then SIGCONT), and the longest that still
#: counts as short: within the controller's driver timeout (shm_interface.DRIVER_TIMEOUT,
#: 0.1 s) with a margin. A loaded machine may hold the test up between the two signals; such a
#: stall is too long to test the claim, and is tried again on a new move.
STALL, SHORT_STALL, STALL_TRIES = 0.04, 0.09, 5


def test_a_short_stall_of_the_rt_driver_mid_move_is_no_fault(tmp_path):
    """This VM stalls (issue 4); a stall of the RT driver shorter than the
    controller's driver timeout, while the arm moves fast, must not read as an encoder jump:
    the arm moved for the whole stall. The move goes on and the robot stays in TRAJECTORY.
    Every stall is no fault; the move's success is checked on a stall that was short (each
    try a new move, back and forth; no short stall in STALL_TRIES fails the test)."""
    from plem_runtime.client import RobotClient

    with Launch(tmp_path, "bridge:=false", "ai_server:=false", "planner:=false") as launch:
        launch.ready()
        pid = next(p for p in node_pids(str(launch.root)) if "rt_driver" in
                   Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace"))
        stalls = []
        with RobotClient("wim", connect=[launch.endpoint]) as client:
            for attempt in range(STALL_TRIES):
                trajectory_mode(client)
                start = client.joint_state().position
                way = 1 if attempt % 2 == 0 else -1  # back and forth: within the limits
                goal = client.move_to([start[0] + way * 2.5] + list(start[1:]))
                wait_for(lambda: abs(client.joint_state().velocity[0]) > 1.5,
                         what="joint0 moving fast")
                stopped = time.monotonic()
                os.kill(pid, signal.SIGSTOP)
                try:
                    time.sleep(STALL)  # the stimulus: a stall (not a wait on a condition)
                finally:
                    os.kill(pid, signal.SIGCONT)
                stalls.append(time.monotonic() - stopped)
                result = goal.result(timeout=30)
                state = client.robot_state(newer_than=time.time())
                assert state.fault is m.FaultCode.NONE, (stalls, state, result, launch.text)
                if stalls[-1] < SHORT_STALL:  # within the driver timeout: no hiccup
                    assert result.error_code == 0, (stalls, result)
                    assert state.mode is m.RobotMode.TRAJECTORY, (stalls, state)
                    break
            else:
                raise AssertionError(f"no stall of the RT driver was short: {stalls}")


def _mock(make_pkg, plugin="mock_components/GenericSystem"):
    return with_plugin(make_pkg(), plugin)


def test_mock_hardware_moves_and_joint_states_show_it(tmp_path, make_pkg):
    """One source of truth: with ros2_control's mock hardware the RT driver stays off (auto),
    the controller manager publishes joint_states from the mock's state interfaces, and a
    goal succeeds when that measured state is at the goal."""
    pkg = _mock(make_pkg)
    with Launch(tmp_path, f"description_package:={pkg}", "planner:=false", "bridge:=false",
                "ai_server:=false") as launch:
        launch.ready()
        assert "rt_driver           off            (rt_driver:=auto and the hardware plugin " \
               "is mock_components/GenericSystem" in launch.text
        with RobotClient("testbot", connect=[launch.endpoint]) as client:
            before = client.joint_state()
            names = before.name
            h = client.move_to({names[1]: 0.4})
            assert h.accepted, h.reason
            moving = wait_for(lambda: (s := client.joint_state()) and
                              0.01 < s.position[1] < 0.39 and s, timeout=20,
                              what="joint_states between start and goal")
            assert moving.velocity[1] > 0
            result = h.result(timeout=30)
            assert result.status is m.GoalStatus.SUCCEEDED, result
            after = client.joint_state(newer_than=time.time())
            assert abs(after.position[1] - 0.4) < 0.01
            assert after.position[0] == pytest.approx(before.position[0], abs=1e-9)
    assert launch.proc.returncode == 0, launch.text


def test_rt_driver_true_with_mock_hardware_is_refused(tmp_path, make_pkg):
    pkg = _mock(make_pkg)
    proc = run_plem_launch(f"description_package:={pkg}", "rt_driver:=true",
                           env=clean_env(PLEM_LAUNCH_ROOT=str(tmp_path)))
    assert proc.returncode == 1
    assert "rt_driver:=true but no <ros2_control> block uses the RT driver" in proc.stderr
    assert "two components would publish joint_states" in proc.stderr


def test_use_mock_hardware_simulates_a_vendor_plugin(tmp_path, make_pkg):
    """UR's use_mock_hardware:=true (and the older use_fake_hardware): a package whose plugin
    is not installed validates and runs on the RT driver's simulated arm, never silently."""
    pkg = _mock(make_pkg, "vendor_driver/VendorHardwareInterface")
    plain = run_plem("validate-description", str(pkg))
    assert plain.returncode == 1 and "PLEM206" in plain.stdout
    mocked = run_plem("validate-description", str(pkg), "use_fake_hardware:=true")
    assert mocked.returncode == 0, mocked.stdout
    assert "vendor_driver/VendorHardwareInterface) runs on the RT driver's simulated arm" \
        in mocked.stdout
    printed = run_plem_launch("--print", f"description_package:={pkg}",
                              "use_mock_hardware:=true",
                              env=clean_env(PLEM_LAUNCH_ROOT=str(tmp_path / "p")))
    assert printed.returncode == 0, printed.stderr
    assert "simulation:   use_mock_hardware:=true: ros2_control 'testbot_hardware': " \
           "vendor_driver/VendorHardwareInterface replaced by hardware/HardwareInterface" \
        in printed.stdout
    assert "rt_driver           start" in printed.stdout
    with Launch(tmp_path, f"description_package:={pkg}", "use_mock_hardware:=true",
                "planner:=false", "bridge:=false", "ai_server:=false") as launch:
        launch.ready()
        assert "WARNING: use_mock_hardware:=true: ros2_control 'testbot_hardware'" in launch.text
        with RobotClient("testbot", connect=[launch.endpoint]) as client:
            status_key = keys.key(keys.SUPERVISOR_STATUS, "testbot")
            status = Collector(client.bus.session, status_key)
            trajectory_mode(client)
            names = client.joint_state().name
            h = client.move_to({names[0]: 0.3})
            assert h.accepted, h.reason
            assert h.result(timeout=30).status is m.GoalStatus.SUCCEEDED
            assert abs(client.joint_state(newer_than=time.time()).position[0] - 0.3) < 0.01
            latest = wait_for(lambda: status.latest(status_key, m.SupervisorStatus),
                              what="a supervisor status")
            assert latest.simulated and "vendor_driver/VendorHardwareInterface" in \
                latest.simulated[0]


def test_continuous_joint_crosses_pi_the_short_way_on_real_processes(tmp_path, make_pkg):
    """RT driver, controller manager, JTC: a continuous joint moved from 3.0 to -3.0 goes
    +0.283 rad. joint_states is unwrapped (the hardware's multi-turn position, as
    ros2_control passes it on): it reads 3.283 at the goal, never anything below 3.0."""
    from conftest import make_continuous

    pkg = make_continuous(make_pkg())
    with Launch(tmp_path, f"description_package:={pkg}", "planner:=false", "bridge:=false",
                "ai_server:=false") as launch:
        launch.ready()
        with RobotClient("testbot", connect=[launch.endpoint]) as client:
            trajectory_mode(client)
            i = client.joint_state().name.index("joint5")
            first = client.move_to({"joint5": 3.0})
            assert first.accepted and first.result(timeout=60).status is \
                m.GoalStatus.SUCCEEDED
            js_key = keys.key(keys.JOINT_STATES, "testbot")
            states = Collector(client.bus.session, js_key)
            second = client.move_to({"joint5": -3.0})
            assert second.accepted, second.reason
            result = second.result(timeout=30)
            states.close()
            seen = [m.decode(raw, m.JointState).position[i] for _, _, raw in states.of(js_key)]
            assert result.status is m.GoalStatus.SUCCEEDED, result
            assert seen and min(seen) > 3.0 - 0.01, min(seen)
            end = client.joint_state(newer_than=time.time()).position[i]
            assert end == pytest.approx(2 * math.pi - 3.0, abs=0.01)
    assert launch.proc.returncode == 0, launch.text


def test_start_ordered_waits_for_dependencies_and_parallel_does_not(tmp_path):
    with Launch(tmp_path, "start:=ordered", "bridge:=false", "ai_server:=false",
                "planner:=false") as launch:
        launch.ready(60)
        text = launch.text
        assert "controller_manager: stopped -> starting (dependencies running)" in text
        assert text.index("rt_driver: starting -> running") < \
            text.index("controller_manager: stopped -> starting")
    with Launch(tmp_path, "bridge:=false", "ai_server:=false", "planner:=false") as launch:
        launch.ready(60)
        text = launch.text  # parallel: the controller manager does not wait for the token
        assert "controller_manager: stopped -> starting (launch)" in text
        assert text.index("controller_manager: stopped -> starting") < \
            text.index("rt_driver: starting -> running")
    r = subprocess.run([sys.executable, "-m", "plem_runtime.cli.launch_command", "--print",
                        "start:=sometimes"], capture_output=True, text=True, env=clean_env())
    assert r.returncode == 2 and "start:=parallel|ordered" in r.stderr


def test_ctrl_c_while_the_components_start_is_a_clean_stop(tmp_path):
    """A SIGINT right after the components were spawned, while they import (start:=parallel
    spawns them all at once): every one stops, quietly, and the launch exits 0."""
    with Launch(tmp_path, "bridge:=false", "ai_server:=false") as launch:
        launch.wait_line("planner: started, pid")
        code = launch.stop(signal.SIGINT)
    assert code == 0, launch.text
    assert "Traceback" not in launch.text and "KeyboardInterrupt" not in launch.text
    assert not node_pids(str(launch.root))


def test_ctrl_c_stops_the_arm_first_whatever_else_hangs(tmp_path, request):
    """The components stopped one after another in reverse order, and the arm last: with a
    hung AI server (SIGSTOP: it ignores SIGINT and SIGTERM until SIGKILL, 2 x stop_timeout
    later) the arm was still moving 10 s after Ctrl-C. Now the supervisor tells the RT
    driver first, and the others stop in parallel: the arm is at rest within the RT
    driver's stop_time_bound of the signal. (The bound is the safety promise under test,
    not a speed target; the margin covers a loaded machine's late cycles.)"""
    from plem_runtime.client import RobotClient
    from plem_runtime.launch.description_to_plan import joints_from
    from plem_runtime.description.loader import load
    from plem_runtime.rt.modes import STOPPED_VELOCITY
    from plem_runtime.rt.safety import stop_time_bound

    robot = robot_name(request)
    bound = stop_time_bound(joints_from(load("wim_description")[0]))
    with Launch(tmp_path, f"robot_name:={robot}", "bridge:=false") as launch:
        launch.ready()
        hung = next(p for p in node_pids(str(launch.root)) if "ai_server" in
                    Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace"))
        with Bus.open(robot, connect=[launch.endpoint]) as bus, \
                RobotClient(robot, connect=[launch.endpoint]) as client:
            col = Collector(bus.session, keys.key(keys.JOINT_STATES, robot))
            trajectory_mode(client)
            start = client.joint_state().position
            names = [f"joint{i}" for i in range(6)]
            # 30 s of joint0 swinging 2 rad at up to 1.6 rad/s: it moves when the signal comes
            rows = [([start[0] + 1 - math.cos(math.pi * k / 20)] + list(start[1:]), 1 + k / 10)
                    for k in range(301)]  # ends at a turning point, at rest
            goal = client.follow_joint_trajectory(names, rows)
            assert goal.accepted, goal.reason
            wait_for(lambda: abs(client.joint_state().velocity[0]) > 0.5,
                     what="joint0 moving")
            os.kill(hung, signal.SIGSTOP)
            signalled = time.time()
            launch.proc.send_signal(signal.SIGINT)
            launch.wait_line("rt_driver: stopping -> stopped", timeout=30)
            states = [m.decode(b, m.JointState) for _, _, b in
                      col.of(keys.key(keys.JOINT_STATES, robot))]
            col.close()
        before = [s for s in states if s.stamp <= signalled]
        assert abs(before[-1].velocity[0]) > 0.3, "the arm was not moving at the signal"
        # at rest: under the stopped velocity (the brakes go on there, not at speed)
        assert max(map(abs, states[-1].velocity)) < STOPPED_VELOCITY, "braked at speed"
        moving = [s.stamp for s in states if max(map(abs, s.velocity)) >= STOPPED_VELOCITY]
        assert moving[-1] - signalled < bound + 0.5, \
            f"moving {moving[-1] - signalled:.2f} s after SIGINT (bound {bound:.2f} s)"
        assert launch.proc.wait(60) in (0, 1)


FORCED_EXIT = """
import sys, threading, time
import plem_runtime.launch.node_runtime as nr
nr.SHUTDOWN_GRACE = 0.2
ctx = nr.NodeContext(name="slow_stop", plan=None, stop=threading.Event(), log=None)
ctx.shutdown_grace = 5.0  # what the RT driver sets: its category-1 stop takes this long
nr._shutdown_guard(ctx)
ctx.stop.set()
time.sleep(1.0)  # the stop in progress, longer than SHUTDOWN_GRACE
sys.exit(0)
"""


def test_a_nodes_forced_exit_waits_out_its_own_stop():
    """SHUTDOWN_GRACE (10 s, then os._exit, which skips the brakes) ignored the RT driver's
    stop_time_bound: a slow arm's category-1 stop was cut short. The node's own grace wins."""
    proc = subprocess.run([sys.executable, "-c", FORCED_EXIT], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "forcing it out" not in proc.stderr


HANGING_BACKEND = '''
"""The simulated arm, whose write_command from the RT loop blocks in C once the file HANG
exists (a vendor SDK waiting on its own lock: Python's signal handlers never run meanwhile),
and which records a write with the brakes on from any other thread (the forced exit's last
resort) in the file BRAKES, then hangs too (the SDK serialises its calls)."""
import ctypes
import os
import threading
import time

from plem_runtime.rt.backends.sim import SimulatedArm

HERE = os.path.dirname(os.path.abspath(__file__))
LIBC = ctypes.CDLL(None)
MUTEX = ctypes.create_string_buffer(64)  # PTHREAD_MUTEX_INITIALIZER is all zeros


class Hanging(SimulatedArm):
    def write_command(self, position, hold):
        if threading.current_thread() is threading.main_thread():
            if os.path.exists(os.path.join(HERE, "HANG")):
                LIBC.pthread_mutex_lock(MUTEX)
                LIBC.pthread_mutex_lock(MUTEX)  # never returns
        elif hold:
            with open(os.path.join(HERE, "BRAKES"), "a") as f:
                f.write("on\\n")
            while True:
                time.sleep(0.05)
        super().write_command(position, hold)
'''

HANGING_LAUNCH = '''
from plem_runtime.launch import Bringup

def generate_bringup():
    return Bringup(description_package="wim_description", controller_manager=False,
                   planner=False, bridge=False, ai_server=False,
                   parameters={"rt_driver": {"backend": "hanging_test_backend"}})
'''


def backend_plugin(tmp_path: Path, module: str, cls: str, source: str) -> tuple[Path, str]:
    """An RT backend of a test's own, registered under plem.backends in a site folder of
    its own: (the folder, the PYTHONPATH that adds it)."""
    site = tmp_path / "site"
    dist = site / f"{module}-0.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module.replace('_', '-')}"
                                   "\nVersion: 0.0\n")
    (dist / "entry_points.txt").write_text(f"[plem.backends]\n{module} = {module}:{cls}\n")
    (site / f"{module}.py").write_text(source)
    return site, os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH")) if p)


def test_an_rt_driver_whose_stop_hangs_brakes_before_it_is_killed(tmp_path, make_pkg,
                                                                   request):
    """The RT driver's forced exit (its last resort: the brakes, then os._exit) came
    SHUTDOWN_GRACE + stop_time_bound after the stop (11.x s), and the supervisor's SIGKILL,
    which skips the brakes, at 2 x stop_timeout (10 s): a driver whose stop hung (a vendor
    call that never returns) was killed with the brakes off. Now its grace is the bound +
    1 s, inside the supervisor's stop_timeout: the brakes go on first. Its clock starts even
    while the main thread is blocked in C (the wakeup fd), and a brake call that hangs too
    does not keep the exit from happening."""
    site, path = backend_plugin(tmp_path, "hanging_test_backend", "Hanging", HANGING_BACKEND)
    pkg = make_pkg(files={"launch/hang.launch.py": HANGING_LAUNCH})
    robot = robot_name(request)
    with Launch(tmp_path, str(pkg), "hang.launch.py", f"robot_name:={robot}",
                env={"PYTHONPATH": path}) as launch:
        launch.ready()
        (site / "HANG").touch()
        launch.proc.send_signal(signal.SIGINT)
        assert launch.proc.wait(60) in (0, 1)
    assert "rt_driver did not shut down within" in launch.text, launch.text
    assert (site / "BRAKES").exists(), f"killed with the brakes off:\n{launch.text}"
    # its own exit (1), not the supervisor's SIGKILL: the hung brake call did not hold it
    assert "rt_driver: stopping -> stopped (exit code 1)" in launch.text, launch.text
    assert not any(robot in f for f in os.listdir(SHM_DIR))


RAISING_BACKEND = '''
"""The simulated arm, in an RT driver whose loop timer raises once the file RAISE exists (a
clock call that fails): the loop's one exception path. The file is removed as it raises, so
that the next driver runs."""
import os

from plem_runtime.rt import loop_timer
from plem_runtime.rt.backends.sim import SimulatedArm

HERE = os.path.dirname(os.path.abspath(__file__))
_wait = loop_timer.LoopTimer.wait


def wait(self):
    trigger = os.path.join(HERE, "RAISE")
    if os.path.exists(trigger):
        os.unlink(trigger)
        raise OSError(22, "clock_nanosleep failed (a test)")
    return _wait(self)


class Raising(SimulatedArm):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        loop_timer.LoopTimer.wait = wait
'''

RAISING_LAUNCH = '''
from plem_runtime.launch import Bringup

def generate_bringup():
    return Bringup(description_package="wim_description", controller_manager=False,
                   planner=False, bridge=False, ai_server=False,
                   parameters={"rt_driver": {"backend": "raising_test_backend"}})
'''


def test_an_rt_loop_that_raised_is_a_failure_restarted_with_back_off(tmp_path, make_pkg,
                                                                    request):
    """The RT loop's exception path (its timer or its collector raised) stops the arm, and
    the driver exited 0: a clean exit, which is EXITED now and stays down under on-failure
    (and a launch that stops then exits 0, as if nothing had happened). A crash of the loop
    is a failure: exit 1, restarted through the back-off."""
    site, path = backend_plugin(tmp_path, "raising_test_backend", "Raising", RAISING_BACKEND)
    pkg = make_pkg(files={"launch/raise.launch.py": RAISING_LAUNCH})
    robot = robot_name(request)
    with Launch(tmp_path, str(pkg), "raise.launch.py", f"robot_name:={robot}",
                env={"PYTHONPATH": path}) as launch:
        launch.ready()
        (site / "RAISE").touch()
        launch.wait_line("the RT loop raised; stopping the arm")
        launch.wait_line("rt_driver: running -> ")
        assert "rt_driver: running -> backoff (exited with code 1" in launch.text, launch.text
        wait_for(lambda: launch.text.count("rt_driver: starting -> running") >= 2,
                 timeout=30, what=lambda: f"the RT driver back:\n{launch.text}")
        code = launch.stop(signal.SIGINT)
    assert code == 0, launch.text
    assert not any(robot in f for f in os.listdir(SHM_DIR))


def test_an_rt_driver_killed_at_the_shutdown_leaves_no_segment(tmp_path, request):
    """An RT driver that cannot run its stop (SIGSTOPped: a debugger, a frozen VM) gets the
    whole escalation at the shutdown, SIGKILL last; the segment it held stayed in /dev/shm
    after the launch ended (only the next driver of that robot reclaimed it). The supervisor
    removes it once the process is gone, when that process still owned it."""
    robot = robot_name(request)
    path = SHM_DIR / segment_name(robot)
    with Launch(tmp_path, f"robot_name:={robot}", "controller_manager:=false",
                "planner:=false", "bridge:=false", "ai_server:=false",
                "robot_state_publisher:=false") as launch:
        launch.ready()
        assert path.exists()
        pid = int([ln for ln in launch.output if "rt_driver: started, pid" in ln][-1]
                  .rsplit(" ", 1)[1])
        os.kill(pid, signal.SIGSTOP)
        try:
            code = launch.stop(signal.SIGINT, timeout=60)
        finally:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
    assert "rt_driver did not stop after SIGTERM" in launch.text, launch.text
    assert code == 1, launch.text  # it had to be killed
    assert not path.exists(), f"{path} left behind:\n{launch.text}"


def test_a_controller_deactivated_mid_move_never_brings_the_arm_back(tmp_path, request):
    """Deactivating the trajectory controller (switch_controller) while the arm moved left
    its last command frozen where the arm was, velocity zeroed, and written every cycle:
    the RT driver braked past that point within the limits and came back to it (0.68 rad in
    the review's run). Now a controller that lets go of a moving arm has its hardware
    written nothing: the RT driver's watchdog brakes from its own stream, and the arm stops
    further on, never back; once at rest a controller may take over from there."""
    robot = robot_name(request)
    with Launch(tmp_path, f"robot_name:={robot}", "planner:=false", "bridge:=false",
                "ai_server:=false") as launch:
        launch.ready()
        with Bus.open(robot, connect=[launch.endpoint]) as bus, \
                RobotClient(robot, connect=[launch.endpoint]) as client:
            col = Collector(bus.session, keys.key(keys.JOINT_STATES, robot))
            trajectory_mode(client)
            start = client.joint_state().position
            target = list(start)
            target[0] += 2.0
            goal = client.move_to(target)
            assert goal.accepted, goal.reason
            wait_for(lambda: client.joint_state().velocity[0] > 1.0, what="joint0 fast")
            ack = client.switch_controller(deactivate=["arm_controller"])
            assert ack.ok, ack.reason
            wait_for(lambda: abs(client.joint_state().velocity[0]) < 1e-3 and
                     client.joint_state().position[0] > start[0] + 0.1, timeout=20,
                     what="joint0 at rest")
            result = goal.result(10)
            states = [m.decode(b, m.JointState) for _, _, b in
                      col.of(keys.key(keys.JOINT_STATES, robot))]
            col.close()
    assert result.status is m.GoalStatus.ABORTED, result
    path = [s.position[0] for s in states]
    peak = max(path)
    assert peak - path[-1] < 1e-3, f"came back {peak - path[-1]:.4f} rad from {peak:.4f}"
