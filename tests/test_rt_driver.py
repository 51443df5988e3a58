"""The RT driver's cycle, in process: a real segment, the simulated arm, and a test acting as
the controller. Time is driven by the test (no sleeps): one call to cycle() is one cycle."""

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from plem_runtime.rt.backends import BackendState
from plem_runtime.rt.backends.sim import SimulatedArm
from plem_runtime.description.loader import load
from plem_runtime.bus.messages import FaultCode, RobotMode
from plem_runtime.rt.driver_config import RtDriverConfig
from plem_runtime.launch.description_to_plan import joints_from
from plem_runtime.rt.driver import RtDriver
from plem_runtime.rt.shm import IF_POSITION, MODE_CODES, Segment, StateSample
from conftest import robot_name

JOINTS = joints_from(load("indy7_v2_description")[0])
PERIOD_NS = 1_000_000


class Recording(SimulatedArm):
    """The simulated arm, recording every command that reaches it."""

    def __init__(self, joints, params=None):
        super().__init__(joints, params)
        self.sent: list[tuple[list[float], bool]] = []

    def write_command(self, position, hold):
        self.sent.append((list(position), hold))
        super().write_command(position, hold)


class Rig:
    """``restore``: the simulated arm stands there before the driver starts (a driver
    restarted on an arm that is not at the start pose)."""

    def __init__(self, name, restore=None, **config):
        self.seg = Segment.create(name, 6, 1000.0)
        self.client = Segment.attach(name, 6)
        self.backend = Recording(JOINTS)
        if restore is not None:
            self.backend.restore(restore)
        self.driver = RtDriver(RtDriverConfig(**config), JOINTS, self.seg, self.backend)
        self.t = 1_000_000_000
        self.seq = 0
        self.path: list[list[float]] = []  # where the arm was after each cycle
        self.hand: list[float] | None = None  # rad per cycle a hand moves each joint by

    def cycle(self, n=1, command=None, heartbeat=True):
        for _ in range(n):
            self.t += PERIOD_NS
            if command is not None:
                self.seq += 1
                pos = command(self) if callable(command) else command
                self.client.command.write(self.t, self.seq, IF_POSITION, pos, [0.0] * 6,
                                          [0.0] * 6, [0.0] * 6)
            if heartbeat:
                self.client.beat_controller(self.t)
            if self.hand is not None:
                for i, step in enumerate(self.hand):
                    self.backend.p[i] += step
            self.driver.cycle(self.t, self.t / 1e9)
            self.path.append(list(self.backend.p))

    def mode(self, mode, reset=False):
        import threading
        result = {}
        th = threading.Thread(target=lambda: result.update(
            r=self.driver.request_mode(mode, reset)))
        th.start()
        while th.is_alive():
            self.cycle()
            th.join(0.001)
        return result["r"]

    def close(self):
        self.client.close()
        self.seg.close()


@pytest.fixture
def rig(request):
    rigs = []

    def make(restore=None, **config):
        r = Rig(robot_name(request) + str(len(rigs)), restore, **config)
        rigs.append(r)
        return r
    yield make
    for r in rigs:
        r.close()


def home():
    return [j.initial for j in JOINTS]


def test_starts_braked_and_ignores_commands(rig):
    r = rig()
    r.cycle(50, command=[0.5] * 6)
    assert r.driver.modes.mode is RobotMode.BRAKED
    assert all(hold for _, hold in r.backend.sent)
    assert r.backend.sent[-1][0] == home()


def test_trajectory_follows_commands_and_state_block_reports_it(rig):
    r = rig()
    assert r.mode(RobotMode.TRAJECTORY) == (True, "")
    target = list(home())
    target[0] = 0.2

    def ramp(rig_):  # a gentle feasible ramp from home
        k = rig_.seq
        out = list(home())
        out[0] = min(0.2, 0.2 * (k / 1000) ** 2 * (3 - 2 * k / 1000)) if k < 1000 else 0.2
        return out
    r.cycle(1600, command=ramp)
    assert abs(r.backend.sent[-1][0][0] - 0.2) < 1e-6
    s = StateSample(6)
    assert r.client.state.read(s)
    assert s.mode == 1 and s.flags & 1 and abs(s.position[0] - 0.2) < 1e-3
    assert r.seg.driver_cycle == r.driver.cycle_count


def test_watchdog_stops_and_holds_then_resumes(rig):
    r = rig(watchdog_ms=50)
    r.mode(RobotMode.TRAJECTORY)
    moving = lambda rig_: [h + 0.0005 * rig_.seq for h in home()]  # 0.5 rad/s
    r.cycle(600, command=moving)
    assert not r.driver.watchdog_holding
    r.cycle(49)  # commands stop; within the watchdog time nothing happens yet
    assert not r.driver.watchdog_holding
    r.cycle(2)
    assert r.driver.watchdog_holding and r.driver.watchdog_trips == 1
    r.cycle(1500)
    last = [p for p, _ in r.backend.sent[-20:]]
    assert all(x == last[-1] for x in last)  # holding
    assert r.driver.limiter.at_rest
    s = StateSample(6)
    r.client.state.read(s)
    assert s.flags & 2 and not s.flags & 1
    held = last[-1]
    r.cycle(10, command=held)
    assert not r.driver.watchdog_holding


def test_heartbeat_loss_alone_trips_the_watchdog(rig):
    r = rig(watchdog_ms=50)
    r.mode(RobotMode.TRAJECTORY)
    r.cycle(100, command=home(), heartbeat=False)
    assert r.driver.watchdog_holding


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_command_is_never_sent(rig, bad):
    r = rig()
    r.mode(RobotMode.TRAJECTORY)
    r.cycle(20, command=home())
    cmd = home()
    cmd[3] = bad
    r.cycle(1, command=cmd)
    assert r.driver.modes.mode is RobotMode.FAULT
    assert r.driver.modes.fault is FaultCode.INVALID_COMMAND
    r.cycle(200, command=cmd)
    assert all(math.isfinite(x) for p, _ in r.backend.sent for x in p)
    assert r.backend.sent[-1][1]  # braked once at rest
    assert r.driver.safety_counts()["nonfinite_rejected"] == 1
    # leaving FAULT needs a reset
    assert not r.mode(RobotMode.TRAJECTORY)[0]
    assert r.mode(RobotMode.BRAKED, reset=True) == (True, "")


