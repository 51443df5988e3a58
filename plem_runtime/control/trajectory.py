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
the point and the joint that fail. :func:`fit_speed` finds the speed at which a recorded
trajectory keeps within the limits (``plem play``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from plem_runtime.errors import PlemError
from plem_runtime.plan import JointPlan
from plem_runtime.errors import InvalidInput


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


def wrap_turns(start: float, first: float) -> float:
    """The whole turns to add to a continuous joint's ``first`` point to bring it within
    half a turn of ``start``."""
    turn = 2 * math.pi
    return round((start + shortest_angle(start, first) - first) / turn) * turn


class TrajectoryError(InvalidInput, ValueError):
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
    """Coefficients c0..c5 of p(t) on [0, T] (numpy arrays or floats)."""
    T2, T3, T4, T5 = T * T, T ** 3, T ** 4, T ** 5
    c3 = (20 * (p1 - p0) - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T2) / (2 * T3)
    c4 = (30 * (p0 - p1) + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T2) / (2 * T4)
    c5 = (12 * (p1 - p0) - 6 * (v1 + v0) * T - (a0 - a1) * T2) / (2 * T5)
    return np.stack(np.broadcast_arrays(p0, v0, a0 / 2, c3, c4, c5), axis=-1)


def _cubic(p0, v0, p1, v1, T):
    T2, T3 = T * T, T ** 3
    c2 = (3 * (p1 - p0) - (2 * v0 + v1) * T) / T2
    c3 = (2 * (p0 - p1) + (v0 + v1) * T) / T3
    zero = np.zeros_like(c3)
    return np.stack(np.broadcast_arrays(p0, v0, c2, c3, zero, zero), axis=-1)


def _slope_mean(s0, s1):
    """Monotone-preserving velocity estimate from the slopes on either side."""
    return np.where(s0 * s1 > 0, (s0 + s1) / 2, 0.0)


#: segments whose coefficients are computed in one numpy call (bounds each call's time and
#: memory: a goal of 30,000 points is built without holding the GIL for long)
CHUNK = 2048


class Trajectory:
    """A trajectory sampled in time: ``sample(t)`` gives positions, velocities and
    accelerations for every joint at ``t`` s after the start (held after the end).

    Its rows are the start and the points, in numpy arrays: ``times`` [rows], ``coeffs``
    [segments, joints, 6]. Building it costs O(points) and is done where a goal is checked,
    off the control loop. :meth:`join` then starts it from another state at another time in
    O(joints): the loop takes a goal of any length without stalling."""

    def __init__(self, start: Point, points: Sequence[Point] | PointArrays) -> None:
        self.dof = dof = len(start.positions)
        pts = point_arrays(points, dof)
        n = len(pts) + 1
        self.kind = "quintic" if pts.accelerations is not None else \
            "cubic" if pts.velocities is not None else "cubic-estimated"
        zeros = (0.0,) * dof

        def rows(first, rest):
            out = np.empty((n, dof))
            out[0] = first
            out[1:] = rest
            return out
        self.times = np.concatenate(([start.time], pts.times))
        self.positions = rows(start.positions, pts.positions)
        if self.kind == "cubic-estimated":
            vel = np.zeros((n, dof))
            vel[0] = start.velocities or zeros
            vel[1:-1] = self._estimates(self.positions, self.times, 1, n - 1)
        else:
            vel = rows(start.velocities or zeros, pts.velocities)
        self.velocities = vel
        self.accelerations = rows(start.accelerations or zeros, pts.accelerations) \
            if self.kind == "quintic" else None
        self.coeffs = np.empty((n - 1, dof, 6))
        for k in range(0, n - 1, CHUNK):
            self.coeffs[k:k + CHUNK] = self._segments(k, min(k + CHUNK, n - 1))
        # the view that sample() reads: from row 0 at time 0 (join() moves it)
        self.row = 1  # the first row still ahead
        self.offset = float(self.times[0])  # the rows' time at this trajectory's time 0
        self.shift = np.zeros(dof)  # added to every position (whole turns, continuous joints)
        self._join = self.coeffs[0] if n > 1 else None  # the segment into self.row
        self._next = None  # the segment out of self.row, when the join changed it
        self._cache()

    @staticmethod
    def _estimates(pos, times, lo, hi):
        """The estimated velocities of rows lo..hi-1 from their neighbours."""
        dt0 = (times[lo:hi] - times[lo - 1:hi - 1])[:, None]
        dt1 = (times[lo + 1:hi + 1] - times[lo:hi])[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):  # (see _segments)
            return _slope_mean((pos[lo:hi] - pos[lo - 1:hi - 1]) / dt0,
                               (pos[lo + 1:hi + 1] - pos[lo:hi]) / dt1)

    def _segments(self, lo: int, hi: int, p0=None, v0=None, a0=None, t0=None, v1=None):
        """The coefficients of segments lo..hi-1 (row k to k+1); the p0, v0, a0 and t0 given
        replace row lo's, v1 row lo+1's velocity."""
        P, V, t = self.positions, self.velocities, self.times
        p0 = P[lo:hi] if p0 is None else p0
        v0 = V[lo:hi] if v0 is None else v0
        T = (t[lo + 1:hi + 1] - (t[lo:hi] if t0 is None else t0))[:, None]
        v1 = V[lo + 1:hi + 1] if v1 is None else v1
        # a segment of zero length (the start row before a point 0 at time 0) has no
        # finite coefficients, and join() passes over it: no warning in the log for it
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.kind == "quintic":
                A = self.accelerations
                a0 = A[lo:hi] if a0 is None else a0
                return _quintic(p0, v0, a0, P[lo + 1:hi + 1], v1, A[lo + 1:hi + 1], T)
            return _cubic(p0, v0, P[lo + 1:hi + 1], v1, T)

    def join(self, start: Point, offset: float, shift: Sequence[float] | None = None,
             skip: float = 0.0, join_min: float = 0.0) -> None:
        """Run from ``start`` (positions, velocities, accelerations) at the rows' time
        ``offset`` on: the rows at most ``skip`` s after it are passed over, and so are
        leading rows within ``join_min`` s while a later one follows. ``shift`` (whole turns
        per joint) is added to every row. O(joints), whatever the length."""
        t, n = self.times, len(self.times)
        if n < 2:
            return
        row = 1 + int(np.searchsorted(t[1:], offset + skip, side="right"))
        if join_min > 0:
            row = max(row, min(int(np.searchsorted(t, offset + join_min, side="left")), n - 1))
        row = min(row, n - 1)
        if t[row] <= offset:  # nothing ahead: the last row, reached in a millisecond
            offset = float(t[row]) - 1e-3
        self.shift = np.zeros(self.dof) if shift is None else np.asarray(shift, float)
        p0 = np.asarray(start.positions, float) - self.shift
        zeros = np.zeros(self.dof)
        v0 = np.asarray(start.velocities, float) if start.velocities else zeros
        a0 = np.asarray(start.accelerations, float) if start.accelerations else zeros
        self.row, self.offset, self._next = row, offset, None
        if self.kind != "cubic-estimated":
            self._join = self._segments(row - 1, row, p0[None], v0[None], a0[None], offset)[0]
        else:
            # positions only: the estimate at the first row ahead has the start as neighbour
            v1 = zeros[None]
            if row < n - 1:
                P = self.positions
                v1 = _slope_mean((P[row] - p0) / (t[row] - offset),
                                 (P[row + 1] - P[row]) / (t[row + 1] - t[row]))[None]
                self._next = self._segments(row, row + 1, v0=v1)[0]
            self._join = self._segments(row - 1, row, p0[None], v0[None], None, offset, v1)[0]
        self._cache()

    @property
    def duration(self) -> float:
        return float(self.times[-1]) - self.offset

    @property
    def end_velocities(self) -> list[float]:
        return self.velocities[-1].tolist()

    def point_times(self) -> list[float]:
        """The times of the rows still ahead, from this trajectory's time 0."""
        return (self.times[self.row:] - self.offset).tolist()

    def sample(self, t: float):
        """(positions, velocities, accelerations) at time t (clamped to [0, duration]).
        Called every control cycle: one segment's coefficients as Python floats, and plain
        arithmetic (numpy's per-call cost made it 28 us against 5)."""
        times = self.times
        tb = max(t, 0.0) + self.offset
        end = self._end
        if tb >= end or len(times) == 1:
            pos = [x + d for x, d in zip(self.positions[-1].tolist(), self._shift)]
            if tb > end:
                return pos, [0.0] * self.dof, [0.0] * self.dof
            acc = self.accelerations[-1].tolist() if self.accelerations is not None \
                else [0.0] * self.dof
            return pos, self.end_velocities, acc
        row = self.row
        if tb < self._row_time:
            rows, tau = self._join_rows, tb - self.offset
        else:
            lo, hi, rows = self._segment
            if not lo <= tb < hi:  # another segment than the last sample's
                k = row + int(np.searchsorted(times[row:], tb, side="right")) - 1
                rows = self._next_rows if k == row and self._next_rows is not None else \
                    self.coeffs[k].tolist()
                lo, hi = float(times[k]), float(times[k + 1])
                self._segment = (lo, hi, rows)
            tau = tb - lo
        pos, vel, acc = [], [], []
        for (c0, c1, c2, c3, c4, c5), d in zip(rows, self._shift):
            pos.append(c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5)))) + d)
            vel.append(c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5))))
            acc.append(2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5)))
        return pos, vel, acc

    def _cache(self) -> None:
        """The view's values sample() reads, as Python floats (after __init__ and join)."""
        times = self.times
        self._end = float(times[-1])
        self._row_time = float(times[self.row]) if len(times) > 1 else self._end
        self._shift = self.shift.tolist()
        self._join_rows = self._join.tolist() if self._join is not None else None
        self._next_rows = self._next.tolist() if self._next is not None else None
        self._segment = (0.0, -1.0, None)  # (start, end, coefficients) of the last segment

    def segments_ahead(self):
        """(coefficients [segments, joints, 6], durations [segments]) of the segments still
        ahead, the joining one first, in chunks of :data:`CHUNK` segments."""
        t, row, n = self.times, self.row, len(self.times)
        if n < 2:
            return
        first = [self._join] + ([self._next] if self._next is not None else [])
        starts = [self.offset] + ([t[row]] if self._next is not None else [])
        yield np.stack(first), np.diff(np.append(starts, t[row + len(first) - 1]))
        for k in range(row + len(first) - 1, n - 1, CHUNK):
            hi = min(k + CHUNK, n - 1)
            yield self.coeffs[k:hi], t[k + 1:hi + 1] - t[k:hi]


