"""The RT driver process: owns the robot backend and the shared-memory segment, runs the
fixed-rate loop, and is the arm's last line of safety.

    python -m nodes.rt_driver --plan /tmp/wim_launch_<ts>/plan.json
    python -m nodes.rt_driver --package wim_description --connect tcp/127.0.0.1:7447
    plem-rt-driver --package indyrp2_v2_description --param rate=500

Threads: the loop runs in the main thread (SCHED_FIFO when permitted). One publisher thread
reads the state block, like any other reader would, and puts joint_states, robot_state and
diagnostics on Zenoh; Zenoh's own threads serve the mode queryable, which hands requests to
the loop through a queue. The loop itself never calls Zenoh after start-up. The GIL switch
interval is lowered (``switch_interval_us``) so the publisher cannot hold the loop up for the
default 5 ms. Measured trade-offs are in tests/benchmarks/bench_rt_loop.py.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import threading
import time
from pathlib import Path

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus
from plem_runtime.launch.node_runtime import SHUTDOWN_GRACE, NodeContext, run_node
from plem_runtime.launch.restart_policy import ARM_FORCED_EXIT
from plem_runtime.plan import load_config
from plem_runtime.rt.driver_config import RtDriverConfig
from plem_runtime.plugins import BACKENDS_GROUP, load as load_plugin
from plem_runtime.rt.collector import Collector
from plem_runtime.rt.driver import RtDriver
from plem_runtime.rt.loop_timer import (LoopTimer, apply_realtime, choose_timing,
                                        keep_other_threads_off)
from plem_runtime.supported_dofs import SUPPORTED_DOFS
from plem_runtime.rt.shm import MODE_CODES, Segment, StateSample, dof_error

NAME = "rt_driver"


class Publisher(threading.Thread):
    """Publishes what the state block says, off the loop's critical path."""

    def __init__(self, bus: Bus, driver: RtDriver, timer: LoopTimer, config: RtDriverConfig,
                 realtime: dict, stop: threading.Event) -> None:
        super().__init__(name="rt-publisher", daemon=False)
        self.bus, self.driver, self.timer, self.config = bus, driver, timer, config
        self.realtime, self.stop_event = realtime, stop
        self.names = [j.name for j in driver.joints]
        self.sample = StateSample(len(self.names))
        self._last_state: tuple | None = None

    def run(self) -> None:
        period = 1.0 / self.config.joint_states_hz
        state_every = max(1, round(self.config.joint_states_hz / self.config.robot_state_hz))
        diag_every = max(1, round(self.config.joint_states_hz / self.config.diagnostics_hz))
        deadline = time.monotonic()
        k = 0
        while not self.stop_event.is_set():
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0:
                if self.stop_event.wait(delay):
                    break
            else:
                deadline = time.monotonic()
            k += 1
            try:
                self.publish(joint_states=True, robot_state=(k % state_every == 0),
                             diagnostics=(k % diag_every == 0))
            except Exception as exc:  # a publish failure must not kill the driver
                self.driver_log(f"publish failed: {exc}")

    def driver_log(self, text: str) -> None:
        import logging

        logging.getLogger("plem.rt_driver").warning(text)

    def publish(self, *, joint_states: bool, robot_state: bool, diagnostics: bool) -> None:
        s = self.sample
        if not self.driver.segment.state.read(s) or s.cycle == 0:
            return
        if joint_states:
            self.bus.publish(keys.JOINT_STATES, m.JointState(
                stamp=s.wall_time, name=self.names, position=list(s.position),
                velocity=list(s.velocity), effort=list(s.effort), cycle=s.cycle))
        changed = self.driver.changed.is_set()
        if changed:
            self.driver.changed.clear()
        state = (s.mode, s.fault, s.flags)
        if robot_state or changed or state != self._last_state:
            self._last_state = state
            modes = self.driver.modes
            self.bus.publish(keys.ROBOT_STATE, m.RobotState(
                stamp=time.time(), mode=m.RobotMode(MODE_CODES[s.mode]),
                fault=m.FaultCode(s.fault), fault_text=modes.fault_text,
                accepting_commands=bool(s.flags & 1), watchdog_holding=bool(s.flags & 2),
                watchdog_reason=self.driver.watchdog_reason if s.flags & 2 else ""))
        if diagnostics:
            p50, p99, mx = self.timer.percentiles()
            t = self.timer
            self.bus.publish(keys.RT_DIAGNOSTICS, m.LoopStats(
                stamp=time.time(), rate_hz=self.config.rate, cycles=t.cycles,
                window_cycles=min(t.cycles, len(t.errors)), period_error_p50_us=p50,
                period_error_p99_us=p99, period_error_max_us=max(mx, t.max_error_ns / 1000),
                overruns=t.overruns, skipped_cycles=t.skipped, stalls=t.stalls,
                realtime={**self.realtime, **({"spin": f"{t.spin_ns / 1000:.0f} us"}
                                              if t.mode in ("adaptive", "hybrid") else {})},
                safety=self.driver.safety_counts(),
                watchdog_trips=self.driver.watchdog_trips))