def test_encoder_jump_and_stuck_joint_and_comm_loss_are_faults(rig):
    r = rig()
    r.cycle(5)
    r.backend.inject("encoder_jump", 2, 0.5)
    r.cycle(2)
    assert r.driver.modes.fault is FaultCode.ENCODER_JUMP
    r2 = rig(following_error=0.05, following_error_ms=50)
    r2.mode(RobotMode.TRAJECTORY)
    r2.backend.inject("stuck_joint", 1)
    r2.cycle(800, command=lambda rig_: [h + 0.0005 * rig_.seq for h in home()])
    assert r2.driver.modes.fault is FaultCode.FOLLOWING_ERROR
    r3 = rig()
    r3.backend.inject("communication_loss")
    r3.cycle(3)
    assert r3.driver.modes.fault is FaultCode.COMMUNICATION_LOSS
    r3.backend.inject("clear")
    r3.cycle(3)
    assert r3.mode(RobotMode.BRAKED, reset=True)[0]


def test_a_stall_while_moving_is_no_encoder_jump(rig):
    """The loop skips the cycles a stall costs; the arm moved for the whole stall, and the
    jump check allows for the time between the reads (it used to fault here)."""
    r = rig()
    r.mode(RobotMode.TRAJECTORY)
    moving = lambda rig_: [h + 0.002 * rig_.seq for h in home()]  # 2 rad/s
    r.cycle(1500, command=moving)
    moved = r.backend.p[0]
    r.t += 80 * PERIOD_NS  # an 80 ms stall: the arm moves ~0.16 rad meanwhile
    r.cycle(50, command=moving)
    assert r.backend.p[0] - moved > 0.1
    assert r.driver.modes.fault is FaultCode.NONE, r.driver.modes.fault_text
    r.backend.inject("encoder_jump", 0, 0.5)  # a real jump still is one
    r.cycle(2, command=moving)
    assert r.driver.modes.fault is FaultCode.ENCODER_JUMP


def test_after_a_stall_the_stream_goes_on_from_where_the_arm_is(rig):
    """During a stall the servo holds the last command: the arm stops, and the controller's
    trajectory runs on. Continued from where it left off, the stream would outrun the arm (a
    following error of 0.4 rad, a FAULT, seen over processes); restarted from the measured
    state, the arm catches up within its limits."""
    r = rig()
    r.mode(RobotMode.TRAJECTORY)
    t0 = r.t

    def cruise(rig_):  # 4 rad/s^2 up to 2 rad/s, then on at 2 rad/s
        t = (rig_.t - t0) / 1e9
        s = 2 * t * t if t < 0.5 else 0.5 + 2 * (t - 0.5)
        return [h + (s if i == 0 else 0.0) for i, h in enumerate(home())]
    r.cycle(700, command=cruise)
    lag = cruise(r)[0] - r.driver.output[0]  # (the stream's start is beyond the jerk limit)
    r.t += 40 * PERIOD_NS  # a 40 ms stall, the controller's trajectory runs on
    worst = 0.0
    for _ in range(600):
        r.cycle(command=cruise)
        worst = max(worst, abs(r.backend.p[0] - r.driver.output[0]))
    assert r.driver.modes.fault is FaultCode.NONE, r.driver.modes.fault_text
    assert worst < 0.02  # continued instead, the stream is 0.08 rad from the arm
    # it gains on the stream again: no further behind than before, plus the stall's 0.08 rad
    assert cruise(r)[0] - r.driver.output[0] < lag + 0.08
    assert r.driver.stall_resumes == 1


def test_braked_is_granted_once_nearly_stopped_and_brakes_the_rest(rig):
    """Stopped means under 0.01 rad/s (the JTC's stopped_velocity_tolerance), commanded and
    measured: a creeping arm is braked within the limits and the brakes go on; a moving one
    is refused with the reason."""
    r = rig()
    r.mode(RobotMode.TRAJECTORY)
    fast = lambda rig_: [h + 0.0005 * rig_.seq for h in home()]  # 0.5 rad/s
    r.cycle(800, command=fast)
    assert r.mode(RobotMode.BRAKED) == (False, "the robot must be stopped to leave TRAJECTORY")
    base = r.seq
    held = list(r.driver.output)
    creep = lambda rig_: [p + 0.000005 * (rig_.seq - base) for p in held]  # 5 mrad/s
    r.seq = base
    r.cycle(1500, command=creep)  # (the stream slows to the creep within its limits)
    assert not r.driver.limiter.at_rest
    assert r.mode(RobotMode.BRAKED) == (True, "")
    at = list(r.driver.output)
    r.cycle(200)
    assert r.driver.limiter.at_rest and r.backend.sent[-1][1]  # at rest, brakes on
    assert max(abs(a - b) for a, b in zip(r.driver.output, at)) < 1e-4


def test_estop_brakes_within_limits(rig):
    r = rig()
    r.mode(RobotMode.TRAJECTORY)
    r.cycle(600, command=lambda rig_: [h + 0.001 * rig_.seq for h in home()])
    assert r.mode(RobotMode.ESTOP) == (True, "")
    r.cycle(2000)
    assert r.driver.limiter.at_rest and r.backend.sent[-1][1]
    assert r.mode(RobotMode.BRAKED, reset=True)[0]


def finite_differences_within_limits(sent, dt=0.001, moving=False):
    """The sent stream's velocity, acceleration and jerk within the limits; from rest at
    its first row, or (``moving``) from the state its first three rows give."""
    rows = [p for p, _ in sent]
    for i, j in enumerate(JOINTS):
        p0 = rows[0][i]
        v0 = a0 = 0.0
        if moving:
            (p_, q_, p0) = rows[0][i], rows[1][i], rows[2][i]
            v0 = (p0 - q_) / dt
            a0 = (v0 - (q_ - p_) / dt) / dt
        for row in rows[3 if moving else 1:]:
            p = row[i]
            v = (p - p0) / dt
            a = (v - v0) / dt
            jerk = (a - a0) / dt
            assert j.min_position - 1e-12 <= p <= j.max_position + 1e-12
            assert abs(v) <= j.max_velocity * (1 + 1e-6)
            assert abs(a) <= j.max_acceleration * (1 + 1e-6) + 1e-6
            assert abs(jerk) <= j.max_jerk * (1 + 1e-6) + 1e-3
            p0, v0, a0 = p, v, a


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(stream=st.lists(st.lists(st.floats(-7, 7, allow_nan=False), min_size=6, max_size=6),
                       min_size=5, max_size=40),
       repeat=st.integers(1, 30), gap=st.integers(0, 120))
