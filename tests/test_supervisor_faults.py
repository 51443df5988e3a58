"""The supervisor under faults (issue 17): a component's log pump survives bytes that are not
UTF-8 and a flood of lines; a component killed by a real-time signal is restarted, not a
crash of the supervisor; the launch file's on_ready hook runs once per launch, never again
after a recovery."""

import os
import signal

import pytest

from conftest import Launch, component_node, node_pids, user_component, wait_for

#: A component that prints invalid UTF-8, then 1 MB of lines, and only then gets ready: a
#: pump that died on the bad bytes would leave it blocked on a full pipe, never ready.
NOISY_NODE = component_node("noisy", before=r'''
    out = sys.stdout.buffer
    out.write(b"raw serial: \xff\xfe\x80 end\n")
    for i in range(10_000):  # about 1 MB
        out.write(b"flood %05d " % i + b"x" * 100 + b"\n")
    out.flush()
''', ready='ctx.log.info("noisy up, pid %d", os.getpid())')

NOISY_LAUNCH = '''
from plem_runtime.launch import Bringup, Component
from plem_runtime.launch.bringups import registry


def on_ready(robot):
    pass


def generate_bringup():
    noisy = Component("noisy", node="my_noisy", summary="prints anything",
                      restart={"mode": "on-failure"})
    return Bringup(description_package="wim_description", planner=False, bridge=False,
                   ai_server=False, components=(*registry(), noisy), on_ready=on_ready)
'''


def test_log_pump_rt_signal_and_on_ready_once(tmp_path):
    launch_file, env = user_component(tmp_path, "my_noisy", NOISY_NODE, NOISY_LAUNCH)
    with Launch(tmp_path, str(launch_file), env=env) as launch:
        launch.ready(60)
        launch.wait_line("on_ready hook finished")
        log = (launch.launch_dir() / "logs" / "noisy.log").read_text()
        assert "raw serial: \ufffd\ufffd\ufffd end" in log
        assert "flood 09999" in log and log.count("flood ") == 10_000
        # a real-time signal (SIGRTMIN+1 = 35 on Linux): restarted, named, no crash
        pid = int(launch.wait_line("noisy up, pid").rsplit(" ", 1)[1])
        os.kill(pid, signal.SIGRTMIN + 1)
        launch.wait_line("killed by SIGRTMIN+1")
        wait_for(lambda: launch.text.count("noisy up, pid") >= 2, timeout=60,
                 what=lambda: f"noisy restarted:\n{launch.text}")
        wait_for(lambda: launch.text.count("all components running") >= 2 or
                 launch.text.count("noisy: starting -> running") >= 2, timeout=30,
                 what=lambda: f"noisy running again:\n{launch.text}")
        assert launch.proc.poll() is None, launch.text
        # the hook ran once: a recovery never replays the start-up motion
        assert launch.text.count("on_ready hook finished") == 1, launch.text
        code = launch.stop(signal.SIGINT)
    assert code == 0, launch.text


#: A component that ignores SIGINT and SIGTERM: stopping it takes the whole escalation.
STUBBORN_NODE = component_node("stubborn", ready='''
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    ctx.log.info("stubborn up")
''')

STUBBORN_LAUNCH = '''
from plem_runtime.launch import Bringup, Component
from plem_runtime.launch.bringups import registry


def generate_bringup():
    stubborn = Component("stubborn", node="my_stubborn", summary="slow to stop",
                         restart={"mode": "always", "stop_timeout": 1.5})
    return Bringup(description_package="wim_description", planner=False, bridge=False,
                   ai_server=False, components=(*registry(), stubborn))
'''


