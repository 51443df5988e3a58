"""The RT driver process: owns the robot backend and the shared-memory segment, runs the
fixed-rate loop, and is the arm's last line of safety.

    python -m nodes.rt_driver --plan /tmp/wim_launch_<ts>/plan.json
    python -m nodes.rt_driver --package wim_description --connect tcp/127.0.0.1:7447
    plem-rt-driver --package indyrp2_v2_description --param rate=500

Threads: the loop runs in the main thread (SCHED_FIFO when permitted). One publisher thread
(:class:`Pace`: started before the loop asks for SCHED_FIFO, woken by the loop right after
every n-th cycle, at joint_states_hz) reads the state block, like
any other reader would, and puts joint_states, robot_state and diagnostics on Zenoh; Zenoh's own threads serve the mode queryable, which hands requests to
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
from plem_runtime.errors import ExitCode
from plem_runtime.launch.node_runtime import SHUTDOWN_GRACE, NodeContext, run_node
from plem_runtime.launch.node_scope import NodeScope, TickLog
from plem_runtime.launch.restart_policy import ARM_FORCED_EXIT
from plem_runtime.plan import load_config
from plem_runtime.rt.driver_config import RtDriverConfig
from plem_runtime.plugins import BACKENDS_GROUP, load as load_plugin
from plem_runtime.rt.backends import simulated
from plem_runtime.rt.collector import Collector
from plem_runtime.rt.driver import RtDriver
from plem_runtime.rt.modes import RobotMode
from plem_runtime.rt.loop_timer import (LoopTimer, apply_realtime, choose_timing,
                                        keep_other_threads_off, small_thread_stacks)
from plem_runtime.supported_dofs import SUPPORTED_DOFS
from plem_runtime.rt.shm import MODE_CODES, Segment, StateSample, dof_error

NAME = "rt_driver"


class Publisher:
    """Publishes what the state block says, off the loop's critical path: each tick of
    :class:`Pace` (at joint_states_hz; robot_state and diagnostics every n-th tick for
    their rates, robot_state also on every change)."""

    def __init__(self, bus: Bus, driver: RtDriver, timer: LoopTimer, config: RtDriverConfig,
                 realtime: dict) -> None:
        self.bus, self.driver, self.timer, self.config = bus, driver, timer, config
        self.realtime = realtime
        self.names = [j.name for j in driver.joints]
        self.sample = StateSample(len(self.names))
        self._last_state: tuple | None = None
        self._last_tick = 0
        #: the keys someone subscribes to, at the pace's last look (:meth:`Pace.look`)
        self.listening: set = set()
        #: whether robot_state and the diagnostics had a subscriber at the last tick
        self._heard = (False, False)
        self.period = 1.0 / config.joint_states_hz
        self.state_every = max(1, round(config.joint_states_hz / config.robot_state_hz))
        self.diag_every = max(1, round(config.joint_states_hz / config.diagnostics_hz))

    def tick(self, k: int) -> None:
        """The ``k``-th publication period since the start: robot_state and the diagnostics
        when it crossed a multiple of theirs (periods merged on a busy machine skip none)."""
        last, self._last_tick = self._last_tick, k
        self.publish(joint_states=True,
                     robot_state=k // self.state_every != last // self.state_every,
                     diagnostics=k // self.diag_every != last // self.diag_every)

    def publish(self, *, joint_states: bool, robot_state: bool, diagnostics: bool,
                always: bool = False) -> None:
        """What is due; what no subscriber listens to is not built (``always``: the last
        state at the stop, whoever listens)."""
        if not always:
            listening = self.listening
            joint_states = joint_states and keys.JOINT_STATES in listening
            heard = keys.ROBOT_STATE in listening, keys.RT_DIAGNOSTICS in listening
            # a subscriber that appears gets both at the tick of the look that sees it,
            # not at their next multiple (the diagnostics' is up to 1 s away: a short
            # recording held none)
            robot_state = robot_state or (heard[0] and not self._heard[0])
            diagnostics = heard[1] and (diagnostics or not self._heard[1])
            heard_state = heard[0]
            if not (joint_states or heard_state or diagnostics):
                self._heard = heard
                return  # (a change of state is published at the next tick someone hears)
        else:
            heard, heard_state = self._heard, True
        s = self.sample
        # cleared before the block is read: a change set after the read stays set (and
        # wakes the next period), not cleared unseen
        changed = self.driver.changed.is_set()
        if changed:
            self.driver.changed.clear()
        if not self.driver.segment.state.read(s) or s.cycle == 0:
            if changed:
                self.driver.changed.set()  # (still to be published)
            return  # (what a new subscriber is due stays due)
        self._heard = heard
        if joint_states:
            self.bus.publish(keys.JOINT_STATES, m.JointState(
                stamp=s.wall_time, name=self.names, position=list(s.position),
                velocity=list(s.velocity), effort=list(s.effort), cycle=s.cycle))
        state = (s.mode, s.fault, s.flags)
        if heard_state and (robot_state or changed or state != self._last_state):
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
                                              if t.mode in ("adaptive", "hybrid") else {}),
                          **simulation_stats(self.driver.backend)},
                safety=self.driver.safety_counts(),
                watchdog_trips=self.driver.watchdog_trips))


class Pace(TickLog):
    """The publisher's clock is the loop: :meth:`step` after each cycle wakes the publishing
    thread every rate/joint_states_hz cycles (a fraction carried over: 250 Hz over 100 Hz is
    every 2.5 cycles), so that it runs while the loop sleeps. On a timer of its own it woke
    at a fixed phase of the loop's grid, and its GIL at the loop's wake-up made a period
    error over 100 us every 10th cycle (at 100 Hz). A stalled loop publishes nothing new, as
    the state block holds nothing new; a tick slower than the pace takes the wake-ups that
    came meanwhile as one. It wakes the thread only as often as what someone hears needs:
    every period for joint_states, every robot_state or diagnostics period for those
    alone, at once for a change of state while robot_state is heard, and every
    :attr:`look_periods` to look who listens (:meth:`follow`)."""

    #: seconds between two looks at who listens, at least a publication period: a new
    #: subscriber is served within this; a stranger's subscribers coming and going as fast
    #: as they can cost the loop's process this many looks and no more (no report runs)
    LOOK_S = 0.1

    def __init__(self, cycles: float, publisher: "Publisher", log,
                 look_periods: int = 10) -> None:
        super().__init__("the RT driver's publication", log)
        #: publication periods between two looks (LOOK_S at joint_states_hz)
        self.look_periods = max(1, int(look_periods))
        self.cycles, self._due = max(1.0, cycles), 0.0
        #: publication periods the loop has counted (the tick's number: periods merged
        #: while a slow tick ran are counted, so that the slower rates keep theirs)
        self.periods = 0
        #: the wake-up: an eventfd, whose write takes no lock the publisher's thread could
        #: hold (an Event's would: a preempted publisher inside clear() blocked the loop)
        self._fd: int | None = os.eventfd(0, os.EFD_CLOEXEC)
        #: the thread waits for a wake-up: only then does the loop write one (a write while
        #: a tick runs handed the GIL to it, in the loop's thread: up to 390 us)
        self._idle = False
        #: the periods between wake-ups: those of the fastest key heard at the last look
        #: (1 for joint_states; a diagnostics subscriber alone woke it 100 times a second
        #: for one publication: 1.4 % of a core), at most look_periods
        self.every = 1
        #: wake at the next period whatever its number: a wake-up came while a tick ran,
        #: or the state changed (written by the loop's thread only)
        self._prompt = False
        #: the driver's change of state (mode, fault, acceptance), while its key is heard
        self._changes: threading.Event | None = None
        #: what :meth:`look` asks of: the bus, each key's periods, the change's (key, event)
        self._watch: tuple = (None, {}, None)
        self._next_look = 0
        self._look_log = TickLog("the RT driver's look at who listens", log)
        self.publisher = publisher
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="rt-publisher", daemon=False)

    def start(self) -> "Pace":
        self._thread.start()
        return self

    def step(self) -> None:
        self._due += 1.0
        if self._due < self.cycles:
            return
        self._due -= self.cycles
        self.periods += 1
        changes = self._changes  # (the publisher's thread may set it meanwhile)
        changed = changes is not None and changes.is_set()
        if not (self.periods % self.every == 0 or self._prompt or changed):
            return
        if not self._idle:  # a tick runs: the next period's wakes it (merged, not lost)
            self._prompt = True
            return
        self._idle = False
        # a change set after this cycle wrote the block (a watchdog trip, a fault in the
        # command's send) is read at the next period, not at robot_state's next multiple
        self._prompt = changed
        os.eventfd_write(self._fd, 1)  # (never blocks: a counter)

    def follow(self, bus: Bus, every: dict, changes: tuple | None = None) -> None:
        """Wake-ups for what is heard of ``every`` (key -> the periods between its
        publications): every that many periods, the least of the heard keys'. ``changes``
        (key, event): while that key is heard, the event set wakes the next period (the
        publisher clears it). Who listens is looked at now and then by the publisher's
        thread every look_periods (:meth:`Bus.look`), never reported: a matching listener
        ran Python on a Zenoh thread for every subscriber that came or went, and a
        stranger's churn took the GIL from the loop (its p99 48-52 -> 137-389 us)."""
        self._watch = (bus, dict(every), changes)
        self.look()

    def look(self) -> None:
        """Who listens now, for the pace and the publisher (from the publisher's thread;
        before the loop starts, from the caller's)."""
        bus, every, changes = self._watch
        if bus is None:
            return
        heard = {spec for spec in every if bus.look(spec)}
        self.publisher.listening = heard
        periods = [every[spec] for spec in heard]
        self._changes = changes[1] if changes and changes[0] in heard else None
        self.every = max(1, min(periods + [self.look_periods]))

    def _tick(self, k: int) -> None:
        if k >= self._next_look:  # (at its multiples: a merged tick does not shift them)
            self._next_look = (k // self.look_periods + 1) * self.look_periods
            # a look that fails leaves the last one's answer, and this tick's publication
            self._look_log.run_tick(lambda _k: self.look(), k)
        self.publisher.tick(k)

    def stop(self) -> None:
        """The thread ends after the tick it runs; idempotent."""
        if self._fd is None:
            return
        self._stopping = True
        os.eventfd_write(self._fd, 1)
        if self._thread.is_alive():
            self._thread.join()
        os.close(self._fd)
        self._fd = None

    def _run(self) -> None:
        while True:
            self._idle = True
            os.eventfd_read(self._fd)  # blocks (without the GIL) until a step or the stop
            if self._stopping:
                return
            self.run_tick(self._tick, self.periods)


def simulation_stats(backend) -> dict[str, str]:
    """A physics simulation's step cost and how far it fell behind real time, beside the
    loop's own figures (a step slower than the period shows here as an overrun does)."""
    cost = getattr(backend, "step_cost", None)
    if cost is None:
        return {}
    return {"physics_step": f"{cost * 1e6:.0f} us",
            "physics_behind": f"{getattr(backend, 'behind_s', 0.0):.3f} s"}


SIM_STATE = "sim_state.json"  # in the launch folder: where a simulated arm stood


def resume_simulation(backend, segment: Segment, plan, log) -> None:
    """A simulated arm restarted with its RT driver resumes where it was, as a real arm's
    encoders would report it (it reset to the start pose: a 0.8-1.2 rad step). Where it
    was: the stale segment of a driver that died (SIGKILL, a hang), else the state the last
    driver of this launch left at its stop. A new launch starts at the start pose."""
    restore = getattr(backend, "restore", None)
    if restore is None or not simulated(backend):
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
        _resume_scene(backend, plan, positions, log)


def _resume_scene(backend, plan, positions, log) -> None:
    """A physics simulation's scene (its objects) resumes too, from the state the last
    driver kept, when the arm it kept is where the arm resumes."""
    resume = getattr(backend, "resume_state", None)
    if resume is None or not plan.launch_dir:
        return
    try:
        data = json.loads((Path(plan.launch_dir) / SIM_STATE).read_text())
        state = data.get("state")
    except (OSError, ValueError, AttributeError):
        return
    if isinstance(state, dict) and data.get("positions") == list(positions) and resume(state):
        log.info("the simulated scene resumes where it was (from %s)", SIM_STATE)


def keep_simulation(backend, plan, log) -> None:
    """At the driver's stop: write where the simulated arm stands, for the next driver of
    this launch (atomically: a half-written file is never read)."""
    positions = getattr(backend, "positions", None)
    if positions is None or getattr(backend, "restore", None) is None or not plan.launch_dir \
            or not simulated(backend):
        return
    path = Path(plan.launch_dir) / SIM_STATE
    tmp = path.with_suffix(".tmp")
    try:
        state = getattr(backend, "state", None)
        tmp.write_text(json.dumps({"joints": [j.name for j in plan.joints],
                                   "positions": positions(),
                                   **({"state": state()} if state is not None else {})}))
        os.replace(tmp, path)
    except OSError as exc:
        log.warning("could not keep the simulated arm's state in %s: %s", path, exc)


def load_driver_config(ctx: NodeContext) -> RtDriverConfig:
    """The driver's parameters, checked against what this build supports."""
    config = load_config(RtDriverConfig, ctx.params, where=NAME)
    if ctx.plan.dof not in SUPPORTED_DOFS:
        raise dof_error(ctx.plan.robot_name, ctx.plan.dof)
    return config


def open_robot(stack: contextlib.ExitStack, ctx: NodeContext, config: RtDriverConfig):
    """The segment, the connected backend and the driver between them, each released by
    ``stack``; and the forced exit's last resorts: the brakes, then the segment."""
    plan, log = ctx.plan, ctx.log
    backend_cls = load_plugin(BACKENDS_GROUP, config.backend, "robot backend")
    segment = stack.enter_context(Segment.create(plan.robot_name, plan.dof, config.rate,
                                                 log=log))
    ctx.last_resort.append(segment.unlink_if_ours)
    backend = backend_cls(plan.joints, {"period": 1.0 / config.rate, **config.backend_params})
    resume_simulation(backend, segment, plan, log)
    backend.connect()
    stack.callback(backend.disconnect)
    stack.callback(keep_simulation, backend, plan, log)
    driver = RtDriver(config, plan.joints, segment, backend)
    # a stop that hangs (a backend's call, a Zenoh call) ends in a forced exit that puts the
    # brakes on first: after the category-1 stop's bound, and before the supervisor's
    # SIGKILL (its stop_timeout is bound + ARM_STOP_MARGIN), which would skip them
    ctx.shutdown_grace = driver.stop_time_bound() + ARM_FORCED_EXIT
    ctx.last_resort.insert(0, lambda: backend.write_command(driver.output, True))
    return segment, backend, driver


def serve(scope: NodeScope, driver: RtDriver, backend, plan, log,
          sim_state_hz: float = 30.0) -> None:
    """Mode requests (handed to the loop), the joint limits, and a simulated backend's
    fault injection."""
    def set_mode(req: m.SetModeRequest) -> m.SetModeReply:
        accepted, reason = driver.request_mode(req.mode, req.reset)
        if not accepted:
            log.info("refused mode %s: %s", req.mode.value, reason)
        return m.SetModeReply(accepted=accepted, mode=driver.modes.mode, reason=reason)

    scope.serve(keys.SET_MODE, set_mode)
    limits = m.JointLimitsReply(robot=plan.robot_name, joints=list(plan.joints))
    scope.serve(keys.JOINT_LIMITS, lambda req: limits)
    serve_simulator(scope, driver, backend, plan, log, sim_state_hz)
    inject = getattr(backend, "inject", None)
    if inject is not None and simulated(backend):
        def on_fault(req: m.FaultRequest) -> m.Ack:
            try:
                inject(req.kind, req.joint, req.amount)
            except (ValueError, IndexError) as exc:
                return m.Ack(ok=False, reason=str(exc))
            log.warning("simulated fault injected: %s (joint %d)", req.kind, req.joint)
            return m.Ack(ok=True)
        scope.serve(keys.SIM_FAULT, on_fault)


#: s a simulator reset waits for the brakes of a BRAKED arm that is still settling.
SETTLE_WAIT = 3.0


def serve_simulator(scope: NodeScope, driver: RtDriver, backend, plan, log,
                    hz: float = 30.0) -> None:
    """A physics simulation's reset (through the loop, in BRAKED) and its whole state at
    ``hz`` (the camera renders it, ``plem eval`` judges it)."""
    if not simulated(backend):
        return  # (a real backend's request_reset or snapshot is no simulator's)
    if getattr(backend, "request_reset", None) is not None:
        def on_reset(req: m.EmptyRequest) -> m.Ack:
            # BRAKED just granted: the brakes go on once the arm has settled (at most
            # SETTLE_WAIT); a reset asked meanwhile waits for them rather than fail
            deadline = time.monotonic() + SETTLE_WAIT
            while True:
                ok, reason = driver.request_simulator_reset()
                if ok or driver.modes.mode is not RobotMode.BRAKED or \
                        time.monotonic() > deadline:
                    break
                time.sleep(0.02)
            if ok:
                log.info("the simulation was reset to its start")
            return m.Ack(ok=ok, reason=reason)
        scope.serve(keys.SIM_RESET, on_reset)
    if getattr(backend, "snapshot", None) is None:
        return
    free = dict(getattr(backend, "free_bodies", {}))
    success = {b: list(box) for b, box in getattr(backend, "success", {}).items()}

    def tick(_n: int) -> None:
        if not scope.bus.look(keys.SIM_STATE):  # (no listener: Bus.look)
            return  # (no camera, no plem eval: nothing built)
        stamp, sim_time, qpos = backend.snapshot
        scope.bus.publish(keys.SIM_STATE, m.SimState(stamp=stamp, sim_time=sim_time, nq=len(qpos), qpos=qpos,
                                 objects={b: qpos[a:a + 7] for b, a in free.items()},
                                 behind_s=float(getattr(backend, "behind_s", 0.0)),
                                 success=success))
    scope.timer(1.0 / hz, tick, name="sim-state")


def go_realtime(config: RtDriverConfig, timer: LoopTimer, realtime: dict, log) -> None:
    """The loop's real-time settings, asked for once every other thread exists (a thread
    started later from this one would inherit SCHED_FIFO: the publisher ran at FIFO 80),
    and the timing they allow; what was got goes into ``realtime`` (the diagnostics')."""
    realtime.update(apply_realtime(config.sched_priority, config.lock_memory, config.cpu))
    keep_other_threads_off(config.cpu)
    mode, why = choose_timing(config.timing, realtime)
    timer.set_mode(mode)
    realtime["timing"] = f"{mode} ({why})"
    log.info("loop %g Hz, %s timing (%s); %s", config.rate, mode, why,
             ", ".join(f"{k} {v}" for k, v in realtime.items() if k != "timing"))


def start_collector(config: RtDriverConfig, scope: NodeScope) -> Collector | None:
    """With gc: manual, the collector whose passes run between cycles, started before the
    clock (the start-up objects are collected once and frozen)."""
    if config.gc != "manual":
        return None
    collector = Collector()
    collector.start()
    scope.callback(collector.stop)
    return collector


def run_loop(stop: threading.Event, driver: RtDriver, timer: LoopTimer,
             collector: Collector | None, pace: Pace, log) -> bool:
    """The fixed-rate loop, until stop: a cycle per period, the publisher's pace, and the
    collector's passes between cycles, on the loop's clock. False when it raised (the
    driver then exits 1: a crash, never a clean exit its policy leaves down)."""
    cycle = driver.cycle
    wait = timer.wait
    step = pace.step
    every = collector.every if collector is not None else 0
    k = 0
    try:
        while not stop.is_set():
            now = wait()
            cycle(now, time.time())  # never raises: a FAULT instead
            step()
            k += 1
            if k == every:
                k = 0
                collector.due()
    except Exception:  # the timer or the collector: stop the arm as for any stop
        log.exception("the RT loop raised; stopping the arm")
        stop.set()  # (the shutdown guard's clock: a stop that hangs is forced out too)
        return False
    return True


def category_1_stop(ctx: NodeContext, driver: RtDriver, backend, timer: LoopTimer,
                    pace: Pace, log) -> None:
    """A requested stop is a category-1 stop: brake to rest within the limits, bounded in
    time, and only then put the brakes on (before letting go of the robot)."""
    wait = timer.wait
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
            pace.step()  # (the stop is published too)
    finally:
        # the brakes, before anything that can hang or raise (the last state's
        # publication, the token, the segment)
        with contextlib.suppress(Exception):
            backend.write_command(driver.output, True)
    ctx.shutdown_grace = max(ctx.shutdown_grace, SHUTDOWN_GRACE)  # braked: no hurry
    if not driver.limiter.at_rest:
        log.warning("stop: not at rest after %.2f s; brakes on", time.monotonic() -
                    braking_started)


def report(config: RtDriverConfig, timer: LoopTimer, collector: Collector | None,
           log) -> None:
    """The loop's counts at the stop, and every period error when period_log asks."""
    log.info("RT driver stopped after %d cycles (overruns %d, skipped %d, stalls %d)",
             timer.cycles, timer.overruns, timer.skipped, timer.stalls)
    if collector is not None:
        log.info("garbage collection: %s", collector.summary())
    if config.period_log and timer.all_errors is not None:
        with open(config.period_log, "wb") as f:
            timer.all_errors.tofile(f)


def work(ctx: NodeContext) -> int:
    plan, log = ctx.plan, ctx.log
    config = load_driver_config(ctx)
    if config.lock_memory:
        small_thread_stacks()  # before any thread: each stack is locked whole
    sys.setswitchinterval(config.switch_interval_us / 1e6)
    with contextlib.ExitStack() as stack:
        segment, backend, driver = open_robot(stack, ctx, config)
        # no matching report runs here: a stranger's subscribers would run Python in the
        # loop's process at their rate (Pace.follow, hazard 84)
        bus = stack.enter_context(Bus.for_plan(plan, NAME, reports=False))
        timer = LoopTimer(config.rate, mode=config.timing, spin_us=config.spin_us,
                          keep_all=config.period_log is not None)
        with NodeScope(bus, log) as scope:
            serve(scope, driver, backend, plan, log, config.sim_state_hz)
            # the publisher outlives the loop: the arm's category-1 stop is published too
            publisher = Publisher(bus, driver, timer, config, realtime={})
            # started before SCHED_FIFO is asked for (a thread inherits it)
            pace = Pace(config.rate / config.joint_states_hz, publisher, log,
                        look_periods=round(config.joint_states_hz * Pace.LOOK_S)).start()
            scope.callback(pace.stop)  # (also when the start fails after this)
            pace.follow(bus, {keys.JOINT_STATES: 1, keys.ROBOT_STATE: publisher.state_every,
                              keys.RT_DIAGNOSTICS: publisher.diag_every},
                        changes=(keys.ROBOT_STATE, driver.changed))
            go_realtime(config, timer, publisher.realtime, log)
            collector = start_collector(config, scope)
            driver.cycle(timer.start(), time.time())
            scope.token(keys.ALIVE, component=NAME)
            log.info("RT driver running for robot '%s' (%d DOF, segment %s); mode BRAKED",
                     plan.robot_name, plan.dof, segment.path)
            ran = run_loop(ctx.stop, driver, timer, collector, pace, log)
            category_1_stop(ctx, driver, backend, timer, pace, log)
            pace.stop()  # then the last state, braked, from this thread
            publisher.publish(joint_states=True, robot_state=True, diagnostics=False,
                              always=True)
        driver.limiter.release()
        report(config, timer, collector, log)
    return int(ExitCode.OK if ran else ExitCode.FAILURE)


def main(argv: list[str] | None = None) -> int:
    return run_node(NAME, argv, work)


if __name__ == "__main__":
    sys.exit(main())
