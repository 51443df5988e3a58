"""ROS2 message shapes <-> the runtime's messages, for the bridge.

Field names and shapes follow the ROS2 definitions, so existing roslib/roslibpy code works
unchanged: ``header.stamp.sec``/``nanosec``, ``points[].time_from_start`` as
``{sec, nanosec}``, and so on. Unknown fields in what a client sends raise
:class:`ConversionError` naming the field.
"""

from __future__ import annotations

import math
from typing import Any

from plem_runtime.ros2 import ros_messages as ros
from plem_runtime.bus import messages as m
from plem_runtime.errors import InvalidInput


class ConversionError(InvalidInput, ValueError):
    pass


def stamp(t: float) -> dict[str, int]:
    sec = int(math.floor(t))
    return {"sec": sec, "nanosec": int(round((t - sec) * 1e9)) % 1_000_000_000}


def header(t: float, frame: str = "") -> dict:
    return {"stamp": stamp(t), "frame_id": frame}


# --- outgoing (runtime -> ROS) -----------------------------------------------------------------
def joint_state(msg: m.JointState) -> dict:
    return {"header": header(msg.stamp), "name": msg.name, "position": msg.position,
            "velocity": msg.velocity, "effort": msg.effort}


def robot_state(msg: m.RobotState) -> dict:
    return {"header": header(msg.stamp), "mode": msg.mode.value, "fault": int(msg.fault),
            "fault_text": msg.fault_text, "accepting_commands": msg.accepting_commands,
            "watchdog_holding": msg.watchdog_holding}


def loop_stats(msg: m.LoopStats) -> dict:
    import msgspec

    out = msgspec.to_builtins(msg)
    out["header"] = header(out.pop("stamp"))
    return out


def supervisor_status(msg: m.SupervisorStatus) -> dict:
    import msgspec

    out = msgspec.to_builtins(msg)
    out["header"] = header(out.pop("stamp"))
    return out


def robot_description(msg: m.RobotDescription) -> dict:
    """std_msgs/msg/String."""
    return {"data": msg.urdf}


def tf_message(msg: m.TfMessage) -> dict:
    """tf2_msgs/msg/TFMessage: geometry_msgs/msg/TransformStamped, one stamp for all."""
    hdr_stamp = stamp(msg.stamp)
    return {"transforms": [
        {"header": {"stamp": hdr_stamp, "frame_id": t.parent}, "child_frame_id": t.child,
         "transform": {"translation": dict(zip("xyz", t.translation)),
                       "rotation": dict(zip("xyzw", t.rotation))}}
        for t in msg.transforms]}


#: The byte dtypes an image's array may name (numpy's spellings of uint8).
_BYTE_DTYPES = {"|u1", "u1", "<u1", ">u1", "=u1", "uint8"}
#: channels -> sensor_msgs/msg/Image encoding (the camera sends RGB, HxWx3)
IMAGE_ENCODINGS = {3: "rgb8", 1: "mono8"}


#: bytes: the largest camera frame served (a 1920x1080 rgb8 frame is 6.2 MB): a reading on
#: the sensor key is anyone's to publish, and each frame is queued for every subscriber.
MAX_IMAGE_BYTES = 16 * 1024 * 1024


def image(msg: m.SensorSample) -> dict:
    """sensor_msgs/msg/Image of a camera's frame: uint8, HxWx3 (rgb8) or HxW (mono8); the
    data as bytes (a rosbridge client reads uint8[] as base64, as rosbridge sends it). A
    sensor reading that is no image (a wrench) raises ConversionError: it has no topic."""
    a = msg.data
    shape = list(a.shape)
    channels = shape[2] if len(shape) == 3 else 1 if len(shape) == 2 else 0
    if a.dtype not in _BYTE_DTYPES or channels not in IMAGE_ENCODINGS:
        raise ConversionError(f"a sensor reading of {a.dtype} {shape} is not an image "
                              "(uint8, HxWx3 or HxW)")
    height, width = shape[0], shape[1]
    if len(a.data) > MAX_IMAGE_BYTES:
        raise ConversionError(f"an image of {len(a.data)} bytes, over the "
                              f"{MAX_IMAGE_BYTES} served")
    if len(a.data) != height * width * channels:
        raise ConversionError(f"an image of {shape} with {len(a.data)} bytes")
    return {"header": header(msg.stamp), "height": height, "width": width,
            "encoding": IMAGE_ENCODINGS[channels], "is_bigendian": 0,
            "step": width * channels, "data": bytes(a.data)}


