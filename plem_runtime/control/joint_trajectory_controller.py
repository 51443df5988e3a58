"""``joint_trajectory_controller/JointTrajectoryController``, with ros2_controllers' semantics.

Goals arrive from other threads (:meth:`submit`, :meth:`submit_move_to`, :meth:`cancel`):
they are validated there against the latest state and queued; :meth:`update` (the control
loop) picks them up, so the loop is the only writer of the controller's state.

- A goal is checked before it is accepted (:func:`plem_runtime.control.trajectory.validate`): known
  joints, strictly increasing times, consistent sizes, every point within the position limits,
  every segment within the velocity and acceleration limits, and the robot accepting commands.
  A rejection names the point and the joint.
- A new goal preempts the active one (its result: CANCELED, "preempted"). It starts from the
  current desired state when a trajectory is moving (continuity), else from the measured
  state (or the last command with ``open_loop_control``).
- ``stamp`` (header.stamp) sets the wall time of time_from_start 0: points already due are
  skipped (and one due within :data:`JOIN_MIN`, while a later one follows) and the rest
  keep their absolute times, so a streaming client (the AI server) joins trajectories
  without a seam; a goal whose points are all past is rejected
  (OLD_HEADER_TIMESTAMP). With a future stamp the arm moves from where it is to the first
  point at that point's absolute time, as ros2_controllers does.
- While executing: feedback (desired, actual, error) at :data:`FEEDBACK_HZ`; a path tolerance
  violation aborts (PATH_TOLERANCE_VIOLATED). After the last point it succeeds once every
  joint is within its goal tolerance and slower than ``stopped_velocity_tolerance``; with
  ``goal_time`` > 0 it aborts (GOAL_TOLERANCE_VIOLATED) when that takes longer.
- Cancel, abort and a robot that stops accepting commands all brake within the limits
  (jerk-limited, ruckig) and hold.
- ``move_to``: a time-optimal move to joint positions (any subset of the joints; the others
  hold) under the velocity, acceleration and jerk limits, generated online by ruckig every cycle (no waypoints: the community build sends
  those to a cloud service). Ruckig ignores position limits, so targets are clamped into the
  range and every generated sample is checked.
"""

from __future__ import annotations

import collections
import math
import queue
import threading
import time
import uuid
from dataclasses import dataclass, field

from plem_runtime.bus import messages as m
from plem_runtime.rt.modes import STOPPED_VELOCITY as MOVING_VELOCITY
from plem_runtime.description.controllers_config import JTC_TYPE, ControllerConfig
from plem_runtime.plan import JointPlan
from plem_runtime.control.goal_joints import ambiguous_joints
from plem_runtime.control.goal_uploads import MAX_GOAL_POINTS, Uploads, joined
from plem_runtime.control.trajectory import (
    GOAL_TOLERANCE_VIOLATED,
    INVALID_GOAL,
    INVALID_JOINTS,
    OLD_HEADER_TIMESTAMP,
    MAX_DURATION,
    PATH_TOLERANCE_VIOLATED,
    SUCCESSFUL,
    Point,
    Trajectory,
    TrajectoryError,
    duration_problem,
    scaling_problem,
    shortest_angle,
    point_arrays,
    validate,
    wrap_turns,
)
from plem_runtime.rt.otg import OtgError, update as otg_update

FEEDBACK_HZ = 50.0
MOTION_MARGIN = 0.9  # move_to and braking run at 90% of the joint limits
#: the most ruckig steps one cycle catches up (a cycle 20 periods late; later than that,
#: the stream lags its time, and the RT driver's stale-command brake acts first)
OTG_CATCH_UP = 20
#: rad/s^2: a joint accelerating this hard is moving (at the start of a move its velocity
#: is still under MOVING_VELOCITY)
MOVING_ACCELERATION = 0.05
#: characters of a goal id a cancel may name (this controller's are 12)
MAX_GOAL_ID = 64
#: goal ids remembered as issued (a cancel names one of them), and cancels that overtook
#: their goal: both bounded, whatever clients send
MAX_ISSUED = 1024


