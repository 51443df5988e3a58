"""What a rosbridge client may send, as types: every op's envelope and every ROS message the
bridge reads, decoded through msgspec in one place (:func:`parse`).

A field of the wrong type (``"type": 5``, ``joint_names: 5``, a time given as a string, a
list for a tolerance), an unknown field inside a ROS message, or args that are not an
object become one :class:`~plem_runtime.ros2.conversions.ConversionError` naming the
field (``$.points[0].time_from_start``): the bridge answers it with a status message and
the connection lives. Envelopes allow unknown fields (rosbridge clients send extras such
as ``compression`` or ``latch``); ROS messages do not (a typo is never silently dropped).
"""

from __future__ import annotations

from typing import Any, TypeVar, Union

import msgspec

T = TypeVar("T")
Id = Union[str, int, None]


class _Envelope(msgspec.Struct, kw_only=True):
    op: str
    id: Id = None


class Subscribe(_Envelope, kw_only=True):
    topic: str
    type: str = ""
    throttle_rate: float = 0
    queue_length: int = 1
    fragment_size: Union[int, None] = None
    compression: str = "none"


class Unsubscribe(_Envelope, kw_only=True):
    topic: str = ""


class Advertise(_Envelope, kw_only=True):
    topic: str = ""
    type: str = ""


class Publish(_Envelope, kw_only=True):
    topic: str
    msg: dict[str, Any] = {}


class CallService(_Envelope, kw_only=True):
    service: str
    args: Union[dict[str, Any], list[Any], None] = None
    type: str = ""


class SendActionGoal(_Envelope, kw_only=True):
    action: str
    action_type: str = ""
    args: Union[dict[str, Any], None] = None
    feedback: bool = True


class CancelActionGoal(_Envelope, kw_only=True):
    action: str = ""


class SetLevel(_Envelope, kw_only=True):
    level: str = "error"


class Fragment(_Envelope, kw_only=True):
    id: str
    num: int
    total: int
    data: str


class Auth(_Envelope, kw_only=True):
    mac: str = ""
    token: str = ""


#: op -> its envelope (ops not listed carry nothing the bridge reads)
ENVELOPES: dict[str, type] = {
    "subscribe": Subscribe, "unsubscribe": Unsubscribe, "advertise": Advertise,
    "unadvertise": Advertise, "publish": Publish, "call_service": CallService,
    "send_action_goal": SendActionGoal, "cancel_action_goal": CancelActionGoal,
    "set_level": SetLevel, "fragment": Fragment, "auth": Auth,
}


# --- ROS messages ---------------------------------------------------------------------------
class _Msg(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    pass


class Duration(_Msg):
    """builtin_interfaces/Duration and Time ({sec, nanosec}; ROS1's {secs, nsecs})."""

    sec: int = 0
    nanosec: int = 0
    secs: Union[int, None] = None
    nsecs: Union[int, None] = None

    def seconds(self) -> float:
        sec = self.secs if self.secs is not None else self.sec
        nsec = self.nsecs if self.nsecs is not None else self.nanosec
        return float(sec) + float(nsec) / 1e9


Time = Union[float, Duration]  # seconds, or {sec, nanosec}


class Header(_Msg):
    stamp: Time = 0.0
    frame_id: str = ""
    seq: Union[int, None] = None  # ROS1


class JointTrajectoryPoint(_Msg):
    positions: list[float] = []
    velocities: list[float] = []
    accelerations: list[float] = []
    effort: list[float] = []
    time_from_start: Time = 0.0


class JointTrajectory(_Msg):
    header: Union[Header, None] = None
    joint_names: list[str] = []
    points: list[JointTrajectoryPoint] = []


class JointTolerance(_Msg):
    name: str = ""
    position: float = 0.0
    velocity: float = 0.0
    acceleration: float = 0.0


class FollowJointTrajectoryGoal(_Msg):
    trajectory: JointTrajectory = msgspec.field(default_factory=JointTrajectory)
    multi_dof_trajectory: Union[dict[str, Any], None] = None
    path_tolerance: list[JointTolerance] = []
    goal_tolerance: list[JointTolerance] = []
    component_path_tolerance: list[Any] = []
    component_goal_tolerance: list[Any] = []
    goal_time_tolerance: Time = 0.0


class ModeCommand(_Msg):
    mode: str = ""
    reset: bool = False


class SwitchController(_Msg):
    activate_controllers: list[str] = []
    deactivate_controllers: list[str] = []
    start_controllers: list[str] = []  # the names before Humble
    stop_controllers: list[str] = []
    strictness: int = 2  # 1 BEST_EFFORT, 2 STRICT
    activate_asap: bool = False
    timeout: Time = 0.0


class TopicArgs(_Msg):
    topic: str = ""


class ServiceArgs(_Msg):
    service: str = ""


def seconds(t: Time) -> float:
    return t.seconds() if isinstance(t, Duration) else float(t)


def parse(obj: Any, type_: type[T], where: str) -> T:
    """``obj`` as ``type_``, or ConversionError naming the field (``where`` for ``$``)."""
    from plem_runtime.ros2.conversions import ConversionError

    try:
        return msgspec.convert(obj, type_)
    except msgspec.ValidationError as exc:
        raise ConversionError(str(exc).replace("`$", f"`{where}")
                              if "`$" in str(exc) else f"{where}: {exc}") from None