SIM_STATE = "sim_state.json"  # in the launch folder: where a simulated arm stood


def resume_simulation(backend, segment: Segment, plan, log) -> None:
    """A simulated arm restarted with its RT driver resumes where it was, as a real arm's
    encoders would report it (it reset to the start pose: a 0.8-1.2 rad step). Where it
    was: the stale segment of a driver that died (SIGKILL, a hang), else the state the last
    driver of this launch left at its stop. A new launch starts at the start pose."""
    restore = getattr(backend, "restore", None)
    if restore is None:
        return
    positions, source = segment.inherited_positions, "the stale segment"
    if positions is None and plan.launch_dir:
        try:
            data = json.loads((Path(plan.launch_dir) / SIM_STATE).read_text())
            if data.get("joints") == [j.name for j in plan.joints]:
                positions, source = data["positions"], SIM_STATE
        except (OSError, ValueError, KeyError, AttributeError):
            positions = None
    if positions is not None and len(positions) == plan.dof and \
            all(isinstance(x, (int, float)) and math.isfinite(x) for x in positions):
        restore(positions)
        log.info("the simulated arm resumes where it was (from %s)", source)


def keep_simulation(backend, plan, log) -> None:
    """At the driver's stop: write where the simulated arm stands, for the next driver of
    this launch (atomically: a half-written file is never read)."""
    positions = getattr(backend, "positions", None)
    if positions is None or getattr(backend, "restore", None) is None or not plan.launch_dir:
        return
    path = Path(plan.launch_dir) / SIM_STATE
    tmp = path.with_suffix(".tmp")
    try:
        tmp.write_text(json.dumps({"joints": [j.name for j in plan.joints],
                                   "positions": positions()}))
        os.replace(tmp, path)
    except OSError as exc:
        log.warning("could not keep the simulated arm's state in %s: %s", path, exc)


