"""A controller that stops commanding a moving arm (a switch, a hardware error, a defect):
the controller manager over the RT driver's shared memory, and the RT driver over the
simulated arm, both in this process and stepped together on one simulated clock (the
hardware interface's clock patched to it). What must hold: the arm is never commanded
back (it stops further on), and a controller takes over only where it rests.

Found by the hostile reviews of issue 27: a let-go while decelerating went back 37 mrad,
a controller back at a turning point swung 36 mrad, a component recovered after a hardware
error was sent 0.69 rad back, and a second controller on the same component never moved
again."""

import copy
import threading
import types

import pytest

from plem_runtime.bus import messages as m
from plem_runtime.bus.messages import RobotMode
from plem_runtime.control.hardware import HardwareError, shm_interface
from plem_runtime.control.hardware.shm_interface import ShmHardwareInterface
from plem_runtime.control.manager import ControllerManager, Switch
from plem_runtime.description.controllers_config import (generate_controllers_yaml,
                                                          parse_controllers)
from plem_runtime.description.yamlio import loads
from plem_runtime.launch.standalone import plan_for
from plem_runtime.rt.backends.sim import SimulatedArm
from plem_runtime.rt.driver import RtDriver
from plem_runtime.rt.driver_config import RtDriverConfig
from plem_runtime.rt.shm import Segment
from conftest import robot_name

#: the simulated servo's own overshoot when its command brakes hard (rad): not a command
SERVO_OVERSHOOT = 2e-3
#: how far back a command may go (rad): a jerk-limited stop from a hard deceleration ends
#: a little back (its acceleration cannot return to zero at once). With position-only
#: commands (the generated controllers.yaml) the stream carries the last command on at its
#: rate, then brakes from the deceleration it had: 0.95 mrad in these runs (29-37 mrad
#: before); with velocity and acceleration it carries on the controller's own profile
JERK_BACK = 1.5e-3


class Lockstep:
    def __init__(self, name, monkeypatch, split=False):
        self.ns = 1_000_000_000_000
        monkeypatch.setattr(shm_interface, "time",
                            types.SimpleNamespace(monotonic_ns=lambda: self.ns))
        self.plan = plan_for("indy7_v2_description", robot_name=name, connect=None,
                             component="controller_manager", params={})
        joints = self.plan.joints
        self.names = [j.name for j in joints]
        data, lines = loads(generate_controllers_yaml(self.names))
        if split:  # two controllers on the one component: arm (0-2), wrist (3-5)
            whole = data.pop("arm_controller")
            for ctrl, names in (("arm_controller", self.names[:3]),
                                ("wrist_controller", self.names[3:])):
                part = copy.deepcopy(whole)
                part["ros__parameters"]["joints"] = names
                constraints = part["ros__parameters"].get("constraints", {})
                for other in self.names:
                    if other not in names:
                        constraints.pop(other, None)
                data[ctrl] = part
            cm_params = data["controller_manager"]["ros__parameters"]
            for key, value in list(cm_params.items()):
                if isinstance(value, dict) and value.get("type", "").endswith(
                        "JointTrajectoryController") and key not in data:
                    cm_params.pop(key)
            for ctrl in ("arm_controller", "wrist_controller"):
                cm_params.setdefault(ctrl, {"type": "joint_trajectory_controller/"
                                                   "JointTrajectoryController"})
        config, findings = parse_controllers(data, lines, "test")
        assert not [f for f in findings if f.severity.value == "error"], findings
        self.seg = Segment.create(name, len(joints), 1000.0)
        self.arm = SimulatedArm(joints)
        self.driver = RtDriver(RtDriverConfig(), joints, self.seg, self.arm)
        self.cm = ControllerManager(self.plan, config,
                                    plugin_loader=lambda plugin: ShmHardwareInterface)
        self.driver.cycle(self.ns, self.ns / 1e9)
        self.cm.start()
        self.events = []
        self.path: list[list[float]] = []  # the arm after each cycle
        self.sent: list[list[float]] = []  # the RT driver's command to the arm
        result = {}
        th = threading.Thread(target=lambda: result.update(
            r=self.driver.request_mode(RobotMode.TRAJECTORY, False)))
        th.start()
        while th.is_alive():
            self.step()
            th.join(0.0005)
        assert result["r"][0], result
        self.step(50)

    def step(self, n=1, cm=True):
        for _ in range(n):
            self.ns += 1_000_000
            self.driver.cycle(self.ns, self.ns / 1e9)
            if cm:  # (False: the controller manager stalls)
                self.events += self.cm.update(self.ns / 1e9)
            self.path.append(list(self.arm.p))
            self.sent.append(list(self.driver.output))

    def results(self):
        return [e.message for e in self.events if e.kind == "result"]

    def close(self):
        self.cm.stop()
        self.seg.close()


