"""The RT driver's cycle: backend -> state block -> command block -> safety -> backend.

:class:`RtDriver` holds no threads and does no waiting; the node (``nodes/rt_driver``) calls
:meth:`RtDriver.cycle` at the loop rate and runs the Zenoh side elsewhere. Each cycle:

1. read the backend (a BackendError is a COMMUNICATION_LOSS fault);
2. detect faults: an encoder jump (further than the joint can move in the time since the
   last read), a joint that does not follow; after a stall of the loop (over 5 ms) while
   moving, the safety filter's stream restarts from the measured state: the servo held the
   last command meanwhile; when the arm is over 0.02 rad from it, the old stream would chase
   it into a following error;
3. write the state block (and the driver's heartbeat);
4. apply mode requests queued by other threads (they wait for the reply);
5. read the command block, and decide what to send:

   - TRAJECTORY with fresh commands (sent after TRAJECTORY was entered): the command's
     position (or velocity, integrated) through the safety
     :class:`~plem_runtime.rt.safety.Limiter`;
   - TRAJECTORY with stale commands (no controller heartbeat or no new command for
     ``watchdog_ms``): the watchdog brakes to rest within the limits and holds;
   - a NaN or inf in a command, or one the limiter cannot plan towards: never sent; FAULT,
     then brake and hold;
   - FREEDRIVE: the measured arm, with the backend compliant (moved by hand);
   - any other mode: brake to rest and hold (brakes on once the arm is at rest too);

6. write the backend.

No mode entry moves the arm: whenever the stream did not drive the arm (brakes on, FREEDRIVE,
the start, a communication loss) the next one that does starts at rest where the arm is.
Nothing raises out of :meth:`RtDriver.cycle`: an exception is a FAULT and a category-1 stop
(docs/safety.md, the hazard log, has each hazard and its test).
"""

from __future__ import annotations

import logging
import math
import queue
from itertools import repeat
from operator import gt, sub
import threading
import time
from dataclasses import dataclass, field

from plem_runtime.rt.backends import BackendError, simulated
from plem_runtime.bus.messages import FaultCode, RobotMode
from plem_runtime.plan import JointPlan
from plem_runtime.rt.driver_config import RtDriverConfig
from plem_runtime.rt.modes import STOPPED_VELOCITY, ModeMachine
from plem_runtime.rt.loop_timer import STALL_NS  # a gap between two cycles longer than this is a stall
from plem_runtime.rt.safety import AxisLimits, Limiter, stop_time_bound
from plem_runtime.rt.shm import (
    FLAG_ACCEPTING,
    FLAG_WATCHDOG,
    IF_ACCELERATION,
    IF_POSITION,
    IF_VELOCITY,
    MODE_CODES,
    CommandSample,
    Segment,
)

log = logging.getLogger("plem.rt_driver")

#: The furthest a command is brought forward to the cycle's time (s).
MAX_LEAD = 0.003
#: ns without a new command after which the stream brakes (at least; STALE_INTERVALS of the
#: stream's own mean interval for a slower controller; at most half the watchdog's), long
#: before the watchdog's fault. Until then the last command is carried on along its own
#: motion (it was held frozen: decelerating, the arm went past it and back, 29-37 mrad at
#: 50 ms, 0.65 mrad at 10 ms); a controller that overran 5-10 ms was braked at 4 ms, and its
#: goals aborted on their path tolerance
STALE_NS = 10_000_000
STALE_INTERVALS = 3
#: After a stall, a joint this far from the last command sent restarts the stream (rad).
RESUME_GAP = 0.02
#: The longest the brakes wait, once the command is at rest, for the arm to settle (ns).
SETTLE_NS = 200_000_000
#: reads on end under the stopped velocity that make an arm at rest
STILL_READS = 20
#: The furthest (rad) a continuous joint's command may lie ahead of the stream: 16 turns.
MAX_AHEAD = 100.0
#: rad/s: a command stating less is never contradicted (FF_SHARE, FF_COMMANDS)
FF_TOLERANCE = 0.2
#: the share of its stated velocity a command's positions must move at, at least (and its
#: inverse at most)
FF_SHARE = 0.5
FF_COMMANDS = 20
#: a mode's code in the state block
_MODE_INDEX = {RobotMode(v): i for i, v in enumerate(MODE_CODES)}


def _carry_on(position, velocity, acceleration, t: float):
    """A command's state carried on ``t`` s along its own velocity and acceleration (second
    order), never past the instant its velocity reaches zero: a decelerating command stops
    there, it never turns back. Returns (position, velocity, acceleration)."""
    acceleration = acceleration or [0.0] * len(position)
    p_out, v_out, a_out = [], [], []
    for p, v, a in zip(position, velocity, acceleration):
        s = t
        if a and v and (v > 0) != (a > 0):
            s = min(t, -v / a)  # the zero crossing of a decelerating joint
        if s < t:
            p_out.append(p + v * s + a * s * s / 2)
            v_out.append(0.0)
            a_out.append(0.0)
        else:
            p_out.append(p + v * t + a * t * t / 2)
            v_out.append(v + a * t)
            a_out.append(a)
    return p_out, v_out, a_out