def test_an_operator_restart_never_blocks_supervision(tmp_path, request):
    """A restart waited on the process (up to 3 x stop_timeout) inside the supervision loop:
    no status, no watchdog ping meanwhile. It is state now: the request is answered at
    once, the loop escalates SIGINT -> SIGTERM -> SIGKILL and keeps publishing. The shutdown
    escalates the same way, the status at its rate until the stubborn one is gone."""
    import time

    from conftest import Collector, robot_name, run_plem
    from plem_runtime.bus import keys
    from plem_runtime.bus import messages as m
    from plem_runtime.client import RobotClient

    robot = robot_name(request)
    launch_file, env = user_component(tmp_path, "my_stubborn", STUBBORN_NODE,
                                      STUBBORN_LAUNCH)
    with Launch(tmp_path, str(launch_file), f"robot_name:={robot}", env=env) as launch:
        launch.ready(60)
        with RobotClient(robot, connect=[launch.endpoint]) as client:
            key = keys.key(keys.SUPERVISOR_STATUS, robot)
            status = Collector(client.bus.session, key)
            t0, wall0 = time.monotonic(), time.time()
            r = run_plem("restart", robot, "stubborn", "--connect", launch.endpoint)
            answered = time.monotonic() - t0
            assert r.returncode == 0, r.stderr
            launch.wait_line("stubborn did not stop after SIGTERM", timeout=30)
            killed, wall1 = time.monotonic(), time.time()
            wait_for(lambda: launch.text.count("stubborn up") >= 2, timeout=30,
                     what=lambda: f"stubborn back:\n{launch.text}")
            # answered before the escalation was over (3 s of it), and statuses went on
            assert answered < killed - t0, (answered, killed - t0)
            states = [m.decode(raw, m.SupervisorStatus) for _, _, raw in status.of(key)]
            stopping = [s for s in states if wall0 < s.stamp < wall1 and any(
                c.name == "stubborn" and c.state == "stopping" for c in s.components)]
            # the loop published through the escalation (1 Hz, and on every change): it
            # published once and then waited before
            assert len(stopping) >= 2, [(s.stamp - wall0) for s in states]
            code = launch.stop(signal.SIGINT)
            states = [m.decode(raw, m.SupervisorStatus) for _, _, raw in status.of(key)]
            status.close()
    # the launch stopped by itself (Launch.stop kills it after 30 s: -9): the stubborn one
    # escalated to SIGKILL at the shutdown too, which makes it no clean stop (exit 1)
    assert code == 1, launch.text
    assert launch.text.count("stubborn did not stop after SIGTERM") == 2, launch.text
    assert "stubborn: stopping -> stopped (exit code -9)" in launch.text, launch.text
    wait_for(lambda: not node_pids(str(launch.root)), timeout=15,
             what="every process of the launch gone")
    # the status kept coming through the shutdown's escalation, until the stubborn one went
    shutdown = [s.stamp for s in states if any(
        c.name == "stubborn" and c.state == "stopping" and c.reason == "shutdown"
        for c in s.components)]
    assert len(shutdown) >= 2 and shutdown == sorted(set(shutdown)), shutdown


def quiet(*args) -> None:
    """A supervisor log that says nothing."""


def arm_and_bridge(tmp_path, request):
    """A supervisor of two components, rt_driver and bridge, never started, with no bus:
    (supervisor, its rt_driver, its bridge)."""
    import msgspec

    from conftest import robot_name
    from plem_runtime.launch.standalone import plan_for
    from plem_runtime.launch.supervisor import Supervisor
    from plem_runtime.plan import ComponentPlan

    plan = plan_for("wim_description", robot_name=robot_name(request), connect=None,
                    component="rt_driver", params={})
    plan = msgspec.structs.replace(plan, components={
        name: ComponentPlan(name=name, enabled=True, reason="a test", node=f"nodes.{name}")
        for name in ("rt_driver", "bridge")})
    sup = Supervisor(plan, tmp_path / "plan.json", bus=None, publish_status=False)
    return sup, sup.find("rt_driver"), sup.find("bridge")


def test_a_component_without_its_process_never_aborts_the_shutdown(tmp_path, request):
    """A component left STARTING without a process (its spawn failed midway) made the
    shutdown raise AttributeError at its first signal: the components after it were never
    signalled, and the shutdown ended with them running. Each is now stopped on its own."""
    import subprocess
    import sys

    from plem_runtime.launch.supervisor import State

    sup, arm, bridge = arm_and_bridge(tmp_path, request)
    arm.transition(State.STARTING, "a test", quiet)  # no process: its spawn failed midway
    bridge.transition(State.STARTING, "a test", quiet)
    bridge.proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"],
                                   start_new_session=True)
    bridge.transition(State.RUNNING, "a test", quiet)
    try:
        sup.shutdown()  # no exception here
        assert bridge.proc.poll() is not None, "the bridge was never stopped"
        assert arm.state is State.STOPPED and bridge.state is State.STOPPED
    finally:
        if bridge.proc.poll() is None:
            bridge.proc.kill()
        bridge.proc.wait()


#: A component that runs until it is killed, and whose policy gives up at its first failure.
GIVES_UP_NODE = component_node("gives_up", ready='ctx.log.info("gives_up up")')

