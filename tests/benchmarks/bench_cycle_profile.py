"""Benchmark: where each microsecond of an idle cycle goes, per phase, for the RT driver and the
controller manager, each in its own 1 kHz loop as in its process (LoopTimer in sleep mode,
SCHED_FIFO when allowed), beside a bare loop that only sleeps to its deadlines.

    python tests/benchmarks/bench_cycle_profile.py [--seconds 10]

The robot is the default one (wim), BRAKED at rest, the RT driver over the simulated arm and the
controller manager's joint trajectory controller active over the shared-memory interface: the
state the idle stack spends its life in. A phase is a method of the cycle, timed by a wrapper
(perf_counter_ns) installed on the instance; the wrappers' own cost is shown by a second run
of the same loop without them ("uninstrumented"). The same cycle run back to back (hot caches)
is printed too: a cycle woken from a 1 ms sleep costs 2-3x its hot figure here.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict

ROBOT = "benchcycle"


class Phases:
    """Time spent in named callables, per cycle."""

    def __init__(self) -> None:
        self.ns: dict[str, int] = defaultdict(int)

    def wrap(self, obj, attr: str, label: str | None = None) -> None:
        fn = getattr(obj, attr)
        ns, label = self.ns, label or attr
        clock = time.perf_counter_ns

        def timed(*args, **kwargs):
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                ns[label] += clock() - t0
        setattr(obj, attr, timed)


def build(seg_name: str):
    """The RT driver over the simulated arm and the controller manager over its segment."""
    from plem_runtime.control.manager import ControllerManager
    from plem_runtime.description.controllers_config import (generate_controllers_yaml,
                                                             parse_controllers)
    from plem_runtime.description.yamlio import loads
    from plem_runtime.launch.standalone import plan_for
    from plem_runtime.rt.backends.sim import SimulatedArm
    from plem_runtime.rt.driver import RtDriver
    from plem_runtime.rt.driver_config import RtDriverConfig
    from plem_runtime.rt.shm import Segment

    plan = plan_for("wim_description", robot_name=seg_name, connect=None,
                    component="controller_manager", params={})
    seg = Segment.create(seg_name, plan.dof, 1000.0)
    arm = SimulatedArm(plan.joints, {"period": 0.001})
    arm.connect()
    driver = RtDriver(RtDriverConfig(), plan.joints, seg, arm)
    driver.cycle(time.monotonic_ns(), time.time())
    data, lines = loads(generate_controllers_yaml([j.name for j in plan.joints]))
    config, _ = parse_controllers(data, lines, "bench")
    cm = ControllerManager(plan, config)
    cm.start()
    return seg, arm, driver, cm


def driver_phases(driver, arm) -> Phases:
    ph = Phases()
    ph.wrap(arm, "read_state", "backend read_state")
    ph.wrap(driver, "_detect", "fault detection (_detect)")
    ph.wrap(driver, "_write_state", "state block (_write_state)")
    ph.wrap(driver, "_apply_requests", "mode requests (_apply_requests)")
    ph.wrap(driver, "_compliance", "compliance check")
    ph.wrap(driver, "_settled", "brakes settled (_settled)")
    ph.wrap(arm, "write_command", "backend write_command")
    return ph


def manager_phases(cm) -> Phases:
    ph = Phases()
    hw = cm.hardware[0].plugin
    ph.wrap(cm, "_recover", "recovery check (_recover)")
    ph.wrap(hw, "read", "hardware read (state block)")
    ph.wrap(cm, "_track_rest", "_track_rest")
    ph.wrap(cm, "_apply_switches", "_apply_switches")
    ph.wrap(hw, "accepting_commands", "accepting_commands")
    for ctrl in cm.controllers.values():
        ph.wrap(ctrl, "update", "controller update (JTC)")
    ph.wrap(hw, "write", "hardware write (command block)")
    return ph


def loop(step, seconds: float, beat=None) -> tuple[float, float, int]:
    """``step()`` at 1 kHz for ``seconds``: (CPU share of a core, us per step, cycles)."""
    from plem_runtime.rt.loop_timer import LoopTimer

    timer = LoopTimer(1000, mode="sleep")
    timer.start()
    busy = 0
    clock = time.perf_counter_ns
    c0, w0 = time.process_time(), time.monotonic()
    end = w0 + seconds
    while time.monotonic() < end:
        now = timer.wait()
        t0 = clock()
        step(now)
        busy += clock() - t0
    cpu = (time.process_time() - c0) / (time.monotonic() - w0)
    return cpu, busy / max(1, timer.cycles) / 1000, timer.cycles


def hot(step, n: int = 500, batches: int = 20) -> float:
    """us per step, run back to back: the fastest of ``batches`` batches of ``n`` (the least
    disturbed by the rest of the machine)."""
    t = time.monotonic_ns()
    best = float("inf")
    for b in range(batches):
        t0 = time.perf_counter_ns()
        for i in range(n):
            step(t + (b * n + i) * 1_000_000)
        best = min(best, (time.perf_counter_ns() - t0) / n / 1000)
    return best


def print_phases(label: str, ph: Phases, cycles: int, total_us: float) -> None:
    print(f"  {label}, per cycle in its loop (instrumented total {total_us:.1f} us):")
    for name, ns in sorted(ph.ns.items(), key=lambda kv: -kv[1]):
        print(f"    {name:<36} {ns / cycles / 1000:6.1f} us")
    rest = total_us - sum(ph.ns.values()) / cycles / 1000
    print(f"    {'the rest of the cycle':<36} {rest:6.1f} us")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    from plem_runtime.rt.loop_timer import apply_realtime

    realtime = apply_realtime(80, True, None)
    print(f"real-time settings: {', '.join(f'{k} {v}' for k, v in realtime.items())}")
    seg, arm, driver, cm = build(f"{ROBOT}")
    try:
        # the manager's JTC activates at rest on the first cycles
        for _ in range(20):
            driver.cycle(time.monotonic_ns(), time.time())
            cm.update(time.monotonic())
        assert all(c.active for c in cm.controllers.values()), "the JTC did not activate"

        def rt_step(now: int) -> None:
            driver.cycle(now, time.time())

        def cm_step(now: int) -> None:
            seg.beat_driver(driver.cycle_count, time.monotonic_ns())
            cm.update(time.monotonic())

        cpu, _, _ = loop(lambda now: None, args.seconds)
        print(f"baseline, a bare 1 kHz loop: {cpu * 100:.1f}% of one core")
        for label, step, phases in (("RT driver", rt_step, lambda: driver_phases(driver, arm)),
                                    ("controller manager", cm_step, lambda: manager_phases(cm))):
            hot_us = hot(step)
            cpu, us, _ = loop(step, args.seconds)
            print(f"{label}: {cpu * 100:.1f}% of one core in its loop; the cycle {us:.1f} us "
                  f"in its loop, {hot_us:.1f} us hot (uninstrumented); mode "
                  f"{driver.modes.mode.value}")
            ph = phases()
            _, us, cycles = loop(step, args.seconds)
            print_phases(label, ph, cycles, us)
    finally:
        cm.stop()
        seg.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
