"""The RT driver as a hypothesis state machine: random sequences of mode requests, command
streams (feasible, NaN, huge, jumps, stale, torn), backend errors, stalls, driver restarts
that reattach to the segment, and requested stops. What must hold at every step:

- the stream sent to the arm, while the brakes are off and the driver drives it, stays
  within the position, velocity, acceleration and jerk limits;
- no mode entry moves an arm at rest: without commands, it stays within 1e-3 rad;
- the brakes go on only at rest: the command at rest, and the arm under the stopped
  velocity (or the command resting for the settle time);
- a requested stop ends at rest within stop_time_bound.

Shared by the test (tests/test_rt_stateful.py: a bounded example count, in the default test
command) and the longer seeded run (tests/benchmarks/bench_rt_stateful.py).
"""

from __future__ import annotations

import math
import os

from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from plem_runtime.bus.messages import FaultCode, RobotMode
from plem_runtime.description.loader import load
from plem_runtime.launch.description_to_plan import joints_from
from plem_runtime.rt.backends import BackendError
from plem_runtime.rt.backends.sim import SimulatedArm
from plem_runtime.rt.driver import ModeRequest, RtDriver
from plem_runtime.rt.driver_config import RtDriverConfig
from plem_runtime.rt.modes import STOPPED_VELOCITY
from plem_runtime.rt.shm import IF_POSITION, Segment

JOINTS = joints_from(load("indy7_v2_description")[0])
N = len(JOINTS)
DT = 0.001
PERIOD_NS = 1_000_000
#: rad: the most a hand moves a joint in one cycle (0.5 rad/s)
HAND_STEP = 5e-4
#: tolerances of the finite-difference checks (rounding of positions near 3 rad)
TOL_V, TOL_A, TOL_J = 1e-6, 1e-6, 1e-3


class Sent:
    """One command the arm received, and the arm's state when it did."""

    __slots__ = ("t", "p", "hold", "driver", "compliant", "arm_p", "arm_v", "fault")

    def __init__(self, t, p, hold, driver, compliant, arm_p, arm_v, fault):
        self.t, self.p, self.hold, self.driver = t, p, hold, driver
        self.compliant, self.arm_p, self.arm_v, self.fault = compliant, arm_p, arm_v, fault


class Arm(SimulatedArm):
    """The simulated arm, recording each command it received, with the cycle's time."""

    def __init__(self, joints):
        super().__init__(joints)
        self.sent: list[Sent] = []
        self.driver_id = 0
        self.now_ns = 0

        self.defect: str | None = None  # the next call of this name raises RuntimeError
        self.fault_text = lambda: ""  # the driver's, when a command is written

    def _maybe_raise(self, call: str) -> None:
        if self.defect == call:
            self.defect = None
            raise RuntimeError(f"a vendor defect in {call}")

    def read_state(self, now):
        self._maybe_raise("read_state")
        return super().read_state(now)

    def set_compliant(self, on):
        self._maybe_raise("set_compliant")
        super().set_compliant(on)

    def write_command(self, position, hold):
        self._maybe_raise("write_command")
        compliant = self.compliant
        super().write_command(position, hold)  # raises while communication is lost
        self.sent.append(Sent(self.now_ns, list(position), hold, self.driver_id, compliant,
                              list(self.p), max(map(abs, self.v)), self.fault_text()))


MODES = st.sampled_from(list(RobotMode))

#: What the runs exercised, over every example (the long seeded run prints it): a property
#: checked zero times proves nothing.
SEEN: dict[str, int] = {}


def seen(what: str) -> None:
    SEEN[what] = SEEN.get(what, 0) + 1