#: A stamped goal's first point closer than this to the start state is passed over, when
#: a later one follows (s). A goal streamed to join the running one (the AI server's) that
#: arrives late starts on that one's path just short of its next point; a segment of a
#: millisecond or so to it reads the smallest mismatch as a huge acceleration, and the goal
#: was rejected ("acceleration 10.3 exceeds the limit 5.236").
JOIN_MIN = 0.01
#: s: a stamped goal's points due within this of now are passed over (already reached)
DUE_AFTER = 1e-4


def _times_problem(msg: m.FollowJointTrajectoryGoal) -> str | None:
    """Every time of a goal bounded, before any arithmetic on it."""
    problem = duration_problem("goal_time_tolerance", msg.goal_time_tolerance)
    if problem:
        return problem
    stamp = msg.stamp
    if isinstance(stamp, bool) or not isinstance(stamp, (int, float)) or \
            not math.isfinite(stamp) or stamp < 0 or stamp > time.time() + MAX_DURATION:
        return f"the header stamp is {stamp!r}: 0 (now) or a wall time in s, at most " \
               f"{MAX_DURATION:g} s ahead"
    for kind, tolerances in (("path", msg.path_tolerance), ("goal", msg.goal_tolerance)):
        for t in tolerances:
            for field in ("position", "velocity", "acceleration"):
                x = getattr(t, field)
                if not math.isfinite(x):
                    return f"the {kind} tolerance {field} of '{t.name}' is {x}"
    return None


@dataclass
class Goal:
    goal_id: str
    joint_names: list[str]  # the goal's joints (a subset with allow_partial_joints_goal)
    first: tuple[float, ...] | None  # the first point's positions (None for move_to)
    path_tol: dict[str, float]
    goal_tol: dict[str, float]
    goal_time: float
    target: list[float] | None = None  # move_to
    scaling: tuple[float, float] = (1.0, 1.0)
    stamp: float = 0.0  # header.stamp (wall time of time_from_start 0), 0: when taken
    trajectory: Trajectory | None = None
    started: float = 0.0
    accepted_at: float = field(default_factory=time.monotonic)


@dataclass
class Event:
    """Something for the node to publish: feedback or a result."""

    kind: str  # feedback | result
    message: object
    controller: str = ""


