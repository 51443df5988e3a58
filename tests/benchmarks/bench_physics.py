"""Benchmark: the MuJoCo physics simulation (simulator:=mujoco) per robot, beside the
kinematic servo (simulator:=kinematic, the default) measured in the same run.

    python tests/benchmarks/bench_physics.py [launches]

For each built-in robot and, when ../shared/corpus is on this machine, each corpus vendor
through its four-file wrapper (tests/wrappers.py):
- build: physics_model.build, URDF to compiled MJCF (median of 3; what plem-launch adds at
  resolve time, and plem validate-description simulator:=mujoco);
- step: one RT cycle of the backend, read_state with one physics step plus write_command
  (MujocoArm), beside the kinematic SimulatedArm's (median of 5 runs of 2000 cycles, a
  moving command); the driver's period is 1000 us; and mj_step alone (the backend's own
  measure at connect, which it logs and warns about when it exceeds the period);
- render: the camera component's cost of one 224x224 frame of the default ``scene``
  camera (CameraRenderer: set_state and render, median of 20, no shadows), beside
  mj_forward alone in the same run;
- ready: plem-launch to "all components running" (planner, bridge and AI server off) with
  simulator:=mujoco and with simulator:=kinematic, interleaved, median of ``launches``
  (default 1).

Prints a markdown table (the README's). No target: the figures say what physics costs.
"""

from __future__ import annotations

import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # tests/: the vendor wrappers
CORPUS = HERE.parent.parent.parent / "shared" / "corpus"

from bench_common import free_port, launch  # noqa: E402

CYCLES = 2000


def robots(root: Path) -> list[tuple[str, str, tuple[str, ...]]]:
    """(row name, description_package:= value, extra launch arguments)."""
    from plem_runtime.description.builtin_robots import builtin_specs

    out = [(name.removesuffix("_description"), name, ()) for name in builtin_specs()]
    if CORPUS.is_dir():
        from wrappers import PHYSICS_ARGS, WRAPPERS

        for vendor, (write, args) in sorted(WRAPPERS.items()):
            pkg = write(root)
            out.append((pkg.name.removesuffix("_plem_description") + " (corpus)", str(pkg),
                        tuple(dict.fromkeys((*args, *PHYSICS_ARGS.get(vendor, ()))))))
    return out


def _cycle_cost(arm, joints) -> float:
    """s per RT cycle (read_state with one step, then write_command), a slow sine command."""
    start = [float(j.initial) for j in joints]
    arm.connect()
    arm.read_state(0.0)
    runs = []
    k = 0
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(CYCLES):
            k += 1
            now = k * 0.001
            arm.read_state(now)
            arm.write_command([p + 0.1 * math.sin(now) for p in start], False)
        runs.append((time.perf_counter() - t0) / CYCLES)
    return statistics.median(runs)


def _render_cost(path: Path) -> tuple[float, float]:
    """s per 224x224 frame of the scene camera (state set, rendered), and per mj_forward
    alone; (nan, nan) when this machine has no OpenGL platform."""
    from plem_runtime.errors import PlemError
    from plem_runtime.sim.render import CameraRenderer

    try:
        renderer = CameraRenderer(str(path), ["scene"], 224, 224, shadow_size=0)
    except PlemError:
        return math.nan, math.nan
    try:
        qpos = renderer.data.qpos.tolist()
        renders, forwards = [], []
        for _ in range(20):
            t0 = time.perf_counter()
            renderer.set_state(qpos)
            t1 = time.perf_counter()
            renderer.render("scene")
            renders.append(time.perf_counter() - t0)
            forwards.append(t1 - t0)
        return statistics.median(renders), statistics.median(forwards)
    finally:
        renderer.close()


def in_process(package: str, args: tuple[str, ...], folder: Path) -> dict[str, float]:
    from plem_runtime.description.loader import load
    from plem_runtime.description.package_path import PackagePath
    from plem_runtime.launch.description_to_plan import joints_from
    from plem_runtime.rt.backends.physics_arm import MujocoArm
    from plem_runtime.rt.backends.sim import SimulatedArm
    from plem_runtime.sim.physics_model import build

    description, _ = load(package, mock_hardware="use_mock_hardware:=true" in args,
                          prefix_probe=False)
    joints = joints_from(description)
    builds = []
    for i in range(3):
        t0 = time.perf_counter()
        model = build(description.urdf_xml, joints, PackagePath(),
                      cache_dir=folder / f"build{i}" / "sim_meshes")
        builds.append(time.perf_counter() - t0)
    path = folder / "sim_model.xml"
    path.write_text(model.xml)
    physics = MujocoArm(joints, {"model": str(path), "period": 0.001})
    step = _cycle_cost(physics, joints)
    render, forward = _render_cost(path)
    return {"build": statistics.median(builds), "step": step, "mj_step": physics.step_cost,
            "render": render, "forward": forward,
            "step_kin": _cycle_cost(SimulatedArm(joints, {"period": 0.001}), joints),
            "dof": len(joints)}


def ready(package: str, args: tuple[str, ...], simulator: str, root: str) -> float:
    t0 = time.monotonic()
    proc = launch(root, f"description_package:={package}", *args, f"simulator:={simulator}",
                  f"zenoh_listen:=tcp/127.0.0.1:{free_port()}", f"ai_port:={free_port()}",
                  "planner:=false", "bridge:=false", "ai_server:=false")
    elapsed = time.monotonic() - t0
    proc.terminate()
    proc.wait(30)
    return elapsed


def main() -> None:
    launches = int(sys.argv[1]) if len(sys.argv) > 1 else 1
    from plem_runtime.errors import PlemError
    from plem_runtime.sim.render import choose_gl

    try:  # before mujoco is imported: its OpenGL platform is fixed then
        print("renderer: %s (%s)" % choose_gl(), file=sys.stderr)
    except PlemError as exc:
        print(f"no renderer: {exc.why}", file=sys.stderr)
    if CORPUS.is_dir():
        os.environ["PLEM_PACKAGE_PATH"] = str(CORPUS)
    with tempfile.TemporaryDirectory() as tmp:
        os.chmod(tmp, 0o700)
        rows = []
        for name, package, args in robots(Path(tmp) / "wrappers"):
            folder = Path(tmp) / name.split()[0]
            folder.mkdir(mode=0o700)
            figures = in_process(package, args, folder)
            times: dict[str, list[float]] = {"mujoco": [], "kinematic": []}
            for _ in range(launches):
                for simulator in times:
                    times[simulator].append(ready(package, args, simulator,
                                                  str(folder / f"launch-{simulator}")))
            rows.append((name, figures, {k: statistics.median(v) for k, v in times.items()}))
            print(f"{name}: done", file=sys.stderr, flush=True)
    print("| robot | DOF | model build | mj_step | cycle, mujoco | cycle, kinematic | "
          "render 224x224 | mj_forward | ready, mujoco | ready, kinematic |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, f, r in rows:
        print(f"| {name} | {f['dof']} | {f['build'] * 1e3:.0f} ms | {f['mj_step'] * 1e6:.0f} us | "
              f"{f['step'] * 1e6:.0f} us | {f['step_kin'] * 1e6:.0f} us | "
              f"{f['render'] * 1e3:.1f} ms | {f['forward'] * 1e6:.0f} us | "
              f"{r['mujoco']:.2f} s | {r['kinematic']:.2f} s |")


if __name__ == "__main__":
    main()
