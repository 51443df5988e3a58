"""Forward and inverse kinematics: against hand-computed poses, against yourdfpy, round
trips, and the solver's timeout, first solution and seed."""

import io
import math

import numpy as np
import pytest

from plem_runtime.description.loader import load
from plem_runtime.motion.kinematics import (ORIENTATION_TOLERANCE, POSITION_TOLERANCE, Chain,
                                            NumericalIK, matrix_quaternion,
                                            quaternion_matrix, rotation_error)
from plem_runtime.description.kinematics_config import GroupKinematics
from plem_runtime.plan import JointPlan
from plem_runtime.launch.description_to_plan import joints_from
from plem_runtime.description.urdf_model import parse_urdf

PLANAR = """<robot name="planar">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="tip"/><link name="slide"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="1" effort="1"/></joint>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.5 0 0"/><axis xyz="0 0 1"/><limit velocity="1" effort="1"/></joint>
  <joint name="j3" type="prismatic"><parent link="l2"/><child link="slide"/>
    <origin xyz="0.4 0 0"/><axis xyz="0 0 1"/><limit lower="0" upper="0.3" velocity="1" effort="1"/></joint>
  <joint name="fixed_tip" type="fixed"><parent link="slide"/><child link="tip"/>
    <origin xyz="0.1 0 0" rpy="0 0 1.5707963"/></joint>
</robot>"""


def planar_chain():
    model, _ = parse_urdf(PLANAR)
    lim = {"j1": JointPlan(name="j1", type="revolute", min_position=-3, max_position=3,
                           max_velocity=1, max_acceleration=1, max_jerk=1),
           "j2": JointPlan(name="j2", type="continuous", min_position=None, max_position=None,
                           max_velocity=1, max_acceleration=1, max_jerk=1),
           "j3": JointPlan(name="j3", type="prismatic", min_position=0, max_position=0.3,
                           max_velocity=1, max_acceleration=1, max_jerk=1)}
    return Chain(model, "base", "tip", lim)


@pytest.mark.parametrize("q1,q2,d", [(0, 0, 0), (0.5, -0.3, 0.1), (-2.0, 1.2, 0.3)])
def test_fk_matches_hand_computation(q1, q2, d):
    chain = planar_chain()
    assert chain.names == ["j1", "j2", "j3"] and chain.continuous.tolist() == [False, True, False]
    t = chain.fk(np.array([q1, q2, d]))
    x = 0.5 * math.cos(q1) + 0.5 * math.cos(q1 + q2)
    y = 0.5 * math.sin(q1) + 0.5 * math.sin(q1 + q2)
    assert t[:3, 3] == pytest.approx([x, y, d], abs=1e-9)
    yaw = q1 + q2 + 1.5707963
    assert t[:3, :3] == pytest.approx(np.array([[math.cos(yaw), -math.sin(yaw), 0],
                                                [math.sin(yaw), math.cos(yaw), 0],
                                                [0, 0, 1]]), abs=1e-7)
    pose, jac = chain.fk_jacobian(np.array([q1, q2, d]))
    assert pose == pytest.approx(t, abs=1e-12)
    assert jac[2, 2] == pytest.approx(1.0)  # the prismatic joint moves the tip along z


SKEWED = """<robot name="skewed">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="tip"/>
  <joint name="a" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.3 -0.7 1.1"/><axis xyz="0.6 0 0.8"/>
    <limit lower="-3" upper="3" velocity="1" effort="1"/></joint>
  <joint name="b" type="prismatic"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0.25 0" rpy="1.5708 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-0.2" upper="0.2" velocity="1" effort="1"/></joint>
  <joint name="c" type="continuous"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.2 0 0"/><axis xyz="1 1 1"/><limit velocity="1" effort="1"/></joint>
  <joint name="t" type="fixed"><parent link="l3"/><child link="tip"/>
    <origin xyz="0 0 0.1" rpy="0 3.14159265 0"/></joint>
</robot>"""