def test_hostile_command_streams_reach_the_backend_within_limits(rig, stream, repeat, gap):
    r = rig()
    r.mode(RobotMode.TRAJECTORY)
    start = len(r.backend.sent) - 1
    for cmd in stream:
        r.cycle(repeat, command=cmd)
        if gap:
            r.cycle(gap)  # silence: the watchdog steps in, then commands come back
    finite_differences_within_limits(r.backend.sent[start:])
    assert r.driver.limiter.counts["position_hard_clamp"] == 0


def test_simulated_servo_settles_on_a_jumped_command_without_a_limit_cycle():
    """A command that jumps (the stream restarting after a stall of the loop) is a large
    error for the simulated servo. A PD saturated at the acceleration limit overshot it into
    a limit cycle of about v^2/a (seen: +-0.65 rad on an FR3 joint, for ever, so a goal
    never succeeded). It must settle: bounded overshoot, then at rest on the command."""
    from plem_runtime.plan import JointPlan

    joint = JointPlan(name="j", type="revolute", min_position=-3.0, max_position=3.0,
                      max_velocity=2.62,
                      max_acceleration=5.24, max_jerk=52.4)
    arm = SimulatedArm([joint])
    arm.connect()
    t = 0.0
    arm.read_state(t)
    arm.write_command([0.0], hold=False)
    peak = 0.0
    for cycle in range(8000):  # 8 s of 1 kHz cycles
        t += 0.001
        state = arm.read_state(t)
        peak = max(peak, state.position[0])
        arm.write_command([0.3], hold=False)
    assert peak < 0.3 + 0.05, peak
    assert abs(state.position[0] - 0.3) < 1e-4 and abs(state.velocity[0]) < 1e-3, state


def test_a_fault_injected_during_a_held_read_is_in_the_next_one(monkeypatch):
    """A fault is injected from a Zenoh thread (sim/inject_fault), so at any point of a
    read: the held arm's next read has it. (The read cached the offsets again after its
    state was built from them: an encoder jump injected in between was never read, as the
    held arm read its cached state for ever.)"""
    import plem_runtime.rt.backends.sim as sim

    arm = SimulatedArm(JOINTS)
    arm.connect()
    arm.read_state(0.0)
    arm.p[3] += 1e-7  # (changed: the next held read is a whole one)
    add, fired = sim.add, []

    def injecting(a, b):  # as the read adds the offsets to the positions
        if not fired:
            fired.append(arm.inject("encoder_jump", 0, 0.3))  # "the other thread"
        return add(a, b)
    monkeypatch.setattr(sim, "add", injecting)
    arm.read_state(0.001)
    monkeypatch.setattr(sim, "add", add)
    assert fired
    for t in (0.002, 0.003):
        assert arm.read_state(t).position[0] == arm.p[0] + 0.3


def test_what_a_caller_does_to_a_held_read_stays_in_that_read():
    """The held arm reads its last state again while nothing changed, in new lists: a
    subclass's or a caller's change to one read (a NaN the test doubles put in) is not in
    the next (one shared state kept the driver in "communication lost", reading NaN)."""
    arm = SimulatedArm(JOINTS)
    arm.connect()
    first = arm.read_state(0.0)
    arm.read_state(0.001)
    held = arm.read_state(0.002)
    held.position[0], held.velocity[0], held.effort[0] = math.nan, 5.0, 5.0
    again = arm.read_state(0.003)
    assert again.position == first.position == arm.positions()
    assert again.velocity == again.effort == [0.0] * 6


def test_a_torn_command_read_holds_the_last_good_command(rig):
    """A failed seqlock read made the command "not fresh": step_stop() ran, braking and
    re-planning mid-trajectory although the last good command was valid. Only the watchdog
    may start a stop; a missed read holds the last good command."""
    r = rig()
    assert r.mode(RobotMode.TRAJECTORY) == (True, "")

    def ramp(rig_):
        out = list(home())
        out[0] = 0.0005 * rig_.seq  # 0.5 rad/s, well within the limits
        return out
    r.cycle(300, command=ramp)
    read = r.driver.segment.command.read
    fails = {"n": 0}

    def torn(out):  # every read fails for 5 cycles, as a writer caught mid-update would
        if fails["n"] < 5:
            fails["n"] += 1
            return False
        return read(out)
    r.driver.segment.command.read = torn
    stops = {"n": 0}
    step_stop = r.driver.limiter.step_stop

    def counting_stop():
        stops["n"] += 1
        return step_stop()
    r.driver.limiter.step_stop = counting_stop
    r.cycle(20, command=ramp)
    assert stops["n"] == 0, "a torn read started a stop"
    assert r.driver.missed_reads == 5 and not r.driver.watchdog_holding
    sent = [p[0] for p, _ in r.backend.sent[-25:]]
    steps = [b - a for a, b in zip(sent, sent[1:])]
    assert min(steps) > 0, steps  # it kept moving, no braking step


