"""The safety filter between a policy and the arm: whatever the policy says.

Checks, in order, for an action chunk answering an observation:

- the chunk: joint names match this robot's (any order: it is reordered), at most
  :data:`MAX_ACTIONS` actions, every row has one value per joint, dt is a positive finite number, the robot is in TRAJECTORY mode and
  accepting commands, and the observation it answers is at most ``max_staleness`` old
  (the observation the runner sent, by its own stamp; the stamp the policy returns only
  when it is older);
- every action in turn: finite values, within the position limits, the step from the
  previous action (the observed state for the first) within the velocity limits, and the
  change of step within the acceleration limits; the first target at most
  ``max_relative_target`` from the current state.

The step reference is the state the arm is commanded to be in one action before the chunk's
first (the stream already running), or the observed state when nothing is streaming: a
chunk is checked as the continuation it will be, not against a measurement that lags the
command by the control loop's delay.

A chunk-level failure rejects every action of the chunk. An action that fails truncates the
chunk there: the actions before it go on, it is counted under its reason and those after it
under ``truncated`` (a later action cannot be trusted to join an earlier one it skipped).
The accepted actions' positions are never modified, only cut.

A late chunk is re-timed, not rejected. When the first action cannot be reached from the
step reference at the chunk's own dt (the machine was busy: the inference, the goal or the
stream came late, and a policy that keeps time by the wall clock, such as a replay, has
moved on), that join is not the policy's fault. The chunk keeps its positions and its
spacing, and is delayed by what reaching its first action within the limits takes
(time-optimal, ruckig, at the streamer's margin: ``FilterResult.delay``); the runner then
joins it to the stream at the reference time. So a slow cycle costs smoothness, not the
run. Only the join is re-timed: a step *inside* a chunk beyond the limits is still the
policy asking for it, and truncates. ``max_relative_target`` (where it would start) and
``max_staleness`` (how old the observation is) still reject: they are about where the arm
is, not when.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from plem_runtime.ai.streamer import MARGIN
from plem_runtime.bus import messages as m
from plem_runtime.plan import JointPlan
from plem_runtime.rt.otg import OtgError, calculate as otg_calculate

#: actions one chunk may hold (ACT's chunks are 100, pi0's 50; 1000 is 33 s at 30 Hz): a
#: hostile policy's chunk of a million actions was checked, merged and planned row by row
MAX_ACTIONS = 1000

REASONS = ("joint_names", "size", "bad_dt", "mode", "stale", "not_finite", "position_limit",
           "velocity_limit", "acceleration_limit", "max_relative_target", "truncated",
           "empty")


@dataclass
class FilterResult:
    times: list[float] = field(default_factory=list)  # wall time each accepted action is for
    positions: list[list[float]] = field(default_factory=list)  # robot joint order
    rejected: dict[str, int] = field(default_factory=dict)
    reason: str = ""  # the first failure ("" when every action passed)
    detail: str = ""
    delay: float = 0.0  # s every action was moved later by (a late chunk, re-timed)

    def reject(self, reason: str, count: int, detail: str = "") -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + max(count, 0)
        if not self.reason:
            self.reason, self.detail = reason, detail


class SafetyFilter:
    def __init__(self, joints: list[JointPlan], *, max_relative_target: float | None = 0.25,
                 max_staleness: float = 0.5, margin: float = MARGIN) -> None:
        self.joints = list(joints)
        self.names = [j.name for j in joints]
        self.max_relative_target = max_relative_target
        self.max_staleness = max_staleness
        # the join is planned within the streamer's limits (it is the streamer that runs it)
        self.vmax = [j.max_velocity * margin for j in joints]
        self.amax = [j.max_acceleration * margin for j in joints]
        self.jmax = [j.max_jerk * margin for j in joints]

    def check(self, chunk: m.ActionChunk, *, now: float, mode: m.RobotMode | str,
              accepting: bool, reference_positions: list[float],
              reference_velocities: list[float], current_positions: list[float],
              observation_stamp: float) -> FilterResult:
        """Filter ``chunk``. ``reference_*``: the state one action before the first (the
        step reference); ``current_positions``: the state now (``max_relative_target``);
        ``observation_stamp``: the stamp of the observation the chunk was asked for, as
        the runner sent it. The chunk's own ``observation_stamp`` is the policy's word: a
        remote policy that stamped its chunk fresh defeated ``max_staleness``. So the age
        is the sent observation's, or the chunk's when it claims an older one (a policy may
        make the check stricter, never looser), and the actions' times are always counted
        from the sent observation."""
        res = FilterResult()
        n_actions = len(chunk.positions)
        if n_actions == 0:
            res.reject("empty", 1, "the chunk has no actions")
            return res
        if sorted(chunk.joint_names) != sorted(self.names) or \
                len(set(chunk.joint_names)) != len(chunk.joint_names):
            res.reject("joint_names", n_actions,
                       f"the chunk names {chunk.joint_names}, the robot has {self.names}")
            return res
        if n_actions > MAX_ACTIONS:
            res.reject("size", n_actions, f"the chunk has {n_actions} actions (at most "
                                          f"{MAX_ACTIONS})")
            return res
        dof = len(self.names)
        bad_rows = [k for k, row in enumerate(chunk.positions) if len(row) != dof]
        if bad_rows:
            res.reject("size", n_actions, f"action {bad_rows[0]} has "
                       f"{len(chunk.positions[bad_rows[0]])} values for {dof} joints")
            return res
        dt = chunk.dt
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            res.reject("bad_dt", n_actions, f"dt is {dt}")
            return res
        mode_value = mode.value if isinstance(mode, m.RobotMode) else str(mode)
        if mode_value != m.RobotMode.TRAJECTORY.value or not accepting:
            res.reject("mode", n_actions, f"the robot is in {mode_value}"
                       f"{'' if accepting else ', not accepting commands'}")
            return res
        claimed = chunk.observation_stamp
        age = now - (claimed if isinstance(claimed, (int, float)) and
                     not claimed >= observation_stamp else observation_stamp)
        if not math.isfinite(age) or age > self.max_staleness:
            res.reject("stale", n_actions, f"it answers an observation {age:.3f} s old "
                       f"(max_staleness {self.max_staleness:g} s)")
            return res
        order = [chunk.joint_names.index(name) for name in self.names]
        rows = [[raw[i] for i in order] for raw in chunk.positions]
        prev = list(reference_positions)
        prev_v = list(reference_velocities)
        late, arrival = False, []
        if self._late(rows, prev, prev_v, dt):
            # reach the first action within the limits, then go on at the chunk's pace (or,
            # when meeting its pace would swing back or overshoot, from rest there: the steps
            # after it are then checked from rest, and a chunk that asks for full speed where
            # the arm stands is still truncated)
            join = self.join(prev, prev_v, rows[0], rows[1] if len(rows) > 1 else rows[0],
                             dt)
            if join is not None:
                late, res.delay, arrival = True, max(0.0, join[0] - dt), join[1]
        for k, q in enumerate(rows):
            joined = late and k == 0
            why = self._action_problem(k, q, prev, prev_v, dt, current_positions,
                                       steps=not joined)
            if joined:  # the velocity it arrives at: the chunk's own, or at rest
                v = arrival
            else:
                v = [(a - b) / dt for a, b in zip(q, prev)]
            if why is not None:
                reason, detail = why
                res.reject(reason, 1, f"action {k}: {detail}")
                res.reject("truncated", n_actions - k - 1)
                break
            res.times.append(observation_stamp + (k + 1) * dt + res.delay)
            res.positions.append(q)
            prev, prev_v = q, v
        return res

    def _late(self, rows, ref, ref_v, dt: float) -> bool:
        """Whether the steps that involve the reference (to the first action, and the
        change of speed into the second) exceed the limits: a join the stream cannot make
        at the chunk's own dt."""
        v0 = [(a - b) / dt for a, b in zip(rows[0], ref)]
        accels = [[(a - b) / dt for a, b in zip(v0, ref_v)]]
        if len(rows) > 1:
            v1 = [(a - b) / dt for a, b in zip(rows[1], rows[0])]
            accels.append([(a - b) / dt for a, b in zip(v1, v0)])
        for j, joint in enumerate(self.joints):
            if not all(isinstance(x[j], (int, float)) and math.isfinite(x[j])
                       for x in rows[:2]):
                return False  # not_finite is the policy's fault, and says so
            if abs(v0[j]) > joint.max_velocity or \
                    any(abs(a[j]) > joint.max_acceleration for a in accels):
                return True
        return False

    def join(self, p, v, q, q_next, dt: float) -> tuple[float, list[float]] | None:
        """The shortest straight join from the state (p, v) (at rest in acceleration) to the
        action ``q`` within the velocity, acceleration and jerk limits times ``margin``: its
        duration (s) and the velocity it arrives at. It arrives at the chunk's own velocity
        toward ``q_next`` when that motion stays within the span from ``p`` to ``q``
        (widened by where the current speed alone carries the arm, and 1 mrad), else at
        rest; None when neither can be planned."""
        from ruckig import InputParameter, Ruckig, Trajectory

        n = len(self.joints)
        vmax, amax, jmax = self.vmax, self.amax, self.jmax
        inp = InputParameter(n)
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = vmax, amax, jmax
        inp.current_position = [float(x) for x in p]
        inp.current_velocity = [max(-m_, min(m_, float(x))) for m_, x in zip(vmax, v)]
        inp.current_acceleration = [0.0] * n
        inp.target_position = [float(x) for x in q]
        inp.target_acceleration = [0.0] * n
        own = [max(-m_, min(m_, (b - a) / dt)) for m_, a, b in zip(vmax, q, q_next)]
        for arrive in (own, [0.0] * n):
            inp.target_velocity = arrive
            trajectory = Trajectory(n)
            try:
                otg_calculate(Ruckig(n), inp, trajectory)  # every ruckig result mapped
            except OtgError:
                continue
            straight = True
            for e, a, b, w, am, jm in zip(trajectory.position_extrema, inp.current_position,
                                          inp.target_position, inp.current_velocity, amax,
                                          jmax):
                # where the current speed alone carries it (with the jerk-limited ramp)
                brake = w * abs(w) / (2 * am) + w * am / jm
                lo = min(a, b, a + brake) - 1e-3
                hi = max(a, b, a + brake) + 1e-3
                if e.min < lo or e.max > hi:
                    straight = False
                    break
            if straight:
                return float(trajectory.duration), list(arrive)
        return None

    def _action_problem(self, k, q, prev, prev_v, dt, current, steps: bool = True):
        for j, (x, joint) in enumerate(zip(q, self.joints)):
            if not isinstance(x, (int, float)) or not math.isfinite(x):
                return "not_finite", f"joint '{joint.name}' is {x}"
        for j, (x, joint) in enumerate(zip(q, self.joints)):
            if joint.min_position is not None and \
                    not joint.min_position <= x <= joint.max_position:
                return "position_limit", (f"joint '{joint.name}' {x:.4f} is outside "
                                          f"[{joint.min_position:.4f}, "
                                          f"{joint.max_position:.4f}]")
        if k == 0 and self.max_relative_target is not None:
            for x, c, joint in zip(q, current, self.joints):
                if abs(x - c) > self.max_relative_target:
                    return "max_relative_target", (
                        f"joint '{joint.name}' would start {x - c:+.4f} from where it is "
                        f"(max_relative_target {self.max_relative_target:g})")
        if not steps:
            return None
        for x, p, pv, joint in zip(q, prev, prev_v, self.joints):
            v = (x - p) / dt
            if abs(v) > joint.max_velocity:
                return "velocity_limit", (f"joint '{joint.name}' steps at {abs(v):.3f} "
                                          f"(limit {joint.max_velocity:.3f})")
            a = (v - pv) / dt
            if abs(a) > joint.max_acceleration:
                return "acceleration_limit", (f"joint '{joint.name}' changes speed at "
                                              f"{abs(a):.3f} (limit "
                                              f"{joint.max_acceleration:.3f})")
        return None
