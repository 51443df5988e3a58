"""Typed messages on the wire: one frozen msgspec Struct per message type.

Every sample the runtime puts on Zenoh is one of these, encoded as JSON (``application/json``,
UTF-8) unless its key in :mod:`plem_runtime.bus.keys` says ``application/msgpack``. The encoding is
declared on every sample, so a client in any language decodes it with a stock JSON or
MessagePack library; field names and units are the ones below.

Stamps are seconds as float64: ``stamp`` is wall-clock time (``time.time()``, for humans and
other hosts); monotonic times never leave a host.
"""

from __future__ import annotations

import enum
from typing import Annotated, Any, TypeVar

import msgspec

T = TypeVar("T")

JSON = "application/json"
MSGPACK = "application/msgpack"

_json_encoder = msgspec.json.Encoder()
_msgpack_encoder = msgspec.msgpack.Encoder()


class RobotMode(str, enum.Enum):
    """The RT driver's robot modes (PLEM's BRAKED/TRAJECTORY/FREEDRIVE, plus FAULT, ESTOP)."""

    BRAKED = "BRAKED"  # brakes on, commands ignored (start-up mode)
    TRAJECTORY = "TRAJECTORY"  # commands from the controller are accepted
    FREEDRIVE = "FREEDRIVE"  # hand-guiding; commands ignored
    FAULT = "FAULT"  # a fault was detected; holds; leaving needs a reset when stopped
    ESTOP = "ESTOP"  # emergency stop requested; holds; leaving needs a reset when stopped


class FaultCode(enum.IntEnum):
    NONE = 0
    INVALID_COMMAND = 1  # NaN or inf in a command
    FOLLOWING_ERROR = 2  # a joint did not follow its command
    ENCODER_JUMP = 3  # a position reading jumped further than the joint can move
    COMMUNICATION_LOSS = 4  # the backend stopped answering
    BACKEND_ERROR = 5  # the backend reported an error
    INTERNAL_ERROR = 6  # the driver's own cycle raised: a defect, braked like any fault


