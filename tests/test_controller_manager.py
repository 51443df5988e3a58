"""The controller manager and the joint trajectory controller in process, on the mock
hardware: time is driven by the test, one update() per cycle."""

import math

import pytest

from plem_runtime.bus import messages as m
from plem_runtime.control.manager import ControllerManager, load_hardware_plugin
from plem_runtime.description.controllers_config import (
    generate_controllers_yaml,
    parse_controllers,
)
from plem_runtime.control.hardware import HardwareError, HardwareState
from plem_runtime.control.hardware.mock import GenericSystem
from plem_runtime.launch.standalone import plan_for
from plem_runtime.description.yamlio import loads
from conftest import make_continuous, wait_for, with_plugin

DT = 0.001


def config_for(plan, **overrides):
    text = generate_controllers_yaml([j.name for j in plan.joints])
    data, lines = loads(text)
    params = data["arm_controller"]["ros__parameters"]
    params.update(overrides)
    config, findings = parse_controllers(data, lines, "test")
    assert not [f for f in findings if f.severity.value == "error"]
    return config


class Rig:
    def __init__(self, make_pkg, loader=None, continuous=(), **overrides):
        pkg = make_pkg()
        for joint in continuous:
            make_continuous(pkg, joint)
        with_plugin(pkg)
        self.plan = plan_for(str(pkg), robot_name="t", connect=None,
                             component="controller_manager", params={})
        self.cm = ControllerManager(self.plan, config_for(self.plan, **overrides),
                                    plugin_loader=loader)
        self.cm.start()
        self.t = 100.0
        self.events = []
        self.desired = []
        self.run(2)
        self.jtc = self.cm.controllers["arm_controller"]
        self.names = self.jtc.joints

    def run(self, n=1, until=None):
        for _ in range(n):
            self.t += DT
            self.events += self.cm.update(self.t)
            if self.cm.controllers["arm_controller"].active:
                self.desired.append(list(self.cm.controllers["arm_controller"].desired))
            if until is not None and until():
                return True
        return False

    def results(self):
        return [e.message for e in self.events if e.kind == "result"]

    def feedback(self):
        return [e.message for e in self.events if e.kind == "feedback"]


def goal(names, rows, **kw):
    return m.FollowJointTrajectoryGoal(
        joint_names=names, points=[m.TrajectoryPoint(positions=p, time_from_start=t)
                                   for p, t in rows], **kw)


def test_goal_succeeds_with_feedback(make_pkg):
    r = Rig(make_pkg)
    home = list(r.jtc.actual)
    target = [h + 0.2 for h in home]
    reply = r.jtc.submit(goal(r.names, [(target, 2.0)]))
    assert reply.accepted and reply.goal_id
    assert r.run(4000, until=lambda: r.results())
    result, = r.results()
    assert result.status is m.GoalStatus.SUCCEEDED and result.error_code == 0
    assert result.final_positions == pytest.approx(target, abs=0.01)
    fb = r.feedback()
    assert 80 <= len(fb) <= 120  # 50 Hz over about 2 s
    assert fb[0].goal_id == reply.goal_id and fb[0].duration == pytest.approx(2.0)
    assert r.jtc.result_of(reply.goal_id) == result


def test_preemption_cancels_the_old_goal_and_continues_smoothly(make_pkg):
    r = Rig(make_pkg)
    home = list(r.jtc.actual)
    first = r.jtc.submit(goal(r.names, [([h + 0.4 for h in home], 4.0)]))
    r.run(1000)
    second = r.jtc.submit(goal(r.names, [(home, 3.0)]))
    r.run(4000, until=lambda: len(r.results()) == 2)
    a, b = r.results()
    assert (a.goal_id, a.status, a.error_string) == \
        (first.goal_id, m.GoalStatus.CANCELED, "preempted by a new goal")
    assert (b.goal_id, b.status) == (second.goal_id, m.GoalStatus.SUCCEEDED)
    steps = [abs(x[0] - y[0]) for x, y in zip(r.desired, r.desired[1:])]
    assert max(steps) < 2 * DT * r.plan.joints[0].max_velocity  # no jump at the switch
    # nor in velocity: the new goal starts from the commanded state at its velocity
    v = [(y[0] - x[0]) / DT for x, y in zip(r.desired, r.desired[1:])]
    dv = [abs(b - a) for a, b in zip(v, v[1:])]
    assert max(dv) <= DT * r.plan.joints[0].max_acceleration * 1.05


