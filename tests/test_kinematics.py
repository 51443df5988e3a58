"""Forward and inverse kinematics: against hand-computed poses, against yourdfpy, round
trips, and the solver's timeout, first solution and seed."""

import io
import math
import time

import numpy as np
import pytest

from plem_runtime.description.loader import load
from plem_runtime.motion.kinematics import Chain, NumericalIK, matrix_quaternion, quaternion_matrix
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


def test_timeout_is_honoured_on_an_unreachable_pose(indy):
    chain, ik, home = indy
    far = np.eye(4)
    far[:3, 3] = [5.0, 0, 0]
    for timeout in (0.01, 0.05):
        t0 = time.perf_counter()
        assert ik.solve(far, home, timeout=timeout) is None
        assert time.perf_counter() - t0 < timeout + 0.02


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