def feedback(msg: m.TrajectoryFeedback) -> dict:
    """control_msgs/action/FollowJointTrajectory Feedback."""
    def point(values):
        return {"positions": values, "velocities": [], "accelerations": [], "effort": [],
                "time_from_start": stamp(msg.time_from_start)}
    return {"header": header(msg.stamp), "joint_names": msg.joint_names,
            "desired": point(msg.desired), "actual": point(msg.actual),
            "error": point(msg.error)}


def controller_state(msg: m.TrajectoryFeedback) -> dict:
    """control_msgs/msg/JointTrajectoryControllerState (ros2_controllers' ``controller_state``)
    from a goal's feedback: reference is the desired sample, feedback the measured one, output
    what was commanded (the reference: the joints take position commands)."""
    def point(values):
        return {"positions": values, "time_from_start": stamp(msg.time_from_start)}
    return {"header": header(msg.stamp), "joint_names": msg.joint_names,
            "reference": point(msg.desired), "feedback": point(msg.actual),
            "error": point(msg.error), "output": point(msg.desired)}


def planned_goal(msg: m.PlannedGoal) -> dict:
    """sensor_msgs/msg/JointState: where the planner's last plan ends."""
    return {"header": header(msg.stamp), "name": msg.joint_names, "position": msg.positions,
            "velocity": [], "effort": []}


DIAG_OK, DIAG_WARN, DIAG_ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels


def _key_values(values: dict) -> list[dict]:
    """DiagnosticStatus.values: every field as a string, nested dicts flattened (a.b)."""
    out = []
    for k, v in values.items():
        if isinstance(v, dict):
            out += [{"key": f"{k}.{kv['key']}", "value": kv["value"]} for kv in _key_values(v)]
        else:
            out.append({"key": str(k), "value": str(v)})
    return out


def diagnostics(robot: str, name: str, msg: Any) -> dict:
    """diagnostic_msgs/msg/DiagnosticArray with one status for a runtime message: the RT
    loop's or the controller manager's statistics, the robot state, or the supervisor's view of
    the components (one status each). ``hardware_id`` is the robot's name."""
    import msgspec

    if isinstance(msg, m.SupervisorStatus):
        statuses = [{"level": DIAG_OK if c.state == "running" or not c.enabled else DIAG_ERROR
                     if c.state == "failed" else DIAG_WARN, "name": f"supervisor: {c.name}",
                     "message": c.state, "hardware_id": robot,
                     "values": _key_values(msgspec.to_builtins(c))} for c in msg.components]
        return {"header": header(msg.stamp), "status": statuses}
    values = msgspec.to_builtins(msg)
    values.pop("stamp", None)
    level, text = DIAG_OK, "ok"
    if isinstance(msg, m.RobotState):
        text = msg.mode.value + (f": {msg.fault_text}" if msg.fault_text else "")
        level = DIAG_ERROR if msg.mode in (m.RobotMode.FAULT, m.RobotMode.ESTOP) else \
            DIAG_WARN if msg.watchdog_holding else DIAG_OK
    return {"header": header(msg.stamp), "status": [{"level": level, "name": name,
                                                     "message": text, "hardware_id": robot,
                                                     "values": _key_values(values)}]}


LOG_LEVELS = {"DEBUG": 10, "INFO": 20, "WARNING": 30, "ERROR": 40, "CRITICAL": 50}


def log(msg: m.LogMessage) -> dict:
    """rcl_interfaces/msg/Log (``/rosout``): the component as the logger's name."""
    text = msg.message + (f" ({msg.dropped} records dropped before this one)"
                          if msg.dropped else "")
    return {"stamp": stamp(msg.stamp), "level": LOG_LEVELS.get(msg.level, 20),
            "name": msg.logger or msg.component, "msg": text}