def test_a_requested_stop_brakes_to_rest_within_the_limits_before_the_brakes(rig):
    """SIGTERM mid-move engaged the brakes at once (a category-0 stop). A requested stop is
    a category-1 stop: the commanded stream decelerates within the acceleration and jerk
    limits to rest, and only then are the brakes put on."""
    r = rig()
    assert r.mode(RobotMode.TRAJECTORY) == (True, "")
    lim = JOINTS[0]
    v_cruise = 0.8 * lim.max_velocity

    def fast(rig_):
        out = list(home())
        t = rig_.seq / 1000
        ramp = v_cruise / lim.max_acceleration * 2
        out[0] = v_cruise * (t * t / (2 * ramp) if t < ramp else t - ramp / 2)
        return out
    r.cycle(1500, command=fast)
    assert abs(r.backend.v[0]) > 0.5 * v_cruise  # moving fast
    sent_before = len(r.backend.sent)
    bound = r.driver.stop_time_bound()
    cycles = 0
    while not r.driver.stop_cycle(r.t, r.t / 1e9):
        r.t += PERIOD_NS
        cycles += 1
        assert cycles * 1e-3 < bound, "no rest within the stop bound"
    stream = [p[0] for p, hold in r.backend.sent[sent_before - 3:]]
    assert not any(hold for _, hold in r.backend.sent[sent_before:])  # brakes still off
    dt = 1e-3
    v = [(b - a) / dt for a, b in zip(stream, stream[1:])]
    a = [(y - x) / dt for x, y in zip(v, v[1:])]
    j = [(y - x) / dt for x, y in zip(a, a[1:])]
    assert max(map(abs, a)) <= lim.max_acceleration * 1.01
    assert max(map(abs, j)) <= lim.max_jerk * 1.01
    assert abs(v[-1]) < 1e-6 and r.driver.limiter.at_rest


def test_a_mode_request_that_timed_out_never_applies_later(rig):
    """set_mode timed out after 2 s but stayed queued, and changed the mode later: a caller
    told "failed" would find the robot in TRAJECTORY."""
    r = rig()
    r.cycle(5)
    accepted, reason = r.driver.request_mode(RobotMode.TRAJECTORY, False, timeout=0.05)
    assert not accepted and "withdrawn" in reason
    r.cycle(50)  # the loop runs again: the withdrawn request is dropped
    assert r.driver.modes.mode is RobotMode.BRAKED
    assert r.mode(RobotMode.TRAJECTORY) == (True, "")  # a live request still works


# --- no mode entry moves the arm ----------------------------------------------------------
POSE = [0.4, -0.5, -1.1, 0.3, -1.2, 0.6]  # not the start pose, not zero
B, T, F, E = RobotMode.BRAKED, RobotMode.TRAJECTORY, RobotMode.FREEDRIVE, RobotMode.ESTOP
NAN_FAULT, COMM_FAULT = "nan", "comm"
CHAINS = {
    "B>T>B": [T, B],
    "B>F>B": [F, B],
    "B>T>F>T>B": [T, F, T, B],
    "B>F>T>F>B": [F, T, F, B],
    "B>E>reset": [E, (B, True)],
    "T>E>reset>T": [T, E, (B, True), T],
    "F>E>reset>F": [F, E, (B, True), F],
    "T>fault>reset>T>B": [T, NAN_FAULT, (B, True), T, B],
    "F>comm lost>reset>F": [F, COMM_FAULT, (B, True), F],
}


def arm(rig, kind):
    """A driver on a fresh arm (at the start pose), a restarted one (the arm elsewhere),
    or one whose arm a hand moved in FREEDRIVE (then BRAKED); returns it and where the arm
    is now."""
    if kind == "restarted":
        r = rig(restore=POSE)
    else:
        r = rig()
    r.cycle(20)
    if kind == "moved":
        assert r.mode(F)[0]
        r.hand = [0.0, 0.0003, 0.0, -0.0003, 0.0, 0.0]  # 0.3 rad/s on joints 1 and 3
        r.cycle(1000)
        r.hand = None
        r.cycle(200)
        assert r.mode(B)[0]
        r.cycle(200)
    return r, list(r.backend.p)


def assert_stayed(r, where, since=0):
    worst = max(abs(p - w) for row in r.path[since:] for p, w in zip(row, where))
    assert worst < 1e-3, f"the arm moved {worst:.4f} rad"
    for sent, hold in r.backend.sent[since:]:
        if not hold:
            assert max(abs(p - w) for p, w in zip(sent, where)) < 1e-3, (sent, where)


@pytest.mark.parametrize("chain", list(CHAINS))
@pytest.mark.parametrize("kind", ["fresh", "restarted", "moved"])
def test_no_mode_entry_moves_the_arm(rig, kind, chain):
    """A mode switch once drove joints 2 and 4 of a fresh arm from -1.57 rad to 0 in 1.5 s
    (set_mode FREEDRIVE from BRAKED): the limiter started at zero and was seeded from the
    measured state only on entering TRAJECTORY. Every entry, from every mode, on a fresh,
    restarted and moved arm: the arm stays within 1e-3 rad of where it was."""
    r, where = arm(rig, kind)
    since = len(r.path)
    sent_since = len(r.backend.sent)
    for step in CHAINS[chain]:
        if step == NAN_FAULT:
            r.cycle(1, command=[math.nan] * 6)
            assert r.driver.modes.mode is RobotMode.FAULT
        elif step == COMM_FAULT:
            r.backend.inject("communication_loss")
            r.cycle(5)
            assert r.driver.modes.fault is FaultCode.COMMUNICATION_LOSS
            r.backend.inject("clear")
        else:
            mode, reset = step if isinstance(step, tuple) else (step, False)
            assert r.mode(mode, reset) == (True, ""), (step, r.driver.modes.fault_text)
        r.cycle(400)
    assert r.driver.modes.fault is FaultCode.NONE or chain.endswith("reset"), \
        r.driver.modes.fault_text
    r.path, r.backend.sent = r.path[since:], r.backend.sent[sent_since:]
    assert_stayed(r, where)


def test_freedrive_follows_the_hand_and_never_pulls_back(rig):
    """In FREEDRIVE the arm is moved by hand: the command follows the measured arm, never a
    stale target, and where the hand lets go the arm stays."""
    r = rig(restore=POSE)
    r.cycle(20)
    assert r.mode(F)[0]
    r.hand = [0.0004, 0.0, 0.0, 0.0, 0.0, -0.0004]
    r.cycle(500)
    r.hand = None
    where = list(r.backend.p)
    assert abs(where[0] - POSE[0] - 0.2) < 0.01  # the hand moved it 0.2 rad
    r.path, r.backend.sent = [], []
    r.cycle(1000)
    assert_stayed(r, where)
    assert not r.backend.sent[-1][1]  # brakes off: still free to move by hand
    assert r.driver.modes.fault is FaultCode.NONE