DEPENDENT_LAUNCH = '''
from plem_runtime.launch import Bringup, Component
from plem_runtime.launch.bringups import registry


def generate_bringup():
    gives_up = Component("gives_up", node="my_gives_up", summary="fails for good at once",
                         restart={"max_restarts": 0})
    stubborn = Component("stubborn", node="my_stubborn", summary="slow to stop",
                         after=("gives_up",), restart={"stop_timeout": 3.0})
    return Bringup(description_package="wim_description", planner=False, ai_server=False,
                   components=(*registry(), gives_up, stubborn))
'''


def _pid_of(launch: Launch, component: str) -> int:
    """The pid of the component's latest start, as the supervisor logs it."""
    line = [ln for ln in launch.output if f"{component}: started, pid" in ln][-1]
    return int(line.rsplit(" ", 1)[1])


def test_stopping_the_dependent_of_a_failed_component_never_stalls_supervision(
        tmp_path, request):
    """start:=parallel stops what starts after a component that gave up. That stop waited on
    the process (SIGINT, wait, SIGTERM, wait, SIGKILL) inside the supervision loop: with a
    dependent that ignores SIGINT and SIGTERM, no status for 2 x stop_timeout, and a bridge
    killed meanwhile was restarted only once the stubborn one had been SIGKILLed. The stop is
    state now: the loop publishes through it, and restarts the bridge before the SIGKILL."""
    from conftest import Collector, free_port, robot_name
    from plem_runtime.bus import keys
    from plem_runtime.bus import messages as m
    from plem_runtime.bus.session import Bus

    robot = robot_name(request)
    user_component(tmp_path, "my_stubborn", STUBBORN_NODE, DEPENDENT_LAUNCH)
    launch_file, env = user_component(tmp_path, "my_gives_up", GIVES_UP_NODE,
                                      DEPENDENT_LAUNCH)
    with Launch(tmp_path, str(launch_file), f"robot_name:={robot}",
                f"bridge_port:={free_port()}", env=env) as launch:
        launch.ready(90)
        launch.wait_line("stubborn up")
        with Bus.open(robot, connect=[launch.endpoint]) as bus:
            key = keys.key(keys.SUPERVISOR_STATUS, robot)
            status = Collector(bus.session, key)
            os.kill(_pid_of(launch, "gives_up"), signal.SIGKILL)
            launch.wait_line("stubborn: running -> stopping (gives_up failed)")
            os.kill(_pid_of(launch, "bridge"), signal.SIGKILL)
            launch.wait_line("stubborn: stopping -> stopped", timeout=30)
            wait_for(lambda: launch.text.count("bridge: starting -> running") >= 2,
                     timeout=60, what=lambda: f"the bridge back:\n{launch.text}")
            text = launch.text
            # the bridge was restarted while the stubborn one's stop still escalated
            assert text.index("bridge: backoff -> starting") < \
                text.index("stubborn did not stop after SIGTERM"), text
            states = [m.decode(raw, m.SupervisorStatus) for _, _, raw in status.of(key)]
            status.close()
        stopping = [s.stamp for s in states if any(
            c.name == "stubborn" and c.state == "stopping" for c in s.components)]
        # statuses kept coming while the stop escalated (1 Hz, and on every change)
        assert len(stopping) >= 3 and stopping == sorted(set(stopping)), stopping
        bridge = next(c for c in states[-1].components if c.name == "bridge")
        assert bridge.state == "running" and bridge.restarts == 1, bridge
        launch.stop(signal.SIGINT)
    # a launch one of whose components failed for good is no success
    assert launch.proc.returncode == 1, launch.text


#: A process that reports each stop signal it gets and ignores it.
IGNORES_STOPS = '''
import signal, sys, time
def said(sig, frame):
    print(signal.Signals(sig).name, flush=True)
signal.signal(signal.SIGINT, said)
signal.signal(signal.SIGTERM, said)
print("ready", flush=True)
while True:
    time.sleep(1)
'''


