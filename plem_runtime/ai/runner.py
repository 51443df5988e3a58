"""Running a policy on the robot in closed loop (``plem/<robot>/ai/start``).

Every 1/``fps`` s the runner takes the latest joint state and robot mode, drops the queued
actions whose time has passed, and when the queue is down to ``chunk_size_threshold`` of a
chunk (and no request is in flight: never two at once) asks the policy for a new chunk, in a
worker thread. A chunk that comes back goes through the :mod:`safety filter
<plem_runtime.ai.safety_filter>`, is merged with the queue (``latest_only``: the new chunk
wins where they overlap; ``weighted_average``: 0.3 old + 0.7 new, as LeRobot's async
inference), and the queue is streamed to the joint trajectory controller as one goal planned
by the :mod:`streamer <plem_runtime.ai.streamer>`: jerk-limited, joined to the previous goal
without a seam, and ending at rest. So when the stream starves (a slow policy, a remote host
gone) the arm decelerates within its limits and holds at the last action, and the next
chunk starts from there.

Outside TRAJECTORY mode nothing is requested (``waiting_mode``); the controller itself
aborts its goal when the robot stops accepting commands. ``stop()`` cancels the goal: the
controller brakes within the limits and holds.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

from plem_runtime.bus import keys
from plem_runtime.control.trajectory import JOIN_SEGMENT, OLD_HEADER_TIMESTAMP
from plem_runtime.bus import messages as m
from plem_runtime.errors import PlemError
from plem_runtime.percentiles import percentile
from plem_runtime.plan import JointPlan
from plem_runtime.ai.safety_filter import SafetyFilter
from plem_runtime.ai.streamer import Streamer, StreamPlan

log = logging.getLogger("plem.ai.runner")

#: s: a goal's time 0 (where it joins the running one) is this far ahead of planning.
#: Planning to acceptance takes about 5 ms at p50 and 10 ms at p99 here (bench_ai), so many
#: goals arrive after their join point, and the controller joins them on (JOIN_MIN in the
#: controller). 20 ms was tried: the tracking got worse (30-77 mrad, stop-and-go), as a plan
#: ending within the lead is taken as at rest.
LEAD = 0.005
#: s: the most a goal planned again after a late join is planned ahead
MAX_LEAD = 0.05
OLD_WEIGHT, NEW_WEIGHT = 0.3, 0.7
STATUS_HZ = 2.0


def _late_join(reply: m.GoalReply) -> bool:
    """A refusal that says the goal came too late to join, not that it is wrong: every
    point already past, or a joining segment too steep from where the controller now is."""
    return reply.error_code == OLD_HEADER_TIMESTAMP or f"segment {JOIN_SEGMENT}," in \
        reply.reason


def merge(queue: list[tuple[float, list[float]]], times: list[float],
          positions: list[list[float]], dt: float, how: str):
    """Merge a chunk's actions (times, positions) into the queue of actions not yet due."""
    if not times:
        return list(queue)
    first = times[0] - dt / 2
    kept = [a for a in queue if a[0] < first]
    if how == "latest_only":
        return kept + list(zip(times, positions))
    overlap = [a for a in queue if a[0] >= first]
    out = kept
    for t, q in zip(times, positions):
        old = min(overlap, key=lambda a: abs(a[0] - t), default=None)
        if old is not None and abs(old[0] - t) < dt / 2:
            q = [OLD_WEIGHT * o + NEW_WEIGHT * n for o, n in zip(old[1], q)]
        out.append((t, q))
    return out


