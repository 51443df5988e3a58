"""bringup/ as data: the integrated launcher is the component registry, profiles run by
name, a user's launch file starts from a profile, and a new component type is one entry."""

import signal
import subprocess
import sys
from pathlib import Path

from conftest import ROOT, Launch, clean_env, component_node, run_plem, user_component

#: A component type of a user's own: one node module and one registry entry.
EXTRA_NODE = component_node(
    "heartbeat", ready='ctx.log.info("heartbeat up, greeting %s", ctx.params.get("greeting"))')

EXTRA_LAUNCH = '''
from plem_runtime.launch import Bringup, Component
from plem_runtime.launch.bringups import registry


def generate_bringup():
    heartbeat = Component("heartbeat", node="my_heartbeat", summary="a test component",
                          after=("rt_driver",), restart={"mode": "on-failure"})
    return Bringup(description_package="wim_description", planner=False, bridge=False,
                   ai_server=False, components=(*registry(), heartbeat),
                   parameters={"heartbeat": {"greeting": "hello"}})
'''


def run_launch(*args, env=None, cwd=None):
    return subprocess.run([sys.executable, "-m", "plem_runtime.cli.launch_command", *args],
                          capture_output=True, text=True, env=env or clean_env(), cwd=cwd,
                          timeout=120)


def test_the_integrated_launcher_is_named_and_holds_the_registry():
    from plem_runtime.launch.bringups import integrated, registry

    proc = run_launch("--print")
    assert proc.returncode == 0, proc.stderr
    assert f"bringup:      {ROOT / 'bringup' / 'plem_launch.py'}" in proc.stdout
    names = [c.name for c in registry()]
    assert names == ["rt_driver", "controller_manager", "planner", "robot_state_publisher",
                     "bridge", "ai_server", "camera"]
    assert integrated().source.endswith("plem_launch.py")
    help_text = run_launch("--help").stdout
    for c in registry():  # every switch comes from its entry
        assert f"{c.name}:=" in help_text and c.summary in help_text


def test_profiles_run_by_name_and_say_what_they_need():
    proc = run_launch("--print", "policy_host")
    assert proc.returncode == 2
    assert "needs zenoh_connect:=" in proc.stderr and "HOW:" in proc.stderr
    proc = run_launch("--print", "policy_host", "zenoh_connect:=tcp/127.0.0.1:1")
    assert proc.returncode == 0, proc.stderr
    assert "profiles/policy_host.launch.py" in proc.stdout
    starts = [ln.split()[0] for ln in proc.stdout.splitlines() if " start " in ln]
    assert starts == ["ai_server"]
    proc = run_launch("--print", "monitor_station", "zenoh_connect:=tcp/127.0.0.1:1")
    assert proc.returncode == 0, proc.stderr
    assert "{'read_only': True}" in proc.stdout
    proc = run_launch("--print", "robot_pc")
    assert "ai_server           off" in proc.stdout


def test_a_users_launch_file_starts_from_a_profile(tmp_path):
    mine = tmp_path / "mine.launch.py"
    mine.write_text("from plem_runtime.launch import profile\n\n\n"
                    "def generate_bringup():\n"
                    "    return profile('robot_pc').replace(\n"
                    "        planner=False, parameters={'rt_driver': {'rate': 500}})\n")
    proc = run_launch("--print", str(mine))
    assert proc.returncode == 0, proc.stderr
    assert f"bringup:      {mine}" in proc.stdout
    assert "ai_server           off" in proc.stdout  # the profile's
    assert "planner             off" in proc.stdout  # the file's
    assert "{'rate': 500}" in proc.stdout
    # the profile's restart policy is kept beside the file's parameters, in the plan itself
    # (resolved here: --print writes no plan)
    from plem_runtime.cli.launch_run import bringup_for
    from plem_runtime.launch.arguments import from_bringup, parse
    from plem_runtime.launch.bringups import registry
    from plem_runtime.launch.resolve import resolve

    args = parse(["bridge:=false"], from_bringup(bringup_for([str(mine)]), registry()))
    plan = resolve(args, create_folder=False).plan
    driver = plan.components["rt_driver"]
    assert driver.restart["mode"] == "always" and driver.params == {"rate": 500}
    assert plan.bringup == str(mine) and not plan.components["bridge"].enabled


