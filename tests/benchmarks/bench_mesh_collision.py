"""Benchmark: collision meshes in the planner, on the corpus UR5e (7 binary STLs).

    python tests/benchmarks/bench_mesh_collision.py [poses]

Needs ../shared/corpus (the UR5e's collision meshes). Prints, each beside a baseline
measured in the same run:
- the planner's time to ready (in a fresh process: imports, URDF, SRDF, meshes, planner):
  cold (meshes loaded with trimesh and fitted) and warm (the cache of a previous launch),
  beside the built-in Indy7 (cylinders, no meshes);
- the self-collision check's cost per state, UR5e with mesh capsules beside the Indy7;
- IK (random reachable poses) and joint-goal plan times on the UR5e beside the Indy7.
Targets: a warm start no slower than 1.2x the no-mesh baseline; the check per state within
2x the Indy7's.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
CORPUS = HERE.parents[2] / "shared" / "corpus"
SRDF = """<?xml version="1.0"?>
<robot name="ur5e">
  <group name="manipulator"><chain base_link="base_link" tip_link="tool0"/></group>
  <group_state name="home" group="manipulator">
    <joint name="shoulder_pan_joint" value="0"/><joint name="shoulder_lift_joint" value="-1.57"/>
    <joint name="elbow_joint" value="1.57"/><joint name="wrist_1_joint" value="-1.57"/>
    <joint name="wrist_2_joint" value="-1.57"/><joint name="wrist_3_joint" value="0"/>
  </group_state>
  <disable_collisions link1="base_link_inertia" link2="shoulder_link" reason="Adjacent"/>
  <disable_collisions link1="upper_arm_link" link2="forearm_link" reason="Adjacent"/>
  <disable_collisions link1="wrist_1_link" link2="wrist_2_link" reason="Adjacent"/>
  <disable_collisions link1="wrist_2_link" link2="wrist_3_link" reason="Adjacent"/>
  <disable_collisions link1="wrist_1_link" link2="wrist_3_link" reason="Never"/>
</robot>
"""

# a fresh process: what the planner node pays before "planner ready"
READY = r"""
import sys, time, json
t0 = time.perf_counter()
from pathlib import Path
from plem_runtime.description.urdf_model import parse_urdf
from plem_runtime.description.srdf import parse_srdf
from plem_runtime.description.package_path import PackagePath
from plem_runtime.description.loader import load
from plem_runtime.launch.description_to_plan import joints_from
from plem_runtime.motion.mesh_capsules import mesh_capsules
from plem_runtime.motion.planning import Planner
pkg, urdf, srdf, launch_dir = sys.argv[1:5]
d, _ = load(pkg, srdf_file=srdf or None)
t1 = time.perf_counter()
meshes, problems, source = mesh_capsules(d.model, d.urdf_xml, PackagePath(),
                                         Path(launch_dir) if launch_dir else None)
p = Planner(d.model, d.srdf, joints_from(d), d.kinematics, meshes, problems)
t2 = time.perf_counter()
print(json.dumps({"total": t2 - t0, "load": t1 - t0, "planner": t2 - t1, "source": source,
                  "capsules": len(meshes), "trimesh": "trimesh" in sys.modules,
                  "warnings": p.warnings}))
