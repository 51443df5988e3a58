"""The Zenoh key catalogue: every key the runtime uses, in one place.

Every node, tool and test builds keys with :func:`key` from the entries below, and the
security profile generates its access rules from the same list (``role``), so a key cannot be
used without being documented here. ``{robot}`` is the robot name; other ``{fields}`` are
filled by the caller.

Kinds: ``pub`` a stream (subscribe to it), ``query`` a queryable (``get`` it with a payload),
``token`` a liveliness token. Roles: ``read`` is what a monitor may see, ``command`` needs an
operator. Congestion: ``drop`` for state streams (the latest sample wins), ``block`` for
anything that must not be lost (goals, results, feedback, mode changes).
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

from plem_runtime.bus import messages as m


#: bytes: the largest request a queryable takes, unless its KeySpec says otherwise. A
#: request is copied out of Zenoh with the GIL held (16 MB: 15-35 ms on the robot PC, in
#: which every thread of the process stands still, an RT loop too); a command is small.
MAX_REQUEST_BYTES = 1024 * 1024
#: bytes: the largest request of a key served in a process with a 1 kHz loop (the RT driver,
#: the controller manager) that is not decoded stepwise. Such a request is decoded in one C
#: call, which holds the GIL throughout: 1 MiB of numbers in a move_to took 50 ms, the
#: stream braked, and the watchdog (50 ms) may hold the arm. 16 KiB is under 1 ms, and more
#: than any command of these keys needs (a move_to of 400 joints).
MAX_COMMAND_BYTES = 16 * 1024
#: bytes: the largest inference request (an observation with camera images); the same as a
#: websocket frame of the openpi server
MAX_INFER_BYTES = 16 * 1024 * 1024


@dataclass(frozen=True)
class KeySpec:
    template: str
    kind: str  # pub | query | token
    message: type | None  # the payload type (a query's request type for queryables)
    reply: type | None = None  # a queryable's reply type
    role: str = "read"  # read | command
    congestion: str = "drop"  # drop | block
    encoding: str = m.JSON
    rate: str = ""
    doc: str = ""
    #: bytes: the largest request a queryable takes; a larger one gets an error reply at
    #: once, before it is copied out of Zenoh
    max_bytes: int = MAX_REQUEST_BYTES
    #: a queryable's list field that a large request has decoded item by item
    #: (:mod:`plem_runtime.bus.stepwise`), so that it never holds the process's GIL for long
    stepwise: str = ""

    def format(self, **fields: str) -> str:
        return self.template.format(**fields)

    def __hash__(self) -> int:
        # the template's (a str caches its hash): the generated hash built and hashed a
        # tuple of every field at each lookup (0.5 us), and a spec is a key of the
        # publishers' and listeners' maps on every 100 Hz publication; equal specs have
        # equal templates (a pub and a query on one template differ by equality)
        return hash(self.template)


JOINT_STATES = KeySpec(
    "plem/{robot}/joint_states", "pub", m.JointState, rate="100 Hz (joint_states_hz), while subscribed",
    doc="names, position, velocity and effort, with a stamp")
ROBOT_STATE = KeySpec(
    "plem/{robot}/robot_state", "pub", m.RobotState, congestion="block",
    rate="on change and 10 Hz, while subscribed (a new one within 100 ms)", doc="mode, fault, accepting commands")
RT_DIAGNOSTICS = KeySpec(
    "plem/{robot}/diagnostics/rt_driver", "pub", m.LoopStats,
    rate="1 Hz, while subscribed (a new one within 100 ms)", doc="RT loop period statistics, overruns, safety counters")
SET_MODE = KeySpec(
    "plem/{robot}/rt_driver/set_mode", "query", m.SetModeRequest, m.SetModeReply,
    role="command", congestion="block",
    max_bytes=MAX_COMMAND_BYTES, doc="request a robot mode change")
SIM_FAULT = KeySpec(
    "plem/{robot}/rt_driver/sim/inject_fault", "query", m.FaultRequest, m.Ack,
    role="command", congestion="block",
    max_bytes=MAX_COMMAND_BYTES, doc="simulated backend only: inject a fault")
SIM_RESET = KeySpec(
    "plem/{robot}/rt_driver/sim/reset", "query", m.EmptyRequest, m.Ack,
    role="command", congestion="block", max_bytes=MAX_COMMAND_BYTES,
    doc="simulated backend only: put the arm and the scene back at the start (in BRAKED)")
SIM_STATE = KeySpec(
    "plem/{robot}/rt_driver/sim/state", "pub", m.SimState, rate="sim_state_hz (30 Hz), while subscribed",
    doc="simulator:=mujoco: the whole simulated state (the arm and the scene's objects)")
ALIVE = KeySpec(
    "plem/{robot}/alive/{component}/{instance}", "token", None,
    doc="liveliness token of a running component (rt_driver once its loop runs, "
        "controller_manager once its controllers are active); instance is <host>-<pid>, so "
        "a supervisor tells its own child from the same component on another host")

LIST_CONTROLLERS = KeySpec(
    "plem/{robot}/controller_manager/list_controllers", "query", m.EmptyRequest,
    m.ListControllersReply,
    max_bytes=MAX_COMMAND_BYTES, doc="each controller's name, type, state and claimed interfaces")
SWITCH_CONTROLLER = KeySpec(
    "plem/{robot}/controller_manager/switch_controller", "query", m.SwitchControllerRequest,
    m.Ack, role="command", congestion="block",
    max_bytes=MAX_COMMAND_BYTES, doc="activate/deactivate, strict or best_effort")
LIST_HARDWARE = KeySpec(
    "plem/{robot}/controller_manager/list_hardware_interfaces", "query", m.EmptyRequest,
    m.ListHardwareReply,
    max_bytes=MAX_COMMAND_BYTES, doc="hardware components and their interfaces")
FJT_GOAL = KeySpec(
    "plem/{robot}/{controller}/follow_joint_trajectory/goal", "query",
    m.FollowJointTrajectoryGoal, m.GoalReply, role="command", congestion="block",
    stepwise="points", doc="accept or reject a trajectory; returns a goal id (one over "
    "1 MiB is sent in parts first: goal_part)")
FJT_GOAL_PART = KeySpec(
    "plem/{robot}/{controller}/follow_joint_trajectory/goal_part", "query", m.GoalPart, m.Ack,
    role="command", congestion="block", stepwise="points",
    doc="the next part of a goal too large for one request, before the goal itself")
MOVE_TO = KeySpec(
    "plem/{robot}/{controller}/move_to", "query", m.MoveToGoal, m.GoalReply, role="command",
    congestion="block",
    max_bytes=MAX_COMMAND_BYTES,
    doc="time-optimal move to joint positions (ruckig); returns a goal id")
FJT_FEEDBACK = KeySpec(
    "plem/{robot}/{controller}/follow_joint_trajectory/feedback/{goal_id}", "pub",
    m.TrajectoryFeedback, congestion="block", rate="50 Hz while executing",
    doc="desired, actual and error of the goal")
FJT_RESULT = KeySpec(
    "plem/{robot}/{controller}/follow_joint_trajectory/result/{goal_id}", "pub",
    m.TrajectoryResult, congestion="block", rate="once",
    doc="the goal's result (also answered by a get once it ended)")
FJT_RESULT_QUERY = KeySpec(
    "plem/{robot}/{controller}/follow_joint_trajectory/result/{goal_id}", "query",
    m.ResultRequest, m.TrajectoryResult,
    max_bytes=MAX_COMMAND_BYTES, doc="a get answers the result of an ended goal")
FJT_CANCEL = KeySpec(
    "plem/{robot}/{controller}/follow_joint_trajectory/cancel", "query", m.CancelRequest,
    m.Ack, role="command", congestion="block",
    max_bytes=MAX_COMMAND_BYTES, doc="cancel a goal: stop within limits, hold")
CM_DIAGNOSTICS = KeySpec(
    "plem/{robot}/diagnostics/controller_manager", "pub", m.ManagerStats, rate="1 Hz",
    doc="update-loop statistics")

PLAN = KeySpec("plem/{robot}/planner/plan", "query", m.PlanRequest, m.PlanReply,
               doc="goal and options in, trajectory or failure reason out")
EXECUTE = KeySpec("plem/{robot}/planner/execute", "query", m.PlanRequest, m.PlanReply,
                  role="command", congestion="block",
                  doc="plans, executes through the controller, returns the result")
IK = KeySpec("plem/{robot}/planner/ik", "query", m.IkRequest, m.IkReply,
             doc="inverse kinematics of a group's tip")
FK = KeySpec("plem/{robot}/planner/fk", "query", m.FkRequest, m.FkReply,
             doc="forward kinematics of a group's tip")
NAMED_STATES = KeySpec("plem/{robot}/planner/named_states", "query", m.EmptyRequest,
                       m.NamedStatesReply, doc="the SRDF group_states")
PLANNER_GOAL = KeySpec("plem/{robot}/planner/goal", "pub", m.PlannedGoal, congestion="block",
                       rate="on each plan", doc="the last planned goal (the end of its "
                       "trajectory), for views")

AI_INFER = KeySpec("plem/{robot}/ai/infer", "query", m.InferRequest, m.ActionChunk,
                   encoding=m.MSGPACK, max_bytes=MAX_INFER_BYTES,
                   doc="observation in, action chunk out (hosted policy)")
AI_POLICY_INFER = KeySpec("plem/{robot}/ai/policy/{name}/infer", "query", m.InferRequest,
                          m.ActionChunk, encoding=m.MSGPACK, max_bytes=MAX_INFER_BYTES,
                          doc="a remote policy process answers here (remote_zenoh)")
AI_START = KeySpec("plem/{robot}/ai/start", "query", m.AiStartRequest, m.Ack, role="command",
                   congestion="block", doc="run a policy on the robot")
AI_STOP = KeySpec("plem/{robot}/ai/stop", "query", m.EmptyRequest, m.Ack, role="command",
                  congestion="block", doc="stop the running policy (the arm holds)")
SENSOR = KeySpec("plem/{robot}/sensors/{name}", "pub", m.SensorSample, encoding=m.MSGPACK,
                 rate="the sensor's", doc="a sensor's reading as a typed array (camera frames, "
                                           "force), for the observations of a running policy")
AI_STATUS = KeySpec("plem/{robot}/ai/status", "pub", m.AiStatus, congestion="block",
                    rate="2 Hz and on change", doc="state, rates, latencies, rejections")

LOG = KeySpec("plem/{robot}/log/{component}", "pub", m.LogMessage,
              rate="at most 20/s per component (bursts of 50), then dropped and counted",
              doc="a component's log records (INFO and up)")
JOINT_LIMITS = KeySpec("plem/{robot}/rt_driver/joint_limits", "query", m.EmptyRequest,
                       m.JointLimitsReply,
                       max_bytes=MAX_COMMAND_BYTES, doc="the joint limits the RT driver enforces")

ROBOT_DESCRIPTION = KeySpec(
    "plem/{robot}/robot_description", "pub", m.RobotDescription, congestion="block",
    rate="once at start (latched: get ROBOT_DESCRIPTION_QUERY)",
    doc="robot_state_publisher: the expanded URDF")
ROBOT_DESCRIPTION_QUERY = KeySpec(
    "plem/{robot}/robot_description", "query", m.EmptyRequest, m.RobotDescription,
    doc="the latched robot_description, for a late subscriber")
TF = KeySpec("plem/{robot}/tf", "pub", m.TfMessage,
             rate="publish_frequency (20 Hz) at most, from joint_states, while subscribed",
             doc="robot_state_publisher: the moving joints' transforms (tf2_msgs/TFMessage)")
TF_STATIC = KeySpec(
    "plem/{robot}/tf_static", "pub", m.TfMessage, congestion="block",
    rate="once at start (latched: get TF_STATIC_QUERY)",
    doc="robot_state_publisher: the fixed joints' transforms")
TF_STATIC_QUERY = KeySpec("plem/{robot}/tf_static", "query", m.EmptyRequest, m.TfMessage,
                          doc="the latched tf_static, for a late subscriber")

SUPERVISOR_STATUS = KeySpec(
    "plem/{robot}/supervisor/status", "pub", m.SupervisorStatus, congestion="block",
    rate="on change and 1 Hz", doc="pid, state, restarts and uptime of every component")

SUPERVISOR_RESTART = KeySpec(
    "plem/{robot}/supervisor/restart", "query", m.RestartRequest, m.Ack, role="command",
    congestion="block", doc="restart one component: stop it in order, start it again")

CATALOGUE: tuple[KeySpec, ...] = (
    JOINT_STATES, ROBOT_STATE, RT_DIAGNOSTICS, SET_MODE, SIM_FAULT, SIM_RESET, SIM_STATE,
    ALIVE,
    LIST_CONTROLLERS, SWITCH_CONTROLLER, LIST_HARDWARE, FJT_GOAL, FJT_GOAL_PART, MOVE_TO,
    FJT_FEEDBACK,
    FJT_RESULT, FJT_RESULT_QUERY, FJT_CANCEL, CM_DIAGNOSTICS, PLAN, EXECUTE, IK, FK,
    NAMED_STATES, PLANNER_GOAL, AI_INFER, AI_POLICY_INFER, AI_START, AI_STOP, AI_STATUS, SENSOR, LOG, JOINT_LIMITS,
    ROBOT_DESCRIPTION, ROBOT_DESCRIPTION_QUERY, TF, TF_STATIC, TF_STATIC_QUERY,
    SUPERVISOR_STATUS, SUPERVISOR_RESTART,
)


def key(spec: KeySpec, robot: str, **fields: str) -> str:
    """The concrete key of ``spec`` for ``robot``."""
    return spec.format(robot=robot, **fields)


def markdown_table() -> str:
    """The catalogue as a Markdown table (for the README)."""
    rows = ["| key | kind | message | role | congestion | rate | what |",
            "|---|---|---|---|---|---|---|"]
    for spec in CATALOGUE:
        msg = spec.message.__name__ if spec.message else ""
        if spec.reply:
            msg += f" -> {spec.reply.__name__}"
        rows.append(f"| `{spec.template}` | {spec.kind} | {msg} | {spec.role} | "
                    f"{spec.congestion} | {spec.rate} | {spec.doc} |")
    return "\n".join(rows)


@functools.cache
def _pattern(template: str) -> re.Pattern:
    """A template as a regex: each ``{field}`` one chunk of a concrete key."""
    parts = re.split(r"(\{[a-z_]+\})", template)
    return re.compile("^" + "".join(f"(?P<{p[1:-1]}>[^/]+)" if p.startswith("{")
                                    else re.escape(p) for p in parts) + "$")


def fields(spec: KeySpec, key_expr: str) -> dict[str, str] | None:
    """The fields of a concrete key of ``spec`` (``robot``, ``component``, ...), or None."""
    hit = _pattern(spec.template).match(str(key_expr))
    return hit.groupdict() if hit else None


def match(key_expr: str, kind: str | None = None) -> tuple[KeySpec, dict[str, str]] | None:
    """The catalogue entry a concrete key belongs to, and its fields: ``kind`` first where a
    key is both (a result is a pub and a query), then the most specific template."""
    found = [(spec, f) for spec in CATALOGUE if (f := fields(spec, key_expr)) is not None]
    found.sort(key=lambda item: (kind is not None and item[0].kind != kind,
                                 item[0].template.count("{")))
    return found[0] if found else None