class JointTrajectoryController:
    type = JTC_TYPE

    def __init__(self, config: ControllerConfig, joints: dict[str, JointPlan],
                 update_rate: float) -> None:
        self.name = config.name
        self.config = config
        self.joints = list(config.joints)
        # the interface keys, built once: the control cycle only looks them up
        self._pos_keys = [f"{j}/position" for j in self.joints]
        self._vel_keys = [f"{j}/velocity" for j in self.joints]
        self._acc_keys = [f"{j}/acceleration" for j in self.joints]
        self.limits = {j: joints[j] for j in self.joints}
        #: continuous joints: wrapped the short way, as ros2_controllers (Jazzy) does from
        #: the URDF joint type (its angle_wraparound parameter is gone)
        self.wrap = [self.limits[j].type == "continuous" for j in self.joints]
        self.dt = 1.0 / update_rate
        n = len(self.joints)
        self.active = False
        self.desired = [0.0] * n
        self.desired_v = [0.0] * n
        self.desired_a = [0.0] * n
        self.actual = [0.0] * n
        self.actual_v = [0.0] * n
        self.goal: Goal | None = None
        self.braking = False
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.results: dict[str, m.TrajectoryResult] = {}
        self.accepting = (False, "the controller is not active")
        self._next_feedback = 0.0
        self._otg = None
        self._otg_clock: float | None = None  # the time ruckig's steps reached
        self.otg_remaining = 0.0  # s left of the current ruckig move (feedback)
        #: the goal ids this controller issued, the newest MAX_ISSUED (a cancel names one)
        self._issued: collections.OrderedDict[str, None] = collections.OrderedDict()
        self._issued_lock = threading.Lock()
        self.uploads = Uploads()  # the parts of goals sent in parts
        #: cancels taken before their goal (at most MAX_ISSUED; only issued ids)
        self._cancelled_early: collections.OrderedDict[str, None] = collections.OrderedDict()
        # (wall time, desired p, v, a, moving, loop clock) after the last cycle: one tuple,
        # replaced whole
        self._snapshot: tuple | None = None
        c = config.constraints
        self.default_path_tol = {j: c.joints[j].trajectory if j in c.joints else 0.0
                                 for j in self.joints}
        self.default_goal_tol = {j: c.joints[j].goal if j in c.joints else 0.0
                                 for j in self.joints}

    # interfaces ------------------------------------------------------------------------------
    @property
    def command_interfaces(self) -> list[str]:
        return [f"{j}/{i}" for j in self.joints for i in self.config.command_interfaces]

    @property
    def state_interfaces(self) -> list[str]:
        return [f"{j}/{i}" for j in self.joints for i in self.config.state_interfaces]

    # lifecycle ------------------------------------------------------------------------------
    def activate(self, state: dict[str, float]) -> None:
        self._read(state)
        self.desired = list(self.actual)
        self.desired_v = [0.0] * len(self.joints)
        self.desired_a = [0.0] * len(self.joints)
        self.braking = False
        self.active = True  # INACTIVE -> ACTIVE

    def deactivate(self, reason: str) -> list[Event]:
        events = []
        if self.goal is not None:
            events.append(self._finish(m.GoalStatus.ABORTED, -1, reason))
        self.active = False  # ACTIVE -> INACTIVE
        return events

    # goals (other threads) ------------------------------------------------------------------
    def _reject(self, reason: str, code: int = INVALID_GOAL) -> m.GoalReply:
        return m.GoalReply(accepted=False, error_code=code, reason=reason)

    def _omitted_moving(self, names, start_v, start_a=None) -> str | None:
        """Why a goal naming only ``names`` cannot start now: the joints it leaves out
        still move (a preempted motion). Held where they were commanded, or sent back
        there, they would be braked past that point and come back; continuing them is
        the goal's to say."""
        start_a = start_a or [0.0] * len(self.joints)
        moving = [j for j, v, a in zip(self.joints, start_v, start_a)
                  if j not in names and (abs(v) >= MOVING_VELOCITY or
                                         abs(a) >= MOVING_ACCELERATION)]
        if not moving:
            return None
        return (f"the goal leaves out {', '.join(moving)}, which still move: a goal that "
                "names only some joints starts once the others are at rest (include them, "
                "or wait for the running motion to end)")

    def _check_joints(self, names: list[str]) -> str | None:
        problem = ambiguous_joints(names)
        if problem:
            return problem
        unknown = [n for n in names if n not in self.limits]
        if unknown:
            return f"unknown joint(s) {', '.join(unknown)} (this controller has " \
                   f"{', '.join(self.joints)})"
        if not self.config.allow_partial_joints_goal and set(names) != set(self.joints):
            missing = [j for j in self.joints if j not in names]
            return f"the goal leaves out {', '.join(missing)} and allow_partial_joints_goal " \
                   "is false"
        return None

    def submit_part(self, part: m.GoalPart) -> m.Ack:
        """Keep a part of a goal sent in parts (``bus.goal_parts``)."""
        if not self.active:
            return m.Ack(ok=False, reason=f"controller '{self.name}' is not active")
        problem = self._check_joints(part.joint_names)
        if problem:
            return m.Ack(ok=False, reason=problem)
        return self.uploads.add(part)

    def submit(self, msg: m.FollowJointTrajectoryGoal) -> m.GoalReply:
        try:
            # the parts sent before it (taken even if it is refused: nothing lingers)
            parts = self.uploads.take(msg.upload, msg.joint_names) if msg.upload else []
        except TrajectoryError as exc:
            return self._reject(str(exc), exc.code)
        if not self.active:
            return self._reject(f"controller '{self.name}' is not active")
        problem = self._check_joints(msg.joint_names)  # what is wrong with the goal first
        if problem:
            return self._reject(problem, INVALID_JOINTS)
        problem = _times_problem(msg)
        if problem:
            return self._reject(problem, INVALID_GOAL)
        ok, why = self.accepting
        if not ok:
            return self._reject(why)
        problem = self._omitted_moving(msg.joint_names, *self._start_state()[1:3])
        if problem:
            return self._reject(problem, INVALID_JOINTS)
        index = [self.joints.index(n) for n in msg.joint_names]
        start_p, start_v, start_a, start_wall, _ = self._start_state()
        try:
            # arrays, built and checked here in the caller's lane: the loop only joins the
            # trajectory (O(joints)), and a goal of 30,000 points is a few objects
            points = point_arrays(msg.points, len(index))
            if parts:
                points = joined([*parts, points])
            if len(points) > MAX_GOAL_POINTS:
                return self._reject(f"the goal has {len(points)} points, more than "
                                    f"{MAX_GOAL_POINTS}")
            for k, i in enumerate(index):  # continuous joints: the short way to point 0
                if self.wrap[i] and len(points):
                    points.positions[:, k] += wrap_turns(start_p[i], points.positions[0, k])
            if msg.stamp and len(points) and \
                    not points.times[-1] - (start_wall - msg.stamp) > DUE_AFTER:
                return self._reject(f"every point is in the past (header stamp "
                                    f"{time.time() - msg.stamp:.3f} s ago)",
                                    OLD_HEADER_TIMESTAMP)
            trajectory = validate(
                msg.joint_names, points, self.limits, [start_p[i] for i in index],
                start_velocities=[start_v[i] for i in index],
                start_accelerations=[start_a[i] for i in index],
                allow_nonzero_end_velocity=self.config.allow_nonzero_velocity_at_trajectory_end,
                # no offset for a goal without a stamp: its point 0 at time 0 must be where
                # the arm is (validate checks it only then)
                **(self._join_args(msg.stamp, start_wall) if msg.stamp else {}))
        except TrajectoryError as exc:
            return self._reject(str(exc), exc.code)
        path_tol, goal_tol = dict(self.default_path_tol), dict(self.default_goal_tol)
        for tol, override in ((path_tol, msg.path_tolerance), (goal_tol, msg.goal_tolerance)):
            for t in override:
                if t.name in tol and t.position != 0:
                    tol[t.name] = 0.0 if t.position < 0 else t.position
        goal = Goal(goal_id=uuid.uuid4().hex[:12], joint_names=list(msg.joint_names),
                    first=tuple(points.positions[0].tolist()), path_tol=path_tol,
                    goal_tol=goal_tol,
                    goal_time=msg.goal_time_tolerance or self.config.constraints.goal_time,
                    stamp=msg.stamp, trajectory=trajectory)
        self._issue(goal)
        self.inbox.put(("goal", goal))
        return m.GoalReply(accepted=True, goal_id=goal.goal_id)

    def submit_move_to(self, msg: m.MoveToGoal) -> m.GoalReply:
        if not self.active:
            return self._reject(f"controller '{self.name}' is not active")
        problem = ambiguous_joints(msg.joint_names)  # it must not preempt the running goal
        if problem:
            return self._reject(problem, INVALID_JOINTS)
        ok, why = self.accepting
        if not ok:
            return self._reject(why)
        if len(msg.joint_names) != len(msg.positions):
            return self._reject(f"{len(msg.positions)} positions for {len(msg.joint_names)} "
                                "joints")
        unknown = [n for n in msg.joint_names if n not in self.limits]
        if unknown:  # move_to may name a subset: the other joints stay where they are
            return self._reject(f"unknown joint(s) {', '.join(unknown)} (this controller has "
                                f"{', '.join(self.joints)})", INVALID_JOINTS)
        for name, x in zip(msg.joint_names, msg.positions):
            lim = self.limits[name]
            if not math.isfinite(x):
                return self._reject(f"joint '{name}': target {x} is not a number")
            if lim.min_position is not None and not lim.min_position <= x <= lim.max_position:
                return self._reject(f"joint '{name}': target {x:.4f} is outside "
                                    f"[{lim.min_position:.4f}, {lim.max_position:.4f}]")
        for what, s in (("velocity_scaling", msg.velocity_scaling),
                        ("acceleration_scaling", msg.acceleration_scaling)):
            problem = scaling_problem(what, s)
            if problem:
                return self._reject(problem)
        start, start_v, start_a = self._start_state()[:3]
        problem = self._omitted_moving(msg.joint_names, start_v, start_a)
        if problem:
            return self._reject(problem, INVALID_JOINTS)
        target = list(start)
        for name, x in zip(msg.joint_names, msg.positions):
            i = self.joints.index(name)
            # a continuous joint goes the short way: 3.0 -> -3.0 is +0.283 rad, not -6
            target[i] = start[i] + shortest_angle(start[i], x) if self.wrap[i] else x
        goal = Goal(goal_id=uuid.uuid4().hex[:12], joint_names=list(self.joints), first=None,
                    path_tol={}, goal_tol=dict(self.default_goal_tol),
                    goal_time=self.config.constraints.goal_time, target=target,
                    scaling=(msg.velocity_scaling, msg.acceleration_scaling))
        self._issue(goal)
        self.inbox.put(("goal", goal))
        return m.GoalReply(accepted=True, goal_id=goal.goal_id)

    @staticmethod
    def _join_args(stamp: float, wall: float) -> dict:
        """How a goal with header ``stamp`` joins at wall time ``wall``: its points due by
        then are passed over (:data:`DUE_AFTER`, :data:`JOIN_MIN`)."""
        if not stamp:
            return {"offset": 0.0}
        return {"offset": wall - stamp, "skip": DUE_AFTER, "join_min": JOIN_MIN}

    def _issue(self, goal: Goal) -> None:
        with self._issued_lock:
            self._issued[goal.goal_id] = None
            while len(self._issued) > MAX_ISSUED:
                self._issued.popitem(last=False)

    def cancel(self, goal_id: str) -> m.Ack:
        """Cancel ``goal_id`` (empty: the active goal). Only a goal this controller issued
        can be cancelled; any other id is refused and kept nowhere (every cancel of an
        unknown id, of any length, was once kept for ever)."""
        if len(goal_id) > MAX_GOAL_ID:
            return m.Ack(ok=False, reason=f"a goal id is at most {MAX_GOAL_ID} characters "
                                          f"(this one has {len(goal_id)})")
        goal = self.goal
        if goal_id and (goal is None or goal.goal_id != goal_id):
            if goal_id in self.results:
                return m.Ack(ok=False, reason=f"goal {goal_id} already ended "
                             f"({self.results[goal_id].status.value})")
            if goal_id not in self._issued:
                return m.Ack(ok=False, reason=f"no goal '{goal_id}' on controller "
                                              f"'{self.name}'")
            # it may still be in the inbox: cancel it there when it arrives
        self.inbox.put(("cancel", goal_id))
        return m.Ack(ok=True)

    def result_of(self, goal_id: str) -> m.TrajectoryResult | None:
        return self.results.get(goal_id)

    # the loop ---------------------------------------------------------------------------------
    def _start_state(self):
        """(positions, velocities, accelerations, wall time they are for) a new trajectory
        starts from: the last commanded state while moving (the snapshot the control loop
        left after its last cycle, consistent even when read from another thread), else
        the measured one at rest."""
        snap = self._snapshot
        if snap is not None and (snap[4] or self.config.open_loop_control):
            return list(snap[1]), list(snap[2]), list(snap[3]), snap[0], snap[5]
        n = len(self.joints)
        clock = snap[5] if snap is not None else None
        return list(self.actual), [0.0] * n, [0.0] * n, time.time() - self.dt, clock

    def _read(self, state: dict[str, float]) -> None:
        self.actual = [state[k] for k in self._pos_keys]
        self.actual_v = [state.get(k, 0.0) for k in self._vel_keys]

    def _finish(self, status: m.GoalStatus, code: int, text: str) -> Event:
        goal = self.goal
        self.goal = None
        result = m.TrajectoryResult(goal_id=goal.goal_id, status=status, error_code=code,
                                    error_string=text, stamp=time.time(),
                                    final_positions=list(self.actual))
        self.results[goal.goal_id] = result
        if len(self.results) > 200:
            self.results.pop(next(iter(self.results)))
        if status is not m.GoalStatus.SUCCEEDED:
            self._brake()
        return Event("result", result, self.name)

    def fail(self, reason: str) -> list[Event]:
        """The cycle raised (a defect: the manager catches it). The goal ends ABORTED with
        the reason and the controller brakes to rest within its limits; when braking is
        what raised, it holds its last command, which the RT driver's limiter reaches at
        rest within the joint limits."""
        events = []
        if self.goal is not None:
            events.append(self._finish(m.GoalStatus.ABORTED, -1, f"internal error: {reason}"))
        elif self.braking:
            self.braking = False
            self._otg_reset()
            n = len(self.joints)
            self.desired_v, self.desired_a = [0.0] * n, [0.0] * n
        return events

    def hold_command(self, command: dict[str, float]) -> None:
        """Its command without feedforward: the positions as last commanded, velocity and
        acceleration zero (on a deactivation or a crash: a position held with a velocity
        kept in the command makes the RT driver chase a stream that does not move)."""
        for k in self._vel_keys + self._acc_keys:
            if k in command:
                command[k] = 0.0

    def _brake(self) -> None:
        self.braking = True
        self._otg_reset()

    def _otg_reset(self) -> None:
        self._otg = None
        self._otg_clock = None

    def release(self) -> None:
        """Drop the ruckig objects (at shutdown). nanobind reports instances still alive when
        the interpreter exits ("nanobind: leaked 3 instances ... ruckig.Ruckig", about 20
        lines, seen in 2 of 15 shutdowns): they go before it does."""
        self._otg = None

    def _otg_step(self, target: list[float] | None, scaling=(1.0, 1.0),
                  now: float | None = None):
        """Ruckig's steps from the desired state up to ``now``: toward ``target`` (position
        control) or, with None, to rest (velocity control). As many steps of ``dt`` as the
        time since the last (at least one, at most OTG_CATCH_UP): a cycle that came late
        moves the positions as far as the time its command is stamped with (one step per
        late cycle made the stream slower than its own velocities, and the RT driver's
        limiter chased them: the arm swung by +-1 rad/s on a 1 rad move at 2 ms a cycle).
        Returns (p, v, a, finished)."""
        from ruckig import ControlInterface, InputParameter, OutputParameter, Ruckig

        n = len(self.joints)
        if self._otg is None:
            self._otg_clock = None  # a new motion: its first step is one
            otg = Ruckig(n, self.dt)
            inp, out = InputParameter(n), OutputParameter(n)
            lims = [self.limits[j] for j in self.joints]
            # 90% of the limits: the RT driver enforces the limits themselves and needs
            # headroom for the timing noise between the two processes
            inp.max_velocity = [lim.max_velocity * scaling[0] * MOTION_MARGIN for lim in lims]
            inp.max_acceleration = [lim.max_acceleration * scaling[1] * MOTION_MARGIN
                                    for lim in lims]
            inp.max_jerk = [lim.max_jerk * scaling[1] * MOTION_MARGIN for lim in lims]
            inp.current_position = list(self.desired)
            inp.current_velocity = [max(-v, min(v, x)) for v, x in
                                    zip(inp.max_velocity, self.desired_v)]
            inp.current_acceleration = [max(-a, min(a, x)) for a, x in
                                        zip(inp.max_acceleration, self.desired_a)]
            if target is None:
                inp.control_interface = ControlInterface.Velocity
                inp.target_velocity = [0.0] * n
                inp.target_acceleration = [0.0] * n
            else:
                inp.target_position = list(target)
                inp.target_velocity = [0.0] * n
                inp.target_acceleration = [0.0] * n
            self._otg = (otg, inp, out)
        otg, inp, out = self._otg
        steps = 1
        if now is not None:
            if self._otg_clock is None:
                self._otg_clock = now - self.dt
            steps = min(max(1, round((now - self._otg_clock) / self.dt)), OTG_CATCH_UP)
            self._otg_clock = max(self._otg_clock + steps * self.dt, now - self.dt)
        for _ in range(steps):
            try:
                finished = otg_update(otg, inp, out)  # every ruckig result mapped
            except OtgError as exc:
                raise TrajectoryError(str(exc), INVALID_GOAL) from None
            out.pass_to_input(inp)
            if finished:
                break
        self.otg_remaining = max(0.0, out.trajectory.duration - out.time)
        return list(out.new_position), list(out.new_velocity), list(out.new_acceleration), \
            finished

    def _take_inbox(self, now: float, events: list[Event]) -> None:
        while True:
            try:
                kind, item = self.inbox.get_nowait()
            except queue.Empty:
                return
            if kind == "cancel":
                goal_id = item
                if self.goal is not None and (not goal_id or goal_id == self.goal.goal_id):
                    events.append(self._finish(m.GoalStatus.CANCELED, SUCCESSFUL,
                                               "canceled"))
                elif goal_id and goal_id not in self.results:  # not taken yet (or gone)
                    self._cancelled_early[goal_id] = None
                    while len(self._cancelled_early) > MAX_ISSUED:
                        self._cancelled_early.popitem(last=False)
                continue
            goal: Goal = item
            if goal.goal_id in self._cancelled_early:
                del self._cancelled_early[goal.goal_id]
                self.goal = goal
                events.append(self._finish(m.GoalStatus.CANCELED, SUCCESSFUL, "canceled"))
                continue
            # the state to start from, taken before the old goal goes: a preempted motion
            # continues from where it is commanded to be, at its velocity
            start_p, start_v, start_a, start_wall, start_clock = self._start_state()
            problem = self._omitted_moving(goal.joint_names, start_v, start_a)
            if problem:  # (they began to move after its submit): it never starts
                result = m.TrajectoryResult(
                    goal_id=goal.goal_id, status=m.GoalStatus.ABORTED, error_code=INVALID_JOINTS,
                    error_string=problem, stamp=time.time(), final_positions=list(self.actual))
                self.results[goal.goal_id] = result
                events.append(Event("result", result, self.name))
                continue
            if self.goal is not None:
                old = self.goal
                self.goal = None
                result = m.TrajectoryResult(
                    goal_id=old.goal_id, status=m.GoalStatus.CANCELED, error_code=SUCCESSFUL,
                    error_string="preempted by a new goal", stamp=time.time(),
                    final_positions=list(self.actual))
                self.results[old.goal_id] = result
                events.append(Event("result", result, self.name))
            if goal.first is not None:
                index = [self.joints.index(n) for n in goal.joint_names]
                start = Point(0.0, tuple(start_p[i] for i in index),
                              tuple(start_v[i] for i in index),
                              tuple(start_a[i] for i in index))
                # the start may have moved since submit(): the turns to add to continuous
                # joints, against it again; and the trajectory's time 0 is when the start
                # state was commanded (last cycle), so this cycle already moves on. Both in
                # O(joints): a goal of 30,000 points took the loop 0.6 s to rebuild here.
                shift = [wrap_turns(start_p[i], goal.first[k]) if self.wrap[i] else 0.0
                         for k, i in enumerate(index)]
                goal.trajectory.join(start, shift=shift,
                                     **self._join_args(goal.stamp, start_wall))
            else:
                self.desired, self.desired_v, self.desired_a = start_p, start_v, start_a
                self._otg_reset()
            self.braking = False
            # time 0 is the cycle the start state was commanded in (the last one)
            goal.started = start_clock if start_clock is not None and \
                now - 0.1 < start_clock <= now else now - self.dt
            self.goal = goal
            self._next_feedback = now

    def update(self, now: float, state: dict[str, float], command: dict[str, float],
               accepting: tuple[bool, str]) -> list[Event]:
        """One control cycle: read the state, advance the goal, write the commands."""
        events: list[Event] = []
        self._read(state)
        was_ok = self.accepting[0]
        self.accepting = accepting
        if not accepting[0]:
            if self.goal is not None:
                events.append(self._finish(m.GoalStatus.ABORTED, -1,
                                           f"the robot stopped accepting commands: "
                                           f"{accepting[1]}"))
            # the driver holds the arm; follow where it really is, so that commands resume
            # from there
            self.desired = list(self.actual)
            self.desired_v = [0.0] * len(self.joints)
            self.desired_a = [0.0] * len(self.joints)
            self.braking = False
        elif not was_ok:
            self.desired = list(self.actual)
        self._take_inbox(now, events)
        goal = self.goal
        if goal is not None and accepting[0]:
            self._advance_goal(now, goal, events)
        elif self.braking:
            n = len(self.joints)
            try:
                p, v, a, done = self._otg_step(None, now=now)
            except TrajectoryError:
                p, v, a, done = list(self.desired), [0.0] * n, [0.0] * n, True
            self.desired, self.desired_v, self.desired_a = p, v, a
            if done:
                self.braking = False
                self.desired_v = [0.0] * len(self.joints)
                self.desired_a = [0.0] * len(self.joints)
        # the desired velocity and acceleration go along as feedforward when the hardware
        # offers those interfaces: the RT driver uses them to bring the command to its own
        # cycle time without the timing noise of differencing
        for k, x in zip(self._pos_keys, self.desired):
            command[k] = x
        for keys_, values in ((self._vel_keys, self.desired_v), (self._acc_keys, self.desired_a)):
            for k, x in zip(keys_, values):
                if k in command:
                    command[k] = x
        self._snapshot = (time.time(), list(self.desired), list(self.desired_v),
                          list(self.desired_a), self.goal is not None or self.braking, now)
        return events

    def _advance_goal(self, now: float, goal: Goal, events: list[Event]) -> None:
        t = now - goal.started
        if goal.trajectory is not None:
            traj = goal.trajectory
            p, v, a = traj.sample(t)
            for k, name in enumerate(goal.joint_names):
                i = self.joints.index(name)
                self.desired[i], self.desired_v[i], self.desired_a[i] = p[k], v[k], a[k]
            duration = traj.duration
            in_motion = t <= duration
        else:
            try:
                p, v, a, done = self._otg_step(goal.target, goal.scaling, now)
            except TrajectoryError as exc:
                events.append(self._finish(m.GoalStatus.ABORTED, INVALID_GOAL, str(exc)))
                return
            for i, name in enumerate(self.joints):
                lim = self.limits[name]
                if lim.min_position is not None and not \
                        lim.min_position - 1e-9 <= p[i] <= lim.max_position + 1e-9:
                    events.append(self._finish(
                        m.GoalStatus.ABORTED, INVALID_GOAL,
                        f"joint '{name}': the move would pass its position limit "
                        f"({p[i]:.4f}); stopped"))
                    return
            self.desired, self.desired_v, self.desired_a = p, v, a
            duration = t if not done else t - 1e-9
            in_motion = not done
        idx = [self.joints.index(n) for n in goal.joint_names]
        if not in_motion:
            # past the end the goal holds its last point at rest, exactly: a residue such as
            # -3e-17 rad/s (ruckig's, a spline's) kept the RT driver from ever seeing a
            # stationary command, so the arm dithered and could not be braked
            for i in idx:
                self.desired_v[i] = 0.0
                self.desired_a[i] = 0.0
        errors = [shortest_angle(self.actual[i], self.desired[i]) if self.wrap[i]
                  else self.desired[i] - self.actual[i] for i in idx]
        if in_motion:
            for k, name in enumerate(goal.joint_names):
                tol = goal.path_tol.get(name, 0.0)
                if tol > 0 and abs(errors[k]) > tol:
                    events.append(self._finish(
                        m.GoalStatus.ABORTED, PATH_TOLERANCE_VIOLATED,
                        f"joint '{name}' is {errors[k]:+.4f} rad off the path (tolerance "
                        f"{tol:g}) at t={t:.3f} s"))
                    return
        else:
            svt = self.config.constraints.stopped_velocity_tolerance
            within = all(goal.goal_tol.get(name, 0.0) <= 0 or
                         abs(errors[k]) <= goal.goal_tol[name]
                         for k, name in enumerate(goal.joint_names))
            stopped = svt <= 0 or all(abs(self.actual_v[i]) <= svt for i in idx)
            if within and stopped:
                events.append(self._finish(m.GoalStatus.SUCCEEDED, SUCCESSFUL, ""))
                return
            if goal.goal_time > 0 and t > duration + goal.goal_time:
                worst = max(range(len(idx)), key=lambda k: abs(errors[k]))
                events.append(self._finish(
                    m.GoalStatus.ABORTED, GOAL_TOLERANCE_VIOLATED,
                    f"joint '{goal.joint_names[worst]}' is {errors[worst]:+.4f} rad from the "
                    f"goal {goal.goal_time:g} s after the end"))
                return
        if now >= self._next_feedback:
            self._next_feedback = now + 1.0 / FEEDBACK_HZ
            events.append(Event("feedback", controller=self.name, message=m.TrajectoryFeedback(
                goal_id=goal.goal_id, stamp=time.time(), joint_names=list(goal.joint_names),
                desired=[self.desired[i] for i in idx], actual=[self.actual[i] for i in idx],
                error=errors, time_from_start=t,
                duration=goal.trajectory.duration if goal.trajectory else
                t + self.otg_remaining)))