"""


def ready(pkg: str, srdf: str, launch_dir: str, env: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", READY, pkg, "", srdf, launch_dir],
                         capture_output=True, text=True, env=env, timeout=300)
    if out.returncode:
        raise SystemExit(out.stderr)
    return json.loads(out.stdout.strip().splitlines()[-1])


def planner_for(pkg: str, srdf: str | None, launch_dir: Path | None):
    from plem_runtime.description.loader import load
    from plem_runtime.description.package_path import PackagePath
    from plem_runtime.launch.description_to_plan import joints_from
    from plem_runtime.motion.mesh_capsules import mesh_capsules
    from plem_runtime.motion.planning import Planner

    d, _ = load(pkg, srdf_file=srdf)
    meshes, problems, _ = mesh_capsules(d.model, d.urdf_xml, PackagePath(), launch_dir)
    return Planner(d.model, d.srdf, joints_from(d), d.kinematics, meshes, problems), d


def per_state_cost(planner, group: str, n: int = 2000) -> float:
    import numpy as np

    chain = planner.groups[group].chain
    rng = np.random.default_rng(1)
    states = [dict(zip(chain.names, chain.random(rng))) for _ in range(n)]
    t0 = time.perf_counter()
    for s in states:
        planner.collision.in_collision(s)
    return (time.perf_counter() - t0) / n


def main() -> int:
    poses = int(sys.argv[1]) if len(sys.argv) > 1 else 300
    if not CORPUS.is_dir():
        print("needs ../shared/corpus (the UR5e collision meshes)")
        return 2
    sys.path.insert(0, str(HERE.parent))
    sys.path.insert(0, str(HERE))
    from wrappers import ur5e_wrapper

    work = Path(tempfile.mkdtemp(prefix="plem_bench_mesh_"))
    pkg = ur5e_wrapper(work)
    srdf = work / "ur5e.srdf"
    srdf.write_text(SRDF)
    os.environ["PLEM_PACKAGE_PATH"] = str(CORPUS)
    env = dict(os.environ)
    launches = work / "launches"
    (launches / "wim_launch_a").mkdir(parents=True)
    (launches / "wim_launch_b").mkdir(parents=True)

    base = [ready("indy7_v2_description", "", "", env) for _ in range(3)]
    cold = ready(str(pkg), str(srdf), str(launches / "wim_launch_a"), env)
    warm = [ready(str(pkg), str(srdf), str(launches / "wim_launch_b"), env) for _ in range(3)]
    b = statistics.median(r["total"] for r in base)
    w = statistics.median(r["total"] for r in warm)
    print(f"planner ready, fresh process: Indy7 (cylinders) {b:.2f} s | UR5e cold "
          f"{cold['total']:.2f} s ({cold['capsules']} capsules from {cold['source']}, "
          f"trimesh imported: {cold['trimesh']}) = {cold['total'] / b:.2f}x | UR5e warm "
          f"{w:.2f} s (from {warm[0]['source']}, trimesh imported: {warm[0]['trimesh']}) "
          f"= {w / b:.2f}x")
    print(f"  of which the meshes and planner (after the description is loaded): Indy7 "
          f"{statistics.median(r['planner'] for r in base):.3f} s | UR5e cold "
          f"{cold['planner']:.3f} s | UR5e warm "
          f"{statistics.median(r['planner'] for r in warm):.3f} s")
    print(f"  UR5e warnings: {cold['warnings'] or 'none'}")

    ur, _ = planner_for(str(pkg), str(srdf), launches / "wim_launch_b")
    indy, _ = planner_for("indy7_v2_description", None, None)
    cu, ci = per_state_cost(ur, "manipulator"), per_state_cost(indy, "arm")
    print(f"self-collision check per state: Indy7 {ci * 1e6:.0f} us "
          f"({len(indy.collision.pairs)} pairs) | UR5e {cu * 1e6:.0f} us "
          f"({len(ur.collision.pairs)} pairs) = {cu / ci:.2f}x")
    from bench_planner import ik_and_plan

    for name, planner, group in (("Indy7", indy, "arm"), ("UR5e", ur, "manipulator")):
        home = {n: 0.0 for n in planner.groups[group].chain.names}
        rate, ik, plans = ik_and_plan(planner, group, poses, home, plans=50)
        plan = statistics.median(plans) if plans else float("nan")
        print(f"{name:<6} IK {rate * 100:5.1f}% of {poses} poses, median "
              f"{statistics.median(ik) * 1000:.2f} ms; plan median {plan * 1000:.1f} ms "
              f"({len(plans)} collision-free joint goals)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
