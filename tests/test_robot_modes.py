import pytest

from plem_runtime.bus.messages import FaultCode, RobotMode as M
from plem_runtime.rt.modes import ModeMachine


def machine(mode=M.BRAKED):
    mm = ModeMachine()
    mm.mode = mode
    return mm


@pytest.mark.parametrize("start,target,stopped,ok", [
    (M.BRAKED, M.TRAJECTORY, False, True),
    (M.BRAKED, M.FREEDRIVE, False, True),
    (M.TRAJECTORY, M.BRAKED, True, True),
    (M.TRAJECTORY, M.BRAKED, False, False),
    (M.TRAJECTORY, M.FREEDRIVE, False, False),
    (M.FREEDRIVE, M.TRAJECTORY, True, True),
    (M.TRAJECTORY, M.ESTOP, False, True),
    (M.FAULT, M.TRAJECTORY, True, False),
    (M.ESTOP, M.TRAJECTORY, True, False),
])
def test_transitions(start, target, stopped, ok):
    mm = machine(start)
    accepted, reason = mm.request(target, reset=False, stopped=stopped)
    assert accepted is ok
    assert (mm.mode is target) is ok or start is target
    if not ok:
        assert reason


def test_fault_needs_a_reset_when_stopped():
    mm = machine(M.TRAJECTORY)
    assert mm.set_fault(FaultCode.FOLLOWING_ERROR, "joint2")
    assert not mm.set_fault(FaultCode.ENCODER_JUMP, "again")  # already in FAULT
    assert mm.request(M.BRAKED, reset=False, stopped=True) == (
        False, "leaving FAULT needs an explicit reset (reset=true)")
    assert mm.request(M.BRAKED, reset=True, stopped=False)[1] == \
        "the robot must be stopped before a reset"
    assert mm.request(M.BRAKED, reset=True, stopped=True) == (True, "")
    assert mm.fault is FaultCode.NONE


def test_fault_cannot_be_requested():
    accepted, reason = machine().request(M.FAULT, reset=False, stopped=True)
    assert not accepted and "cannot be requested" in reason