def test_cancel_stops_within_limits_and_holds(make_pkg):
    r = Rig(make_pkg)
    home = list(r.jtc.actual)
    reply = r.jtc.submit(goal(r.names, [([h + 1.0 for h in home], 3.0)]))
    r.run(1500)
    assert r.jtc.cancel(reply.goal_id).ok
    r.run(3000)
    result, = r.results()
    assert result.status is m.GoalStatus.CANCELED
    tail = r.desired[-100:]
    assert all(row == tail[-1] for row in tail)  # holding
    lim = r.plan.joints[0]
    v = [(y[0] - x[0]) / DT for x, y in zip(r.desired, r.desired[1:])]
    acc = [(y - x) / DT for x, y in zip(v, v[1:])]
    assert max(map(abs, v)) <= lim.max_velocity * 1.01
    assert max(map(abs, acc[1600:])) <= lim.max_acceleration * 1.05  # the braking part


def test_move_to_is_time_optimal_within_limits(make_pkg):
    r = Rig(make_pkg)
    reply = r.jtc.submit_move_to(m.MoveToGoal(joint_names=["joint0"], positions=[1.0]))
    assert reply.accepted, reply.reason
    r.run(10000, until=lambda: r.results())
    result, = r.results()
    assert result.status is m.GoalStatus.SUCCEEDED
    j0 = [row[0] for row in r.desired]
    assert max(j0) <= 1.0 + 1e-9 and j0[-1] == pytest.approx(1.0, abs=1e-6)
    lim = r.plan.joints[0]
    v = [(b - a) / DT for a, b in zip(j0, j0[1:])]
    assert max(map(abs, v)) <= lim.max_velocity * 1.01
    # about the time-optimal duration for 1 rad at these limits
    moving = sum(1 for x in v if abs(x) > 1e-6) * DT
    assert moving < 1.0 / lim.max_velocity + lim.max_velocity / lim.max_acceleration + 0.5


@pytest.mark.parametrize("names,positions,fragment", [
    (["joint0"], [5.0], "outside"), (["nope"], [0.0], "unknown joint"),
    (["joint0"], [math.inf], "not a number")])
def test_move_to_rejections(make_pkg, names, positions, fragment):
    r = Rig(make_pkg)
    reply = r.jtc.submit_move_to(m.MoveToGoal(joint_names=names, positions=positions))
    assert not reply.accepted and fragment in reply.reason


def test_an_ambiguous_goal_is_rejected_and_preempts_nothing(make_pkg):
    """move_to([0.5, -0.5], joint_names=[joint0, joint0]) was accepted (the last value won),
    and an empty move_to preempted the running goal to move nothing (issue 18)."""
    r = Rig(make_pkg, allow_partial_joints_goal=True)
    assert r.jtc.submit_move_to(m.MoveToGoal(joint_names=["joint1"], positions=[0.4])).accepted
    r.run(50)
    for names, positions, fragment in [(["joint0", "joint0"], [0.5, -0.5], "more than once"),
                                       ([], [], "names no joints")]:
        reply = r.jtc.submit_move_to(m.MoveToGoal(joint_names=names, positions=positions))
        assert not reply.accepted and fragment in reply.reason, reply
        reply = r.jtc.submit(goal(names, [([0.1] * len(names), 1.0)]))
        assert not reply.accepted and fragment in reply.reason, reply
    r.run(10000, until=lambda: r.results())
    result, = r.results()  # the running goal was never preempted
    assert result.status is m.GoalStatus.SUCCEEDED


@pytest.mark.parametrize("kw,fragment", [
    ({"rows_time": 1e308}, "time_from_start"), ({"rows_time": math.nan}, "time_from_start"),
    ({"goal_time_tolerance": 1e308}, "goal_time_tolerance"),
    ({"goal_time_tolerance": -1.0}, "goal_time_tolerance"),
    ({"stamp": 1e308}, "header stamp"), ({"stamp": -5.0}, "header stamp"),
    ({"path_tolerance": [m.JointToleranceMsg(name="joint0", position=math.inf)]},
     "path tolerance")])
def test_unbounded_times_are_an_invalid_goal(make_pkg, kw, fragment):
    """time_from_start 1e308 logged a traceback in the controller manager and replied
    OverflowError (issue 18): every time is bounded, and the goal is INVALID_GOAL."""
    r = Rig(make_pkg)
    t = kw.pop("rows_time", 2.0)
    reply = r.jtc.submit(goal(r.names, [([x + 0.1 for x in r.jtc.actual], t)], **kw))
    assert not reply.accepted and fragment in reply.reason, reply
    assert reply.error_code == -1  # INVALID_GOAL


def test_partial_goals_need_the_flag(make_pkg):
    r = Rig(make_pkg)
    reply = r.jtc.submit(goal(["joint0"], [([0.3], 2.0)]))
    assert not reply.accepted and "allow_partial_joints_goal" in reply.reason
    r2 = Rig(make_pkg, allow_partial_joints_goal=True)
    assert r2.jtc.submit(goal(["joint0"], [([0.3], 2.0)])).accepted


