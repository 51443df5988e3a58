"""Benchmark: IK success and solve time on random reachable poses, and plan time.

    python tests/benchmarks/bench_planner.py [poses]

For each built-in robot, and the corpus UR5e and FR3 (../shared/corpus, through the
four-file wrappers of tests/wrappers.py): 1,000 random reachable poses (FK of random
collision-free joint positions inside the limits), solved from the SRDF home (the UR5e's
``home``, the FR3's ``ready``) with the default kinematics.yaml (timeout 0.05 s, which
buys 2,500 iterations; the first collision-free solution wins, as in MoveIt) and collision
checking on, as the planner does. Printed per robot: solved %, median and p99 ms, beside
the previous solver (tests/benchmarks/ik_baseline.py: a wall-time budget, numpy's solve)
on the same poses in the same run, and TRAC-IK's published figures (its README: UR5 99.2 %,
0.37 ms mean; Panda 99.9 %, 0.37 ms; C++, 5 ms timeout). Then the plan time of random
joint goals on the built-in robots. Targets: IK >= 99.9 % on every robot, median <= 0.5 ms;
plan time for a joint goal < 20 ms.

Side by side, when pinocchio is importable (``pip install pin``, not a dependency): the same
damped-least-squares loop, restarts, tolerances, seeds and collision check, with pinocchio's
C++ forward kinematics and frame Jacobian in place of the chain's pure-Python ones.
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from plem_runtime.bus import messages as m
from plem_runtime.description.loader import load
from plem_runtime.launch.description_to_plan import joints_from
from plem_runtime.motion.planning import PlanError, Planner

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ik_baseline import OldNumericalIK  # noqa: E402


def pct(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def ik_and_plan(planner, group: str, poses: int, home: dict[str, float], plans: int = 100,
                solvers=(None,)):
    """IK on ``poses`` random reachable (collision-free) poses from ``home``, then the plan
    time of ``plans`` random joint goals: (success rate, IK times, plan times), the first
    two per solver in ``solvers`` (None: the group's own; each NumericalIK-like) when more
    than one is given, each pose solved by each in turn so that they share the load."""
    from plem_runtime.motion.kinematics import matrix_quaternion

    g = planner.groups[group]
    own, chain = g.solver, g.chain
    rng = np.random.default_rng(42)
    results = [[0, [], []] for _ in solvers]  # solved, wall times, CPU times
    n = 0
    try:
        while n < poses:
            q = chain.random(rng)
            if planner.collision.in_collision(dict(zip(chain.names, q))):
                continue  # not a reachable (collision-free) pose
            n += 1
            t = chain.fk(q)
            for solver, out in zip(solvers, results):
                g.solver = own if solver is None else solver
                t0, c0 = time.perf_counter(), time.process_time()
                try:
                    planner.ik(group, t[:3, 3], matrix_quaternion(t[:3, :3]), home)
                    out[0] += 1
                except PlanError:
                    pass
                out[1].append(time.perf_counter() - t0)
                out[2].append(time.process_time() - c0)
    finally:
        g.solver = own
    plan_times = []
    for _ in range(plans):
        goal = dict(zip(chain.names, chain.random(rng)))
        t0 = time.perf_counter()
        try:
            planner.plan(m.PlanRequest(group=group, joint_positions=goal), home)
        except PlanError:
            continue
        plan_times.append(time.perf_counter() - t0)
    if len(solvers) == 1:
        return results[0][0] / poses, results[0][1], plan_times
    return [(ok / poses, wall, cpu) for ok, wall, cpu in results], plan_times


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


#: TRAC-IK's published figures (the trac_ik README; C++, 5 ms timeout, mean solve time).
TRAC_IK = {"UR5": (99.2, 0.37), "Panda": (99.9, 0.37)}
#: The FR3's SRDF: the chain, and franka's ``ready`` pose the poses are solved from (its
#: joints' initial 0 lies outside joint4's and joint6's limits).
FR3_SRDF = """<?xml version="1.0"?>
<robot name="fr3">
  <group name="arm"><chain base_link="fr3_link0" tip_link="fr3_link8"/></group>
  <group_state name="ready" group="arm">
    <joint name="fr3_joint1" value="0"/><joint name="fr3_joint2" value="-0.785"/>
    <joint name="fr3_joint3" value="0"/><joint name="fr3_joint4" value="-2.356"/>
    <joint name="fr3_joint5" value="0"/><joint name="fr3_joint6" value="1.571"/>
    <joint name="fr3_joint7" value="0.785"/>
  </group_state>
</robot>
"""


def robots():
    """(name, planner, group, home) for each built-in robot, then the corpus UR5e and FR3
    when ../shared/corpus is there (their wrappers written to a temporary folder)."""
    for pkg in ("indy7_v2_description", "indy12_v2_description", "indyrp2_description",
                "indyrp2_v2_description"):
        d, _ = load(pkg)
        joints = joints_from(d)
        yield pkg, Planner(d.model, d.srdf, joints, d.kinematics), "arm", \
            {j.name: j.initial for j in joints}
    here = Path(__file__).resolve().parent
    corpus = here.parents[2] / "shared" / "corpus"
    if not corpus.is_dir():
        print("corpus UR5e and FR3: skipped (needs ../shared/corpus)")
        return
    sys.path.insert(0, str(here.parent))
    from bench_mesh_collision import SRDF, planner_for
    from wrappers import fr3_wrapper, ur5e_wrapper

    os.environ["PLEM_PACKAGE_PATH"] = str(corpus)
    for name, wrapper, srdf, group, state in (
            ("ur5e (corpus)", ur5e_wrapper, SRDF, "manipulator", "home"),
            ("fr3 (corpus)", fr3_wrapper, FR3_SRDF, "arm", "ready")):
        with tempfile.TemporaryDirectory(prefix="plem_bench_ik_") as folder:
            work = Path(folder)
            pkg = wrapper(work)
            srdf_file = work / f"{pkg.name}.srdf"
            srdf_file.write_text(srdf)
            (work / "launch").mkdir()
            planner, _ = planner_for(str(pkg), str(srdf_file), work / "launch")
        chain = planner.groups[group].chain
        home = {n: 0.0 for n in chain.names} | planner.named_states()[group][state]
        yield name, planner, group, home


def figures(rate: float, wall: list, cpu: list | None = None) -> str:
    return (f"{rate * 100:5.1f}%, median {statistics.median(wall) * 1000:.2f} ms, "
            f"p99 {pct(wall, .99) * 1000:.2f} ms"
            + (f" (CPU median {statistics.median(cpu) * 1000:.2f} ms)" if cpu else ""))


def main() -> int:
    poses = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    print(f"IK on {poses} random reachable poses per robot, collision checking on; load "
          f"average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; each pose solved "
          f"by this solver and the previous one (ik_baseline.py) in turn")
    print("  TRAC-IK (C++, published, 5 ms timeout, mean): "
          + "; ".join(f"{k} {r:.1f}%, {t:.2f} ms" for k, (r, t) in TRAC_IK.items()))
    warm = True
    for name, planner, group, home in robots():
        g = planner.groups[group]
        builtin = name.endswith("_description")
        if warm:  # not counted: the first robot measured ran 1.5x slower than the same later
            ik_and_plan(planner, group, 200, home, plans=0)
            warm = False
        (new, old), plan_times = ik_and_plan(
            planner, group, poses, home, plans=100 if builtin else 0,
            solvers=(None, OldNumericalIK(g.chain, g.params)))
        print(f"{name:<22} IK {figures(*new)}\n{'':<22} previous {figures(*old)}")
        if plan_times:
            print(f"{'':<22} plan median {statistics.median(plan_times) * 1000:.1f} ms, p95 "
                  f"{pct(plan_times, .95) * 1000:.1f} ms ({len(plan_times)} collision-free "
                  f"goals)")
        try:
            import pinocchio  # noqa: F401
        except ImportError:
            continue
        if builtin:
            pin_ik = PinocchioIK(load(name)[0].urdf_xml, g.chain, g.params)
            rate, wall, _ = ik_and_plan(planner, group, poses, home, plans=0,
                                        solvers=(pin_ik,))
            print(f"{'':<22} with pinocchio's FK and Jacobian: IK {figures(rate, wall)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
