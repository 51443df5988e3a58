"""Joint trajectories: interpolation between points and the checks a goal must pass.

Interpolation per segment and joint, as ros2_controllers' joint trajectory controller:

- quintic when the points give positions, velocities and accelerations;
- cubic when they give positions and velocities;
- positions only: cubic, with velocities estimated at the interior points (the mean of the
  neighbouring slopes when they agree in sign, else 0; 0 at both ends). ros2_controllers
  interpolates positions-only linearly, which jumps in velocity at every point; the RT driver
  would then have to limit those jumps, so this runtime smooths them instead.

The first segment runs from the state the trajectory starts at (the current state) to the
first point. :func:`validate` checks what a goal must satisfy before it is accepted and names
the point and the joint that fail.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from plem_runtime.plan import JointPlan


@dataclass(frozen=True)
class Point:
    time: float  # s from the trajectory's start
    positions: tuple[float, ...]
    velocities: tuple[float, ...] | None = None
    accelerations: tuple[float, ...] | None = None


def shortest_angle(a: float, b: float) -> float:
    """The angle from ``a`` to ``b`` the short way, in [-pi, pi) (angles'
    shortest_angular_distance, as ros2_controllers uses for continuous joints)."""
    return (b - a + math.pi) % (2 * math.pi) - math.pi


def wrap_points(points: list[Point], start: Sequence[float], wrap: Sequence[bool]
                ) -> list[Point]:
    """``points`` with each continuous joint (``wrap``) shifted by a whole number of turns so
    that the first point is within half a turn of ``start``: the trajectory then goes the
    short way, and stays in the hardware's (unwrapped) frame, so the command never jumps by
    a turn. The points after the first keep their own differences, as ros2_controllers'
    wraparound does for the segment into the first point."""
    if not points or not any(wrap):
        return points
    first = points[0].positions
    turn = 2 * math.pi
    shift = [round((start[i] + shortest_angle(start[i], first[i]) - first[i]) / turn) * turn
             if w else 0.0 for i, w in enumerate(wrap)]
    if not any(shift):
        return points
    return [Point(p.time, tuple(x + d for x, d in zip(p.positions, shift)), p.velocities,
                  p.accelerations) for p in points]


class TrajectoryError(ValueError):
    """A trajectory that cannot be accepted; ``code`` is a FollowJointTrajectory error code."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


# FollowJointTrajectory result codes (control_msgs)
SUCCESSFUL = 0
INVALID_GOAL = -1
INVALID_JOINTS = -2
OLD_HEADER_TIMESTAMP = -3
PATH_TOLERANCE_VIOLATED = -4
GOAL_TOLERANCE_VIOLATED = -5

#: How far the joining segment of a goal (the current state to its first point) may exceed
#: the acceleration limit before the goal is refused: 5 %, for the arrival jitter of streamed
#: goals (seen: 5.260 against 5.236 rad/s^2, 0.5 % over). The RT driver enforces the limit.
JOIN_SLACK = 1.05


def _quintic(p0, v0, a0, p1, v1, a1, T):
    """Coefficients c0..c5 of p(t) on [0, T]."""
    T2, T3, T4, T5 = T * T, T ** 3, T ** 4, T ** 5
    c3 = (20 * (p1 - p0) - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T2) / (2 * T3)
    c4 = (30 * (p0 - p1) + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T2) / (2 * T4)
    c5 = (12 * (p1 - p0) - 6 * (v1 + v0) * T - (a0 - a1) * T2) / (2 * T5)
    return (p0, v0, a0 / 2, c3, c4, c5)


def _cubic(p0, v0, p1, v1, T):
    T2, T3 = T * T, T ** 3
    c2 = (3 * (p1 - p0) - (2 * v0 + v1) * T) / T2
    c3 = (2 * (p0 - p1) + (v0 + v1) * T) / T3
    return (p0, v0, c2, c3, 0.0, 0.0)


