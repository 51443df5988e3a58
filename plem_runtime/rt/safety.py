"""The RT driver's last line of safety: a command filter that never lets a command outside the
joint limits reach the hardware.

Pure logic, no I/O. :class:`Limiter` keeps, per joint, the state of the stream it has sent to
the hardware (position ``p``, velocity ``v``, acceleration ``a``, as finite differences of what
was sent, one sample per cycle of length ``dt``). Every cycle it picks the next acceleration
``a'`` and sends ``p' = p + (v + a' dt) dt``. By construction the sent stream satisfies, exactly:

- jerk ``|a' - a| / dt <= J`` and acceleration ``|a'| <= A``;
- velocity ``|v'| <= V``: ``a'`` is also bounded so that the velocity can still be brought to
  rest under the jerk limit (``v' + a'^2 / 2J <= V``), which keeps every later cycle feasible;
- position within ``[min_position, max_position]``: ``a'`` is bounded so that a full braking
  manoeuvre (jerk-limited, acceleration-limited) from the new state stops inside the range,
  with a margin for the discrete steps. If a state were ever outside that envelope the filter
  brakes as hard as the limits allow and, as a last resort, clamps the position (counted as
  ``position_hard_clamp``; the property tests check it never happens).

Policy (documented in the README): commands are *limited*, not rejected. A target outside the
position range is clamped into it (``target_clamped``); a command that would need more jerk,
acceleration or velocity than allowed is followed as closely as the limits permit (``jerk``,
``acceleration``, ``velocity``, ``position`` count the cycles each bound was active). A
stationary target is approached without overshoot. NaN or inf is never passed on: the caller
switches to :meth:`Limiter.step_stop` and reports a fault.

:meth:`Limiter.step_stop` brings every joint to rest within the limits and holds it there: the
watchdog and every fault path use it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import repeat
from operator import lt

from plem_runtime.rt.otg import OtgError, update

INF = math.inf


@dataclass(frozen=True)
class AxisLimits:
    """One joint's limits: rad (m), rad/s, rad/s^2, rad/s^3. lo/hi are +-inf for a
    continuous joint."""

    lo: float
    hi: float
    v: float
    a: float
    j: float


def _sat(x: float, limit: float) -> float:
    return limit if x > limit else -limit if x < -limit else x


def _integrate(v: float, a: float, j: float, t: float) -> tuple[float, float, float]:
    """(distance, end velocity, end acceleration) after ``t`` s at constant jerk ``j``."""
    return v * t + a * t * t / 2 + j * t ** 3 / 6, v + a * t + j * t * t / 2, a + j * t


def _feedback_jerk(e_p: float, e_v: float, e_a: float, omega: float, j: float) -> float:
    """The jerk that brings a joint onto a command stream it is near: nested-saturation
    feedback on its errors (position, velocity, acceleration) from the stream, at bandwidth
    ``omega`` (rad/s), within 0.9 of the jerk limit ``j``; stable under saturation."""
    x1, x2, x3 = e_p * omega ** 3, e_v * omega * omega, e_a * omega
    l3 = 0.9 * j
    l2, l1 = l3 / 2.5, l3 / 6.25
    return -_sat(x3 + _sat(x2 + x3 + _sat(x1 + 2 * x2 + x3, l1), l2), l3)


def stop_time_bound(joints) -> float:
    """Seconds a category-1 stop can take from any state the limits allow, with margin:
    twice the slowest joint's braking time from full speed and acceleration, plus 50 ms.
    ``joints`` have ``max_velocity``, ``max_acceleration`` and ``max_jerk`` (the plan's
    JointPlans). Every stop timeout (the supervisor's, the node's forced exit, systemd's
    TimeoutStopSec) covers it."""
    worst = max((j.max_velocity / j.max_acceleration + 2 * j.max_acceleration / j.max_jerk
                 for j in joints), default=0.0)
    return 2 * worst + 0.05


def stop_distance(v: float, a: float, A: float, J: float) -> float:
    """Upper bound of the distance travelled in the + direction while braking to rest as hard
    as the limits allow, from velocity ``v`` and acceleration ``a`` (continuous time)."""
    dist = 0.0
    if a > 0:  # first take the acceleration back to zero
        t0 = a / J
        d0, v, a = _integrate(v, a, -J, t0)
        dist = max(dist, d0)
        a = 0.0
    if v <= 0:
        return max(dist, 0.0)
    if J * v < a * a / 2:  # decelerating harder than needed: release, rest before a = 0
        disc = max(a * a - 2 * J * v, 0.0)
        t = (-a - math.sqrt(disc)) / J
        d, _, _ = _integrate(v, a, J, t)
        return dist + max(d, 0.0)
    peak = -math.sqrt(J * v + a * a / 2)
    if peak >= -A:
        t1 = (a - peak) / J
        d1, v1, a1 = _integrate(v, a, -J, t1)
        d2, _, _ = _integrate(v1, a1, J, -a1 / J)
        return dist + d1 + d2
    t1 = (a + A) / J
    d1, v1, _ = _integrate(v, a, -J, t1)
    t2 = max((v1 - A * A / (2 * J)) / A, 0.0)
    d2, v2, _ = _integrate(v1, -A, 0.0, t2)
    d3, _, _ = _integrate(v2, -A, J, A / J)
    return dist + d1 + d2 + d3


class Limiter:
    """Per-joint jerk-limited command filter (see the module docstring).

    Tracking law: while the filter's state matches a feasible command stream, each command
    passes through unchanged. Out of sync (a jump, an infeasible stream, the start) it takes
    one step of a time-optimal jerk-limited trajectory (ruckig, per joint, offline-safe: no
    waypoints) from its state to the stream's current state, so it converges without
    overshoot or chatter. The bounds above are applied to that step as to any other: ruckig
    ignores position limits in its community build, the bounds do not.
    """

    KINDS = ("target_clamped", "jerk", "acceleration", "velocity", "position",
             "position_hard_clamp", "brake_infeasible")

    def __init__(self, limits: list[AxisLimits], dt: float, margin: float = 1e-4) -> None:
        self.limits = list(limits)
        self.dt = dt
        self.margin = margin  # rad kept free inside the position range
        n = len(self.limits)
        # beyond this distance from a bound no state the filter can be in needs checking
        self._reach = [lim.v * (3 * lim.a / lim.j + lim.v / lim.a) + 4 * lim.v * dt
                       + 4 * lim.a * dt * dt + 1e-6 for lim in self.limits]
        self.counts = dict.fromkeys(self.KINDS, 0)
        self._ruckig = None
        self._rk_state = None  # ruckig's state while a plan is being followed
        self._why: list[str | None] = [None] * n  # the bound that shaped the last step
        #: why ruckig could not plan the last step (None: it could); the driver faults on it
        self.plan_error: str | None = None
        self.reset([0.0] * n)

    def reset(self, positions) -> None:
        """Start from rest at ``positions`` (e.g. the measured state when commands start).
        A position outside the range is taken as it is: the filter then only moves inward."""
        n = len(self.limits)
        self.p = [float(x) for x in positions]
        self.v = [0.0] * n
        self.a = [0.0] * n
        self._tp = list(self.p)  # last target
        self._tv = [0.0] * n  # its finite-difference velocity
        self._taf = [0.0] * n  # the acceleration, smoothed
        self._gv = [0.0] * n  # the stream's given velocity and acceleration, last cycle
        self._ga = [0.0] * n
        self._rk_state = None
        self._resync = False  # the next sample of the stream is not one cycle after the last

    def resume_from(self, positions, velocities) -> None:
        """Restart the stream from the arm's measured state (after a stall of the loop: the
        arm moved, or stopped, while nothing was sent, and a stream continued from the last
        sent state would ask it for motion it no longer has). Velocities are taken within
        the limits and the acceleration from zero; every bound holds again from here on."""
        self.p = [float(x) for x in positions]
        self.v = [_sat(float(v), lim.v) if math.isfinite(v) else 0.0
                  for v, lim in zip(velocities, self.limits)]
        for i, lim in enumerate(self.limits):
            # a joint measured at a bound, still moving outwards (a servo's settling there):
            # no stream can stop it inside the range, so it restarts at rest
            if (self.p[i] >= lim.hi - self.margin and self.v[i] > 0) or \
                    (self.p[i] <= lim.lo + self.margin and self.v[i] < 0):
                self.v[i] = 0.0
        self.a = [0.0] * len(self.limits)
        self._rk_state = None
        # the command stream's own estimates (velocity, acceleration) stay: it ran on through
        # the stall, and its next sample is not one cycle after its last (no differencing)
        self._resync = True

    # the bounds on a' ----------------------------------------------------------------------
    def _velocity_bound(self, v: float, lim: AxisLimits) -> float:
        """Largest a' >= 0 with v' + a'^2/2J <= V (negative if v > V: brake)."""
        dt, J = self.dt, lim.j
        room = lim.v - v
        if room < 0:
            return room / dt
        return J * (-dt + math.sqrt(dt * dt + 2 * room / J))

    def _position_ok(self, p: float, v: float, a_new: float, bound: float,
                     lim: AxisLimits, slack: float) -> bool:
        """Can the joint, after taking a_new, still stop at or before ``bound`` (above)?
        ``slack`` scales the allowance for the discrete steps."""
        dt = self.dt
        v_new = v + a_new * dt
        p_new = p + v_new * dt
        allowance = slack * (2 * abs(v_new) * dt + 2 * lim.a * dt * dt)
        return p_new + stop_distance(v_new, a_new, lim.a, lim.j) + allowance <= bound

    def _upper(self, p, v, lo_a, hi_a, bound, lim) -> float | None:
        """The largest a' in [lo_a, hi_a] that keeps the joint able to stop before
        ``bound``; None when even lo_a cannot. States are chosen with twice the allowance
        the feasibility test needs, so the next cycle's test still passes."""
        if self._position_ok(p, v, hi_a, bound, lim, 2.0):
            return hi_a
        if not self._position_ok(p, v, lo_a, bound, lim, 1.0):
            return None
        if not self._position_ok(p, v, lo_a, bound, lim, 2.0):
            return lo_a
        good, bad = lo_a, hi_a
        for _ in range(16):
            mid = (good + bad) / 2
            if self._position_ok(p, v, mid, bound, lim, 2.0):
                good = mid
            else:
                bad = mid
        return good

    def _select(self, i: int, a_des: float) -> float:
        """Choose a' for joint i: the value nearest a_des inside every bound."""
        lim = self.limits[i]
        p, v, a = self.p[i], self.v[i], self.a[i]
        dt = self.dt
        lo_a, hi_a = a - lim.j * dt, a + lim.j * dt
        limiter = None
        if a_des > hi_a or a_des < lo_a:
            limiter = "jerk"
        if hi_a > lim.a:
            hi_a = lim.a
        if lo_a < -lim.a:
            lo_a = -lim.a
        if lo_a > hi_a:
            # the state's acceleration is beyond the limit (never from a state the filter
            # made): back inside it at once, rather than a jerk window that keeps it out
            lo_a = hi_a = max(-lim.a, min(lim.a, a))
        if limiter is None and not lo_a <= a_des <= hi_a:
            limiter = "acceleration"
        vb_hi = self._velocity_bound(v, lim)
        vb_lo = -self._velocity_bound(-v, lim)
        if vb_hi < hi_a:
            hi_a = vb_hi
        if vb_lo > lo_a:
            lo_a = vb_lo
        if lo_a > hi_a:  # cannot happen from a state the filter produced; stay safe
            lo_a = hi_a = min(max(-v / dt, lo_a), hi_a)
        if limiter is None and not lo_a <= a_des <= hi_a:
            limiter = "velocity"
        reach = self._reach[i]
        # the position range: a hard bound
        if lim.hi - p < reach:
            up = self._upper(p, v, lo_a, hi_a, lim.hi - self.margin, lim)
            if up is None:
                self.counts["brake_infeasible"] += 1
                hi_a = lo_a
            elif up < hi_a:
                hi_a = up
        if p - lim.lo < reach:
            dn = self._upper(-p, -v, -hi_a, -lo_a, -(lim.lo + self.margin), lim)
            if dn is None:
                self.counts["brake_infeasible"] += 1
                lo_a = hi_a
            elif -dn > lo_a:
                lo_a = -dn
        if lo_a > hi_a:
            lo_a = hi_a
        if a_des > hi_a:
            if limiter is None:
                limiter = "position"
            a_des = hi_a
        elif a_des < lo_a:
            if limiter is None:
                limiter = "position"
            a_des = lo_a
        self._why[i] = limiter
        return a_des

    def _advance(self, i: int, a_new: float) -> float:
        lim = self.limits[i]
        v_new = self.v[i] + a_new * self.dt
        p_new = self.p[i] + v_new * self.dt
        if p_new > lim.hi or p_new < lim.lo:
            # the last resort: the stream stops at the bound. It goes on from rest there:
            # the finite differences of the clamp (-416 rad/s^2 seen, after a stall) made the
            # next cycles' jerk window keep that acceleration, and the stream ran away
            # inwards at -13 rad/s
            self.counts["position_hard_clamp"] += 1
            p_new = min(max(p_new, lim.lo), lim.hi)
            v_new = a_new = 0.0
        self.p[i], self.v[i], self.a[i] = p_new, v_new, a_new
        return p_new

    # the two modes -------------------------------------------------------------------------
    def _otg(self):
        """The ruckig online generator used while out of sync (created on first use)."""
        if self._ruckig is None:
            from ruckig import InputParameter, OutputParameter, Ruckig, Synchronization

            n = len(self.limits)
            self._ruckig = Ruckig(n, self.dt)
            inp = InputParameter(n)
            # a little inside the limits, so that ruckig's samples pass the bounds untouched
            inp.max_velocity = [self.PLAN_SCALE * lim.v for lim in self.limits]
            inp.max_acceleration = [self.PLAN_SCALE * lim.a for lim in self.limits]
            inp.max_jerk = [self.PLAN_SCALE * lim.j for lim in self.limits]
            inp.synchronization = Synchronization.No
            self._inp, self._out = inp, OutputParameter(n)
        return self._ruckig, self._inp, self._out

    def _plan(self, targets_p, targets_v, targets_a, velocity_interface: bool = False):
        """One ruckig step from the filter's state; returns the next positions, or None when
        ruckig refuses the input (the caller falls back to braking)."""
        from ruckig import ControlInterface

        otg, inp, out = self._otg()
        inp.control_interface = (ControlInterface.Velocity if velocity_interface
                                 else ControlInterface.Position)
        if self._rk_state is not None:
            # continue ruckig's own (continuous) state: restarting every cycle from the
            # finite-difference state would lag behind it
            inp.current_position, inp.current_velocity, inp.current_acceleration = \
                self._rk_state
        else:
            # the continuous state equivalent to the finite-difference one: the sent stream
            # moves with v over the last step, so the velocity now is about v + a dt / 2
            dt = self.dt
            inp.current_position = self.p
            inp.current_velocity = [max(-lim.v, min(lim.v, v + a * dt / 2))
                                    for v, a, lim in zip(self.v, self.a, self.limits)]
            inp.current_acceleration = [max(-lim.a, min(lim.a, a))
                                        for a, lim in zip(self.a, self.limits)]
        inp.target_position = targets_p
        inp.target_velocity = targets_v
        inp.target_acceleration = targets_a
        try:
            update(otg, inp, out)
        except OtgError as exc:  # every failure, known to the binding or not
            self._rk_state = None
            self.plan_error = str(exc)
            return None
        planned = list(out.new_position)
        self._rk_state = (planned, list(out.new_velocity), list(out.new_acceleration))
        return planned

    def step(self, targets, velocities=None, accelerations=None) -> list[float]:
        """Follow ``targets`` (finite positions) as closely as the limits allow; returns the
        positions to send this cycle. ``velocities`` and ``accelerations``, when the
        controller sends them, are the stream's own derivatives at ``targets``: cleaner
        than differencing positions that come from another process's clock."""
        dt = self.dt
        n = len(self.limits)
        why: list[str | None] = [None] * n
        goals = [0.0] * n
        far: list[int] = []
        resync, self._resync = self._resync, False
        for i, target in enumerate(targets):
            lim = self.limits[i]
            t = target
            if t > lim.hi - self.margin:
                t = lim.hi - self.margin
                self.counts["target_clamped"] += 1
            elif t < lim.lo + self.margin:
                t = lim.lo + self.margin
                self.counts["target_clamped"] += 1
            tp0, tv0 = self._tp[i], self._tv[i]
            taf0 = self._taf[i]
            tj = 0.0
            if velocities is not None:
                gv = velocities[i]
                ga = accelerations[i] if accelerations is not None else \
                    self._ga[i] if resync else (gv - self._gv[i]) / dt
                tj = 0.0 if resync else (ga - self._ga[i]) / dt
                self._gv[i], self._ga[i] = gv, ga
                tv = gv - ga * dt / 2  # the finite-difference velocity of the last step
                ta = taf = ga
            elif resync:  # after a stall: keep the stream's estimates for this sample
                tv, taf = tv0, taf0
            else:
                tv = (t - tp0) / dt
                ta = (tv - tv0) / dt
                # a smoothed acceleration of the stream for the feedback law: a stream from
                # another process carries timing noise that its second difference blows up
                taf = taf0 + self.SMOOTHING * (ta - taf0)
            self._taf[i] = taf
            self._tp[i], self._tv[i] = t, tv  # the stream's state (ruckig's target)
            p, v, a = self.p[i], self.v[i], self.a[i]
            a_need = ((t - p) / dt - v) / dt
            if abs(a_need - a) > lim.j * dt:
                why[i] = "jerk"
            elif abs(a_need) > lim.a:
                why[i] = "acceleration"
            elif abs(v + a_need * dt) > lim.v:
                why[i] = "velocity"
            elif abs(tv - v) >= 1e-3:
                why[i] = "jerk"  # in range now, but the stream jumped: still catching up
            if why[i] is None:
                goals[i] = t  # in sync: the command itself
                continue
            e_p, e_v = p - tp0, v - tv0
            stationary = abs(tv) < 1e-12 and abs(tv0) < 1e-12  # floating-point residue
            if not stationary and abs(e_p) < self.NEAR_P and abs(e_v) < self.NEAR_V:
                # near the stream: the feedback law, plus the stream's own jerk when it is
                # known cleanly (given derivatives), so that it converges onto a moving stream
                u = _feedback_jerk(e_p, e_v, a - taf0, self.OMEGA, lim.j)
                a_des = a + (_sat(tj, lim.j) + u) * dt
                goals[i] = p + (v + a_des * dt) * dt
            else:
                far.append(i)
        if far:
            self._plan_far(far, goals)
        else:
            self._rk_state = None
        out = self._emit(goals, count=True, targets=self._tp, why=why, planned=far)
        if self._rk_state is not None:  # keep ruckig's view of the other joints current
            self._replan_from_state(range(n), skip=far)
        return out

    def _plan_far(self, far, goals) -> None:
        """The goals of the joints far from the stream (``far``): one ruckig step towards
        the stream's state (its velocity and acceleration clipped into the limits); where
        ruckig refuses, a braking step (the raw target, steered to by the bounds alone,
        drove a joint into the position bound's last resort). Built only when planning:
        the cycles in sync never pay for it."""
        scale = self.PLAN_SCALE
        tvs = [max(-scale * lim.v, min(scale * lim.v, tv))
               for tv, lim in zip(self._tv, self.limits)]
        tas = [max(-scale * lim.a, min(scale * lim.a, taf))
               for taf, lim in zip(self._taf, self.limits)]
        planned = self._plan(self._tp, tvs, tas)
        for i in far:
            goals[i] = planned[i] if planned is not None else self._brake_goal(i)

    PLAN_SCALE = 0.95
    #: Below these errors from a moving command stream the feedback law takes over from
    #: ruckig (ruckig trails a moving target; the feedback law converges onto it, and copes
    #: with the timing noise of a stream from another process, far above what the
    #: finite-difference jerk bound lets through: 1e-7 rad in a cycle is 100 rad/s^3). A
    #: stationary target is always ruckig's: it reaches it exactly, without overshoot.
    NEAR_P = 0.01  # rad
    NEAR_V = 0.1  # rad/s
    OMEGA = 15.0  # rad/s, the feedback law's bandwidth
    SMOOTHING = 0.1  # per cycle, of the stream's acceleration estimate

    #: A sent position further than this from the command counts as a limited command (rad).
    COUNT_TOLERANCE = 1e-4

    def _emit(self, goals, count: bool, targets=None, why=None, planned=None) -> list[float]:
        """Send ``goals`` through the bounds (a ruckig plan they change is dropped, to be
        replanned from where the joints are); with ``count``, a joint sent further than
        COUNT_TOLERANCE from its command counts once, under the limit that caused it."""
        dt = self.dt
        out = []
        dropped = []
        for i, goal in enumerate(goals):
            p, v = self.p[i], self.v[i]
            a_des = ((goal - p) / dt - v) / dt
            sent = self._advance(i, self._select(i, a_des))
            if abs(sent - goal) > 1e-12 and (planned is None or i in planned):
                dropped.append(i)
            if count and abs(sent - targets[i]) > self.COUNT_TOLERANCE:
                self.counts[self._why[i] or why[i] or "position"] += 1
            out.append(sent)
        if dropped and self._rk_state is not None:
            # replan only the joints the bounds changed, from where they are: the joints are
            # independent in ruckig (no synchronization), and restarting every joint's plan
            # from the finite-difference state each cycle made the others wander (measured:
            # a joint held at a position bound, with stalls, kept a stationary joint moving
            # +-0.2 rad about its target)
            self._replan_from_state(dropped)
        return out

    def _replan_from_state(self, joints, skip=()) -> None:
        """Set ruckig's state of ``joints`` (but those in ``skip``) to the filter's (the
        continuous velocity of the last step is about ``v + a dt / 2``): ruckig plans them
        again from where they are."""
        rp, rv, ra = self._rk_state
        dt = self.dt
        for i in joints:
            if i not in skip:
                rp[i], rv[i], ra[i] = self.p[i], self.v[i] + self.a[i] * dt / 2, self.a[i]

    def step_stop(self) -> list[float]:
        """Brake every joint to rest within the limits, then hold."""
        n = len(self.limits)
        for i in range(n):
            self._tp[i], self._tv[i], self._taf[i] = self.p[i], 0.0, 0.0
        if self.at_rest:
            self._rk_state = None
            return self._emit(list(self.p), count=False)
        planned = self._plan(self.p, [0.0] * n, [0.0] * n, velocity_interface=True)
        if planned is None:  # ruckig refused: a jerk-aware braking law instead
            planned = [self._brake_goal(i) for i in range(n)]
        # braking is not the clamp of a command: not counted
        return self._emit(planned, count=False)

    def _brake_goal(self, i: int) -> float:
        """Joint i's next position under a jerk-aware braking law (without ruckig; the
        bounds then shape it like any goal)."""
        lim, v, dt = self.limits[i], self.v[i], self.dt
        a_des = -v / dt if abs(v) < lim.j * dt * dt else \
            -math.copysign(math.sqrt(2 * lim.j * abs(v)), v)
        return self.p[i] + (v + a_des * dt) * dt

    def release(self) -> None:
        """Drop the ruckig objects (at shutdown, before the interpreter exits: nanobind
        reports the instances still alive then). A later step creates them again."""
        self._ruckig = None
        self._inp = self._out = None
        self._rk_state = None

    @property
    def at_rest(self) -> bool:
        # (C-level: ``abs(v) < 1e-9`` for each, False for a NaN as the comparison is)
        return all(map(lt, map(abs, self.v), repeat(1e-9))) and \
            all(map(lt, map(abs, self.a), repeat(1e-6)))