def test_a_braked_joint_that_moves_is_a_following_error(rig):
    """The following-error check watches the output in every mode, not only in TRAJECTORY:
    a joint that slips while the brakes hold it (pushed slowly, no encoder jump) faults."""
    r = rig(following_error=0.05, following_error_ms=50)
    r.cycle(50)
    assert r.driver.modes.mode is B and r.backend.sent[-1][1]
    r.hand = [0.0, 0.0002, 0.0, 0.0, 0.0, 0.0]  # 0.2 rad/s past the brakes
    r.cycle(600)
    assert r.driver.modes.fault is FaultCode.FOLLOWING_ERROR, r.driver.modes.fault_text
    assert "joint1" in r.driver.modes.fault_text or JOINTS[1].name in r.driver.modes.fault_text


# --- no exception leaves the cycle -----------------------------------------------------------
def moving_fast(rig_):
    return [h + (0.001 * rig_.seq if i == 0 else 0.0) for i, h in enumerate(home())]


def test_an_exception_in_the_cycle_is_a_fault_then_a_category_1_stop(rig):
    """Any exception in a cycle is a FAULT with its reason, then a stop within the limits,
    then the brakes (it raised out of RtDriver.cycle, and the loop exited without braking)."""
    r = rig()
    r.mode(T)
    r.cycle(600, command=moving_fast)  # 1 rad/s on joint 0
    start = len(r.backend.sent) - 3
    trajectory = r.driver._trajectory
    r.driver._trajectory = lambda now: 1 / 0
    r.cycle(1, command=moving_fast)  # no exception here
    assert r.driver.modes.fault is FaultCode.INTERNAL_ERROR
    assert "ZeroDivisionError" in r.driver.modes.fault_text
    r.driver._trajectory = trajectory
    r.cycle(1500, command=moving_fast)
    holds = [hold for _, hold in r.backend.sent[start:]]
    assert holds[-1] and not any(holds[:5])  # braked first, brakes on at rest
    finite_differences_within_limits(r.backend.sent[start:], moving=True)


def test_when_braking_itself_raises_the_brakes_go_on(rig):
    r = rig()
    r.mode(T)
    r.cycle(300, command=moving_fast)
    r.driver._trajectory = lambda now: 1 / 0
    r.driver.limiter.step_stop = lambda: 1 / 0
    r.cycle(3, command=moving_fast)
    assert r.driver.modes.fault is FaultCode.INTERNAL_ERROR
    assert r.backend.sent[-1][1]  # the only stop left that does not need the failed code


def test_a_stop_cycle_that_raises_ends_the_stop(rig):
    r = rig()
    r.cycle(10)
    r.driver.limiter.step_stop = lambda: 1 / 0
    r.driver._read_backend = lambda now: 1 / 0
    assert r.driver.stop_cycle(r.t, r.t / 1e9) is True  # the caller puts the brakes on
    assert r.driver.modes.fault is FaultCode.INTERNAL_ERROR


def continuous_joints():
    import msgspec

    joints = list(JOINTS)
    joints[5] = msgspec.structs.replace(joints[5], type="continuous", min_position=None,
                                        max_position=None)
    return joints


@pytest.mark.parametrize("far", [1e7, 1e12, 1e300])
def test_a_far_target_for_a_continuous_joint_is_refused_not_a_crash(request, far):
    """ruckig 0.19.4 raises ValueError ("-101 is not a valid Result") for a trajectory
    longer than ~7600 s, and RuckigError for others: they raised out of the cycle."""
    name = robot_name(request)
    joints = continuous_joints()
    seg = Segment.create(name, 6, 1000.0)
    client = Segment.attach(name, 6)
    backend = Recording(joints)
    try:
        r = Rig.__new__(Rig)
        r.seg, r.client, r.backend = seg, client, backend
        r.driver = RtDriver(RtDriverConfig(), joints, seg, backend)
        r.t, r.seq, r.path, r.hand = 1_000_000_000, 0, [], None
        r.cycle(5)
        assert r.mode(T)[0]
        target = home()
        target[5] = far
        r.cycle(100, command=target)
        assert r.driver.modes.fault is FaultCode.INVALID_COMMAND, r.driver.modes.fault_text
        assert "at most 100 rad ahead" in r.driver.modes.fault_text
        assert r.driver.safety_counts()["unplannable_rejected"] == 1
        r.cycle(500, command=target)
        assert r.backend.sent[-1][1] and max(abs(p - h) for p, h in
                                             zip(r.backend.sent[-1][0], home())) < 1e-3
    finally:
        client.close()
        seg.close()


def test_a_stuck_command_lock_is_reported_as_what_it_is(rig):
    """The heartbeat beats, but every command read fails (the lock is odd: its writer died
    mid-write). The watchdog holds, and says why; a writer that attaches heals it."""
    r = rig(watchdog_ms=50)
    r.mode(T)
    r.cycle(300, command=moving_fast)
    words, i = r.client.words, r.client.command._seq
    words[i] = words[i] + 1  # a writer gone between its two stores
    r.cycle(100)  # heartbeat only: nothing can be read
    assert r.driver.watchdog_holding and r.driver.safety_counts()["command_lock_stuck"] == 1
    assert "sequence lock" in r.driver.watchdog_reason and "mid-write" in \
        r.driver.watchdog_reason
    held = list(r.driver.output)
    r.cycle(10, command=held)  # the restarted writer: its first write heals the lock
    assert not r.driver.watchdog_holding and r.driver.watchdog_reason == ""
    r2 = rig(watchdog_ms=50)  # a controller that simply stopped is told apart
    r2.mode(T)
    r2.cycle(100, command=home())
    r2.cycle(60, heartbeat=False)
    assert r2.driver.watchdog_holding and "no fresh command" in r2.driver.watchdog_reason


def test_a_command_left_in_the_block_is_stale_on_entering_trajectory(rig):
    """Found by the state machine (tests/rt_machine.py): a command written before TRAJECTORY
    was entered (by a controller before the driver restarted, or while BRAKED) was taken as
    fresh on entry, and the arm moved towards it until the watchdog (15 mrad). Only a
    command sent after the entry moves it."""
    r = rig()
    r.cycle(20)
    target = home()
    target[5] += 1.0
    r.cycle(30, command=target)  # BRAKED: not read, but left in the block
    where = list(r.backend.p)
    since = len(r.path)
    assert r.mode(T) == (True, "")
    r.cycle(300)  # the controller silent, heartbeat on
    r.path = r.path[since:]
    assert max(abs(p - w) for row in r.path for p, w in zip(row, where)) < 1e-3
    assert r.driver.watchdog_holding


