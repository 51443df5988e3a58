"""ROS2 message shapes <-> the runtime's messages, for the bridge.

Field names and shapes follow the ROS2 definitions, so existing roslib/roslibpy code works
unchanged: ``header.stamp.sec``/``nanosec``, ``points[].time_from_start`` as
``{sec, nanosec}``, and so on. Unknown fields in what a client sends raise
:class:`ConversionError` naming the field.
"""

from __future__ import annotations

import math
from typing import Any

from plem_runtime.bus import messages as m


class ConversionError(ValueError):
    pass


def stamp(t: float) -> dict[str, int]:
    sec = int(math.floor(t))
    return {"sec": sec, "nanosec": int(round((t - sec) * 1e9)) % 1_000_000_000}


def duration_of(value: Any, field: str) -> float:
    """A builtin_interfaces/Duration ({sec, nanosec}; ROS1's {secs, nsecs}) or seconds."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, dict):
        unknown = set(value) - {"sec", "nanosec", "secs", "nsecs"}
        if unknown:
            raise ConversionError(f"{field}: unknown field(s) {', '.join(sorted(unknown))}")
        sec = value.get("sec", value.get("secs", 0))
        nsec = value.get("nanosec", value.get("nsecs", 0))
        return float(sec) + float(nsec) / 1e9
    raise ConversionError(f"{field}: expected a Duration {{sec, nanosec}}")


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


def feedback(msg: m.TrajectoryFeedback) -> dict:
    """control_msgs/action/FollowJointTrajectory Feedback."""
    def point(values):
        return {"positions": values, "velocities": [], "accelerations": [], "effort": [],
                "time_from_start": stamp(msg.time_from_start)}
    return {"header": header(msg.stamp), "joint_names": msg.joint_names,
            "desired": point(msg.desired), "actual": point(msg.actual),
            "error": point(msg.error)}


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


# --- incoming (ROS -> runtime) -------------------------------------------------------------------
def _check(obj: Any, allowed: set[str], where: str) -> dict:
    if not isinstance(obj, dict):
        raise ConversionError(f"{where}: expected an object")
    unknown = set(obj) - allowed
    if unknown:
        raise ConversionError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
    return obj


def _floats(values: Any, where: str) -> list[float] | None:
    if values is None or values == []:
        return None
    if not isinstance(values, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise ConversionError(f"{where}: expected a list of numbers")
    return [float(v) for v in values]


POINT_FIELDS = {"positions", "velocities", "accelerations", "effort", "time_from_start"}
TOLERANCE_FIELDS = {"name", "position", "velocity", "acceleration"}


def trajectory_goal(args: dict) -> m.FollowJointTrajectoryGoal:
    """control_msgs/action/FollowJointTrajectory Goal."""
    _check(args, {"trajectory", "multi_dof_trajectory", "path_tolerance", "goal_tolerance",
                  "component_path_tolerance", "component_goal_tolerance",
                  "goal_time_tolerance"}, "goal")
    traj = _check(args.get("trajectory", {}), {"header", "joint_names", "points"},
                  "goal.trajectory")
    return m.FollowJointTrajectoryGoal(
        joint_names=list(traj.get("joint_names", [])),
        points=points(traj.get("points", []), "goal.trajectory.points"),
        path_tolerance=tolerances(args.get("path_tolerance", []), "goal.path_tolerance"),
        goal_tolerance=tolerances(args.get("goal_tolerance", []), "goal.goal_tolerance"),
        goal_time_tolerance=duration_of(args.get("goal_time_tolerance", 0.0),
                                        "goal.goal_time_tolerance"),
        stamp=stamp_of(traj.get("header"), "goal.trajectory.header"))


def joint_trajectory(msg: dict) -> m.FollowJointTrajectoryGoal:
    """trajectory_msgs/msg/JointTrajectory (the JTC's topic interface)."""
    _check(msg, {"header", "joint_names", "points"}, "msg")
    return m.FollowJointTrajectoryGoal(joint_names=list(msg.get("joint_names", [])),
                                       points=points(msg.get("points", []), "msg.points"),
                                       stamp=stamp_of(msg.get("header"), "msg.header"))


def stamp_of(hdr: Any, where: str) -> float:
    """header.stamp as wall time; a zero stamp (ROS2's "start now") gives 0."""
    if not hdr:
        return 0.0
    if not isinstance(hdr, dict) or not isinstance(hdr.get("stamp", {}), dict):
        raise ConversionError(f"{where}: expected {{stamp: {{sec, nanosec}}, frame_id}}")
    return duration_of(hdr.get("stamp", {}), f"{where}.stamp")


def points(raw: Any, where: str) -> list[m.TrajectoryPoint]:
    if not isinstance(raw, list):
        raise ConversionError(f"{where}: expected a list")
    out = []
    for k, p in enumerate(raw):
        _check(p, POINT_FIELDS, f"{where}[{k}]")
        out.append(m.TrajectoryPoint(
            positions=_floats(p.get("positions"), f"{where}[{k}].positions") or [],
            velocities=_floats(p.get("velocities"), f"{where}[{k}].velocities"),
            accelerations=_floats(p.get("accelerations"), f"{where}[{k}].accelerations"),
            time_from_start=duration_of(p.get("time_from_start", 0.0),
                                        f"{where}[{k}].time_from_start")))
    return out


def tolerances(raw: Any, where: str) -> list[m.JointToleranceMsg]:
    if not isinstance(raw, list):
        raise ConversionError(f"{where}: expected a list")
    out = []
    for k, t in enumerate(raw):
        _check(t, TOLERANCE_FIELDS, f"{where}[{k}]")
        out.append(m.JointToleranceMsg(name=str(t.get("name", "")),
                                       position=float(t.get("position", 0.0)),
                                       velocity=float(t.get("velocity", 0.0)),
                                       acceleration=float(t.get("acceleration", 0.0))))
    return out


def mode_command(msg: dict) -> m.SetModeRequest:
    _check(msg, {"mode", "reset"}, "msg")
    try:
        return m.SetModeRequest(mode=m.RobotMode(str(msg.get("mode", "")).upper()),
                                reset=bool(msg.get("reset", False)))
    except ValueError:
        raise ConversionError(f"msg.mode: unknown mode {msg.get('mode')!r} (one of "
                              f"{', '.join(x.value for x in m.RobotMode)})") from None
