"""``hardware/HardwareInterface``: the client of the RT driver's shared memory.

on_configure attaches to the robot's segment with the URDF's DOF (a DOF or layout mismatch
is refused there, before any motion). read() takes the state block; write() writes the
command block and the controller's heartbeat every cycle. A joint whose position command is
still NaN (nothing commanded) is sent its measured position: the driver then holds.

The driver going away is a hardware error: its heartbeat stops (older than
:data:`DRIVER_TIMEOUT`), or the segment's owner is gone. After on_error the controller manager
configures the interface again, which re-attaches once a driver (a restarted one) is back.
"""

from __future__ import annotations

import math
import time

from plem_runtime.errors import IpcError
from plem_runtime.bus.messages import FaultCode
from plem_runtime.rt.shm import (
    IF_ACCELERATION,
    IF_EFFORT,
    IF_POSITION,
    IF_VELOCITY,
    MODE_CODES,
    Segment,
    StateSample,
    owner_alive,
)
from plem_runtime.control.hardware import (
    CallbackReturn,
    HardwareError,
    HardwareState,
    Return,
    SystemInterface,
)

DRIVER_TIMEOUT = 0.1  # s without a driver heartbeat -> hardware error
_IF_BITS = {"position": IF_POSITION, "velocity": IF_VELOCITY, "acceleration": IF_ACCELERATION,
            "effort": IF_EFFORT}


def wait_for_driver(robot: str, dof: int, stop, timeout: float) -> bool:
    """Wait (at most ``timeout`` s, or until ``stop`` is set) until the RT driver of ``robot``
    runs: its segment exists, is owned by a live process and beats. For a parallel start,
    where the controller manager may come up before the driver; False on a timeout (the
    hardware's own errors then say what is wrong)."""
    deadline = time.monotonic() + timeout
    while not stop.is_set() and time.monotonic() < deadline:
        try:
            seg = Segment.attach(robot, dof)
        except IpcError:
            seg = None
        if seg is not None:
            try:
                if time.monotonic_ns() - seg.driver_heartbeat_ns < DRIVER_TIMEOUT * 1e9:
                    return True
            finally:
                seg.close()
        stop.wait(0.01)
    return False