# --- the hostile review of the fixes above (issue 27) -----------------------------------------
def with_backend(r, backend, **config):
    """The rig's driver, started anew over ``backend``."""
    r.backend = backend
    r.driver = RtDriver(RtDriverConfig(**config), JOINTS, r.seg, backend)
    return r


class Refusing(Recording):
    """A backend whose set_compliant fails (BackendError) while ``refuse`` is set."""

    def __init__(self, joints):
        super().__init__(joints)
        self.refuse = False
        self.calls: list[bool] = []

    def set_compliant(self, on):
        self.calls.append(on)
        if self.refuse:
            from plem_runtime.rt.backends import BackendError
            raise BackendError("the vendor's mode switch timed out")
        super().set_compliant(on)


def test_an_arm_not_confirmed_servoing_is_held_by_the_brakes(rig):
    """Leaving FREEDRIVE, the backend must confirm it servos again: until it does (the call
    failed), the arm may still be limp, so every cycle brakes it and asks again. Before,
    the failure was a communication loss and nothing was written: a limp arm, unbraked."""
    r = with_backend(rig(), Refusing(JOINTS))
    r.cycle(5)
    assert r.backend.calls[:1] == [False]  # a new driver asks first: it may be limp
    assert r.mode(F) == (True, "")
    r.cycle(20)
    assert r.backend.compliant and not r.backend.sent[-1][1]
    r.backend.refuse = True
    r.mode(B)
    n = len(r.backend.sent)
    r.cycle(50)
    assert r.driver.modes.fault is FaultCode.BACKEND_ERROR, r.driver.modes.fault_text
    assert "set_compliant(False)" in r.driver.modes.fault_text
    assert len(r.backend.sent) >= n + 50 and all(hold for _, hold in r.backend.sent[n:])
    asked = len(r.backend.calls)
    r.backend.refuse = False
    r.cycle(5)
    assert len(r.backend.calls) == asked + 1 and not r.backend.compliant  # asked until yes


def test_a_stream_whose_velocity_contradicts_its_positions_is_refused(rig):
    """Positions standing still with a velocity feedforward of 0.5 rad/s (a controller's
    last command re-sent with its feedforward): the limiter chased the velocity and the
    arm swung +-0.2 rad for ever; now an INVALID_COMMAND, and the arm stays."""
    from plem_runtime.rt.shm import IF_VELOCITY
    r = rig()
    r.cycle(5)
    assert r.mode(T)[0]
    where = list(r.backend.p)
    since = len(r.path)
    for _ in range(600):
        r.t += PERIOD_NS
        r.seq += 1
        r.client.command.write(r.t, r.seq, IF_POSITION | IF_VELOCITY, home(), [0.5] * 6,
                               [0.0] * 6, [0.0] * 6)
        r.client.beat_controller(r.t)
        r.driver.cycle(r.t, r.t / 1e9)
        r.path.append(list(r.backend.p))
    assert r.driver.modes.fault is FaultCode.INVALID_COMMAND, r.driver.modes.fault_text
    assert "velocities disagree with their positions" in r.driver.modes.fault_text
    moved = max(abs(p - w) for row in r.path[since:] for p, w in zip(row, where))
    assert moved < 0.05, moved


class Drifting(Recording):
    """An arm that creeps at 0.05 rad/s, whatever it is commanded (``noisy``: its velocity
    reading alternates +-0.05 rad/s, and it stands still)."""

    noisy = False

    def __init__(self, joints):
        super().__init__(joints)
        self.reads = 0

    def read_state(self, now):
        state = super().read_state(now)
        self.reads += 1
        if self.noisy:
            state.velocity[:] = [0.05 * (-1) ** self.reads] * len(state.velocity)
        else:
            state.position[:] = [p + 5e-5 * self.reads for p in state.position]
            state.velocity[:] = [0.05] * len(state.velocity)
        return state


def test_an_arm_that_never_settles_is_a_following_error_before_the_brakes(rig):
    """The brakes go on at rest; an arm (or encoder) still moving SETTLE_NS after its
    command came to rest got them silently at speed before; now a FOLLOWING_ERROR says
    why, and the brakes are the stop left."""
    r = with_backend(rig(), Drifting(JOINTS))
    r.cycle(150)
    assert not any(hold for _, hold in r.backend.sent)  # not at rest: no brakes yet
    r.cycle(200)  # (the stream brakes its seeded 0.05 rad/s first: ~70 ms)
    assert r.driver.modes.fault is FaultCode.FOLLOWING_ERROR, r.driver.modes.fault_text
    assert "still moves" in r.driver.modes.fault_text
    assert r.backend.sent[-1][1]


def test_a_noisy_velocity_reading_on_an_arm_at_rest_is_no_fault(rig):
    """A real arm's velocity reading may never get under 0.01 rad/s at rest (one encoder
    count a millisecond is 0.012 rad/s): after the settle time, an arm whose position stood
    still gets its brakes without a fault (the review: every stop would have faulted)."""
    backend = Drifting(JOINTS)
    backend.noisy = True
    r = with_backend(rig(), backend)
    r.cycle(400)
    assert r.driver.modes.fault is FaultCode.NONE, r.driver.modes.fault_text
    assert r.backend.sent[-1][1]


class Flaky(Recording):
    """A vendor's write_command that raises (not a BackendError) once, when ``defect``."""

    defect = False

    def write_command(self, position, hold):
        if self.defect:
            self.defect = False
            raise RuntimeError("a vendor defect")
        super().write_command(position, hold)


def test_a_write_that_raises_skips_no_step_of_the_stop(rig):
    """Found by the state machine: the cycle's write raised, and the stop's first step was
    computed on top of the undelivered command: the arm got two steps at once (3.15 rad/s
    on a 3.14 rad/s joint). The undelivered command is sent again, then the stop."""
    r = with_backend(rig(), Flaky(JOINTS))
    r.mode(T)
    r.cycle(600, command=moving_fast)
    start = len(r.backend.sent) - 3
    r.backend.defect = True
    r.cycle(1500, command=moving_fast)
    assert r.driver.modes.fault is FaultCode.INTERNAL_ERROR
    assert r.backend.sent[-1][1]
    finite_differences_within_limits(r.backend.sent[start:], moving=True)


