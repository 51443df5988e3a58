"""The controller manager process: ros2_control's place.

    python -m nodes.controller_manager --plan /tmp/wim_launch_<ts>/plan.json
    python -m nodes.controller_manager --package wim_description --connect tcp/127.0.0.1:7447

It loads the hardware interface named in the URDF's <ros2_control> block and the controllers
of controllers.yaml (generated from the joint limits when the package has none), runs them
at ``update_rate``, and serves trajectory execution over Zenoh (keys in plem_runtime.bus.keys).
When no block uses the RT driver's plugin (mock hardware, a vendor's plugin), the hardware's
state interfaces are the measured state and this process publishes ``joint_states`` from
them at JOINT_STATES_HZ, as ros2_control's joint_state_broadcaster does; otherwise the RT
driver publishes what it measures.
Feedback, results and diagnostics are put on Zenoh by a publisher thread, off the loop.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time
from array import array

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.outbox import Outbox
from plem_runtime.bus.session import Bus
from plem_runtime.control.hardware.shm_interface import wait_for_driver
from plem_runtime.control.manager import ControllerManager
from plem_runtime.description.controllers_config import load_controllers_config
from plem_runtime.plugins import BUILTIN_HARDWARE
from plem_runtime.launch.node_runtime import NodeContext, run_node
from plem_runtime.launch.node_scope import NodeScope
from plem_runtime.percentiles import percentiles
from plem_runtime.rt.driver_config import RtDriverConfig
from plem_runtime.rt.loop_timer import LoopTimer, apply_realtime, small_thread_stacks

NAME = "controller_manager"
JOINT_STATES_HZ = 100.0  # Hz, joint_states from the hardware's state (the RT driver's rate)
SWITCH_INTERVAL = 0.0005  # s, sys.setswitchinterval for the loop's sake
#: s the controller manager waits for the RT driver it started beside (start:=parallel);
#: below the supervisor's ready timeout (20 s), so that a driver that never comes is reported
DRIVER_WAIT = 15.0
COST_WINDOW = 1000  # cycles whose cost the diagnostics' cycle_cost percentiles cover
#: s between cycles while there is nothing to command (ControllerManager.idle: the RT
#: driver takes no commands, nothing moves), at most a fifth of the driver's watchdog: its
#: first command after TRAJECTORY is that much later at most, within the watchdog's time
IDLE_PERIOD = 0.01
#: s a request (a goal, a move) waits for a cycle begun after it at most (it returns as soon
#: as the cycle ran; a machine too busy to run it meanwhile answers from the loop's last view)
FRESH_WAIT = 1.0



def rt_driver_measures(plan) -> bool:
    """Whether the RT driver owns the measured state (a block uses its plugin): then it
    publishes joint_states, else this process does, from the hardware's state interfaces."""
    return any(hw.plugin == BUILTIN_HARDWARE for hw in plan.hardware)


def start_manager(ctx: NodeContext, config) -> ControllerManager:
    """The hardware and controllers of the plan, started."""
    plan = ctx.plan
    if rt_driver_measures(plan):
        # started beside the RT driver (start:=parallel): wait for it here, not by failing
        if not wait_for_driver(plan.robot_name, plan.dof, ctx.stop, DRIVER_WAIT):
            ctx.log.warning("no running RT driver for '%s' after %g s; starting the hardware "
                            "anyway (it retries)", plan.robot_name, DRIVER_WAIT)
    cm = ControllerManager(plan, config)
    cm.start()
    return cm


class IdleGate:
    """The loop's longer wait while idle, and the requests that depend on its view of the
    hardware (whether the robot accepts commands, where the arm is): a goal or a move first
    calls :meth:`fresh`, which wakes an idle loop and waits for a cycle begun after it, so
    that a goal sent the moment TRAJECTORY is granted sees it (the driver answers once its
    state block says so). It waits at any rate: at 1 kHz, a loop that read the block just
    before the driver wrote it refused 8 in 150 such goals."""

    def __init__(self, period: float) -> None:
        self.period = period
        self.closed = False
        self._wake = threading.Event()
        self._waiting: queue.SimpleQueue[threading.Event] = queue.SimpleQueue()
        self._due: list[threading.Event] = []  # answered after the cycle running

    def wake(self) -> None:
        """Cut an idle wait short (the loop then runs a cycle)."""
        self._wake.set()

    def fresh(self, timeout: float = FRESH_WAIT) -> None:
        if self.closed:  # (the loop has stopped: no cycle is coming)
            return
        done = threading.Event()
        self._waiting.put(done)
        self._wake.set()
        done.wait(timeout)

    def before_cycle(self) -> None:
        """The loop, before each cycle's read: the requests waiting now are answered after
        it (a request queued during the cycle waits for the next)."""
        waiting = self._waiting
        while not waiting.empty():
            self._due.append(waiting.get_nowait())

    def after_cycle(self, idle: bool) -> bool:
        """The loop, after each cycle: the requests it was due to answer are; when
        ``idle``, it waits up to the idle period (a request ends the wait). True when it
        waited: the loop's timer then resumes its grid, the next cycle at once."""
        if self._due:
            for done in self._due:
                done.set()
            self._due.clear()
        if not idle:
            return False
        self._wake.wait(self.period)
        self._wake.clear()
        return True

    def close(self) -> None:
        """The loop has stopped: every request waiting is let go (and later ones at once)."""
        self.closed = True
        self.before_cycle()
        self.after_cycle(False)


