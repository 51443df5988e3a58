"""The topic catalogue: each ROS2 topic that a Zenoh key of the runtime appears as, with
its ROS2 type and the conversion of the key's message to the ROS2 shape, written once; and
the bridge's services and action, with their types and the keys they ask.

The bridge serves a topic under its ``bridge`` name, ``plem record`` writes it to a bag under
its ``bag`` name, ``plem play`` reads the bag's names back, and the README's topic and service
tables are :func:`markdown_table` and :func:`services_markdown_table` (tests/update_readme.py
writes them, tests/test_readme.py checks them). The
keys themselves, with their message types and encodings, are :mod:`plem_runtime.bus.keys`'.

Names are templates over ``{robot}`` and the key's fields. The bridge puts a robot's topics
under ``/<robot>/`` and robot_state_publisher's under their global names, as ROS2 does; a
bag holds one robot, so its names are the ones ROS2 tools expect without a namespace
(``/joint_states``, ``/diagnostics``, ``/rosout``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Callable

from plem_runtime.bus import keys
from plem_runtime.ros2 import conversions as conv

DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
# control_msgs/msg/JointTrajectoryControllerState (control_msgs 5.x, ROS2 Jazzy): not in
# rosbags' store (the bag writer registers it). Its fields, as ros2_controllers defines them.
CONTROLLER_STATE = "control_msgs/msg/JointTrajectoryControllerState"
CONTROLLER_STATE_MSG = """\
std_msgs/Header header
string[] joint_names
trajectory_msgs/JointTrajectoryPoint reference
trajectory_msgs/JointTrajectoryPoint feedback
trajectory_msgs/JointTrajectoryPoint error
trajectory_msgs/JointTrajectoryPoint output
string[] multi_dof_joint_names
trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_reference
trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_feedback
trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_error
trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_output
"""


@dataclass(frozen=True)
class TopicSpec:
    type: str  # the ROS2 message type
    #: the key it carries: what is subscribed to, or for a topic clients publish to
    #: (``publish``), the key the command goes to
    key: keys.KeySpec
    #: (robot, the key's message) -> the ROS2 message as a dict; None for a published one
    convert: Callable[[str, Any], dict] | None
    bridge: str | None = None  # its name on the bridge (None: not served there)
    bag: str | None = None  # its name in a ``plem record`` bag (None: not recorded)
    #: a latched topic's queryable (transient local in ROS2 terms): a new subscriber gets
    #: the latest message at once, even one published before it subscribed
    latched: keys.KeySpec | None = None
    publish: bool = False  # clients publish to it (a command); the bridge answers it
    #: the key's fields besides the robot and the name's that are subscribed with ``*``
    wild: tuple[str, ...] = ()
    doc: str = ""

    def name_fields(self, name: str) -> list[str]:
        """The fields a name template has besides the robot (``controller``)."""
        return [f for f in re.findall(r"\{([a-z_]+)\}", name) if f != "robot"]

    def in_bag(self, name: str) -> bool:
        """Whether a bag's topic ``name`` is this one's (any value of the name's fields)."""
        parts = re.split(r"(\{[a-z_]+\})", self.bag or "")
        return self.bag is not None and re.fullmatch("".join(
            "[^/]+" if p.startswith("{") else re.escape(p) for p in parts), name) is not None

    def bag_subscription(self, robot: str) -> str:
        """The key expression ``plem record`` subscribes to: every value of the fields its
        bag name and ``wild`` leave open."""
        return self.key.format(robot=robot, **{f: "*" for f in (*self.name_fields(self.bag),
                                                                 *self.wild)})


def _diagnostics(status: str) -> Callable[[str, Any], dict]:
    """A key's message as a DiagnosticArray of one status named ``status``."""
    return lambda robot, msg: conv.diagnostics(robot, status, msg)


def _plain(convert: Callable[[Any], dict]) -> Callable[[str, Any], dict]:
    return lambda robot, msg: convert(msg)


JOINT_STATES = TopicSpec("sensor_msgs/msg/JointState", keys.JOINT_STATES,
                         _plain(conv.joint_state), bridge="/{robot}/joint_states",
                         bag="/joint_states")
ROBOT_STATE = TopicSpec("plem_msgs/msg/RobotState", keys.ROBOT_STATE, _plain(conv.robot_state),
                        bridge="/{robot}/robot_state")
LOOP_STATS = TopicSpec("plem_msgs/msg/LoopStats", keys.RT_DIAGNOSTICS, _plain(conv.loop_stats),
                       bridge="/{robot}/diagnostics/rt_driver")
SUPERVISOR_STATUS = TopicSpec("plem_msgs/msg/SupervisorStatus", keys.SUPERVISOR_STATUS,
                              _plain(conv.supervisor_status), bridge="/{robot}/supervisor/status")
MODE_COMMAND = TopicSpec("plem_msgs/msg/ModeCommand", keys.SET_MODE, None,
                         bridge="/{robot}/robot_mode_command", publish=True,
                         doc="a mode request to the RT driver (a refusal: a status message)")
JOINT_TRAJECTORY = TopicSpec("trajectory_msgs/msg/JointTrajectory", keys.FJT_GOAL, None,
                             bridge="/{robot}/{controller}/joint_trajectory", publish=True,
                             doc="a goal to the controller (a refusal: a status message)")
CONTROLLER_FEEDBACK = TopicSpec(
    CONTROLLER_STATE, keys.FJT_FEEDBACK, _plain(conv.controller_state),
    bridge="/{robot}/{controller}/controller_state", bag="/{controller}/controller_state",
    wild=("goal_id",), doc="a goal's feedback, while one runs")
PLANNER_GOAL = TopicSpec("sensor_msgs/msg/JointState", keys.PLANNER_GOAL,
                         _plain(conv.planned_goal), bridge="/{robot}/planner/goal",
                         doc="where the planner's last plan ends")
ROBOT_DESCRIPTION = TopicSpec("std_msgs/msg/String", keys.ROBOT_DESCRIPTION,
                              _plain(conv.robot_description), bridge="/robot_description",
                              bag="/robot_description", latched=keys.ROBOT_DESCRIPTION_QUERY)
TF = TopicSpec("tf2_msgs/msg/TFMessage", keys.TF, _plain(conv.tf_message), bridge="/tf",
               bag="/tf")
TF_STATIC = TopicSpec("tf2_msgs/msg/TFMessage", keys.TF_STATIC, _plain(conv.tf_message),
                      bridge="/tf_static", bag="/tf_static", latched=keys.TF_STATIC_QUERY)
#: the DiagnosticStatus name of the RT loop's statistics (``plem plot`` reads its rate_hz)
RT_LOOP_STATUS = "rt_driver: loop"
RT_LOOP_DIAGNOSTICS = TopicSpec(DIAGNOSTIC_ARRAY, keys.RT_DIAGNOSTICS,
                                _diagnostics(RT_LOOP_STATUS), bag="/diagnostics",
                                doc=f"status '{RT_LOOP_STATUS}'")
CM_DIAGNOSTICS = TopicSpec(DIAGNOSTIC_ARRAY, keys.CM_DIAGNOSTICS,
                           _diagnostics("controller_manager: update loop"), bag="/diagnostics",
                           doc="status 'controller_manager: update loop'")
ROBOT_STATE_DIAGNOSTICS = TopicSpec(DIAGNOSTIC_ARRAY, keys.ROBOT_STATE,
                                    _diagnostics("rt_driver: robot state"), bag="/diagnostics",
                                    doc="status 'rt_driver: robot state'")
SUPERVISOR_DIAGNOSTICS = TopicSpec(DIAGNOSTIC_ARRAY, keys.SUPERVISOR_STATUS,
                                   _diagnostics("supervisor"), bag="/diagnostics",
                                   doc="status 'supervisor'")
CAMERA_IMAGE = TopicSpec("sensor_msgs/msg/Image", keys.SENSOR, _plain(conv.image),
                        bridge="/{robot}/{name}/image_raw", bag="/{name}/image_raw",
                        doc="a camera's frames (rgb8), one topic per camera; other sensors' "
                            "readings have none")
ROSOUT = TopicSpec("rcl_interfaces/msg/Log", keys.LOG, _plain(conv.log), bag="/rosout",
                   wild=("component",), doc="every component's log")

CATALOGUE: tuple[TopicSpec, ...] = (
    JOINT_STATES, ROBOT_STATE, LOOP_STATS, SUPERVISOR_STATUS, MODE_COMMAND, JOINT_TRAJECTORY,
    CONTROLLER_FEEDBACK, PLANNER_GOAL, ROBOT_DESCRIPTION, TF, TF_STATIC, RT_LOOP_DIAGNOSTICS,
    CM_DIAGNOSTICS, ROBOT_STATE_DIAGNOSTICS, SUPERVISOR_DIAGNOSTICS, CAMERA_IMAGE, ROSOUT)


def bridge_topics() -> list[TopicSpec]:
    return [t for t in CATALOGUE if t.bridge is not None]


def bag_topics() -> list[TopicSpec]:
    """What ``plem record`` subscribes to and writes."""
    return [t for t in CATALOGUE if t.bag is not None]


def latched_bag_names() -> list[str]:
    return sorted({t.bag for t in bag_topics() if t.latched is not None})


def markdown_table() -> str:
    """The catalogue as a Markdown table (for the README)."""
    rows = ["| ROS2 topic (bridge) | in a bag | type | key | notes |", "|---|---|---|---|---|"]
    for t in CATALOGUE:
        notes = [n for n in ("published by clients" if t.publish else "",
                             "latched (transient local)" if t.latched else "", t.doc) if n]
        rows.append(f"| {f'`{t.bridge}`' if t.bridge else ''} | "
                    f"{f'`{t.bag}`' if t.bag else ''} | {t.type} | `{t.key.template}` | "
                    f"{'; '.join(notes)} |")
    return "\n".join(rows)


# --- the bridge's services and action ----------------------------------------------------------
@dataclass(frozen=True)
class ServiceSpec:
    type: str  # the ROS2 service (or action) type
    bridge: str  # its name on the bridge, a template over {robot} (and {controller})
    key: keys.KeySpec | None  # the queryable it asks (None: the bridge answers it)
    doc: str = ""


LIST_CONTROLLERS = ServiceSpec("controller_manager_msgs/srv/ListControllers",
                               "/{robot}/controller_manager/list_controllers",
                               keys.LIST_CONTROLLERS)
LIST_HARDWARE = ServiceSpec("controller_manager_msgs/srv/ListHardwareInterfaces",
                            "/{robot}/controller_manager/list_hardware_interfaces",
                            keys.LIST_HARDWARE)
SWITCH_CONTROLLER = ServiceSpec("controller_manager_msgs/srv/SwitchController",
                                "/{robot}/controller_manager/switch_controller",
                                keys.SWITCH_CONTROLLER)
SET_MODE = ServiceSpec("plem_msgs/srv/SetMode", "/{robot}/set_mode", keys.SET_MODE)
JOINT_LIMITS = ServiceSpec("plem_msgs/srv/JointLimits", "/{robot}/joint_limits", None,
                           doc="the launch plan's joints (for UIs)")
PLAN = ServiceSpec("plem_msgs/srv/Plan", "/{robot}/planner/plan", keys.PLAN,
                   doc="when the planner runs")
EXECUTE = ServiceSpec("plem_msgs/srv/Plan", "/{robot}/planner/execute", keys.EXECUTE,
                      doc="plan, then move; when the planner runs")
IK = ServiceSpec("plem_msgs/srv/IK", "/{robot}/planner/ik", keys.IK, doc="when the planner runs")
FK = ServiceSpec("plem_msgs/srv/FK", "/{robot}/planner/fk", keys.FK, doc="when the planner runs")
NAMED_STATES = ServiceSpec("plem_msgs/srv/NamedStates", "/{robot}/planner/named_states",
                           keys.NAMED_STATES, doc="when the planner runs")
ROSAPI_TOPICS = ServiceSpec("rosapi/srv/Topics", "/rosapi/topics", None)
ROSAPI_SERVICES = ServiceSpec("rosapi/srv/Services", "/rosapi/services", None)
ROSAPI_TOPIC_TYPE = ServiceSpec("rosapi/srv/TopicType", "/rosapi/topic_type", None)
ROSAPI_SERVICE_TYPE = ServiceSpec("rosapi/srv/ServiceType", "/rosapi/service_type", None)
ROSAPI_GET_TIME = ServiceSpec("rosapi/srv/GetTime", "/rosapi/get_time", None)
ROSAPI_NODES = ServiceSpec("rosapi/srv/Nodes", "/rosapi/nodes", None,
                           doc="the robot's components")
ROSAPI_ACTION_SERVERS = ServiceSpec("rosapi/srv/GetActionServers", "/rosapi/action_servers",
                                    None)
#: the controllers' action: goal, feedback, result and cancel over their keys
FOLLOW_JOINT_TRAJECTORY = ServiceSpec(
    "control_msgs/action/FollowJointTrajectory", "/{robot}/{controller}/follow_joint_trajectory",
    keys.FJT_GOAL, doc="an action: the controller's goal, feedback, result and cancel")

SERVICES: tuple[ServiceSpec, ...] = (
    LIST_CONTROLLERS, LIST_HARDWARE, SWITCH_CONTROLLER, SET_MODE, JOINT_LIMITS, PLAN, EXECUTE,
    IK, FK, NAMED_STATES, ROSAPI_TOPICS, ROSAPI_SERVICES, ROSAPI_TOPIC_TYPE,
    ROSAPI_SERVICE_TYPE, ROSAPI_GET_TIME, ROSAPI_NODES, ROSAPI_ACTION_SERVERS)


def services_markdown_table() -> str:
    """The bridge's services and its action as a Markdown table (for the README)."""
    rows = ["| ROS2 service (bridge) | type | asks | notes |", "|---|---|---|---|"]
    for sv in (*SERVICES, FOLLOW_JOINT_TRAJECTORY):
        asks = f"`{sv.key.template}`" if sv.key else "the bridge itself"
        rows.append(f"| `{sv.bridge}` | {sv.type} | {asks} | {sv.doc} |")
    return "\n".join(rows)