def _estimate_velocities(times, positions):
    """Monotone-preserving velocity estimates at the points (0 at both ends)."""
    n = len(times)
    out = [0.0] * n
    for k in range(1, n - 1):
        s0 = (positions[k] - positions[k - 1]) / (times[k] - times[k - 1])
        s1 = (positions[k + 1] - positions[k]) / (times[k + 1] - times[k])
        out[k] = (s0 + s1) / 2 if s0 * s1 > 0 else 0.0
    return out


class Trajectory:
    """A trajectory sampled in time: ``sample(t)`` gives positions, velocities and
    accelerations for every joint at ``t`` s after the start (held after the end)."""

    def __init__(self, start: Point, points: Sequence[Point]) -> None:
        self.points = [start, *points]
        self.dof = len(start.positions)
        self.times = [p.time for p in self.points]
        self.kind = "quintic" if all(p.accelerations is not None for p in points) else \
            "cubic" if all(p.velocities is not None for p in points) else "cubic-estimated"
        n = len(self.points)
        vel = []
        for j in range(self.dof):
            if self.kind == "cubic-estimated":
                est = _estimate_velocities(self.times, [p.positions[j] for p in self.points])
                est[0] = start.velocities[j] if start.velocities else 0.0
                vel.append(est)
            else:
                vel.append([(p.velocities[j] if p.velocities else 0.0) for p in self.points])
        self.coeffs: list[list[tuple]] = []  # [segment][joint]
        for k in range(n - 1):
            a, b = self.points[k], self.points[k + 1]
            T = b.time - a.time
            row = []
            for j in range(self.dof):
                if self.kind == "quintic":
                    a0 = a.accelerations[j] if a.accelerations else 0.0
                    row.append(_quintic(a.positions[j], vel[j][k], a0, b.positions[j],
                                        vel[j][k + 1], b.accelerations[j], T))
                else:
                    row.append(_cubic(a.positions[j], vel[j][k], b.positions[j],
                                      vel[j][k + 1], T))
            self.coeffs.append(row)
        self.end_velocities = [vel[j][-1] for j in range(self.dof)]

    @property
    def duration(self) -> float:
        return self.times[-1]

    def sample(self, t: float):
        """(positions, velocities, accelerations) at time t (clamped to [0, duration])."""
        if t >= self.times[-1] or len(self.times) == 1:
            last = self.points[-1]
            acc = list(last.accelerations) if last.accelerations else [0.0] * self.dof
            if t > self.times[-1]:
                return list(last.positions), [0.0] * self.dof, [0.0] * self.dof
            return list(last.positions), list(self.end_velocities), acc
        if t < 0:
            t = 0.0
        k = max(0, bisect.bisect_right(self.times, t) - 1)
        tau = t - self.times[k]
        pos, vel, acc = [], [], []
        for c0, c1, c2, c3, c4, c5 in self.coeffs[k]:
            pos.append(c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5)))))
            vel.append(c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5))))
            acc.append(2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5)))
        return pos, vel, acc


#: How a refusal names the joining segment (the current state to a goal's first point): a
#: streaming client tells "came too late to join" from "wrong" by it.
JOIN_SEGMENT = "the current state to point 0"

#: s: the longest a trajectory (and a goal's time tolerance, or how far ahead its header
#: stamp may lie) can be. A day: longer is a unit mistake, and 1e308 overflowed the
#: interpolation (OverflowError, a traceback in the controller manager).
MAX_DURATION = 86400.0


#: The smallest velocity or acceleration scaling factor a move may ask for: 1 %, a teach
#: pendant's slowest override. Ruckig plans no trajectory longer than about 7600 s, which a
#: 6 rad move reaches at 0.03 %; 1e-5 passed the old (0, 1] check and crashed the controller
#: manager (ruckig's -101, which its Python enum lacks, raised ValueError).
MIN_SCALING = 0.01