def test_goal_tolerance_timeout_aborts(make_pkg):
    r = Rig(make_pkg)
    home = list(r.jtc.actual)
    r.jtc.submit(goal(r.names, [([h + 0.1 for h in home], 1.0)], goal_time_tolerance=0.2,
                      goal_tolerance=[m.JointToleranceMsg(name="joint0", position=1e-9)]))
    r.cm.hardware[0].plugin.command  # the mock mirrors commands: make joint0 lag behind
    hw = r.cm.hardware[0].plugin
    original = hw.read

    def lagging(time, period):
        original(time, period)
        hw.state["joint0/position"] -= 0.001
    hw.read = lagging
    r.run(3000, until=lambda: r.results())
    result, = r.results()
    assert result.status is m.GoalStatus.ABORTED and result.error_code == -5


def test_listing_and_switching(make_pkg):
    r = Rig(make_pkg)
    info, = r.cm.list_controllers().controllers
    assert info.state == "active" and "joint0/position" in info.claimed_interfaces
    hw = r.cm.list_hardware()
    assert hw.components[0].plugin == "mock_components/GenericSystem"
    assert any(i.claimed for i in hw.command_interfaces)
    import threading
    box = {}
    th = threading.Thread(target=lambda: box.update(
        a=r.cm.request_switch([], ["arm_controller"], True)))
    th.start()
    while th.is_alive():
        r.run()
    assert box["a"].ok and not r.jtc.active
    bad = {}
    th = threading.Thread(target=lambda: bad.update(a=r.cm.request_switch(["nope"], [], True)))
    th.start()
    while th.is_alive():
        r.run()
    assert not bad["a"].ok and "unknown controller" in bad["a"].reason


class Flaky(GenericSystem):
    """Fails reads while ``broken`` is set, like a hardware link going down."""
    broken = False

    def read(self, time, period):
        if Flaky.broken:
            raise HardwareError("link down")
        return super().read(time, period)


def test_hardware_error_deactivates_aborts_and_recovers(make_pkg):
    Flaky.broken = False
    r = Rig(make_pkg, loader=lambda name: Flaky)
    home = list(r.jtc.actual)
    reply = r.jtc.submit(goal(r.names, [([h + 0.3 for h in home], 3.0)]))
    r.run(500)
    Flaky.broken = True
    r.run(100)
    result, = r.results()
    assert result.goal_id == reply.goal_id and result.status is m.GoalStatus.ABORTED
    assert "link down" in result.error_string
    assert not r.jtc.active
    assert r.cm.hardware[0].state is HardwareState.UNCONFIGURED
    Flaky.broken = False
    r.run(1000, until=lambda: r.jtc.active)
    assert r.jtc.active and r.cm.hardware[0].state is HardwareState.ACTIVE
    assert r.jtc.submit(goal(r.names, [(home, 2.0)])).accepted


def test_legacy_plugin_name_maps_to_the_mock(caplog):
    import logging
    with caplog.at_level(logging.WARNING):
        cls = load_hardware_plugin("fake_components/GenericSystem")
    assert cls is GenericSystem and "deprecated" in caplog.text


def test_header_stamp_in_the_past_skips_due_points(make_pkg):
    """ROS2's trajectory.header.stamp: time 0 of the trajectory. Points already due are
    skipped and the rest keep their absolute times; all in the past is OLD_HEADER_TIMESTAMP."""
    import time

    r = Rig(make_pkg)
    home = list(r.jtc.actual)
    rows = [([h + 0.0002 * k for h in home], 0.1 * k) for k in range(1, 31)]
    old = r.jtc.submit(goal(r.names, rows[:5], stamp=time.time() - 10.0))
    assert not old.accepted and old.error_code == -3 and "in the past" in old.reason
    stamped = time.time() - 1.05  # the first 10 points (1.05 s) are due already
    reply = r.jtc.submit(goal(r.names, rows, stamp=stamped))
    assert reply.accepted, reply.reason
    r.run(2)
    traj = r.cm.controllers["arm_controller"].goal.trajectory
    offset = 3.0 - traj.duration  # how long ago (wall) the trajectory's time 0 was
    assert 1.05 - 2e-3 <= offset < 1.5
    due = [t - offset for _, t in rows if t - offset > 1e-4]
    assert traj.point_times() == pytest.approx(due)
    assert len(due) < len(rows) - 9  # the first 10 points were skipped


def _move_and_record(r, joint, x, budget):
    i = r.names.index(joint)
    start = len(r.desired)
    reply = r.jtc.submit_move_to(m.MoveToGoal(joint_names=[joint], positions=[x]))
    assert reply.accepted, reply.reason
    n = len(r.results())
    assert r.run(budget, until=lambda: len(r.results()) > n)
    return r.results()[-1], [row[i] for row in r.desired[start:]]