#: How a refusal names the joining segment (the current state to a goal's first point): a
#: streaming client tells "came too late to join" from "wrong" by it.
JOIN_SEGMENT = "the current state to point 0"

#: s: the longest a trajectory (and a goal's time tolerance, or how far ahead its header
#: stamp may lie) can be. A day: longer is a unit mistake, and 1e308 overflowed the
#: interpolation (OverflowError, a traceback in the controller manager).
MAX_DURATION = 86400.0


@dataclass(frozen=True)
class PointArrays:
    """Points as arrays: ``times`` [points], ``positions`` (and ``velocities``,
    ``accelerations`` when given) [points, joints]. A goal of 30,000 points is a handful of
    objects: no cost to Python's collector, and freed at once."""

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray | None = None
    accelerations: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.times)


#: points converted to arrays per numpy call (each call short, whatever the goal's length)
CONVERT_CHUNK = 1024


def point_arrays(points: Sequence, joints: int) -> PointArrays:
    """``points`` (:class:`Point` or the message's TrajectoryPoint: ``time`` or
    ``time_from_start``) as arrays, after the checks of their shape: each gives ``joints``
    values of each field it has, accelerations only with velocities, and all the same
    fields. Raises TrajectoryError naming the point."""
    if isinstance(points, PointArrays):
        return points
    n = len(points)
    kinds = set()
    for k, p in enumerate(points):
        for field, values in (("positions", p.positions), ("velocities", p.velocities),
                              ("accelerations", p.accelerations)):
            if values is not None and len(values) != joints:
                raise TrajectoryError(f"point {k}: {len(values)} {field} for {joints} joints",
                                      INVALID_GOAL)
        if p.accelerations is not None and p.velocities is None:
            raise TrajectoryError(f"point {k}: accelerations without velocities",
                                  INVALID_GOAL)
        kinds.add((p.velocities is not None, p.accelerations is not None))
        if len(kinds) > 1:
            raise TrajectoryError("points mix positions-only, velocities and accelerations",
                                  INVALID_GOAL)
    has_v, has_a = kinds.pop() if kinds else (False, False)
    times = np.empty(n)
    pos = np.empty((n, joints))
    vel = np.empty((n, joints)) if has_v else None
    acc = np.empty((n, joints)) if has_a else None
    timed = "time" if n and hasattr(points[0], "time") else "time_from_start"
    for k in range(0, n, CONVERT_CHUNK):
        chunk = points[k:k + CONVERT_CHUNK]
        times[k:k + len(chunk)] = [getattr(p, timed) for p in chunk]
        pos[k:k + len(chunk)] = [p.positions for p in chunk]
        if vel is not None:
            vel[k:k + len(chunk)] = [p.velocities for p in chunk]
        if acc is not None:
            acc[k:k + len(chunk)] = [p.accelerations for p in chunk]
    return PointArrays(times, pos, vel, acc)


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
             samples_per_segment: int = 40, offset: float | None = None,
             skip: float = 0.0, join_min: float = 0.0) -> Trajectory:
    """Check a trajectory for ``joint_names`` against the joints' limits and build it,
    starting from the given state (the current one). Raises TrajectoryError naming the point
    and joint that fail. A stamped goal gives ``offset``, the time since its time 0 (and the
    ``skip`` and ``join_min`` of :meth:`Trajectory.join`): the points already due are passed
    over, and the segments are checked from the join on."""
    if not joint_names:
        raise TrajectoryError("the trajectory names no joints", INVALID_JOINTS)
    if len(set(joint_names)) != len(joint_names):
        raise TrajectoryError("a joint is named twice in joint_names", INVALID_JOINTS)
    for name in joint_names:
        if name not in known:
            raise TrajectoryError(f"unknown joint '{name}' (this controller has "
                                  f"{', '.join(known)})", INVALID_JOINTS)
    if not len(points):
        raise TrajectoryError("the trajectory has no points", INVALID_GOAL)
    pts = point_arrays(points, len(joint_names))
    _check_values(joint_names, pts, known)
    if not allow_nonzero_end_velocity and pts.velocities is not None and \
            np.any(np.abs(pts.velocities[-1]) > 1e-9):
        raise TrajectoryError("the last point has a nonzero velocity "
                              "(allow_nonzero_velocity_at_trajectory_end is false)",
                              INVALID_GOAL)
    if offset is None and pts.times[0] == 0:
        for j, (x, s) in enumerate(zip(pts.positions[0].tolist(), start_positions)):
            if abs(x - s) > 1e-3:
                raise TrajectoryError(
                    f"point 0 is at time 0 but joint '{joint_names[j]}' is {x - s:+.4f} rad "
                    "from the current position: give it a time_from_start > 0", INVALID_GOAL)
    zeros = tuple(0.0 for _ in start_positions)
    start = Point(0.0, tuple(start_positions),
                  tuple(start_velocities) if start_velocities is not None else zeros,
                  tuple(start_accelerations) if start_accelerations is not None else zeros)
    traj = Trajectory(start, pts)
    traj.join(start, offset or 0.0, skip=skip, join_min=join_min)
    # every segment within the velocity and acceleration limits, sampled (vectorised: a
    # streamed goal of 50 points is checked in well under a millisecond)
    _check_sampled(traj, joint_names, known, samples_per_segment)
    return traj


