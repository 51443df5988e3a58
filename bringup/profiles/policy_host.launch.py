"""policy_host: a second machine (a GPU box) that runs the AI server for the robot.

    plem-launch policy_host description_package:=my_robot_description \
        zenoh_connect:=tcp/<robot-pc>:7447

Only the AI server runs here; it joins the robot PC's router (its own router forwards), and
needs the robot's description package to know its joints. zenoh_connect:= is required.
"""

from plem_runtime.launch import Bringup


def generate_bringup() -> Bringup:
    return Bringup(
        description_package="wim_description",
        rt_driver=False, controller_manager=False, planner=False, bridge=False,
        robot_state_publisher=False, ai_server=True,
        requires=("zenoh_connect",),
    )
