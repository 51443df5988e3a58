"""The controller manager as a real process, with the RT driver over shared memory, and
goals sent through Zenoh by the client API."""

import signal
import textwrap
import time

import pytest

from plem_runtime.bus import keys, messages as m
from plem_runtime.client import RobotClient
from plem_runtime.rt.shm import SHM_DIR, segment_name
from conftest import Node, clean_env, robot_name, trajectory_mode, wait_for, with_plugin

PKG = "indy7_v2_description"
HOME = [0.0, 0.0, -1.57, 0.0, -1.57, 0.0]
NAMES = [f"joint{i}" for i in range(6)]


@pytest.fixture
def robot(request, router):
    name = robot_name(request)
    nodes = []

    def start(component, *args, package=PKG, env=None):
        node = Node(component, "--package", str(package), "--robot", name, "--connect",
                    router, *args, env=env)
        nodes.append(node)
        return node

    class R:
        pass
    r = R()
    r.name, r.router, r.start, r.nodes = name, router, start, nodes
    yield r
    for node in reversed(nodes):
        node.stop()
    assert not (SHM_DIR / segment_name(name)).exists()


def bring_up(robot, trajectory=True):
    drv = robot.start("rt_driver")
    drv.wait_line("RT driver running")
    cm = robot.start("controller_manager")
    cm.wait_line("controllers active")
    client = RobotClient(robot.name, connect=[robot.router])
    if trajectory:
        trajectory_mode(client)
    return drv, cm, client