def test_continuous_joint_move_to_takes_the_short_way(make_pkg):
    """ros2_controllers (Jazzy) wraps continuous joints: 3.0 -> -3.0 is +0.283 rad, not -6
    rad (about 10 s at these limits). The state stays unwrapped: the arm ends at 3.283."""
    r = Rig(make_pkg, continuous=("joint5",))
    assert r.jtc.wrap == [n == "joint5" for n in r.names]
    result, _ = _move_and_record(r, "joint5", 3.0, 20000)
    assert result.status is m.GoalStatus.SUCCEEDED
    lim = r.plan.joints[r.names.index("joint5")]
    short = 2 * math.pi - 6.0
    # budget: a few times the time-optimal duration of the short way, far below the long way
    budget = int((short / lim.max_velocity + 3 * lim.max_velocity / lim.max_acceleration)
                 / DT)
    assert budget * DT < 6.0 / lim.max_velocity
    result, path = _move_and_record(r, "joint5", -3.0, budget)
    assert result.status is m.GoalStatus.SUCCEEDED, result
    assert min(path) >= 3.0 - 1e-9 and max(path) == pytest.approx(3.0 + short, abs=1e-6)
    assert r.jtc.actual[r.names.index("joint5")] == pytest.approx(3.0 + short, abs=0.01)


def test_continuous_joint_trajectory_across_pi_is_accepted_and_short(make_pkg):
    """A 1 s trajectory from 3.0 to -3.0 was rejected ("acceleration 36.004 exceeds the
    limit"); wrapped, it is a 0.283 rad move within the limits."""
    r = Rig(make_pkg, continuous=("joint5",))
    _move_and_record(r, "joint5", 3.0, 20000)
    i = r.names.index("joint5")
    target = list(r.jtc.actual)
    target[i] = -3.0
    reply = r.jtc.submit(goal(r.names, [(target, 1.0)]))
    assert reply.accepted, reply.reason
    start = len(r.desired)
    n = len(r.results())
    assert r.run(4000, until=lambda: len(r.results()) > n)
    assert r.results()[-1].status is m.GoalStatus.SUCCEEDED, r.results()[-1]
    path = [row[i] for row in r.desired[start:]]
    assert min(path) >= 3.0 - 1e-3 and max(path) <= 2 * math.pi - 3.0 + 1e-3
    # the same trajectory on a revolute joint is still the long way, and rejected
    plain = Rig(make_pkg)
    _move_and_record(plain, "joint5", 3.0, 20000)
    target = list(plain.jtc.actual)
    target[i] = -3.0
    refused = plain.jtc.submit(goal(plain.names, [(target, 1.0)]))
    assert not refused.accepted and "exceeds the limit" in refused.reason


def test_stop_releases_the_ruckig_objects(make_pkg):
    """nanobind printed "leaked 3 instances ... ruckig.Ruckig" at some shutdowns: objects
    still alive when the interpreter exits. stop() lets go of them."""
    import ruckig

    r = Rig(make_pkg)
    reply = r.jtc.submit_move_to(m.MoveToGoal(joint_names=["joint0"], positions=[0.2]))
    assert reply.accepted
    r.run(50)

    def held():
        return [v for c in r.cm.controllers.values() for v in vars(c).values()
                if isinstance(v, tuple) and any(isinstance(x, ruckig.Ruckig) for x in v)
                or isinstance(v, ruckig.Ruckig)]

    assert held()  # a move in progress holds its generator
    r.cm.stop()
    assert held() == []


def test_a_watchdog_hold_in_trajectory_mode_says_so_and_how_it_clears():
    """Goals were refused with "the RT driver's watchdog is holding; request TRAJECTORY mode
    ... first" although the mode already was TRAJECTORY (issue 18)."""
    from plem_runtime.control.hardware.shm_interface import ShmHardwareInterface

    hw = ShmHardwareInterface()
    hw.segment = object()  # attached
    hw.mode, hw.flags = "TRAJECTORY", 2  # FLAG_WATCHDOG, not accepting
    ok, why = hw.accepting_commands()
    assert not ok and "request TRAJECTORY mode" not in why
    assert "watchdog" in why and "TRAJECTORY mode" in why and "clears by itself" in why
    hw.mode, hw.flags = "BRAKED", 0
    assert "request TRAJECTORY mode" in hw.accepting_commands()[1]


@pytest.mark.parametrize("kw", [{"velocity_scaling": 1e-5}, {"acceleration_scaling": 0.001},
                                {"velocity_scaling": 0.0}, {"velocity_scaling": math.nan}])