def test_a_write_that_raises_during_a_requested_stop_does_not_end_it(rig):
    """In the requested stop, a write that raised (not a BackendError) ended the stop: the
    caller put the brakes on at speed. It is sent again, and the stop goes on."""
    r = with_backend(rig(), Flaky(JOINTS))
    r.mode(T)
    r.cycle(600, command=moving_fast)
    start = len(r.backend.sent) - 3
    r.backend.defect = True
    for _ in range(3000):
        r.t += PERIOD_NS
        if r.driver.stop_cycle(r.t, r.t / 1e9):
            break
    assert r.driver.limiter.at_rest and abs(r.backend.v[0]) < 0.01
    finite_differences_within_limits(r.backend.sent[start:], moving=True)


def test_freedrive_that_the_backend_refuses_never_releases_the_brakes(rig):
    """A failed set_compliant(True) fell through to FREEDRIVE's branch for that cycle: the
    brakes off with the arm's compliance unknown. The brakes hold it."""
    r = with_backend(rig(), Refusing(JOINTS))
    r.cycle(20)
    n = len(r.backend.sent)
    r.backend.refuse = True
    r.mode(F)
    r.cycle(20)
    assert r.driver.modes.fault is FaultCode.BACKEND_ERROR, r.driver.modes.fault_text
    assert all(hold for _, hold in r.backend.sent[n:])


def test_a_stream_that_stops_while_decelerating_never_brings_the_arm_back(rig):
    """A controller that stops sending mid-move (it let go of the arm, crashed, hangs) left
    its last command frozen, with its velocity and acceleration feedforward, followed for
    the watchdog's 50 ms: decelerating, the arm went past it and came back (37 mrad in the
    review's run). After a few of the stream's intervals without a new command, the stream
    brakes from where it is: the arm stops further on, never back."""
    from plem_runtime.rt.shm import IF_ACCELERATION, IF_VELOCITY
    r = rig()
    r.cycle(5)
    assert r.mode(T)[0]
    h = home()
    T_MOVE = 0.6

    def sample(k):  # a quintic rest-to-rest of 0.3 rad on joint0 in 0.6 s
        s = min(k * 0.001 / T_MOVE, 1.0)
        p = 0.3 * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
        v = 0.3 * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / T_MOVE
        a = 0.3 * (60 * s - 180 * s ** 2 + 120 * s ** 3) / T_MOVE ** 2
        return p, v, a
    for k in range(1, 511):  # stops at 0.51 s, decelerating (0.25 rad/s, -4.5 rad/s^2)
        r.t += PERIOD_NS
        p, v, a = sample(k)
        r.client.command.write(r.t, k, IF_POSITION | IF_VELOCITY | IF_ACCELERATION,
                               [h[0] + p] + h[1:], [v] + [0.0] * 5, [a] + [0.0] * 5,
                               [0.0] * 6)
        r.client.beat_controller(r.t)
        r.driver.cycle(r.t, r.t / 1e9)
        r.path.append(list(r.backend.p))
    since = len(r.backend.sent)
    r.cycle(1500)  # the controller silent, its heartbeat on
    sent = [p[0] for p, _ in r.backend.sent[since - 1:]]  # what the arm is commanded
    peak = max(sent)
    assert peak - sent[-1] < 1e-6, f"commanded back {peak - sent[-1]:.5f} rad"
    assert r.driver.safety_counts().get("stale_brakes") == 1


class Ringing(Recording):
    """An arm ringing at 5 Hz by 20 mrad about where it is commanded, whatever it is sent."""

    def read_state(self, now):
        state = super().read_state(now)
        w = 2 * math.pi * 5
        state.position[:] = [p + 0.02 * math.sin(w * now) for p in state.position]
        state.velocity[:] = [v + 0.02 * w * math.cos(w * now) for v in state.velocity]
        return state


def test_a_ringing_arm_is_no_settled_arm(rig):
    """The settle check compared the positions at the two ends of its window: an arm
    ringing at 5 Hz (one period in the 200 ms) read as settled, and the brakes came on at
    0.5 rad/s. The span over the window counts."""
    r = with_backend(rig(), Ringing(JOINTS))
    r.cycle(800)  # (the stream first brakes the ringing it was seeded with: ~230 ms)
    assert r.driver.modes.fault is FaultCode.FOLLOWING_ERROR, r.driver.modes.fault_text
    assert "still moves" in r.driver.modes.fault_text


def test_a_stream_at_a_fifth_of_its_stated_velocity_is_refused(rig):
    """Positions moving at 20 % of the velocity the commands state (a controller whose
    stream and feedforward disagree): the limiter chased the velocity and the arm swung;
    a stream under half (or over twice) its stated velocity is contradicted."""
    from plem_runtime.rt.shm import IF_VELOCITY
    r = rig()
    r.cycle(5)
    assert r.mode(T)[0]
    h = home()
    for k in range(1, 300):
        r.t += PERIOD_NS
        r.client.command.write(r.t, k, IF_POSITION | IF_VELOCITY,
                               [h[0] + 0.1e-3 * k] + h[1:], [0.5] + [0.0] * 5,
                               [0.0] * 6, [0.0] * 6)
        r.client.beat_controller(r.t)
        r.driver.cycle(r.t, r.t / 1e9)
    assert r.driver.modes.fault is FaultCode.INVALID_COMMAND, r.driver.modes.fault_text