def test_the_loop_asks_for_sched_fifo_like_ros2_control(robot):
    """thread_priority 50 (ros2_control_node's default) for the loop thread only; the log
    says what it got. As root (CI) it is granted; otherwise it says why not."""
    import os

    drv, cm, client = bring_up(robot, trajectory=False)
    client.close()
    line = next(ln for ln in cm.text.splitlines() if "controller manager:" in ln)
    if os.geteuid() != 0:
        assert "sched refused" in line
        return
    assert "sched ok SCHED_FIFO 50" in line
    policies = {}
    for tid in os.listdir(f"/proc/{cm.proc.pid}/task"):
        with open(f"/proc/{cm.proc.pid}/task/{tid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        policies[int(tid)] = (int(fields[38]), int(fields[37]))  # policy, rt_priority
    fifo = [tid for tid, (policy, _) in policies.items() if policy == os.SCHED_FIFO]
    assert fifo == [cm.proc.pid], policies  # the main thread runs the loop
    assert policies[cm.proc.pid][1] == 50


def test_rejections_with_their_reasons(robot):
    drv, cm, client = bring_up(robot, trajectory=False)
    with client:
        h = client.follow_joint_trajectory(NAMES, [(HOME, 2.0)])
        assert not h.accepted and "BRAKED" in h.reason
        trajectory_mode(client)
        for names, rows, fragment in (
                (["jointX"] + NAMES[1:], [(HOME, 2.0)], "unknown joint"),
                (NAMES, [([4.0] + HOME[1:], 2.0)], "outside"),
                (NAMES, [([1.0] + HOME[1:], 0.2)], "exceeds the limit"),
                (NAMES, [(HOME, 2.0), (HOME, 1.0)], "does not increase"),
                (NAMES, [(HOME[:3], 2.0)], "3 positions for 6 joints")):
            h = client.follow_joint_trajectory(names, rows)
            assert not h.accepted and fragment in h.reason, h.reason
            assert h.result().status is m.GoalStatus.ABORTED


def test_success_then_hold(robot):
    drv, cm, client = bring_up(robot)
    with client:
        target = [0.3, 0.2, -1.4, 0.1, -1.4, 0.2]
        h = client.follow_joint_trajectory(NAMES, [(target, 2.5)])
        assert h.accepted
        result = h.result(timeout=20)
        assert result.status is m.GoalStatus.SUCCEEDED and result.error_code == 0
        assert h.feedback_count > 50
        js = client.joint_state()
        assert js.position == pytest.approx(target, abs=0.02)
        time.sleep(0.3)  # holding: still there a moment later (an observation, not a sync)
        assert client.joint_state().position == pytest.approx(target, abs=0.02)
        assert max(map(abs, client.joint_state().velocity)) < 0.01


def test_preempt_and_cancel(robot):
    drv, cm, client = bring_up(robot)
    with client:
        first = client.follow_joint_trajectory(NAMES, [([0.6] + HOME[1:], 4.0)])
        wait_for(lambda: first.feedback_count > 10, what="feedback")
        second = client.move_to({"joint0": -0.2})
        assert second.accepted
        r1 = first.result(timeout=10)
        assert r1.status is m.GoalStatus.CANCELED and "preempted" in r1.error_string
        wait_for(lambda: second.feedback_count > 5, what="feedback of the second goal")
        assert second.cancel().ok
        r2 = second.result(timeout=10)
        assert r2.status is m.GoalStatus.CANCELED
        wait_for(lambda: max(map(abs, client.joint_state().velocity)) < 1e-3, timeout=10,
                 what="the arm at rest after cancel")


def test_abort_on_path_tolerance_holds(robot):
    drv, cm, client = bring_up(robot)
    with client:
        h = client.follow_joint_trajectory(NAMES, [([0.5] + HOME[1:], 3.0)],
                                           path_tolerance={"joint0": 0.02})
        wait_for(lambda: h.feedback_count > 5, what="feedback")
        client.bus.request(keys.SIM_FAULT,
                           m.FaultRequest(kind="stuck_joint", joint=0))
        result = h.result(timeout=10)
        assert result.status is m.GoalStatus.ABORTED
        assert result.error_code in (-4, -1)  # path tolerance, or the driver's own fault
        wait_for(lambda: max(map(abs, client.joint_state().velocity)) < 1e-3, timeout=10,
                 what="holding")


def test_driver_restart_aborts_holds_and_recovers(robot):
    drv, cm, client = bring_up(robot)
    with client:
        h = client.follow_joint_trajectory(NAMES, [([0.5] + HOME[1:], 4.0)])
        wait_for(lambda: h.feedback_count > 5, what="feedback")
        drv.stop(signal.SIGKILL)
        result = h.result(timeout=10)
        assert result.status is m.GoalStatus.ABORTED and "hardware error" in result.error_string
        cm.wait_line("hardware 'indy7_v2_hardware' error")
        drv2 = robot.start("rt_driver")
        drv2.wait_line("reclaiming stale shared-memory segment")
        wait_for(lambda: any(c.state == "active" for c in client.list_controllers()),
                 timeout=20, what="the controller back")
        assert cm.proc.poll() is None  # the manager never died
        trajectory_mode(client)
        again = client.move_to({"joint0": 0.1})
        assert again.accepted, again.reason
        assert again.result(timeout=20).status is m.GoalStatus.SUCCEEDED


def mock_package(make_pkg, plugin):
    return with_plugin(make_pkg(), plugin)


def test_mock_hardware_runs_without_an_rt_driver(robot, make_pkg):
    pkg = mock_package(make_pkg, "fake_components/GenericSystem")
    cm = robot.start("controller_manager", package=pkg)
    cm.wait_line("controllers active")
    assert "deprecated" in cm.text
    with RobotClient(robot.name, connect=[robot.router]) as client:
        hw = client.list_hardware_interfaces()
        assert hw.components[0].plugin == "fake_components/GenericSystem"
        h = client.move_to({"joint1": 0.3})
        assert h.accepted
        assert h.result(timeout=20).status is m.GoalStatus.SUCCEEDED


PLUGIN = textwrap.dedent('''
    from plem_runtime.control.hardware.mock import GenericSystem

    class MyHardwareInterface(GenericSystem):
        def on_configure(self, previous_state):
            print("custom plugin configured", flush=True)
            return super().on_configure(previous_state)
''')


def test_custom_plugin_from_an_entry_point(robot, make_pkg, tmp_path):
    site = tmp_path / "site"
    (site / "my_package").mkdir(parents=True)
    (site / "my_package" / "__init__.py").write_text(PLUGIN)
    dist = site / "my_package-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-package\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(
        "[plem.hardware]\nmy_package/MyHardwareInterface = my_package:MyHardwareInterface\n")
    pkg = mock_package(make_pkg, "my_package/MyHardwareInterface")
    env = clean_env(PYTHONPATH=str(site))
    cm = robot.start("controller_manager", package=pkg, env=env)
    cm.wait_line("custom plugin configured")
    cm.wait_line("controllers active")


