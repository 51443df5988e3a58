"""Timed action targets -> a jerk-limited trajectory for the joint trajectory controller.

A policy's actions are positions at times (30 Hz, say). Sent as they are, the controller
would pass through each with a jump in velocity; sent one chunk per goal, each goal would
stop at its end. So the stream is planned here, online with ruckig, every :data:`STEP` s:

- the reference is a cubic Hermite through the actions (central-difference velocities);
- each step ruckig plans to reach the reference :data:`LOOKAHEAD` s ahead exactly on time
  (``minimum_duration``): it tracks a smooth stream to within a fraction of a millirad and,
  when the stream jumps or the arm lags, catches up as fast as the limits allow;
- after the last action it comes to rest there, on time if it can: a stream that starves (a
  slow policy, a lost network) decelerates within the limits and holds at the last action;
- every sample is within :data:`MARGIN` of the velocity, acceleration and jerk limits, with
  positions, velocities and accelerations (quintic in the controller), so the controller's
  own checks accept it;
- the samples sit on one time grid: a new plan starts from a sample of the previous one, and
  the goal carries the wall time its times count from (its header stamp), so consecutive
  goals join without a seam.

Ruckig ignores position limits, so every sample is checked: a plan that would leave the
range stops there, braking (``truncated``).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

from plem_runtime.bus import messages as m
from plem_runtime.plan import JointPlan
from plem_runtime.rt.otg import OtgError, update as otg_update

STEP = 0.02  # s between trajectory points
LOOKAHEAD = 0.1  # s: the reference point each step aims at
MARGIN = 0.9  # of the velocity, acceleration and jerk limits
MAX_HORIZON = 10.0  # s: a plan that has not come to rest by then brakes


@dataclass
class StreamPlan:
    t0: float  # wall time of time_from_start 0
    samples: list  # [(s from t0, positions, velocities, accelerations)], the first at 0
    truncated: bool = False

    @property
    def end(self) -> float:
        """Wall time the stream comes to rest."""
        return self.t0 + self.samples[-1][0]

    @property
    def points(self) -> list[m.TrajectoryPoint]:
        return [m.TrajectoryPoint(positions=list(p), velocities=list(v),
                                  accelerations=list(a), time_from_start=t)
                for t, p, v, a in self.samples[1:]]

    def grid_time(self, not_before: float) -> float:
        """The first sample time (wall) at or after ``not_before`` (the plan's end at most)."""
        k = max(0, int((not_before - self.t0) / STEP - 1e-9) + 1) if not_before > self.t0 \
            else 0
        return min(self.t0 + k * STEP, self.end)

    def state_at(self, t: float):
        """(positions, velocities, accelerations) commanded at wall time ``t``: a sample
        time gives that sample exactly, between samples a cubic Hermite (positions) and
        linear (velocities, accelerations) blend; before the start the start, after the
        end the resting end."""
        rel = t - self.t0
        times = [s[0] for s in self.samples]
        k = max(0, bisect.bisect_right(times, rel + 1e-9) - 1)
        tk, p, v, a = self.samples[k]
        if k + 1 >= len(self.samples) or rel <= tk + 1e-9:
            return list(p), list(v), list(a)
        t1, p1, v1, a1 = self.samples[k + 1]
        h = t1 - tk
        u = (rel - tk) / h
        h00, h10 = 2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u
        h01, h11 = -2 * u ** 3 + 3 * u ** 2, u ** 3 - u ** 2
        pos = [h00 * x0 + h10 * h * w0 + h01 * x1 + h11 * h * w1
               for x0, w0, x1, w1 in zip(p, v, p1, v1)]
        return (pos, [x + u * (y - x) for x, y in zip(v, v1)],
                [x + u * (y - x) for x, y in zip(a, a1)])


class Streamer:
    def __init__(self, joints: list[JointPlan], *, step: float = STEP,
                 lookahead: float = LOOKAHEAD, margin: float = MARGIN) -> None:
        self.joints = list(joints)
        self.n = len(joints)
        self.step = step
        self.lookahead = lookahead
        self.vmax = [j.max_velocity * margin for j in joints]
        self.amax = [j.max_acceleration * margin for j in joints]
        self.jmax = [j.max_jerk * margin for j in joints]
        from ruckig import Synchronization

        self.synchronization = Synchronization.Time

    def _reference(self, knots_t, knots_q, knots_v, t):
        """Position and velocity of the reference at wall time t: a cubic Hermite through
        the actions with central-difference velocities (continuous in velocity, so ruckig's
        target moves smoothly)."""
        if t >= knots_t[-1]:
            return list(knots_q[-1]), [0.0] * self.n
        k = max(0, bisect.bisect_right(knots_t, t) - 1)
        t0, t1 = knots_t[k], knots_t[k + 1]
        h = t1 - t0
        u = (t - t0) / h
        q0, q1, v0, v1 = knots_q[k], knots_q[k + 1], knots_v[k], knots_v[k + 1]
        h00, h10 = 2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u
        h01, h11 = -2 * u ** 3 + 3 * u ** 2, u ** 3 - u ** 2
        d00, d10 = (6 * u ** 2 - 6 * u) / h, 3 * u ** 2 - 4 * u + 1
        d01, d11 = (-6 * u ** 2 + 6 * u) / h, 3 * u ** 2 - 2 * u
        pos = [h00 * a + h10 * h * c + h01 * b + h11 * h * d
               for a, b, c, d in zip(q0, q1, v0, v1)]
        vel = [d00 * a + d10 * c + d01 * b + d11 * d for a, b, c, d in zip(q0, q1, v0, v1)]
        return pos, [max(-vm, min(vm, x)) for vm, x in zip(self.vmax, vel)]

    @staticmethod
    def _knot_velocities(knots_t, knots_q):
        """Central differences inside, the start's velocity first, rest at the last."""
        out = []
        last = len(knots_t) - 1
        for i in range(len(knots_t)):
            if i == last:
                out.append([0.0] * len(knots_q[0]))
                continue
            a, b = max(i - 1, 0), i + 1
            out.append([(y - x) / (knots_t[b] - knots_t[a])
                        for x, y in zip(knots_q[a], knots_q[b])])
        return out

    def plan(self, t0: float, start, actions: list[tuple[float, list[float]]]) -> StreamPlan:
        """Plan from ``start`` = (p, v, a) at wall time ``t0`` through ``actions`` = [(wall
        time, positions)] in time order, ending at rest at the last one."""
        from ruckig import InputParameter, OutputParameter, Ruckig

        p0, v0, a0 = (list(map(float, x)) for x in start)
        v0 = [max(-vm, min(vm, x)) for vm, x in zip(self.vmax, v0)]
        a0 = [max(-am, min(am, x)) for am, x in zip(self.amax, a0)]
        plan = StreamPlan(t0=t0, samples=[(0.0, p0, v0, a0)])
        actions = [(t, list(q)) for t, q in actions if t > t0 + 1e-6]
        knots_t = [t0] + [t for t, _ in actions]
        knots_q = [p0] + [q for _, q in actions]
        knots_v = self._knot_velocities(knots_t, knots_q)
        knots_v[0] = v0
        t_end = knots_t[-1]
        otg = Ruckig(self.n, self.step)
        inp, out = InputParameter(self.n), OutputParameter(self.n)
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = self.vmax, self.amax, self.jmax
        inp.synchronization = self.synchronization
        inp.current_position, inp.current_velocity, inp.current_acceleration = p0, v0, a0
        t = t0
        while True:
            aim = t + self.lookahead
            if aim < t_end:
                q_ref, v_ref = self._reference(knots_t, knots_q, knots_v, aim)
                inp.minimum_duration = self.lookahead
            else:  # come to rest at the last action, at its time if the limits allow
                q_ref, v_ref = list(knots_q[-1]), [0.0] * self.n
                inp.minimum_duration = max(t_end - t, 0.0)
            inp.target_position = q_ref
            inp.target_velocity = v_ref
            inp.target_acceleration = [0.0] * self.n
            try:
                finished = otg_update(otg, inp, out)  # every ruckig result mapped
            except OtgError:
                finished = None
            if finished is None or not self._inside(out.new_position):
                plan.truncated = True
                self._brake(plan, t)
                return plan
            t += self.step
            plan.samples.append((t - t0, list(out.new_position), list(out.new_velocity),
                                 list(out.new_acceleration)))
            out.pass_to_input(inp)
            if finished and aim >= t_end:
                break
            if t - t0 > MAX_HORIZON:
                plan.truncated = True
                self._brake(plan, t)
                return plan
        rel, p, _, _ = plan.samples[-1]
        plan.samples[-1] = (rel, p, [0.0] * self.n, [0.0] * self.n)
        return plan

    def _brake(self, plan: StreamPlan, t: float) -> None:
        """Come to rest from the last sample as fast as the limits allow (ruckig failing
        here ends the plan where it is: the controller and the RT driver's limiter bring the
        arm to rest from there within the limits)."""
        from ruckig import ControlInterface, InputParameter, OutputParameter, Ruckig

        otg = Ruckig(self.n, self.step)
        inp, out = InputParameter(self.n), OutputParameter(self.n)
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = self.vmax, self.amax, self.jmax
        inp.control_interface = ControlInterface.Velocity
        _, p, v, a = plan.samples[-1]
        inp.current_position, inp.current_velocity, inp.current_acceleration = p, v, a
        inp.target_velocity = [0.0] * self.n
        inp.target_acceleration = [0.0] * self.n
        rel = plan.samples[-1][0]
        for _ in range(int(MAX_HORIZON / self.step)):
            if all(abs(x) < 1e-9 for x in inp.current_velocity) and \
                    all(abs(x) < 1e-9 for x in inp.current_acceleration):
                break
            try:
                finished = otg_update(otg, inp, out)
            except OtgError:
                plan.truncated = True
                break
            rel += self.step
            plan.samples.append((rel, list(out.new_position), list(out.new_velocity),
                                 list(out.new_acceleration)))
            out.pass_to_input(inp)
            if finished:
                break
        if len(plan.samples) == 1:  # already at rest: one short hold point
            plan.samples.append((self.step, list(p), [0.0] * self.n, [0.0] * self.n))
        rel, p, _, _ = plan.samples[-1]
        plan.samples[-1] = (rel, p, [0.0] * self.n, [0.0] * self.n)

    def _inside(self, positions) -> bool:
        for joint, x in zip(self.joints, positions):
            if joint.min_position is not None and not \
                    joint.min_position - 1e-9 <= x <= joint.max_position + 1e-9:
                return False
        return True