def _first(bad: np.ndarray) -> tuple[int, ...] | None:
    """The first index (in row-major order) where ``bad`` is true, or None."""
    if not bad.any():
        return None
    return tuple(int(x) for x in np.unravel_index(int(np.argmax(bad)), bad.shape))


def _check_values(joint_names: Sequence[str], pts: PointArrays,
                  known: dict[str, JointPlan]) -> None:
    """Every value finite, the times within [0, MAX_DURATION] and strictly increasing, and
    every position within its joint's limits; the first failure named."""
    fields = (("positions", pts.positions), ("velocities", pts.velocities),
              ("accelerations", pts.accelerations))
    worst = None  # (point, field order, joint)
    for order, (field, values) in enumerate(fields):
        where = None if values is None else _first(~np.isfinite(values))
        if where is not None and (worst is None or (where[0], order) < worst[:2]):
            worst = (where[0], order, where[1])
    if worst is not None:
        k, order, j = worst
        field, values = fields[order]
        raise TrajectoryError(f"point {k}, joint '{joint_names[j]}': {field} is "
                              f"{float(values[k, j])}", INVALID_GOAL)
    t = pts.times
    where = _first(~np.isfinite(t) | (t < 0) | (t > MAX_DURATION))
    if where is not None:
        raise TrajectoryError(f"point {where[0]}: time_from_start {float(t[where[0]])} s is "
                              f"outside [0, {MAX_DURATION:g}] s", INVALID_GOAL)
    where = _first(np.diff(t) <= 0)
    if where is not None:
        k = where[0] + 1
        raise TrajectoryError(f"point {k}: time_from_start {float(t[k])} s does not increase "
                              f"strictly (previous {float(t[k - 1])} s)", INVALID_GOAL)
    lo = np.array([known[n].min_position if known[n].min_position is not None else -np.inf
                   for n in joint_names])
    hi = np.array([known[n].max_position if known[n].max_position is not None else np.inf
                   for n in joint_names])
    where = _first((pts.positions < lo) | (pts.positions > hi))
    if where is not None:
        k, j = where
        lim = known[joint_names[j]]
        raise TrajectoryError(
            f"point {k}, joint '{joint_names[j]}': position {float(pts.positions[k, j]):.4f} "
            f"is outside [{lim.min_position:.4f}, {lim.max_position:.4f}]", INVALID_GOAL)