@pytest.mark.parametrize("period_ms,watchdog_ms", [(12, 50), (20, 50), (40, 200)])
def test_a_slow_controllers_stream_is_followed_not_braked(rig, period_ms, watchdog_ms):
    """The stale-command brake learned a controller's interval on this loop's clock, and
    left out the interval that arrived after a brake had begun: a controller slower than
    about 90 Hz never had its interval learned, and its stream braked between every command
    (at 25 Hz the arm never moved). Its period comes from its stamps."""
    r = rig(watchdog_ms=watchdog_ms)
    r.cycle(5)
    assert r.mode(T)[0]
    h = home()
    k = 0
    for n in range(1, 1500):
        r.t += PERIOD_NS
        if n % period_ms == 0:  # a 0.3 rad/s ramp on joint0, one command per period
            k += 1
            r.client.command.write(r.t, k, IF_POSITION, [h[0] + 0.3e-3 * n] + h[1:],
                                   [0.0] * 6, [0.0] * 6, [0.0] * 6)
        r.client.beat_controller(r.t)
        r.driver.cycle(r.t, r.t / 1e9)
    assert r.driver.safety_counts()["stale_brakes"] <= 1  # (before its second command)
    assert abs(r.backend.p[0] - (h[0] + 0.3e-3 * 1500)) < 0.03, r.backend.p[0] - h[0]


def test_a_backend_reading_numpy_arrays_runs_as_one_reading_lists(rig):
    """Review of issue 31's idle cycle: the unchanged-reading shortcut compared the last
    reading (a list) with a backend's ndarray, which raised every cycle: FAULT from the
    second cycle, and the state block frozen at the first, BRAKED without a fault."""
    import numpy as np

    r = rig()
    read = r.backend.read_state

    def as_arrays(now):
        s = read(now)
        return BackendState(np.array(s.position), np.array(s.velocity), np.array(s.effort))
    r.backend.read_state = as_arrays
    r.cycle(200)
    assert r.driver.modes.mode is RobotMode.BRAKED, r.driver.modes.fault_text
    state = StateSample(6)
    assert r.client.state.read(state) and state.cycle == r.driver.cycle_count
    r.backend.offset[2] += 0.5  # an encoder jump is still seen through arrays
    r.cycle(2)
    assert r.driver.modes.fault is FaultCode.ENCODER_JUMP


def ramp_on_joint0(rig_):
    out = list(home())
    out[0] += min(0.6, 0.0003 * rig_.seq)  # 0.3 rad/s
    return out


@pytest.mark.parametrize("how", ["frozen encoder", "every joint stuck"])
def test_a_reading_that_stops_while_the_command_moves_is_a_following_error(rig, how):
    """The idle cycle takes the last check's result for a reading equal to the last one, but
    only against the command that check found within: an encoder that freezes (the same
    reading every cycle) or an arm whose joints all stick, while TRAJECTORY moves the
    command on, is a following error. (Keyed on the reading alone, it never faulted.)"""
    r = rig(following_error=0.05, following_error_ms=30)
    assert r.mode(T) == (True, "")
    r.cycle(300, command=ramp_on_joint0)
    assert r.driver.modes.fault is FaultCode.NONE
    if how == "frozen encoder":
        last = r.backend.read_state(r.t / 1e9)
        r.backend.read_state = lambda now: BackendState(
            list(last.position), list(last.velocity), list(last.effort))
    else:
        for i in range(6):
            r.backend.inject("stuck_joint", i)
    r.cycle(400, command=ramp_on_joint0)  # 0.05 rad at 0.3 rad/s is 167 ms, then 30 ms
    assert r.driver.modes.fault is FaultCode.FOLLOWING_ERROR, r.driver.modes.fault_text


def test_a_backend_that_changes_the_command_it_holds_is_checked_against_it(rig):
    """A backend that keeps the command list it was sent and changes it in place (a
    vendor's wrapper applying a calibration to the target it holds): the idle cycle sees a
    new command, not the one its last check found within, and faults on the 0.2 rad."""
    kept = {}
    r = rig(following_error=0.05, following_error_ms=30)
    write = r.backend.write_command

    def keeping(position, hold):
        kept["position"] = position  # kept, not copied
        write(position, hold)
    r.backend.write_command = keeping
    r.cycle(300)
    assert r.driver.modes.mode is B and r.driver.modes.fault is FaultCode.NONE
    kept["position"][0] += 0.2
    r.cycle(300)
    assert r.driver.modes.fault is FaultCode.FOLLOWING_ERROR, r.driver.modes.fault_text


def test_a_cycle_that_raises_before_the_state_is_written_still_says_fault(rig):
    """The state block said BRAKED without a fault, frozen at the last good cycle, while the
    driver was in FAULT: a read that raises something other than a BackendError."""
    r = rig()
    r.cycle(5)

    def broken(now):
        raise RuntimeError("a vendor's defect")
    r.backend.read_state = broken
    r.cycle(3)
    state = StateSample(6)
    assert r.client.state.read(state)
    assert state.cycle == r.driver.cycle_count
    assert (MODE_CODES[state.mode], state.fault) == ("FAULT", int(FaultCode.INTERNAL_ERROR))


def test_a_mode_change_is_answered_once_the_state_block_says_so(rig):
    """The loop granted a mode after writing that cycle's state block, and answered at once:
    a controller manager that read the block right after the reply still saw BRAKED, and a
    goal sent the moment TRAJECTORY was granted was refused (about 1 in 15 on a busy
    machine). The cycle now writes the block again after a change, and only then answers,
    in the same cycle; a later request of the same batch (another client's TRAJECTORY,
    which changes nothing) is answered after it, not before."""
    import threading

    from plem_runtime.rt.driver import ModeRequest

    r = rig()
    r.cycle(3)
    sample = StateSample(6)

    def block():
        assert r.client.state.read(sample)
        return MODE_CODES[sample.mode], sample.flags & 1

    class Seen(threading.Event):  # what the block said when the reply was first given
        def set(self):
            if not self.is_set():
                self.block = block()
            super().set()

    def request(mode):
        req = ModeRequest(mode, False)
        req.done = Seen()
        r.driver.requests.put(req)
        return req

    for modes in ([RobotMode.TRAJECTORY, RobotMode.TRAJECTORY], [RobotMode.BRAKED],
                  [RobotMode.ESTOP]):
        reqs = [request(mode) for mode in modes]  # one batch
        r.cycle()
        for req in reqs:
            assert req.done.is_set() and req.accepted, req.reason
            assert req.done.block == (modes[0].value, modes[0] is RobotMode.TRAJECTORY)
    refused = request(RobotMode.TRAJECTORY)  # ESTOP: a reset is needed first
    r.cycle()
    assert refused.done.is_set() and not refused.accepted
