"""The safety filter between a policy and the arm: whatever the policy says.

Checks, in order, for an action chunk answering an observation:

- the chunk: joint names match this robot's (any order: it is reordered), every row has one
  value per joint, dt is a positive finite number, the robot is in TRAJECTORY mode and
  accepting commands, and the observation it answers is at most ``max_staleness`` old;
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
The accepted actions are never modified, only cut.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from plem_runtime.bus import messages as m
from plem_runtime.plan import JointPlan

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

    def reject(self, reason: str, count: int, detail: str = "") -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + max(count, 0)
        if not self.reason:
            self.reason, self.detail = reason, detail


class SafetyFilter:
    def __init__(self, joints: list[JointPlan], *, max_relative_target: float | None = 0.25,
                 max_staleness: float = 0.5) -> None:
        self.joints = list(joints)
        self.names = [j.name for j in joints]
        self.max_relative_target = max_relative_target
        self.max_staleness = max_staleness

    def check(self, chunk: m.ActionChunk, *, now: float, mode: m.RobotMode | str,
              accepting: bool, reference_positions: list[float],
              reference_velocities: list[float], current_positions: list[float]
              ) -> FilterResult:
        """Filter ``chunk``. ``reference_*``: the state one action before the first (the
        step reference); ``current_positions``: the state now (``max_relative_target``)."""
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
        age = now - chunk.observation_stamp
        if not math.isfinite(age) or age > self.max_staleness:
            res.reject("stale", n_actions, f"it answers an observation {age:.3f} s old "
                       f"(max_staleness {self.max_staleness:g} s)")
            return res
        order = [chunk.joint_names.index(name) for name in self.names]
        prev = list(reference_positions)
        prev_v = list(reference_velocities)
        for k, raw in enumerate(chunk.positions):
            q = [raw[i] for i in order]
            why = self._action_problem(k, q, prev, prev_v, dt, current_positions)
            if why is not None:
                reason, detail = why
                res.reject(reason, 1, f"action {k}: {detail}")
                res.reject("truncated", n_actions - k - 1)
                break
            v = [(a - b) / dt for a, b in zip(q, prev)]
            res.times.append(chunk.observation_stamp + (k + 1) * dt)
            res.positions.append(q)
            prev, prev_v = q, v
        return res

    def _action_problem(self, k, q, prev, prev_v, dt, current):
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