def _check_sampled(traj: Trajectory, joint_names: Sequence[str], known: dict[str, JointPlan],
                   samples: int) -> None:
    """Every segment still ahead within the velocity, acceleration and position limits,
    sampled, in chunks (a goal of any length in bounded memory and short numpy calls)."""
    vmax = np.array([known[n].max_velocity for n in joint_names]) * 1.001
    amax = np.array([known[n].max_acceleration for n in joint_names]) * 1.001
    lo = np.array([known[n].min_position if known[n].min_position is not None else -np.inf
                   for n in joint_names]) - 1e-6
    hi = np.array([known[n].max_position if known[n].max_position is not None else np.inf
                   for n in joint_names]) + 1e-6
    frac = np.linspace(0.0, 1.0, samples + 1)
    first = 0  # the index of the chunk's first segment among those ahead
    for c, durations in traj.segments_ahead():
        tau = durations[:, None] * frac[None, :]  # [segment, sample]
        tau[:, -1] = np.maximum(durations - 1e-12, 0.0)
        powers = tau[..., None] ** np.arange(6)  # [segment, sample, 6]
        pos = np.einsum("ski,sji->skj", powers, c) + traj.shift
        dc = c[..., 1:] * np.arange(1, 6)  # velocity coefficients
        vel = np.einsum("ski,sji->skj", powers[..., :5], dc)
        ddc = dc[..., 1:] * np.arange(1, 5)
        acc = np.einsum("ski,sji->skj", powers[..., :4], ddc)
        # the joining segment (the current state to point 0) depends on when the goal
        # arrived: a streamed goal planned within the limits meets a state some milliseconds
        # later, and its join may need a few percent more acceleration. JOIN_SLACK lets that
        # through (the RT driver's limiter enforces the limits themselves); anything more is
        # still refused.
        alim = np.broadcast_to(amax, (len(durations), len(joint_names))).copy()
        if first == 0:
            alim[0] *= JOIN_SLACK
        bad = (np.abs(vel) > vmax) | (np.abs(acc) > alim[:, None, :]) | (pos < lo) | (pos > hi)
        if bad.any():
            # the first violation in time order, with the same message as a sample-by-sample
            # check
            k, s_, j = (int(x) for x in np.argwhere(bad)[0])
            _refuse_sample(first + k, joint_names[j], known[joint_names[j]],
                           float(vel[k, s_, j]), float(acc[k, s_, j]), float(pos[k, s_, j]),
                           vmax[j], alim[k, j])
        first += len(durations)


