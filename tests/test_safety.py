"""The RT driver's safety filter: hypothesis generates hostile command streams and limits,
and nothing that leaves the filter may break a position, velocity, acceleration or jerk limit
(as seen from the sent stream itself, by finite differences)."""

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from plem_runtime.rt.safety import AxisLimits, Limiter, stop_distance

DT = 0.001
REL = 1e-6  # floating-point slack of finite differences


@st.composite
def limits(draw):
    lo = draw(st.floats(-4, 1))
    return AxisLimits(lo=lo, hi=lo + draw(st.floats(0.02, 6)), v=draw(st.floats(0.05, 6)),
                      a=draw(st.floats(0.2, 30)), j=draw(st.floats(2, 1000)))


@st.composite
def hostile_stream(draw, lim: AxisLimits, n: int):
    """Jumps far outside the range, spikes, ramps faster than allowed, and stops."""
    pieces = []
    value = draw(st.floats(lim.lo, lim.hi))
    while len(pieces) < n:
        kind = draw(st.sampled_from(["jump", "hold", "ramp", "spike", "noise"]))
        length = draw(st.integers(1, 120))
        if kind == "jump":
            value = draw(st.floats(lim.lo - 3, lim.hi + 3))
            pieces += [value] * length
        elif kind == "hold":
            pieces += [value] * length
        elif kind == "ramp":
            rate = draw(st.floats(-20, 20))
            for _ in range(length):
                value += rate * DT
                pieces.append(value)
        elif kind == "spike":
            pieces += [draw(st.floats(lim.lo - 10, lim.hi + 10)), value]
        else:
            amp = draw(st.floats(0, 0.5))
            pieces += [value + amp * math.sin(k) for k in range(length)]
    return pieces[:n]


def check(sent, start, lim):
    p0, v0, a0 = start, 0.0, 0.0
    for p in sent:
        assert lim.lo - 1e-12 <= p <= lim.hi + 1e-12, (p, lim)
        v = (p - p0) / DT
        a = (v - v0) / DT
        j = (a - a0) / DT
        assert abs(v) <= lim.v * (1 + REL) + 1e-9, (v, lim)
        assert abs(a) <= lim.a * (1 + REL) + 1e-6, (a, lim)
        assert abs(j) <= lim.j * (1 + REL) + 1e-3, (j, lim)
        p0, v0, a0 = p, v, a


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.large_base_example])
@given(st.data())
def test_hostile_streams_never_pass_a_limit(data):
    lim = data.draw(limits())
    start = data.draw(st.floats(lim.lo + 2e-4, lim.hi - 2e-4))
    stream = data.draw(hostile_stream(lim, 600))
    stop_at = data.draw(st.integers(100, 700))
    f = Limiter([lim], DT)
    f.reset([start])
    sent = []
    for k, target in enumerate(stream):
        sent.append((f.step_stop() if k >= stop_at else f.step([target]))[0])
    check(sent, start, lim)
    assert f.counts["position_hard_clamp"] == 0


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.large_base_example])
@given(st.data())
def test_several_joints_are_independent_and_safe(data):
    lims = [data.draw(limits()) for _ in range(7)]
    starts = [data.draw(st.floats(lim.lo + 2e-4, lim.hi - 2e-4)) for lim in lims]
    streams = [data.draw(hostile_stream(lim, 300)) for lim in lims]
    f = Limiter(lims, DT)
    f.reset(starts)
    sent = [f.step([s[k] for s in streams]) for k in range(300)]
    for i, lim in enumerate(lims):
        check([row[i] for row in sent], starts[i], lim)


def test_a_feasible_stream_passes_unchanged():
    lim = AxisLimits(-3, 3, 2, 5, 50)
    f = Limiter([lim], DT)
    f.reset([0.0])
    # smooth and feasible from rest: 0.05 (wt - sin wt), w = 2: v <= 0.2, a <= 0.2, j <= 0.4
    stream = [0.05 * (2 * k * DT - math.sin(2 * k * DT)) for k in range(1, 3000)]
    sent = [f.step([t])[0] for t in stream]
    assert sent == stream
    assert sum(f.counts.values()) == 0


def test_a_step_is_reached_without_overshoot_and_counted():
    lim = AxisLimits(-3, 3, 2, 5, 50)
    f = Limiter([lim], DT)
    f.reset([0.0])
    sent = [f.step([1.0])[0] for _ in range(3000)]
    assert max(sent) <= 1.0 + 1e-4 and abs(sent[-1] - 1.0) < 1e-4
    assert f.counts["jerk"] > 0
    check(sent, 0.0, lim)


def test_a_moving_stream_is_caught_up_with_after_a_jerk_clamp():
    """A cubic from rest starts with an acceleration step (infinite jerk): the filter falls
    a little behind, then converges back onto the moving stream."""
    lim = AxisLimits(-3, 3, 2.6, 5.2, 52)
    f = Limiter([lim], DT)
    f.reset([0.0])
    stream = [0.15 * min(k * DT, 2) ** 2 - 0.05 * min(k * DT, 2) ** 3 for k in range(1, 2500)]
    sent = [f.step([t])[0] for t in stream]
    errors = [abs(a - b) for a, b in zip(sent, stream)]
    assert max(errors) < 1e-3 and errors[1900] < 2e-4 and errors[-1] < 1e-6
    check(sent, 0.0, lim)


def test_targets_outside_the_range_are_clamped_and_counted():
    lim = AxisLimits(-1, 1, 2, 5, 50)
    f = Limiter([lim], DT)
    f.reset([0.0])
    sent = [f.step([5.0])[0] for _ in range(3000)]
    assert max(sent) <= 1.0 and 1.0 - sent[-1] < 1e-3  # held just inside the range
    assert f.counts["target_clamped"] == 3000