@pytest.fixture
def lockstep(request, monkeypatch):
    made = []

    def make(**kw):
        made.append(Lockstep(robot_name(request) + str(len(made)), monkeypatch, **kw))
        return made[-1]
    yield make
    for sim in made:
        sim.close()


def came_back(rows, i=0):
    """How far joint i went back from the furthest it got (rad)."""
    xs = [row[i] for row in rows]
    peak = max(xs)
    return peak - min(xs[xs.index(peak):])


def moving(sim, distance, cycles):
    """The arm controller's move_to of joint0 by ``distance``, ``cycles`` into it; returns
    the controller and the index from which the stream is checked."""
    jtc = sim.cm.controllers["arm_controller"]
    target = list(jtc.actual)
    target[0] += distance
    assert jtc.submit_move_to(m.MoveToGoal(joint_names=sim.names, positions=target)).accepted
    sim.step(cycles)
    return jtc, len(sim.sent)


def never_back(sim, since):
    """Neither the command nor (beyond the servo's overshoot) the arm went back."""
    assert came_back(sim.sent[since:]) < JERK_BACK
    assert came_back(sim.path[since:]) < SERVO_OVERSHOOT


def fails_once(call, exc):
    """``call``, raising ``exc`` the first time."""
    left = [1]

    def once(*args, **kw):
        if left[0]:
            left[0] -= 1
            raise exc
        return call(*args, **kw)
    return once


def test_a_let_go_while_decelerating_never_commands_the_arm_back(lockstep):
    sim = lockstep()
    jtc, since = moving(sim, 0.3, 520)  # decelerating hard onto the target
    sim.cm.switches.put(Switch([], ["arm_controller"], False))
    sim.step(600)
    never_back(sim, since)
    assert not jtc.active


def test_after_a_hardware_error_the_arm_is_never_sent_back(lockstep):
    """One read error mid-move at 2.4 rad/s; the controller switched off meanwhile. On the
    component's recovery, the command frozen at the failure (0.69 rad behind) was written
    at once."""
    sim = lockstep()
    jtc, since = moving(sim, 2.0, 600)
    hw = sim.cm.hardware[0]
    hw.plugin.read = fails_once(hw.plugin.read, HardwareError("a transient read error"))
    sim.cm.want_active.discard("arm_controller")
    sim.step(2500)  # the recovery comes after 0.5 s
    never_back(sim, since)
    assert "a transient read error" in sim.results()[-1].error_string


def test_a_manager_defect_mid_move_never_swings_the_arm(lockstep):
    """One cycle of a defect in the manager's own work while decelerating: the controller
    lets go, and came back at a turning point of the arm (one velocity sample under 0.01
    rad/s) and swung it 36 mrad; it takes over once the arm has rested REST_CYCLES."""
    sim = lockstep()
    jtc, since = moving(sim, 0.3, 520)
    sim.cm._apply_switches = fails_once(sim.cm._apply_switches, RuntimeError("a defect"))
    sim.step(1000)
    never_back(sim, since)
    assert jtc.active  # back, at rest


