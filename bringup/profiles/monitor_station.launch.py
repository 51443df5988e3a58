"""monitor_station: a read-only station that watches the robot (a laptop, a control room).

    plem-launch monitor_station description_package:=my_robot_description \
        zenoh_connect:=tcp/<robot-pc>:7447

Only the bridge runs here, read-only: its dashboard (http://127.0.0.1:9090/) and rosbridge
clients see the robot but cannot command it, whatever token they bring. It joins the robot
PC's router; zenoh_connect:= is required.
"""

from plem_runtime.launch import Bringup


def generate_bringup() -> Bringup:
    return Bringup(
        description_package="wim_description",
        rt_driver=False, controller_manager=False, planner=False, bridge=True,
        robot_state_publisher=False, ai_server=False,
        parameters={"bridge": {"read_only": True}},
        requires=("zenoh_connect",),
    )
