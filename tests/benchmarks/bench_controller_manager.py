"""Benchmark: the controller manager's per-cycle cost, and tracking on the simulated arm.

    python tests/benchmarks/bench_controller_manager.py

1. In process, for 6 and 7 joints: the cost of one cycle (read, update, write) with the real
   shared-memory hardware interface while a trajectory executes. Target: < 100 us for 7.
2. Real processes (RT driver, controller manager, Zenoh router on loopback): a standard
   trajectory; the maximum and RMS joint error from the goal's feedback, and the time from
   the trajectory's end until every joint is within the goal tolerance (0.01 rad).
   Target: the error stays within the default path tolerance (0.1 rad).
"""

from __future__ import annotations

import math
import os
import statistics
import subprocess
import sys
import time

from plem_runtime.bus import messages as m
from plem_runtime.percentiles import percentile


def cycle_costs(package: str, robot: str) -> dict[str, float]:
    from plem_runtime.control.manager import ControllerManager
    from plem_runtime.description.controllers_config import (
        generate_controllers_yaml,
        parse_controllers,
    )
    from plem_runtime.rt.shm import Segment
    from plem_runtime.launch.standalone import plan_for
    from plem_runtime.description.yamlio import loads

    plan = plan_for(package, robot_name=robot, connect=None, component="controller_manager",
                    params={})
    data, lines = loads(generate_controllers_yaml([j.name for j in plan.joints]))
    config, _ = parse_controllers(data, lines, "bench")
    with Segment.create(robot, plan.dof, 1000.0) as seg:
        seg.beat_driver(1, time.monotonic_ns())
        cm = ControllerManager(plan, config)
        cm.start()
        now = time.monotonic()
        cm.update(now)
        jtc = next(iter(cm.controllers.values()))
        jtc.accepting = (True, "")
        hw = cm.hardware[0].plugin
        hw.flags = 1
        home = list(jtc.actual)
        jtc.submit(m.FollowJointTrajectoryGoal(joint_names=jtc.joints, points=[
            m.TrajectoryPoint(positions=[h + 0.3 for h in home], time_from_start=5.0)]))
        hw.accepting_commands = lambda: (True, "")
        total, read, write, update = [], [], [], []
        for _ in range(5000):
            now += 0.001
            seg.beat_driver(1, time.monotonic_ns())
            t0 = time.perf_counter_ns()
            cm.update(now)
            total.append(time.perf_counter_ns() - t0)
            t0 = time.perf_counter_ns()
            hw.read(now, 0.001)
            t1 = time.perf_counter_ns()
            jtc.update(now, cm.state, cm.command, (True, ""))
            t2 = time.perf_counter_ns()
            hw.write(now, 0.001)
            t3 = time.perf_counter_ns()
            read.append(t1 - t0)
            update.append(t2 - t1)
            write.append(t3 - t2)
        cm.stop()

    def p(values, q):
        return percentile(values, q * 100) / 1000.0
    return {"total_p50": p(total, .5), "total_p99": p(total, .99), "read_p50": p(read, .5),
            "update_p50": p(update, .5), "write_p50": p(write, .5)}


def tracking() -> dict[str, float]:
    from plem_runtime.bus.session import open_session
    from plem_runtime.client import RobotClient

    router = f"tcp/127.0.0.1:{17000 + os.getpid() % 900}"
    robot = f"benchcm{os.getpid()}"
    session = open_session("router", listen=[router])
    procs = []
    try:
        for node in ("rt_driver", "controller_manager"):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", f"nodes.{node}", "--package",
                 "indy7_v2_description", "--robot", robot, "--connect", router],
                stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT))
            time.sleep(1.5)  # a benchmark script may wait; tests wait on conditions
        with RobotClient(robot, connect=[router]) as client:
            client.set_mode("TRAJECTORY")
            time.sleep(0.3)
            names = [f"joint{i}" for i in range(6)]
            home = [0.0, 0.0, -1.57, 0.0, -1.57, 0.0]
            a = [0.6, 0.4, -1.0, 0.5, -1.0, 0.8]
            errors = []
            goal = client.follow_joint_trajectory(names, [(a, 2.5), (home, 5.0)])
            goal.on_feedback(lambda fb: errors.append((fb.time_from_start, fb.error)))
            result = goal.result(timeout=30)
            end = time.monotonic()
            settle = math.nan
            while time.monotonic() - end < 10:
                js = client.joint_state()
                if all(abs(x - y) < 0.01 for x, y in zip(js.position, home)):
                    settle = time.monotonic() - end
                    break
                time.sleep(0.002)
        flat = [abs(e) for _, row in errors for e in row]
        worst_t = max(errors, key=lambda item: max(map(abs, item[1])))[0] if errors else 0.0
        return {"status": result.status.value, "max": max(flat), "worst_at": worst_t,
                "rms": math.sqrt(statistics.fmean(e * e for e in flat)),
                "settle": settle, "samples": len(errors)}
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(20)
        session.close()


def main() -> int:
    for package, dof in (("indy7_v2_description", 6), ("indyrp2_v2_description", 7)):
        c = cycle_costs(package, f"benchcost{dof}{os.getpid()}")
        print(f"{dof} joints: cycle p50 {c['total_p50']:.1f} us, p99 {c['total_p99']:.1f} us "
              f"(read {c['read_p50']:.1f}, update {c['update_p50']:.1f}, write "
              f"{c['write_p50']:.1f} us at p50); target < 100 us")
    t = tracking()
    print(f"tracking (Indy7 v2, 2-segment trajectory, {t['samples']} feedback samples): "
          f"{t['status']}; max error {t['max'] * 1000:.2f} mrad (at t={t['worst_at']:.2f} s), "
          f"RMS {t['rms'] * 1000:.2f} mrad "
          f"(path tolerance 100 mrad); settled within 0.01 rad {t['settle'] * 1000:.0f} ms "
          "after the result")
    return 0


if __name__ == "__main__":
    sys.exit(main())
