"""Benchmark: ``plem eval``'s episodes on the default robot in the table_cube scene
(simulator:=mujoco), with the tests' scripted pusher (tests/scripted_policies.py) answering
over Zenoh. Per episode: the reset (brake, sim/reset, the start pose in joint_states,
TRAJECTORY) and the time to the success check; beside the same brake and TRAJECTORY cycle
without the reset, measured in the same run (the cost of the reset alone).

    python tests/benchmarks/bench_eval.py [--episodes 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from bench_common import free_port, launch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tests' policies

ROBOT = "benchevl"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=5)
    args = ap.parse_args()
    from scripted_policies import Pusher

    from plem_runtime.ai.evaluation import EvalConfig, Evaluator
    from plem_runtime.bus import keys
    from plem_runtime.client import RobotClient

    with tempfile.TemporaryDirectory() as root:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        proc = launch(root, f"robot_name:={ROBOT}", "simulator:=mujoco", "scene:=table_cube",
                      "planner:=false", "bridge:=false", f"zenoh_listen:={endpoint}",
                      f"ai_port:={free_port()}")
        try:
            model = next(Path(root).glob("wim_launch_*")) / "sim_model.xml"
            with RobotClient(ROBOT, connect=[endpoint]) as client:
                ev = Evaluator(client, EvalConfig(
                    robot=ROBOT, policy="remote_zenoh", params={"name": "pusher"},
                    episodes=args.episodes, time_limit=40.0, out=Path(root) / "runs"))
                ev.connect()
                pusher = Pusher(str(model), list(ev.start_pose.values()))
                client.bus.serve(keys.AI_POLICY_INFER, lambda r: pusher.infer(r.observation),
                                 threaded=True, name="pusher")
                summary = ev.run().as_dict()
                base = []
                for _ in range(args.episodes):  # the same cycle without the reset
                    t0 = time.monotonic()
                    ev.brake()
                    ev.trajectory_mode()
                    base.append(time.monotonic() - t0)
                ev.brake()
        finally:
            proc.terminate()
            proc.wait(30)
    eps = summary["per_episode"]
    print(f"{len(eps)} episodes, {summary['successes']} successes, "
          f"{summary['rejected_total']} rejected")
    print(f"reset (brake, sim/reset, start pose, TRAJECTORY): median "
          f"{statistics.median(e['reset_s'] for e in eps) * 1e3:.0f} ms, max "
          f"{max(e['reset_s'] for e in eps) * 1e3:.0f} ms")
    print(f"baseline (brake, TRAJECTORY, no reset):          median "
          f"{statistics.median(base) * 1e3:.0f} ms, max {max(base) * 1e3:.0f} ms")
    print(f"episode to success: median {statistics.median(e['time_s'] for e in eps):.2f} s "
          f"(the pusher's path reaches the region after about 10 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