def idle_period(plan) -> float:
    """IDLE_PERIOD, or a fifth of the RT driver's watchdog when that is shorter; 0 (never
    idle) when a component is not the RT driver's (a plugin expects every cycle)."""
    if not plan.hardware or any(hw.plugin != BUILTIN_HARDWARE for hw in plan.hardware):
        return 0.0
    watchdog_ms = plan.component("rt_driver").params.get("watchdog_ms",
                                                         RtDriverConfig().watchdog_ms)
    try:
        return min(IDLE_PERIOD, float(watchdog_ms) / 5000.0)
    except (TypeError, ValueError):  # (the RT driver reports its own parameter's error)
        return 0.0


class ControllerService:
    """One controller's queryables: goals (whole and in parts), move_to, cancel, results."""

    def __init__(self, ctrl, log, gate: IdleGate) -> None:
        self.ctrl, self.log, self.gate = ctrl, log, gate

    def goal(self, req):
        self.gate.fresh()
        reply = self.ctrl.submit(req)
        if reply.accepted:
            self.log.info("%s: goal %s accepted (%d points)", self.ctrl.name, reply.goal_id,
                          len(req.points))
        else:
            self.log.info("%s: goal rejected: %s", self.ctrl.name, reply.reason)
        return reply

    def goal_part(self, req):
        return self.ctrl.submit_part(req)

    def move_to(self, req):
        self.gate.fresh()
        reply = self.ctrl.submit_move_to(req)
        self.log.info("%s: move_to %s", self.ctrl.name,
                      f"accepted as {reply.goal_id}" if reply.accepted
                      else f"rejected: {reply.reason}")
        return reply

    def cancel(self, req):
        return self.ctrl.cancel(req.goal_id)

    def result(self, req, key):
        return self.ctrl.result_of(key.rsplit("/", 1)[-1])


def serve(scope: NodeScope, cm: ControllerManager, gate: IdleGate, log) -> None:
    """The manager's queryables, then each controller's under its name."""
    def switch(req):  # (its reply waits for the loop, which the queued switch wakes)
        return cm.request_switch(req.activate, req.deactivate, req.strictness != "best_effort",
                                 wake=gate.wake)

    scope.serve(keys.LIST_CONTROLLERS, lambda req: cm.list_controllers())
    scope.serve(keys.LIST_HARDWARE, lambda req: cm.list_hardware())
    scope.serve(keys.SWITCH_CONTROLLER, switch)
    for name, ctrl in cm.controllers.items():
        service = ControllerService(ctrl, log, gate)
        scope.serve(keys.FJT_GOAL, service.goal, controller=name)
        scope.serve(keys.FJT_GOAL_PART, service.goal_part, controller=name)
        scope.serve(keys.MOVE_TO, service.move_to, controller=name)
        scope.serve(keys.FJT_CANCEL, service.cancel, controller=name)
        scope.serve(keys.FJT_RESULT_QUERY, service.result, with_key=True, controller=name,
                    goal_id="*")


def event_publisher(outbox: Outbox, log):
    """What the loop calls with each event of an update: feedback may drop, results are
    kept (and logged)."""
    def publish_event(ev) -> None:
        msg = ev.message
        fields = {"controller": ev.controller, "goal_id": msg.goal_id}
        if ev.kind == "feedback":
            outbox.put(keys.FJT_FEEDBACK, msg, fields)
        else:
            log.info("%s: goal %s %s%s", ev.controller, msg.goal_id, msg.status.value,
                     f" ({msg.error_string})" if msg.error_string else "")
            outbox.put(keys.FJT_RESULT, msg, fields, keep=True)
    return publish_event


def go_realtime(config, cm: ControllerManager, log) -> None:
    """As ros2_control_node: the loop asks for SCHED_FIFO (50, below the RT driver), and the
    GIL is handed over often, so that the publisher and Zenoh's callbacks cannot hold the
    loop up for a whole default switch interval (5 ms). Called from the loop's thread once
    the other threads exist: they keep SCHED_OTHER."""
    sys.setswitchinterval(SWITCH_INTERVAL)
    realtime = apply_realtime(config.thread_priority, config.lock_memory, config.cpu_affinity)
    log.info("controller manager: %d hardware component(s), controllers %s at %g Hz; %s",
             len(cm.hardware), ", ".join(cm.controllers) or "none", cm.update_rate,
             ", ".join(f"{k} {v}" for k, v in realtime.items()))