def test_the_written_fk_matches_the_reference():
    """fk_jacobian_rows is code written for each chain, its constants folded in: it must
    agree with the numpy reference on any origin, any axis (not only x, y, z), prismatic
    and continuous joints, and on the built-in robots."""
    model, _ = parse_urdf(SKEWED)
    lim = {n: JointPlan(name=n, type=t, min_position=lo, max_position=hi, max_velocity=1,
                        max_acceleration=1, max_jerk=1)
           for n, t, lo, hi in (("a", "revolute", -3, 3), ("b", "prismatic", -0.2, 0.2),
                                ("c", "continuous", None, None))}
    chains = [Chain(model, "base", "tip", lim), planar_chain()]
    for pkg in ("indy7_v2_description", "indyrp2_description"):
        d, _ = load(pkg)
        chains.append(Chain(d.model, "link0", "tcp", {j.name: j for j in joints_from(d)}))
    rng = np.random.default_rng(5)
    for chain in chains:
        for _ in range(50):
            q = chain.random(rng)
            pose, jac = chain.fk_jacobian(q)
            ref_pose, ref_jac = chain.fk_jacobian_reference(q)
            assert pose == pytest.approx(ref_pose, abs=1e-9)
            assert jac == pytest.approx(ref_jac, abs=1e-9)
            assert pose == pytest.approx(chain.fk(q), abs=1e-9)


def test_fk_agrees_with_yourdfpy_on_the_builtins():
    yourdfpy = pytest.importorskip("yourdfpy")
    rng = np.random.default_rng(3)
    for pkg in ("indy7_v2_description", "indy12_v2_description", "indyrp2_description",
                "indyrp2_v2_description"):
        d, _ = load(pkg)
        chain = Chain(d.model, "link0", "tcp", {j.name: j for j in joints_from(d)})
        urdf = yourdfpy.URDF.load(io.StringIO(d.urdf_xml), load_meshes=False)
        for _ in range(10):
            q = chain.random(rng)
            urdf.update_cfg(dict(zip(chain.names, q)))
            assert chain.fk(q) == pytest.approx(urdf.get_transform("tcp", "link0"), abs=1e-9)


def test_quaternions_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        if q[3] < 0:
            q = -q
        assert matrix_quaternion(quaternion_matrix(q)) == pytest.approx(list(q), abs=1e-9)


@pytest.fixture(scope="module")
def indy():
    d, _ = load("indy7_v2_description")
    joints = joints_from(d)
    chain = Chain(d.model, "link0", "tcp", {j.name: j for j in joints})
    return chain, NumericalIK(chain, GroupKinematics()), np.array([j.initial for j in joints])


def test_ik_round_trips(indy):
    chain, ik, home = indy
    rng = np.random.default_rng(7)
    solved = 0
    for _ in range(60):
        target = chain.fk(chain.random(rng))
        # a restart budget, not the 50 ms timeout: the count never depends on machine load
        q = ik.solve(target, home, rng=rng, timeout=math.inf, restarts=200)
        if q is not None:
            solved += 1
            got = chain.fk(q)
            assert np.linalg.norm(got[:3, 3] - target[:3, 3]) < 2e-4
            assert np.all(q >= chain.lower - 1e-9) and np.all(q <= chain.upper + 1e-9)
    assert solved >= 58


def test_position_only_ik(indy):
    chain, ik, home = indy
    target = np.eye(4)
    target[:3, 3] = [0.35, 0.1, 0.5]
    q = ik.solve(target, home, orientation=False, timeout=math.inf, restarts=200)
    assert np.linalg.norm(chain.fk(q)[:3, 3] - target[:3, 3]) < 2e-4


def test_the_seed_solution_is_preferred(indy):
    chain, ik, home = indy
    q0 = home + np.array([0.2, -0.1, 0.1, 0.3, 0.2, -0.4])
    q = ik.solve(chain.fk(q0), q0 + 0.01, timeout=math.inf, restarts=200)
    assert np.max(np.abs(q - q0)) < 1e-3


class SlowClock:
    """time.perf_counter for the solver's module, advancing ``step`` s on every read: a
    machine as slow as we like, with no timing in the test."""

    def __init__(self, step: float) -> None:
        self.now, self.step = 0.0, step

    def __call__(self) -> float:
        self.now += self.step
        return self.now


def counting(chain):
    """Count the chain's FK-and-Jacobian calls (one per solver iteration)."""
    calls = [0]
    fast = chain.fk_jacobian_rows

    def rows(q):
        calls[0] += 1
        return fast(q)
    chain.fk_jacobian_rows = rows
    return calls