def test_a_new_component_type_is_one_entry(tmp_path):
    launch_file, env = user_component(tmp_path, "my_heartbeat", EXTRA_NODE, EXTRA_LAUNCH,
                                      "extra.launch.py")
    proc = run_launch("--print", str(launch_file), env=clean_env(**env))
    assert proc.returncode == 0, proc.stderr
    assert "heartbeat           start" in proc.stdout
    off = run_launch("--print", str(launch_file), "heartbeat:=false", env=clean_env(**env))
    assert "heartbeat           off" in off.stdout, off.stderr
    with Launch(tmp_path, str(launch_file), env=env) as launch:
        launch.ready(60)
        # start:=parallel (the default): it starts at once, beside the one it starts after
        assert "heartbeat: stopped -> starting (launch)" in launch.text
        assert "heartbeat up, greeting hello" in launch.text
        code = launch.stop(signal.SIGINT)
    assert code == 0, launch.text
    lines = launch.text.splitlines()
    stopping = [ln for ln in lines if "-> stopping" in ln]
    # the arm first, then the rest at once (the new component among them)
    assert "rt_driver:" in stopping[0] and any("heartbeat:" in ln for ln in stopping)
    # its systemd unit wants the RT driver's, and is not After= it (systemd stops in the
    # reverse order of After=: the driver's stop would wait for this one's)
    units = tmp_path / "units"
    gen = run_plem("systemd", "generate", "--per-component", "--output", str(units),
                   str(launch_file), env=clean_env(**env))
    assert gen.returncode == 0, gen.stderr
    unit = (units / "plem-wim-heartbeat.service").read_text()
    wants = [ln for ln in unit.splitlines() if ln.startswith("Wants=plem-wim-")]
    assert wants and "plem-wim-rt_driver.service" in wants[0], unit
    assert "After=plem-wim-router.service" in unit.splitlines(), unit


def test_a_monitor_station_watches_the_robot_and_cannot_command_it(tmp_path):
    import json

    import websockets.sync.client as wsc

    from conftest import free_port

    with Launch(tmp_path, "planner:=false", "bridge:=false", "ai_server:=false",
                "robot_name:=watched") as robot:
        robot.ready()
        port = free_port()
        with Launch(tmp_path, "monitor_station", "robot_name:=watched",
                    f"zenoh_connect:={robot.endpoint}", f"bridge_port:={port}",
                    env={"PLEM_BRIDGE_TOKEN": "op-secret"}) as station:
            station.ready()
            assert "bridge              start" in station.text
            assert "rt_driver           off" in station.text
            with wsc.connect(f"ws://127.0.0.1:{port}/",
                             additional_headers={"Authorization": "Bearer op-secret"}) as ws:
                ws.send(json.dumps({"op": "subscribe", "topic": "/watched/joint_states"}))
                assert json.loads(ws.recv(10))["op"] == "publish"  # it sees the robot
                ws.send(json.dumps({"op": "call_service", "id": "m",
                                    "service": "/watched/set_mode",
                                    "args": {"mode": "TRAJECTORY"}}))
                reply = next(m for m in (json.loads(ws.recv(10)) for _ in range(100))
                             if m.get("id") == "m")
                # even an operator's token commands nothing through a read-only bridge
                assert reply["result"] is False and "read-only bridge" in reply["values"]
            assert station.stop(signal.SIGINT) == 0, station.text


def test_restart_policy_is_pure_data():
    import pytest

    from plem_runtime.errors import ConfigError
    from plem_runtime.launch.restart_policy import RestartPolicy, backoff_delay, policy_from

    p = policy_from(RestartPolicy(), {"mode": "always", "max_restarts": "3"}, "bridge")
    assert (p.mode, p.max_restarts) == ("always", 3)
    assert [backoff_delay(p, n) for n in (1, 2, 3, 5, 9)] == [0.5, 1.0, 2.0, 8.0, 8.0]
    for bad in ({"mode": "sometimes"}, {"retries": 1}, {"window": "long"}):
        with pytest.raises(ConfigError):
            policy_from(RestartPolicy(), bad, "bridge")


def test_replace_adds_to_a_bringup_and_never_changes_it():
    import pytest

    from plem_runtime.launch import Bringup

    base = Bringup(ai_server=False, parameters={"rt_driver": {"rate": 1000}},
                   restart={"rt_driver": {"mode": "always"}})
    mine = base.replace(description_package="x_description",
                        parameters={"rt_driver": {"timing": "sleep"}, "bridge": {"port": 1}})
    assert mine.parameters == {"rt_driver": {"rate": 1000, "timing": "sleep"},
                               "bridge": {"port": 1}}
    assert mine.restart == base.restart and mine.ai_server is False
    assert base.parameters == {"rt_driver": {"rate": 1000}}
    with pytest.raises(AttributeError):
        base.ai_server = True