def test_move_to_scaling_has_a_lower_bound(make_pkg, kw):
    """velocity_scaling=1e-5 passed the (0, 1] check, then ruckig's -101 (ValueError, not
    RuckigError) crashed the controller manager."""
    r = Rig(make_pkg)
    target = [x + 1.0 for x in r.jtc.actual]
    reply = r.jtc.submit_move_to(m.MoveToGoal(joint_names=r.names, positions=target, **kw))
    assert not reply.accepted and "[0.01, 1]" in reply.reason, reply.reason


def test_a_ruckig_result_its_enum_lacks_aborts_the_goal_not_the_loop(make_pkg):
    """The lower bound keeps 1e-5 out; a trajectory ruckig still cannot plan (here: the
    bound lowered past it) aborts the goal with ruckig's reason, and the loop goes on."""
    import plem_runtime.control.trajectory as trajectory

    r = Rig(make_pkg)
    target = [x + 1.0 for x in r.jtc.actual]
    old = trajectory.MIN_SCALING
    trajectory.MIN_SCALING = 1e-9
    try:
        reply = r.jtc.submit_move_to(m.MoveToGoal(joint_names=r.names, positions=target,
                                                  velocity_scaling=1e-5,
                                                  acceleration_scaling=1e-5))
    finally:
        trajectory.MIN_SCALING = old
    assert reply.accepted
    assert r.run(50, until=lambda: r.results())
    result = r.results()[-1]
    assert result.status is m.GoalStatus.ABORTED and "-101" in result.error_string


def test_a_controller_that_raises_aborts_its_goal_and_brakes(make_pkg, caplog):
    """No exception leaves the controller manager's cycle: the goal ends ABORTED with the
    reason, the controller brakes within its limits, and the loop runs on."""
    r = Rig(make_pkg)
    target = [x + 0.5 for x in r.jtc.actual]
    assert r.jtc.submit_move_to(m.MoveToGoal(joint_names=r.names, positions=target)).accepted
    r.run(300)
    advance = r.jtc._advance_goal
    r.jtc._advance_goal = lambda *a: 1 / 0
    r.run(1)  # no exception here
    r.jtc._advance_goal = advance
    result = r.results()[-1]
    assert result.status is m.GoalStatus.ABORTED
    assert "internal error: ZeroDivisionError" in result.error_string
    assert r.jtc.braking
    assert r.run(3000, until=lambda: not r.jtc.braking)
    before = list(r.jtc.desired)
    r.run(100)
    assert r.jtc.desired == before  # at rest, holding
    # braking itself raising: it lets go of the arm (its hardware held where it is, with
    # no velocity; the RT driver's hardware would be written nothing: it brakes itself)
    assert r.jtc.submit_move_to(m.MoveToGoal(joint_names=r.names, positions=target)).accepted
    r.run(300)
    r.jtc._advance_goal = lambda *a: 1 / 0
    r.jtc._otg_step = lambda *a, **k: 1 / 0
    r.run(5)
    assert not r.jtc.active and r.jtc.goal is None
    hw = r.cm.hardware[0]
    assert all(v == 0.0 for k, v in hw.plugin.command.items() if k.endswith("/velocity"))
    # the same reason is logged once, with its traceback
    assert sum("raised in its cycle" in rec.message for rec in caplog.records) == 1


class Buggy(GenericSystem):
    """A vendor plugin with a defect: its write raises something other than HardwareError."""
    broken = False

    def write(self, time, period):
        if Buggy.broken:
            raise KeyError("joint9/position")
        return super().write(time, period)


def test_a_plugin_that_raises_anything_is_a_hardware_error_not_a_crash(make_pkg):
    """Only HardwareError was caught: a plugin's KeyError left the controller manager's
    loop. Any exception of a plugin is that component's error, handled as one."""
    Buggy.broken = False
    r = Rig(make_pkg, loader=lambda name: Buggy)
    home = list(r.jtc.actual)
    assert r.jtc.submit(goal(r.names, [([h + 0.3 for h in home], 3.0)])).accepted
    r.run(300)
    Buggy.broken = True
    r.run(50)  # no exception here
    result, = r.results()
    assert result.status is m.GoalStatus.ABORTED and "KeyError" in result.error_string
    assert not r.jtc.active
    Buggy.broken = False
    assert r.run(2000, until=lambda: r.jtc.active)


