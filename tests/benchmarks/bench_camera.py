"""Benchmark: the camera's render cost, and whether the camera slows the RT loop.

    python tests/benchmarks/bench_camera.py [--frames 30] [--seconds 15] [--rounds 2]
                                            [--no-loop]

1. Render cost (in this process, the platform the camera component would choose): the default
   robot in the table_cube scene, the ``scene`` camera, per frame (the state set, mj_forward,
   the render) at 224x224 and 640x480, without shadows (the camera's default), with a
   512 px shadow map, and with MuJoCo's own 4096 px map; beside the baseline measured in the
   same run, mj_forward alone (what a frame costs without the render).
2. The RT loop: simulator:=mujoco scene:=table_cube launched with the camera off, off with
   the benchmark subscribed to the simulated state (what the camera costs the driver without
   rendering: the state's delivery), and on, ``--rounds`` times (cameras:=scene, 10 Hz, 224x224), the arm BRAKED; the RT driver's
   diagnostics (plem/<robot>/diagnostics/rt_driver, 1 Hz) give the loop's period error p99
   and overruns over the same span of each run. The camera process's CPU is printed beside it.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

from bench_common import cpu_seconds, free_port, launch, pids

ROBOT = "benchcamera"


def _model(folder: Path) -> Path:
    from plem_runtime.description.loader import load
    from plem_runtime.description.package_path import PackagePath
    from plem_runtime.launch.description_to_plan import joints_from
    from plem_runtime.launch.resolve import scene_file
    from plem_runtime.sim.physics_model import build

    description, _ = load("wim_description")
    model = build(description.urdf_xml, joints_from(description), PackagePath(),
                  cache_dir=folder / "meshes", scene=scene_file("table_cube"))
    path = folder / "sim_model.xml"
    path.write_text(model.xml)
    return path


def _ms(samples: list[float]) -> str:
    from plem_runtime.percentiles import percentile

    return f"median {statistics.median(samples) * 1e3:7.2f} ms, p90 " \
           f"{percentile(samples, 90) * 1e3:7.2f} ms"


def render_cost(frames: int) -> None:
    from plem_runtime.sim.render import SHADOW_SIZE, CameraRenderer, choose_gl

    platform, why = choose_gl()
    print(f"render cost: MUJOCO_GL={platform} ({why}); {os.cpu_count()} CPUs; "
          f"LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS')}")
    with tempfile.TemporaryDirectory(prefix="bench_camera_") as tmp:
        path = _model(Path(tmp))
        for width, height in ((224, 224), (640, 480)):
            for shadow, label in ((SHADOW_SIZE, "no shadows (the default)"),
                                  (512, "shadow 512 px"), (4096, "shadow 4096 px (MuJoCo's)")):
                r = CameraRenderer(str(path), ["scene"], width, height, shadow_size=shadow)
                qpos = r.data.qpos.copy()
                for _ in range(3):  # warm-up: the first frames build the shaders
                    r.set_state(qpos)
                    r.render("scene")
                base, full = [], []
                for k in range(frames):
                    qpos[r.model.joint("joint0").qposadr[0]] = 0.01 * k
                    t0 = time.perf_counter()
                    r.set_state(qpos)
                    t1 = time.perf_counter()
                    r.render("scene")
                    t2 = time.perf_counter()
                    base.append(t1 - t0)
                    full.append(t2 - t0)
                r.close()
                print(f"  {width}x{height} {label:<28} frame {_ms(full)}   baseline "
                      f"(mj_forward alone) {_ms(base)}")


def _loop_stats(endpoint: str, seconds: float, sim_state: bool = False) -> list:
    """The driver's diagnostics for ``seconds``; ``sim_state``: subscribed to the simulated
    state too, as the camera is (what delivering it costs the driver, without a render)."""
    from plem_runtime.bus import keys
    from plem_runtime.bus import messages as m
    from plem_runtime.bus.session import Bus

    got: list[m.LoopStats] = []
    with Bus.open(ROBOT, connect=[endpoint]) as bus:
        bus.subscribe(keys.RT_DIAGNOSTICS, got.append)
        if sim_state:
            bus.subscribe(keys.SIM_STATE, lambda msg: None)
        time.sleep(seconds)
    return got


def loop_run(mode: str, seconds: float) -> dict:
    """One launch: ``mode`` off (no camera), state (no camera, the sim state subscribed) or
    camera (cameras:=scene)."""
    camera = mode == "camera"
    with tempfile.TemporaryDirectory(prefix="bench_camera_") as root:
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        args = [f"robot_name:={ROBOT}", "simulator:=mujoco", "scene:=table_cube",
                "planner:=false", "bridge:=false", "ai_server:=false",
                f"zenoh_listen:={endpoint}", *(["cameras:=scene"] if camera else [])]
        proc = launch(root, *args)
        try:
            time.sleep(3.0)  # the start-up's imports and first frames settle
            cams = pids("nodes.camera", root) if camera else []
            c0 = cpu_seconds(cams[0]) if cams else 0.0
            t0 = time.monotonic()
            stats = _loop_stats(endpoint, seconds, sim_state=mode == "state")
            cpu = (cpu_seconds(cams[0]) - c0) / (time.monotonic() - t0) if cams else 0.0
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(60)
    p99 = [s.period_error_p99_us for s in stats[1:]]  # the first spans the start-up
    return {"p99": p99, "overruns": (stats[-1].overruns - stats[1].overruns) if
            len(stats) > 2 else 0, "camera_cpu": cpu, "samples": len(p99)}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--rounds", type=int, default=2, help="off/on pairs of launches")
    ap.add_argument("--no-loop", action="store_true", help="only the render cost")
    args = ap.parse_args()
    render_cost(args.frames)
    if args.no_loop:
        return 0
    print(f"RT loop (1 kHz, mujoco, BRAKED) over {args.seconds:g} s, period error p99 from "
          "the driver's 1 Hz diagnostics:")
    labels = {"off": "camera off", "state": "camera off, sim state subscribed",
              "camera": "camera on"}
    every: dict[str, list[float]] = {mode: [] for mode in labels}
    for _ in range(args.rounds):  # alternating: a busy machine's drift falls on each
        for mode, label in labels.items():
            r = loop_run(mode, args.seconds)
            if not r["p99"]:
                print(f"  {label}: no diagnostics", file=sys.stderr)
                return 1
            every[mode] += r["p99"]
            print(f"  {label:<33} p99 median {statistics.median(r['p99']):7.1f} us, max "
                  f"{max(r['p99']):7.1f} us ({r['samples']} windows), overruns "
                  f"{r['overruns']}" + (f"; camera process {r['camera_cpu'] * 100:.0f}% of "
                                        "a CPU" if mode == "camera" else ""))
    print("  all rounds: p99 median " + ", ".join(
        f"{statistics.median(every[mode]):.1f} us {label}" for mode, label in labels.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