STATUS_SUCCEEDED, STATUS_CANCELED, STATUS_ABORTED = 4, 5, 6  # action_msgs/GoalStatus


def result_status(msg: m.TrajectoryResult) -> int:
    return {m.GoalStatus.SUCCEEDED: STATUS_SUCCEEDED, m.GoalStatus.CANCELED: STATUS_CANCELED}.get(
        msg.status, STATUS_ABORTED)


def result(msg: m.TrajectoryResult) -> dict:
    return {"error_code": msg.error_code, "error_string": msg.error_string}


def list_controllers(reply: m.ListControllersReply) -> dict:
    return {"controller": [{
        "name": c.name, "state": c.state, "type": c.type,
        "claimed_interfaces": c.claimed_interfaces,
        "required_command_interfaces": c.required_command_interfaces,
        "required_state_interfaces": c.required_state_interfaces,
        "is_chainable": False, "is_chained": False, "reference_interfaces": [],
        "chain_connections": []} for c in reply.controllers]}


def list_hardware(reply: m.ListHardwareReply) -> dict:
    return {"component": [{"name": c.name, "type": "system", "plugin_name": c.plugin,
                           "state": {"id": 0, "label": c.state}} for c in reply.components],
            "command_interfaces": [{"name": i.name, "is_available": i.available,
                                    "is_claimed": i.claimed} for i in reply.command_interfaces],
            "state_interfaces": [{"name": i.name, "is_available": i.available,
                                  "is_claimed": False} for i in reply.state_interfaces]}


# --- incoming (ROS -> runtime): through the typed path of ros_messages -------------------------
def _points(raw: list[ros.JointTrajectoryPoint]) -> list[m.TrajectoryPoint]:
    return [m.TrajectoryPoint(positions=list(p.positions),
                              velocities=list(p.velocities) or None,
                              accelerations=list(p.accelerations) or None,
                              time_from_start=ros.seconds(p.time_from_start)) for p in raw]


def _tolerances(raw: list[ros.JointTolerance]) -> list[m.JointToleranceMsg]:
    return [m.JointToleranceMsg(name=t.name, position=t.position, velocity=t.velocity,
                                acceleration=t.acceleration) for t in raw]


def _stamp(hdr: ros.Header | None) -> float:
    """header.stamp as wall time; a zero stamp (ROS2's "start now") gives 0."""
    return ros.seconds(hdr.stamp) if hdr is not None else 0.0


def trajectory_goal(args: Any) -> m.FollowJointTrajectoryGoal:
    """control_msgs/action/FollowJointTrajectory Goal."""
    goal = ros.parse(args, ros.FollowJointTrajectoryGoal, "goal")
    return m.FollowJointTrajectoryGoal(
        joint_names=list(goal.trajectory.joint_names), points=_points(goal.trajectory.points),
        path_tolerance=_tolerances(goal.path_tolerance),
        goal_tolerance=_tolerances(goal.goal_tolerance),
        goal_time_tolerance=ros.seconds(goal.goal_time_tolerance),
        stamp=_stamp(goal.trajectory.header))


def joint_trajectory(msg: Any) -> m.FollowJointTrajectoryGoal:
    """trajectory_msgs/msg/JointTrajectory (the JTC's topic interface)."""
    traj = ros.parse(msg, ros.JointTrajectory, "msg")
    return m.FollowJointTrajectoryGoal(joint_names=list(traj.joint_names),
                                       points=_points(traj.points), stamp=_stamp(traj.header))


def mode_command(msg: Any) -> m.SetModeRequest:
    cmd = ros.parse(msg, ros.ModeCommand, "msg")
    try:
        return m.SetModeRequest(mode=m.RobotMode(cmd.mode.upper()), reset=cmd.reset)
    except ValueError:
        raise ConversionError(f"msg.mode: unknown mode {cmd.mode!r} (one of "
                              f"{', '.join(x.value for x in m.RobotMode)})") from None