def test_cancels_of_unknown_goals_are_refused_and_kept_nowhere(make_pkg):
    """Every cancel of an unknown goal id, of any length, was kept in a set for ever
    (issue 27): a client could grow the controller manager without bound. A cancel names
    a goal this controller issued, as rclcpp_action's cancel does (ERROR_UNKNOWN_GOAL_ID)."""
    import tracemalloc

    r = Rig(make_pkg)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for n in range(2000):
        ack = r.jtc.cancel(f"nope{n}" + "x" * 10_000)
        assert not ack.ok and "at most" in ack.reason
        ack = r.jtc.cancel(f"nope{n}")
        assert not ack.ok and f"no goal 'nope{n}'" in ack.reason
    r.run(5)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert grown < 1_000_000, grown  # 2000 ids of 10 kB were 20 MB
    # the goals it issued are still cancelled, however the cancel and the goal meet: a
    # goal preempted before its cancel is taken is not remembered either
    home = list(r.jtc.actual)
    first = r.jtc.submit(goal(r.names, [([h + 0.3 for h in home], 3.0)]))
    second = r.jtc.submit(goal(r.names, [([h + 0.2 for h in home], 3.0)]))
    assert r.jtc.cancel(first.goal_id).ok and r.jtc.cancel(second.goal_id).ok
    r.run(3000, until=lambda: len(r.results()) == 2)
    a, b = r.results()
    assert (a.goal_id, a.status) == (first.goal_id, m.GoalStatus.CANCELED)
    assert (b.goal_id, b.status) == (second.goal_id, m.GoalStatus.CANCELED)
    assert not r.jtc.cancel(first.goal_id).ok  # it ended


class Counting(GenericSystem):
    """Counts its writes, and keeps the commands written."""
    writes = 0
    written: list = []

    def write(self, time, period):
        Counting.writes += 1
        Counting.written.append(dict(self.command))
        return super().write(time, period)


def test_a_controller_that_raises_every_cycle_writes_no_feedforward(make_pkg):
    """A controller that raises every cycle, braking included: its frozen command, with its
    velocity feedforward, was written each cycle, and the RT driver chased a stream that did
    not move (the arm swung +-0.2 rad for ever). Now its hardware is not written (the RT
    driver's watchdog brakes the arm), and its feedforward is zero."""
    Counting.writes, Counting.written = 0, []
    r = Rig(make_pkg, loader=lambda name: Counting)
    target = [x + 0.5 for x in r.jtc.actual]
    assert r.jtc.submit_move_to(m.MoveToGoal(joint_names=r.names, positions=target)).accepted
    r.run(300)
    assert any(abs(v) > 0.01 for k, v in r.cm.command.items() if k.endswith("/velocity"))
    r.jtc.update = lambda *a, **k: 1 / 0
    before = Counting.writes
    r.run(2)  # no exception here
    assert Counting.writes == before  # the cycle it raised and the next (still moving)
    # the mock's arm stops where it was written last: at rest there, the controller comes
    # back from there, and raises again; what is written holds it, with no feedforward
    r.run(100)
    for cmd in Counting.written[before:]:
        assert all(v == 0.0 for k, v in cmd.items()
                   if k.endswith(("/velocity", "/acceleration"))), cmd


def test_a_controller_whose_activation_raises_is_no_crash(make_pkg):
    """A controller's activation ran outside the loop's guard: its exception left it."""
    r = Rig(make_pkg)
    r.jtc.deactivate("a test")
    r.jtc.activate = lambda state: 1 / 0
    r.cm.want_active.add("arm_controller")
    r.run(20)  # no exception here
    assert not r.jtc.active


def test_a_defect_outside_the_controllers_guard_aborts_the_goal_not_the_loop(make_pkg):
    """An exception in the manager's own work (a component's recovery, a switch) left
    ControllerManager.update, and the node's loop with it (a traceback, a restart): now the
    active goals abort with the reason, nothing is written that cycle, and it runs on."""
    Counting.writes = 0
    r = Rig(make_pkg, loader=lambda name: Counting)
    target = [x + 0.5 for x in r.jtc.actual]
    assert r.jtc.submit_move_to(m.MoveToGoal(joint_names=r.names, positions=target)).accepted
    r.run(300)
    recover = r.cm._recover
    r.cm._recover = lambda now, events: {}["a defect"]
    before = Counting.writes
    r.run(5)  # no exception here
    assert Counting.writes == before
    result = r.results()[-1]
    assert result.status is m.GoalStatus.ABORTED and "KeyError" in result.error_string
    r.cm._recover = recover
    r.run(5)
    assert Counting.writes > before  # and it runs on: braking within the limits


