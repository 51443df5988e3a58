"""plem_launch.py: the integrated launcher, what ``plem-launch`` runs with no launch file.

Its component list is the component registry: every component type, in start order, with
what it starts after. Adding a component type is one entry here (plus its module in
nodes/). The launch arguments that set a component's parameters (``rate:=``,
``bridge_port:=``) name it in their declarations (plem_runtime.launch.arguments).
``plem-launch --print`` names this file when it is used.

The camera is off by default (it renders, which costs a core's tens of ms a frame, and it
needs simulator:=mujoco): ``camera:=true`` starts it with the ``scene`` camera, and
``cameras:=scene,wrist`` alone starts it too (``enabled_by``; given from the command line or
a launch file), unless its switch is given false, which wins.

Restart policy: every component keeps RestartPolicy's defaults
(plem_runtime.launch.restart_policy), which are also what a component type of your own gets;
a launch file's ``restart=`` (or an entry's own ``restart=``) changes single keys.

Secrets (plem_runtime.secrets): the bridge alone gets its tokens, the AI server alone its API
key, whether a parameter or the environment.
"""

from plem_runtime.launch import Bringup, Component

COMPONENTS = (
    Component("rt_driver", node="nodes.rt_driver", enabled="auto", auto_when="rt_hardware",
              summary="start the RT driver: shared memory, the 1 kHz loop, the safety limits "
                      "(auto: when the hardware plugin is hardware/HardwareInterface)",
              realtime="loop",
              mock_params={"backend": "sim", "backend_params": {}}),
    Component("controller_manager", node="nodes.controller_manager",
              summary="start the controller manager (ros2_control's place)",
              after=("rt_driver",), realtime="priority"),
    Component("planner", node="nodes.planner", enabled="auto", auto_when="srdf",
              summary="start the planner (MoveIt's place; auto: only with an SRDF)",
              after=("rt_driver", "controller_manager")),
    Component("robot_state_publisher", node="nodes.robot_state_publisher",
              summary="start robot_state_publisher: robot_description, tf and tf_static",
              after=("rt_driver", "controller_manager")),
    Component("bridge", node="nodes.bridge",
              summary="start the rosbridge gateway and the dashboard",
              after=("rt_driver", "controller_manager"),
              secret_env=("PLEM_BRIDGE_TOKEN", "PLEM_BRIDGE_READONLY_TOKEN")),
    Component("ai_server", node="nodes.ai_server",
              summary="start the AI server (learned policies, openpi)",
              after=("rt_driver", "controller_manager"),
              secret_params=("api_key",), secret_env=("PLEM_AI_API_KEY",)),
    Component("camera", node="nodes.camera", enabled=False, enabled_by="cameras",
              summary="start the simulated cameras: MuJoCo renders each on "
                      "plem/<robot>/sensors/<camera> (needs simulator:=mujoco; cameras:= "
                      "turns it on)",
              after=("rt_driver",)),
)


def generate_bringup() -> Bringup:
    return Bringup(description_package="wim_description", components=COMPONENTS)
