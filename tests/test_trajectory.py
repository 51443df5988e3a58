"""Trajectory interpolation and the checks a goal must pass."""

import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from plem_runtime.description.loader import load
from plem_runtime.launch.description_to_plan import joints_from
from plem_runtime.control.trajectory import (
    INVALID_GOAL,
    INVALID_JOINTS,
    Point,
    Trajectory,
    TrajectoryError,
    validate,
)

JOINTS = {j.name: j for j in joints_from(load("indy7_v2_description")[0])}
NAMES = list(JOINTS)
HOME = [JOINTS[n].initial for n in NAMES]


def pts(*rows):
    return [Point(t, tuple(p), tuple(v) if v is not None else None,
                  tuple(a) if a is not None else None) for t, p, v, a in rows]


def test_cubic_and_quintic_hit_their_points():
    start = Point(0.0, (0.0,), (0.0,), (0.0,))
    cubic = Trajectory(start, pts((1.0, [1.0], [0.5], None), (2.0, [0.0], [0.0], None)))
    assert cubic.kind == "cubic"
    p, v, a = cubic.sample(1.0 - 1e-12)
    assert p[0] == pytest.approx(1.0) and v[0] == pytest.approx(0.5)
    quintic = Trajectory(start, pts((1.0, [1.0], [0.0], [2.0]),))
    assert quintic.kind == "quintic"
    p, v, a = quintic.sample(1.0 - 1e-9)
    assert (p[0], v[0], a[0]) == pytest.approx((1.0, 0.0, 2.0), abs=1e-6)
    assert quintic.sample(5.0) == ([1.0], [0.0], [0.0])


def test_positions_only_is_smooth_and_monotone():
    start = Point(0.0, (0.0,), (0.0,), (0.0,))
    traj = Trajectory(start, pts((1.0, [1.0], None, None), (2.0, [2.0], None, None),
                                 (3.0, [2.0], None, None)))
    assert traj.kind == "cubic-estimated"
    samples = [traj.sample(k / 100)[0][0] for k in range(301)]
    assert all(b >= a - 1e-12 for a, b in zip(samples, samples[1:]))  # no overshoot
    assert traj.sample(1.0)[1][0] == pytest.approx(1.0)  # the mean slope at the knot


@pytest.mark.parametrize("names,rows,code,fragment", [
    (["jointX"] + NAMES[1:], [(2.0, HOME, None, None)], INVALID_JOINTS, "unknown joint"),
    (NAMES, [(2.0, HOME, None, None), (1.0, HOME, None, None)], INVALID_GOAL,
     "point 1: time_from_start"),
    (NAMES, [(2.0, HOME[:5], None, None)], INVALID_GOAL, "point 0: 5 positions for 6"),
    (NAMES, [(2.0, [4.0] + HOME[1:], None, None)], INVALID_GOAL,
     "point 0, joint 'joint0': position 4.0000 is outside"),
    (NAMES, [(0.1, [1.0] + HOME[1:], None, None)], INVALID_GOAL,
     "joint 'joint0': acceleration"),
    (NAMES, [(2.0, HOME, [0.1] * 6, None)], INVALID_GOAL, "nonzero velocity"),
    (NAMES, [(0.0, [0.5] + HOME[1:], None, None)], INVALID_GOAL, "point 0 is at time 0"),
    (NAMES, [(2.0, [math.nan] + HOME[1:], None, None)], INVALID_GOAL, "positions is nan"),
    (NAMES, [], INVALID_GOAL, "no points"),
])
def test_rejections_name_the_point_and_joint(names, rows, code, fragment):
    with pytest.raises(TrajectoryError) as info:
        validate(names, pts(*rows), JOINTS, HOME, allow_nonzero_end_velocity=False)
    assert info.value.code == code and fragment in str(info.value)


def test_a_feasible_trajectory_is_built():
    target = [0.3, 0.2, -1.2, 0.1, -1.4, 0.5]
    traj = validate(NAMES, pts((3.0, target, None, None)), JOINTS, HOME,
                    allow_nonzero_end_velocity=False)
    assert traj.sample(3.0)[0] == pytest.approx(target)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-2.5, 2.5), min_size=6, max_size=6), st.floats(0.2, 5.0))
@example([0.0, 0.0, 0.0, 0.0, 1.5, 0.0], 1.6875)
def test_an_accepted_trajectory_stays_within_the_limits(target, duration):
    try:
        traj = validate(NAMES, pts((duration, target, None, None)), JOINTS, HOME,
                        allow_nonzero_end_velocity=False)
    except TrajectoryError:
        return
    from plem_runtime.control.trajectory import JOIN_SLACK

    # one point: the whole trajectory is the join from the current state, which validate lets
    # exceed the acceleration limit by JOIN_SLACK (found by hypothesis: joint4 to 1.5 rad in
    # 1.6875 s peaks at 1.029x; the RT driver's limiter enforces the limit itself)
    for k in range(401):
        p, v, a = traj.sample(duration * k / 400)
        for j, n in enumerate(NAMES):
            lim = JOINTS[n]
            assert lim.min_position - 1e-6 <= p[j] <= lim.max_position + 1e-6
            assert abs(v[j]) <= lim.max_velocity * 1.01
            assert abs(a[j]) <= lim.max_acceleration * JOIN_SLACK * 1.01


def test_the_join_to_the_first_point_may_exceed_the_acceleration_by_the_slack_only():
    """A streamed goal meets the arm some milliseconds after it was planned: its join may need
    a few percent more acceleration (JOIN_SLACK); more than that is still refused, and later
    segments get no slack."""
    from plem_runtime.control.trajectory import JOIN_SLACK

    amax = JOINTS[NAMES[0]].max_acceleration
    peak = 10 / math.sqrt(3)  # rest-to-rest quintic over 1 s: peak acceleration per rad

    def move(ratio, rows_after=()):
        target = list(HOME)
        target[0] += ratio * amax / peak
        rows = [(1.0, target, [0.0] * 6, [0.0] * 6), *rows_after]
        return validate(NAMES, pts(*rows), JOINTS, HOME, allow_nonzero_end_velocity=False)

    move(1.0 + (JOIN_SLACK - 1) / 2)  # within the slack: accepted
    with pytest.raises(TrajectoryError) as err:
        move(JOIN_SLACK + 0.05)
    assert "the current state to point 0" in str(err.value)
    over = list(HOME)
    over[0] += 1.02 * amax / peak
    with pytest.raises(TrajectoryError) as err:  # the same 2 % on a later segment: refused
        validate(NAMES, pts((1.0, HOME, [0.0] * 6, [0.0] * 6), (2.0, over, [0.0] * 6, [0.0] * 6)),
                 JOINTS, HOME, allow_nonzero_end_velocity=False)
    assert "point 0 to 1" in str(err.value)