def test_a_partial_goal_never_freezes_the_joints_it_leaves_out_mid_move(make_pkg):
    """A partial goal (allow_partial_joints_goal) or a move_to of some joints, preempting a
    moving motion, left the joints it omits at their commanded positions with their old
    velocities (a stream contradicting itself: the arm swung; now the RT driver faults), or
    sent them back where they were (braked past it and back). Refused while they move; once
    at rest, accepted."""
    r = Rig(make_pkg, allow_partial_joints_goal=True)
    home = list(r.jtc.actual)
    target = [x + 0.5 for x in home]
    assert r.jtc.submit_move_to(m.MoveToGoal(joint_names=r.names, positions=target)).accepted
    partial = goal(r.names[:3], [([h + 0.2 for h in home[:3]], 3.0)])
    r.run(3)  # just started: still slow, but accelerating
    assert not r.jtc.submit(partial).accepted
    r.run(300)
    reply = r.jtc.submit(partial)
    assert not reply.accepted and "still move" in reply.reason, reply
    reply = r.jtc.submit_move_to(m.MoveToGoal(joint_names=r.names[:1], positions=[0.1]))
    assert not reply.accepted and "still move" in reply.reason, reply
    assert r.run(5000, until=lambda: r.results())
    assert r.results()[-1].status is m.GoalStatus.SUCCEEDED  # the running goal went on
    assert r.jtc.submit(partial).accepted


def test_a_late_cycle_moves_the_stream_as_far_as_its_time(make_pkg):
    """move_to stepped ruckig one period a cycle, whatever the time: a controller manager
    running every 2 ms sent positions moving at half their stated velocity (stamped with
    the real time), and the RT driver's limiter chased them (the arm swung +-1 rad/s on a
    1 rad move). Its steps follow the time."""
    r = Rig(make_pkg)
    target = list(r.jtc.actual)
    target[0] += 1.0
    assert r.jtc.submit_move_to(m.MoveToGoal(joint_names=r.names, positions=target)).accepted
    rows = []
    for _ in range(400):  # every 2 ms
        r.t += 2 * DT
        r.events += r.cm.update(r.t)
        rows.append((r.t, r.jtc.desired[0], r.jtc.desired_v[0]))
    for (t0, p0, v0), (t1, p1, v1) in zip(rows[50:], rows[51:300]):
        rate, mean = (p1 - p0) / (t1 - t0), (v0 + v1) / 2
        assert abs(rate - mean) < 0.05 * max(1.0, abs(mean)), (rate, mean)


def test_a_goal_whose_point_0_at_time_0_is_away_from_the_arm_is_refused(make_pkg):
    """Point 0 at time 0 says where the arm is. One 0.3 rad away was refused ("give it a
    time_from_start > 0"); with the goals built as arrays (issue 28, item 4) the check was
    skipped for every goal, point 0 was dropped, and the arm went straight to point 1: a
    path the client never sent (review 4)."""
    r = Rig(make_pkg)
    home = list(r.jtc.actual)
    away = [home[0] + 0.3] + home[1:]
    reply = r.jtc.submit(goal(r.names, [(away, 0.0), (home, 5.0)]))
    assert not reply.accepted and "point 0 is at time 0 but joint" in reply.reason, reply
    import warnings

    # numpy said "invalid value encountered in divide" in the controller manager's log for
    # this goal (the start row before its point 0 makes a segment of zero length)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        at_home = r.jtc.submit(goal(r.names, [(home, 0.0), (away, 5.0)]))  # where the arm is
    assert at_home.accepted, at_home.reason


