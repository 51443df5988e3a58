"""Robot modes: the RT driver's explicit state machine.

::

    BRAKED ──> TRAJECTORY ──> BRAKED | FREEDRIVE        (leaving TRAJECTORY: when stopped)
    BRAKED ──> FREEDRIVE  ──> BRAKED | TRAJECTORY
    any    ──> ESTOP                                    (always accepted)
    any    ──> FAULT                                    (detected by the driver, never requested)
    FAULT | ESTOP ──> BRAKED                            (only with reset, and only when stopped)

The driver starts BRAKED. Every refusal carries a reason a user can act on. "Stopped" is
the driver's judgement: under :data:`STOPPED_VELOCITY`, commanded and measured.
"""

from __future__ import annotations

from plem_runtime.bus.messages import FaultCode, RobotMode
from plem_runtime.description.controllers_config import DEFAULT_STOPPED_VELOCITY_TOLERANCE

#: rad/s (m/s): below this, commanded and measured, the arm counts as stopped for a mode
#: change: the joint trajectory controller's default stopped_velocity_tolerance.
STOPPED_VELOCITY = DEFAULT_STOPPED_VELOCITY_TOLERANCE

B, T, F, X, E = (RobotMode.BRAKED, RobotMode.TRAJECTORY, RobotMode.FREEDRIVE,
                 RobotMode.FAULT, RobotMode.ESTOP)

#: Requestable transitions: (from, to) -> must the robot be stopped?
ALLOWED: dict[tuple[RobotMode, RobotMode], bool] = {
    (B, T): False, (B, F): False,
    (T, B): True, (T, F): True,
    (F, B): True, (F, T): True,
}


class ModeMachine:
    def __init__(self) -> None:
        self.mode = B
        self.fault = FaultCode.NONE
        self.fault_text = ""

    def request(self, target: RobotMode, *, reset: bool, stopped: bool) -> tuple[bool, str]:
        """Apply a requested mode change; returns (accepted, reason)."""
        current = self.mode
        if target == current and not reset:
            return True, "already in this mode"
        if target is E:
            self.mode = E  # <any> -> ESTOP
            return True, ""
        if target is X:
            return False, "FAULT is entered by the driver when it detects a fault; it cannot " \
                          "be requested"
        if current in (X, E):
            if target is not B:
                return False, f"leave {current.value} by requesting BRAKED with reset=true first"
            if not reset:
                return False, f"leaving {current.value} needs an explicit reset (reset=true)"
            if not stopped:
                return False, "the robot must be stopped before a reset"
            self.mode, self.fault, self.fault_text = B, FaultCode.NONE, ""  # FAULT|ESTOP -> BRAKED
            return True, ""
        needs_stop = ALLOWED.get((current, target))
        if needs_stop is None:
            return False, f"{current.value} -> {target.value} is not allowed"
        if needs_stop and not stopped:
            return False, f"the robot must be stopped to leave {current.value}"
        self.mode = target  # one of the ALLOWED edges
        return True, ""

    def set_fault(self, code: FaultCode, text: str) -> bool:
        """Enter FAULT (<any> -> FAULT); returns True when this is a new fault."""
        if self.mode is X:
            return False
        self.mode, self.fault, self.fault_text = X, code, text
        return True

    @property
    def accepting_commands(self) -> bool:
        return self.mode is T