def test_a_controller_whose_braking_raises_lets_go_of_the_arm(lockstep):
    """A controller that raises in its goal, then in the braking that follows: it held its
    last command, frozen where the arm was (the RT driver braked past it and came back).
    It lets go: its component is written nothing, and the RT driver brakes."""
    sim = lockstep()
    jtc, since = moving(sim, 1.0, 300)
    jtc._advance_goal = lambda *a: 1 / 0
    jtc._otg_step = lambda *a, **k: 1 / 0
    sim.step(5)
    assert not jtc.active
    plugin = sim.cm.hardware[0].plugin
    written = plugin.sequence
    for _ in range(2000):  # nothing written until it takes over, the arm at rest
        sim.step()
        if jtc.active:
            break
        assert plugin.sequence == written
    assert jtc.active and max(map(abs, sim.arm.v)) < 0.01
    sim.step(300)
    never_back(sim, since)
    assert sim.driver.safety_counts()["stale_brakes"] == 1


def test_a_second_controller_on_the_component_lets_go_and_comes_back(lockstep):
    """Two controllers on one component; one is switched off mid-move. The other lost its
    commands too (the component silent) and could never move again; now it lets go as
    well, and takes over again once the arm rests."""
    sim = lockstep(split=True)
    arm, wrist = sim.cm.controllers["arm_controller"], sim.cm.controllers["wrist_controller"]
    assert arm.active and wrist.active
    a = list(arm.actual)
    a[0] += 1.0
    w = list(wrist.actual)
    w[0] += 1.0
    assert arm.submit_move_to(m.MoveToGoal(joint_names=arm.joints, positions=a)).accepted
    assert wrist.submit_move_to(m.MoveToGoal(joint_names=wrist.joints, positions=w)).accepted
    sim.step(300)
    since = len(sim.sent)
    sim.cm.switches.put(Switch([], ["arm_controller"], False))
    sim.step(2000)
    for i in (0, 3):
        assert came_back(sim.sent[since:], i) < JERK_BACK
    assert not arm.active and wrist.active
    back = [x - 0.3 for x in wrist.actual]
    assert wrist.submit_move_to(m.MoveToGoal(joint_names=wrist.joints,
                                             positions=back)).accepted
    sim.step(3000)
    assert sim.results()[-1].status is m.GoalStatus.SUCCEEDED
    assert abs(sim.arm.p[3] - back[0]) < 1e-3


def test_a_controller_manager_stalled_past_the_watchdog_never_sends_the_arm_back(lockstep):
    """The controller manager stalled 60 ms mid-move (accelerating): the RT driver braked,
    its watchdog held, the controller aborted and restarted from where the arm had been
    (its actual position, read while the stream braked on), and the arm was sent 0.26 rad
    back once commands were fresh again. A controller whose hardware stops accepting mid-
    move lets go of the arm, and takes over where it rests."""
    sim = lockstep()
    jtc = sim.cm.controllers["arm_controller"]
    target = list(jtc.actual)
    target[0] += 1.0
    assert jtc.submit_move_to(m.MoveToGoal(joint_names=sim.names, positions=target)).accepted
    sim.step(300)
    since = len(sim.sent)
    sim.step(60, cm=False)
    sim.step(1500)
    assert came_back(sim.sent[since:]) < JERK_BACK
    assert came_back(sim.path[since:]) < SERVO_OVERSHOOT
    assert jtc.active  # back, at rest


def test_a_second_controller_manager_is_refused_and_says_why(lockstep, caplog):
    """Issue 28, item 1: a second controller manager of the same robot (a second launch)
    wrote into the first one's command block. Its hardware is refused, with WHAT/WHY/HOW in
    its log, and the first robot's commands are the first manager's alone."""
    sim = lockstep()
    jtc, _ = moving(sim, 0.3, 100)
    second = ControllerManager(sim.plan, sim.cm.config,
                               plugin_loader=lambda plugin: ShmHardwareInterface)
    second.start()
    try:
        for _ in range(5):
            second.update(sim.ns / 1e9)
        assert second.hardware[0].plugin.segment is None
        assert not any(c.active for c in second.controllers.values())
        assert "already commanded by another controller manager" in caplog.text
        assert "HOW:" in caplog.text
        sim.step(2000)
        assert sim.results()[-1].status is m.GoalStatus.SUCCEEDED  # undisturbed
    finally:
        second.stop()