class ShmHardwareInterface(SystemInterface):
    def __init__(self) -> None:
        super().__init__()
        self.segment: Segment | None = None
        self.sample: StateSample | None = None
        self.names: list[str] = []
        self.sequence = 0
        self.mode = "BRAKED"
        self.fault = 0
        self.flags = 0
        self.last_error = ""
        self._owner = (0, 0)
        self._keys: list[tuple[str, str, str, str]] = []
        self._accepting_key: tuple | None = None
        self._accepting: tuple[bool, str] = (False, "")

    def on_init(self, info) -> CallbackReturn:
        result = super().on_init(info)
        self.names = [j.name for j in info.joints]
        # the interface keys per joint, built once: read and write only look them up
        self._keys = [(f"{n}/position", f"{n}/velocity", f"{n}/acceleration", f"{n}/effort")
                      for n in self.names]
        return result

    def on_configure(self, previous_state: HardwareState) -> CallbackReturn:
        try:
            self.segment = Segment.attach(self.info.robot_name, len(self.names))
        except IpcError as exc:
            self.last_error = exc.render()
            return CallbackReturn.ERROR
        try:
            self.segment.claim_writer()  # the one writer: never a second launch's
        except IpcError as exc:
            self._detach()
            self.last_error = exc.render()
            return CallbackReturn.ERROR
        self._owner = (self.segment.header()[3], self.segment.header()[10])
        self.sample = StateSample(len(self.names))
        self.sequence = 0
        return CallbackReturn.SUCCESS

    def on_cleanup(self, previous_state: HardwareState) -> CallbackReturn:
        self._detach()
        return CallbackReturn.SUCCESS

    def on_shutdown(self, previous_state: HardwareState) -> CallbackReturn:
        self._detach()
        return CallbackReturn.SUCCESS

    def on_error(self, previous_state: HardwareState) -> CallbackReturn:
        self._detach()
        for key in self.command:
            self.command[key] = math.nan
        return CallbackReturn.SUCCESS

    def _detach(self) -> None:
        if self.segment is not None:
            self.segment.close()
            self.segment = None

    def read(self, time_: float, period: float) -> Return:
        seg = self.segment
        if seg is None:
            raise HardwareError("not attached to the RT driver")
        age = time.monotonic_ns() - seg.driver_heartbeat_ns
        if age > DRIVER_TIMEOUT * 1e9:
            if not owner_alive(*self._owner):
                raise HardwareError("the RT driver is gone (its process exited)")
            raise HardwareError(f"the RT driver stopped beating ({age / 1e6:.0f} ms)")
        s = self.sample
        if not seg.state.read(s):
            return Return.OK  # the writer was busy: keep the last state this cycle
        st = self.state
        for (kp, kv, _, ke), p, v, e in zip(self._keys, s.position, s.velocity, s.effort):
            st[kp] = p
            st[kv] = v
            st[ke] = e
        self.mode = MODE_CODES[s.mode]
        self.fault = s.fault
        self.flags = s.flags
        return Return.OK

    def write(self, time_: float, period: float) -> Return:
        seg = self.segment
        if seg is None:
            raise HardwareError("not attached to the RT driver")
        cmd, st = self.command, self.state
        pos, vel, acc, eff = [], [], [], []
        bits = 0
        given = IF_VELOCITY | IF_ACCELERATION
        nan, finite = math.nan, math.isfinite
        for kp, kv, ka, ke in self._keys:
            p = cmd.get(kp, nan)
            if finite(p):
                bits |= IF_POSITION
            else:
                p = st[kp]  # nothing commanded yet: hold where it is
            pos.append(p)
            x = cmd.get(kv, nan)
            if not finite(x):
                x, given = 0.0, given & ~IF_VELOCITY
            vel.append(x)
            x = cmd.get(ka, nan)
            if not finite(x):
                x, given = 0.0, given & ~IF_ACCELERATION
            acc.append(x)
            x = cmd.get(ke, nan)
            eff.append(x if finite(x) else 0.0)
        if bits & IF_POSITION:
            bits |= given  # velocity/acceleration given for every joint: feedforward
        self.sequence += 1
        # stamped with the controller's time (when the positions were sampled), on the same
        # monotonic clock as the RT driver, which brings them to its own cycle time
        stamp = int(time_ * 1e9) if time_ > 0 else time.monotonic_ns()
        seg.command.write(stamp, self.sequence, bits or IF_POSITION, pos, vel, acc, eff)
        seg.beat_controller(time.monotonic_ns())
        return Return.OK

    def accepting_commands(self) -> tuple[bool, str]:
        """Whether the driver takes commands, and why not: asked every cycle, so the answer
        is kept until the mode, fault or flags change."""
        key = (self.segment is not None, self.mode, self.fault, self.flags)
        if key != self._accepting_key:
            self._accepting_key, self._accepting = key, self._accepting_now()
        return self._accepting

    def _accepting_now(self) -> tuple[bool, str]:
        if self.segment is None:
            return False, "the hardware interface is not attached to the RT driver"
        if not self.flags & 1:
            reason = f"the robot is in {self.mode} mode"
            if self.mode == "FAULT":
                try:
                    name = FaultCode(self.fault).name
                except ValueError:
                    name = f"code {self.fault}"
                reason = f"the robot is in FAULT mode ({name}; its text is in robot_state)"
                return False, reason + "; reset it to BRAKED (RobotClient.set_mode('BRAKED', " \
                                       "reset=True)) once stopped, then request TRAJECTORY"
            if self.mode == "TRAJECTORY":
                # the mode is right: saying "request TRAJECTORY mode" here misled (issue 18)
                return False, (
                    "the robot is in TRAJECTORY mode, but the RT driver's watchdog is holding "
                    "the arm: no fresh command from the controller manager within its "
                    "watchdog_ms (a stalled or overloaded controller manager). It clears by "
                    "itself once commands come again; retry the goal, and if it persists "
                    "check the controller manager (`plem list`, its log)")
            return False, reason + "; request TRAJECTORY mode (plem_runtime.client " \
                                   "RobotClient.set_mode) first"
        return True, ""