def test_the_one_stop_escalates_on_the_loops_clock_and_never_waits():
    """ComponentProcess's stop is state the loop advances with its own clock: SIGINT at the
    stop, SIGTERM once stop_timeout has passed, SIGKILL (to the process group) after
    another; each call returns at once, whatever the process does."""
    import subprocess
    import sys
    import threading

    from plem_runtime.launch.restart_policy import RestartPolicy
    from plem_runtime.launch.supervisor import ComponentProcess, State

    child = subprocess.Popen([sys.executable, "-c", IGNORES_STOPS], stdout=subprocess.PIPE,
                             text=True, start_new_session=True)
    said: list[str] = []
    threading.Thread(target=lambda: said.extend(line.strip() for line in child.stdout),
                     daemon=True).start()
    logged: list[str] = []
    log = lambda component, line: logged.append(line)  # noqa: E731
    comp = ComponentProcess("stubborn", RestartPolicy(stop_timeout=5.0))
    try:
        comp.starting("a test", log)
        comp.spawned(child, 0.0, log)
        wait_for(lambda: "ready" in said, what="the child ready")
        comp.transition(State.RUNNING, "a test", log)
        comp.stop(100.0, "a test", "exit code {code}", log)
        wait_for(lambda: "SIGINT" in said, what="SIGINT at the stop")
        assert not comp.advance_stop(104.9, log)  # its deadline not reached: nothing more
        assert comp.state is State.STOPPING and comp.stop_signal == signal.SIGINT
        assert not comp.advance_stop(105.0, log)
        wait_for(lambda: "SIGTERM" in said, what="SIGTERM after stop_timeout")
        assert not comp.advance_stop(109.9, log) and comp.stop_signal == signal.SIGTERM
        assert not comp.advance_stop(110.0, log)  # SIGKILL: the process is not waited for
        assert comp.stop_signal == signal.SIGKILL and comp.state is State.STOPPING
        wait_for(lambda: comp.advance_stop(110.1, log), what="the process gone")
        assert comp.state is State.STOPPED and comp.exit_code == -signal.SIGKILL
        assert comp.reason == "exit code -9" and comp.forced
        assert said == ["ready", "SIGINT", "SIGTERM"], said
        assert [ln for ln in logged if "did not stop" in ln] == [
            "WARNING: stubborn did not stop after SIGINT",
            "WARNING: stubborn did not stop after SIGTERM"], logged
    finally:
        if child.poll() is None:
            child.kill()
        child.wait()


#: A component that ends by itself with exit 0 once the file named by QUIT_FILE exists.
QUITTER_NODE = component_node("quitter", ready='''
    import pathlib
    ctx.log.info("quitter up")
    quit_file = pathlib.Path(os.environ["QUIT_FILE"])
    while not quit_file.exists() and not ctx.stop.wait(0.05):
        pass
    if quit_file.exists():
        token.undeclare()
        return 0
''')

QUITTER_LAUNCH = '''
from plem_runtime.launch import Bringup, Component
from plem_runtime.launch.bringups import registry


def generate_bringup():
    quitter = Component("quitter", node="my_quitter", summary="ends by itself",
                        restart={"mode": "MODE"})
    return Bringup(description_package="wim_description", planner=False, bridge=False,
                   ai_server=False, components=(*registry(), quitter))
'''


@pytest.mark.parametrize("mode", ["on-failure", "never", "always"])
def test_a_clean_exit_is_restarted_only_as_its_policy_says(tmp_path, request, mode):
    """A component that ended by itself with exit 0 went STOPPED, and the next pass started
    it again at once, whatever its policy (`never` too), with no back-off and no count: one
    that exits at once spun. Now a clean exit is EXITED (systemd's and supervisord's clean
    exit: on-failure and never leave it down) until an operator restarts it; `always`
    restarts it through the counted back-off."""
    from conftest import Collector, robot_name, run_plem
    from plem_runtime.bus import keys
    from plem_runtime.bus import messages as m
    from plem_runtime.client import RobotClient

    robot = robot_name(request)
    quit_file = tmp_path / "quit"
    launch_file, env = user_component(tmp_path, "my_quitter", QUITTER_NODE,
                                      QUITTER_LAUNCH.replace("MODE", mode))
    env["QUIT_FILE"] = str(quit_file)
    with Launch(tmp_path, str(launch_file), f"robot_name:={robot}", env=env) as launch:
        launch.ready(60)
        with RobotClient(robot, connect=[launch.endpoint]) as client:
            key = keys.key(keys.SUPERVISOR_STATUS, robot)
            status = Collector(client.bus.session, key)

            def quitter(raw):
                return next(c for c in m.decode(raw, m.SupervisorStatus).components
                            if c.name == "quitter")
            quit_file.touch()
            if mode == "always":
                launch.wait_line("quitter: running -> backoff")
                wait_for(lambda: launch.text.count("quitter up") >= 2, timeout=30,
                         what=lambda: f"quitter back:\n{launch.text}")
                wait_for(lambda: any(quitter(raw).restarts >= 1 for _, _, raw in
                                     status.of(key)), what="the restart counted")
            else:
                launch.wait_line("quitter: running -> exited")
                seen = len(status.of(key))
                # three statuses later (1 Hz) it is still down, started once
                wait_for(lambda: len(status.of(key)) >= seen + 3, timeout=30,
                         what="three more statuses")
                last = quitter(status.of(key)[-1][2])
                assert (last.state, last.restarts) == ("exited", 0), last
                assert launch.text.count("quitter up") == 1, launch.text
                # an operator's restart brings it back (it ends again: the file is there)
                r = run_plem("restart", robot, "quitter", "--connect", launch.endpoint)
                assert r.returncode == 0, r.stderr
                wait_for(lambda: launch.text.count("quitter up") == 2, timeout=30,
                         what=lambda: f"quitter restarted:\n{launch.text}")
            status.close()
        assert launch.proc.poll() is None, launch.text
        code = launch.stop(signal.SIGINT)
    assert code == 0, launch.text