class Runner:
    def __init__(self, bus, joints: list[JointPlan], policy, policy_name: str,
                 request: m.AiStartRequest,
                 on_status: Callable[[m.AiStatus], None] | None = None) -> None:
        if request.aggregate not in ("latest_only", "weighted_average"):
            raise PlemError(f"Unknown aggregate '{request.aggregate}'",
                            what="latest_only or weighted_average",
                            why=f"ai/start asked for '{request.aggregate}'",
                            how="Use one of those")
        if not (0 < request.fps <= 1000) or not (0 <= request.chunk_size_threshold <= 1):
            raise PlemError("Bad ai/start timing", what="0 < fps <= 1000 and 0 <= "
                            "chunk_size_threshold <= 1",
                            why=f"fps {request.fps}, threshold {request.chunk_size_threshold}",
                            how="Fix the request")
        self.bus = bus
        self.joints = list(joints)
        self.names = [j.name for j in joints]
        self.policy = policy
        self.policy_name = policy_name
        self.req = request
        self.on_status = on_status
        self.filter = SafetyFilter(joints, max_relative_target=request.max_relative_target,
                                   max_staleness=request.max_staleness)
        self.streamer = Streamer(joints)
        self.lock = threading.RLock()
        self.queue: list[tuple[float, list[float]]] = []  # actions not yet due
        self.history: deque[tuple[float, list[float]]] = deque(maxlen=8)  # the last due
        self.chunk_len = 0
        self.plan: StreamPlan | None = None
        self.goal_id = ""
        self.goal_done = True
        self.in_flight = False
        self.state = "starting"
        self.js: m.JointState | None = None
        self.rs: m.RobotState | None = None
        self.chunks = 0
        self.actions_executed = 0
        self.rejected: dict[str, int] = {}
        self.policy_errors = 0
        self.starvations = 0
        self.retimed = 0  # late chunks delayed to be reachable within the limits
        self.retime_ms_max = 0.0
        self.late_goals = 0  # goals planned again because they came too late to join
        self._planned_at = 0.0
        self.last_error = ""
        self.infer_ms: deque[float] = deque(maxlen=300)
        self.latency_ms: deque[float] = deque(maxlen=300)
        self.command_ms: deque[float] = deque(maxlen=300)
        self._sent_at = 0.0
        self.chunk_times: deque[float] = deque(maxlen=300)
        self.goal_replies = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ai-infer")
        self._subs: list = []
        self.sensors: dict[str, m.SensorSample] = {}

    # --- life cycle ---------------------------------------------------------------------
    def start(self, timeout: float = 3.0) -> None:
        self._subs = [
            self.bus.subscribe(keys.JOINT_STATES, self._on_joint_state),
            self.bus.subscribe(keys.ROBOT_STATE, self._on_robot_state),
            self.bus.subscribe(keys.FJT_RESULT, self._on_result, controller=self.req.controller,
                               goal_id="*"),
        ]
        for name in self.req.sensors:
            self._subs.append(self.bus.subscribe(
                keys.SENSOR, lambda msg, name=name: self.sensors.__setitem__(name, msg),
                name=name))
        deadline = time.monotonic() + timeout
        while (self.js is None or self.rs is None) and time.monotonic() < deadline:
            time.sleep(0.01)
        if self.js is None or self.rs is None:
            self._unsubscribe()
            missing = "joint_states" if self.js is None else "robot_state"
            raise PlemError(f"No {missing} from robot '{self.bus.robot}'",
                            what="A running RT driver on the Zenoh network",
                            why=f"Nothing arrived on {self.bus.key(keys.JOINT_STATES)} within "
                                f"{timeout:g} s",
                            how="Start the robot (plem-launch), or point the AI server at its "
                                "router with zenoh_connect:=")
        self.policy.reset()
        zeros = [0.0] * len(self.names)
        self.streamer.plan(time.time(), (list(self.js.position)[:len(zeros)], zeros, zeros),
                           [])  # warm up (imports, first allocations) off the latency path
        self._thread = threading.Thread(target=self._loop, name="ai-runner", daemon=True)
        self._thread.start()

    def stop(self, final_state: str = "stopped") -> None:
        """Stop: the streamed goal is cancelled at once (the controller brakes within the
        limits and holds). An inference in flight is not waited for (it took as long as
        the policy's timeout, and the arm went on meanwhile): its chunk is dropped when it
        comes, for the stop is set."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self._worker.shutdown(wait=False, cancel_futures=True)
        with self.lock:  # after a chunk being taken: its goal is the one cancelled
            if self.goal_id and not self.goal_done:
                try:
                    self.bus.request(keys.FJT_CANCEL, m.CancelRequest(goal_id=self.goal_id),
                                     controller=self.req.controller, timeout=2.0)
                except PlemError as exc:
                    log.warning("could not cancel the AI goal: %s", exc.title)
            self.goal_done = True
            self.state = final_state
        self._unsubscribe()
        close = getattr(self.policy, "close", None)
        if close is not None:
            close()
        self._publish()

    def _unsubscribe(self) -> None:
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:
                pass
        self._subs = []

    # --- inputs -------------------------------------------------------------------------
    def _on_joint_state(self, msg: m.JointState) -> None:
        self.js = msg

    def _on_robot_state(self, msg: m.RobotState) -> None:
        self.rs = msg

    def _on_result(self, msg: m.TrajectoryResult) -> None:
        with self.lock:
            if msg.goal_id != self.goal_id:
                return
            self.goal_done = True
            if msg.status is m.GoalStatus.ABORTED:
                self.plan = None
                self.last_error = f"the controller aborted the stream: {msg.error_string}"
            elif msg.status is m.GoalStatus.CANCELED and "preempted" not in msg.error_string:
                self.plan = None  # someone else took over the controller

    # --- the loop -----------------------------------------------------------------------
    def _loop(self) -> None:
        period = 1.0 / self.req.fps
        next_tick = time.monotonic()
        next_status = 0.0
        while not self._stop.is_set():
            try:
                changed = self._tick()
            except Exception as exc:  # keep running; the reason goes to the status
                log.exception("AI runner tick failed")
                self.last_error = f"{type(exc).__name__}: {exc}"
                changed = True
            now = time.monotonic()
            if changed or now >= next_status:
                next_status = now + 1.0 / STATUS_HZ
                self._publish()
            next_tick += period
            if next_tick < now:  # fell behind: skip, do not burst
                next_tick = now + period
            self._stop.wait(max(0.0, next_tick - time.monotonic()))

    def _set_state(self, state: str) -> bool:
        if state == self.state:
            return False
        if state == "starved":
            self.starvations += 1
        log.info("AI runner: %s -> %s", self.state, state)
        self.state = state
        return True

    def _tick(self) -> bool:
        js, rs = self.js, self.rs
        now = time.time()
        with self.lock:
            if not (rs.mode is m.RobotMode.TRAJECTORY and rs.accepting_commands):
                self.queue.clear()
                self.history.clear()
                self.plan = None
                return self._set_state("waiting_mode")
            due = [a for a in self.queue if a[0] <= now]
            if due:
                self.actions_executed += len(due)
                self.history.extend(due)
                self.queue = [a for a in self.queue if a[0] > now]
            changed = False
            if not self.queue and self.state in ("running", "waiting_mode") and self.chunks:
                changed = self._set_state("starved")
            elif self.state == "waiting_mode":
                changed = self._set_state("starting")
            wanted = not self.queue or len(self.queue) <= self.req.chunk_size_threshold * \
                max(self.chunk_len, 1)
            stale = self._stale_sensors(now)
            if stale and wanted and not self.in_flight:
                error = f"no reading newer than {self.req.max_staleness:g} s from sensor(s) " \
                        f"{', '.join(stale)} ({self.bus.key(keys.SENSOR, name=stale[0])})"
                changed = changed or error != self.last_error
                self.last_error = error
            if wanted and not self.in_flight and not stale:
                self.in_flight = True
                obs = self._observation(js, rs)
                self._worker.submit(self._infer, obs, time.time())
            return changed

    def _stale_sensors(self, now: float) -> list[str]:
        return [n for n in self.req.sensors if n not in self.sensors or
                now - self.sensors[n].stamp > self.req.max_staleness]

    def _observation(self, js: m.JointState, rs: m.RobotState) -> m.Observation:
        index = {n: i for i, n in enumerate(js.name)}
        pick = [index[n] for n in self.names]
        return m.Observation(stamp=js.stamp, joint_names=list(self.names),
                             positions=[js.position[i] for i in pick],
                             velocities=[js.velocity[i] for i in pick] if js.velocity else
                             [0.0] * len(pick),
                             efforts=[js.effort[i] for i in pick] if js.effort else
                             [0.0] * len(pick),
                             mode=rs.mode.value, prompt=self.req.prompt,
                             extras={n: self.sensors[n].data for n in self.req.sensors})

    def _infer(self, obs: m.Observation, built: float) -> None:
        try:
            t0 = time.perf_counter()
            try:
                chunk = self.policy.infer(obs)
            except Exception as exc:
                with self.lock:
                    self.policy_errors += 1
                    self.last_error = f"policy: {exc}"
                log.warning("policy '%s' failed: %s", self.policy_name, exc)
                self._stop.wait(0.1)  # do not spin on a dead remote
                return
            self.infer_ms.append((time.perf_counter() - t0) * 1000.0)
            if self._stop.is_set():
                return
            self._take(chunk, obs, built)
        except Exception as exc:
            log.exception("AI runner failed on a chunk")
            self.last_error = f"{type(exc).__name__}: {exc}"
        finally:
            self.in_flight = False

    def _take(self, chunk: m.ActionChunk, obs: m.Observation, built: float) -> None:
        with self.lock:
            rs, js = self.rs, self.js
            current = dict(zip(js.name, js.position))
            ref_p, ref_v = self._reference(chunk, obs)
            res = self.filter.check(
                chunk, now=time.time(), mode=rs.mode, accepting=rs.accepting_commands,
                reference_positions=ref_p, reference_velocities=ref_v,
                current_positions=[current[n] for n in self.names],
                observation_stamp=obs.stamp)
            for reason, count in res.rejected.items():
                self.rejected[reason] = self.rejected.get(reason, 0) + count
            if res.reason:
                self.last_error = f"rejected ({res.reason}): {res.detail}"
            if not res.positions:
                return
            self.chunks += 1
            self.chunk_times.append(time.monotonic())
            self.chunk_len = len(chunk.positions)
            now = time.time()
            queue = self.queue
            if res.delay > 0:  # late: re-timed to join the stream where its reference was
                self.retimed += 1
                self.retime_ms_max = max(self.retime_ms_max, res.delay * 1000.0)
                queue = [a for a in queue if a[0] <= obs.stamp]
            merged = merge(queue, res.times, res.positions, chunk.dt, self.req.aggregate)
            self.history.extend(a for a in merged if a[0] <= now)
            self.queue = [a for a in merged if a[0] > now]
            if not self.queue:
                return
            if self._send(now):
                self.command_ms.append((self._sent_at - built) * 1000.0)
                self.latency_ms.append((time.time() - built) * 1000.0)
                self._set_state("running")

    def _reference(self, chunk: m.ActionChunk, obs: m.Observation):
        """The step reference for a chunk, at the time of the observation it answers (one
        action before its first): the action stream itself where it covers that time (the
        chunk is checked as the continuation it will be; the commanded motion lags the
        actions by the tracking error, which over dt squared would read as acceleration),
        else the commanded stream, else the observed state."""
        t = obs.stamp
        stream = [*self.history, *self.queue]
        for (ta, qa), (tb, qb) in zip(stream, stream[1:]):
            if ta <= t <= tb and tb > ta:
                u = (t - ta) / (tb - ta)
                return ([a + u * (b - a) for a, b in zip(qa, qb)],
                        [(b - a) / (tb - ta) for a, b in zip(qa, qb)])
        plan = self.plan
        if plan is not None and not self.goal_done:
            p, v, _ = plan.state_at(t)
            return p, v
        return list(obs.positions), list(obs.velocities)

    def _send(self, now: float) -> bool:
        """Stream the queue as one goal joined to the running one. A goal the controller
        refuses because it came too late to join (its points already past, or the joining
        segment from where the controller now is too steep: this process was held up
        between planning and the reply) is planned again from a fresh time, twice at most."""
        lead = LEAD
        for attempt in range(3):
            reply = self._send_once(now if attempt == 0 else time.time(), lead)
            if reply is None:
                return False
            if reply.accepted:
                return True
            if not _late_join(reply):
                break
            # again, as far ahead as this attempt took from planning to its reply (a process
            # held up for longer than LEAD was late three times over and lost its chunk)
            lead = min(MAX_LEAD, max(lead, time.time() - self._planned_at + LEAD))
            self.late_goals += 1
            log.info("a stream goal came %.3f s after it was planned, too late to join "
                     "(%s): planned again", time.time() - self._planned_at, reply.reason)
        self.last_error = f"the controller rejected the stream: {reply.reason}"
        self.rejected["controller"] = self.rejected.get("controller", 0) + len(self.queue)
        return False

    def _send_once(self, now: float, lead: float = LEAD) -> m.GoalReply | None:
        plan = self.plan
        if plan is not None and not self.goal_done and now + lead < plan.end:
            t0 = plan.grid_time(now + lead)
            start = plan.state_at(t0)
        elif plan is not None and not self.goal_done:  # resting at the end of the last goal
            t0 = now + lead
            start = (plan.state_at(plan.end)[0], [0.0] * len(self.names),
                     [0.0] * len(self.names))
        else:
            js = self.js
            current = dict(zip(js.name, js.position))
            t0 = now + lead
            start = ([current[n] for n in self.names], [0.0] * len(self.names),
                     [0.0] * len(self.names))
        self._planned_at = time.time()
        new = self.streamer.plan(t0, start, self.queue)
        goal = m.FollowJointTrajectoryGoal(joint_names=list(self.names), points=new.points,
                                           stamp=t0)
        self._sent_at = time.time()
        try:
            reply = self.bus.request(keys.FJT_GOAL, goal, controller=self.req.controller,
                                     timeout=1.0)
        except PlemError as exc:
            self.last_error = f"controller: {exc.title}: {exc.why}"
            self.rejected["controller"] = self.rejected.get("controller", 0) + len(self.queue)
            return None
        self.goal_replies += 1
        if reply.accepted:
            self.plan, self.goal_id, self.goal_done = new, reply.goal_id, False
        # else the goal running (if any) goes on: the next plan still starts on its path.
        # (Planned from the measured state at rest instead, while the arm moved, every next
        # goal was rejected too until the running one had stopped.)
        return reply

    # --- status -------------------------------------------------------------------------
    def status(self) -> m.AiStatus:
        now = time.monotonic()
        recent = [t for t in self.chunk_times if now - t <= 5.0]
        hz = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 1 and \
            recent[-1] > recent[0] else 0.0
        infer, lat, cmd = list(self.infer_ms), list(self.latency_ms), list(self.command_ms)
        return m.AiStatus(stamp=time.time(), state=self.state, policy=self.policy_name,
                          chunks=self.chunks, actions_executed=self.actions_executed,
                          inference_hz=hz, infer_ms_p50=percentile(infer, 50),
                          infer_ms_p99=percentile(infer, 99),
                          command_ms_p50=percentile(cmd, 50),
                          command_ms_p99=percentile(cmd, 99),
                          latency_ms_p50=percentile(lat, 50),
                          latency_ms_p99=percentile(lat, 99), rejected=dict(self.rejected),
                          policy_errors=self.policy_errors, starvations=self.starvations,
                          retimed=self.retimed, retime_ms_max=self.retime_ms_max,
                          late_goals=self.late_goals, last_error=self.last_error)

    def _publish(self) -> None:
        if self.on_status is not None:
            try:
                self.on_status(self.status())
            except Exception:
                log.exception("publishing the AI status failed")