def manager_stats(cm: ControllerManager, timer: LoopTimer, costs: array,
                  k: int, idle: bool) -> m.ManagerStats:
    """The diagnostics of the last second: period errors, the last COST_WINDOW cycles'
    costs, the hardware's states and the goal running."""
    p50, p99, _ = timer.percentiles()
    cost_p50, cost_p99 = percentiles(costs[:min(k, COST_WINDOW)], (50, 99))
    active = next((c.goal.goal_id for c in cm.controllers.values() if c.goal), "")
    return m.ManagerStats(
        stamp=time.time(), update_rate=cm.update_rate, cycles=timer.cycles,
        period_error_p50_us=p50, period_error_p99_us=p99, cycle_cost_p50_us=cost_p50,
        cycle_cost_p99_us=cost_p99, overruns=timer.overruns,
        hardware={hw.name: hw.state.value + (f": {hw.last_error}" if hw.last_error else "")
                  for hw in cm.hardware},
        active_goal=active, idle=idle)


def run_loop(ctx: NodeContext, cm: ControllerManager, config, scope: NodeScope,
             outbox: Outbox, publish_event, gate: IdleGate) -> None:
    """The update loop at ``update_rate``, until stop (a cycle per idle period while
    there is nothing to command: ``gate``): it declares the token once every
    controller is active, and puts its events, joint_states (when it owns the measured
    state) and its diagnostics (1 Hz) into the outbox, never on Zenoh itself."""
    plan, log = ctx.plan, ctx.log
    names = [j.name for j in plan.joints]
    # the state interfaces' keys, built once: the loop only looks them up
    position_keys = [f"{n}/position" for n in names]
    velocity_keys = [f"{n}/velocity" for n in names]
    effort_keys = [f"{n}/effort" for n in names]
    state_every = 0 if rt_driver_measures(plan) else \
        max(1, round(cm.update_rate / JOINT_STATES_HZ))
    timer = LoopTimer(cm.update_rate, mode="sleep")
    window = COST_WINDOW
    costs = array("d", [0.0] * window)  # us, the last cycles' costs, a ring
    token = None
    go_realtime(config, cm, log)
    next_diag = time.monotonic() + 1.0
    k = 0
    timer.start()
    raised = ""  # what the loop's publications raised last: logged once
    idles = gate.period > 0
    idle = False
    overrun_us = 1.5e6 / cm.update_rate  # an idle cycle longer than this is an overrun
    while not ctx.stop.is_set():
        timer.wait()
        gate.before_cycle()
        t0 = time.perf_counter_ns()
        now = time.monotonic()
        events = cm.update(now, idle=idle)  # never raises
        cost = costs[k % window] = (time.perf_counter_ns() - t0) / 1000.0
        if idle and cost > overrun_us:  # (the timer resumed after the wait: its own count
            timer.overruns += 1        # sees no idle cycle's lateness, only its cost)
        k += 1
        try:
            for ev in events:
                publish_event(ev)
            if state_every and k % state_every == 0:
                s = cm.state
                outbox.put(keys.JOINT_STATES, m.JointState(
                    stamp=time.time(), name=names,
                    position=[s.get(key, math.nan) for key in position_keys],
                    velocity=[s.get(key, 0.0) for key in velocity_keys],
                    effort=[s.get(key, 0.0) for key in effort_keys], cycle=k))
            if token is None and cm.all_active:
                token = scope.token(keys.ALIVE, component=NAME)
                log.info("controllers active: %s", ", ".join(cm.controllers))
            if now >= next_diag:
                next_diag = now + 1.0
                outbox.put(keys.CM_DIAGNOSTICS, manager_stats(cm, timer, costs, k, idle))
        except Exception as exc:  # never out of the loop: the next cycle runs
            if repr(exc) != raised:
                log.exception("the controller manager's publications raised")
            raised = repr(exc)
        idle = idles and cm.idle()
        if gate.after_cycle(idle):
            timer.resume()  # the grid again from the idle wait's end, its cycle at once


def work(ctx: NodeContext) -> int:
    plan, log = ctx.plan, ctx.log
    config = load_controllers_config(plan)
    if config.lock_memory:
        small_thread_stacks()  # before any thread: each stack is locked whole
    cm = start_manager(ctx, config)
    # on the way out: the token, the lanes, the queryables, then the outbox (the stop's
    # results are in it by then) and the session
    with Bus.for_plan(plan, NAME) as bus, NodeScope(bus, log) as scope:
        outbox = Outbox(bus, name="cm-outbox")
        outbox.start()
        scope.callback(outbox.stop)
        gate = IdleGate(idle_period(plan))
        serve(scope, cm, gate, log)
        publish_event = event_publisher(outbox, log)
        try:
            run_loop(ctx, cm, config, scope, outbox, publish_event, gate)
        finally:
            gate.close()
        for ev in cm.stop():  # also releases the controllers' ruckig objects
            publish_event(ev)
    log.info("controller manager stopped")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_node(NAME, argv, work)


if __name__ == "__main__":
    sys.exit(main())
