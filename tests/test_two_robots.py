"""Two simulated robots on one machine, the second joining the first's router: every
component of both gets ready and stays up, and both plan and move. The RT loops sleep at
SCHED_FIFO on a shared CPU (timing auto), so neither starves the other's planner (issue 20:
with spinning FIFO loops the second planner printed nothing for 40 s and was restarted)."""

import re

from plem_runtime.client import RobotClient
from conftest import Launch, brake, free_port, latest_status, robot_name, trajectory_mode


def test_two_robots_share_a_machine_and_a_router(tmp_path, request):
    twina, twinb = robot_name(request) + "a", robot_name(request) + "b"
    with Launch(tmp_path / "a", f"robot_name:={twina}", f"bridge_port:={free_port()}") as a:
        a.ready(90)
        with Launch(tmp_path / "b", f"robot_name:={twinb}", f"bridge_port:={free_port()}",
                    f"zenoh_connect:={a.endpoint}", listen=False) as b:
            b.ready(90)
            for launch in (a, b):
                launch.wait_line("planner ready", 60)
            for launch, robot in ((a, twina), (b, twinb)):
                with RobotClient(robot, connect=[a.endpoint]) as client:
                    reply = client.plan(named_state="home")
                    assert reply.ok, reply.reason
                    trajectory_mode(client)
                    start = client.joint_state().position
                    goal = client.move_to([p + 0.1 for p in start])
                    assert goal.result(timeout=30).error_code == 0
                    brake(client, f"{robot} braked after its move")
            for launch, robot in ((a, twina), (b, twinb)):
                # every component of both came up once and stayed up: no restart (a crash,
                # a hang or a start not ready in time), as the supervisor counts them
                status = latest_status(robot, a.endpoint)
                ran = {c.name: (c.state, c.restarts) for c in status.components
                       if c.enabled and c.state != "unavailable"}
                assert ran and all(v == ("running", 0) for v in ran.values()), \
                    (robot, ran, launch.text)
                assert re.search(r"loop 1000 Hz, (sleep|adaptive) timing", launch.text), \
                    launch.text
        assert b.proc.returncode == 0, b.text
    assert a.proc.returncode == 0, a.text
