"""robot_pc: the robot's own PC in production.

    plem-launch robot_pc description_package:=my_robot_description

The RT driver, the controller manager, the planner (with an SRDF) and the bridge; the AI
server runs on a policy host instead (profile policy_host). The router listens on loopback;
to let other hosts in, add zenoh_listen:=tls/<address>:7447 with zenoh_security:=DIR (see
plem security init). The RT driver and the controller manager are restarted on any exit.
"""

from plem_runtime.launch import Bringup


def generate_bringup() -> Bringup:
    return Bringup(
        description_package="wim_description",
        rt_driver=True, controller_manager=True, planner="auto", bridge=True,
        robot_state_publisher=True, ai_server=False,
        restart={"rt_driver": {"mode": "always"}, "controller_manager": {"mode": "always"}},
    )