def describe(exc: BaseException) -> str:
    """``Type: text`` of an exception, even one whose text itself raises."""
    try:
        text = str(exc)
    except Exception:
        text = "(its text could not be formatted)"
    return f"{type(exc).__name__}: {text}"


@dataclass
class ModeRequest:
    mode: RobotMode
    reset: bool
    done: threading.Event = field(default_factory=threading.Event)
    accepted: bool = False
    reason: str = ""
    #: queued -> claimed (the loop applies it) or withdrawn (its caller gave up first): a
    #: request whose failure was reported never applies later
    state: str = "queued"
    lock: threading.Lock = field(default_factory=threading.Lock)
    #: Not a mode: put a simulated arm and its scene back at the start (``plem eval``).
    simulator_reset: bool = False


class RtDriver:
    def __init__(self, config: RtDriverConfig, joints: list[JointPlan], segment: Segment,
                 backend) -> None:
        self.config = config
        self.joints = joints
        self.segment = segment
        self.backend = backend
        self.dt = 1.0 / config.rate
        self.limiter = Limiter([AxisLimits(
            lo=j.min_position if j.min_position is not None else -math.inf,
            hi=j.max_position if j.max_position is not None else math.inf,
            v=j.max_velocity, a=j.max_acceleration, j=j.max_jerk) for j in joints], self.dt)
        self.modes = ModeMachine()
        self.requests: queue.SimpleQueue[ModeRequest] = queue.SimpleQueue()
        #: the replies of mode changes (and of the requests after one in its batch), given
        #: once the state block says the new mode: the cycle writes it again at once
        self._answers: list[threading.Event] = []
        n = len(joints)
        self.cmd = CommandSample(n)
        self.measured = [j.initial for j in joints]
        self.velocity = [0.0] * n
        self.effort = [0.0] * n
        self.output = list(self.measured)
        #: the stream sent last did not drive the arm (brakes on, FREEDRIVE, the start, a
        #: communication loss): the next one that does starts from the measured state
        self._from_arm = True
        self._seeded = False  # the limiter and output have met the measured state once
        self._rest_since = 0  # when the command came to rest (ns), 0: it moves
        self._rest_lo: list[float] = []  # the lowest and highest positions since then
        self._still = 0  # reads on end under the stopped velocity since then
        self._rest_hi: list[float] = []
        self._held = False  # the last command written had the brakes on
        self._reseed = False  # a simulator reset: start again from the next read
        self.cycle_count = 0
        self.watchdog_holding = False
        self.watchdog_trips = 0
        self.watchdog_reason = ""  # why the watchdog holds, for robot_state
        self.lock_stuck = 0  # watchdog trips with the command lock stuck odd
        self._torn_since = 0  # since when every command read has failed (ns), 0: none
        self.rejected_nonfinite = 0
        self.rejected_unplannable = 0  # commands the limiter could not plan towards
        self._plan_failing_since = 0  # since when ruckig has failed every step (ns)
        self._ff_mismatch = 0  # commands on end whose velocity disagrees with their positions
        self._unbounded = [i for i, j in enumerate(joints)
                           if j.min_position is None or j.max_position is None]
        self.stall_resumes = 0  # stalls after which the stream restarted from the arm
        self.missed_reads = 0  # torn command reads, bridged by the last good command
        self._last_seq: int | None = 0
        self._cmd_interval_ns = 0  # between the last two new commands (this loop's clock)
        self._stale_since = 0  # since when the last command is stale (ns), 0: it is not
        self.stale_brakes = 0  # times the stream braked on a stale command
        self._last_seq_ns = 0
        self._cmd_last: tuple[int, tuple] | None = None
        self._now_ns = 0
        self._awaiting_first = True
        self._cmd_rate = [0.0] * n
        self._cmd_jerk = [0.0] * n
        self._follow_since = [0] * n
        self._prev_measured: list[float] | None = None
        #: the command that every joint was last found within its following error of (a
        #: copy; None: not every joint, or the arm has moved since)
        self._within: list[float] | None = None
        self._comm_ok = True
        self._vmax = [j.max_velocity for j in joints]
        self._jump_margin = config.encoder_jump
        self._prev_read_ns = 0
        self._watchdog_ns = int(config.watchdog_ms * 1e6)
        self._follow_ns = int(config.following_error_ms * 1e6)
        self.changed = threading.Event()  # set when mode/fault/acceptance changes
        self._set_compliant = getattr(backend, "set_compliant", None)
        #: what the backend confirmed last: True (compliant), False (servoing), None (not
        #: known: at the start, after a failed call or a communication loss). Until it
        #: confirms False outside FREEDRIVE the arm may be limp: the brakes hold it.
        self._compliant: bool | None = None if self._set_compliant is not None else False

    # faults ---------------------------------------------------------------------------------
    def _fault(self, code: FaultCode, text: str) -> None:
        if self.modes.set_fault(code, text):
            log.error("FAULT %s: %s", code.name, text)
            self.changed.set()

    def _detect(self, now_ns: int) -> None:
        prev = self._prev_measured
        measured = self.measured
        same = prev is not None and type(measured) is list and prev == measured
        if same and self.output == self._within:
            # the arm reads what it read last cycle, against the command last cycle's checks
            # found every joint within: this cycle's are those (both compared by value: a
            # backend may change the list it was sent in place)
            self._prev_read_ns = now_ns
            return
        if prev is not None and not same:
            # (an arm at rest reads the same list; a backend's array is compared per joint)
            # what a joint can move between two reads: a stall (the loop skips the missed
            # cycles) lets the arm move for longer than one cycle, and that is no jump
            elapsed = max(self.dt, (now_ns - self._prev_read_ns) / 1e9)
            margin = self._jump_margin
            for i, (p, q, vmax) in enumerate(zip(self.measured, prev, self._vmax)):
                if abs(p - q) > vmax * elapsed + margin:
                    self._fault(FaultCode.ENCODER_JUMP,
                                f"{self.joints[i].name} jumped {p - q:+.4f} rad in "
                                f"{elapsed * 1e3:.1f} ms (at most {vmax:g} rad/s)")
        if not same:
            self._prev_measured = list(measured)
        self._prev_read_ns = now_ns
        self._within = None
        # in every mode: a joint that leaves its command (a stuck joint, a brake that slips)
        # is a fault; in FREEDRIVE the command is the arm itself
        limit = self.config.following_error
        follow = self._follow_since
        if not any(map(gt, map(abs, map(sub, self.measured, self.output)), repeat(limit))):
            if any(follow):  # (every joint within: the per-joint loop only resets them)
                follow[:] = [0] * len(follow)
            self._within = list(self.output)
            return
        for i, (p, c) in enumerate(zip(self.measured, self.output)):
            if abs(p - c) > limit:
                if not self._follow_since[i]:
                    self._follow_since[i] = now_ns
                elif now_ns - self._follow_since[i] > self._follow_ns:
                    self._fault(FaultCode.FOLLOWING_ERROR,
                                f"{self.joints[i].name} is {p - c:+.3f} rad from its "
                                f"command for {self.config.following_error_ms:g} ms "
                                f"(in {self.modes.mode.value})")
            else:
                self._follow_since[i] = 0

    def _compliance(self, on: bool) -> bool:
        """Make the backend let go (FREEDRIVE) or servo again, until it confirms: the call
        is repeated every cycle that it has not (it failed, communication was lost, the
        driver is new). Returns whether the backend is known to be as wanted. A failure is
        a BACKEND_ERROR fault (FREEDRIVE ends)."""
        if self._compliant is on:
            return True
        if self._set_compliant is None or not self._comm_ok:
            return False
        try:
            self._set_compliant(on)
        except Exception as exc:
            self._compliant = None
            self._fault(FaultCode.BACKEND_ERROR, f"set_compliant({on}) failed: {describe(exc)}")
            return False
        self._compliant = on
        return True

    def _seed(self) -> None:
        """Start the stream where the arm is, in position and velocity: at the first read,
        after a communication loss, and whenever the brakes come off or FREEDRIVE ends (so
        that no mode entry, on a fresh, restarted or hand-moved arm, moves it). An arm still
        moving (a driver restarted mid-move, the end of a communication loss) is braked from
        its own motion within the limits, never stopped dead by a stream at rest."""
        self.limiter.reset(self.measured)
        if any(abs(v) >= STOPPED_VELOCITY for v in self.velocity):
            self.limiter.resume_from(self.measured, self.velocity)
        self.output = list(self.measured)
        self._follow_since = [0] * len(self.joints)
        self._rest_since = 0
        self._seeded = True

    # mode requests (from other threads) -------------------------------------------------------
    def request_mode(self, mode: RobotMode, reset: bool, timeout: float = 2.0
                     ) -> tuple[bool, str]:
        return self._submit(ModeRequest(mode, reset), timeout)

    def _submit(self, req: ModeRequest, timeout: float) -> tuple[bool, str]:
        """Hand ``req`` to the loop and wait for its answer (withdrawn if not claimed in
        ``timeout``)."""
        self.requests.put(req)
        if not req.done.wait(timeout):
            with req.lock:
                if req.state == "queued":
                    req.state = "withdrawn"
                    return False, "the RT loop did not answer in time (request withdrawn)"
            # the loop claimed it just now: its answer is the truth, and it is one cycle away
            if not req.done.wait(1.0):
                return False, "the RT loop did not answer in time"
        return req.accepted, req.reason

    def request_simulator_reset(self, timeout: float = 2.0) -> tuple[bool, str]:
        """Put a simulated arm (and its scene) back at its start pose: only BRAKED with the
        brakes on, so that nothing the arm was doing continues from the new pose."""
        return self._submit(ModeRequest(RobotMode.BRAKED, False, simulator_reset=True), timeout)

    def _simulator_reset(self) -> tuple[bool, str]:
        reset = getattr(self.backend, "request_reset", None)
        if reset is None or not simulated(self.backend):
            return False, f"the backend {type(self.backend).__name__} cannot be reset " \
                          "(only a simulated arm can)"
        if self.modes.mode is not RobotMode.BRAKED or not self._held:
            return False, f"the arm is in {self.modes.mode.value} without its brakes on: " \
                          "a reset is taken in BRAKED, at rest"
        reset()
        self._reseed = True  # the next read is the new pose: no jump, no following error
        return True, ""

    def _apply_requests(self) -> None:
        requests = self.requests
        while not requests.empty():  # (get_nowait's Empty, raised each idle cycle, cost more)
            try:
                req = requests.get_nowait()
            except queue.Empty:
                return
            with req.lock:
                if req.state == "withdrawn":
                    continue  # its caller was told it failed
                req.state = "claimed"
            if req.simulator_reset:
                req.accepted, req.reason = self._simulator_reset()
                self._reply(req)
                if req.accepted:
                    # the backend resets at the next read: a mode request queued behind it
                    # waits for that read (taken now, TRAJECTORY released the brakes before
                    # the reset, which then moved the arm under the stream)
                    return
                continue
            before = self.modes.mode
            # the commanded stream and the arm both under STOPPED_VELOCITY (exactly at rest
            # refused the first BRAKED after every move while the last micro-radians
            # settled); BRAKED brakes what is left within the limits, then the brakes go on
            stopped = all(abs(v) < STOPPED_VELOCITY for v in self.limiter.v) and \
                all(abs(v) < STOPPED_VELOCITY for v in self.velocity)
            if req.mode is RobotMode.FREEDRIVE and self._set_compliant is None and \
                    before is not RobotMode.FREEDRIVE:
                req.accepted, req.reason = False, (
                    f"the backend {type(self.backend).__name__} has no compliant mode "
                    "(set_compliant): FREEDRIVE needs an arm that can be moved by hand")
                self._reply(req)
                continue
            req.accepted, req.reason = self.modes.request(req.mode, reset=req.reset,
                                                          stopped=stopped)
            after = self.modes.mode
            if after is before:
                self._reply(req)
            else:
                self._answers.append(req.done)  # once the state block says so
                log.info("mode %s -> %s", before.value, after.value)
                if after is RobotMode.TRAJECTORY:
                    # older commands are stale, and the watchdog gives the controller
                    # watchdog_ms from now to send one (the stream itself starts from the
                    # arm: see cycle). What the block holds now is older: it was written
                    # while nothing read it (it moved the arm towards a target left by a
                    # controller before the driver restarted). None: a torn read; the next
                    # good one is adopted as the entry's, not as fresh
                    self._last_seq = self.cmd.sequence if self.segment.command.read(
                        self.cmd) else None
                    self._last_seq_ns = self._now_ns
                    self._cmd_interval_ns = 0
                    self._awaiting_first = True
                    self._ff_mismatch = 0
                    self.watchdog_holding = False
                self.changed.set()

    def _reply(self, req: ModeRequest) -> None:
        """Answer a request that changed no mode: at once, or, after a change earlier in
        the same batch, with it once the state block says so (the cycle writes it again at
        once). A reader told "accepted" reads the new mode: a goal sent the moment
        TRAJECTORY was granted was refused while the block, written before, said BRAKED;
        and no reply of a batch goes before an earlier one."""
        if self._answers:
            self._answers.append(req.done)
        else:
            req.done.set()

    # the cycle ------------------------------------------------------------------------------
    def _read_backend(self, now_ns: int) -> bool:
        """Read the measured state; a BackendError is a COMMUNICATION_LOSS fault, a NaN or
        inf in the position or velocity a BACKEND_ERROR (as lost: nothing is sent)."""
        try:
            state = self.backend.read_state(now_ns / 1e9)
            if not all(map(math.isfinite, state.position)) or \
                    not all(map(math.isfinite, state.velocity)):
                # no check sees a NaN (every comparison is false): the stream would be
                # seeded from it and send it to the arm; the last good reading stays
                if self._comm_ok:
                    self._fault(FaultCode.BACKEND_ERROR,
                                f"the backend read a non-finite position or velocity "
                                f"({state.position}, {state.velocity}); nothing is sent "
                                "until it reads finite ones")
                self._lost()
                return False
            self.measured, self.velocity, self.effort = \
                state.position, state.velocity, state.effort
            if self._reseed:  # a simulated arm was put back at its start (in BRAKED)
                self._reseed = False
                self._prev_measured = None
                self._seed()
            if not self._comm_ok:
                # the stream ran on without the arm meanwhile: it means nothing now
                log.warning("backend communication restored")
                self._seed()
            elif not self._seeded:
                self._seed()  # the driver's first read: the arm is wherever it is
            self._comm_ok = True
        except BackendError as exc:
            if self._comm_ok:
                self._fault(FaultCode.COMMUNICATION_LOSS, str(exc))
            self._lost()
        return self._comm_ok

    def _lost(self) -> None:
        """Communication with the backend is lost: what it was told (compliant or not, the
        brakes) is no longer known; the first cycle it answers again says it anew."""
        self._comm_ok = False
        self._held = False
        if self._set_compliant is not None:
            self._compliant = None

    def _flags(self) -> int:
        """The state block's flags: accepting commands (TRAJECTORY, the watchdog not
        holding), the watchdog holding."""
        if self.watchdog_holding:
            return FLAG_WATCHDOG
        return FLAG_ACCEPTING if self.modes.mode is RobotMode.TRAJECTORY else 0

    def _write_state(self, now_ns: int, wall: float, flags: int) -> None:
        seg, modes = self.segment, self.modes
        seg.state.write(now_ns, wall, self.cycle_count, _MODE_INDEX[modes.mode],
                        int(modes.fault), flags, self.measured, self.velocity, self.effort)
        seg.beat_driver(self.cycle_count, now_ns)
        if self._answers:  # mode changes the block now says
            for done in self._answers:
                done.set()
            self._answers.clear()

    def cycle(self, now_ns: int, wall: float) -> None:
        """One cycle. Nothing raises out of it: an exception anywhere in it is a FAULT
        (INTERNAL_ERROR, with its reason), and the arm is braked as for any fault."""
        try:
            self._cycle(now_ns, wall)
        except Exception as exc:
            self._crashed(exc)

    def _crashed(self, exc: Exception) -> None:
        """The cycle raised: FAULT, then a category-1 stop (the limiter brakes within the
        limits, from where the arm is when the stream was not driving it: FREEDRIVE, the
        brakes on; then the brakes go on); if braking itself raises, or the backend may be
        compliant, the brakes at once (a category-0 stop: the only one left that does not
        depend on the code that failed). Never raises."""
        out, hold = self.output, True
        try:
            if self.modes.mode is not RobotMode.FAULT:
                log.error("the RT cycle raised; faulting and braking", exc_info=exc)
            self._fault(FaultCode.INTERNAL_ERROR, f"the RT cycle raised {describe(exc)}")
            try:  # the state block says FAULT (it stood frozen at the last good cycle,
                # BRAKED without a fault, when the cycle raised before writing it)
                self._write_state(self._now_ns, time.time(), 0)
            except Exception:
                pass
            if not self._compliance(False):
                pass  # the arm may be limp: the brakes
            else:
                if self._from_arm:
                    self._seed()
                out = self.limiter.step_stop()
                # at rest, the brakes once the arm has settled (the velocity of the last
                # good read)
                hold = self.limiter.at_rest and (self._held or self._settled(self._now_ns))
        except Exception:
            out, hold = self.output, True
        try:
            self.output = out
            self._from_arm = hold
            self.backend.write_command(out, hold)
            self._held = hold
        except Exception as exc2:  # the hardware's own stop takes over
            try:
                if self._comm_ok:
                    self._fault(FaultCode.COMMUNICATION_LOSS, f"write_command: "
                                                              f"{describe(exc2)}")
                self._lost()
            except Exception:
                pass

    def _cycle(self, now_ns: int, wall: float) -> None:
        self.cycle_count += 1
        gap = now_ns - self._now_ns if self._now_ns else 0
        self._now_ns = now_ns
        if self._read_backend(now_ns):
            self._detect(now_ns)
            if gap > STALL_NS and not self.limiter.at_rest and any(
                    abs(p - c) > RESUME_GAP for p, c in zip(self.measured, self.output)):
                # the loop stalled while the arm moved: the servo held the last command
                # meanwhile, and the arm is no longer where the stream left it; go on from
                # where it is (continuing the stream, the arm and the stream chase each
                # other: a following error). A short stall is bridged by the stream itself.
                self.limiter.resume_from(self.measured, self.velocity)
                self.output = list(self.measured)
                self.stall_resumes += 1
        self._write_state(now_ns, wall, self._flags())
        if not self.requests.empty():
            self._apply_requests()
            if self._answers:  # a mode changed: the block says so, then the replies go
                self._write_state(now_ns, wall, self._flags())
        mode = self.modes.mode
        freedrive = mode is RobotMode.FREEDRIVE
        if self._compliant is not freedrive and not self._compliance(freedrive):
            # not known to be as wanted: limp when it should servo, or stiff (or neither)
            # when it should let go (a failed set_compliant(True) faults: FREEDRIVE ends);
            # only the brakes hold it
            out, hold = list(self.measured), True
            self._from_arm = True
        elif freedrive:
            # a compliant arm moved by hand: the command is the arm, never a stale target
            if not self._from_arm:
                self.limiter.reset(self.measured)  # (the stopped check reads the limiter)
            out, hold = list(self.measured), False
            self._from_arm = True
        else:
            at_rest = self.limiter.at_rest
            if self._from_arm and (mode is RobotMode.TRAJECTORY or not at_rest):
                self._seed()  # the brakes come off (or FREEDRIVE ends): from where it is
                at_rest = self.limiter.at_rest
            if mode is RobotMode.TRAJECTORY:
                self._rest_since = 0
                out, hold = self._trajectory(now_ns), False
                self._plan_failures(now_ns)
            elif at_rest:  # BRAKED, FAULT, ESTOP at rest: brakes on, settled
                out, hold = self.output, self._held or self._settled(now_ns)
            else:  # BRAKED while still moving, FAULT, ESTOP: brake to rest, then hold
                self._rest_since = 0
                out, hold = self.limiter.step_stop(), False
            self._from_arm = hold
        self.output = out
        if self._comm_ok:
            self._send(out, hold)

    def _send(self, out: list[float], hold: bool) -> bool:
        """Write this cycle's command; False when it did not reach the backend. A
        BackendError is a COMMUNICATION_LOSS. Anything else (a vendor's defect) is an
        INTERNAL_ERROR, and the same command is sent once more: the stream already stands
        at it (the stop's next step on top of an undelivered one moved the arm two steps in
        one cycle: 3.15 rad/s on a 3.14 rad/s joint); the fault's stop goes on from it."""
        for _ in range(2):
            try:
                self.backend.write_command(out, hold)
                self._held = hold
                return True
            except BackendError as exc:
                self._fault(FaultCode.COMMUNICATION_LOSS, str(exc))
                self._lost()
                return False
            except Exception as exc:
                self._fault(FaultCode.INTERNAL_ERROR, f"write_command raised {describe(exc)}")
        self._lost()  # twice: as lost (the stream goes on from the arm once it answers)
        return False

    def stop_cycle(self, now_ns: int, wall: float) -> bool:
        """One cycle of a requested stop (SIGTERM, SIGINT, the parent gone): whatever the
        mode, brake to rest within the acceleration and jerk limits (a category-1 stop),
        publishing the state as usual. Returns True once at rest: the caller then puts the
        brakes on. Never engages them at speed, unless braking itself raised (then True at
        once: the brakes are the stop left)."""
        try:
            return self._stop_cycle(now_ns, wall)
        except Exception as exc:
            try:
                log.error("the RT stop cycle raised; brakes on", exc_info=exc)
                self._fault(FaultCode.INTERNAL_ERROR, f"the RT stop cycle raised "
                                                      f"{describe(exc)}")
            except Exception:
                pass
            return True

    def _stop_cycle(self, now_ns: int, wall: float) -> bool:
        self.cycle_count += 1
        if not self._read_backend(now_ns):
            return True  # nothing to brake with: the hardware's own stop takes over
        self._write_state(now_ns, wall, FLAG_WATCHDOG if self.watchdog_holding else 0)
        if not self._compliance(False):
            return True  # the arm may be limp: the brakes, now
        if self._from_arm:
            self._seed()  # FREEDRIVE at the stop: from where the hand left the arm
            self._from_arm = False
        if self.limiter.at_rest:
            if self._settled(now_ns):
                return True
            out = self.output  # the command is at rest: the arm settles onto it
        else:
            self._rest_since = 0
            out = self.limiter.step_stop()
        self.output = out
        return not self._send(out, False)  # (not delivered twice: the brakes are left)

    def _settled(self, now_ns: int) -> bool:
        """With the command at rest: may the brakes go on? Once the arm, too, is under
        STOPPED_VELOCITY (the servo lags its command: at the cycle the command reached rest,
        the simulated arm still moved at 0.014 rad/s). A real arm's velocity reading may
        never get under it (one encoder count a millisecond is 0.012 rad/s on a 19-bit
        encoder; a payload ringing by half a milliradian): SETTLE_NS after the command came
        to rest, an arm whose positions spanned less than STOPPED_VELOCITY times that time
        is settled (the span, not the two ends: a ringing joint comes back). One that moved more does not follow its command: a FOLLOWING_ERROR fault,
        and the brakes, the one stop left."""
        if not self._rest_since:
            self._rest_since = now_ns
            self._rest_lo, self._rest_hi = list(self.measured), list(self.measured)
            self._still = STILL_READS  # (an arm that has not moved since is at rest)
        # once it has moved: under the stopped velocity for STILL_READS reads on end (one
        # read is under it at every turning point of a ringing arm)
        if all(abs(v) < STOPPED_VELOCITY for v in self.velocity):
            self._still += 1
            if self._still >= STILL_READS:
                return True
        else:
            self._still = 0
        lo, hi = self._rest_lo, self._rest_hi
        for i, p in enumerate(self.measured):  # the excursion over the window, not its ends
            if p < lo[i]:
                lo[i] = p
            elif p > hi[i]:
                hi[i] = p
        elapsed = now_ns - self._rest_since
        if elapsed < SETTLE_NS:
            return False
        moved = [b - a for a, b in zip(lo, hi)]
        fastest = max(range(len(self.joints)), key=lambda i: moved[i])
        if moved[fastest] < STOPPED_VELOCITY * elapsed / 1e9:
            return True  # a noisy velocity: the position has settled
        self._fault(FaultCode.FOLLOWING_ERROR,
                    f"{self.joints[fastest].name} still moves: {moved[fastest] * 1e3:.1f} mrad "
                    f"in the {elapsed / 1e6:.0f} ms after its command came to rest; brakes on")
        return True

    def stop_time_bound(self) -> float:
        """Seconds a category-1 stop can take from any state the limits allow (with
        margin): :func:`plem_runtime.rt.safety.stop_time_bound` of this driver's joints."""
        return stop_time_bound(self.joints)

    def _trajectory(self, now_ns: int) -> list[float]:
        """TRAJECTORY's output this cycle: the latest command, brought to this cycle's time,
        through the limiter; a stop when commands are stale (the stream's own intervals) or
        missing (the watchdog)."""
        self._read_command(now_ns)
        seq_age = now_ns - self._last_seq_ns
        hb_age = now_ns - self.segment.controller_heartbeat_ns
        fresh = not self._awaiting_first and seq_age <= self._watchdog_ns and \
            hb_age <= self._watchdog_ns
        if not fresh:
            # no command since TRAJECTORY was entered: hold, and flag it once the controller
            # has had watchdog_ms to send one
            late = seq_age > self._watchdog_ns or (not self._awaiting_first and
                                                   hb_age > self._watchdog_ns)
            if late and not self.watchdog_holding:
                self._trip_watchdog(now_ns)
            return self.limiter.step_stop()
        stale_ns = self._stale_ns()
        if seq_age > stale_ns and \
                not self._torn_since:  # (torn reads: a writer mid-write; the watchdog's)
            # no new command for several of the stream's intervals (the controller let go
            # of the arm, crashed, hangs): its last one, frozen with its feedforward, would
            # be reached past and back (37 mrad, in a let-go while decelerating). Brake from
            # the stream instead; a new command is followed again, and the watchdog says so
            # at watchdog_ms
            self.stale_brakes += self._stale_since == 0
            self._stale_since = self._stale_since or now_ns
            return self.limiter.step_stop()
        self._stale_since = 0
        if self.watchdog_holding:
            log.info("commands resumed")
            self.watchdog_holding = False
            self.watchdog_reason = ""
            self.changed.set()
        return self._follow(now_ns, stale_ns)

    def _read_command(self, now_ns: int) -> None:
        """Read the command block into ``self.cmd``; a new command (a new sequence number)
        updates the controller's period and the stream's rate."""
        read = self.segment.command.read(self.cmd)
        if not read:
            # a torn read (the writer was mid-update, the seqlock said so): self.cmd still
            # holds the last good command, which stays valid; only the watchdog (no fresh
            # command for watchdog_ms) may start a stop
            self.missed_reads += 1
            if not self._torn_since:
                self._torn_since = now_ns
        elif self._torn_since:
            self._torn_since = 0
        if read and self._last_seq is None:
            self._last_seq = self.cmd.sequence  # the command at the entry: stale
        elif read and self.cmd.sequence != self._last_seq:
            self._last_seq = self.cmd.sequence
            last = self._cmd_last
            if last is not None and not self._awaiting_first:
                # the controller's own period, from its stamps (a slow controller's first
                # interval arrives after a stale brake has begun: this loop's clock would
                # leave it out, and the stream braked between every command); a gap past
                # the watchdog is no period
                interval = self.cmd.stamp_ns - last[0]
                if 0 < interval < self._watchdog_ns:
                    self._cmd_interval_ns = interval if not self._cmd_interval_ns else \
                        int(0.9 * self._cmd_interval_ns + 0.1 * interval)
            self._last_seq_ns = now_ns
            self._awaiting_first = False
            self._track_rate(self.cmd)

    def _trip_watchdog(self, now_ns: int) -> None:
        """The watchdog trips: it holds, and says why (its reason is in robot_state)."""
        self.watchdog_trips += 1
        self.watchdog_holding = True
        if self._torn_since and now_ns - self._torn_since >= self._watchdog_ns // 2:
            # every read for half the window failed: the heartbeat may beat, but the
            # writer died (or hangs) between its two stores of the sequence lock
            self.lock_stuck += 1
            self.watchdog_reason = (
                f"the command block's sequence lock has been held (odd) for "
                f"{(now_ns - self._torn_since) / 1e6:.0f} ms: its writer died or "
                "hangs mid-write; restart the controller manager (a writer that "
                "attaches clears the lock)")
        else:
            self.watchdog_reason = (f"no fresh command from the controller for "
                                    f"{self.config.watchdog_ms:g} ms")
        self.changed.set()
        log.warning("watchdog: %s; stopping and holding", self.watchdog_reason)

    def _follow(self, now_ns: int, stale_ns: int) -> list[float]:
        """A fresh command, through the limiter: its position brought to this cycle's time
        (with its velocity and acceleration when it sends them, else the stream's rate), or
        its velocity integrated from the stream's last position."""
        cmd = self.cmd
        if cmd.interfaces & IF_POSITION:
            # The controller runs on its own clock: bring its last command to this cycle's
            # time with the command stream's rate (its velocity when it sends one), so that a
            # late or early controller cycle does not look like a jerk in the stream.
            age = max((now_ns - cmd.stamp_ns) / 1e9, 0.0)
            lead = min(age, MAX_LEAD)
            # a late command: carried on along its motion (below), for at most as long as
            # the stale brake waits (its stamp may be older than its arrival)
            later = min(age - lead, stale_ns / 1e9)
            if cmd.interfaces & IF_VELOCITY:
                # the controller's own velocity (and acceleration): second order, clean
                acc = cmd.acceleration if cmd.interfaces & IF_ACCELERATION else None
                half = lead * lead / 2
                if acc is not None:
                    # third order: the jerk from the last two commanded accelerations
                    jerk = self._cmd_jerk
                    sixth = lead * half / 3
                    target = [p + v * lead + a * half + j * sixth for p, v, a, j in
                              zip(cmd.position, cmd.velocity, acc, jerk)]
                    ff_v = [v + a * lead + j * half for v, a, j in
                            zip(cmd.velocity, acc, jerk)]
                    acc = [a + j * lead for a, j in zip(acc, jerk)]
                else:
                    target = [p + v * lead for p, v in zip(cmd.position, cmd.velocity)]
                    ff_v = cmd.velocity
                if later > 0:
                    target, ff_v, acc = _carry_on(target, ff_v, acc, later)
                if all(math.isfinite(x) for x in ff_v):
                    return self._limited(target, ff_v, acc)
            elif lead:
                target = [p + v * (lead + later) for p, v in zip(cmd.position, self._cmd_rate)]
            else:
                target = cmd.position
        elif cmd.interfaces & IF_VELOCITY:
            target = [p + v * self.dt for p, v in zip(self.limiter.p, cmd.velocity)]
        else:
            target = None
        return self._limited(target)

    def _stale_ns(self) -> int:
        """After how long without a new command the stream brakes (ns)."""
        return min(max(STALE_NS, STALE_INTERVALS * self._cmd_interval_ns),
                   self._watchdog_ns // 2)

    def _limited(self, target, velocities=None, accelerations=None) -> list[float]:
        if target is None or not all(math.isfinite(x) for x in target) or \
                (accelerations is not None and not all(math.isfinite(x) for x in accelerations)):
            self.rejected_nonfinite += 1
            self._fault(FaultCode.INVALID_COMMAND,
                        "a command had no position/velocity interface or a NaN/inf value; "
                        "it was not sent")
            return self.limiter.step_stop()
        for i in self._unbounded:
            # a joint with a range has its target clamped into it; one without (continuous)
            # could be sent 1e12 rad away, hours of turning at full speed
            ahead = target[i] - self.limiter.p[i]
            if abs(ahead) > MAX_AHEAD:
                self.rejected_unplannable += 1
                self._fault(FaultCode.INVALID_COMMAND,
                            f"{self.joints[i].name}'s command is {ahead:+.4g} rad from where "
                            f"it is commanded now (a continuous joint's at most {MAX_AHEAD:g} "
                            "rad ahead); it was not followed")
                return self.limiter.step_stop()
        return self.limiter.step(target, velocities, accelerations)

    def _plan_failures(self, now_ns: int) -> None:
        """Ruckig could not plan the limiter's step (the step itself was kept within the
        limits by the bounds alone): a command it fails on for ``watchdog_ms`` on end is one
        the arm cannot follow, a FAULT. A single failure (seen after a stall of the loop,
        result -101 for a target 0.2 rad away) is not."""
        error = self.limiter.plan_error
        if error is None:
            self._plan_failing_since = 0
            return
        self.limiter.plan_error = None
        if not self._plan_failing_since:
            self._plan_failing_since = now_ns
        elif now_ns - self._plan_failing_since >= self._watchdog_ns:
            self.rejected_unplannable += 1
            self._fault(FaultCode.INVALID_COMMAND,
                        f"the command could not be planned within the limits for "
                        f"{self.config.watchdog_ms:g} ms ({error}); it is not followed")

    def _track_rate(self, cmd: CommandSample) -> None:
        """The command stream's velocity (and, with accelerations given, its jerk), from
        its last two commands and their stamps."""
        last = self._cmd_last
        n = len(self.joints)
        if last is not None and cmd.stamp_ns > last[0]:
            dt = (cmd.stamp_ns - last[0]) / 1e9
            if dt < 0.05:
                self._cmd_rate = [(p - q) / dt for p, q in zip(cmd.position, last[1])]
                self._cmd_jerk = [(a - b) / dt for a, b in zip(cmd.acceleration, last[2])] \
                    if cmd.interfaces & IF_ACCELERATION else [0.0] * n
                if cmd.interfaces & IF_VELOCITY:
                    self._check_feedforward(cmd, last[3])
            else:
                self._cmd_rate = [0.0] * n
                self._cmd_jerk = [0.0] * n
                self._ff_mismatch = 0  # (a gap: the counted commands were not on end)
        self._cmd_last = (cmd.stamp_ns, cmd.position, cmd.acceleration, cmd.velocity)

    def _check_feedforward(self, cmd: CommandSample, last_velocity) -> None:
        """A command's velocity must be what its positions do: between two commands they
        move at about the mean of the two velocities. A stream whose positions stand still
        while its velocity says otherwise (a controller's last command re-sent with its
        feedforward) made the limiter chase it: the arm swung +-0.2 rad, for ever. For
        FF_COMMANDS commands on end: INVALID_COMMAND."""
        worst = 0.0
        for r, v, w in zip(self._cmd_rate, cmd.velocity, last_velocity):
            mean = (v + w) / 2
            # contradicted: it says it moves, and its positions move at under half or over
            # twice that, or stand still, or go the other way (a stream at 12-30 % of its
            # stated velocity swung the arm +-0.2 rad; the JTC steps by the time its commands
            # are stamped with, so that a late cycle is no contradiction)
            if abs(mean) > FF_TOLERANCE and abs(r - mean) > FF_TOLERANCE and \
                    not FF_SHARE * mean * mean <= r * mean <= mean * mean / FF_SHARE:
                worst = max(worst, abs(r - mean))
        if not worst:
            self._ff_mismatch = 0
            return
        self._ff_mismatch += 1
        if self._ff_mismatch >= FF_COMMANDS:
            self._fault(FaultCode.INVALID_COMMAND,
                        f"the commands' velocities disagree with their positions by up to "
                        f"{worst:.3f} rad/s for {FF_COMMANDS} commands; not followed")

    def safety_counts(self) -> dict[str, int]:
        counts = dict(self.limiter.counts)
        counts["nonfinite_rejected"] = self.rejected_nonfinite
        counts["unplannable_rejected"] = self.rejected_unplannable
        counts["stall_resumes"] = self.stall_resumes
        counts["missed_reads"] = self.missed_reads
        counts["command_lock_stuck"] = self.lock_stuck
        counts["stale_brakes"] = self.stale_brakes
        return counts

    def now(self) -> tuple[int, float]:
        return time.monotonic_ns(), time.time()