def scaling_problem(what: str, value) -> str | None:
    """Why ``value`` is not a usable scaling factor, or None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not math.isfinite(value) or not MIN_SCALING <= value <= 1:
        return f"{what} is {value!r}: a factor in [{MIN_SCALING:g}, 1] (the slowest move " \
               f"is {MIN_SCALING:.0%} of the joint limits)"
    return None


def duration_problem(what: str, value, allow_zero: bool = True) -> str | None:
    """Why ``value`` is not a usable duration in seconds, or None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not math.isfinite(value) or not (0 <= value <= MAX_DURATION) or \
            (value == 0 and not allow_zero):
        return f"{what} is {value!r}: a duration in s within [0, {MAX_DURATION:g}]"
    return None


def validate(joint_names: Sequence[str], points: Sequence[Point], known: dict[str, JointPlan],
             start_positions: Sequence[float], *, allow_nonzero_end_velocity: bool,
             start_velocities: Sequence[float] | None = None,
             start_accelerations: Sequence[float] | None = None,
             samples_per_segment: int = 40) -> Trajectory:
    """Check a trajectory for ``joint_names`` against the joints' limits and build it,
    starting from the given state (the current one). Raises TrajectoryError naming the point
    and joint that fail."""
    if not joint_names:
        raise TrajectoryError("the trajectory names no joints", INVALID_JOINTS)
    if len(set(joint_names)) != len(joint_names):
        raise TrajectoryError("a joint is named twice in joint_names", INVALID_JOINTS)
    for name in joint_names:
        if name not in known:
            raise TrajectoryError(f"unknown joint '{name}' (this controller has "
                                  f"{', '.join(known)})", INVALID_JOINTS)
    if not points:
        raise TrajectoryError("the trajectory has no points", INVALID_GOAL)
    n = len(joint_names)
    last = 0.0
    for k, p in enumerate(points):
        for field, values in (("positions", p.positions), ("velocities", p.velocities),
                              ("accelerations", p.accelerations)):
            if values is None:
                continue
            if len(values) != n:
                raise TrajectoryError(f"point {k}: {len(values)} {field} for {n} joints",
                                      INVALID_GOAL)
            for j, x in enumerate(values):
                if not math.isfinite(x):
                    raise TrajectoryError(f"point {k}, joint '{joint_names[j]}': {field} is "
                                          f"{x}", INVALID_GOAL)
        if p.accelerations is not None and p.velocities is None:
            raise TrajectoryError(f"point {k}: accelerations without velocities",
                                  INVALID_GOAL)
        if not math.isfinite(p.time) or not 0 <= p.time <= MAX_DURATION:
            raise TrajectoryError(f"point {k}: time_from_start {p.time} s is outside [0, "
                                  f"{MAX_DURATION:g}] s", INVALID_GOAL)
        if k > 0 and p.time <= last:
            raise TrajectoryError(f"point {k}: time_from_start {p.time} s does not increase "
                                  f"strictly (previous {last} s)", INVALID_GOAL)
        last = p.time
    kinds = {(p.velocities is not None, p.accelerations is not None) for p in points}
    if len(kinds) > 1:
        raise TrajectoryError("points mix positions-only, velocities and accelerations",
                              INVALID_GOAL)
    for k, p in enumerate(points):
        for j, x in enumerate(p.positions):
            lim = known[joint_names[j]]
            if lim.min_position is not None and not lim.min_position <= x <= lim.max_position:
                raise TrajectoryError(
                    f"point {k}, joint '{joint_names[j]}': position {x:.4f} is outside "
                    f"[{lim.min_position:.4f}, {lim.max_position:.4f}]", INVALID_GOAL)
    if not allow_nonzero_end_velocity and points[-1].velocities is not None and \
            any(abs(v) > 1e-9 for v in points[-1].velocities):
        raise TrajectoryError("the last point has a nonzero velocity "
                              "(allow_nonzero_velocity_at_trajectory_end is false)",
                              INVALID_GOAL)
    if points[0].time == 0:
        for j, (x, s) in enumerate(zip(points[0].positions, start_positions)):
            if abs(x - s) > 1e-3:
                raise TrajectoryError(
                    f"point 0 is at time 0 but joint '{joint_names[j]}' is {x - s:+.4f} rad "
                    "from the current position: give it a time_from_start > 0", INVALID_GOAL)
        points = points[1:] or points
    zeros = tuple(0.0 for _ in start_positions)
    start = Point(0.0, tuple(start_positions),
                  tuple(start_velocities) if start_velocities is not None else zeros,
                  tuple(start_accelerations) if start_accelerations is not None else zeros)
    traj = Trajectory(start, [p for p in points if p.time > 0] or list(points))
    # every segment within the velocity and acceleration limits, sampled (vectorised: a
    # streamed goal of 50 points is checked in well under a millisecond)
    _check_sampled(traj, joint_names, known, samples_per_segment)
    return traj


