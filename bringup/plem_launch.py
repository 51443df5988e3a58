"""plem_launch.py: the integrated launcher, what ``plem-launch`` runs with no launch file.

Its component list is the component registry: every component type, in start order, with
what it starts after and its restart policy. Adding a component type is one entry here
(plus its module in nodes/). ``plem-launch --print`` names this file when it is used.

Restart policy (every component): restarted on a failure (a crash, a hang, a start that
never got ready), at most 5 times in 60 s, then failed; back-off 0.5 s doubling to 8 s;
20 s to get ready; 5 s between SIGINT, SIGTERM and SIGKILL at shutdown.

Secrets (plem_runtime.secrets): the bridge alone gets its tokens, the AI server alone its API
key, whether a parameter or the environment.
"""

from plem_runtime.launch import Bringup, Component

RESTART = {"mode": "on-failure", "max_restarts": 5, "window": 60.0, "backoff_initial": 0.5,
           "backoff_max": 8.0, "ready_timeout": 20.0, "stop_timeout": 5.0}

COMPONENTS = (
    Component("rt_driver", node="nodes.rt_driver", enabled="auto", auto_when="rt_hardware",
              summary="start the RT driver: shared memory, the 1 kHz loop, the safety limits "
                      "(auto: when the hardware plugin is hardware/HardwareInterface)",
              restart=RESTART, arguments={"rate": "rate"}, realtime="loop",
              mock_params={"backend": "sim", "backend_params": {}}),
    Component("controller_manager", node="nodes.controller_manager",
              summary="start the controller manager (ros2_control's place)",
              after=("rt_driver",), restart=RESTART, realtime="priority"),
    Component("planner", node="nodes.planner", enabled="auto", auto_when="srdf",
              summary="start the planner (MoveIt's place; auto: only with an SRDF)",
              after=("rt_driver", "controller_manager"), restart=RESTART),
    Component("robot_state_publisher", node="nodes.robot_state_publisher",
              summary="start robot_state_publisher: robot_description, tf and tf_static",
              after=("rt_driver", "controller_manager"), restart=RESTART),
    Component("bridge", node="nodes.bridge",
              summary="start the rosbridge gateway and the dashboard",
              after=("rt_driver", "controller_manager"), restart=RESTART,
              arguments={"bridge_host": "host", "bridge_port": "port"},
              secret_env=("PLEM_BRIDGE_TOKEN", "PLEM_BRIDGE_READONLY_TOKEN")),
    Component("ai_server", node="nodes.ai_server",
              summary="start the AI server (learned policies, openpi)",
              after=("rt_driver", "controller_manager"), restart=RESTART,
              arguments={"ai_host": "host", "ai_port": "port"},
              secret_params=("api_key",), secret_env=("PLEM_AI_API_KEY",)),
)


def generate_bringup() -> Bringup:
    return Bringup(description_package="wim_description", components=COMPONENTS)