def test_a_per_component_unit_whose_component_exited_ends(tmp_path, request):
    """plem-launch --only=<part> (a per-component systemd unit) serves no restart and
    retries nothing (systemd restarts the unit). A clean exit of its one component (here a
    SIGTERM from outside) is EXITED, which waits for `plem restart`: nothing could ever
    bring it back, and the unit stayed active with nothing in it, its watchdog still pinged
    (the part is not core). The unit now ends, as systemd's own clean exit: exit 0."""
    from conftest import robot_name

    robot = robot_name(request)
    part = "robot_state_publisher"
    with Launch(tmp_path, f"robot_name:={robot}", "--only=router") as router:
        router.wait_line("router running for robot")
        with Launch(tmp_path, f"robot_name:={robot}", f"--only={part}",
                    f"zenoh_connect:={router.endpoint}", listen=False,
                    root=tmp_path / "unit") as unit:
            unit.wait_line(f"{part}: starting -> running", 60)
            os.kill(_pid_of(unit, part), signal.SIGTERM)
            unit.wait_line(f"{part}: running -> exited")
            wait_for(lambda: unit.proc.poll() is not None, timeout=30,
                     what=lambda: f"the unit to end:\n{unit.text}")
            assert unit.proc.returncode == 0, unit.text
        assert not node_pids(str(tmp_path / "unit"))
        assert router.stop(signal.SIGINT) == 0, router.text


def test_a_clean_exit_in_its_back_off_is_no_failure_at_the_stop(tmp_path, request):
    """Under `always`, a component that ended by itself with exit 0 is restarted through the
    back-off. A launch stopped while it waits there exited 1 ("down after a failure"): a
    clean exit is no failure (README: exit 1 is for a component down after a failure)."""
    from conftest import robot_name

    robot = robot_name(request)
    quit_file = tmp_path / "quit"
    launch_source = QUITTER_LAUNCH.replace('{"mode": "MODE"}',
                                           '{"mode": "always", "backoff_initial": 60.0}')
    launch_file, env = user_component(tmp_path, "my_quitter", QUITTER_NODE, launch_source)
    env["QUIT_FILE"] = str(quit_file)
    with Launch(tmp_path, str(launch_file), f"robot_name:={robot}", env=env) as launch:
        launch.ready(60)
        quit_file.touch()
        launch.wait_line("quitter: running -> backoff (exited with code 0")
        code = launch.stop(signal.SIGINT)
    assert "down after a failure" not in launch.text, launch.text
    assert code == 0, launch.text


def test_the_supervisor_polls_slowly_only_once_every_component_has_settled(tmp_path, request):
    """Issue 31: 50 passes a second cost the idle supervisor 1.5 % of a core. It polls at
    POLL while any component is on its way, at STEADY_POLL once all run (tokens and requests
    wake it at once either way)."""
    from plem_runtime.launch.supervisor import POLL, STEADY_POLL, State

    sup, arm, bridge = arm_and_bridge(tmp_path, request)
    assert sup._poll_interval() == POLL  # both still to start
    for comp in (arm, bridge):
        comp.transition(State.STARTING, "a test", quiet)
    assert sup._poll_interval() == POLL
    arm.transition(State.RUNNING, "a test", quiet)
    assert sup._poll_interval() == POLL  # the bridge is not ready yet
    bridge.transition(State.RUNNING, "a test", quiet)
    assert sup._poll_interval() == STEADY_POLL > POLL
    bridge.transition(State.BACKOFF, "a test", quiet)
    assert sup._poll_interval() == POLL