class RtDriverMachine(RuleBasedStateMachine):
    def __init__(self) -> None:
        super().__init__()
        self.name = f"tsm{os.getpid()}"
        self.arm = Arm(JOINTS)
        self.arm.connect()
        self.t = 1_000_000_000
        self.seq = 0
        self.target = [j.initial for j in JOINTS]
        self.stream = "silent"  # what the controller sends each cycle
        self.torn = 0  # cycles left with the command lock held odd
        self.comm_lost = 0  # cycles left without communication
        self.hand: list[float] | None = None  # rad per cycle a hand moves a compliant arm
        self.checked = 0  # index into arm.sent up to which the stream was checked
        self.prev: Sent | None = None  # the last command checked
        self.driving: list[list[float]] = []  # the positions of the current driving run
        self.run_after_gap = False  # it began after cycles that did not run (a stall)
        self.run_last_resort = False  # the limiter's last resort acted in it
        self.last_resort: set[int] = set()  # cycles (t) in which it did
        self.seg = None
        self._start_driver()

    # the parts --------------------------------------------------------------------------
    def _start_driver(self, hardware_stops: bool = True) -> None:
        """A new driver process: its segment (the old one's removed first, as a restarted
        driver reclaims a stale one), over the same arm: held by the hardware meanwhile,
        or (a driver killed mid-move, ``hardware_stops`` False) still servoing towards the
        last command it got, and moving when the new driver first reads it."""
        if self.seg is not None:
            self.client.close()
            self.seg.close()
        if hardware_stops:
            self.arm.hold = True
        seen("driver start" if hardware_stops else "driver start on a moving arm")
        self.arm.driver_id += 1
        self.seg = Segment.create(self.name, N, 1000.0)
        self.client = Segment.attach(self.name, N)
        self.driver = RtDriver(RtDriverConfig(), JOINTS, self.seg, self.arm)
        self.arm.fault_text = lambda: self.driver.modes.fault_text
        self.stopped = False

    def teardown(self) -> None:
        self.client.close()
        self.seg.close()

    def _command(self) -> list[float] | None:
        m = self.measured()
        if self.stream == "silent":
            return None
        if self.stream == "hold":
            return list(self.target)
        if self.stream == "nan":
            return [math.nan] * N
        if self.stream == "huge":
            return [1e6] * N
        if self.stream == "creep":  # a feasible stream: 0.2 rad/s towards the target
            return [p + max(-2e-4, min(2e-4, t - p)) for p, t in zip(m, self.target)]
        return list(self.target)  # "jump": the target at once

    def measured(self) -> list[float]:
        return list(self.arm.p)

    def cycles(self, n: int, heartbeat: bool = True) -> None:
        for _ in range(n):
            self.t += PERIOD_NS
            cmd = self._command()
            if cmd is not None:
                self.seq += 1
                self.client.command.write(self.t, self.seq, IF_POSITION, cmd, [0.0] * N,
                                          [0.0] * N, [0.0] * N)
            if self.torn:
                i = self.client.command._seq
                if not self.client.words[i] & 1:
                    self.client.words[i] += 1  # a writer stuck between its two stores
                self.torn -= 1
            if heartbeat:
                self.client.beat_controller(self.t)
            if self.hand is not None and self.arm.compliant:
                for i, step in enumerate(self.hand):  # a hand guides the compliant arm
                    j = JOINTS[i]
                    self.arm.p[i] = max(j.min_position, min(j.max_position,
                                                            self.arm.p[i] + step))
            if self.comm_lost:
                self.comm_lost -= 1
                if not self.comm_lost:
                    self.arm.inject("clear")
            self.arm.now_ns = self.t
            counts = self.driver.limiter.counts
            before = counts["position_hard_clamp"]
            self.driver.cycle(self.t, self.t / 1e9)
            if counts["position_hard_clamp"] > before:  # (braking as hard as the jerk
                self.last_resort.add(self.t)  # allows, brake_infeasible, keeps the limits)
        self.check_stream()

    # rules ------------------------------------------------------------------------------
    @rule(mode=MODES, reset=st.booleans())
    def request_mode(self, mode, reset):
        at_rest = self.driver.limiter.at_rest and \
            all(abs(v) < STOPPED_VELOCITY for v in self.arm.v) and \
            self.arm.sent and self.arm.sent[-1].hold
        where = self.measured()
        req = ModeRequest(mode, reset)
        self.driver.requests.put(req)
        stream, self.stream = self.stream, "silent"
        self.cycles(1)
        assert req.done.is_set()
        seen(f"mode {mode.value} " + ("accepted" if req.accepted else "refused"))
        if req.accepted and at_rest and not self.arm.comm_lost and not self.torn:
            # no mode entry moves an arm at rest (the controller silent meanwhile)
            seen("mode entry at rest checked")
            self.cycles(300)
            moved = max(abs(a - b) for a, b in zip(self.measured(), where))
            assert moved < 1e-3, f"{mode.value} moved the arm {moved:.4f} rad"
        self.stream = stream

    @rule(kind=st.sampled_from(["silent", "hold", "creep", "jump", "nan", "huge"]),
          offset=st.lists(st.floats(-1.0, 1.0), min_size=N, max_size=N))
    def controller_sends(self, kind, offset):
        self.stream = kind
        self.target = [max(j.min_position, min(j.max_position, p + o))
                       for j, p, o in zip(JOINTS, self.measured(), offset)]

    @rule(kind=st.sampled_from(["creep", "jump"]),
          offset=st.lists(st.floats(-2.0, 2.0), min_size=N, max_size=N),
          n=st.integers(50, 800))
    def drive(self, kind, offset, n):
        """The common case, made likely: TRAJECTORY (after a reset if need be), a target,
        and cycles while the arm moves towards it."""
        for mode, reset in ((RobotMode.BRAKED, True), (RobotMode.TRAJECTORY, False)):
            if self.driver.modes.mode is not RobotMode.TRAJECTORY:
                self.driver.requests.put(ModeRequest(mode, reset))
                self.cycles(1)
        self.controller_sends(kind, offset)
        self.cycles(n)

    @rule(n=st.integers(1, 400), heartbeat=st.booleans())
    def run(self, n, heartbeat):
        self.cycles(n, heartbeat)

    @rule(n=st.integers(1, 120))
    def torn_command_lock(self, n):
        """A writer stuck mid-write for n cycles; then commands again: they are followed."""
        self.torn = n
        self.cycles(n)
        if self.driver.modes.mode is RobotMode.TRAJECTORY and not self.comm_lost:
            stream, self.stream = self.stream, "hold"
            self.target = list(self.driver.output)
            self.cycles(60)
            assert not self.driver.watchdog_holding, self.driver.watchdog_reason
            seen("torn lock recovered")
            self.stream = stream

    @rule(steps=st.lists(st.floats(-HAND_STEP, HAND_STEP), min_size=N, max_size=N),
          n=st.integers(10, 500))
    def hand_guides(self, steps, n):
        """FREEDRIVE (after a reset if need be), and a hand moving the arm."""
        for mode, reset in ((RobotMode.BRAKED, True), (RobotMode.FREEDRIVE, False)):
            if self.driver.modes.mode is not RobotMode.FREEDRIVE:
                self.driver.requests.put(ModeRequest(mode, reset))
                self.cycles(1)
        self.hand = steps
        self.cycles(n)
        self.hand = None
        if self.driver.modes.mode is RobotMode.FREEDRIVE:
            seen("hand guided")

    @rule(call=st.sampled_from(["read_state", "write_command", "set_compliant"]))
    def vendor_defect(self, call):
        """The backend raises something that is not a BackendError, once."""
        self.arm.defect = call
        self.cycles(3)
        self.arm.defect = None

    @rule(n=st.integers(1, 50))
    def backend_error(self, n):
        self.arm.inject("communication_loss")
        self.comm_lost = n

    @rule(ms=st.integers(6, 150))
    def stall(self, ms):
        self.t += ms * 1_000_000  # the loop did not run; the arm did
        self.cycles(1)

    @rule(hardware_stops=st.booleans())
    def driver_restarts(self, hardware_stops):
        self._start_driver(hardware_stops)
        self.cycles(5)

    @rule()
    def requested_stop(self):
        """SIGINT: a category-1 stop, at rest within stop_time_bound, and only then the
        brakes (the caller's write); the driver is then gone, and a new one starts."""
        bound = self.driver.stop_time_bound()
        for k in range(int(bound / DT) + 1):
            self.t += PERIOD_NS
            self.arm.now_ns = self.t
            if self.comm_lost:
                self.comm_lost -= 1
                if not self.comm_lost:
                    self.arm.inject("clear")
            if self.driver.stop_cycle(self.t, self.t / 1e9):
                break
        else:
            raise AssertionError(f"no rest within stop_time_bound {bound:.2f} s")
        seen("requested stop")
        self.check_stream()
        if self.driver._comm_ok:  # with the backend lost, the hardware's own stop acts
            assert self.driver.limiter.at_rest
            try:
                self.arm.write_command(self.driver.output, True)
            except BackendError:
                pass
        self.check_stream()
        self._start_driver()
        self.cycles(5)

    # what holds at every step -------------------------------------------------------------
    def check_stream(self) -> None:
        """Every command sent since the last check, once: within the position range; within
        the velocity, acceleration and jerk limits while one driver drives the arm (brakes
        off, not compliant, one cycle apart: a run); starting from where the arm is when
        the brakes come off or FREEDRIVE ends; the brakes on only at rest."""
        sent = self.arm.sent
        for r in sent[self.checked:]:
            for x, j in zip(r.p, JOINTS):
                assert j.min_position - 1e-12 <= x <= j.max_position + 1e-12, (x, j.name)
            prev = self.prev
            self.prev = r
            adjacent = prev is not None and prev.driver == r.driver and \
                r.t - prev.t == PERIOD_NS
            if not adjacent or r.hold or r.compliant:
                self.driving = []
                # after a gap: the loop stalled, or another driver took over (a restart: the
                # arm moved meanwhile as its hardware let it, as in a stall)
                self.run_after_gap = prev is not None and (
                    prev.driver != r.driver or r.t - prev.t > PERIOD_NS)
                self.run_last_resort = False
            if adjacent and (prev.hold or prev.compliant) and not (r.hold or r.compliant):
                # released (brakes off, or FREEDRIVE over): from where the arm is
                jump = max(abs(a - b) for a, b in zip(r.p, r.arm_p))
                # a read that raised in the cycle of the release leaves the driver the last
                # read: the stop starts along its motion, up to one hand step (HAND_STEP) off
                # an arm the hand let go of that cycle (the residual risk in docs/safety.md)
                stale = HAND_STEP if "raised" in r.fault and "read_state" in r.fault else 0.0
                assert jump < 1e-4 + stale, f"released {jump:.5f} rad away from the arm"
                seen("release checked")
            if adjacent and r.hold and not prev.hold and not prev.compliant:
                # the brakes come on: the command at rest, and the arm settled (or the
                # command resting for the settle time)
                assert max(abs(a - b) for a, b in zip(prev.p, r.p)) < 1e-9, "braked moving"
                self.assert_settled(r)
                seen("brakes on checked")
            if r.t in self.last_resort:
                # braking as hard as the limits allow, and clamping at the bound: only ever
                # after a stall of the loop, which left the arm (moving fast near a bound)
                # where no stop within the jerk limit ends inside the range
                assert self.run_after_gap, "the limiter's last resort, without a stall"
                self.run_last_resort = True
                seen("last resort after a stall")
            if not (r.hold or r.compliant):
                self.driving.append(r.p)
                _within_limits(self.driving, velocity_only=self.run_last_resort)
                if len(self.driving) >= 4 and max(map(abs, (a - b for a, b in zip(
                        self.driving[-1], self.driving[-2])))) > 1e-4:  # over 0.1 rad/s
                    seen("moving cycle checked")
        self.checked = len(sent)

    def assert_settled(self, r: Sent) -> None:
        """The arm under the stopped velocity when the brakes come on; or the driver has
        said why not (it did not settle onto its command: a FOLLOWING_ERROR)."""
        assert r.arm_v < STOPPED_VELOCITY or "still moves" in r.fault, \
            f"brakes on at {r.arm_v:.4f} rad/s ({r.fault or 'no fault'})"


def _within_limits(run: list[list[float]], velocity_only: bool = False) -> None:
    """The last sample of ``run`` (consecutive cycles of one driving stream) keeps the
    velocity, acceleration and jerk its last samples give within the limits (the velocity
    only, once the limiter's last resort acted)."""
    n = len(run)
    for i, j in enumerate(JOINTS):
        d = [(run[k][i] - run[k - 1][i]) / DT for k in range(max(1, n - 3), n)]  # velocities
        if d:
            assert abs(d[-1]) <= j.max_velocity * (1 + 1e-6) + TOL_V, ("velocity", j.name, d)
        if velocity_only:
            continue
        acc = [(b - a) / DT for a, b in zip(d, d[1:])]
        if acc:
            assert abs(acc[-1]) <= j.max_acceleration * (1 + 1e-6) + TOL_A, \
                ("acceleration", j.name, acc)
        if len(acc) == 2:
            jerk = (acc[1] - acc[0]) / DT
            assert abs(jerk) <= j.max_jerk * (1 + 1e-6) + TOL_J, ("jerk", j.name, jerk)