def _check_sampled(traj: Trajectory, joint_names: Sequence[str], known: dict[str, JointPlan],
                   samples: int) -> None:
    if len(traj.times) < 2:
        return
    coeffs = np.array(traj.coeffs, dtype=float)  # [segment, joint, 6]
    durations = np.diff(np.array(traj.times, dtype=float))  # [segment]
    frac = np.linspace(0.0, 1.0, samples + 1)
    tau = durations[:, None] * frac[None, :]  # [segment, sample]
    tau[:, -1] = np.maximum(durations - 1e-12, 0.0)
    powers = tau[..., None] ** np.arange(6)  # [segment, sample, 6]
    c = coeffs  # c0..c5
    pos = np.einsum("ski,sji->skj", powers, c)
    dc = c[..., 1:] * np.arange(1, 6)  # velocity coefficients
    vel = np.einsum("ski,sji->skj", powers[..., :5], dc)
    ddc = dc[..., 1:] * np.arange(1, 5)
    acc = np.einsum("ski,sji->skj", powers[..., :4], ddc)
    vmax = np.array([known[n].max_velocity for n in joint_names]) * 1.001
    amax = np.array([known[n].max_acceleration for n in joint_names]) * 1.001
    # the joining segment (the current state to point 0) depends on when the goal arrived: a
    # streamed goal planned within the limits meets a state some milliseconds later, and its
    # join may need a few percent more acceleration. JOIN_SLACK lets that through (the RT
    # driver's limiter enforces the limits themselves); anything more is still refused.
    amax = np.broadcast_to(amax, (len(durations), len(joint_names))).copy()
    amax[0] *= JOIN_SLACK
    lo = np.array([known[n].min_position if known[n].min_position is not None else -np.inf
                   for n in joint_names]) - 1e-6
    hi = np.array([known[n].max_position if known[n].max_position is not None else np.inf
                   for n in joint_names]) + 1e-6
    bad = (np.abs(vel) > vmax) | (np.abs(acc) > amax[:, None, :]) | (pos < lo) | (pos > hi)
    if not bad.any():
        return
    # the first violation in time order, with the same message as a sample-by-sample check
    k, s_, j = (int(x) for x in np.argwhere(bad)[0])
    name, lim = joint_names[j], known[joint_names[j]]
    seg = JOIN_SEGMENT if k == 0 else f"point {k - 1} to {k}"
    v, a, x = float(vel[k, s_, j]), float(acc[k, s_, j]), float(pos[k, s_, j])
    if abs(v) > vmax[j]:
        raise TrajectoryError(
            f"segment {seg}, joint '{name}': velocity {abs(v):.3f} exceeds the limit "
            f"{lim.max_velocity:.3f} (slow the trajectory down)", INVALID_GOAL)
    if abs(a) > amax[k, j]:
        raise TrajectoryError(
            f"segment {seg}, joint '{name}': acceleration {abs(a):.3f} exceeds the limit "
            f"{lim.max_acceleration:.3f} (slow the trajectory down)", INVALID_GOAL)
    raise TrajectoryError(
        f"segment {seg}, joint '{name}': the interpolated position {x:.4f} leaves "
        f"[{lim.min_position:.4f}, {lim.max_position:.4f}]", INVALID_GOAL)