def test_the_loop_idles_only_with_nothing_to_command(make_pkg):
    """Issue 31: the loop may wait longer between cycles only while every component is the
    RT driver's, active, and takes no commands outside TRAJECTORY, and nothing moves or
    waits: never while the robot takes commands or its watchdog holds in TRAJECTORY, a joint
    moves (or reads NaN), a goal, a brake, an inbox item or a switch is pending, a component
    was let go of or is down, or a component is a plugin that expects every cycle. An idle
    cycle writes nothing to a component that still takes no commands (hazard row 83)."""
    class Driver(GenericSystem):  # the RT driver's interface, as far as idle() asks
        accepting = (False, "the robot is in BRAKED mode")
        mode = "BRAKED"
        writes = 0

        def accepting_commands(self):
            return Driver.accepting

        def write(self, time_, period):
            Driver.writes += 1
            return super().write(time_, period)

    pkg = make_pkg()
    plan = plan_for(str(pkg), robot_name="t", connect=None, component="controller_manager",
                    params={})
    cm = ControllerManager(plan, config_for(plan), plugin_loader=lambda name: Driver)
    cm.start()
    t = [100.0]

    def cycle(idle=False):
        t[0] += DT
        cm.update(t[0], idle=idle)
        return cm.idle()

    assert not cm.idle()  # its controller is not active yet
    assert [cycle() for _ in range(3)][-1]
    writes = Driver.writes
    assert cycle(idle=True) and Driver.writes == writes  # (idle: nothing written)
    Driver.accepting, Driver.mode = (True, ""), "TRAJECTORY"
    assert not cycle(idle=True)  # TRAJECTORY: commanded every cycle, at rest or not
    assert Driver.writes == writes + 1  # (the cycle that read it writes)
    Driver.accepting = (False, "the RT driver's watchdog is holding")
    assert not cycle()  # (TRAJECTORY, the watchdog holding: it waits for fresh commands)
    Driver.accepting, Driver.mode = (False, "the robot is in BRAKED mode"), "BRAKED"
    assert cycle()
    for v in (0.5, math.nan):
        cm.state["joint2/velocity"] = v
        assert not cm.idle()
        assert cycle()  # (the next read: at rest again)
    jtc = cm.controllers["arm_controller"]
    hw = cm.hardware[0]
    for make, undo in (
            (lambda: jtc.inbox.put(("cancel", "x")), lambda: cycle()),
            (lambda: setattr(jtc, "braking", True), lambda: setattr(jtc, "braking", False)),
            (lambda: setattr(jtc, "goal", object()), lambda: setattr(jtc, "goal", None)),
            (lambda: cm.switches.put(object()), lambda: cm.switches.get()),
            (lambda: cm._silenced.add(hw), lambda: cm._silenced.discard(hw)),
            (lambda: setattr(hw, "state", HardwareState.UNCONFIGURED),
             lambda: setattr(hw, "state", HardwareState.ACTIVE))):
        make()
        assert not cm.idle()
        undo()
        assert cm.idle()
    accepting = Driver.accepting_commands
    Driver.accepting_commands = lambda self: 1 / 0  # a defect: never out of the loop
    assert not cm.idle()
    Driver.accepting_commands = accepting
    assert cm.idle()
    # a vendor's plugin (or the mock) expects every cycle, whatever it says of commands
    plugin_plan = plan_for(str(with_plugin(make_pkg())), robot_name="t2", connect=None,
                           component="controller_manager", params={})
    other = ControllerManager(plugin_plan, config_for(plugin_plan),
                              plugin_loader=lambda name: Driver)
    other.start()
    for _ in range(3):
        t[0] += DT
        other.update(t[0])
    assert other.controllers["arm_controller"].active and not other.idle()


def test_the_idle_period_is_a_fifth_of_the_watchdog_at_most(make_pkg):
    """10 ms, or a fifth of the RT driver's watchdog_ms when shorter; never idle (0) with a
    component that is not the RT driver's, or a watchdog that is not a number."""
    import msgspec

    from nodes.controller_manager import idle_period

    plan = plan_for(str(make_pkg()), robot_name="t", connect=None,
                    component="controller_manager", params={})

    def with_watchdog(value):
        driver = msgspec.structs.replace(plan.component("rt_driver"), name="rt_driver",
                                         params={"watchdog_ms": value})
        return msgspec.structs.replace(plan, components={**plan.components,
                                                         "rt_driver": driver})

    assert idle_period(plan) == 0.01
    assert idle_period(with_watchdog(20.0)) == pytest.approx(0.004)
    assert idle_period(with_watchdog(500)) == 0.01
    assert idle_period(with_watchdog("fast")) == 0.0
    mock = plan_for(str(with_plugin(make_pkg())), robot_name="t2", connect=None,
                    component="controller_manager", params={})
    assert idle_period(mock) == 0.0


def test_a_request_waits_for_a_cycle_begun_after_it():
    """IdleGate (issue 31): fresh() returns only after a cycle that began after it asked,
    idle or not (a request queued during a cycle waits for the next: that cycle's read was
    older), it cuts an idle wait short, and once the loop stopped it waits for nothing."""
    import threading

    from nodes.controller_manager import IdleGate

    gate = IdleGate(period=60.0)  # (an idle wait that only a request ends)
    answered = threading.Event()

    def ask():
        gate.fresh(timeout=30.0)
        answered.set()

    gate.before_cycle()  # a cycle has begun (its read done) ...
    t = threading.Thread(target=ask)
    t.start()
    wait_for(lambda: not gate._waiting.empty(), what="the request queued")
    gate.after_cycle(False)  # ... and ends: not the request's cycle
    assert not gate._waiting.empty() and not answered.is_set()  # (still waiting)
    gate.before_cycle()
    gate.after_cycle(False)  # the next one is
    assert answered.wait(10)
    t.join(10)

    woke = threading.Event()  # an idle wait, cut short by a request
    loop = threading.Thread(target=lambda: (gate.after_cycle(True), woke.set()))
    loop.start()
    answered.clear()
    t = threading.Thread(target=ask)
    t.start()
    assert woke.wait(10)  # (60 s otherwise)
    loop.join(10)
    gate.before_cycle()
    gate.after_cycle(False)
    assert answered.wait(10)
    t.join(10)
    gate.close()
    gate.fresh(timeout=30.0)  # returns at once: no cycle is coming
