"""The planner: MoveIt's place. Named states, joint and pose goals, IK, self-collision and a
limit-aware time parameterisation. Pure of I/O; ``nodes/planner`` serves it over Zenoh.

Planning, for a group of the SRDF:

1. the goal: an SRDF ``group_state``, joint positions, or a pose of the group's tip link in
   its base frame (position, optional orientation as a quaternion x, y, z, w) through IK;
2. checks: the goal inside the joint limits and free of self-collision (the pair is named);
3. the path: a straight line in joint space from the start (the current state, or a given
   one), checked for self-collision every :data:`PATH_RESOLUTION` rad of the largest joint
   motion. When the line collides, up to :data:`DETOURS` random collision-free via-points
   are tried (each half checked the same way); otherwise the plan fails;
4. time: every segment is a time-optimal, jerk-limited ruckig profile (offline: no
   waypoints) under the joints' velocity, acceleration and jerk limits scaled by
   ``max_velocity_scaling_factor`` and ``max_acceleration_scaling_factor`` (also applied to
   the jerk), phase-synchronised so that it follows the line, sampled every
   :data:`SAMPLE_PERIOD` s with positions, velocities and accelerations (so the joint
   trajectory controller interpolates it quintically). Every sample is checked against the
   limits before the plan is returned.

Times a caller gives are capped here, whoever calls (MoveIt caps none of them; these are
the bounds that let a planner serve others while one caller asks for hours):

- an IK call's ``timeout``: none or 0 is the group's ``kinematics_solver_timeout``
  (kinematics.yaml, MoveIt's meaning); at most :data:`IK_TIMEOUT_CAP`, or the group's own
  timeout when the integrator configured a longer one. The built-in solver spends it as an
  iteration budget (:attr:`NumericalIK.ITERATIONS_PER_SECOND`), its wall time capped at
  :attr:`NumericalIK.WALL_FACTOR` times it, but never past the cap;
- a plan's ``allowed_planning_time``: none or 0 is :data:`DEFAULT_PLANNING_TIME` (MoveIt's
  MoveGroupInterface default); at most :data:`PLANNING_TIME_CAP`. A pose goal's IK gets what
  is left of it. A plan past its time fails TIMED_OUT.

A capped time is said in the reason (and the reply still comes). Every loop of IK and of
planning also watches the planner's ``stop`` event: a stopping planner abandons its work
(PREEMPTED) instead of finishing it.

Failures say which: NO_IK_SOLUTION, GOAL_OUT_OF_LIMITS, GOAL_IN_COLLISION,
PATH_IN_COLLISION, START_IN_COLLISION, UNKNOWN_GROUP, UNKNOWN_STATE, INVALID_REQUEST,
TIMED_OUT, PREEMPTED (and, when executing, CONTROLLER_REFUSED, EXECUTION_FAILED).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from plem_runtime.bus import messages as m
from plem_runtime.control.trajectory import scaling_problem
from plem_runtime.motion.collision import SelfCollision
from plem_runtime.errors import ComponentError, InvalidInput
from plem_runtime.motion.kinematics import Chain, NumericalIK, matrix_quaternion, quaternion_matrix
from plem_runtime.description.kinematics_config import (
    KDL_SOLVER,
    GroupKinematics,
    KinematicsConfig,
)
from plem_runtime.plan import JointPlan
from plem_runtime.plugins import KINEMATICS_GROUP, installed, load as load_plugin
from plem_runtime.rt.otg import OtgError, calculate
from plem_runtime.description.srdf import Srdf, group_chain, group_members
from plem_runtime.description.urdf_model import RobotModel

log = logging.getLogger("plem.planner")

PATH_RESOLUTION = 0.05  # rad (or m) of the largest joint motion between collision checks
DETOURS = 30  # random via-points tried when the straight line collides
SAMPLE_PERIOD = 0.02  # s between trajectory points
#: Plans run at 90% of the joint limits: the RT driver's safety filter enforces the limits
#: themselves, and needs headroom to absorb the timing noise between two processes.
LIMIT_MARGIN = 0.9
#: s: the longest IK timeout a caller may ask for. One second is 20 times the generated
#: kinematics_solver_timeout (0.05 s) and 200 times MoveIt Setup Assistant's (0.005 s):
#: a pose the random restarts miss for that long is, in practice, out of reach.
IK_TIMEOUT_CAP = 1.0
#: s: a plan's time when the request gives none (MoveIt's MoveGroupInterface default).
DEFAULT_PLANNING_TIME = 5.0
#: s: the longest allowed_planning_time a request may ask for. A plan here is a line, up to
#: DETOURS via-points and a ruckig profile (median 9-12 ms): ten seconds is a machine
#: that is badly overloaded, not a hard problem.
PLANNING_TIME_CAP = 10.0


class PlanError(InvalidInput):
    def __init__(self, code: str, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


def capped(what: str, asked, default: float, cap: float) -> tuple[float, str]:
    """(the seconds to use, a note saying so when ``asked`` was over ``cap``). None or 0
    asks for ``default``; a negative, NaN or non-number time is an INVALID_REQUEST."""
    if asked is None or (not isinstance(asked, bool) and asked == 0):
        return min(default, cap), ""
    if isinstance(asked, bool) or not isinstance(asked, (int, float)) or \
            math.isnan(asked) or asked < 0:
        raise PlanError("INVALID_REQUEST", f"{what} is {asked!r}: seconds > 0 (0 or none: "
                                           f"the default, {default:g} s)")
    if asked > cap:
        return cap, f"{what} {asked:g} s is capped at {cap:g} s"
    return float(asked), ""


class Budget:
    """The time one plan (or one IK call) may take, and the planner's stop event: its loops
    call :meth:`check`, which raises PREEMPTED once the planner stops and TIMED_OUT once the
    time is spent."""

    def __init__(self, seconds: float, stop: threading.Event, what: str,
                 note: str = "") -> None:
        self.seconds, self.stop, self.what, self.note = seconds, stop, what, note
        self.deadline = time.perf_counter() + seconds

    def left(self) -> float:
        return max(0.0, self.deadline - time.perf_counter())

    def check_stop(self) -> None:
        if self.stop.is_set():
            raise PlanError("PREEMPTED", f"the planner is stopping: {self.what} abandoned")

    def check(self) -> None:
        self.check_stop()
        if time.perf_counter() > self.deadline:
            raise PlanError("TIMED_OUT", f"{self.what} took longer than its "
                                         f"{self.seconds:g} s" + (f" ({self.note})"
                                                                  if self.note else ""))


@dataclass
class Group:
    name: str
    joints: list[str]
    chain: Chain | None
    solver: object | None
    params: GroupKinematics
    no_chain: str | None = None  # why the group is not a serial chain


def make_solver(name: str, chain: Chain, params: GroupKinematics, group: str):
    if name == KDL_SOLVER:
        return NumericalIK(chain, params)
    available = sorted({KDL_SOLVER, *installed(KINEMATICS_GROUP)})
    if name not in installed(KINEMATICS_GROUP):
        raise ComponentError(
            f"Kinematics solver '{name}' (group '{group}') is not installed",
            what="A solver plugin that is installed and loadable (spec: Custom Kinematics "
                 "Solver)",
            why=f"Installed solvers: {', '.join(available)}",
            how=f"Install the package that provides '{name}' (entry-point group "
                f"'{KINEMATICS_GROUP}'), or use {KDL_SOLVER} in kinematics.yaml")
    cls = load_plugin(KINEMATICS_GROUP, name, "kinematics solver")
    return cls(chain, params)


class Planner:
    def __init__(self, model: RobotModel, srdf: Srdf, joints: list[JointPlan],
                 kinematics: KinematicsConfig | None, meshes: dict | None = None,
                 mesh_problems: dict[str, str] | None = None,
                 stop: threading.Event | None = None) -> None:
        #: set when the planner process stops: every IK and plan in flight is abandoned
        self.stop = stop if stop is not None else threading.Event()
        self.model = model
        self.srdf = srdf
        self.limits = {j.name: j for j in joints}
        self.warnings: list[str] = []
        disabled = {frozenset((p.link1, p.link2)) for p in srdf.disable_collisions}
        self.collision = SelfCollision(model, disabled, meshes)
        if self.collision.without_geometry:
            problems = mesh_problems or {}
            self.warnings.append(
                "no collision geometry for link(s) " + ", ".join(
                    f"{lk} ({problems[lk]})" if lk in problems else lk
                    for lk in self.collision.without_geometry)
                + ": they are not checked for self-collision")
        for tag in srdf.unknown:
            self.warnings.append(f"SRDF element <{tag}> is kept and ignored")
        self.groups: dict[str, Group] = {}
        for g in srdf.groups:
            params = (kinematics.groups.get(g.name) if kinematics else None) or GroupKinematics()
            chain = solver = None
            derived = group_chain(srdf, model, g.name)  # MoveIt's way: chain, joints, links
            if isinstance(derived, tuple):
                base, tip = derived
                chain = Chain(model, base, tip, self.limits)
                solver = make_solver(params.kinematics_solver, chain, params, g.name)
            members, _ = group_members(srdf, model, g.name)
            self.groups[g.name] = Group(g.name, [n for n, j in members.items() if j.actuated],
                                        chain, solver, params,
                                        None if isinstance(derived, tuple) else derived)
        self.rng = np.random.default_rng()

    # helpers ----------------------------------------------------------------------------
    def group(self, name: str) -> Group:
        g = self.groups.get(name)
        if g is None:
            raise PlanError("UNKNOWN_GROUP", f"no group '{name}' (groups: "
                                             f"{', '.join(self.groups) or 'none'})")
        return g

    def named_states(self) -> dict[str, dict[str, dict[str, float]]]:
        out: dict[str, dict[str, dict[str, float]]] = {}
        for s in self.srdf.group_states:
            out.setdefault(s.group, {})[s.name] = dict(s.values)
        return out

    def _check_limits(self, names, values, what: str) -> None:
        for n, v in zip(names, values):
            lim = self.limits[n]
            if not math.isfinite(v):
                raise PlanError("INVALID_REQUEST", f"{what}: joint '{n}' is {v}")
            if lim.min_position is not None and not \
                    lim.min_position - 1e-9 <= v <= lim.max_position + 1e-9:
                raise PlanError("GOAL_OUT_OF_LIMITS",
                                f"{what}: joint '{n}' at {v:.4f} is outside "
                                f"[{lim.min_position:.4f}, {lim.max_position:.4f}]")

    def _collides(self, state: dict[str, float]):
        return self.collision.in_collision(state)

    # kinematics -------------------------------------------------------------------------
    def fk(self, group: str, positions: dict[str, float]) -> tuple[list[float], list[float]]:
        g = self.group(group)
        if g.chain is None:
            raise PlanError("INVALID_REQUEST", f"{g.no_chain}, so it has no tip pose")
        q = np.array([positions.get(n, 0.0) for n in g.chain.names])
        t = g.chain.fk(q)
        return [float(x) for x in t[:3, 3]], matrix_quaternion(t[:3, :3])

    def ik_timeout(self, group: str, asked) -> tuple[float, str]:
        """An IK call's time (see the module docstring) and a note when ``asked`` was
        capped."""
        default = self.group(group).params.kinematics_solver_timeout
        return capped("timeout", asked, default, max(IK_TIMEOUT_CAP, default))

    def ik(self, group: str, position, orientation, seed: dict[str, float], *,
           timeout: float | None = None, avoid_collisions: bool = True,
           budget: Budget | None = None) -> dict[str, float]:
        """Joint positions putting the group's tip at the pose. ``timeout`` is capped (see
        the module docstring); within a plan, ``budget`` bounds it too."""
        g = self.group(group)
        if g.chain is None or g.solver is None:
            raise PlanError("INVALID_REQUEST", f"{g.no_chain or 'no solver'}: no IK for group "
                                               f"'{group}'")
        target = np.eye(4)
        try:
            target[:3, 3] = [float(x) for x in position]
            if orientation is not None:
                target[:3, :3] = quaternion_matrix([float(x) for x in orientation])
        except (TypeError, ValueError) as exc:
            raise PlanError("INVALID_REQUEST", f"bad pose: {exc}") from None
        names = g.chain.names
        q0 = np.array([seed.get(n, self.limits[n].initial) for n in names])

        def accept(q) -> bool:
            return not avoid_collisions or self._collides({**seed, **dict(zip(names, q))}) \
                is None

        seconds, note = self.ik_timeout(group, timeout)
        if budget is not None:
            seconds = min(seconds, budget.left())
        # the built-in solver stops on the planner's stop event, seeds its restarts from
        # the request and spends an iteration budget, its wall time capped at the capped
        # timeout's WALL_FACTOR times but never beyond the cap (nor the plan's budget); a
        # plugin's solve() takes only the documented arguments, and ends at its timeout
        if isinstance(g.solver, NumericalIK):
            wall = min(seconds * g.solver.WALL_FACTOR,
                       max(IK_TIMEOUT_CAP, g.params.kinematics_solver_timeout))
            if budget is not None:
                wall = min(wall, budget.left())
            extra = {"stop": self.stop, "wall": wall}
        else:
            extra = {"rng": self.rng}
        t0 = time.perf_counter()
        q = g.solver.solve(target, q0, orientation=orientation is not None, timeout=seconds,
                           accept=accept, **extra)
        if q is None:
            if budget is not None:
                budget.check()  # the plan's own time ran out, or the planner stops
            Budget(seconds, self.stop, "IK").check_stop()
            raise PlanError("NO_IK_SOLUTION",
                            f"no IK solution for group '{group}' within {seconds:g} s "
                            f"({time.perf_counter() - t0:.3f} s tried"
                            + (", collision-free" if avoid_collisions else "")
                            + (f"; {note}" if note else "") + ")")
        return dict(zip(names, (float(x) for x in q)))

    # planning ---------------------------------------------------------------------------
    def goal_of(self, req: m.PlanRequest, start: dict[str, float],
                budget: Budget | None = None) -> dict[str, float]:
        g = self.group(req.group)
        kinds = sum(x is not None for x in (req.named_state, req.joint_positions, req.pose))
        if kinds != 1:
            raise PlanError("INVALID_REQUEST", "give exactly one goal: named_state, "
                                               "joint_positions or pose")
        if req.named_state is not None:
            state = self.srdf.state(req.group, req.named_state)
            if state is None:
                names = [s.name for s in self.srdf.group_states if s.group == req.group]
                raise PlanError("UNKNOWN_STATE", f"group '{req.group}' has no state "
                                                 f"'{req.named_state}' (states: "
                                                 f"{', '.join(names) or 'none'})")
            goal = dict(state.values)
        elif req.joint_positions is not None:
            unknown = [n for n in req.joint_positions if n not in g.joints]
            if unknown:
                raise PlanError("INVALID_REQUEST", f"joint(s) {', '.join(unknown)} are not in "
                                                   f"group '{req.group}'")
            goal = dict(req.joint_positions)
        else:
            goal = self.ik(req.group, req.pose.position, req.pose.orientation, start,
                           budget=budget)
        full = {n: goal.get(n, start[n]) for n in g.joints}
        self._check_limits(list(full), list(full.values()), "goal")
        return full

    def planning_time(self, asked) -> tuple[float, str]:
        """A plan's time (see the module docstring) and a note when ``asked`` was capped."""
        return capped("allowed_planning_time", asked, DEFAULT_PLANNING_TIME,
                      PLANNING_TIME_CAP)

    def plan(self, req: m.PlanRequest, current: dict[str, float]) -> m.PlanReply:
        """The trajectory to the request's goal; raises PlanError. A capped planning time
        is said in the reply's reason."""
        t0 = time.perf_counter()
        seconds, note = self.planning_time(req.allowed_planning_time)
        budget = Budget(seconds, self.stop, "planning", note)
        for name, value in (("max_velocity_scaling_factor", req.max_velocity_scaling_factor),
                            ("max_acceleration_scaling_factor",
                             req.max_acceleration_scaling_factor)):
            problem = scaling_problem(name, value)
            if problem:
                raise PlanError("INVALID_REQUEST", problem)
        g = self.group(req.group)
        start = dict(current)
        if req.start_state:
            start.update(req.start_state)
        missing = [n for n in g.joints if n not in start]
        if missing:
            raise PlanError("INVALID_REQUEST", f"no start position for {', '.join(missing)} "
                                               "(is the robot publishing joint_states?)")
        self._check_limits(g.joints, [start[n] for n in g.joints], "start state")
        pair = self._collides(start)
        if pair:
            raise PlanError("START_IN_COLLISION",
                            f"the start state is in self-collision ({pair[0]} and {pair[1]})")
        goal = self.goal_of(req, start, budget)
        pair = self._collides({**start, **goal})
        if pair:
            raise PlanError("GOAL_IN_COLLISION",
                            f"the goal is in self-collision ({pair[0]} and {pair[1]})")
        names = g.joints
        a = np.array([start[n] for n in names])
        b = np.array([goal[n] for n in names])
        waypoints = self._path(a, b, start, names, budget)
        points, duration = self._time(names, waypoints, req.max_velocity_scaling_factor,
                                      req.max_acceleration_scaling_factor, budget)
        return m.PlanReply(ok=True, reason=note, joint_names=names, points=points,
                           duration=duration, planning_time=time.perf_counter() - t0)

    def _segment_collision(self, a: np.ndarray, b: np.ndarray, base: dict[str, float],
                           names: list[str], budget: Budget | None = None):
        """The first colliding pair of links on the straight line from ``a`` to ``b``
        (``names``' positions, the others as in ``base``), checked every PATH_RESOLUTION;
        None when the whole line is free."""
        steps = max(1, int(math.ceil(float(np.max(np.abs(b - a))) / PATH_RESOLUTION)))
        for k in range(1, steps + 1):
            if budget is not None:
                budget.check()
            q = a + (b - a) * (k / steps)
            pair = self._collides({**base, **dict(zip(names, q))})
            if pair:
                return pair
        return None

    def _path(self, a, b, base, names, budget: Budget) -> list[np.ndarray]:
        pair = self._segment_collision(a, b, base, names, budget)
        if pair is None:
            return [a, b]
        lo = np.array([self.limits[n].min_position if self.limits[n].min_position is not None
                       else -math.pi for n in names])
        hi = np.array([self.limits[n].max_position if self.limits[n].max_position is not None
                       else math.pi for n in names])
        for _ in range(DETOURS):
            # a via-point near the middle of the line, spread more with each try
            mid = (a + b) / 2 + self.rng.normal(0, 0.6, len(names))
            mid = np.clip(mid, lo, hi)
            if self._collides({**base, **dict(zip(names, mid))}):
                continue
            if self._segment_collision(a, mid, base, names, budget) is None and \
                    self._segment_collision(mid, b, base, names, budget) is None:
                return [a, mid, b]
        raise PlanError("PATH_IN_COLLISION",
                        f"the straight path collides ({pair[0]} and {pair[1]}) and none of "
                        f"{DETOURS} detours is free")

    def _time(self, names, waypoints, vscale: float, ascale: float, budget: Budget):
        from ruckig import InputParameter, Ruckig, Synchronization, Trajectory

        n = len(names)
        lims = [self.limits[x] for x in names]
        otg = Ruckig(n)
        inp = InputParameter(n)
        inp.max_velocity = [l.max_velocity * vscale * LIMIT_MARGIN for l in lims]
        inp.max_acceleration = [l.max_acceleration * ascale * LIMIT_MARGIN for l in lims]
        inp.max_jerk = [l.max_jerk * ascale * LIMIT_MARGIN for l in lims]
        inp.synchronization = Synchronization.Phase
        points: list[m.TrajectoryPoint] = []
        t_offset = 0.0
        for a, b in zip(waypoints, waypoints[1:]):
            inp.current_position = [float(x) for x in a]
            inp.current_velocity = [0.0] * n
            inp.current_acceleration = [0.0] * n
            inp.target_position = [float(x) for x in b]
            inp.target_velocity = [0.0] * n
            inp.target_acceleration = [0.0] * n
            traj = Trajectory(n)
            try:
                calculate(otg, inp, traj)
            except OtgError as exc:  # every ruckig result, -101 (a ValueError) included
                raise PlanError("PLANNING_FAILED", f"the path could not be timed: {exc}") \
                    from None
            d = traj.duration
            if d <= 0.0:
                continue  # no motion in this segment
            k = 1
            while True:
                if k % 100 == 0:
                    budget.check()
                t = min(k * SAMPLE_PERIOD, d)
                p, v, acc = traj.at_time(t)
                for j, lim in enumerate(lims):
                    if lim.min_position is not None and not \
                            lim.min_position - 1e-9 <= p[j] <= lim.max_position + 1e-9:
                        raise PlanError("GOAL_OUT_OF_LIMITS",
                                        f"the time-parameterised path leaves the limits of "
                                        f"'{names[j]}'")
                points.append(m.TrajectoryPoint(
                    positions=list(p), velocities=list(v) if t < d else [0.0] * n,
                    accelerations=list(acc) if t < d else [0.0] * n,
                    time_from_start=t_offset + t))
                if t >= d:
                    break
                k += 1
            t_offset += d
        if not points:
            points.append(m.TrajectoryPoint(positions=[float(x) for x in waypoints[-1]],
                                            velocities=[0.0] * n, accelerations=[0.0] * n,
                                            time_from_start=SAMPLE_PERIOD))
        return points, t_offset