def _refuse_sample(segment: int, name: str, lim: JointPlan, v: float, a: float, x: float,
                   vmax: float, amax: float) -> None:
    seg = JOIN_SEGMENT if segment == 0 else f"point {segment - 1} to {segment}"
    if abs(v) > vmax:
        raise TrajectoryError(
            f"segment {seg}, joint '{name}': velocity {abs(v):.3f} exceeds the limit "
            f"{lim.max_velocity:.3f} (slow the trajectory down)", INVALID_GOAL)
    if abs(a) > amax:
        raise TrajectoryError(
            f"segment {seg}, joint '{name}': acceleration {abs(a):.3f} exceeds the limit "
            f"{lim.max_acceleration:.3f} (slow the trajectory down)", INVALID_GOAL)
    raise TrajectoryError(
        f"segment {seg}, joint '{name}': the interpolated position {x:.4f} leaves "
        f"[{lim.min_position:.4f}, {lim.max_position:.4f}]", INVALID_GOAL)


# --- a recorded trajectory within the limits (plem play) ------------------------------------------
#: The share of each limit a replay may use: the RT driver's filter follows a command within
#: its limits exactly, and a command that rides a limit leaves it nothing to catch up with.
PLAY_MARGIN = 0.9


def peaks(points: Sequence, samples: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Per joint, the largest |velocity| and |acceleration| of the interpolation through
    ``points`` (goal points: ``time_from_start``, ``positions`` and optional velocities and
    accelerations), from rest at the first point's position, as the controller builds it
    (:class:`Trajectory`), sampled ``samples`` times per segment."""
    def point(p) -> Point:
        return Point(p.time_from_start, tuple(p.positions),
                     tuple(p.velocities) if p.velocities is not None else None,
                     tuple(p.accelerations) if p.accelerations is not None else None)
    first = points[0]
    start = Point(0.0, tuple(first.positions), tuple(first.velocities or [0.0] * len(
        first.positions)), tuple(first.accelerations or [0.0] * len(first.positions)))
    traj = Trajectory(start, [point(p) for p in points])
    c = np.array(traj.coeffs, dtype=float)  # [segment, joint, 6]
    durations = np.diff(np.array(traj.times, dtype=float))
    tau = durations[:, None] * np.linspace(0.0, 1.0, samples + 1)[None, :]
    powers = tau[..., None] ** np.arange(6)
    out = []
    for order in (1, 2):
        d = c.copy()
        for _ in range(order):
            d = d[..., 1:] * np.arange(1, d.shape[-1])
        vals = np.einsum("ski,sji->skj", powers[..., :d.shape[-1]], d)
        out.append(np.abs(vals).max(axis=(0, 1)))
    return out[0], out[1]


def fit_speed(points: Sequence, joints: Sequence[str], known: dict[str, JointPlan],
              speed: float) -> tuple[float, str]:
    """The largest speed up to ``speed`` at which the interpolation through ``points``
    (timed at speed 1) keeps within :data:`PLAY_MARGIN` of every joint's velocity and
    acceleration limit, and a note saying why when that is slower. Speed s scales velocities
    by s and accelerations by s^2, so it follows from the peaks at speed 1. Jerk is left to
    the RT driver's filter: the spare acceleration lets it catch up with the short jerk
    peaks at the points."""
    v, a = peaks(points)
    fit, why = speed, ""
    for k, name in enumerate(joints):
        lim = known[name]
        for peak, limit, power, kind in ((v[k], lim.max_velocity, 1, "velocity"),
                                         (a[k], lim.max_acceleration, 2, "acceleration")):
            if peak > 0 and limit and (PLAY_MARGIN * limit / peak) ** (1 / power) < fit:
                fit = float(PLAY_MARGIN * limit / peak) ** (1 / power)
                why = f"{name}'s {kind} {peak:.3g} at speed 1 against the limit {limit:.3g}"
    note = f"; {speed:g} would leave under {100 - PLAY_MARGIN * 100:.0f} % of the limits " \
        f"spare: {why}" if fit < speed else ""
    if fit < 0.01:
        raise PlemError("The recording is too fast for this robot's limits",
                        what="A trajectory within the joints' limits at speed 0.01 or more",
                        why=why, how="Check the robot's joint_limits.yaml against the "
                                     "recording's robot")
    return fit, note