# --- RT driver ---------------------------------------------------------------------------
class JointState(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/joint_states``: sensor_msgs/JointState. rad, rad/s, Nm (m, m/s, N for
    prismatic joints)."""

    stamp: float
    name: list[str]
    position: list[float]
    velocity: list[float]
    effort: list[float]
    cycle: int = 0


class RobotState(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/robot_state``: the mode, the fault and whether commands are accepted."""

    stamp: float
    mode: RobotMode
    fault: FaultCode = FaultCode.NONE
    fault_text: str = ""
    accepting_commands: bool = False
    #: True while the watchdog holds the arm because commands stopped arriving.
    watchdog_holding: bool = False
    #: Why it holds: no fresh command, or the command block's lock stuck by a dead writer.
    watchdog_reason: str = ""


class SetModeRequest(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/rt_driver/set_mode`` request. ``reset`` acknowledges a FAULT or ESTOP."""

    mode: RobotMode
    reset: bool = False


class SetModeReply(msgspec.Struct, frozen=True, kw_only=True):
    accepted: bool
    mode: RobotMode
    reason: str = ""


class LoopStats(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/diagnostics/rt_driver``: loop statistics over the last window.

    Period errors are |actual period - nominal period| in microseconds."""

    stamp: float
    rate_hz: float
    cycles: int
    window_cycles: int
    period_error_p50_us: float
    period_error_p99_us: float
    period_error_max_us: float
    overruns: int  # cycles whose period exceeded 1.5 x nominal, since start
    skipped_cycles: int  # cycles dropped after a stall, since start
    stalls: int  # periods longer than 5 ms, since start
    realtime: dict[str, str] = {}  # what the loop got: sched, mlock, timer_slack, cpu
    safety: dict[str, int] = {}  # clamp and rejection counters since start
    watchdog_trips: int = 0


class FaultRequest(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/rt_driver/sim/inject_fault`` (simulated backend only, for tests):
    ``kind`` is stuck_joint, encoder_jump, communication_loss or clear."""

    kind: str
    joint: int = 0
    amount: float = 0.5  # rad, for encoder_jump


class SimState(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/rt_driver/sim/state`` (simulator:=mujoco): the whole simulated state,
    for the camera to render and ``plem eval`` to judge."""

    stamp: float  # wall time of the simulated moment it shows
    sim_time: float  # s of simulated time since the driver started
    nq: int  # the model's position vector length (the camera checks its model agrees)
    qpos: list[float]
    #: the scene's free objects: body -> [x, y, z, qw, qx, qy, qz] in the world
    objects: dict[str, list[float]] = {}
    behind_s: float = 0.0  # simulated time dropped to keep up with the clock
    #: the scene's success regions: body -> [x0, y0, z0, x1, y1, z1], the box (world frame,
    #: m) its origin must be in for ``plem eval`` to judge an episode a success
    success: dict[str, list[float]] = {}


class Ack(msgspec.Struct, frozen=True, kw_only=True):
    """A generic reply: ``ok`` and a reason when not."""

    ok: bool
    reason: str = ""


# --- controller manager ------------------------------------------------------------------
class TrajectoryPoint(msgspec.Struct, frozen=True, kw_only=True):
    """trajectory_msgs/JointTrajectoryPoint; ``time_from_start`` in seconds."""

    positions: list[float]
    velocities: list[float] | None = None
    accelerations: list[float] | None = None
    time_from_start: float


class JointToleranceMsg(msgspec.Struct, frozen=True, kw_only=True):
    """control_msgs/JointTolerance: 0 = unchecked, -1 = no tolerance (ROS semantics)."""

    name: str
    position: float = 0.0
    velocity: float = 0.0
    acceleration: float = 0.0


class FollowJointTrajectoryGoal(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/<controller>/follow_joint_trajectory/goal`` request."""

    joint_names: list[str]
    points: list[TrajectoryPoint]
    path_tolerance: list[JointToleranceMsg] = []
    goal_tolerance: list[JointToleranceMsg] = []
    goal_time_tolerance: float = 0.0  # s; 0 = the controller's constraints.goal_time
    # header.stamp: wall time (s) of time_from_start 0. 0 means "when the controller takes
    # the goal". A stamp in the past skips the points already due, and the rest keep their
    # absolute times (how a streaming client joins trajectories without a seam). With a
    # future stamp the first segment runs from the current state to the first point's time.
    stamp: float = 0.0
    #: the id of an upload whose parts (``.../goal_part``) come before these points: a goal
    #: larger than one request (1 MiB) is sent in parts. Empty: the goal is these points.
    upload: str = ""


class GoalPart(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/<controller>/follow_joint_trajectory/goal_part`` request: the next
    points of a goal sent in parts, numbered from 0. The goal itself, with ``upload`` set to
    the same id, carries the last points and the rest of the goal's fields."""

    upload: str
    index: int
    joint_names: list[str]
    points: list[TrajectoryPoint]


class MoveToGoal(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/<controller>/move_to`` request: reach these positions time-optimally
    under the joints' velocity, acceleration and jerk limits (scaled by the factors)."""

    joint_names: list[str]
    positions: list[float]
    velocity_scaling: float = 1.0  # (0, 1]
    acceleration_scaling: float = 1.0  # (0, 1]


class GoalReply(msgspec.Struct, frozen=True, kw_only=True):
    accepted: bool
    goal_id: str = ""
    error_code: int = 0
    reason: str = ""


class GoalStatus(str, enum.Enum):
    EXECUTING = "executing"
    SUCCEEDED = "succeeded"
    ABORTED = "aborted"
    CANCELED = "canceled"


class TrajectoryFeedback(msgspec.Struct, frozen=True, kw_only=True):
    """``.../follow_joint_trajectory/feedback/<goal_id>``: desired, actual and error (rad)."""

    goal_id: str
    stamp: float
    joint_names: list[str]
    desired: list[float]
    actual: list[float]
    error: list[float]
    time_from_start: float  # s into the trajectory
    duration: float  # s, the trajectory's planned duration


class TrajectoryResult(msgspec.Struct, frozen=True, kw_only=True):
    """``.../follow_joint_trajectory/result/<goal_id>``: FollowJointTrajectory's error codes
    (0 SUCCESSFUL, -1 INVALID_GOAL, -2 INVALID_JOINTS, -3 OLD_HEADER_TIMESTAMP,
    -4 PATH_TOLERANCE_VIOLATED, -5 GOAL_TOLERANCE_VIOLATED)."""

    goal_id: str
    status: GoalStatus
    error_code: int = 0
    error_string: str = ""
    stamp: float = 0.0
    final_positions: list[float] = []


class CancelRequest(msgspec.Struct, frozen=True, kw_only=True):
    goal_id: str = ""  # empty: the active goal


class ResultRequest(msgspec.Struct, frozen=True, kw_only=True):
    pass


class ControllerInfo(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    type: str
    state: str  # inactive | active
    claimed_interfaces: list[str]
    required_command_interfaces: list[str]
    required_state_interfaces: list[str]


class ListControllersReply(msgspec.Struct, frozen=True, kw_only=True):
    controllers: list[ControllerInfo]


class SwitchControllerRequest(msgspec.Struct, frozen=True, kw_only=True):
    activate: list[str] = []
    deactivate: list[str] = []
    strictness: str = "strict"  # strict | best_effort


class HardwareComponentInfo(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    plugin: str
    state: str  # unconfigured | inactive | active | finalized | error


class InterfaceInfo(msgspec.Struct, frozen=True, kw_only=True):
    name: str  # <joint>/<interface>
    available: bool
    claimed: bool = False


class ListHardwareReply(msgspec.Struct, frozen=True, kw_only=True):
    components: list[HardwareComponentInfo]
    command_interfaces: list[InterfaceInfo]
    state_interfaces: list[InterfaceInfo]


class EmptyRequest(msgspec.Struct, frozen=True, kw_only=True):
    pass


class ManagerStats(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/diagnostics/controller_manager``: the update loop."""

    stamp: float
    update_rate: float
    cycles: int
    period_error_p50_us: float
    period_error_p99_us: float
    cycle_cost_p50_us: float
    cycle_cost_p99_us: float
    overruns: int
    hardware: dict[str, str] = {}
    active_goal: str = ""
    #: the loop idles: nothing to command (the RT driver takes none, nothing moves), a
    #: cycle every idle period (10 ms) instead of every update period
    idle: bool = False


# --- planner ------------------------------------------------------------------------------
class PoseGoal(msgspec.Struct, frozen=True, kw_only=True):
    """A pose of the group's tip link in its base frame: metres, and an optional unit
    quaternion (x, y, z, w); without it the orientation is free."""

    position: list[float]
    orientation: list[float] | None = None


class PlanRequest(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/planner/plan`` and ``.../execute``: one goal of the three."""

    group: str = "arm"
    named_state: str | None = None
    joint_positions: dict[str, float] | None = None
    pose: PoseGoal | None = None
    start_state: dict[str, float] | None = None  # default: the current joint_states
    max_velocity_scaling_factor: float = 1.0  # [0.01, 1]
    max_acceleration_scaling_factor: float = 1.0  # [0.01, 1], also scales the jerk
    controller: str = "arm_controller"  # execute: the joint trajectory controller to use
    #: s (MoveIt's MotionPlanRequest field); 0: 5 s; at most 10 s (motion.planning)
    allowed_planning_time: float = 0.0


class PlannedGoal(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/planner/goal``: where the last plan ends (MoveIt's displayed goal)."""

    stamp: float
    group: str
    joint_names: list[str]
    positions: list[float]
    duration: float  # s, the planned trajectory's


class PlanReply(msgspec.Struct, frozen=True, kw_only=True):
    """``error_code``: NO_IK_SOLUTION, GOAL_OUT_OF_LIMITS, GOAL_IN_COLLISION,
    PATH_IN_COLLISION, START_IN_COLLISION, UNKNOWN_GROUP, UNKNOWN_STATE, INVALID_REQUEST,
    TIMED_OUT, PREEMPTED, PLANNING_FAILED (the path could not be timed), CONTROLLER_REFUSED,
    INVALID_CONTROLLER (the controller is no key chunk: ``*`` reached every one),
    EXECUTION_FAILED. ``reason`` also says, on
    success, when a time the request gave was capped."""

    ok: bool
    error_code: str = ""
    reason: str = ""
    joint_names: list[str] = []
    points: list[TrajectoryPoint] = []
    duration: float = 0.0  # s
    planning_time: float = 0.0  # s
    goal_id: str = ""  # execute: the controller's goal
    result: TrajectoryResult | None = None  # execute: how it ended


class IkRequest(msgspec.Struct, frozen=True, kw_only=True):
    group: str = "arm"
    pose: PoseGoal
    seed: dict[str, float] | None = None  # default: the current joint_states
    #: s; none or 0: kinematics_solver_timeout; at most 1 s, or kinematics_solver_timeout
    #: when that is longer (motion.planning)
    timeout: float | None = None
    avoid_collisions: bool = True


class IkReply(msgspec.Struct, frozen=True, kw_only=True):
    ok: bool
    error_code: str = ""
    reason: str = ""
    positions: dict[str, float] = {}
    solve_time: float = 0.0


class FkRequest(msgspec.Struct, frozen=True, kw_only=True):
    group: str = "arm"
    positions: dict[str, float] | None = None  # default: the current joint_states


class FkReply(msgspec.Struct, frozen=True, kw_only=True):
    ok: bool
    reason: str = ""
    frame: str = ""  # the group's base link
    link: str = ""  # its tip link
    position: list[float] = []
    orientation: list[float] = []  # x, y, z, w


class NamedStatesReply(msgspec.Struct, frozen=True, kw_only=True):
    groups: dict[str, dict[str, dict[str, float]]]


# --- AI server (msgpack on the wire: observations may carry camera frames) -------------------
#: a numeric numpy dtype: bool, int, uint or float, as ``dtype.str`` gives it (``<f4``,
#: ``|u1``, ``|b1``, any byte order) or by name (``float32``). Anything else (an object,
#: a string, a record) is refused where the message is decoded: object pointers made of a
#: peer's bytes once crashed the AI server (issue 27)
NUMERIC_DTYPE = r"^([<>|=]?[biuf][0-9]{1,2}|bool|u?int(8|16|32|64)|float(16|32|64))$"


class Array(msgspec.Struct, frozen=True, kw_only=True):
    """A typed n-d array: numpy dtype string (``<f4``), shape, and the raw bytes (C order).
    Numeric only; the bytes must be what the shape needs (``plem_runtime.ai.arrays``
    checks that when it makes the array)."""

    dtype: Annotated[str, msgspec.Meta(pattern=NUMERIC_DTYPE)]
    shape: Annotated[list[Annotated[int, msgspec.Meta(ge=0)]], msgspec.Meta(max_length=8)]
    data: bytes


class SensorSample(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/sensors/<name>``: one reading of a sensor (a camera frame, a wrench)."""

    stamp: float  # wall time of the reading
    data: Array


class Observation(msgspec.Struct, frozen=True, kw_only=True):
    stamp: float  # wall time of the joint state it was built from
    joint_names: list[str]
    positions: list[float]  # rad or m
    velocities: list[float]
    efforts: list[float]
    mode: str = ""  # the robot mode
    extras: dict[str, Array] = {}  # camera frames, force, ... by name
    prompt: str | None = None


class ActionChunk(msgspec.Struct, frozen=True, kw_only=True):
    """The next N joint targets: ``positions[i]`` is for ``observation_stamp + (i+1) * dt``."""

    joint_names: list[str]
    positions: list[list[float]]  # N x DOF
    dt: float  # s between actions
    observation_stamp: float
    server_timing: dict[str, float] = {}  # ms: infer_ms (as openpi replies carry)


class InferRequest(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/ai/infer`` and ``plem/<robot>/ai/policy/<name>/infer``."""

    observation: Observation
    policy: str = ""  # a hosted policy; empty: the server's default


class AiStartRequest(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/ai/start``: run a policy on the robot in closed loop."""

    policy: str
    params: dict[str, Any] = {}
    fps: float = 30.0  # observations per second
    chunk_size_threshold: float = 0.5  # request a chunk when this fraction is left
    aggregate: str = "latest_only"  # latest_only | weighted_average (0.3 old + 0.7 new)
    max_relative_target: float | None = 0.25  # rad: first target at most this far
    max_staleness: float = 0.5  # s: reject a chunk answering an older observation
    controller: str = "arm_controller"
    prompt: str | None = None  # passed to the policy in every observation
    #: Sensors whose latest reading goes into every observation's extras, by name
    #: (``plem/<robot>/sensors/<name>``). No chunk is asked for while one has no reading
    #: newer than ``max_staleness``: the arm comes to rest and holds.
    sensors: list[str] = []


class AiStatus(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/ai/status`` at 2 Hz and on every change of state."""

    stamp: float
    state: str  # idle | running | starved | waiting_mode | stopped | error
    policy: str = ""
    chunks: int = 0
    actions_executed: int = 0
    inference_hz: float = 0.0
    infer_ms_p50: float = 0.0
    infer_ms_p99: float = 0.0
    command_ms_p50: float = 0.0  # observation -> the trajectory command sent
    command_ms_p99: float = 0.0
    latency_ms_p50: float = 0.0  # observation -> the controller has accepted it
    latency_ms_p99: float = 0.0
    rejected: dict[str, int] = {}  # actions rejected, by reason (see safety_filter)
    policy_errors: int = 0  # infer calls that failed (remote gone, timeout, exception)
    starvations: int = 0  # times the stream ran dry and the arm came to rest
    retimed: int = 0  # late chunks delayed to join within the limits (see safety_filter)
    retime_ms_max: float = 0.0  # the longest such delay
    late_goals: int = 0  # stream goals planned again: too late to join the running one
    last_error: str = ""


# --- robot_state_publisher ------------------------------------------------------------------
class Transform(msgspec.Struct, frozen=True, kw_only=True):
    """One geometry_msgs/TransformStamped without its stamp: ``child`` in ``parent``'s frame
    (m; the rotation as a quaternion x, y, z, w)."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]


class TfMessage(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/tf`` and ``tf_static``: tf2_msgs/TFMessage, one stamp for all."""

    stamp: float
    transforms: list[Transform]


class RobotDescription(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/robot_description``: the expanded URDF (std_msgs/String's data)."""

    stamp: float
    urdf: str


# --- logs and the robot's limits -----------------------------------------------------------
class LogMessage(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/log/<component>``: one log record of a component."""

    stamp: float
    component: str
    level: str  # DEBUG | INFO | WARNING | ERROR | CRITICAL
    message: str
    logger: str = ""
    dropped: int = 0  # records dropped by the rate limit since the previous one


#: A joint with its effective limits: the launch plan's own record (and its start position).
from plem_runtime.plan import JointPlan as JointLimit  # noqa: E402


class JointLimitsReply(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/rt_driver/joint_limits``: the limits the driver enforces."""

    robot: str
    joints: list[JointLimit]


# --- supervisor ---------------------------------------------------------------------------
class RestartRequest(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/supervisor/restart``: the component to restart."""

    component: str


class ComponentStatus(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    enabled: bool
    state: str  # starting | running | backoff | stopping | stopped | failed | exited | unavailable
    pid: int | None = None
    restarts: int = 0
    uptime: float = 0.0  # s in the current run
    exit_code: int | None = None
    reason: str = ""


class SupervisorStatus(msgspec.Struct, frozen=True, kw_only=True):
    """``plem/<robot>/supervisor/status``: on every change and at 1 Hz."""

    stamp: float
    robot: str
    host: str = ""  # <hostname>:<supervisor pid>; several hosts may run parts of one robot
    ready: bool  # every enabled, available component is running
    launch_dir: str | None
    components: list[ComponentStatus]
    #: use_mock_hardware:=true: what runs in simulation instead of the declared hardware;
    #: and which simulator runs the RT driver's arm ("simulator: mujoco (...)").
    simulated: list[str] = []


# --- encoding helpers ----------------------------------------------------------------------
def encode(msg: Any, encoding: str = JSON) -> bytes:
    if encoding == MSGPACK:
        return _msgpack_encoder.encode(msg)
    return _json_encoder.encode(msg)


def nonfinite(obj: Any, path: str = "$") -> str | None:
    """Where ``obj`` (a message) holds a NaN or an infinity, as ``$.points[3].positions[0]
    = nan``, or None. JSON has no such numbers: msgspec writes them as null, and the
    receiver refused the request with "Expected `float`, got `null`", naming no value of the
    sender's."""
    if isinstance(obj, float):
        return None if obj - obj == 0.0 else f"{path} = {obj}"
    if isinstance(obj, msgspec.Struct):
        for name in obj.__struct_fields__:
            found = nonfinite(getattr(obj, name), f"{path}.{name}")
            if found:
                return found
    elif isinstance(obj, (list, tuple)):
        for i, x in enumerate(obj):
            if not isinstance(x, (int, str)):
                found = nonfinite(x, f"{path}[{i}]")
                if found:
                    return found
    elif isinstance(obj, dict):
        for k, v in obj.items():
            found = nonfinite(v, f"{path}.{k}")
            if found:
                return found
    return None


def decode(data: bytes | bytearray | memoryview, type_: type[T], encoding: str = JSON) -> T:
    """Decode ``data`` as ``type_``; raises msgspec.ValidationError/DecodeError on bad input
    (a field of any type nested too deeply too: msgspec raises RecursionError for it, which
    the callers that catch DecodeError let out, and a query went unanswered)."""
    try:
        if encoding.startswith(MSGPACK):
            return msgspec.msgpack.decode(data, type=type_)
        return msgspec.json.decode(data, type=type_)
    except RecursionError:
        raise msgspec.DecodeError("the message nests too deeply") from None