def test_the_budget_is_iterations_the_wall_cap_a_last_resort(indy, monkeypatch):
    """An unreachable pose spends the iterations its timeout buys (ITERATIONS_PER_SECOND),
    however fast the clock runs, until the wall-time cap (WALL_FACTOR x the timeout)."""
    from plem_runtime.motion import kinematics

    chain, _, home = indy
    far = np.eye(4)
    far[:3, 3] = [5.0, 0, 0]
    ik = NumericalIK(Chain.__new__(Chain), GroupKinematics())
    ik.chain.__dict__.update(chain.__dict__)
    calls = counting(ik.chain)
    assert ik.solve(far, home, timeout=0.01) is None
    budget = 0.01 * NumericalIK.ITERATIONS_PER_SECOND  # iterations, and FKs of restarts
    assert budget <= calls[0] < budget + NumericalIK.CANDIDATES
    calls[0] = 0
    clock = SlowClock(0.001)  # a machine 50x slower: the wall-time cap ends it
    monkeypatch.setattr(kinematics.time, "perf_counter", clock)
    assert ik.solve(far, home, timeout=0.01) is None
    assert calls[0] < budget and clock.now < 0.01 * NumericalIK.WALL_FACTOR + 0.005


def reachable(planner, chain, count: int, seed: int):
    """``count`` reachable poses: FK of random collision-free joint positions."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        q = chain.random(rng)
        if planner.collision.in_collision(dict(zip(chain.names, q))) is None:
            out.append(chain.fk(q))
    return out


@pytest.mark.parametrize("pkg", ["indy7_v2_description", "indy12_v2_description",
                                 "indyrp2_description", "indyrp2_v2_description"])
def test_reachable_poses_are_solved_within_the_budget(pkg):
    """At least 99.9 % of 1,000 reachable poses, from the home, with collision checking (the
    planner's check), within the default timeout's iteration budget, with no wall-time cap:
    the figure holds on any machine. The previous solver, its budget wall time, solved
    99.3 % on the Indy7 on a loaded machine (and 96 % under a CI run)."""
    from plem_runtime.motion.planning import Planner

    d, _ = load(pkg)
    joints = joints_from(d)
    planner = Planner(d.model, d.srdf, joints, d.kinematics)
    g = planner.groups["arm"]
    home = np.array([j.initial for j in joints])
    seed = {j.name: j.initial for j in joints}

    def accept(q):
        return planner.collision.in_collision({**seed, **dict(zip(g.chain.names, q))}) is None
    solved = 0
    for target in reachable(planner, g.chain, 1000, 42):
        q = g.solver.solve(target, home, accept=accept, wall=math.inf)
        if q is None:
            continue
        solved += 1
        got = g.chain.fk(q)
        assert np.linalg.norm(got[:3, 3] - target[:3, 3]) < POSITION_TOLERANCE
        assert np.linalg.norm(rotation_error(got[:3, :3], target[:3, :3])) < \
            ORIENTATION_TOLERANCE
        assert np.all(q >= g.chain.lower - 1e-9) and np.all(q <= g.chain.upper + 1e-9)
    assert solved >= 999, f"{pkg}: {solved / 10:.1f} % solved"


def test_the_same_request_gets_the_same_answer_on_a_slow_machine(indy, monkeypatch):
    """The restarts are seeded from the request and the budget is iterations: a machine 5x
    slower than ITERATIONS_PER_SECOND assumes (a clock advancing 100 us a read) gives the
    same answers, to the bit, as this one; the previous solver gave up on the hard poses
    (its budget was 50 ms of that clock) and restarted from the planner's generator."""
    from plem_runtime.motion import kinematics
    from plem_runtime.motion.planning import Planner

    chain, ik, home = indy
    d, _ = load("indy7_v2_description")
    planner = Planner(d.model, d.srdf, joints_from(d), d.kinematics)

    def accept(q):
        return planner.collision.in_collision(dict(zip(chain.names, q))) is None
    targets = reachable(planner, chain, 150, 11)
    quick = [ik.solve(t, home, accept=accept) for t in targets]
    monkeypatch.setattr(kinematics.time, "perf_counter", SlowClock(100e-6))
    slow = [ik.solve(t, home, accept=accept) for t in targets]
    assert sum(q is None for q in quick) == 0
    for a, b in zip(quick, slow):
        assert b is not None and np.array_equal(a, b)


def test_the_first_accepted_solution_is_returned(indy):
    """MoveIt's semantics: restarts until the timeout, the first accepted solution wins
    (kinematics_solver_attempts gathers nothing). A vetoed solution makes it go on."""
    chain, ik, home = indy
    calls = []
    target = chain.fk(home + 0.5)

    def accept(q):
        calls.append(q)
        return len(calls) >= 2  # the first one is "in collision"
    q = ik.solve(target, home - 1.0, timeout=math.inf, accept=accept, restarts=500,
                 rng=np.random.default_rng(1))
    assert q is not None and len(calls) == 2
    assert np.allclose(q, calls[1])
    assert np.allclose(chain.fk(q)[:3, 3], target[:3, 3], atol=2e-4)