def work(ctx: NodeContext) -> int:
    plan, log = ctx.plan, ctx.log
    config = load_config(RtDriverConfig, ctx.params, where=NAME)
    if plan.dof not in SUPPORTED_DOFS:
        raise dof_error(plan.robot_name, plan.dof)
    sys.setswitchinterval(config.switch_interval_us / 1e6)
    backend_cls = load_plugin(BACKENDS_GROUP, config.backend, "robot backend")
    with contextlib.ExitStack() as stack:
        segment = stack.enter_context(Segment.create(plan.robot_name, plan.dof, config.rate,
                                                     log=log))
        ctx.last_resort.append(segment.unlink_if_ours)
        backend = backend_cls(plan.joints, {"period": 1.0 / config.rate,
                                            **config.backend_params})
        resume_simulation(backend, segment, plan, log)
        backend.connect()
        stack.callback(backend.disconnect)
        stack.callback(keep_simulation, backend, plan, log)
        driver = RtDriver(config, plan.joints, segment, backend)
        # a stop that hangs (a backend's call, a Zenoh call) ends in a forced exit that puts
        # the brakes on first: after the category-1 stop's bound, and before the
        # supervisor's SIGKILL (its stop_timeout is bound + ARM_STOP_MARGIN), which would
        # skip them
        ctx.shutdown_grace = driver.stop_time_bound() + ARM_FORCED_EXIT
        ctx.last_resort.insert(0, lambda: backend.write_command(driver.output, True))
        bus = stack.enter_context(Bus.for_plan(plan, NAME))
        timer = LoopTimer(config.rate, mode=config.timing, spin_us=config.spin_us,
                          keep_all=config.period_log is not None)

        def set_mode(req: m.SetModeRequest) -> m.SetModeReply:
            accepted, reason = driver.request_mode(req.mode, req.reset)
            if not accepted:
                log.info("refused mode %s: %s", req.mode.value, reason)
            return m.SetModeReply(accepted=accepted, mode=driver.modes.mode, reason=reason)

        bus.serve(keys.SET_MODE, set_mode)
        limits = m.JointLimitsReply(robot=plan.robot_name, joints=list(plan.joints))
        bus.serve(keys.JOINT_LIMITS, lambda req: limits)
        inject = getattr(backend, "inject", None)
        if inject is not None:
            def on_fault(req: m.FaultRequest) -> m.Ack:
                try:
                    inject(req.kind, req.joint, req.amount)
                except (ValueError, IndexError) as exc:
                    return m.Ack(ok=False, reason=str(exc))
                log.warning("simulated fault injected: %s (joint %d)", req.kind, req.joint)
                return m.Ack(ok=True)
            bus.serve(keys.SIM_FAULT, on_fault)

        # every other thread exists before the loop's real-time settings: a thread started
        # later from this one would inherit SCHED_FIFO (the publisher ran at FIFO 80)
        realtime: dict[str, str] = {}
        # the publisher outlives the loop: the arm's category-1 stop is published too
        publishing = threading.Event()
        publisher = Publisher(bus, driver, timer, config, realtime, publishing)
        stack.callback(publisher.join)
        stack.callback(publishing.set)
        publisher.start()
        realtime.update(apply_realtime(config.sched_priority, config.lock_memory, config.cpu))
        keep_other_threads_off(config.cpu)
        mode, why = choose_timing(config.timing, realtime)
        timer.set_mode(mode)
        realtime["timing"] = f"{mode} ({why})"
        log.info("loop %g Hz, %s timing (%s); %s", config.rate, mode, why,
                 ", ".join(f"{k} {v}" for k, v in realtime.items() if k != "timing"))
        # before the clock starts: the start-up objects are collected once and frozen
        collector = Collector() if config.gc == "manual" else None
        if collector is not None:
            collector.start()
            stack.callback(collector.stop)
        now = timer.start()
        driver.cycle(now, time.time())
        token = bus.token(keys.ALIVE, component=NAME)
        log.info("RT driver running for robot '%s' (%d DOF, segment %s); mode BRAKED",
                 plan.robot_name, plan.dof, segment.path)
        stop = ctx.stop
        cycle = driver.cycle
        wait = timer.wait
        # the collector's passes run between cycles, on the loop's clock
        every = collector.every if collector is not None else 0
        k = 0
        try:
            while not stop.is_set():
                now = wait()
                cycle(now, time.time())  # never raises: a FAULT instead
                k += 1
                if k == every:
                    k = 0
                    collector.due()
        except Exception:  # the timer or the collector: stop the arm as for any stop
            log.exception("the RT loop raised; stopping the arm")
            stop.set()  # (the shutdown guard's clock: a stop that hangs is forced out too)
        # a requested stop is a category-1 stop: brake to rest within the limits, bounded in
        # time, and only then put the brakes on (before letting go of the robot)
        braking_started = time.monotonic()
        deadline = braking_started + driver.stop_time_bound()

        def next_cycle() -> int:
            try:
                return wait()
            except Exception:  # a broken timer: the stop goes on, paced by sleep (each
                time.sleep(driver.dt)  # stop cycle is one period of the braking stream)
                return time.monotonic_ns()
        try:
            while time.monotonic() < deadline and \
                    not driver.stop_cycle(next_cycle(), time.time()):
                pass
        finally:
            # the brakes, before anything that can hang or raise (the last state's
            # publication, the token, the segment)
            with contextlib.suppress(Exception):
                backend.write_command(driver.output, True)
        ctx.shutdown_grace = max(ctx.shutdown_grace, SHUTDOWN_GRACE)  # braked: no hurry
        if not driver.limiter.at_rest:
            log.warning("stop: not at rest after %.2f s; brakes on", time.monotonic() -
                        braking_started)
        publisher.publish(joint_states=True, robot_state=True, diagnostics=False)
        publishing.set()
        token.undeclare()
        driver.limiter.release()
        log.info("RT driver stopped after %d cycles (overruns %d, skipped %d, stalls %d)",
                 timer.cycles, timer.overruns, timer.skipped, timer.stalls)
        if collector is not None:
            log.info("garbage collection: %s", collector.summary())
        if config.period_log and timer.all_errors is not None:
            with open(config.period_log, "wb") as f:
                timer.all_errors.tofile(f)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_node(NAME, argv, work)


if __name__ == "__main__":
    sys.exit(main())