def test_stop_brakes_within_limits_and_holds():
    lim = AxisLimits(-10, 10, 2, 5, 50)
    f = Limiter([lim], DT)
    f.reset([0.0])
    for k in range(800):
        f.step([2.0 * k * DT])  # moving at 2 rad/s
    moving = f.p[0]
    sent = [f.step_stop()[0] for _ in range(2000)]
    assert f.at_rest and sent[-1] == sent[-2]
    assert sent[-1] - moving < 2.0 ** 2 / 5 + 2.0 * 5 / 50 + 0.01  # stopped in about v^2/2A


def test_stop_distance_bounds_a_simulated_braking():
    for v, a in [(2.0, 0.0), (2.0, 5.0), (0.5, -5.0), (0.0, 3.0), (1.0, -1.0)]:
        lim = AxisLimits(-100, 100, 3, 5, 50)
        f = Limiter([lim], DT)
        f.reset([0.0])
        f.v, f.a = [v], [a]
        for _ in range(5000):
            f.step_stop()
        scale = Limiter.PLAN_SCALE  # braking plans run a little inside the limits
        assert f.p[0] <= stop_distance(v, a, 5 * scale, 50 * scale) + 4 * v * DT + 5e-4


def test_a_joint_held_at_a_bound_through_stalls_does_not_move_the_others():
    """Measured on an FR3 in simulation: two joints start at a position bound (the range
    excludes 0), the loop stalls now and then and the stream restarts from the measured
    state. Restarting every joint's plan whenever a bound shaped one joint made a joint with
    a stationary target wander +-0.2 rad about it, for ever. Seeded; a budget of cycles."""
    import random

    from plem_runtime.plan import JointPlan
    from plem_runtime.rt.backends.sim import SimulatedArm

    ranges = [(-2.74, 2.74, 2.62), (-1.78, 1.78, 2.62), (-2.9, 2.9, 2.62),
              (-3.04, -0.1518, 2.62), (-2.8, 2.8, 5.26), (0.5445, 4.52, 4.18),
              (-3.0, 3.0, 5.26)]
    joints = [JointPlan(name=f"j{i}", type="revolute", min_position=lo, max_position=hi,
                        max_velocity=v, max_acceleration=2 * v, max_jerk=20 * v,
                        initial=min(max(0.0, lo), hi))
              for i, (lo, hi, v) in enumerate(ranges)]
    limiter = Limiter([AxisLimits(j.min_position, j.max_position, j.max_velocity,
                                  j.max_acceleration, j.max_jerk) for j in joints], 0.001)
    arm = SimulatedArm(joints)
    arm.connect()
    rnd = random.Random(1)
    t = 0.0
    state = arm.read_state(t)
    limiter.reset(state.position)
    out = list(state.position)
    start = list(state.position)
    late = []
    for k in range(8000):
        stall = rnd.random() < 0.01
        t += rnd.uniform(0.006, 0.02) if stall else 0.001
        state = arm.read_state(t)
        if stall and not limiter.at_rest and any(
                abs(p - c) > 0.001 for p, c in zip(state.position, out)):
            limiter.resume_from(state.position, state.velocity)  # as the RT driver does
            out = list(state.position)
        s = min(t / 1.5, 1.0)
        target = list(start)
        target[0] = 0.3 * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
        out = limiter.step(target)
        arm.write_command(out, False)
        if t > 3.0:
            late.append(state.position[0])
    assert late and max(abs(p - 0.3) for p in late) < 1e-3, (min(late), max(late))
    assert limiter.counts["position_hard_clamp"] == 0, limiter.counts


def test_after_the_last_resort_the_stream_never_runs_away():
    """Found by the state machine: after a stall left a joint moving fast just short of a
    bound, the hard clamp's finite differences (-416 rad/s^2) became the stream's state,
    its jerk window kept that acceleration, and the braking stream ran inwards to -13 rad/s
    (the limit was 3.14). After the last resort the stream goes on from rest at the bound."""
    lim = AxisLimits(lo=-3.054, hi=3.054, v=3.14, a=6.28, j=62.8)
    f = Limiter([lim], DT)
    f.resume_from([3.04], [2.5])  # 14 mrad from the bound at 2.5 rad/s: no stop can make it
    sent = [f.step_stop()[0] for _ in range(3000)]
    assert f.counts["position_hard_clamp"] >= 1
    velocities = [(b - a) / DT for a, b in zip(sent, sent[1:])]
    assert max(map(abs, velocities)) <= lim.v * (1 + REL), max(map(abs, velocities))
    assert all(abs(v) <= lim.v for v in f.v) and f.at_rest
    assert lim.lo <= sent[-1] <= lim.hi
    # once back inside its envelope, the stream keeps the limits again
    clamp = max(k for k, p in enumerate(sent) if p == lim.hi)
    check(sent[clamp + 1:], sent[clamp], lim)


def test_a_target_ruckig_refuses_is_braked_from_not_driven_to():
    """When ruckig refuses to plan towards a far target (a -101, an input it rejects), the
    joint went to the raw target, shaped by the bounds alone: fast towards a bound, it
    reached the position bound's last resort (a hard clamp). Now it brakes, within the
    limits, and holds."""
    lim = AxisLimits(-1, 1, 2, 5, 50)
    f = Limiter([lim], DT)
    f.reset([0.0])
    sent = [f.step([0.9])[0] for _ in range(250)]  # on its way at speed
    assert f.v[0] > 0.5
    f._plan = lambda *a, **k: None  # ruckig refuses from now on
    sent += [f.step([1.0])[0] for _ in range(3000)]
    assert f.counts["position_hard_clamp"] == 0
    assert max(sent) < 1.0 and abs(f.v[0]) < 1e-6
    check(sent, 0.0, lim)
