"""The planner in process: goals, failures, collision, time parameterisation within the
limits (property-tested), solver plugin errors, and the caps on the times a caller gives."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from plem_runtime.bus import messages as m
from plem_runtime.motion.collision import SelfCollision, segment_distance
from plem_runtime.description.loader import load
from plem_runtime.errors import ComponentError
from plem_runtime.description.kinematics_config import GroupKinematics, KinematicsConfig
from plem_runtime.launch.description_to_plan import joints_from
from plem_runtime.motion.kinematics import NumericalIK
from plem_runtime.motion.planning import (
    DEFAULT_PLANNING_TIME,
    IK_TIMEOUT_CAP,
    LIMIT_MARGIN,
    PLANNING_TIME_CAP,
    PlanError,
    Planner,
)


@pytest.fixture(scope="module")
def setup():
    d, _ = load("indy7_v2_description")
    joints = joints_from(d)
    planner = Planner(d.model, d.srdf, joints, d.kinematics)
    home = {j.name: j.initial for j in joints}
    return planner, home, {j.name: j for j in joints}


def colliding_state(planner, home, seed=0):
    rng = np.random.default_rng(seed)
    lim = planner.limits
    for _ in range(20000):
        q = {n: float(rng.uniform(lim[n].min_position, lim[n].max_position)) for n in home}
        if planner.collision.in_collision(q):
            return q
    raise AssertionError("no colliding state found")


def within_limits(reply, limits, vscale=1.0, ascale=1.0):
    for p in reply.points:
        for name, x, v, a in zip(reply.joint_names, p.positions, p.velocities,
                                 p.accelerations):
            lim = limits[name]
            assert lim.min_position - 1e-9 <= x <= lim.max_position + 1e-9
            assert abs(v) <= lim.max_velocity * vscale * LIMIT_MARGIN * 1.001
            assert abs(a) <= lim.max_acceleration * ascale * LIMIT_MARGIN * 1.001
    times = [p.time_from_start for p in reply.points]
    assert all(b > a for a, b in zip(times, times[1:])) and times[0] > 0


def test_segment_distance():
    assert segment_distance((0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)) == pytest.approx(1)
    assert segment_distance((0, 0, 0), (1, 0, 0), (0.5, -1, 1), (0.5, 1, 1)) == pytest.approx(1)
    assert segment_distance((0, 0, 0), (0, 0, 0), (3, 4, 0), (3, 4, 0)) == pytest.approx(5)


def test_the_collision_checks_frames_match_the_chains(setup):
    """TreeFK (plain floats, every link) against the chain's numpy frames, on every link of
    the arm, and a prismatic and a mimic joint of a URDF of its own."""
    from plem_runtime.description.urdf_model import parse_urdf
    from plem_runtime.motion.collision import TreeFK
    from plem_runtime.motion.kinematics import Chain

    planner, home, limits = setup
    chain = planner.groups["arm"].chain
    tree = TreeFK(planner.collision.model)
    rng = np.random.default_rng(2)
    for _ in range(50):
        q = chain.random(rng)
        frames = tree.frames(dict(zip(chain.names, q)))
        for link, t in chain.frames(q).items():
            assert frames[link] == pytest.approx(t, abs=1e-12), link
    model, _ = parse_urdf("""<robot name="pm">
      <link name="a"/><link name="b"/><link name="c"/>
      <joint name="slide" type="prismatic"><parent link="a"/><child link="b"/>
        <origin xyz="0 0 0.2" rpy="0 1.5707963 0"/><axis xyz="0 3 4"/>
        <limit lower="0" upper="1" velocity="1" effort="1"/></joint>
      <joint name="twin" type="revolute"><parent link="b"/><child link="c"/>
        <origin xyz="0.1 0 0"/><mimic joint="slide"/><axis xyz="0 0 1"/>
        <limit lower="-1" upper="1" velocity="1" effort="1"/></joint>
    </robot>""")
    frames = TreeFK(model).frames({"slide": 0.5, "twin": 0.9})
    assert frames["b"][:3, 3] == pytest.approx(
        [0.0, 0.0, 0.2] + frames["b"][:3, :3] @ np.array([0, 0.6, 0.8]) * 0.5)
    assert frames["c"][:3, :3] == pytest.approx(frames["b"][:3, :3])  # a mimic: held at 0


def test_named_joint_and_pose_goals(setup):
    planner, home, limits = setup
    r = planner.plan(m.PlanRequest(named_state="zero"), home)
    assert r.ok and r.joint_names == list(home) and r.duration > 0
    assert r.points[-1].positions == pytest.approx([0.0] * 6)
    within_limits(r, limits)
    r = planner.plan(m.PlanRequest(joint_positions={"joint0": 0.8}), home)
    assert r.points[-1].positions[0] == pytest.approx(0.8)
    assert r.points[-1].positions[1:] == pytest.approx(list(home.values())[1:])
    pose = m.PoseGoal(position=[0.4, 0.1, 0.6])
    r = planner.plan(m.PlanRequest(pose=pose), home)
    final = dict(zip(r.joint_names, r.points[-1].positions))
    pos, _ = planner.fk("arm", final)
    assert pos == pytest.approx([0.4, 0.1, 0.6], abs=1e-3)


def test_scaling_slows_the_plan(setup):
    planner, home, limits = setup
    fast = planner.plan(m.PlanRequest(named_state="zero"), home)
    slow = planner.plan(m.PlanRequest(named_state="zero", max_velocity_scaling_factor=0.3,
                                      max_acceleration_scaling_factor=0.3), home)
    assert slow.duration > 2 * fast.duration
    within_limits(slow, limits, 0.3, 0.3)


@pytest.mark.parametrize("req,code", [
    (m.PlanRequest(group="legs", named_state="home"), "UNKNOWN_GROUP"),
    (m.PlanRequest(named_state="dance"), "UNKNOWN_STATE"),
    (m.PlanRequest(joint_positions={"joint0": 4.0}), "GOAL_OUT_OF_LIMITS"),
    (m.PlanRequest(joint_positions={"jointX": 0.0}), "INVALID_REQUEST"),
    (m.PlanRequest(), "INVALID_REQUEST"),
    (m.PlanRequest(named_state="home", max_velocity_scaling_factor=0.0), "INVALID_REQUEST"),
    (m.PlanRequest(pose=m.PoseGoal(position=[3.0, 0, 0])), "NO_IK_SOLUTION"),
])
def test_specific_failures(setup, req, code):
    planner, home, _ = setup
    with pytest.raises(PlanError) as info:
        planner.plan(req, home)
    assert info.value.code == code and info.value.reason


def test_goal_in_collision_is_rejected_naming_the_pair(setup):
    planner, home, _ = setup
    bad = colliding_state(planner, home)
    with pytest.raises(PlanError) as info:
        planner.plan(m.PlanRequest(joint_positions=bad), home)
    assert info.value.code == "GOAL_IN_COLLISION" and " and " in info.value.reason


def test_a_path_through_collision_is_detoured_or_refused(setup):
    planner, home, _ = setup
    rng = np.random.default_rng(5)
    lim = planner.limits
    names = list(home)
    for _ in range(5000):  # two free states whose straight line collides
        a = {n: float(rng.uniform(lim[n].min_position, lim[n].max_position)) for n in names}
        b = {n: float(rng.uniform(lim[n].min_position, lim[n].max_position)) for n in names}
        if planner._collides(a) or planner._collides(b):
            continue
        if planner._segment_collision(np.array(list(a.values())), np.array(list(b.values())),
                                      a, names):
            break
    else:
        pytest.skip("no colliding straight line found")
    try:
        r = planner.plan(m.PlanRequest(joint_positions=b), a)
    except PlanError as exc:
        assert exc.code == "PATH_IN_COLLISION"
        return
    # a detour: every point of the plan is collision-free
    for p in r.points:
        assert planner._collides(dict(zip(r.joint_names, p.positions))) is None


def test_disabled_pairs_are_not_checked(setup):
    planner, home, _ = setup
    bad = colliding_state(planner, home)
    pair = planner.collision.in_collision(bad)
    everything = {frozenset((a, b)) for a in planner.model.links for b in planner.model.links}
    free = SelfCollision(planner.model, everything)
    assert pair is not None and free.in_collision(bad) is None


@pytest.mark.parametrize("package", ["indy7_v2_description", "indyrp2_v2_description"])
def test_the_broad_phase_finds_every_pair_the_full_check_finds(package):
    """Issue 31: capsules whose centres lie further apart than their reaches are not
    measured. On random states, near misses included (scaled towards a colliding one), the
    pairs found are every pair the segment distance alone finds."""
    from plem_runtime.motion.collision import CONTACT_SLACK

    d, _ = load(package)
    joints = joints_from(d)
    check = SelfCollision(d.model, set())
    world_of = check._world

    def brute(values):
        world = world_of(check.fk.frames_floats(values))
        return [(a, b) for a, b in check.pairs
                if any(segment_distance(pa, qa, pb, qb) < ra + rb - CONTACT_SLACK
                       for pa, qa, ra in world[a] for pb, qb, rb in world[b])]
    rng = np.random.default_rng(7)
    hits = 0
    for k in range(1500):
        values = {j.name: float(rng.uniform(j.min_position, j.max_position)) * (k % 5 + 1) / 5
                  for j in joints}
        want = brute(values)
        assert check.colliding_pairs(values) == want, values
        hits += bool(want)
    assert hits > 10  # the states reached collisions, not only free space


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.floats(-2.9, 2.9), min_size=6, max_size=6), st.floats(0.1, 1.0),
       st.floats(0.1, 1.0))
def test_planned_trajectories_stay_within_every_limit(setup, goal, vs, acs):
    planner, home, limits = setup
    try:
        r = planner.plan(m.PlanRequest(joint_positions=dict(zip(home, goal)),
                                       max_velocity_scaling_factor=vs,
                                       max_acceleration_scaling_factor=acs), home)
    except PlanError as exc:
        assert exc.code in ("GOAL_IN_COLLISION", "PATH_IN_COLLISION", "GOAL_OUT_OF_LIMITS")
        return
    within_limits(r, limits, vs, acs)
    assert r.points[-1].positions == pytest.approx(goal, abs=1e-6)


def test_ik_and_fk_round_trip(setup):
    planner, home, _ = setup
    pos, quat = planner.fk("arm", home)
    q = planner.ik("arm", pos, quat, home)
    assert planner.fk("arm", q)[0] == pytest.approx(pos, abs=2e-4)


def test_an_unknown_solver_is_a_startup_error():
    d, _ = load("indy7_v2_description")
    cfg = KinematicsConfig({"arm": GroupKinematics(kinematics_solver="trac_ik/TRAC_IK")})
    with pytest.raises(ComponentError) as info:
        Planner(d.model, d.srdf, joints_from(d), cfg)
    err = info.value
    assert "trac_ik/TRAC_IK" in err.title and "kdl_kinematics_plugin" in err.why


def test_a_frame_link_without_collision_geometry_is_not_warned_about(setup):
    planner, _, _ = setup  # tcp has no <collision>: nothing to check, as in MoveIt
    assert not any("no collision geometry" in w for w in planner.warnings), planner.warnings


def _with_groups(d, *groups):
    import msgspec

    return msgspec.structs.replace(d.srdf, groups=tuple(groups))


@pytest.mark.parametrize("how", ["joints", "links", "subgroup"])
def test_groups_given_as_joints_links_or_subgroups_get_their_chain(how):
    """MoveIt derives a group's chain from its joints, links or subgroups; a joint-list group
    (Doosan's SRDF) planned named states but failed IK and FK ("has no chain")."""
    from plem_runtime.description.srdf import Group, group_chain

    d, _ = load("indy7_v2_description")
    joints = tuple(f"joint{i}" for i in range(6))
    if how == "joints":
        groups = [Group(name="arm", joints=joints + ("tcp_joint",))]
    elif how == "links":
        groups = [Group(name="arm", links=tuple(f"link{i}" for i in range(1, 7)) + ("tcp",))]
    else:
        groups = [Group(name="lower", joints=joints[:3]),
                  Group(name="upper", joints=joints[3:] + ("tcp_joint",)),
                  Group(name="arm", subgroups=("lower", "upper"))]
    srdf = _with_groups(d, *groups)
    assert group_chain(srdf, d.model, "arm") == ("link0", "tcp")
    planner = Planner(d.model, srdf, joints_from(d), d.kinematics)
    reference = Planner(d.model, d.srdf, joints_from(d), d.kinematics)
    home = {f"joint{i}": 0.3 * (i % 3) - 0.2 for i in range(6)}
    pos, quat = planner.fk("arm", home)
    assert pos == pytest.approx(reference.fk("arm", home)[0], abs=1e-9)
    q = planner.ik("arm", pos, quat, {n: 0.0 for n in home}, timeout=5.0)
    assert planner.fk("arm", q)[0] == pytest.approx(pos, abs=2e-4)


def test_a_group_that_is_not_a_serial_chain_says_why(make_pkg):
    from plem_runtime.description.loader import validate
    from plem_runtime.description.srdf import Group, group_chain

    d, _ = load("indy7_v2_description")
    gap = _with_groups(d, Group(name="arm", joints=("joint0", "joint2")))
    assert "leaves out joint 'joint1'" in group_chain(gap, d.model, "arm")
    planner = Planner(d.model, gap, joints_from(d), d.kinematics)
    with pytest.raises(PlanError) as info:
        planner.fk("arm", {})
    assert "leaves out joint 'joint1'" in info.value.reason
    # the validator says it too (PLEM507, a warning: named states still plan)
    pkg = make_pkg()
    srdf = next((pkg / "srdf").glob("*.srdf"))
    text = srdf.read_text()
    start = text.index("<group name=")
    end = text.index("</group>", start) + len("</group>")
    srdf.write_text(text[:start] + '<group name="arm"><joint name="joint0"/>'
                    '<joint name="joint2"/></group>' + text[end:])
    report = validate(str(pkg))
    f = next(f for f in report.findings if f.code == "PLEM507")
    assert report.ok and "leaves out joint 'joint1'" in f.why and f.line


# --- caps and the stop event (issue 27.4) ----------------------------------------------------
UNREACHABLE = [4.0, 0.0, 0.0]  # m: the arm reaches about 1 m


def in_thread(call):
    """Run ``call`` in a daemon thread; (thread, outcomes). An outcome is the return value
    or the exception raised."""
    import threading

    outcomes: list = []

    def run():
        try:
            outcomes.append(call())
        except Exception as exc:
            outcomes.append(exc)
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, outcomes


@pytest.mark.parametrize("asked,seconds,capped", [
    (None, 0.05, False), (0, 0.05, False), (0.5, 0.5, False), (1e6, IK_TIMEOUT_CAP, True),
    (math.inf, IK_TIMEOUT_CAP, True)])
def test_an_ik_timeout_is_the_default_or_capped(setup, asked, seconds, capped):
    """None or 0 is kinematics_solver_timeout (MoveIt's meaning); beyond the cap, the cap,
    and the note says so."""
    planner = setup[0]
    got, note = planner.ik_timeout("arm", asked)
    assert got == pytest.approx(seconds) and ("capped" in note) is capped, note


@pytest.mark.parametrize("asked", [-1.0, math.nan, "1", True])
def test_a_time_that_is_not_seconds_is_refused(setup, asked):
    planner = setup[0]
    with pytest.raises(PlanError) as info:
        planner.ik_timeout("arm", asked)
    assert info.value.code == "INVALID_REQUEST" and "timeout" in info.value.reason
    with pytest.raises(PlanError) as info:
        planner.planning_time(asked)
    assert info.value.code == "INVALID_REQUEST" and "allowed_planning_time" in \
        info.value.reason


def test_a_longer_configured_ik_timeout_stands():
    """The integrator's kinematics_solver_timeout is the default, and the cap when longer."""
    d, _ = load("indy7_v2_description")
    cfg = KinematicsConfig({"arm": GroupKinematics(kinematics_solver_timeout=3.0)})
    planner = Planner(d.model, d.srdf, joints_from(d), cfg)
    assert planner.ik_timeout("arm", None) == (3.0, "")
    assert planner.ik_timeout("arm", 2.0) == (2.0, "")
    assert planner.ik_timeout("arm", 10.0)[0] == 3.0


def test_a_huge_ik_timeout_on_an_unreachable_pose_ends_at_the_cap(setup):
    """timeout 1e6 s ran for 1e6 s (a worker of the planner's held for 11 days)."""
    planner, home, _ = setup
    thread, outcomes = in_thread(lambda: planner.ik("arm", UNREACHABLE, None, home,
                                                    timeout=1e6))
    thread.join(60)
    assert outcomes, "the IK call did not end"
    exc = outcomes[0]
    assert isinstance(exc, PlanError) and exc.code == "NO_IK_SOLUTION", exc
    assert f"within {IK_TIMEOUT_CAP:g} s" in exc.reason and "capped" in exc.reason, exc.reason


def test_the_solver_abandons_on_the_stop_event(setup):
    """An unbounded search (timeout inf) ends once stop is set, with no answer."""
    import threading

    planner = setup[0]
    chain = planner.groups["arm"].chain
    target = np.eye(4)
    target[:3, 3] = UNREACHABLE
    stop = threading.Event()
    solver = NumericalIK(chain, GroupKinematics())
    thread, outcomes = in_thread(lambda: solver.solve(target, np.zeros(chain.dof),
                                                      timeout=math.inf, stop=stop))
    stop.set()
    thread.join(60)
    assert outcomes == [None]


@pytest.mark.parametrize("req", [m.PlanRequest(named_state="zero"),
                                 m.PlanRequest(pose=m.PoseGoal(position=UNREACHABLE))])
def test_a_stopping_planner_abandons_plans_and_ik(req):
    import threading

    d, _ = load("indy7_v2_description")
    stop = threading.Event()
    planner = Planner(d.model, d.srdf, joints_from(d), d.kinematics, stop=stop)
    home = {j.name: j.initial for j in joints_from(d)}
    stop.set()
    with pytest.raises(PlanError) as info:
        planner.plan(req, home)
    assert info.value.code == "PREEMPTED" and "stopping" in info.value.reason
    with pytest.raises(PlanError) as info:
        planner.ik("arm", UNREACHABLE, None, home, timeout=1e6)
    assert info.value.code == "PREEMPTED"


def test_planning_time_is_capped_and_kept(setup):
    planner, home, _ = setup
    reply = planner.plan(m.PlanRequest(named_state="zero", allowed_planning_time=1e6), home)
    assert reply.ok and f"capped at {PLANNING_TIME_CAP:g} s" in reply.reason, reply.reason
    assert planner.planning_time(0) == (DEFAULT_PLANNING_TIME, "")
    with pytest.raises(PlanError) as info:  # spent before the path is checked
        planner.plan(m.PlanRequest(named_state="zero", allowed_planning_time=1e-9), home)
    assert info.value.code == "TIMED_OUT" and "planning" in info.value.reason


def test_a_scaling_below_one_percent_is_refused(setup):
    """1e-5 made ruckig raise (-101, a trajectory longer than it plans); the controller's
    move_to has the same floor."""
    planner, home, _ = setup
    with pytest.raises(PlanError) as info:
        planner.plan(m.PlanRequest(named_state="zero", max_velocity_scaling_factor=1e-5),
                     home)
    assert info.value.code == "INVALID_REQUEST" and "[0.01, 1]" in info.value.reason


def test_a_path_ruckig_cannot_time_is_a_planning_failure(setup, monkeypatch):
    """ruckig 0.19.4 raises ValueError for its result -101 (its Python enum lacks it): the
    planner called it unguarded, and the plan's worker raised instead of answering."""
    import ruckig

    class Refusing(ruckig.Ruckig):
        def calculate(self, inp, traj):
            raise ValueError("-101 is not a valid Result")

    planner, home, _ = setup
    monkeypatch.setattr(ruckig, "Ruckig", Refusing)
    with pytest.raises(PlanError) as info:  # (the node's answer: error_code and reason)
        planner.plan(m.PlanRequest(joint_positions={"joint0": 0.8}), home)
    assert info.value.code == "PLANNING_FAILED"
    assert "-101" in info.value.reason and "ErrorTrajectoryDuration" in info.value.reason
