"""Benchmark: IK success and solve time on random reachable poses, and plan time.

    python tests/benchmarks/bench_planner.py [poses]

For each built-in robot: 1,000 random reachable poses (FK of random joint positions inside
the limits), solved from the SRDF home with the default kinematics.yaml (timeout 0.05 s; the
first collision-free solution wins, as in MoveIt) and collision checking on, as the planner
does. Then the plan time of random joint
goals. Targets: IK success >= 99.5%, median IK <= 1 ms, plan time for a joint goal < 20 ms.

Side by side, when pinocchio is importable (``pip install pin``, not a dependency): the same
damped-least-squares loop, restarts, tolerances, seeds and collision check, with pinocchio's
C++ forward kinematics and frame Jacobian in place of the chain's pure-Python ones.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from plem_runtime.bus import messages as m
from plem_runtime.description.loader import load
from plem_runtime.launch.description_to_plan import joints_from
from plem_runtime.motion.planning import PlanError, Planner


def pct(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def ik_and_plan(planner, group: str, poses: int, home: dict[str, float], plans: int = 100):
    """IK on ``poses`` random reachable (collision-free) poses from ``home``, then the plan
    time of ``plans`` random joint goals: (success rate, IK times, plan times)."""
    from plem_runtime.motion.kinematics import matrix_quaternion

    chain = planner.groups[group].chain
    rng = np.random.default_rng(42)
    ok, times = 0, []
    n = 0
    while n < poses:
        q = chain.random(rng)
        if planner.collision.in_collision(dict(zip(chain.names, q))):
            continue  # not a reachable (collision-free) pose
        n += 1
        t = chain.fk(q)
        t0 = time.perf_counter()
        try:
            planner.ik(group, t[:3, 3], matrix_quaternion(t[:3, :3]), home)
            ok += 1
        except PlanError:
            pass
        times.append(time.perf_counter() - t0)
    plan_times = []
    for _ in range(plans):
        goal = dict(zip(chain.names, chain.random(rng)))
        t0 = time.perf_counter()
        try:
            planner.plan(m.PlanRequest(group=group, joint_positions=goal), home)
        except PlanError:
            continue
        plan_times.append(time.perf_counter() - t0)
    return ok / poses, times, plan_times


class PinocchioIK:
    """The planner's NumericalIK with pinocchio's FK and Jacobian (for comparison only)."""

    def __init__(self, urdf_xml: str, chain, params) -> None:
        import pinocchio as pin

        from plem_runtime.motion.kinematics import NumericalIK

        self.pin, self.chain, self.params = pin, chain, params
        self.model = pin.buildModelFromXML(urdf_xml)
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(chain.tip)
        self.idx = [self.model.joints[self.model.getJointId(n)].idx_q for n in chain.names]
        self.q = pin.neutral(self.model)
        ours = NumericalIK(chain, params)
        ours.chain = self  # the same loop, with this object's fk_jacobian and clamp
        self.solve = ours.solve

    def fk_jacobian(self, q):
        pin = self.pin
        full = self.q
        full[self.idx] = q
        jac = pin.computeFrameJacobian(self.model, self.data, full, self.frame,
                                       pin.LOCAL_WORLD_ALIGNED)
        return self.data.oMf[self.frame].homogeneous, jac[:, self.idx]

    def fk_jacobian_rows(self, q):
        pose, jac = self.fk_jacobian(np.asarray(q))
        return (*pose[:3, :3].reshape(-1).tolist(), *pose[:3, 3].tolist()), jac.tolist()

    def __getattr__(self, name):  # lower, upper, continuous, dof: the chain's
        if name == "chain":
            raise AttributeError(name)
        return getattr(self.chain, name)

    def clamp(self, q):
        return self.chain.clamp(q)

    def random(self, rng):
        return self.chain.random(rng)


def main() -> int:
    poses = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    for pkg in ("indy7_v2_description", "indy12_v2_description", "indyrp2_description",
                "indyrp2_v2_description"):
        d, _ = load(pkg)
        joints = joints_from(d)
        planner = Planner(d.model, d.srdf, joints, d.kinematics)
        home = {j.name: j.initial for j in joints}
        rate, times, plan_times = ik_and_plan(planner, "arm", poses, home)
        print(f"{pkg:<24} IK {rate * 100:5.1f}% of {poses} poses, median "
              f"{statistics.median(times) * 1000:.2f} ms, p95 {pct(times, .95) * 1000:.2f} ms; "
              f"plan median {statistics.median(plan_times) * 1000:.1f} ms, p95 "
              f"{pct(plan_times, .95) * 1000:.1f} ms ({len(plan_times)} collision-free goals)")
        try:
            import pinocchio  # noqa: F401
        except ImportError:
            print("  pinocchio: not installed, skipped (pip install pin to compare)")
            continue
        group = planner.groups["arm"]
        ours = group.solver
        group.solver = PinocchioIK(d.urdf_xml, group.chain, group.params)
        planner.rng = np.random.default_rng(0)
        try:
            rate, times, _ = ik_and_plan(planner, "arm", poses, home, plans=0)
        finally:
            group.solver = ours
        print(f"  the same with pinocchio's FK and Jacobian: IK {rate * 100:5.1f}%, median "
              f"{statistics.median(times) * 1000:.2f} ms, p95 {pct(times, .95) * 1000:.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