def test_unknown_plugin_and_broken_controllers_yaml(robot, make_pkg):
    pkg = mock_package(make_pkg, "nobody/Nothing")
    cm = robot.start("controller_manager", "--package", str(pkg))
    # the package check refuses the unknown plugin before anything starts
    assert cm.proc.wait(30) == 78  # ExitCode.CONFIG: a restart cannot fix it
    assert "Unknown hardware plugin 'nobody/Nothing'" in cm.text and "HOW:" in cm.text
    pkg2 = make_pkg(name="ctl", files={"config/controllers.yaml":
                                       "controller_manager:\n  ros__parameters:\n"
                                       "    update_rate: fast\n"})
    cm2 = robot.start("controller_manager", package=pkg2)
    assert cm2.proc.wait(30) == 78
    assert "update_rate" in cm2.text and "WHAT:" in cm2.text and "Traceback" not in cm2.text


def test_a_tiny_scaling_is_refused_and_the_controller_manager_runs_on(robot):
    """move_to(velocity_scaling=1e-5) crashed the controller manager (ruckig's -101 raised
    ValueError); repeated, its restarts ran out. Now it is refused with the bound, and the
    same process then moves the arm."""
    drv, cm, client = bring_up(robot)
    with client:
        for _ in range(3):
            h = client.move_to(HOME, joint_names=NAMES, velocity_scaling=1e-5)
            assert not h.accepted and "[0.01, 1]" in h.reason, h.reason
        target = [0.2] + HOME[1:]
        h = client.move_to(target, joint_names=NAMES, velocity_scaling=0.5)
        assert h.accepted, h.reason
        assert h.result(timeout=20).status is m.GoalStatus.SUCCEEDED
    assert cm.proc.poll() is None and "Traceback" not in cm.text


def test_an_idle_loop_takes_a_goal_sent_the_moment_trajectory_is_granted(robot):
    """Issue 31: while the RT driver takes no commands and nothing moves, the loop runs a
    cycle every idle period (10 ms), and its diagnostics say idle. A goal sent the moment
    TRAJECTORY is granted, before any robot_state, is still taken: the request wakes the
    loop and waits for a cycle begun after it (without that, it sees BRAKED for up to
    10 ms), and the driver answers TRAJECTORY once its state block says so. Neither the
    driver's watchdog nor its stale-command brake acts at an entry: the first command comes
    from the cycle that read TRAJECTORY, the next a period later."""
    from conftest import brake

    drv, cm, client = bring_up(robot, trajectory=False)
    with client:
        for k in range(5):
            since = time.time()
            wait_for(lambda: (s := client._latest_of(keys.CM_DIAGNOSTICS, m.ManagerStats, 5,
                                                     since)).idle, what="the idle loop")
            assert client.set_mode("TRAJECTORY").accepted
            target = dict(zip(NAMES, HOME))
            target["joint0"] = 0.05 * (k % 2 + 1)
            h = client.move_to(target)
            assert h.accepted, (k, h.reason)
            assert h.result(timeout=20).error_code == 0
            s = client._latest_of(keys.CM_DIAGNOSTICS, m.ManagerStats, 5, time.time())
            assert not s.idle  # (TRAJECTORY: commanded every cycle, at rest or not)
            brake(client, "the arm braked after the move")
        stats = client._latest_of(keys.RT_DIAGNOSTICS, m.LoopStats, 5, time.time())
        # (no command stood 10 ms before the next: an idle cycle writes none)
        assert stats.watchdog_trips == 0 and stats.safety["stale_brakes"] == 0, stats
