"""Typed messages on the wire: one frozen msgspec Struct per message type.

Every sample the runtime puts on Zenoh is one of these, encoded as JSON (``application/json``,
UTF-8) unless its key in :mod:`plem_runtime.keys` says ``application/msgpack``. The encoding is
declared on every sample, so a client in any language decodes it with a stock JSON or
MessagePack library; field names and units are the ones below.

Stamps are seconds as float64: ``stamp`` is wall-clock time (``time.time()``, for humans and
other hosts); monotonic times never leave a host.
"""

from __future__ import annotations

import enum
from typing import Any, TypeVar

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


class Ack(msgspec.Struct, frozen=True, kw_only=True):
    """A generic reply: ``ok`` and a reason when not."""

    ok: bool
    reason: str = ""


# --- encoding helpers ----------------------------------------------------------------------
def encode(msg: Any, encoding: str = JSON) -> bytes:
    if encoding == MSGPACK:
        return _msgpack_encoder.encode(msg)
    return _json_encoder.encode(msg)


def decode(data: bytes | bytearray | memoryview, type_: type[T], encoding: str = JSON) -> T:
    """Decode ``data`` as ``type_``; raises msgspec.ValidationError/DecodeError on bad input."""
    if encoding.startswith(MSGPACK):
        return msgspec.msgpack.decode(data, type=type_)
    return msgspec.json.decode(data, type=type_)
